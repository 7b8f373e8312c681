//! The GPU path: training steps and a best-of-K decision on burn's wgpu backend agree with the
//! CPU backend's (flex) within a tolerance, for the MLP and the transformer backbone. Built
//! with `--features wgpu`; any Vulkan driver serves, and CI installs Mesa's lavapipe (a
//! software one), so the GPU code path runs without a GPU. `FORESIGHT_TEST_WGPU` picks the
//! adapter (default `wgpu`, the best one present).
#![cfg(feature = "wgpu")]

mod synthetic;

use foresight_policy::device::DeviceChoice;
use foresight_policy::trainer::cpu_device;
use foresight_policy::{Backbone, Method, PolicyConfig, Trainer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use synthetic::*;

/// Relative tolerance on losses, absolute on actions and scores: float32 kernels that sum in
/// another order (GEMM tiling, reductions) differ by about 1e-6 per step; three Adam steps and
/// ten Euler steps stay far inside these.
const LOSS_RTOL: f32 = 1e-3;
const VALUE_ATOL: f32 = 1e-3;

fn wgpu() -> burn::prelude::Device {
    let choice: DeviceChoice = std::env::var("FORESIGHT_TEST_WGPU")
        .unwrap_or_else(|_| "wgpu".into())
        .parse()
        .unwrap();
    choice.device().unwrap()
}

fn agree(config: PolicyConfig) {
    let name = format!("{:?}", config.backbone);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let batch = mixed_quality_batch(&mut rng, 32, config.horizon, |c| c, None);
    let mut cpu = Trainer::new_on(config.clone(), identity(&config), cpu_device()).unwrap();
    let mut gpu = Trainer::new_on(config.clone(), identity(&config), wgpu()).unwrap();
    assert_ne!(
        gpu.device, cpu.device,
        "{name}: the wgpu trainer is on the CPU"
    );
    let first = gpu.train_step(&batch).unwrap();
    let again = cpu.train_step(&batch).unwrap();
    assert!(
        (first.loss - again.loss).abs() <= LOSS_RTOL * again.loss.abs().max(1e-6),
        "{name} step 0: loss cpu {} wgpu {}",
        again.loss,
        first.loss
    );
    for step in 1..3 {
        let (a, b) = (
            cpu.train_step(&batch).unwrap(),
            gpu.train_step(&batch).unwrap(),
        );
        assert!(
            a.loss.is_finite() && b.loss.is_finite(),
            "{name}: {a:?} {b:?}"
        );
        assert!(
            (a.loss - b.loss).abs() <= LOSS_RTOL * a.loss.abs().max(1e-6),
            "{name} step {step}: loss cpu {} wgpu {}",
            a.loss,
            b.loss
        );
        assert!(
            (a.mean_weight - b.mean_weight).abs() <= LOSS_RTOL * a.mean_weight.abs(),
            "{name} step {step}: AWR weight cpu {} wgpu {}",
            a.mean_weight,
            b.mean_weight
        );
    }
    let (pc, pg) = (cpu.policy(), gpu.policy());
    let noise = pc.draw_noise(&mut rng, 5);
    let (dc, dg) = (
        pc.decide_with_noise(&[0.3], 0, &noise).unwrap(),
        pg.decide_with_noise(&[0.3], 0, &noise).unwrap(),
    );
    let chunk = max_abs_diff(&dc.chunk, &dg.chunk);
    let scores = max_abs_diff(&dc.scores, &dg.scores);
    assert!(
        chunk <= VALUE_ATOL && scores <= VALUE_ATOL,
        "{name}: decision differs by {chunk} (chunk), {scores} (scores)"
    );
    assert_eq!(
        dc.chosen, dg.chosen,
        "{name}: best-of-5 picked another candidate"
    );
    println!("{name}: 3 steps and a K = 5 decision agree (chunk {chunk:.2e}, scores {scores:.2e})");
}

#[test]
fn training_steps_and_a_decision_on_wgpu_match_the_cpu() {
    agree(tiny_config(Method::Decoupled));
    agree(
        tiny_config(Method::Decoupled)
            .with_backbone(Backbone::Transformer)
            .with_d_model(32)
            .with_depth(2)
            .with_horizon(4),
    );
}
