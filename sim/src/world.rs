//! The physical world: a rapier3d tabletop, two kinematic grippers, and the grasp rule.
//!
//! Frames: world is z-up with the table top at z = 0 and its centre at the origin. The robot base
//! sits behind the table (around x = -0.45) facing +x, with a randomized position and yaw. Actions
//! and observations are expressed in the base frame: +x forward, +y to the robot's left, +z up.
//!
//! A gripper is a kinematic body (a small palm box above its tool centre point, TCP). When a
//! gripper finishes closing and the nearest graspable object's surface is within [`REACH`] of the
//! TCP, the object is attached rigidly (it becomes kinematic and follows the gripper with the
//! relative pose it had at the grasp). Opening the gripper releases it as a dynamic body with the
//! gripper's velocity. Everything else (sliding, toppling, falling off stacks, knocking objects
//! over with the palm or a held object) is rapier's rigid-body dynamics.

use rapier3d::prelude::*;

/// Control frequency (Hz).
pub const CONTROL_HZ: f32 = 20.0;
/// Control period (s).
pub const CONTROL_DT: f32 = 1.0 / CONTROL_HZ;
/// Physics sub-steps per control step.
pub const SUBSTEPS: usize = 3;
/// How far (m, any axis) from the origin a body may be before it is parked as launched.
pub const WORLD_LIMIT: f32 = 10.0;
/// How fast (m/s) a body may move before it is parked as launched.
pub const SPEED_LIMIT: f32 = 50.0;
/// Top TCP speed (m/s) on each base-frame axis while it tracks its position target.
pub const VMAX: f32 = 0.4;
/// Top wrist rotation rate (rad/s) while it tracks its angle target.
pub const WRIST_RATE: f32 = 2.0;
/// Wrist angle limit (rad).
pub const WRIST_LIMIT: f32 = 2.3;
/// Grip state change per control step (0 = open, 1 = closed): closing takes 3 steps.
pub const GRIP_RATE: f32 = 0.34;
/// Consecutive open commands before the grip starts to open: a release needs this many
/// (a held object drops on the step after the next), a stray open step among closes does nothing.
pub const RELEASE_DEBOUNCE: u32 = 2;
/// A closing gripper grasps an object whose surface is within this distance (m) of its TCP.
/// Suite v2 calibration: 0.02 (v1: 0.015), about twice the measured chunk error.
pub const REACH: f32 = 0.02;
/// Palm half extents and its offset above the TCP.
const PALM_HALF: [f32; 3] = [0.015, 0.025, 0.008];
const PALM_OFFSET_Z: f32 = 0.035;
/// Workspace box of the TCP in the base frame.
pub const WS_MIN: [f32; 3] = [0.0, -0.6, 0.005];
pub const WS_MAX: [f32; 3] = [0.9, 0.6, 0.5];

pub const LEFT: usize = 0;
pub const RIGHT: usize = 1;

/// One graspable or passive object.
#[derive(Clone)]
pub struct Obj {
    pub name: &'static str,
    pub body: RigidBodyHandle,
    pub collider: ColliderHandle,
    pub graspable: bool,
}

#[derive(Clone)]
pub struct Gripper {
    /// TCP position (world).
    pub pos: Vector,
    pub wrist: f32,
    /// 0 open .. 1 closed.
    pub grip: f32,
    /// Index of the held object.
    pub held: Option<usize>,
    /// Held object pose in the gripper frame.
    pub rel: Pose,
    pub body: RigidBodyHandle,
    /// Velocity of the last control step (world).
    pub vel: Vector,
    /// Consecutive control steps with an open command.
    pub open_streak: u32,
}

impl Gripper {
    /// The consecutive open commands so far over the [`RELEASE_DEBOUNCE`] a release needs,
    /// capped at 1 (1: the gripper is opening or open).
    pub fn release_progress(&self) -> f32 {
        self.open_streak.min(RELEASE_DEBOUNCE) as f32 / RELEASE_DEBOUNCE as f32
    }
}

