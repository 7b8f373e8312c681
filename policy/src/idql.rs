//! IDQL (Hansen-Estruch et al. 2023) on our backbone (appendix B.4): a separate IQL critic (twin
//! Q(c, a) and V(c), expectile regression for V, TD for Q on chunk rewards from the stage labels),
//! trained first; a flow policy (the policy trainer with objective `bc`, no potential) trained
//! with IQL-style advantage weighting, w = min(M, exp(beta (min Q(c, a) - V(c)))) on its
//! action loss ([`advantage_weights`], beta = 1 as Table 12), so IDQL at K = 1 is not plain BC;
//! and inference that draws K candidates from the flow and executes the one with the highest Q,
//! or resamples them with IDQL's exponential importance weights.

use crate::batch::Batch;
use crate::config::PolicyConfig;
use crate::critic::{
    CriticConfig, TwinQ, ValueNetwork, expectile_loss, mse, scalar, soft_update, td_target,
};
use crate::sampler::{Decision, Policy, observation_context, select_best};
use crate::trainer::{context_tensors, seeded_init};
use crate::transitions::TransitionBatch;
use burn::config::Config;
use burn::module::Module;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// How IDQL picks among its K candidates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Selection {
    /// argmax_k min(Q1, Q2)(c, a_k): the greedy rule of the paper's comparison.
    MaxQ,
    /// Draw k with probability proportional to exp(beta (Q_k - V(c))), IDQL's importance
    /// resampling with the exponential weight (Table 12: beta = 1). V(c) is the same for every
    /// candidate of one context, so it cancels in the normalization.
    Resample { beta: f64 },
}

#[derive(Config, Debug, PartialEq)]
pub struct IdqlConfig {
    pub critic: CriticConfig,
    #[config(default = "Selection::MaxQ")]
    pub selection: Selection,
    /// beta of the actor's advantage weight exp(beta A) (Table 12: 1); 0 trains plain BC.
    #[config(default = 1.0)]
    pub actor_beta: f64,
    /// Clip M of the actor's advantage weight (the same M as ForesightFlow's AWR weight).
    #[config(default = 20.0)]
    pub actor_weight_clip: f64,
}

/// The IQL critic: twin Q and V, trained together (their losses touch disjoint parameters).
#[derive(Module, Debug)]
pub struct IqlCritic {
    pub q: TwinQ,
    pub v: ValueNetwork,
}

impl IqlCritic {
    pub fn new(policy: &PolicyConfig, critic: &CriticConfig, device: &Device) -> Self {
        Self {
            q: TwinQ::new(policy, critic, device),
            v: ValueNetwork::new(policy, critic, device),
        }
    }
}

/// IQL-style advantage weights of the data chunks of `batch` for the actor (appendix B.4):
/// w = min(clip, exp(beta (min(Q1, Q2)(c, a) - V(c)))), [B], without gradient.
pub fn advantage_weights(
    critic: &IqlCritic,
    batch: &Batch,
    horizon: usize,
    action_dim: usize,
    beta: f64,
    clip: f64,
    device: &Device,
) -> anyhow::Result<Vec<f32>> {
    let b = batch.size;
    let ctx = context_tensors(batch, device);
    let actions = Tensor::<3>::from_data(
        TensorData::new(batch.actions.clone(), [b, horizon, action_dim]),
        device,
    );
    let q = host(critic.q.min(actions, &ctx))?;
    let v = host(critic.v.forward(&ctx))?;
    Ok(q.iter()
        .zip(&v)
        .map(|(q, v)| (beta * (q - v) as f64).exp().min(clip) as f32)
        .collect())
}

/// What one IQL step measured.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct IqlStats {
    pub step: u64,
    pub v_loss: f32,
    pub q_loss: f32,
    /// Batch means of min(Q1, Q2) on the data actions, of V(c) and of the TD target.
    pub mean_q: f32,
    pub mean_v: f32,
    pub mean_target: f32,
}

pub(crate) fn critic_optimizer(config: &CriticConfig) -> ModuleOptimizer {
    let mut adam = AdamWConfig::new()
        .with_beta_1(0.9)
        .with_beta_2(0.95)
        .with_epsilon(1e-8)
        .with_weight_decay(config.weight_decay as f32);
    if config.grad_clip > 0.0 {
        adam = adam.with_grad_clipping(Some(GradientClippingConfig::Norm(config.grad_clip as f32)));
    }
    adam.init()
}

pub(crate) fn host(t: Tensor<1>) -> anyhow::Result<Vec<f32>> {
    Ok(t.into_data().try_into_vec::<f32>()?)
}

