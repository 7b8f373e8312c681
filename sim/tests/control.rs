//! Suite v2's action interface: position targets the controller reaches, a debounced gripper,
//! and the observation's focus features.

use foresight_common::Environment;
use foresight_sim::world::{LEFT, RELEASE_DEBOUNCE, RIGHT};
use foresight_sim::{OBS_DIM, Sim, TASKS};

fn tcp(obs: &[f32], arm: usize) -> [f32; 3] {
    [obs[arm * 6], obs[arm * 6 + 1], obs[arm * 6 + 2]]
}

#[test]
fn the_controller_reaches_a_commanded_target_within_a_millimetre() {
    for task in TASKS {
        let mut sim = Sim::new();
        let start = sim.reset(task, 7).unwrap().state;
        let mut a = sim.world().unwrap().hold_action();
        let goal = [
            [start[0] + 0.08, start[1] - 0.05, start[2] - 0.1],
            [start[6] + 0.03, start[7] + 0.06, start[8] + 0.04],
        ];
        for arm in [LEFT, RIGHT] {
            a[arm * 5..arm * 5 + 3].copy_from_slice(&goal[arm]);
            a[arm * 5 + 3] = 0.5;
        }
        // 10 cm at up to 2 cm per step and axis: 5 steps, then it stays
        let mut obs = start.clone();
        for _ in 0..7 {
            obs = sim.step(&a).unwrap().observation.state;
        }
        for arm in [LEFT, RIGHT] {
            let p = tcp(&obs, arm);
            for k in 0..3 {
                assert!(
                    (p[k] - goal[arm][k]).abs() < 1e-3,
                    "{task} arm {arm} axis {k}: at {} for target {}",
                    p[k],
                    goal[arm][k]
                );
            }
            assert!((obs[arm * 6 + 3] - 0.5).abs() < 1e-4, "{task} wrist");
        }
        // never faster than 2 cm per step on an axis
        let mut sim = Sim::new();
        let start = sim.reset(task, 7).unwrap().state;
        let mut far = sim.world().unwrap().hold_action();
        far[0] += 0.3;
        let one = sim.step(&far).unwrap().observation.state;
        assert!(((one[0] - start[0]) - 0.02).abs() < 1e-4, "{task}");
        // a non-finite target holds the coordinate
        let mut nan = sim.world().unwrap().hold_action();
        nan[1] = f32::NAN;
        nan[2] = f32::INFINITY;
        let two = sim.step(&nan).unwrap().observation.state;
        assert!((two[1] - one[1]).abs() < 1e-5 && (two[2] - one[2]).abs() < 1e-5);
        assert_eq!(two.len(), OBS_DIM);
    }
}

/// The right gripper of cube_stack closed on the cube nearest to it.
fn holding_a_cube() -> (Sim, usize) {
    let mut sim = Sim::new();
    sim.reset("cube_stack", 3).unwrap();
    let w = sim.world().unwrap();
    let cube = ["red_cube", "orange_cube", "purple_cube"]
        .iter()
        .map(|n| w.find(n).unwrap())
        .min_by(|&a, &b| {
            let d = |o| (w.pos(o) - w.grippers[RIGHT].pos).length();
            d(a).total_cmp(&d(b))
        })
        .unwrap();
    // the TCP target on the cube centre, open on the way, then close
    for i in 0..60 {
        let w = sim.world().unwrap();
        let p = w.to_base(w.pos(cube));
        let mut a = w.hold_action();
        let above = if i < 25 { 0.06 } else { 0.0 };
        a[5..8].copy_from_slice(&[p.x, p.y, p.z + above]);
        a[9] = if i < 40 { -1.0 } else { 1.0 };
        sim.step(&a).unwrap();
        if sim.world().unwrap().grippers[RIGHT].held == Some(cube) {
            return (sim, cube);
        }
    }
    panic!("the right gripper did not grasp the cube");
}

#[test]
fn a_release_needs_consecutive_open_commands() {
    let (mut sim, cube) = holding_a_cube();
    // open commands interleaved with closes never release
    for i in 0..20 {
        let mut a = sim.world().unwrap().hold_action();
        a[9] = if i % 2 == 0 { -1.0 } else { 1.0 };
        sim.step(&a).unwrap();
        assert_eq!(
            sim.world().unwrap().grippers[RIGHT].held,
            Some(cube),
            "one open step among closes released the cube (step {i})"
        );
    }
    // RELEASE_DEBOUNCE open steps start opening; the grip passes 0.5 on the step after
    let mut released_after = None;
    for i in 1..=6 {
        let mut a = sim.world().unwrap().hold_action();
        a[9] = -1.0;
        let obs = sim.step(&a).unwrap().observation.state;
        // the release under way is observable (130 + arm), before the grip state moves
        let progress = (i as f32 / RELEASE_DEBOUNCE as f32).min(1.0);
        assert!(
            (obs[130 + RIGHT] - progress).abs() < 1e-6,
            "open command {i}: release progress {} (expected {progress})",
            obs[130 + RIGHT]
        );
        if sim.world().unwrap().grippers[RIGHT].held.is_none() {
            released_after = Some(i);
            break;
        }
    }
    assert_eq!(released_after, Some(RELEASE_DEBOUNCE + 1));
}

