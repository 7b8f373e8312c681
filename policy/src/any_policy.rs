//! The three systems of the paper's separate-critic comparison behind one interface:
//! ForesightFlow (`Policy`), IDQL and FQL. [`ChunkPolicy`] is what an actor or an evaluation
//! needs (the interface config and a best-of-K decision), [`AnyPolicy`] holds any of them, and a
//! method checkpoint stores IDQL / FQL beside the flow checkpoint they build on.
//!
//! Method checkpoint layout (a directory, replaced atomically):
//! - `method.json`: the method, its config, and the sha256 of every file below;
//! - `policy/`: an ordinary policy checkpoint of the BC flow (IDQL's sampler, FQL's teacher);
//! - `critic.bpk`: IDQL's IQL critic (twin Q and V) or FQL's twin Q;
//! - `student.bpk`: FQL's one-step student.
//!
//! A directory without `method.json` is a flow checkpoint: ForesightFlow, or the flow of any
//! other objective its config names (BC, filtered BC, ...).

use crate::checkpoint::{load_config, load_policy, save_checkpoint};
use crate::config::PolicyConfig;
use crate::critic::TwinQ;
use crate::fql::{FqlConfig, FqlPolicy};
use crate::idql::{IdqlConfig, IdqlPolicy, IqlCritic};
use crate::methods::Method;
use crate::model::VelocityField;
use crate::sampler::{Decision, Policy};
use crate::trainer::Trainer;
use anyhow::{Context as _, bail};
use burn::module::Module;
use burn::store::ModuleRecord;
use foresight_common::durable::{sync_dir, write_atomic};
use rand::Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;

/// What acting needs from a policy: its interface and a best-of-K decision.
pub trait ChunkPolicy {
    fn config(&self) -> &PolicyConfig;
    /// The method that trained it: a flow's objective, or IDQL / FQL.
    fn method(&self) -> Method;
    /// One decision over `k` candidates (k >= 1); the chunk is in environment units.
    fn decide_chunk<R: Rng>(
        &self,
        obs: &[f32],
        task: usize,
        k: usize,
        rng: &mut R,
    ) -> anyhow::Result<Decision>;
}

impl ChunkPolicy for Policy {
    fn config(&self) -> &PolicyConfig {
        &self.config
    }
    fn method(&self) -> Method {
        self.config.objective
    }
    fn decide_chunk<R: Rng>(
        &self,
        obs: &[f32],
        task: usize,
        k: usize,
        rng: &mut R,
    ) -> anyhow::Result<Decision> {
        self.decide(obs, task, k, rng)
    }
}

impl ChunkPolicy for IdqlPolicy {
    fn config(&self) -> &PolicyConfig {
        &self.flow.config
    }
    fn method(&self) -> Method {
        Method::Idql
    }
    fn decide_chunk<R: Rng>(
        &self,
        obs: &[f32],
        task: usize,
        k: usize,
        rng: &mut R,
    ) -> anyhow::Result<Decision> {
        self.decide(obs, task, k, rng)
    }
}

impl ChunkPolicy for FqlPolicy {
    fn config(&self) -> &PolicyConfig {
        &self.config
    }
    fn method(&self) -> Method {
        Method::Fql
    }
    fn decide_chunk<R: Rng>(
        &self,
        obs: &[f32],
        task: usize,
        k: usize,
        rng: &mut R,
    ) -> anyhow::Result<Decision> {
        self.decide(obs, task, k, rng)
    }
}

/// Parameter counts in the paper's Table 4 sense.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ParamCounts {
    /// The acting network without any value-related part.
    pub policy: usize,
    /// Value-related parameters ("critic params"): FF's potential head; IDQL's twin Q + V;
    /// FQL's twin Q.
    pub critic: usize,
    /// Parameters needed only while training: target-Q copies, FQL's frozen teacher.
    pub training_only: usize,
}

impl ParamCounts {
    /// What is deployed: policy + critic.
    pub fn deployed(&self) -> usize {
        self.policy + self.critic
    }
}

