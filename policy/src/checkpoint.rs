//! Checkpoints: model, optimizer state, normalization stats, config, step, RNG position and a
//! content hash, in one directory written atomically. Also the weights blob actors receive.
//!
//! With `ema_decay` > 0 the EMA of the weights is stored too (`ema_weights.bpk`): it is what
//! [`load_policy`] acts with (evaluation, actors) and what the content hash covers, while
//! `model.bpk` keeps the raw weights that training resumes from.

use crate::config::PolicyConfig;
use crate::model::VelocityField;
use crate::normalize::Normalizer;
use crate::sampler::Policy;
use crate::trainer::{Trainer, optimizer_for};
use anyhow::{Context as _, bail};
use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use burn::store::ModuleRecord;
use foresight_common::durable::sync_dir;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;

const CONFIG: &str = "config.json";
const NORMALIZER: &str = "normalizer.json";
const MODEL: &str = "model.bpk";
const OPTIMIZER: &str = "optimizer.bpk";
const EMA: &str = "ema.bpk";
const EMA_WEIGHTS: &str = "ema_weights.bpk";
const STATE: &str = "trainer.json";
const MANIFEST: &str = "manifest.json";

/// Trainer state beside the tensors.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrainerState {
    step: u64,
    rng_seed: [u8; 32],
    rng_stream: u64,
    rng_word_pos: u128,
    #[serde(default)]
    extra: serde_json::Value,
    /// `Trainer::ema_age`; absent in checkpoints from before it: the step.
    #[serde(default)]
    ema_age: Option<u64>,
}

/// sha256 of every file, and the content hash of the policy (config + normalizer + weights).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    pub step: u64,
    pub content_hash: String,
    pub files: Vec<(String, String)>,
}

fn sha256_hex(parts: &[&[u8]]) -> String {
    let mut h = Sha256::new();
    for p in parts {
        h.update((p.len() as u64).to_le_bytes());
        h.update(p);
    }
    format!("{:x}", h.finalize())
}

pub(crate) fn model_bytes(model: &VelocityField) -> anyhow::Result<Vec<u8>> {
    Ok(model
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| anyhow::anyhow!("serializing the model: {e:?}"))?
        .to_vec())
}

/// Loads `bytes` into a fresh network of `config`, with errors instead of panics.
pub(crate) fn load_model(
    config: &PolicyConfig,
    bytes: Vec<u8>,
    device: &Device,
    what: &str,
) -> anyhow::Result<VelocityField> {
    let record = ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
        .map_err(|e| anyhow::anyhow!("{what}: not a valid weights record ({e:?})"))?;
    VelocityField::new(config, device)
        .try_load_record(record)
        .map_err(|e| {
            anyhow::anyhow!(
                "{what}: weights do not fit the network {} ({e:?})",
                config.shape_signature()
            )
        })
}

/// Every float parameter is finite.
pub fn all_finite(model: &VelocityField) -> bool {
    struct Finite(bool);
    impl ModuleVisitor for Finite {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if self.0 {
                let v = param
                    .val()
                    .into_data()
                    .try_into_vec::<f32>()
                    .unwrap_or_default();
                self.0 = v.iter().all(|x| x.is_finite());
            }
        }
    }
    let mut f = Finite(true);
    model.visit(&mut f);
    f.0
}

fn previous_of(dir: &Path) -> std::path::PathBuf {
    let name = dir
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("checkpoint");
    dir.with_file_name(format!("{name}.prev"))
}

/// Where the checkpoint `dir` is: `dir` itself, or, after a crash in the middle of replacing it,
/// the previous checkpoint kept beside it. `None` when there is none.
pub fn resolve_checkpoint(dir: &Path) -> Option<std::path::PathBuf> {
    [dir.to_path_buf(), previous_of(dir)]
        .into_iter()
        .find(|d| d.join(MANIFEST).exists())
}

