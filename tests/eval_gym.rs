//! The gymnasium adapter (examples/python/gym_env.py) through a real router: `foresight eval
//! --env remote:NAME` on gymnasium's own `Pendulum-v1` with the suite's report, stage events
//! from a reward threshold and from `info["is_success"]`, the action mapping onto the Box,
//! pacing, and a step that misses its deadline answered with an error naming the step; and
//! docs/byo.md's path: a policy trained on an imported LeRobotDataset, evaluated on a gymnasium
//! environment of the same interface (examples/python/byo_arm_env.py).
//! Needs a Python with `eclipse-zenoh` and `gymnasium`: FORESIGHT_PYTHON, or `python3` if it
//! imports both (.ci/run makes one); CI_REQUIRE_PYTHON_GYMNASIUM=1 makes their absence a failure.

mod support;

use foresight_actor::remote_env::RemoteEnv;
use foresight_common::config::ZenohConfig;
use foresight_common::{Environment, StageEventKind};
use foresight_policy::{Normalizer, PolicyConfig, Trainer, save_checkpoint};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};
use support::*;

const ADAPTER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/python/gym_env.py");
const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/gym_fixture_env.py"
);

fn python_with_gymnasium() -> Option<String> {
    let found = python_with("zenoh, gymnasium");
    if found.is_none() {
        eprintln!(
            "SKIPPED: no Python with eclipse-zenoh and gymnasium (set FORESIGHT_PYTHON; .ci/run \
             installs one)"
        );
        assert!(
            std::env::var("CI_REQUIRE_PYTHON_GYMNASIUM").is_err(),
            "CI requires the gymnasium adapter tests to run"
        );
    }
    found
}

/// The adapter serving `args` as `name` in `ns` through the router at `endpoint`, up.
fn adapter(python: &str, endpoint: &str, ns: &str, name: &str, args: &[&str]) -> Proc {
    let mut cmd = Command::new(python);
    cmd.arg(ADAPTER)
        .args(["--router", endpoint, "--namespace", ns, "--name", name])
        .args(args);
    let p = Proc::spawn(&format!("gym:{name}"), cmd);
    p.wait_line("serving", Duration::from_secs(60));
    p
}

/// An untrained policy checkpoint for `task` with these dimensions.
fn checkpoint(dir: &Path, task: &str, obs_dim: usize, action_dim: usize) {
    let config = PolicyConfig::new(action_dim, obs_dim, vec![task.into()])
        .with_horizon(4)
        .with_d_model(16)
        .with_depth(1)
        .with_nfe(2);
    let trainer = Trainer::new(config, Normalizer::identity(obs_dim, action_dim)).unwrap();
    save_checkpoint(&trainer, dir).unwrap();
}

/// `foresight eval` over the bridge: success, stdout+stderr, the JSON results (when written).
fn eval(
    ckpt: &Path,
    name: &str,
    ns: &str,
    endpoint: &str,
    json: &Path,
) -> (bool, String, serde_json::Value) {
    let _ = std::fs::remove_file(json);
    let env = format!("remote:{name}");
    let out = Proc::foresight_command(&[
        "eval",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--env",
        &env,
        "--router",
        endpoint,
        "--namespace",
        ns,
        "--trials",
        "3",
        "--k",
        "2",
        "--execute-steps",
        "2",
        "--json",
        json.to_str().unwrap(),
    ])
    .output()
    .unwrap();
    let text = output_text(&out);
    let results = std::fs::read(json)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or(serde_json::Value::Null);
    (out.status.success(), text, results)
}

