//! Where do a checkpoint's own rollouts stall? For each rollout of TASK: when each stage was
//! completed, and where it ended: the frontier stage (the first not done), which gripper held
//! what, the active object's offset from its destination, and the task's slot scalars. The
//! last lines count, over all rollouts, the frontier they ended at: the stage a calibration
//! (or a fix) has to look at.
//!
//! ```sh
//! CHECKPOINT=reports/NAME/checkpoints/bc TASK=wipe_whiteboard cargo run --release --example stall_diag
//! ```
//! Variables (defaults): CHECKPOINT (data/base-v12), TASK (wipe_whiteboard), ROLLOUTS (20, seeds
//! 900,000+), K (1), EXEC (4: executed steps of a chunk), TRACE (0: also print the state every
//! TRACE steps).
use foresight_common::StageEventKind;
use rand::SeedableRng;

#[path = "support/mod.rs"]
mod support;
use support::{env, load_flow_policy, rollout};

/// Observation indices (docs/episode-format.md, "Observation").
const HELD: [usize; 2] = [5, 11];
const SLOTS: usize = 17;
const DEST_REL: usize = 123;
const DONE: usize = 126;

fn main() -> anyhow::Result<()> {
    let dir: String = env("CHECKPOINT", "data/base-v12".to_string());
    let task: String = env("TASK", "wipe_whiteboard".to_string());
    let rollouts: u64 = env("ROLLOUTS", 20);
    let k: usize = env("K", 1);
    let exec: usize = env("EXEC", 4);
    let trace: usize = env("TRACE", 0);
    let policy = load_flow_policy(&dir, "stall-diag")?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let mut ended_at: Vec<usize> = Vec::new();
    let mut successes = 0;
    for seed in 900_000..900_000 + rollouts {
        let ep = rollout(&policy, &task, seed, k, exec, "stall-diag", &mut rng)?;
        let stages = ep.num_stages as usize;
        let completed: Vec<String> = (0..stages)
            .map(|s| {
                ep.stage_events
                    .iter()
                    .filter(|e| e.kind == StageEventKind::Completed && e.stage as usize == s)
                    .map(|e| e.step.to_string())
                    .next()
                    .unwrap_or_else(|| "-".into())
            })
            .collect();
        let describe = |o: &[f32]| -> String {
            let frontier = frontier(o, stages);
            let held: String = (0..2)
                .map(|a| if o[HELD[a]] > 0.5 { 'H' } else { '.' })
                .collect();
            let scalars: Vec<String> = (0..foresight_sim::MAX_SLOTS)
                .map(|s| o[SLOTS + s * 4 + 3])
                .map(|v| format!("{v:.2}"))
                .collect();
            format!(
                "frontier {frontier} held {held} active->dest ({:.0}, {:.0}, {:.0}) mm scalars [{}]",
                o[DEST_REL] * 1000.0,
                o[DEST_REL + 1] * 1000.0,
                o[DEST_REL + 2] * 1000.0,
                scalars.join(" ")
            )
        };
        let last = &ep.steps.last().expect("an episode has steps").obs;
        ended_at.push(frontier(last, stages));
        successes += ep.is_success() as usize;
        println!(
            "rollout {seed}: {} steps, success {}, stages completed at [{}]; end: {}",
            ep.len(),
            ep.is_success(),
            completed.join(", "),
            describe(last)
        );
        if trace > 0 {
            for (t, s) in ep.steps.iter().enumerate().step_by(trace) {
                println!("  t{t:>3} {}", describe(&s.obs));
            }
        }
    }
    println!("{successes}/{rollouts} succeeded; rollouts by the frontier they ended at:");
    for f in 0..=ended_at.iter().copied().max().unwrap_or(0) {
        let n = ended_at.iter().filter(|&&x| x == f).count();
        println!("  frontier {f}: {n}");
    }
    Ok(())
}

/// The first stage not yet done in the observation's done flags (`stages` when all are).
fn frontier(obs: &[f32], stages: usize) -> usize {
    (0..stages).find(|&s| obs[DONE + s] < 0.5).unwrap_or(stages)
}
