//! Byte bounds on the episode path (issue 13), over a real router process on loopback with a
//! real labeler process: the labeler's hold directory (`hold_max_bytes`) and the learner's
//! replay log (`replay_max_bytes`). At either bound the episode is refused with a metric
//! naming the reason and is not acked, nothing stored or held is evicted, and the actor's
//! spool keeps what was refused until room is made; then everything arrives, once.

mod support;

use foresight_actor::{Backoff, Spool, SpoolMetrics, SpoolSender};
use foresight_common::config::ZenohConfig;
use foresight_common::metrics::{ServiceMetrics, sample_value, scrape};
use foresight_common::protocol::{Keys, RawEpisode, WireMessage};
use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;
use support::*;

const STEPS: usize = 40;

fn client(endpoint: &str, ns: &str) -> (zenoh::Session, Keys) {
    let mut z = ZenohConfig::client(&[endpoint]);
    z.namespace = ns.to_string();
    (z.open().unwrap(), z.keys().unwrap())
}

fn fast_backoff() -> Backoff {
    Backoff {
        initial: Duration::from_millis(200),
        max: Duration::from_millis(600),
        multiplier: 2.0,
        jitter: 0.1,
    }
}

fn sender(session: &zenoh::Session, keys: &Keys, dir: &Path, base: &ServiceMetrics) -> SpoolSender {
    let spool = Spool::open(dir, "a0", fast_backoff(), Some(SpoolMetrics::new(base))).unwrap();
    SpoolSender::start(session, keys, spool, base, learner_verifier()).unwrap()
}

fn stored_ids(store: &std::sync::Mutex<foresight_learner::ReplayStore>) -> BTreeSet<String> {
    let s = store.lock().unwrap();
    (0..s.len())
        .map(|i| s.id_at(i).unwrap().to_string())
        .collect()
}

fn labeler_metric(addr: std::net::SocketAddr, name: &str, labels: &[(&str, &str)]) -> f64 {
    scrape(addr)
        .ok()
        .and_then(|t| sample_value(&t, name, labels))
        .unwrap_or(-1.0)
}

/// The labeler holds unlabelable episodes up to `hold_max_bytes` (3 episodes here) and
/// refuses the rest (`hold_full`), evicting nothing; the actor's spool keeps all 6. Once
/// annotations appear, the held ones are labeled and the refused ones, resent, are labeled on
/// arrival: all 6 are stored and acked, none twice, none lost.
#[test]
fn labeler_hold_stops_at_its_byte_bound_and_loses_nothing() {
    let ns = namespace("bh");
    let (_router, endpoint) = Proc::router(&ns);
    let dir = TempDir::new("bound-hold");
    let ann = dir.path().join("ann");
    std::fs::create_dir_all(&ann).unwrap();
    let size = RawEpisode {
        actor_id: "a0".into(),
        episode: sim_episode("h0", "a0", STEPS, false),
        finished_unix_ms: 0,
    }
    .encode()
    .len() as u64;
    // Room for 3 held episodes, not 4 (finished_unix_ms varies the size by a byte or two).
    let bound = 3 * size + size / 2;
    let labeler = Proc::labeler(
        &endpoint,
        &ns,
        &dir.path().join("hold"),
        &[
            "--annotation-dir",
            ann.to_str().unwrap(),
            "--set",
            &format!("hold_max_bytes={bound}"),
            "--set",
            "rescan_s=0.3",
        ],
    );
    let lm = labeler.metrics_addr();
    let (actor, keys) = client(&endpoint, &ns);
    let (learner, _) = client(&endpoint, &ns);
    let lbase = ServiceMetrics::new("learner");
    let (store, _ingest, _) = learner_ingest(
        &learner,
        &keys,
        &dir.path().join("replay"),
        &dir.path().join("quarantine"),
        &lbase,
    );
    let base = ServiceMetrics::new("actor");
    let sender = sender(&actor, &keys, &dir.path().join("spool"), &base);
    let ids: Vec<String> = (0..6).map(|i| format!("h{i}")).collect();
    for id in &ids {
        sender.put(&sim_episode(id, "a0", STEPS, false)).unwrap();
    }
    let refused = [("reason", "hold_full")];
    wait_for(Duration::from_secs(60), || {
        (labeler_metric(lm, "foresight_labeler_held_episodes", &[]) == 3.0
            && labeler_metric(lm, "foresight_labeler_unlabeled_total", &refused) >= 3.0)
            .then_some(())
    })
    .expect("3 episodes held, the others refused as hold_full");
    let text = scrape(lm).unwrap();
    let held_bytes = sample_value(&text, "foresight_labeler_held_bytes", &[]).unwrap();
    assert!(held_bytes <= bound as f64, "{held_bytes} > {bound}");
    let refused_total: f64 = text
        .lines()
        .filter(|l| {
            l.starts_with("foresight_refused_messages_total") && l.contains("reason=\"hold_full\"")
        })
        .map(|l| l.rsplit(' ').next().unwrap().parse::<f64>().unwrap())
        .sum();
    assert!(refused_total >= 3.0, "the refusal metric: {text}");
    // Resends keep coming and keep being refused; nothing is held beyond the bound or evicted.
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(
        labeler_metric(lm, "foresight_labeler_held_episodes", &[]),
        3.0
    );
    assert_eq!(sender.depth(), 6, "no ack for any: the spool keeps all 6");
    assert!(stored_ids(&store).is_empty());

    for id in &ids {
        std::fs::write(
            ann.join(format!("{id}.json")),
            format!(
                r#"{{"format":"foresight.annotation","version":1,"episode_id":"{id}",
                "segments":[{{"stage":0,"start":0,"end":20}},{{"stage":1,"start":20,"end":{STEPS}}}],
                "completed_stages":[0]}}"#
            ),
        )
        .unwrap();
    }
    assert!(
        sender.wait_empty(Duration::from_secs(60)),
        "spool not drained: {:?}",
        sender.pending_ids()
    );
    assert_eq!(
        stored_ids(&store),
        ids.iter().cloned().collect(),
        "every episode stored"
    );
    assert_eq!(store.lock().unwrap().len(), 6, "each once");
    wait_for(Duration::from_secs(10), || {
        (labeler_metric(lm, "foresight_labeler_held_episodes", &[]) == 0.0).then_some(())
    })
    .expect("the hold directory empties");
}

