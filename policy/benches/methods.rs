//! The paper's Table 4 analogue: ForesightFlow, IDQL and FQL on the same backbone, measured side
//! by side in one run: parameters (critic separately), training compute per step of every
//! stage, and decision latency at K = 1 and K = 5.
//! `cargo bench -p foresight-policy --bench methods` (figures recorded in docs/benchmarks.md).
//! FORESIGHT_BENCH_QUICK=1 for a short smoke run; FORESIGHT_BENCH_D_MODEL / _DEPTH for another
//! policy size (the critic follows it unless FORESIGHT_BENCH_CRITIC_D_MODEL / _DEPTH are set).

use foresight_policy::any_policy::latency_side_by_side;
use foresight_policy::critic::CriticConfig;
use foresight_policy::fql::{FqlConfig, FqlTrainer};
use foresight_policy::idql::{IdqlConfig, IdqlPolicy, IqlTrainer, Selection};
use foresight_policy::transitions::TransitionBatch;
use foresight_policy::{AnyPolicy, Batch, Method, Normalizer, PolicyConfig, Trainer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;
use support::{ACTION_DIM, OBS_DIM, bench_config, env};

mod support;

const BATCH: usize = 128;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn transitions(config: &PolicyConfig, rng: &mut ChaCha8Rng, size: usize) -> TransitionBatch {
    let h = config.horizon;
    let mut uniform =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect() };
    let batch = Batch {
        size,
        obs: uniform(size * config.obs_dim),
        entry_obs: vec![],
        task: (0..size).map(|i| (i % 5) as i64).collect(),
        actions: uniform(size * h * config.action_dim),
        y: (0..size).map(|i| (i % 2) as f32).collect(),
        success: (0..size).map(|i| (i % 2) as f32).collect(),
        demonstration: (0..size).map(|i| (i % 2) as f32).collect(),
        trained_steps: vec![],
    };
    TransitionBatch {
        next_obs: uniform(size * config.obs_dim),
        reward: uniform(size).iter().map(|r| r * 0.1).collect(),
        done: (0..size).map(|i| (i % 8 == 0) as i32 as f32).collect(),
        batch,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn timed(f: impl FnOnce()) -> f64 {
    let t = Instant::now();
    f();
    t.elapsed().as_secs_f64()
}

fn main() {
    let quick = std::env::var("FORESIGHT_BENCH_QUICK").is_ok();
    let (train_steps, warmup, decisions) = if quick { (3, 1, 5) } else { (20, 3, 60) };
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let config = bench_config();
    let critic = CriticConfig::new()
        .with_backbone(Some(config.backbone))
        .with_d_model(env("FORESIGHT_BENCH_CRITIC_D_MODEL").unwrap_or(config.d_model))
        .with_depth(env("FORESIGHT_BENCH_CRITIC_DEPTH").unwrap_or(config.depth))
        .with_heads(config.heads)
        .with_mlp_ratio(config.mlp_ratio);
    let normalizer = || Normalizer::identity(OBS_DIM, ACTION_DIM);
    println!(
        "policy: {} | critic d_model {} depth {} | batch {BATCH} | NFE {} | teacher NFE 20 | cores {threads}",
        config.shape_signature(),
        critic.d_model,
        critic.depth,
        config.nfe
    );

    // The stages: FF's decoupled step; the BC flow step (IDQL's sampler and FQL's teacher train
    // the same way); IDQL's IQL critic step; FQL's student + twin-Q step.
    let mut ff = Trainer::new(
        config.clone().with_objective(Method::Decoupled),
        normalizer(),
    )
    .unwrap();
    let mut bc = Trainer::new(config.clone().with_objective(Method::Bc), normalizer()).unwrap();
    let mut iql = IqlTrainer::new(&bc.config, critic.clone()).unwrap();
    let mut fql = FqlTrainer::new(&bc.policy(), FqlConfig::new(critic.clone())).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let batches: Vec<TransitionBatch> = (0..6)
        .map(|_| transitions(&config, &mut rng, BATCH))
        .collect();
    let (mut t_ff, mut t_bc, mut t_iql, mut t_fql) = (vec![], vec![], vec![], vec![]);
    // Interleaved round by round so machine noise hits every stage alike.
    for round in 0..(warmup + train_steps) {
        let b = &batches[round % batches.len()];
        let s = [
            timed(|| {
                ff.train_step(&b.batch).unwrap();
            }),
            timed(|| {
                bc.train_step(&b.batch).unwrap();
            }),
            timed(|| {
                iql.train_step(b).unwrap();
            }),
            timed(|| {
                fql.train_step(b).unwrap();
            }),
        ];
        if round >= warmup {
            t_ff.push(s[0]);
            t_bc.push(s[1]);
            t_iql.push(s[2]);
            t_fql.push(s[3]);
        }
    }
    let (m_ff, m_bc, m_iql, m_fql) = (
        median(t_ff) * 1e3,
        median(t_bc) * 1e3,
        median(t_iql) * 1e3,
        median(t_fql) * 1e3,
    );
    println!(
        "\n| stage | ms/step (median, batch {BATCH}) |\n|---|---|\n| ForesightFlow decoupled (one stage) | {m_ff:.1} |\n| BC flow (IDQL sampler / FQL teacher) | {m_bc:.1} |\n| IDQL: IQL critic (twin Q + V) | {m_iql:.1} |\n| FQL: student + twin Q (teacher ODE 20 steps) | {m_fql:.1} |"
    );

    let policies: Vec<(&str, AnyPolicy)> = vec![
        ("ForesightFlow", AnyPolicy::ForesightFlow(ff.policy())),
        (
            "IDQL (max Q)",
            AnyPolicy::Idql(IdqlPolicy::new(
                bc.policy(),
                iql.critic(),
                IdqlConfig::new(critic.clone()),
            )),
        ),
        (
            "IDQL (resample, beta 1)",
            AnyPolicy::Idql(IdqlPolicy::new(
                bc.policy(),
                iql.critic(),
                IdqlConfig::new(critic.clone()).with_selection(Selection::Resample { beta: 1.0 }),
            )),
        ),
        ("FQL", AnyPolicy::Fql(fql.policy())),
    ];
    let obs: Vec<f32> = (0..OBS_DIM).map(|i| (i as f32 * 0.1).sin()).collect();
    let refs: Vec<&AnyPolicy> = policies.iter().map(|(_, p)| p).collect();
    let lat = latency_side_by_side(&refs, &obs, 0, &[1, 5], 3, decisions, &mut rng).unwrap();
    println!(
        "\n| method | policy params | critic params | training-only params | train ms/step (stages) | latency K=1 ms (p90) | latency K=5 ms (p90) |\n|---|---|---|---|---|---|---|"
    );
    for ((name, policy), l) in policies.iter().zip(lat) {
        let c = policy.parameter_counts();
        let train = match policy {
            AnyPolicy::ForesightFlow(_) => format!("{m_ff:.1}"),
            AnyPolicy::Idql(_) => format!("{m_bc:.1} + {m_iql:.1} = {:.1}", m_bc + m_iql),
            AnyPolicy::Fql(_) => format!("{m_bc:.1} + {m_fql:.1} = {:.1}", m_bc + m_fql),
        };
        println!(
            "| {name} | {} | {} | {} | {train} | {:.2} ({:.2}) | {:.2} ({:.2}) |",
            c.policy,
            c.critic,
            c.training_only,
            l[0].median_ms,
            l[0].p90_ms,
            l[1].median_ms,
            l[1].p90_ms,
        );
    }
    println!(
        "\ntraining compute for N steps per stage, relative to ForesightFlow: IDQL {:.2}x, FQL {:.2}x",
        (m_bc + m_iql) / m_ff,
        (m_bc + m_fql) / m_ff
    );
}
