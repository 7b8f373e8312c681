//! The separate critic of the IDQL and FQL baselines (appendix B.4, B.5): twin Q(c, a) over the
//! whole action chunk and V(c), built from the policy's own backbone pieces (the context
//! encoder, and the transformer action expert or the MLP trunk over the chunk tokens), with the
//! IQL expectile loss, the chunk-level TD target and the soft (EMA) target update.
//!
//! This is what ForesightFlow does without: its "critic" is the ~d_model-parameter potential
//! head (Table 4). Everything here is extra parameters and extra training compute.

use crate::config::{Backbone, PolicyConfig};
use crate::model::{ActionExpert, Context, ContextEncoder, MlpTrunk, token_width};
use burn::config::Config;
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::silu;

/// Size and training constants of the critic. The network defaults match the policy's default
/// backbone (the paper's critics are a smaller transformer on a large encoder, Table 12/13).
/// The network's shape can follow the policy's instead: no `backbone`, or 0 for `d_model`,
/// `depth`, `heads` or `mlp_ratio`, is the policy's ([`CriticConfig::for_policy`]).
#[derive(Config, Debug, PartialEq)]
pub struct CriticConfig {
    /// The chunk network; none: the policy's.
    #[config(default = "Some(Backbone::Transformer)")]
    pub backbone: Option<Backbone>,
    /// Width (0: the policy's).
    #[config(default = 64)]
    pub d_model: usize,
    /// Blocks or hidden layers (0: the policy's).
    #[config(default = 2)]
    pub depth: usize,
    /// Attention heads of a transformer critic (0: the policy's when it is a transformer too,
    /// else 1).
    #[config(default = 4)]
    pub heads: usize,
    /// Feed-forward width as a multiple of d_model (0: the policy's).
    #[config(default = 2)]
    pub mlp_ratio: usize,
    /// Expectile tau of the V regression (IQL); 0.5 is plain regression to the mean.
    #[config(default = 0.7)]
    pub expectile: f64,
    /// Per-step discount gamma (Table 13: 0.99). A chunk of H steps is discounted by gamma^H.
    #[config(default = 0.99)]
    pub gamma: f64,
    /// Target-Q EMA rate (Table 13: 0.005): target <- (1 - rate) target + rate Q.
    #[config(default = 0.005)]
    pub target_ema: f64,
    #[config(default = 3e-4)]
    pub learning_rate: f64,
    /// AdamW weight decay (Table 12: 1e-4).
    #[config(default = 1e-4)]
    pub weight_decay: f64,
    /// Global gradient-norm clip; 0 disables it.
    #[config(default = 1.0)]
    pub grad_clip: f64,
}

impl CriticConfig {
    /// The network shape that follows the policy's: this config with no backbone, and 0 for
    /// the width, depth, heads and feed-forward ratio (the learner's `[baselines.*.critic]`
    /// default).
    pub fn following_the_policy(self) -> Self {
        self.with_backbone(None)
            .with_d_model(0)
            .with_depth(0)
            .with_heads(0)
            .with_mlp_ratio(0)
    }

    /// This config with the shape it leaves to the policy taken from `policy`: its backbone,
    /// width, depth and feed-forward ratio, and its heads when both are transformers (1 head
    /// otherwise). Set values stay as they are.
    pub fn for_policy(&self, policy: &PolicyConfig) -> Self {
        let pick = |v: usize, policy: usize| if v == 0 { policy } else { v };
        let backbone = self.backbone.unwrap_or(policy.backbone);
        let policy_heads = if backbone == Backbone::Transformer && policy.backbone == backbone {
            policy.heads
        } else {
            1
        };
        self.clone()
            .with_backbone(Some(backbone))
            .with_d_model(pick(self.d_model, policy.d_model))
            .with_depth(pick(self.depth, policy.depth))
            .with_heads(pick(self.heads, policy_heads))
            .with_mlp_ratio(pick(self.mlp_ratio, policy.mlp_ratio))
    }

    /// The policy config the critic's backbone pieces are built from: the policy's interface
    /// (obs_dim, action_dim, horizon, tasks) with the critic's own width and depth
    /// ([`CriticConfig::for_policy`]).
    pub fn trunk(&self, policy: &PolicyConfig) -> PolicyConfig {
        let critic = self.for_policy(policy);
        policy
            .clone()
            .with_backbone(critic.backbone.unwrap_or(policy.backbone))
            .with_d_model(critic.d_model)
            .with_depth(critic.depth)
            .with_heads(critic.heads)
            .with_mlp_ratio(critic.mlp_ratio)
    }

