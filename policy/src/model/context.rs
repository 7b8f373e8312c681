//! The context encoder: observation MLP plus an instruction (task) embedding -> [B, d_model].

use crate::config::PolicyConfig;
use burn::nn::{Embedding, EmbeddingConfig, Initializer, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::silu;

#[derive(Module, Debug)]
pub struct ContextEncoder {
    obs_in: Linear,
    obs_out: Linear,
    task: Embedding,
}

impl ContextEncoder {
    pub fn new(config: &PolicyConfig, device: &Device) -> Self {
        let d = config.d_model;
        Self {
            obs_in: LinearConfig::new(config.obs_dim, d).init(device),
            obs_out: LinearConfig::new(d, d).init(device),
            task: EmbeddingConfig::new(config.tasks.len(), d)
                .with_initializer(Initializer::Normal {
                    mean: 0.0,
                    std: 0.1,
                })
                .init(device),
        }
    }

    pub fn forward(&self, obs: Tensor<2>, task: Tensor<1, Int>) -> Tensor<2> {
        let b = obs.dims()[0];
        let h = self.obs_out.forward(silu(self.obs_in.forward(obs)));
        let t = self
            .task
            .forward(task.reshape([b, 1]))
            .reshape([b, h.dims()[1]]);
        h + t
    }
}
