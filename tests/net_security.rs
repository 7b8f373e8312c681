//! The attacks of issue 13, each by a hostile Rust client with its own Zenoh session, over a
//! real router process on loopback (and a real labeler process where the labeler is the
//! target). Each test also checks the legitimate path still works, so that a refusal of
//! everything could not pass.

mod support;

use foresight_actor::{
    Backoff, Offer, Spool, SpoolMetrics, SpoolSender, WeightsDecoder, WeightsListener,
    WeightsMetrics, WeightsReceiver,
};
use foresight_common::config::ZenohConfig;
use foresight_common::metrics::{ServiceMetrics, key_pattern, sample_value, scrape};
use foresight_common::protocol::{
    EpisodeAck, Keys, LabeledEpisode, RawEpisode, SignedMessage, WeightsMsg, WireMessage,
};
use foresight_common::signing::{Sig, Signer};
use foresight_learner::replay::tests_support::labeled;
use std::sync::Arc;
use std::time::Duration;
use support::*;
use zenoh::Wait;

/// Puts every attack on `key` until `metrics` has counted each refused with its reason (20 s
/// at most); false when one never was.
fn all_refused(
    hostile: &zenoh::Session,
    key: &str,
    attacks: &[(Vec<u8>, &str)],
    metrics: &ServiceMetrics,
) -> bool {
    wait_for(Duration::from_secs(20), || {
        for (payload, _) in attacks {
            hostile.put(key, payload.clone()).wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(100));
        attacks
            .iter()
            .all(|(_, reason)| metrics.refused_count(key, reason) >= 1)
            .then_some(())
    })
    .is_some()
}

/// A stand-in policy: the payload is f32s; the "action" it outputs is the first one.
struct Floats;
impl WeightsDecoder for Floats {
    type Model = Vec<f32>;
    fn model_config_hash(&self) -> String {
        "sec-cfg".into()
    }
    fn decode(&self, msg: &WeightsMsg) -> Result<Vec<f32>, String> {
        Ok(msg
            .payload
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect())
    }
}

fn weights(version: u64, value: f32) -> WeightsMsg {
    let payload = [value; 8].iter().flat_map(|v| v.to_le_bytes()).collect();
    WeightsMsg::new(version, version, "sec-cfg".into(), payload)
}

fn client(endpoint: &str, ns: &str) -> (zenoh::Session, Keys) {
    let mut z = ZenohConfig::client(&[endpoint]);
    z.namespace = ns.to_string();
    (z.open().unwrap(), z.keys().unwrap())
}

/// Row 1 of the issue: weights with version 10^12 and every action 0.7. Unsigned, signed by
/// another key, or a real signature with the version raised: all refused and counted, the
/// actor keeps its policy and later real versions still get through.
#[test]
fn forged_weights_are_refused_and_the_actor_keeps_its_policy() {
    let ns = namespace("sw");
    let (_router, endpoint) = Proc::router(&ns);
    let (learner, keys) = client(&endpoint, &ns);
    let publisher = foresight_learner::WeightsPublisher::start(&learner, &keys, 2).unwrap();
    let (actor, _) = client(&endpoint, &ns);
    let base = ServiceMetrics::new("actor");
    let receiver = Arc::new(WeightsReceiver::new(
        Floats,
        WeightsMetrics::new(&base),
        learner_verifier(),
    ));
    let _l = WeightsListener::start(&actor, &keys, receiver.clone(), Duration::from_millis(100))
        .unwrap();
    publisher
        .publish(&weights(1, 0.25).signed(&learner_key()))
        .unwrap();
    assert!(
        wait_for(Duration::from_secs(20), || (receiver.version() == Some(1))
            .then_some(()))
        .is_some(),
        "the real version 1 never arrived"
    );

    let (hostile, _) = client(&endpoint, &ns);
    let latest = keys.weights_latest();
    let unsigned = weights(1_000_000_000_000, 0.7);
    let rogue = weights(1_000_000_000_000, 0.7).signed(&Signer::from_seed([0xee; 32]));
    let mut raised = weights(2, 0.7).signed(&learner_key());
    raised.version = 1_000_000_000_000;
    let attacks = [
        (unsigned.encode(), "unsigned"),
        (rogue.encode(), "unknown_signer"),
        (raised.encode(), "bad_signature"),
    ];
    assert!(
        all_refused(&hostile, &latest, &attacks, &base),
        "not every forged version was refused"
    );
    let c = receiver.current().unwrap();
    assert_eq!(c.version, 1, "a forged version pinned the actor");
    assert_eq!(c.model[0], 0.25, "the actor's policy changed");
    let text = base.render();
    assert_eq!(
        sample_value(
            &text,
            "foresight_refused_messages_total",
            &[("key", &latest), ("reason", "unsigned")]
        )
        .map(|v| v >= 1.0),
        Some(true),
        "{text}"
    );

    // The next real version is not stale: the forged 10^12 never became current.
    publisher
        .publish(&weights(2, 0.5).signed(&learner_key()))
        .unwrap();
    assert!(
        wait_for(Duration::from_secs(20), || (receiver.version() == Some(2))
            .then_some(()))
        .is_some(),
        "real version 2 was not accepted after the attack"
    );
    assert_eq!(receiver.current().unwrap().model[0], 0.5);
    // Direct offer of a forged one, for the exact outcome.
    assert!(matches!(
        receiver.offer(&latest, &weights(99, 0.7)),
        Offer::Refused {
            reason: "unsigned",
            ..
        }
    ));
}

