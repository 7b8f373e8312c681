//! The separate-critic baselines in the learner's offline phase (appendix B.4, B.5): the same
//! dataset, normalizer, backbone and chunking as the ForesightFlow run, then
//! - IDQL: the IQL critic first (the paper's sequential critic pretraining), then the flow
//!   (objective `bc`, no potential) with IQL-style advantage weights exp(beta A) from that
//!   critic on its action loss (appendix B.4), for the same steps as every other method's flow;
//! - FQL: the BC teacher, then the one-step student and twin Q on the frozen teacher.
//!
//! [`train_method`] is the entry point for programs (`foresight reproduce`); [`run_offline`] is
//! `foresight train --method idql|fql`. Online training (actors streaming episodes back) runs
//! the flow methods only: the baselines are offline references.

use crate::config::{BaselineSettings, LearnerConfig};
use crate::interface::{EnvInterface, policy_config};
use crate::offline::{chunk_dataset, fit_normalizer, load_labeled_dataset};
use foresight_common::Episode;
use foresight_policy::any_policy::{save_fql, save_idql};
use foresight_policy::fql::FqlTrainer;
use foresight_policy::idql::{IdqlPolicy, IqlTrainer, advantage_weights};
use foresight_policy::transitions::TransitionDataset;
use foresight_policy::{
    AnyPolicy, Method, Normalizer, ParamCounts, PolicyConfig, Trainer, save_checkpoint,
};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// One training stage and its cost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Phase {
    /// A flow method's slug (`decoupled`, `bc`, ...), or `iql_critic`, `idql_actor`,
    /// `bc_teacher`, `fql_student_critic`.
    pub name: String,
    pub steps: u64,
    pub seconds: f64,
    /// The last step's main loss.
    pub final_loss: f32,
}

/// What a method's training cost: parameters (critic separately) and compute per stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    pub method: Method,
    pub params: ParamCounts,
    pub phases: Vec<Phase>,
    pub batch_size: usize,
}

impl TrainReport {
    pub fn total_seconds(&self) -> f64 {
        self.phases.iter().map(|p| p.seconds).sum()
    }
}

/// The trained state of a method: the inference policy, and what its checkpoint needs.
pub struct TrainedMethod {
    pub policy: AnyPolicy,
    pub report: TrainReport,
    /// The flow's trainer: a flow method's own, IDQL's BC flow, FQL's teacher.
    pub flow: Trainer,
}

impl TrainedMethod {
    /// Writes the checkpoint (`load_any_policy` reads it back).
    pub fn save(&self, dir: &Path) -> anyhow::Result<()> {
        match &self.policy {
            AnyPolicy::ForesightFlow(_) => save_checkpoint(&self.flow, dir).map(|_| ()),
            AnyPolicy::Idql(p) => save_idql(dir, &self.flow, &p.critic, &p.config),
            AnyPolicy::Fql(p) => save_fql(dir, &self.flow, &p.student, &p.q, &p.fql),
        }
    }
}

/// What a training stage reports as it goes: (phase, step, loss).
pub type Progress<'a> = &'a mut dyn FnMut(&str, u64, f32);

/// `steps` calls of `step` (which returns the trainer's step and its main loss), timed and
/// reported to `progress` as phase `name`.
fn timed_phase(
    name: &str,
    steps: u64,
    progress: Progress,
    mut step: impl FnMut() -> anyhow::Result<(u64, f32)>,
) -> anyhow::Result<Phase> {
    let t0 = Instant::now();
    let mut last = f32::NAN;
    for _ in 0..steps {
        let (n, loss) = step()?;
        last = loss;
        progress(name, n, loss);
    }
    Ok(Phase {
        name: name.into(),
        steps,
        seconds: t0.elapsed().as_secs_f64(),
        final_loss: last,
    })
}

