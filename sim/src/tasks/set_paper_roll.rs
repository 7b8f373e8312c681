//! set_paper_roll: pick up a paper roll, hand it to the other gripper, set it over the holder's post.

use super::*;

/// The registry's entry.
pub const INFO: TaskInfo = TaskInfo {
    name: "set_paper_roll",
    instruction: "pick up the paper roll with the right gripper, hand it over to the left gripper, and put it onto the holder",
    stage_names: &["grasp_roll", "handover", "place_on_holder"],
    max_steps: 350,
    build: |w, rng| Box::new(SetPaperRoll::build(w, rng)),
};

/// Inner half-width of the roll. Suite v5 calibration: 45 mm (v1-v4: 30 mm), a 38 mm clearance
/// around the post instead of 23 mm (docs/results.md, "Suite changelog").
const ROLL_IN: f32 = 0.045;
const ROLL_T: f32 = 0.008;
const ROLL_HH: f32 = 0.045;
/// Half-width of the holder's post. Suite v11: 32 mm (v8-v10: 26 mm; v1-v7: 7 mm), so the roll
/// clears it by 13 mm instead of 19: on v10 BC set the roll on 80 % of trials over three draws of
/// base and data, above calibration rule 1's 70 %; at 32 mm the v10 base does on 65 % (77.5 % at
/// 26 mm) and the expert on 200 of 200 seeds, at 33 mm on 192 (docs/results.md, "What v11 is").
const POST_H: f32 = 0.032;
const POST_TOP: f32 = 0.13;
/// The roll is released within this distance (m) of its seat, horizontally and vertically:
/// inside the clearance around the post (13 mm since v11, 19 mm in v8-v10), twice the
/// policy's measured closed-loop offset.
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
        // Suite v7: the holder within 6 x 6 cm and +-0.25 rad (v1-v6: 18 x 15 cm, +-0.5 rad);
        // the v6 base let the roll go 96-125 mm (p25-p75) from its seat (docs/results.md,
        // "What v7 is").
        let hx = u(rng, 0.02, 0.08);
        let hy = u(rng, 0.195, 0.255);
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
            RigidBodyBuilder::fixed().pose(yaw_pose(hx, hy, 0.0, u(rng, -0.25, 0.25))),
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
    fn info(&self) -> &'static TaskInfo {
        &INFO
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

/// Where the right gripper holds the paper roll up for the handover (world).
fn handover_point(w: &World) -> Vector {
    w.base_pos + w.base_rot * Vector::new(0.5, 0.0, 0.2)
}
