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

/// z of a two-sided 95 % normal interval.
pub const Z95: f64 = 1.959_963_984_540_054;

/// The Wilson score interval of a binomial proportion, `successes` of `trials`, at normal
/// quantile `z` (use [`Z95`]): centre (p + z^2 / 2n) / (1 + z^2 / n), half-width
/// z sqrt(p (1 - p) / n + z^2 / 4n^2) / (1 + z^2 / n). Unlike the normal (Wald) interval it
/// stays inside [0, 1] and is not empty at 0 or n successes. `(0, 1)` for no trials.
pub fn wilson_interval(successes: usize, trials: usize, z: f64) -> (f64, f64) {
    if trials == 0 {
        return (0.0, 1.0);
    }
    let n = trials as f64;
    let p = successes.min(trials) as f64 / n;
    let z2 = z * z;
    let denom = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / denom;
    // Exact bounds at the edges (rounding leaves ~1e-17 otherwise).
    let lo = if successes == 0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if successes >= trials {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    (lo, hi)
}

/// A success count over trials with its 95 % Wilson interval.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Proportion {
    pub successes: usize,
    pub trials: usize,
    /// successes / trials (0 for no trials).
    pub rate: f64,
    /// The 95 % Wilson score interval of `rate`.
    pub lo: f64,
    pub hi: f64,
}

impl Proportion {
    pub fn new(successes: usize, trials: usize) -> Self {
        let (lo, hi) = wilson_interval(successes, trials, Z95);
        Proportion {
            successes,
            trials,
            rate: successes as f64 / trials.max(1) as f64,
            lo,
            hi,
        }
    }

    /// A rate measured on `trials` trials, as a count (rounded).
    pub fn from_rate(rate: f64, trials: usize) -> Self {
        Proportion::new((rate * trials as f64).round().max(0.0) as usize, trials)
    }

    /// `"40.0% [27.6, 53.8]"`: the rate and its interval in percent.
    pub fn percent(&self, digits: usize) -> String {
        format!(
            "{:.digits$}% [{:.1}, {:.1}]",
            self.rate * 100.0,
            self.lo * 100.0,
            self.hi * 100.0
        )
    }
}

impl TaskResult {
    /// The success rate as a count over the trials, with its 95 % Wilson interval.
    pub fn success(&self) -> Proportion {
        Proportion::from_rate(self.success_rate, self.trials)
    }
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
    let trials = Trials {
        per_task: trials,
        seed_base: EVAL_SEED_BASE,
        kind: "eval",
    };
    let per_task = roll_out(policy, tasks, trials, settings, threads, make_env, progress)?;
    Ok(tasks
        .iter()
        .zip(per_task)
        .map(|(task, eps)| score(task, &eps))
        .collect())
}

/// Which episodes [`roll_out`] runs: trial `i` of each task on seed `seed_base + i`, with the
/// id `<kind>-<task>-<i>`.
#[derive(Debug, Clone, Copy)]
pub struct Trials<'a> {
    pub per_task: usize,
    pub seed_base: u64,
    pub kind: &'a str,
}

/// The episodes of [`evaluate`], per task in trial order (the same seeds give the same
/// episodes: the sampling noise is seeded by the trial too).
pub fn roll_out<E: Environment, P: ChunkPolicy + Clone + Send + Sync>(
    policy: &P,
    tasks: &[String],
    trials: Trials,
    settings: RolloutSettings,
    threads: usize,
    make_env: &(dyn Fn() -> E + Sync),
    progress: &(dyn Fn(usize, usize) + Sync),
) -> anyhow::Result<Vec<Vec<Episode>>> {
    let jobs: Vec<(usize, usize)> = (0..tasks.len())
        .flat_map(|t| (0..trials.per_task).map(move |i| (t, i)))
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
                        let seed = trials.seed_base + i as u64;
                        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (t as u64) << 32);
                        let ep = run_episode_with(
                            &mut env,
                            &mut source,
                            &tasks[t],
                            seed,
                            format!("{}-{}-{i}", trials.kind, tasks[t]),
                            trials.kind,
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
    let mut per_task: Vec<Vec<(usize, Episode)>> = vec![Vec::new(); tasks.len()];
    for r in results {
        for (t, i, ep) in r? {
            per_task[t].push((i, ep));
        }
    }
    Ok(per_task
        .into_iter()
        .map(|mut eps| {
            eps.sort_by_key(|(i, _)| *i);
            eps.into_iter().map(|(_, e)| e).collect()
        })
        .collect())
}

