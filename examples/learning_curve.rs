//! The offline learning curve of one task (or, with TASK=all, of one policy for all five): train
//! on its scripted demonstrations (and, with
//! `AUTO`, autonomous rollouts), evaluate the policy every `EVERY` steps in the simulator.
//! How many offline steps a backbone needs before it completes stages is what `foresight up`'s
//! budget has to be weighed against (docs/benchmarks.md).
//!
//! ```sh
//! TASK=set_paper_roll MLP=1 D_MODEL=256 LR=1e-3 STEPS=20000 EVERY=4000 TRIALS=20 \
//!     cargo run --release --example learning_curve
//! ```
//! Variables (defaults): TASK (cube_stack), STEPS (3000), BATCH (64), EVERY (1000), TRIALS (10),
//! K (1), EXPERT (200), AUTO (0), LOSS (bc | decoupled | filtered_bc | cfm), EXEC (8; a list
//! such as `8,4,2` evaluates each execution horizon at every point), NOISE (1: the sampler's
//! noise scale; a list evaluates each),
//! Each line also gives the chunk error: the median distance between the planned and the
//! expert's TCP targets `EXEC` steps into a chunk, on held-out expert states.
//! D_MODEL (64), DEPTH (2), LR (3e-4), MLP (0 = transformer, 1 = MLP, 2 = residual MLP backbone),
//! MLP_RATIO (2: the residual blocks' and the transformer's feed-forward width over D_MODEL), EMA (the policy's
//! `ema_decay`, 0.999), WARMUP (0), DECAY (0: constant LR after the warm-up), MIN_LR (0.1),
//! DART and DART_HOLD (the demonstrations' executed, unrecorded noise and the steps each draw is
//! held; default `EXPERT_DART`).
use foresight_actor::eval::evaluate;
use foresight_actor::rollout::RolloutSettings;
use foresight_common::Episode;
use foresight_policy::{Method, PolicyConfig, Trainer};
use std::time::Instant;

