//! `foresight learner` configuration (TOML, `FORESIGHT_LEARNER__*`, flags; see common::config).

use crate::baselines::BaselineSettings;
use foresight_common::config::{MetricsConfig, ServiceConfig, ZenohConfig};
use foresight_common::protocol::validate_key_chunk;
use foresight_policy::{Backbone, LossMode, Method, PotentialCoupling};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The network and objective; everything else of `PolicyConfig` keeps its defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelSettings {
    /// `transformer` (the paper's action expert), `mlp` or `residual_mlp`.
    pub backbone: Backbone,
    pub horizon: usize,
    pub d_model: usize,
    pub depth: usize,
    pub heads: usize,
    /// Feed-forward width of a block over `d_model` (residual MLP and transformer).
    pub mlp_ratio: usize,
    pub loss_mode: LossMode,
    /// Factor in [0, 1] on the action term of rollouts' chunks (1: every chunk trains the
    /// actions, the paper; 0: the demonstrations alone do, every chunk trains the potential).
    pub rollout_action_weight: f64,
    /// Factor in [0, 1] on the potential term of demonstrations' chunks (1: the paper; 0: the
    /// potential learns from the rollouts alone).
    pub demonstration_potential_weight: f64,
    /// Whether the potential's loss trains the shared trunk (true, the paper) or its head only.
    pub potential_trains_trunk: bool,
    /// `joint` (the paper: the trunk reads the potential coordinate), `readout` (the actions
    /// are a BC flow's, the potential is read out along their path) or `separate` (readout on
    /// the potential's own trunk, `PolicyConfig::potential_width` wide).
    pub potential_coupling: PotentialCoupling,
    pub learning_rate: f64,
    /// The peak learning rate when fine-tuning from a base policy (`init_checkpoint`, the
    /// base of `reproduce` and `up`); `learning_rate` is then the base's own.
    pub fine_tune_learning_rate: f64,
    pub tau: f64,
    pub nfe: usize,
    pub seed: u64,
    /// Decay of the weights' EMA that acts (0: the raw weights).
    pub ema_decay: f64,
    /// Learning-rate warm-up steps, then cosine decay over `decay_steps` (0: over the rest of
    /// the offline phase) to `min_lr_ratio * learning_rate`, where online training stays
    /// (`min_lr_ratio = 1` keeps the rate constant).
    pub warmup_steps: u64,
    pub decay_steps: u64,
    pub min_lr_ratio: f64,
    /// The sampler's noise scale (temperature) for actors and evaluation.
    pub noise_scale: f64,
}

impl Default for ModelSettings {
    /// The policy's own defaults, but for the recipe chosen on measured learning curves
    /// (docs/benchmarks.md): a residual MLP trunk 512 wide, 3 blocks of ratio 1, at learning
    /// rate 1e-3 with a 200-step warm-up and cosine decay, sampled at noise scale 0.5.
    fn default() -> Self {
        let p = foresight_policy::PolicyConfig::new(1, 1, vec![String::new()]);
        ModelSettings {
            backbone: foresight_policy::Backbone::ResidualMlp,
            horizon: p.horizon,
            d_model: 512,
            depth: 3,
            heads: p.heads,
            mlp_ratio: 1,
            loss_mode: p.loss_mode,
            rollout_action_weight: p.rollout_action_weight,
            demonstration_potential_weight: p.demonstration_potential_weight,
            potential_trains_trunk: p.potential_trains_trunk,
            potential_coupling: p.potential_coupling,
            learning_rate: 1e-3,
            fine_tune_learning_rate: 1e-3,
            tau: p.tau,
            nfe: p.nfe,
            seed: p.seed,
            ema_decay: p.ema_decay,
            warmup_steps: 200,
            decay_steps: 0,
            min_lr_ratio: p.min_lr_ratio,
            noise_scale: 0.5,
        }
    }
}

