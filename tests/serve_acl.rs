//! The policy server in the cluster's access control, over real Zenoh on loopback: a
//! `foresight router` with mutual TLS and the per-role rules, a `foresight serve` process with
//! the `policy` certificate of `foresight certs init`. A client with the `policy-client`
//! certificate gets its chunks; one with the actor's certificate is refused (its queries are
//! dropped at the router, no server hears them), and a server with the actor's certificate
//! cannot serve `<ns>/policy/**` at all. With a Python with eclipse-zenoh (FORESIGHT_PYTHON, as
//! .ci/run sets it), examples/python/policy_client.py does the same with `--certs`.

mod support;

use foresight_actor::serve::request;
use foresight_common::config::ZenohConfig;
use foresight_common::tls::{CertOptions, init_certs};
use foresight_policy::{Normalizer, PolicyConfig, Trainer, save_checkpoint};
use std::path::Path;
use std::time::Duration;
use support::*;

/// The variables that give a `foresight` process `role`'s certificate from `dir`.
/// A client session with `role`'s certificate.
fn client(endpoint: &str, ns: &str, dir: &Path, role: &str) -> zenoh::Session {
    let mut z = ZenohConfig::client(&[endpoint]);
    z.namespace = ns.to_string();
    z.raw
        .insert("connect/timeout_ms".into(), serde_json::json!(3000));
    z.raw
        .insert("connect/exit_on_failure".into(), serde_json::json!(true));
    with_certificate(&mut z, dir, role);
    z.open()
        .unwrap_or_else(|e| panic!("the {role} certificate cannot connect: {e:#}"))
}

/// `foresight serve --name NAME` of `ckpt` through the router, with `role`'s certificate.
fn serve(endpoint: &str, ns: &str, dir: &Path, role: &str, name: &str, ckpt: &Path) -> Proc {
    let mut cmd = Proc::foresight_command(&[
        "serve",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--name",
        name,
        "--router",
        endpoint,
        "--namespace",
        ns,
        "--metrics",
        "127.0.0.1:0",
    ]);
    tls_env(&mut cmd, Some(dir), role);
    let p = Proc::spawn(&format!("serve:{name}"), cmd);
    p.wait_line("serving on", Duration::from_secs(60));
    p
}

fn act(
    session: &zenoh::Session,
    ns: &str,
    name: &str,
    timeout: Duration,
) -> anyhow::Result<serde_json::Value> {
    let body = serde_json::json!({
        "schema_version": 1, "task": "reach", "observation": [0.1, -0.2, 0.3, 0.0], "seed": 1,
    });
    let bytes = request(
        session,
        ns,
        name,
        "act",
        serde_json::to_vec(&body)?,
        timeout,
    )?;
    Ok(serde_json::from_slice(&bytes)?)
}

