//! Transport security of issue 13 over real Zenoh on loopback: a `foresight router` process
//! with TLS (mutual authentication) and the per-role access-control rules, certificates from
//! `foresight certs init`'s library function. A client without a certificate, with a plain TCP
//! endpoint or with a certificate of another CA cannot connect; an actor's certificate cannot
//! publish weights, acks or labeled episodes (nothing reaches the subscribers), while the
//! legitimate flow (raw episode -> a real labeler process -> learner, weights put and get,
//! acks) works through the same router. The same holds on a QUIC router (`quic/`, the compose
//! cluster's links).

mod support;

use foresight_common::config::ZenohConfig;
use foresight_common::protocol::{Keys, LabeledEpisode, RawEpisode, WeightsMsg, WireMessage};
use foresight_common::tls::{CertOptions, init_certs};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use support::*;
use zenoh::Wait;

/// `foresight certs init`'s output, made once per test process.
fn certs() -> &'static Path {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("foresight-test-certs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let opts = CertOptions {
            actors: vec!["a1".into(), "a2".into()],
            ..Default::default()
        };
        init_certs(&dir, &opts).unwrap();
        dir
    })
}

/// The variables that give a `foresight` process `role`'s certificate from `dir`.
fn tls_env(dir: &Path, role: &str) -> Vec<(&'static str, String)> {
    let f = |n: String| dir.join(n).display().to_string();
    vec![
        ("FORESIGHT_ZENOH__TLS__CA", f("ca.pem".into())),
        ("FORESIGHT_ZENOH__TLS__CERT", f(format!("{role}.pem"))),
        ("FORESIGHT_ZENOH__TLS__KEY", f(format!("{role}.key"))),
    ]
}

/// A TLS router (router certificate), with the access-control rules when `acl`.
fn tls_router(ns: &str, acl: bool) -> (Proc, String, std::net::SocketAddr) {
    tls_router_with(ns, acl, &[])
}

/// [`tls_router`] with more arguments, e.g. `--config FILE`.
fn tls_router_with(ns: &str, acl: bool, more: &[&str]) -> (Proc, String, std::net::SocketAddr) {
    secure_router(ns, acl, "tls", more)
}

/// A router (router certificate) listening on `protocol` (`tls` or `quic`), with the
/// access-control rules when `acl`.
fn secure_router(
    ns: &str,
    acl: bool,
    protocol: &str,
    more: &[&str],
) -> (Proc, String, std::net::SocketAddr) {
    let endpoint = format!("{protocol}/127.0.0.1:{}", free_port());
    let mut args = vec![
        "router",
        "--listen",
        endpoint.as_str(),
        "--metrics",
        "127.0.0.1:0",
        "--namespace",
        ns,
    ];
    args.extend_from_slice(more);
    let mut cmd = Proc::foresight_command(&args);
    for (k, v) in tls_env(certs(), "router") {
        cmd.env(k, v);
    }
    if acl {
        cmd.env("FORESIGHT_ROUTER__ACCESS_CONTROL__ENABLED", "true");
    }
    let router = Proc::spawn("router", cmd);
    let metrics = router.metrics_addr();
    (router, endpoint, metrics)
}

/// The router's count of live `service` tokens.
fn alive(router: std::net::SocketAddr, service: &str) -> f64 {
    let text = foresight_common::metrics::scrape(router).unwrap_or_default();
    foresight_common::metrics::sample_value(
        &text,
        "foresight_router_alive_services",
        &[("service", service)],
    )
    .unwrap_or(0.0)
}

/// A client config of `endpoint` that gives up after 3 s instead of waiting for ever.
fn bounded_client(endpoint: &str, ns: &str) -> ZenohConfig {
    let mut z = ZenohConfig::client(&[endpoint]);
    z.namespace = ns.to_string();
    z.raw
        .insert("connect/timeout_ms".into(), serde_json::json!(3000));
    z.raw
        .insert("connect/exit_on_failure".into(), serde_json::json!(true));
    z
}

