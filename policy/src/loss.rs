//! The training objectives: the AWR weight (Eq. 15) and the decoupled loss (Eq. 16), with the
//! coupled ablation and the BC references.

use crate::config::WeightNormalization;
use crate::methods::Method;
use burn::prelude::*;

/// w = min(M, exp(A / tau)) (Eq. 15), elementwise over the batch.
pub fn awr_weight(advantage: Tensor<1>, tau: f64, clip_m: f64) -> Tensor<1> {
    advantage.div_scalar(tau).exp().clamp_max(clip_m)
}

/// Z(c) = E_{y ~ Bernoulli(V_hat)}[min(M, exp((y - V_hat) / tau))], the normalizer of the
/// reweighted policy (Eq. 7), in closed form for a binary outcome with P(y = 1 | c) = V_hat
/// (Thm A.1): V_hat min(M, e^((1 - V_hat) / tau)) + (1 - V_hat) min(M, e^(-V_hat / tau)).
/// V_hat is clamped to [0, 1] first (a finite network's estimate can leave it).
pub fn awr_partition(v_hat: Tensor<1>, tau: f64, clip_m: f64) -> Tensor<1> {
    let v = v_hat.clamp(0.0, 1.0);
    let success = awr_weight(v.clone().neg().add_scalar(1.0), tau, clip_m);
    let failure = awr_weight(v.clone().neg(), tau, clip_m);
    v.clone() * success + v.neg().add_scalar(1.0) * failure
}

/// The weights `w` of contexts with one-step baselines `v_hat` scaled as `normalization` says
/// (`WeightNormalization`): as they are (Eq. 15), w / Z(c), or w V_hat / Z(c).
pub fn normalize_weights(
    w: Tensor<1>,
    v_hat: Tensor<1>,
    normalization: WeightNormalization,
    tau: f64,
    clip_m: f64,
) -> Tensor<1> {
    match normalization {
        WeightNormalization::None => w,
        WeightNormalization::Context => w / awr_partition(v_hat, tau, clip_m),
        WeightNormalization::Success => {
            let z = awr_partition(v_hat.clone(), tau, clip_m);
            w * v_hat.clamp(0.0, 1.0) / z
        }
    }
}

/// Fraction of weights at the clip M.
pub fn clip_fraction(weights: &[f32], clip_m: f64) -> f32 {
    if weights.is_empty() {
        return 0.0;
    }
    weights
        .iter()
        .filter(|&&w| w as f64 >= clip_m * (1.0 - 1e-6))
        .count() as f32
        / weights.len() as f32
}

/// Per-sample factor by the chunk's source: `demonstration_weight` for an expert
/// demonstration's chunk, `rollout_weight` for a rollout's (`PolicyConfig::
/// rollout_action_weight` and `demonstration_action_weight` on the action term,
/// `demonstration_potential_weight` on the potential's). `demonstration` is the batch's [B]
/// flags.
pub fn source_weights(
    demonstration: &[f32],
    size: usize,
    demonstration_weight: f64,
    rollout_weight: f64,
) -> anyhow::Result<Vec<f32>> {
    anyhow::ensure!(
        demonstration.len() == size,
        "batch: {} demonstration flags for {size} chunks; every chunk needs one",
        demonstration.len()
    );
    Ok(demonstration
        .iter()
        .map(|&d| source_weight(d >= 0.5, demonstration_weight, rollout_weight) as f32)
        .collect())
}

/// The factor of one chunk by its source: `demonstration_weight` for an expert
/// demonstration's, `rollout_weight` for a rollout's.
pub fn source_weight(demonstration: bool, demonstration_weight: f64, rollout_weight: f64) -> f64 {
    if demonstration {
        demonstration_weight
    } else {
        rollout_weight
    }
}

/// Per-sample squared errors of the action and potential velocities: (||v^(a) - u^(a)||^2,
/// ||v^(s) - u^(s)||^2), each [B], both divided by the endpoint size H (d_a + 1): a constant
/// that keeps the paper's relative weighting of the two terms. `v`, `u`: [B, H, d_a + 1].
pub fn velocity_errors(v: Tensor<3>, u: Tensor<3>) -> (Tensor<1>, Tensor<1>) {
    let [b, h, t] = v.dims();
    let sq = (v - u).powi_scalar(2).div_scalar((h * t) as f32);
    let action = sq
        .clone()
        .narrow(2, 0, t - 1)
        .reshape([b, h * (t - 1)])
        .sum_dim(1)
        .reshape([b]);
    let potential = sq
        .narrow(2, t - 1, 1)
        .reshape([b, h])
        .sum_dim(1)
        .reshape([b]);
    (action, potential)
}