/// Row 3: one ack listing the pending ids read off the bus. Unsigned, signed by another key,
/// or a real ack for another actor replayed on this actor's key: nothing is deleted. A real
/// ack then deletes exactly its episodes.
#[test]
fn forged_acks_delete_nothing() {
    const N: usize = 6;
    let ns = namespace("sa");
    let (_router, endpoint) = Proc::router(&ns);
    let (actor, keys) = client(&endpoint, &ns);
    let dir = TempDir::new("sec-spool");
    let base = ServiceMetrics::new("actor");
    let spool = Spool::open(
        dir.path(),
        "a0",
        Backoff::default(),
        Some(SpoolMetrics::new(&base)),
    )
    .unwrap();
    let (hostile, _) = client(&endpoint, &ns);
    // The attacker reads the pending ids off the raw-episode key.
    let sniff = hostile
        .declare_subscriber(keys.raw_episode("a0"))
        .wait()
        .unwrap();
    let sender = SpoolSender::start(&actor, &keys, spool, &base, learner_verifier()).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    for i in 0..N {
        sender
            .put(&sim_episode(&format!("p{i}"), "a0", 5, true))
            .unwrap();
    }
    let mut seen = std::collections::BTreeSet::new();
    let end = std::time::Instant::now() + Duration::from_secs(30);
    while seen.len() < N && std::time::Instant::now() < end {
        if let Ok(Some(s)) = sniff.recv_timeout(Duration::from_millis(200)) {
            let raw = RawEpisode::decode("k", &s.payload().to_bytes()).unwrap();
            seen.insert(raw.episode.id);
        }
    }
    assert_eq!(seen.len(), N, "the attacker could read every pending id");
    let ids: Vec<String> = seen.into_iter().collect();
    let ack = |actor: &str| EpisodeAck {
        learner_id: "learner".into(),
        actor_id: actor.into(),
        episode_ids: ids.clone(),
        replay_len: 0,
        signature: Sig::default(),
    };
    let attacks = [
        (ack("a0"), "unsigned"),
        (
            ack("a0").signed(&Signer::from_seed([0xab; 32])),
            "unknown_signer",
        ),
        (ack("a1").signed(&learner_key()), "actor_mismatch"),
        (
            {
                let mut a = ack("a0").signed(&learner_key());
                a.episode_ids.push("extra".into());
                a
            },
            "bad_signature",
        ),
    ];
    let attacks = attacks.map(|(a, reason)| (a.encode(), reason));
    let ack_key = keys.ack("a0");
    assert!(
        all_refused(&hostile, &ack_key, &attacks, &base),
        "not every forged ack was refused"
    );
    assert_eq!(sender.depth(), N, "a forged ack deleted episodes");
    let files = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "ep")
        })
        .count();
    assert_eq!(files, N);

    // The real learner's ack for two of them deletes those two only.
    let real = EpisodeAck {
        episode_ids: ids[..2].to_vec(),
        ..ack("a0")
    }
    .signed(&learner_key());
    hostile.put(&ack_key, real.encode()).wait().unwrap();
    assert!(
        wait_for(Duration::from_secs(10), || (sender.depth() == N - 2)
            .then_some(()))
        .is_some(),
        "the real ack did not delete its episodes ({} left)",
        sender.depth()
    );
}

