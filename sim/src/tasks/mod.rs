//! The five tasks, one file each, and the registry that lists them: scene construction with
//! per-trial randomization, stage predicates with the paper's 0 / 0.5 / 1 scoring (appendix
//! D.2), observation slots, and the expert plan.

use crate::script::{Block, Skill, tgt};
use crate::world::{GripEvent, LEFT, Lid, RIGHT, World, cuboid, open_box};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

mod cube_stack;
mod pick_trash;
mod set_paper_roll;
mod transfer_food;
mod wipe_whiteboard;

/// Credit of one stage at the current step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Status {
    None,
    Partial,
    Done,
}

impl Status {
    pub fn points(self) -> f32 {
        match self {
            Status::None => 0.0,
            Status::Partial => 0.5,
            Status::Done => 1.0,
        }
    }
}

/// What a task reports after each control step.
#[derive(Clone, Debug, PartialEq)]
pub struct Eval {
    pub status: Vec<Status>,
    /// Index of the stage being attempted.
    pub frontier: usize,
    /// The trial cannot be completed any more (e.g. an object fell off the table).
    pub unrecoverable: bool,
}

/// One object slot of the observation: position (world) plus one task-specific scalar.
pub type Slot = (Vector, f32);

/// The active object of the current stage and its destination (world points).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Focus {
    pub active: Vector,
    pub destination: Vector,
}

pub trait Task: Send {
    /// The task's entry in [`REGISTRY`]: its name and what does not change between trials.
    fn info(&self) -> &'static TaskInfo;
    fn name(&self) -> &'static str {
        self.info().name
    }
    fn instruction(&self) -> &'static str {
        self.info().instruction
    }
    fn stage_names(&self) -> &'static [&'static str] {
        self.info().stage_names
    }
    fn max_steps(&self) -> usize {
        self.info().max_steps
    }
    /// Update predicates after a control step (the world's grip events are those of this step).
    fn eval(&mut self, w: &World) -> Eval;
    /// Object slots for the observation (at most [`crate::MAX_SLOTS`]).
    fn slots(&self, w: &World) -> Vec<Slot>;
    /// The object the current stage works on and where it must go (world points), from the
    /// task's observable progress: what the expert's next move depends on, in the observation.
    fn focus(&self, w: &World) -> Focus;
    /// Task memory for the privileged state (at most 4 values).
    fn scalars(&self, w: &World) -> Vec<f32>;
    /// The expert's plan, one block per stage, given a style drawn per seed.
    fn plan(&self, w: &World, style: &Style) -> Vec<Block>;
    /// The object a stray arm knocks in the `knocked_object` mode, and the plan block before
    /// which the stray sweep happens.
    fn knock_target(&self) -> (usize, usize);
    /// Pair of plan blocks whose swap is this task's "wrong order" mistake.
    fn wrong_order(&self) -> (usize, usize);
    /// A whole plan with the stages done in a wrong order, where a block swap is not enough.
    fn wrong_order_plan(&self, _w: &World, _st: &Style) -> Option<Vec<Block>> {
        None
    }
}

/// How the scripted expert moves. Suite v2 uses one fixed style for every seed, so that the
/// expert's next action is a function of what the policy observes (v1 drew a hidden gain,
/// approach height and target offsets per episode, which no policy could infer).
#[derive(Clone, Debug)]
pub struct Style {
    /// Fraction of the remaining error the P-controller closes per step.
    pub gain: f32,
    /// Approach height above a grasp point (m).
    pub approach: f32,
}

impl Style {
    pub fn fixed() -> Self {
        Style {
            gain: 0.6,
            approach: 0.07,
        }
    }
}

/// Where the `i`-th of several objects put into `container` is dropped (world): fixed points
/// `r` apart from the centre, so that they do not land on each other, `z` above its origin. The
/// expert's place target and the observation's destination both come from here.
fn drop_point(w: &World, container: usize, i: usize, r: f32, z: f32) -> Vector {
    const PATTERN: [(f32, f32); 4] = [(-0.7, -0.7), (0.7, 0.7), (0.7, -0.7), (-0.7, 0.7)];
    let (x, y) = PATTERN[i % PATTERN.len()];
    w.pose(container)
        .transform_point(Vector::new(x * r, y * r, z))
}

fn u(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    rng.random_range(lo..hi)
}