/// A client with `role`'s certificate from `dir`.
fn with_cert(mut z: ZenohConfig, dir: &Path, role: &str) -> ZenohConfig {
    z.tls.ca = Some(dir.join("ca.pem"));
    z.tls.cert = Some(dir.join(format!("{role}.pem")));
    z.tls.key = Some(dir.join(format!("{role}.key")));
    z
}

/// A client that trusts the cluster's CA but has no certificate of its own cannot open a
/// session on `endpoint`.
fn refused_without_a_certificate(endpoint: &str, ns: &str) {
    let mut no_cert = bounded_client(endpoint, ns);
    no_cert.raw.insert(
        "transport/link/tls/root_ca_certificate".into(),
        serde_json::json!(certs().join("ca.pem").display().to_string()),
    );
    let e = no_cert
        .open()
        .expect_err("a client without a certificate connected");
    eprintln!("{endpoint}, no certificate: {e:#}");
}

fn session(endpoint: &str, ns: &str, role: &str) -> (zenoh::Session, Keys) {
    let z = with_cert(bounded_client(endpoint, ns), certs(), role);
    let s = z
        .open()
        .unwrap_or_else(|e| panic!("the {role} certificate cannot connect: {e:#}"));
    (s, z.keys().unwrap())
}

/// The payloads a subscriber heard.
type Heard = Arc<Mutex<Vec<Vec<u8>>>>;

/// Every payload heard on `key`.
fn collect(s: &zenoh::Session, key: &str) -> (zenoh::pubsub::Subscriber<()>, Heard) {
    let got: Heard = Arc::default();
    let g = got.clone();
    let sub = s
        .declare_subscriber(key)
        .callback(move |sample| g.lock().unwrap().push(sample.payload().to_bytes().to_vec()))
        .wait()
        .unwrap();
    (sub, got)
}

fn heard(got: &Mutex<Vec<Vec<u8>>>, payload: &[u8]) -> bool {
    got.lock().unwrap().iter().any(|p| p == payload)
}

/// Puts `payload` on `key` from `s` until `got` has it (subscriptions take a moment to reach
/// the router); true when it arrived within 20 s.
fn deliver(s: &zenoh::Session, key: &str, payload: &[u8], got: &Mutex<Vec<Vec<u8>>>) -> bool {
    wait_for(Duration::from_secs(20), || {
        s.put(key, payload.to_vec()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(100));
        heard(got, payload).then_some(())
    })
    .is_some()
}

#[test]
fn without_a_certificate_of_the_ca_nothing_connects() {
    let ns = namespace("tc");
    let (_router, endpoint, _) = tls_router(&ns, false);
    let start = Instant::now();

    // TLS that trusts the router but has no certificate of its own.
    refused_without_a_certificate(&endpoint, &ns);

    // Plain TCP on the TLS port.
    let port = endpoint.rsplit(':').next().unwrap();
    let plain = bounded_client(&format!("tcp/127.0.0.1:{port}"), &ns);
    assert!(plain.open().is_err(), "a plain TCP client connected");

    // A certificate of another CA (what `foresight certs init` makes elsewhere).
    let rogue = TempDir::new("rogue-ca");
    init_certs(rogue.path(), &CertOptions::default()).unwrap();
    let mut other = with_cert(bounded_client(&endpoint, &ns), rogue.path(), "actor");
    other.tls.ca = Some(certs().join("ca.pem"));
    assert!(
        other.open().is_err(),
        "a certificate of another CA connected"
    );
    assert!(start.elapsed() < Duration::from_secs(60));

    // The control: the cluster's own actor certificate connects and talks to a learner.
    let (actor, keys) = session(&endpoint, &ns, "actor");
    let (learner, _) = session(&endpoint, &ns, "learner");
    let (_sub, got) = collect(&actor, &keys.ack("a1"));
    assert!(
        deliver(&learner, &keys.ack("a1"), b"ack over tls", &got),
        "a learner's ack never reached the actor over TLS"
    );
}

