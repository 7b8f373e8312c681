//! The five tasks: scene construction with per-trial randomization, stage predicates with the
//! paper's 0 / 0.5 / 1 scoring (appendix D.2), observation slots, and the expert plan.

use crate::script::{Block, Skill, tgt};
use crate::world::{GripEvent, LEFT, Lid, RIGHT, World, cuboid, open_box};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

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
    fn name(&self) -> &'static str;
    fn instruction(&self) -> &'static str;
    fn stage_names(&self) -> &'static [&'static str];
    fn max_steps(&self) -> usize;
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

/// Drop points (radius, height) of the balls in the bin, the peanuts in the small bowl and the
/// bread in the large bowl.
const BALL_DROP: (f32, f32) = (0.025, BIN_WALL + 0.05);
const PEANUT_DROP: (f32, f32) = (0.015, 0.045);
const BREAD_DROP: (f32, f32) = (0.035, 0.07);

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

pub fn build(task: &str, rng: &mut ChaCha8Rng) -> Option<(World, Box<dyn Task>)> {
    let (base, yaw, home) = base_and_home(rng);
    let mut w = World::new(base, yaw, home);
    let t: Box<dyn Task> = match task {
        "cube_stack" => Box::new(CubeStack::build(&mut w, rng)),
        "pick_trash" => Box::new(PickTrash::build(&mut w, rng)),
        "set_paper_roll" => Box::new(SetPaperRoll::build(&mut w, rng)),
        "transfer_food" => Box::new(TransferFood::build(&mut w, rng)),
        "wipe_whiteboard" => Box::new(WipeWhiteboard::build(&mut w, rng)),
        _ => return None,
    };
    Some((w, t))
}

/// Where the left gripper holds the whiteboard's cover plate while the board is wiped (world).
fn cover_aside(w: &World) -> Vector {
    w.base_pos + w.base_rot * Vector::new(0.35, 0.3, 0.12)
}

/// Where the right gripper holds the paper roll up for the handover (world).
fn handover_point(w: &World) -> Vector {
    w.base_pos + w.base_rot * Vector::new(0.5, 0.0, 0.2)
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

// ---------------------------------------------------------------------------------------------
// Cube-Stack

/// Half the cube's edge. Suite v6 calibration: 20 mm (v5: 25 mm, v1-v4: 20 mm), about twice the
/// residual base's p75 release error of 10 mm on the third cube (docs/results.md, "Suite v6").
pub const CUBE_H: f32 = 0.020;
/// A cube is released within this distance (m) of its goal, horizontally and vertically: well
/// inside the 2 cm it may sit off the cube below.
const CUBE_RELEASE: f32 = 0.008;
const PLATE_H: [f32; 3] = [0.07, 0.07, 0.005];

pub struct CubeStack {
    pub plate: usize,
    /// red, orange, purple
    pub cubes: [usize; 3],
    grasped: [bool; 3],
}

impl CubeStack {
    pub fn build(w: &mut World, rng: &mut ChaCha8Rng) -> Self {
        let px = u(rng, 0.0, 0.1);
        let py = u(rng, -0.06, 0.06);
        let plate = w.add(
            "plate",
            dyn_body(yaw_pose(px, py, PLATE_H[2], u(rng, -0.3, 0.3))),
            ColliderBuilder::cuboid(PLATE_H[0], PLATE_H[1], PLATE_H[2])
                .mass(0.3)
                .friction(0.8),
            false,
        );
        let mut cubes = [0; 3];
        let names = ["red_cube", "orange_cube", "purple_cube"];
        // each cube on a random side of the plate
        let mut placed: Vec<([f32; 2], f32)> = vec![([px, py], 0.14)];
        for (i, c) in cubes.iter_mut().enumerate() {
            let left = rng.random_bool(0.5);
            let (ylo, yhi) = if left {
                (py + 0.13, py + 0.3)
            } else {
                (py - 0.3, py - 0.13)
            };
            let p = scatter(rng, 1, (-0.15, 0.18), (ylo, yhi), 0.0, &placed)[0];
            placed.push((p, 0.075));
            *c = w.add(
                names[i],
                dyn_body(yaw_pose(p[0], p[1], CUBE_H, u(rng, -0.6, 0.6))),
                ColliderBuilder::cuboid(CUBE_H, CUBE_H, CUBE_H)
                    .mass(0.05)
                    .friction(0.7),
                true,
            );
        }
        CubeStack {
            plate,
            cubes,
            grasped: [false; 3],
        }
    }

    /// Stack the cubes in `order` (indices into red, orange, purple), each on the previous.
    fn plan_order(&self, w: &World, st: &Style, order: [usize; 3]) -> Vec<Block> {
        let plate_y = w.to_base(w.pos(self.plate)).y;
        let mut blocks = Vec::new();
        for (k, &c) in order.iter().enumerate() {
            let cube = self.cubes[c];
            let arm = if w.to_base(w.pos(cube)).y > plate_y {
                LEFT
            } else {
                RIGHT
            };
            let plate = self.plate;
            let below = if k > 0 {
                Some(self.cubes[order[k - 1]])
            } else {
                None
            };
            let target = tgt(move |w: &World| match below {
                None => w.pos(plate) + Vector::new(0.0, 0.0, PLATE_H[2] + CUBE_H + 0.001),
                Some(b) => w.pos(b) + Vector::new(0.0, 0.0, 2.0 * CUBE_H + 0.001),
            });
            blocks.push(Block {
                stage: k,
                skills: vec![
                    Skill::pick(arm, cube, tgt(move |w: &World| w.pos(cube)), st.approach),
                    Skill::place(arm, target, 0.004, 0.08)
                        .release_within(CUBE_RELEASE, CUBE_RELEASE),
                    Skill::go(arm, tgt(move |w: &World| home_tgt(w, arm))),
                ],
            });
        }
        blocks
    }
    /// Cube `c` resting on the plate (c = 0) or on cube `c - 1`.
    pub fn placed(&self, w: &World, c: usize) -> bool {
        let cube = self.cubes[c];
        if !w.is_free(cube) || w.linvel(cube).length() > 0.1 || flatness(&w.pose(cube)) < 0.95 {
            return false;
        }
        if c == 0 {
            let l = local(w, self.plate, w.pos(cube));
            l.x.abs() < PLATE_H[0] - 0.005
                && l.y.abs() < PLATE_H[1] - 0.005
                && (l.z - PLATE_H[2] - CUBE_H).abs() < 0.008
        } else {
            let below = self.cubes[c - 1];
            let d = w.pos(cube) - w.pos(below);
            self.placed(w, c - 1)
                && (d.x * d.x + d.y * d.y).sqrt() < CUBE_H
                && (d.z - 2.0 * CUBE_H).abs() < 0.008
        }
    }
}

impl Task for CubeStack {
    fn name(&self) -> &'static str {
        "cube_stack"
    }
    fn instruction(&self) -> &'static str {
        "stack the red cube on the plate, then the orange cube on the red one, then the purple cube on the orange one, using the arm on each cube's side"
    }
    fn stage_names(&self) -> &'static [&'static str] {
        &["red_on_plate", "orange_on_red", "purple_on_orange"]
    }
    fn max_steps(&self) -> usize {
        450
    }
    fn eval(&mut self, w: &World) -> Eval {
        let mut status = Vec::with_capacity(3);
        for c in 0..3 {
            if w.held_by(self.cubes[c]).is_some() {
                self.grasped[c] = true;
            }
            status.push(if self.placed(w, c) {
                Status::Done
            } else if self.grasped[c] {
                Status::Partial
            } else {
                Status::None
            });
        }
        let mut all = self.cubes.to_vec();
        all.push(self.plate);
        Eval {
            frontier: leading_done(&status),
            status,
            unrecoverable: fell(w, &all),
        }
    }
    fn slots(&self, w: &World) -> Vec<Slot> {
        let mut s = vec![(w.pos(self.plate), 0.0)];
        for &c in &self.cubes {
            s.push((w.pos(c), flatness(&w.pose(c))));
        }
        s
    }
    fn focus(&self, w: &World) -> Focus {
        let c = (0..3).find(|&c| !self.placed(w, c)).unwrap_or(2);
        let destination = if c == 0 {
            w.pos(self.plate) + Vector::new(0.0, 0.0, PLATE_H[2] + CUBE_H)
        } else {
            w.pos(self.cubes[c - 1]) + Vector::new(0.0, 0.0, 2.0 * CUBE_H)
        };
        Focus {
            active: w.pos(self.cubes[c]),
            destination,
        }
    }
    fn scalars(&self, _w: &World) -> Vec<f32> {
        self.grasped.iter().map(|&g| g as u8 as f32).collect()
    }
    fn plan(&self, w: &World, st: &Style) -> Vec<Block> {
        self.plan_order(w, st, [0, 1, 2])
    }
    fn wrong_order_plan(&self, w: &World, st: &Style) -> Option<Vec<Block>> {
        // orange on the plate first, then red on orange, purple on red
        Some(self.plan_order(w, st, [1, 0, 2]))
    }
    fn knock_target(&self) -> (usize, usize) {
        (self.cubes[0], 1)
    }
    fn wrong_order(&self) -> (usize, usize) {
        (0, 1)
    }
}

