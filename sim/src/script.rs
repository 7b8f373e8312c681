//! Scripted controllers: a plan is a list of skills (pick, place, move, grip, wrist, wait) with
//! targets computed from the live world state, executed by a proportional controller that emits
//! the same 10-float actions a policy would. The autonomous generator perturbs plans with
//! realistic failure modes (see [`crate::autonomous_episode`]).

use crate::world::{CONTROL_DT, VMAX, WRIST_RATE, World};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use std::rc::Rc;

/// A target point computed from the world each control step.
pub type Tgt = Rc<dyn Fn(&World) -> Vector>;

pub fn tgt(f: impl Fn(&World) -> Vector + 'static) -> Tgt {
    Rc::new(f)
}

#[derive(Clone)]
pub enum Kind {
    /// Approach from above, descend to the grasp point, close, check, lift.
    Pick {
        obj: usize,
        grasp: Tgt,
        approach: f32,
        /// Added to the grasp point (a grasp-offset mistake).
        bias: Vector,
        /// Apply `bias` only on the first attempt (a recoverable miss).
        bias_once: bool,
        retry: bool,
    },
    /// Carry the held object so that its centre reaches `target`, release, retreat.
    Place {
        target: Tgt,
        clearance: f32,
        hover: f32,
        /// Open the gripper after this fraction of the transport (an early release).
        early: Option<f32>,
        /// Release once the TCP is within this horizontal and vertical distance (m) of its
        /// goal; `None`: within 4 mm in 3D.
        release: Option<(f32, f32)>,
    },
    /// Move the TCP to a point.
    Go {
        target: Tgt,
        tol: f32,
    },
    /// Move the TCP by a fixed displacement from where the skill starts.
    GoRel {
        delta: Vector,
    },
    /// Move so that the held object's centre reaches a point (straight line).
    MoveHeld {
        target: Tgt,
    },
    Grip {
        close: bool,
    },
    /// Rotate the wrist, optionally keeping the held object's centre at a point.
    Wrist {
        angle: f32,
        hold: Option<Tgt>,
    },
    /// Hold still until a condition on the world holds (at most `max` steps).
    WaitUntil {
        until: Rc<dyn Fn(&World) -> bool>,
        max: u32,
    },
    /// Hover in place, doing nothing useful, until the episode times out.
    Stall,
}

#[derive(Clone)]
pub struct Skill {
    pub arm: usize,
    pub kind: Kind,
    /// Use the real offset between the held object and the TCP (an expert does); otherwise the
    /// offset the plan assumed at the grasp.
    pub compensate: bool,
}

impl Skill {
    fn new(arm: usize, kind: Kind) -> Self {
        Skill {
            arm,
            kind,
            compensate: true,
        }
    }
    pub fn pick(arm: usize, obj: usize, grasp: Tgt, approach: f32) -> Self {
        Self::new(
            arm,
            Kind::Pick {
                obj,
                grasp,
                approach,
                bias: Vector::ZERO,
                bias_once: false,
                retry: true,
            },
        )
    }
    pub fn place(arm: usize, target: Tgt, clearance: f32, hover: f32) -> Self {
        Self::new(
            arm,
            Kind::Place {
                target,
                clearance,
                hover,
                early: None,
                release: None,
            },
        )
    }

    /// A place that releases inside a box of `xy` horizontally and `z` vertically around its
    /// goal: a region as wide as a policy's closed-loop error, so that the moment to open is
    /// one an imitator can reach (issue 12), and narrower than the task's tolerance.
    pub fn release_within(mut self, xy: f32, z: f32) -> Self {
        if let Kind::Place { release, .. } = &mut self.kind {
            *release = Some((xy, z));
        }
        self
    }
    pub fn go(arm: usize, target: Tgt) -> Self {
        Self::go_tol(arm, target, 0.006)
    }
    pub fn go_tol(arm: usize, target: Tgt, tol: f32) -> Self {
        Self::new(arm, Kind::Go { target, tol })
    }
    pub fn go_rel(arm: usize, delta: Vector) -> Self {
        Self::new(arm, Kind::GoRel { delta })
    }
    pub fn move_held(arm: usize, target: Tgt) -> Self {
        Self::new(arm, Kind::MoveHeld { target })
    }
    pub fn grip(arm: usize, close: bool) -> Self {
        Self::new(arm, Kind::Grip { close })
    }
    pub fn wrist(arm: usize, angle: f32, hold: Option<Tgt>) -> Self {
        Self::new(arm, Kind::Wrist { angle, hold })
    }
    pub fn wait_until(until: impl Fn(&World) -> bool + 'static, max: u32) -> Self {
        Self::new(
            0,
            Kind::WaitUntil {
                until: Rc::new(until),
                max,
            },
        )
    }
    pub fn stall() -> Self {
        Self::new(0, Kind::Stall)
    }
}