/// Any of the three policies.
// One value per evaluation or actor; boxing would only add indirection to every match.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum AnyPolicy {
    ForesightFlow(Policy),
    Idql(IdqlPolicy),
    Fql(FqlPolicy),
}

impl AnyPolicy {
    pub fn parameter_counts(&self) -> ParamCounts {
        let flow = |m: &VelocityField| m.num_params() - m.potential_params();
        match self {
            AnyPolicy::ForesightFlow(p) => ParamCounts {
                policy: flow(&p.model),
                critic: p.model.potential_params(),
                training_only: 0,
            },
            // The BC flow never trains its potential head; it is not counted.
            AnyPolicy::Idql(p) => ParamCounts {
                policy: flow(&p.flow.model),
                critic: p.critic.num_params(),
                training_only: p.critic.q.num_params(),
            },
            AnyPolicy::Fql(p) => ParamCounts {
                policy: flow(&p.student),
                critic: p.q.num_params(),
                training_only: p.student.num_params() + p.q.num_params(),
            },
        }
    }
}

impl AnyPolicy {
    /// Sets the acting flow's noise scale (the sampling temperature) after loading, as
    /// `eval --noise-scale` and `dataset rollouts --noise-scale` do; a scale the config refuses
    /// (negative, non-finite) is an error and leaves the policy as it was.
    pub fn set_noise_scale(&mut self, scale: f64) -> anyhow::Result<()> {
        let config = match self {
            AnyPolicy::ForesightFlow(p) => &mut p.config,
            AnyPolicy::Idql(p) => &mut p.flow.config,
            AnyPolicy::Fql(p) => &mut p.config,
        };
        config.clone().with_noise_scale(scale).validate()?;
        config.noise_scale = scale;
        Ok(())
    }

    /// The ForesightFlow policy, for the analyses that read its potential.
    pub fn as_foresight(&self) -> Option<&Policy> {
        match self {
            AnyPolicy::ForesightFlow(p) => Some(p),
            _ => None,
        }
    }
}

/// Decision latency of one policy at one K.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatencyStats {
    pub k: usize,
    pub median_ms: f64,
    pub p90_ms: f64,
    pub samples: usize,
}

