//! No episode lost, none stored twice: an actor's spool killed with SIGKILL re-delivers after a
//! restart, through a real router and labeler process, into a replay store that acks; and a
//! replay store killed mid-write recovers its torn tail and stays exactly-once; and a peer
//! started before the peer it connects to reaches it once that one listens.

mod support;

use foresight_actor::{Backoff, Spool, SpoolMetrics, SpoolSender};
use foresight_common::config::ZenohConfig;
use foresight_common::metrics::ServiceMetrics;
use foresight_learner::replay::tests_support::labeled;
use foresight_learner::{Appended, ReplayMetrics, ReplayStore};
use std::collections::BTreeSet;
use std::io::Write;
use std::path::Path;
use std::time::Duration;
use support::*;
use zenoh::Wait;

const SPOOL_CHILD: &str = "FORESIGHT_TEST_SPOOL_CHILD";
const REPLAY_CHILD: &str = "FORESIGHT_TEST_REPLAY_CHILD";

fn fast_backoff() -> Backoff {
    Backoff {
        initial: Duration::from_millis(200),
        max: Duration::from_secs(1),
        multiplier: 2.0,
        jitter: 0.2,
    }
}

/// Child: spools episodes `e0..e{n}` of actor `a0` and sends them to the router, printing
/// `spooled <id>` once each is on disk; nobody acks, so they stay. Killed by the parent.
#[test]
#[ignore = "child process of spool_survives_sigkill_and_redelivers_exactly_once"]
fn spool_child() {
    let Ok(spec) = std::env::var(SPOOL_CHILD) else {
        return;
    };
    let mut parts = spec.split('|');
    let (dir, endpoint, ns, n) = (
        parts.next().unwrap(),
        parts.next().unwrap(),
        parts.next().unwrap(),
        parts.next().unwrap().parse::<usize>().unwrap(),
    );
    let mut z = ZenohConfig::client(&[endpoint]);
    z.namespace = ns.into();
    let session = z.open().unwrap();
    let base = ServiceMetrics::new("actor");
    let spool = Spool::open(
        Path::new(dir),
        "a0",
        fast_backoff(),
        Some(SpoolMetrics::new(&base)),
    )
    .unwrap();
    let sender = SpoolSender::start(
        &session,
        &z.keys().unwrap(),
        spool,
        &base,
        learner_verifier(),
    )
    .unwrap();
    for i in 0..n {
        sender
            .put(&sim_episode(&format!("e{i}"), "a0", 50, true))
            .unwrap();
        println!("spooled e{i}");
        std::io::stdout().flush().unwrap();
    }
    loop {
        std::thread::sleep(Duration::from_secs(1));
    }
}

#[test]
fn spool_survives_sigkill_and_redelivers_exactly_once() {
    const N: usize = 25;
    let ns = namespace("spool");
    let (_router, endpoint) = Proc::router(&ns);
    let spool_dir = TempDir::new("spool");

    // 1. An actor spools N episodes; no labeler or learner runs, so none is acked. SIGKILL it.
    let mut child = self_child(
        "actor-child",
        "spool_child",
        &[(
            SPOOL_CHILD,
            format!("{}|{endpoint}|{ns}|{N}", spool_dir.path().display()),
        )],
    );
    child.wait_line(&format!("spooled e{}", N - 1), Duration::from_secs(60));
    child.kill();
    let files = std::fs::read_dir(spool_dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "ep")
        })
        .count();
    assert_eq!(files, N, "every spooled episode is on disk after SIGKILL");

    // 2. Start the labeler process and a learner ingest (replay store + acks) in this process.
    let hold = TempDir::new("hold");
    let labeler = Proc::labeler(&endpoint, &ns, hold.path(), &[]);
    labeler.metrics_addr();
    let mut z = ZenohConfig::client(&[&endpoint]);
    z.namespace = ns.clone();
    let keys = z.keys().unwrap();
    let learner_session = z.open().unwrap();
    let replay_dir = TempDir::new("replay");
    let base = ServiceMetrics::new("learner");
    let (store, _ingest, _) = learner_ingest(
        &learner_session,
        &keys,
        replay_dir.path(),
        &replay_dir.path().join("quarantine"),
        &base,
    );

    // 3. Restart the actor's spool from the same directory: it re-sends everything.
    let actor_session = z.open().unwrap();
    let abase = ServiceMetrics::new("actor");
    let spool = Spool::open(
        spool_dir.path(),
        "a0",
        fast_backoff(),
        Some(SpoolMetrics::new(&abase)),
    )
    .unwrap();
    assert_eq!(spool.len(), N, "restart finds every pending episode");
    let sender =
        SpoolSender::start(&actor_session, &keys, spool, &abase, learner_verifier()).unwrap();
    assert!(
        sender.wait_empty(Duration::from_secs(60)),
        "spool not drained: {} left",
        sender.depth()
    );

    let store = store.lock().unwrap();
    assert_eq!(store.len(), N, "each episode stored exactly once");
    let ids: BTreeSet<String> = (0..store.len())
        .map(|i| store.id_at(i).unwrap().to_string())
        .collect();
    let want: BTreeSet<String> = (0..N).map(|i| format!("e{i}")).collect();
    assert_eq!(ids, want);
    let ep = store.get(store.index_of("e3").unwrap()).unwrap();
    assert_eq!(ep.episode.labels.unwrap().source, "sim_events");
    let left = std::fs::read_dir(spool_dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "ep")
        })
        .count();
    assert_eq!(left, 0, "acked episodes are deleted from the spool");
}

