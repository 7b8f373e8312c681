//! Seams in rolled-out action sequences: a chunk cut from a rollout for training spans several
//! decisions (each executes `execute_steps` of a freshly sampled chunk), so its target is
//! stitched from independent samples. This measures how much the TCP targets jump where a new
//! decision takes over, against the steps inside one executed segment: the second difference
//! |a_{t+1} - 2 a_t + a_{t-1}| of each arm's TCP position target (mm, the larger arm), at a
//! seam (t or t + 1 the first step of a decision) and elsewhere, per task; the experts' (which decide every step) beside.
//!
//! ```sh
//! DATASET=data/dataset cargo run --release --example seam_diag
//! ```
use foresight_common::EpisodeSource;
use foresight_common::mcap_episode::read_episode_dir;

#[path = "support/mod.rs"]
mod support;
use support::env;

/// The TCP position targets of the two arms in the action vector (sim/src/lib.rs).
const ARMS: [[usize; 3]; 2] = [[0, 1, 2], [5, 6, 7]];

fn second_difference_mm(prev: &[f32], cur: &[f32], next: &[f32]) -> f32 {
    ARMS.iter()
        .map(|arm| {
            arm.iter()
                .map(|&i| {
                    let d = next[i] - 2.0 * cur[i] + prev[i];
                    d * d
                })
                .sum::<f32>()
                .sqrt()
        })
        .fold(0.0, f32::max)
        * 1000.0
}

fn summary(v: &mut [f32]) -> String {
    if v.is_empty() {
        return "-".into();
    }
    v.sort_by(f32::total_cmp);
    let mean = v.iter().sum::<f32>() / v.len() as f32;
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    format!(
        "mean {mean:.2} / p50 {:.2} / p90 {:.2} (n {})",
        q(0.5),
        q(0.9),
        v.len()
    )
}

fn main() -> anyhow::Result<()> {
    let dir: String = env("DATASET", "data/dataset".to_string());
    println!("| task | at a seam (mm) | inside a segment (mm) | experts (mm) |");
    println!("|---|---|---|---|");
    for task in foresight_sim::TASKS {
        let path = std::path::Path::new(&dir).join(task);
        if !path.exists() {
            continue;
        }
        let (mut seam, mut inside, mut expert) = (Vec::new(), Vec::new(), Vec::new());
        for e in read_episode_dir(&path)? {
            let decided: std::collections::HashSet<usize> =
                e.decisions.iter().map(|d| d.step as usize).collect();
            let is_expert = matches!(e.source, EpisodeSource::Expert);
            for t in 1..e.steps.len().saturating_sub(1) {
                let d = second_difference_mm(
                    &e.steps[t - 1].action,
                    &e.steps[t].action,
                    &e.steps[t + 1].action,
                );
                if is_expert {
                    expert.push(d);
                } else if decided.contains(&t) || decided.contains(&(t + 1)) {
                    seam.push(d);
                } else {
                    inside.push(d);
                }
            }
        }
        println!(
            "| {task} | {} | {} | {} |",
            summary(&mut seam),
            summary(&mut inside),
            summary(&mut expert)
        );
    }
    Ok(())
}
