//! Synthetic conditional distributions with known answers, shared by the method tests.
#![allow(dead_code)]

use foresight_policy::transitions::TransitionBatch;
use foresight_policy::{Backbone, Batch, Method, NormalizationMode, Normalizer, PolicyConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A one-dimensional context c in [0, 1], one action dimension, horizon 2, an MLP trunk.
pub fn tiny_config(mode: Method) -> PolicyConfig {
    PolicyConfig::new(1, 1, vec!["synthetic".into()])
        .with_horizon(2)
        .with_backbone(Backbone::Mlp)
        .with_d_model(64)
        .with_depth(3)
        .with_objective(mode)
        .with_normalization(NormalizationMode::MeanStd)
        .with_learning_rate(1e-3)
        .with_seed(7)
}

/// The largest absolute difference between two equally long slices.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "comparing slices of different lengths");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

pub fn identity(config: &PolicyConfig) -> Normalizer {
    Normalizer::identity(config.obs_dim, config.action_dim)
}

/// A batch of `size` chunks: context c ~ U[0, 1] and, per chunk, `draw(c, rng)` gives the
/// chunk's action level (every step near it) and its label y.
fn batch_of(
    rng: &mut ChaCha8Rng,
    size: usize,
    horizon: usize,
    mut draw: impl FnMut(f32, &mut ChaCha8Rng) -> (f32, f32),
) -> Batch {
    let mut b = Batch {
        size,
        obs: vec![],
        entry_obs: vec![],
        task: vec![],
        actions: vec![],
        y: vec![],
        success: vec![],
        demonstration: vec![],
        trained_steps: vec![],
    };
    for _ in 0..size {
        let c: f32 = rng.random();
        let (a, y) = draw(c, rng);
        for _ in 0..horizon {
            b.actions.push(a + 0.05 * (rng.random::<f32>() - 0.5));
        }
        b.obs.push(c);
        b.task.push(0);
        b.y.push(y);
        b.success.push(y);
        b.demonstration.push(0.0);
    }
    b
}

/// Bandit transitions for the critic tests: the chunks of [`batch_of`], every one terminal,
/// with reward `reward(level)`.
pub fn terminal_transitions(
    rng: &mut ChaCha8Rng,
    size: usize,
    horizon: usize,
    mut draw: impl FnMut(f32, &mut ChaCha8Rng) -> (f32, f32),
    reward: impl Fn(f32) -> f32,
) -> TransitionBatch {
    let mut rewards = Vec::with_capacity(size);
    let batch = batch_of(rng, size, horizon, |c, rng| {
        let (level, y) = draw(c, rng);
        rewards.push(reward(level));
        (level, y)
    });
    TransitionBatch {
        next_obs: batch.obs.clone(),
        done: vec![1.0; size],
        reward: rewards,
        batch,
    }
}

fn bernoulli(rng: &mut ChaCha8Rng, p: f32) -> f32 {
    if rng.random::<f32>() < p { 1.0 } else { 0.0 }
}

/// Two-mode mixture: with probability c both chunk actions are near +1, else near -1, so
/// E[a | c] = 2c - 1; the potential label is Y ~ Bernoulli(p(c)) independently.
pub fn mixture_batch(
    rng: &mut ChaCha8Rng,
    size: usize,
    horizon: usize,
    p: impl Fn(f32) -> f32,
) -> Batch {
    batch_of(rng, size, horizon, |c, rng| {
        (2.0 * bernoulli(rng, c) - 1.0, bernoulli(rng, p(c)))
    })
}

/// Mixed-quality data: success rate p(c); successful chunks act near +1, failed ones near -1.
/// `force_y` overrides every label (an over-optimistic labelling).
pub fn mixed_quality_batch(
    rng: &mut ChaCha8Rng,
    size: usize,
    horizon: usize,
    p: impl Fn(f32) -> f32,
    force_y: Option<f32>,
) -> Batch {
    batch_of(rng, size, horizon, |c, rng| {
        let success = bernoulli(rng, p(c));
        (2.0 * success - 1.0, force_y.unwrap_or(success))
    })
}
