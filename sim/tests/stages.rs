//! Each stage predicate met and missed in constructed scenes.

use foresight_common::{Environment, StageEventKind};
use foresight_sim::Sim;
use foresight_sim::tasks::Status;
use rapier3d::prelude::*;

/// One step with both grippers holding still.
fn hold_step(s: &mut Sim) -> foresight_common::StepResult {
    let a = s.world().unwrap().hold_action();
    s.step(&a).unwrap()
}

fn sim(task: &str, seed: u64) -> Sim {
    let mut s = Sim::new();
    s.reset(task, seed).unwrap();
    s
}

fn obj(s: &Sim, name: &str) -> usize {
    s.world()
        .unwrap()
        .find(name)
        .unwrap_or_else(|| panic!("no {name}"))
}

fn put(s: &mut Sim, o: usize, p: Vector) {
    s.world_mut()
        .unwrap()
        .set_pose(o, Pose::from_translation(p));
}

fn status(s: &mut Sim) -> Vec<Status> {
    s.evaluate().unwrap().status
}

fn settle(s: &mut Sim, n: usize) {
    for _ in 0..n {
        hold_step(s);
    }
}

#[test]
fn cube_on_plate_vs_beside() {
    for seed in 0..5 {
        let mut s = sim("cube_stack", seed);
        let (plate, red, orange) = (
            obj(&s, "plate"),
            obj(&s, "red_cube"),
            obj(&s, "orange_cube"),
        );
        let pp = s.world().unwrap().pos(plate);
        put(&mut s, red, pp + Vector::new(0.2, 0.0, 0.02));
        settle(&mut s, 10);
        assert_eq!(status(&mut s)[0], Status::None, "beside the plate");
        put(&mut s, red, pp + Vector::new(0.0, 0.0, 0.0255));
        settle(&mut s, 10);
        assert_eq!(status(&mut s)[0], Status::Done, "on the plate");
        // orange well centred on red stays and counts; offset by 3 cm it falls off
        let rp = s.world().unwrap().pos(red);
        put(&mut s, orange, rp + Vector::new(0.004, 0.0, 0.0405));
        settle(&mut s, 20);
        assert_eq!(status(&mut s)[1], Status::Done, "orange on red");
        put(&mut s, orange, rp + Vector::new(0.03, 0.0, 0.0405));
        settle(&mut s, 40);
        let st = status(&mut s);
        assert_ne!(
            st[1],
            Status::Done,
            "orange hanging 3 cm off red must not count"
        );
        assert_eq!(st[2], Status::None);
    }
}

#[test]
fn knocking_a_placed_cube_off_emits_failed() {
    let mut s = sim("cube_stack", 11);
    let (plate, red) = (obj(&s, "plate"), obj(&s, "red_cube"));
    let pp = s.world().unwrap().pos(plate);
    put(&mut s, red, pp + Vector::new(0.0, 0.0, 0.0255));
    let r = hold_step(&mut s);
    let kinds: Vec<_> = r.events.iter().map(|e| (e.stage, e.kind)).collect();
    assert!(kinds.contains(&(0, StageEventKind::Entered)), "{kinds:?}");
    assert!(kinds.contains(&(0, StageEventKind::Completed)), "{kinds:?}");
    assert!(kinds.contains(&(1, StageEventKind::Entered)), "{kinds:?}");
    put(&mut s, red, pp + Vector::new(0.25, 0.0, 0.02));
    let r = hold_step(&mut s);
    assert!(
        r.events
            .iter()
            .any(|e| e.stage == 0 && e.kind == StageEventKind::Failed),
        "{:?}",
        r.events
    );
}

