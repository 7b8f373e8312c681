//! The remote environment bridge: the Python example (eclipse-zenoh) serves an environment
//! through a real router, and the actor's rollout drives it with a real policy.
//! Needs a Python with `eclipse-zenoh`: FORESIGHT_PYTHON, or `python3` if it imports zenoh
//! (.ci/run makes one).

mod support;

use foresight_actor::remote_env::RemoteEnv;
use foresight_actor::rollout::{Fixed, RolloutSettings, run_episode};
use foresight_common::config::ZenohConfig;
use foresight_common::{Environment, StageEventKind};
use foresight_policy::{Normalizer, PolicyConfig, Trainer};
use rand::SeedableRng;
use std::process::Command;
use std::sync::Arc;
use std::time::Duration;
use support::*;

#[test]
fn actor_drives_the_python_remote_environment() {
    let Some(python) = python_with("zenoh") else {
        eprintln!(
            "SKIPPED: no Python with eclipse-zenoh (set FORESIGHT_PYTHON; .ci/run installs one)"
        );
        assert!(
            std::env::var("CI_REQUIRE_PYTHON_ZENOH").is_err(),
            "CI requires the Python bridge test to run"
        );
        return;
    };
    let ns = namespace("remote");
    let (_router, endpoint) = Proc::router(&ns);
    let mut cmd = Command::new(python);
    cmd.arg(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/python/remote_env.py"
    ))
    .args(["--router", &endpoint, "--namespace", &ns, "--name", "reach"]);
    let server = Proc::spawn("remote_env", cmd);
    server.wait_line("serving", Duration::from_secs(60));

    let mut z = ZenohConfig::client(&[&endpoint]);
    z.namespace = ns.clone();
    let mut env = RemoteEnv::new(z.open().unwrap(), &ns, "reach", Duration::from_secs(5));
    assert_eq!(env.tasks(), vec!["reach".to_string()]);
    let spec = env.spec("reach").unwrap();
    assert_eq!((spec.obs_dim, spec.action_dim, spec.max_steps), (6, 3, 50));

    // Seeded and deterministic across the bridge.
    let first = env.reset("reach", 9).unwrap();
    assert_eq!(first, env.reset("reach", 9).unwrap());
    assert_eq!(first.state.len(), 6);

    // The actor's rollout loop, best-of-K with a real (untrained) policy of this interface.
    let config = PolicyConfig::new(3, 6, vec!["reach".into()])
        .with_horizon(4)
        .with_d_model(16)
        .with_depth(1)
        .with_nfe(2);
    let policy = Trainer::new(config, Normalizer::identity(6, 3))
        .unwrap()
        .policy();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let settings = RolloutSettings {
        k: 2,
        execute_steps: 2,
    };
    let ep = run_episode(
        &mut env,
        &mut Fixed(Arc::new(policy), 1),
        "reach",
        3,
        "remote-0".into(),
        "a0",
        settings,
        &mut rng,
        &mut |_, _| {},
    )
    .unwrap();
    assert!(
        !ep.steps.is_empty() && ep.steps.len() <= 50,
        "{} steps",
        ep.steps.len()
    );
    assert!(
        ep.steps
            .iter()
            .all(|s| s.obs.len() == 6 && s.action.len() == 3)
    );
    assert_eq!(ep.stage_events[0].kind, StageEventKind::Entered);
    assert_eq!(ep.decisions.len(), ep.steps.len().div_ceil(2));

    // Bad input gets a clear error, and the server stays up.
    let err = env.step(&[0.0; 5]).unwrap_err().to_string();
    assert!(err.contains("5 values"), "{err}");
    let err = env.step(&[f32::NAN, 0.0, 0.0]).unwrap_err().to_string();
    assert!(err.contains("non-finite"), "{err}");
    assert!(env.step(&[0.1, 0.0, 0.0]).is_ok());
}