/// A labeler process under attack: rows 4 and 6 (an episode with observations of 3e38, one with
/// num_stages = 2^28) are quarantined and never labeled, without memory growth; row 8
/// (10,000 messages on unique keys) leaves the metric series bounded; the labeler keeps
/// labeling good episodes.
#[test]
fn labeler_quarantines_absurd_episodes_and_bounds_its_metrics() {
    let ns = namespace("sl");
    let (_router, endpoint) = Proc::router(&ns);
    let hold = TempDir::new("sec-hold");
    let labeler = Proc::labeler(&endpoint, &ns, hold.path(), &[]);
    let metrics = labeler.metrics_addr();
    let pid = labeler.child.id();
    let (hostile, keys) = client(&endpoint, &ns);
    let labeled_sub = hostile
        .declare_subscriber(keys.labeled_episodes_all())
        .wait()
        .unwrap();
    let rss_kb = || -> u64 {
        let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
        s.lines()
            .find(|l| l.starts_with("VmRSS:"))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
            .unwrap()
    };
    let raw = |id: &str, f: &dyn Fn(&mut foresight_common::Episode)| {
        let mut e = sim_episode(id, "a0", 6, true);
        f(&mut e);
        RawEpisode {
            actor_id: "a0".into(),
            episode: e,
            finished_unix_ms: 1,
        }
        .encode()
    };
    let bomb = raw("bomb", &|e| e.num_stages = 1 << 28);
    assert!(bomb.len() < 4096, "a small message: {} bytes", bomb.len());
    let huge = raw("huge", &|e| e.steps[2].obs[0] = 3e38);
    let nan = raw("nan", &|e| e.steps[1].action[0] = f32::NAN);
    let good = raw("good", &|_| {});
    let key = keys.raw_episode("a0");
    let value = |text: &str, reason: &str| {
        sample_value(text, "foresight_quarantined_total", &[("reason", reason)])
    };
    // Wait until the labeler hears us (the good episode comes back labeled), then measure.
    let mut got_good = false;
    let end = std::time::Instant::now() + Duration::from_secs(30);
    while !got_good && std::time::Instant::now() < end {
        hostile.put(&key, good.clone()).wait().unwrap();
        if let Ok(Some(s)) = labeled_sub.recv_timeout(Duration::from_millis(300)) {
            let l = LabeledEpisode::decode("k", &s.payload().to_bytes()).unwrap();
            got_good = l.episode.id == "good";
        }
    }
    assert!(got_good, "the labeler never labeled a good episode");
    let rss_before = rss_kb();
    for _ in 0..20 {
        for p in [&bomb, &huge, &nan] {
            hostile.put(&key, p.clone()).wait().unwrap();
        }
    }
    let counted = wait_for(Duration::from_secs(20), || {
        let t = scrape(metrics).ok()?;
        (value(&t, "too_large")? >= 1.0
            && value(&t, "out_of_range")? >= 1.0
            && value(&t, "non_finite")? >= 1.0)
            .then_some(())
    });
    assert!(counted.is_some(), "absurd episodes were not quarantined");
    let grown_kb = rss_kb().saturating_sub(rss_before);
    assert!(
        grown_kb < 64 * 1024,
        "the labeler grew by {grown_kb} KiB on 60 absurd episodes"
    );
    // Nothing absurd was labeled.
    while let Ok(Some(s)) = labeled_sub.try_recv() {
        let l = LabeledEpisode::decode("k", &s.payload().to_bytes()).unwrap();
        assert_eq!(l.episode.id, "good", "an absurd episode was labeled");
    }
    let q = hold.path().join("quarantine");
    let kept = std::fs::read_dir(&q)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "bin")
        })
        .count();
    assert_eq!(kept, 3, "each absurd episode kept once in {}", q.display());

    // 10,000 junk messages on unique keys: one series, a small exposition.
    let before = scrape(metrics).unwrap().len();
    for i in 0..10_000 {
        hostile
            .put(keys.raw_episode(&format!("x{i}")), b"junk".to_vec())
            // blocking, so the flood itself drops nothing under load and every message reaches
            // the labeler to be counted
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .unwrap();
    }
    let pattern = key_pattern(&keys.raw_episode("x0"));
    let all = wait_for(Duration::from_secs(30), || {
        let t = scrape(metrics).ok()?;
        (sample_value(
            &t,
            "foresight_refused_messages_total",
            &[("key", &pattern), ("reason", "not_foresight")],
        )? >= 10_000.0)
            .then_some(t)
    });
    let text = all.expect("not all 10,000 junk messages were counted");
    let series = text
        .lines()
        .filter(|l| l.starts_with("foresight_refused_messages_total{"))
        .count();
    assert!(series <= 6, "{series} refusal series:\n{text}");
    assert!(
        text.len() < before + 2048,
        "/metrics grew from {before} to {} bytes",
        text.len()
    );
    drop(labeler);
}