/// Hinged lid (pick_trash): a kinematic body driven by a 1-DoF angle. Held by a gripper, the angle
/// follows the TCP around the hinge; released past the detent it falls open onto its stop,
/// otherwise it falls shut.
#[derive(Clone)]
pub struct Lid {
    pub obj: usize,
    /// Hinge pose: origin on the hinge line; local -x points from the hinge to the handle, local
    /// y is the hinge axis.
    pub hinge: Pose,
    /// Hinge-to-handle distance.
    pub length: f32,
    pub theta: f32,
    pub held_by: Option<usize>,
}

impl Lid {
    pub const OPEN_MAX: f32 = 1.95;
    pub const DETENT: f32 = 1.5;
    const FALL_RATE: f32 = 4.0; // rad/s

    pub fn pose_at(&self, theta: f32) -> Pose {
        // rotation about local y by -theta lifts local -x upward
        self.hinge * Pose::from_rotation(Rotation::from_rotation_y(theta))
    }
    pub fn handle_at(&self, theta: f32) -> Vector {
        self.pose_at(theta)
            .transform_point(Vector::new(-self.length, 0.0, 0.0))
    }
    pub fn handle(&self) -> Vector {
        self.handle_at(self.theta)
    }
}

/// Something a gripper did during the last control step (tasks count attempts and drops).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GripEvent {
    /// Finished closing; `grasped` is the object now held, if any, `near` the closest object.
    Closed { arm: usize, grasped: Option<usize> },
    /// Released `obj` with the TCP at height `z` above the table.
    Released { arm: usize, obj: usize, z: f32 },
}

pub struct World {
    pub pw: PhysicsWorld,
    pub objs: Vec<Obj>,
    pub grippers: [Gripper; 2],
    pub base_pos: Vector,
    pub base_yaw: f32,
    pub base_rot: Rotation,
    pub lid: Option<Lid>,
    pub events: Vec<GripEvent>,
}

