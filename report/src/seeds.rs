//! Several training seeds per method (issue 12): each seed trains the method from its own
//! init and sampling seed on the same data, and every seed is evaluated on the same fixed trial
//! seeds. Here the per-seed results are pooled: SR as the mean over seeds with a 95 % Wilson
//! interval, binomial over all trials x seeds; the stage score as the mean over seeds with its
//! spread.

use foresight_actor::eval::{Proportion, TaskResult};
use serde::{Deserialize, Serialize};

/// The seed of training run `index`: the configured seed for run 0 (so a one-seed run trains
/// exactly as before), then consecutive seeds.
pub fn training_seed(base: u64, index: usize) -> u64 {
    base.wrapping_add(index as u64)
}

/// Mean and spread of one number over the training seeds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub mean: f64,
    /// Sample standard deviation over the seeds (n - 1 in the denominator; 0 for one seed).
    pub sd: f64,
    pub min: f64,
    pub max: f64,
    /// The value of each seed, in seed order.
    pub per_seed: Vec<f64>,
}

impl Spread {
    pub fn of(values: &[f64]) -> Spread {
        let n = values.len();
        if n == 0 {
            return Spread::default();
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let sd = if n < 2 {
            0.0
        } else {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        };
        Spread {
            mean,
            sd,
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            per_seed: values.to_vec(),
        }
    }

    /// `"0.412 ± 0.031"` (mean ± sd over seeds).
    pub fn pm(&self, digits: usize) -> String {
        format!("{:.digits$} ± {:.digits$}", self.mean, self.sd)
    }
}

/// One task of one method and K over the training seeds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SeedTask {
    pub task: String,
    pub seeds: usize,
    pub trials_per_seed: usize,
    /// Successes over all trials x seeds with the 95 % Wilson interval; with the same trials per
    /// seed its rate is the mean SR over seeds.
    pub success: Proportion,
    /// SR of each seed.
    pub success_per_seed: Spread,
    /// Normalized stage score over seeds.
    pub score: Spread,
    /// Per stage, the trials (all seeds) that completed it, with the Wilson interval.
    pub stage_completion: Vec<Proportion>,
}

/// The average over tasks of one method and K, over the training seeds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SeedAverage {
    /// Successes over every trial of every task and seed, with the 95 % Wilson interval; with
    /// the same trials per task its rate is the mean SR over tasks and seeds.
    pub success: Proportion,
    /// Each seed's SR averaged over tasks.
    pub success_per_seed: Spread,
    /// Each seed's stage score averaged over tasks.
    pub score: Spread,
}