#[test]
fn lid_open_vs_closed_and_balls_in_bin() {
    let mut s = sim("pick_trash", 4);
    assert_eq!(status(&mut s), vec![Status::None; 3], "closed lid at start");
    s.world_mut().unwrap().set_lid(1.2);
    assert_eq!(
        status(&mut s)[0],
        Status::None,
        "lid below the detent is not open"
    );
    s.world_mut().unwrap().set_lid(1.9);
    assert_eq!(status(&mut s)[0], Status::Done, "lid open");
    let (bin, b1, b2) = (
        obj(&s, "bin"),
        obj(&s, "paper_ball_1"),
        obj(&s, "paper_ball_2"),
    );
    let bp = s.world().unwrap().pos(bin);
    put(&mut s, b1, bp + Vector::new(0.3, 0.0, 0.03));
    assert_eq!(status(&mut s)[1], Status::None, "ball beside the bin");
    put(&mut s, b1, bp + Vector::new(0.02, 0.0, 0.03));
    assert_eq!(status(&mut s)[1], Status::Partial, "one ball in");
    put(&mut s, b2, bp + Vector::new(-0.02, 0.0, 0.03));
    assert_eq!(status(&mut s)[1], Status::Done, "both balls in");
    assert_eq!(status(&mut s)[2], Status::None, "lid still open");
    s.world_mut().unwrap().set_lid(0.0);
    assert_eq!(status(&mut s)[2], Status::Done, "lid closed after opening");
    // balls dropped on a closed lid do not end up in the bin
    let mut s = sim("pick_trash", 4);
    let bp = s.world().unwrap().pos(obj(&s, "bin"));
    let b1 = obj(&s, "paper_ball_1");
    put(&mut s, b1, bp + Vector::new(0.0, 0.0, 0.16));
    settle(&mut s, 40);
    assert_eq!(
        status(&mut s)[1],
        Status::None,
        "a ball cannot fall through the closed lid"
    );
}

#[test]
fn roll_on_holder_vs_beside() {
    let mut s = sim("set_paper_roll", 2);
    let (roll, holder) = (obj(&s, "paper_roll"), obj(&s, "holder"));
    let hp = s.world().unwrap().pos(holder);
    put(&mut s, roll, hp + Vector::new(0.12, 0.0, 0.046));
    settle(&mut s, 10);
    assert_eq!(status(&mut s)[2], Status::None, "beside the holder");
    put(&mut s, roll, hp + Vector::new(0.0, 0.0, 0.0565));
    settle(&mut s, 10);
    assert_eq!(status(&mut s)[2], Status::Done, "over the post");
    // dropped onto the post 5 cm off-centre (the clearance is 3.8 cm since suite v5), the tube
    // catches on the post and is not inserted
    put(&mut s, roll, hp + Vector::new(0.05, 0.0, 0.2));
    settle(&mut s, 40);
    assert_ne!(
        status(&mut s)[2],
        Status::Done,
        "off-centre drop must not insert"
    );
}

#[test]
fn peanuts_and_bread_in_bowls() {
    let mut s = sim("transfer_food", 5);
    let (small, large) = (obj(&s, "small_bowl"), obj(&s, "large_bowl"));
    let (p1, p2) = (obj(&s, "peanut_1"), obj(&s, "peanut_2"));
    let sp = s.world().unwrap().pose(small);
    assert_eq!(status(&mut s)[0], Status::None);
    put(&mut s, p1, sp.transform_point(Vector::new(0.0, 0.02, 0.02)));
    settle(&mut s, 10);
    assert_eq!(
        status(&mut s)[0],
        Status::Partial,
        "one peanut in the small bowl"
    );
    put(
        &mut s,
        p2,
        sp.transform_point(Vector::new(0.0, -0.02, 0.02)),
    );
    settle(&mut s, 10);
    assert_eq!(
        status(&mut s)[0],
        Status::Done,
        "both peanuts in the small bowl"
    );
    assert_eq!(status(&mut s)[1], Status::None, "nothing poured yet");
    let lp = s.world().unwrap().pose(large);
    for (i, name) in ["bread_1", "bread_2"].iter().enumerate() {
        let b = obj(&s, name);
        put(
            &mut s,
            b,
            lp.transform_point(Vector::new(-0.05 + 0.05 * i as f32, 0.0, 0.03)),
        );
        settle(&mut s, 10);
        let want = if i < 1 { Status::Partial } else { Status::Done };
        assert_eq!(status(&mut s)[2], want, "{} bread in the large bowl", i + 1);
    }
    // all peanuts into the large bowl completes the pour
    for (i, name) in ["peanut_1", "peanut_2", "peanut_3", "peanut_4"]
        .iter()
        .enumerate()
    {
        let p = obj(&s, name);
        put(
            &mut s,
            p,
            lp.transform_point(Vector::new(-0.06 + 0.04 * i as f32, 0.06, 0.02)),
        );
    }
    settle(&mut s, 10);
    assert_eq!(status(&mut s)[1], Status::Done, "poured");
}