pub(crate) fn mean(v: &[f32]) -> f32 {
    v.iter().sum::<f32>() / v.len().max(1) as f32
}

/// Checks that a transition batch fits the policy's shapes.
pub(crate) fn check_batch(config: &PolicyConfig, t: &TransitionBatch) -> anyhow::Result<()> {
    let b = t.batch.size;
    anyhow::ensure!(b > 0, "empty batch");
    anyhow::ensure!(
        t.batch.actions.len() == b * config.horizon * config.action_dim
            && t.batch.obs.len() == b * config.obs_dim
            && t.next_obs.len() == b * config.obs_dim
            && t.reward.len() == b
            && t.done.len() == b,
        "transition batch does not match the policy (B={b}, H={}, d_a={}, obs_dim={})",
        config.horizon,
        config.action_dim,
        config.obs_dim
    );
    Ok(())
}

/// Trains the IQL critic on transitions; independent of the policy's training.
pub struct IqlTrainer {
    /// The policy's interface (obs_dim, action_dim, horizon, tasks).
    pub policy_config: PolicyConfig,
    pub config: CriticConfig,
    /// On the autodiff device.
    pub critic: IqlCritic,
    /// The target twin Q for V's regression, on the plain device.
    pub target: TwinQ,
    pub optimizer: ModuleOptimizer,
    pub step: u64,
    pub device: Device,
}

impl IqlTrainer {
    pub fn new(policy_config: &PolicyConfig, config: CriticConfig) -> anyhow::Result<Self> {
        policy_config.validate()?;
        config.validate()?;
        let device = crate::device::current();
        let critic = seeded_init(&device, policy_config.seed.wrapping_add(0x1d91), || {
            IqlCritic::new(policy_config, &config, &device.clone().autodiff())
        });
        let target = critic.q.valid();
        Ok(Self {
            policy_config: policy_config.clone(),
            optimizer: critic_optimizer(&config),
            config,
            critic,
            target,
            step: 0,
            device,
        })
    }

    /// One IQL step: V by expectile regression towards min target-Q(c, a) (IQL Eq. 5); both Q
    /// by TD towards R + gamma^H (1 - done) V(c') (IQL Eq. 6); then the target EMA.
    pub fn train_step(&mut self, t: &TransitionBatch) -> anyhow::Result<IqlStats> {
        let cfg = &self.policy_config;
        check_batch(cfg, t)?;
        let (b, h, da) = (t.batch.size, cfg.horizon, cfg.action_dim);
        let plain = self.device.clone();
        let dev = self.device.clone().autodiff();

        // Targets, without gradient: min of the target twins on the data action, and V(c').
        let ctx_p = context_tensors(&t.batch, &plain);
        let actions_p =
            Tensor::<3>::from_data(TensorData::new(t.batch.actions.clone(), [b, h, da]), &plain);
        let q_hat = host(self.target.min(actions_p, &ctx_p))?;
        let v_next = host(self.critic.v.valid().forward(&t.next_context(&plain)))?;
        let y = host(td_target(
            Tensor::from_data(TensorData::new(t.reward.clone(), [b]), &plain),
            Tensor::from_data(TensorData::new(t.done.clone(), [b]), &plain),
            Tensor::from_data(TensorData::new(v_next, [b]), &plain),
            self.config.chunk_discount(h),
        ))?;

        let ctx = context_tensors(&t.batch, &dev);
        let actions =
            Tensor::<3>::from_data(TensorData::new(t.batch.actions.clone(), [b, h, da]), &dev);
        let q_hat_t = Tensor::<1>::from_data(TensorData::new(q_hat.clone(), [b]), &dev);
        let y_t = Tensor::<1>::from_data(TensorData::new(y.clone(), [b]), &dev);
        let v = self.critic.v.forward(&ctx);
        let v_loss = expectile_loss(q_hat_t - v.clone(), self.config.expectile);
        let (q1, q2) = self.critic.q.forward(actions, &ctx);
        let q_loss = mse(q1, y_t.clone()) + mse(q2, y_t);
        let total = v_loss.clone() + q_loss.clone();
        let (v_loss, q_loss) = (scalar(v_loss)?, scalar(q_loss)?);
        anyhow::ensure!(
            v_loss.is_finite() && q_loss.is_finite(),
            "IQL loss became non-finite at step {}",
            self.step
        );
        let mean_v = mean(&host(v.detach())?);
        let grads = GradientsParams::from_grads(total.backward(), &self.critic);
        self.critic = self
            .optimizer
            .step(self.config.learning_rate, self.critic.clone(), grads);
        self.target = soft_update(
            self.target.clone(),
            &self.critic.q,
            self.config.target_ema as f32,
        );
        self.step += 1;
        Ok(IqlStats {
            step: self.step,
            v_loss,
            q_loss,
            mean_q: mean(&q_hat),
            mean_v,
            mean_target: mean(&y),
        })
    }

