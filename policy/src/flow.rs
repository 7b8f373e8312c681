//! The flow path and its integration (section 2.2, paper convention): x_sigma = (1 - sigma) x0 +
//! sigma x1, u = x1 - x0, integrated sigma: 0 -> 1 with Euler steps.

use crate::model::VelocityField;
use burn::prelude::*;

/// x_sigma = (1 - sigma) x0 + sigma x1 (Eq. 3). `sigma`: [B], `x0`, `x1`: [B, H, T].
pub fn interpolate(x0: Tensor<3>, x1: Tensor<3>, sigma: Tensor<1>) -> Tensor<3> {
    let s = sigma.unsqueeze_dims::<3>(&[1, 2]);
    x0 * (s.clone().neg() + 1.0) + x1 * s
}

/// The conditional flow-matching target u = x1 - x0 (Eq. 3).
pub fn cfm_target(x0: Tensor<3>, x1: Tensor<3>) -> Tensor<3> {
    x1 - x0
}

/// What the sampler does with the potential coordinate while it integrates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PotentialSlot {
    /// Generated with the actions (ForesightFlow's joint flow on [a; s]).
    Generated,
    /// Held at 0 throughout: the BC-style flows have no potential coordinate (DESIGN.md), so
    /// neither the noise nor the untrained potential head ever reaches the trunk.
    Zero,
    /// Held on the flow path to the outcome `target` (0 or 1): x^(s)_sigma = (1 - sigma) x0^(s)
    /// + sigma target (Eq. 3 with the potential's endpoint given), so the actions are generated
    /// conditioned on that outcome. With `weight` w > 0 the action velocity is pushed away from
    /// the opposite outcome's, v = v_target + w (v_target - v_opposite), both from one batched
    /// pass: held on its path alone, the slot's evidence arrives late, after the action
    /// coordinates have mostly chosen their mode.
    Conditioned { target: f32, weight: f32 },
}

/// Integrates dx/dsigma = v(x, sigma, c) from sigma = 0 to 1 with `nfe` Euler steps, starting
/// from `x0`; `cond` is the encoded context ([B, d_model]), computed once for all steps.
pub fn euler_integrate(
    model: &VelocityField,
    x0: Tensor<3>,
    cond: Tensor<2>,
    nfe: usize,
) -> Tensor<3> {
    integrate(model, x0, cond, nfe, PotentialSlot::Generated)
}

/// [`euler_integrate`] with the potential coordinate generated, held at 0 or held on the path
/// to a given outcome ([`PotentialSlot`]).
pub fn integrate(
    model: &VelocityField,
    x0: Tensor<3>,
    cond: Tensor<2>,
    nfe: usize,
    slot: PotentialSlot,
) -> Tensor<3> {
    match slot {
        PotentialSlot::Generated => euler(model, x0, cond, nfe, |x| x),
        PotentialSlot::Zero => euler(model, zero_potential(x0), cond, nfe, zero_potential),
        PotentialSlot::Conditioned { target, weight } => {
            conditioned(model, x0, cond, nfe, target, weight)
        }
    }
}

fn euler(
    model: &VelocityField,
    x0: Tensor<3>,
    cond: Tensor<2>,
    nfe: usize,
    keep: impl Fn(Tensor<3>) -> Tensor<3>,
) -> Tensor<3> {
    let b = x0.dims()[0];
    let device = x0.device();
    let dt = 1.0 / nfe as f32;
    let mut x = x0;
    for i in 0..nfe {
        let sigma = Tensor::<1>::full([b], i as f32 * dt, &device);
        let v = model.forward_encoded(x.clone(), sigma, cond.clone());
        x = keep(x + v * dt);
    }
    x
}

fn conditioned(
    model: &VelocityField,
    x0: Tensor<3>,
    cond: Tensor<2>,
    nfe: usize,
    target: f32,
    weight: f32,
) -> Tensor<3> {
    let [b, _, t] = x0.dims();
    let device = x0.device();
    let dt = 1.0 / nfe as f32;
    let start = x0.clone().narrow(2, t - 1, 1);
    let path = |sigma: f32, y: f32| start.clone().mul_scalar(1.0 - sigma).add_scalar(sigma * y);
    let guided = weight != 0.0;
    let both_cond = if guided {
        Tensor::cat(vec![cond.clone(), cond.clone()], 0)
    } else {
        cond.clone()
    };
    let mut actions = x0.narrow(2, 0, t - 1);
    for i in 0..nfe {
        let sigma = i as f32 * dt;
        let x = Tensor::cat(vec![actions.clone(), path(sigma, target)], 2);
        let v = if guided {
            let away = Tensor::cat(vec![actions.clone(), path(sigma, 1.0 - target)], 2);
            let sig = Tensor::<1>::full([2 * b], sigma, &device);
            let v = model.forward_encoded(Tensor::cat(vec![x, away], 0), sig, both_cond.clone());
            let (toward, away) = (v.clone().narrow(0, 0, b), v.narrow(0, b, b));
            toward.clone() + (toward - away).mul_scalar(weight)
        } else {
            let sig = Tensor::<1>::full([b], sigma, &device);
            model.forward_encoded(x, sig, both_cond.clone())
        };
        actions = actions + v.narrow(2, 0, t - 1) * dt;
    }
    Tensor::cat(vec![actions, path(1.0, target)], 2)
}

/// `x` ([B, H, d_a + 1]) with its potential coordinate (the last of every token) set to 0.
pub fn zero_potential(x: Tensor<3>) -> Tensor<3> {
    let [b, h, t] = x.dims();
    let device = x.device();
    Tensor::cat(
        vec![x.narrow(2, 0, t - 1), Tensor::zeros([b, h, 1], &device)],
        2,
    )
}

/// Zeroes the potential coordinate of every token of a flat [.., H, d_a + 1] host buffer.
pub fn zero_potential_host(x: &mut [f32], token_dim: usize) {
    for token in x.chunks_mut(token_dim) {
        token[token_dim - 1] = 0.0;
    }
}
