//! MCAP episode files: round trip of every field, truncated / corrupt / half-written files give
//! errors naming the file and the byte offset (never a panic), and the official Python reader
//! opens them. Episodes of the embedded simulator also carry Foxglove 3D topics (`/foresight/scene`,
//! `/foresight/tf`) whose every message validates against its channel's schema; episodes of
//! another privileged layout carry neither.

use foresight_common::foxglove_scene;
use foresight_common::mcap_episode::{
    EpisodeFileError, PARTIAL_SUFFIX, decode_episode, encode_episode, list_episode_files,
    read_episode, read_episode_dir, scan_episode_dir, write_episode,
};
use foresight_common::mcap_episode::{TOPIC_SCENE, TOPIC_STEP, TOPIC_TF};
use foresight_common::{
    ChunkDecision, Episode, EpisodeSource, StageEvent, StageEventKind, StageLabels,
};
use foresight_sim::{MAX_OBJS, PRIVILEGED_DIM, autonomous_episode, expert_episode};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// An episode with every optional field populated.
fn full_episode() -> Episode {
    let mut ep = autonomous_episode("transfer_food", 1_000_002);
    ep.source = EpisodeSource::Policy {
        actor_id: "actor-7".into(),
        policy_version: 42,
        k: 5,
    };
    ep.decisions = vec![
        ChunkDecision {
            step: 0,
            chosen: 3,
            scores: vec![0.1, 0.25, -0.5, 0.9, 1e-7],
        },
        ChunkDecision {
            step: 16,
            chosen: 0,
            scores: vec![f32::MAX, f32::MIN_POSITIVE],
        },
    ];
    let n = ep.len();
    ep.labels = Some(StageLabels {
        stage_of_step: (0..n as u32).map(|i| i % 3).collect(),
        y: (0..n).map(|i| (i % 2) as f32).collect(),
        source: "sim_events".into(),
    });
    ep.stage_events.push(StageEvent {
        step: n as u32 + 3,
        stage: 2,
        kind: StageEventKind::Failed,
    });
    ep
}

#[test]
fn round_trip_keeps_every_field() {
    let dir = tempfile::tempdir().unwrap();
    for ep in [
        full_episode(),
        expert_episode("cube_stack", 3),
        autonomous_episode("wipe_whiteboard", 1_000_001),
    ] {
        let p = dir.path().join(format!("{}.mcap", ep.id));
        write_episode(&p, &ep).unwrap();
        let back = read_episode(&p).unwrap();
        assert_eq!(back, ep, "{}", ep.id);
        // bit-exact floats
        for (a, b) in back.steps.iter().zip(&ep.steps) {
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a.obs), bits(&b.obs));
            assert_eq!(bits(&a.privileged), bits(&b.privileged));
        }
    }
    // no partial file is left behind, and the directory readers see every file
    let files = list_episode_files(dir.path()).unwrap();
    assert_eq!(files.len(), 3);
    assert!(
        files
            .iter()
            .all(|f| !f.to_string_lossy().ends_with(PARTIAL_SUFFIX))
    );
    assert_eq!(read_episode_dir(dir.path()).unwrap().len(), 3);
}

fn assert_names(e: &EpisodeFileError, path: &Path) {
    let msg = e.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
}

#[test]
fn truncated_files_are_reported_as_incomplete_with_offset() {
    let dir = tempfile::tempdir().unwrap();
    let ep = expert_episode("pick_trash", 1);
    let bytes = encode_episode(&ep).unwrap();
    let path: PathBuf = dir.path().join("t.mcap");
    let mut cuts: Vec<usize> = (0..bytes.len()).step_by(97).collect();
    cuts.extend([bytes.len() - 1, bytes.len() - 8, bytes.len() - 9, 9, 8]);
    for cut in cuts {
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let e = read_episode(&path).expect_err("truncated file must not read");
        assert_names(&e, &path);
        match &e {
            EpisodeFileError::Incomplete { offset, len, .. } => {
                assert_eq!(*len, cut as u64);
                assert!(*offset <= cut as u64);
                assert!(
                    e.to_string().contains(&format!("byte offset {offset}")),
                    "{e}"
                );
                assert!(e.to_string().contains("half-written"), "{e}");
            }
            EpisodeFileError::NotMcap { .. } => assert!(cut < 8),
            other => panic!("cut at {cut}: unexpected {other}"),
        }
    }
}

