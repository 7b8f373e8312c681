//! Episode MCAP files (layout documented in docs/episode-format.md).
//!
//! One episode per file. Every channel uses a JSON Schema (`jsonschema`) with JSON messages, so
//! Foxglove and the official `mcap` readers decode it without our code:
//!
//! | topic | messages | log_time |
//! |---|---|---|
//! | `/foresight/meta` | one: id, task, instruction, seed, source, ... | 0 |
//! | `/foresight/step` | one per control step: step, obs, action, privileged | step / control_hz |
//! | `/foresight/stage_event` | one per stage event | its step's time |
//! | `/foresight/decision` | one per best-of-K decision | its step's time |
//! | `/foresight/labels` | zero or one: stage_of_step, y, source | 0 |
//! | `/foresight/scene` | `foxglove.SceneUpdate` per step with the simulator's privileged layout | step / control_hz |
//! | `/foresight/tf` | `foxglove.FrameTransforms` per such step: world -> base, gripper_left, gripper_right | step / control_hz |
//!
//! The last two ([`crate::foxglove_scene`]) give Foxglove's 3D panel the objects and grippers;
//! an episode whose privileged vectors have another length (an imported dataset, a remote
//! robot) has neither channel. [`decode_episode`] skips them: they are derived from the steps.
//!
//! Files are written to `<name>.partial` and renamed when complete, so a crash never leaves a
//! file that looks complete; a file without its footer is reported as
//! [`EpisodeFileError::Incomplete`], any other damage as [`EpisodeFileError::Corrupt`] with the
//! byte offset of the offending record.

use crate::episode::{ChunkDecision, Episode, EpisodeSource, EpisodeStep, StageEvent, StageLabels};
use crate::foxglove_scene;
use mcap::records::Record;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

pub const TOPIC_META: &str = "/foresight/meta";
pub const TOPIC_STEP: &str = "/foresight/step";
pub const TOPIC_STAGE_EVENT: &str = "/foresight/stage_event";
pub const TOPIC_DECISION: &str = "/foresight/decision";
pub const TOPIC_LABELS: &str = "/foresight/labels";
/// Foxglove 3D scene (`foxglove.SceneUpdate`), derived from `privileged`; not read back.
pub const TOPIC_SCENE: &str = "/foresight/scene";
/// Foxglove transforms (`foxglove.FrameTransforms`), derived from `privileged`; not read back.
pub const TOPIC_TF: &str = "/foresight/tf";
/// MCAP profile string of episode files.
pub const PROFILE: &str = "foresight.episode.v1";
/// Suffix of files being written.
pub const PARTIAL_SUFFIX: &str = ".partial";

const SCHEMA_META: &str = r#"{"title":"foresight.EpisodeMeta","type":"object","properties":{"schema_version":{"type":"integer"},"id":{"type":"string"},"task":{"type":"string"},"instruction":{"type":"string"},"seed":{"type":"integer"},"source":{"type":"object","properties":{"kind":{"type":"string","enum":["expert","autonomous","policy"]},"failure_mode":{"type":["string","null"]},"actor_id":{"type":"string"},"policy_version":{"type":"integer"},"k":{"type":"integer"}},"required":["kind"]},"control_hz":{"type":"number"},"num_stages":{"type":"integer"},"num_steps":{"type":"integer"},"num_stage_events":{"type":"integer"},"num_decisions":{"type":"integer"},"has_labels":{"type":"boolean"}},"required":["schema_version","id","task","instruction","seed","source","control_hz","num_stages","num_steps","num_stage_events","num_decisions","has_labels"]}"#;
const SCHEMA_STEP: &str = r#"{"title":"foresight.Step","type":"object","properties":{"step":{"type":"integer"},"obs":{"type":"array","items":{"type":"number"}},"action":{"type":"array","items":{"type":"number"}},"privileged":{"type":"array","items":{"type":"number"}}},"required":["step","obs","action","privileged"]}"#;
const SCHEMA_EVENT: &str = r#"{"title":"foresight.StageEvent","type":"object","properties":{"step":{"type":"integer"},"stage":{"type":"integer"},"kind":{"type":"string","enum":["entered","partial","completed","failed"]}},"required":["step","stage","kind"]}"#;
const SCHEMA_DECISION: &str = r#"{"title":"foresight.ChunkDecision","type":"object","properties":{"step":{"type":"integer"},"chosen":{"type":"integer"},"scores":{"type":"array","items":{"type":"number"}}},"required":["step","chosen","scores"]}"#;
const SCHEMA_LABELS: &str = r#"{"title":"foresight.StageLabels","type":"object","properties":{"stage_of_step":{"type":"array","items":{"type":"integer"}},"y":{"type":"array","items":{"type":"number"}},"source":{"type":"string"}},"required":["stage_of_step","y","source"]}"#;

