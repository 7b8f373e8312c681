//! What the ed25519 signatures cost on their own (issue 13), measured, not asserted: for each
//! signed message, the wire's own work (encode, then decode with its checks) against signing
//! and verifying it, in this process without any transport. A weights message of the default
//! policy's size, a labeled episode of 100 steps and an ack of 64 episode ids.
//!
//! Run: `cargo test --release --test bench_signing -- --ignored --nocapture`; figures in
//! docs/benchmarks.md ("Signatures on their own").

mod support;

use foresight_common::episode::StageLabels;
use foresight_common::protocol::{EpisodeAck, LabeledEpisode, SignedMessage, WeightsMsg};
use foresight_common::signing::{Sig, Signer, Verifier};
use std::time::Instant;
use support::*;

/// Median microseconds of `f` over `n` calls, after 3 untimed ones.
fn micros(n: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..3 {
        f();
    }
    median(
        (0..n)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e6
            })
            .collect(),
    )
}

fn report<M: SignedMessage + Clone>(name: &str, msg: &M, n: usize, signer: &Signer) {
    let verifier = Verifier::of(signer);
    let bytes = msg.encode();
    assert!(
        msg.verify_with(&verifier).is_ok(),
        "{name}: the message must verify"
    );
    let wire = micros(n, || {
        let b = msg.encode();
        M::decode("bench", &b).unwrap();
    });
    let mut m = msg.clone();
    let sign_us = micros(n, || m.sign_with(signer));
    let verify_us = micros(n, || assert!(msg.verify_with(&verifier).is_ok()));
    println!(
        "{name}: {} bytes; encode + decode {wire:.1} us; sign {sign_us:.1} us, verify {verify_us:.1} \
         us: signing and verifying x{:.3} of the wire's work",
        bytes.len(),
        (sign_us + verify_us) / wire
    );
}

#[test]
#[ignore = "a benchmark: run with --ignored --nocapture"]
fn what_signatures_cost_on_their_own() {
    // The default policy's 3,407,563 float32 parameters.
    let payload: Vec<u8> = (0..3_407_563 * 4).map(|i| (i % 251) as u8).collect();
    let weights = WeightsMsg::new(7, 700, "bench-cfg".into(), payload).signed(&learner_key());
    // Signing a weights message covers its payload's sha256, computed once when it is made;
    // `new` above included, the digest is part of what the learner pays per version.
    let digest_us = micros(5, || {
        let _ = WeightsMsg::new(7, 700, "bench-cfg".into(), weights.payload.clone());
    });
    println!("weights: WeightsMsg::new (copy and sha256 of the payload) {digest_us:.0} us");
    report("weights", &weights, 5, &learner_key());

    let mut episode = sim_episode("bench-0", "a0", 100, true);
    let steps = episode.steps.len();
    episode.labels = Some(StageLabels {
        stage_of_step: vec![0; steps],
        y: vec![1.0; steps],
        source: "sim_events".into(),
    });
    let labeled = LabeledEpisode {
        actor_id: "a0".into(),
        episode,
        finished_unix_ms: 1,
        signature: Sig::default(),
    }
    .signed(&labeler_key());
    report("labeled episode", &labeled, 200, &labeler_key());

    let ack = EpisodeAck {
        learner_id: "learner".into(),
        actor_id: "a0".into(),
        episode_ids: (0..64).map(|i| format!("{i:032x}")).collect(),
        replay_len: 1_000,
        signature: Sig::default(),
    }
    .signed(&learner_key());
    report("ack of 64 episodes", &ack, 500, &learner_key());
}
