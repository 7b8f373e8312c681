//! `import`: a LeRobotDataset v3.0 directory into foresight episodes.

use crate::arrays::{integers, read_columns, string_lists, strings, vectors};
use crate::{
    CODEBASE_VERSION, EPISODES_DIR, INFO_PATH, NEXT_SUCCESS, Result, SIDECAR_PATH, STAGE_INDEX,
    STAGE_POINTS, TASKS_PATH, err, events_from_columns, task_slug,
};
use foresight_common::{EPISODE_SCHEMA_VERSION, Episode, EpisodeSource, EpisodeStep};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// The columns every v3.0 data file has besides the features.
const INDEX_COLUMNS: [&str; 5] = [
    "timestamp",
    "frame_index",
    "episode_index",
    "index",
    "task_index",
];

#[derive(Debug, Clone)]
pub struct ImportOptions {
    /// Features concatenated, in this order, into each step's observation.
    pub obs_features: Vec<String>,
    /// The feature that becomes each step's action.
    pub action_feature: String,
    /// Stages per episode when the data has no stage column (default 1); when it has one, a
    /// value here must agree with it.
    pub num_stages: Option<u32>,
    /// Episode ids are `<prefix>-<episode_index, 6 digits>`; default `lerobot-<directory name>`
    /// (the directory name alone when it starts with `lerobot`).
    /// Ids recorded by [`crate::export`] (meta/foresight.json) win.
    pub id_prefix: Option<String>,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions {
            obs_features: vec!["observation.state".into()],
            action_feature: "action".into(),
            num_stages: None,
            id_prefix: None,
        }
    }
}

/// A feature of the dataset that is not in the imported episodes, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Skipped {
    pub name: String,
    pub dtype: String,
    pub shape: Vec<usize>,
    pub reason: String,
}

#[derive(Debug, Clone)]
pub struct Imported {
    /// In `episode_index` order.
    pub episodes: Vec<Episode>,
    pub fps: f32,
    pub robot_type: Option<String>,
    /// `(LeRobot task string, foresight task name)` in `task_index` order, used ones only.
    pub tasks: Vec<(String, String)>,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub num_stages: u32,
    /// The column stage events came from (`stage.points` or `next.success`); `None`: the
    /// episodes are unlabeled (an annotation file can label them, docs/labeling.md).
    pub stage_source: Option<String>,
    /// Every feature not imported, with the reason (image and video features among them).
    pub skipped: Vec<Skipped>,
}

/// `meta/foresight.json`: what foresight's episodes carry and LeRobot's format does not.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Sidecar {
    pub format: String,
    pub version: u32,
    /// LeRobot task string → foresight task name.
    pub tasks: BTreeMap<String, String>,
    pub episodes: Vec<SidecarEpisode>,
}

pub(crate) const SIDECAR_FORMAT: &str = "foresight.lerobot";
pub(crate) const SIDECAR_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SidecarEpisode {
    pub episode_index: u64,
    pub id: String,
    pub seed: u64,
    pub source: EpisodeSource,
}

#[derive(Debug, Clone)]
pub(crate) struct Feature {
    pub dtype: String,
    pub shape: Vec<usize>,
}

pub(crate) struct Info {
    pub fps: f32,
    pub robot_type: Option<String>,
    pub total_episodes: Option<u64>,
    pub total_frames: Option<u64>,
    pub data_path: String,
    pub features: BTreeMap<String, Feature>,
}

