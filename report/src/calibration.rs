//! Value calibration (paper section 4.4, Figure 5): predicted potential against the stage target
//! y of the same frame. A calibrated potential is low on failure-labelled frames and high on
//! success-labelled ones; the coupled ablation is expected to overrate failures (appendix A.4).

use crate::config::{Hooks, ReproduceConfig};
use crate::potential::{Frame, frame_scores, label_of};
use foresight_common::Episode;
use foresight_policy::Method;
use foresight_policy::Policy;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// One bin of a reliability diagram over [0, 1].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bin {
    pub lo: f64,
    pub hi: f64,
    pub count: usize,
    /// Mean predicted potential of the frames in the bin (NaN when empty).
    pub mean_pred: f64,
    /// Fraction of the frames in the bin with y = 1 (NaN when empty).
    pub frac_positive: f64,
}

fn bin_of(p: f64, bins: usize) -> usize {
    ((p.clamp(0.0, 1.0) * bins as f64) as usize).min(bins - 1)
}

/// Equal-width bins on [0, 1]; predictions outside [0, 1] fall into the end bins (their own
/// value still enters `mean_pred`). Labels are 0 or 1.
pub fn calibration_curve(pred: &[f64], label: &[f64], bins: usize) -> Vec<Bin> {
    assert_eq!(pred.len(), label.len());
    assert!(bins > 0, "calibration_curve: bins must be >= 1");
    let mut sum_p = vec![0.0; bins];
    let mut sum_y = vec![0.0; bins];
    let mut count = vec![0usize; bins];
    for (&p, &y) in pred.iter().zip(label) {
        if !p.is_finite() {
            continue;
        }
        let b = bin_of(p, bins);
        sum_p[b] += p;
        sum_y[b] += y;
        count[b] += 1;
    }
    (0..bins)
        .map(|b| {
            let n = count[b] as f64;
            Bin {
                lo: b as f64 / bins as f64,
                hi: (b + 1) as f64 / bins as f64,
                count: count[b],
                mean_pred: if count[b] > 0 { sum_p[b] / n } else { f64::NAN },
                frac_positive: if count[b] > 0 { sum_y[b] / n } else { f64::NAN },
            }
        })
        .collect()
}

/// Expected calibration error: sum over bins of (n_b / N) |frac_positive_b - mean_pred_b|.
pub fn ece(curve: &[Bin]) -> f64 {
    let total: usize = curve.iter().map(|b| b.count).sum();
    if total == 0 {
        return f64::NAN;
    }
    curve
        .iter()
        .filter(|b| b.count > 0)
        .map(|b| b.count as f64 / total as f64 * (b.frac_positive - b.mean_pred).abs())
        .sum()
}

/// Predicted potential split by the frame's label.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelSplit {
    pub failure_frames: usize,
    pub success_frames: usize,
    /// Mean prediction on y = 0 frames (NaN when there are none).
    pub mean_on_failures: f64,
    /// Mean prediction on y = 1 frames.
    pub mean_on_successes: f64,
    /// Fraction of y = 0 frames predicted above 0.5: hallucinated value.
    pub failures_above_half: f64,
}

pub fn label_split(pred: &[f64], label: &[f64]) -> LabelSplit {
    let fail: Vec<f64> = pred
        .iter()
        .zip(label)
        .filter(|(p, y)| p.is_finite() && **y < 0.5)
        .map(|(p, _)| *p)
        .collect();
    let succ: Vec<f64> = pred
        .iter()
        .zip(label)
        .filter(|(p, y)| p.is_finite() && **y >= 0.5)
        .map(|(p, _)| *p)
        .collect();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    LabelSplit {
        failure_frames: fail.len(),
        success_frames: succ.len(),
        mean_on_failures: mean(&fail),
        mean_on_successes: mean(&succ),
        failures_above_half: if fail.is_empty() {
            f64::NAN
        } else {
            fail.iter().filter(|&&p| p > 0.5).count() as f64 / fail.len() as f64
        },
    }
}

/// Figure 5: one method's potential on held-out frames, at one NFE.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationRun {
    pub method: Method,
    pub nfe: usize,
    pub split: LabelSplit,
    pub ece: f64,
    pub curve: Vec<Bin>,
    /// Histogram of the prediction on failure-labelled frames (same bins as `curve`), as
    /// fractions of those frames; likewise on success-labelled frames.
    pub failure_histogram: Vec<f64>,
    pub success_histogram: Vec<f64>,
}

/// Fractions of the finite `values` per bin of [0, 1].
pub fn histogram(values: &[f64], bins: usize) -> Vec<f64> {
    let mut h = vec![0.0; bins];
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    for v in &finite {
        let b = ((v.clamp(0.0, 1.0) * bins as f64) as usize).min(bins - 1);
        h[b] += 1.0 / finite.len() as f64;
    }
    h
}

/// Figure 5 for one method: its potential on `frames` of the held-out episodes, at `nfe`.
pub(crate) fn calibrate(
    method: Method,
    policy: &Policy,
    held: &[Episode],
    frames: &[(usize, usize)],
    nfe: usize,
    cfg: &ReproduceConfig,
    hooks: &Hooks,
) -> anyhow::Result<CalibrationRun> {
    let fr: Vec<Frame> = frames
        .iter()
        .map(|&(e, t)| {
            Ok(Frame {
                obs: &held[e].steps[t].obs,
                task: policy.config.task_index(&held[e].task)?,
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let labels: Vec<f64> = frames.iter().map(|&(e, t)| label_of(&held[e], t)).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xca1b);
    let label = format!("value {} nfe {nfe}", method.slug());
    let pred = frame_scores(
        policy,
        &fr,
        cfg.potential_samples,
        nfe,
        &mut rng,
        &mut |d| (hooks.progress)(&label, d as u64, fr.len() as u64),
    )?;
    let curve = calibration_curve(&pred, &labels, cfg.calibration_bins);
    let fail: Vec<f64> = pred
        .iter()
        .zip(&labels)
        .filter(|(_, y)| **y < 0.5)
        .map(|(p, _)| *p)
        .collect();
    let succ: Vec<f64> = pred
        .iter()
        .zip(&labels)
        .filter(|(_, y)| **y >= 0.5)
        .map(|(p, _)| *p)
        .collect();
    Ok(CalibrationRun {
        method,
        nfe,
        split: label_split(&pred, &labels),
        ece: ece(&curve),
        failure_histogram: histogram(&fail, cfg.calibration_bins),
        success_histogram: histogram(&succ, cfg.calibration_bins),
        curve,
    })
}