    /// The discount of one whole chunk, gamma^H.
    pub fn chunk_discount(&self, horizon: usize) -> f64 {
        self.gamma.powi(horizon as i32)
    }

    /// Checks a config ready to train: its shape set ([`CriticConfig::for_policy`] sets what
    /// it leaves to the policy) and its constants in range.
    pub fn validate(&self) -> anyhow::Result<()> {
        let Some(backbone) = self.backbone else {
            anyhow::bail!(
                "critic config: no `backbone` (none is the policy's: `CriticConfig::for_policy`)"
            );
        };
        anyhow::ensure!(
            self.d_model > 0 && self.depth > 0 && self.heads > 0 && self.mlp_ratio > 0,
            "critic config: `d_model`, `depth`, `heads` and `mlp_ratio` must be > 0 (0 is the \
             policy's: `CriticConfig::for_policy`)"
        );
        anyhow::ensure!(
            backbone != Backbone::Transformer || self.d_model.is_multiple_of(self.heads),
            "critic config: `d_model` ({}) must be divisible by `heads` ({})",
            self.d_model,
            self.heads
        );
        anyhow::ensure!(
            self.expectile > 0.0 && self.expectile < 1.0,
            "critic config: `expectile` must be in (0, 1), got {}",
            self.expectile
        );
        anyhow::ensure!(
            self.gamma > 0.0 && self.gamma <= 1.0,
            "critic config: `gamma` must be in (0, 1], got {}",
            self.gamma
        );
        anyhow::ensure!(
            self.target_ema > 0.0 && self.target_ema <= 1.0,
            "critic config: `target_ema` must be in (0, 1], got {}",
            self.target_ema
        );
        Ok(())
    }
}

/// Q(c, a): the context encoder, the chunk network (action expert or MLP trunk) over the H
/// action tokens, mean-pooled, concatenated with the encoded context and mapped to a scalar.
#[derive(Module, Debug)]
pub struct QNetwork {
    context: ContextEncoder,
    expert: Option<ActionExpert>,
    mlp: Option<MlpTrunk>,
    head_in: Linear,
    head_out: Linear,
}

impl QNetwork {
    pub fn new(policy: &PolicyConfig, critic: &CriticConfig, device: &Device) -> Self {
        let trunk = critic.trunk(policy);
        let d = trunk.d_model;
        let (expert, mlp) = match trunk.backbone {
            Backbone::Transformer => (Some(ActionExpert::new(&trunk, device)), None),
            Backbone::Mlp | Backbone::ResidualMlp => (None, Some(MlpTrunk::new(&trunk, device))),
        };
        Self {
            context: ContextEncoder::new(&trunk, device),
            expert,
            mlp,
            head_in: LinearConfig::new(token_width(&trunk) + d, d).init(device),
            head_out: LinearConfig::new(d, 1).init(device),
        }
    }

    /// `actions`: [B, H, d_a] normalized chunks -> Q: [B].
    pub fn forward(&self, actions: Tensor<3>, context: &Context) -> Tensor<1> {
        let [b, h, _] = actions.dims();
        let device = actions.device();
        let cond = self
            .context
            .forward(context.obs.clone(), context.task.clone());
        // The chunk networks take endpoint tokens [a_k ; s_k] and a flow time: the critic feeds
        // the clean chunk (sigma = 1) with the potential slot at 0.
        let x = Tensor::cat(vec![actions, Tensor::zeros([b, h, 1], &device)], 2);
        let sigma = Tensor::<1>::ones([b], &device);
        let features = match (&self.expert, &self.mlp) {
            (Some(expert), _) => expert.forward(x, sigma, cond.clone()),
            (None, Some(mlp)) => mlp.forward(x, sigma, cond.clone()),
            (None, None) => unreachable!("QNetwork always holds one chunk network"),
        };
        let d = features.dims()[2];
        let pooled = features.mean_dim(1).reshape([b, d]);
        let z = silu(self.head_in.forward(Tensor::cat(vec![pooled, cond], 1)));
        self.head_out.forward(z).reshape([b])
    }
}

/// Two independently initialized Q networks (pessimism through their minimum).
#[derive(Module, Debug)]
pub struct TwinQ {
    pub q1: QNetwork,
    pub q2: QNetwork,
}

impl TwinQ {
    pub fn new(policy: &PolicyConfig, critic: &CriticConfig, device: &Device) -> Self {
        Self {
            q1: QNetwork::new(policy, critic, device),
            q2: QNetwork::new(policy, critic, device),
        }
    }

