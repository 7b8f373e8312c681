//! foresight-sim: an embedded rapier3d tabletop simulator with the paper's five bimanual
//! multi-stage real-world tasks (appendix D.2), scripted experts, an autonomous-rollout
//! generator with realistic failure modes (appendix D.3), and MCAP dataset generation.
//!
//! Suite version [`SUITE_VERSION`] (8): position-target actions, a debounced gripper whose release
//! progress is observed, places that release inside a region a policy can reach,
//! observations with the active object and its destination, experts with one fixed style (v3);
//! an episode ends at a stall (v4); tolerances calibrated on the base policy's measured
//! closed-loop errors (v5: larger cubes, a wider paper roll, the eraser grasped anywhere along
//! its length, 12 of 15 marks; docs/results.md, "Suite changelog"), then tightened where the residual
//! base succeeded above 70 % (v6: cubes back to 20 mm, a smaller trash bin and large bowl;
//! docs/results.md, "What v6 is"), then a smaller trash bin still and the paper roll's holder and
//! the whiteboard in narrower ranges (v7; docs/results.md, "What v7 is"), then, once the policy
//! trained on every chunk, a thicker post for the paper roll and a shorter base pretraining (v8;
//! docs/results.md, "What v8 is").
//!
//! # Action (10 floats)
//! `[left: x, y, z, wrist, grip, right: x, y, z, wrist, grip]`
//! - `x, y, z`: the TCP's position target in the robot base frame (+x forward, +y left, +z up,
//!   m), clamped to the workspace. The TCP tracks it at up to [`world::VMAX`] = 0.4 m/s per axis
//!   (2 cm per control step), so a target within reach is met exactly on the next step.
//! - `wrist`: the wrist roll angle target (rad, about the base x axis, limited to ±2.3 rad),
//!   tracked at up to [`world::WRIST_RATE`] = 2 rad/s (used for pouring).
//! - `grip`: > 0 closes, <= 0 opens; the grip state moves by 0.34 per step (3 steps to close).
//!   Opening starts only after [`world::RELEASE_DEBOUNCE`] consecutive open commands, so a release
//!   takes three open steps and a single stray one does nothing. A gripper that finishes closing
//!   with an object's surface within 2 cm of its TCP holds it.
//! - A non-finite coordinate holds its current value.
//!
//! The TCP and wrist targets are anchored to observation entries 0-3 and 6-9
//! ([`ACTION_ANCHORS`]): a policy learns them relative to the chunk's first observation.
//! Control runs at 20 Hz with [`world::SUBSTEPS`] physics sub-steps per control step.
//!
//! # Observation ([`OBS_DIM`] = 132 floats, base frame)
//! - `0..12`: per gripper (left, right): TCP x, y, z, wrist angle, grip state, holding flag.
//! - `12..17`: one-hot task index (order of [`TASKS`]).
//! - `17..57`: [`MAX_SLOTS`] = 10 object slots of 4 floats: x, y, z in the base frame and one
//!   task-specific scalar (see docs/episode-format.md); unused slots are zero.
//! - `57..117`: per gripper, the vector from its TCP to each slot's position (10 × 3; zero for
//!   unused slots).
//! - `117..123`: the active object of the current stage relative to each gripper's TCP.
//! - `123..126`: the active object's destination relative to the active object.
//! - `126..130`: per stage, 1 when it is completed (the task's stage credit after the last step).
//! - `130..132`: per gripper, its release progress: the consecutive open commands so far over
//!   the [`world::RELEASE_DEBOUNCE`] a release needs (1: opening), so that a release under way
//!   is visible before the grip state moves.

pub mod dataset;
pub mod script;
pub use script::Dart;
pub mod tasks;
pub mod world;

pub use dataset::{Composition, DatasetConfig, TaskComposition, generate_dataset};

