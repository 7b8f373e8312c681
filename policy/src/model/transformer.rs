//! The transformer "action expert" over the H chunk tokens (appendix B.2): token = linear of
//! [a_k ; s_k] plus a learned position, conditioned on sigma and the context by adaLN-Zero.

use super::sigma_embedding;
use crate::config::PolicyConfig;
use burn::module::Param;
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{gelu, silu};
use burn::tensor::module::attention;
use burn::tensor::ops::AttentionModuleOptions;

#[derive(Module, Debug)]
pub struct Block {
    norm_attn: LayerNorm,
    qkv: Linear,
    attn_out: Linear,
    norm_mlp: LayerNorm,
    mlp_in: Linear,
    mlp_out: Linear,
}

#[derive(Module, Debug)]
pub struct ActionExpert {
    token_in: Linear,
    position: Param<Tensor<2>>,
    time_in: Linear,
    time_out: Linear,
    /// One projection of the conditioning for all blocks' (shift, scale, gate) x 2 and the final
    /// (shift, scale): a single matmul instead of depth + 1 small ones. Zero-initialized (adaLN-Zero).
    modulation: Linear,
    blocks: Vec<Block>,
    norm_out: LayerNorm,
    d_model: usize,
    heads: usize,
}

fn modulate(x: Tensor<3>, shift: Tensor<2>, scale: Tensor<2>) -> Tensor<3> {
    x * (scale.unsqueeze_dim::<3>(1) + 1.0) + shift.unsqueeze_dim::<3>(1)
}

impl ActionExpert {
    pub fn new(config: &PolicyConfig, device: &Device) -> Self {
        let d = config.d_model;
        let ln = |device| LayerNormConfig::new(d).with_bias(false).init(device);
        let blocks = (0..config.depth)
            .map(|_| Block {
                norm_attn: ln(device),
                qkv: LinearConfig::new(d, 3 * d).init(device),
                attn_out: LinearConfig::new(d, d).init(device),
                norm_mlp: ln(device),
                mlp_in: LinearConfig::new(d, config.mlp_ratio * d).init(device),
                mlp_out: LinearConfig::new(config.mlp_ratio * d, d).init(device),
            })
            .collect();
        Self {
            token_in: LinearConfig::new(config.token_dim(), d).init(device),
            position: Initializer::Normal {
                mean: 0.0,
                std: 0.02,
            }
            .init([config.horizon, d], device),
            time_in: LinearConfig::new(d, d).init(device),
            time_out: LinearConfig::new(d, d).init(device),
            modulation: LinearConfig::new(d, (6 * config.depth + 2) * d)
                .with_initializer(Initializer::Zeros)
                .init(device),
            blocks,
            norm_out: ln(device),
            d_model: d,
            heads: config.heads,
        }
    }

    /// `x`: [B, H, d_a + 1], `sigma`: [B], `cond`: [B, d] -> features [B, H, d].
    pub fn forward(&self, x: Tensor<3>, sigma: Tensor<1>, cond: Tensor<2>) -> Tensor<3> {
        let [b, h, _] = x.dims();
        let d = self.d_model;
        let nh = self.heads;
        let dk = d / nh;

        let t = self
            .time_out
            .forward(silu(self.time_in.forward(sigma_embedding(sigma, d))));
        let c = silu(t + cond);
        let mods = self
            .modulation
            .forward(c)
            .chunk(6 * self.blocks.len() + 2, 1);

        let mut z = self.token_in.forward(x) + self.position.val().unsqueeze_dim::<3>(0);
        for (i, block) in self.blocks.iter().enumerate() {
            let m = &mods[6 * i..6 * i + 6];
            let y = modulate(
                block.norm_attn.forward(z.clone()),
                m[0].clone(),
                m[1].clone(),
            );
            let qkv = block
                .qkv
                .forward(y)
                .reshape([b, h, 3, nh, dk])
                .permute([2, 0, 3, 1, 4]);
            let mut qkv = qkv
                .chunk(3, 0)
                .into_iter()
                .map(|t| t.reshape([b, nh, h, dk]));
            let (q, k, v) = (
                qkv.next().unwrap(),
                qkv.next().unwrap(),
                qkv.next().unwrap(),
            );
            let ctx = attention(q, k, v, None, None, AttentionModuleOptions::default());
            let ctx = ctx.swap_dims(1, 2).reshape([b, h, d]);
            z = z + block.attn_out.forward(ctx) * m[2].clone().unsqueeze_dim::<3>(1);

            let y = modulate(
                block.norm_mlp.forward(z.clone()),
                m[3].clone(),
                m[4].clone(),
            );
            let y = block.mlp_out.forward(gelu(block.mlp_in.forward(y)));
            z = z + y * m[5].clone().unsqueeze_dim::<3>(1);
        }
        let n = mods.len();
        modulate(
            self.norm_out.forward(z),
            mods[n - 2].clone(),
            mods[n - 1].clone(),
        )
    }
}