/// QUIC (the compose cluster's links, TLS 1.3 inside quinn) authenticates and obeys the rules
/// as TLS over TCP does: no certificate, no session; the actor's certificate cannot put
/// weights; the learner's acks reach the actor.
#[test]
fn quic_links_are_mutually_authenticated_and_obey_the_rules() {
    let ns = namespace("tq");
    let (_router, endpoint, _) = secure_router(&ns, true, "quic", &[]);
    assert!(endpoint.starts_with("quic/"));

    refused_without_a_certificate(&endpoint, &ns);

    let (actor, keys) = session(&endpoint, &ns, "actor");
    let (learner, _) = session(&endpoint, &ns, "learner");
    let (hostile, _) = session(&endpoint, &ns, "actor");
    let (_a, acks_got) = collect(&actor, &keys.ack("a1"));
    assert!(
        deliver(&learner, &keys.ack("a1"), b"ack over quic", &acks_got),
        "a learner's ack never reached the actor over QUIC"
    );
    // The learner's own weights reach the actor; the actor certificate's never do.
    let (_w, weights_got) = collect(&actor, &keys.weights_latest());
    assert!(
        deliver(
            &learner,
            &keys.weights_latest(),
            b"learner weights",
            &weights_got
        ),
        "the learner's weights never reached the actor over QUIC"
    );
    for _ in 0..20 {
        hostile
            .put(keys.weights_latest(), b"forged weights".to_vec())
            .wait()
            .unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        !heard(&weights_got, b"forged weights"),
        "an actor certificate's weights reached a subscriber over QUIC"
    );
}

