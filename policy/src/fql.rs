//! Flow Q-learning (Park et al. 2025) on our backbone (appendix B.5): a BC flow teacher trained
//! first and then frozen; a student mu(c, z) (the same velocity-field network, initialized
//! from the teacher, integrated from z with `student_steps` Euler steps; the default and FQL's
//! paper: one) trained with distillation towards the teacher's ODE solution from the same
//! noise, Q maximization and a BC anchor on the dataset chunk; twin Q by TD with a target EMA.
//!
//! Weights are Table 13's: alpha_distill = 10, alpha_BC = 5, teacher ODE steps 20, target EMA
//! 0.005, gamma 0.99. The Q term is divided by mean |Q| (FQL's Q-loss normalization) so its
//! scale does not depend on the reward scale; the learning rates are scaled to our model size.

use crate::config::PolicyConfig;
use crate::critic::{CriticConfig, TwinQ, mse, scalar, soft_update, td_target};
use crate::flow::integrate;
use crate::idql::{check_batch, critic_optimizer, host, mean};
use crate::model::{Context, VelocityField};
use crate::normalize::Normalizer;
use crate::sampler::{Decision, Policy, observation_context, select_best, standard_noise};
use crate::trainer::{context_tensors, optimizer_for, seeded_init};
use crate::transitions::TransitionBatch;
use burn::config::Config;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::store::ModuleRecord;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Config, Debug, PartialEq)]
pub struct FqlConfig {
    pub critic: CriticConfig,
    /// Distillation weight alpha_distill (Table 13: 10).
    #[config(default = 10.0)]
    pub alpha_distill: f64,
    /// BC anchor weight alpha_BC (Table 13: 5).
    #[config(default = 5.0)]
    pub alpha_bc: f64,
    /// Weight of the Q-maximization term.
    #[config(default = 1.0)]
    pub alpha_q: f64,
    /// Divide the Q term by mean |Q| of the batch (no gradient through the divisor).
    #[config(default = true)]
    pub normalize_q: bool,
    /// Euler steps of the frozen teacher (Table 13: 20).
    #[config(default = 20)]
    pub teacher_nfe: usize,
    /// Chunks of each batch the distillation term is estimated on (the first ones; 0: the whole
    /// batch). The teacher's ODE is three quarters of an FQL step's compute at the full batch
    /// (docs/benchmarks.md); the term's mean over a sub-batch is an unbiased estimate of the
    /// same loss, while the BC and Q terms keep the whole batch.
    #[config(default = 32)]
    pub distill_batch: usize,
    /// Student learning rate (Table 13: 1e-4 at pi0.5 scale; ours is the policy's default).
    #[config(default = 3e-4)]
    pub student_learning_rate: f64,
    /// Euler steps of the student from its noise (FQL's paper and the default: 1). The teacher
    /// it starts as completes tasks at 4 steps as at 10 and hardly at 1 (the v11 base: cube_stack
    /// 0 / 20 rollouts at 1 step, 6 / 20 at 4, 4 / 20 at 10), but at Table 13's weights a 4-step
    /// student still failed (0.7 % on v11: the Q term outweighs the rest), so the default stays
    /// the paper's (docs/results.md, "FQL's student"). Gradients flow through every step.
    #[config(default = 1)]
    pub student_steps: usize,
}

impl FqlConfig {
    /// How many chunks of a batch of `batch` the distillation term uses.
    pub fn distill_chunks(&self, batch: usize) -> usize {
        if self.distill_batch == 0 {
            batch
        } else {
            self.distill_batch.min(batch)
        }
    }
}

/// What one FQL step measured.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FqlStats {
    pub step: u64,
    pub q_loss: f32,
    /// Mean squared distance of the student's chunk to the teacher's, per coordinate.
    pub distill_loss: f32,
    /// Mean squared distance of the student's chunk to the dataset chunk, per coordinate.
    pub bc_loss: f32,
    /// Mean (Q1 + Q2) / 2 of the student's chunks.
    pub q_policy: f32,
    pub actor_loss: f32,
    pub mean_target: f32,
}