#[derive(Serialize, Deserialize)]
struct Meta {
    schema_version: u32,
    id: String,
    task: String,
    instruction: String,
    seed: u64,
    source: EpisodeSource,
    control_hz: f32,
    num_stages: u32,
    num_steps: u64,
    num_stage_events: u64,
    num_decisions: u64,
    has_labels: bool,
}

#[derive(Serialize, Deserialize)]
struct StepMsg<'a> {
    step: u32,
    obs: Cow<'a, [f32]>,
    action: Cow<'a, [f32]>,
    privileged: Cow<'a, [f32]>,
}

/// Why an episode file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeFileError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP file (bad magic at byte offset 0)")]
    NotMcap { path: PathBuf },
    #[error(
        "{path}: incomplete MCAP file without footer (half-written, e.g. by a crash): {len} bytes, data ends mid-record at byte offset {offset}"
    )]
    Incomplete {
        path: PathBuf,
        len: u64,
        offset: u64,
    },
    #[error("{path}: corrupt MCAP file at byte offset {offset}: {msg}")]
    Corrupt {
        path: PathBuf,
        offset: u64,
        msg: String,
    },
    #[error("{path}: not a valid episode: {msg}")]
    Invalid { path: PathBuf, msg: String },
}

impl EpisodeFileError {
    /// The byte offset the error refers to, where there is one.
    pub fn offset(&self) -> Option<u64> {
        match self {
            EpisodeFileError::Incomplete { offset, .. }
            | EpisodeFileError::Corrupt { offset, .. } => Some(*offset),
            EpisodeFileError::NotMcap { .. } => Some(0),
            _ => None,
        }
    }
}

fn step_time_ns(step: u32, hz: f32) -> u64 {
    if hz > 0.0 {
        (step as f64 * 1e9 / hz as f64).round() as u64
    } else {
        step as u64
    }
}

