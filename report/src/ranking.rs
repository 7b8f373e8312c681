//! Ranking fidelity of the one-step scorer against a high-NFE reference (paper section 4.4,
//! Table 6, appendix A.6): for one observation, K candidates carry two scores each, `pred`
//! (NFE = 1) and `reference` (NFE = 100). Every metric here compares the two orderings.

use crate::config::{Hooks, ReproduceConfig};
use crate::curvature::{curvature, fraction_below};
use crate::potential::{Frame, draw_noise, potential_paths, sample_frames};
use foresight_common::Episode;
use foresight_policy::Method;
use foresight_policy::Policy;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

fn sign(x: f64) -> i8 {
    if x > 0.0 {
        1
    } else if x < 0.0 {
        -1
    } else {
        0
    }
}

/// Index of the largest score, the first one on ties; non-finite scores never win. The same
/// rule as the sampler's `select_best` (Eq. 17).
pub fn argmax(scores: &[f64]) -> usize {
    let mut best = 0;
    for (k, &s) in scores.iter().enumerate() {
        if s.is_finite() && (!scores[best].is_finite() || s > scores[best]) {
            best = k;
        }
    }
    best
}

/// Kendall's tau-b between two score vectors: (C - D) / sqrt((n0 - n1)(n0 - n2)) with C / D the
/// concordant / discordant pairs, n0 = K(K-1)/2 and n1, n2 the pairs tied in `x` and in `y`.
/// `None` when either vector is constant (or shorter than 2).
pub fn kendall_tau(x: &[f64], y: &[f64]) -> Option<f64> {
    assert_eq!(x.len(), y.len(), "kendall_tau: vectors of different length");
    let n = x.len();
    let (mut c, mut d, mut tx, mut ty) = (0i64, 0i64, 0i64, 0i64);
    for i in 0..n {
        for j in i + 1..n {
            let (sx, sy) = (sign(x[i] - x[j]), sign(y[i] - y[j]));
            if sx == 0 {
                tx += 1;
            }
            if sy == 0 {
                ty += 1;
            }
            match sx * sy {
                1 => c += 1,
                -1 => d += 1,
                _ => {}
            }
        }
    }
    let n0 = (n * n.saturating_sub(1) / 2) as i64;
    let denom = (((n0 - tx) * (n0 - ty)) as f64).sqrt();
    (denom > 0.0).then(|| (c - d) as f64 / denom)
}

/// Pairwise accuracy: over the candidate pairs that the reference orders strictly, the fraction
/// that `pred` orders the same way; a pair tied under `pred` counts one half. `None` when the
/// reference ties every pair.
pub fn pairwise_accuracy(pred: &[f64], reference: &[f64]) -> Option<f64> {
    assert_eq!(pred.len(), reference.len());
    let (mut ok, mut pairs) = (0.0, 0usize);
    for i in 0..pred.len() {
        for j in i + 1..pred.len() {
            let r = sign(reference[i] - reference[j]);
            if r == 0 {
                continue;
            }
            pairs += 1;
            let p = sign(pred[i] - pred[j]);
            if p == r {
                ok += 1.0;
            } else if p == 0 {
                ok += 0.5;
            }
        }
    }
    (pairs > 0).then(|| ok / pairs as f64)
}

/// Top-1 agreement: both scorers pick the same candidate for execution (Eq. 17).
pub fn top1_agreement(pred: &[f64], reference: &[f64]) -> bool {
    argmax(pred) == argmax(reference)
}

/// The best-of-K improvement of one observation, measured in reference scores over a random
/// pick (the candidates' mean): `available` when picking by the reference itself, `retained`
/// when picking by `pred`. Their ratio is the MC gain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct McGain {
    /// reference[argmax pred] - mean(reference).
    pub retained: f64,
    /// max(reference) - mean(reference).
    pub available: f64,
}

pub fn mc_gain(pred: &[f64], reference: &[f64]) -> McGain {
    assert_eq!(pred.len(), reference.len());
    let mean = reference.iter().sum::<f64>() / reference.len().max(1) as f64;
    McGain {
        retained: reference[argmax(pred)] - mean,
        available: reference[argmax(reference)] - mean,
    }
}