fn read_info(root: &Path) -> Result<Info> {
    let path = root.join(INFO_PATH);
    if !root.is_dir() {
        return Err(err(
            root,
            "no such directory; pass the root of a LeRobotDataset (the directory that holds \
             meta/ and data/)",
        ));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| {
        err(
            &path,
            format!(
                "cannot read ({e}); {} is not the root of a LeRobotDataset v3.0 (it must \
                 hold meta/info.json, meta/tasks.parquet, meta/episodes/ and data/)",
                root.display()
            ),
        )
    })?;
    let v: Value =
        serde_json::from_str(&text).map_err(|e| err(&path, format!("not valid JSON ({e})")))?;
    let field = |k: &str| v.get(k).filter(|x| !x.is_null());
    let version = field("codebase_version")
        .and_then(Value::as_str)
        .ok_or_else(|| {
            err(
                &path,
                "no `codebase_version`: not a LeRobotDataset info.json",
            )
        })?;
    if version != CODEBASE_VERSION {
        let fix = if version.starts_with("v2") {
            format!(
                "convert it to {CODEBASE_VERSION} first with lerobot's converter \
                 (`python -m lerobot.datasets.v30.convert_dataset_v21_to_v30 --repo-id=<id>`, \
                 lerobot >= 0.4)"
            )
        } else {
            format!("this build reads {CODEBASE_VERSION} only")
        };
        return Err(err(
            &path,
            format!("`codebase_version` is `{version}`, expected `{CODEBASE_VERSION}`; {fix}"),
        ));
    }
    let fps = field("fps")
        .and_then(Value::as_f64)
        .filter(|f| f.is_finite() && *f > 0.0)
        .ok_or_else(|| err(&path, "`fps` is missing or not a positive number"))?;
    let data_path = match field("data_path") {
        None => crate::DEFAULT_DATA_PATH.to_string(),
        Some(p) => p
            .as_str()
            .ok_or_else(|| err(&path, "`data_path` is not a string"))?
            .to_string(),
    };
    let feats = field("features")
        .and_then(Value::as_object)
        .ok_or_else(|| err(&path, "`features` is missing or not an object"))?;
    let mut features = BTreeMap::new();
    for (name, f) in feats {
        let dtype = f
            .get("dtype")
            .and_then(Value::as_str)
            .ok_or_else(|| err(&path, format!("feature `{name}` has no `dtype`")))?;
        let shape = f
            .get("shape")
            .and_then(Value::as_array)
            .and_then(|a| {
                a.iter()
                    .map(|x| x.as_u64().map(|n| n as usize))
                    .collect::<Option<Vec<_>>>()
            })
            .ok_or_else(|| {
                err(
                    &path,
                    format!("feature `{name}` has no `shape` list of non-negative integers"),
                )
            })?;
        features.insert(
            name.clone(),
            Feature {
                dtype: dtype.to_string(),
                shape,
            },
        );
    }
    Ok(Info {
        fps: fps as f32,
        robot_type: field("robot_type")
            .and_then(Value::as_str)
            .map(String::from),
        total_episodes: field("total_episodes").and_then(Value::as_u64),
        total_frames: field("total_frames").and_then(Value::as_u64),
        data_path,
        features,
    })
}

/// `data_path` with `{chunk_index:03d}` and `{file_index:03d}` (or without a width) filled in.
pub(crate) fn format_path(template: &str, chunk: u64, file: u64) -> String {
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let Some(close) = rest[open..].find('}') else {
            out.push_str(&rest[open..]);
            return out;
        };
        let spec = &rest[open + 1..open + close];
        let (key, width) = match spec.split_once(':') {
            Some((k, w)) => (
                k,
                w.trim_start_matches('0')
                    .trim_end_matches('d')
                    .parse()
                    .unwrap_or(0),
            ),
            None => (spec, 0usize),
        };
        match key {
            "chunk_index" => out.push_str(&format!("{chunk:0width$}")),
            "file_index" => out.push_str(&format!("{file:0width$}")),
            _ => out.push_str(&rest[open..open + close + 1]),
        }
        rest = &rest[open + close + 1..];
    }
    out.push_str(rest);
    out
}

fn parquet_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let chunks = std::fs::read_dir(dir).map_err(|e| {
        err(
            dir,
            format!(
                "cannot list ({e}); a v3.0 dataset keeps its episode metadata in \
                 meta/episodes/chunk-*/file-*.parquet"
            ),
        )
    })?;
    for c in chunks.flatten() {
        if !c.path().is_dir() {
            continue;
        }
        for f in std::fs::read_dir(c.path())
            .map_err(|e| err(c.path(), format!("cannot list ({e})")))?
            .flatten()
        {
            if f.path().extension().is_some_and(|x| x == "parquet") {
                files.push(f.path());
            }
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(err(
            dir,
            "no chunk-*/file-*.parquet episode metadata: the dataset is incomplete",
        ));
    }
    Ok(files)
}