// ---------------------------------------------------------------------------------------------
// Pick-Trash

/// Inner half-widths of the trash bin. Suite v6 calibration: 50 mm (v1-v5: 70 mm), about five
/// times the residual base's p90 release error of 9 mm (docs/results.md, "Suite v6").
const BIN_IN: [f32; 2] = [0.05, 0.05];
const BIN_WALL: f32 = 0.10;
const BIN_T: f32 = 0.008;
const BALL_R: f32 = 0.022;

pub struct PickTrash {
    pub bin: usize,
    pub balls: [usize; 2],
    pub opened: bool,
    open_attempts: u32,
    close_attempts: u32,
    open_status: Status,
}

impl PickTrash {
    pub fn build(w: &mut World, rng: &mut ChaCha8Rng) -> Self {
        let bx = u(rng, 0.03, 0.13);
        let by = u(rng, 0.02, 0.14);
        let yaw = u(rng, -0.2, 0.2);
        let bin_pose = yaw_pose(bx, by, 0.0, yaw);
        let bin = w.add(
            "bin",
            RigidBodyBuilder::fixed().pose(bin_pose),
            open_box(BIN_IN, BIN_WALL, BIN_T).friction(0.5),
            false,
        );
        let ex = BIN_IN[0] + BIN_T;
        let ey = BIN_IN[1] + BIN_T;
        let hinge = bin_pose * Pose::from_translation(Vector::new(ex, 0.0, BIN_WALL + 0.001));
        let lid_obj = w.add(
            "lid",
            RigidBodyBuilder::kinematic_position_based().pose(hinge),
            ColliderBuilder::cuboid(ex, ey, 0.004)
                .translation(Vector::new(-ex, 0.0, 0.004))
                .friction(0.5),
            false,
        );
        w.lid = Some(Lid {
            obj: lid_obj,
            hinge,
            length: 2.0 * ex - 0.012,
            theta: 0.0,
            held_by: None,
        });
        let pts = scatter(
            rng,
            2,
            (-0.14, 0.2),
            (-0.32, -0.1),
            0.08,
            &[([bx, by], 0.16)],
        );
        let mut balls = [0; 2];
        for (i, b) in balls.iter_mut().enumerate() {
            *b = w.add(
                if i == 0 {
                    "paper_ball_1"
                } else {
                    "paper_ball_2"
                },
                dyn_body(yaw_pose(pts[i][0], pts[i][1], BALL_R, 0.0)),
                ColliderBuilder::ball(BALL_R).mass(0.01).friction(0.9),
                true,
            );
        }
        PickTrash {
            bin,
            balls,
            opened: false,
            open_attempts: 0,
            close_attempts: 0,
            open_status: Status::None,
        }
    }

    pub fn ball_in_bin(&self, w: &World, ball: usize) -> bool {
        let l = local(w, self.bin, w.pos(ball));
        l.x.abs() < BIN_IN[0]
            && l.y.abs() < BIN_IN[1]
            && l.z > 0.0
            && l.z < BIN_WALL
            && w.is_free(ball)
    }
    pub fn lid(w: &World) -> &Lid {
        w.lid.as_ref().expect("pick_trash has a lid")
    }
}