#[test]
fn corrupt_bytes_give_errors_with_offset_never_panics() {
    let ep = expert_episode("set_paper_roll", 2);
    let bytes = encode_episode(&ep).unwrap();
    let path = Path::new("corrupt.mcap");
    let mut errors = 0;
    for pos in (8..bytes.len() - 8).step_by(13) {
        for flip in [0x01u8, 0xff] {
            let mut b = bytes.clone();
            b[pos] ^= flip;
            match decode_episode(path, &b) {
                Err(e) => {
                    errors += 1;
                    assert_names(&e, path);
                    if let EpisodeFileError::Corrupt { offset, .. } = &e {
                        assert!(*offset < b.len() as u64);
                        assert!(e.to_string().contains("byte offset"), "{e}");
                    }
                }
                // a flip in a field the reader does not interpret (e.g. an index) may pass; the
                // episode itself must then be intact
                Ok(back) => assert_eq!(back, ep, "flip at {pos} changed the episode silently"),
            }
        }
    }
    assert!(errors > 0);
    // not an MCAP file at all
    let e = decode_episode(path, b"hello world, not mcap").unwrap_err();
    assert!(matches!(e, EpisodeFileError::NotMcap { .. }));
    assert_eq!(e.offset(), Some(0));
}

#[test]
fn a_chunk_crc_error_names_the_chunk_offset() {
    let ep = expert_episode("cube_stack", 9);
    let bytes = encode_episode(&ep).unwrap();
    // find the first chunk record (opcode 0x06) by walking the top-level records
    let mut pos = 8;
    let chunk_at = loop {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if op == 0x06 {
            break pos;
        }
        pos += 9 + len;
    };
    let mut b = bytes.clone();
    let mid = chunk_at + 9 + 200;
    b[mid] ^= 0x55;
    let e = decode_episode(Path::new("x.mcap"), &b).unwrap_err();
    assert_eq!(e.offset(), Some(chunk_at as u64), "{e}");
}

#[test]
fn half_written_partial_files_are_skipped_and_detected() {
    let dir = tempfile::tempdir().unwrap();
    let ep = expert_episode("wipe_whiteboard", 4);
    let good = dir.path().join("good.mcap");
    write_episode(&good, &ep).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    // a crash mid-write leaves only the .partial name
    std::fs::write(
        dir.path().join(format!("crashed.mcap{PARTIAL_SUFFIX}")),
        &bytes[..bytes.len() / 2],
    )
    .unwrap();
    // a file cut short under its final name (e.g. copied half-way) is detected
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() - 30]).unwrap();
    let files = list_episode_files(dir.path()).unwrap();
    assert_eq!(files.len(), 2, "{files:?}");
    let scanned = scan_episode_dir(dir.path()).unwrap();
    let bad: Vec<_> = scanned.iter().filter(|(_, r)| r.is_err()).collect();
    assert_eq!(bad.len(), 1);
    assert_eq!(bad[0].0, cut);
    assert!(matches!(bad[0].1, Err(EpisodeFileError::Incomplete { .. })));
    assert!(read_episode_dir(dir.path()).is_err());
}