fn read_tasks(root: &Path) -> Result<HashMap<i64, String>> {
    let path = root.join(TASKS_PATH);
    if !path.is_file() {
        return Err(err(
            &path,
            "missing: a v3.0 dataset names its tasks in meta/tasks.parquet (older versions \
             used meta/tasks.jsonl: convert the dataset to v3.0)",
        ));
    }
    let (_, cols) = read_columns(&path, &["task_index", "task", "__index_level_0__"])?;
    let index = cols
        .get("task_index")
        .ok_or_else(|| err(&path, "no `task_index` column"))?;
    // pandas writes the DataFrame's index (the task strings) as `__index_level_0__`.
    let text = cols
        .get("task")
        .or_else(|| cols.get("__index_level_0__"))
        .ok_or_else(|| {
            err(
                &path,
                "no task strings (neither a `task` column nor the pandas index \
                 `__index_level_0__`)",
            )
        })?;
    let index = integers(&path, "task_index", index)?;
    let text = strings(&path, "task", text)?;
    Ok(index.into_iter().zip(text).collect())
}

struct EpisodeMeta {
    index: i64,
    length: usize,
    tasks: Vec<String>,
    data_file: (u64, u64),
    meta_file: PathBuf,
}

fn read_episode_meta(root: &Path) -> Result<Vec<EpisodeMeta>> {
    let mut out = Vec::new();
    for path in parquet_files(&root.join(EPISODES_DIR))? {
        let names = [
            "episode_index",
            "length",
            "tasks",
            "data/chunk_index",
            "data/file_index",
        ];
        let (_, cols) = read_columns(&path, &names)?;
        let col = |n: &str| {
            cols.get(n)
                .ok_or_else(|| err(&path, format!("no `{n}` column: not v3.0 episode metadata")))
        };
        let index = integers(&path, "episode_index", col("episode_index")?)?;
        let length = integers(&path, "length", col("length")?)?;
        let chunk = integers(&path, "data/chunk_index", col("data/chunk_index")?)?;
        let file = integers(&path, "data/file_index", col("data/file_index")?)?;
        let tasks = match cols.get("tasks") {
            Some(a) => string_lists(&path, "tasks", a)?,
            None => vec![Vec::new(); index.len()],
        };
        for i in 0..index.len() {
            if length[i] < 1 || chunk[i] < 0 || file[i] < 0 {
                return Err(err(
                    &path,
                    format!(
                        "episode {} has length {}, data chunk {} file {}: an episode needs \
                         at least one frame and non-negative file indices",
                        index[i], length[i], chunk[i], file[i]
                    ),
                ));
            }
            out.push(EpisodeMeta {
                index: index[i],
                length: length[i] as usize,
                tasks: tasks[i].clone(),
                data_file: (chunk[i] as u64, file[i] as u64),
                meta_file: path.clone(),
            });
        }
    }
    out.sort_by_key(|e| e.index);
    for w in out.windows(2) {
        if w[0].index == w[1].index {
            return Err(err(
                &w[1].meta_file,
                format!("episode {} is listed twice in meta/episodes", w[0].index),
            ));
        }
    }
    Ok(out)
}

/// The frames of one episode, as read.
#[derive(Default)]
struct Frames {
    rows: Vec<Frame>,
    file: PathBuf,
}

struct Frame {
    frame_index: i64,
    task_index: i64,
    obs: Vec<f32>,
    action: Vec<f32>,
    points: Vec<f32>,
    stage: Option<i64>,
}

/// How stage events come out of the data.
#[derive(Clone)]
enum StageSource {
    None,
    Points { column: String, num_stages: usize },
}

fn numeric(dtype: &str) -> bool {
    matches!(
        dtype,
        "float32"
            | "float64"
            | "float16"
            | "int8"
            | "int16"
            | "int32"
            | "int64"
            | "uint8"
            | "uint16"
            | "uint32"
            | "uint64"
            | "bool"
    )
}