impl Task for PickTrash {
    fn name(&self) -> &'static str {
        "pick_trash"
    }
    fn instruction(&self) -> &'static str {
        "open the trash bin lid with the left gripper, put both paper balls into the bin with the right gripper, then close the lid"
    }
    fn stage_names(&self) -> &'static [&'static str] {
        &["open_lid", "balls_in_bin", "close_lid"]
    }
    fn max_steps(&self) -> usize {
        500
    }
    fn eval(&mut self, w: &World) -> Eval {
        let lid = Self::lid(w);
        for ev in &w.events {
            // an attempt is a close that grasps the handle (v1 counted any close within
            // 5 cm, so one chattering close cost the stage)
            if let GripEvent::Closed {
                grasped: Some(o), ..
            } = *ev
                && o == lid.obj
            {
                if self.opened {
                    self.close_attempts += 1;
                } else {
                    self.open_attempts += 1;
                }
            }
        }
        if !self.opened && lid.theta >= Lid::DETENT && lid.held_by.is_none() {
            self.opened = true;
            self.open_status = if self.open_attempts <= 1 {
                Status::Done
            } else {
                Status::Partial
            };
        }
        let n_in = self
            .balls
            .iter()
            .filter(|&&b| self.ball_in_bin(w, b))
            .count();
        let balls = match n_in {
            2 => Status::Done,
            1 => Status::Partial,
            _ => Status::None,
        };
        let closed = self.opened && lid.theta < 0.02 && lid.held_by.is_none();
        let close = if !closed {
            Status::None
        } else if self.close_attempts <= 1 {
            Status::Done
        } else {
            Status::Partial
        };
        let frontier = if !self.opened {
            0
        } else if n_in < 2 && !closed {
            1
        } else {
            2
        };
        Eval {
            status: vec![self.open_status, balls, close],
            frontier,
            unrecoverable: false,
        }
    }
    fn slots(&self, w: &World) -> Vec<Slot> {
        let lid = Self::lid(w);
        vec![
            (w.pos(self.bin), lid.theta),
            (lid.handle(), lid.held_by.is_some() as u8 as f32),
            (
                w.pos(self.balls[0]),
                self.ball_in_bin(w, self.balls[0]) as u8 as f32,
            ),
            (
                w.pos(self.balls[1]),
                self.ball_in_bin(w, self.balls[1]) as u8 as f32,
            ),
        ]
    }
    fn focus(&self, w: &World) -> Focus {
        let lid = Self::lid(w);
        let loose = (0..2).find(|&i| !self.ball_in_bin(w, self.balls[i]));
        match (self.opened, loose) {
            (false, _) => Focus {
                active: lid.handle(),
                destination: lid.handle_at(1.8),
            },
            (true, Some(i)) => {
                let (r, z) = BALL_DROP;
                Focus {
                    active: w.pos(self.balls[i]),
                    destination: drop_point(w, self.bin, i, r, z),
                }
            }
            (true, None) => Focus {
                active: lid.handle(),
                destination: lid.handle_at(0.0),
            },
        }
    }
    fn scalars(&self, w: &World) -> Vec<f32> {
        vec![
            Self::lid(w).theta,
            self.opened as u8 as f32,
            self.open_attempts as f32,
            self.close_attempts as f32,
        ]
    }
    fn plan(&self, _w: &World, st: &Style) -> Vec<Block> {
        let arc = |from: f32, to: f32, n: usize| -> Vec<Skill> {
            (1..=n)
                .map(|i| {
                    let th = from + (to - from) * i as f32 / n as f32;
                    Skill::go_tol(
                        LEFT,
                        tgt(move |w: &World| Self::lid(w).handle_at(th)),
                        0.008,
                    )
                })
                .collect()
        };
        let handle_above = tgt(|w: &World| Self::lid(w).handle() + Vector::new(0.0, 0.0, 0.05));
        let handle = tgt(|w: &World| Self::lid(w).handle());
        let mut open = vec![
            Skill::grip(LEFT, false),
            Skill::go(LEFT, handle_above.clone()),
            Skill::go(LEFT, handle.clone()),
            Skill::grip(LEFT, true),
        ];
        open.extend(arc(0.0, 1.8, 8));
        open.push(Skill::grip(LEFT, false));
        open.push(Skill::go(
            LEFT,
            tgt(|w: &World| Self::lid(w).handle() + Vector::new(-0.08, 0.0, 0.04)),
        ));
        let bin = self.bin;
        let mut balls = Vec::new();
        for (i, &b) in self.balls.iter().enumerate() {
            balls.push(Skill::pick(
                RIGHT,
                b,
                tgt(move |w: &World| w.pos(b)),
                st.approach,
            ));
            balls.push(Skill::place(
                RIGHT,
                tgt(move |w: &World| drop_point(w, bin, i, BALL_DROP.0, BALL_DROP.1)),
                0.0,
                0.04,
            ));
        }
        balls.push(Skill::go(RIGHT, tgt(|w: &World| home_tgt(w, RIGHT))));
        let mut close = vec![
            Skill::grip(LEFT, false),
            Skill::go(LEFT, handle_above),
            Skill::go(LEFT, handle),
            Skill::grip(LEFT, true),
        ];
        close.extend(arc(Lid::OPEN_MAX, 0.9, 6));
        close.push(Skill::grip(LEFT, false));
        close.push(Skill::go(LEFT, tgt(|w: &World| home_tgt(w, LEFT))));
        vec![
            Block {
                stage: 0,
                skills: open,
            },
            Block {
                stage: 1,
                skills: balls,
            },
            Block {
                stage: 2,
                skills: close,
            },
        ]
    }
    fn knock_target(&self) -> (usize, usize) {
        (self.balls[0], 1)
    }
    fn wrong_order(&self) -> (usize, usize) {
        (0, 1)
    }
}

// ---------------------------------------------------------------------------------------------
// Set-Paper-Roll

/// Inner half width of the paper roll. Suite v2 calibration: 0.03 (v1: 0.02), so the roll clears
/// the 7 mm post within 23 mm instead of 13 mm, about twice the measured chunk error
/// (docs/results.md).
/// Inner half-width of the roll. Suite v5 calibration: 45 mm (v1-v4: 30 mm), a 38 mm clearance
/// around the post instead of 23 mm (docs/results.md, "Suite v5").
const ROLL_IN: f32 = 0.045;
const ROLL_T: f32 = 0.008;
const ROLL_HH: f32 = 0.045;
const POST_H: f32 = 0.007;
const POST_TOP: f32 = 0.13;
/// The roll is released within this distance (m) of its seat, horizontally and vertically:
/// half the clearance around the post, twice the policy's measured closed-loop offset.
const ROLL_RELEASE: f32 = 0.012;
const HOLDER_BASE: f32 = 0.01;