/// A Python with PyPI `mcap` and `jsonschema`: the first of FORESIGHT_MCAP_PYTHON,
/// FORESIGHT_PYTHON (.ci/run makes one), /tmp/mcapvenv/bin/python and `python3` that imports
/// both. None (with a message) when there is none; CI_REQUIRE_PYTHON_MCAP=1 (or
/// FORESIGHT_REQUIRE_MCAP_PYTHON=1) makes that a failure.
fn mcap_python() -> Option<String> {
    let found = ["FORESIGHT_MCAP_PYTHON", "FORESIGHT_PYTHON"]
        .iter()
        .filter_map(|v| std::env::var(v).ok())
        .chain(["/tmp/mcapvenv/bin/python".into(), "python3".into()])
        .find(|p| {
            std::process::Command::new(p)
                .args(["-c", "import mcap, jsonschema"])
                .stderr(std::process::Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        });
    if found.is_none() {
        eprintln!(
            "SKIPPED: no Python with mcap and jsonschema (set FORESIGHT_PYTHON; .ci/run installs one)"
        );
        assert!(
            std::env::var("CI_REQUIRE_PYTHON_MCAP").is_err()
                && std::env::var("FORESIGHT_REQUIRE_MCAP_PYTHON").is_err(),
            "CI requires the official Python mcap reader test to run"
        );
    }
    found
}

/// Runs sim/tests/check_mcap.py with the official Python reader: it reads every message of
/// every file and validates each against its channel's JSON Schema (the Foxglove 3D topics
/// included), and counts one scene and one tf message per step where they are present.
#[test]
fn official_python_reader_opens_the_files() {
    let Some(py) = mcap_python() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    for ep in [
        full_episode(),
        expert_episode("cube_stack", 0),
        autonomous_episode("pick_trash", 1_000_000),
        other_robot(expert_episode("set_paper_roll", 0), 7),
    ] {
        write_episode(dir.path().join(format!("{}.mcap", ep.id)), &ep).unwrap();
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/check_mcap.py");
    let out = std::process::Command::new(&py)
        .arg(&script)
        .arg(dir.path())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "python reader failed");
    assert!(text.contains("4/4 files read"), "{text}");
    assert_eq!(text.matches(", 3d scene").count(), 3, "{text}");
    assert_eq!(text.matches(", no 3d scene").count(), 1, "{text}");
}

/// `ep` as another robot's: privileged vectors of `len` floats, id suffixed.
fn other_robot(mut ep: Episode, len: usize) -> Episode {
    ep.id.push_str("-other");
    for s in &mut ep.steps {
        s.privileged.resize(len, 0.25);
    }
    ep
}

/// Every message as (topic, schema name, schema, log_time, JSON), read with the mcap crate.
fn messages(bytes: &[u8]) -> Vec<(String, String, Value, u64, Value)> {
    mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            let schema = m
                .channel
                .schema
                .as_ref()
                .expect("every channel has a schema");
            assert_eq!(schema.encoding, "jsonschema");
            assert_eq!(m.channel.message_encoding, "json");
            (
                m.channel.topic.clone(),
                schema.name.clone(),
                serde_json::from_slice(&schema.data).expect("schema is JSON"),
                m.log_time,
                serde_json::from_slice(&m.data).expect("message is JSON"),
            )
        })
        .collect()
}

/// Validates `v` against the JSON Schema subset our schemas use (type, properties, required,
/// items, enum, minimum, maximum); the Python checker validates with the full `jsonschema`.
fn validate(v: &Value, schema: &Value, at: &str) {
    if let Some(ty) = schema.get("type").and_then(Value::as_str) {
        let ok = match ty {
            "object" => v.is_object(),
            "array" => v.is_array(),
            "string" => v.is_string(),
            "boolean" => v.is_boolean(),
            "integer" => v.is_i64() || v.is_u64(),
            "number" => v.is_number(),
            "null" => v.is_null(),
            other => panic!("{at}: schema type {other} not handled"),
        };
        assert!(ok, "{at}: {v} is not {ty}");
    }
    if let Some(e) = schema.get("enum").and_then(Value::as_array) {
        assert!(e.contains(v), "{at}: {v} not in {e:?}");
    }
    if let (Some(min), Some(x)) = (schema.get("minimum").and_then(Value::as_f64), v.as_f64()) {
        assert!(x >= min, "{at}: {x} < {min}");
    }
    if let (Some(max), Some(x)) = (schema.get("maximum").and_then(Value::as_f64), v.as_f64()) {
        assert!(x <= max, "{at}: {x} > {max}");
    }
    if let Some(req) = schema.get("required").and_then(Value::as_array) {
        for r in req {
            let r = r.as_str().unwrap();
            assert!(v.get(r).is_some(), "{at}: required field {r} missing");
        }
    }
    if let (Some(props), Some(o)) = (
        schema.get("properties").and_then(Value::as_object),
        v.as_object(),
    ) {
        for (k, sub) in props {
            if let Some(x) = o.get(k) {
                validate(x, sub, &format!("{at}.{k}"));
            }
        }
    }
    if let (Some(items), Some(a)) = (schema.get("items"), v.as_array()) {
        for (i, x) in a.iter().enumerate() {
            validate(x, items, &format!("{at}[{i}]"));
        }
    }
}