/// Serialize an episode to MCAP bytes (zstd-compressed chunks).
pub fn encode_episode(ep: &Episode) -> anyhow::Result<Vec<u8>> {
    let mut buf = std::io::Cursor::new(Vec::new());
    {
        let opts = mcap::WriteOptions::new()
            .profile(PROFILE)
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(1 << 20));
        let mut w = opts.create(&mut buf)?;
        let none = BTreeMap::new();
        let chan = |w: &mut mcap::Writer<_>, name: &str, schema: &str, topic: &str| {
            let sid = w.add_schema(name, "jsonschema", schema.as_bytes())?;
            w.add_channel(sid, topic, "json", &none)
        };
        let c_meta = chan(&mut w, "foresight.EpisodeMeta", SCHEMA_META, TOPIC_META)?;
        let c_step = chan(&mut w, "foresight.Step", SCHEMA_STEP, TOPIC_STEP)?;
        let c_ev = chan(
            &mut w,
            "foresight.StageEvent",
            SCHEMA_EVENT,
            TOPIC_STAGE_EVENT,
        )?;
        let c_dec = chan(
            &mut w,
            "foresight.ChunkDecision",
            SCHEMA_DECISION,
            TOPIC_DECISION,
        )?;
        let c_lab = chan(&mut w, "foresight.StageLabels", SCHEMA_LABELS, TOPIC_LABELS)?;
        let c_3d = if ep
            .steps
            .iter()
            .any(|s| foxglove_scene::has_sim_layout(&s.privileged))
        {
            Some((
                chan(
                    &mut w,
                    foxglove_scene::SCENE_SCHEMA_NAME,
                    foxglove_scene::SCENE_UPDATE_SCHEMA.as_str(),
                    TOPIC_SCENE,
                )?,
                chan(
                    &mut w,
                    foxglove_scene::TF_SCHEMA_NAME,
                    foxglove_scene::FRAME_TRANSFORMS_SCHEMA.as_str(),
                    TOPIC_TF,
                )?,
            ))
        } else {
            None
        };
        let mut seq = 0u32;
        let mut put = |w: &mut mcap::Writer<_>, ch: u16, t: u64, data: &[u8]| {
            seq += 1;
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: seq,
                    log_time: t,
                    publish_time: t,
                },
                data,
            )
        };
        let meta = Meta {
            schema_version: ep.schema_version,
            id: ep.id.clone(),
            task: ep.task.clone(),
            instruction: ep.instruction.clone(),
            seed: ep.seed,
            source: ep.source.clone(),
            control_hz: ep.control_hz,
            num_stages: ep.num_stages,
            num_steps: ep.steps.len() as u64,
            num_stage_events: ep.stage_events.len() as u64,
            num_decisions: ep.decisions.len() as u64,
            has_labels: ep.labels.is_some(),
        };
        // every message is serialized into one reused buffer
        let mut msg: Vec<u8> = Vec::with_capacity(4096);
        fn json<'b>(msg: &'b mut Vec<u8>, v: &impl Serialize) -> serde_json::Result<&'b [u8]> {
            msg.clear();
            serde_json::to_writer(&mut *msg, v)?;
            Ok(msg)
        }
        put(&mut w, c_meta, 0, json(&mut msg, &meta)?)?;
        if let Some(l) = &ep.labels {
            put(&mut w, c_lab, 0, json(&mut msg, l)?)?;
        }
        // messages in log-time order: events and decisions after the step they belong to
        let (mut ie, mut id) = (0, 0);
        for (i, s) in ep.steps.iter().enumerate() {
            let i = i as u32;
            let t = step_time_ns(i, ep.control_hz);
            let m = StepMsg {
                step: i,
                obs: Cow::Borrowed(&s.obs),
                action: Cow::Borrowed(&s.action),
                privileged: Cow::Borrowed(&s.privileged),
            };
            put(&mut w, c_step, t, json(&mut msg, &m)?)?;
            if let Some((c_scene, c_tf)) = c_3d {
                msg.clear();
                if foxglove_scene::write_scene_update(&mut msg, &s.privileged, t)? {
                    put(&mut w, c_scene, t, &msg)?;
                    msg.clear();
                    foxglove_scene::write_frame_transforms(&mut msg, &s.privileged, t)?;
                    put(&mut w, c_tf, t, &msg)?;
                }
            }
            while ie < ep.stage_events.len() && ep.stage_events[ie].step <= i {
                let e = &ep.stage_events[ie];
                put(
                    &mut w,
                    c_ev,
                    step_time_ns(e.step, ep.control_hz),
                    json(&mut msg, e)?,
                )?;
                ie += 1;
            }
            while id < ep.decisions.len() && ep.decisions[id].step <= i {
                let d = &ep.decisions[id];
                put(
                    &mut w,
                    c_dec,
                    step_time_ns(d.step, ep.control_hz),
                    json(&mut msg, d)?,
                )?;
                id += 1;
            }
        }
        for e in &ep.stage_events[ie..] {
            put(
                &mut w,
                c_ev,
                step_time_ns(e.step, ep.control_hz),
                json(&mut msg, e)?,
            )?;
        }
        for d in &ep.decisions[id..] {
            put(
                &mut w,
                c_dec,
                step_time_ns(d.step, ep.control_hz),
                json(&mut msg, d)?,
            )?;
        }
        w.finish()?;
    }
    Ok(buf.into_inner())
}

/// Write an episode to `path` atomically and durably: the bytes go to `path.partial`, are
/// synced, the file is renamed into place, and its directory is synced so that the rename
/// survives a power loss.
pub fn write_episode(path: impl AsRef<Path>, ep: &Episode) -> anyhow::Result<()> {
    let path = path.as_ref();
    let bytes = encode_episode(ep)?;
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(PARTIAL_SUFFIX);
    let tmp = PathBuf::from(tmp);
    if let Some(dir) = path.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir)?;
    }
    let f = std::fs::File::create(&tmp)
        .map_err(|e| anyhow::anyhow!("{}: cannot create: {e}", tmp.display()))?;
    let mut bw = BufWriter::new(f);
    bw.write_all(&bytes)?;
    let f = bw.into_inner().map_err(|e| e.into_error())?;
    f.sync_all()?;
    drop(f);
    std::fs::rename(&tmp, path)
        .map_err(|e| anyhow::anyhow!("{}: cannot rename into place: {e}", path.display()))?;
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    crate::durable::sync_dir(dir)
        .map_err(|e| anyhow::anyhow!("{}: cannot sync the directory: {e}", dir.display()))?;
    Ok(())
}

