//! One training step of ForesightFlow (Algorithm 1), top to bottom: endpoint, noise, path,
//! one-step baseline, advantage, AWR weight, velocity, loss, update; then the learning-rate
//! schedule (`PolicyConfig::learning_rate_at`) and the EMA of the weights that acts.

use crate::baseline::{advantage, baseline_value, boundary_estimate};
use crate::batch::Batch;
use crate::config::{BaselineSource, PolicyConfig, TimeSampling, WeightNormalization};
use crate::flow::{cfm_target, flow_start, interpolate};
use crate::loss::{
    awr_weight, clip_fraction, loss_for_objective, normalize_weights, source_weights,
    velocity_errors,
};
use crate::model::{Context, VelocityField};
use crate::normalize::Normalizer;
use crate::sampler::Policy;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamWConfig, GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Beta, StandardNormal};
use std::borrow::Cow;

/// What one step measured.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepStats {
    pub step: u64,
    /// The learning rate this step used (the schedule's value).
    #[serde(default)]
    pub learning_rate: f32,
    pub loss: f32,
    pub action_loss: f32,
    pub potential_loss: f32,
    /// Mean AWR weight over the batch (1 for unweighted modes).
    pub mean_weight: f32,
    /// Fraction of weights clipped at M.
    pub clip_fraction: f32,
    /// Mean baseline V_hat on failure-labelled (y = 0) and success-labelled (y = 1) chunks; NaN
    /// when the mode computes no baseline or the batch has none of them.
    pub potential_on_failures: f32,
    pub potential_on_successes: f32,
}

/// The model, its optimizer, the optional EMA copy and the RNG: everything a resume needs.
pub struct Trainer {
    pub config: PolicyConfig,
    pub normalizer: Normalizer,
    pub model: VelocityField,
    pub optimizer: ModuleOptimizer,
    /// theta_old for the baseline, on the plain (non-autodiff) device.
    pub ema: Option<VelocityField>,
    /// The exponential moving average of the weights (`ema_decay` > 0), on the plain device:
    /// what [`Trainer::policy`] acts with, so evaluation, checkpoints actors load and weight
    /// broadcasts all use it. `None` with `ema_decay` = 0.
    pub ema_weights: Option<VelocityField>,
    pub rng: ChaCha8Rng,
    pub step: u64,
    /// Updates the weights' EMA has averaged (its warm-up runs on this, not on `step`): 0 for a
    /// fresh trainer, [`crate::checkpoint::WARM_EMA_AGE`] for one fine-tuned from a base.
    pub ema_age: u64,
    /// Threads one training step splits its batch over (1: the whole batch on the caller's
    /// thread); see [`Trainer::set_train_threads`].
    pub train_threads: usize,
    /// Where the learning rate stands in its cosine decay when the decay is not counted in
    /// steps (0 to 1, after the warm-up's steps; `None`: `PolicyConfig::learning_rate_at(step)`).
    /// The online learner sets it from its wall clock (`schedule_seconds`).
    pub schedule_progress: Option<f64>,
    pub device: Device,
    /// State of the program driving the trainer (e.g. the learner's replay position), saved
    /// and restored with the checkpoint.
    pub extra: serde_json::Value,
}

/// The CPU device: burn's pure-Rust flex backend, single-threaded, the default of
/// [`crate::device::current`]. The alternatives (ndarray with OpenBLAS, flex's `rayon` and
/// AVX-512 kernels) were measured as no gain; docs/benchmarks.md keeps their figures.
pub fn cpu_device() -> Device {
    Device::flex()
}

/// Builds a module with `init` while no other thread builds one, and draws its initial values
/// before letting go. burn's device RNG is global and its parameters initialize lazily, on
/// first use: a module built or first used on another thread in the middle of a seeded init
/// would take some of its draws, and a seed would not fix the weights (parallel tests,
/// `reproduce`'s runs side by side). A module about to be loaded need not come here: a record
/// replaces its parameters without drawing them. Not reentrant: `init` must not build through
/// this again.
pub fn exclusive_init<M: Module>(init: impl FnOnce() -> M) -> M {
    static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _only_one = INIT.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let module = init();
    module.visit(&mut Materialize);
    module
}

