//! `foresight learner` configuration (TOML, `FORESIGHT_LEARNER__*`, flags; see common::config).

use foresight_common::config::{MetricsConfig, ServiceConfig, ZenohConfig};
use foresight_common::protocol::validate_key_chunk;
use foresight_policy::critic::CriticConfig;
use foresight_policy::fql::FqlConfig;
use foresight_policy::idql::IdqlConfig;
use foresight_policy::{Backbone, PolicyConfig};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The learner's policy hyperparameters: [`PolicyConfig`] as it is, under `[model]` (every
/// knob settable by TOML, `--set model.KEY=...` and `FORESIGHT_LEARNER__MODEL__KEY`), with the
/// recipe chosen on measured learning curves (docs/benchmarks.md) as its defaults: a residual
/// MLP trunk 512 wide, 3 blocks of ratio 1, at learning rate 1e-3 with a 200-step warm-up and
/// cosine decay, sampled at noise scale 0.5. Its `obs_dim`, `action_dim`, `tasks` and
/// `action_anchors` come from the data and the environment, and setting them is an error.
pub fn default_model() -> PolicyConfig {
    PolicyConfig::new(0, 0, vec![])
        .with_backbone(Backbone::ResidualMlp)
        .with_d_model(512)
        .with_depth(3)
        .with_mlp_ratio(1)
        .with_learning_rate(1e-3)
        .with_warmup_steps(200)
        .with_noise_scale(0.5)
}

/// The first key of the object `given` that the object `known` (a default's serialization)
/// lacks, as an error naming it `section.key` and listing the `what` settings.
fn unknown_key(
    given: &serde_json::Value,
    known: &serde_json::Value,
    section: &str,
    what: &str,
) -> Result<(), String> {
    if let (Some(given), Some(known)) = (given.as_object(), known.as_object())
        && let Some(key) = given.keys().find(|k| !known.contains_key(*k))
    {
        let mut keys: Vec<&str> = known.keys().map(String::as_str).collect();
        keys.sort_unstable();
        return Err(format!(
            "unknown key `{section}.{key}`; {what} are {}",
            keys.join(", ")
        ));
    }
    Ok(())
}

/// `[model]` as [`PolicyConfig`] reads it, but an unknown key is an error naming it (burn's
/// `Config` would ignore a misspelt knob); the objective's old name `loss_mode` is read as
/// `objective` ([`foresight_policy::config::rename_legacy_keys`]).
fn strict_model<'de, D: serde::Deserializer<'de>>(d: D) -> Result<PolicyConfig, D::Error> {
    use serde::de::Error as _;
    let mut value = serde_json::Value::deserialize(d)?;
    foresight_policy::config::rename_legacy_keys(&mut value);
    let known = serde_json::to_value(default_model()).map_err(D::Error::custom)?;
    unknown_key(&value, &known, "model", "the policy's settings").map_err(D::Error::custom)?;
    serde_json::from_value(value).map_err(D::Error::custom)
}

/// A burn `Config` with a `critic` table, read strictly: an unknown key of `[baselines.NAME]`
/// or of `[baselines.NAME.critic]` is an error naming it, and a key left out takes `default`'s
/// value (burn's `Config` derive has no serde defaults).
fn strict_with_critic<'de, D, T>(d: D, name: &str, default: &T) -> Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Serialize + serde::de::DeserializeOwned,
{
    use foresight_policy::config::fill_missing;
    use serde::de::Error as _;
    let mut value = serde_json::Value::deserialize(d)?;
    let known = serde_json::to_value(default).map_err(D::Error::custom)?;
    let section = format!("baselines.{name}");
    let what = format!("the settings of {}", name.to_uppercase());
    unknown_key(&value, &known, &section, &what).map_err(D::Error::custom)?;
    if let (Some(critic), Some(known)) = (value.get_mut("critic"), known.get("critic")) {
        unknown_key(
            critic,
            known,
            &format!("{section}.critic"),
            "the critic's settings",
        )
        .map_err(D::Error::custom)?;
        fill_missing(critic, known.clone());
    }
    fill_missing(&mut value, known);
    serde_json::from_value(value).map_err(D::Error::custom)
}

fn strict_idql<'de, D: serde::Deserializer<'de>>(d: D) -> Result<IdqlConfig, D::Error> {
    strict_with_critic(d, "idql", &BaselineSettings::default().idql)
}

fn strict_fql<'de, D: serde::Deserializer<'de>>(d: D) -> Result<FqlConfig, D::Error> {
    strict_with_critic(d, "fql", &BaselineSettings::default().fql)
}

