//! When does a checkpoint let go? Around each held-out expert demonstration's last release, the
//! grip commands the policy plans on the expert's own states (zero noise; one character a chunk
//! step, `+` close, `-` open) beside the expert's, and how many of 16 noisy samples open within
//! the executed steps: whether the policy learned the moment to release, apart from whether
//! its own rollouts reach that state.
//!
//! ```sh
//! CHECKPOINT=data/base-v12 TASK=set_paper_roll cargo run --release --example grip_diag
//! ```
//! Variables (defaults): CHECKPOINT (data/base-v12), TASK (set_paper_roll), EPISODES (4 held-out
//! expert seeds 500,000+), EXEC (8: the executed steps of a chunk), ROLLOUTS (0: then also the
//! policy's own rollouts, K = 1, seeds 900,000+, the same plans on their states while the arm
//! holds within ZMAX (0.08 m) of the destination's height).
use rand::SeedableRng;

#[path = "support/mod.rs"]
mod support;
use support::{env, load_flow_policy, rollout};

fn main() -> anyhow::Result<()> {
    let dir: String = env("CHECKPOINT", "data/base-v12".to_string());
    let task: String = env("TASK", "set_paper_roll".to_string());
    let episodes: u64 = env("EPISODES", 4);
    let exec: usize = env("EXEC", 8);
    let zmax: f32 = env("ZMAX", 0.08);
    let policy = load_flow_policy(&dir, "grip-diag")?;
    let task_idx = foresight_sim::task_index(&task)
        .ok_or_else(|| anyhow::anyhow!("TASK={task}: not a task of the suite"))?;
    let da = foresight_sim::ACTION_DIM;
    let h = policy.config.horizon;
    let zero = vec![0.0; policy.endpoint_len()];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let signs = |c: &[f32], arm: usize| -> String {
        (0..h).map(|k| grip_char(c[k * da + arm * 5 + 4])).collect()
    };
    for seed in 500_000..500_000 + episodes {
        let ep = foresight_sim::expert_episode(&task, seed);
        // the last close -> open switch of an arm that held something
        let Some((r, arm)) = (1..ep.steps.len()).rev().find_map(|t| {
            let (a, b) = (&ep.steps[t - 1], &ep.steps[t]);
            (0..2)
                .find(|&arm| {
                    a.action[arm * 5 + 4] > 0.0
                        && b.action[arm * 5 + 4] <= 0.0
                        && a.obs[arm * 6 + 5] > 0.5
                })
                .map(|arm| (t, arm))
        }) else {
            println!("seed {seed}: no release");
            continue;
        };
        println!(
            "seed {seed}: arm {arm} releases at step {r} of {}",
            ep.len()
        );
        for t in (r.saturating_sub(16)..=r + 2).step_by(2) {
            if t + h > ep.steps.len() {
                break;
            }
            let obs = &ep.steps[t].obs;
            let d = policy.decide_with_noise(obs, task_idx, &zero)?;
            let expert: Vec<f32> = (0..h)
                .flat_map(|k| ep.steps[t + k].action.iter().copied())
                .collect();
            let mut opens = 0;
            for _ in 0..16 {
                let noise = policy.draw_noise(&mut rng, 1);
                let d = policy.decide_with_noise(obs, task_idx, &noise)?;
                let n_open = (0..exec)
                    .filter(|&k| d.chunk[k * da + arm * 5 + 4] <= 0.0)
                    .count();
                opens += (n_open >= 2) as usize;
            }
            println!(
                "  t{t:>3} (r{:+3}) plan {} expert {} noisy-open {opens:>2}/16 active->dest ({:.0}, {:.0}, {:.0}) mm",
                t as i64 - r as i64,
                signs(&d.chunk, arm),
                signs(&expert, arm),
                obs[123] * 1000.0,
                obs[124] * 1000.0,
                obs[125] * 1000.0
            );
        }
    }
    let rollouts: u64 = env("ROLLOUTS", 0);
    for seed in 900_000..900_000 + rollouts {
        let ep = rollout(&policy, &task, seed, 1, exec, "grip-diag", &mut rng)?;
        println!(
            "rollout {seed}: {} steps, success {}",
            ep.len(),
            ep.is_success()
        );
        for (t, s) in ep.steps.iter().enumerate() {
            let o = &s.obs;
            let Some(arm) = (0..2).find(|&a| o[a * 6 + 5] > 0.5) else {
                continue;
            };
            if o[125].abs() > zmax || t % 2 == 1 {
                continue;
            }
            let d = policy.decide_with_noise(o, task_idx, &zero)?;
            let raw: Vec<String> = (0..h)
                .step_by(2)
                .map(|k| format!("{:.1}", d.chunk[k * da + arm * 5 + 4]))
                .collect();
            println!(
                "  t{t:>3} arm {arm} plan {} raw [{}] executed {} active->dest ({:.0}, {:.0}, {:.0}) mm",
                signs(&d.chunk, arm),
                raw.join(" "),
                grip_char(s.action[arm * 5 + 4]),
                o[123] * 1000.0,
                o[124] * 1000.0,
                o[125] * 1000.0
            );
        }
    }
    Ok(())
}

/// A grip command as the simulator reads it: `+` closes (> 0), `-` opens.
fn grip_char(command: f32) -> char {
    if command > 0.0 { '+' } else { '-' }
}
