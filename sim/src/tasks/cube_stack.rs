//! cube_stack: three cubes stacked on a plate, each by the arm on its side.

use super::*;

/// The registry's entry.
pub const INFO: TaskInfo = TaskInfo {
    name: "cube_stack",
    instruction: "stack the red cube on the plate, then the orange cube on the red one, then the purple cube on the orange one, using the arm on each cube's side",
    stage_names: &["red_on_plate", "orange_on_red", "purple_on_orange"],
    max_steps: 450,
    build: |w, rng| Box::new(CubeStack::build(w, rng)),
};

/// Half the cube's edge. Suite v6 calibration: 20 mm (v5: 25 mm, v1-v4: 20 mm), about twice the
/// residual base's p75 release error of 10 mm on the third cube (docs/results.md, "What v6 is").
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
    fn info(&self) -> &'static TaskInfo {
        &INFO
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