impl World {
    /// An empty table with both grippers at their home poses (base frame).
    pub fn new(base_xy: [f32; 2], base_yaw: f32, home: [[f32; 3]; 2]) -> Self {
        let mut pw = PhysicsWorld::new();
        pw.gravity = Vector::new(0.0, 0.0, -9.81);
        pw.integration_parameters.dt = CONTROL_DT / SUBSTEPS as f32;
        pw.integration_parameters.num_solver_iterations = 2;
        let table =
            pw.insert_body(RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -0.02)));
        pw.insert_collider(
            ColliderBuilder::cuboid(0.6, 0.6, 0.02).friction(0.8),
            Some(table),
        );
        let floor =
            pw.insert_body(RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -0.8)));
        pw.insert_collider(
            ColliderBuilder::cuboid(3.0, 3.0, 0.05).friction(0.8),
            Some(floor),
        );
        let base_pos = Vector::new(base_xy[0], base_xy[1], 0.0);
        let base_rot = Rotation::from_rotation_z(base_yaw);
        let mk = |pw: &mut PhysicsWorld, h: [f32; 3]| {
            let pos = base_pos + base_rot * Vector::new(h[0], h[1], h[2]);
            let body = pw.insert_body(
                RigidBodyBuilder::kinematic_position_based().pose(Pose::from_parts(pos, base_rot)),
            );
            pw.insert_collider(
                ColliderBuilder::cuboid(PALM_HALF[0], PALM_HALF[1], PALM_HALF[2])
                    .translation(Vector::new(0.0, 0.0, PALM_OFFSET_Z))
                    .friction(0.6),
                Some(body),
            );
            Gripper {
                pos,
                wrist: 0.0,
                grip: 0.0,
                held: None,
                rel: Pose::IDENTITY,
                body,
                vel: Vector::ZERO,
                open_streak: RELEASE_DEBOUNCE,
            }
        };
        let left = mk(&mut pw, home[0]);
        let right = mk(&mut pw, home[1]);
        World {
            pw,
            objs: Vec::new(),
            grippers: [left, right],
            base_pos,
            base_yaw,
            base_rot,
            lid: None,
            events: Vec::new(),
        }
    }

    /// Add a dynamic (or fixed) object with one collider; returns its index.
    pub fn add(
        &mut self,
        name: &'static str,
        body: RigidBodyBuilder,
        collider: ColliderBuilder,
        graspable: bool,
    ) -> usize {
        let body = self.pw.insert_body(body);
        let collider = self.pw.insert_collider(collider, Some(body));
        self.objs.push(Obj {
            name,
            body,
            collider,
            graspable,
        });
        self.objs.len() - 1
    }

    pub fn pose(&self, obj: usize) -> Pose {
        *self.pw.bodies[self.objs[obj].body].position()
    }
    pub fn pos(&self, obj: usize) -> Vector {
        self.pw.bodies[self.objs[obj].body].translation()
    }
    pub fn linvel(&self, obj: usize) -> Vector {
        self.pw.bodies[self.objs[obj].body].linvel()
    }
    /// World z component of the object's local z axis (1 = upright).
    pub fn up(&self, obj: usize) -> f32 {
        (self.pose(obj).rotation * Vector::Z).z
    }
    /// World bounding box, from the body's current pose (valid right after a teleport too).
    pub fn aabb(&self, obj: usize) -> Aabb {
        let c = &self.pw.colliders[self.objs[obj].collider];
        let rel = c.position_wrt_parent().copied().unwrap_or(Pose::IDENTITY);
        c.shape().compute_aabb(&(self.pose(obj) * rel))
    }
    /// Distance from a point to the object's surface (0 inside).
    pub fn dist_to(&self, obj: usize, p: Vector) -> f32 {
        let c = &self.pw.colliders[self.objs[obj].collider];
        c.shape().distance_to_point(c.position(), p, true)
    }
    pub fn held_by(&self, obj: usize) -> Option<usize> {
        (0..2).find(|&a| self.grippers[a].held == Some(obj))
    }
    pub fn is_free(&self, obj: usize) -> bool {
        self.held_by(obj).is_none()
    }
    /// Free and nearly at rest.
    pub fn resting(&self, obj: usize) -> bool {
        self.is_free(obj) && self.linvel(obj).length() < 0.05
    }
    /// Index of the object called `name`.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.objs.iter().position(|o| o.name == name)
    }
    /// Teleport an object (at rest) to a pose: for constructing test scenes.
    pub fn set_pose(&mut self, obj: usize, pose: Pose) {
        let b = &mut self.pw.bodies[self.objs[obj].body];
        b.set_position(pose, true);
        b.set_linvel(Vector::ZERO, true);
        b.set_angvel(Vector::ZERO, true);
    }
    /// Set the lid angle (not held): for constructing test scenes.
    pub fn set_lid(&mut self, theta: f32) {
        if let Some(lid) = self.lid.as_mut() {
            lid.theta = theta;
            lid.held_by = None;
            let pose = lid.pose_at(theta);
            let obj = lid.obj;
            self.pw.bodies[self.objs[obj].body].set_position(pose, true);
        }
    }
    /// Express a world point in the base frame.
    pub fn to_base(&self, p: Vector) -> Vector {
        self.base_rot.inverse() * (p - self.base_pos)
    }
    /// Express a world vector (velocity) in the base frame.
    pub fn vec_to_base(&self, v: Vector) -> Vector {
        self.base_rot.inverse() * v
    }
    pub fn gripper_rot(&self, arm: usize) -> Rotation {
        self.base_rot * Rotation::from_rotation_x(self.grippers[arm].wrist)
    }

    /// The fixed objects other than `obj` (a holder, a bin), as their convex parts (world poses):
    /// a compound counts part by part, so a roll that already touches the holder's post still
    /// lands on its base.
    fn fixed_parts(&self, obj: usize) -> Vec<(Pose, &dyn Shape)> {
        let mut parts = Vec::new();
        for (i, o) in self.objs.iter().enumerate() {
            if i == obj || !self.pw.bodies[o.body].is_fixed() {
                continue;
            }
            let c = &self.pw.colliders[o.collider];
            match c.shape().as_compound() {
                Some(compound) => parts.extend(
                    compound
                        .shapes()
                        .iter()
                        .map(|(pose, shape)| (*c.position() * *pose, &**shape as &dyn Shape)),
                ),
                None => parts.push((*c.position(), c.shape())),
            }
        }
        parts
    }

    /// The TCP height at which `arm`, moving down to `target` (world) with `obj` held, stops
    /// on fixed furniture: a held object is kinematic and would pass through fixed bodies,
    /// letting a policy push a paper roll through its holder's base, into states no expert
    /// visits. Parts the object already overlaps (pushed into sideways) do not stop it.
    fn lowest_free_height(&self, obj: usize, target: Vector, rot: Rotation, arm: usize) -> f32 {
        let g = &self.grippers[arm];
        if target.z >= g.pos.z {
            return target.z;
        }
        let held = self.pw.colliders[self.objs[obj].collider].shape();
        let at = |z: f32| Pose::from_parts(Vector::new(target.x, target.y, z), rot) * g.rel;
        let hits = |pose: &Pose, part: &(Pose, &dyn Shape)| {
            rapier3d::parry::query::intersection_test(pose, held, &part.0, part.1)
                .is_ok_and(|hit| hit.intersecting)
        };
        // parts it is pushed into: those it overlaps 1 mm above where it is (a part it rests on,
        // within the contact test's tolerance, still counts as below it)
        let start = at(g.pos.z + 0.001);
        let parts: Vec<_> = self
            .fixed_parts(obj)
            .into_iter()
            .filter(|part| !hits(&start, part))
            .collect();
        let blocked = |z: f32| {
            let pose = at(z);
            parts.iter().any(|part| hits(&pose, part))
        };
        // sweep down in 2.5 mm samples (no part is thinner), then bisect the first contact
        let samples = ((g.pos.z - target.z) / 0.0025).ceil().max(1.0) as usize;
        let mut free = g.pos.z;
        for k in 1..=samples {
            let z = g.pos.z + (target.z - g.pos.z) * k as f32 / samples as f32;
            if !blocked(z) {
                free = z;
                continue;
            }
            let mut hit = z;
            for _ in 0..10 {
                let mid = 0.5 * (hit + free);
                if blocked(mid) {
                    hit = mid;
                } else {
                    free = mid;
                }
            }
            return free;
        }
        target.z
    }

    /// The action that holds both grippers where they are (current TCP and wrist as targets,
    /// grips as they are).
    pub fn hold_action(&self) -> [f32; 10] {
        let mut a = [0.0f32; 10];
        for arm in 0..2 {
            let g = &self.grippers[arm];
            let p = self.to_base(g.pos);
            let close = if g.grip > 0.5 { 1.0 } else { -1.0 };
            a[arm * 5..arm * 5 + 5].copy_from_slice(&[p.x, p.y, p.z, g.wrist, close]);
        }
        a
    }

    /// Apply one control step: `action` has 10 entries, see the crate docs. Each TCP moves
    /// toward its position target by at most [`VMAX`] · dt per axis, the wrist toward its angle
    /// target by at most [`WRIST_RATE`] · dt; a non-finite target holds that coordinate.
    pub fn step(&mut self, action: &[f32]) {
        self.events.clear();
        let dt = CONTROL_DT;
        let mut from = [Pose::IDENTITY; 2];
        let mut to = [Pose::IDENTITY; 2];
        for arm in 0..2 {
            let a = &action[arm * 5..arm * 5 + 5];
            from[arm] = Pose::from_parts(self.grippers[arm].pos, self.gripper_rot(arm));
            let here = self.to_base(self.grippers[arm].pos);
            let here = [here.x, here.y, here.z];
            let mut b = [0.0f32; 3];
            for k in 0..3 {
                let target = if a[k].is_finite() {
                    a[k].clamp(WS_MIN[k], WS_MAX[k])
                } else {
                    here[k]
                };
                let max_step = VMAX * dt;
                b[k] = (here[k] + (target - here[k]).clamp(-max_step, max_step))
                    .clamp(WS_MIN[k], WS_MAX[k]);
            }
            let g = &mut self.grippers[arm];
            let wrist_target = if a[3].is_finite() {
                a[3].clamp(-WRIST_LIMIT, WRIST_LIMIT)
            } else {
                g.wrist
            };
            let max_turn = WRIST_RATE * dt;
            g.wrist += (wrist_target - g.wrist).clamp(-max_turn, max_turn);
            let mut new_pos = self.base_pos + self.base_rot * Vector::new(b[0], b[1], b[2]);
            let rot = self.gripper_rot(arm);
            // a held object may not be pushed into the table
            if let Some(obj) = self.grippers[arm].held
                && self.lid.as_ref().is_none_or(|l| l.obj != obj)
            {
                let pose = Pose::from_parts(new_pos, rot) * self.grippers[arm].rel;
                let c = &self.pw.colliders[self.objs[obj].collider];
                let aabb = c.shape().compute_aabb(&pose);
                if aabb.mins.z < 0.0 {
                    new_pos.z -= aabb.mins.z;
                }
                new_pos.z = self.lowest_free_height(obj, new_pos, rot, arm);
            }
            let g = &mut self.grippers[arm];
            g.vel = (new_pos - g.pos) / dt;
            g.pos = new_pos;
            to[arm] = Pose::from_parts(new_pos, rot);
            // grip: closing starts at once, opening only after RELEASE_DEBOUNCE consecutive
            // open commands, so a single chattering step never drops a held object
            let prev = g.grip;
            let close = a[4].is_finite() && a[4] > 0.0;
            if close {
                g.open_streak = 0;
                g.grip = (g.grip + GRIP_RATE).min(1.0);
            } else {
                g.open_streak = g.open_streak.saturating_add(1);
                if g.open_streak >= RELEASE_DEBOUNCE {
                    g.grip = (g.grip - GRIP_RATE).max(0.0);
                }
            }
            if prev < 1.0 && g.grip >= 1.0 && g.held.is_none() {
                let grasped = self.try_grasp(arm);
                self.events.push(GripEvent::Closed { arm, grasped });
            }
            if self.grippers[arm].held.is_some() && self.grippers[arm].grip < 0.5 {
                self.release(arm);
            }
        }
        for k in 1..=SUBSTEPS {
            let t = k as f32 / SUBSTEPS as f32;
            for arm in 0..2 {
                let p = from[arm].lerp(&to[arm], t);
                let g = &self.grippers[arm];
                let body = g.body;
                let held = g.held;
                let rel = g.rel;
                self.pw.bodies[body].set_next_kinematic_position(p);
                if let Some(obj) = held {
                    if self.lid.as_ref().is_some_and(|l| l.obj == obj) {
                        continue;
                    }
                    let b = self.objs[obj].body;
                    self.pw.bodies[b].set_next_kinematic_position(p * rel);
                }
            }
            self.update_lid(t, &from, &to);
            self.pw.step();
            self.park_runaways();
        }
    }

    /// A body the solver has launched out of the world (non-finite, beyond [`WORLD_LIMIT`], or
    /// faster than [`SPEED_LIMIT`]) is parked at rest under the table: the task sees it fallen
    /// (unrecoverable), and the physics never steps a body at absurd coordinates, which can make
    /// a broad phase allocate without bound.
    fn park_runaways(&mut self) {
        for o in &self.objs {
            let b = &mut self.pw.bodies[o.body];
            if !b.is_dynamic() {
                continue;
            }
            let p = b.translation();
            let speed = b.linvel().length();
            let out = !p.is_finite()
                || p.abs().max_element() > WORLD_LIMIT
                || !speed.is_finite()
                || speed > SPEED_LIMIT;
            if out {
                b.set_translation(Vector::new(0.0, 0.0, -1.0), true);
                b.set_linvel(Vector::ZERO, true);
                b.set_angvel(Vector::ZERO, true);
                b.set_gravity_scale(0.0, true);
            }
        }
    }

    fn update_lid(&mut self, t: f32, from: &[Pose; 2], to: &[Pose; 2]) {
        let Some(lid) = self.lid.as_mut() else {
            return;
        };
        let sub_dt = CONTROL_DT / SUBSTEPS as f32;
        match lid.held_by {
            Some(arm) => {
                let tcp = from[arm].lerp(&to[arm], t).translation;
                let local = lid.hinge.inverse_transform_point(tcp);
                let th = local.z.atan2(-local.x).clamp(0.0, Lid::OPEN_MAX);
                lid.theta = th;
            }
            None => {
                if lid.theta >= Lid::DETENT {
                    lid.theta = (lid.theta + Lid::FALL_RATE * sub_dt).min(Lid::OPEN_MAX);
                } else {
                    lid.theta = (lid.theta - Lid::FALL_RATE * sub_dt).max(0.0);
                }
            }
        }
        let pose = lid.pose_at(lid.theta);
        let body = self.objs[lid.obj].body;
        self.pw.bodies[body].set_next_kinematic_position(pose);
        // the handle slips out of the gripper when the TCP leaves it
        if let Some(arm) = lid.held_by {
            let tcp = to[arm].translation;
            if (tcp - lid.handle()).length() > 0.04 {
                lid.held_by = None;
                let obj = lid.obj;
                let g = &mut self.grippers[arm];
                g.held = None;
                self.events.push(GripEvent::Released { arm, obj, z: tcp.z });
            }
        }
    }

    fn try_grasp(&mut self, arm: usize) -> Option<usize> {
        let tcp = self.grippers[arm].pos;
        if let Some(lid) = self.lid.as_mut()
            && lid.held_by.is_none()
            && (lid.handle() - tcp).length() < 0.02
        {
            lid.held_by = Some(arm);
            self.grippers[arm].held = Some(lid.obj);
            return Some(lid.obj);
        }
        let mut best: Option<(usize, f32)> = None;
        for (i, o) in self.objs.iter().enumerate() {
            if !o.graspable {
                continue;
            }
            let d = self.dist_to(i, tcp);
            if d <= REACH && best.is_none_or(|(_, bd)| d < bd) {
                best = Some((i, d));
            }
        }
        let (obj, _) = best?;
        // handover: the other gripper lets go of its hold (its fingers stay closed)
        let other = 1 - arm;
        if self.grippers[other].held == Some(obj) {
            self.grippers[other].held = None;
        }
        let gpose = Pose::from_parts(tcp, self.gripper_rot(arm));
        let b = self.objs[obj].body;
        let body = &mut self.pw.bodies[b];
        let rel = gpose.inverse() * *body.position();
        body.set_body_type(RigidBodyType::KinematicPositionBased, true);
        body.set_linvel(Vector::ZERO, false);
        body.set_angvel(Vector::ZERO, false);
        let g = &mut self.grippers[arm];
        g.held = Some(obj);
        g.rel = rel;
        Some(obj)
    }

    fn release(&mut self, arm: usize) {
        let Some(obj) = self.grippers[arm].held.take() else {
            return;
        };
        let z = self.grippers[arm].pos.z;
        self.events.push(GripEvent::Released { arm, obj, z });
        if let Some(lid) = self.lid.as_mut()
            && lid.obj == obj
        {
            lid.held_by = None;
            return;
        }
        let vel = self.grippers[arm].vel;
        let b = self.objs[obj].body;
        let body = &mut self.pw.bodies[b];
        body.set_body_type(RigidBodyType::Dynamic, true);
        body.set_linvel(vel, true);
        body.set_angvel(Vector::ZERO, true);
    }
}

