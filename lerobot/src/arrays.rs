//! Reading parquet columns as plain Rust values, with errors that name the file and column.

use crate::{Result, err};
use arrow_array::cast::AsArray;
use arrow_array::types::{
    Float32Type, Float64Type, Int8Type, Int16Type, Int32Type, Int64Type, UInt8Type, UInt16Type,
    UInt32Type, UInt64Type,
};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::collections::HashMap;
use std::path::Path;

/// The columns `wanted` of a parquet file (all rows, in order), by top-level column name; a
/// wanted column the file lacks is absent from the map. A file that is not parquet, is cut
/// short or does not decode is an error naming it.
pub fn read_columns(path: &Path, wanted: &[&str]) -> Result<(usize, HashMap<String, ArrayRef>)> {
    let file = std::fs::File::open(path).map_err(|e| {
        err(
            path,
            format!("cannot open ({e}); the dataset is incomplete: copy it again"),
        )
    })?;
    let damaged = |e: parquet::errors::ParquetError| {
        err(
            path,
            format!(
                "not a readable parquet file ({e}): truncated or damaged; copy the dataset \
                 again (or re-download it)"
            ),
        )
    };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(damaged)?;
    let arrow_schema = builder.schema().clone();
    let mut indices = Vec::new();
    let mut names = Vec::new();
    for (i, f) in arrow_schema.fields().iter().enumerate() {
        if wanted.contains(&f.name().as_str()) {
            indices.push(i);
            names.push(f.name().clone());
        }
    }
    let mask = ProjectionMask::roots(builder.parquet_schema(), indices);
    let reader = builder
        .with_projection(mask)
        .with_batch_size(8192)
        .build()
        .map_err(damaged)?;
    let mut batches: Vec<RecordBatch> = Vec::new();
    for b in reader {
        batches.push(b.map_err(|e| {
            err(
                path,
                format!("cannot decode ({e}): the file is damaged; copy the dataset again"),
            )
        })?);
    }
    let rows = batches.iter().map(|b| b.num_rows()).sum();
    let mut out = HashMap::new();
    for name in names {
        let parts: Vec<ArrayRef> = batches
            .iter()
            .map(|b| b.column_by_name(&name).expect("projected column").clone())
            .collect();
        let refs: Vec<&dyn Array> = parts.iter().map(|a| a.as_ref()).collect();
        let array = if refs.is_empty() {
            arrow_array::new_empty_array(
                arrow_schema
                    .field_with_name(&name)
                    .expect("schema field")
                    .data_type(),
            )
        } else {
            arrow_select::concat::concat(&refs)
                .map_err(|e| err(path, format!("column `{name}`: {e}")))?
        };
        out.insert(name, array);
    }
    Ok((rows, out))
}

/// Row `i` of a numeric or boolean leaf array as f64; `None` for a null.
fn leaf_value(a: &dyn Array, i: usize) -> Option<f64> {
    if a.is_null(i) {
        return None;
    }
    Some(match a.data_type() {
        DataType::Float32 => a.as_primitive::<Float32Type>().value(i) as f64,
        DataType::Float64 => a.as_primitive::<Float64Type>().value(i),
        DataType::Int8 => a.as_primitive::<Int8Type>().value(i) as f64,
        DataType::Int16 => a.as_primitive::<Int16Type>().value(i) as f64,
        DataType::Int32 => a.as_primitive::<Int32Type>().value(i) as f64,
        DataType::Int64 => a.as_primitive::<Int64Type>().value(i) as f64,
        DataType::UInt8 => a.as_primitive::<UInt8Type>().value(i) as f64,
        DataType::UInt16 => a.as_primitive::<UInt16Type>().value(i) as f64,
        DataType::UInt32 => a.as_primitive::<UInt32Type>().value(i) as f64,
        DataType::UInt64 => a.as_primitive::<UInt64Type>().value(i) as f64,
        DataType::Boolean => {
            if a.as_boolean().value(i) {
                1.0
            } else {
                0.0
            }
        }
        _ => return None,
    })
}

fn is_leaf(t: &DataType) -> bool {
    t.is_numeric() || *t == DataType::Boolean
}

