//! `export`: foresight episodes as a LeRobotDataset v3.0 directory that `LeRobotDataset` opens.

use crate::read::{SIDECAR_FORMAT, SIDECAR_VERSION, Sidecar, SidecarEpisode};
use crate::{
    CODEBASE_VERSION, DEFAULT_DATA_PATH, EPISODES_DIR, INFO_PATH, NEXT_SUCCESS, Result,
    SIDECAR_PATH, STAGE_INDEX, STAGE_POINTS, STATS_PATH, TASKS_PATH, err, stage_columns,
};
use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, LargeStringArray,
    ListArray, RecordBatch,
};
use arrow_schema::{DataType, Field, Schema};
use foresight_common::Episode;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde::Serialize;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The observation feature of an exported dataset.
pub const OBS_FEATURE: &str = "observation.state";
/// The action feature of an exported dataset.
pub const ACTION_FEATURE: &str = "action";

#[derive(Debug, Clone)]
pub struct ExportOptions {
    /// `robot_type` in meta/info.json (LeRobot's field; `null` when not given).
    pub robot_type: Option<String>,
    /// A data file is closed after the episode that brings it to this many frames (LeRobot
    /// closes its files by size, 100 MB by default; 200,000 frames of the embedded suite's
    /// 132 + 10 floats are about that).
    pub frames_per_file: usize,
    /// Files per `chunk-*` directory (LeRobot's `chunks_size`).
    pub chunks_size: u64,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            robot_type: None,
            frames_per_file: 200_000,
            chunks_size: 1000,
        }
    }
}

#[derive(Debug, Clone)]
pub struct Exported {
    pub episodes: usize,
    pub frames: usize,
    /// The task strings, in `task_index` order.
    pub tasks: Vec<String>,
    /// Data files written, relative to the dataset root.
    pub data_files: Vec<PathBuf>,
    /// Whether the stage columns were written (some episode had stage events).
    pub stage_columns: bool,
    /// What the episodes carry that the dataset does not, one line each.
    pub not_exported: Vec<String>,
}

/// A JSON object whose keys keep the order they were given in (meta/info.json reads like
/// LeRobot's own).
struct Ordered(Vec<(&'static str, Json)>);

enum Json {
    Value(Value),
    Ordered(Ordered),
}

impl From<Value> for Json {
    fn from(v: Value) -> Self {
        Json::Value(v)
    }
}

impl Serialize for Ordered {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            match v {
                Json::Value(v) => m.serialize_entry(k, v)?,
                Json::Ordered(o) => m.serialize_entry(k, o)?,
            }
        }
        m.end()
    }
}

fn write_json_file(path: &Path, value: &impl Serialize) -> Result<()> {
    let mut buf = Vec::new();
    let mut ser = serde_json::Serializer::with_formatter(
        &mut buf,
        serde_json::ser::PrettyFormatter::with_indent(b"    "),
    );
    value
        .serialize(&mut ser)
        .map_err(|e| err(path, format!("cannot encode JSON: {e}")))?;
    buf.push(b'\n');
    std::fs::write(path, buf).map_err(|e| err(path, format!("cannot write ({e})")))
}

fn write_parquet(path: &Path, batch: RecordBatch) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| err(parent, format!("cannot create ({e})")))?;
    }
    let file =
        std::fs::File::create(path).map_err(|e| err(path, format!("cannot create ({e})")))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let fail = |e: parquet::errors::ParquetError| err(path, format!("cannot write parquet: {e}"));
    let mut w = ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(fail)?;
    w.write(&batch).map_err(fail)?;
    w.close().map_err(fail)?;
    Ok(())
}

/// A float32 feature of shape [dim]: a fixed-size list column, or a plain float column when
/// dim is 1 (as LeRobot stores a shape-[1] feature: a `datasets.Value`, not a `Sequence`).
fn f32_feature(name: &str, rows: &[&[f32]], dim: usize) -> (Field, ArrayRef) {
    let values: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    if dim == 1 {
        return (
            Field::new(name, DataType::Float32, true),
            Arc::new(Float32Array::from(values)),
        );
    }
    let item = Arc::new(Field::new("element", DataType::Float32, true));
    let array = FixedSizeListArray::try_new(
        item.clone(),
        dim as i32,
        Arc::new(Float32Array::from(values)),
        None,
    )
    .expect("rows of equal length");
    (
        Field::new(name, DataType::FixedSizeList(item, dim as i32), true),
        Arc::new(array),
    )
}