pub struct SetPaperRoll {
    pub roll: usize,
    pub holder: usize,
    right_grasp: Status,
    handed: bool,
    handover_drop: bool,
    left_held: bool,
}

impl SetPaperRoll {
    pub fn build(w: &mut World, rng: &mut ChaCha8Rng) -> Self {
        let hx = u(rng, -0.04, 0.14);
        let hy = u(rng, 0.15, 0.3);
        let holder_shape = ColliderBuilder::compound(vec![
            (
                Pose::from_translation(Vector::new(0.0, 0.0, HOLDER_BASE * 0.5)),
                cuboid([0.05, 0.05, HOLDER_BASE * 0.5]),
            ),
            (
                Pose::from_translation(Vector::new(0.0, 0.0, (POST_TOP + HOLDER_BASE) * 0.5)),
                cuboid([POST_H, POST_H, (POST_TOP - HOLDER_BASE) * 0.5]),
            ),
        ]);
        let holder = w.add(
            "holder",
            RigidBodyBuilder::fixed().pose(yaw_pose(hx, hy, 0.0, u(rng, -0.5, 0.5))),
            holder_shape.friction(0.4),
            false,
        );
        let p = scatter(rng, 1, (-0.06, 0.15), (-0.3, -0.14), 0.0, &[])[0];
        let c = ROLL_IN + ROLL_T * 0.5;
        let full = ROLL_IN + ROLL_T;
        let walls = vec![
            (
                Pose::from_translation(Vector::new(c, 0.0, 0.0)),
                cuboid([ROLL_T * 0.5, full, ROLL_HH]),
            ),
            (
                Pose::from_translation(Vector::new(-c, 0.0, 0.0)),
                cuboid([ROLL_T * 0.5, full, ROLL_HH]),
            ),
            (
                Pose::from_translation(Vector::new(0.0, c, 0.0)),
                cuboid([ROLL_IN, ROLL_T * 0.5, ROLL_HH]),
            ),
            (
                Pose::from_translation(Vector::new(0.0, -c, 0.0)),
                cuboid([ROLL_IN, ROLL_T * 0.5, ROLL_HH]),
            ),
        ];
        let roll = w.add(
            "paper_roll",
            dyn_body(yaw_pose(p[0], p[1], ROLL_HH, u(rng, -0.4, 0.4))),
            ColliderBuilder::compound(walls).mass(0.05).friction(0.7),
            true,
        );
        SetPaperRoll {
            roll,
            holder,
            right_grasp: Status::None,
            handed: false,
            handover_drop: false,
            left_held: false,
        }
    }

    fn post_axis(&self, w: &World) -> Vector {
        w.pos(self.holder)
    }
    fn horiz_to_post(&self, w: &World) -> f32 {
        let d = w.pos(self.roll) - self.post_axis(w);
        (d.x * d.x + d.y * d.y).sqrt()
    }
    /// The roll sits over the post, upright, down on the holder base.
    pub fn inserted(&self, w: &World) -> bool {
        w.is_free(self.roll)
            && w.up(self.roll) > 0.95
            && self.horiz_to_post(w) < ROLL_IN - POST_H
            && w.pos(self.roll).z - ROLL_HH < HOLDER_BASE + 0.01
    }
}

impl Task for SetPaperRoll {
    fn name(&self) -> &'static str {
        "set_paper_roll"
    }
    fn instruction(&self) -> &'static str {
        "pick up the paper roll with the right gripper, hand it over to the left gripper, and put it onto the holder"
    }
    fn stage_names(&self) -> &'static [&'static str] {
        &["grasp_roll", "handover", "place_on_holder"]
    }
    fn max_steps(&self) -> usize {
        350
    }
    fn eval(&mut self, w: &World) -> Eval {
        let roll = self.roll;
        let holder = w.held_by(roll);
        if holder == Some(RIGHT) && !self.handed {
            self.right_grasp = Status::Done;
        }
        if holder == Some(LEFT) {
            self.left_held = true;
            if self.right_grasp == Status::Done {
                self.handed = true;
            }
        }
        for ev in &w.events {
            if let GripEvent::Released {
                arm: RIGHT, obj, ..
            } = *ev
                && obj == roll
                && holder.is_none()
                && !self.handed
            {
                self.right_grasp = Status::Partial;
                if (w.grippers[LEFT].pos - w.pos(roll)).length() < 0.07 {
                    self.handover_drop = true;
                }
            }
        }
        let hand = if self.handed {
            Status::Done
        } else if self.handover_drop {
            Status::Partial
        } else {
            Status::None
        };
        let place = if self.inserted(w) {
            Status::Done
        } else if self.left_held && w.resting(roll) && self.horiz_to_post(w) < 0.08 {
            Status::Partial
        } else {
            Status::None
        };
        let frontier = if self.handed {
            2
        } else if self.right_grasp == Status::Done {
            1
        } else {
            0
        };
        Eval {
            status: vec![self.right_grasp, hand, place],
            frontier,
            unrecoverable: fell(w, &[roll]),
        }
    }
    fn slots(&self, w: &World) -> Vec<Slot> {
        vec![
            (w.pos(self.roll), w.up(self.roll)),
            (self.post_axis(w) + Vector::new(0.0, 0.0, POST_TOP), 0.0),
        ]
    }
    fn focus(&self, w: &World) -> Focus {
        let destination = if self.handed {
            w.pos(self.holder) + Vector::new(0.0, 0.0, HOLDER_BASE + ROLL_HH + 0.004)
        } else {
            handover_point(w)
        };
        Focus {
            active: w.pos(self.roll),
            destination,
        }
    }
    fn scalars(&self, _w: &World) -> Vec<f32> {
        vec![
            self.right_grasp.points(),
            self.handed as u8 as f32,
            self.handover_drop as u8 as f32,
            self.left_held as u8 as f32,
        ]
    }
    fn plan(&self, w: &World, st: &Style) -> Vec<Block> {
        let roll = self.roll;
        let holder = self.holder;
        let c = ROLL_IN + ROLL_T * 0.5;
        let grasp_r = tgt(move |w: &World| {
            w.pose(roll)
                .transform_point(Vector::new(0.0, -c, ROLL_HH - 0.012))
        });
        let handover = tgt(move |w: &World| handover_point(w));
        let grasp_l = tgt(move |w: &World| {
            w.pose(roll)
                .transform_point(Vector::new(0.0, c, ROLL_HH - 0.012))
        });
        let grasp_l_pre = tgt(move |w: &World| {
            w.pose(roll)
                .transform_point(Vector::new(0.0, c + 0.08, ROLL_HH - 0.012))
        });
        let place_t = tgt(move |w: &World| {
            w.pos(holder) + Vector::new(0.0, 0.0, HOLDER_BASE + ROLL_HH + 0.004)
        });
        vec![
            Block {
                stage: 0,
                skills: vec![Skill::pick(RIGHT, roll, grasp_r, st.approach)],
            },
            Block {
                stage: 1,
                skills: vec![
                    Skill::move_held(RIGHT, handover),
                    Skill::go(LEFT, grasp_l_pre),
                    Skill::go(LEFT, grasp_l),
                    Skill::grip(LEFT, true),
                    Skill::grip(RIGHT, false),
                    Skill::go_rel(RIGHT, w.base_rot * Vector::new(0.0, -0.1, 0.03)),
                ],
            },
            Block {
                stage: 2,
                skills: vec![
                    Skill::place(LEFT, place_t, 0.0, POST_TOP + 0.02)
                        .release_within(ROLL_RELEASE, ROLL_RELEASE),
                    Skill::go(LEFT, tgt(|w: &World| home_tgt(w, LEFT))),
                    Skill::go(RIGHT, tgt(|w: &World| home_tgt(w, RIGHT))),
                ],
            },
        ]
    }
    fn knock_target(&self) -> (usize, usize) {
        (self.roll, 0)
    }
    fn wrong_order(&self) -> (usize, usize) {
        (1, 2)
    }
}