/// The pooled MC gain ratio: sum of retained over sum of available improvement, so
/// observations whose candidates barely differ do not dominate. `None` when nothing was
/// available.
pub fn mc_gain_ratio(gains: &[McGain]) -> Option<f64> {
    let available: f64 = gains.iter().map(|g| g.available).sum();
    let retained: f64 = gains.iter().map(|g| g.retained).sum();
    (available > 0.0).then(|| retained / available)
}

/// All metrics of one observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObservationRanking {
    pub tau: Option<f64>,
    pub pairwise: Option<f64>,
    pub top1: bool,
    pub mc: McGain,
}

pub fn rank_observation(pred: &[f64], reference: &[f64]) -> ObservationRanking {
    ObservationRanking {
        tau: kendall_tau(pred, reference),
        pairwise: pairwise_accuracy(pred, reference),
        top1: top1_agreement(pred, reference),
        mc: mc_gain(pred, reference),
    }
}

/// Per-task (or overall) aggregate, the columns of Table 6.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RankingSummary {
    pub observations: usize,
    /// Mean of the per-observation tau (observations with a defined tau).
    pub tau_mean: Option<f64>,
    pub tau_median: Option<f64>,
    /// Fraction of observations whose top candidate agrees.
    pub top1: Option<f64>,
    /// Mean of the per-observation pairwise accuracy.
    pub pairwise: Option<f64>,
    /// Pooled MC gain ratio.
    pub mc_gain: Option<f64>,
}

pub fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Median (the mean of the two middle values for an even count); non-finite values dropped.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

pub fn summarize(obs: &[ObservationRanking]) -> RankingSummary {
    let taus: Vec<f64> = obs.iter().filter_map(|o| o.tau).collect();
    let pairwise: Vec<f64> = obs.iter().filter_map(|o| o.pairwise).collect();
    let gains: Vec<McGain> = obs.iter().map(|o| o.mc).collect();
    RankingSummary {
        observations: obs.len(),
        tau_mean: mean(&taus),
        tau_median: median(&taus),
        top1: (!obs.is_empty())
            .then(|| obs.iter().filter(|o| o.top1).count() as f64 / obs.len() as f64),
        pairwise: mean(&pairwise),
        mc_gain: mc_gain_ratio(&gains),
    }
}

/// Kendall tau split by the outcome of the episode an observation came from: the paper's
/// "median tau >= 0.80 holds across both groups" (section 4.4, Figure 8b).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TauByOutcome {
    /// Observations from episodes that succeeded: count and median tau.
    pub success_n: usize,
    pub success_median: Option<f64>,
    /// Observations from episodes that did not succeed (failure or partial).
    pub failure_n: usize,
    pub failure_median: Option<f64>,
}

