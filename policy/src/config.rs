//! The policy's configuration: one `#[derive(Config)]`, saved as `config.json` beside every
//! checkpoint so a checkpoint always says what it is.

use crate::methods::Method;
use burn::config::Config;
use serde::{Deserialize, Serialize};

/// Which network carries the velocity field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backbone {
    /// A transformer "action expert" over the H chunk tokens, conditioned by adaLN (appendix B.2).
    Transformer,
    /// A small MLP over the flattened chunk; for tests and tiny tasks.
    Mlp,
    /// Pre-norm residual MLP blocks over the flattened chunk, with a narrow per-step output
    /// (model/mlp.rs): more depth and width for the same compute as `Mlp`.
    ResidualMlp,
}

/// How the flow time sigma is drawn during training.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TimeSampling {
    /// sigma ~ U[0, 1], the paper's default.
    Uniform,
    /// sigma ~ Beta(alpha, beta); pi0 uses Beta(1.5, 1).
    Beta { alpha: f64, beta: f64 },
}

/// Which network computes the one-step baseline V_hat.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum BaselineSource {
    /// The current network, under stop-gradient (Algorithm 1).
    Current,
    /// An exponential moving average theta_old of the network (appendix B.1 text).
    Ema { decay: f64 },
}

/// The state the one-step baseline V_hat of a chunk's advantage A = y - V_hat is read at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BaselineState {
    /// The chunk's own observation (Eq. 11-14, the paper).
    Chunk,
    /// The observation where the chunk's stage attempt began: every chunk of one attempt shares
    /// A = y - V_hat(entry), the attempt's outcome against what was expected when it started,
    /// so a failed and a successful attempt from alike states are weighted exp(1 / tau) apart.
    /// At the chunk's own state a failure already foreseen there has A near 0 (docs/results.md,
    /// "Why filtered BC leads").
    StageEntry,
}

/// How the AWR weights of one batch are scaled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeightNormalization {
    /// w = min(M, exp(A / tau)) as is (Eq. 15, the paper).
    None,
    /// w / Z(c) (Eq. 7's normalizer, `loss::awr_partition`): every context keeps the total
    /// weight it has in BC, and only within a context are successes preferred to failures,
    /// exp(1 / tau) to 1. Unnormalized, a context with V_hat near 0.3 weighs about 2.7x one near
    /// 0.9 (tau 0.3), so the fit moves off the states the policy already masters.
    Context,
    /// w V_hat / Z(c): as `Context` within a context, and each context's total weight is its
    /// success potential V_hat instead of 1, so the states are weighted as in the successful
    /// stage attempts (filtered BC's state distribution, at the stage level), and where failure
    /// is near certain the failure's actions are not imitated at full weight.
    Success,
}

/// What the potential's target y of a chunk says (Eq. 11).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetLevel {
    /// 1 when the stage the chunk attempts is completed in its episode (Eq. 11, the paper).
    Stage,
    /// 1 when its episode completes every stage: the sparse episode outcome the paper's stage
    /// targets replace, kept as the ablation that tells what the stage credit adds.
    Episode,
}

/// Which chunks of a rollout (an episode a chunked policy decided) train the policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RolloutChunks {
    /// A chunk at every step, as for the demonstrations: its targets are stitched from the
    /// segments of several decisions (each executes a few steps of a fresh sample).
    EveryStep,
    /// Only the chunks that start where the policy decided, the action term on the steps that
    /// decision executed (one sample's, no seam); each counts once per executed step, so the
    /// rollouts keep their share of the batches. `examples/seam_diag.rs` measures the seams.
    Decisions,
}

/// How the potential coordinate enters the velocity field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PotentialCoupling {
    /// The paper's joint flow: the trunk reads x_sigma's potential coordinate with the actions,
    /// so actions and potential are generated together.
    Joint,
    /// The trunk never reads the potential (its input slot is 0) and the coordinate starts at 0
    /// instead of noise: the actions are generated as a BC flow's, and the potential is read out
    /// along their path, s_1 = int v^(s)(a_sigma, sigma, c) dsigma, with the noise-free
    /// one-step estimate V_hat = v^(s)(x0, 0, c) = E[y | c] (Eq. 12 with s_0 = 0).
    Readout,
    /// `Readout` with the potential on its own residual trunk `potential_width` wide (reading
    /// the chunk path, sigma and the context's features without training them), so the
    /// potential's regression on every chunk never moves the features the actions use.
    Separate,
}

