//! Normalization of observations and actions (mean/std, or quantile q01/q99 -> [-1, 1]),
//! computed from a dataset and stored in the checkpoint. The potential is never normalized.
//!
//! Nothing here can blow up: each dimension's scale (its q01..q99 range, or its std) is floored
//! at [`Normalizer::range_floor`] in the data's own units (1e-2 by default), so a near-constant
//! dimension (a cube's flatness, 1.0 +/- 1e-4) stays near 0 when the object tilts instead of
//! reaching 1e4; only truly constant dimensions (padding, scale < 1e-9) map to 0. Normalized
//! observations are then clamped to +/- [`Normalizer::obs_clip`].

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

/// Scales below this are truly constant dimensions (padding), which map to 0.
const CONSTANT_RANGE: f32 = 1e-9;
/// The default floor on each dimension's scale, in the data's units.
pub const DEFAULT_RANGE_FLOOR: f32 = 1e-2;
/// The default bound on normalized observations.
pub const DEFAULT_OBS_CLIP: f32 = 5.0;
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

    /// Centre and half-scale of dimension `i`: `x_norm = (x - centre) / half`. `None` for a
    /// truly constant dimension. The scale (std, or the q01..q99 range) is floored at `floor`.
    fn affine(&self, mode: NormalizationMode, i: usize, floor: f32) -> Option<(f32, f32)> {
        match mode {
            NormalizationMode::MeanStd => {
                let std = self.std[i];
                (std >= CONSTANT_RANGE).then(|| (self.mean[i], std.max(floor)))
            }
            NormalizationMode::Quantile => {
                // (x - q01) / range * 2 - 1 = (x - mid) / (range / 2).
                let range = self.q99[i] - self.q01[i];
                (range >= CONSTANT_RANGE)
                    .then(|| (0.5 * (self.q01[i] + self.q99[i]), 0.5 * range.max(floor)))
            }
        }
    }

    /// Normalizes `x` in place with scales floored at `floor` (see the module docs).
    pub fn normalize(&self, mode: NormalizationMode, floor: f32, x: &mut [f32]) {
        for (i, v) in x.iter_mut().enumerate() {
            *v = match self.affine(mode, i, floor) {
                Some((centre, half)) => (*v - centre) / half,
                None => 0.0,
            };
        }
    }

    /// The inverse of [`Stats::normalize`]; a constant dimension comes back as its value.
    pub fn denormalize(&self, mode: NormalizationMode, floor: f32, x: &mut [f32]) {
        for (i, v) in x.iter_mut().enumerate() {
            *v = match self.affine(mode, i, floor) {
                Some((centre, half)) => *v * half + centre,
                None => match mode {
                    NormalizationMode::MeanStd => self.mean[i],
                    NormalizationMode::Quantile => self.q01[i],
                },
            };
        }
    }
}

fn default_range_floor() -> f32 {
    DEFAULT_RANGE_FLOOR
}

fn default_obs_clip() -> f32 {
    DEFAULT_OBS_CLIP
}

/// Observation and action statistics plus the mode that applies them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub mode: NormalizationMode,
    pub obs: Stats,
    pub action: Stats,
    /// Floor on every dimension's scale (std, or q01..q99 range), in the data's own units.
    /// Checkpoints written before it existed load with the default.
    #[serde(default = "default_range_floor")]
    pub range_floor: f32,
    /// Normalized observations are clamped to [-obs_clip, obs_clip]; 0 disables the clamp.
    #[serde(default = "default_obs_clip")]
    pub obs_clip: f32,
}

impl Normalizer {
    /// The identity normalizer for `obs_dim` / `action_dim` (mean 0, std 1, no clamp).
    pub fn identity(obs_dim: usize, action_dim: usize) -> Self {
        let unit = |d: usize| Stats {
            mean: vec![0.0; d],
            std: vec![1.0; d],
            q01: vec![-1.0; d],
            q99: vec![1.0; d],
        };
        Self {
            obs_clip: 0.0,
            ..Self::new(NormalizationMode::MeanStd, unit(obs_dim), unit(action_dim))
        }
    }

    /// Statistics and mode with the default floor and observation clip.
    pub fn new(mode: NormalizationMode, obs: Stats, action: Stats) -> Self {
        Self {
            mode,
            obs,
            action,
            range_floor: DEFAULT_RANGE_FLOOR,
            obs_clip: DEFAULT_OBS_CLIP,
        }
    }

