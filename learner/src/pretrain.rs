//! The base policy every method fine-tunes from (`foresight pretrain`), the analogue of the
//! paper's pretrained VLA: BC (objective `bc`, no potential) on a separate set of scripted expert
//! demonstrations, generated in memory from seeds no dataset uses ([`BASE_SEED_BASE`]; the
//! dataset's experts use `0..`, its autonomous rollouts `1_000_000..`), with the learner's model
//! settings and cosine schedule over the whole budget.
//!
//! The checkpoint goes to a directory (default [`DEFAULT_BASE_DIR`]) with `base.json` beside its
//! files ([`BaseInfo`]). It is cached like the dataset: [`ensure_base`] returns the existing base
//! when its `base.json` matches the requested suite version, steps, expert set, batch and model
//! settings, and trains it otherwise. [`fine_tune`] starts a method's trainer from it.

use crate::config::LearnerConfig;
use crate::interface::{EnvInterface, policy_config};
use crate::offline::{chunk_dataset, fit_normalizer, pretrain};
use anyhow::Context as _;
use foresight_common::Episode;
use foresight_labeler::{LabelOutcome, label_in_place};
use foresight_policy::{Method, Policy, PolicyConfig, StepStats, Trainer, save_checkpoint};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Seeds of the base's expert demonstrations start here (trial `i` of a task is seed
/// `BASE_SEED_BASE + i`): the dataset's experts use `0..` and its autonomous rollouts
/// `1_000_000..`, so the base never sees a dataset episode.
pub const BASE_SEED_BASE: u64 = 3_000_000;
/// Where `foresight pretrain`, `reproduce` and `up` keep the base by default: named after
/// [`foresight_sim::SUITE_VERSION`] (a test holds the two together; clap's defaults need a literal).
pub const DEFAULT_BASE_DIR: &str = "data/base-v12";
/// Gradient steps of the default base. Suite v8: 8,000 (v6-v7: 12,000, v5: 24,000), about 21
/// passes over its 48,188 chunks: trained on every chunk, the 12,000-step base succeeded on
/// 65 % of its rollouts and BC fine-tuned from it on 62 %, above calibration rule 1
/// (docs/results.md, "What v8 is").
pub const DEFAULT_BASE_STEPS: u64 = 8_000;
/// Expert demonstrations per task of the default base. Suite v6 calibration: 50 (v1-v5: 200),
/// so that the base leaves failures to learn from (docs/results.md, "Suite v6").
pub const DEFAULT_BASE_EXPERTS: usize = 50;
/// The base's record, beside the checkpoint's files.
pub const BASE_FILE: &str = "base.json";

/// What a base is trained from and how; everything but `threads` is part of the cache key
/// (and of `base.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PretrainSettings {
    /// Gradient steps (the cosine schedule decays over all of them).
    pub steps: u64,
    /// Scripted expert demonstrations per task.
    pub experts_per_task: usize,
    /// Tasks demonstrated (default: the whole suite). The policy always knows every task of
    /// the suite, so a base of fewer tasks still fits every method's network.
    pub tasks: Vec<String>,
    /// Trial `i` of each task is expert seed `seed_base + i`.
    pub seed_base: u64,
    pub batch_size: usize,
    /// The learner's policy settings; the base trains with objective `bc` whatever they say.
    /// (A `base.json` of an older build names the objective `loss_mode`.)
    #[serde(deserialize_with = "foresight_policy::config::deserialize_legacy")]
    pub model: PolicyConfig,
    /// Threads generating the demonstrations (0: one per core).
    #[serde(skip)]
    pub threads: usize,
    /// Threads each training step splits its batch over (`Trainer::set_train_threads`): 1
    /// keeps the base the same float for float on every machine.
    #[serde(skip)]
    pub train_threads: usize,
}

impl Default for PretrainSettings {
    fn default() -> Self {
        let learner = LearnerConfig::default();
        PretrainSettings {
            steps: DEFAULT_BASE_STEPS,
            experts_per_task: DEFAULT_BASE_EXPERTS,
            tasks: foresight_sim::TASKS.iter().map(|t| t.to_string()).collect(),
            seed_base: BASE_SEED_BASE,
            batch_size: learner.batch_size,
            model: learner.model,
            threads: 0,
            train_threads: 1,
        }
    }
}

impl PretrainSettings {
    /// The model settings the base trains with: `model` with the BC objective.
    pub fn base_model(&self) -> PolicyConfig {
        self.model.clone().with_objective(Method::Bc)
    }