// ---------------------------------------------------------------------------------------------
// Transfer-Food

const SB_IN: [f32; 2] = [0.045, 0.045];
const SB_WALL: f32 = 0.035;
/// Inner half-widths of the large bowl. Suite v6 calibration: 60 mm (v1-v5: 85 mm), about five
/// times the residual base's release errors of 7-12 mm (docs/results.md, "Suite v6").
const LB_IN: [f32; 2] = [0.06, 0.06];
const LB_WALL: f32 = 0.045;
const BOWL_T: f32 = 0.006;
const PEANUT_R: f32 = 0.011;
/// Bread pieces for the last stage (suite v1: 3). Suite v2 calibration: 2, so the chain is six
/// pick-and-place operations and a pour instead of seven and a pour (docs/results.md).
const BREAD: usize = 2;

pub struct TransferFood {
    pub small: usize,
    pub large: usize,
    /// first two start on the table, last two in the small bowl
    pub peanuts: [usize; 4],
    pub bread: [usize; BREAD],
    small_home: Vector,
    best0: Status,
    small_grasped: bool,
}

impl TransferFood {
    pub fn build(w: &mut World, rng: &mut ChaCha8Rng) -> Self {
        let lx = u(rng, 0.02, 0.1);
        let ly = u(rng, -0.04, 0.04);
        let large = w.add(
            "large_bowl",
            dyn_body(yaw_pose(lx, ly, 0.0, u(rng, -0.3, 0.3))),
            open_box(LB_IN, LB_WALL, BOWL_T).mass(0.8).friction(0.8),
            false,
        );
        let sx = u(rng, 0.0, 0.12);
        let sy = u(rng, -0.3, -0.2);
        let small = w.add(
            "small_bowl",
            dyn_body(yaw_pose(sx, sy, 0.0, u(rng, -0.3, 0.3))),
            open_box(SB_IN, SB_WALL, BOWL_T).mass(0.15).friction(0.8),
            true,
        );
        let table_pts = scatter(
            rng,
            2,
            (-0.16, 0.0),
            (-0.32, -0.08),
            0.05,
            &[([sx, sy], 0.1), ([lx, ly], 0.13)],
        );
        let mut peanuts = [0; 4];
        for (i, p) in peanuts.iter_mut().enumerate() {
            let pos = if i < 2 {
                Vector::new(table_pts[i][0], table_pts[i][1], PEANUT_R)
            } else {
                let s = if i == 2 { -1.0 } else { 1.0 };
                Vector::new(sx + s * 0.02, sy + u(rng, -0.02, 0.02), BOWL_T + PEANUT_R)
            };
            *p = w.add(
                ["peanut_1", "peanut_2", "peanut_3", "peanut_4"][i],
                dyn_body(Pose::from_translation(pos)),
                ColliderBuilder::ball(PEANUT_R).mass(0.004).friction(0.6),
                true,
            );
        }
        let bread_pts = scatter(
            rng,
            BREAD,
            (-0.15, 0.15),
            (0.15, 0.33),
            0.07,
            &[([lx, ly], 0.14)],
        );
        let sizes = [[0.02, 0.015, 0.012], [0.025, 0.017, 0.01]];
        let mut bread = [0; BREAD];
        for (i, b) in bread.iter_mut().enumerate() {
            let h = sizes[i];
            *b = w.add(
                ["bread_1", "bread_2"][i],
                dyn_body(yaw_pose(
                    bread_pts[i][0],
                    bread_pts[i][1],
                    h[2],
                    u(rng, -1.0, 1.0),
                )),
                ColliderBuilder::cuboid(h[0], h[1], h[2])
                    .mass(0.02)
                    .friction(0.8),
                true,
            );
        }
        TransferFood {
            small,
            large,
            peanuts,
            bread,
            small_home: Vector::new(sx, sy, 0.0),
            best0: Status::None,
            small_grasped: false,
        }
    }

    pub fn in_bowl(w: &World, bowl: usize, inner: [f32; 2], wall: f32, obj: usize) -> bool {
        let l = local(w, bowl, w.pos(obj));
        w.is_free(obj)
            && l.x.abs() < inner[0]
            && l.y.abs() < inner[1]
            && l.z > 0.0
            && l.z < wall + 0.02
    }
    pub fn in_small(&self, w: &World, obj: usize) -> bool {
        Self::in_bowl(w, self.small, SB_IN, SB_WALL, obj)
    }
    pub fn in_large(&self, w: &World, obj: usize) -> bool {
        Self::in_bowl(w, self.large, LB_IN, LB_WALL, obj)
    }
}