#[test]
fn eval_runs_on_gymnasium_pendulum_through_the_adapter() {
    let Some(python) = python_with_gymnasium() else {
        return;
    };
    let tmp = TempDir::new("eval-gym");
    let ns = namespace("evalgym");
    let (_router, endpoint) = Proc::router(&ns);
    // Pendulum never sets info["is_success"]: no trial can succeed, and the adapter says so.
    let plain = adapter(
        &python,
        &endpoint,
        &ns,
        "pendulum",
        &["--env", "Pendulum-v1", "--max-steps", "30", "--no-pace"],
    );
    // With a reward threshold every Pendulum reward passes (they lie in [-16.3, 0]): the stage
    // completes at step 0 and the episode ends there.
    let _threshold = adapter(
        &python,
        &endpoint,
        &ns,
        "pendulum-r",
        &[
            "--env",
            "Pendulum-v1",
            "--max-steps",
            "30",
            "--no-pace",
            "--success-reward",
            "-20",
        ],
    );
    let ckpt = tmp.path().join("pendulum");
    checkpoint(&ckpt, "Pendulum-v1", 3, 1);
    let json = tmp.path().join("a.json");
    let (ok, out, results) = eval(&ckpt, "pendulum", &ns, &endpoint, &json);
    assert!(ok, "{out}");
    eprintln!("{out}");
    assert!(out.contains("tasks [\"Pendulum-v1\"]"), "{out}");
    assert!(
        out.contains("(K = 2, 3 trials per task, remote environment `pendulum`)"),
        "{out}"
    );
    assert!(out.contains("| Pendulum-v1 | 3 | 0.0% |"), "{out}");
    assert_eq!(results[0]["task"], "Pendulum-v1");
    assert_eq!(results[0]["trials"], 3);
    // The adapter's own account of each episode: 30 steps, the round trip measured.
    let line = plain.wait_line("episode 1 (seed 7000000)", Duration::from_secs(10));
    assert!(line.contains(": 30 steps in "), "{line}");
    assert!(line.contains("no success; round trip p50 "), "{line}");
    let p50: f64 = line
        .split("round trip p50 ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no round trip figure in {line}"));
    assert!(p50 > 0.0 && p50 < 5_000.0, "{line}");
    plain.wait_line("did not set info['is_success']", Duration::from_secs(10));

    // Seeded on both sides of the bridge: the same results again.
    let json2 = tmp.path().join("b.json");
    let (ok, out, again) = eval(&ckpt, "pendulum", &ns, &endpoint, &json2);
    assert!(ok, "{out}");
    assert_eq!(results, again);

    let (ok, out, results) = eval(&ckpt, "pendulum-r", &ns, &endpoint, &json);
    assert!(ok, "{out}");
    assert!(out.contains("| Pendulum-v1 | 3 | 100.0% |"), "{out}");
    assert_eq!(results[0]["stage_completion"][0], 1.0, "{results}");
}

#[test]
fn adapter_maps_actions_paces_and_takes_success_from_info() {
    let Some(python) = python_with_gymnasium() else {
        return;
    };
    let ns = namespace("gymfixture");
    let (_router, endpoint) = Proc::router(&ns);
    let _server = adapter(
        &python,
        &endpoint,
        &ns,
        "fixture",
        &[
            "--import",
            FIXTURE,
            "--env",
            "ForesightFixture-v0",
            "--env-kwargs",
            r#"{"succeed_at": 12}"#,
        ],
    );
    let mut z = ZenohConfig::client(&[&endpoint]);
    z.namespace = ns.clone();
    let mut env = RemoteEnv::new(z.open().unwrap(), &ns, "fixture", Duration::from_secs(5));
    assert_eq!(env.tasks(), vec!["ForesightFixture-v0".to_string()]);
    let spec = env.spec("ForesightFixture-v0").unwrap();
    // Dimensions from the Box spaces, length from the registration, rate from render_fps.
    assert_eq!((spec.obs_dim, spec.action_dim, spec.max_steps), (2, 1, 20));
    assert_eq!(spec.control_hz, 50.0);
    assert_eq!(spec.stage_names, vec!["success".to_string()]);
    let err = env.spec("other").unwrap_err().to_string();
    assert!(
        err.contains("serves task `ForesightFixture-v0` only"),
        "{err}"
    );

    let first = env.reset("ForesightFixture-v0", 4).unwrap();
    assert_eq!(first, env.reset("ForesightFixture-v0", 4).unwrap());
    assert_ne!(first, env.reset("ForesightFixture-v0", 5).unwrap());

    // [-1, 1] onto the Box's [-2, 2], clipped; the fixture echoes what it received.
    let start = Instant::now();
    let mut events = Vec::new();
    for (t, (sent, received)) in [(1.0, 2.0), (-1.0, -2.0), (0.25, 0.5), (3.0, 2.0)]
        .into_iter()
        .cycle()
        .take(12)
        .enumerate()
    {
        let r = env.step(&[sent]).unwrap();
        assert_eq!(r.observation.state, vec![(t + 1) as f32, received]);
        assert!(!r.done, "step {t}");
        events.extend(r.events);
    }
    // Paced at 50 Hz: 12 steps take at least 12 control periods.
    let elapsed = start.elapsed();
    assert!(elapsed >= Duration::from_millis(235), "{elapsed:?}");
    // info["is_success"] turns true at step 12: the stage completes there, the episode ends.
    let r = env.step(&[0.0]).unwrap();
    assert!(r.done);
    events.extend(r.events);
    let kinds: Vec<(u32, StageEventKind)> = events.iter().map(|e| (e.step, e.kind)).collect();
    assert_eq!(
        kinds,
        vec![
            (0, StageEventKind::Entered),
            (12, StageEventKind::Completed)
        ]
    );
    let err = env.step(&[0.0]).unwrap_err().to_string();
    assert!(err.contains("the episode ended at step 12"), "{err}");

    // Bad input gets a clear error, and the server stays up.
    env.reset("ForesightFixture-v0", 1).unwrap();
    let err = env.step(&[0.0, 0.0]).unwrap_err().to_string();
    assert!(err.contains("2 values"), "{err}");
    assert!(env.step(&[0.1]).is_ok());
}

