//! Scripted experts: at least 95 % success on 40 seeds per task, with variation between seeds.

use foresight_sim::{
    ACTION_DIM, OBS_DIM, PRIVILEGED_DIM, TASKS, expert_episode, longest_stall, spec, stall_limit,
};

#[test]
fn each_expert_succeeds_on_95_percent_of_40_seeds() {
    let mut report = Vec::new();
    for task in TASKS {
        let sp = spec(task).unwrap();
        let mut ok = 0;
        let mut lens = Vec::new();
        for seed in 0..40 {
            let ep = expert_episode(task, seed);
            assert_eq!(ep.id, format!("{task}-expert-{seed}"));
            assert!(
                ep.len() <= sp.max_steps,
                "{task} {seed}: {} steps",
                ep.len()
            );
            for s in &ep.steps {
                assert_eq!(s.obs.len(), OBS_DIM);
                assert_eq!(s.action.len(), ACTION_DIM);
                assert_eq!(s.privileged.len(), PRIVILEGED_DIM);
                assert!(s.action.iter().all(|a| a.is_finite() && a.abs() <= 2.3));
            }
            if ep.is_success() {
                ok += 1;
                // the stall end never cuts an expert: its slowest stage leaves a margin
                let (stall, limit) = (longest_stall(&ep) as usize, stall_limit(sp.max_steps));
                assert!(
                    stall * 3 / 2 <= limit,
                    "{task} {seed}: {stall} steps without a completed stage (limit {limit})"
                );
            }
            lens.push(ep.len());
        }
        report.push(format!("{task}: {ok}/40"));
        assert!(
            ok >= 38,
            "{task}: expert succeeded on {ok}/40 seeds (< 95 %)"
        );
        // natural variation: not every seed takes the same number of steps
        lens.sort();
        lens.dedup();
        assert!(
            lens.len() >= 5,
            "{task}: only {} distinct episode lengths",
            lens.len()
        );
    }
    println!("{}", report.join(", "));
}

#[test]
fn seeds_randomize_scene_and_base() {
    for task in TASKS {
        let a = expert_episode(task, 1);
        let b = expert_episode(task, 2);
        // base pose (privileged) and the first observation differ between seeds
        let pa = &a.steps[0].privileged;
        let pb = &b.steps[0].privileged;
        let base = foresight_sim::MAX_OBJS * 10 + 12;
        assert_ne!(
            pa[base..base + 3],
            pb[base..base + 3],
            "{task}: base pose not randomized"
        );
        assert_ne!(a.steps[0].obs, b.steps[0].obs, "{task}");
        // the task one-hot is set
        let k = foresight_sim::task_index(task).unwrap();
        assert_eq!(a.steps[0].obs[12 + k], 1.0);
    }
}

#[test]
fn demonstrations_record_the_expert_correction_not_the_executed_noise() {
    use foresight_sim::{Dart, expert_episode_with_dart};
    for task in TASKS {
        let held = |hold| {
            expert_episode_with_dart(
                task,
                3,
                Dart {
                    amplitude: 0.15,
                    hold,
                },
            )
        };
        // noise held for 8 steps takes the demonstration elsewhere than noise drawn every step
        assert_ne!(held(1).steps[5].obs, held(8).steps[5].obs, "{task}");
    }
    for hold in [1, 8] {
        for task in TASKS {
            let clean = expert_episode_with_dart(task, 3, Dart::OFF);
            let dart = expert_episode_with_dart(
                task,
                3,
                Dart {
                    amplitude: 0.15,
                    hold,
                },
            );
            // the same first state, so the same recorded command: the noise is not in the record
            assert_eq!(clean.steps[0].obs, dart.steps[0].obs, "{task}");
            assert_eq!(clean.steps[0].action, dart.steps[0].action, "{task}");
            // but it was executed: the states the demonstration visits differ
            assert_ne!(clean.steps[5].obs, dart.steps[5].obs, "{task} hold {hold}");
        }
    }
}

/// The paper roll's place carries with executed, unrecorded noise (its own DART) while the
/// roll is high, and comes down without it: the demonstrations show the way back to the seat
/// from where an imitator overshoots, and a clean last descent and release.
#[test]
fn the_paper_roll_demonstrations_correct_overshoots_and_descend_clean() {
    const DEST: usize = 123;
    const DONE: usize = 126;
    let (mut pushed_away, mut grew_low) = (0, 0);
    for seed in 0..10 {
        let ep = expert_episode("set_paper_roll", seed);
        let carrying: Vec<_> = ep
            .steps
            .iter()
            .filter(|s| s.obs[DONE + 1] == 1.0 && s.obs[DONE + 2] == 0.0 && s.obs[5] == 1.0)
            .collect();
        for w in carrying.windows(2) {
            let (a, b) = (&w[0].obs, &w[1].obs);
            let err = |o: &[f32]| o[DEST].hypot(o[DEST + 1]);
            let step = [w[0].action[0] - a[0], w[0].action[1] - a[1]];
            let toward = step[0] * a[DEST] + step[1] * a[DEST + 1] > 0.0;
            let grew = err(b) > err(a) + 5e-4;
            if -a[DEST + 2] > 0.09 && toward && grew {
                pushed_away += 1;
            }
            if -a[DEST + 2] < 0.06 && grew {
                grew_low += 1;
            }
        }
    }
    assert!(
        pushed_away >= 3,
        "the recorded carry should point at the seat while the executed one drifts off it \
         ({pushed_away} steps in 10 demonstrations)"
    );
    assert_eq!(grew_low, 0, "the last descent should run without noise");
}

/// Executed noise moves positions only: the paper roll's demonstrations never turn a wrist (no
/// expert of it does), so a policy's wrist commands stay constant. Noise that turned them (suite
/// v8's first paper-roll carry) taught the base to turn its wrists on every task.
#[test]
fn the_paper_roll_demonstrations_never_turn_a_wrist() {
    for seed in 0..10 {
        let ep = expert_episode("set_paper_roll", seed);
        for (i, s) in ep.steps.iter().enumerate() {
            assert_eq!(
                (s.obs[3], s.obs[9]),
                (0.0, 0.0),
                "seed {seed} step {i}: a wrist turned"
            );
        }
    }
}