fn list_f64(rows: Vec<Vec<f64>>) -> ArrayRef {
    Arc::new(ListArray::from_iter_primitive::<
        arrow_array::types::Float64Type,
        _,
        _,
    >(
        rows.into_iter()
            .map(|r| Some(r.into_iter().map(Some).collect::<Vec<_>>())),
    ))
}

fn list_i64(rows: Vec<Vec<i64>>) -> ArrayRef {
    Arc::new(ListArray::from_iter_primitive::<
        arrow_array::types::Int64Type,
        _,
        _,
    >(
        rows.into_iter()
            .map(|r| Some(r.into_iter().map(Some).collect::<Vec<_>>())),
    ))
}

/// min, max, mean, std (population), count and the quantiles LeRobot records, per dimension.
#[derive(Clone)]
struct Stats {
    min: Vec<f64>,
    max: Vec<f64>,
    mean: Vec<f64>,
    std: Vec<f64>,
    count: usize,
    quantiles: Vec<(&'static str, Vec<f64>)>,
}

const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

fn stats(rows: &[Vec<f64>]) -> Stats {
    let dim = rows.first().map_or(0, Vec::len);
    let n = rows.len();
    let mut s = Stats {
        min: vec![f64::INFINITY; dim],
        max: vec![f64::NEG_INFINITY; dim],
        mean: vec![0.0; dim],
        std: vec![0.0; dim],
        count: n,
        quantiles: QUANTILES
            .iter()
            .map(|(k, _)| (*k, vec![0.0; dim]))
            .collect(),
    };
    for d in 0..dim {
        let mut col: Vec<f64> = rows.iter().map(|r| r[d]).collect();
        let mean = col.iter().sum::<f64>() / n as f64;
        let var = col.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        col.sort_by(f64::total_cmp);
        s.min[d] = col[0];
        s.max[d] = col[n - 1];
        s.mean[d] = mean;
        s.std[d] = var.sqrt();
        // Linear interpolation between the closest ranks (numpy's default).
        for (qi, (_, q)) in QUANTILES.iter().enumerate() {
            let pos = q * (n - 1) as f64;
            let lo = pos.floor() as usize;
            let hi = pos.ceil() as usize;
            s.quantiles[qi].1[d] = col[lo] + (col[hi] - col[lo]) * (pos - lo as f64);
        }
    }
    s
}

impl Stats {
    fn json(&self) -> Value {
        let mut m = serde_json::Map::new();
        m.insert("min".into(), json!(self.min));
        m.insert("max".into(), json!(self.max));
        m.insert("mean".into(), json!(self.mean));
        m.insert("std".into(), json!(self.std));
        m.insert("count".into(), json!([self.count]));
        for (k, v) in &self.quantiles {
            m.insert((*k).into(), json!(v));
        }
        Value::Object(m)
    }
}

/// One feature's values per frame, in dataset order.
struct Column {
    name: &'static str,
    dtype: &'static str,
    shape: usize,
    rows: Vec<Vec<f64>>,
}

/// Writes `episodes` to `out` as a LeRobotDataset v3.0: `observation.state` and `action`
/// vectors, one task per episode (its instruction), the stage columns when any episode has
/// stage events, meta/stats.json, and meta/foresight.json with the ids, seeds, sources and
/// task names for a lossless import back. `out` must not exist or be empty.
pub fn export(episodes: &[Episode], out: &Path, opts: &ExportOptions) -> Result<Exported> {
    let first = episodes
        .first()
        .ok_or_else(|| err(out, "no episodes to export"))?;
    if out.exists()
        && std::fs::read_dir(out)
            .map_err(|e| err(out, format!("cannot list ({e})")))?
            .next()
            .is_some()
    {
        return Err(err(
            out,
            "exists and is not empty; export into a new directory (LeRobot datasets are \
             written once)",
        ));
    }
    if opts.frames_per_file == 0 || opts.chunks_size == 0 {
        return Err(err(
            out,
            "frames_per_file and chunks_size must be at least 1",
        ));
    }
    let fps = first.control_hz;
    if !(fps.is_finite() && fps > 0.0 && fps.fract() == 0.0) {
        return Err(err(
            out,
            format!(
                "episode `{}` runs at {fps} Hz; LeRobot's `fps` is a whole number",
                first.id
            ),
        ));
    }
    let obs_dim = first.steps.first().map_or(0, |s| s.obs.len());
    let action_dim = first.steps.first().map_or(0, |s| s.action.len());
    let num_stages = first.num_stages;
    let mut tasks: Vec<String> = Vec::new();
    let mut task_names: BTreeMap<String, String> = BTreeMap::new();
    let mut task_of: Vec<i64> = Vec::with_capacity(episodes.len());
    for ep in episodes {
        let mismatch = |what: String| {
            err(
                out,
                format!(
                    "episode `{}` {what} ({} first); a LeRobot dataset has one shape per \
                     feature: export the episodes of one environment (e.g. --tasks)",
                    ep.id, first.id
                ),
            )
        };
        if ep.control_hz != fps {
            return Err(mismatch(format!(
                "runs at {} Hz, not {fps} as",
                ep.control_hz
            )));
        }
        if ep.num_stages != num_stages {
            return Err(mismatch(format!(
                "has {} stages, not {num_stages} as",
                ep.num_stages
            )));
        }
        if ep.steps.is_empty() {
            return Err(err(out, format!("episode `{}` has no steps", ep.id)));
        }
        for (t, s) in ep.steps.iter().enumerate() {
            if s.obs.len() != obs_dim || s.action.len() != action_dim {
                return Err(mismatch(format!(
                    "step {t} has obs {} / action {}, not {obs_dim} / {action_dim} as",
                    s.obs.len(),
                    s.action.len()
                )));
            }
            if s.obs.iter().chain(&s.action).any(|x| !x.is_finite()) {
                return Err(err(
                    out,
                    format!("episode `{}` step {t} has a non-finite value", ep.id),
                ));
            }
        }
        let text = if ep.instruction.is_empty() {
            ep.task.clone()
        } else {
            ep.instruction.clone()
        };
        match task_names.get(&text) {
            Some(name) if *name != ep.task => {
                return Err(err(
                    out,
                    format!(
                        "tasks `{name}` and `{}` share the instruction `{text}`; LeRobot \
                         identifies a task by its string: give them distinct instructions",
                        ep.task
                    ),
                ));
            }
            Some(_) => {}
            None => {
                task_names.insert(text.clone(), ep.task.clone());
                tasks.push(text.clone());
            }
        }
        task_of.push(tasks.iter().position(|t| *t == text).expect("added") as i64);
    }
    let with_stages = episodes.iter().any(|e| !e.stage_events.is_empty());

    // Per frame, in dataset order.
    let mut obs: Vec<&[f32]> = Vec::new();
    let mut action: Vec<&[f32]> = Vec::new();
    let mut timestamp = Vec::new();
    let mut frame_index = Vec::new();
    let mut episode_index = Vec::new();
    let mut index = Vec::new();
    let mut task_index = Vec::new();
    let mut points: Vec<Vec<f32>> = Vec::new();
    let mut stage_index = Vec::new();
    let mut success = Vec::new();
    for (e, ep) in episodes.iter().enumerate() {
        let (p, mut s) = stage_columns(ep.steps.len(), num_stages, &ep.stage_events);
        if ep.stage_events.is_empty() {
            // No stage information: -1 keeps the episode unlabeled on import.
            s.iter_mut().for_each(|x| *x = u32::MAX);
        }
        for (t, step) in ep.steps.iter().enumerate() {
            obs.push(&step.obs);
            action.push(&step.action);
            timestamp.push(t as f32 / fps);
            frame_index.push(t as i64);
            episode_index.push(e as i64);
            index.push(index.len() as i64);
            task_index.push(task_of[e]);
        }
        success.extend(p.iter().map(|p| p.iter().all(|&x| x >= 1.0)));
        points.extend(p);
        stage_index.extend(
            s.into_iter()
                .map(|x| if x == u32::MAX { -1 } else { i64::from(x) }),
        );
    }
    let n = obs.len();

    let to64 = |rows: &[&[f32]]| -> Vec<Vec<f64>> {
        rows.iter()
            .map(|r| r.iter().map(|&x| x as f64).collect())
            .collect()
    };
    let scalar = |v: &[i64]| -> Vec<Vec<f64>> { v.iter().map(|&x| vec![x as f64]).collect() };
    let mut columns = vec![
        Column {
            name: OBS_FEATURE,
            dtype: "float32",
            shape: obs_dim,
            rows: to64(&obs),
        },
        Column {
            name: ACTION_FEATURE,
            dtype: "float32",
            shape: action_dim,
            rows: to64(&action),
        },
    ];
    if with_stages {
        let prefs: Vec<&[f32]> = points.iter().map(Vec::as_slice).collect();
        columns.push(Column {
            name: STAGE_POINTS,
            dtype: "float32",
            shape: num_stages as usize,
            rows: to64(&prefs),
        });
        columns.push(Column {
            name: STAGE_INDEX,
            dtype: "int64",
            shape: 1,
            rows: scalar(&stage_index),
        });
        columns.push(Column {
            name: NEXT_SUCCESS,
            dtype: "bool",
            shape: 1,
            rows: success
                .iter()
                .map(|&b| vec![if b { 1.0 } else { 0.0 }])
                .collect(),
        });
    }
    let ts: Vec<Vec<f64>> = timestamp.iter().map(|&x| vec![x as f64]).collect();
    columns.push(Column {
        name: "timestamp",
        dtype: "float32",
        shape: 1,
        rows: ts,
    });
    for (name, v) in [
        ("frame_index", &frame_index),
        ("episode_index", &episode_index),
        ("index", &index),
        ("task_index", &task_index),
    ] {
        columns.push(Column {
            name,
            dtype: "int64",
            shape: 1,
            rows: scalar(v),
        });
    }

    // Data files: whole episodes, a new file once one holds frames_per_file frames.
    let mut data_files = Vec::new();
    let mut file_of_episode = Vec::with_capacity(episodes.len());
    let mut ep_range = Vec::with_capacity(episodes.len());
    let (mut start, mut file_start, mut file_no) = (0usize, 0usize, 0u64);
    let locate = |no: u64| (no / opts.chunks_size, no % opts.chunks_size);
    for ep in episodes.iter() {
        let end = start + ep.steps.len();
        file_of_episode.push(locate(file_no));
        ep_range.push((start, end));
        let last = std::ptr::eq(ep, episodes.last().expect("non-empty"));
        if end - file_start >= opts.frames_per_file || last {
            let (chunk, file) = locate(file_no);
            let rel = PathBuf::from(crate::read::format_path(DEFAULT_DATA_PATH, chunk, file));
            write_data_file(
                &out.join(&rel),
                &columns,
                file_start..end,
                &obs,
                &action,
                &points,
                &stage_index,
                &success,
                &timestamp,
                [&frame_index, &episode_index, &index, &task_index],
                with_stages,
            )?;
            data_files.push(rel);
            file_start = end;
            file_no += 1;
        }
        start = end;
    }

    // meta/episodes: one row per episode, its data file, its frame range and its stats.
    let mut tasks_col = ListBuilder::new(StringBuilder::new());
    for &t in &task_of {
        tasks_col.values().append_value(&tasks[t as usize]);
        tasks_col.append(true);
    }
    let ne = episodes.len();
    let mut fields = vec![
        Field::new("episode_index", DataType::Int64, true),
        Field::new(
            "tasks",
            DataType::List(Arc::new(Field::new("item", DataType::Utf8, true))),
            true,
        ),
        Field::new("length", DataType::Int64, true),
        Field::new("data/chunk_index", DataType::Int64, true),
        Field::new("data/file_index", DataType::Int64, true),
        Field::new("dataset_from_index", DataType::Int64, true),
        Field::new("dataset_to_index", DataType::Int64, true),
        Field::new("meta/episodes/chunk_index", DataType::Int64, true),
        Field::new("meta/episodes/file_index", DataType::Int64, true),
    ];
    let ints = |v: Vec<i64>| -> ArrayRef { Arc::new(Int64Array::from(v)) };
    let mut arrays: Vec<ArrayRef> = vec![
        ints((0..ne as i64).collect()),
        Arc::new(tasks_col.finish()),
        ints(episodes.iter().map(|e| e.steps.len() as i64).collect()),
        ints(file_of_episode.iter().map(|f| f.0 as i64).collect()),
        ints(file_of_episode.iter().map(|f| f.1 as i64).collect()),
        ints(ep_range.iter().map(|r| r.0 as i64).collect()),
        ints(ep_range.iter().map(|r| r.1 as i64).collect()),
        ints(vec![0; ne]),
        ints(vec![0; ne]),
    ];
    for c in &columns {
        let per_ep: Vec<Stats> = ep_range
            .iter()
            .map(|&(a, b)| stats(&c.rows[a..b]))
            .collect();
        let mut push = |stat: &str, a: ArrayRef| {
            fields.push(Field::new(
                format!("stats/{}/{stat}", c.name),
                a.data_type().clone(),
                true,
            ));
            arrays.push(a);
        };
        push(
            "min",
            list_f64(per_ep.iter().map(|s| s.min.clone()).collect()),
        );
        push(
            "max",
            list_f64(per_ep.iter().map(|s| s.max.clone()).collect()),
        );
        push(
            "mean",
            list_f64(per_ep.iter().map(|s| s.mean.clone()).collect()),
        );
        push(
            "std",
            list_f64(per_ep.iter().map(|s| s.std.clone()).collect()),
        );
        push(
            "count",
            list_i64(per_ep.iter().map(|s| vec![s.count as i64]).collect()),
        );
        for (qi, (q, _)) in QUANTILES.iter().enumerate() {
            push(
                q,
                list_f64(per_ep.iter().map(|s| s.quantiles[qi].1.clone()).collect()),
            );
        }
    }
    let ep_path = out.join(EPISODES_DIR).join("chunk-000/file-000.parquet");
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays)
        .map_err(|e| err(&ep_path, format!("cannot assemble the episode table: {e}")))?;
    write_parquet(&ep_path, batch)?;