/// How observations and actions are normalized; the potential is never normalized.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormalizationMode {
    /// (x - mean) / std.
    MeanStd,
    /// Map [q01, q99] affinely onto [-1, 1] (openpi's quantile normalization).
    Quantile,
}

#[derive(Config, Debug, PartialEq)]
pub struct PolicyConfig {
    /// Length of one primitive action, from the environment.
    pub action_dim: usize,
    /// Length of the observation vector, from the environment.
    pub obs_dim: usize,
    /// Task names the instruction embedding knows, in index order.
    pub tasks: Vec<String>,
    /// Chunk horizon H.
    #[config(default = 16)]
    pub horizon: usize,
    #[config(default = "Backbone::Transformer")]
    pub backbone: Backbone,
    /// Trunk width d_model. Small by default: the embedded tasks are low-dimensional and the
    /// whole loop trains on a CPU (docs/benchmarks.md has the 128-wide, 3-deep figures).
    #[config(default = 64)]
    pub d_model: usize,
    /// Number of transformer blocks (or hidden layers of the MLP).
    #[config(default = 2)]
    pub depth: usize,
    /// Attention heads per block.
    #[config(default = 4)]
    pub heads: usize,
    /// Feed-forward width as a multiple of d_model.
    #[config(default = 2)]
    pub mlp_ratio: usize,
    #[config(default = "TimeSampling::Uniform")]
    pub time_sampling: TimeSampling,
    /// Euler steps of the sampler.
    #[config(default = 10)]
    pub nfe: usize,
    /// AWR temperature tau (Eq. 15).
    #[config(default = 0.3)]
    pub tau: f64,
    /// AWR clip constant M (Eq. 15).
    #[config(default = 20.0)]
    pub clip_m: f64,
    /// The training objective, named by the method whose flow loss it is (DESIGN.md, "the
    /// method in one screen"): `bc`, `filtered_bc`, `coupled`, `decoupled` or `cfm`. The
    /// separate-critic methods are no objective of their own (their flows train with `bc`,
    /// [`Method::flow_objective`]), and `validate` refuses them. Configs of older builds name
    /// this key `loss_mode` ([`rename_legacy_keys`]).
    #[config(default = "Method::Decoupled")]
    pub objective: Method,
    /// Factor on the action term of chunks that are not expert demonstrations (autonomous and
    /// policy rollouts), in [0, 1]: 1 is the paper (every chunk trains the actions under its
    /// weight), 0 keeps the actions on the demonstrations while every chunk still trains the
    /// potential. The potential term is never scaled.
    #[config(default = 1.0)]
    pub rollout_action_weight: f64,
    /// Factor in [0, 1] on the action term of expert demonstrations' chunks: 1 is the paper.
    /// With `rollout_action_weight` also 0 the actions do not train at all, so a fine-tune
    /// learns only the potential (on its own trunk, `potential_coupling = "separate"`) and
    /// best-of-K ranks the base's own candidates.
    #[config(default = 1.0)]
    pub demonstration_action_weight: f64,
    /// Factor in [0, 1] on the potential term of expert demonstrations' chunks: 1 is the paper;
    /// 0 trains the potential on the rollouts alone, the distribution of the chunks it ranks.
    #[config(default = 1.0)]
    pub demonstration_potential_weight: f64,
    /// Whether the potential's loss trains the shared trunk (the paper) or only its own head,
    /// which then reads the trunk's features as the action term shaped them.
    #[config(default = true)]
    pub potential_trains_trunk: bool,
    #[config(default = "PotentialCoupling::Joint")]
    pub potential_coupling: PotentialCoupling,
    /// Width of the potential's own trunk (`PotentialCoupling::Separate`).
    #[config(default = 128)]
    pub potential_width: usize,
    #[config(default = "BaselineSource::Current")]
    pub baseline: BaselineSource,
    #[config(default = "BaselineState::Chunk")]
    pub baseline_state: BaselineState,
    /// Stage-level targets (the paper) or the episode's outcome on every chunk (the ablation).
    #[config(default = "TargetLevel::Stage")]
    pub targets: TargetLevel,
    /// Which chunks of a rollout train: `EveryStep` (default); `Decisions`, the ablation,
    /// lowered BC by 6.4 pp on v12 (docs/results.md, "Seams in the rollouts' chunks").
    #[config(default = "RolloutChunks::EveryStep")]
    pub rollout_chunks: RolloutChunks,
    /// Under filtered BC, draw batches only from the chunks that train (the successful
    /// episodes' of a source with an action weight above 0), so every row of a batch carries a
    /// loss; false draws every chunk and masks the failures' rows at weight 0, as before
    /// (docs/results.md's filtered-BC figures up to "Batches of the chunks that train").
    #[config(default = true)]
    pub sample_trained_chunks: bool,
    /// Default `Success`, measured on v10 over three seeds (docs/results.md); `None` is the
    /// paper's Eq. 15 as is.
    #[config(default = "WeightNormalization::Success")]
    pub weight_normalization: WeightNormalization,
    /// Euler steps of the baseline pass: 1 is the paper's one-step foresight; more is the
    /// compute ablation.
    #[config(default = 1)]
    pub baseline_nfe: usize,
    #[config(default = "NormalizationMode::Quantile")]
    pub normalization: NormalizationMode,
    #[config(default = 3e-4)]
    pub learning_rate: f64,
    #[config(default = 1e-10)]
    pub weight_decay: f64,
    #[config(default = 0.9)]
    pub beta_1: f64,
    #[config(default = 0.95)]
    pub beta_2: f64,
    /// Global gradient-norm clip; 0 disables it.
    #[config(default = 1.0)]
    pub grad_clip: f64,
    /// Linear learning-rate warm-up over this many steps (0: none).
    #[config(default = 0)]
    pub warmup_steps: u64,
    /// Cosine decay from `learning_rate` to `min_lr_ratio * learning_rate` over this many steps
    /// after the warm-up (0: constant after the warm-up).
    #[config(default = 0)]
    pub decay_steps: u64,
    #[config(default = 0.1)]
    pub min_lr_ratio: f64,
    /// Decay of the exponential moving average of the weights that evaluation, checkpoints
    /// actors load, and weight broadcasts use (0: the raw weights). Early steps use the
    /// warm-up decay min(ema_decay, (1 + n) / (10 + n)) so the average forgets the
    /// initialization (see `trainer::ema_decay_at`; n is `Trainer::ema_age`, which starts
    /// past the warm-up when fine-tuning from a base).
    #[config(default = 0.999)]
    pub ema_decay: f64,
    /// `[action index, observation index]` pairs (the environment's `EnvSpec::action_anchors`):
    /// those action dimensions are learned and predicted relative to the observed value at the
    /// start of the chunk (openpi's delta actions); see `anchors.rs`.
    #[config(default = "Vec::new()")]
    pub action_anchors: Vec<[usize; 2]>,
    /// Scale of the sampler's noise x0 (the sampling temperature; 1 = the trained prior N(0, I),
    /// 0 = the deterministic flow from x0 = 0). Inference only.
    #[config(default = 1.0)]
    pub noise_scale: f64,
    #[config(default = 0)]
    pub seed: u64,
}