    /// Normalizes one observation and clamps it to +/- `obs_clip`.
    pub fn normalize_obs(&self, x: &mut [f32]) {
        self.obs.normalize(self.mode, self.range_floor, x);
        if self.obs_clip > 0.0 {
            for v in x.iter_mut() {
                *v = v.clamp(-self.obs_clip, self.obs_clip);
            }
        }
    }

    /// Normalizes a flat buffer of whole actions (any number of them).
    pub fn normalize_actions(&self, x: &mut [f32]) {
        for a in x.chunks_mut(self.action.dim()) {
            self.action.normalize(self.mode, self.range_floor, a)
        }
    }

    pub fn denormalize_actions(&self, x: &mut [f32]) {
        for a in x.chunks_mut(self.action.dim()) {
            self.action.denormalize(self.mode, self.range_floor, a)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fitted(mode: NormalizationMode, rows: &[[f32; 3]]) -> Normalizer {
        let stats = Stats::fit("observation", 3, rows.iter().map(|r| r.as_slice())).unwrap();
        Normalizer::new(mode, stats.clone(), stats)
    }

    /// A near-constant dimension (a cube's flatness, 1.0 +/- 1e-4), a constant padding
    /// dimension and an ordinary one.
    fn rows() -> Vec<[f32; 3]> {
        (0..1000)
            .map(|i| {
                let u = i as f32 / 999.0;
                [1.0 + 1e-4 * (u - 0.5), 0.0, 2.0 * u - 1.0]
            })
            .collect()
    }

    #[test]
    fn near_constant_dims_stay_bounded_when_the_value_moves() {
        for mode in [NormalizationMode::Quantile, NormalizationMode::MeanStd] {
            let n = fitted(mode, &rows());
            // The object tilts: flatness drops by 0.02, a 200-sigma event for the raw stats.
            let mut x = [0.98, 0.0, 0.0];
            n.normalize_obs(&mut x);
            assert!(x[0].abs() <= 5.0 && x[0].abs() > 0.5, "{mode:?}: {x:?}");
            let scale = match mode {
                NormalizationMode::Quantile => 0.5 * n.range_floor,
                NormalizationMode::MeanStd => n.range_floor,
            };
            assert!(
                (x[0] - (-0.02 / scale).max(-5.0)).abs() < 1e-2,
                "{mode:?}: {x:?}"
            );
            assert_eq!(x[1], 0.0, "{mode:?}: constant padding maps to 0");
            // Far outside the data, observations are clamped.
            let mut far = [1.0, 0.0, 100.0];
            n.normalize_obs(&mut far);
            assert_eq!(far[2], n.obs_clip, "{mode:?}: {far:?}");
        }
    }

    #[test]
    fn floored_actions_round_trip() {
        for mode in [NormalizationMode::Quantile, NormalizationMode::MeanStd] {
            let n = fitted(mode, &rows());
            let raw = [0.995f32, 0.0, 0.3, 1.00002, 0.0, -0.7];
            let mut x = raw;
            n.normalize_actions(&mut x);
            assert!(x.iter().all(|v| v.abs() < 5.0), "{mode:?}: {x:?}");
            n.denormalize_actions(&mut x);
            for (a, b) in x.iter().zip(raw) {
                assert!((a - b).abs() < 1e-5, "{mode:?}: {x:?} vs {raw:?}");
            }
        }
    }

    #[test]
    fn ordinary_dims_are_unchanged_by_the_floor() {
        let n = fitted(NormalizationMode::Quantile, &rows());
        let mut x = [1.0, 0.0, n.obs.q99[2]];
        n.normalize_obs(&mut x);
        assert!((x[2] - 1.0).abs() < 1e-6, "{x:?}");
    }

    #[test]
    fn old_normalizers_load_with_the_default_floor() {
        let mut v = serde_json::to_value(Normalizer::identity(2, 1)).unwrap();
        let m = v.as_object_mut().unwrap();
        m.remove("range_floor");
        m.remove("obs_clip");
        let n: Normalizer = serde_json::from_value(v).unwrap();
        assert_eq!(n.range_floor, DEFAULT_RANGE_FLOOR);
        assert_eq!(n.obs_clip, DEFAULT_OBS_CLIP);
    }
}
