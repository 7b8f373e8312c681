//! Evaluation: fixed seeds per task, best-of-K rollouts in parallel environments, the paper's
//! per-stage 0 / 0.5 / 1 scoring (normalized stage score) and success rate.

use crate::rollout::{RolloutSettings, run_episode_with};
use foresight_common::{Environment, Episode};
use foresight_policy::ChunkPolicy;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Seeds of evaluation trials start here, apart from the dataset's and the actors'.
pub const EVAL_SEED_BASE: u64 = 7_000_000;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskResult {
    pub task: String,
    pub trials: usize,
    /// Fraction of trials with every stage completed.
    pub success_rate: f64,
    /// Mean normalized stage score (mean of per-stage 0 / 0.5 / 1 points).
    pub stage_score: f64,
    /// Per stage, the fraction of trials that completed it.
    pub stage_completion: Vec<f64>,
}

/// Scores finished episodes of one task.
pub fn score(task: &str, episodes: &[Episode]) -> TaskResult {
    let n = episodes.len().max(1) as f64;
    let stages = episodes.first().map_or(0, |e| e.num_stages as usize);
    let mut completion = vec![0.0; stages];
    for e in episodes {
        for (i, p) in e.stage_points().iter().enumerate() {
            if *p >= 1.0 && i < stages {
                completion[i] += 1.0 / n;
            }
        }
    }
    TaskResult {
        task: task.to_string(),
        trials: episodes.len(),
        success_rate: episodes.iter().filter(|e| e.is_success()).count() as f64 / n,
        stage_score: episodes.iter().map(|e| e.stage_score() as f64).sum::<f64>() / n,
        stage_completion: completion,
    }
}

/// Runs `trials` episodes of each task with `policy` (ForesightFlow, IDQL or FQL), over
/// `threads` environments made by `make_env`. `progress(done, total)` is called after every
/// episode.
pub fn evaluate<E: Environment, P: ChunkPolicy + Clone + Send + Sync>(
    policy: &P,
    tasks: &[String],
    trials: usize,
    settings: RolloutSettings,
    threads: usize,
    make_env: &(dyn Fn() -> E + Sync),
    progress: &(dyn Fn(usize, usize) + Sync),
) -> anyhow::Result<Vec<TaskResult>> {
    let jobs: Vec<(usize, usize)> = (0..tasks.len())
        .flat_map(|t| (0..trials).map(move |i| (t, i)))
        .collect();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let policy = Arc::new(policy.clone());
    let results: Vec<anyhow::Result<Vec<(usize, usize, Episode)>>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads.max(1))
            .map(|_| {
                s.spawn(|| {
                    let mut env = make_env();
                    let mut out = Vec::new();
                    let mut source =
                        || -> anyhow::Result<(Arc<P>, u64)> { Ok((policy.clone(), 0)) };
                    loop {
                        let j = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&(t, i)) = jobs.get(j) else { break };
                        let seed = EVAL_SEED_BASE + i as u64;
                        // The sampling noise is seeded by the trial too: a rerun is identical.
                        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (t as u64) << 32);
                        let ep = run_episode_with(
                            &mut env,
                            &mut source,
                            &tasks[t],
                            seed,
                            format!("eval-{}-{i}", tasks[t]),
                            "eval",
                            settings,
                            &mut rng,
                            &mut |_, _| {},
                        )?;
                        out.push((t, i, ep));
                        progress(done.fetch_add(1, Ordering::Relaxed) + 1, jobs.len());
                    }
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("evaluation thread panicked"))
            .collect()
    });
    let mut per_task: Vec<Vec<Episode>> = vec![Vec::new(); tasks.len()];
    for r in results {
        for (t, _, ep) in r? {
            per_task[t].push(ep);
        }
    }
    Ok(tasks
        .iter()
        .zip(per_task)
        .map(|(task, eps)| score(task, &eps))
        .collect())
}

/// A markdown table of results, with the mean over tasks.
pub fn markdown(results: &[TaskResult]) -> String {
    let mut s = String::from(
        "| task | trials | success rate | stage score | stage completion |\n|---|---|---|---|---|\n",
    );
    for r in results {
        let stages: Vec<String> = r
            .stage_completion
            .iter()
            .map(|c| format!("{:.0}%", c * 100.0))
            .collect();
        s += &format!(
            "| {} | {} | {:.1}% | {:.3} | {} |\n",
            r.task,
            r.trials,
            r.success_rate * 100.0,
            r.stage_score,
            stages.join(" / ")
        );
    }
    let n = results.len().max(1) as f64;
    s += &format!(
        "| **average** | | {:.1}% | {:.3} | |\n",
        results.iter().map(|r| r.success_rate).sum::<f64>() / n * 100.0,
        results.iter().map(|r| r.stage_score).sum::<f64>() / n
    );
    s
}