impl Task for TransferFood {
    fn name(&self) -> &'static str {
        "transfer_food"
    }
    fn instruction(&self) -> &'static str {
        "put the two peanuts into the small bowl with the right gripper, pour the small bowl into the large bowl, then put the bread into the large bowl with the left gripper"
    }
    fn stage_names(&self) -> &'static [&'static str] {
        &[
            "peanuts_in_small_bowl",
            "pour_into_large_bowl",
            "bread_in_large_bowl",
        ]
    }
    fn max_steps(&self) -> usize {
        700
    }
    fn eval(&mut self, w: &World) -> Eval {
        let n0 = self.peanuts[..2]
            .iter()
            .filter(|&&p| self.in_small(w, p))
            .count();
        let s0 = match n0 {
            2 => Status::Done,
            1 => Status::Partial,
            _ => Status::None,
        };
        // once placed, the peanuts leave the small bowl by pouring: credit is kept
        self.best0 = self.best0.max(s0);
        if w.held_by(self.small).is_some() {
            self.small_grasped = true;
        }
        let in_small = self
            .peanuts
            .iter()
            .filter(|&&p| self.in_small(w, p))
            .count();
        let in_large = self
            .peanuts
            .iter()
            .filter(|&&p| self.in_large(w, p))
            .count();
        let s1 = if self.best0 >= Status::Partial && in_small == 0 && in_large >= 3 {
            Status::Done
        } else if self.small_grasped {
            Status::Partial
        } else {
            Status::None
        };
        let nb = self.bread.iter().filter(|&&b| self.in_large(w, b)).count();
        let s2 = match nb {
            BREAD => Status::Done,
            0 => Status::None,
            _ => Status::Partial,
        };
        let bread_touched = self.bread.iter().any(|&b| w.held_by(b).is_some()) || nb > 0;
        let frontier = if s1 == Status::Done || bread_touched {
            2
        } else if self.best0 == Status::Done || self.small_grasped {
            1
        } else {
            0
        };
        let mut crit = vec![self.small, self.large];
        crit.extend(self.bread);
        Eval {
            status: vec![self.best0, s1, s2],
            frontier,
            unrecoverable: fell(w, &crit),
        }
    }
    fn slots(&self, w: &World) -> Vec<Slot> {
        let mut s = vec![
            (w.pos(self.small), w.up(self.small)),
            (w.pos(self.large), 0.0),
        ];
        for &p in &self.peanuts {
            s.push((
                w.pos(p),
                self.in_small(w, p) as u8 as f32 - self.in_large(w, p) as u8 as f32,
            ));
        }
        for &b in &self.bread {
            s.push((w.pos(b), self.in_large(w, b) as u8 as f32));
        }
        s
    }
    fn focus(&self, w: &World) -> Focus {
        let small = w.pos(self.small);
        let poured = self.peanuts.iter().all(|&p| !self.in_small(w, p));
        let bread_touched = self
            .bread
            .iter()
            .any(|&b| w.held_by(b).is_some() || self.in_large(w, b));
        let loose_peanut = (0..2).find(|&i| !self.in_small(w, self.peanuts[i]));
        if self.best0 < Status::Done && !self.small_grasped {
            let i = loose_peanut.unwrap_or(1);
            let (r, z) = PEANUT_DROP;
            Focus {
                active: w.pos(self.peanuts[i]),
                destination: drop_point(w, self.small, i, r, z),
            }
        } else if !bread_touched && (!poured || w.held_by(self.small).is_some()) {
            let destination = if poured {
                self.small_home
            } else {
                w.pos(self.large) + Vector::new(0.0, 0.0, 0.15)
            };
            Focus {
                active: small,
                destination,
            }
        } else {
            let i = (0..BREAD)
                .find(|&i| !self.in_large(w, self.bread[i]))
                .unwrap_or(BREAD - 1);
            let (r, z) = BREAD_DROP;
            Focus {
                active: w.pos(self.bread[i]),
                destination: drop_point(w, self.large, i, r, z),
            }
        }
    }
    fn scalars(&self, w: &World) -> Vec<f32> {
        vec![
            self.best0.points(),
            self.small_grasped as u8 as f32,
            self.peanuts
                .iter()
                .filter(|&&p| self.in_large(w, p))
                .count() as f32,
            self.bread.iter().filter(|&&b| self.in_large(w, b)).count() as f32,
        ]
    }
    fn plan(&self, _w: &World, st: &Style) -> Vec<Block> {
        let small = self.small;
        let large = self.large;
        let peanuts = self.peanuts;
        let mut b0 = Vec::new();
        for (i, &p) in self.peanuts[..2].iter().enumerate() {
            b0.push(Skill::pick(
                RIGHT,
                p,
                tgt(move |w: &World| w.pos(p)),
                st.approach,
            ));
            b0.push(Skill::place(
                RIGHT,
                tgt(move |w: &World| drop_point(w, small, i, PEANUT_DROP.0, PEANUT_DROP.1)),
                0.0,
                0.05,
            ));
        }
        let wc = SB_IN[1] + BOWL_T * 0.5;
        let pour_at = tgt(move |w: &World| w.pos(large) + Vector::new(0.0, 0.0, 0.15));
        let home = self.small_home;
        let b1 = vec![
            Skill::pick(
                RIGHT,
                small,
                tgt(move |w: &World| {
                    w.pose(small)
                        .transform_point(Vector::new(0.0, -wc, SB_WALL - 0.008))
                }),
                st.approach,
            ),
            Skill::move_held(RIGHT, pour_at.clone()),
            Skill::wrist(RIGHT, -2.1, Some(pour_at.clone())),
            // hold the pour until the bowl is empty (observable: the peanuts' in-bowl flags)
            Skill::wait_until(
                move |w: &World| {
                    peanuts
                        .iter()
                        .all(|&p| !Self::in_bowl(w, small, SB_IN, SB_WALL, p))
                },
                40,
            ),
            Skill::wrist(RIGHT, 0.0, Some(pour_at)),
            Skill::place(
                RIGHT,
                tgt(move |_w: &World| home + Vector::new(0.0, 0.0, 0.001)),
                0.004,
                0.08,
            ),
            Skill::go(RIGHT, tgt(|w: &World| home_tgt(w, RIGHT))),
        ];
        let mut b2 = Vec::new();
        for (i, &b) in self.bread.iter().enumerate() {
            b2.push(Skill::pick(
                LEFT,
                b,
                tgt(move |w: &World| w.pos(b)),
                st.approach,
            ));
            b2.push(Skill::place(
                LEFT,
                tgt(move |w: &World| drop_point(w, large, i, BREAD_DROP.0, BREAD_DROP.1)),
                0.0,
                0.05,
            ));
        }
        b2.push(Skill::go(LEFT, tgt(|w: &World| home_tgt(w, LEFT))));
        vec![
            Block {
                stage: 0,
                skills: b0,
            },
            Block {
                stage: 1,
                skills: b1,
            },
            Block {
                stage: 2,
                skills: b2,
            },
        ]
    }
    fn knock_target(&self) -> (usize, usize) {
        (self.small, 1)
    }
    fn wrong_order(&self) -> (usize, usize) {
        (0, 1)
    }
}