    /// The trained critic, for inference.
    pub fn critic(&self) -> IqlCritic {
        self.critic.valid()
    }
}

/// IDQL importance weights exp(beta (Q_k - V)) normalized over the candidates (V cancels), as
/// probabilities; non-finite scores get probability 0.
pub fn resample_probabilities(q: &[f32], beta: f64) -> Vec<f64> {
    let max = q
        .iter()
        .filter(|v| v.is_finite())
        .fold(f32::NEG_INFINITY, |m, &v| m.max(v)) as f64;
    let w: Vec<f64> = q
        .iter()
        .map(|&v| {
            if v.is_finite() {
                (beta * (v as f64 - max)).exp()
            } else {
                0.0
            }
        })
        .collect();
    let total: f64 = w.iter().sum();
    if total > 0.0 && total.is_finite() {
        w.iter().map(|x| x / total).collect()
    } else {
        vec![1.0 / q.len().max(1) as f64; q.len()]
    }
}

/// Draws an index from `probabilities`.
pub fn draw_index(probabilities: &[f64], rng: &mut impl Rng) -> usize {
    let u: f64 = rng.random();
    let mut acc = 0.0;
    for (k, p) in probabilities.iter().enumerate() {
        acc += p;
        if u < acc {
            return k;
        }
    }
    probabilities.len().saturating_sub(1)
}

/// An IDQL policy: the BC flow samples, the critic chooses.
#[derive(Debug, Clone)]
pub struct IdqlPolicy {
    pub flow: Policy,
    pub critic: IqlCritic,
    pub config: IdqlConfig,
}

impl IdqlPolicy {
    pub fn new(flow: Policy, critic: IqlCritic, config: IdqlConfig) -> Self {
        Self {
            flow,
            critic,
            config,
        }
    }

    /// K candidate chunks from the flow for the given noise, normalized: [K, H, d_a].
    pub fn candidates(&self, obs: &[f32], task: usize, noise: &[f32]) -> anyhow::Result<Tensor<3>> {
        let da = self.flow.config.action_dim;
        let ends = self.flow.sample_endpoints(obs, task, noise)?;
        Ok(ends.narrow(2, 0, da))
    }

    /// min(Q1, Q2)(c, a_k) of normalized candidate chunks [K, H, d_a].
    pub fn q_values(
        &self,
        obs: &[f32],
        task: usize,
        chunks: Tensor<3>,
    ) -> anyhow::Result<Vec<f32>> {
        let k = chunks.dims()[0];
        let ctx = observation_context(
            &self.flow.normalizer,
            &self.flow.config,
            obs,
            task,
            k,
            &self.flow.device,
        )?;
        host(self.critic.q.min(chunks, &ctx))
    }

    /// One decision from the given noise (K = noise / (H (d_a + 1))). With K = 1 the critic is
    /// not run (there is nothing to choose) and `scores` is empty; `potential` is always empty
    /// (IDQL has no potential). `rng` is used only by [`Selection::Resample`].
    pub fn decide_with_noise(
        &self,
        obs: &[f32],
        task: usize,
        noise: &[f32],
        rng: &mut impl Rng,
    ) -> anyhow::Result<Decision> {
        let chunks = self.candidates(obs, task, noise)?;
        let k = chunks.dims()[0];
        let (scores, chosen) = if k == 1 {
            (Vec::new(), 0)
        } else {
            let q = self.q_values(obs, task, chunks.clone())?;
            let chosen = match self.config.selection {
                Selection::MaxQ => select_best(&q),
                Selection::Resample { beta } => draw_index(&resample_probabilities(&q, beta), rng),
            };
            (q, chosen)
        };
        Decision::from_candidates(
            chunks,
            chosen,
            scores,
            &self.flow.config,
            &self.flow.normalizer,
            obs,
        )
    }

    pub fn decide(
        &self,
        obs: &[f32],
        task: usize,
        k: usize,
        rng: &mut impl Rng,
    ) -> anyhow::Result<Decision> {
        anyhow::ensure!(k >= 1, "best-of-K needs K >= 1, got {k}");
        let noise = self.flow.draw_noise(rng, k);
        self.decide_with_noise(obs, task, &noise, rng)
    }
}