fn write_atomically(dir: &Path, files: &[(&str, Vec<u8>)]) -> anyhow::Result<()> {
    let parent = dir.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let tmp = parent.join(format!(
        ".{}.tmp-{}",
        dir.file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("checkpoint"),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp)?;
    for (name, bytes) in files {
        let path = tmp.join(name);
        let mut f =
            std::fs::File::create(&path).with_context(|| format!("writing {}", path.display()))?;
        std::io::Write::write_all(&mut f, bytes)?;
        f.sync_all()?;
    }
    // the new directory's entries are durable before it replaces the old one
    sync_dir(&tmp).with_context(|| format!("syncing {}", tmp.display()))?;
    // The previous checkpoint stays on disk until the new one is in place, so a crash at any
    // point leaves a complete checkpoint at `dir` or at its `.prev` sibling.
    let prev = previous_of(dir);
    if dir.exists() {
        let _ = std::fs::remove_dir_all(&prev);
        std::fs::rename(dir, &prev).with_context(|| format!("moving {} aside", dir.display()))?;
    }
    std::fs::rename(&tmp, dir)
        .with_context(|| format!("moving checkpoint into {}", dir.display()))?;
    sync_dir(parent).with_context(|| format!("syncing {}", parent.display()))?;
    let _ = std::fs::remove_dir_all(&prev);
    sync_dir(parent).with_context(|| format!("syncing {}", parent.display()))?;
    Ok(())
}

/// Writes `trainer` to `dir` (replacing it atomically).
pub fn save_checkpoint(trainer: &Trainer, dir: &Path) -> anyhow::Result<Manifest> {
    let config = serde_json::to_vec_pretty(&trainer.config)?;
    let normalizer = serde_json::to_vec_pretty(&trainer.normalizer)?;
    let model = model_bytes(&trainer.model.valid())?;
    let optimizer = trainer
        .optimizer
        .into_bytes()
        .map_err(|e| anyhow::anyhow!("serializing the optimizer: {e:?}"))?
        .to_vec();
    let state = serde_json::to_vec_pretty(&TrainerState {
        step: trainer.step,
        rng_seed: trainer.rng.get_seed(),
        rng_stream: trainer.rng.get_stream(),
        rng_word_pos: trainer.rng.get_word_pos(),
        extra: trainer.extra.clone(),
        ema_age: Some(trainer.ema_age),
    })?;
    let mut files: Vec<(&str, Vec<u8>)> = vec![
        (CONFIG, config),
        (NORMALIZER, normalizer),
        (MODEL, model),
        (OPTIMIZER, optimizer),
        (STATE, state),
    ];
    if let Some(ema) = &trainer.ema {
        files.push((EMA, model_bytes(ema)?));
    }
    let acting = match &trainer.ema_weights {
        Some(ema) => {
            let bytes = model_bytes(ema)?;
            files.push((EMA_WEIGHTS, bytes.clone()));
            bytes
        }
        None => files[2].1.clone(),
    };
    let manifest = Manifest {
        step: trainer.step,
        content_hash: sha256_hex(&[&files[0].1, &files[1].1, &acting]),
        files: files
            .iter()
            .map(|(n, b)| (n.to_string(), sha256_hex(&[b])))
            .collect(),
    };
    files.push((MANIFEST, serde_json::to_vec_pretty(&manifest)?));
    write_atomically(dir, &files)?;
    Ok(manifest)
}

/// Reads and verifies every file a manifest lists.
fn read_verified(
    dir: &Path,
) -> anyhow::Result<(Manifest, std::collections::HashMap<String, Vec<u8>>)> {
    let resolved = resolve_checkpoint(dir).unwrap_or_else(|| dir.to_path_buf());
    let dir = resolved.as_path();
    let mpath = dir.join(MANIFEST);
    let manifest: Manifest = serde_json::from_slice(
        &std::fs::read(&mpath)
            .with_context(|| format!("{} is not a checkpoint (no {MANIFEST})", dir.display()))?,
    )
    .with_context(|| format!("corrupt checkpoint manifest {}", mpath.display()))?;
    let mut files = std::collections::HashMap::new();
    for (name, hash) in &manifest.files {
        let path = dir.join(name);
        let bytes = std::fs::read(&path)
            .with_context(|| format!("checkpoint file {} is missing", path.display()))?;
        if sha256_hex(&[&bytes]) != *hash {
            bail!(
                "corrupt checkpoint: {} does not match its sha256 in {MANIFEST}",
                path.display()
            );
        }
        files.insert(name.clone(), bytes);
    }
    Ok((manifest, files))
}

fn parse_config(
    files: &std::collections::HashMap<String, Vec<u8>>,
    dir: &Path,
) -> anyhow::Result<(PolicyConfig, Normalizer)> {
    let config = PolicyConfig::from_json(&files[CONFIG])
        .with_context(|| format!("{}: invalid {CONFIG}", dir.display()))?;
    let normalizer: Normalizer = serde_json::from_slice(&files[NORMALIZER])
        .with_context(|| format!("{}: invalid {NORMALIZER}", dir.display()))?;
    Ok((config, normalizer))
}

fn check_shapes(
    dir: &Path,
    saved: &PolicyConfig,
    wanted: Option<&PolicyConfig>,
) -> anyhow::Result<()> {
    if let Some(wanted) = wanted
        && saved.shape_signature() != wanted.shape_signature()
    {
        bail!(
            "checkpoint {} does not fit the requested config:\n  checkpoint: {}\n  requested:  {}",
            dir.display(),
            saved.shape_signature(),
            wanted.shape_signature()
        );
    }
    Ok(())
}

/// The config of the checkpoint in `dir` (its files verified, no weights built).
pub fn load_config(dir: &Path) -> anyhow::Result<PolicyConfig> {
    let (_, files) = read_verified(dir)?;
    Ok(parse_config(&files, dir)?.0)
}

/// Loads an inference policy with the acting weights (the EMA when the checkpoint has one);
/// `expected` (if given) must have the same shapes.
pub fn load_policy(dir: &Path, expected: Option<&PolicyConfig>) -> anyhow::Result<Policy> {
    let (_, files) = read_verified(dir)?;
    let (config, normalizer) = parse_config(&files, dir)?;
    check_shapes(dir, &config, expected)?;
    let device = crate::device::current();
    let name = if files.contains_key(EMA_WEIGHTS) {
        EMA_WEIGHTS
    } else {
        MODEL
    };
    let model = load_model(
        &config,
        files[name].clone(),
        &device,
        &dir.join(name).display().to_string(),
    )?;
    Ok(Policy::new(config, normalizer, model, device))
}

/// Restores a trainer exactly: weights, optimizer moments, step, RNG position, EMA.
pub fn load_trainer(dir: &Path, expected: Option<&PolicyConfig>) -> anyhow::Result<Trainer> {
    let (_, files) = read_verified(dir)?;
    let (config, normalizer) = parse_config(&files, dir)?;
    check_shapes(dir, &config, expected)?;
    let state: TrainerState = serde_json::from_slice(&files[STATE])
        .with_context(|| format!("{}: invalid {STATE}", dir.display()))?;
    let device = crate::device::current();
    let mut trainer = Trainer::new(config.clone(), normalizer)?;
    trainer.model = load_model(
        &config,
        files[MODEL].clone(),
        &device.clone().autodiff(),
        "checkpoint model",
    )?;
    trainer.optimizer = optimizer_for(&config)
        .from_bytes(burn::tensor::Bytes::from_bytes_vec(
            files[OPTIMIZER].clone(),
        ))
        .map_err(|e| anyhow::anyhow!("{}: invalid optimizer state ({e:?})", dir.display()))?;
    if trainer.ema.is_some() {
        let bytes = files.get(EMA).cloned().ok_or_else(|| {
            anyhow::anyhow!("{}: config has an EMA baseline but no {EMA}", dir.display())
        })?;
        trainer.ema = Some(load_model(&config, bytes, &device, "checkpoint EMA")?);
    }
    if trainer.ema_weights.is_some() {
        // A checkpoint from before the weights' EMA starts its average at the raw weights.
        trainer.ema_weights = Some(match files.get(EMA_WEIGHTS) {
            Some(bytes) => load_model(&config, bytes.clone(), &device, "checkpoint EMA weights")?,
            None => trainer.model.valid(),
        });
    }
    let mut rng = ChaCha8Rng::from_seed(state.rng_seed);
    rng.set_stream(state.rng_stream);
    rng.set_word_pos(state.rng_word_pos);
    trainer.rng = rng;
    trainer.step = state.step;
    trainer.ema_age = state.ema_age.unwrap_or(state.step);
    trainer.extra = state.extra;
    Ok(trainer)
}

/// Why a network of `config` cannot start from `base`'s weights and normalizer, or `None`
/// when it can: the shapes (backbone, dims, horizon, width, depth, heads, tasks), the task names,
/// the action anchors and the normalization mode must all be the same.
pub fn fine_tune_mismatch(base: &PolicyConfig, config: &PolicyConfig) -> Option<String> {
    if base.action_signature() != config.action_signature() {
        return Some(format!(
            "the base network is {}, the requested one {}",
            base.action_signature(),
            config.action_signature()
        ));
    }
    if base.tasks != config.tasks {
        return Some(format!(
            "the base knows the tasks {:?}, the requested policy {:?}",
            base.tasks, config.tasks
        ));
    }
    if base.action_anchors != config.action_anchors {
        return Some(format!(
            "the base learns actions relative to the anchors {:?}, the requested policy {:?}",
            base.action_anchors, config.action_anchors
        ));
    }
    if base.normalization != config.normalization {
        return Some(format!(
            "the base normalizes with {:?}, the requested policy with {:?}",
            base.normalization, config.normalization
        ));
    }
    None
}

/// A fresh trainer of `config` (its own objective, seed, learning-rate schedule and optimizer,
/// at step 0) whose weights start as `base`'s acting weights and which keeps `base`'s normalizer
/// (the weights are tied to it). The EMA copies (the weights' EMA and an EMA baseline) start at
/// the same weights, so the trainer's policy acts exactly as `base` before any step, and the
/// weights' EMA starts fully warmed ([`WARM_EMA_AGE`]): it averages from a trained policy, not
/// from an initialization to forget, so the first fine-tuning steps cannot pull it off the base
/// (measured: with the warm-up decay, 1,200 steps at lr 1e-4 took pick_trash from 86 % to 40 %). Shapes,
/// tasks, anchors and normalization mode must match ([`fine_tune_mismatch`]).
pub fn fine_tune_trainer(config: PolicyConfig, base: &Policy) -> anyhow::Result<Trainer> {
    if let Some(why) = fine_tune_mismatch(&base.config, &config) {
        bail!("cannot fine-tune from this base policy: {why}");
    }
    let bytes = model_bytes(&base.model)?;
    let mut trainer = Trainer::new(config, base.normalizer.clone())?;
    let config = trainer.config.clone();
    let device = trainer.device.clone();
    // The base's weights go into a network of its own shape; a separate potential trunk the
    // base lacks starts fresh (as the trainer initialized it).
    let mut base_shape = config.clone();
    base_shape.potential_coupling = base.config.potential_coupling;
    base_shape.potential_width = base.config.potential_width;
    let take_over = |fresh: VelocityField, device: &Device| -> anyhow::Result<VelocityField> {
        let loaded = load_model(&base_shape, bytes.clone(), device, "base policy")?;
        Ok(
            if base_shape.shape_signature() == config.shape_signature() {
                VelocityField {
                    potential_readout: fresh.potential_readout,
                    potential_trains_trunk: fresh.potential_trains_trunk,
                    ..loaded
                }
            } else {
                fresh.with_actions_of(loaded)
            },
        )
    };
    trainer.model = take_over(trainer.model.clone(), &device.clone().autodiff())?;
    let plain = take_over(trainer.model.valid(), &device)?;
    if trainer.ema.is_some() {
        trainer.ema = Some(plain.clone());
    }
    if trainer.ema_weights.is_some() {
        trainer.ema_weights = Some(plain);
    }
    trainer.ema_age = WARM_EMA_AGE;
    Ok(trainer)
}

/// The EMA age of a fine-tune's start: past the warm-up of `trainer::ema_decay_at` for any
/// decay up to 0.9999, so the average decays at `ema_decay` from its first step.
pub const WARM_EMA_AGE: u64 = 100_000;

/// Caps on a policy that arrives over the network ([`validate_for_inference`]): far above
/// the suite's (obs 40, actions 7, H 16, width 256, depth 3, 5 tasks), far below what would
/// exhaust an actor's memory or time.
pub const MAX_INTERFACE_DIM: usize = 4096;
pub const MAX_TASKS: usize = 1024;
pub const MAX_TASK_NAME: usize = 256;
pub const MAX_HORIZON: usize = 1024;
pub const MAX_D_MODEL: usize = 8192;
pub const MAX_DEPTH: usize = 64;
pub const MAX_HEADS: usize = 256;
pub const MAX_MLP_RATIO: usize = 16;
pub const MAX_NFE: usize = 1024;
/// Largest `depth * mlp_ratio * d_model^2` (about the trunk's parameter count).
pub const MAX_TRUNK_PARAMS: u128 = 1 << 31;

/// Everything a received policy's config and normalizer must satisfy before any use: the
/// config's own rules, the size caps above, and a normalizer of the config's dimensions with
/// finite statistics (a wrong length would otherwise panic while normalizing). The error names
/// the field and the bound.
pub fn validate_for_inference(
    config: &PolicyConfig,
    normalizer: &Normalizer,
) -> anyhow::Result<()> {
    config.validate()?;
    let caps = [
        ("obs_dim", config.obs_dim, MAX_INTERFACE_DIM),
        ("action_dim", config.action_dim, MAX_INTERFACE_DIM),
        ("tasks", config.tasks.len(), MAX_TASKS),
        ("horizon", config.horizon, MAX_HORIZON),
        ("d_model", config.d_model, MAX_D_MODEL),
        ("potential_width", config.potential_width, MAX_D_MODEL),
        ("depth", config.depth, MAX_DEPTH),
        ("heads", config.heads, MAX_HEADS),
        ("mlp_ratio", config.mlp_ratio, MAX_MLP_RATIO),
        ("nfe", config.nfe, MAX_NFE),
        ("baseline_nfe", config.baseline_nfe, MAX_NFE),
    ];
    for (name, value, max) in caps {
        anyhow::ensure!(
            value <= max,
            "policy config: `{name}` is {value}, at most {max} is accepted"
        );
    }
    if let Some(t) = config.tasks.iter().find(|t| t.len() > MAX_TASK_NAME) {
        bail!(
            "policy config: a task name is {} bytes, at most {MAX_TASK_NAME}",
            t.len()
        );
    }
    let trunk =
        config.depth as u128 * config.mlp_ratio.max(1) as u128 * (config.d_model as u128).pow(2);
    anyhow::ensure!(
        trunk <= MAX_TRUNK_PARAMS,
        "policy config: depth {} x mlp_ratio {} x d_model {}^2 = {trunk} trunk parameters, at most \
         {MAX_TRUNK_PARAMS}",
        config.depth,
        config.mlp_ratio,
        config.d_model
    );
    for (what, stats, dim) in [
        ("obs", &normalizer.obs, config.obs_dim),
        ("action", &normalizer.action, config.action_dim),
    ] {
        for (field, v) in [
            ("mean", &stats.mean),
            ("std", &stats.std),
            ("q01", &stats.q01),
            ("q99", &stats.q99),
        ] {
            anyhow::ensure!(
                v.len() == dim,
                "normalizer {what}.{field} has {} values, the config's {what} dimension is {dim}",
                v.len()
            );
            anyhow::ensure!(
                v.iter().all(|x| x.is_finite()),
                "normalizer {what}.{field} holds non-finite values"
            );
        }
    }
    anyhow::ensure!(
        normalizer.range_floor.is_finite() && normalizer.range_floor > 0.0,
        "normalizer range_floor is {}; it must be finite and > 0",
        normalizer.range_floor
    );
    anyhow::ensure!(
        normalizer.obs_clip.is_finite() && normalizer.obs_clip >= 0.0,
        "normalizer obs_clip is {}; it must be finite and >= 0",
        normalizer.obs_clip
    );
    Ok(())
}

/// The weights an actor receives: config, normalizer and model in one self-describing blob.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WeightsBlob {
    pub config_json: String,
    pub normalizer_json: String,
    pub model: Vec<u8>,
    /// sha256 over config, normalizer and model (the checkpoint's content hash).
    pub content_hash: String,
}