/// Settings of the separate critics, `[baselines]` in the learner config: IDQL's and FQL's
/// configs as the policy crate has them, under `[baselines.idql]` and `[baselines.fql]`, each
/// with its critic under `[baselines.idql.critic]` / `[baselines.fql.critic]` (every key
/// settable by TOML, `--set baselines.idql.actor_beta=...` and
/// `FORESIGHT_LEARNER__BASELINES__IDQL__ACTOR_BETA`). Defaults: the paper's constants (Tables
/// 12, 13), and critics whose network follows the policy's (no `backbone`, 0 for `d_model`,
/// `depth`, `heads`, `mlp_ratio`: [`CriticConfig::for_policy`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BaselineSettings {
    /// Gradient steps of the critic (IDQL) or of the student + critic (FQL); 0: `offline_steps`.
    pub critic_steps: u64,
    /// IDQL: its candidate selection (`{ kind = "max_q" }` or `{ kind = "resample", beta =
    /// 1.0 }`), beta and clip M of its actor weight min(M, exp(beta A)) (Table 12: beta = 1; 0
    /// is plain BC), and its IQL critic.
    #[serde(deserialize_with = "strict_idql")]
    pub idql: IdqlConfig,
    /// FQL: the distillation, BC-anchor and Q weights, the teacher's Euler steps, the
    /// student's learning rate, and its twin-Q critic.
    #[serde(deserialize_with = "strict_fql")]
    pub fql: FqlConfig,
}

impl Default for BaselineSettings {
    fn default() -> Self {
        let critic = CriticConfig::new().following_the_policy();
        BaselineSettings {
            critic_steps: 0,
            idql: IdqlConfig::new(critic.clone()),
            fql: FqlConfig::new(critic),
        }
    }
}

impl BaselineSettings {
    /// IDQL's config for a flow of `policy`'s backbone: its critic's shape set
    /// ([`CriticConfig::for_policy`]).
    pub fn idql_config(&self, policy: &PolicyConfig) -> IdqlConfig {
        IdqlConfig {
            critic: self.idql.critic.for_policy(policy),
            ..self.idql.clone()
        }
    }

    /// FQL's config for a teacher of `policy`'s backbone: its critic's shape set.
    pub fn fql_config(&self, policy: &PolicyConfig) -> FqlConfig {
        FqlConfig {
            critic: self.fql.critic.for_policy(policy),
            ..self.fql.clone()
        }
    }

    /// The critic steps of a run of `offline_steps` flow steps (`critic_steps`, 0: as many).
    pub fn critic_steps_for(&self, offline_steps: u64) -> u64 {
        if self.critic_steps == 0 {
            offline_steps
        } else {
            self.critic_steps
        }
    }
}