    // meta/tasks.parquet as pandas writes a DataFrame indexed by the task string.
    let tasks_path = out.join(TASKS_PATH);
    let pandas = json!({
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null}
        ],
        "attributes": {},
        "creator": {"library": "foresight-lerobot", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.0"
    });
    let schema = Schema::new_with_metadata(
        vec![
            Field::new("task_index", DataType::Int64, true),
            Field::new("__index_level_0__", DataType::LargeUtf8, true),
        ],
        [("pandas".to_string(), pandas.to_string())],
    );
    let batch = RecordBatch::try_new(
        Arc::new(schema),
        vec![
            ints((0..tasks.len() as i64).collect()),
            Arc::new(LargeStringArray::from(tasks.clone())),
        ],
    )
    .map_err(|e| err(&tasks_path, format!("cannot assemble the task table: {e}")))?;
    write_parquet(&tasks_path, batch)?;

    // meta/stats.json over every frame.
    let mut all = serde_json::Map::new();
    for c in &columns {
        all.insert(c.name.to_string(), stats(&c.rows).json());
    }
    write_json_file(&out.join(STATS_PATH), &Value::Object(all))?;

    // meta/info.json, its keys in LeRobot's order.
    let features = Ordered(
        columns
            .iter()
            .map(|c| {
                let f = json!({"dtype": c.dtype, "shape": [c.shape], "names": null});
                (c.name, f.into())
            })
            .collect(),
    );
    let info = Ordered(vec![
        ("codebase_version", json!(CODEBASE_VERSION).into()),
        ("robot_type", json!(opts.robot_type).into()),
        ("total_episodes", json!(ne).into()),
        ("total_frames", json!(n).into()),
        ("total_tasks", json!(tasks.len()).into()),
        ("chunks_size", json!(opts.chunks_size).into()),
        ("data_files_size_in_mb", json!(100).into()),
        ("video_files_size_in_mb", json!(200).into()),
        ("fps", json!(fps as u64).into()),
        ("splits", json!({"train": format!("0:{ne}")}).into()),
        ("data_path", json!(DEFAULT_DATA_PATH).into()),
        ("video_path", Value::Null.into()),
        ("features", Json::Ordered(features)),
    ]);
    write_json_file(&out.join(INFO_PATH), &info)?;

    let sidecar = Sidecar {
        format: SIDECAR_FORMAT.into(),
        version: SIDECAR_VERSION,
        tasks: task_names,
        episodes: episodes
            .iter()
            .enumerate()
            .map(|(i, e)| SidecarEpisode {
                episode_index: i as u64,
                id: e.id.clone(),
                seed: e.seed,
                source: e.source.clone(),
            })
            .collect(),
    };
    write_json_file(&out.join(SIDECAR_PATH), &sidecar)?;

    let mut not_exported = Vec::new();
    let priv_dim = episodes
        .iter()
        .map(|e| e.steps[0].privileged.len())
        .max()
        .unwrap_or(0);
    if priv_dim > 0 {
        not_exported.push(format!(
            "privileged state ({priv_dim} floats per step): never a policy input"
        ));
    }
    let decisions: usize = episodes.iter().map(|e| e.decisions.len()).sum();
    if decisions > 0 {
        not_exported.push(format!("{decisions} best-of-K decisions"));
    }
    if episodes.iter().any(|e| e.labels.is_some()) {
        not_exported.push(
            "stage labels: the labeler recomputes them from stage.points and stage.index \
             (annotation files keep matching: the ids are kept in meta/foresight.json)"
                .into(),
        );
    }
    if with_stages {
        not_exported.push(
            "stage events as such: kept as stage.points and stage.index per frame, from which \
             import derives equivalent events (same stage points and labels)"
                .into(),
        );
    }
    Ok(Exported {
        episodes: ne,
        frames: n,
        tasks,
        data_files,
        stage_columns: with_stages,
        not_exported,
    })
}