impl PolicyConfig {
    /// Width of one endpoint token: d_a action coordinates plus one potential coordinate.
    pub fn token_dim(&self) -> usize {
        self.action_dim + 1
    }

    /// Checks the invariants the network relies on, with errors that name the key to fix.
    pub fn validate(&self) -> anyhow::Result<()> {
        let check = |ok: bool, msg: String| {
            if ok {
                Ok(())
            } else {
                Err(anyhow::anyhow!(msg))
            }
        };
        check(
            self.action_dim > 0,
            "policy config: `action_dim` must be > 0".into(),
        )?;
        check(
            self.obs_dim > 0,
            "policy config: `obs_dim` must be > 0".into(),
        )?;
        check(
            !self.tasks.is_empty(),
            "policy config: `tasks` must list at least one task".into(),
        )?;
        check(
            self.horizon > 0,
            "policy config: `horizon` must be > 0".into(),
        )?;
        check(
            self.d_model > 0 && self.depth > 0,
            "policy config: `d_model` and `depth` must be > 0".into(),
        )?;
        check(
            self.potential_width > 0,
            "policy config: `potential_width` must be > 0".into(),
        )?;
        check(
            self.backbone != Backbone::Transformer || self.d_model.is_multiple_of(self.heads),
            format!(
                "policy config: `d_model` ({}) must be divisible by `heads` ({})",
                self.d_model, self.heads
            ),
        )?;
        check(self.nfe > 0, "policy config: `nfe` must be >= 1".into())?;
        check(
            self.baseline_nfe > 0,
            "policy config: `baseline_nfe` must be >= 1".into(),
        )?;
        check(
            self.tau > 0.0,
            format!("policy config: `tau` must be > 0, got {}", self.tau),
        )?;
        check(
            !self.objective.has_separate_critic(),
            format!(
                "policy config: `objective` {} is a separate-critic method, not a flow objective: \
                 its flow trains with `{}` (train {} with `foresight train --method {}` or \
                 `foresight reproduce --method {}`)",
                self.objective,
                self.objective.flow_objective(),
                self.objective.name(),
                self.objective,
                self.objective
            ),
        )?;
        check(
            self.clip_m >= 1.0,
            format!("policy config: `clip_m` must be >= 1, got {}", self.clip_m),
        )?;
        for (key, value) in self.source_weight_settings() {
            check(
                (0.0..=1.0).contains(&value),
                format!("policy config: `{key}` must be in [0, 1], got {value}"),
            )?;
        }
        if let TimeSampling::Beta { alpha, beta } = self.time_sampling {
            check(
                alpha > 0.0 && beta > 0.0,
                "policy config: Beta time sampling needs alpha, beta > 0".into(),
            )?;
        }
        check(
            self.noise_scale.is_finite() && self.noise_scale >= 0.0,
            format!(
                "policy config: `noise_scale` must be a finite number >= 0, got {}",
                self.noise_scale
            ),
        )?;
        check(
            (0.0..1.0).contains(&self.ema_decay),
            format!(
                "policy config: `ema_decay` must be in [0, 1) (0 disables it), got {}",
                self.ema_decay
            ),
        )?;
        check(
            (0.0..=1.0).contains(&self.min_lr_ratio),
            format!(
                "policy config: `min_lr_ratio` must be in [0, 1], got {}",
                self.min_lr_ratio
            ),
        )?;
        crate::anchors::validate(&self.action_anchors, self.action_dim, self.obs_dim)?;
        if let BaselineSource::Ema { decay } = self.baseline {
            check(
                (0.0..1.0).contains(&decay),
                format!("policy config: EMA `decay` must be in [0, 1), got {decay}"),
            )?;
        }
        Ok(())
    }

