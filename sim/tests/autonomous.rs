//! The autonomous mixture: per task at least 20 % full successes, at least 20 % non-successes,
//! and at least two distinct failure modes among the non-successes.

use foresight_common::{EpisodeSource, Outcome};
use foresight_sim::dataset::AUTONOMOUS_SEED_BASE;
use foresight_sim::{FAILURE_MODES, TASKS, autonomous_episode};
use std::collections::BTreeSet;

#[test]
fn autonomous_mixture_per_task() {
    let n = 40;
    for task in TASKS {
        let mut success = 0;
        let mut not_success = 0;
        let mut modes_failed = BTreeSet::new();
        let mut partial_or_failure = [0; 2];
        for i in 0..n {
            let seed = AUTONOMOUS_SEED_BASE + i;
            let ep = autonomous_episode(task, seed);
            assert_eq!(ep.id, format!("{task}-autonomous-{seed}"));
            let EpisodeSource::Autonomous { failure_mode } = &ep.source else {
                panic!("{task}: wrong source");
            };
            if let Some(m) = failure_mode {
                assert!(
                    FAILURE_MODES.contains(&m.as_str()) || m == "recovered_grasp_miss",
                    "{m}"
                );
            }
            match ep.outcome() {
                Outcome::Success => success += 1,
                o => {
                    not_success += 1;
                    partial_or_failure[(o == Outcome::Failure) as usize] += 1;
                    if let Some(m) = failure_mode {
                        modes_failed.insert(m.clone());
                    }
                }
            }
        }
        println!(
            "{task}: success {success}/{n}, partial {}, failure {}, failing modes {modes_failed:?}",
            partial_or_failure[0], partial_or_failure[1]
        );
        assert!(success * 5 >= n, "{task}: {success}/{n} successes (< 20 %)");
        assert!(
            not_success * 5 >= n,
            "{task}: {not_success}/{n} non-successes (< 20 %)"
        );
        assert!(
            modes_failed.len() >= 2,
            "{task}: failing modes {modes_failed:?}"
        );
    }
}

#[test]
fn failure_modes_are_not_just_noise() {
    // a clean rollout (no injected mode) of the same scene succeeds far more often than injected ones
    let mut clean = (0, 0);
    let mut injected = (0, 0);
    for task in TASKS {
        for i in 0..30 {
            let ep = autonomous_episode(task, AUTONOMOUS_SEED_BASE + 500 + i);
            let EpisodeSource::Autonomous { failure_mode } = &ep.source else {
                unreachable!()
            };
            let t = match failure_mode.as_deref() {
                None | Some("recovered_grasp_miss") => &mut clean,
                Some(_) => &mut injected,
            };
            t.0 += ep.is_success() as u32;
            t.1 += 1;
        }
    }
    let rate = |t: (u32, u32)| t.0 as f32 / t.1.max(1) as f32;
    println!("clean {clean:?} injected {injected:?}");
    assert!(rate(clean) > 0.8, "clean rollouts: {clean:?}");
    assert!(
        rate(injected) < rate(clean) - 0.3,
        "injected {injected:?} vs clean {clean:?}"
    );
}