/// The replay log at `replay_max_bytes`: the next episodes are refused (`replay_full`) and not
/// acked, the acked ones are all in the store, the spool keeps the rest; a higher bound lets
/// them in, once each.
#[test]
fn replay_stops_at_its_byte_bound_and_loses_nothing() {
    let ns = namespace("br");
    let (_router, endpoint) = Proc::router(&ns);
    let dir = TempDir::new("bound-replay");
    let labeler = Proc::labeler(&endpoint, &ns, &dir.path().join("hold"), &[]);
    labeler.metrics_addr();
    let (actor, keys) = client(&endpoint, &ns);
    let (learner, _) = client(&endpoint, &ns);
    let lbase = ServiceMetrics::new("learner");
    let (store, _ingest, _) = learner_ingest(
        &learner,
        &keys,
        &dir.path().join("replay"),
        &dir.path().join("quarantine"),
        &lbase,
    );
    let base = ServiceMetrics::new("actor");
    let sender = sender(&actor, &keys, &dir.path().join("spool"), &base);

    // One episode to measure a record's size on disk (every id here has the same length).
    let header = store.lock().unwrap().bytes();
    sender.put(&sim_episode("r0", "a0", STEPS, true)).unwrap();
    assert!(sender.wait_empty(Duration::from_secs(60)), "first episode");
    let record = store.lock().unwrap().bytes() - header;
    // Room for 2 more records, not 3.
    let bound = header + 3 * record + record / 2;
    store.lock().unwrap().set_max_bytes(bound);
    let ids: Vec<String> = (0..7).map(|i| format!("r{i}")).collect();
    for id in &ids[1..] {
        sender.put(&sim_episode(id, "a0", STEPS, true)).unwrap();
    }
    let key = keys.labeled_episode("a0");
    wait_for(Duration::from_secs(60), || {
        (lbase.refused_count(&key, "replay_full") >= 4 && sender.depth() == 4).then_some(())
    })
    .expect("4 episodes refused as replay_full and kept in the spool");
    assert_eq!(
        sample_value(&lbase.render(), "foresight_replay_full", &[]),
        Some(1.0)
    );
    let stored = stored_ids(&store);
    assert_eq!(stored.len(), 3);
    assert!(store.lock().unwrap().bytes() <= bound);
    let pending: BTreeSet<String> = sender.pending_ids().into_iter().collect();
    let acked: BTreeSet<String> = ids
        .iter()
        .filter(|id| !pending.contains(*id))
        .cloned()
        .collect();
    assert_eq!(acked, stored, "every acked episode is in the store");
    // Resends go on being refused; nothing stored is evicted.
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(stored_ids(&store), stored);

    store.lock().unwrap().set_max_bytes(u64::MAX);
    assert!(
        sender.wait_empty(Duration::from_secs(60)),
        "spool not drained: {:?}",
        sender.pending_ids()
    );
    assert_eq!(stored_ids(&store), ids.iter().cloned().collect());
    assert_eq!(store.lock().unwrap().len(), 7, "each once");
}