#[test]
fn the_focus_points_at_the_first_cube_and_the_plate() {
    let mut sim = Sim::new();
    let obs = sim.reset("cube_stack", 5).unwrap().state;
    let w = sim.world().unwrap();
    let (red, plate) = (w.find("red_cube").unwrap(), w.find("plate").unwrap());
    let red_b = w.to_base(w.pos(red));
    let plate_b = w.to_base(w.pos(plate));
    for arm in [LEFT, RIGHT] {
        let t = tcp(&obs, arm);
        let v = &obs[117 + 3 * arm..120 + 3 * arm];
        for k in 0..3 {
            assert!(
                (v[k] - (red_b[k] - t[k])).abs() < 1e-4,
                "arm {arm} axis {k}"
            );
        }
        // the gripper-to-slot vectors: slot 1 is the red cube
        let s = &obs[57 + 30 * arm + 3..57 + 30 * arm + 6];
        for k in 0..3 {
            assert!((s[k] - (red_b[k] - t[k])).abs() < 1e-4);
        }
    }
    let d = &obs[123..126];
    assert!((d[0] - (plate_b.x - red_b.x)).abs() < 1e-3);
    assert!((d[1] - (plate_b.y - red_b.y)).abs() < 1e-3);
    assert_eq!(&obs[126..130], &[0.0; 4], "no stage done at the start");
}

#[test]
fn a_demonstration_replays_from_its_recorded_actions() {
    // the recorded action is what the controller executed: replaying it reproduces the episode
    for task in TASKS {
        let ep = foresight_sim::expert_episode(task, 11);
        assert!(ep.is_success(), "{task}: the expert failed seed 11");
        let mut sim = Sim::new();
        let mut obs = sim.reset(task, 11).unwrap().state;
        for (i, step) in ep.steps.iter().enumerate() {
            let drift = obs
                .iter()
                .zip(&step.obs)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(
                drift < 1e-5,
                "{task} step {i}: observation differs by {drift}"
            );
            obs = sim.step(&step.action).unwrap().observation.state;
        }
    }
}

/// set_paper_roll replayed from its expert until the left gripper holds the roll alone.
fn left_holding_the_roll() -> (Sim, usize) {
    let ep = foresight_sim::expert_episode("set_paper_roll", 4);
    let mut sim = Sim::new();
    sim.reset("set_paper_roll", 4).unwrap();
    let roll = sim.world().unwrap().find("paper_roll").unwrap();
    for step in &ep.steps {
        sim.step(&step.action).unwrap();
        let w = sim.world().unwrap();
        if w.held_by(roll) == Some(LEFT) && w.grippers[RIGHT].held.is_none() {
            return (sim, roll);
        }
    }
    panic!("the expert never handed the roll to the left gripper");
}

/// Drives the left TCP so that the held roll's centre heads for `centre` (world), `steps` times;
/// returns the lowest point of the roll.
fn carry_roll_to(sim: &mut Sim, roll: usize, centre: [f32; 3], steps: usize) -> f32 {
    for _ in 0..steps {
        let w = sim.world().unwrap();
        let offset = w.pos(roll) - w.grippers[LEFT].pos;
        let c = rapier3d::prelude::Vector::new(centre[0], centre[1], centre[2]);
        let tcp = w.to_base(c - offset);
        let mut a = w.hold_action();
        a[0..3].copy_from_slice(&[tcp.x, tcp.y, tcp.z]);
        sim.step(&a).unwrap();
    }
    let w = sim.world().unwrap();
    assert_eq!(w.held_by(roll), Some(LEFT), "the roll was dropped");
    w.pw.colliders[w.objs[roll].collider].compute_aabb().mins.z
}

#[test]
fn a_held_object_stops_on_fixed_furniture_instead_of_passing_through() {
    // lowered on the post's axis (13 mm of clearance around the post since suite v11, less where
    // the roll sits turned on it), the roll's wall lands on the holder's 10 mm base; before suite
    // v6 it went through it down to the table
    let (mut sim, roll) = left_holding_the_roll();
    let holder = sim
        .world()
        .unwrap()
        .pos(sim.world().unwrap().find("holder").unwrap());
    let (x, y) = (holder.x, holder.y);
    carry_roll_to(&mut sim, roll, [x, y, 0.25], 25);
    let bottom = carry_roll_to(&mut sim, roll, [x, y, -0.2], 25);
    assert!(
        (bottom - 0.010).abs() < 1e-3,
        "the roll's bottom at {bottom} m, not on the holder's base (0.010 m)"
    );
    // pushed on along the base until its wall runs into the post, it still rests on the base
    for i in 1..=6 {
        let bottom = carry_roll_to(&mut sim, roll, [x + 0.005 * i as f32, y, -0.2], 1);
        assert!(
            (bottom - 0.010).abs() < 1e-3,
            "{} mm off the axis: the roll's bottom at {bottom} m, not on the base",
            10 + 5 * i
        );
    }
    // the same descent away from the holder reaches the table
    let (mut sim, roll) = left_holding_the_roll();
    let (x, y) = (holder.x, holder.y - 0.22);
    carry_roll_to(&mut sim, roll, [x, y, 0.25], 25);
    let bottom = carry_roll_to(&mut sim, roll, [x, y, -0.2], 25);
    assert!(
        bottom.abs() < 2e-3,
        "the roll's bottom at {bottom} m, not on the table"
    );
}
