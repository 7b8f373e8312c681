//! `foresight eval --env remote:NAME`: the binary evaluates a checkpoint on the Python example
//! environment (examples/python/remote_env.py, eclipse-zenoh) through a real router, with the
//! embedded suite's report; interfaces that do not fit are refused by name.
//! Needs a Python with `eclipse-zenoh`: FORESIGHT_PYTHON, or `python3` if it imports zenoh
//! (.ci/run makes one).

mod support;

use foresight_policy::{Normalizer, PolicyConfig, Trainer, save_checkpoint};
use std::path::Path;
use std::process::Command;
use std::time::Duration;
use support::*;

/// A checkpoint of a policy for task `reach` with `obs_dim` observations and 3 actions.
fn checkpoint(dir: &Path, obs_dim: usize) {
    let config = PolicyConfig::new(3, obs_dim, vec!["reach".into()])
        .with_horizon(4)
        .with_d_model(16)
        .with_depth(1)
        .with_nfe(2);
    let trainer = Trainer::new(config, Normalizer::identity(obs_dim, 3)).unwrap();
    save_checkpoint(&trainer, dir).unwrap();
}

#[test]
fn eval_runs_over_the_env_bridge_with_the_suite_report() {
    let Some(python) = python_with("zenoh") else {
        eprintln!(
            "SKIPPED: no Python with eclipse-zenoh (set FORESIGHT_PYTHON; .ci/run installs one)"
        );
        assert!(
            std::env::var("CI_REQUIRE_PYTHON_ZENOH").is_err(),
            "CI requires the remote eval test to run"
        );
        return;
    };
    let tmp = TempDir::new("eval-remote");
    let ns = namespace("evalremote");
    let (_router, endpoint) = Proc::router(&ns);
    let mut cmd = Command::new(python);
    cmd.arg(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/python/remote_env.py"
    ))
    .args(["--router", &endpoint, "--namespace", &ns, "--name", "reach"]);
    let server = Proc::spawn("remote_env", cmd);
    server.wait_line("serving", Duration::from_secs(60));

    let ckpt = tmp.path().join("reach");
    checkpoint(&ckpt, 6);
    let eval = |ckpt: &Path, extra: &[&str], json: &Path| {
        let mut args = vec![
            "eval",
            "--checkpoint",
            ckpt.to_str().unwrap(),
            "--env",
            "remote:reach",
            "--namespace",
            &ns,
            "--trials",
            "3",
            "--k",
            "2",
            "--execute-steps",
            "2",
            "--json",
            json.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        if !extra.contains(&"--zenoh-config") {
            args.extend_from_slice(&["--router", &endpoint]);
        }
        let out = Proc::foresight_command(&args).output().unwrap();
        (out.status.success(), output_text(&out))
    };
    let md = tmp.path().join("report.md");
    let json = tmp.path().join("a.json");
    let (ok, out) = eval(&ckpt, &["--markdown", md.to_str().unwrap()], &json);
    assert!(ok, "{out}");
    eprintln!("{out}");
    assert!(out.contains("tasks [\"reach\"]"), "{out}");
    // The embedded suite's table, with the environment named in its caption.
    let report = std::fs::read_to_string(&md).unwrap();
    assert!(
        report.contains("(K = 2, 3 trials per task, remote environment `reach`)"),
        "{report}"
    );
    assert!(
        report.contains(
            "| task | trials | success rate | SR 95% CI (Wilson) | stage score | stage completion |"
        ),
        "{report}"
    );
    assert!(report.contains("| reach | 3 | "), "{report}");
    assert!(report.contains("| **average** | 3 | "), "{report}");
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(results[0]["task"], "reach");
    assert_eq!(results[0]["trials"], 3);
    assert_eq!(results[0]["stage_completion"].as_array().unwrap().len(), 1);

    // The trials are seeded on both sides of the bridge: the same results again, here with
    // the connection from a [zenoh] table (as an actor's TOML has it).
    let json2 = tmp.path().join("b.json");
    let toml = tmp.path().join("zenoh.toml");
    std::fs::write(
        &toml,
        format!("[zenoh]\nmode = \"client\"\nconnect = [\"{endpoint}\"]\n"),
    )
    .unwrap();
    let (ok, out) = eval(
        &ckpt,
        &["--threads", "4", "--zenoh-config", toml.to_str().unwrap()],
        &json2,
    );
    assert!(ok, "{out}");
    assert!(out.contains("--threads ignored"), "{out}");
    assert_eq!(
        std::fs::read(&json).unwrap(),
        std::fs::read(&json2).unwrap()
    );

    // What does not fit is refused before any trial, by name.
    let (ok, out) = eval(&ckpt, &["--task", "fly"], &json2);
    assert!(!ok);
    assert!(
        out.contains("does not serve task `fly`; it serves [\"reach\"]"),
        "{out}"
    );
    let other = tmp.path().join("obs5");
    checkpoint(&other, 5);
    let (ok, out) = eval(&other, &[], &json2);
    assert!(!ok);
    assert!(
        out.contains("task `reach` has obs 6 / action 3, the policy takes obs 5 / action 3"),
        "{out}"
    );
    let out = Proc::foresight_command(&[
        "eval",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--env",
        "robot",
    ])
    .output()
    .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("use `sim` or `remote:NAME`"), "{stderr}");
}