/// A BC-style flow's action chunk from noise `z`, [B, H, d_a]: its ODE integrated with `steps`
/// Euler steps, the potential slot held at 0. The student's mu(c, z) with `student_steps`
/// (with one step, z + v(z, 0, c)); the teacher's chunk with `teacher_nfe`.
pub fn flow_chunk(
    model: &VelocityField,
    z: Tensor<3>,
    context: &Context,
    steps: usize,
) -> Tensor<3> {
    let t = z.dims()[2];
    let cond = model.encode(context);
    integrate(model, z, cond, steps, false).narrow(2, 0, t - 1)
}

/// A copy of `model` on `device` as a fresh trainable network (through its record).
pub fn copy_model(
    config: &PolicyConfig,
    model: &VelocityField,
    device: &Device,
) -> anyhow::Result<VelocityField> {
    let bytes = model
        .valid()
        .into_record()
        .into_bytes()
        .map_err(|e| anyhow::anyhow!("serializing the teacher: {e:?}"))?;
    let record = ModuleRecord::from_bytes(bytes)
        .map_err(|e| anyhow::anyhow!("reading the teacher's record: {e:?}"))?;
    VelocityField::new(config, device)
        .try_load_record(record)
        .map_err(|e| anyhow::anyhow!("copying the teacher: {e:?}"))
}

pub struct FqlTrainer {
    pub policy_config: PolicyConfig,
    pub config: FqlConfig,
    pub normalizer: Normalizer,
    /// The frozen BC flow, on the plain device; never updated.
    pub teacher: VelocityField,
    /// The student, on the autodiff device.
    pub student: VelocityField,
    /// Twin Q on the autodiff device, and its EMA target on the plain device.
    pub q: TwinQ,
    pub target: TwinQ,
    pub student_optimizer: ModuleOptimizer,
    pub q_optimizer: ModuleOptimizer,
    pub rng: ChaCha8Rng,
    pub step: u64,
    pub device: Device,
}

impl FqlTrainer {
    /// Starts from a trained BC `teacher`; the student begins as a copy of it.
    pub fn new(teacher: &Policy, config: FqlConfig) -> anyhow::Result<Self> {
        let policy_config = teacher.config.clone();
        policy_config.validate()?;
        anyhow::ensure!(
            !policy_config.objective.has_potential(),
            "fql: the teacher must be a BC-style flow (objective bc or filtered_bc), got {}",
            policy_config.objective
        );
        config.critic.validate()?;
        anyhow::ensure!(
            config.teacher_nfe >= 1,
            "fql config: `teacher_nfe` must be >= 1"
        );
        anyhow::ensure!(
            config.student_steps >= 1,
            "fql config: `student_steps` must be >= 1"
        );
        let device = crate::device::current();
        let ad = device.clone().autodiff();
        let student = copy_model(&policy_config, &teacher.model, &ad)?;
        let q = seeded_init(&device, policy_config.seed.wrapping_add(0xf91), || {
            TwinQ::new(&policy_config, &config.critic, &ad)
        });
        let target = q.valid();
        Ok(Self {
            student_optimizer: optimizer_for(&policy_config),
            q_optimizer: critic_optimizer(&config.critic),
            rng: ChaCha8Rng::seed_from_u64(policy_config.seed ^ 0xf91),
            normalizer: teacher.normalizer.clone(),
            teacher: teacher.model.valid(),
            student,
            q,
            target,
            policy_config,
            config,
            step: 0,
            device,
        })
    }

    fn noise(&mut self, n: usize) -> Vec<f32> {
        standard_noise(&mut self.rng, n)
    }

