//! The MLP variants: the flattened chunk, sigma and the context in, one feature vector per
//! chunk step out (so the same two heads apply). `Mlp` is a plain stack of layers whose output
//! layer emits d_model features per step; `ResidualMlp` is a stack of pre-norm residual blocks
//! (LayerNorm, d -> mlp_ratio * d -> d) with a narrow per-step output of at most
//! [`RESIDUAL_TOKEN_WIDTH`], so its compute goes into depth and width instead of the output.

use super::sigma_embedding;
use crate::config::{Backbone, PolicyConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::silu;

/// Features per chunk step out of the residual trunk (the heads' input width), or d_model where
/// that is narrower (a tiny trunk stays tiny).
pub const RESIDUAL_TOKEN_WIDTH: usize = 64;

/// z + W2 silu(W1 LN(z)).
#[derive(Module, Debug)]
pub struct ResidualBlock {
    norm: LayerNorm,
    expand: Linear,
    project: Linear,
}

impl ResidualBlock {
    fn forward(&self, z: Tensor<2>) -> Tensor<2> {
        let h = silu(self.expand.forward(self.norm.forward(z.clone())));
        z + self.project.forward(h)
    }
}

#[derive(Module, Debug)]
pub struct MlpTrunk {
    input: Linear,
    /// The plain variant's hidden layers (empty for the residual one).
    hidden: Vec<Linear>,
    /// The residual variant's blocks (empty for the plain one).
    blocks: Vec<ResidualBlock>,
    norm_out: Option<LayerNorm>,
    /// d_model -> H * token width: one feature vector per chunk step for the shared heads.
    output: Linear,
    horizon: usize,
    d_model: usize,
    token_width: usize,
}

/// Width of the per-step features a trunk of `config` emits.
pub fn token_width(config: &PolicyConfig) -> usize {
    match config.backbone {
        Backbone::ResidualMlp => RESIDUAL_TOKEN_WIDTH.min(config.d_model),
        Backbone::Mlp | Backbone::Transformer => config.d_model,
    }
}

impl MlpTrunk {
    pub fn new(config: &PolicyConfig, device: &Device) -> Self {
        let d = config.d_model;
        let h = config.horizon;
        let residual = config.backbone == Backbone::ResidualMlp;
        let tw = token_width(config);
        // Input: flattened chunk, sigma embedding (d), and the context (d).
        let d_in = h * config.token_dim() + 2 * d;
        let (hidden, blocks) = if residual {
            let blocks = (0..config.depth)
                .map(|_| ResidualBlock {
                    norm: LayerNormConfig::new(d).init(device),
                    expand: LinearConfig::new(d, config.mlp_ratio * d).init(device),
                    project: LinearConfig::new(config.mlp_ratio * d, d).init(device),
                })
                .collect();
            (Vec::new(), blocks)
        } else {
            let hidden = (1..config.depth)
                .map(|_| LinearConfig::new(d, d).init(device))
                .collect();
            (hidden, Vec::new())
        };
        Self {
            input: LinearConfig::new(d_in, d).init(device),
            hidden,
            blocks,
            norm_out: residual.then(|| LayerNormConfig::new(d).init(device)),
            output: LinearConfig::new(d, h * tw).init(device),
            horizon: h,
            d_model: d,
            token_width: tw,
        }
    }

    pub fn forward(&self, x: Tensor<3>, sigma: Tensor<1>, cond: Tensor<2>) -> Tensor<3> {
        let [b, h, t] = x.dims();
        let s = sigma_embedding(sigma, self.d_model);
        let mut z = self
            .input
            .forward(Tensor::cat(vec![x.reshape([b, h * t]), s, cond], 1));
        if self.norm_out.is_none() {
            z = silu(z);
        }
        for layer in &self.hidden {
            z = silu(layer.forward(z));
        }
        for block in &self.blocks {
            z = block.forward(z);
        }
        if let Some(norm) = &self.norm_out {
            z = silu(norm.forward(z));
        }
        silu(self.output.forward(z)).reshape([b, self.horizon, self.token_width])
    }
}