/// Child: appends `e{start}..` with large episodes to the store at the given dir, printing
/// `stored <id>` or `dup <id>` after each append returned; runs until killed.
#[test]
#[ignore = "child process of replay_store_killed_mid_write_recovers_and_stays_exactly_once"]
fn replay_child() {
    let Ok(dir) = std::env::var(REPLAY_CHILD) else {
        return;
    };
    let (mut store, report) = ReplayStore::open(Path::new(&dir), None).unwrap();
    println!("opened {} {}", report.records, report.truncated_bytes);
    let mut out = std::io::stdout();
    for i in 0.. {
        // ~0.5 MB per record: a kill lands mid-write often.
        let msg = labeled(&format!("e{i}"), 4000);
        match store.append(&msg).unwrap() {
            Appended::Stored(_) => writeln!(out, "stored e{i}").unwrap(),
            Appended::Duplicate(_) => writeln!(out, "dup e{i}").unwrap(),
        }
        out.flush().unwrap();
    }
}

fn acked_ids(child: &Proc, until: usize) -> Vec<String> {
    let mut acked = Vec::new();
    let mut new = 0;
    while new < until {
        let line = child
            .lines
            .recv_timeout(Duration::from_secs(60))
            .expect("child writes");
        if let Some(id) = line.strip_prefix("stored ") {
            acked.push(id.to_string());
            new += 1;
        } else if let Some(id) = line.strip_prefix("dup ") {
            acked.push(id.to_string());
        }
    }
    acked
}

#[test]
fn replay_store_killed_mid_write_recovers_and_stays_exactly_once() {
    let dir = TempDir::new("replay-kill");
    let env = [(REPLAY_CHILD, dir.path().display().to_string())];
    let mut acked: BTreeSet<String> = BTreeSet::new();
    for round in 0..3 {
        let mut child = self_child("replay-child", "replay_child", &env);
        child.wait_line("opened", Duration::from_secs(60));
        // Every round re-appends from e0 (duplicates) and then stores 8 new episodes.
        for id in acked_ids(&child, 8) {
            acked.insert(id);
        }
        child.kill();
        // Lines printed before the kill are still in the pipe: collect them too.
        while let Ok(line) = child.lines.recv_timeout(Duration::from_secs(5)) {
            if let Some(id) = line
                .strip_prefix("stored ")
                .or_else(|| line.strip_prefix("dup "))
            {
                acked.insert(id.to_string());
            }
        }

        // Round 1 also simulates a torn write explicitly, in case the kill fell between
        // records: half a record header plus garbage.
        if round == 1 {
            let mut f = std::fs::OpenOptions::new()
                .append(true)
                .open(dir.path().join(foresight_learner::replay::LOG_FILE))
                .unwrap();
            f.write_all(&u32::from_le_bytes(*b"FSRR").to_le_bytes())
                .unwrap();
            f.write_all(&[7u8; 9]).unwrap();
        }

        let m = ReplayMetrics::new(&ServiceMetrics::new("learner"));
        let (store, report) = ReplayStore::open(dir.path(), Some(m.clone())).unwrap();
        if round == 1 {
            assert!(report.truncated_bytes > 0, "torn tail detected and cut");
            assert_eq!(m.torn_tails.get(), 1);
        }
        // Exactly once: ids e0..e{len-1}, in order, each once, and every acked id among them.
        let ids: Vec<String> = (0..store.len())
            .map(|i| store.id_at(i).unwrap().to_string())
            .collect();
        let want: Vec<String> = (0..store.len()).map(|i| format!("e{i}")).collect();
        assert_eq!(ids, want, "round {round}");
        for id in &acked {
            assert!(
                store.index_of(id).is_some(),
                "acked {id} lost in round {round}"
            );
        }
        // At most the one record being written when killed is beyond the acked ones.
        assert!(store.len() <= acked.len() + 1, "round {round}");
        let last = store.len() - 1;
        assert_eq!(store.get(last).unwrap().episode.steps.len(), 4000);
    }
}

/// A peer started before the peer it connects to (the actors of `foresight up` open before the
/// labeler and learner listen) keeps retrying in the background and reaches it once it listens;
/// a single try at open would leave it talking to nobody for the whole run.
#[test]
fn a_peer_started_before_its_peer_reaches_it_once_it_listens() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let ns = namespace("peer-retry");
    let mut early = ZenohConfig::peer(&[], &[&endpoint]);
    early.namespace = ns.clone();
    early.retry_period_ms = 100;
    early.retry_period_max_ms = 400;
    let early = early.open().unwrap();
    std::thread::sleep(Duration::from_secs(1)); // its first tries are refused
    let mut late = ZenohConfig::peer(&[&endpoint], &[]);
    late.namespace = ns.clone();
    let late = late.open().unwrap();
    let key = format!("{ns}/hello");
    let sub = late.declare_subscriber(&key).wait().unwrap();
    let got = wait_for(Duration::from_secs(15), || {
        early.put(&key, "from the early peer").wait().unwrap();
        sub.recv_timeout(Duration::from_millis(200)).ok().flatten()
    });
    assert!(
        got.is_some(),
        "the peer that opened first never reached the one that listened later"
    );
}
