//! Tasks and dimensions from the data: a LeRobotDataset that lerobot 0.4.4 wrote
//! (tests/fixtures/lerobot-v3-success: 2 tasks of its own names, obs 4, action 3, `next.success`
//! stages) imported, trained on with `foresight train` as a user runs it, the checkpoint's config
//! listing those tasks and dimensions, and the policy deciding an action for one of them.

mod support;

use foresight_learner::offline::{DatasetKind, dataset_kind};
use rand::SeedableRng;
use std::path::Path;
use std::process::Command;

fn foresight(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_foresight"))
        .args(args)
        .env("RUST_LOG", "warn")
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap();
    (out.status.success(), support::output_text(&out))
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_policy_trains_on_an_imported_two_task_dataset_and_acts() {
    let tmp = tempfile::tempdir().unwrap();
    let data = support::imported_fixture(tmp.path());
    assert_eq!(dataset_kind(&data).unwrap(), DatasetKind::Own);

    // The fixture's episodes are 5 to 8 frames long, shorter than the default horizon (16):
    // every step still starts a chunk, the chunk padded with the episode's last action.
    let short = tmp.path().join("short");
    let (ok, out) = foresight(&[
        "train",
        "--dataset",
        s(&data),
        "--out",
        s(&short),
        "--steps",
        "3",
        "--set",
        "model.d_model=16",
    ]);
    assert!(ok, "{out}");
    assert!(
        out.contains("on 19 chunks of 3 episodes") && out.contains("horizon 16"),
        "{out}"
    );

    let run = tmp.path().join("run");
    let train = |steps: &str| {
        let args = support::small_train_args(&data, &run, steps);
        foresight(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let (ok, out) = train("30");
    assert!(ok, "{out}");
    assert!(
        out.contains(
            "tasks [\"open_the_drawer\", \"pick_up_the_red_cube\"], obs 4, action 3, horizon 4"
        ),
        "{out}"
    );
    let ckpt = run.join("checkpoints/latest");
    let config: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ckpt.join("config.json")).unwrap()).unwrap();
    assert_eq!(
        config["tasks"],
        serde_json::json!(["open_the_drawer", "pick_up_the_red_cube"])
    );
    assert_eq!(
        (config["obs_dim"].as_u64(), config["action_dim"].as_u64()),
        (Some(4), Some(3))
    );
    // The dataset's own tasks have no anchors: every action dimension is learned as it is.
    assert_eq!(config["action_anchors"], serde_json::json!([]));

    // The learner's checkpoint: a second run resumes it and trains to the new step count.
    let (ok, out) = train("40");
    assert!(ok, "{out}");
    assert!(out.contains("(step 40)"), "{out}");

    let policy = foresight_policy::load_policy(&ckpt, None).unwrap();
    let task = policy.config.task_index("open_the_drawer").unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let d = policy
        .decide(&[0.0, 1.0, 0.5, -0.5], task, 4, &mut rng)
        .unwrap();
    assert_eq!(d.chunk.len(), 4 * 3);
    assert_eq!(d.potential.len(), 4);
    assert_eq!(d.scores.len(), 4);
    assert!(d.chunk.iter().chain(&d.potential).all(|v| v.is_finite()));
    // A task the data never named is refused by name.
    let err = policy
        .config
        .task_index("cube_stack")
        .unwrap_err()
        .to_string();
    assert!(err.contains("cube_stack"), "{err}");
}

#[test]
fn embedded_datasets_keep_the_embedded_suite() {
    let tmp = tempfile::tempdir().unwrap();
    // Absent (generated as the suite's), with suite.json, or suite v1's layout without it.
    assert_eq!(
        dataset_kind(&tmp.path().join("absent")).unwrap(),
        DatasetKind::Embedded
    );
    let suite = tmp.path().join("suite");
    std::fs::create_dir_all(&suite).unwrap();
    std::fs::write(suite.join("suite.json"), "{\"suite_version\": 4}\n").unwrap();
    assert_eq!(dataset_kind(&suite).unwrap(), DatasetKind::Embedded);
    let v1 = tmp.path().join("v1");
    std::fs::create_dir_all(v1.join("cube_stack")).unwrap();
    std::fs::write(v1.join("cube_stack/e.mcap"), b"").unwrap();
    assert_eq!(dataset_kind(&v1).unwrap(), DatasetKind::Embedded);
    // Episodes under a task the suite does not have: the data's own.
    std::fs::create_dir_all(v1.join("fold_towel")).unwrap();
    std::fs::write(v1.join("fold_towel/e.mcap"), b"").unwrap();
    assert_eq!(dataset_kind(&v1).unwrap(), DatasetKind::Own);
}

/// Every command initialises tracing: `train` shows the learner's own messages (what `up`,
/// `eval` and `reproduce` lost before), `-q` hides them, `-v` keeps them.
#[test]
fn train_logs_the_learners_messages_at_the_verbosity_asked_for() {
    let tmp = tempfile::tempdir().unwrap();
    let data = support::imported_fixture(tmp.path());
    let run = |out_dir: &str, flag: Option<&str>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_foresight"));
        c.env_remove("RUST_LOG");
        if let Some(f) = flag {
            c.arg(f);
        }
        c.args([
            "train",
            "--dataset",
            s(&data),
            "--out",
            s(&tmp.path().join(out_dir)),
            "--steps",
            "5",
            "--set",
            "model.horizon=4",
            "--set",
            "model.d_model=16",
        ]);
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).to_string()
    };
    let default = run("a", None);
    assert!(
        default.contains("INFO") && default.contains("offline pretraining: 5 steps on 19 chunks"),
        "{default}"
    );
    assert!(!default.contains("DEBUG"), "{default}");
    let quiet = run("b", Some("-q"));
    assert!(!quiet.contains("offline pretraining"), "{quiet}");
    assert!(quiet.contains("foresight train:"), "{quiet}");
    let verbose = run("c", Some("-v"));
    assert!(verbose.contains("offline pretraining"), "{verbose}");
}