    /// The learner configuration whose `policy_config` is the base's: the model settings with
    /// BC, the schedule decaying over `steps`.
    pub fn learner_config(&self) -> LearnerConfig {
        LearnerConfig {
            model: self.base_model(),
            offline_steps: self.steps,
            batch_size: self.batch_size,
            ..LearnerConfig::default()
        }
    }
}

/// `base.json`: what the base was trained from, how, and what it cost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaseInfo {
    /// The embedded suite the demonstrations come from (`foresight_sim::SUITE_VERSION`).
    pub suite_version: u32,
    /// What it was trained from, with the model settings it trained with (objective BC).
    #[serde(flatten)]
    pub settings: PretrainSettings,
    /// The network (`PolicyConfig::shape_signature`).
    pub policy: String,
    pub episodes: usize,
    /// Demonstrations that completed their task.
    pub expert_successes: usize,
    pub chunks: usize,
    /// Seconds generating and labeling the demonstrations, training, and in all.
    pub generate_s: f64,
    pub train_s: f64,
    pub wall_s: f64,
    pub steps_per_s: f64,
    /// Mean loss over the last 10 % of steps.
    pub final_loss: f64,
    /// The checkpoint's content hash.
    pub content_hash: String,
}

impl BaseInfo {
    /// Whether this base is the one `settings` asks for. The sampler's noise scale is
    /// inference only, the AWR temperature and clip weight nothing in BC, the baseline serves
    /// only the potential's advantage, and a base of demonstrations alone has neither rollouts
    /// nor a trained potential for the source weights, `potential_trains_trunk`, the coupling
    /// and the potential trunk's width to act on, so none of them counts (`reproduce --tau`
    /// reuses the base).
    pub fn matches(&self, settings: &PretrainSettings) -> bool {
        let had = &self.settings.model;
        let model = settings
            .base_model()
            .with_noise_scale(had.noise_scale)
            .with_tau(had.tau)
            .with_clip_m(had.clip_m)
            .with_baseline(had.baseline)
            .with_baseline_nfe(had.baseline_nfe)
            .with_baseline_state(had.baseline_state)
            .with_weight_normalization(had.weight_normalization)
            .with_rollout_action_weight(had.rollout_action_weight)
            .with_demonstration_action_weight(had.demonstration_action_weight)
            .with_demonstration_potential_weight(had.demonstration_potential_weight)
            .with_potential_trains_trunk(had.potential_trains_trunk)
            .with_potential_coupling(had.potential_coupling)
            .with_potential_width(had.potential_width);
        let wanted = PretrainSettings {
            model,
            threads: self.settings.threads,
            train_threads: self.settings.train_threads,
            ..settings.clone()
        };
        self.suite_version == foresight_sim::SUITE_VERSION && self.settings == wanted
    }
}

/// A base policy on disk.
#[derive(Debug, Clone)]
pub struct Base {
    /// The checkpoint directory (`load_policy` reads it).
    pub dir: PathBuf,
    pub info: BaseInfo,
    /// Whether this call trained it (false: the cached one was reused).
    pub trained: bool,
    /// Seconds this call spent (training, or only checking the cache).
    pub seconds: f64,
}

impl Base {
    /// The base's acting policy (the EMA weights when it kept them).
    pub fn policy(&self) -> anyhow::Result<Policy> {
        foresight_policy::load_policy(&self.dir, None)
            .with_context(|| format!("loading the base policy {}", self.dir.display()))
    }

    /// One line for reports: "pretrained N steps in S s (...)" or "cached: N steps (...)".
    pub fn summary(&self) -> String {
        let what = format!(
            "BC on {} expert demonstrations per task of {} task(s), seeds {}+, batch {}; final loss {:.4}",
            self.info.settings.experts_per_task,
            self.info.settings.tasks.len(),
            self.info.settings.seed_base,
            self.info.settings.batch_size,
            self.info.final_loss
        );
        if self.trained {
            format!(
                "pretrained {} steps in {:.0} s ({what})",
                self.info.settings.steps, self.seconds
            )
        } else {
            format!(
                "cached: {} steps, pretrained in {:.0} s ({what})",
                self.info.settings.steps, self.info.wall_s
            )
        }
    }
}

/// What pretraining reports as it goes.
pub enum PretrainProgress<'a> {
    /// Demonstrations generated (done, total).
    Generate(usize, usize),
    /// One gradient step (its stats, total steps).
    Train(&'a StepStats, u64),
}