#[test]
fn a_step_past_its_deadline_is_an_error_naming_the_step() {
    let Some(python) = python_with_gymnasium() else {
        return;
    };
    let tmp = TempDir::new("gym-deadline");
    let ns = namespace("gymdeadline");
    let (_router, endpoint) = Proc::router(&ns);
    // The driver stalls for 30 s at step 3; the deadline is 0.3 s.
    let _server = adapter(
        &python,
        &endpoint,
        &ns,
        "stall",
        &[
            "--import",
            FIXTURE,
            "--env",
            "ForesightFixture-v0",
            "--env-kwargs",
            r#"{"slow_at": 3, "delay_s": 30}"#,
            "--no-pace",
            "--step-deadline-s",
            "0.3",
        ],
    );
    let ckpt = tmp.path().join("fixture");
    checkpoint(&ckpt, "ForesightFixture-v0", 2, 1);
    let start = Instant::now();
    let (ok, out, _) = eval(&ckpt, "stall", &ns, &endpoint, &tmp.path().join("r.json"));
    assert!(!ok, "{out}");
    assert!(
        out.contains("step 3: env.step did not return within the 0.3 s deadline"),
        "{out}"
    );
    // An error, not a hang: well before the actor's 10 s query timeout.
    assert!(
        start.elapsed() < Duration::from_secs(8),
        "{:?}",
        start.elapsed()
    );

    // The next episode gets a fresh environment; steps after the miss are refused until then.
    let mut z = ZenohConfig::client(&[&endpoint]);
    z.namespace = ns.clone();
    let mut env = RemoteEnv::new(z.open().unwrap(), &ns, "stall", Duration::from_secs(5));
    let err = env.step(&[0.0]).unwrap_err().to_string();
    assert!(err.contains("step 3 missed its deadline"), "{err}");
    env.reset("ForesightFixture-v0", 2).unwrap();
    for t in 0..3 {
        let r = env.step(&[0.0]).unwrap();
        assert_eq!(r.observation.state[0], (t + 1) as f32);
    }
}

/// docs/byo.md's path: a policy trained on an imported two-task LeRobotDataset, evaluated on
/// a gymnasium environment of the same interface (examples/python/byo_arm_env.py) that the
/// adapter serves under one of the dataset's task names.
#[test]
fn a_policy_trained_on_imported_data_evaluates_on_a_served_gymnasium_env() {
    let Some(python) = python_with_gymnasium() else {
        return;
    };
    let tmp = TempDir::new("gym-byo");
    let ckpt = trained_on_imported_fixture(tmp.path());
    let ns = namespace("gymbyo");
    let (_router, endpoint) = Proc::router(&ns);
    let arm = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/python/byo_arm_env.py"
    );
    let _server = adapter(
        &python,
        &endpoint,
        &ns,
        "arm-pick",
        &[
            "--import",
            arm,
            "--env",
            "ByoArm-v0",
            "--env-kwargs",
            r#"{"task": "pick"}"#,
            "--task",
            "pick_up_the_red_cube",
            "--no-pace",
        ],
    );
    let json = tmp.path().join("r.json");
    let (ok, out, results) = eval(&ckpt, "arm-pick", &ns, &endpoint, &json);
    assert!(ok, "{out}");
    assert!(out.contains("tasks [\"pick_up_the_red_cube\"]"), "{out}");
    assert!(out.contains("| pick_up_the_red_cube | 3 | "), "{out}");
    assert_eq!(results[0]["task"], "pick_up_the_red_cube");
    assert_eq!(results[0]["trials"], 3);
}

