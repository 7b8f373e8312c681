//! Weights over a real router process: versions reach actors, a late actor gets the latest at
//! once from the learner's queryable, corrupted weights are refused and the old ones kept; and
//! a service started with a bad config key exits with an error naming it.

mod support;

use foresight_actor::{Offer, WeightsDecoder, WeightsListener, WeightsMetrics, WeightsReceiver};
use foresight_common::config::ZenohConfig;
use foresight_common::metrics::ServiceMetrics;
use foresight_common::protocol::{SignedMessage, WeightsMsg, WireMessage};
use foresight_learner::WeightsPublisher;
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};
use support::*;
use zenoh::Wait;

struct Floats;
impl WeightsDecoder for Floats {
    type Model = Vec<f32>;
    fn model_config_hash(&self) -> String {
        "test-cfg".into()
    }
    fn decode(&self, msg: &WeightsMsg) -> Result<Vec<f32>, String> {
        let v: Vec<f32> = msg
            .payload
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        match v.iter().position(|x| !x.is_finite()) {
            Some(i) => Err(format!("parameter {i} is not finite")),
            None => Ok(v),
        }
    }
}

fn weights(version: u64, value: f32) -> WeightsMsg {
    let payload = [value; 16].iter().flat_map(|v| v.to_le_bytes()).collect();
    WeightsMsg::new(version, version * 10, "test-cfg".into(), payload).signed(&learner_key())
}

fn wait_version(r: &WeightsReceiver<Floats>, v: u64, timeout: Duration) -> bool {
    wait_for(timeout, || (r.version() == Some(v)).then_some(())).is_some()
}

/// A router, the client config through it, and a learner session with its publisher.
struct Setup {
    _router: Proc,
    z: ZenohConfig,
    keys: foresight_common::protocol::Keys,
    learner: zenoh::Session,
    publisher: WeightsPublisher,
}

fn setup(tag: &str) -> Setup {
    let ns = namespace(tag);
    let (_router, endpoint) = Proc::router(&ns);
    let mut z = ZenohConfig::client(&[&endpoint]);
    z.namespace = ns;
    let keys = z.keys().unwrap();
    let learner = z.open().unwrap();
    let publisher = WeightsPublisher::start(&learner, &keys, 3).unwrap();
    Setup {
        _router,
        z,
        keys,
        learner,
        publisher,
    }
}

