//! `foresight actor` configuration (TOML, `FORESIGHT_ACTOR__*`, flags; see common::config).

use foresight_common::config::{MetricsConfig, ServiceConfig, ZenohConfig};
use foresight_common::protocol::validate_key_chunk;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorConfig {
    /// Actor id, part of its keys and episode ids; empty means the host name (one id per
    /// container when scaled with compose).
    pub instance: String,
    /// The environment: `sim` (the embedded simulator) or `remote:<name>`, an outside simulator
    /// or robot driver serving `<namespace>/env/<name>/*` (docs/env-bridge.md).
    pub env: String,
    /// Seconds a remote environment may take to answer one query.
    pub remote_timeout_s: f64,
    /// Tasks to roll out, in turn; empty means every task of the environment.
    pub tasks: Vec<String>,
    /// The policy's task list, in the learner's order, when the policy holds tasks this
    /// environment does not serve (one gymnasium adapter per task of a multi-task policy);
    /// empty means the environment's own tasks. Part of the interface weights are checked
    /// against, so it must equal the learner's list.
    pub policy_tasks: Vec<String>,
    /// Best-of-K candidates per decision.
    pub k: usize,
    /// Steps of each chosen chunk executed before the next decision (receding horizon).
    pub execute_steps: usize,
    /// Where finished episodes wait for the learner's ack.
    pub spool_dir: PathBuf,
    /// Stop after this many episodes (0: run until stopped).
    pub max_episodes: u64,
    /// Seconds to wait for the first weights before giving up (0: forever).
    pub weights_timeout_s: f64,
    /// Period of the status message, in seconds.
    pub status_period_s: f64,
    /// The learner's public key file (`foresight keys init DIR` makes `DIR/learner.pub`):
    /// weights and acks not signed by it are refused. Required to run.
    pub learner_public_key: Option<PathBuf>,
    /// Byte quota of the spool: at it, the actor pauses rollouts until acks drain it.
    pub spool_max_bytes: u64,
    /// Resend window: bytes of spooled episodes published per second at most.
    pub resend_bytes_per_s: u64,
    pub zenoh: ZenohConfig,
    pub metrics: MetricsConfig,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig {
            instance: String::new(),
            env: "sim".into(),
            remote_timeout_s: 10.0,
            tasks: Vec::new(),
            policy_tasks: Vec::new(),
            k: 5,
            execute_steps: crate::rollout::DEFAULT_EXECUTE_STEPS,
            spool_dir: PathBuf::from("runs/actor/spool"),
            max_episodes: 0,
            weights_timeout_s: 0.0,
            status_period_s: 2.0,
            learner_public_key: None,
            spool_max_bytes: crate::spool::DEFAULT_SPOOL_MAX_BYTES,
            resend_bytes_per_s: crate::spool::DEFAULT_RESEND_BYTES_PER_S,
            zenoh: ZenohConfig::default(),
            metrics: MetricsConfig::on_port(9103),
        }
    }
}

impl ServiceConfig for ActorConfig {
    const SERVICE: &'static str = "actor";

    fn validate(&self) -> Result<(), String> {
        if !self.instance.is_empty() {
            validate_key_chunk("instance", &self.instance)?;
        }
        if self.env != "sim" && self.remote_name().is_none() {
            return Err(format!(
                "env is `{}`; use `sim` or `remote:<name>`",
                self.env
            ));
        }
        if self.k == 0 {
            return Err("k is 0; best-of-K needs k >= 1 (the paper uses 5)".into());
        }
        if self.execute_steps == 0 {
            return Err("execute_steps is 0; execute at least 1 step of each chunk".into());
        }
        if self.spool_max_bytes == 0 || self.resend_bytes_per_s == 0 {
            return Err(
                "spool_max_bytes and resend_bytes_per_s must be >= 1 (defaults 1 GiB, 16 MiB)"
                    .into(),
            );
        }
        if !self.status_period_s.is_finite() || self.status_period_s <= 0.0 {
            return Err(format!(
                "status_period_s is {}; it must be > 0",
                self.status_period_s
            ));
        }
        Ok(())
    }
}

impl ActorConfig {
    /// The remote environment's name, when `env` is `remote:<name>`.
    pub fn remote_name(&self) -> Option<&str> {
        self.env.strip_prefix("remote:").filter(|n| !n.is_empty())
    }

    /// The actor id: `instance`, or the host name with characters keys can't hold replaced.
    pub fn actor_id(&self) -> String {
        if !self.instance.is_empty() {
            return self.instance.clone();
        }
        let host = std::fs::read_to_string("/etc/hostname")
            .ok()
            .map(|h| h.trim().to_string())
            .filter(|h| !h.is_empty())
            .unwrap_or_else(|| format!("actor-{}", std::process::id()));
        host.chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '-'
                }
            })
            .collect()
    }
}
