//! The small MLP variant: the flattened chunk, sigma and the context in, one feature vector per
//! chunk step out (so the same two heads apply).

use super::sigma_embedding;
use crate::config::PolicyConfig;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::silu;

#[derive(Module, Debug)]
pub struct MlpTrunk {
    input: Linear,
    hidden: Vec<Linear>,
    /// d_model -> H * d_model: one feature vector per chunk step for the shared heads.
    output: Linear,
    horizon: usize,
    d_model: usize,
}

impl MlpTrunk {
    pub fn new(config: &PolicyConfig, device: &Device) -> Self {
        let d = config.d_model;
        let h = config.horizon;
        // Input: flattened chunk, sigma embedding (d), and the context (d).
        let d_in = h * config.token_dim() + 2 * d;
        Self {
            input: LinearConfig::new(d_in, d).init(device),
            hidden: (1..config.depth)
                .map(|_| LinearConfig::new(d, d).init(device))
                .collect(),
            output: LinearConfig::new(d, h * d).init(device),
            horizon: h,
            d_model: d,
        }
    }

    pub fn forward(&self, x: Tensor<3>, sigma: Tensor<1>, cond: Tensor<2>) -> Tensor<3> {
        let [b, h, t] = x.dims();
        let s = sigma_embedding(sigma, self.d_model);
        let mut z = silu(
            self.input
                .forward(Tensor::cat(vec![x.reshape([b, h * t]), s, cond], 1)),
        );
        for layer in &self.hidden {
            z = silu(layer.forward(z));
        }
        silu(self.output.forward(z)).reshape([b, self.horizon, self.d_model])
    }
}