/// Read one episode file.
pub fn read_episode(path: impl AsRef<Path>) -> Result<Episode, EpisodeFileError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| EpisodeFileError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode_episode(path, &bytes)
}

/// Decode MCAP bytes; `path` only names the file in errors.
pub fn decode_episode(path: &Path, b: &[u8]) -> Result<Episode, EpisodeFileError> {
    let p = || path.to_path_buf();
    let corrupt = |offset: usize, msg: String| EpisodeFileError::Corrupt {
        path: p(),
        offset: offset as u64,
        msg,
    };
    let magic = mcap::MAGIC;
    if b.len() < magic.len() || &b[..magic.len()] != magic {
        return Err(EpisodeFileError::NotMcap { path: p() });
    }
    let complete = b.len() >= 2 * magic.len() && &b[b.len() - magic.len()..] == magic;
    let end = if complete {
        b.len() - magic.len()
    } else {
        b.len()
    };
    let mut channels: BTreeMap<u16, String> = BTreeMap::new();
    let mut msgs: Vec<(usize, u16, Vec<u8>)> = Vec::new();
    let mut pos = magic.len();
    let mut footer = false;
    let mut handle = |rec: Record<'_>, at: usize, msgs: &mut Vec<(usize, u16, Vec<u8>)>| match rec {
        Record::Channel(c) => {
            channels.insert(c.id, c.topic);
        }
        Record::Message { header, data } => {
            // the derived 3D topics are not part of the episode: skip them unparsed
            let derived = channels
                .get(&header.channel_id)
                .is_some_and(|t| t == TOPIC_SCENE || t == TOPIC_TF);
            if !derived {
                msgs.push((at, header.channel_id, data.into_owned()))
            }
        }
        _ => {}
    };
    while pos < end {
        if footer {
            if complete {
                return Err(corrupt(pos, "data after the footer record".into()));
            }
            // the end magic was cut short
            return Err(EpisodeFileError::Incomplete {
                path: p(),
                len: b.len() as u64,
                offset: pos as u64,
            });
        }
        if end - pos < 9 {
            if complete {
                return Err(corrupt(pos, "record header cut short".into()));
            }
            return Err(EpisodeFileError::Incomplete {
                path: p(),
                len: b.len() as u64,
                offset: pos as u64,
            });
        }
        let op = b[pos];
        let len = u64::from_le_bytes(b[pos + 1..pos + 9].try_into().expect("8 bytes"));
        let body_start = pos + 9;
        if len > (end - body_start) as u64 {
            if complete {
                return Err(corrupt(
                    pos,
                    format!("record length {len} runs past the end of the file"),
                ));
            }
            return Err(EpisodeFileError::Incomplete {
                path: p(),
                len: b.len() as u64,
                offset: pos as u64,
            });
        }
        let body = &b[body_start..body_start + len as usize];
        let rec = mcap::read::parse_record(op, body)
            .map_err(|e| corrupt(pos, format!("record opcode {op:#04x}: {e}")))?;
        match rec {
            Record::Chunk { header, data } => {
                // a damaged size field must not make the decompressor allocate without bound
                let limit = (data.len() as u64)
                    .saturating_mul(1024)
                    .clamp(1 << 16, 1 << 30);
                if header.uncompressed_size > limit {
                    return Err(corrupt(
                        pos,
                        format!(
                            "chunk claims {} uncompressed bytes from {} compressed",
                            header.uncompressed_size,
                            data.len()
                        ),
                    ));
                }
                let inner = chunk_records(&b[pos..body_start + len as usize])
                    .map_err(|e| corrupt(pos, format!("inside chunk: {e}")))?;
                for (op, body) in inner {
                    let r = mcap::read::parse_record(op, &body).map_err(|e| {
                        corrupt(pos, format!("inside chunk, opcode {op:#04x}: {e}"))
                    })?;
                    handle(r, pos, &mut msgs);
                }
            }
            Record::Footer(_) => footer = true,
            other => handle(other, pos, &mut msgs),
        }
        pos = body_start + len as usize;
    }
    if !complete || !footer {
        return Err(EpisodeFileError::Incomplete {
            path: p(),
            len: b.len() as u64,
            offset: pos as u64,
        });
    }
    // assemble
    let invalid = |msg: String| EpisodeFileError::Invalid { path: p(), msg };
    let mut meta: Option<Meta> = None;
    let mut steps: Vec<EpisodeStep> = Vec::new();
    let mut events: Vec<StageEvent> = Vec::new();
    let mut decisions: Vec<ChunkDecision> = Vec::new();
    let mut labels: Option<StageLabels> = None;
    for (at, ch, data) in msgs {
        let topic = channels
            .get(&ch)
            .ok_or_else(|| corrupt(at, format!("message on unknown channel {ch}")))?;
        let bad = |e: serde_json::Error| corrupt(at, format!("bad message on {topic}: {e}"));
        match topic.as_str() {
            TOPIC_META => meta = Some(serde_json::from_slice(&data).map_err(bad)?),
            TOPIC_STEP => {
                let m: StepMsg = serde_json::from_slice(&data).map_err(bad)?;
                if m.step as usize != steps.len() {
                    return Err(corrupt(
                        at,
                        format!("step {} out of order (expected {})", m.step, steps.len()),
                    ));
                }
                steps.push(EpisodeStep {
                    obs: m.obs.into_owned(),
                    action: m.action.into_owned(),
                    privileged: m.privileged.into_owned(),
                });
            }
            TOPIC_STAGE_EVENT => events.push(serde_json::from_slice(&data).map_err(bad)?),
            TOPIC_DECISION => decisions.push(serde_json::from_slice(&data).map_err(bad)?),
            TOPIC_LABELS => labels = Some(serde_json::from_slice(&data).map_err(bad)?),
            _ => {}
        }
    }
    let meta = meta.ok_or_else(|| invalid(format!("no {TOPIC_META} message")))?;
    let counts = (
        steps.len() as u64,
        events.len() as u64,
        decisions.len() as u64,
        labels.is_some(),
    );
    let expected = (
        meta.num_steps,
        meta.num_stage_events,
        meta.num_decisions,
        meta.has_labels,
    );
    if counts != expected {
        return Err(invalid(format!(
            "meta announces (steps, events, decisions, labels) = {expected:?}, file holds {counts:?}"
        )));
    }
    Ok(Episode {
        schema_version: meta.schema_version,
        id: meta.id,
        task: meta.task,
        instruction: meta.instruction,
        seed: meta.seed,
        source: meta.source,
        control_hz: meta.control_hz,
        num_stages: meta.num_stages,
        steps,
        stage_events: events,
        decisions,
        labels,
    })
}