#[test]
fn an_actor_certificate_cannot_publish_weights_acks_or_labels() {
    let ns = namespace("ta");
    let (_router, endpoint, router_metrics) = tls_router(&ns, true);
    let hold = TempDir::new("tls-hold");
    let mut cmd = Proc::labeler_command(&endpoint, &ns, hold.path(), &[]);
    for (k, v) in tls_env(certs(), "labeler") {
        cmd.env(k, v);
    }
    let labeler = Proc::spawn("labeler", cmd);
    labeler.metrics_addr();

    let (learner, keys) = session(&endpoint, &ns, "learner");
    let (actor, _) = session(&endpoint, &ns, "actor");
    let (hostile, _) = session(&endpoint, &ns, "actor");
    let publisher = foresight_learner::WeightsPublisher::start(&learner, &keys, 2).unwrap();
    let (_w, weights_got) = collect(&actor, &keys.weights_latest());
    let (_a, acks_got) = collect(&actor, &keys.ack("a1"));
    let (_l, labeled_got) = collect(&learner, &keys.labeled_episodes_all());

    // The legitimate flow: a raw episode through the real labeler to the learner ...
    let raw = RawEpisode {
        actor_id: "a1".into(),
        episode: sim_episode(&uuid::Uuid::new_v4().to_string(), "a1", 6, true),
        finished_unix_ms: 1,
    }
    .encode();
    let labeled = wait_for(Duration::from_secs(30), || {
        actor
            .put(keys.raw_episode("a1"), raw.clone())
            .wait()
            .unwrap();
        std::thread::sleep(Duration::from_millis(200));
        let got = labeled_got.lock().unwrap();
        got.iter()
            .find_map(|p| LabeledEpisode::decode("k", p).ok())
            .map(|l| l.actor_id)
    });
    assert_eq!(
        labeled.as_deref(),
        Some("a1"),
        "no labeled episode reached the learner through the TLS + ACL router"
    );
    // The labeler's liveliness token passes the rules (the router counts it) ...
    assert!(
        wait_for(Duration::from_secs(10), || (alive(
            router_metrics,
            "labeler"
        ) >= 1.0)
            .then_some(()))
        .is_some(),
        "the labeler's liveliness token never reached the router"
    );
    // ... acks and weights from the learner to the actor, and a get of the latest version.
    assert!(
        deliver(&learner, &keys.ack("a1"), b"real ack 1", &acks_got),
        "the learner's ack never reached the actor"
    );
    let mut version = 0;
    let publish = |v: u64| {
        let m = WeightsMsg::new(v, v, "tls".into(), vec![v as u8; 16]);
        publisher.publish(&m).unwrap();
        m.encode()
    };
    let arrived = wait_for(Duration::from_secs(20), || {
        version += 1;
        let bytes = publish(version);
        std::thread::sleep(Duration::from_millis(100));
        heard(&weights_got, &bytes).then_some(())
    });
    assert!(
        arrived.is_some(),
        "the learner's weights never reached the actor"
    );
    let replies = actor
        .get(keys.weights_latest())
        .timeout(Duration::from_secs(5))
        .wait()
        .unwrap();
    let reply = replies
        .recv()
        .expect("no reply to a get of the latest weights");
    assert!(reply.result().is_ok(), "the weights query failed");

    // The attacks, from an actor's certificate: weights, an ack, a labeled episode.
    let forged_weights = WeightsMsg::new(1_000_000_000_000, 1, "tls".into(), vec![7; 16]).encode();
    let forged_labeled = b"forged labeled episode".to_vec();
    for _ in 0..10 {
        hostile
            .put(keys.weights_latest(), forged_weights.clone())
            .wait()
            .unwrap();
        hostile
            .put(keys.ack("a1"), b"forged ack".to_vec())
            .wait()
            .unwrap();
        hostile
            .put(keys.labeled_episode("a1"), forged_labeled.clone())
            .wait()
            .unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    // A liveliness token in the learner's name, from an actor's certificate.
    let _fake_token = hostile
        .liveliness()
        .declare_token(keys.alive("learner", "fake"))
        .wait()
        .unwrap();
    // Real messages sent after the attacks still arrive, so the forged ones had their chance.
    assert!(
        deliver(&learner, &keys.ack("a1"), b"real ack 2", &acks_got),
        "the learner's second ack never arrived"
    );
    version += 1;
    let last = publish(version);
    assert!(
        wait_for(Duration::from_secs(10), || heard(&weights_got, &last)
            .then_some(()))
        .is_some(),
        "the learner's last weights never arrived"
    );
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        !heard(&weights_got, &forged_weights),
        "weights from an actor's certificate reached a subscriber"
    );
    assert!(
        !heard(&acks_got, b"forged ack"),
        "an ack from an actor's certificate reached a subscriber"
    );
    assert!(
        !heard(&labeled_got, &forged_labeled),
        "a labeled episode from an actor's certificate reached the learner"
    );
    assert_eq!(
        alive(router_metrics, "learner"),
        0.0,
        "an actor's certificate declared a learner's liveliness token"
    );
    // An actor can't serve weights either: its queryable is never asked.
    let asked = Arc::new(Mutex::new(0usize));
    let a = asked.clone();
    let _q = hostile
        .declare_queryable(keys.weights_version(999))
        .callback(move |_| *a.lock().unwrap() += 1)
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let replies = actor
        .get(keys.weights_version(999))
        .timeout(Duration::from_secs(2))
        .wait()
        .unwrap();
    while replies.recv().is_ok() {}
    assert_eq!(
        *asked.lock().unwrap(),
        0,
        "an actor's queryable answered a weights query"
    );
    drop(labeler);
}

