//! What the environment and the learner's settings fix about the policy: the task list and the
//! action anchors ([`EnvInterface`]) and the policy configuration built from them
//! ([`policy_config`]). Offline training, pretraining, the baselines and the online service all
//! start from here.

use crate::config::LearnerConfig;
use foresight_common::Episode;
use foresight_policy::PolicyConfig;
use std::path::Path;

/// What the environment fixes about the policy: the task list (in index order) and the action
/// anchors all its tasks share (`EnvSpec::action_anchors`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EnvInterface {
    pub tasks: Vec<String>,
    pub action_anchors: Vec<[usize; 2]>,
}

impl EnvInterface {
    /// From the specs of every task of one environment; an error when their anchors differ.
    pub fn from_specs(specs: &[foresight_common::EnvSpec]) -> anyhow::Result<Self> {
        Ok(Self {
            tasks: specs.iter().map(|s| s.task.clone()).collect(),
            action_anchors: foresight_policy::anchors::shared_anchors(specs)?,
        })
    }

    /// Tasks without anchors (every action dimension learned as it is).
    pub fn unanchored(tasks: Vec<String>) -> Self {
        Self {
            tasks,
            action_anchors: Vec::new(),
        }
    }

    /// The dataset's own tasks, whatever they are (an imported LeRobotDataset, a robot's
    /// recordings): no task list yet, no anchors. `service::prepare` resolves it from the episodes
    /// ([`EnvInterface::of_episodes`]), or from the checkpoint it resumes.
    pub fn from_data() -> Self {
        Self::default()
    }

    /// True for [`EnvInterface::from_data`]: the task list comes from the episodes.
    pub fn is_from_data(&self) -> bool {
        self.tasks.is_empty()
    }

    /// Every task the episodes hold, sorted by name (so the task indices do not depend on the
    /// order the files are read in), without anchors.
    pub fn of_episodes(episodes: &[Episode]) -> Self {
        let tasks: std::collections::BTreeSet<&str> =
            episodes.iter().map(|e| e.task.as_str()).collect();
        Self::unanchored(tasks.into_iter().map(String::from).collect())
    }

    /// `self`, or for [`EnvInterface::from_data`] the tasks of `episodes`; an error when there
    /// are none to take them from.
    pub fn resolve(&self, episodes: &[Episode], dataset: &Path) -> anyhow::Result<Self> {
        if !self.is_from_data() {
            return Ok(self.clone());
        }
        anyhow::ensure!(
            !episodes.is_empty(),
            "the tasks come from the dataset, but {} holds no labeled episode to take them from \
             (episodes without stage events or an annotation file are skipped, docs/labeling.md)",
            dataset.display()
        );
        Ok(Self::of_episodes(episodes))
    }
}

/// The policy configuration for episodes of this shape, the environment's interface and the
/// model settings.
pub fn policy_config(
    cfg: &LearnerConfig,
    obs_dim: usize,
    action_dim: usize,
    env: &EnvInterface,
) -> PolicyConfig {
    let m = &cfg.model;
    let peak = if cfg.init_checkpoint.is_some() {
        cfg.fine_tune_learning_rate
    } else {
        m.learning_rate
    };
    let mut p = m
        .clone()
        .with_action_anchors(env.action_anchors.clone())
        .with_learning_rate(online_start_rate(cfg, peak))
        .with_decay_steps(if m.decay_steps > 0 {
            m.decay_steps
        } else {
            cfg.offline_steps.saturating_sub(m.warmup_steps)
        });
    (p.obs_dim, p.action_dim, p.tasks) = (obs_dim, action_dim, env.tasks.clone());
    p
}

/// The schedule's peak rate: `peak`, unless there is no offline phase to decay over (and no
/// `decay_steps` of its own), when training starts online at the online rate,
/// `min_lr_ratio * peak`, where an offline phase would have left it, instead of at the peak
/// for good.
fn online_start_rate(cfg: &LearnerConfig, peak: f64) -> f64 {
    if cfg.offline_steps == 0 && cfg.model.decay_steps == 0 {
        peak * cfg.model.min_lr_ratio
    } else {
        peak
    }
}