/// The loss terms of one batch, before reduction to a scalar.
pub struct LossTerms {
    /// The scalar that is differentiated.
    pub total: Tensor<1>,
    /// Batch mean of the (possibly weighted) action term.
    pub action: Tensor<1>,
    /// Batch mean of the (possibly weighted) potential term.
    pub potential: Tensor<1>,
}

/// w ||v^(a) - u^(a)||^2 + ||v^(s) - u^(s)||^2 (Eq. 16). The AWR weight touches only the
/// actions, so failures keep correcting the potential.
pub fn decoupled_loss(err_action: Tensor<1>, err_potential: Tensor<1>, w: Tensor<1>) -> LossTerms {
    reduce(err_action * w, err_potential)
}

/// w (||v^(a) - u^(a)||^2 + ||v^(s) - u^(s)||^2): the ablation whose weight also masks the
/// potential correction on overrated failures (appendix A.4).
pub fn coupled_loss(err_action: Tensor<1>, err_potential: Tensor<1>, w: Tensor<1>) -> LossTerms {
    reduce(err_action * w.clone(), err_potential * w)
}

/// Plain CFM on [a; s] (Eq. 4), every sample weighted 1.
pub fn cfm_loss(err_action: Tensor<1>, err_potential: Tensor<1>) -> LossTerms {
    reduce(err_action, err_potential)
}

/// Plain CFM on the actions of the samples with `mask` = 1 (all of them for BC, the successful
/// episodes for filtered BC), normalized by their count. The potential is not trained.
pub fn bc_loss(err_action: Tensor<1>, mask: Tensor<1>) -> LossTerms {
    let count = mask.clone().sum().clamp_min(1.0);
    let action = (err_action * mask).sum() / count;
    let potential = Tensor::zeros([1], &action.device());
    reduce_scalar(action, potential)
}

fn reduce(action: Tensor<1>, potential: Tensor<1>) -> LossTerms {
    reduce_scalar(action.mean(), potential.mean())
}

fn reduce_scalar(action: Tensor<1>, potential: Tensor<1>) -> LossTerms {
    LossTerms {
        total: action.clone() + potential.clone(),
        action,
        potential,
    }
}

/// The share of the whole batch's loss that a shard of it (rows `shard_success.len()` of
/// `batch_rows`) computes as its own loss, so the shards' gradients add up to the batch's:
/// its fraction of the rows for the batch means, of the successful episodes' chunks for
/// filtered BC (whose action term is normalized by their count).
pub fn shard_share(
    objective: Method,
    shard_success: &[f32],
    batch_successes: f32,
    batch_rows: usize,
) -> f32 {
    match objective {
        Method::FilteredBc if batch_successes > 0.0 => {
            shard_success.iter().sum::<f32>() / batch_successes
        }
        _ => shard_success.len() as f32 / batch_rows as f32,
    }
}

/// Dispatches on the configured objective. `w` is required for the weighted objectives,
/// `success_mask` for filtered BC. IDQL's and FQL's flows are BC flows
/// ([`Method::flow_objective`]).
pub fn loss_for_objective(
    objective: Method,
    err_action: Tensor<1>,
    err_potential: Tensor<1>,
    w: Option<Tensor<1>>,
    success_mask: Tensor<1>,
) -> LossTerms {
    match objective {
        Method::Decoupled => {
            decoupled_loss(err_action, err_potential, w.expect("decoupled needs w"))
        }
        Method::Coupled => coupled_loss(err_action, err_potential, w.expect("coupled needs w")),
        Method::Cfm => cfm_loss(err_action, err_potential),
        Method::Bc | Method::Idql | Method::Fql => {
            let ones = success_mask.ones_like();
            bc_loss(err_action, ones)
        }
        Method::FilteredBc => bc_loss(err_action, success_mask),
    }
}
