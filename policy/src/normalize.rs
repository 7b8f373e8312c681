//! Normalization of observations and actions (mean/std, or quantile q01/q99 -> [-1, 1]),
//! computed from a dataset and stored in the checkpoint. The potential is never normalized.

use crate::config::NormalizationMode;
use serde::{Deserialize, Serialize};

/// Per-dimension statistics of one vector stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
    pub q01: Vec<f32>,
    pub q99: Vec<f32>,
}

/// Ranges below this are treated as constant dimensions (padding), which map to 0.
const MIN_RANGE: f32 = 1e-6;
/// At most this many rows are sorted per dimension for the quantiles.
const QUANTILE_ROWS: usize = 200_000;

impl Stats {
    /// Statistics of `rows`, each of length `dim`. Errors name the stream and the bad row.
    pub fn fit<'a>(
        name: &str,
        dim: usize,
        rows: impl IntoIterator<Item = &'a [f32]>,
    ) -> anyhow::Result<Self> {
        let mut columns: Vec<Vec<f32>> = vec![Vec::new(); dim];
        for (i, row) in rows.into_iter().enumerate() {
            anyhow::ensure!(
                row.len() == dim,
                "normalizer: {name} row {i} has {} values, expected {dim}",
                row.len()
            );
            for (c, &v) in columns.iter_mut().zip(row) {
                anyhow::ensure!(
                    v.is_finite(),
                    "normalizer: {name} row {i} holds a non-finite value {v}"
                );
                c.push(v);
            }
        }
        let n = columns.first().map_or(0, Vec::len);
        anyhow::ensure!(
            n > 0,
            "normalizer: no {name} rows to compute statistics from"
        );
        let mut stats = Stats {
            mean: vec![],
            std: vec![],
            q01: vec![],
            q99: vec![],
        };
        for mut col in columns {
            let mean = col.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
            let var = col.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n as f64;
            if col.len() > QUANTILE_ROWS {
                // A deterministic stride keeps the estimate cheap and reproducible.
                let stride = col.len().div_ceil(QUANTILE_ROWS);
                col = col.into_iter().step_by(stride).collect();
            }
            col.sort_by(f32::total_cmp);
            let q = |p: f64| col[((col.len() - 1) as f64 * p).round() as usize];
            stats.mean.push(mean as f32);
            stats.std.push(var.sqrt() as f32);
            stats.q01.push(q(0.01));
            stats.q99.push(q(0.99));
        }
        Ok(stats)
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    pub fn normalize(&self, mode: NormalizationMode, x: &mut [f32]) {
        for (i, v) in x.iter_mut().enumerate() {
            *v = match mode {
                NormalizationMode::MeanStd => {
                    if self.std[i] < MIN_RANGE {
                        0.0
                    } else {
                        (*v - self.mean[i]) / self.std[i]
                    }
                }
                NormalizationMode::Quantile => {
                    let range = self.q99[i] - self.q01[i];
                    if range < MIN_RANGE {
                        0.0
                    } else {
                        (*v - self.q01[i]) / range * 2.0 - 1.0
                    }
                }
            };
        }
    }

    pub fn denormalize(&self, mode: NormalizationMode, x: &mut [f32]) {
        for (i, v) in x.iter_mut().enumerate() {
            *v = match mode {
                NormalizationMode::MeanStd => {
                    if self.std[i] < MIN_RANGE {
                        self.mean[i]
                    } else {
                        *v * self.std[i] + self.mean[i]
                    }
                }
                NormalizationMode::Quantile => {
                    let range = self.q99[i] - self.q01[i];
                    if range < MIN_RANGE {
                        self.q01[i]
                    } else {
                        (*v + 1.0) / 2.0 * range + self.q01[i]
                    }
                }
            };
        }
    }
}

/// Observation and action statistics plus the mode that applies them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub mode: NormalizationMode,
    pub obs: Stats,
    pub action: Stats,
}

impl Normalizer {
    /// The identity normalizer for `obs_dim` / `action_dim` (mean 0, std 1).
    pub fn identity(obs_dim: usize, action_dim: usize) -> Self {
        let unit = |d: usize| Stats {
            mean: vec![0.0; d],
            std: vec![1.0; d],
            q01: vec![-1.0; d],
            q99: vec![1.0; d],
        };
        Self {
            mode: NormalizationMode::MeanStd,
            obs: unit(obs_dim),
            action: unit(action_dim),
        }
    }

    pub fn normalize_obs(&self, x: &mut [f32]) {
        self.obs.normalize(self.mode, x)
    }

    /// Normalizes a flat buffer of whole actions (any number of them).
    pub fn normalize_actions(&self, x: &mut [f32]) {
        for a in x.chunks_mut(self.action.dim()) {
            self.action.normalize(self.mode, a)
        }
    }

    pub fn denormalize_actions(&self, x: &mut [f32]) {
        for a in x.chunks_mut(self.action.dim()) {
            self.action.denormalize(self.mode, a)
        }
    }
}
