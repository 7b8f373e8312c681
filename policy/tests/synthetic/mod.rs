//! Synthetic conditional distributions with known answers, shared by the method tests.
#![allow(dead_code)]

use foresight_policy::{Backbone, Batch, LossMode, NormalizationMode, Normalizer, PolicyConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A one-dimensional context c in [0, 1], one action dimension, horizon 2, an MLP trunk.
pub fn tiny_config(mode: LossMode) -> PolicyConfig {
    PolicyConfig::new(1, 1, vec!["synthetic".into()])
        .with_horizon(2)
        .with_backbone(Backbone::Mlp)
        .with_d_model(64)
        .with_depth(3)
        .with_loss_mode(mode)
        .with_normalization(NormalizationMode::MeanStd)
        .with_learning_rate(1e-3)
        .with_seed(7)
}

pub fn identity(config: &PolicyConfig) -> Normalizer {
    Normalizer::identity(config.obs_dim, config.action_dim)
}

/// Two-mode mixture: with probability c both chunk actions are near +1, else near -1, so
/// E[a | c] = 2c - 1; the potential label is Y ~ Bernoulli(p(c)) independently.
pub fn mixture_batch(
    rng: &mut ChaCha8Rng,
    size: usize,
    horizon: usize,
    p: impl Fn(f32) -> f32,
) -> Batch {
    let mut b = Batch {
        size,
        obs: vec![],
        task: vec![],
        actions: vec![],
        y: vec![],
        success: vec![],
    };
    for _ in 0..size {
        let c: f32 = rng.random();
        let mode = if rng.random::<f32>() < c { 1.0 } else { -1.0 };
        for _ in 0..horizon {
            b.actions.push(mode + 0.05 * (rng.random::<f32>() - 0.5));
        }
        let y = if rng.random::<f32>() < p(c) { 1.0 } else { 0.0 };
        b.obs.push(c);
        b.task.push(0);
        b.y.push(y);
        b.success.push(y);
    }
    b
}

/// Mixed-quality data: success rate p(c); successful chunks act near +1, failed ones near -1.
pub fn mixed_quality_batch(
    rng: &mut ChaCha8Rng,
    size: usize,
    horizon: usize,
    p: impl Fn(f32) -> f32,
    force_y: Option<f32>,
) -> Batch {
    let mut b = Batch {
        size,
        obs: vec![],
        task: vec![],
        actions: vec![],
        y: vec![],
        success: vec![],
    };
    for _ in 0..size {
        let c: f32 = rng.random();
        let success = rng.random::<f32>() < p(c);
        let a = if success { 1.0 } else { -1.0 };
        for _ in 0..horizon {
            b.actions.push(a + 0.05 * (rng.random::<f32>() - 0.5));
        }
        let y = force_y.unwrap_or(if success { 1.0 } else { 0.0 });
        b.obs.push(c);
        b.task.push(0);
        b.y.push(y);
        b.success.push(y);
    }
    b
}
