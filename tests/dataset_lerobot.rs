//! `foresight dataset import --from lerobot` and `dataset export --to lerobot` as a user runs
//! them (the binary), on the fixture lerobot 0.4.4 wrote (tests/fixtures/lerobot-v3-basic).

mod support;

use foresight_common::mcap_episode::{list_episode_files, read_episode};
use std::path::Path;
use std::process::Command;

fn foresight(args: &[&str], paths: &[&Path]) -> std::process::Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_foresight"));
    c.args(args);
    for p in paths {
        c.arg(p);
    }
    c.output().unwrap()
}

#[test]
fn import_then_export_from_the_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot-v3-basic");
    let mcap = tmp.path().join("mcap");
    let out = foresight(
        &["dataset", "import", "--from", "lerobot"],
        &[&fixture, Path::new("--out"), &mcap],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The image feature is named, with the reason; the episodes are reported unlabeled.
    assert!(
        stdout.contains("skipped feature `observation.images.cam` (image [8, 8, 3])"),
        "{stdout}"
    );
    assert!(stdout.contains("imported 4 episodes (22 frames at 10 fps, obs 4, action 3)"));
    assert!(stdout.contains("no stage column: the episodes are unlabeled"));
    let files = list_episode_files(&mcap).unwrap();
    assert_eq!(files.len(), 4);
    let first =
        read_episode(mcap.join("pick_up_the_red_cube/lerobot-v3-basic-000000.mcap")).unwrap();
    assert_eq!(first.steps[4].obs, vec![0.0, 4.0, 2.0, -1.0]);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(mcap.join("import.json")).unwrap()).unwrap();
    assert_eq!(summary["skipped"][0]["feature"], "observation.images.cam");
    assert_eq!(summary["tasks"][1]["lerobot_task"], "open the drawer");

    let lerobot = tmp.path().join("lerobot");
    let out = foresight(
        &["dataset", "export", "--to", "lerobot"],
        &[&lerobot, Path::new("--dataset"), &mcap],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("exported 4 episodes (22 frames, 1 data files, 2 tasks)"));
    for f in [
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "data/chunk-000/file-000.parquet",
        "meta/foresight.json",
    ] {
        assert!(lerobot.join(f).is_file(), "{f} missing");
    }
    // Read back without our reader: pyarrow against the v3.0 layout, every frame's values equal
    // to the fixture lerobot wrote (examples/python/check_lerobot_layout.py).
    if let Some(python) = support::python_for(
        "pyarrow, numpy",
        "CI_REQUIRE_PYTHON_PYARROW",
        "the pyarrow read-back",
    ) {
        let text = support::run_python_example(
            &python,
            "check_lerobot_layout.py",
            &[lerobot.as_os_str(), "--like".as_ref(), fixture.as_os_str()],
        );
        assert!(
            text.contains("layout ok: 4 episodes, 22 frames, 2 tasks")
                && text.contains("state, action and task of every frame equal"),
            "{text}"
        );
    }

    // A second export into the same directory is refused, and so is a bad source, with the
    // file named and no panic.
    let again = foresight(
        &["dataset", "export", "--to", "lerobot"],
        &[&lerobot, Path::new("--dataset"), &mcap],
    );
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("is not empty"));
    let bad = foresight(
        &["dataset", "import", "--from", "lerobot"],
        &[&mcap, Path::new("--out"), &tmp.path().join("x")],
    );
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success());
    assert!(stderr.contains("meta/info.json"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}