/// The per-seed results (each over the same tasks) pooled: one [`TaskResult`] per task over
/// all trials x seeds (the shape every table and figure reads), its [`SeedTask`] and the
/// [`SeedAverage`] over tasks.
pub fn pool(
    per_seed: &[Vec<TaskResult>],
) -> anyhow::Result<(Vec<TaskResult>, Vec<SeedTask>, SeedAverage)> {
    anyhow::ensure!(!per_seed.is_empty(), "no seeds to pool");
    let tasks: Vec<&str> = per_seed[0].iter().map(|r| r.task.as_str()).collect();
    for (s, rs) in per_seed.iter().enumerate() {
        let these: Vec<&str> = rs.iter().map(|r| r.task.as_str()).collect();
        anyhow::ensure!(
            these == tasks,
            "seed {s} was evaluated on {these:?}, seed 0 on {tasks:?}"
        );
    }
    let seeds = per_seed.len();
    let mut pooled = Vec::new();
    let mut summaries = Vec::new();
    for (t, task) in tasks.iter().enumerate() {
        let runs: Vec<&TaskResult> = per_seed.iter().map(|rs| &rs[t]).collect();
        let trials: usize = runs.iter().map(|r| r.trials).sum();
        let successes: usize = runs.iter().map(|r| r.success().successes).sum();
        let success = Proportion::new(successes, trials);
        let stages = runs
            .iter()
            .map(|r| r.stage_completion.len())
            .max()
            .unwrap_or(0);
        let stage_completion: Vec<Proportion> = (0..stages)
            .map(|i| {
                let done: usize = runs
                    .iter()
                    .map(|r| {
                        let c = r.stage_completion.get(i).copied().unwrap_or(0.0);
                        Proportion::from_rate(c, r.trials).successes
                    })
                    .sum();
                Proportion::new(done, trials)
            })
            .collect();
        let score = Spread::of(&runs.iter().map(|r| r.stage_score).collect::<Vec<_>>());
        // The trial-weighted mean score (the plain mean when every seed ran the same trials).
        let pooled_score = runs
            .iter()
            .map(|r| r.stage_score * r.trials as f64)
            .sum::<f64>()
            / trials.max(1) as f64;
        pooled.push(TaskResult {
            task: task.to_string(),
            trials,
            success_rate: success.rate,
            stage_score: pooled_score,
            stage_completion: stage_completion.iter().map(|p| p.rate).collect(),
        });
        summaries.push(SeedTask {
            task: task.to_string(),
            seeds,
            trials_per_seed: runs[0].trials,
            success,
            success_per_seed: Spread::of(&runs.iter().map(|r| r.success_rate).collect::<Vec<_>>()),
            score,
            stage_completion,
        });
    }
    let n_tasks = tasks.len().max(1) as f64;
    let average = SeedAverage {
        success: foresight_actor::eval::pooled_success(&pooled),
        success_per_seed: Spread::of(
            &per_seed
                .iter()
                .map(|rs| rs.iter().map(|r| r.success_rate).sum::<f64>() / n_tasks)
                .collect::<Vec<_>>(),
        ),
        score: Spread::of(
            &per_seed
                .iter()
                .map(|rs| rs.iter().map(|r| r.stage_score).sum::<f64>() / n_tasks)
                .collect::<Vec<_>>(),
        ),
    };
    Ok((pooled, summaries, average))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(task: &str, trials: usize, sr: f64, score: f64, stages: &[f64]) -> TaskResult {
        TaskResult {
            task: task.into(),
            trials,
            success_rate: sr,
            stage_score: score,
            stage_completion: stages.to_vec(),
        }
    }

    #[test]
    fn pools_trials_over_seeds() {
        let seeds = vec![
            vec![
                result("a", 10, 0.2, 0.5, &[1.0, 0.2]),
                result("b", 10, 0.0, 0.1, &[0.3, 0.0]),
            ],
            vec![
                result("a", 10, 0.4, 0.7, &[0.9, 0.4]),
                result("b", 10, 0.1, 0.3, &[0.5, 0.1]),
            ],
        ];
        let (pooled, tasks, avg) = pool(&seeds).unwrap();
        assert_eq!(pooled[0].trials, 20);
        assert!((pooled[0].success_rate - 0.3).abs() < 1e-12);
        assert!((pooled[0].stage_score - 0.6).abs() < 1e-12);
        assert_eq!(tasks[0].success.successes, 6);
        assert_eq!(tasks[0].success.trials, 20);
        let (lo, hi) = foresight_actor::eval::wilson_interval(6, 20, foresight_actor::eval::Z95);
        assert_eq!((tasks[0].success.lo, tasks[0].success.hi), (lo, hi));
        assert_eq!(tasks[0].stage_completion[0].successes, 19);
        assert!((tasks[0].score.sd - (0.02f64).sqrt()).abs() < 1e-12);
        assert_eq!(tasks[0].score.per_seed, vec![0.5, 0.7]);
        // Average: 7 of 40 trials; per-seed averages 0.1 and 0.25.
        assert_eq!((avg.success.successes, avg.success.trials), (7, 40));
        assert!((avg.success_per_seed.mean - 0.175).abs() < 1e-12);
        assert!((avg.score.mean - 0.4).abs() < 1e-12);
        // One seed: no spread, and the pooled result is that seed's.
        let (one, t1, _) = pool(&seeds[..1]).unwrap();
        assert_eq!(one, seeds[0]);
        assert_eq!(t1[0].score.sd, 0.0);
        // Seeds evaluated on different tasks do not pool.
        assert!(pool(&[seeds[0].clone(), seeds[1][..1].to_vec()]).is_err());
    }

    #[test]
    fn seeds_start_at_the_configured_one() {
        assert_eq!(training_seed(7, 0), 7);
        assert_eq!(training_seed(7, 2), 9);
        assert_eq!(training_seed(u64::MAX, 1), 0);
    }
}