/// `foresight up --env remote:...`: the whole loop over the bridge. A policy trained on the
/// imported two-task LeRobotDataset, two gymnasium servers (one per task, as the adapter serves
/// one), an actor on each: the evaluation before and after runs on the servers, the actors
/// accept the learner's two-task weights (`policy_tasks`) and their episodes reach the learner.
#[test]
fn up_runs_the_loop_over_served_gymnasium_envs() {
    let Some(python) = python_with_gymnasium() else {
        return;
    };
    let tmp = TempDir::new("gym-up");
    let data = imported_fixture(tmp.path());
    let ns = namespace("gymup");
    let (_router, endpoint) = Proc::router(&ns);
    let arm = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/python/byo_arm_env.py"
    );
    let serve = |name: &str, kind: &str, task: &str| {
        let kwargs = format!(r#"{{"task": "{kind}"}}"#);
        adapter(
            &python,
            &endpoint,
            &ns,
            name,
            &[
                "--import",
                arm,
                "--env",
                "ByoArm-v0",
                "--env-kwargs",
                &kwargs,
                "--task",
                task,
                "--no-pace",
            ],
        )
    };
    let _pick = serve("arm-pick", "pick", "pick_up_the_red_cube");
    let _drawer = serve("arm-drawer", "drawer", "open_the_drawer");
    let run = tmp.path().join("up");
    let up = |extra: &[&str]| {
        let mut args = vec![
            "up",
            "--router",
            &endpoint,
            "--namespace",
            &ns,
            "--dataset",
            data.to_str().unwrap(),
            "--run-dir",
            run.to_str().unwrap(),
            "--eval-trials",
            "3",
            "--k",
            "2",
            "--execute-steps",
            "2",
        ];
        args.extend_from_slice(extra);
        let out = Proc::foresight_command(&args)
            .env("FORESIGHT_LEARNER__MODEL__HORIZON", "4")
            .env("FORESIGHT_LEARNER__MODEL__D_MODEL", "32")
            .env("FORESIGHT_LEARNER__BATCH_SIZE", "16")
            .output()
            .unwrap();
        (out.status.success(), output_text(&out))
    };
    // Without steps or a base there is nothing to start from: a clear refusal.
    let (ok, out) = up(&["--env", "remote:arm-pick,arm-drawer"]);
    assert!(!ok, "{out}");
    assert!(out.contains("--offline-steps 2000"), "{out}");

    let (ok, out) = up(&[
        "--env",
        "remote:arm-pick,arm-drawer",
        "--offline-steps",
        "30",
        "--minutes",
        "0.5",
    ]);
    assert!(ok, "{out}");
    let report = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(
        report.contains("On the remote environments `arm-pick`, `arm-drawer` (namespace"),
        "{report}"
    );
    for task in ["pick_up_the_red_cube", "open_the_drawer"] {
        assert!(report.contains(&format!("| {task} | 3 / 3 |")), "{report}");
    }
    // Each actor ran the learner's weights on its own server and its episodes were stored.
    let learner = std::fs::read_to_string(run.join("metrics/learner.prom")).unwrap();
    for task in ["pick_up_the_red_cube", "open_the_drawer"] {
        let stored: f64 = learner
            .lines()
            .filter(|l| {
                l.starts_with("foresight_learner_episodes_total")
                    && l.contains(&format!("task=\"{task}\""))
            })
            .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .sum();
        assert!(
            stored >= 1.0,
            "no online episode of {task} stored:\n{learner}"
        );
    }
    for actor in ["actor-0", "actor-1"] {
        let text = std::fs::read_to_string(run.join(format!("metrics/{actor}.prom"))).unwrap();
        let accepted = text
            .lines()
            .find(|l| l.starts_with("foresight_actor_weights_accepted_total"))
            .and_then(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .unwrap_or(0.0);
        assert!(accepted >= 1.0, "{actor} accepted no weights:\n{text}");
    }
}
