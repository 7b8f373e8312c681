//! The flow path and its integration (section 2.2, paper convention): x_sigma = (1 - sigma) x0 +
//! sigma x1, u = x1 - x0, integrated sigma: 0 -> 1 with Euler steps.

use crate::model::VelocityField;
// The potential slot belongs to the token layout, the model's; the flows reach it from here.
pub use crate::model::{zero_potential, zero_potential_host};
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

/// Integrates dx/dsigma = v(x, sigma, c) from sigma = 0 to 1 with `nfe` Euler steps, starting
/// from `x0`; `cond` is the encoded context ([B, d_model]), computed once for all steps.
pub fn euler_integrate(
    model: &VelocityField,
    x0: Tensor<3>,
    cond: Tensor<2>,
    nfe: usize,
) -> Tensor<3> {
    integrate(model, x0, cond, nfe, true)
}

/// [`euler_integrate`], or, with `with_potential` false (the BC-style flows, which have no
/// potential coordinate: DESIGN.md), the same with the potential slot held at 0 throughout, so
/// neither the noise nor the untrained potential head ever reaches the trunk.
pub fn integrate(
    model: &VelocityField,
    x0: Tensor<3>,
    cond: Tensor<2>,
    nfe: usize,
    with_potential: bool,
) -> Tensor<3> {
    let b = x0.dims()[0];
    let device = x0.device();
    let dt = 1.0 / nfe as f32;
    let keep = |x: Tensor<3>| if with_potential { x } else { zero_potential(x) };
    let mut x = flow_start(model, x0, with_potential);
    for i in 0..nfe {
        let sigma = Tensor::<1>::full([b], i as f32 * dt, &device);
        let v = model.forward_encoded(x.clone(), sigma, cond.clone());
        x = keep(x + v * dt);
    }
    x
}

/// Where the integration starts from the noise `x0`: as is for the joint flow, with the
/// potential coordinate at 0 for a flow without a potential (held there) and for a read-out
/// potential (which then accumulates `v^(s)` along the action path).
pub fn flow_start(model: &VelocityField, x0: Tensor<3>, with_potential: bool) -> Tensor<3> {
    if with_potential && !model.potential_readout {
        x0
    } else {
        zero_potential(x0)
    }
}