/// Seeds `device` and builds with `init` under [`exclusive_init`].
pub fn seeded_init<M: Module>(device: &Device, seed: u64, init: impl FnOnce() -> M) -> M {
    exclusive_init(|| {
        device.seed(seed);
        init()
    })
}

/// Draws every lazily initialized float parameter of a module.
struct Materialize;

impl burn::module::ModuleVisitor for Materialize {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
        let _ = param.val();
    }
}

pub fn optimizer_for(config: &PolicyConfig) -> ModuleOptimizer {
    let mut adam = AdamWConfig::new()
        .with_beta_1(config.beta_1 as f32)
        .with_beta_2(config.beta_2 as f32)
        .with_epsilon(1e-8)
        .with_weight_decay(config.weight_decay as f32);
    if config.grad_clip > 0.0 {
        adam = adam.with_grad_clipping(Some(GradientClippingConfig::Norm(config.grad_clip as f32)));
    }
    adam.init()
}

impl Trainer {
    /// A fresh trainer on this process's device ([`crate::device::current`]).
    pub fn new(config: PolicyConfig, normalizer: Normalizer) -> anyhow::Result<Self> {
        Self::new_on(config, normalizer, crate::device::current())
    }

    /// A fresh trainer on `device`. The weights are drawn on the CPU from the seed and then
    /// moved, so one seed gives the same weights on every device.
    pub fn new_on(
        config: PolicyConfig,
        normalizer: Normalizer,
        device: Device,
    ) -> anyhow::Result<Self> {
        config.validate()?;
        let cpu = cpu_device();
        let model = seeded_init(&cpu, config.seed, || {
            VelocityField::new(&config, &cpu.clone().autodiff())
        });
        // Through a weights record, as a checkpoint loads: the parameters arrive as fresh
        // leaves of the other device's tape (a `to_device` would tie them to this one's).
        let model = if device == cpu {
            model
        } else {
            let bytes = crate::checkpoint::model_bytes(&model)?;
            crate::checkpoint::load_model(
                &config,
                bytes,
                &device.clone().autodiff(),
                "initial weights",
            )?
        };
        let ema = match config.baseline {
            BaselineSource::Ema { .. } => Some(model.valid()),
            BaselineSource::Current => None,
        };
        let ema_weights = (config.ema_decay > 0.0).then(|| model.valid());
        Ok(Self {
            ema_weights,
            optimizer: optimizer_for(&config),
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            normalizer,
            model,
            ema,
            step: 0,
            ema_age: 0,
            train_threads: 1,
            schedule_progress: None,
            device,
            extra: serde_json::Value::Null,
            config,
        })
    }

    /// Splits every training step's batch over `threads` threads (at least 1), each with a
    /// replica of the weights; the gradients are the whole batch's up to float rounding.
    pub fn set_train_threads(&mut self, threads: usize) {
        self.train_threads = threads.max(1);
    }

    fn autodiff_device(&self) -> Device {
        self.device.clone().autodiff()
    }

    /// The acting weights (the EMA when `ema_decay` > 0, else the current weights) as an
    /// inference policy (no autodiff).
    pub fn policy(&self) -> Policy {
        Policy::new(
            self.config.clone(),
            self.normalizer.clone(),
            self.acting_model(),
            self.device.clone(),
        )
    }

    /// The raw current weights as an inference policy, whatever `ema_decay` says.
    pub fn raw_policy(&self) -> Policy {
        Policy::new(
            self.config.clone(),
            self.normalizer.clone(),
            self.model.valid(),
            self.device.clone(),
        )
    }

    /// The weights that act: the EMA when kept, else the current weights.
    pub fn acting_model(&self) -> VelocityField {
        match &self.ema_weights {
            Some(ema) => ema.clone(),
            None => self.model.valid(),
        }
    }

    fn draw_sigma(&mut self, n: usize) -> Vec<f32> {
        match self.config.time_sampling {
            TimeSampling::Uniform => (0..n).map(|_| self.rng.random::<f32>()).collect(),
            TimeSampling::Beta { alpha, beta } => {
                let d = Beta::new(alpha, beta).expect("validated Beta parameters");
                (0..n)
                    .map(|_| self.rng.sample::<f64, _>(d) as f32)
                    .collect()
            }
        }
    }