#[test]
fn versions_reach_actors_and_late_actor_gets_latest_at_once() {
    let Setup {
        _router,
        z,
        keys,
        learner,
        publisher,
    } = setup("w");

    let actor = z.open().unwrap();
    let base = ServiceMetrics::new("actor");
    let early = Arc::new(WeightsReceiver::new(
        Floats,
        WeightsMetrics::new(&base),
        learner_verifier(),
    ));
    let _l1 =
        WeightsListener::start(&actor, &keys, early.clone(), Duration::from_millis(200)).unwrap();

    // Publish versions 1..=3 until each reaches the early actor (the subscription may take a
    // moment to propagate; the listener's query covers the first one).
    for v in 1..=3u64 {
        publisher.publish(&weights(v, v as f32)).unwrap();
        assert!(
            wait_version(&early, v, Duration::from_secs(20)),
            "version {v} never reached the actor (has {:?})",
            early.version()
        );
    }
    assert_eq!(early.current().unwrap().model[0], 3.0);

    // A corrupted version 4 is refused; 3 stays.
    let mut bad = weights(4, 4.0);
    bad.payload[3] ^= 0x55;
    learner
        .put(keys.weights_latest(), bad.encode())
        .wait()
        .unwrap();
    let refused = wait_for(Duration::from_secs(10), || {
        (base.refused_count(&keys.weights_latest(), "checksum") >= 1).then_some(())
    });
    assert!(refused.is_some(), "corrupted weights were not refused");
    assert_eq!(early.version(), Some(3));
    let nan = weights(5, f32::NAN);
    assert!(matches!(
        early.offer(&keys.weights_latest(), &nan),
        Offer::Refused {
            reason: "policy_check",
            ..
        }
    ));
    assert_eq!(early.version(), Some(3));

    // A late actor: the current version within 2 s of starting its listener.
    let late_session = z.open().unwrap();
    let late = Arc::new(WeightsReceiver::new(
        Floats,
        WeightsMetrics::new(&ServiceMetrics::new("actor")),
        learner_verifier(),
    ));
    let started = Instant::now();
    let _l2 = WeightsListener::start(
        &late_session,
        &keys,
        late.clone(),
        Duration::from_millis(100),
    )
    .unwrap();
    assert!(
        wait_version(&late, 3, Duration::from_secs(2)),
        "late actor did not get version 3 within 2 s"
    );
    eprintln!(
        "late actor had the latest weights after {:?}",
        started.elapsed()
    );

    // A get by version is answered for the kept versions.
    let replies = learner
        .get(keys.weights_version(2))
        .timeout(Duration::from_secs(2))
        .wait()
        .unwrap();
    let reply = replies.recv().expect("reply for version 2");
    let msg = WeightsMsg::decode("v/2", &reply.result().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(msg.version, 2);
    assert!(
        publisher.publish(&weights(2, 0.0)).is_err(),
        "versions must increase"
    );
}

/// A publication an actor never saw (lost on the way, as a TLS hop under a burst can lose one)
/// is made up by the listener's catch-up poll (`latest?after=<its version>`), which the learner
/// answers only when it has something newer.
#[test]
fn an_actor_that_missed_a_publication_catches_up_within_seconds() {
    let Setup {
        _router,
        z,
        keys,
        publisher,
        ..
    } = setup("wcatch");
    publisher.publish(&weights(1, 1.0)).unwrap();

    // Nothing newer than 1 yet: the poll gets no reply at all, so it costs no payload.
    let probe = z.open().unwrap();
    let poll = |after: u64| {
        probe
            .get(keys.weights_newer_than(after))
            .timeout(Duration::from_secs(2))
            .wait()
            .unwrap()
            .into_iter()
            .count()
    };
    let answered = wait_for(Duration::from_secs(10), || (poll(0) == 1).then_some(()));
    assert!(answered.is_some(), "the queryable never answered");
    assert_eq!(poll(1), 0, "a poll at the newest version must get no reply");

    // An actor that holds version 1 and subscribes only after version 2 was put: version 2
    // never reaches it by the subscription.
    let receiver = Arc::new(WeightsReceiver::new(
        Floats,
        WeightsMetrics::new(&ServiceMetrics::new("actor")),
        learner_verifier(),
    ));
    assert!(matches!(
        receiver.offer(&keys.weights_latest(), &weights(1, 1.0)),
        Offer::Accepted { version: 1, .. }
    ));
    publisher.publish(&weights(2, 2.0)).unwrap();
    assert_eq!(poll(1), 1);
    let actor = z.open().unwrap();
    let started = Instant::now();
    let _listener = WeightsListener::start_with(
        &actor,
        &keys,
        receiver.clone(),
        Duration::from_millis(100),
        Duration::from_millis(500),
    )
    .unwrap();
    assert!(
        wait_version(&receiver, 2, Duration::from_secs(10)),
        "the actor never caught up with version 2 (has {:?})",
        receiver.version()
    );
    eprintln!(
        "caught up with the missed version after {:?}",
        started.elapsed()
    );
    assert_eq!(receiver.current().unwrap().model[0], 2.0);
}

#[test]
fn bad_config_key_is_named_and_the_service_exits() {
    let out = Command::new(env!("CARGO_BIN_EXE_foresight"))
        .args([
            "labeler",
            "--set",
            "rescan_seconds=1",
            "--metrics",
            "127.0.0.1:0",
        ])
        .env_remove("FORESIGHT_ROUTER")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("rescan_seconds"), "{err}");
    assert!(err.contains("fix"), "{err}");

    let out = Command::new(env!("CARGO_BIN_EXE_foresight"))
        .args(["router", "--print-config"])
        .env("FORESIGHT_LISTEN", "tcp/127.0.0.1:17447")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("tcp/127.0.0.1:17447"), "{text}");

    let out = Command::new(env!("CARGO_BIN_EXE_foresight"))
        .args(["labeler", "--print-config"])
        .env("FORESIGHT_ROUTER", "not-an-endpoint")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("zenoh.connect") && err.contains("tcp/"),
        "{err}"
    );
}