/// `train --method`: a flow method sets the model's objective, a separate-critic baseline trains
/// offline into a method checkpoint, and an unknown name is refused with the valid ones.
#[test]
fn train_takes_the_method_as_its_own_flag() {
    use foresight_policy::{ChunkPolicy, Method};
    let tmp = tempfile::tempdir().unwrap();
    let data = support::imported_fixture(tmp.path());
    let run = tmp.path().join("run");
    let train = |extra: &[&str]| {
        let mut args = vec!["train", "--dataset", s(&data), "--out", s(&run)];
        args.extend_from_slice(extra);
        foresight(&args)
    };
    let (ok, out) = train(&["--method", "sac"]);
    assert!(!ok, "{out}");
    for m in Method::EVERY {
        assert!(out.contains(m.slug()), "{out} lacks {m}");
    }
    let (ok, out) = train(&["--method", "filtered_bc", "--print-config"]);
    assert!(ok, "{out}");
    assert!(out.contains("objective = \"filtered_bc\""), "{out}");
    // The learner config has no method of its own any more.
    let (ok, out) = train(&["--set", "method=\"idql\"", "--print-config"]);
    assert!(!ok && out.contains("method"), "{out}");

    let (ok, out) = train(&[
        "--method",
        "idql",
        "--steps",
        "3",
        "--batch-size",
        "8",
        "--set",
        "model.horizon=4",
        "--set",
        "model.d_model=16",
        "--set",
        "baselines.idql.critic.d_model=8",
    ]);
    assert!(ok, "{out}");
    assert!(out.contains("foresight train: idql on"), "{out}");
    let ckpt = run.join("checkpoints/latest");
    assert!(ckpt.join("method.json").exists());
    assert!(run.join("method_report.json").exists());
    let policy = foresight_policy::load_any_policy(&ckpt).unwrap();
    assert_eq!(policy.method(), Method::Idql);
    let foresight_policy::AnyPolicy::Idql(idql) = &policy else {
        panic!("not an IDQL policy");
    };
    assert_eq!(idql.config.critic.d_model, 8);
    assert_eq!(idql.flow.config.objective, Method::Bc);
}