    /// One gradient step on `batch` (Algorithm 1).
    pub fn train_step(&mut self, batch: &Batch) -> anyhow::Result<StepStats> {
        self.train_step_weighted(batch, None)
    }

    /// One gradient step with external per-sample weights on the action term of a BC-style
    /// mode (IDQL's IQL advantage weights exp(beta A), appendix B.4); `None` is
    /// [`Trainer::train_step`]. The weighted modes compute their own weights and refuse these.
    pub fn train_step_weighted(
        &mut self,
        batch: &Batch,
        sample_weights: Option<&[f32]>,
    ) -> anyhow::Result<StepStats> {
        let cfg = &self.config;
        let (b, h, da, t) = (batch.size, cfg.horizon, cfg.action_dim, cfg.token_dim());
        anyhow::ensure!(b > 0, "empty batch");
        if let Some(w) = sample_weights {
            anyhow::ensure!(
                !cfg.objective.has_potential(),
                "external sample weights apply to the BC-style objectives only, not {}",
                cfg.objective
            );
            anyhow::ensure!(
                w.len() == b && w.iter().all(|v| v.is_finite() && *v >= 0.0),
                "sample weights: {} values for a batch of {b}, each finite and >= 0",
                w.len()
            );
        }
        anyhow::ensure!(
            batch.actions.len() == b * h * da
                && batch.obs.len() == b * cfg.obs_dim
                && (batch.entry_obs.is_empty() || batch.entry_obs.len() == b * cfg.obs_dim),
            "batch shape does not match the policy (B={b}, H={h}, d_a={da}, obs_dim={})",
            cfg.obs_dim
        );
        let clip_m = cfg.clip_m;

        // The noise x0 and the flow times for the whole batch, drawn in one order whatever the
        // threads, so a seed fixes the step.
        let x0: Vec<f32> = (0..b * h * t)
            .map(|_| self.rng.sample::<f32, _>(StandardNormal))
            .collect();
        let sigma = self.draw_sigma(b);

        // Data parallelism: each thread runs the step on its own rows with its own replica of
        // the weights (fresh leaves of the tape, so the shards' graphs stay apart), and the
        // gradients add up to the whole batch's. burn's CPU backend runs each op on one thread.
        let shards = self.train_threads.clamp(1, b);
        let rows_per_shard = b.div_ceil(shards);
        let batch_successes: f32 = batch.success.iter().sum();
        let shard = |rows: std::ops::Range<usize>, model: VelocityField| ShardInputs {
            config: &self.config,
            // theta_old, read only by the objectives with a baseline.
            baseline_net: self
                .config
                .objective
                .uses_baseline()
                .then(|| match &self.ema {
                    Some(ema) => ema.clone(),
                    None => self.model.valid(),
                }),
            plain: self.device.clone(),
            share: crate::loss::shard_share(
                self.config.objective,
                &batch.success[rows.clone()],
                batch_successes,
                b,
            ),
            // The whole batch is borrowed as it is; a shard of it is cut out.
            batch: if rows.len() == b {
                Cow::Borrowed(batch)
            } else {
                Cow::Owned(batch.rows(rows.clone()))
            },
            x0: &x0[rows.start * h * t..rows.end * h * t],
            sigma: &sigma[rows.clone()],
            sample_weights: sample_weights.map(|w| &w[rows.clone()]),
            model,
        };
        let ranges: Vec<_> = (0..shards)
            .map(|i| i * rows_per_shard..((i + 1) * rows_per_shard).min(b))
            .filter(|r| !r.is_empty())
            .collect();
        let outputs: Vec<ShardOutput> = if ranges.len() == 1 {
            vec![shard_step(shard(0..b, self.model.clone()))?]
        } else {
            let dev = self.autodiff_device();
            let inputs: Vec<ShardInputs> = ranges
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    let model = if i == 0 {
                        self.model.clone()
                    } else {
                        self.model.clone().fork(&dev)
                    };
                    shard(r.clone(), model)
                })
                .collect();
            std::thread::scope(|scope| {
                let mut inputs = inputs.into_iter();
                let first = inputs.next().expect("at least one shard");
                let others: Vec<_> = inputs
                    .map(|input| scope.spawn(move || shard_step(input)))
                    .collect();
                let mut outputs = vec![shard_step(first)];
                outputs.extend(others.into_iter().map(|handle| {
                    handle
                        .join()
                        .unwrap_or_else(|_| Err(anyhow::anyhow!("a training shard panicked")))
                }));
                outputs.into_iter().collect::<anyhow::Result<Vec<_>>>()
            })?
        };

        let mut accumulator = GradientsAccumulator::<VelocityField>::new();
        let (mut loss, mut action_loss, mut potential_loss) = (0.0f32, 0.0f32, 0.0f32);
        let (mut weights, mut v_hat, mut raw_weights) = (Vec::new(), Vec::new(), Vec::new());
        for out in outputs {
            accumulator.accumulate(&self.model, out.grads);
            loss += out.loss;
            action_loss += out.action_loss;
            potential_loss += out.potential_loss;
            weights.extend(out.weights);
            v_hat.extend(out.v_hat);
            raw_weights.extend(out.raw_weights);
        }
        anyhow::ensure!(
            loss.is_finite(),
            "training loss became non-finite at step {}",
            self.step
        );
        let grads = accumulator.grads();
        // The warm-up counts steps either way.
        let lr = match self.schedule_progress {
            Some(progress) if self.step >= self.config.warmup_steps => {
                self.config.learning_rate_at_progress(progress)
            }
            _ => self.config.learning_rate_at(self.step),
        };
        self.model = self.optimizer.step(lr, self.model.clone(), grads);
        if let (BaselineSource::Ema { decay }, Some(ema)) = (self.config.baseline, self.ema.take())
        {
            self.ema = Some(ema_update(ema, &self.model.valid(), decay as f32));
        }
        if let Some(ema) = self.ema_weights.take() {
            let decay = ema_decay_at(self.config.ema_decay, self.ema_age);
            self.ema_weights = Some(ema_update(ema, &self.model.valid(), decay as f32));
            self.ema_age = self.ema_age.saturating_add(1);
        }
        self.step += 1;

        let mean_of = |vals: &[f32], pick: &dyn Fn(usize) -> bool| {
            let sel: Vec<f32> = vals
                .iter()
                .enumerate()
                .filter(|(i, _)| pick(*i))
                .map(|(_, v)| *v)
                .collect();
            if sel.is_empty() {
                f32::NAN
            } else {
                sel.iter().sum::<f32>() / sel.len() as f32
            }
        };
        let uses_baseline = self.config.objective.uses_baseline();
        let (mean_weight, clip) = if uses_baseline {
            let clip = if raw_weights.is_empty() {
                clip_fraction(&weights, clip_m)
            } else {
                clip_fraction(&raw_weights, clip_m)
            };
            (mean_of(&weights, &|_| true), clip)
        } else {
            (1.0, 0.0)
        };
        let (pf, ps) = if uses_baseline {
            (
                mean_of(&v_hat, &|i| batch.y[i] < 0.5),
                mean_of(&v_hat, &|i| batch.y[i] >= 0.5),
            )
        } else {
            (f32::NAN, f32::NAN)
        };
        Ok(StepStats {
            step: self.step,
            learning_rate: lr as f32,
            loss,
            action_loss,
            potential_loss,
            mean_weight,
            clip_fraction: clip,
            potential_on_failures: pf,
            potential_on_successes: ps,
        })
    }
}

