//! Chunk-level transitions for the separate critics (IDQL, FQL): (c_t, a_{t:t+H}, R_t, c_{t+H},
//! done) cut from the same labeled episodes as the ForesightFlow chunks.
//!
//! Rewards come from the stage labels (Eq. 10 and appendix D.3), per step:
//! - `+1 / num_stages` at the step where a stage with label y = 1 is left (the attempted stage
//!   changes) or, for the stage attempted at the last step, at the last step; each stage pays
//!   once, so a fully successful episode earns 1 in total;
//! - `-1` on the last step of every episode that is not a success (the paper's extra label for
//!   IDQL, appendix D.3).
//!
//! A chunk starting at t earns R_t = sum_{k<H} gamma^k r_{t+k}, bootstraps from c_{t+H} with
//! gamma^H, and is terminal when it reaches the episode's last step. As for the policy's chunks
//! (`ChunkDataset`), every step starts a transition: a chunk that runs past the end repeats
//! the last action, so the terminal rewards are seen directly by the critic rather than only
//! through bootstrapped values of contexts no chunk starts from.

use crate::batch::{Batch, ChunkLayout, PreparedEpisode};
use crate::config::PolicyConfig;
use crate::normalize::Normalizer;
use foresight_common::{Episode, StageLabels};
use rand::Rng;

/// Per-step rewards from the stage labels (module docs). `success`: the episode's outcome.
pub fn step_rewards(labels: &StageLabels, num_stages: u32, success: bool) -> Vec<f32> {
    let n = labels.stage_of_step.len();
    let mut r = vec![0.0f32; n];
    let mut paid = vec![false; num_stages.max(1) as usize];
    let per_stage = 1.0 / num_stages.max(1) as f32;
    for (t, r_t) in r.iter_mut().enumerate() {
        let stage = labels.stage_of_step[t] as usize;
        let leaves = t + 1 == n || labels.stage_of_step[t + 1] as usize != stage;
        if leaves
            && labels.y.get(t).copied().unwrap_or(0.0) >= 0.5
            && let Some(p) = paid.get_mut(stage)
            && !*p
        {
            *p = true;
            *r_t += per_stage;
        }
    }
    if !success && n > 0 {
        r[n - 1] -= 1.0;
    }
    r
}

/// (R_t, done) for the chunk starting at `t`: R_t = sum_{k<H, t+k<T} gamma^k r_{t+k}; done when
/// the chunk reaches the last step (t + H >= T).
pub fn chunk_return(rewards: &[f32], t: usize, horizon: usize, gamma: f64) -> (f32, bool) {
    let end = (t + horizon).min(rewards.len());
    let mut discount = 1.0f64;
    let mut total = 0.0f64;
    for &r in &rewards[t..end] {
        total += discount * r as f64;
        discount *= gamma;
    }
    (total as f32, t + horizon >= rewards.len())
}

/// A batch of transitions: the chunks (in `batch`, same layout as the policy's batches) and
/// their rewards and successors.
#[derive(Debug, Clone, PartialEq)]
pub struct TransitionBatch {
    pub batch: Batch,
    /// [B] discounted chunk rewards R_t.
    pub reward: Vec<f32>,
    /// [B, obs_dim] normalized context after the chunk (the last step's when `done`).
    pub next_obs: Vec<f32>,
    /// [B] 1 when the chunk ends the episode (no bootstrap).
    pub done: Vec<f32>,
}

struct Prepared {
    chunks: PreparedEpisode,
    rewards: Vec<f32>,
}

/// Every chunk start of a set of labeled episodes, with rewards.
pub struct TransitionDataset {
    layout: ChunkLayout,
    gamma: f64,
    episodes: Vec<Prepared>,
    index: Vec<(u32, u32)>,
}

impl TransitionDataset {
    pub fn new(config: &PolicyConfig, normalizer: Normalizer, gamma: f64) -> Self {
        Self {
            layout: ChunkLayout::new(config, normalizer),
            gamma,
            episodes: Vec::new(),
            index: Vec::new(),
        }
    }

    /// Adds a labeled episode; returns the number of transitions (its length).
    pub fn push(&mut self, episode: &Episode) -> anyhow::Result<usize> {
        let (labels, chunks) = self.layout.prepare(episode)?;
        let t_len = chunks.len();
        anyhow::ensure!(
            labels.stage_of_step.len() == t_len,
            "episode {}: {} stage labels for {t_len} steps",
            episode.id,
            labels.stage_of_step.len()
        );
        let rewards = step_rewards(labels, episode.num_stages, chunks.success);
        let e = self.episodes.len() as u32;
        self.index.extend((0..t_len as u32).map(|t| (e, t)));
        self.episodes.push(Prepared { chunks, rewards });
        Ok(t_len)
    }

    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    pub fn num_episodes(&self) -> usize {
        self.episodes.len()
    }

    /// The transitions at `indices`.
    pub fn batch(&self, indices: &[usize]) -> TransitionBatch {
        let (h, dobs) = (self.layout.horizon, self.layout.obs_dim);
        let n = indices.len();
        let mut out = TransitionBatch {
            batch: self.layout.batch_with_capacity(n),
            reward: Vec::with_capacity(n),
            next_obs: Vec::with_capacity(n * dobs),
            done: Vec::with_capacity(n),
        };
        for &i in indices {
            let (e, t) = self.index[i];
            let ep = &self.episodes[e as usize];
            let t = t as usize;
            self.layout
                .push_chunk(&mut out.batch, &ep.chunks, t, h as u32);
            let (r, done) = chunk_return(&ep.rewards, t, h, self.gamma);
            let next = if done { ep.rewards.len() - 1 } else { t + h };
            out.reward.push(r);
            out.done.push(if done { 1.0 } else { 0.0 });
            out.next_obs
                .extend_from_slice(&ep.chunks.obs[next * dobs..(next + 1) * dobs]);
        }
        out
    }

    /// `size` transitions drawn uniformly with replacement.
    pub fn sample(&self, rng: &mut impl Rng, size: usize) -> TransitionBatch {
        let idx: Vec<usize> = (0..size).map(|_| rng.random_range(0..self.len())).collect();
        self.batch(&idx)
    }
}

impl TransitionBatch {
    /// The context after each chunk, on `device`.
    pub fn next_context(&self, device: &burn::prelude::Device) -> crate::model::Context {
        crate::model::Context::from_host(self.next_obs.clone(), self.batch.task.clone(), device)
    }
}
