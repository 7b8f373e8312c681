//! The one-step baseline's cost (the paper's compute claim): decoupled training with the
//! one-step and with a multi-step baseline, and BC, timed on the same data in one run.

use crate::config::{Hooks, ReproduceConfig};
use foresight_policy::{ChunkDataset, Method, PolicyConfig, Trainer};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Training cost of the baseline variants, measured back to back in this run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub steps: u64,
    pub batch_size: usize,
    /// (label, seconds per 1k steps).
    pub rows: Vec<(String, f64)>,
    pub baseline_nfe: usize,
    /// Seconds per 1k steps, decoupled with the one-step baseline / with the NFE baseline.
    pub one_step_s_per_1k: f64,
    pub multi_step_s_per_1k: f64,
    pub bc_s_per_1k: f64,
}

/// Times decoupled training with the one-step and the multi-step baseline (and BC) on the
/// same data, in interleaved blocks so that machine load hits all alike.
pub(crate) fn time_baselines(
    base: &PolicyConfig,
    normalizer: &foresight_policy::Normalizer,
    data: &ChunkDataset,
    cfg: &ReproduceConfig,
    hooks: &Hooks,
) -> anyhow::Result<Timing> {
    let variants = [
        (
            "BC (no baseline)".to_string(),
            base.clone().with_objective(Method::Bc),
        ),
        (
            "decoupled, one-step baseline (NFE = 1)".to_string(),
            base.clone()
                .with_objective(Method::Decoupled)
                .with_baseline_nfe(1),
        ),
        (
            format!("decoupled, NFE = {} baseline", cfg.timing_baseline_nfe),
            base.clone()
                .with_objective(Method::Decoupled)
                .with_baseline_nfe(cfg.timing_baseline_nfe),
        ),
    ];
    let mut trainers = variants
        .iter()
        .map(|(_, c)| Trainer::new(c.clone(), normalizer.clone()))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let blocks = 4u64;
    let per_block = cfg.timing_steps.div_ceil(blocks).max(1);
    let mut secs = vec![0.0; trainers.len()];
    let total = per_block * blocks * trainers.len() as u64;
    let mut done = 0;
    // One warm-up step each, untimed.
    for t in trainers.iter_mut() {
        let b = data.sample(&mut t.rng, cfg.batch_size);
        t.train_step(&b)?;
    }
    for _ in 0..blocks {
        for (i, t) in trainers.iter_mut().enumerate() {
            for _ in 0..per_block {
                let b = data.sample(&mut t.rng, cfg.batch_size);
                let t0 = Instant::now();
                t.train_step(&b)?;
                secs[i] += t0.elapsed().as_secs_f64();
                done += 1;
            }
            (hooks.progress)("timing baselines", done, total);
        }
    }
    let steps = per_block * blocks;
    let per_1k: Vec<f64> = secs.iter().map(|s| s / steps as f64 * 1000.0).collect();
    Ok(Timing {
        steps,
        batch_size: cfg.batch_size,
        rows: variants
            .iter()
            .map(|(l, _)| l.clone())
            .zip(per_1k.iter().copied())
            .collect(),
        baseline_nfe: cfg.timing_baseline_nfe,
        bc_s_per_1k: per_1k[0],
        one_step_s_per_1k: per_1k[1],
        multi_step_s_per_1k: per_1k[2],
    })
}