impl WeightsBlob {
    pub fn from_policy(policy: &Policy) -> anyhow::Result<Self> {
        let config_json = serde_json::to_string_pretty(&policy.config)?;
        let normalizer_json = serde_json::to_string_pretty(&policy.normalizer)?;
        let model = model_bytes(&policy.model)?;
        let mut blob = Self {
            config_json,
            normalizer_json,
            model,
            content_hash: String::new(),
        };
        blob.content_hash = blob.computed_hash();
        Ok(blob)
    }

    /// The content hash of the blob's config, normalizer and model as they are now.
    pub(crate) fn computed_hash(&self) -> String {
        sha256_hex(&[
            self.config_json.as_bytes(),
            self.normalizer_json.as_bytes(),
            &self.model,
        ])
    }

    /// Decodes and validates: the hash matches, the shapes fit, every weight is finite.
    pub fn into_policy(self, expected: Option<&PolicyConfig>) -> anyhow::Result<Policy> {
        let hash = self.computed_hash();
        anyhow::ensure!(
            hash == self.content_hash,
            "weights checksum mismatch: got {hash}, blob says {}",
            self.content_hash
        );
        let config = PolicyConfig::from_json(self.config_json.as_bytes())
            .context("weights blob: invalid config")?;
        let normalizer: Normalizer = serde_json::from_str(&self.normalizer_json)
            .context("weights blob: invalid normalizer")?;
        check_shapes(Path::new("<weights blob>"), &config, expected)?;
        validate_for_inference(&config, &normalizer).context("weights blob")?;
        let device = crate::device::current();
        let model = load_model(&config, self.model, &device, "weights blob")?;
        anyhow::ensure!(all_finite(&model), "weights blob holds non-finite values");
        Ok(Policy::new(config, normalizer, model, device))
    }
}