    /// A one-line description of everything that fixes parameter shapes; two configs with the
    /// same signature load each other's weights.
    pub fn shape_signature(&self) -> String {
        let actions = self.action_signature();
        match self.potential_coupling {
            PotentialCoupling::Separate => {
                format!("{actions} potential_trunk={}", self.potential_width)
            }
            PotentialCoupling::Joint | PotentialCoupling::Readout => actions,
        }
    }

    /// [`PolicyConfig::shape_signature`] without a separate potential trunk: the part of the
    /// network a fine-tuned policy takes over from its base.
    pub fn action_signature(&self) -> String {
        format!(
            "backbone={:?} obs_dim={} action_dim={} horizon={} d_model={} depth={} heads={} mlp_ratio={} tasks={}",
            self.backbone,
            self.obs_dim,
            self.action_dim,
            self.horizon,
            self.d_model,
            self.depth,
            self.heads,
            self.mlp_ratio,
            self.tasks.len()
        )
    }

    /// The learning rate of step `step` (0-based): linear warm-up over `warmup_steps`, then
    /// cosine decay to `min_lr_ratio * learning_rate` over `decay_steps`, then constant.
    pub fn learning_rate_at(&self, step: u64) -> f64 {
        let lr = self.learning_rate;
        if step < self.warmup_steps {
            return lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        if self.decay_steps == 0 {
            return lr;
        }
        self.learning_rate_at_progress((step - self.warmup_steps) as f64 / self.decay_steps as f64)
    }

    /// The learning rate at `progress` (0 to 1, clamped) through the cosine decay to
    /// `min_lr_ratio * learning_rate`: a schedule measured in something other than steps (the
    /// online learner's wall clock, `schedule_seconds`).
    pub fn learning_rate_at_progress(&self, progress: f64) -> f64 {
        let progress = progress.clamp(0.0, 1.0);
        let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress).cos());
        self.learning_rate * (self.min_lr_ratio + (1.0 - self.min_lr_ratio) * cosine)
    }

    /// Reads a config from JSON written by this or an older build: keys it named otherwise
    /// take their new names ([`rename_legacy_keys`]), and keys it did not know (burn's `Config`
    /// derive has no serde defaults) take their defaults.
    pub fn from_json(json: &[u8]) -> anyhow::Result<Self> {
        Self::from_json_value(serde_json::from_slice(json)?)
    }

    /// [`PolicyConfig::from_json`] of an already parsed value.
    pub fn from_json_value(mut value: serde_json::Value) -> anyhow::Result<Self> {
        rename_legacy_keys(&mut value);
        if let Some(obj) = value.as_object() {
            let get = |k: &str| obj.get(k).cloned().unwrap_or(serde_json::Value::Null);
            let (ad, od, tasks) = (get("action_dim"), get("obs_dim"), get("tasks"));
            if let (Ok(ad), Ok(od), Ok(tasks)) = (
                serde_json::from_value::<usize>(ad),
                serde_json::from_value::<usize>(od),
                serde_json::from_value::<Vec<String>>(tasks),
            ) {
                let defaults = serde_json::to_value(PolicyConfig::new(ad, od, tasks))?;
                if let Some(obj) = value.as_object_mut() {
                    for (key, older) in OLDER_BUILDS_BEHAVED {
                        obj.entry(key)
                            .or_insert(serde_json::Value::String(older.into()));
                    }
                }
                fill_missing(&mut value, defaults);
            }
        }
        Ok(serde_json::from_value(value)?)
    }

    /// The per-source factors on the loss terms, each in [0, 1], by key: the action term's of
    /// rollouts and of demonstrations, the potential term's of demonstrations.
    pub fn source_weight_settings(&self) -> [(&'static str, f64); 3] {
        [
            ("rollout_action_weight", self.rollout_action_weight),
            (
                "demonstration_action_weight",
                self.demonstration_action_weight,
            ),
            (
                "demonstration_potential_weight",
                self.demonstration_potential_weight,
            ),
        ]
    }

    pub fn task_index(&self, task: &str) -> anyhow::Result<usize> {
        self.tasks.iter().position(|t| t == task).ok_or_else(|| {
            anyhow::anyhow!(
                "task `{task}` is not in the policy's task list {:?}; add it to `tasks` and retrain",
                self.tasks
            )
        })
    }
}