#[path = "support/mod.rs"]
mod support;
use support::env;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> anyhow::Result<()> {
    let task: String = env("TASK", "cube_stack".to_string());
    let steps: u64 = env("STEPS", 3000);
    let batch: usize = env("BATCH", 64);
    let every: u64 = env("EVERY", 1000);
    let trials: usize = env("TRIALS", 10);
    let k: usize = env("K", 1);
    let n_exp: u64 = env("EXPERT", 200);
    let n_auto: u64 = env("AUTO", 0);
    let loss: String = env("LOSS", "bc".to_string());
    let dart = foresight_sim::Dart {
        amplitude: env("DART", foresight_sim::EXPERT_DART.amplitude),
        hold: env("DART_HOLD", foresight_sim::EXPERT_DART.hold),
    };
    let execs: Vec<usize> = env("EXEC", "8".to_string())
        .split(',')
        .map(|v| v.trim().parse())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("EXEC: a comma-separated list of step counts ({e})"))?;
    let noises: Vec<f64> = env("NOISE", "1".to_string())
        .split(',')
        .map(|v| v.trim().parse())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("NOISE: a comma-separated list of noise scales ({e})"))?;
    let settings: Vec<(usize, f64)> = execs
        .iter()
        .flat_map(|&e| noises.iter().map(move |&n| (e, n)))
        .collect();
    let t0 = Instant::now();
    // TASK=all trains one policy on every task's episodes and evaluates each task
    let train_tasks: Vec<String> = if task == "all" {
        foresight_sim::TASKS.iter().map(|t| t.to_string()).collect()
    } else {
        vec![task.clone()]
    };
    let mut eps: Vec<Episode> = Vec::new();
    for t in &train_tasks {
        eps.extend((0..n_exp).map(|s| foresight_sim::expert_episode_with_dart(t, s, dart)));
        eps.extend((0..n_auto).map(|s| foresight_sim::autonomous_episode(t, 1_000_000 + s)));
    }
    for e in &mut eps {
        foresight_labeler::label_in_place(e, None)?;
    }
    println!(
        "{} episodes in {:.1}s",
        eps.len(),
        t0.elapsed().as_secs_f64()
    );
    let od = eps[0].steps[0].obs.len();
    let tasks: Vec<String> = foresight_sim::TASKS.iter().map(|s| s.to_string()).collect();
    let objective = match loss.parse::<Method>() {
        Ok(m @ (Method::Bc | Method::Decoupled | Method::FilteredBc | Method::Cfm)) => m,
        _ => anyhow::bail!("LOSS={loss}: use bc, decoupled, filtered_bc or cfm"),
    };
    let specs = foresight_sim::TASKS
        .iter()
        .map(|t| foresight_sim::spec(t))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let anchors = foresight_policy::anchors::shared_anchors(&specs)?;
    let ad = eps[0].steps[0].action.len();
    let cfg = PolicyConfig::new(ad, od, tasks)
        .with_action_anchors(anchors)
        .with_ema_decay(env("EMA", 0.999))
        .with_warmup_steps(env("WARMUP", 0))
        .with_decay_steps(env("DECAY", 0))
        .with_min_lr_ratio(env("MIN_LR", 0.1))
        .with_d_model(env("D_MODEL", 64))
        .with_depth(env("DEPTH", 2))
        .with_learning_rate(env("LR", 3e-4))
        .with_objective(objective)
        .with_mlp_ratio(env("MLP_RATIO", 2))
        .with_backbone(match env("MLP", 0) {
            1 => foresight_policy::Backbone::Mlp,
            2 => foresight_policy::Backbone::ResidualMlp,
            _ => foresight_policy::Backbone::Transformer,
        });
    // held-out expert episodes (seeds the training set does not use) for the chunk error
    let held: Vec<Vec<Episode>> = train_tasks
        .iter()
        .map(|t| {
            (0..10)
                .map(|s| foresight_sim::expert_episode(t, 500_000 + s))
                .collect()
        })
        .collect();
    let norm = foresight_learner::offline::fit_normalizer(&eps, &cfg)?;
    let data = foresight_learner::offline::chunk_dataset(&cfg, &norm, &eps)?;
    println!("{} chunks", data.len());
    let mut trainer = Trainer::new(cfg, norm)?;
    let t1 = Instant::now();
    let mut acc = 0.0;
    let mut n = 0;
    while trainer.step < steps {
        let b = data.sample(&mut trainer.rng, batch);
        let s = trainer.train_step(&b)?;
        acc += s.loss as f64;
        n += 1;
        if trainer.step % every == 0 {
            let train_s = t1.elapsed().as_secs_f64();
            let trained = trainer.policy();
            for &(exec, noise) in &settings {
                let mut p = trained.clone();
                p.config.noise_scale = noise;
                let r = evaluate(
                    &p,
                    &train_tasks,
                    trials,
                    RolloutSettings {
                        k,
                        execute_steps: exec,
                    },
                    2,
                    &foresight_sim::Sim::new,
                    &|_, _| {},
                )?;
                for ((t, r), held) in train_tasks.iter().zip(&r).zip(&held) {
                    println!(
                        "step {} loss {:.4} train {:.0}s {t} exec {exec} noise {noise} | chunk error {:.1} mm | SR {:.2} score {:.3} stages {:?}",
                        trainer.step,
                        acc / n as f64,
                        train_s,
                        chunk_error_mm(&p, held, t, exec)?,
                        r.success_rate,
                        r.stage_score,
                        r.stage_completion
                    );
                }
            }
            if env("DIAG", 0) == 1 && train_tasks.len() == 1 {
                let mut p = trained.clone();
                p.config.noise_scale = settings[0].1;
                diagnose(&p, &task, execs[0])?;
            }
            acc = 0.0;
            n = 0;
        }
    }
    Ok(())
}

/// Median distance (mm) between the TCP targets the policy plans for the `exec`-th step of a
/// chunk (K = 1, zero noise) and the expert's own targets at that step, over held-out expert
/// states: how far an open-loop chunk strays from the demonstration. Both arms, every 4th state.
fn chunk_error_mm(
    policy: &foresight_policy::Policy,
    held: &[Episode],
    task: &str,
    exec: usize,
) -> anyhow::Result<f64> {
    let task_idx = foresight_sim::task_index(task).expect("known task");
    let noise = vec![0.0; policy.endpoint_len()];
    let da = foresight_sim::ACTION_DIM;
    let mut errs = Vec::new();
    for ep in held {
        for t in (0..ep.steps.len().saturating_sub(exec)).step_by(4) {
            let d = policy.decide_with_noise(&ep.steps[t].obs, task_idx, &noise)?;
            let k = exec - 1;
            let plan = &d.chunk[k * da..(k + 1) * da];
            let expert = &ep.steps[t + k].action;
            for arm in 0..2 {
                let e: f32 = (0..3)
                    .map(|i| (plan[arm * 5 + i] - expert[arm * 5 + i]).powi(2))
                    .sum();
                errs.push(e.sqrt() as f64 * 1000.0);
            }
        }
    }
    errs.sort_by(f64::total_cmp);
    Ok(errs.get(errs.len() / 2).copied().unwrap_or(f64::NAN))
}