/// One shard of a training step: its rows of the batch with their pre-drawn noise and times,
/// and what it needs of the trainer, owned so that it can run on a thread of its own.
struct ShardInputs<'a> {
    config: &'a PolicyConfig,
    /// theta_old for the one-step baseline (plain device), for the objectives that have one.
    baseline_net: Option<VelocityField>,
    plain: Device,
    /// The weights this shard differentiates (the trainer's own, or a fork of them).
    model: VelocityField,
    batch: Cow<'a, Batch>,
    x0: &'a [f32],
    sigma: &'a [f32],
    sample_weights: Option<&'a [f32]>,
    /// This shard's share of the whole batch's loss (`loss::shard_share`).
    share: f32,
}

/// A shard's gradients and its shares of the loss terms; the weights and baselines of its rows.
struct ShardOutput {
    grads: GradientsParams,
    loss: f32,
    action_loss: f32,
    potential_loss: f32,
    weights: Vec<f32>,
    v_hat: Vec<f32>,
    /// The weights before normalization (only when `weight_normalization` moves them).
    raw_weights: Vec<f32>,
}

/// Algorithm 1 on one shard's rows, up to the gradients: endpoint, path, one-step baseline,
/// advantage, AWR weight, velocity, loss.
fn shard_step(input: ShardInputs<'_>) -> anyhow::Result<ShardOutput> {
    let ShardInputs {
        config: cfg,
        baseline_net,
        plain,
        model,
        batch,
        x0,
        sigma,
        sample_weights,
        share,
    } = input;
    let (b, h, da, t) = (batch.size, cfg.horizon, cfg.action_dim, cfg.token_dim());
    let mode = cfg.objective;
    let (tau, clip_m, baseline_nfe) = (cfg.tau, cfg.clip_m, cfg.baseline_nfe);
    let with_potential = mode.has_potential();

    // Endpoint x1 = [a ; s] with the broadcast stage target s1 = y 1_H (Eq. 8, 10). The
    // BC-style modes have no potential: their slot is 0 in x1 and in the noise, so x_sigma
    // carries nothing of y into the trunk (and inference holds it at 0 too). A read-out
    // potential starts at 0 too (no noise), and the trunk never reads its slot.
    // A chunk's steps past its `trained_steps` are never read: they hold its last trained
    // action (as a chunk past an episode's end does), so x_sigma carries nothing of them,
    // and the action term is masked there (below).
    let mut x1 = Vec::with_capacity(b * h * t);
    for i in 0..b {
        let trained = batch
            .trained_steps
            .get(i)
            .map_or(h, |&n| (n as usize).clamp(1, h));
        for k in 0..h {
            let k = k.min(trained - 1);
            let a = &batch.actions[(i * h + k) * da..(i * h + k + 1) * da];
            x1.extend_from_slice(a);
            x1.push(if with_potential { batch.y[i] } else { 0.0 });
        }
    }

    // One-step baseline V_hat from x0 (Eq. 13, 14), advantage (Eq. 11), weight (Eq. 15):
    // computed without autodiff, so no gradient can flow through it. Where the potential
    // starts (noise, or 0 without one or when read out) is `flow_start`'s rule, applied to
    // this noise inside the baseline pass and below.
    let (mut weights, mut v_hats, mut raw_weights) = (Vec::new(), Vec::new(), Vec::new());
    if let Some(net) = &baseline_net {
        // At the chunk's own state (the paper) or where its stage attempt began.
        let ctx = Context::from_host(
            batch.baseline_obs(cfg.baseline_state).to_vec(),
            batch.task.clone(),
            &plain,
        );
        let x0p = Tensor::<3>::from_data(TensorData::new(x0.to_vec(), [b, h, t]), &plain);
        let cond = net.encode(&ctx);
        let v_hat = baseline_value(boundary_estimate(net, x0p, cond, baseline_nfe));
        let y = Tensor::<1>::from_data(TensorData::new(batch.y.clone(), [b]), &plain);
        let w = awr_weight(advantage(y, v_hat.clone()), tau, clip_m);
        // The clip fraction of the weights before normalization moves them off M.
        if cfg.weight_normalization != WeightNormalization::None {
            raw_weights = w.clone().into_data().try_into_vec::<f32>()?;
        }
        let w = normalize_weights(w, v_hat.clone(), cfg.weight_normalization, tau, clip_m);
        weights = w.into_data().try_into_vec::<f32>()?;
        v_hats = v_hat.into_data().try_into_vec::<f32>()?;
    }

    // The random-time CFM regression (Eq. 4, 16) on the autodiff device.
    let dev = plain.clone().autodiff();
    let ctx = context_tensors(&batch, &dev);
    let x0 = flow_start(
        &model,
        Tensor::<3>::from_data(TensorData::new(x0.to_vec(), [b, h, t]), &dev),
        with_potential,
    );
    let x1 = Tensor::<3>::from_data(TensorData::new(x1, [b, h, t]), &dev);
    let sigma = Tensor::<1>::from_data(TensorData::new(sigma.to_vec(), [b]), &dev);
    let x_sigma = interpolate(x0.clone(), x1.clone(), sigma.clone());
    let u = cfm_target(x0, x1);
    let v = model.forward(x_sigma, sigma, &ctx);
    let (v, u) = match trained_steps_mask(&batch, h, t)? {
        Some(m) => {
            let m = Tensor::<3>::from_data(TensorData::new(m, [b, h, t]), &dev);
            (v * m.clone(), u * m)
        }
        None => (v, u),
    };
    let (mut err_a, mut err_s) = velocity_errors(v, u);
    if let Some(sw) = sample_weights {
        err_a = err_a * Tensor::<1>::from_data(TensorData::new(sw.to_vec(), [b]), &dev);
    }
    let (demonstration_action, rollout_weight) =
        (cfg.demonstration_action_weight, cfg.rollout_action_weight);
    if demonstration_action < 1.0 || rollout_weight < 1.0 {
        let share = source_weights(
            &batch.demonstration,
            b,
            demonstration_action,
            rollout_weight,
        )?;
        err_a = err_a * Tensor::<1>::from_data(TensorData::new(share, [b]), &dev);
    }
    let demonstration_weight = cfg.demonstration_potential_weight;
    if demonstration_weight < 1.0 {
        let share = source_weights(&batch.demonstration, b, demonstration_weight, 1.0)?;
        err_s = err_s * Tensor::<1>::from_data(TensorData::new(share, [b]), &dev);
    }
    let w = baseline_net
        .is_some()
        .then(|| Tensor::<1>::from_data(TensorData::new(weights.clone(), [b]), &dev));
    let success = Tensor::<1>::from_data(TensorData::new(batch.success.clone(), [b]), &dev);
    let terms = loss_for_objective(mode, err_a, err_s, w, success);

    let total = terms.total.mul_scalar(share);
    let loss = total.clone().into_scalar_f32()?;
    let grads = GradientsParams::from_grads(total.backward(), &model);
    Ok(ShardOutput {
        grads,
        loss,
        action_loss: share * terms.action.into_scalar_f32()?,
        potential_loss: share * terms.potential.into_scalar_f32()?,
        weights,
        v_hat: v_hats,
        raw_weights,
    })
}