/// The default byte bound of the replay log (64 GiB).
pub const DEFAULT_REPLAY_MAX_BYTES: u64 = 64 << 30;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// Instance name, part of the status and liveliness keys and of acks.
    pub instance: String,
    /// Offline dataset directory (MCAP episodes, `foresight dataset generate`).
    pub dataset_dir: PathBuf,
    /// Replay store and checkpoints live here.
    pub run_dir: PathBuf,
    /// Fine-tune from this checkpoint when `run_dir` has none (e.g. the base policy of
    /// `foresight pretrain`): its acting weights and normalizer, with this config's objective,
    /// seed and schedule from step 0.
    pub init_checkpoint: Option<PathBuf>,
    /// Offline gradient steps before going online, when starting fresh.
    pub offline_steps: u64,
    /// Chunks per gradient step.
    pub batch_size: usize,
    /// Fraction of each batch drawn from online (replay) data once there is any.
    pub online_fraction: f64,
    /// Publish weights every this many steps.
    pub publish_every: u64,
    /// And at most once per this many seconds: a version is megabytes to every actor, and a
    /// flood of them closes zenoh transports under congestion (docs/security.md, "Known
    /// problems"). A step count that comes sooner waits for the interval (0: no floor).
    pub publish_min_interval_s: f64,
    /// Checkpoint every this many steps.
    pub checkpoint_every: u64,
    /// Stop after this many total steps (0: run until stopped).
    pub max_steps: u64,
    /// Weight versions kept for `weights/v/<n>` queries.
    pub keep_versions: usize,
    /// Period of the status message, in seconds.
    pub status_period_s: f64,
    pub model: ModelSettings,
    /// Which system to train: `foresightflow` (online), or the offline separate-critic
    /// baselines `idql` / `fql` (see `baselines.rs`).
    pub method: Method,
    /// Settings of the IDQL / FQL critics.
    pub baselines: BaselineSettings,
    /// The learner's ed25519 secret key file (`foresight keys init DIR` makes
    /// `DIR/learner.key`): every weights version and every ack is signed with it, and actors
    /// pin its public key. Required to run online.
    pub signing_key: Option<PathBuf>,
    /// The labeler's public key file (`DIR/labeler.pub`): labeled episodes signed by any
    /// other key are refused. Required to run online.
    pub labeler_public_key: Option<PathBuf>,
    /// Where labeled episodes refused for their content are kept (default `run_dir/quarantine`).
    pub quarantine_dir: Option<PathBuf>,
    /// Byte cap of the quarantine directory.
    pub quarantine_max_bytes: u64,
    /// Bounds every labeled episode must keep before it is stored (docs/security.md).
    pub limits: foresight_common::validate::EpisodeLimits,
    /// Byte bound of the replay log (`run_dir/replay/replay.log`): an episode that would take
    /// it past this is refused and not acked (`foresight_refused_messages_total{reason=
    /// "replay_full"}`, `foresight_replay_full`); nothing stored is evicted, the actors' spools
    /// keep the refused episodes and the actors pause at their spool quota.
    pub replay_max_bytes: u64,
    pub zenoh: ZenohConfig,
    pub metrics: MetricsConfig,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            instance: "learner".into(),
            dataset_dir: PathBuf::from("data/dataset"),
            run_dir: PathBuf::from("runs/learner"),
            init_checkpoint: None,
            offline_steps: 2000,
            batch_size: 128,
            online_fraction: 0.5,
            publish_every: 25,
            publish_min_interval_s: 1.0,
            checkpoint_every: 100,
            max_steps: 0,
            keep_versions: 8,
            status_period_s: 2.0,
            model: ModelSettings::default(),
            method: Method::ForesightFlow,
            baselines: BaselineSettings::default(),
            signing_key: None,
            labeler_public_key: None,
            quarantine_dir: None,
            quarantine_max_bytes: foresight_common::quarantine::DEFAULT_QUARANTINE_BYTES,
            limits: foresight_common::validate::EpisodeLimits::default(),
            replay_max_bytes: DEFAULT_REPLAY_MAX_BYTES,
            zenoh: ZenohConfig::default(),
            metrics: MetricsConfig::on_port(9104),
        }
    }
}

impl ServiceConfig for LearnerConfig {
    const SERVICE: &'static str = "learner";

    fn validate(&self) -> Result<(), String> {
        validate_key_chunk("instance", &self.instance)?;
        if self.batch_size == 0 {
            return Err("batch_size is 0; use at least 1 (the paper uses 128)".into());
        }
        if !(0.0..=1.0).contains(&self.online_fraction) {
            return Err(format!(
                "online_fraction is {}; it must be in [0, 1]",
                self.online_fraction
            ));
        }
        for (key, lr) in [
            ("model.learning_rate", self.model.learning_rate),
            (
                "model.fine_tune_learning_rate",
                self.model.fine_tune_learning_rate,
            ),
        ] {
            if !(lr.is_finite() && lr > 0.0) {
                return Err(format!(
                    "{key} is {lr}; it must be a positive number (the default is 1e-3)"
                ));
            }
        }
        for (key, w) in [
            ("rollout_action_weight", self.model.rollout_action_weight),
            (
                "demonstration_potential_weight",
                self.model.demonstration_potential_weight,
            ),
        ] {
            if !(0.0..=1.0).contains(&w) {
                return Err(format!(
                    "model.{key} is {w}; it must be in [0, 1] (the default, 1, trains on every chunk)"
                ));
            }
        }
        if self.replay_max_bytes == 0 {
            return Err(format!(
                "replay_max_bytes is 0; set a byte bound for the replay log (default {DEFAULT_REPLAY_MAX_BYTES})"
            ));
        }
        if !(self.publish_min_interval_s.is_finite() && self.publish_min_interval_s >= 0.0) {
            return Err(format!(
                "publish_min_interval_s is {}; it must be a number of seconds >= 0 (default 1)",
                self.publish_min_interval_s
            ));
        }
        if self.publish_every == 0 || self.checkpoint_every == 0 {
            return Err("publish_every and checkpoint_every must be >= 1".into());
        }
        self.limits.validate()
    }
}

impl LearnerConfig {
    pub fn replay_dir(&self) -> PathBuf {
        self.run_dir.join("replay")
    }

    pub fn checkpoint_dir(&self) -> PathBuf {
        self.run_dir.join("checkpoints").join("latest")
    }

    /// `quarantine_dir`, or `run_dir/quarantine`.
    pub fn quarantine_dir(&self) -> PathBuf {
        self.quarantine_dir
            .clone()
            .unwrap_or_else(|| self.run_dir.join("quarantine"))
    }
}