#[allow(clippy::too_many_arguments)]
fn write_data_file(
    path: &Path,
    columns: &[Column],
    range: std::ops::Range<usize>,
    obs: &[&[f32]],
    action: &[&[f32]],
    points: &[Vec<f32>],
    stage_index: &[i64],
    success: &[bool],
    timestamp: &[f32],
    ints: [&Vec<i64>; 4],
    with_stages: bool,
) -> Result<()> {
    let r = range;
    let mut fields = Vec::new();
    let mut arrays: Vec<ArrayRef> = Vec::new();
    let dim = |name: &str| {
        columns
            .iter()
            .find(|c| c.name == name)
            .map_or(0, |c| c.shape)
    };
    let mut push = |(f, a): (Field, ArrayRef)| {
        fields.push(f);
        arrays.push(a);
    };
    push(f32_feature(OBS_FEATURE, &obs[r.clone()], dim(OBS_FEATURE)));
    push(f32_feature(
        ACTION_FEATURE,
        &action[r.clone()],
        dim(ACTION_FEATURE),
    ));
    if with_stages {
        let p: Vec<&[f32]> = points[r.clone()].iter().map(Vec::as_slice).collect();
        push(f32_feature(STAGE_POINTS, &p, dim(STAGE_POINTS)));
        fields.push(Field::new(STAGE_INDEX, DataType::Int64, true));
        arrays.push(Arc::new(Int64Array::from(stage_index[r.clone()].to_vec())));
        fields.push(Field::new(NEXT_SUCCESS, DataType::Boolean, true));
        arrays.push(Arc::new(BooleanArray::from(success[r.clone()].to_vec())));
    }
    fields.push(Field::new("timestamp", DataType::Float32, true));
    arrays.push(Arc::new(Float32Array::from(timestamp[r.clone()].to_vec())));
    for (name, v) in ["frame_index", "episode_index", "index", "task_index"]
        .into_iter()
        .zip(ints)
    {
        fields.push(Field::new(name, DataType::Int64, true));
        arrays.push(Arc::new(Int64Array::from(v[r.clone()].to_vec())));
    }
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays)
        .map_err(|e| err(path, format!("cannot assemble the frame table: {e}")))?;
    write_parquet(path, batch)
}