impl TauByOutcome {
    /// From (tau, episode succeeded) per observation.
    pub fn of(taus: &[(f64, bool)]) -> TauByOutcome {
        let pick =
            |want: bool| -> Vec<f64> { taus.iter().filter(|t| t.1 == want).map(|t| t.0).collect() };
        let (s, f) = (pick(true), pick(false));
        TauByOutcome {
            success_n: s.len(),
            success_median: median(&s),
            failure_n: f.len(),
            failure_median: median(&f),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskRanking {
    pub task: String,
    pub summary: RankingSummary,
    /// Kendall tau restricted to observations from successful / unsuccessful episodes.
    pub tau_success: Option<f64>,
    pub tau_failure: Option<f64>,
    pub kappa_median: Option<f64>,
    pub kappa_below_0_1: Option<f64>,
    /// (NFE = 1 score, reference score) of every candidate, for the scatter.
    pub points: Vec<(f64, f64)>,
    /// Per-observation tau and whether the observation's episode succeeded.
    pub taus: Vec<(f64, bool)>,
    pub kappas: Vec<f64>,
    /// Median tau on observations from successful / unsuccessful episodes.
    #[serde(default)]
    pub by_outcome: TauByOutcome,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ranking {
    pub method: Method,
    pub k: usize,
    pub reference_nfe: usize,
    pub per_task: Vec<TaskRanking>,
    /// Pooled over every observation of every task.
    pub overall: RankingSummary,
    pub kappa_median: Option<f64>,
    pub kappa_below_0_1: Option<f64>,
    /// Median tau by episode outcome, pooled over every task.
    #[serde(default)]
    pub by_outcome: TauByOutcome,
}

/// Table 6 for one method: NFE-1 scores of K candidates against the reference NFE's, on
/// sampled held-out observations of each task, with the potential paths' curvature.
pub(crate) fn rank(
    method: Method,
    policy: &Policy,
    held: &[Episode],
    cfg: &ReproduceConfig,
    hooks: &Hooks,
) -> anyhow::Result<Ranking> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7a6b);
    let k = cfg.ranking_k;
    let mut per_task = Vec::new();
    let mut all_obs: Vec<ObservationRanking> = Vec::new();
    let mut all_kappa = Vec::new();
    let total = (cfg.ranking_observations * cfg.eval_tasks.len()) as u64;
    let mut done = 0u64;
    for task in &cfg.eval_tasks {
        let eps: Vec<usize> = (0..held.len()).filter(|&e| held[e].task == *task).collect();
        let frames: Vec<(usize, usize)> = eps
            .iter()
            .flat_map(|&e| (0..held[e].steps.len()).map(move |t| (e, t)))
            .collect();
        if frames.is_empty() {
            continue;
        }
        let chosen = sample_frames(&frames, cfg.ranking_observations, &mut rng);
        let ti = policy.config.task_index(task)?;
        let (mut obs_r, mut points, mut taus, mut kappas) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for chunk in chosen.chunks(16) {
            let fr: Vec<Frame> = chunk
                .iter()
                .map(|&(e, t)| Frame {
                    obs: &held[e].steps[t].obs,
                    task: ti,
                })
                .collect();
            // The same K noise samples go through both scorers: candidate k is x0^(k).
            let noise = draw_noise(policy, &mut rng, fr.len() * k);
            let one = potential_paths(policy, &fr, &noise, 1, false)?;
            let reference = potential_paths(policy, &fr, &noise, cfg.ranking_reference_nfe, true)?;
            let paths = reference.path.as_ref().expect("recorded");
            for (b, &(e, _)) in chunk.iter().enumerate() {
                let s1: Vec<f64> = (0..k).map(|j| one.score(b * k + j)).collect();
                let sr: Vec<f64> = (0..k).map(|j| reference.score(b * k + j)).collect();
                let r = rank_observation(&s1, &sr);
                if let Some(t) = r.tau {
                    taus.push((t, held[e].is_success()));
                }
                obs_r.push(r);
                points.extend(s1.iter().copied().zip(sr.iter().copied()));
                for j in 0..k {
                    let states: Vec<Vec<f64>> = paths[b * k + j]
                        .iter()
                        .map(|s| s.iter().map(|&v| v as f64).collect())
                        .collect();
                    if let Some(c) = curvature(&states) {
                        kappas.push(c);
                    }
                }
            }
            done += chunk.len() as u64;
            (hooks.progress)("ranking nfe 1 vs ref", done, total);
        }
        let by_outcome = TauByOutcome::of(&taus);
        let strat = |want: bool| {
            let v: Vec<f64> = taus.iter().filter(|t| t.1 == want).map(|t| t.0).collect();
            crate::ranking::mean(&v)
        };
        all_obs.extend(obs_r.iter().copied());
        all_kappa.extend(kappas.iter().copied());
        per_task.push(TaskRanking {
            task: task.clone(),
            summary: summarize(&obs_r),
            tau_success: strat(true),
            tau_failure: strat(false),
            kappa_median: median(&kappas),
            kappa_below_0_1: fraction_below(&kappas, 0.1),
            points,
            taus,
            kappas,
            by_outcome,
        });
    }
    let all_taus: Vec<(f64, bool)> = per_task
        .iter()
        .flat_map(|t| t.taus.iter().copied())
        .collect();
    Ok(Ranking {
        method,
        k,
        reference_nfe: cfg.ranking_reference_nfe,
        overall: summarize(&all_obs),
        kappa_median: median(&all_kappa),
        kappa_below_0_1: fraction_below(&all_kappa, 0.1),
        by_outcome: TauByOutcome::of(&all_taus),
        per_task,
    })
}