/// DIAG=1: per failed trial, the final stage flags, holds, and the active object's offset from
/// its destination (mm; observation 123..126), and the closest horizontal approach.
fn diagnose(policy: &foresight_policy::Policy, task: &str, exec: usize) -> anyhow::Result<()> {
    use rand::SeedableRng;
    let p = std::sync::Arc::new(policy.clone());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    for seed in 0..10u64 {
        let mut sim = foresight_sim::Sim::new();
        let ep = foresight_actor::rollout::run_episode_with(
            &mut sim,
            &mut || Ok((p.clone(), 0)),
            task,
            900_000 + seed,
            format!("diag-{seed}"),
            "diag",
            RolloutSettings {
                k: 1,
                execute_steps: exec,
            },
            &mut rng,
            &mut |_, _| {},
        )?;
        if ep.is_success() {
            println!("  diag seed {seed}: success in {} steps", ep.len());
            continue;
        }
        let last = &ep.steps.last().expect("steps").obs;
        let f = &last[123..126];
        let closest = ep
            .steps
            .iter()
            .map(|s| (s.obs[123].powi(2) + s.obs[124].powi(2)).sqrt() * 1000.0)
            .fold(f32::INFINITY, f32::min);
        // when a gripper took or lost hold, and where the active object was then
        let mut timeline = String::new();
        for (t, w) in ep.steps.windows(2).enumerate() {
            let (a, b) = (&w[0].obs, &w[1].obs);
            for (arm, i) in [("L", 5), ("R", 11)] {
                if a[i] != b[i] {
                    timeline.push_str(&format!(
                        " {arm}{}@{}({:.0},{:.0},{:.0})",
                        if b[i] > 0.5 { "+" } else { "-" },
                        t + 1,
                        b[123] * 1000.0,
                        b[124] * 1000.0,
                        b[125] * 1000.0
                    ));
                }
            }
        }
        println!("    holds:{timeline}");
        if env("DIAG_TRACE", 0) == 1 {
            // the last hold of the episode, every 2nd step: TCP z of the holding arm and the
            // active object's offset from its destination (mm), and the executed grip command
            let arm = if ep.steps.iter().rev().any(|s| s.obs[5] > 0.5) {
                0
            } else {
                1
            };
            for (t, s) in ep.steps.iter().enumerate().step_by(2) {
                if s.obs[arm * 6 + 5] > 0.5 || (t > 0 && ep.steps[t - 1].obs[arm * 6 + 5] > 0.5) {
                    println!(
                        "      t{t} arm{arm} z {:.0} wrist {:.2} dest-active ({:.0}, {:.0}, {:.0}) slot 0 scalar {:.2} grip {:.1} act z {:.0}",
                        s.obs[arm * 6 + 2] * 1000.0,
                        s.obs[arm * 6 + 3],
                        s.obs[123] * 1000.0,
                        s.obs[124] * 1000.0,
                        s.obs[125] * 1000.0,
                        s.obs[20], // slot 0: x, y, z, scalar (the roll: its uprightness)
                        s.action[arm * 5 + 4],
                        s.action[arm * 5 + 2] * 1000.0
                    );
                }
            }
        }
        println!(
            "  diag seed {seed}: {} steps, done {:?}, held L/R {}/{}, grip L/R {:.2}/{:.2}, dest-active ({:.0}, {:.0}, {:.0}) mm, closest xy {:.0} mm",
            ep.len(),
            &last[126..130],
            last[5],
            last[11],
            last[4],
            last[10],
            f[0] * 1000.0,
            f[1] * 1000.0,
            f[2] * 1000.0,
            closest
        );
    }
    Ok(())
}
