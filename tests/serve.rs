//! `foresight serve` over real Zenoh: a checkpoint trained with `foresight train` on an imported
//! LeRobotDataset, served by the binary through a real router; a Rust client and, when a Python
//! with eclipse-zenoh is there, examples/python/policy_client.py get chunks and every bad
//! request an error reply, with the server still serving after all of them.

mod support;

use foresight_actor::serve::{ActReply, request};
use foresight_common::config::ZenohConfig;
use std::process::Command;
use std::time::Duration;
use support::*;

fn body(v: serde_json::Value) -> Vec<u8> {
    serde_json::to_vec(&v).unwrap()
}

#[test]
fn serve_answers_chunks_and_refuses_bad_requests_over_zenoh() {
    let tmp = TempDir::new("serve");
    let ckpt = trained_on_imported_fixture(tmp.path());
    let ns = namespace("serve");
    let (_router, endpoint) = Proc::router(&ns);
    let mut server = Proc::foresight(
        "serve",
        &[
            "serve",
            "--checkpoint",
            ckpt.to_str().unwrap(),
            "--router",
            &endpoint,
            "--namespace",
            &ns,
            "--name",
            "arm",
            "--k",
            "4",
            "--metrics",
            "127.0.0.1:0",
            "--set",
            "max_k=16",
        ],
    );
    let line = server.wait_line("serving on", Duration::from_secs(60));
    assert!(
        line.contains("tasks [\"open_the_drawer\", \"pick_up_the_red_cube\"], obs 4, action 3"),
        "{line}"
    );
    assert!(line.contains(&format!("{ns}/policy/arm/*")), "{line}");

    let mut z = ZenohConfig::client(&[&endpoint]);
    z.namespace = ns.clone();
    let session = z.open().unwrap();
    let t = Duration::from_secs(10);
    let ask = |op: &str, payload: Vec<u8>| -> serde_json::Value {
        let bytes = request(&session, &ns, "arm", op, payload, t).unwrap();
        serde_json::from_slice(&bytes).unwrap()
    };

    let info = ask("info", body(serde_json::json!({"schema_version": 1})));
    assert_eq!(
        info["tasks"],
        serde_json::json!(["open_the_drawer", "pick_up_the_red_cube"])
    );
    assert_eq!(
        (info["obs_dim"].as_u64(), info["action_dim"].as_u64()),
        (Some(4), Some(3))
    );
    assert_eq!(
        (info["horizon"].as_u64(), info["k"].as_u64()),
        (Some(4), Some(4))
    );
    assert_eq!(info["policy_version"]["step"], 20);

    // A chunk: H rows of action_dim, the potential of each step, K = the server's default,
    // the chunk potential the mean of the chosen candidate's, the same reply for one seed.
    let act = |task: &str, obs: serde_json::Value, extra: serde_json::Value| {
        let mut v = serde_json::json!({"schema_version": 1, "task": task, "observation": obs});
        for (k, x) in extra.as_object().unwrap() {
            v[k] = x.clone();
        }
        ask("act", body(v))
    };
    let r = act(
        "pick_up_the_red_cube",
        serde_json::json!([0.0, 1.0, 0.5, -0.5]),
        serde_json::json!({"seed": 5, "request_id": "r1"}),
    );
    let reply: ActReply = serde_json::from_value(r.clone()).unwrap_or_else(|e| panic!("{e}: {r}"));
    assert_eq!(reply.actions.len(), 4);
    assert!(reply.actions.iter().all(|a| a.len() == 3));
    assert_eq!(
        (reply.potential.len(), reply.scores.len(), reply.k),
        (4, 4, 4)
    );
    assert!(reply.chosen < 4);
    let mean = reply.potential.iter().sum::<f32>() / 4.0;
    assert!((reply.chunk_potential - mean).abs() < 1e-5);
    assert!((reply.scores[reply.chosen] - mean).abs() < 1e-4);
    assert_eq!(reply.request_id.as_deref(), Some("r1"));
    assert_eq!(reply.policy_version.step, 20);
    assert_eq!(reply.policy_version.content_hash.len(), 64);
    let again = act(
        "pick_up_the_red_cube",
        serde_json::json!([0.0, 1.0, 0.5, -0.5]),
        serde_json::json!({"seed": 5}),
    );
    assert_eq!(again["actions"], r["actions"]);
    let k8 = act(
        "open_the_drawer",
        serde_json::json!([0.0, 0.0, 0.0, 0.0]),
        serde_json::json!({"k": 8}),
    );
    assert_eq!(k8["scores"].as_array().unwrap().len(), 8, "{k8}");

    // Every bad request: an error reply that says what is wrong; nothing else.
    let refused = |payload: Vec<u8>, needle: &str| {
        let bytes = request(&session, &ns, "arm", "act", payload, t).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        let e = v["error"]
            .as_str()
            .unwrap_or_else(|| panic!("no error: {v}"));
        assert!(e.contains(needle), "`{needle}` not in: {e}");
        assert!(v.get("actions").is_none());
    };
    let ok_obs = serde_json::json!([0.0, 0.0, 0.0, 0.0]);
    let req = |obs: serde_json::Value, task: &str, extra: &str| {
        format!(r#"{{"schema_version":1,"task":"{task}","observation":{obs}{extra}}}"#).into_bytes()
    };
    refused(
        req(serde_json::json!([0.0, 0.0, 0.0]), "open_the_drawer", ""),
        "observation has 3 values, the policy takes obs_dim = 4",
    );
    refused(
        b"{\"schema_version\":1,\"task\":\"open_the_drawer\",\"observation\":[0,NaN,0,0]}".to_vec(),
        "must be finite",
    );
    // Finite in JSON, infinite as float32.
    refused(
        req(
            serde_json::json!([0.0, 1e39, 0.0, 0.0]),
            "open_the_drawer",
            "",
        ),
        "observation[1] is 1e39",
    );
    refused(
        req(ok_obs.clone(), "cube_stack", ""),
        "task `cube_stack` is not one of this policy's tasks",
    );
    refused(req(ok_obs.clone(), "open_the_drawer", ",\"k\":0"), "k is 0");
    refused(
        req(ok_obs.clone(), "open_the_drawer", ",\"k\":17"),
        "1..=16 (max_k)",
    );
    refused(
        b"{\"schema_version\":2,\"task\":\"open_the_drawer\",\"observation\":[0,0,0,0]}".to_vec(),
        "serve schema 2",
    );
    refused(
        req(ok_obs.clone(), "open_the_drawer", ",\"joints\":[1]"),
        "unknown field `joints`",
    );
    refused(
        req(
            ok_obs.clone(),
            "open_the_drawer",
            &format!(",\"request_id\":\"{}\"", "x".repeat(200)),
        ),
        "request_id has 200 bytes",
    );
    refused(b"\xff\xfe not json".to_vec(), "not a valid act request");
    refused(Vec::new(), "not a valid act request");
    refused(vec![b' '; (1 << 20) + 1], "at most 1048576");
    let bytes = request(&session, &ns, "arm", "reload", b"{}".to_vec(), t).unwrap();
    assert!(String::from_utf8_lossy(&bytes).contains("unknown operation `reload`"));

    // Still serving, and it counted what it refused.
    let r = act("open_the_drawer", ok_obs.clone(), serde_json::json!({}));
    assert_eq!(r["actions"].as_array().unwrap().len(), 4, "{r}");
    assert!(server.alive());
    let metrics: std::net::SocketAddr = line
        .split("metrics on http://")
        .nth(1)
        .and_then(|r| r.split('/').next())
        .unwrap()
        .parse()
        .unwrap();
    let text = foresight_common::metrics::scrape(metrics).unwrap();
    let count = |op: &str, outcome: &str| {
        foresight_common::metrics::sample_value(
            &text,
            "foresight_serve_requests_total",
            &[("op", op), ("outcome", outcome)],
        )
        .unwrap_or(0.0)
    };
    assert_eq!(count("act", "refused"), 12.0, "{text}");
    assert_eq!(count("other", "refused"), 1.0, "{text}");
    assert_eq!(count("act", "ok"), 4.0, "{text}");

    if let Some(python) = python_with("zenoh") {
        let mut cmd = Command::new(python);
        cmd.arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/python/policy_client.py"
        ))
        .args([
            "--router",
            &endpoint,
            "--namespace",
            &ns,
            "--name",
            "arm",
            "--timeout",
            "10",
            "--check",
            "--demo",
            "--chunks",
            "5",
            "--hz",
            "50",
        ]);
        let client = Proc::spawn("policy_client", cmd);
        client.wait_line("policy client checks passed", Duration::from_secs(60));
        let line = client.wait_line("async control loop", Duration::from_secs(60));
        assert!(line.contains("K 4, policy step 20"), "{line}");
        assert!(server.alive());
    } else {
        eprintln!(
            "SKIPPED the Python client: no Python with eclipse-zenoh (set FORESIGHT_PYTHON; \
             .ci/run installs one)"
        );
        assert!(
            std::env::var("CI_REQUIRE_PYTHON_ZENOH").is_err(),
            "CI requires the Python policy client test to run"
        );
    }
}