/// The skills meant to achieve one stage.
#[derive(Clone)]
pub struct Block {
    pub stage: usize,
    pub skills: Vec<Skill>,
}

/// Executes a skill list.
pub struct Runner {
    skills: Vec<Skill>,
    idx: usize,
    phase: u32,
    n: u32,
    attempts: u32,
    wp: Vector,
    start: Vector,
    grip_cmd: [f32; 2],
    intended: [Vector; 2],
    pub gain: f32,
    /// Uniform action noise amplitude on the motion channels, executed and recorded (an
    /// autonomous rollout's own imprecision).
    pub noise: f32,
    /// Noise executed but not recorded (DART, Laskey et al. 2017): the demonstration visits
    /// the states a slightly imprecise policy reaches and records the expert's correction
    /// from each.
    pub dart: Dart,
    dart_bias: [f32; 8],
    dart_left: u32,
    rng: ChaCha8Rng,
}

/// The executed, unrecorded noise of a demonstration: uniform in `[-amplitude, amplitude]` on
/// each motion channel (skill velocity units: 1 = the controller's full 2 cm step), drawn
/// afresh every `hold` steps and held in between. A policy that executes open-loop chunks errs
/// in the same direction for several steps; noise drawn every step averages out within a few
/// steps and never takes the demonstration where such a policy goes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dart {
    pub amplitude: f32,
    pub hold: u32,
}

impl Dart {
    /// No noise: the plain demonstration.
    pub const OFF: Dart = Dart {
        amplitude: 0.0,
        hold: 1,
    };
}

/// One step of a plan: the action recorded in the episode and the action executed.
pub struct Act {
    pub record: [f32; 10],
    pub execute: [f32; 10],
}

const PHASE_TIMEOUT: u32 = 70;
/// Horizontal error (m) over which a pick's approach descends from its approach height.
const FUNNEL_PICK: f32 = 0.012;
/// The same for a place: wider than a policy's error (4-9 mm), so that how high to carry is a
/// smooth function of what it observes, and narrower than the clearances it places into (the
/// paper roll's 23 mm around its post, a cube's 20 mm).
const FUNNEL_PLACE: f32 = 0.015;
/// Horizontal error (m) below which the funnel is at the bottom.
const FUNNEL_TOL: f32 = 0.003;

/// The height the TCP aims for on its way to `goal`: `height` above it while the horizontal
/// error exceeds `FUNNEL_TOL + width`, then linearly down to the goal's own height. A function
/// of the TCP and the goal only, so the demonstration's descent is decided by what a policy
/// observes, never by a hidden phase.
fn funnel_height(tcp: Vector, goal: Vector, height: f32, width: f32) -> f32 {
    let xy = ((tcp.x - goal.x).powi(2) + (tcp.y - goal.y).powi(2)).sqrt();
    let s = ((xy - FUNNEL_TOL) / width).clamp(0.0, 1.0);
    goal.z + height * s
}

/// The skills compute base-frame velocities in [-1, 1] (a P-controller on the live target);
/// the action is where that velocity takes the TCP and wrist this step.
fn to_targets(w: &World, mut a: [f32; 10]) -> [f32; 10] {
    for arm in 0..2 {
        let g = &w.grippers[arm];
        let p = w.to_base(g.pos);
        let step = VMAX * CONTROL_DT;
        a[arm * 5] = p.x + a[arm * 5] * step;
        a[arm * 5 + 1] = p.y + a[arm * 5 + 1] * step;
        a[arm * 5 + 2] = p.z + a[arm * 5 + 2] * step;
        a[arm * 5 + 3] = g.wrist + a[arm * 5 + 3] * WRIST_RATE * CONTROL_DT;
    }
    a
}

impl Runner {
    pub fn new(blocks: Vec<Block>, gain: f32, noise: f32, rng: ChaCha8Rng) -> Self {
        Runner {
            skills: blocks.into_iter().flat_map(|b| b.skills).collect(),
            idx: 0,
            phase: 0,
            n: 0,
            attempts: 0,
            wp: Vector::ZERO,
            start: Vector::ZERO,
            grip_cmd: [-1.0; 2],
            intended: [Vector::ZERO; 2],
            gain,
            noise,
            dart: Dart::OFF,
            dart_bias: [0.0; 8],
            dart_left: 0,
            rng,
        }
    }