use anyhow::{Context, bail};
use foresight_common::{
    EPISODE_SCHEMA_VERSION, EnvSpec, Environment, Episode, EpisodeSource, EpisodeStep, Observation,
    StageEvent, StageEventKind, StepResult,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use script::{Kind, Runner, Skill};
use tasks::{Eval, Status, Style, Task};
use world::World;

/// Task names, in the order of the observation's one-hot: the names of [`tasks::REGISTRY`].
pub const TASKS: [&str; 5] = {
    let mut names = [""; tasks::REGISTRY.len()];
    let mut i = 0;
    while i < names.len() {
        names[i] = tasks::REGISTRY[i].name;
        i += 1;
    }
    names
};
pub const ACTION_DIM: usize = 10;
pub const MAX_SLOTS: usize = 10;
/// Stages of the longest task (the observation's done flags).
pub const MAX_STAGES: usize = 4;
pub const OBS_DIM: usize =
    12 + TASKS.len() + 4 * MAX_SLOTS + 2 * 3 * MAX_SLOTS + 9 + MAX_STAGES + 2;
/// The version of the embedded task suite: its action and observation interface, the experts
/// and the tolerances. Recorded in dataset metadata and every report.
pub const SUITE_VERSION: u32 = 12;
/// `[action, observation]` index pairs: the TCP position and wrist targets of each arm and the
/// observed TCP position and wrist angle they are absolute values of.
pub const ACTION_ANCHORS: [[usize; 2]; 8] = [
    [0, 0],
    [1, 1],
    [2, 2],
    [3, 3],
    [5, 6],
    [6, 7],
    [7, 8],
    [8, 9],
];
/// The grip commands (left, right), read by their sign (`EnvSpec::binary_actions`).
pub const GRIP_ACTIONS: [usize; 2] = [4, 9];
/// Privileged objects recorded (pose + velocity each).
pub const MAX_OBJS: usize = 12;
/// 12 objects × (pos 3, quat 4, linvel 3) + grippers 2 × 6 + base 3 + stage points 4 + task 4.
pub const PRIVILEGED_DIM: usize = MAX_OBJS * 10 + 12 + 3 + 4 + 4;
/// Steps all stages must stay completed before the episode ends as a success.
pub const SETTLE_STEPS: u32 = 5;
/// An episode ends once no stage has been completed for this many steps (suite v4): half the
/// task's horizon. A policy stuck at a stage has failed it, and the steps it would hover on to
/// the horizon only add failure frames (docs/results.md, "Suite changelog"). The slowest expert stage
/// of every task takes at most about half of this ([`longest_stall`], `sim/tests/experts.rs`).
pub fn stall_limit(max_steps: usize) -> usize {
    max_steps / 2
}

/// The longest run of steps in `ep` without a stage completing: from the start or one
/// completion to the next, or to the end of the episode.
pub fn longest_stall(ep: &Episode) -> u32 {
    let mut last = 0;
    let mut longest = 0;
    for e in &ep.stage_events {
        if e.kind == StageEventKind::Completed {
            longest = longest.max(e.step + 1 - last);
            last = e.step + 1;
        }
    }
    longest.max((ep.steps.len() as u32).saturating_sub(last))
}

pub fn task_index(task: &str) -> Option<usize> {
    TASKS.iter().position(|t| *t == task)
}

/// Turns per-step stage credit into [`StageEvent`]s.
struct Tracker {
    prev: Vec<Status>,
    entered: usize,
    done_streak: u32,
    /// Steps since a stage was last completed (or since the start).
    since_progress: u32,
}

impl Tracker {
    fn new(n: usize) -> Self {
        Tracker {
            prev: vec![Status::None; n],
            entered: 0,
            done_streak: 0,
            since_progress: 0,
        }
    }
    fn update(&mut self, step: u32, e: &Eval) -> Vec<StageEvent> {
        let mut out = Vec::new();
        let ev = |stage: usize, kind| StageEvent {
            step,
            stage: stage as u32,
            kind,
        };
        if self.entered == 0 {
            out.push(ev(0, StageEventKind::Entered));
            self.entered = 1;
        }
        for (s, (&p, &c)) in self.prev.iter().zip(&e.status).enumerate() {
            if p == c {
                continue;
            }
            match (p, c) {
                (_, Status::Done) => out.push(ev(s, StageEventKind::Completed)),
                (Status::Done, Status::Partial) => {
                    out.push(ev(s, StageEventKind::Failed));
                    out.push(ev(s, StageEventKind::Partial));
                }
                (_, Status::None) => out.push(ev(s, StageEventKind::Failed)),
                (Status::None, Status::Partial) => out.push(ev(s, StageEventKind::Partial)),
                _ => {}
            }
        }
        while self.entered <= e.frontier.min(e.status.len() - 1) {
            out.push(ev(self.entered, StageEventKind::Entered));
            self.entered += 1;
        }
        self.prev.clone_from(&e.status);
        self.since_progress = if out.iter().any(|e| e.kind == StageEventKind::Completed) {
            0
        } else {
            self.since_progress + 1
        };
        if e.status.iter().all(|s| *s == Status::Done) {
            self.done_streak += 1;
        } else {
            self.done_streak = 0;
        }
        out
    }
}

/// The embedded simulator; implements [`Environment`].
pub struct Sim {
    world: Option<World>,
    task: Option<Box<dyn Task>>,
    tracker: Tracker,
    steps: usize,
    task_idx: usize,
    last_eval: Option<Eval>,
}

impl Default for Sim {
    fn default() -> Self {
        Self::new()
    }
}

/// The spec of a task by name.
pub fn spec(task: &str) -> anyhow::Result<EnvSpec> {
    let t = tasks::info(task).with_context(|| format!("unknown task `{task}`"))?;
    Ok(EnvSpec {
        task: task.to_string(),
        instruction: t.instruction.to_string(),
        obs_dim: OBS_DIM,
        action_dim: ACTION_DIM,
        privileged_dim: PRIVILEGED_DIM,
        control_hz: world::CONTROL_HZ,
        max_steps: t.max_steps,
        stage_names: t.stage_names.iter().map(|s| s.to_string()).collect(),
        action_anchors: ACTION_ANCHORS.to_vec(),
        binary_actions: GRIP_ACTIONS.to_vec(),
    })
}

fn scene_rng(task_idx: usize, seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream * 16 + task_idx as u64);
    r
}