/// Keys of [`PolicyConfig`] that older builds wrote under another name: (old, new).
pub const RENAMED_KEYS: [(&str, &str); 1] = [("loss_mode", "objective")];

/// Gives the keys of the config object `value` that an older build named otherwise their new
/// names ([`RENAMED_KEYS`]). An old key replaces the new one where both are given: in a layered
/// config (the learner's TOML, environment and flags over the defaults) the new key always
/// holds the default, and the old one is what was set.
pub fn rename_legacy_keys(value: &mut serde_json::Value) {
    if let Some(obj) = value.as_object_mut() {
        for (old, new) in RENAMED_KEYS {
            if let Some(v) = obj.remove(old) {
                obj.insert(new.to_string(), v);
            }
        }
    }
}

/// `#[serde(deserialize_with = "foresight_policy::config::deserialize_legacy")]`: a
/// [`PolicyConfig`] as this or an older build wrote it ([`PolicyConfig::from_json`]: renamed
/// keys under their new names, keys it did not know at their defaults), so a base or a report
/// of an older build stays readable.
pub fn deserialize_legacy<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<PolicyConfig, D::Error> {
    use serde::de::Error as _;
    let value = serde_json::Value::deserialize(d)?;
    PolicyConfig::from_json_value(value).map_err(D::Error::custom)
}

/// Keys whose default changed after older builds wrote configs without them: (key, what those
/// builds did). A config that lacks one was trained that way, so it reads so, not as today's
/// default.
pub const OLDER_BUILDS_BEHAVED: [(&str, &str); 1] = [("weight_normalization", "none")];