/// Reads `dir/base.json`, if there is a base checkpoint in `dir` with one.
pub fn read_base_info(dir: &Path) -> anyhow::Result<Option<BaseInfo>> {
    let file = dir.join(BASE_FILE);
    if !file.exists() || foresight_policy::checkpoint::resolve_checkpoint(dir).is_none() {
        return Ok(None);
    }
    let bytes = std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
    match serde_json::from_slice(&bytes) {
        Ok(info) => Ok(Some(info)),
        // A record of another layout is a base to replace, not an error.
        Err(_) => Ok(None),
    }
}

/// The scripted expert demonstrations of the base, labeled, in (task, trial) order.
pub fn generate_experts(
    settings: &PretrainSettings,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> anyhow::Result<Vec<Episode>> {
    for t in &settings.tasks {
        anyhow::ensure!(
            foresight_sim::task_index(t).is_some(),
            "unknown task `{t}`; the suite has {:?}",
            foresight_sim::TASKS
        );
    }
    let jobs: Vec<(&str, u64)> = settings
        .tasks
        .iter()
        .flat_map(|t| {
            (0..settings.experts_per_task as u64).map(move |i| (t.as_str(), settings.seed_base + i))
        })
        .collect();
    let threads = if settings.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        settings.threads
    };
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let out: Mutex<Vec<(usize, anyhow::Result<Episode>)>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..threads.clamp(1, jobs.len().max(1)) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(task, seed)) = jobs.get(i) else {
                        break;
                    };
                    let mut ep = foresight_sim::expert_episode(task, seed);
                    let labeled = match label_in_place(&mut ep, None) {
                        Ok(LabelOutcome::Labeled(_)) => Ok(ep),
                        Ok(LabelOutcome::NoSource) => Err(anyhow::anyhow!(
                            "expert {} has no stage events to label it from",
                            ep.id
                        )),
                        Err(e) => Err(anyhow::anyhow!("labeling expert {}: {e}", ep.id)),
                    };
                    out.lock().unwrap().push((i, labeled));
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1, jobs.len());
                }
            });
        }
    });
    let mut out = out.into_inner().unwrap();
    out.sort_by_key(|(i, _)| *i);
    out.into_iter().map(|(_, e)| e).collect()
}

/// Trains the base `settings` asks for and writes it to `dir` (the checkpoint, then
/// `base.json`), replacing whatever was there. `env` is the environment's interface (every task
/// of the suite, its anchors).
pub fn pretrain_base(
    dir: &Path,
    settings: &PretrainSettings,
    env: &EnvInterface,
    progress: &(dyn Fn(PretrainProgress) + Sync),
) -> anyhow::Result<Base> {
    anyhow::ensure!(
        settings.steps > 0 && settings.batch_size > 0 && settings.experts_per_task > 0,
        "pretraining needs steps, batch size and experts per task >= 1"
    );
    anyhow::ensure!(!settings.tasks.is_empty(), "pretraining needs a task");
    let t0 = Instant::now();
    let episodes = generate_experts(settings, &|d, t| progress(PretrainProgress::Generate(d, t)))?;
    let generate_s = t0.elapsed().as_secs_f64();
    let first = episodes
        .first()
        .and_then(|e| e.steps.first())
        .context("the experts produced no steps")?;
    let learner = settings.learner_config();
    let config = policy_config(&learner, first.obs.len(), first.action.len(), env);
    let normalizer = fit_normalizer(&episodes, &config)?;
    let data = chunk_dataset(&config, &normalizer, &episodes)?;
    let expert_successes = episodes.iter().filter(|e| e.is_success()).count();
    let n_episodes = episodes.len();
    drop(episodes);
    let mut trainer = Trainer::new(config, normalizer)?;
    trainer.set_train_threads(settings.train_threads);
    let steps = settings.steps;
    let tail = (steps / 10).max(1);
    let mut tail_loss = Vec::new();
    let t1 = Instant::now();
    pretrain(&mut trainer, &data, steps, settings.batch_size, &mut |s| {
        if s.step + tail > steps {
            tail_loss.push(s.loss as f64);
        }
        progress(PretrainProgress::Train(s, steps));
    })
    .context("pretraining the base policy")?;
    let train_s = t1.elapsed().as_secs_f64();
    let manifest = save_checkpoint(&trainer, dir)
        .with_context(|| format!("saving the base policy to {}", dir.display()))?;
    let info = BaseInfo {
        suite_version: foresight_sim::SUITE_VERSION,
        settings: PretrainSettings {
            model: settings.base_model(),
            ..settings.clone()
        },
        policy: trainer.config.shape_signature(),
        episodes: n_episodes,
        expert_successes,
        chunks: data.len(),
        generate_s,
        train_s,
        wall_s: t0.elapsed().as_secs_f64(),
        steps_per_s: steps as f64 / train_s.max(1e-9),
        final_loss: tail_loss.iter().sum::<f64>() / tail_loss.len().max(1) as f64,
        content_hash: manifest.content_hash,
    };
    foresight_common::durable::write_atomic(
        &dir.join(BASE_FILE),
        &serde_json::to_vec_pretty(&info)?,
    )
    .with_context(|| format!("writing {}", dir.join(BASE_FILE).display()))?;
    Ok(Base {
        dir: dir.to_path_buf(),
        seconds: t0.elapsed().as_secs_f64(),
        info,
        trained: true,
    })
}