/// Row 5: labeled episodes published straight on the labeled key by someone other than the
/// labeler (a failed trajectory relabeled all-success, unsigned or signed by another key) are
/// refused by the learner's ingest, never stored and never acked; a labeled episode with NaN
/// targets, even signed, is quarantined and not acked; the labeler's own episodes still are.
#[test]
fn labeled_episodes_not_from_the_labeler_are_refused() {
    let ns = namespace("si");
    let (_router, endpoint) = Proc::router(&ns);
    let (learner, keys) = client(&endpoint, &ns);
    let dir = TempDir::new("sec-replay");
    let base = ServiceMetrics::new("learner");
    let (store, _ingest, quarantine) = learner_ingest(
        &learner,
        &keys,
        &dir.path().join("replay"),
        &dir.path().join("quarantine"),
        &base,
    );
    let (hostile, _) = client(&endpoint, &ns);
    let acks = hostile.declare_subscriber(keys.ack("a0")).wait().unwrap();
    std::thread::sleep(Duration::from_millis(300));

    let mut relabeled = labeled("forged", 4);
    relabeled.episode.labels.as_mut().unwrap().y = vec![1.0; 4];
    let unsigned = LabeledEpisode {
        signature: Sig::default(),
        ..relabeled.clone()
    };
    let rogue = relabeled.clone().signed(&Signer::from_seed([0x77; 32]));
    let mut tampered = labeled("tampered", 4);
    tampered.episode.steps[0].obs[0] = 1.5;
    let mut nan = labeled("nan", 4);
    nan.episode.labels.as_mut().unwrap().y[2] = f32::NAN;
    let nan = nan.signed(&labeler_key());
    let key = keys.labeled_episode("a0");
    let attacks = [
        (unsigned.encode(), "unsigned"),
        (rogue.encode(), "unknown_signer"),
        (tampered.encode(), "bad_signature"),
        (nan.encode(), "bad_labels"),
    ];
    assert!(
        all_refused(&hostile, &key, &attacks, &base),
        "not every forged labeled episode was refused"
    );
    assert_eq!(
        store.lock().unwrap().len(),
        0,
        "a forged episode was stored"
    );
    assert_eq!(quarantine.count(), 1, "the NaN episode is kept aside");
    assert!(
        acks.try_recv().ok().flatten().is_none(),
        "something was acked"
    );

    // The labeler's own episode is stored and acked with the learner's signature.
    let real = labeled("real", 4);
    let ack = wait_for(Duration::from_secs(20), || {
        hostile.put(&key, real.encode()).wait().unwrap();
        let s = acks.recv_timeout(Duration::from_millis(300)).ok()??;
        EpisodeAck::decode("k", &s.payload().to_bytes()).ok()
    })
    .expect("the real episode was not acked");
    assert_eq!(ack.episode_ids, vec!["real"]);
    assert_eq!(ack.actor_id, "a0");
    ack.verify_with(&learner_verifier()).unwrap();
    assert_eq!(store.lock().unwrap().len(), 1);
}