/// Records inside one chunk record (`rec` = opcode, length, body), decompressed with the chunk
/// CRC checked and every record length bounded.
fn chunk_records(rec: &[u8]) -> Result<Vec<(u8, Vec<u8>)>, mcap::McapError> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let opts = LinearReaderOptions::default()
        .with_skip_start_magic(true)
        .with_skip_end_magic(true)
        .with_validate_chunk_crcs(true)
        .with_record_length_limit(64 << 20);
    let mut r = LinearReader::new_with_options(opts);
    let mut buf = rec;
    let mut out = Vec::new();
    while let Some(ev) = r.next_event() {
        match ev? {
            LinearReadEvent::ReadRequest(need) => {
                let n = need.min(buf.len());
                r.insert(n).copy_from_slice(&buf[..n]);
                r.notify_read(n);
                buf = &buf[n..];
            }
            LinearReadEvent::Record { data, opcode } => out.push((opcode, data.to_vec())),
        }
    }
    Ok(out)
}

/// All `*.mcap` files under `dir` (recursively), sorted; files still being written
/// (`*.partial`) are skipped.
pub fn list_episode_files(dir: impl AsRef<Path>) -> std::io::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.as_ref().to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d)? {
            let entry = entry?;
            let path = entry.path();
            if entry.file_type()?.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "mcap") {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Read every episode file under `dir`, each with its own result (a damaged file does not hide
/// the others).
pub fn scan_episode_dir(
    dir: impl AsRef<Path>,
) -> std::io::Result<Vec<(PathBuf, Result<Episode, EpisodeFileError>)>> {
    Ok(list_episode_files(dir)?
        .into_iter()
        .map(|p| {
            let r = read_episode(&p);
            (p, r)
        })
        .collect())
}

/// Read every episode file under `dir`; fails on the first damaged file.
pub fn read_episode_dir(dir: impl AsRef<Path>) -> Result<Vec<Episode>, EpisodeFileError> {
    let dir = dir.as_ref();
    let files = list_episode_files(dir).map_err(|source| EpisodeFileError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    files.iter().map(read_episode).collect()
}