    pub fn forward(&self, actions: Tensor<3>, context: &Context) -> (Tensor<1>, Tensor<1>) {
        (
            self.q1.forward(actions.clone(), context),
            self.q2.forward(actions, context),
        )
    }

    /// min(Q1, Q2): [B].
    pub fn min(&self, actions: Tensor<3>, context: &Context) -> Tensor<1> {
        let (a, b) = self.forward(actions, context);
        a.min_pair(b)
    }
}

/// V(c): the context encoder and a two-layer head.
#[derive(Module, Debug)]
pub struct ValueNetwork {
    context: ContextEncoder,
    hidden: Linear,
    out: Linear,
}

impl ValueNetwork {
    pub fn new(policy: &PolicyConfig, critic: &CriticConfig, device: &Device) -> Self {
        let trunk = critic.trunk(policy);
        let d = trunk.d_model;
        Self {
            context: ContextEncoder::new(&trunk, device),
            hidden: LinearConfig::new(d, d).init(device),
            out: LinearConfig::new(d, 1).init(device),
        }
    }

    /// V: [B].
    pub fn forward(&self, context: &Context) -> Tensor<1> {
        let b = context.batch_size();
        let c = self
            .context
            .forward(context.obs.clone(), context.task.clone());
        self.out
            .forward(silu(self.hidden.forward(silu(c))))
            .reshape([b])
    }
}

/// L_2^tau(u) = |tau - 1(u < 0)| u^2 averaged over the batch, u = Q(c, a) - V(c) (IQL, Kostrikov
/// et al. 2022, Eq. 5): an upper expectile of Q under the data's actions. Returns [1].
pub fn expectile_loss(diff: Tensor<1>, tau: f64) -> Tensor<1> {
    // weight = tau where u >= 0, 1 - tau where u < 0.
    let negative = diff.clone().detach().lower_elem(0.0).float();
    let weight = negative.mul_scalar(1.0 - 2.0 * tau).add_scalar(tau);
    (weight * diff.powi_scalar(2)).mean()
}

/// y = R + gamma^H (1 - done) V'(c') (IQL Eq. 6 at chunk level, as in Q-chunking): `reward` is
/// the chunk's discounted reward, `next_value` the value of the context after the chunk.
pub fn td_target(
    reward: Tensor<1>,
    done: Tensor<1>,
    next_value: Tensor<1>,
    chunk_discount: f64,
) -> Tensor<1> {
    reward + (done.neg() + 1.0) * next_value.mul_scalar(chunk_discount)
}

/// Mean squared error of `q` against a target: [1].
pub fn mse(q: Tensor<1>, target: Tensor<1>) -> Tensor<1> {
    (q - target).powi_scalar(2).mean()
}

/// Collects every float parameter as host values, in visiting order.
struct Collect(Vec<Vec<f32>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(
            param
                .val()
                .into_data()
                .try_into_vec::<f32>()
                .expect("f32 parameters"),
        );
    }
}

/// target <- (1 - rate) target + rate source, parameter by parameter.
struct SoftUpdate {
    source: std::vec::IntoIter<Vec<f32>>,
    rate: f32,
}

impl ModuleMapper for SoftUpdate {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let src = self
            .source
            .next()
            .expect("target network has the source's structure");
        param.map(|old| {
            let new = Tensor::<D>::from_data(TensorData::new(src, old.shape()), &old.device());
            old * (1.0 - self.rate) + new * self.rate
        })
    }
}

/// The target-network update theta' <- (1 - rate) theta' + rate theta (Table 13's target EMA).
/// `target` stays on its own device; `source` may be on the autodiff device.
pub fn soft_update<M: Module>(target: M, source: &M, rate: f32) -> M {
    let mut collect = Collect(Vec::new());
    source.visit(&mut collect);
    target.map(&mut SoftUpdate {
        source: collect.0.into_iter(),
        rate,
    })
}

/// Every float parameter as host values (for tests and checks).
pub fn parameters_of<M: Module>(module: &M) -> Vec<Vec<f32>> {
    let mut collect = Collect(Vec::new());
    module.visit(&mut collect);
    collect.0
}

/// A tensor of one value as f32.
pub(crate) fn scalar(t: Tensor<1>) -> anyhow::Result<f32> {
    Ok(t.into_data()
        .try_into_vec::<f32>()?
        .first()
        .copied()
        .unwrap_or(f32::NAN))
}