// ---------------------------------------------------------------------------------------------
// Wipe-Whiteboard

const COVER_H: [f32; 3] = [0.055, 0.085, 0.004];
const ERASER_H: [f32; 3] = [0.03, 0.015, 0.015];
/// A centred eraser grasp: TCP within this horizontal distance (m) of the eraser's centre.
/// Suite v2 calibration: 0.02 (v1: 0.012), about twice the measured chunk error.
/// How far (horizontally) from the eraser's centre a grasp may close. Suite v5 calibration:
/// 30 mm, the eraser's half-length (v1-v4: 20 mm; docs/results.md, "Suite v5").
const ERASER_GRASP_TOL: f32 = 0.03;
/// The eraser wipes while its lowest point is below this height (m). Suite v2: 0.008 (v1: 0.004).
const WIPE_HEIGHT: f32 = 0.008;
pub const MARK_ROWS: usize = 3;
pub const MARK_COLS: usize = 5;
/// Marks that must be wiped for the wiping stage. Suite v5 calibration: 12 of the 15 (v1-v4:
/// all 15; docs/results.md, "Suite v5").
pub const WIPED_FOR_DONE: usize = 12;

pub struct WipeWhiteboard {
    pub cover: usize,
    pub eraser: usize,
    pub marks_center: Vector,
    pub wiped: [bool; MARK_ROWS * MARK_COLS],
    cover_home: Pose,
    eraser_home: Vector,
    lifted: bool,
    dropped: bool,
    eraser_grasp: Status,
    low_release: bool,
}

impl WipeWhiteboard {
    pub fn build(w: &mut World, rng: &mut ChaCha8Rng) -> Self {
        let m = Vector::new(u(rng, 0.0, 0.12), u(rng, -0.08, 0.08), 0.0);
        let cover_home = yaw_pose(
            m.x + u(rng, -0.01, 0.01),
            m.y + u(rng, -0.01, 0.01),
            COVER_H[2],
            u(rng, -0.08, 0.08),
        );
        let cover = w.add(
            "cover_plate",
            dyn_body(cover_home),
            ColliderBuilder::cuboid(COVER_H[0], COVER_H[1], COVER_H[2])
                .mass(0.2)
                .friction(0.8),
            true,
        );
        let p = scatter(rng, 1, (-0.12, 0.12), (-0.32, -0.2), 0.0, &[])[0];
        let eraser = w.add(
            "eraser",
            dyn_body(yaw_pose(p[0], p[1], ERASER_H[2], u(rng, -0.3, 0.3))),
            ColliderBuilder::cuboid(ERASER_H[0], ERASER_H[1], ERASER_H[2])
                .mass(0.05)
                .friction(0.8),
            true,
        );
        WipeWhiteboard {
            cover,
            eraser,
            marks_center: m,
            wiped: [false; MARK_ROWS * MARK_COLS],
            cover_home,
            eraser_home: Vector::new(p[0], p[1], ERASER_H[2]),
            lifted: false,
            dropped: false,
            eraser_grasp: Status::None,
            low_release: false,
        }
    }

    pub fn cell(&self, i: usize) -> Vector {
        let r = (i / MARK_COLS) as f32 - (MARK_ROWS as f32 - 1.0) * 0.5;
        let c = (i % MARK_COLS) as f32 - (MARK_COLS as f32 - 1.0) * 0.5;
        self.marks_center + Vector::new(r * 0.02, c * 0.024, 0.0)
    }
    pub fn wiped_fraction(&self) -> f32 {
        self.wiped.iter().filter(|&&x| x).count() as f32 / self.wiped.len() as f32
    }
    pub fn cover_at_home(&self, w: &World) -> bool {
        let p = w.pose(self.cover);
        let d = p.translation - self.cover_home.translation;
        let dyaw = (yaw_of(&p) - yaw_of(&self.cover_home)).abs();
        (d.x * d.x + d.y * d.y).sqrt() < 0.025 && dyaw.min(std::f32::consts::PI - dyaw) < 0.2
    }
}