/// A markdown table of results, with the mean over tasks. The SR interval is the 95 % Wilson
/// score interval over the task's trials (on the average row, over every trial of every task).
pub fn markdown(results: &[TaskResult]) -> String {
    let mut s = String::from(
        "| task | trials | success rate | SR 95% CI (Wilson) | stage score | stage completion |\n\
         |---|---|---|---|---|---|\n",
    );
    for r in results {
        let stages: Vec<String> = r
            .stage_completion
            .iter()
            .map(|c| format!("{:.0}%", c * 100.0))
            .collect();
        let p = r.success();
        s += &format!(
            "| {} | {} | {:.1}% | [{:.1}, {:.1}] | {:.3} | {} |\n",
            r.task,
            r.trials,
            r.success_rate * 100.0,
            p.lo * 100.0,
            p.hi * 100.0,
            r.stage_score,
            stages.join(" / ")
        );
    }
    let n = results.len().max(1) as f64;
    let pooled = pooled_success(results);
    s += &format!(
        "| **average** | {} | {:.1}% | [{:.1}, {:.1}] | {:.3} | |\n",
        pooled.trials,
        results.iter().map(|r| r.success_rate).sum::<f64>() / n * 100.0,
        pooled.lo * 100.0,
        pooled.hi * 100.0,
        results.iter().map(|r| r.stage_score).sum::<f64>() / n
    );
    s
}

/// Successes over every trial of every result, with its 95 % Wilson interval (with equal
/// trials per task its rate is the mean SR over tasks).
pub fn pooled_success(results: &[TaskResult]) -> Proportion {
    let (k, n) = results.iter().fold((0, 0), |(k, n), r| {
        let p = r.success();
        (k + p.successes, n + p.trials)
    });
    Proportion::new(k, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 5e-5
    }

    #[test]
    fn wilson_known_values() {
        // 0/50: [0, z^2 / (n + z^2)] = [0, 0.0714].
        let (lo, hi) = wilson_interval(0, 50, Z95);
        assert_eq!(lo, 0.0);
        assert!(close(hi, 0.071_35), "{hi}");
        // 25/50: symmetric about 0.5, [0.3664, 0.6336].
        let (lo, hi) = wilson_interval(25, 50, Z95);
        assert!(close(lo, 0.366_45) && close(hi, 0.633_55), "{lo} {hi}");
        // 50/50: the mirror of 0/50.
        let (lo, hi) = wilson_interval(50, 50, Z95);
        assert!(close(lo, 0.928_65) && hi == 1.0, "{lo} {hi}");
        // 10/100: [0.0552, 0.1744] (the textbook case).
        let (lo, hi) = wilson_interval(10, 100, Z95);
        assert!(close(lo, 0.055_23) && close(hi, 0.174_36), "{lo} {hi}");
        assert_eq!(wilson_interval(0, 0, Z95), (0.0, 1.0));
        // More trials, a narrower interval.
        let (a, b) = wilson_interval(5, 10, Z95);
        let (c, d) = wilson_interval(50, 100, Z95);
        assert!(d - c < b - a);
    }

    #[test]
    fn proportions_of_results_and_the_markdown_column() {
        let r = TaskResult {
            task: "t".into(),
            trials: 50,
            success_rate: 0.5,
            stage_score: 0.6,
            stage_completion: vec![1.0, 0.5],
        };
        let p = r.success();
        assert_eq!((p.successes, p.trials), (25, 50));
        assert_eq!(p.percent(1), "50.0% [36.6, 63.4]");
        let zero = TaskResult {
            success_rate: 0.0,
            ..r.clone()
        };
        let pooled = pooled_success(&[r.clone(), zero]);
        assert_eq!((pooled.successes, pooled.trials), (25, 100));
        let md = markdown(&[r]);
        assert!(
            md.contains("| t | 50 | 50.0% | [36.6, 63.4] | 0.600 | 100% / 50% |"),
            "{md}"
        );
    }
}
