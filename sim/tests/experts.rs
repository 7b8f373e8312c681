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

/// Suite v9: once the wiping stage is done, the observation's focus names the eraser's home (not
/// the next mark) and the expert takes it there: the eraser never wipes on after the stage.
#[test]
fn the_wiping_expert_stops_where_the_stage_is_done() {
    // observation indices (docs/episode-format.md): the eraser's slot, the active object's
    // destination relative to it, the marks' unwiped fraction (the marks centre slot's scalar)
    const ERASER: usize = 17 + 2 * 4;
    const DEST_REL: usize = 123;
    const UNWIPED: usize = 17 + 3 * 4 + 3;
    for seed in 0..10 {
        let ep = expert_episode("wipe_whiteboard", seed);
        assert!(ep.is_success(), "seed {seed}");
        let done = ep
            .stage_events
            .iter()
            .find(|e| e.stage == 2 && e.kind == foresight_common::StageEventKind::Completed)
            .expect("the wiping stage completes")
            .step as usize;
        let home = &ep.steps[0].obs[ERASER..ERASER + 3];
        let after = &ep.steps[done + 1].obs;
        for k in 0..3 {
            let destination = after[ERASER + k] + after[DEST_REL + k];
            assert!(
                (destination - home[k]).abs() < 1e-3,
                "seed {seed}: after the wiping stage the focus points at {destination} on axis \
                 {k}, not at the eraser's home {}",
                home[k]
            );
        }
        let unwiped_then = after[UNWIPED];
        let unwiped_end = ep.steps.last().unwrap().obs[UNWIPED];
        // the eraser slides home over the board, so it may sweep the marks on its way (up to
        // two since v12, whose stage is done with five or more left), but it seeks no more
        assert!(
            unwiped_then > 0.0 && unwiped_end >= unwiped_then - 2.5 / 15.0,
            "seed {seed}: {unwiped_then} of the marks left at the stage's end, {unwiped_end} at \
             the episode's: the expert wiped on"
        );
    }
}
