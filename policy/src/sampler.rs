//! Self-guided inference (section 3.5): K candidates integrated in ONE batched pass per Euler
//! step, each scored by the mean of its generated potential, the best one executed.

use crate::config::PolicyConfig;
use crate::flow::integrate;
use crate::model::{Context, VelocityField};
use crate::normalize::Normalizer;
use burn::prelude::*;
use rand::Rng;
use rand_distr::StandardNormal;

/// Q_hat(c, a) = (1/H) sum_k s_k (Eq. 9) for each endpoint of [K, H, d_a + 1] -> [K].
pub fn chunk_score(endpoints: Tensor<3>) -> Tensor<1> {
    crate::baseline::baseline_value(endpoints)
}

/// k* = argmax_k score_k (Eq. 17); the first maximum on ties, non-finite scores never win.
pub fn select_best(scores: &[f32]) -> usize {
    let mut best = 0;
    for (k, &s) in scores.iter().enumerate() {
        if s.is_finite() && (!scores[best].is_finite() || s > scores[best]) {
            best = k;
        }
    }
    best
}

/// `n` standard normal floats (the flow's x0).
pub fn standard_noise(rng: &mut impl Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect()
}

/// The normalized context of one observation, checked (length, finiteness, task index) and
/// repeated `k` times; errors say what is wrong.
pub fn observation_context(
    normalizer: &Normalizer,
    config: &PolicyConfig,
    obs: &[f32],
    task: usize,
    k: usize,
    device: &Device,
) -> anyhow::Result<Context> {
    anyhow::ensure!(
        obs.len() == config.obs_dim,
        "observation has {} values, the policy expects obs_dim = {}",
        obs.len(),
        config.obs_dim
    );
    anyhow::ensure!(
        obs.iter().all(|v| v.is_finite()),
        "observation holds a non-finite value"
    );
    anyhow::ensure!(
        task < config.tasks.len(),
        "task index {task} out of range ({} tasks)",
        config.tasks.len()
    );
    let mut o = obs.to_vec();
    normalizer.normalize_obs(&mut o);
    let rows = if k == 1 { o } else { o.repeat(k) };
    Ok(Context::from_host(rows, vec![task as i64; k], device))
}

/// Turns a chunk as the network generates it ([.., d_a] flat, normalized, anchored dimensions
/// relative) into environment actions for the raw observation `obs` the decision was made from:
/// denormalized, then the anchors added back (`anchors.rs`).
pub fn decode_chunk(
    config: &PolicyConfig,
    normalizer: &Normalizer,
    obs: &[f32],
    chunk: &mut [f32],
) {
    normalizer.denormalize_actions(chunk);
    crate::anchors::to_absolute(&config.action_anchors, obs, config.action_dim, chunk);
}

/// One best-of-K decision.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The chosen chunk, [H, d_a] row-major, in environment units.
    pub chunk: Vec<f32>,
    /// The chosen candidate's potential, [H].
    pub potential: Vec<f32>,
    /// Every candidate's score (Eq. 9).
    pub scores: Vec<f32>,
    /// Index of the chosen candidate (Eq. 17).
    pub chosen: usize,
}

impl Decision {
    /// Candidate `chosen` of `chunks` ([K, H, d_a], normalized actions) in environment units
    /// for the raw observation `obs` they were sampled for, for the policies that score
    /// candidates with a separate critic (no potential).
    pub fn from_candidates(
        chunks: Tensor<3>,
        chosen: usize,
        scores: Vec<f32>,
        config: &PolicyConfig,
        normalizer: &Normalizer,
        obs: &[f32],
    ) -> anyhow::Result<Self> {
        let [_, h, da] = chunks.dims();
        let mut chunk = chunks
            .narrow(0, chosen, 1)
            .reshape([h * da])
            .into_data()
            .try_into_vec::<f32>()?;
        decode_chunk(config, normalizer, obs, &mut chunk);
        Ok(Decision {
            chunk,
            potential: Vec::new(),
            scores,
            chosen,
        })
    }
}