impl Sim {
    pub fn new() -> Self {
        Sim {
            world: None,
            task: None,
            tracker: Tracker::new(0),
            steps: 0,
            task_idx: 0,
            last_eval: None,
        }
    }
    /// The physical world of the current trial (for scripted controllers and tests).
    pub fn world(&self) -> Option<&World> {
        self.world.as_ref()
    }
    pub fn world_mut(&mut self) -> Option<&mut World> {
        self.world.as_mut()
    }
    pub fn task(&self) -> Option<&dyn Task> {
        self.task.as_deref()
    }
    /// The stage credit after the last step.
    pub fn last_eval(&self) -> Option<&Eval> {
        self.last_eval.as_ref()
    }
    /// Evaluate the stage predicates on the current world without stepping.
    pub fn evaluate(&mut self) -> Option<Eval> {
        let (w, t) = (self.world.as_ref()?, self.task.as_mut()?);
        Some(t.eval(w))
    }

    fn observe(&self) -> Observation {
        let w = self.world.as_ref().expect("reset first");
        let t = self.task.as_ref().expect("reset first");
        let mut state = Vec::with_capacity(OBS_DIM);
        for g in &w.grippers {
            let p = w.to_base(g.pos);
            state.extend([
                p.x,
                p.y,
                p.z,
                g.wrist,
                g.grip,
                g.held.is_some() as u8 as f32,
            ]);
        }
        for i in 0..TASKS.len() {
            state.push((i == self.task_idx) as u8 as f32);
        }
        let slots: Vec<_> = t.slots(w).into_iter().take(MAX_SLOTS).collect();
        for &(p, extra) in &slots {
            let b = w.to_base(p);
            state.extend([b.x, b.y, b.z, extra]);
        }
        state.resize(12 + TASKS.len() + 4 * MAX_SLOTS, 0.0);
        let rel = |from: rapier3d::prelude::Vector, to: rapier3d::prelude::Vector| {
            let d = w.vec_to_base(to - from);
            [d.x, d.y, d.z]
        };
        for g in &w.grippers {
            for i in 0..MAX_SLOTS {
                state.extend(slots.get(i).map_or([0.0; 3], |&(p, _)| rel(g.pos, p)));
            }
        }
        let focus = t.focus(w);
        for g in &w.grippers {
            state.extend(rel(g.pos, focus.active));
        }
        state.extend(rel(focus.active, focus.destination));
        let done = self
            .last_eval
            .as_ref()
            .map(|e| e.status.as_slice())
            .unwrap_or(&[]);
        for s in 0..MAX_STAGES {
            let d = done.get(s).is_some_and(|s| *s == Status::Done);
            state.push(d as u8 as f32);
        }
        for g in &w.grippers {
            state.push(g.release_progress());
        }
        debug_assert_eq!(state.len(), OBS_DIM);
        let mut pr = Vec::with_capacity(PRIVILEGED_DIM);
        for o in w.objs.iter().take(MAX_OBJS) {
            let b = &w.pw.bodies[o.body];
            let p = b.translation();
            let q = *b.rotation();
            let v = b.linvel();
            pr.extend([p.x, p.y, p.z, q.x, q.y, q.z, q.w, v.x, v.y, v.z]);
        }
        pr.resize(MAX_OBJS * 10, 0.0);
        for g in &w.grippers {
            pr.extend([
                g.pos.x,
                g.pos.y,
                g.pos.z,
                g.wrist,
                g.grip,
                g.held.map_or(0.0, |o| o as f32 + 1.0),
            ]);
        }
        pr.extend([w.base_pos.x, w.base_pos.y, w.base_yaw]);
        let mut pts: Vec<f32> = self
            .last_eval
            .as_ref()
            .map(|e| e.status.iter().map(|s| s.points()).collect())
            .unwrap_or_default();
        pts.resize(4, 0.0);
        pr.extend(pts);
        let mut sc = t.scalars(w);
        sc.resize(4, 0.0);
        pr.extend(sc);
        Observation {
            state,
            privileged: pr,
        }
    }
}