    /// One FQL step: the critic's TD update towards R + gamma^H (1 - done) min target-Q(c',
    /// mu(c', z')), then the student's update on alpha_distill ||mu - teacher||^2 + alpha_BC
    /// ||mu - a||^2 - alpha_q Q(c, mu) / mean|Q|, then the target EMA.
    pub fn train_step(&mut self, t: &TransitionBatch) -> anyhow::Result<FqlStats> {
        check_batch(&self.policy_config, t)?;
        let (b, h, da) = (
            t.batch.size,
            self.policy_config.horizon,
            self.policy_config.action_dim,
        );
        let tok = da + 1;
        let plain = self.device.clone();
        let dev = self.device.clone().autodiff();

        // Critic: TD target from the target twins at the student's next chunk.
        let z_next = self.noise(b * h * tok);
        let next_ctx = t.next_context(&plain);
        let student_now = self.student.valid();
        let a_next = flow_chunk(
            &student_now,
            Tensor::from_data(TensorData::new(z_next, [b, h, tok]), &plain),
            &next_ctx,
            self.config.student_steps,
        );
        let q_next = self.target.min(a_next, &next_ctx);
        let y = host(td_target(
            Tensor::from_data(TensorData::new(t.reward.clone(), [b]), &plain),
            Tensor::from_data(TensorData::new(t.done.clone(), [b]), &plain),
            q_next,
            self.config.critic.chunk_discount(h),
        ))?;
        let ctx = context_tensors(&t.batch, &dev);
        let data_actions =
            Tensor::<3>::from_data(TensorData::new(t.batch.actions.clone(), [b, h, da]), &dev);
        let y_t = Tensor::<1>::from_data(TensorData::new(y.clone(), [b]), &dev);
        let (q1, q2) = self.q.forward(data_actions.clone(), &ctx);
        let q_loss = mse(q1, y_t.clone()) + mse(q2, y_t);
        let q_loss_v = scalar(q_loss.clone())?;
        anyhow::ensure!(
            q_loss_v.is_finite(),
            "FQL critic loss became non-finite at step {}",
            self.step
        );
        let grads = GradientsParams::from_grads(q_loss.backward(), &self.q);
        self.q = self
            .q_optimizer
            .step(self.config.critic.learning_rate, self.q.clone(), grads);

        // Student: distillation towards the frozen teacher from the same noise (on the first
        // `nd` chunks), BC anchor, Q.
        let z = self.noise(b * h * tok);
        let nd = self.config.distill_chunks(b);
        let teacher_z = Tensor::<3>::from_data(
            TensorData::new(z[..nd * h * tok].to_vec(), [nd, h, tok]),
            &plain,
        );
        let obs_dim = self.policy_config.obs_dim;
        let teacher_ctx = Context::from_host(
            t.batch.obs[..nd * obs_dim].to_vec(),
            t.batch.task[..nd].to_vec(),
            &plain,
        );
        let teacher_chunk = host_3(flow_chunk(
            &self.teacher,
            teacher_z,
            &teacher_ctx,
            self.config.teacher_nfe,
        ))?;
        let mu = flow_chunk(
            &self.student,
            Tensor::from_data(TensorData::new(z, [b, h, tok]), &dev),
            &ctx,
            self.config.student_steps,
        );
        let teacher_t = Tensor::<3>::from_data(TensorData::new(teacher_chunk, [nd, h, da]), &dev);
        let distill = (mu.clone().narrow(0, 0, nd) - teacher_t)
            .powi_scalar(2)
            .mean();
        let bc = (mu.clone() - data_actions).powi_scalar(2).mean();
        let (p1, p2) = self.q.forward(mu, &ctx);
        let q_pi = (p1 + p2).mul_scalar(0.5);
        let q_pi_host = host(q_pi.clone().detach())?;
        let lambda = if self.config.normalize_q {
            1.0 / (q_pi_host.iter().map(|v| v.abs()).sum::<f32>() / b as f32).max(1e-6)
        } else {
            1.0
        };
        let actor = distill.clone().mul_scalar(self.config.alpha_distill)
            + bc.clone().mul_scalar(self.config.alpha_bc)
            - q_pi.mean().mul_scalar(self.config.alpha_q * lambda as f64);
        let actor_v = scalar(actor.clone())?;
        anyhow::ensure!(
            actor_v.is_finite(),
            "FQL actor loss became non-finite at step {}",
            self.step
        );
        let (distill_v, bc_v) = (scalar(distill)?, scalar(bc)?);
        // Only the student moves on the actor loss; the critic's gradients from it are dropped.
        let grads = GradientsParams::from_grads(actor.backward(), &self.student);
        self.student = self.student_optimizer.step(
            self.config.student_learning_rate,
            self.student.clone(),
            grads,
        );
        self.target = soft_update(
            self.target.clone(),
            &self.q,
            self.config.critic.target_ema as f32,
        );
        self.step += 1;
        Ok(FqlStats {
            step: self.step,
            q_loss: q_loss_v,
            distill_loss: distill_v,
            bc_loss: bc_v,
            q_policy: mean(&q_pi_host),
            actor_loss: actor_v,
            mean_target: mean(&y),
        })
    }