/// Trains `method` on `episodes`: `config` is the policy config of the run, its objective
/// replaced by the method's flow objective (the method itself, BC for the baselines' flows),
/// `steps` the flow's gradient steps, `critic_steps` the critic's (IDQL) or student +
/// critic's (FQL). The flow (a flow method's own, IDQL's actor, FQL's BC teacher) starts from
/// scratch, or is fine-tuned from `base` when given: its weights and its normalizer (then
/// `normalizer` must be the base's, the chunks are normalized with it). The critics and FQL's
/// student start fresh.
#[allow(clippy::too_many_arguments)]
pub fn train_method(
    method: Method,
    config: &PolicyConfig,
    normalizer: &Normalizer,
    episodes: &[Episode],
    settings: &BaselineSettings,
    steps: u64,
    critic_steps: u64,
    batch_size: usize,
    base: Option<&foresight_policy::Policy>,
    progress: Progress,
) -> anyhow::Result<TrainedMethod> {
    anyhow::ensure!(batch_size > 0, "batch_size must be >= 1");
    let flow_config = config.clone().with_objective(method.flow_objective());
    if let Some(b) = base {
        anyhow::ensure!(
            b.normalizer == *normalizer,
            "fine-tuning from a base policy: the data must be normalized with the base's normalizer"
        );
    }
    let data = chunk_dataset(&flow_config, normalizer, episodes)?;
    let mut flow = match base {
        Some(b) => foresight_policy::fine_tune_trainer(flow_config.clone(), b)?,
        None => Trainer::new(flow_config.clone(), normalizer.clone())?,
    };
    let transitions = |gamma: f64| -> anyhow::Result<TransitionDataset> {
        let mut t = TransitionDataset::new(&flow_config, normalizer.clone(), gamma);
        for ep in episodes {
            t.push(ep)?;
        }
        anyhow::ensure!(!t.is_empty(), "no transitions for the critic");
        Ok(t)
    };
    let mut phases = Vec::new();
    let flow_phase = |name: &str,
                      flow: &mut Trainer,
                      progress: Progress,
                      weights: &dyn Fn(&foresight_policy::Batch) -> anyhow::Result<Vec<f32>>|
     -> anyhow::Result<Phase> {
        anyhow::ensure!(
            !data.is_empty(),
            "no training chunks (episodes shorter than the horizon?)"
        );
        timed_phase(name, steps, progress, || {
            let batch = data.sample(&mut flow.rng, batch_size);
            let s = match method {
                Method::Idql => {
                    let w = weights(&batch)?;
                    flow.train_step_weighted(&batch, Some(&w))?
                }
                _ => flow.train_step(&batch)?,
            };
            Ok((s.step, s.loss))
        })
    };
    let no_weights = |_: &foresight_policy::Batch| Ok::<_, anyhow::Error>(Vec::new());
    let policy = match method {
        Method::Idql => {
            let idql_config = settings.idql_config(&flow_config);
            let data = transitions(idql_config.critic.gamma)?;
            let mut iql = IqlTrainer::new(&flow_config, idql_config.critic.clone())?;
            phases.push(timed_phase("iql_critic", critic_steps, progress, || {
                let s = iql.train_step(&data.sample(&mut flow.rng, batch_size))?;
                Ok((s.step, s.q_loss))
            })?);
            let critic = iql.critic();
            let device = flow.device.clone();
            let weights = |batch: &foresight_policy::Batch| {
                advantage_weights(
                    &critic,
                    batch,
                    flow_config.horizon,
                    flow_config.action_dim,
                    idql_config.actor_beta,
                    idql_config.actor_weight_clip,
                    &device,
                )
            };
            phases.push(flow_phase("idql_actor", &mut flow, progress, &weights)?);
            AnyPolicy::Idql(IdqlPolicy::new(flow.policy(), critic, idql_config))
        }
        Method::Fql => {
            phases.push(flow_phase("bc_teacher", &mut flow, progress, &no_weights)?);
            let fql_config = settings.fql_config(&flow_config);
            let data = transitions(fql_config.critic.gamma)?;
            let mut fql = FqlTrainer::new(&flow.policy(), fql_config)?;
            phases.push(timed_phase(
                "fql_student_critic",
                critic_steps,
                progress,
                || {
                    let s = fql.train_step(&data.sample(&mut flow.rng, batch_size))?;
                    Ok((s.step, s.actor_loss))
                },
            )?);
            AnyPolicy::Fql(fql.policy())
        }
        flow_method => {
            phases.push(flow_phase(
                flow_method.slug(),
                &mut flow,
                progress,
                &no_weights,
            )?);
            AnyPolicy::ForesightFlow(flow.policy())
        }
    };
    Ok(TrainedMethod {
        report: TrainReport {
            method,
            params: policy.parameter_counts(),
            phases,
            batch_size,
        },
        policy,
        flow,
    })
}