/// The base in `dir` when its `base.json` matches `settings`, else a freshly trained one
/// ([`pretrain_base`]).
pub fn ensure_base(
    dir: &Path,
    settings: &PretrainSettings,
    env: &EnvInterface,
    progress: &(dyn Fn(PretrainProgress) + Sync),
) -> anyhow::Result<Base> {
    let t0 = Instant::now();
    if let Some(info) = read_base_info(dir)?
        && info.matches(settings)
    {
        return Ok(Base {
            dir: dir.to_path_buf(),
            info,
            trained: false,
            seconds: t0.elapsed().as_secs_f64(),
        });
    }
    pretrain_base(dir, settings, env, progress)
}

/// A trainer of `config` (the method's objective, seed and schedule, from step 0 with a fresh
/// optimizer) starting from `base`'s acting weights and keeping `base`'s normalizer. The error
/// names the fix when the base's network does not fit `config`.
pub fn fine_tune(config: PolicyConfig, base: &Policy, base_dir: &Path) -> anyhow::Result<Trainer> {
    if let Some(why) = foresight_policy::checkpoint::fine_tune_mismatch(&base.config, &config) {
        anyhow::bail!(
            "the base policy {} does not fit this run: {why}; pretrain a matching base with \
             `foresight pretrain --out {}` (the same model settings, FORESIGHT_LEARNER__MODEL__*), \
             or train from scratch with --no-base",
            base_dir.display(),
            base_dir.display()
        );
    }
    foresight_policy::fine_tune_trainer(config, base)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(settings: PretrainSettings) -> BaseInfo {
        BaseInfo {
            suite_version: foresight_sim::SUITE_VERSION,
            settings: PretrainSettings {
                model: settings.base_model(),
                ..settings
            },
            policy: String::new(),
            episodes: 0,
            expert_successes: 0,
            chunks: 0,
            generate_s: 0.0,
            train_s: 0.0,
            wall_s: 0.0,
            steps_per_s: 0.0,
            final_loss: 0.0,
            content_hash: String::new(),
        }
    }

    #[test]
    fn the_default_base_dir_names_the_current_suite() {
        assert_eq!(
            DEFAULT_BASE_DIR,
            format!("data/base-v{}", foresight_sim::SUITE_VERSION)
        );
    }

    #[test]
    fn a_base_is_reused_across_inference_and_fine_tuning_knobs_but_not_training_ones() {
        let base = info(PretrainSettings::default());
        let mut asked = PretrainSettings::default();
        asked.model.tau = 0.1;
        asked.model.noise_scale = 0.0;
        asked.model.clip_m = 5.0;
        asked.model.baseline_nfe = 4;
        asked.model.potential_width = 64;
        asked.model.rollout_action_weight = 0.0;
        asked.model.demonstration_potential_weight = 0.0;
        asked.model.potential_trains_trunk = false;
        asked.model.potential_coupling = foresight_policy::PotentialCoupling::Readout;
        asked.model.baseline_state = foresight_policy::BaselineState::StageEntry;
        assert!(
            base.matches(&asked),
            "tau, clip, baseline and where it is read, noise scale, source weights, potential \
             gradient, coupling and width"
        );
        let mut asked = PretrainSettings::default();
        asked.model.learning_rate *= 2.0;
        assert!(!base.matches(&asked), "the base's own learning rate counts");
        let mut asked = PretrainSettings::default();
        asked.steps += 1;
        assert!(!base.matches(&asked), "its steps count");
    }
}