#[test]
fn policy_client_certificate_is_served_and_actor_certificate_is_refused() {
    let tmp = TempDir::new("serve-acl");
    // Certificates as a deployment from before the policy roles has them, then its init step
    // (`certs init --if-missing`) again: the two new pairs from the same CA, the rest kept.
    let certs = tmp.path().join("certs");
    init_certs(&certs, &CertOptions::default()).unwrap();
    let kept = |d: &Path| {
        ["ca.pem", "ca.key", "actor.pem", "router.key"].map(|f| std::fs::read(d.join(f)).unwrap())
    };
    let before = kept(&certs);
    for f in [
        "policy.pem",
        "policy.key",
        "policy-client.pem",
        "policy-client.key",
    ] {
        std::fs::remove_file(certs.join(f)).unwrap();
    }
    let out = Proc::foresight_command(&["certs", "init", certs.to_str().unwrap(), "--if-missing"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(text.matches("wrote ").count(), 4, "{text}");
    assert!(text.contains("policy-client.key"), "{text}");
    assert_eq!(kept(&certs), before);
    let ckpt = tmp.path().join("ckpt");
    let config = PolicyConfig::new(3, 4, vec!["reach".into()])
        .with_horizon(4)
        .with_d_model(16)
        .with_depth(1)
        .with_nfe(2);
    save_checkpoint(
        &Trainer::new(config, Normalizer::identity(4, 3)).unwrap(),
        &ckpt,
    )
    .unwrap();

    let ns = namespace("serveacl");
    let (_router, endpoint) = Proc::router_with(
        Some(&certs),
        &ns,
        &[("FORESIGHT_ROUTER__ACCESS_CONTROL__ENABLED", "true")],
    );

    let _server = serve(&endpoint, &ns, &certs, "policy", "arm", &ckpt);
    let robot = client(&endpoint, &ns, &certs, "policy-client");
    let reply = act(&robot, &ns, "arm", Duration::from_secs(20))
        .expect("the policy-client certificate gets an answer");
    assert!(reply.get("error").is_none(), "{reply}");
    let rows = reply["actions"].as_array().expect("an `actions` chunk");
    assert_eq!(rows.len(), 4, "{reply}");
    assert!(
        rows.iter().all(|r| r.as_array().map(Vec::len) == Some(3)),
        "{reply}"
    );
    let info = request(
        &robot,
        &ns,
        "arm",
        "info",
        br#"{"schema_version": 1}"#.to_vec(),
        Duration::from_secs(5),
    )
    .unwrap();
    let info: serde_json::Value = serde_json::from_slice(&info).unwrap();
    assert_eq!(info["tasks"], serde_json::json!(["reach"]));

    // The actor's certificate reaches the router (TLS is fine) but not the policy server.
    let actor = client(&endpoint, &ns, &certs, "actor");
    let err = act(&actor, &ns, "arm", Duration::from_secs(3))
        .expect_err("the actor certificate must be refused on <ns>/policy/**")
        .to_string();
    assert!(err.contains("no policy server answered"), "{err}");
    // ... while the server still answers its client.
    act(&robot, &ns, "arm", Duration::from_secs(5)).expect("the client is still served");

    // The Python client (examples/python/policy_client.py --certs) the same way, when there is
    // a Python with eclipse-zenoh: chunks with the policy-client certificate, none with the
    // actor's.
    match python_with("zenoh") {
        None => {
            eprintln!(
                "SKIPPED the Python client: no Python with eclipse-zenoh (set FORESIGHT_PYTHON; \
                 .ci/run installs one)"
            );
            assert!(
                std::env::var("CI_REQUIRE_PYTHON_ZENOH").is_err(),
                "CI requires the Python policy client over TLS to run"
            );
        }
        Some(python) => {
            let run = |cert: &str| {
                let out = std::process::Command::new(&python)
                    .arg(concat!(
                        env!("CARGO_MANIFEST_DIR"),
                        "/examples/python/policy_client.py"
                    ))
                    .args(["--router", &endpoint, "--namespace", &ns, "--name", "arm"])
                    .args(["--certs", certs.to_str().unwrap(), "--cert", cert])
                    .args(["--timeout", "3", "--demo", "--chunks", "3", "--hz", "50"])
                    .output()
                    .unwrap();
                let text = output_text(&out);
                (out.status.success(), text)
            };
            let (ok, text) = run("policy-client");
            assert!(ok, "{text}");
            assert!(text.contains("task reach"), "{text}");
            let (ok, text) = run("actor");
            assert!(!ok, "{text}");
            assert!(text.contains("no policy server answered"), "{text}");
        }
    }

    // A server with the actor's certificate cannot serve: its queryable never reaches clients.
    let _rogue = serve(&endpoint, &ns, &certs, "actor", "rogue", &ckpt);
    let err = act(&robot, &ns, "rogue", Duration::from_secs(3))
        .expect_err("a server with the actor certificate must not be reachable")
        .to_string();
    assert!(err.contains("no policy server answered"), "{err}");
}