/// How the learner splits each batch between the offline dataset and the online replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnlineMixing {
    /// `online_fraction` of every batch from the online chunks as soon as there is one.
    Fixed,
    /// Every chunk drawn alike from the offline and online chunks together, the online share
    /// capped at `online_fraction`: the first few online episodes are not half of every batch.
    Proportional,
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
    /// Where the learner trains: `cpu` (default), `cuda[:N]`, `wgpu[:N|:cpu]`
    /// (policy/src/device.rs); `--device` and `FORESIGHT_DEVICE` win over it.
    pub device: Option<foresight_policy::device::DeviceChoice>,
    /// Chunks per gradient step.
    pub batch_size: usize,
    /// Threads one gradient step splits its batch over, each with a replica of the weights
    /// (`Trainer::set_train_threads`; the gradients are the whole batch's). 1 where actors
    /// share the cores (`foresight up`); the cores of the machine pay only when the learner
    /// has them to itself (docs/benchmarks.md, "Data-parallel training steps").
    pub train_threads: usize,
    /// With > 0: the online learning rate follows its cosine decay (`model.min_lr_ratio`)
    /// over this many seconds of the learner's wall clock from its first online step, instead
    /// of over `model.decay_steps` steps, so a timed run (`foresight up --minutes`) ends at
    /// the floor whatever the machine's speed. 0: counted in steps.
    pub schedule_seconds: f64,
    /// Fraction of each batch drawn from online (replay) data once there is any (with
    /// `online_mixing = "proportional"`, the most it may reach).
    pub online_fraction: f64,
    /// `fixed` or `proportional` ([`OnlineMixing`]).
    pub online_mixing: OnlineMixing,
    /// Publish weights every this many steps.
    pub publish_every: u64,
    /// And at most once per this many seconds: a version is megabytes to every actor, and a
    /// flood of them closes zenoh transports under congestion. A step count that comes sooner
    /// waits for the interval (0: no floor).
    pub publish_min_interval_s: f64,
    /// Checkpoint every this many steps.
    pub checkpoint_every: u64,
    /// Stop after this many total steps (0: run until stopped).
    pub max_steps: u64,
    /// Weight versions kept for `weights/v/<n>` queries.
    pub keep_versions: usize,
    /// Period of the status message, in seconds.
    pub status_period_s: f64,
    /// The policy's hyperparameters ([`default_model`]).
    #[serde(deserialize_with = "strict_model")]
    pub model: PolicyConfig,
    /// The peak learning rate when fine-tuning from a base policy (`init_checkpoint`, the
    /// base of `reproduce` and `up`); `model.learning_rate` is then the base's own.
    pub fine_tune_learning_rate: f64,
    /// Settings of the IDQL / FQL baselines, which train offline only (`foresight train
    /// --method idql|fql`, `foresight reproduce --method idql`; `baselines.rs`).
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
            device: None,
            offline_steps: 2000,
            batch_size: 128,
            train_threads: 1,
            schedule_seconds: 0.0,
            online_fraction: 0.5,
            online_mixing: OnlineMixing::Fixed,
            publish_every: 25,
            publish_min_interval_s: 1.0,
            checkpoint_every: 100,
            max_steps: 0,
            keep_versions: 8,
            status_period_s: 2.0,
            model: default_model(),
            fine_tune_learning_rate: 1e-3,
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
        if self.train_threads == 0 {
            return Err(
                "train_threads is 0; use at least 1 (1: the whole batch on one thread)".into(),
            );
        }
        if !self.schedule_seconds.is_finite() || self.schedule_seconds < 0.0 {
            return Err(format!(
                "schedule_seconds is {}; use 0 (the schedule counts steps) or a positive number \
                 of seconds",
                self.schedule_seconds
            ));
        }
        if !(0.0..=1.0).contains(&self.online_fraction) {
            return Err(format!(
                "online_fraction is {}; it must be in [0, 1]",
                self.online_fraction
            ));
        }
        let m = &self.model;
        if m.objective.has_separate_critic() {
            return Err(format!(
                "model.objective is {}, a separate-critic baseline: it trains offline, with \
                 `foresight train --method {}` or `foresight reproduce --method {}`; the \
                 learner's policy trains one of bc, filtered_bc, coupled, decoupled, cfm \
                 (default decoupled)",
                m.objective, m.objective, m.objective
            ));
        }
        if m.obs_dim != 0
            || m.action_dim != 0
            || !m.tasks.is_empty()
            || !m.action_anchors.is_empty()
        {
            return Err(
                "model.obs_dim, model.action_dim, model.tasks and model.action_anchors come from \
                 the dataset and the environment's spec; remove them from the config"
                    .into(),
            );
        }
        for (key, lr) in [
            ("model.learning_rate", self.model.learning_rate),
            ("fine_tune_learning_rate", self.fine_tune_learning_rate),
        ] {
            if !(lr.is_finite() && lr > 0.0) {
                return Err(format!(
                    "{key} is {lr}; it must be a positive number (the default is 1e-3)"
                ));
            }
        }
        for (key, w) in self.model.source_weight_settings() {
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

#[cfg(test)]
mod tests {
    use super::*;
    use foresight_common::config::{ServiceArgs, env_of, load_from};

    /// Variables that set `model.<key>` to a value other than its default.
    fn other_than_default(key: &str, default: &serde_json::Value) -> Vec<(String, String)> {
        use serde_json::Value;
        let var = |sub: &str| format!("FORESIGHT_LEARNER__MODEL__{}{sub}", key.to_uppercase());
        let one = |text: String| vec![(var(""), text)];
        match (key, default) {
            ("backbone", _) => one("mlp".into()),
            ("objective", _) => one("bc".into()),
            ("potential_coupling", _) => one("separate".into()),
            ("baseline_state", _) => one("stage_entry".into()),
            ("weight_normalization", _) => one("context".into()),
            ("targets", _) => one("episode".into()),
            ("rollout_chunks", _) => one("decisions".into()),
            ("normalization", _) => one("mean_std".into()),
            ("baseline", _) => vec![
                (var("__KIND"), "ema".into()),
                (var("__DECAY"), "0.99".into()),
            ],
            ("time_sampling", _) => vec![
                (var("__KIND"), "beta".into()),
                (var("__ALPHA"), "1.5".into()),
                (var("__BETA"), "1".into()),
            ],
            (_, Value::Bool(b)) => one((!b).to_string()),
            (_, Value::Number(n)) if n.is_u64() => one((n.as_u64().unwrap() + 1).to_string()),
            (_, Value::Number(n)) => one((n.as_f64().unwrap() * 0.5 + 0.125).to_string()),
            _ => panic!("model.{key} = {default}: give the test a value for it"),
        }
    }

    #[test]
    fn every_policy_hyperparameter_is_settable_from_an_environment_variable() {
        let defaults = serde_json::to_value(default_model()).unwrap();
        let from_data = ["obs_dim", "action_dim", "tasks", "action_anchors"];
        let mut checked = 0;
        for (key, default) in defaults.as_object().unwrap() {
            if from_data.contains(&key.as_str()) {
                continue;
            }
            let vars = other_than_default(key, default);
            let pairs: Vec<(&str, &str)> =
                vars.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
            let c: LearnerConfig = load_from(&ServiceArgs::default(), &env_of(&pairs))
                .unwrap_or_else(|e| panic!("{vars:?}: {e}"));
            let got = &serde_json::to_value(&c.model).unwrap()[key];
            assert_ne!(got, default, "{vars:?} left model.{key} at its default");
            checked += 1;
        }
        assert!(checked >= 30, "only {checked} hyperparameters");
    }

    #[test]
    fn the_objective_s_old_name_still_sets_it_and_a_baseline_is_refused() {
        let c: LearnerConfig = load_from(
            &ServiceArgs::default(),
            &env_of(&[("FORESIGHT_LEARNER__MODEL__LOSS_MODE", "filtered_bc")]),
        )
        .unwrap();
        assert_eq!(c.model.objective, foresight_policy::Method::FilteredBc);
        let args = ServiceArgs {
            set: vec!["model.loss_mode=\"bc\"".into()],
            ..ServiceArgs::default()
        };
        let c: LearnerConfig = load_from(&args, &[]).unwrap();
        assert_eq!(c.model.objective, foresight_policy::Method::Bc);
        assert_eq!(
            LearnerConfig::default().model.objective,
            foresight_policy::Method::Decoupled
        );
        let e = load_from::<LearnerConfig>(
            &ServiceArgs::default(),
            &env_of(&[("FORESIGHT_LEARNER__MODEL__OBJECTIVE", "fql")]),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("model.objective is fql") && e.contains("foresight train --method fql"),
            "{e}"
        );
    }

    #[test]
    fn the_device_key_reads_from_toml_flags_and_variables_and_a_bad_one_names_the_choices() {
        use foresight_policy::device::{DeviceChoice, WgpuAdapter};
        let c: LearnerConfig = load_from(&ServiceArgs::default(), &[]).unwrap();
        assert_eq!(c.device, None, "unset: the CPU, or --device");
        let c: LearnerConfig = load_from(
            &ServiceArgs::default(),
            &env_of(&[("FORESIGHT_LEARNER__DEVICE", "wgpu:cpu")]),
        )
        .unwrap();
        assert_eq!(c.device, Some(DeviceChoice::Wgpu(WgpuAdapter::Software)));
        let args = ServiceArgs {
            set: vec!["device=\"cuda:1\"".into()],
            ..ServiceArgs::default()
        };
        let c: LearnerConfig = load_from(&args, &[]).unwrap();
        assert_eq!(c.device, Some(DeviceChoice::Cuda(1)));
        let e = load_from::<LearnerConfig>(
            &ServiceArgs::default(),
            &env_of(&[("FORESIGHT_LEARNER__DEVICE", "gpu")]),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("device `gpu`") && e.contains("use `cpu`"), "{e}");
    }

    #[test]
    fn a_misspelt_or_data_given_model_key_is_refused_by_name() {
        let e = load_from::<LearnerConfig>(
            &ServiceArgs::default(),
            &env_of(&[("FORESIGHT_LEARNER__MODEL__TUA", "1")]),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("model.tua") && e.contains("tau"), "{e}");
        let e = load_from::<LearnerConfig>(
            &ServiceArgs::default(),
            &env_of(&[("FORESIGHT_LEARNER__MODEL__OBS_DIM", "7")]),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("model.obs_dim") && e.contains("dataset"), "{e}");
    }
}