/// A column of vectors (a fixed-size or variable list of numbers, or a plain number column for
/// a shape-[1] feature) as one `Vec<f64>` per row; every row must have `dim` values, none null.
pub fn vectors(path: &Path, name: &str, a: &ArrayRef, dim: usize) -> Result<Vec<Vec<f64>>> {
    let bad_type = || {
        err(
            path,
            format!(
                "column `{name}` has type {}, expected a list of numbers (a vector feature) or \
                 a number; fix the feature's dtype in meta/info.json or rewrite the column",
                a.data_type()
            ),
        )
    };
    let mut rows = Vec::with_capacity(a.len());
    let null = |row: usize| {
        err(
            path,
            format!("column `{name}` is null at row {row}; every frame needs a value"),
        )
    };
    let mut push_list = |row: usize, values: ArrayRef| -> Result<()> {
        if !is_leaf(values.data_type()) {
            return Err(bad_type());
        }
        let len = values.len();
        if len != dim {
            return Err(err(
                path,
                format!(
                    "column `{name}` is ragged: row {row} has {len} values but meta/info.json \
                     gives the feature shape [{dim}]; every frame needs {dim} values (pad or \
                     fix the rows, or the feature's shape)"
                ),
            ));
        }
        let mut v = Vec::with_capacity(len);
        for j in 0..len {
            v.push(leaf_value(values.as_ref(), j).ok_or_else(|| null(row))?);
        }
        rows.push(v);
        Ok(())
    };
    match a.data_type() {
        DataType::FixedSizeList(..) => {
            let l = a.as_fixed_size_list();
            for row in 0..l.len() {
                if l.is_null(row) {
                    return Err(null(row));
                }
                push_list(row, l.value(row))?;
            }
        }
        DataType::List(_) => {
            let l = a.as_list::<i32>();
            for row in 0..l.len() {
                if l.is_null(row) {
                    return Err(null(row));
                }
                push_list(row, l.value(row))?;
            }
        }
        DataType::LargeList(_) => {
            let l = a.as_list::<i64>();
            for row in 0..l.len() {
                if l.is_null(row) {
                    return Err(null(row));
                }
                push_list(row, l.value(row))?;
            }
        }
        t if is_leaf(t) => {
            if dim != 1 {
                return Err(err(
                    path,
                    format!(
                        "column `{name}` holds one number per frame but meta/info.json gives \
                         the feature shape [{dim}]"
                    ),
                ));
            }
            for row in 0..a.len() {
                rows.push(vec![leaf_value(a.as_ref(), row).ok_or_else(|| null(row))?]);
            }
        }
        _ => return Err(bad_type()),
    }
    Ok(rows)
}

/// An integer column (`episode_index`, `frame_index`, ...): one value per row, none null.
pub fn integers(path: &Path, name: &str, a: &ArrayRef) -> Result<Vec<i64>> {
    let v = vectors(path, name, a, 1)?;
    v.into_iter()
        .enumerate()
        .map(|(row, x)| {
            let x = x[0];
            if x.fract() != 0.0 || !x.is_finite() {
                Err(err(
                    path,
                    format!("column `{name}` row {row} is {x}, expected an integer"),
                ))
            } else {
                Ok(x as i64)
            }
        })
        .collect()
}

/// A string column (plain or large UTF-8).
pub fn strings(path: &Path, name: &str, a: &ArrayRef) -> Result<Vec<String>> {
    let get = |row: usize, s: Option<&str>| {
        s.map(str::to_string)
            .ok_or_else(|| err(path, format!("column `{name}` is null at row {row}")))
    };
    match a.data_type() {
        DataType::Utf8 => {
            let s = a.as_string::<i32>();
            (0..s.len())
                .map(|i| get(i, (!s.is_null(i)).then(|| s.value(i))))
                .collect()
        }
        DataType::LargeUtf8 => {
            let s = a.as_string::<i64>();
            (0..s.len())
                .map(|i| get(i, (!s.is_null(i)).then(|| s.value(i))))
                .collect()
        }
        DataType::Utf8View => {
            let s = a.as_string_view();
            (0..s.len())
                .map(|i| get(i, (!s.is_null(i)).then(|| s.value(i))))
                .collect()
        }
        t => Err(err(
            path,
            format!("column `{name}` has type {t}, expected strings"),
        )),
    }
}

/// A column of string lists (`tasks` of the episode metadata).
pub fn string_lists(path: &Path, name: &str, a: &ArrayRef) -> Result<Vec<Vec<String>>> {
    let (offsets, values): (Vec<usize>, &ArrayRef) = match a.data_type() {
        DataType::List(_) => {
            let l = a.as_list::<i32>();
            (
                l.value_offsets().iter().map(|&o| o as usize).collect(),
                l.values(),
            )
        }
        DataType::LargeList(_) => {
            let l = a.as_list::<i64>();
            (
                l.value_offsets().iter().map(|&o| o as usize).collect(),
                l.values(),
            )
        }
        t => {
            return Err(err(
                path,
                format!("column `{name}` has type {t}, expected a list of strings"),
            ));
        }
    };
    let flat = strings(path, name, values)?;
    Ok(offsets
        .windows(2)
        .map(|w| flat[w[0]..w[1]].to_vec())
        .collect())
}
