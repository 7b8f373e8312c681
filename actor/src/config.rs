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
    /// Where the actor decides: `cpu` (default), `cuda[:N]`, `wgpu[:N|:cpu]`
    /// (policy/src/device.rs); `--device` and `FORESIGHT_DEVICE` win over it.
    pub device: Option<foresight_policy::device::DeviceChoice>,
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
    /// A pool of per-actor certificates (`foresight certs init DIR --actor-slots N`, with
    /// `ca.pem`) shared by replicas without fixed ids: the actor claims a slot, which sets its
    /// id and its TLS pair, and keeps it across restarts (`actor/src/slot.rs`). Excludes
    /// `instance` and `zenoh.tls.cert`/`key`.
    pub certificate_pool: Option<PathBuf>,
    pub zenoh: ZenohConfig,
    pub metrics: MetricsConfig,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig {
            instance: String::new(),
            env: "sim".into(),
            device: None,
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
            certificate_pool: None,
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
        if self.certificate_pool.is_some()
            && (!self.instance.is_empty()
                || self.zenoh.tls.cert.is_some()
                || self.zenoh.tls.key.is_some())
        {
            return Err(
                "certificate_pool sets the actor id and its TLS pair from the slot it claims; \
                 unset instance and zenoh.tls.cert/key, or drop certificate_pool"
                    .into(),
            );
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

    /// With a certificate pool, the pair is the claimed slot's: checked here is the pool's
    /// `ca.pem` (the CA, unless `zenoh.tls.ca` names one), standing in for the pair.
    fn zenoh_as_used(&self, mut zenoh: ZenohConfig) -> ZenohConfig {
        if let Some(pool) = &self.certificate_pool {
            let ca = zenoh
                .tls
                .ca
                .get_or_insert_with(|| pool.join("ca.pem"))
                .clone();
            zenoh.tls.cert.get_or_insert_with(|| ca.clone());
            zenoh.tls.key.get_or_insert(ca);
        }
        zenoh
    }
}

impl ActorConfig {
    /// The remote environment's name, when `env` is `remote:<name>`.
    pub fn remote_name(&self) -> Option<&str> {
        self.env.strip_prefix("remote:").filter(|n| !n.is_empty())
    }

    /// Claims a slot of `certificate_pool` (if set) and takes its id and TLS pair; the
    /// returned claim heart-beats until dropped. Waits while every slot is held.
    pub fn claim_certificate_slot(
        &mut self,
        stop: &std::sync::atomic::AtomicBool,
    ) -> anyhow::Result<Option<crate::slot::SlotClaim>> {
        let Some(pool) = self.certificate_pool.clone() else {
            return Ok(None);
        };
        let remembered = self.spool_dir.with_extension("slot");
        // The holder: this host (a container's own host name) and this spool, so that two
        // actors on one host are told apart and a restart is recognised as the same holder.
        let holder = format!("{}:{}", self.actor_id(), self.spool_dir.display());
        let claim = crate::slot::claim_waiting(&pool, &remembered, &holder, stop)?;
        tracing::info!(
            "certificate slot `{}` of {} claimed (remembered in {})",
            claim.id,
            pool.display(),
            remembered.display()
        );
        self.instance = claim.id.clone();
        self.zenoh.tls.cert = Some(claim.cert.clone());
        self.zenoh.tls.key = Some(claim.key.clone());
        if self.zenoh.tls.ca.is_none() {
            self.zenoh.tls.ca = Some(pool.join("ca.pem"));
        }
        Ok(Some(claim))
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