    pub fn finished(&self) -> bool {
        self.idx >= self.skills.len()
    }

    fn next(&mut self) {
        self.idx += 1;
        self.phase = 0;
        self.n = 0;
        self.attempts = 0;
    }
    fn next_phase(&mut self) {
        self.phase += 1;
        self.n = 0;
    }

    fn drive(&self, w: &World, arm: usize, target: Vector, a: &mut [f32; 10]) -> f32 {
        let err = target - w.grippers[arm].pos;
        let eb = w.vec_to_base(err);
        let mut v = eb * (self.gain / (VMAX * CONTROL_DT));
        let m = v.x.abs().max(v.y.abs()).max(v.z.abs());
        if m > 1.0 {
            v /= m;
        }
        a[arm * 5] = v.x;
        a[arm * 5 + 1] = v.y;
        a[arm * 5 + 2] = v.z;
        err.length()
    }

    /// Offset from the TCP to the held object's centre.
    fn offset(&self, w: &World, skill: &Skill) -> Vector {
        let g = &w.grippers[skill.arm];
        match g.held {
            Some(o) if skill.compensate && w.lid.as_ref().is_none_or(|l| l.obj != o) => {
                w.pos(o) - g.pos
            }
            _ => self.intended[skill.arm],
        }
    }

    /// The next action, or None when the plan is finished.
    pub fn act(&mut self, w: &World) -> Option<Act> {
        let mut a = [0.0f32; 10];
        let mut guard = 0;
        loop {
            guard += 1;
            if self.finished() || guard > 16 {
                break;
            }
            if self.step_skill(w, &mut a) {
                break;
            }
        }
        if self.finished() && guard == 1 {
            return None;
        }
        for arm in 0..2 {
            a[arm * 5 + 4] = self.grip_cmd[arm];
        }
        let mut noisy = |a: &mut [f32; 10], amplitude: f32| {
            if amplitude > 0.0 {
                for arm in 0..2 {
                    for k in 0..4 {
                        let e: f32 = self.rng.random_range(-1.0..1.0);
                        a[arm * 5 + k] = (a[arm * 5 + k] + e * amplitude).clamp(-1.0, 1.0);
                    }
                }
            }
        };
        noisy(&mut a, self.noise);
        let record = to_targets(w, a);
        if self.dart.amplitude <= 0.0 {
            return Some(Act {
                record,
                execute: record,
            });
        }
        if self.dart_left == 0 {
            let amplitude = self.dart.amplitude;
            for b in &mut self.dart_bias {
                *b = self.rng.random_range(-1.0..1.0f32) * amplitude;
            }
            self.dart_left = self.dart.hold.max(1);
        }
        self.dart_left -= 1;
        for arm in 0..2 {
            for k in 0..4 {
                a[arm * 5 + k] = (a[arm * 5 + k] + self.dart_bias[arm * 4 + k]).clamp(-1.0, 1.0);
            }
        }
        Some(Act {
            record,
            execute: to_targets(w, a),
        })
    }