impl Environment for Sim {
    fn tasks(&self) -> Vec<String> {
        TASKS.iter().map(|s| s.to_string()).collect()
    }
    fn spec(&self, task: &str) -> anyhow::Result<EnvSpec> {
        spec(task)
    }
    fn reset(&mut self, task: &str, seed: u64) -> anyhow::Result<Observation> {
        let idx = task_index(task).with_context(|| format!("unknown task `{task}`"))?;
        let mut rng = scene_rng(idx, seed, 0);
        let (w, t) = tasks::build(task, &mut rng).expect("known task");
        self.tracker = Tracker::new(t.stage_names().len());
        self.world = Some(w);
        self.task = Some(t);
        self.steps = 0;
        self.task_idx = idx;
        self.last_eval = None;
        Ok(self.observe())
    }
    fn step(&mut self, action: &[f32]) -> anyhow::Result<StepResult> {
        if action.len() != ACTION_DIM {
            bail!("action has {} values, expected {ACTION_DIM}", action.len());
        }
        let (Some(w), Some(t)) = (self.world.as_mut(), self.task.as_mut()) else {
            bail!("step before reset");
        };
        w.step(action);
        let e = t.eval(w);
        let events = self.tracker.update(self.steps as u32, &e);
        self.steps += 1;
        let done = self.tracker.done_streak >= SETTLE_STEPS
            || e.unrecoverable
            || self.tracker.since_progress as usize >= stall_limit(t.max_steps())
            || self.steps >= t.max_steps();
        self.last_eval = Some(e);
        Ok(StepResult {
            observation: self.observe(),
            events,
            done,
        })
    }
}

