//! MCAP episode files: round trip of every field, truncated / corrupt / half-written files give
//! errors naming the file and the byte offset (never a panic), and the official Python reader
//! opens them.

use foresight_common::mcap_episode::{
    EpisodeFileError, PARTIAL_SUFFIX, decode_episode, encode_episode, list_episode_files,
    read_episode, read_episode_dir, scan_episode_dir, write_episode,
};
use foresight_common::{
    ChunkDecision, Episode, EpisodeSource, StageEvent, StageEventKind, StageLabels,
};
use foresight_sim::{autonomous_episode, expert_episode};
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

/// Runs sim/tests/check_mcap.py with a Python that has PyPI `mcap` installed: the one in
/// FORESIGHT_MCAP_PYTHON, else /tmp/mcapvenv/bin/python. Skipped (with a message) when neither
/// exists; set FORESIGHT_REQUIRE_MCAP_PYTHON=1 to make that a failure.
#[test]
fn official_python_reader_opens_the_files() {
    let py = std::env::var("FORESIGHT_MCAP_PYTHON")
        .unwrap_or_else(|_| "/tmp/mcapvenv/bin/python".into());
    if !Path::new(&py).exists() {
        assert!(
            std::env::var_os("FORESIGHT_REQUIRE_MCAP_PYTHON").is_none(),
            "no python with mcap at {py}"
        );
        eprintln!("skipped: no python with the mcap package at {py}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for ep in [
        full_episode(),
        expert_episode("cube_stack", 0),
        autonomous_episode("pick_trash", 1_000_000),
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
    assert!(text.contains("3/3 files read"), "{text}");
}