/// Helpers to build shapes.
pub fn cuboid(h: [f32; 3]) -> SharedShape {
    SharedShape::cuboid(h[0], h[1], h[2])
}

/// An open box (tray / bin / bowl): bottom plate plus four walls; `inner` half extents of the
/// cavity (x, y), wall height `wall_h`, thickness `t`. The body origin is at the bottom's underside.
pub fn open_box(inner: [f32; 2], wall_h: f32, t: f32) -> ColliderBuilder {
    let [ix, iy] = inner;
    let ht = t * 0.5;
    let hh = wall_h * 0.5;
    let parts = vec![
        (
            Pose::from_translation(Vector::new(0.0, 0.0, ht)),
            cuboid([ix + t, iy + t, ht]),
        ),
        (
            Pose::from_translation(Vector::new(ix + ht, 0.0, hh)),
            cuboid([ht, iy + t, hh]),
        ),
        (
            Pose::from_translation(Vector::new(-ix - ht, 0.0, hh)),
            cuboid([ht, iy + t, hh]),
        ),
        (
            Pose::from_translation(Vector::new(0.0, iy + ht, hh)),
            cuboid([ix, ht, hh]),
        ),
        (
            Pose::from_translation(Vector::new(0.0, -iy - ht, hh)),
            cuboid([ix, ht, hh]),
        ),
    ];
    ColliderBuilder::compound(parts)
}