#[test]
fn sim_privileged_layout_matches_common_constants() {
    assert_eq!(foxglove_scene::SIM_PRIVILEGED_DIM, PRIVILEGED_DIM);
    assert_eq!(foxglove_scene::SIM_OBJECTS, MAX_OBJS);
    // the transforms put each gripper where the observation (base frame) says it is
    let ep = expert_episode("cube_stack", 2);
    for s in ep.steps.iter().step_by(25) {
        let tf = foxglove_scene::frame_transforms(&s.privileged, 0).unwrap();
        let tr = tf["transforms"].as_array().unwrap();
        let xyz = |t: &Value| ["x", "y", "z"].map(|k| t["translation"][k].as_f64().unwrap());
        let base = xyz(&tr[0]);
        let q = &tr[0]["rotation"];
        let yaw = 2.0 * q["z"].as_f64().unwrap().atan2(q["w"].as_f64().unwrap());
        for (k, t) in tr[1..].iter().enumerate() {
            let g = xyz(t);
            let (dx, dy) = (g[0] - base[0], g[1] - base[1]);
            let local = [
                yaw.cos() * dx + yaw.sin() * dy,
                -yaw.sin() * dx + yaw.cos() * dy,
                g[2] - base[2],
            ];
            for (a, b) in local.iter().zip(&s.obs[k * 6..k * 6 + 3]) {
                assert!(
                    (a - *b as f64).abs() < 1e-4,
                    "gripper {k}: {local:?} vs obs"
                );
            }
        }
    }
}

#[test]
fn sim_episodes_carry_foxglove_3d_topics_that_validate() {
    for ep in [
        expert_episode("cube_stack", 4),
        autonomous_episode("transfer_food", 1_000_003),
    ] {
        let bytes = encode_episode(&ep).unwrap();
        let msgs = messages(&bytes);
        let mut count: BTreeMap<&str, usize> = BTreeMap::new();
        let mut step_times = Vec::new();
        for (topic, name, schema, t, v) in &msgs {
            validate(v, schema, topic);
            *count.entry(topic.as_str()).or_default() += 1;
            match topic.as_str() {
                TOPIC_STEP => step_times.push(*t),
                TOPIC_SCENE => {
                    assert_eq!(name, "foxglove.SceneUpdate");
                    let ents = v["entities"].as_array().unwrap();
                    let ids: Vec<&str> = ents.iter().map(|e| e["id"].as_str().unwrap()).collect();
                    assert!(ids.ends_with(&["gripper_left", "gripper_right"]), "{ids:?}");
                    assert!(ids.len() > 2, "no objects: {ids:?}");
                    for e in ents {
                        assert_eq!(e["frame_id"], "world");
                        let ts = &e["timestamp"];
                        let ns = ts["sec"].as_u64().unwrap() * 1_000_000_000
                            + ts["nsec"].as_u64().unwrap();
                        assert_eq!(ns, *t);
                    }
                }
                TOPIC_TF => {
                    assert_eq!(name, "foxglove.FrameTransforms");
                    let children: Vec<&str> = v["transforms"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|t| t["child_frame_id"].as_str().unwrap())
                        .collect();
                    assert_eq!(children, ["base", "gripper_left", "gripper_right"]);
                }
                _ => {}
            }
        }
        assert_eq!(count[TOPIC_SCENE], ep.len(), "{}", ep.id);
        assert_eq!(count[TOPIC_TF], ep.len(), "{}", ep.id);
        // the scene and tf messages share their step's log times
        let times = |topic: &str| -> Vec<u64> {
            msgs.iter().filter(|m| m.0 == topic).map(|m| m.3).collect()
        };
        assert_eq!(times(TOPIC_SCENE), step_times);
        assert_eq!(times(TOPIC_TF), step_times);
        // and the episode reads back unchanged
        assert_eq!(decode_episode(Path::new("x.mcap"), &bytes).unwrap(), ep);
    }
}

#[test]
fn other_privileged_layouts_have_no_3d_topics_and_read_back() {
    for len in [0, 7, PRIVILEGED_DIM + 1] {
        let ep = other_robot(expert_episode("pick_trash", 2), len);
        let bytes = encode_episode(&ep).unwrap();
        let msgs = messages(&bytes);
        assert!(
            msgs.iter().all(|m| m.0 != TOPIC_SCENE && m.0 != TOPIC_TF),
            "len {len}"
        );
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert!(
            summary
                .channels
                .values()
                .all(|c| c.topic != TOPIC_SCENE && c.topic != TOPIC_TF)
        );
        for (topic, _, schema, _, v) in &msgs {
            validate(v, schema, topic);
        }
        assert_eq!(decode_episode(Path::new("x.mcap"), &bytes).unwrap(), ep);
    }
}
