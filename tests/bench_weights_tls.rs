//! What mutual TLS costs on the weights path (issue 13), measured, not asserted: a learner's
//! `WeightsPublisher` and 8 actors' `WeightsListener`s, each with its own Zenoh session through
//! a `foresight router` process, once over plain TCP and once over TLS with the certificates of
//! `foresight certs init` (access control off in both). Every message is signed with the
//! learner's ed25519 key and every actor checks the signature and the payload's sha256 before
//! it takes the version, as in the services; the payload is the size of the default policy's
//! weights.
//!
//! Latency: from `publish` until one actor, and until all 8, hold the version. A publication
//! lost on the way reaches the actor that missed it by its catch-up poll within
//! `CATCH_UP_PERIOD`, and is counted.
//!
//! Run (about a minute): `cargo test --release --test bench_weights_tls -- --ignored
//! --nocapture`; figures in docs/benchmarks.md ("TLS on the weights path").

mod support;

use foresight_actor::{WeightsDecoder, WeightsListener, WeightsMetrics, WeightsReceiver};
use foresight_common::metrics::ServiceMetrics;
use foresight_common::protocol::{SignedMessage, WeightsMsg};
use foresight_common::tls::{CertOptions, init_certs};
use foresight_learner::WeightsPublisher;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};
use support::*;

const ACTORS: usize = 8;
const VERSIONS: u64 = 20;
const WARM_UP: u64 = 2;
const ROUNDS: usize = 3;
/// The default policy's float32 parameters (residual MLP d512 x 3 with its potential trunk:
/// 3,407,563), so the payload is its size.
const PARAMETERS: usize = 3_407_563;

/// Takes the payload as the actor's decoder does with a real blob: every byte read once.
struct Payload;
impl WeightsDecoder for Payload {
    type Model = usize;
    fn model_config_hash(&self) -> String {
        "bench-cfg".into()
    }
    fn decode(&self, msg: &WeightsMsg) -> Result<usize, String> {
        Ok(msg.payload.iter().map(|&b| b as usize).sum())
    }
}

struct Figures {
    one_p50_ms: f64,
    all_p50_ms: f64,
    all_p90_ms: f64,
    all_max_ms: f64,
    /// Versions that took over a second to reach every actor: a publication lost on the way,
    /// made up by the actors' catch-up poll (`CATCH_UP_PERIOD`).
    caught_up: usize,
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn run(tls: Option<&Path>, tag: &str) -> Figures {
    let ns = namespace(tag);
    let (_router, endpoint) = Proc::router_over(tls, &ns);
    let (learner, keys) = client_over(&endpoint, &ns, tls, "learner");
    let publisher = WeightsPublisher::start(&learner, &keys, 2).unwrap();
    let actors: Vec<_> = (0..ACTORS)
        .map(|_| {
            let (session, keys) = client_over(&endpoint, &ns, tls, "actor");
            let receiver = Arc::new(WeightsReceiver::new(
                Payload,
                WeightsMetrics::new(&ServiceMetrics::new("actor")),
                learner_verifier(),
            ));
            let listener =
                WeightsListener::start(&session, &keys, receiver.clone(), Duration::from_secs(2))
                    .unwrap();
            (session, listener, receiver)
        })
        .collect();
    let payload: Vec<u8> = (0..PARAMETERS * 4).map(|i| (i % 251) as u8).collect();
    let (mut one, mut all) = (Vec::new(), Vec::new());
    for v in 1..=WARM_UP + VERSIONS {
        let msg = WeightsMsg::new(v, v, "bench-cfg".into(), payload.clone()).signed(&learner_key());
        let t = Instant::now();
        publisher.publish(&msg).unwrap();
        let end = t + Duration::from_secs(60);
        while actors.iter().any(|(_, _, r)| r.version() != Some(v)) {
            assert!(
                Instant::now() < end,
                "version {v} did not reach all {ACTORS} actors"
            );
            std::thread::sleep(Duration::from_micros(500));
        }
        // Each receiver stamps the moment it installed the version.
        let mut at: Vec<f64> = actors
            .iter()
            .map(|(_, _, r)| (r.current().unwrap().received - t).as_secs_f64() * 1e3)
            .collect();
        at.sort_by(f64::total_cmp);
        if v > WARM_UP {
            one.push(at[0]);
            all.push(at[ACTORS - 1]);
        }
    }
    Figures {
        one_p50_ms: percentile(&mut one, 0.5),
        all_p50_ms: percentile(&mut all.clone(), 0.5),
        all_p90_ms: percentile(&mut all.clone(), 0.9),
        all_max_ms: percentile(&mut all.clone(), 1.0),
        caught_up: all.iter().filter(|&&ms| ms > 1_000.0).count(),
    }
}

#[test]
#[ignore = "a benchmark: run with --ignored --nocapture"]
fn tls_vs_tcp_on_the_weights_path() {
    let certs = TempDir::new("bench-wcerts");
    init_certs(certs.path(), &CertOptions::default()).unwrap();
    println!(
        "weights: {:.1} MB signed payload, {ACTORS} actors, {VERSIONS} versions per mode after \
         {WARM_UP} of warm-up",
        (PARAMETERS * 4) as f64 / 1e6
    );
    let mut ratios = Vec::new();
    for (round, (tcp, tls)) in tcp_tls_rounds(ROUNDS, certs.path(), "w", run)
        .iter()
        .enumerate()
    {
        for (name, f) in [("tcp", tcp), ("tls", tls)] {
            println!(
                "round {round} {name}: publish -> one actor p50 {:.1} ms; -> all {ACTORS} p50 \
                 {:.1} ms p90 {:.1} ms max {:.1} ms; {} of {VERSIONS} caught up by the poll",
                f.one_p50_ms, f.all_p50_ms, f.all_p90_ms, f.all_max_ms, f.caught_up
            );
        }
        let r = [
            tls.one_p50_ms / tcp.one_p50_ms,
            tls.all_p50_ms / tcp.all_p50_ms,
            tls.all_p90_ms / tcp.all_p90_ms,
        ];
        println!(
            "round {round} tls/tcp: one p50 x{:.3}, all p50 x{:.3}, all p90 x{:.3}",
            r[0], r[1], r[2]
        );
        ratios.push(r);
    }
    let m = |i: usize| median(ratios.iter().map(|r| r[i]).collect());
    println!(
        "median of {ROUNDS} rounds, tls/tcp: one p50 x{:.3}, all p50 x{:.3}, all p90 x{:.3}",
        m(0),
        m(1),
        m(2)
    );
}