/// The env bridge (docs/env-bridge.md) under the rules: the `env` certificate serves
/// `<ns>/env/**` to actors; an actor's certificate can't serve it (a rogue env server is never
/// asked) and a labeler's can't query it.
#[test]
fn only_the_env_certificate_serves_the_env_bridge() {
    let ns = namespace("te");
    let (_router, endpoint, _) = tls_router(&ns, true);
    let (env, keys) = session(&endpoint, &ns, "env");
    let (actor, _) = session(&endpoint, &ns, "actor");
    let (rogue, _) = session(&endpoint, &ns, "actor");
    let (labeler, _) = session(&endpoint, &ns, "labeler");
    let key = format!("{}/env/reach/reset", keys.namespace);
    let serve = |s: &zenoh::Session, answer: &'static str| {
        let asked = Arc::new(Mutex::new(0usize));
        let a = asked.clone();
        let q = s
            .declare_queryable(&key)
            .callback(move |query| {
                *a.lock().unwrap() += 1;
                let k = query.key_expr().clone();
                query.reply(k, answer).wait().unwrap();
            })
            .wait()
            .unwrap();
        (q, asked)
    };
    let (_q1, env_asked) = serve(&env, "env");
    let (_q2, rogue_asked) = serve(&rogue, "rogue");
    let answers = |s: &zenoh::Session| -> Vec<String> {
        let replies = s
            .get(&key)
            .target(zenoh::query::QueryTarget::All)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(Duration::from_secs(2))
            .wait()
            .unwrap();
        let mut out = Vec::new();
        while let Ok(r) = replies.recv() {
            if let Ok(sample) = r.result() {
                out.push(sample.payload().try_to_string().unwrap().into_owned());
            }
        }
        out
    };
    let got = wait_for(Duration::from_secs(20), || {
        let a = answers(&actor);
        (!a.is_empty()).then_some(a)
    });
    assert_eq!(
        got,
        Some(vec!["env".to_string()]),
        "the actor did not get exactly the env server's answer"
    );
    assert_eq!(
        answers(&labeler),
        Vec::<String>::new(),
        "a labeler queried the env bridge"
    );
    assert_eq!(
        *rogue_asked.lock().unwrap(),
        0,
        "an actor's certificate served the env bridge"
    );
    assert!(*env_asked.lock().unwrap() >= 1);
}

/// Actors with certificates of their own (`certs init --actor a1 --actor a2`,
/// `access_control.actor_ids`): each puts and hears only its own episodes and acks, and still
/// gets weights.
#[test]
fn an_actor_id_certificate_is_confined_to_its_own_keys() {
    let ns = namespace("ti");
    let dir = TempDir::new("tls-router-cfg");
    let cfg = dir.path().join("router.toml");
    std::fs::write(
        &cfg,
        "[access_control]\nenabled = true\nactor_ids = [\"a1\", \"a2\"]\n",
    )
    .unwrap();
    let (_router, endpoint, _) = tls_router_with(&ns, false, &["--config", cfg.to_str().unwrap()]);
    let (a1, keys) = session(&endpoint, &ns, "actor.a1");
    let (a2, _) = session(&endpoint, &ns, "actor.a2");
    let (learner, _) = session(&endpoint, &ns, "learner");
    let (labeler, _) = session(&endpoint, &ns, "labeler");
    let (_r, raw_got) = collect(&labeler, &keys.raw_episodes_all());
    let (_s1, a1_acks) = collect(&a1, &keys.ack("a1"));
    let (_s2, a1_hears_a2) = collect(&a1, &keys.ack("a2"));
    let (_s3, a2_acks) = collect(&a2, &keys.ack("a2"));
    let (_w, a2_weights) = collect(&a2, &keys.weights_latest());

    assert!(
        deliver(&a1, &keys.raw_episode("a1"), b"a1 own", &raw_got),
        "a1's own episode"
    );
    assert!(
        deliver(&learner, &keys.ack("a1"), b"ack a1", &a1_acks),
        "a1's own ack"
    );
    assert!(
        deliver(&learner, &keys.ack("a2"), b"ack a2", &a2_acks),
        "a2's own ack"
    );
    assert!(
        deliver(&learner, &keys.weights_latest(), b"w", &a2_weights),
        "weights to a2"
    );
    for _ in 0..10 {
        a1.put(keys.raw_episode("a2"), b"a1 as a2".to_vec())
            .wait()
            .unwrap();
        learner
            .put(keys.ack("a2"), b"ack a2 again".to_vec())
            .wait()
            .unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(deliver(&a1, &keys.raw_episode("a1"), b"a1 after", &raw_got));
    assert!(deliver(&learner, &keys.ack("a2"), b"ack a2 last", &a2_acks));
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        !heard(&raw_got, b"a1 as a2"),
        "a1 published an episode as a2"
    );
    assert!(a1_hears_a2.lock().unwrap().is_empty(), "a1 heard a2's acks");
}