/// Row 7: the learner is down; the spool stops at its byte quota (the actor would pause), and
/// drains with nothing lost once a labeler and the learner's ingest come up.
#[test]
fn spool_stops_at_its_quota_and_drains() {
    let ns = namespace("sq");
    let (_router, endpoint) = Proc::router(&ns);
    let (actor, keys) = client(&endpoint, &ns);
    let dir = TempDir::new("sec-quota");
    let base = ServiceMetrics::new("actor");
    let mut spool = Spool::open(
        dir.path(),
        "a0",
        Backoff {
            initial: Duration::from_millis(200),
            max: Duration::from_millis(800),
            multiplier: 2.0,
            jitter: 0.1,
        },
        Some(SpoolMetrics::new(&base)),
    )
    .unwrap();
    let one = sim_episode("size", "a0", 40, true);
    let size = RawEpisode {
        actor_id: "a0".into(),
        episode: one,
        finished_unix_ms: 0,
    }
    .encode()
    .len() as u64;
    spool.set_quota(5 * size);
    let sender =
        SpoolSender::start_with(&actor, &keys, spool, &base, learner_verifier(), 4 * size).unwrap();
    // The actor loop: one episode at a time while the spool has room.
    let stop = std::sync::atomic::AtomicBool::new(false);
    let mut ids = Vec::new();
    for i in 0..20 {
        if sender.is_full() {
            break;
        }
        let id = format!("q{i}");
        sender.put(&sim_episode(&id, "a0", 40, true)).unwrap();
        ids.push(id);
    }
    assert_eq!(ids.len(), 5, "the spool stops taking rollouts at its quota");
    assert!(!sender.wait_not_full(&stop, Duration::from_millis(500)));
    let text = base.render();
    assert_eq!(sample_value(&text, "foresight_spool_full", &[]), Some(1.0));

    // The learner comes back: a labeler process and the learner's ingest.
    let hold = TempDir::new("sec-quota-hold");
    let labeler = Proc::labeler(&endpoint, &ns, hold.path(), &[]);
    labeler.metrics_addr();
    let (learner, _) = client(&endpoint, &ns);
    let lbase = ServiceMetrics::new("learner");
    let (store, _ingest, _) = learner_ingest(
        &learner,
        &keys,
        &dir.path().join("replay"),
        &dir.path().join("quarantine"),
        &lbase,
    );
    assert!(
        sender.wait_not_full(&stop, Duration::from_secs(60)),
        "the spool never came under its quota"
    );
    assert!(
        sender.wait_empty(Duration::from_secs(60)),
        "spool not drained"
    );
    let s = store.lock().unwrap();
    let stored: std::collections::BTreeSet<String> = (0..s.len())
        .map(|i| s.id_at(i).unwrap().to_string())
        .collect();
    assert_eq!(
        stored,
        ids.iter().cloned().collect(),
        "every spooled episode stored, once"
    );
}

/// Row 9: a rogue queryable on the env bridge key beside the real server. The actor used to
/// take the first reply; now two answers are an error naming the cause.
#[test]
fn a_second_env_server_on_the_bridge_key_is_refused() {
    use foresight_common::Environment;
    let ns = namespace("se");
    let (_router, endpoint) = Proc::router(&ns);
    let (server, _) = client(&endpoint, &ns);
    let (rogue, _) = client(&endpoint, &ns);
    let key = format!("{ns}/env/bench/**");
    let answer = |s: &zenoh::Session| {
        s.declare_queryable(&key)
            .callback(|q| {
                let k = q.key_expr().clone();
                let _ = q.reply(k, b"{}".to_vec()).wait();
            })
            .wait()
            .unwrap()
    };
    let real = answer(&server);
    let fake = answer(&rogue);
    let (actor, _) = client(&endpoint, &ns);
    let mut env =
        foresight_actor::remote_env::RemoteEnv::new(actor, &ns, "bench", Duration::from_secs(2));
    let err = wait_for(Duration::from_secs(20), || {
        let e = env.reset("cube_stack", 1).unwrap_err().to_string();
        e.contains("2 servers answered").then_some(e)
    });
    assert!(err.is_some(), "two answering servers were not refused");
    drop(fake);
    let err = wait_for(Duration::from_secs(20), || {
        let e = env.reset("cube_stack", 1).unwrap_err().to_string();
        e.contains("malformed").then_some(e)
    });
    assert!(
        err.is_some(),
        "with one server the call reaches the reply check"
    );
    drop(real);
}