fn vector_feature(info_path: &Path, info: &Info, name: &str, what: &str) -> Result<usize> {
    let Some(f) = info.features.get(name) else {
        let candidates: Vec<&str> = info
            .features
            .iter()
            .filter(|(n, f)| {
                numeric(&f.dtype) && f.shape.len() == 1 && !INDEX_COLUMNS.contains(&n.as_str())
            })
            .map(|(n, _)| n.as_str())
            .collect();
        return Err(err(
            info_path,
            format!(
                "no feature `{name}` for the {what}; the numeric vector features are \
                 {candidates:?} (choose with {})",
                if what == "action" {
                    "--action"
                } else {
                    "--obs"
                }
            ),
        ));
    };
    if !numeric(&f.dtype) || f.shape.len() != 1 {
        return Err(err(
            info_path,
            format!(
                "feature `{name}` ({}, shape {:?}) cannot be the {what}: it must be a numeric \
                 vector (shape [n])",
                f.dtype, f.shape
            ),
        ));
    }
    Ok(f.shape[0])
}

/// Reads the dataset at `root`. Never panics on bad input: a missing or wrong file, a wrong
/// `codebase_version`, ragged vectors, NaN or infinite values, a truncated parquet file or
/// metadata that disagrees with the data is an [`crate::Error`] naming the file, the field and the fix.
pub fn import(root: &Path, opts: &ImportOptions) -> Result<Imported> {
    let info = read_info(root)?;
    let info_path = root.join(INFO_PATH);
    let mut obs_dim = 0;
    for name in &opts.obs_features {
        obs_dim += vector_feature(&info_path, &info, name, "observation")?;
    }
    let action_dim = vector_feature(&info_path, &info, &opts.action_feature, "action")?;

    let stage_source = if let Some(f) = info.features.get(STAGE_POINTS) {
        vector_feature(&info_path, &info, STAGE_POINTS, "stage points")?;
        StageSource::Points {
            column: STAGE_POINTS.into(),
            num_stages: f.shape[0],
        }
    } else if info.features.contains_key(NEXT_SUCCESS) {
        let n = vector_feature(&info_path, &info, NEXT_SUCCESS, "success flag")?;
        if n != 1 {
            return Err(err(
                &info_path,
                format!("feature `{NEXT_SUCCESS}` has shape [{n}], expected [1]"),
            ));
        }
        StageSource::Points {
            column: NEXT_SUCCESS.into(),
            num_stages: 1,
        }
    } else {
        StageSource::None
    };
    let has_stage_index = info.features.contains_key(STAGE_INDEX);
    if has_stage_index {
        let n = vector_feature(&info_path, &info, STAGE_INDEX, "stage index")?;
        if n != 1 {
            return Err(err(
                &info_path,
                format!("feature `{STAGE_INDEX}` has shape [{n}], expected [1]"),
            ));
        }
    }
    let num_stages = match (&stage_source, opts.num_stages) {
        (StageSource::Points { num_stages, column }, Some(n)) if *num_stages != n as usize => {
            return Err(err(
                &info_path,
                format!(
                    "--num-stages {n} disagrees with the data: feature `{column}` has \
                     {num_stages} stages; leave --num-stages out"
                ),
            ));
        }
        (StageSource::Points { num_stages, .. }, _) => *num_stages as u32,
        (StageSource::None, n) => n.unwrap_or(1),
    };
    if num_stages == 0 {
        return Err(err(&info_path, "an episode needs at least one stage"));
    }

    let mut skipped = Vec::new();
    for (name, f) in &info.features {
        let used = opts.obs_features.contains(name)
            || *name == opts.action_feature
            || INDEX_COLUMNS.contains(&name.as_str())
            || name == STAGE_INDEX
            || matches!(&stage_source, StageSource::Points { column, .. } if column == name);
        if used {
            continue;
        }
        let reason = match f.dtype.as_str() {
            "image" | "video" => format!(
                "{} feature: camera frames are not imported (foresight episodes hold state \
                 and action vectors)",
                f.dtype
            ),
            d if numeric(d) && f.shape.len() == 1 => format!(
                "not selected: append it to the observation with --obs {},{name}",
                opts.obs_features.join(",")
            ),
            _ => "not a numeric vector".to_string(),
        };
        skipped.push(Skipped {
            name: name.clone(),
            dtype: f.dtype.clone(),
            shape: f.shape.clone(),
            reason,
        });
    }

    let tasks = read_tasks(root)?;
    let metas = read_episode_meta(root)?;
    if let Some(n) = info.total_episodes
        && n as usize != metas.len()
    {
        return Err(err(
            &info_path,
            format!(
                "`total_episodes` is {n} but meta/episodes lists {} episodes: the dataset is \
                 incomplete or its metadata is stale",
                metas.len()
            ),
        ));
    }
    let sidecar = read_sidecar(root)?;
    let side_eps: HashMap<u64, &SidecarEpisode> = sidecar
        .iter()
        .flat_map(|s| &s.episodes)
        .map(|e| (e.episode_index, e))
        .collect();

    // Every data file the episodes name, read once.
    let mut data_files: Vec<(u64, u64)> = metas.iter().map(|m| m.data_file).collect();
    data_files.sort();
    data_files.dedup();
    let mut wanted: Vec<&str> = vec!["episode_index", "frame_index", "task_index"];
    wanted.extend(opts.obs_features.iter().map(String::as_str));
    wanted.push(&opts.action_feature);
    if let StageSource::Points { column, .. } = &stage_source {
        wanted.push(column);
    }
    if has_stage_index {
        wanted.push(STAGE_INDEX);
    }
    let known: HashMap<i64, usize> = metas.iter().map(|m| (m.index, m.length)).collect();
    let mut frames: HashMap<i64, Frames> = HashMap::new();
    let mut total_rows = 0usize;
    for (chunk, file) in data_files {
        let path = root.join(format_path(&info.data_path, chunk, file));
        let (rows, cols) = read_columns(&path, &wanted)?;
        total_rows += rows;
        let col = |n: &str| {
            cols.get(n).ok_or_else(|| {
                err(
                    &path,
                    format!(
                        "no column `{n}`, which meta/info.json lists as a feature: the file \
                         does not belong to this dataset or was written by another version"
                    ),
                )
            })
        };
        let ep_index = integers(&path, "episode_index", col("episode_index")?)?;
        let frame_index = integers(&path, "frame_index", col("frame_index")?)?;
        let task_index = integers(&path, "task_index", col("task_index")?)?;
        let finite = |name: &str, rows: Vec<Vec<f64>>| -> Result<Vec<Vec<f32>>> {
            rows.into_iter()
                .enumerate()
                .map(|(r, v)| {
                    if let Some(x) = v.iter().find(|x| !x.is_finite()) {
                        return Err(err(
                            &path,
                            format!(
                                "column `{name}` is {x} at row {r} (episode {}, frame {}): \
                                 foresight episodes must be finite; clean the value or drop \
                                 the episode",
                                ep_index[r], frame_index[r]
                            ),
                        ));
                    }
                    Ok(v.into_iter().map(|x| x as f32).collect())
                })
                .collect()
        };
        let mut obs: Vec<Vec<f32>> = vec![Vec::with_capacity(obs_dim); rows];
        for name in &opts.obs_features {
            let dim = info.features[name].shape[0];
            let part = finite(name, vectors(&path, name, col(name)?, dim)?)?;
            for (o, p) in obs.iter_mut().zip(part) {
                o.extend(p);
            }
        }
        let action = finite(
            &opts.action_feature,
            vectors(
                &path,
                &opts.action_feature,
                col(&opts.action_feature)?,
                action_dim,
            )?,
        )?;
        let points: Vec<Vec<f32>> = match &stage_source {
            StageSource::Points { column, num_stages } => {
                let v = finite(column, vectors(&path, column, col(column)?, *num_stages)?)?;
                if let Some((r, x)) = v.iter().enumerate().find_map(|(r, p)| {
                    p.iter()
                        .find(|&&x| x != 0.0 && x != 0.5 && x != 1.0)
                        .map(|&x| (r, x))
                }) {
                    return Err(err(
                        &path,
                        format!(
                            "column `{column}` is {x} at row {r} (episode {}, frame {}); stage \
                             points are 0, 0.5 (partial) or 1 (completed)",
                            ep_index[r], frame_index[r]
                        ),
                    ));
                }
                v
            }
            StageSource::None => vec![vec![0.0; num_stages as usize]; rows],
        };
        let stage_idx: Vec<Option<i64>> = if has_stage_index {
            let v = integers(&path, STAGE_INDEX, col(STAGE_INDEX)?)?;
            if let Some((r, s)) = v
                .iter()
                .enumerate()
                .find(|&(_, &s)| s < -1 || s >= num_stages as i64)
            {
                return Err(err(
                    &path,
                    format!(
                        "column `{STAGE_INDEX}` is {s} at row {r} (episode {}, frame {}), \
                         outside the {num_stages} stages (0-based; -1 marks an episode \
                         without stage information)",
                        ep_index[r], frame_index[r]
                    ),
                ));
            }
            v.into_iter().map(Some).collect()
        } else {
            vec![None; rows]
        };
        for (r, ((o, a), (p, s))) in obs
            .into_iter()
            .zip(action)
            .zip(points.into_iter().zip(stage_idx))
            .enumerate()
        {
            let e = ep_index[r];
            if !known.contains_key(&e) {
                return Err(err(
                    &path,
                    format!(
                        "row {r} belongs to episode {e}, which meta/episodes does not list: \
                         the metadata is stale"
                    ),
                ));
            }
            let f = frames.entry(e).or_default();
            if f.file.as_os_str().is_empty() {
                f.file = path.clone();
            }
            f.rows.push(Frame {
                frame_index: frame_index[r],
                task_index: task_index[r],
                obs: o,
                action: a,
                points: p,
                stage: s,
            });
        }
    }
    if let Some(n) = info.total_frames
        && n as usize != total_rows
    {
        return Err(err(
            &info_path,
            format!(
                "`total_frames` is {n} but the data files hold {total_rows} frames: the \
                 dataset is incomplete or its metadata is stale"
            ),
        ));
    }

    let dir_name = root
        .canonicalize()
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_else(|| "dataset".into());
    let prefix = opts.id_prefix.clone().unwrap_or_else(|| {
        let name = task_slug(&dir_name).replace('_', "-");
        if name.starts_with("lerobot") {
            name
        } else {
            format!("lerobot-{name}")
        }
    });
    let mut used_tasks: BTreeMap<i64, (String, String)> = BTreeMap::new();
    let mut slugs: HashMap<String, i64> = HashMap::new();
    let mut episodes = Vec::with_capacity(metas.len());
    for m in &metas {
        let mut f = frames.remove(&m.index).unwrap_or_default();
        let where_ = if f.file.as_os_str().is_empty() {
            root.join(format_path(&info.data_path, m.data_file.0, m.data_file.1))
        } else {
            f.file.clone()
        };
        f.rows.sort_by_key(|r| r.frame_index);
        if f.rows.len() != m.length {
            return Err(err(
                &where_,
                format!(
                    "episode {} has {} frames here but {} gives it length {}: the data file \
                     is incomplete or the metadata is stale",
                    m.index,
                    f.rows.len(),
                    m.meta_file.display(),
                    m.length
                ),
            ));
        }
        if let Some((i, r)) = f
            .rows
            .iter()
            .enumerate()
            .find(|(i, r)| r.frame_index != *i as i64)
        {
            return Err(err(
                &where_,
                format!(
                    "episode {}: frame_index {} where {i} was expected; frames must be \
                     numbered 0..{} without gaps or repeats",
                    m.index, r.frame_index, m.length
                ),
            ));
        }
        let mut task_ids: Vec<i64> = f.rows.iter().map(|r| r.task_index).collect();
        task_ids.sort();
        task_ids.dedup();
        if task_ids.len() != 1 {
            let names: Vec<String> = task_ids
                .iter()
                .map(|t| tasks.get(t).cloned().unwrap_or_else(|| format!("#{t}")))
                .collect();
            return Err(err(
                &where_,
                format!(
                    "episode {} has frames of {} tasks ({names:?}); a foresight episode has \
                     one task: split the episode where its task changes",
                    m.index,
                    task_ids.len()
                ),
            ));
        }
        let ti = task_ids[0];
        let text = tasks.get(&ti).cloned().ok_or_else(|| {
            err(
                root.join(TASKS_PATH),
                format!(
                    "episode {} uses task_index {ti}, which meta/tasks.parquet does not list",
                    m.index
                ),
            )
        })?;
        if !m.tasks.is_empty() && !m.tasks.contains(&text) {
            return Err(err(
                &m.meta_file,
                format!(
                    "episode {} lists tasks {:?} but its frames are of task `{text}`",
                    m.index, m.tasks
                ),
            ));
        }
        let name = match sidecar.as_ref().and_then(|s| s.tasks.get(&text)) {
            Some(n) => n.clone(),
            None => {
                let mut n = task_slug(&text);
                if slugs.get(&n).is_some_and(|&other| other != ti) {
                    n = format!("{n}_{ti}");
                }
                n
            }
        };
        slugs.insert(name.clone(), ti);
        used_tasks.insert(ti, (text.clone(), name.clone()));
        let side = side_eps.get(&(m.index as u64));
        let points: Vec<Vec<f32>> = f.rows.iter().map(|r| r.points.clone()).collect();
        let stage_index: Option<Vec<i64>> = f.rows.iter().map(|r| r.stage).collect();
        let unlabeled = match &stage_index {
            Some(idx) if idx.contains(&-1) => {
                if idx.iter().any(|&s| s != -1) {
                    return Err(err(
                        &where_,
                        format!(
                            "episode {}: column `{STAGE_INDEX}` is -1 (no stage information) \
                             on some frames only; use -1 on every frame of an unlabeled \
                             episode or on none",
                            m.index
                        ),
                    ));
                }
                true
            }
            _ => matches!(stage_source, StageSource::None) && stage_index.is_none(),
        };
        let stage_events = if unlabeled {
            Vec::new()
        } else {
            let idx: Option<Vec<u32>> =
                stage_index.map(|v| v.into_iter().map(|s| s as u32).collect());
            events_from_columns(&points, idx.as_deref())
        };
        episodes.push(Episode {
            schema_version: EPISODE_SCHEMA_VERSION,
            id: side.map_or_else(|| format!("{prefix}-{:06}", m.index), |s| s.id.clone()),
            task: name,
            instruction: text,
            seed: side.map_or(m.index as u64, |s| s.seed),
            source: side.map_or(EpisodeSource::Expert, |s| s.source.clone()),
            control_hz: info.fps,
            num_stages,
            steps: f
                .rows
                .into_iter()
                .map(|r| EpisodeStep {
                    obs: r.obs,
                    action: r.action,
                    privileged: Vec::new(),
                })
                .collect(),
            stage_events,
            decisions: Vec::new(),
            labels: None,
        });
    }
    Ok(Imported {
        episodes,
        fps: info.fps,
        robot_type: info.robot_type,
        tasks: used_tasks.into_values().collect(),
        obs_dim,
        action_dim,
        num_stages,
        stage_source: match stage_source {
            StageSource::Points { column, .. } => Some(column),
            StageSource::None if has_stage_index => Some(STAGE_INDEX.into()),
            StageSource::None => None,
        },
        skipped,
    })
}

fn read_sidecar(root: &Path) -> Result<Option<Sidecar>> {
    let path = root.join(SIDECAR_PATH);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(err(&path, format!("cannot read ({e})"))),
    };
    let s: Sidecar = serde_json::from_str(&text).map_err(|e| {
        err(
            &path,
            format!("not a valid foresight sidecar ({e}); delete it to import without it"),
        )
    })?;
    if s.format != SIDECAR_FORMAT || s.version != SIDECAR_VERSION {
        return Err(err(
            &path,
            format!(
                "format `{}` version {}, expected `{SIDECAR_FORMAT}` version \
                 {SIDECAR_VERSION}; delete it to import without it",
                s.format, s.version
            ),
        ));
    }
    Ok(Some(s))
}

#[cfg(test)]
mod tests {
    use super::format_path;

    #[test]
    fn data_path_template() {
        assert_eq!(
            format_path(crate::DEFAULT_DATA_PATH, 2, 17),
            "data/chunk-002/file-017.parquet"
        );
        assert_eq!(
            format_path("d/{chunk_index}/{file_index}.p", 3, 4),
            "d/3/4.p"
        );
    }
}