impl Task for WipeWhiteboard {
    fn name(&self) -> &'static str {
        "wipe_whiteboard"
    }
    fn instruction(&self) -> &'static str {
        "lift the cover plate with the left gripper, grasp the eraser with the right gripper, wipe the marks off the whiteboard, then put the plate back where it was"
    }
    fn stage_names(&self) -> &'static [&'static str] {
        &["lift_plate", "grasp_eraser", "wipe_marks", "return_plate"]
    }
    fn max_steps(&self) -> usize {
        600
    }
    fn eval(&mut self, w: &World) -> Eval {
        let cover = self.cover;
        if w.held_by(cover).is_some() && w.pos(cover).z > COVER_H[2] + 0.03 {
            self.lifted = true;
        }
        for ev in &w.events {
            match *ev {
                GripEvent::Released { obj, z, .. } if obj == cover && self.lifted => {
                    if z > 0.05 && !self.cover_at_home(w) {
                        self.dropped = true;
                        self.low_release = false;
                    } else {
                        self.low_release = true;
                    }
                }
                GripEvent::Closed {
                    arm: RIGHT,
                    grasped: Some(o),
                } if o == self.eraser => {
                    let d = w.grippers[RIGHT].pos - w.pos(o);
                    let ok = (d.x * d.x + d.y * d.y).sqrt() < ERASER_GRASP_TOL && w.up(o) > 0.9;
                    let s = if ok { Status::Done } else { Status::Partial };
                    self.eraser_grasp = self.eraser_grasp.max(s);
                }
                _ => {}
            }
        }
        // wiping: the eraser face down on the board sweeps the cells under its footprint
        let ep = w.pose(self.eraser);
        if w.up(self.eraser) > 0.9 && w.aabb(self.eraser).mins.z < WIPE_HEIGHT {
            let cp = w.pose(cover);
            let cover_down = cp.translation.z < 0.02;
            for i in 0..self.wiped.len() {
                let l = ep.inverse_transform_point(self.cell(i));
                // marks under the cover plate cannot be reached
                let lc = cp.inverse_transform_point(self.cell(i));
                let covered = cover_down && lc.x.abs() < COVER_H[0] && lc.y.abs() < COVER_H[1];
                if !covered && l.x.abs() < ERASER_H[0] && l.y.abs() < ERASER_H[1] {
                    self.wiped[i] = true;
                }
            }
        }
        let s0 = if self.dropped {
            Status::Partial
        } else if self.lifted {
            Status::Done
        } else {
            Status::None
        };
        let n = self.wiped.iter().filter(|&&x| x).count();
        let s2 = if n >= WIPED_FOR_DONE {
            Status::Done
        } else if n > 0 {
            Status::Partial
        } else {
            Status::None
        };
        let settled = w.resting(cover) && flatness(&w.pose(cover)) > 0.95 && w.pos(cover).z < 0.02;
        let s3 = if !self.lifted || !settled {
            Status::None
        } else if self.cover_at_home(w) && !self.dropped {
            Status::Done
        } else if self.low_release && !self.dropped {
            Status::Partial
        } else {
            Status::None
        };
        let frontier = if !self.lifted {
            0
        } else if self.eraser_grasp == Status::None {
            1
        } else if s2 != Status::Done && w.held_by(cover).is_some() {
            2
        } else {
            3
        };
        Eval {
            status: vec![s0, self.eraser_grasp, s2, s3],
            frontier,
            unrecoverable: fell(w, &[cover, self.eraser]),
        }
    }
    fn slots(&self, w: &World) -> Vec<Slot> {
        vec![
            (w.pos(self.cover), flatness(&w.pose(self.cover))),
            (self.cover_home.translation, 0.0),
            (
                w.pos(self.eraser),
                yaw_of(&w.pose(self.eraser)) - w.base_yaw,
            ),
            (self.marks_center, 1.0 - self.wiped_fraction()),
        ]
    }
    fn focus(&self, w: &World) -> Focus {
        let unwiped = (0..self.wiped.len()).find(|&i| !self.wiped[i]);
        let eraser_held = w.held_by(self.eraser).is_some();
        if !self.lifted {
            Focus {
                active: w.pos(self.cover),
                destination: cover_aside(w),
            }
        } else if let Some(i) = unwiped.filter(|_| w.held_by(self.cover).is_some()) {
            Focus {
                active: w.pos(self.eraser),
                destination: self.cell(i) + Vector::new(0.0, 0.0, ERASER_H[2]),
            }
        } else if eraser_held {
            Focus {
                active: w.pos(self.eraser),
                destination: self.eraser_home,
            }
        } else {
            Focus {
                active: w.pos(self.cover),
                destination: self.cover_home.translation,
            }
        }
    }
    fn scalars(&self, _w: &World) -> Vec<f32> {
        vec![
            self.wiped_fraction(),
            self.lifted as u8 as f32,
            self.dropped as u8 as f32,
            self.eraser_grasp.points(),
        ]
    }
    fn plan(&self, w: &World, st: &Style) -> Vec<Block> {
        let cover = self.cover;
        let eraser = self.eraser;
        let aside = cover_aside(w);
        let b0 = vec![
            Skill::pick(
                LEFT,
                cover,
                tgt(move |w: &World| w.pose(cover).transform_point(Vector::new(0.0, 0.065, 0.0))),
                st.approach,
            ),
            Skill::move_held(LEFT, tgt(move |_w: &World| aside)),
        ];
        let b1 = vec![Skill::pick(
            RIGHT,
            eraser,
            tgt(move |w: &World| w.pos(eraser)),
            st.approach,
        )];
        let m = self.marks_center;
        let z = ERASER_H[2] - 0.002;
        let mut b2 = vec![Skill::move_held(
            RIGHT,
            tgt(move |_w: &World| m + Vector::new(-0.02, -0.075, z + 0.04)),
        )];
        for (k, &dx) in [-0.02f32, 0.0, 0.02].iter().enumerate() {
            let (y0, y1) = if k % 2 == 0 {
                (-0.075, 0.075)
            } else {
                (0.075, -0.075)
            };
            b2.push(Skill::move_held(
                RIGHT,
                tgt(move |_w: &World| m + Vector::new(dx, y0, z)),
            ));
            b2.push(Skill::move_held(
                RIGHT,
                tgt(move |_w: &World| m + Vector::new(dx, y1, z)),
            ));
        }
        let eh = self.eraser_home;
        b2.push(Skill::place(
            RIGHT,
            tgt(move |_w: &World| Vector::new(eh.x, eh.y, ERASER_H[2] + 0.001)),
            0.004,
            0.08,
        ));
        b2.push(Skill::go(RIGHT, tgt(|w: &World| home_tgt(w, RIGHT))));
        let home = self.cover_home.translation;
        let b3 = vec![
            Skill::place(
                LEFT,
                tgt(move |_w: &World| home + Vector::new(0.0, 0.0, 0.001)),
                0.003,
                0.06,
            ),
            Skill::go(LEFT, tgt(|w: &World| home_tgt(w, LEFT))),
        ];
        vec![
            Block {
                stage: 0,
                skills: b0,
            },
            Block {
                stage: 1,
                skills: b1,
            },
            Block {
                stage: 2,
                skills: b2,
            },
            Block {
                stage: 3,
                skills: b3,
            },
        ]
    }
    fn knock_target(&self) -> (usize, usize) {
        (self.eraser, 1)
    }
    fn wrong_order(&self) -> (usize, usize) {
        (2, 3)
    }
}
