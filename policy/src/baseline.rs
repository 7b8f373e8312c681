//! One-step foresight for the advantage (section 3.3): the boundary estimate at sigma = 0 gives
//! the conditional data mean, whose potential part is the baseline V_hat.

use crate::flow::euler_integrate;
use crate::model::VelocityField;
use burn::prelude::*;

/// x1_hat = x0 + sg(v_theta(x0, 0, c)) (Eq. 13). With `nfe` > 1 the same estimate is made by
/// `nfe` Euler steps instead (the compute ablation). No gradient flows through it.
pub fn boundary_estimate(
    model: &VelocityField,
    x0: Tensor<3>,
    cond: Tensor<2>,
    nfe: usize,
) -> Tensor<3> {
    euler_integrate(model, x0.detach(), cond.detach(), nfe).detach()
}

/// V_hat = (1/H) sum_k x1_hat^(s)_k (Eq. 14): the mean of the potential coordinate, [B].
pub fn baseline_value(x1_hat: Tensor<3>) -> Tensor<1> {
    let [b, h, t] = x1_hat.dims();
    x1_hat
        .narrow(2, t - 1, 1)
        .reshape([b, h])
        .mean_dim(1)
        .reshape([b])
}

/// A = y - V_hat (Eq. 11).
pub fn advantage(y: Tensor<1>, v_hat: Tensor<1>) -> Tensor<1> {
    y - v_hat
}