#[test]
fn marks_wiped_vs_not() {
    let mut s = sim("wipe_whiteboard", 6);
    let (cover, eraser) = (obj(&s, "cover_plate"), obj(&s, "eraser"));
    let marks = {
        let w = s.world().unwrap();
        s.task().unwrap().slots(w)[3].0
    };
    // with the cover plate down, the eraser cannot wipe the marks under it
    put(&mut s, eraser, marks + Vector::new(0.0, 0.0, 0.0151));
    assert_eq!(
        status(&mut s)[2],
        Status::None,
        "marks covered by the plate"
    );
    put(&mut s, cover, Vector::new(marks.x, marks.y + 0.35, 0.004));
    // eraser hovering above the marks wipes nothing
    put(&mut s, eraser, marks + Vector::new(0.0, 0.0, 0.05));
    assert_eq!(status(&mut s)[2], Status::None, "eraser in the air");
    // one touch in the middle wipes some cells
    put(&mut s, eraser, marks + Vector::new(0.0, 0.0, 0.0151));
    assert_eq!(status(&mut s)[2], Status::Partial, "one touch");
    // a full sweep wipes all
    for dx in [-0.02f32, 0.0, 0.02] {
        for k in 0..8 {
            let dy = -0.07 + 0.02 * k as f32;
            put(&mut s, eraser, marks + Vector::new(dx, dy, 0.0151));
            status(&mut s);
        }
    }
    assert_eq!(status(&mut s)[2], Status::Done, "swept");
}

#[test]
fn an_episode_ends_after_stall_steps_without_a_completed_stage() {
    // holding still completes nothing: the episode ends at the limit, before the horizon
    let mut s = sim("cube_stack", 3);
    let horizon = foresight_sim::spec("cube_stack").unwrap().max_steps;
    let limit = foresight_sim::stall_limit(horizon);
    assert!(limit < horizon, "the limit must come before the horizon");
    let mut steps = 0;
    while !hold_step(&mut s).done {
        steps += 1;
        assert!(steps <= horizon, "no end at the horizon either");
    }
    assert_eq!(steps + 1, limit, "a still episode ends after {limit} steps");
    // a completed stage restarts the count
    let mut s = sim("cube_stack", 3);
    let (plate, red) = (obj(&s, "plate"), obj(&s, "red_cube"));
    settle(&mut s, limit - 20);
    let pp = s.world().unwrap().pos(plate);
    put(&mut s, red, pp + Vector::new(0.0, 0.0, 0.0255));
    let mut completed_at = None;
    for t in 0..limit {
        let r = hold_step(&mut s);
        if r.events.iter().any(|e| e.kind == StageEventKind::Completed) {
            completed_at.get_or_insert(t);
        }
        assert!(
            !r.done,
            "ended {t} steps after the cube was put on the plate"
        );
        if completed_at.is_some_and(|c| t > c + 30) {
            break;
        }
    }
    assert!(
        completed_at.is_some(),
        "the cube on the plate completed stage 0"
    );
}

#[test]
fn a_body_launched_out_of_the_world_is_parked_and_ends_the_episode() {
    let mut s = sim("cube_stack", 1);
    let cube = obj(&s, "red_cube");
    put(&mut s, cube, Vector::new(1.0e6, 0.0, 0.5));
    let r = hold_step(&mut s);
    let p = s.world().unwrap().pos(cube);
    assert_eq!(
        (p.x, p.y, p.z),
        (0.0, 0.0, -1.0),
        "parked under the table, at rest"
    );
    assert!(r.done, "a fallen cube is unrecoverable: the episode ends");
}