/// Roll a scripted plan out; the episode ends when the environment says done or the plan has
/// finished and the scene has settled.
fn rollout(
    task: &str,
    seed: u64,
    id: String,
    source: EpisodeSource,
    perturb: impl FnOnce(
        &mut Vec<script::Block>,
        &World,
        &dyn Task,
        &Style,
        &mut ChaCha8Rng,
    ) -> Option<f32>,
    dart: Dart,
) -> Episode {
    let idx = task_index(task).unwrap_or_else(|| panic!("unknown task `{task}`"));
    let mut sim = Sim::new();
    let mut obs = sim.reset(task, seed).expect("known task");
    let w = sim.world().expect("reset");
    let t = sim.task().expect("reset");
    let style = Style::fixed();
    let mut blocks = t.plan(w, &style);
    let mut prng = scene_rng(idx, seed, 2);
    let noise = perturb(&mut blocks, w, t, &style, &mut prng).unwrap_or(0.0);
    let mut runner = Runner::new(blocks, style.gain, noise, scene_rng(idx, seed, 3));
    runner.dart = dart;
    let spec = spec(task).expect("known task");
    let mut steps = Vec::new();
    let mut events = Vec::new();
    let mut idle = 0;
    loop {
        let w = sim.world().expect("reset");
        let (record, execute) = match runner.act(w) {
            Some(a) => (a.record, a.execute),
            None => {
                idle += 1;
                if idle > 15 {
                    break;
                }
                let hold = w.hold_action();
                (hold, hold)
            }
        };
        let r = sim.step(&execute).expect("valid action");
        steps.push(EpisodeStep {
            obs: std::mem::take(&mut obs.state),
            action: record.to_vec(),
            privileged: std::mem::take(&mut obs.privileged),
        });
        events.extend(r.events);
        obs = r.observation;
        if r.done {
            break;
        }
    }
    Episode {
        schema_version: EPISODE_SCHEMA_VERSION,
        id,
        task: task.to_string(),
        instruction: spec.instruction,
        seed,
        source,
        control_hz: world::CONTROL_HZ,
        num_stages: spec.stage_names.len() as u32,
        steps,
        stage_events: events,
        decisions: Vec::new(),
        labels: None,
    }
}

/// A scripted expert demonstration of `task` on trial `seed`. Panics on an unknown task name
/// (see [`TASKS`]).
pub fn expert_episode(task: &str, seed: u64) -> Episode {
    expert_episode_with_dart(task, seed, EXPERT_DART)
}

/// The executed, unrecorded noise (DART) of [`expert_episode`].
pub const EXPERT_DART: Dart = Dart::OFF;

/// [`expert_episode`] with `dart` as its executed, unrecorded noise.
pub fn expert_episode_with_dart(task: &str, seed: u64, dart: Dart) -> Episode {
    rollout(
        task,
        seed,
        format!("{task}-expert-{seed}"),
        EpisodeSource::Expert,
        |_, _, _, _, _| None,
        dart,
    )
}

/// Failure modes the autonomous generator injects (plus `recovered_grasp_miss`, a mistake the
/// rollout recovers from).
pub const FAILURE_MODES: [&str; 5] = [
    "grasp_offset",
    "early_release",
    "knocked_object",
    "wrong_order",
    "stall",
];

/// Draw the autonomous rollout's mode for a seed: None (clean, policy-like noise only),
/// `recovered_grasp_miss`, or one of [`FAILURE_MODES`].
fn draw_mode(rng: &mut ChaCha8Rng) -> Option<&'static str> {
    let r: f32 = rng.random();
    if r < 0.25 {
        None
    } else if r < 0.35 {
        Some("recovered_grasp_miss")
    } else {
        let k = rng.random_range(0..FAILURE_MODES.len());
        Some(FAILURE_MODES[k])
    }
}

fn horizontal_dir(rng: &mut ChaCha8Rng) -> rapier3d::prelude::Vector {
    let a: f32 = rng.random_range(0.0..std::f32::consts::TAU);
    rapier3d::prelude::Vector::new(a.cos(), a.sin(), 0.0)
}

