//! Property-based fuzz of every decoder of network input (issue 13): arbitrary bytes, valid
//! messages with random byte edits and truncations, and valid headers over random bodies, for
//! each message kind, the replay store's record decoder, the episode check and the weights blob
//! decoder. No input may panic, and none may make a decoder allocate much more than its input
//! (a counting allocator records the largest single allocation made while decoding).
//!
//! About 120,000 cases in all; a few seconds in release.

mod support;

use foresight_common::protocol::{
    EpisodeAck, LabeledEpisode, RawEpisode, StatusMsg, WeightsMsg, WireMessage,
};
use foresight_common::signing::Sig;
use foresight_common::validate::{EpisodeLimits, check_episode};
use foresight_policy::wire::{Interface, decode_payload};
use proptest::prelude::*;
use proptest::test_runner::Config;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// Records the largest allocation of the current thread while armed.
struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ARMED.try_with(|a| {
            if a.get() {
                let _ = LARGEST.try_with(|l| l.set(l.get().max(layout.size())));
            }
        });
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ARMED.try_with(|a| {
            if a.get() {
                let _ = LARGEST.try_with(|l| l.set(l.get().max(new_size)));
            }
        });
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// The most one decode of a small input may allocate at once.
const MAX_ALLOCATION: usize = 4 << 20;

fn interface() -> Interface {
    Interface {
        obs_dim: 12,
        action_dim: 4,
        tasks: vec!["cube_stack".into()],
        action_anchors: vec![],
    }
}

/// Runs every decoder on `bytes`; panics (failing the property) on a too large allocation.
fn decode_all(bytes: &[u8]) {
    let limits = EpisodeLimits::default();
    LARGEST.with(|l| l.set(0));
    ARMED.with(|a| a.set(true));
    let key = "foresight/episodes/raw/a0";
    if let Ok(r) = RawEpisode::decode(key, bytes) {
        let _ = check_episode(&r.episode, &limits, None, false);
    }
    for l in [
        LabeledEpisode::decode(key, bytes),
        LabeledEpisode::decode_stored("replay", bytes),
    ]
    .into_iter()
    .flatten()
    {
        let _ = check_episode(&l.episode, &limits, None, true);
    }
    let _ = EpisodeAck::decode(key, bytes);
    if let Ok(w) = WeightsMsg::decode(key, bytes) {
        let _ = w.checksum_ok();
    }
    let _ = StatusMsg::decode(key, bytes);
    ARMED.with(|a| a.set(false));
    let largest = LARGEST.with(|l| l.get());
    assert!(
        largest <= MAX_ALLOCATION.max(bytes.len() * 4),
        "a {}-byte input made a decoder allocate {largest} bytes at once",
        bytes.len()
    );
}

/// Valid messages of every kind, to mutate.
fn seeds() -> Vec<Vec<u8>> {
    let raw = RawEpisode {
        actor_id: "a0".into(),
        episode: support::sim_episode("s1", "a0", 4, true),
        finished_unix_ms: 7,
    };
    let labeled = foresight_learner::replay::tests_support::labeled("s2", 3);
    let ack = EpisodeAck {
        learner_id: "learner".into(),
        actor_id: "a0".into(),
        episode_ids: vec!["s1".into(), "s2".into()],
        replay_len: 2,
        signature: Sig::default(),
    };
    let weights = WeightsMsg::new(3, 30, "cfg".into(), vec![1, 2, 3, 4]);
    let status = StatusMsg {
        service: "actor".into(),
        instance: "a0".into(),
        state: "running".into(),
        uptime_s: 1.0,
        values: [("x".to_string(), 1.0)].into_iter().collect(),
        unix_ms: 1,
    };
    vec![
        raw.encode(),
        labeled.encode(),
        ack.encode(),
        weights.encode(),
        status.encode(),
    ]
}

fn config(cases: u32) -> Config {
    Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    }
}

proptest! {
    #![proptest_config(config(40_000))]
    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        decode_all(&bytes);
    }
}

proptest! {
    #![proptest_config(config(50_000))]
    #[test]
    fn mutated_messages_never_panic(
        seed in 0usize..5,
        edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..6),
        cut in proptest::option::of(any::<prop::sample::Index>()),
    ) {
        let mut bytes = seeds()[seed].clone();
        for (at, b) in edits {
            let i = at.index(bytes.len());
            bytes[i] = b;
        }
        if let Some(c) = cut {
            bytes.truncate(c.index(bytes.len() + 1));
        }
        decode_all(&bytes);
    }
}

proptest! {
    #![proptest_config(config(25_000))]
    #[test]
    fn valid_headers_over_random_bodies_never_panic(
        seed in 0usize..5,
        body in prop::collection::vec(any::<u8>(), 0..256),
    ) {
        // The 7-byte header of a real message of that kind, then a random body.
        let mut bytes = seeds()[seed][..7].to_vec();
        bytes.extend(body);
        decode_all(&bytes);
    }
}

proptest! {
    #![proptest_config(config(5_000))]
    #[test]
    fn weights_blobs_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        LARGEST.with(|l| l.set(0));
        ARMED.with(|a| a.set(true));
        let _ = decode_payload(&bytes, &interface());
        ARMED.with(|a| a.set(false));
        let largest = LARGEST.with(|l| l.get());
        prop_assert!(largest <= MAX_ALLOCATION, "allocated {} at once", largest);
    }
}

/// The counting allocator sees allocations (so the bound above can fail).
#[test]
fn the_allocation_bound_can_fail() {
    LARGEST.with(|l| l.set(0));
    ARMED.with(|a| a.set(true));
    let v = vec![0u8; MAX_ALLOCATION + 1];
    ARMED.with(|a| a.set(false));
    assert_eq!(v.len(), MAX_ALLOCATION + 1);
    assert!(LARGEST.with(|l| l.get()) > MAX_ALLOCATION);
}
