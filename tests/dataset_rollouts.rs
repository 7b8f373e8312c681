//! `foresight dataset rollouts`: a policy's own episodes added to a dataset directory, as a
//! user runs it (the binary), readable by every consumer of datasets and reproducible.

use foresight_common::EpisodeSource;
use foresight_common::mcap_episode::{list_episode_files, read_episode};
use foresight_policy::{Normalizer, PolicyConfig, Trainer, save_checkpoint};
use foresight_sim::{ACTION_ANCHORS, ACTION_DIM, OBS_DIM, TASKS};
use std::path::Path;
use std::process::Command;

fn rollouts(checkpoint: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_foresight"))
        .args([
            "dataset",
            "rollouts",
            "--episodes",
            "2",
            "--tasks",
            "cube_stack",
        ])
        .arg("--checkpoint")
        .arg(checkpoint)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn rollouts_of_a_checkpoint_join_a_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    // an untrained policy of the embedded suite's interface
    let config = PolicyConfig::new(
        ACTION_DIM,
        OBS_DIM,
        TASKS.iter().map(|t| t.to_string()).collect(),
    )
    .with_action_anchors(ACTION_ANCHORS.to_vec())
    .with_horizon(4)
    .with_d_model(16)
    .with_depth(1)
    .with_nfe(2);
    let trainer = Trainer::new(config, Normalizer::identity(OBS_DIM, ACTION_DIM)).unwrap();
    let ckpt = tmp.path().join("ckpt");
    save_checkpoint(&trainer, &ckpt).unwrap();

    let out = tmp.path().join("data");
    let run = rollouts(&ckpt, &out);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        String::from_utf8_lossy(&run.stdout).contains("cube_stack: 2 rollouts"),
        "{}",
        String::from_utf8_lossy(&run.stdout)
    );
    // a dataset directory of this suite version, one file per rollout
    assert_eq!(
        foresight_sim::dataset::dataset_suite_version(&out).unwrap(),
        Some(foresight_sim::SUITE_VERSION)
    );
    let files = list_episode_files(&out).unwrap();
    assert_eq!(files.len(), 2, "{files:?}");
    let first = read_episode(out.join("cube_stack/rollout-cube_stack-0.mcap")).unwrap();
    assert_eq!(first.task, "cube_stack");
    assert!(
        matches!(first.source, EpisodeSource::Policy { .. }),
        "{:?}",
        first.source
    );
    assert!(!first.steps.is_empty() && !first.decisions.is_empty());
    assert!(
        first
            .steps
            .iter()
            .all(|s| s.obs.len() == OBS_DIM && s.action.len() == ACTION_DIM)
    );
    // the grip commands as executed: an untrained policy's continuous outputs are stored as
    // the close (+1) or open (-1) they were, as in the experts' demonstrations
    for s in &first.steps {
        for d in foresight_sim::GRIP_ACTIONS {
            assert!(s.action[d] == 1.0 || s.action[d] == -1.0, "{:?}", s.action);
        }
    }

    // the same checkpoint and seeds give the same episodes
    let again = tmp.path().join("again");
    assert!(rollouts(&ckpt, &again).status.success());
    let second = read_episode(again.join("cube_stack/rollout-cube_stack-0.mcap")).unwrap();
    assert_eq!(first.steps, second.steps);

    // a directory of another suite version is refused, naming the fix
    let old = tmp.path().join("old");
    std::fs::create_dir_all(&old).unwrap();
    std::fs::write(old.join("suite.json"), "{\"suite_version\": 1}\n").unwrap();
    let refused = rollouts(&ckpt, &old);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("suite v1"));
}