/// Perturb an expert plan with one failure mode.
fn inject(
    mode: &str,
    blocks: &mut Vec<script::Block>,
    w: &World,
    t: &dyn Task,
    style: &Style,
    rng: &mut ChaCha8Rng,
) {
    use rapier3d::prelude::Vector;
    let picks: Vec<(usize, usize)> = blocks
        .iter()
        .enumerate()
        .flat_map(|(b, bl)| {
            bl.skills
                .iter()
                .enumerate()
                .filter(|(_, s)| matches!(s.kind, Kind::Pick { .. }))
                .map(move |(i, _)| (b, i))
        })
        .collect();
    match mode {
        "grasp_offset" | "recovered_grasp_miss" => {
            let (b, i) = picks[rng.random_range(0..picks.len())];
            let recover = mode == "recovered_grasp_miss";
            let mag = if recover {
                rng.random_range(0.045..0.06)
            } else {
                rng.random_range(0.018..0.045)
            };
            let d = horizontal_dir(rng) * mag;
            let arm = blocks[b].skills[i].arm;
            if let Kind::Pick {
                bias,
                bias_once,
                retry,
                ..
            } = &mut blocks[b].skills[i].kind
            {
                *bias = d;
                *bias_once = recover;
                *retry = recover;
            }
            if !recover {
                // the rest of the plan does not know about the offset
                for bl in blocks.iter_mut().skip(b) {
                    for s in bl.skills.iter_mut().filter(|s| s.arm == arm) {
                        s.compensate = false;
                    }
                }
            }
        }
        "early_release" => {
            let places: Vec<(usize, usize)> = blocks
                .iter()
                .enumerate()
                .flat_map(|(b, bl)| {
                    bl.skills
                        .iter()
                        .enumerate()
                        .filter(|(_, s)| matches!(s.kind, Kind::Place { .. }))
                        .map(move |(i, _)| (b, i))
                })
                .collect();
            if places.is_empty() {
                return;
            }
            let (b, i) = places[rng.random_range(0..places.len())];
            let f = rng.random_range(0.25..0.85);
            if let Kind::Place { early, .. } = &mut blocks[b].skills[i].kind {
                *early = Some(f);
            }
        }
        "knocked_object" => {
            let (obj, before) = t.knock_target();
            let arm = rng.random_range(0..2);
            let side = w.base_rot * Vector::new(0.0, if arm == 0 { 1.0 } else { -1.0 }, 0.0);
            let fwd = w.base_rot * Vector::X * rng.random_range(-0.02..0.02);
            let z = rng.random_range(0.0..0.02);
            let stray = vec![
                Skill::go(
                    arm,
                    script::tgt(move |w: &World| {
                        let p = w.pos(obj);
                        p + side * 0.15 + fwd + Vector::new(0.0, 0.0, 0.1)
                    }),
                ),
                Skill::go(
                    arm,
                    script::tgt(move |w: &World| {
                        let p = w.pos(obj);
                        Vector::new(p.x, p.y, z + 0.005) + side * 0.12 + fwd
                    }),
                ),
                Skill::go_tol(
                    arm,
                    script::tgt(move |w: &World| {
                        let p = w.pos(obj);
                        Vector::new(p.x, p.y, z + 0.005) - side * 0.12 + fwd
                    }),
                    0.02,
                ),
                Skill::go_rel(arm, Vector::new(0.0, 0.0, 0.12)),
            ];
            blocks[before].skills.splice(0..0, stray);
        }
        "wrong_order" => match t.wrong_order_plan(w, style) {
            Some(p) => *blocks = p,
            None => {
                let (a, b) = t.wrong_order();
                blocks.swap(a, b);
            }
        },
        "stall" => {
            let b = rng.random_range(0..blocks.len());
            // stall before the block's main work is done
            let n = blocks[b].skills.len();
            let i = rng.random_range(0..=n / 2);
            blocks[b].skills.truncate(i);
            blocks.truncate(b + 1);
            blocks[b].skills.push(Skill::stall());
        }
        _ => {}
    }
}

/// An autonomous rollout of `task` on trial `seed`: the expert's plan with policy-like action
/// noise and, for most seeds, one injected failure mode (recorded in the source). Panics on an
/// unknown task name.
pub fn autonomous_episode(task: &str, seed: u64) -> Episode {
    let idx = task_index(task).unwrap_or_else(|| panic!("unknown task `{task}`"));
    let mut mrng = scene_rng(idx, seed, 4);
    let mode = draw_mode(&mut mrng);
    let noise = mrng.random_range(0.03..0.12);
    rollout(
        task,
        seed,
        format!("{task}-autonomous-{seed}"),
        EpisodeSource::Autonomous {
            failure_mode: mode.map(str::to_string),
        },
        move |blocks, w, t, style, rng| {
            if let Some(m) = mode {
                inject(m, blocks, w, t, style, rng);
            }
            Some(noise)
        },
        Dart::OFF,
    )
}