    /// The student and critic as an inference policy.
    pub fn policy(&self) -> FqlPolicy {
        FqlPolicy {
            config: self.policy_config.clone(),
            fql: self.config.clone(),
            normalizer: self.normalizer.clone(),
            student: self.student.valid(),
            q: self.q.valid(),
            device: self.device.clone(),
        }
    }
}

fn host_3(t: Tensor<3>) -> anyhow::Result<Vec<f32>> {
    Ok(t.into_data().try_into_vec::<f32>()?)
}

/// An FQL policy: the student generates; with K > 1 the critic chooses.
#[derive(Debug, Clone)]
pub struct FqlPolicy {
    pub config: PolicyConfig,
    pub fql: FqlConfig,
    pub normalizer: Normalizer,
    pub student: VelocityField,
    pub q: TwinQ,
    pub device: Device,
}

impl FqlPolicy {
    pub fn endpoint_len(&self) -> usize {
        self.config.horizon * self.config.token_dim()
    }

    /// The student's K chunks for the given noise, normalized: [K, H, d_a].
    pub fn candidates(&self, obs: &[f32], task: usize, noise: &[f32]) -> anyhow::Result<Tensor<3>> {
        let n = self.endpoint_len();
        anyhow::ensure!(
            !noise.is_empty() && noise.len().is_multiple_of(n),
            "noise has {} values, expected a multiple of H (d_a + 1) = {n}",
            noise.len()
        );
        let k = noise.len() / n;
        let ctx = observation_context(&self.normalizer, &self.config, obs, task, k, &self.device)?;
        let z = Tensor::<3>::from_data(
            TensorData::new(
                noise.to_vec(),
                [k, self.config.horizon, self.config.token_dim()],
            ),
            &self.device,
        );
        Ok(flow_chunk(&self.student, z, &ctx, self.fql.student_steps))
    }

    /// One decision (one student integration for all K); with K > 1 the chunk with the highest
    /// min(Q1, Q2) is executed. With K = 1 the critic is not run and `scores` is empty.
    pub fn decide_with_noise(
        &self,
        obs: &[f32],
        task: usize,
        noise: &[f32],
    ) -> anyhow::Result<Decision> {
        let chunks = self.candidates(obs, task, noise)?;
        let k = chunks.dims()[0];
        let (scores, chosen) = if k == 1 {
            (Vec::new(), 0)
        } else {
            let ctx =
                observation_context(&self.normalizer, &self.config, obs, task, k, &self.device)?;
            let q = host(self.q.min(chunks.clone(), &ctx))?;
            let chosen = select_best(&q);
            (q, chosen)
        };
        Decision::from_candidates(chunks, chosen, scores, &self.config, &self.normalizer, obs)
    }

    pub fn decide(
        &self,
        obs: &[f32],
        task: usize,
        k: usize,
        rng: &mut impl Rng,
    ) -> anyhow::Result<Decision> {
        anyhow::ensure!(k >= 1, "best-of-K needs K >= 1, got {k}");
        let noise = standard_noise(rng, k * self.endpoint_len());
        self.decide_with_noise(obs, task, &noise)
    }
}
