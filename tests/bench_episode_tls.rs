//! What mutual TLS costs on the episode path (issue 13), measured, not asserted: the same
//! cluster twice in one sitting, once over plain TCP and once over TLS with the certificates
//! of `foresight certs init` (access control off in both, so only the transport differs).
//! Each: a `foresight router` process, a real `foresight labeler` process, the learner's
//! ingest (replay store with fsync, signed acks) and an actor's spool and sender in this
//! process, each with its own Zenoh session through the router.
//!
//! - latency: one episode at a time, from `SpoolSender::put` (which fsyncs the spool file) to
//!   its ack deleting it: raw episode -> labeler -> labeled episode -> learner -> ack;
//! - throughput: `N` episodes put at once, episodes/s until the last ack.
//!
//! Run (about a minute): `cargo test --release --test bench_episode_tls -- --ignored
//! --nocapture`; figures in docs/benchmarks.md ("TLS on the episode path").

mod support;

use foresight_actor::{Backoff, Spool, SpoolMetrics, SpoolSender};
use foresight_common::metrics::ServiceMetrics;
use foresight_common::tls::{CertOptions, init_certs};
use std::path::Path;
use std::time::{Duration, Instant};
use support::*;

const LATENCY_EPISODES: usize = 40;
const THROUGHPUT_EPISODES: usize = 300;
const STEPS: usize = 100;

struct Figures {
    p50_ms: f64,
    p90_ms: f64,
    episodes_per_s: f64,
    /// Publications after the first (a message lost in the burst is resent after the 5 s
    /// backoff, which then dominates the throughput figure).
    resends: f64,
}

const ROUNDS: usize = 3;

fn run(tls: Option<&Path>, tag: &str) -> Figures {
    let ns = namespace(tag);
    let (_router, endpoint) = Proc::router_over(tls, &ns);
    let dir = TempDir::new(&format!("bench-{tag}"));
    let mut cmd = Proc::labeler_command(&endpoint, &ns, &dir.path().join("hold"), &[]);
    tls_env(&mut cmd, tls, "labeler");
    let labeler = Proc::spawn("labeler", cmd);
    labeler.metrics_addr();
    let session = |role: &str| client_over(&endpoint, &ns, tls, role);
    let (learner, keys) = session("learner");
    let lbase = ServiceMetrics::new("learner");
    let (_store, _ingest, _) = learner_ingest(
        &learner,
        &keys,
        &dir.path().join("replay"),
        &dir.path().join("quarantine"),
        &lbase,
    );
    let (actor, _) = session("actor");
    let base = ServiceMetrics::new("actor");
    let spool = Spool::open(
        &dir.path().join("spool"),
        "a0",
        Backoff {
            initial: Duration::from_secs(5),
            max: Duration::from_secs(10),
            multiplier: 2.0,
            jitter: 0.1,
        },
        Some(SpoolMetrics::new(&base)),
    )
    .unwrap();
    let sender =
        SpoolSender::start_with(&actor, &keys, spool, &base, learner_verifier(), 1 << 30).unwrap();
    // Warm-up: the first episodes open the routes.
    for i in 0..5 {
        sender
            .put(&sim_episode(&format!("w{i}"), "a0", STEPS, true))
            .unwrap();
        assert!(sender.wait_empty(Duration::from_secs(60)), "warm-up");
    }
    let mut lat = Vec::new();
    for i in 0..LATENCY_EPISODES {
        let ep = sim_episode(&format!("l{i}"), "a0", STEPS, true);
        let t = Instant::now();
        sender.put(&ep).unwrap();
        while sender.depth() > 0 {
            std::thread::sleep(Duration::from_micros(200));
        }
        lat.push(t.elapsed().as_secs_f64() * 1e3);
    }
    lat.sort_by(f64::total_cmp);
    let eps: Vec<_> = (0..THROUGHPUT_EPISODES)
        .map(|i| sim_episode(&format!("t{i}"), "a0", STEPS, true))
        .collect();
    let t = Instant::now();
    for ep in &eps {
        sender.put(ep).unwrap();
    }
    assert!(
        sender.wait_empty(Duration::from_secs(300)),
        "throughput run"
    );
    let secs = t.elapsed().as_secs_f64();
    Figures {
        p50_ms: lat[lat.len() / 2],
        p90_ms: lat[lat.len() * 9 / 10],
        episodes_per_s: THROUGHPUT_EPISODES as f64 / secs,
        resends: foresight_common::metrics::sample_value(
            &base.render(),
            "foresight_spool_retries_total",
            &[],
        )
        .unwrap_or(0.0),
    }
}

#[test]
#[ignore = "a benchmark: run with --ignored --nocapture"]
fn tls_vs_tcp_on_the_episode_path() {
    let certs = TempDir::new("bench-certs");
    init_certs(certs.path(), &CertOptions::default()).unwrap();
    let size =
        foresight_common::protocol::WireMessage::encode(&foresight_common::protocol::RawEpisode {
            actor_id: "a0".into(),
            episode: sim_episode("x", "a0", STEPS, true),
            finished_unix_ms: 0,
        })
        .len();
    println!("episode: {STEPS} steps, {size} bytes raw");
    let mut ratios = Vec::new();
    for (round, (tcp, tls)) in tcp_tls_rounds(ROUNDS, certs.path(), "b", run)
        .iter()
        .enumerate()
    {
        for (name, f) in [("tcp", tcp), ("tls", tls)] {
            println!(
                "round {round} {name}: publish->ack p50 {:.2} ms p90 {:.2} ms; {:.1} episodes/s \
                 ({THROUGHPUT_EPISODES} at once, {} resent)",
                f.p50_ms, f.p90_ms, f.episodes_per_s, f.resends
            );
        }
        let r = [
            tls.p50_ms / tcp.p50_ms,
            tls.p90_ms / tcp.p90_ms,
            tls.episodes_per_s / tcp.episodes_per_s,
        ];
        println!(
            "round {round} tls/tcp: latency p50 x{:.3}, p90 x{:.3}; throughput x{:.3}",
            r[0], r[1], r[2]
        );
        ratios.push(r);
    }
    let m = |i: usize| median(ratios.iter().map(|r| r[i]).collect());
    println!(
        "median of {ROUNDS} rounds, tls/tcp: latency p50 x{:.3}, p90 x{:.3}; throughput x{:.3}",
        m(0),
        m(1),
        m(2)
    );
}