trait ScalarF32 {
    fn into_scalar_f32(self) -> anyhow::Result<f32>;
}

impl ScalarF32 for Tensor<1> {
    fn into_scalar_f32(self) -> anyhow::Result<f32> {
        Ok(self
            .into_data()
            .try_into_vec::<f32>()?
            .first()
            .copied()
            .unwrap_or(f32::NAN))
    }
}

pub fn context_tensors(batch: &Batch, device: &Device) -> Context {
    Context::from_host(batch.obs.clone(), batch.task.clone(), device)
}

/// The decay of the weights' EMA at update `n` (0-based): min(decay, (1 + n) / (10 + n)), the
/// usual warm-up, so after a few hundred steps the average is not dominated by the random
/// initialization (0.1 at the first update, 0.999 from n = 8991 on with decay 0.999).
pub fn ema_decay_at(decay: f64, n: u64) -> f64 {
    decay.min((1.0 + n as f64) / (10.0 + n as f64))
}

/// theta_old <- decay theta_old + (1 - decay) theta: the critic's target-network update with
/// rate 1 - decay.
pub fn ema_update(ema: VelocityField, current: &VelocityField, decay: f32) -> VelocityField {
    crate::critic::soft_update(ema, current, 1.0 - decay)
}

/// [B, H, d_a + 1] ones, with the action coordinates of each chunk's steps past its
/// `trained_steps` at 0 (the potential's coordinate always 1); `None` when every step trains.
fn trained_steps_mask(batch: &Batch, h: usize, t: usize) -> anyhow::Result<Option<Vec<f32>>> {
    let steps = &batch.trained_steps;
    if steps.iter().all(|&n| n as usize >= h) {
        return Ok(None);
    }
    anyhow::ensure!(
        steps.len() == batch.size,
        "batch: {} trained-step counts for {} chunks; every chunk needs one",
        steps.len(),
        batch.size
    );
    let mut mask = vec![1.0f32; batch.size * h * t];
    for (i, &n) in steps.iter().enumerate() {
        for k in (n as usize).min(h)..h {
            let row = (i * h + k) * t;
            mask[row..row + t - 1].fill(0.0);
        }
    }
    Ok(Some(mask))
}
