//! Policy benchmarks: train steps/s per loss mode at batch 128, and best-of-K decision latency.
//! `cargo bench --workspace --bench policy` (figures recorded in docs/benchmarks.md).
//! Set FORESIGHT_BENCH_QUICK=1 for a short smoke run, FORESIGHT_BENCH_BACKBONE=residual_mlp for
//! the learner's default network (support/mod.rs).

use foresight_policy::{
    Backbone, Batch, Method, Normalizer, PolicyConfig, Trainer, parameter_counts,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;
use support::{ACTION_DIM, OBS_DIM, bench_config};

mod support;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn batch(config: &PolicyConfig, rng: &mut ChaCha8Rng, size: usize) -> Batch {
    Batch {
        size,
        obs: (0..size * config.obs_dim)
            .map(|_| rng.random::<f32>() * 2.0 - 1.0)
            .collect(),
        entry_obs: vec![],
        task: (0..size).map(|i| (i % 5) as i64).collect(),
        actions: (0..size * config.horizon * config.action_dim)
            .map(|_| rng.random::<f32>() * 2.0 - 1.0)
            .collect(),
        y: (0..size)
            .map(|_| rng.random_bool(0.5) as i32 as f32)
            .collect(),
        success: (0..size)
            .map(|_| rng.random_bool(0.5) as i32 as f32)
            .collect(),
        demonstration: (0..size).map(|i| (i % 2) as f32).collect(),
        trained_steps: vec![],
    }
}

/// Floating-point operations of one pass of the transformer velocity field over `rows` chunks
/// (2 per multiply-add of every linear layer and of attention; the context is encoded once per
/// decision, so it is left out). Turns the decision latency into GFLOP/s for the roofline.
fn velocity_pass_flops(c: &PolicyConfig, rows: usize) -> f64 {
    let (d, h, r) = (c.d_model as f64, c.horizon as f64, c.mlp_ratio as f64);
    let per_token = c.token_dim() as f64 * d
        + c.depth as f64 * (4.0 * d * d + 2.0 * r * d * d + 2.0 * h * d)
        + d * (c.action_dim as f64 + 1.0);
    let per_row = 2.0 * d * d + (6 * c.depth + 2) as f64 * d * d;
    2.0 * rows as f64 * (h * per_token + per_row)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let quick = std::env::var("FORESIGHT_BENCH_QUICK").is_ok();
    let (train_steps, warmup, decisions) = if quick { (3, 1, 5) } else { (30, 3, 50) };
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let config = bench_config();
    let probe = Trainer::new(config.clone(), Normalizer::identity(OBS_DIM, ACTION_DIM)).unwrap();
    let (total, head) = parameter_counts(&probe.model);
    println!(
        "default model: {} | params {total} | potential head {head} | cores {threads} | backend flex",
        config.shape_signature()
    );

    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let batches: Vec<Batch> = (0..8).map(|_| batch(&config, &mut rng, 128)).collect();
    // (name, config, threads one step splits its batch over: Trainer::set_train_threads).
    let variants: Vec<(String, PolicyConfig, usize)> = vec![
        ("bc".into(), config.clone().with_objective(Method::Bc), 1),
        (
            "bc, 2 train threads".into(),
            config.clone().with_objective(Method::Bc),
            2,
        ),
        (
            "filtered_bc".into(),
            config.clone().with_objective(Method::FilteredBc),
            1,
        ),
        (
            "coupled".into(),
            config.clone().with_objective(Method::Coupled),
            1,
        ),
        (
            "decoupled".into(),
            config.clone().with_objective(Method::Decoupled),
            1,
        ),
        (
            "decoupled, 2 train threads".into(),
            config.clone().with_objective(Method::Decoupled),
            2,
        ),
        (
            "decoupled_nfe20_baseline".into(),
            config
                .clone()
                .with_objective(Method::Decoupled)
                .with_baseline_nfe(20),
            1,
        ),
    ];
    println!("\n| loss mode | train steps/s (batch 128) | ms/step (median) |\n|---|---|---|");
    let mut rates = std::collections::BTreeMap::new();
    // Interleave the variants round by round so machine noise hits all of them alike.
    let mut trainers: Vec<Trainer> = variants
        .iter()
        .map(|(_, c, threads)| {
            let mut t = Trainer::new(c.clone(), Normalizer::identity(OBS_DIM, ACTION_DIM)).unwrap();
            t.set_train_threads(*threads);
            t
        })
        .collect();
    let mut times: Vec<Vec<f64>> = vec![vec![]; variants.len()];
    for round in 0..(warmup + train_steps) {
        for (i, t) in trainers.iter_mut().enumerate() {
            let start = Instant::now();
            t.train_step(&batches[round % batches.len()]).unwrap();
            if round >= warmup {
                times[i].push(start.elapsed().as_secs_f64());
            }
        }
    }
    for ((name, _, _), t) in variants.iter().zip(times) {
        let m = median(t);
        rates.insert(name.clone(), 1.0 / m);
        println!("| {name} | {:.2} | {:.1} |", 1.0 / m, m * 1e3);
    }
    println!(
        "\nratio decoupled / bc (time per step): {:.3}   nfe20-baseline / bc: {:.3}",
        rates["bc"] / rates["decoupled"],
        rates["bc"] / rates["decoupled_nfe20_baseline"]
    );
    println!(
        "speed-up of 2 train threads: bc {:.2}x, decoupled {:.2}x",
        rates["bc, 2 train threads"] / rates["bc"],
        rates["decoupled, 2 train threads"] / rates["decoupled"]
    );

    let policy = trainers.pop().unwrap().policy();
    let obs: Vec<f32> = (0..OBS_DIM).map(|i| (i as f32 * 0.1).sin()).collect();
    println!(
        "\n| K | decision latency ms (median, NFE {}) | p90 ms | vs K=1 | GFLOP/s |\n|---|---|---|---|---|",
        policy.config.nfe
    );
    let mut base = 0.0;
    for k in [1usize, 2, 4, 8, 16] {
        let mut lat = vec![];
        for i in 0..(decisions + 3) {
            let start = Instant::now();
            policy.decide(&obs, 0, k, &mut rng).unwrap();
            if i >= 3 {
                lat.push(start.elapsed().as_secs_f64() * 1e3);
            }
        }
        lat.sort_by(f64::total_cmp);
        let m = lat[lat.len() / 2];
        let p90 = lat[lat.len() * 9 / 10];
        if k == 1 {
            base = m;
        }
        // The flop count is the transformer's; other backbones print none.
        let gflops = if policy.config.backbone == Backbone::Transformer {
            velocity_pass_flops(&policy.config, k) * policy.config.nfe as f64 / (m * 1e6)
        } else {
            f64::NAN
        };
        println!(
            "| {k} | {m:.2} | {p90:.2} | {:.2}x | {gflops:.1} |",
            m / base
        );
    }
}
