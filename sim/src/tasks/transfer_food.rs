//! transfer_food: peanuts into a small bowl, the small bowl poured into the large one, then the bread.

use super::*;

/// The registry's entry.
pub const INFO: TaskInfo = TaskInfo {
    name: "transfer_food",
    instruction: "put the two peanuts into the small bowl with the right gripper, pour the small bowl into the large bowl, then put the bread into the large bowl with the left gripper",
    stage_names: &[
        "peanuts_in_small_bowl",
        "pour_into_large_bowl",
        "bread_in_large_bowl",
    ],
    max_steps: 700,
    build: |w, rng| Box::new(TransferFood::build(w, rng)),
};

const SB_IN: [f32; 2] = [0.045, 0.045];
const SB_WALL: f32 = 0.035;
/// Inner half-widths of the large bowl. Suite v6 calibration: 60 mm (v1-v5: 85 mm), about five
/// times the residual base's release errors of 7-12 mm (docs/results.md, "What v6 is").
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
    fn info(&self) -> &'static TaskInfo {
        &INFO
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

/// Drop points (radius, height) of the peanuts in the small bowl and the bread in the large bowl.
const PEANUT_DROP: (f32, f32) = (0.015, 0.045);
const BREAD_DROP: (f32, f32) = (0.035, 0.07);
