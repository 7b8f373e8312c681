//! pick_trash: open the bin's hinged lid, drop two paper balls in, close the lid.

use super::*;

/// The registry's entry.
pub const INFO: TaskInfo = TaskInfo {
    name: "pick_trash",
    instruction: "open the trash bin lid with the left gripper, put both paper balls into the bin with the right gripper, then close the lid",
    stage_names: &["open_lid", "balls_in_bin", "close_lid"],
    max_steps: 500,
    build: |w, rng| Box::new(PickTrash::build(w, rng)),
};

/// Inner half-widths of the trash bin. Suite v12 calibration: 30 mm, a ball centre within 8 mm
/// of the bin's (v10-v11: 32 mm, v8-v9: 35 mm, v7: 40 mm, v6: 50 mm, v1-v5: 70 mm): BC
/// fine-tuned on v11's data completed pick_trash in 70.4 % over three draws, above rule 1's 70 %;
/// the v11 base completes it in 57.5 % of 40 rollouts at 30 mm (72 % at 32), the expert in 40
/// of 40 (docs/results.md, "What v12 is").
const BIN_IN: [f32; 2] = [0.030, 0.030];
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
    fn info(&self) -> &'static TaskInfo {
        &INFO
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

/// Drop point (radius, height) of the balls in the bin.
const BALL_DROP: (f32, f32) = (0.025, BIN_WALL + 0.05);