/// `foresight train --method idql|fql`: trains the separate-critic baseline `method` offline
/// on the learner config's dataset, with its model, schedule and `[baselines]` settings, and
/// writes its checkpoint where the learner's goes and its report (`method_report.json`) beside
/// it in the run directory. The flow methods train with the learner's own offline phase
/// (`service::prepare`).
pub fn run_offline(
    method: Method,
    cfg: &LearnerConfig,
    env: &EnvInterface,
) -> anyhow::Result<TrainReport> {
    anyhow::ensure!(
        method.has_separate_critic(),
        "method {method}: a flow method trains with the learner's offline phase \
         (`service::prepare`); `run_offline` trains {} and {}",
        Method::Idql,
        Method::Fql
    );
    let ckpt = cfg.checkpoint_dir();
    anyhow::ensure!(
        cfg.dataset_dir.exists(),
        "method {method}: no dataset at {}: generate one with `foresight dataset generate`",
        cfg.dataset_dir.display()
    );
    let (episodes, unlabeled) = load_labeled_dataset(&cfg.dataset_dir, &|_, _| {})?;
    anyhow::ensure!(
        !episodes.is_empty(),
        "dataset {} has no labeled episodes",
        cfg.dataset_dir.display()
    );
    tracing::info!(
        "method {method}: offline dataset {}: {} episodes ({unlabeled} without labels, skipped)",
        cfg.dataset_dir.display(),
        episodes.len()
    );
    let first = &episodes[0].steps[0];
    let env = env.resolve(&episodes, &cfg.dataset_dir)?;
    let config = policy_config(cfg, first.obs.len(), first.action.len(), &env);
    // With an init checkpoint (a base policy) the flow fine-tunes from it, with its normalizer.
    let base = match &cfg.init_checkpoint {
        Some(dir) => {
            let b = foresight_policy::load_policy(dir, None).map_err(|e| {
                anyhow::anyhow!("loading the init checkpoint {}: {e}", dir.display())
            })?;
            if let Some(why) = foresight_policy::checkpoint::fine_tune_mismatch(
                &b.config,
                &config.clone().with_objective(method.flow_objective()),
            ) {
                anyhow::bail!(
                    "the init checkpoint {} does not fit this run: {why}; pretrain a matching base \
                     with `foresight pretrain --out {}` or unset init_checkpoint",
                    dir.display(),
                    dir.display()
                );
            }
            Some(b)
        }
        None => None,
    };
    let normalizer = match &base {
        Some(b) => b.normalizer.clone(),
        None => fit_normalizer(&episodes, &config)?,
    };
    let critic_steps = cfg.baselines.critic_steps_for(cfg.offline_steps);
    let t0 = Instant::now();
    let trained = train_method(
        method,
        &config,
        &normalizer,
        &episodes,
        &cfg.baselines,
        cfg.offline_steps,
        critic_steps,
        cfg.batch_size,
        base.as_ref(),
        &mut |phase, step, loss| {
            if step % 500 == 0 {
                tracing::info!(
                    "{phase} step {step} loss {loss:.4} ({:.0} s)",
                    t0.elapsed().as_secs_f64()
                );
            }
        },
    )?;
    trained.save(&ckpt)?;
    let report_path = cfg.run_dir.join("method_report.json");
    std::fs::create_dir_all(&cfg.run_dir)?;
    std::fs::write(&report_path, serde_json::to_vec_pretty(&trained.report)?)?;
    let p = trained.report.params;
    tracing::info!(
        "method {method}: policy {} params, critic {} params ({} training-only); {:.1} s over {:?}; checkpoint {}, report {}",
        p.policy,
        p.critic,
        p.training_only,
        trained.report.total_seconds(),
        trained
            .report
            .phases
            .iter()
            .map(|ph| format!("{} {} steps {:.1} s", ph.name, ph.steps, ph.seconds))
            .collect::<Vec<_>>(),
        ckpt.display(),
        report_path.display()
    );
    Ok(trained.report)
}