/// Sample `n` xy points in a box with a minimum spacing and clearances from `avoid` points.
fn scatter(
    rng: &mut ChaCha8Rng,
    n: usize,
    x: (f32, f32),
    y: (f32, f32),
    spacing: f32,
    avoid: &[([f32; 2], f32)],
) -> Vec<[f32; 2]> {
    let mut out: Vec<[f32; 2]> = Vec::new();
    let mut tries = 0;
    while out.len() < n {
        tries += 1;
        let p = [u(rng, x.0, x.1), u(rng, y.0, y.1)];
        let ok_sp = out
            .iter()
            .all(|q| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt() >= spacing);
        let ok_av = avoid
            .iter()
            .all(|(q, r)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt() >= *r);
        if (ok_sp && ok_av) || tries > 2000 {
            out.push(p);
        }
    }
    out
}

fn yaw_pose(x: f32, y: f32, z: f32, yaw: f32) -> Pose {
    Pose::from_parts(Vector::new(x, y, z), Rotation::from_rotation_z(yaw))
}

fn dyn_body(p: Pose) -> RigidBodyBuilder {
    RigidBodyBuilder::dynamic()
        .pose(p)
        .linear_damping(0.1)
        .angular_damping(0.3)
}

/// Yaw of an object's local x axis in the world.
fn yaw_of(p: &Pose) -> f32 {
    let x = p.rotation * Vector::X;
    x.y.atan2(x.x)
}

/// Largest |z| of an object's local axes (1 = one face down).
fn flatness(p: &Pose) -> f32 {
    let r = p.rotation;
    [(r * Vector::X).z, (r * Vector::Y).z, (r * Vector::Z).z]
        .iter()
        .fold(0.0f32, |m, v| m.max(v.abs()))
}

fn fell(w: &World, objs: &[usize]) -> bool {
    objs.iter().any(|&o| w.pos(o).z < -0.05)
}

/// Points in a local frame of a body.
fn local(w: &World, obj: usize, p: Vector) -> Vector {
    w.pose(obj).inverse_transform_point(p)
}

fn leading_done(status: &[Status]) -> usize {
    status
        .iter()
        .take_while(|s| **s == Status::Done)
        .count()
        .min(status.len() - 1)
}

/// Default robot base and gripper homes.
pub fn base_and_home(rng: &mut ChaCha8Rng) -> ([f32; 2], f32, [[f32; 3]; 2]) {
    let base = [-0.45 + u(rng, -0.03, 0.03), u(rng, -0.04, 0.04)];
    let yaw = u(rng, -0.12, 0.12);
    (base, yaw, [[0.3, 0.2, 0.22], [0.3, -0.2, 0.22]])
}

/// One task of the suite: what does not change between trials, and how a trial's scene is made.
pub struct TaskInfo {
    pub name: &'static str,
    pub instruction: &'static str,
    pub stage_names: &'static [&'static str],
    /// Control steps before a trial times out.
    pub max_steps: usize,
    /// Builds the scene into an empty world and returns the task's state for the trial.
    pub build: fn(&mut World, &mut ChaCha8Rng) -> Box<dyn Task>,
}

/// The suite, in the order of the observation's one-hot ([`crate::TASKS`] is its names).
pub const REGISTRY: [TaskInfo; 5] = [
    cube_stack::INFO,
    pick_trash::INFO,
    set_paper_roll::INFO,
    transfer_food::INFO,
    wipe_whiteboard::INFO,
];

/// The registry's entry for `task`.
pub fn info(task: &str) -> Option<&'static TaskInfo> {
    REGISTRY.iter().find(|t| t.name == task)
}

/// A trial's world (robot base and grippers at their homes, then the task's scene) and task.
pub fn build(task: &str, rng: &mut ChaCha8Rng) -> Option<(World, Box<dyn Task>)> {
    let info = info(task)?;
    let (base, yaw, home) = base_and_home(rng);
    let mut w = World::new(base, yaw, home);
    let t = (info.build)(&mut w, rng);
    Some((w, t))
}

/// A Move to a point in the base frame expressed as a world point (gripper home).
fn home_tgt(w: &World, arm: usize) -> Vector {
    let h = if arm == LEFT {
        Vector::new(0.3, 0.2, 0.22)
    } else {
        Vector::new(0.3, -0.2, 0.22)
    };
    w.base_pos + w.base_rot * h
}