/// Adds to the JSON object `value` every key of the object `defaults` it lacks (one level).
pub fn fill_missing(value: &mut serde_json::Value, defaults: serde_json::Value) {
    if let (Some(obj), serde_json::Value::Object(defaults)) = (value.as_object_mut(), defaults) {
        for (k, v) in defaults {
            obj.entry(k).or_insert(v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> PolicyConfig {
        PolicyConfig::new(2, 3, vec!["t".into()]).with_learning_rate(1e-3)
    }

    #[test]
    fn the_schedule_warms_up_then_decays_by_a_cosine() {
        let c = config()
            .with_warmup_steps(10)
            .with_decay_steps(100)
            .with_min_lr_ratio(0.1);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(c.learning_rate_at(0), 1e-4));
        assert!(close(c.learning_rate_at(4), 5e-4));
        assert!(close(c.learning_rate_at(9), 1e-3));
        assert!(close(c.learning_rate_at(10), 1e-3));
        // Half-way through the decay: the mean of the peak and the floor.
        assert!(close(c.learning_rate_at(60), 0.55e-3));
        assert!(close(c.learning_rate_at(110), 1e-4));
        assert!(close(c.learning_rate_at(10_000), 1e-4));
        // The defaults keep the constant rate.
        let flat = config();
        assert!(close(flat.learning_rate_at(0), 1e-3) && close(flat.learning_rate_at(9999), 1e-3));
        // Warm-up only: constant afterwards.
        let w = config().with_warmup_steps(4);
        assert!(close(w.learning_rate_at(1), 5e-4) && close(w.learning_rate_at(500), 1e-3));
        // The same cosine measured in progress (a wall clock), clamped to [0, 1].
        assert!(close(
            c.learning_rate_at_progress(0.5),
            c.learning_rate_at(60)
        ));
        assert!(close(c.learning_rate_at_progress(-1.0), 1e-3));
        assert!(close(c.learning_rate_at_progress(3.0), 1e-4));
    }

    #[test]
    fn old_configs_load_with_the_new_keys_defaulted() {
        let mut v = serde_json::to_value(config()).unwrap();
        let m = v.as_object_mut().unwrap();
        for key in [
            "action_anchors",
            "noise_scale",
            "ema_decay",
            "warmup_steps",
            "decay_steps",
            "min_lr_ratio",
            "demonstration_action_weight",
            "sample_trained_chunks",
        ] {
            assert!(m.remove(key).is_some(), "{key}");
        }
        let bytes = serde_json::to_vec(&v).unwrap();
        assert!(serde_json::from_slice::<PolicyConfig>(&bytes).is_err());
        assert_eq!(PolicyConfig::from_json(&bytes).unwrap(), config());
        // Inside a record (a base's base.json, a report's results.json) as well, so a base of
        // an older build is still found in the cache.
        #[derive(Deserialize)]
        struct Record {
            #[serde(deserialize_with = "deserialize_legacy")]
            model: PolicyConfig,
        }
        let held: Record =
            serde_json::from_value(serde_json::json!({ "model": v.clone() })).unwrap();
        assert_eq!(held.model, config());
        // A config of a build before the weights were normalized was trained with Eq. 15's
        // weights as they are, and reads so.
        v.as_object_mut().unwrap().remove("weight_normalization");
        let old = PolicyConfig::from_json(&serde_json::to_vec(&v).unwrap()).unwrap();
        assert_eq!(old.weight_normalization, WeightNormalization::None);
        assert_eq!(config().weight_normalization, WeightNormalization::Success);
    }

    #[test]
    fn an_old_config_names_the_objective_loss_mode() {
        let want = config().with_objective(Method::Bc);
        let mut v = serde_json::to_value(&want).unwrap();
        let m = v.as_object_mut().unwrap();
        let objective = m.remove("objective").unwrap();
        assert_eq!(objective, "bc");
        m.insert("loss_mode".into(), objective);
        let bytes = serde_json::to_vec(&v).unwrap();
        assert_eq!(PolicyConfig::from_json(&bytes).unwrap(), want);
        #[derive(Deserialize)]
        struct Holder {
            #[serde(deserialize_with = "deserialize_legacy")]
            model: PolicyConfig,
        }
        let held: Holder = serde_json::from_value(serde_json::json!({ "model": v })).unwrap();
        assert_eq!(held.model, want);
    }

    #[test]
    fn a_separate_critic_method_is_no_flow_objective() {
        for m in Method::EVERY {
            let r = config().with_objective(m).validate();
            assert_eq!(r.is_err(), m.has_separate_critic(), "{m}");
        }
        let e = config()
            .with_objective(Method::Idql)
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("`objective` idql") && e.contains("`bc`"), "{e}");
    }

    #[test]
    fn anchors_are_validated() {
        assert!(
            config()
                .with_action_anchors(vec![[0, 2], [1, 0]])
                .validate()
                .is_ok()
        );
        for bad in [vec![[2, 0]], vec![[0, 3]], vec![[0, 0], [0, 1]]] {
            let e = config().with_action_anchors(bad.clone()).validate();
            assert!(e.is_err(), "{bad:?}");
        }
    }
}