    /// Fill `a` for the current skill; returns true when an action was produced this step,
    /// false when the skill finished without acting (then the next one runs).
    fn step_skill(&mut self, w: &World, a: &mut [f32; 10]) -> bool {
        let skill = self.skills[self.idx].clone();
        let arm = skill.arm;
        let g = &w.grippers[arm];
        self.n += 1;
        let timed_out = self.n > PHASE_TIMEOUT;
        match &skill.kind {
            Kind::WaitUntil { until, max } => {
                if until(w) || self.n > *max {
                    self.next();
                    return false;
                }
                true
            }
            Kind::Stall => {
                let e: f32 = self.rng.random_range(-0.05..0.05);
                a[0] = e;
                a[6] = -e;
                true
            }
            Kind::Grip { close } => {
                self.grip_cmd[arm] = if *close { 1.0 } else { -1.0 };
                let reached = if *close { g.grip >= 1.0 } else { g.grip <= 0.0 };
                if reached {
                    self.next();
                    return false;
                }
                true
            }
            Kind::Go { target, tol } => {
                let e = self.drive(w, arm, target(w), a);
                if e < *tol || timed_out {
                    self.next();
                    return false;
                }
                true
            }
            Kind::GoRel { delta } => {
                if self.n == 1 {
                    self.wp = g.pos + *delta;
                }
                let e = self.drive(w, arm, self.wp, a);
                if e < 0.008 || timed_out {
                    self.next();
                    return false;
                }
                true
            }
            Kind::MoveHeld { target } => {
                let off = self.offset(w, &skill);
                let e = self.drive(w, arm, target(w) - off, a);
                if e < 0.005 || timed_out {
                    self.next();
                    return false;
                }
                true
            }
            Kind::Wrist { angle, hold } => {
                let d = angle - g.wrist;
                a[arm * 5 + 3] = (d / (WRIST_RATE * CONTROL_DT) * 0.6).clamp(-0.6, 0.6);
                let e = match hold {
                    Some(h) => {
                        let off = self.offset(w, &skill);
                        self.drive(w, arm, h(w) - off, a)
                    }
                    None => 0.0,
                };
                if (d.abs() < 0.02 && e < 0.01) || timed_out {
                    self.next();
                    return false;
                }
                true
            }
            Kind::Pick {
                obj,
                grasp,
                approach,
                bias,
                bias_once,
                retry,
            } => {
                let b = if *bias_once && self.attempts > 0 {
                    Vector::ZERO
                } else {
                    *bias
                };
                let gp = grasp(w) + b;
                match self.phase {
                    0..=2 => {
                        // the funnel: above the grasp point by `approach` while far, down as
                        // the horizontal error closes (a function of what the policy observes)
                        self.grip_cmd[arm] = -1.0;
                        let z = funnel_height(g.pos, gp, *approach, FUNNEL_PICK);
                        self.drive(w, arm, Vector::new(gp.x, gp.y, z), a);
                        if ((g.pos - gp).length() < 0.004 && g.grip <= 0.0) || timed_out {
                            self.phase = 3;
                            self.n = 0;
                        }
                        true
                    }
                    3 => {
                        self.grip_cmd[arm] = 1.0;
                        if g.grip >= 1.0 {
                            self.attempts += 1;
                            if g.held == Some(*obj) {
                                self.intended[arm] = w.pos(*obj) - (gp - b);
                                self.wp = g.pos + Vector::new(0.0, 0.0, 0.1);
                                self.next_phase();
                            } else if *retry && self.attempts < 3 {
                                self.grip_cmd[arm] = -1.0;
                                self.phase = 0;
                                self.n = 0;
                            } else {
                                self.intended[arm] = w.pos(*obj) - (gp - b);
                                self.wp = g.pos + Vector::new(0.0, 0.0, 0.1);
                                self.next_phase();
                            }
                        }
                        true
                    }
                    _ => {
                        let e = self.drive(w, arm, self.wp, a);
                        if e < 0.01 || timed_out {
                            self.next();
                            return false;
                        }
                        true
                    }
                }
            }
            Kind::Place {
                target,
                clearance,
                hover,
                early,
                release,
            } => {
                let off = self.offset(w, &skill);
                let tcp_t = target(w) - off;
                match self.phase {
                    0..=2 => {
                        if self.n == 1 && self.phase == 0 {
                            self.start = g.pos;
                        }
                        let goal = tcp_t + Vector::new(0.0, 0.0, *clearance);
                        let z = funnel_height(g.pos, goal, *hover, FUNNEL_PLACE);
                        self.drive(w, arm, Vector::new(goal.x, goal.y, z), a);
                        if let Some(f) = early {
                            let total = (goal - self.start).length().max(1e-3);
                            let done = (g.pos - self.start).length();
                            if done / total >= *f {
                                self.grip_cmd[arm] = -1.0;
                                self.phase = 3;
                                self.n = 0;
                                return true;
                            }
                        }
                        let d = g.pos - goal;
                        let inside = match release {
                            None => d.length() < 0.004,
                            Some((xy, z)) => (d.x * d.x + d.y * d.y).sqrt() < *xy && d.z.abs() < *z,
                        };
                        if inside || timed_out {
                            self.phase = 3;
                            self.n = 0;
                        }
                        true
                    }
                    3 => {
                        self.grip_cmd[arm] = -1.0;
                        if g.grip <= 0.0 {
                            self.wp = g.pos + Vector::new(0.0, 0.0, 0.06);
                            self.next_phase();
                        }
                        true
                    }
                    _ => {
                        let e = self.drive(w, arm, self.wp, a);
                        if e < 0.01 || timed_out {
                            self.next();
                            return false;
                        }
                        true
                    }
                }
            }
        }
    }
}
