//! The velocity field v_theta(x_sigma, sigma, c): a shared trunk with two separate linear heads,
//! an action head (d_model -> d_a) and a potential head (d_model -> 1), as appendix B.2.

mod context;
mod mlp;
mod transformer;

pub use context::ContextEncoder;
pub use mlp::{MlpTrunk, RESIDUAL_TOKEN_WIDTH, token_width};
pub use transformer::ActionExpert;

use crate::config::{Backbone, PolicyConfig, PotentialCoupling};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;

/// The network's input context c, already normalized.
#[derive(Debug, Clone)]
pub struct Context {
    /// [B, obs_dim]
    pub obs: Tensor<2>,
    /// [B] task (instruction) indices
    pub task: Tensor<1, Int>,
}

impl Context {
    /// From host rows: `obs` is [B, obs_dim] flat (already normalized), `task` is [B].
    pub fn from_host(obs: Vec<f32>, task: Vec<i64>, device: &Device) -> Self {
        let b = task.len();
        let obs_dim = obs.len() / b.max(1);
        Context {
            obs: Tensor::from_data(TensorData::new(obs, [b, obs_dim]), device),
            task: Tensor::from_data(TensorData::new(task, [b]), device),
        }
    }
}

impl Context {
    pub fn batch_size(&self) -> usize {
        self.obs.dims()[0]
    }
}

#[derive(Module, Debug)]
pub struct VelocityField {
    pub context: ContextEncoder,
    pub expert: Option<ActionExpert>,
    pub mlp: Option<MlpTrunk>,
    /// token features -> d_a, applied to every chunk token.
    pub action_head: Linear,
    /// token features -> 1, applied to every chunk token (the paper's ~1K-parameter head).
    pub potential_head: Linear,
    /// `PolicyConfig::potential_trains_trunk`: when false the potential head reads detached
    /// features, so its loss reaches only the head.
    pub potential_trains_trunk: bool,
    /// `PotentialCoupling::Readout` and `Separate`: the trunk's input has the potential
    /// coordinate at 0.
    pub potential_readout: bool,
    /// `PotentialCoupling::Separate`: the potential's own trunk; the potential head reads it.
    pub potential_trunk: Option<PotentialTrunk>,
}

/// The potential's own residual trunk over the chunk path, sigma and the action network's
/// context features (detached, so the potential's loss never reaches them).
#[derive(Module, Debug)]
pub struct PotentialTrunk {
    /// d_model -> potential_width.
    pub context: Linear,
    pub trunk: MlpTrunk,
}

impl PotentialTrunk {
    fn forward(&self, x: Tensor<3>, sigma: Tensor<1>, cond: Tensor<2>) -> Tensor<3> {
        self.trunk
            .forward(x, sigma, self.context.forward(cond.detach()))
    }
}

impl VelocityField {
    pub fn new(config: &PolicyConfig, device: &Device) -> Self {
        let (expert, mlp) = match config.backbone {
            Backbone::Transformer => (Some(ActionExpert::new(config, device)), None),
            Backbone::Mlp | Backbone::ResidualMlp => (None, Some(MlpTrunk::new(config, device))),
        };
        let features = token_width(config);
        let separate = config.potential_coupling == PotentialCoupling::Separate;
        let potential_config = config
            .clone()
            .with_backbone(Backbone::ResidualMlp)
            .with_d_model(config.potential_width);
        let potential_features = if separate {
            token_width(&potential_config)
        } else {
            features
        };
        Self {
            context: ContextEncoder::new(config, device),
            expert,
            mlp,
            action_head: LinearConfig::new(features, config.action_dim).init(device),
            potential_head: LinearConfig::new(potential_features, 1).init(device),
            potential_trains_trunk: config.potential_trains_trunk,
            potential_readout: config.potential_coupling != PotentialCoupling::Joint,
            potential_trunk: separate.then(|| PotentialTrunk {
                context: LinearConfig::new(config.d_model, config.potential_width).init(device),
                trunk: MlpTrunk::new(&potential_config, device),
            }),
        }
    }

    /// This network with the context encoder, trunk and action head of `actions` (a base of
    /// another potential shape); the potential's parts stay this network's.
    pub fn with_actions_of(self, actions: VelocityField) -> Self {
        VelocityField {
            context: actions.context,
            expert: actions.expert,
            mlp: actions.mlp,
            action_head: actions.action_head,
            ..self
        }
    }

    /// Parameters of the potential's own parts: its head, and its trunk where it has one.
    pub fn potential_params(&self) -> usize {
        self.potential_head.num_params()
            + self.potential_trunk.as_ref().map_or(0, |t| t.num_params())
    }

    /// Embeds the context once; a sampler reuses it for every Euler step.
    pub fn encode(&self, context: &Context) -> Tensor<2> {
        self.context
            .forward(context.obs.clone(), context.task.clone())
    }

    /// v_theta(x_sigma, sigma, c) for an already-encoded context.
    /// `x`: [B, H, d_a + 1], `sigma`: [B], `cond`: [B, d_model]. Returns [B, H, d_a + 1] with the
    /// action velocity in the first d_a coordinates and the potential velocity last.
    pub fn forward_encoded(&self, x: Tensor<3>, sigma: Tensor<1>, cond: Tensor<2>) -> Tensor<3> {
        let x = if self.potential_readout {
            zero_potential(x)
        } else {
            x
        };
        // The inputs are kept only for a potential trunk of its own.
        let own_potential = self
            .potential_trunk
            .as_ref()
            .map(|p| (p, x.clone(), sigma.clone(), cond.clone()));
        let features = match (&self.expert, &self.mlp) {
            (Some(expert), _) => expert.forward(x, sigma, cond),
            (None, Some(mlp)) => mlp.forward(x, sigma, cond),
            (None, None) => unreachable!("VelocityField always holds one backbone"),
        };
        let potential_features = match own_potential {
            Some((trunk, x, sigma, cond)) => trunk.forward(x, sigma, cond),
            None if self.potential_trains_trunk => features.clone(),
            None => features.clone().detach(),
        };
        let action = self.action_head.forward(features);
        let potential = self.potential_head.forward(potential_features);
        Tensor::cat(vec![action, potential], 2)
    }

    /// v_theta(x_sigma, sigma, c).
    pub fn forward(&self, x: Tensor<3>, sigma: Tensor<1>, context: &Context) -> Tensor<3> {
        let cond = self.encode(context);
        self.forward_encoded(x, sigma, cond)
    }
}

/// Sinusoidal embedding of the flow time sigma in [0, 1] -> [B, dim].
pub fn sigma_embedding(sigma: Tensor<1>, dim: usize) -> Tensor<2> {
    let device = sigma.device();
    let half = dim / 2;
    // Frequencies from 1 to 1000 (geometric), as transformer time embeddings with sigma scaled
    // to [0, 1000].
    let freqs: Vec<f32> = (0..half)
        .map(|i| 1000f32.powf(-(i as f32) / half.max(1) as f32) * 1000.0)
        .collect();
    let freqs =
        Tensor::<1>::from_data(TensorData::new(freqs, [half]), &device).unsqueeze_dim::<2>(0);
    let angles = sigma.unsqueeze_dim::<2>(1).matmul(freqs);
    Tensor::cat(vec![angles.clone().sin(), angles.cos()], 1)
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
