//! `foresight reproduce`: from one dataset, one backbone and one step budget, train every method,
//! evaluate it under the paper's protocol and run the analyses of Tables 1/2, 5, 6, 7, Figures 5
//! and 7-9 and appendix E. The numbers land in [`Results`]; `markdown.rs` and `figures.rs` turn
//! them into `report.md` and PNGs.

use crate::calibration::{CalibrationRun, calibrate};
use crate::config::{Hooks, Provenance, ReproduceConfig};
use crate::curves::{Curve, curve};
use crate::potential::{all_frames, sample_frames};
use crate::ranking::{Ranking, rank};
use crate::seeds::{SeedAverage, SeedTask, pool, training_seed};
use crate::timing::{Timing, time_baselines};
use anyhow::Context as _;
use foresight_actor::eval::{TaskResult, evaluate};
use foresight_actor::rollout::RolloutSettings;
use foresight_common::{Environment, Episode, Outcome};
use foresight_learner::config::LearnerConfig;
use foresight_learner::interface::{EnvInterface, policy_config};
use foresight_learner::offline::{chunk_dataset, fit_normalizer, load_labeled_dataset, pretrain};
use foresight_learner::pretrain::{BaseInfo, PretrainProgress, ensure_base};
use foresight_policy::Method;
use foresight_policy::{AnyPolicy, ChunkDataset, Policy, PolicyConfig, Trainer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainRun {
    pub method: Method,
    /// Index of the training seed (0 .. seeds) and the PolicyConfig.seed it trained from.
    #[serde(default)]
    pub seed: usize,
    #[serde(default)]
    pub policy_seed: u64,
    pub steps: u64,
    /// Steps of the separate critic (IDQL) or of the student + critic (FQL); 0 for the flow
    /// methods.
    #[serde(default)]
    pub critic_steps: u64,
    pub wall_s: f64,
    pub steps_per_s: f64,
    /// Mean loss over the last 10 % of steps.
    pub final_loss: f64,
    pub checkpoint: PathBuf,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalRun {
    pub method: Method,
    pub k: usize,
    /// Wall time of all seeds' evaluations.
    pub wall_s: f64,
    /// Pooled over the training seeds: per task, trials x seeds trials (SR the mean over seeds,
    /// stage score and completion likewise).
    pub results: Vec<TaskResult>,
    /// Each training seed's results, in seed order, on the same trial seeds.
    #[serde(default)]
    pub per_seed: Vec<Vec<TaskResult>>,
    /// Per task over seeds: SR with its 95 % Wilson interval, stage score with its spread,
    /// stage completion with intervals.
    #[serde(default)]
    pub tasks: Vec<SeedTask>,
    /// The average over tasks, with the same intervals.
    #[serde(default)]
    pub average: SeedAverage,
}

impl EvalRun {
    /// Pools the per-seed evaluations of one method at one K.
    pub fn from_seeds(
        method: Method,
        k: usize,
        wall_s: f64,
        per_seed: Vec<Vec<TaskResult>>,
    ) -> anyhow::Result<EvalRun> {
        let (results, tasks, average) = pool(&per_seed)?;
        Ok(EvalRun {
            method,
            k,
            wall_s,
            results,
            per_seed,
            tasks,
            average,
        })
    }

    /// The per-task summary over seeds.
    pub fn seed_task(&self, task: &str) -> Option<&SeedTask> {
        self.tasks.iter().find(|r| r.task == task)
    }

    pub fn mean_success(&self) -> f64 {
        self.results.iter().map(|r| r.success_rate).sum::<f64>() / self.results.len().max(1) as f64
    }
    pub fn mean_score(&self) -> f64 {
        self.results.iter().map(|r| r.stage_score).sum::<f64>() / self.results.len().max(1) as f64
    }
    pub fn task(&self, task: &str) -> Option<&TaskResult> {
        self.results.iter().find(|r| r.task == task)
    }
}

/// The base policy the flow methods fine-tuned from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaseRun {
    pub dir: PathBuf,
    /// Whether this run pretrained it (false: the cached one).
    pub trained: bool,
    /// Seconds this run spent on it (pretraining, or checking the cache).
    pub seconds: f64,
    /// Its `base.json`.
    pub info: BaseInfo,
    /// "pretrained N steps in S s (...)" or "cached at DIR (...)".
    pub summary: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetSummary {
    pub episodes: usize,
    pub train_episodes: usize,
    pub heldout_episodes: usize,
    pub train_chunks: usize,
    pub heldout_frames: usize,
    pub unlabeled_skipped: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Results {
    pub config: ReproduceConfig,
    pub provenance: Provenance,
    /// The embedded suite this build simulates (`foresight_sim::SUITE_VERSION`).
    #[serde(default)]
    pub suite_version: u32,
    /// The suite version of the dataset (its `suite.json`; 1 for a dataset without one).
    #[serde(default)]
    pub dataset_suite_version: Option<u32>,
    /// The training seed whose policies the single-policy analyses use (calibration, ranking
    /// fidelity, curvature, potential curves, Table 4).
    #[serde(default)]
    pub analysis_seed: usize,
    pub policy: String,
    pub parameters: usize,
    pub potential_head_parameters: usize,
    pub dataset: DatasetSummary,
    pub stage_names: Vec<(String, Vec<String>)>,
    pub training: Vec<TrainRun>,
    pub evaluation: Vec<EvalRun>,
    pub calibration: Vec<CalibrationRun>,
    pub ranking: Option<Ranking>,
    pub timing: Timing,
    pub curves: Vec<Curve>,
    pub notes: Vec<String>,
    /// (phase, seconds).
    pub phases: Vec<(String, f64)>,
    pub wall_s: f64,
    /// The Table 4 analogue, when a separate-critic baseline ran.
    #[serde(default)]
    pub efficiency: Vec<Efficiency>,
    /// The base policy every flow method fine-tuned from; `None`: from scratch.
    #[serde(default)]
    pub base: Option<BaseRun>,
}

/// One row of the Table 4 analogue: size, training compute and decision latency of a method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Efficiency {
    pub method: Method,
    /// Policy, critic (value-related only) and training-only parameters.
    pub params: foresight_policy::ParamCounts,
    /// Training wall time of all its stages (methods train concurrently).
    pub train_s: f64,
    /// (K, median ms, p90 ms), measured side by side with the other rows.
    pub latency: Vec<(usize, f64, f64)>,
}

impl Results {
    pub fn eval(&self, method: Method, k: usize) -> Option<&EvalRun> {
        self.evaluation
            .iter()
            .find(|e| e.method == method && e.k == k)
    }

    pub fn stage_names(&self, task: &str) -> Vec<String> {
        self.stage_names
            .iter()
            .find(|(t, _)| t == task)
            .map(|(_, s)| s.clone())
            .unwrap_or_default()
    }
}

/// Splits episodes per task, by id, into training and held-out (every n-th).
pub fn split_holdout(episodes: Vec<Episode>, every: usize) -> (Vec<Episode>, Vec<Episode>) {
    let mut eps = episodes;
    eps.sort_by(|a, b| (&a.task, &a.id).cmp(&(&b.task, &b.id)));
    let (mut train, mut held) = (Vec::new(), Vec::new());
    let mut index_in_task = 0usize;
    let mut last_task = String::new();
    for e in eps {
        if e.task != last_task {
            last_task = e.task.clone();
            index_in_task = 0;
        }
        if index_in_task % every == every - 1 {
            held.push(e);
        } else {
            train.push(e);
        }
        index_in_task += 1;
    }
    (train, held)
}

/// The base policy a run fine-tunes from, and where it came from (for error messages).
#[derive(Clone, Copy)]
pub struct Init<'a> {
    pub policy: &'a Policy,
    pub dir: &'a Path,
}

/// The trainer a flow method starts from: fresh (`init` = `None`), or on the base's weights and
/// normalizer with `config`'s objective, seed and schedule (`foresight_learner::pretrain::
/// fine_tune`).
pub fn method_trainer(
    config: PolicyConfig,
    normalizer: &foresight_policy::Normalizer,
    init: Option<Init>,
) -> anyhow::Result<Trainer> {
    match init {
        None => Trainer::new(config, normalizer.clone()),
        Some(b) => foresight_learner::pretrain::fine_tune(config, b.policy, b.dir),
    }
}

/// Where training run `seed` of `method` keeps its checkpoint: `checkpoints/<method>` for seed
/// 0 (the policy of the single-policy analyses), `checkpoints/<method>-seed<i>` for the others.
pub fn checkpoint_dir(cfg: &ReproduceConfig, method: Method, seed: usize) -> PathBuf {
    let name = if seed == 0 {
        method.slug().to_string()
    } else {
        format!("{}-seed{seed}", method.slug())
    };
    cfg.out_dir.join("checkpoints").join(name)
}

fn train_label(cfg: &ReproduceConfig, method: Method, seed: usize) -> String {
    if cfg.seeds > 1 {
        format!("train {} seed {seed}", method.slug())
    } else {
        format!("train {}", method.slug())
    }
}

/// The order training runs start in: the longest first (FQL trains about 10x, IDQL about 2x as
/// long as the flow-only methods, docs/benchmarks.md), so that the threads stay busy to the end.
fn training_jobs(cfg: &ReproduceConfig) -> Vec<(Method, usize)> {
    let mut jobs: Vec<(Method, usize)> = cfg
        .methods
        .iter()
        .flat_map(|m| (0..cfg.seeds).map(move |s| (*m, s)))
        .collect();
    jobs.sort_by_key(|(m, _)| match m {
        Method::Fql => 0,
        Method::Idql => 1,
        _ => 2,
    });
    jobs
}

/// Trains one method for `steps` steps (the learner's offline `pretrain` loop) from training
/// seed `seed`, fine-tuning from `init` when given; returns the policy and its run record. IDQL
/// and FQL plug in here.
#[allow(clippy::too_many_arguments)]
fn train_method(
    method: Method,
    seed: usize,
    base: &PolicyConfig,
    normalizer: &foresight_policy::Normalizer,
    data: &ChunkDataset,
    episodes: &[Episode],
    init: Option<Init>,
    cfg: &ReproduceConfig,
    hooks: &Hooks,
) -> anyhow::Result<(AnyPolicy, TrainRun)> {
    let policy_seed = training_seed(base.seed, seed);
    let base = &base.clone().with_seed(policy_seed);
    if method.has_separate_critic() {
        return train_separate_critic(method, seed, base, normalizer, episodes, init, cfg, hooks);
    }
    let config = base.clone().with_objective(method.flow_objective());
    let mut trainer = method_trainer(config, normalizer, init)?;
    let label = train_label(cfg, method, seed);
    let tail = (cfg.steps / 10).max(1);
    let mut tail_loss = Vec::new();
    let t0 = Instant::now();
    pretrain(&mut trainer, data, cfg.steps, cfg.batch_size, &mut |s| {
        if s.step + tail > cfg.steps {
            tail_loss.push(s.loss as f64);
        }
        if s.step % 10 == 0 || s.step == cfg.steps {
            (hooks.progress)(&label, s.step, cfg.steps);
        }
    })
    .with_context(|| format!("training {} (seed {seed})", method.name()))?;
    let wall_s = t0.elapsed().as_secs_f64();
    let dir = checkpoint_dir(cfg, method, seed);
    foresight_policy::save_checkpoint(&trainer, &dir).with_context(|| {
        format!(
            "saving the {} checkpoint to {}",
            method.name(),
            dir.display()
        )
    })?;
    let run = TrainRun {
        method,
        seed,
        policy_seed,
        steps: cfg.steps,
        critic_steps: 0,
        wall_s,
        steps_per_s: cfg.steps as f64 / wall_s.max(1e-9),
        final_loss: tail_loss.iter().sum::<f64>() / tail_loss.len().max(1) as f64,
        checkpoint: dir,
    };
    Ok((AnyPolicy::ForesightFlow(trainer.policy()), run))
}

/// IDQL and FQL through the learner's `baselines::train_method` on the same data and
/// backbone: the BC flow for `cfg.steps` (fine-tuned from the base when there is one), then the
/// critic (IDQL) or the student and critic (FQL) for `cfg.separate_critic_steps()`.
#[allow(clippy::too_many_arguments)]
fn train_separate_critic(
    method: Method,
    seed: usize,
    base: &PolicyConfig,
    normalizer: &foresight_policy::Normalizer,
    episodes: &[Episode],
    init: Option<Init>,
    cfg: &ReproduceConfig,
    hooks: &Hooks,
) -> anyhow::Result<(AnyPolicy, TrainRun)> {
    let label = train_label(cfg, method, seed);
    let critic_steps = cfg.separate_critic_steps();
    let total = cfg.steps + critic_steps;
    let mut done = 0u64;
    let trained = foresight_learner::baselines::train_method(
        method,
        base,
        normalizer,
        episodes,
        &cfg.baselines,
        cfg.steps,
        critic_steps,
        cfg.batch_size,
        init.map(|b| b.policy),
        &mut |_, _, _| {
            done += 1;
            if done.is_multiple_of(10) || done == total {
                (hooks.progress)(&label, done, total);
            }
        },
    )
    .with_context(|| format!("training {} (seed {seed})", method.name()))?;
    let dir = checkpoint_dir(cfg, method, seed);
    trained.save(&dir).with_context(|| {
        format!(
            "saving the {} checkpoint to {}",
            method.name(),
            dir.display()
        )
    })?;
    let wall_s = trained.report.total_seconds();
    let run = TrainRun {
        method,
        seed,
        policy_seed: base.seed,
        steps: cfg.steps,
        critic_steps,
        wall_s,
        steps_per_s: (cfg.steps + critic_steps) as f64 / wall_s.max(1e-9),
        final_loss: trained
            .report
            .phases
            .last()
            .map_or(f64::NAN, |p| p.final_loss as f64),
        checkpoint: dir,
    };
    Ok((trained.policy, run))
}

/// The whole reproduction. Writes checkpoints under `cfg.out_dir` and returns the numbers;
/// [`crate::write_report`] renders them.
pub fn run(
    cfg: &ReproduceConfig,
    provenance: Provenance,
    hooks: &Hooks,
) -> anyhow::Result<Results> {
    cfg.validate()?;
    let start = Instant::now();
    let mut phases = Vec::new();
    let mut notes = Vec::new();
    let mut phase_start = Instant::now();
    let mut mark = |name: &str, phases: &mut Vec<(String, f64)>| {
        phases.push((name.to_string(), phase_start.elapsed().as_secs_f64()));
        phase_start = Instant::now();
    };
    std::fs::create_dir_all(&cfg.out_dir)
        .with_context(|| format!("creating {}", cfg.out_dir.display()))?;

    // 1. One dataset, split into training and held-out episodes.
    anyhow::ensure!(
        cfg.dataset.is_dir(),
        "dataset {} does not exist; generate it with `foresight dataset generate --out {}`",
        cfg.dataset.display(),
        cfg.dataset.display()
    );
    // A dataset of another suite version has other actions and observations: refuse it.
    foresight_sim::dataset::check_suite_version(&cfg.dataset)?;
    let dataset_suite_version = foresight_sim::dataset::dataset_suite_version(&cfg.dataset)?;
    let specs = foresight_sim::TASKS
        .iter()
        .map(|t| foresight_sim::spec(t))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let env = EnvInterface::from_specs(&specs)?;

    // 0. The base policy every flow method fine-tunes from: reused when cached, else pretrained.
    let base_run = match &cfg.base {
        Some(dir) => {
            (hooks.log)(&format!("base policy {}", dir.display()));
            let b = ensure_base(dir, &cfg.base_settings(), &env, &|p| match p {
                PretrainProgress::Generate(d, t) => {
                    (hooks.progress)("base experts", d as u64, t as u64)
                }
                PretrainProgress::Train(s, t) => {
                    if s.step % 10 == 0 || s.step == t {
                        (hooks.progress)("pretrain base", s.step, t)
                    }
                }
            })?;
            let summary = b.summary();
            (hooks.log)(&format!("base: {summary}"));
            let policy = b.policy()?;
            Some((
                BaseRun {
                    dir: dir.clone(),
                    trained: b.trained,
                    seconds: b.seconds,
                    info: b.info,
                    summary,
                },
                policy,
            ))
        }
        None => None,
    };
    if base_run.is_some() {
        mark("base", &mut phases);
    }
    (hooks.log)(&format!("loading and labeling {}", cfg.dataset.display()));
    let (episodes, unlabeled) = load_labeled_dataset(&cfg.dataset, &|d, t| {
        (hooks.progress)("load dataset", d as u64, t as u64)
    })?;
    anyhow::ensure!(
        !episodes.is_empty(),
        "dataset {} has no labeled episodes; regenerate it with `foresight dataset generate --out {}`",
        cfg.dataset.display(),
        cfg.dataset.display()
    );
    let n_episodes = episodes.len();
    let (train, held) = split_holdout(episodes, cfg.holdout_every);
    anyhow::ensure!(
        !train.is_empty(),
        "no training episodes after holding out every {}-th",
        cfg.holdout_every
    );
    for task in &cfg.eval_tasks {
        if !train.iter().any(|e| &e.task == task) {
            notes.push(format!(
                "task `{task}` has no training episodes in {}; its policy is untrained on it",
                cfg.dataset.display()
            ));
        }
    }
    let first = &train[0].steps[0];
    // every method's schedule decays over its own step budget, at the fine-tuning rate when
    // there is a base
    let learner = LearnerConfig {
        model: cfg.model.clone(),
        fine_tune_learning_rate: cfg.fine_tune_learning_rate,
        offline_steps: cfg.steps,
        init_checkpoint: base_run.as_ref().map(|(b, _)| b.dir.clone()),
        ..LearnerConfig::default()
    };
    let base = policy_config(&learner, first.obs.len(), first.action.len(), &env);
    // With a base policy every method keeps its normalizer (its weights are tied to it).
    let init = base_run.as_ref().map(|(b, policy)| Init {
        policy,
        dir: b.dir.as_path(),
    });
    let normalizer = match init {
        Some(b) => {
            if let Some(why) =
                foresight_policy::checkpoint::fine_tune_mismatch(&b.policy.config, &base)
            {
                anyhow::bail!(
                    "the base policy {} does not fit this run: {why}; delete it (reproduce then \
                     pretrains a matching one), pretrain one with `foresight pretrain --out {}` \
                     and the same model settings, or run with --no-base",
                    b.dir.display(),
                    b.dir.display()
                );
            }
            b.policy.normalizer.clone()
        }
        None => fit_normalizer(&train, &base)?,
    };
    let data = chunk_dataset(&base, &normalizer, &train)?;
    anyhow::ensure!(
        !data.is_empty(),
        "no training chunks: episodes are shorter than the horizon H = {}",
        base.horizon
    );
    let held_frames = all_frames(&held);
    let dataset = DatasetSummary {
        episodes: n_episodes,
        train_episodes: train.len(),
        heldout_episodes: held.len(),
        train_chunks: data.len(),
        heldout_frames: held_frames.len(),
        unlabeled_skipped: unlabeled,
    };
    (hooks.log)(&format!(
        "{} episodes: {} for training ({} chunks), {} held out ({} frames)",
        n_episodes,
        train.len(),
        data.len(),
        held.len(),
        held_frames.len()
    ));
    mark("load dataset", &mut phases);

    // 2. Train every method from every training seed, one run per thread.
    let jobs = training_jobs(cfg);
    (hooks.log)(&format!(
        "training {} methods x {} seeds x {} steps (batch {}, {} threads)",
        cfg.methods.len(),
        cfg.seeds,
        cfg.steps,
        cfg.batch_size,
        cfg.threads.max(1)
    ));
    let next = AtomicUsize::new(0);
    let trained: Mutex<Vec<(AnyPolicy, TrainRun)>> = Mutex::new(Vec::new());
    let errors: Mutex<Vec<anyhow::Error>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..cfg.threads.clamp(1, jobs.len()) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(m, seed)) = jobs.get(i) else { break };
                    match train_method(m, seed, &base, &normalizer, &data, &train, init, cfg, hooks)
                    {
                        Ok(r) => trained.lock().unwrap().push(r),
                        Err(e) => errors.lock().unwrap().push(e),
                    }
                }
            });
        }
    });
    if let Some(e) = errors.into_inner().unwrap().into_iter().next() {
        return Err(e);
    }
    let mut trained = trained.into_inner().unwrap();
    trained.sort_by_key(|(_, r)| (cfg.methods.iter().position(|m| *m == r.method), r.seed));
    // The single-policy analyses use each method's seed-0 policy.
    let analysis_seed = 0;
    let run_of = |m: Method, seed: usize| {
        trained
            .iter()
            .find(|(_, r)| r.method == m && r.seed == seed)
    };
    let policy_of = |m: Method| run_of(m, analysis_seed).map(|(p, _)| p);
    let flow_of = |m: Method| policy_of(m).and_then(AnyPolicy::as_foresight);
    let (parameters, head) = match trained.iter().find_map(|(p, _)| p.as_foresight()) {
        Some(p) => foresight_policy::parameter_counts(&p.model),
        None => {
            let c = trained[0].0.parameter_counts();
            (c.deployed(), c.critic)
        }
    };
    mark("train", &mut phases);

    // 2b. Table 4 analogue: size, training compute and decision latency of ForesightFlow and
    //     the separate critics, the latencies measured side by side.
    let mut efficiency = Vec::new();
    let rows: Vec<Method> = [Method::Decoupled, Method::Idql, Method::Fql]
        .into_iter()
        .filter(|m| cfg.methods.contains(m))
        .collect();
    if rows.iter().any(|m| m.has_separate_critic()) {
        let policies: Vec<&AnyPolicy> = rows
            .iter()
            .map(|m| policy_of(*m).expect("trained"))
            .collect();
        let mut ks = vec![1];
        if cfg.k != 1 {
            ks.push(cfg.k);
        }
        let frame = &train[0];
        let task = base.task_index(&frame.task)?;
        let rounds = if cfg.quick { 20 } else { 60 };
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7ab4);
        let latency = foresight_policy::any_policy::latency_side_by_side(
            &policies,
            &frame.steps[0].obs,
            task,
            &ks,
            3,
            rounds,
            &mut rng,
        )?;
        for ((m, p), l) in rows.iter().zip(&policies).zip(latency) {
            let run = run_of(*m, analysis_seed).map(|(_, r)| r).expect("trained");
            efficiency.push(Efficiency {
                method: *m,
                params: p.parameter_counts(),
                train_s: run.wall_s,
                latency: l.iter().map(|x| (x.k, x.median_ms, x.p90_ms)).collect(),
            });
        }
        mark("efficiency", &mut phases);
    }

    // 3. Evaluation: each method at its deployed K (Table 1/2), ForesightFlow also at K = 1
    //    (Table 7); every training seed on the same trial seeds, pooled over seeds.
    let mut plan: Vec<(Method, usize)> = cfg
        .methods
        .iter()
        .map(|m| (*m, m.deployed_k(cfg.k)))
        .collect();
    if cfg.methods.contains(&Method::Decoupled) && cfg.k != 1 {
        plan.push((Method::Decoupled, 1));
    }
    // IDQL at K as well (Table 7's IDQL rows).
    if cfg.methods.contains(&Method::Idql) && cfg.k != 1 {
        plan.push((Method::Idql, cfg.k));
    }
    let mut evaluation = Vec::new();
    for (m, k) in plan {
        let label = format!("eval {} K={k}", m.slug());
        let t0 = Instant::now();
        let per_seed_trials = (cfg.trials * cfg.eval_tasks.len()) as u64;
        let total = per_seed_trials * cfg.seeds as u64;
        let mut per_seed = Vec::new();
        for seed in 0..cfg.seeds {
            let (policy, _) = run_of(m, seed).expect("trained");
            let offset = per_seed_trials * seed as u64;
            per_seed.push(
                evaluate(
                    policy,
                    &cfg.eval_tasks,
                    cfg.trials,
                    RolloutSettings {
                        k,
                        execute_steps: cfg.execute_steps,
                    },
                    cfg.threads,
                    &foresight_sim::Sim::new,
                    &|d, _| (hooks.progress)(&label, offset + d as u64, total),
                )
                .with_context(|| format!("evaluating {} (seed {seed}) at K = {k}", m.name()))?,
            );
        }
        evaluation.push(EvalRun::from_seeds(
            m,
            k,
            t0.elapsed().as_secs_f64(),
            per_seed,
        )?);
    }
    mark("evaluate", &mut phases);

    // 4. Value calibration on held-out frames (Figure 5).
    let mut calibration = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed);
    if held_frames.is_empty() {
        notes.push("no held-out frames: calibration, ranking and curves skipped".into());
    } else {
        let frames = sample_frames(&held_frames, cfg.calibration_frames, &mut rng);
        for m in cfg.methods.iter().filter(|m| m.is_foresight()) {
            let policy = flow_of(*m).expect("trained");
            let mut nfes = vec![1];
            if policy.config.nfe != 1 {
                nfes.push(policy.config.nfe);
            }
            for nfe in nfes {
                calibration.push(calibrate(*m, policy, &held, &frames, nfe, cfg, hooks)?);
            }
        }
    }
    mark("calibration", &mut phases);

    // 5. Ranking fidelity of the final ForesightFlow model (Table 6, Figures 7-9).
    let ranking = match flow_of(Method::Decoupled) {
        Some(p) if !held_frames.is_empty() => Some(rank(Method::Decoupled, p, &held, cfg, hooks)?),
        _ => {
            notes.push("ranking fidelity needs the decoupled method and held-out frames".into());
            None
        }
    };
    mark("ranking", &mut phases);

    // 6. Compute: one-step vs multi-step baseline, same data, back to back.
    let timing = time_baselines(&base, &normalizer, &data, cfg, hooks)?;
    mark("timing", &mut phases);

    // 7. Potential over time on one held-out success and one failure per task (appendix E).
    let mut curves = Vec::new();
    if let Some(p) = flow_of(Method::Decoupled) {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xe);
        for task in &cfg.eval_tasks {
            let of_task: Vec<&Episode> = held.iter().filter(|e| &e.task == task).collect();
            let success = of_task.iter().find(|e| e.is_success());
            let failure = of_task
                .iter()
                .find(|e| e.outcome() == Outcome::Failure)
                .or_else(|| of_task.iter().find(|e| e.outcome() == Outcome::Partial));
            for (want, ep) in [("success", success), ("failure", failure)] {
                match ep {
                    Some(ep) => curves.push(curve(p, ep, cfg, &mut rng)?),
                    None => notes.push(format!(
                        "no held-out {want} episode of `{task}` for the potential curve"
                    )),
                }
            }
            (hooks.progress)(
                "potential curves",
                curves.len() as u64,
                2 * cfg.eval_tasks.len() as u64,
            );
        }
    }
    mark("curves", &mut phases);

    let sim = foresight_sim::Sim::new();
    let stage_names = cfg
        .eval_tasks
        .iter()
        .map(|t| Ok((t.clone(), sim.spec(t)?.stage_names)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(Results {
        config: cfg.clone(),
        provenance,
        suite_version: foresight_sim::SUITE_VERSION,
        dataset_suite_version,
        analysis_seed,
        policy: base.shape_signature(),
        parameters,
        potential_head_parameters: head,
        dataset,
        stage_names,
        training: trained.into_iter().map(|(_, r)| r).collect(),
        evaluation,
        calibration,
        ranking,
        timing,
        curves,
        notes,
        phases,
        wall_s: start.elapsed().as_secs_f64(),
        efficiency,
        base: base_run.map(|(b, _)| b),
    })
}