/// Decision latency of several policies measured side by side (the Table 4 protocol): in every
/// round each policy decides once at each K in turn, so machine noise hits all of them alike;
/// the first `warmup` rounds are not counted. Returns, per policy, one entry per K.
pub fn latency_side_by_side<R: Rng>(
    policies: &[&AnyPolicy],
    obs: &[f32],
    task: usize,
    ks: &[usize],
    warmup: usize,
    rounds: usize,
    rng: &mut R,
) -> anyhow::Result<Vec<Vec<LatencyStats>>> {
    anyhow::ensure!(rounds > 0, "latency needs at least one counted round");
    let mut samples = vec![vec![Vec::with_capacity(rounds); ks.len()]; policies.len()];
    for round in 0..warmup + rounds {
        for (p, policy) in policies.iter().enumerate() {
            for (j, &k) in ks.iter().enumerate() {
                let start = std::time::Instant::now();
                policy.decide_chunk(obs, task, k, rng)?;
                if round >= warmup {
                    samples[p][j].push(start.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
    }
    Ok(samples
        .into_iter()
        .map(|per_k| {
            per_k
                .into_iter()
                .zip(ks)
                .map(|(mut v, &k)| {
                    v.sort_by(f64::total_cmp);
                    LatencyStats {
                        k,
                        median_ms: v[v.len() / 2],
                        p90_ms: v[(v.len() * 9 / 10).min(v.len() - 1)],
                        samples: v.len(),
                    }
                })
                .collect()
        })
        .collect())
}

impl ChunkPolicy for AnyPolicy {
    fn config(&self) -> &PolicyConfig {
        match self {
            AnyPolicy::ForesightFlow(p) => ChunkPolicy::config(p),
            AnyPolicy::Idql(p) => ChunkPolicy::config(p),
            AnyPolicy::Fql(p) => ChunkPolicy::config(p),
        }
    }
    fn method(&self) -> Method {
        match self {
            AnyPolicy::ForesightFlow(p) => p.method(),
            AnyPolicy::Idql(p) => p.method(),
            AnyPolicy::Fql(p) => p.method(),
        }
    }
    fn decide_chunk<R: Rng>(
        &self,
        obs: &[f32],
        task: usize,
        k: usize,
        rng: &mut R,
    ) -> anyhow::Result<Decision> {
        match self {
            AnyPolicy::ForesightFlow(p) => p.decide_chunk(obs, task, k, rng),
            AnyPolicy::Idql(p) => p.decide_chunk(obs, task, k, rng),
            AnyPolicy::Fql(p) => p.decide_chunk(obs, task, k, rng),
        }
    }
}

const METHOD_FILE: &str = "method.json";
const POLICY_DIR: &str = "policy";
const CRITIC: &str = "critic.bpk";
const STUDENT: &str = "student.bpk";

#[derive(Debug, Clone, Serialize, Deserialize)]
struct MethodFile {
    method: Method,
    idql: Option<IdqlConfig>,
    fql: Option<FqlConfig>,
    /// sha256 of the weight files.
    files: Vec<(String, String)>,
}

/// Reads `method.json`; an IDQL config from before the advantage-weighted actor gets the new
/// keys' defaults.
fn read_method_file(path: &Path) -> anyhow::Result<MethodFile> {
    let mut value: serde_json::Value = serde_json::from_slice(&std::fs::read(path)?)
        .with_context(|| format!("corrupt {}", path.display()))?;
    if let Some(idql) = value.get_mut("idql").filter(|v| v.is_object()) {
        let defaults = serde_json::to_value(IdqlConfig::new(crate::critic::CriticConfig::new()))?;
        crate::config::fill_missing(idql, defaults);
    }
    serde_json::from_value(value).with_context(|| format!("corrupt {}", path.display()))
}

fn sha256_hex(bytes: &[u8]) -> String {
    format!("{:x}", Sha256::digest(bytes))
}

fn module_bytes<M: Module>(module: &M) -> anyhow::Result<Vec<u8>> {
    Ok(module
        .valid()
        .into_record()
        .into_bytes()
        .map_err(|e| anyhow::anyhow!("serializing weights: {e:?}"))?
        .to_vec())
}

fn load_module<M: Module>(fresh: M, bytes: Vec<u8>, what: &str) -> anyhow::Result<M> {
    let record = ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
        .map_err(|e| anyhow::anyhow!("{what}: not a valid weights record ({e:?})"))?;
    fresh
        .try_load_record(record)
        .map_err(|e| anyhow::anyhow!("{what}: weights do not fit the network ({e:?})"))
}

/// Writes the method checkpoint into a fresh sibling directory, then swaps it into `dir`.
fn write_method_dir(
    dir: &Path,
    flow: &Trainer,
    file: MethodFile,
    blobs: Vec<(&str, Vec<u8>)>,
) -> anyhow::Result<()> {
    let parent = dir.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = dir
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("checkpoint");
    let tmp = parent.join(format!(".{name}.method-tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp)?;
    save_checkpoint(flow, &tmp.join(POLICY_DIR))?;
    let mut file = file;
    for (n, bytes) in &blobs {
        write_atomic(&tmp.join(n), bytes)?;
        file.files.push((n.to_string(), sha256_hex(bytes)));
    }
    write_atomic(&tmp.join(METHOD_FILE), &serde_json::to_vec_pretty(&file)?)?;
    // the new directory's entries are durable before it replaces the old one
    sync_dir(&tmp).with_context(|| format!("syncing {}", tmp.display()))?;
    let prev = parent.join(format!("{name}.prev"));
    if dir.exists() {
        let _ = std::fs::remove_dir_all(&prev);
        std::fs::rename(dir, &prev).with_context(|| format!("moving {} aside", dir.display()))?;
    }
    std::fs::rename(&tmp, dir).with_context(|| format!("moving into {}", dir.display()))?;
    sync_dir(parent).with_context(|| format!("syncing {}", parent.display()))?;
    let _ = std::fs::remove_dir_all(&prev);
    sync_dir(parent).with_context(|| format!("syncing {}", parent.display()))?;
    Ok(())
}

/// Saves an IDQL policy: `flow` is the BC flow's trainer, `critic` the trained IQL critic.
pub fn save_idql(
    dir: &Path,
    flow: &Trainer,
    critic: &IqlCritic,
    config: &IdqlConfig,
) -> anyhow::Result<()> {
    write_method_dir(
        dir,
        flow,
        MethodFile {
            method: Method::Idql,
            idql: Some(config.clone()),
            fql: None,
            files: vec![],
        },
        vec![(CRITIC, module_bytes(critic)?)],
    )
}

/// Saves an FQL policy: `teacher` is the BC teacher's trainer.
pub fn save_fql(
    dir: &Path,
    teacher: &Trainer,
    student: &VelocityField,
    q: &TwinQ,
    config: &FqlConfig,
) -> anyhow::Result<()> {
    write_method_dir(
        dir,
        teacher,
        MethodFile {
            method: Method::Fql,
            idql: None,
            fql: Some(config.clone()),
            files: vec![],
        },
        vec![
            (CRITIC, module_bytes(q)?),
            (STUDENT, module_bytes(student)?),
        ],
    )
}

/// Which method a checkpoint directory holds: IDQL or FQL by its `method.json`, else the
/// flow's objective.
pub fn checkpoint_method(dir: &Path) -> anyhow::Result<Method> {
    let path = dir.join(METHOD_FILE);
    if !path.exists() {
        return Ok(load_config(dir)?.objective);
    }
    let file = read_method_file(&path)?;
    Ok(file.method)
}

/// Loads any checkpoint: a method checkpoint (IDQL, FQL) or a ForesightFlow one.
pub fn load_any_policy(dir: &Path) -> anyhow::Result<AnyPolicy> {
    let path = dir.join(METHOD_FILE);
    if !path.exists() {
        return Ok(AnyPolicy::ForesightFlow(load_policy(dir, None)?));
    }
    let file = read_method_file(&path)?;
    let read = |name: &str| -> anyhow::Result<Vec<u8>> {
        let p = dir.join(name);
        let bytes = std::fs::read(&p).with_context(|| format!("{} is missing", p.display()))?;
        let want = file
            .files
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, h)| h.as_str())
            .with_context(|| format!("{METHOD_FILE} lists no {name}"))?;
        if sha256_hex(&bytes) != want {
            bail!(
                "corrupt checkpoint: {} does not match its sha256 in {METHOD_FILE}",
                p.display()
            );
        }
        Ok(bytes)
    };
    let flow = load_policy(&dir.join(POLICY_DIR), None)?;
    let device = flow.device.clone();
    match file.method {
        Method::Idql => {
            let config = file
                .idql
                .clone()
                .with_context(|| format!("{}: no idql config", path.display()))?;
            let fresh = IqlCritic::new(&flow.config, &config.critic, &device);
            let critic = load_module(fresh, read(CRITIC)?, "IDQL critic")?;
            Ok(AnyPolicy::Idql(IdqlPolicy::new(flow, critic, config)))
        }
        Method::Fql => {
            let config = file
                .fql
                .clone()
                .with_context(|| format!("{}: no fql config", path.display()))?;
            let q = load_module(
                TwinQ::new(&flow.config, &config.critic, &device),
                read(CRITIC)?,
                "FQL critic",
            )?;
            let student = load_module(
                VelocityField::new(&flow.config, &device),
                read(STUDENT)?,
                "FQL student",
            )?;
            Ok(AnyPolicy::Fql(FqlPolicy {
                config: flow.config.clone(),
                fql: config,
                normalizer: flow.normalizer.clone(),
                student,
                q,
                device,
            }))
        }
        other => bail!(
            "{}: method checkpoints hold IDQL or FQL, not {other}",
            path.display()
        ),
    }
}