/// Actor replicas without fixed ids (compose's `--scale`) share a pool of slot certificates
/// (`certs init --actor-slots 2`, `actor.certificate_pool`): two `foresight actor` processes
/// claim `a1` and `a2` and connect with them through a router that confines slots
/// (`access_control.actor_slots = 2`, set by its variable); a third finds no free slot and
/// waits instead of connecting, and a restarted one takes its own slot back.
#[test]
fn actor_replicas_claim_distinct_slots_of_a_certificate_pool() {
    use foresight_common::tls::slot_actor_id;
    let dir = TempDir::new("tls-pool");
    let made = dir.path().join("ca");
    let opts = CertOptions {
        actors: (1..=2).map(slot_actor_id).collect(),
        ..Default::default()
    };
    init_certs(&made, &opts).unwrap();
    // The pool: ca.pem and the slots' pairs only, as the compose `certs` service copies them.
    let pool = dir.path().join("pool");
    std::fs::create_dir_all(&pool).unwrap();
    for f in [
        "ca.pem",
        "actor.a1.pem",
        "actor.a1.key",
        "actor.a2.pem",
        "actor.a2.key",
    ] {
        std::fs::copy(made.join(f), pool.join(f)).unwrap();
    }
    let ns = namespace("tp");
    let (_router, endpoint, rm) = Proc::router_metered(
        Some(&made),
        &ns,
        &[
            ("FORESIGHT_ROUTER__ACCESS_CONTROL__ENABLED", "true"),
            ("FORESIGHT_ROUTER__ACCESS_CONTROL__ACTOR_SLOTS", "2"),
        ],
    );
    let spool = |i: usize| dir.path().join(format!("spool{i}"));
    let actor = |i: usize| {
        let spool = spool(i).display().to_string();
        let mut cmd = Proc::foresight_command(&[
            "actor",
            "--router",
            &endpoint,
            "--namespace",
            &ns,
            "--metrics",
            "127.0.0.1:0",
            "--spool-dir",
            &spool,
        ]);
        // One host, three spools: the pool tells the holders apart by host and spool.
        cmd.env("FORESIGHT_ACTOR__CERTIFICATE_POOL", &pool);
        Proc::spawn(&format!("actor{i}"), cmd)
    };
    let slot_of = |i: usize| {
        std::fs::read_to_string(spool(i).with_extension("slot"))
            .ok()
            .map(|s| s.trim().to_string())
    };
    let mut first = actor(1);
    let _second = actor(2);
    let long = Duration::from_secs(60);
    wait_for(long, || (alive(rm, "actor") >= 2.0).then_some(()))
        .expect("both actors connect with their slot certificates");
    let mut slots = vec![slot_of(1).unwrap(), slot_of(2).unwrap()];
    slots.sort();
    assert_eq!(slots, ["a1", "a2"]);

    let mut third = actor(3);
    std::thread::sleep(Duration::from_secs(4));
    assert!(
        third.alive(),
        "the third actor exits instead of waiting for a slot"
    );
    assert_eq!(slot_of(3), None, "a third actor took a slot of two");
    assert_eq!(alive(rm, "actor"), 2.0);
    third.kill();

    // A restart (same spool, so the same remembered slot) takes its own slot back at once,
    // although its last heartbeat is fresh.
    let own = slot_of(1).unwrap();
    first.kill();
    wait_for(long, || (alive(rm, "actor") <= 1.0).then_some(())).expect("actor 1 gone");
    let _again = actor(1);
    wait_for(long, || (alive(rm, "actor") >= 2.0).then_some(()))
        .expect("the restarted actor connects again");
    assert_eq!(slot_of(1).unwrap(), own);
}