/// A trained velocity field with its normalization, ready to act.
#[derive(Debug, Clone)]
pub struct Policy {
    pub config: PolicyConfig,
    pub normalizer: Normalizer,
    pub model: VelocityField,
    pub device: Device,
}

impl Policy {
    pub fn new(
        config: PolicyConfig,
        normalizer: Normalizer,
        model: VelocityField,
        device: Device,
    ) -> Self {
        Self {
            config,
            normalizer,
            model,
            device,
        }
    }

    /// Number of floats of noise per candidate: H (d_a + 1).
    pub fn endpoint_len(&self) -> usize {
        self.config.horizon * self.config.token_dim()
    }

    /// Noise for `k` candidates: standard normal times the config's `noise_scale`.
    pub fn draw_noise(&self, rng: &mut impl Rng, k: usize) -> Vec<f32> {
        let mut noise = standard_noise(rng, k * self.endpoint_len());
        let scale = self.config.noise_scale as f32;
        if scale != 1.0 {
            noise.iter_mut().for_each(|v| *v *= scale);
        }
        noise
    }

    fn encode(&self, obs: &[f32], task: usize, k: usize) -> anyhow::Result<Tensor<2>> {
        let context =
            observation_context(&self.normalizer, &self.config, obs, task, 1, &self.device)?;
        // The context is encoded once and shared by all K candidates and all Euler steps.
        Ok(self.model.encode(&context).repeat_dim(0, k))
    }

    /// Integrates the K endpoints from the given noise ([K, H, d_a + 1] flat); returns them
    /// normalized as the network sees them (actions normalized and, for anchored dimensions,
    /// relative to `obs`; potential raw). A BC-style flow has no potential: its slot is held
    /// at 0 (so the potential part of the noise is ignored) and comes back 0.
    pub fn sample_endpoints(
        &self,
        obs: &[f32],
        task: usize,
        noise: &[f32],
    ) -> anyhow::Result<Tensor<3>> {
        let n = self.endpoint_len();
        anyhow::ensure!(
            !noise.is_empty() && noise.len().is_multiple_of(n),
            "noise has {} values, expected a multiple of H (d_a + 1) = {n}",
            noise.len()
        );
        let k = noise.len() / n;
        let cond = self.encode(obs, task, k)?;
        let x0 = Tensor::<3>::from_data(
            TensorData::new(
                noise.to_vec(),
                [k, self.config.horizon, self.config.token_dim()],
            ),
            &self.device,
        );
        Ok(integrate(
            &self.model,
            x0,
            cond,
            self.config.nfe,
            self.config.objective.has_potential(),
        ))
    }

    /// Best-of-K from the given noise (K = noise.len() / (H (d_a + 1))).
    pub fn decide_with_noise(
        &self,
        obs: &[f32],
        task: usize,
        noise: &[f32],
    ) -> anyhow::Result<Decision> {
        let endpoints = self.sample_endpoints(obs, task, noise)?;
        let [_, h, t] = endpoints.dims();
        let scores = chunk_score(endpoints.clone())
            .into_data()
            .try_into_vec::<f32>()?;
        let chosen = select_best(&scores);
        let best = endpoints
            .narrow(0, chosen, 1)
            .into_data()
            .try_into_vec::<f32>()?;
        let da = t - 1;
        let mut chunk = Vec::with_capacity(h * da);
        let mut potential = Vec::with_capacity(h);
        for row in best.chunks(t) {
            chunk.extend_from_slice(&row[..da]);
            potential.push(row[da]);
        }
        decode_chunk(&self.config, &self.normalizer, obs, &mut chunk);
        Ok(Decision {
            chunk,
            potential,
            scores,
            chosen,
        })
    }

    /// Best-of-K with fresh noise from `rng`.
    pub fn decide(
        &self,
        obs: &[f32],
        task: usize,
        k: usize,
        rng: &mut impl Rng,
    ) -> anyhow::Result<Decision> {
        anyhow::ensure!(k >= 1, "best-of-K needs K >= 1, got {k}");
        let noise = self.draw_noise(rng, k);
        self.decide_with_noise(obs, task, &noise)
    }
}
