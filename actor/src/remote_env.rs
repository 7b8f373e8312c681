//! An environment served by another program over Zenoh: an outside simulator or a robot driver
//! answers `spec`, `reset` and `step` queries in JSON (docs/env-bridge.md), in any language.

use foresight_common::env::{EnvSpec, Environment, Observation, StepResult};
use foresight_common::episode::StageEvent;
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// The bridge protocol's version; a reply with another version is refused.
pub const BRIDGE_SCHEMA_VERSION: u32 = 1;

#[derive(Debug, Serialize, Deserialize)]
struct Reply {
    schema_version: u32,
    #[serde(default)]
    error: Option<String>,
    #[serde(default)]
    tasks: Option<Vec<String>>,
    #[serde(default)]
    spec: Option<EnvSpec>,
    #[serde(default)]
    observation: Option<Observation>,
    #[serde(default)]
    events: Option<Vec<StageEvent>>,
    #[serde(default)]
    done: Option<bool>,
}

/// A remote environment named `name` in namespace `ns`.
pub struct RemoteEnv {
    session: zenoh::Session,
    prefix: String,
    timeout: Duration,
    action_dim: Option<usize>,
}

impl RemoteEnv {
    pub fn new(session: zenoh::Session, ns: &str, name: &str, timeout: Duration) -> Self {
        Self {
            session,
            prefix: format!("{ns}/env/{name}"),
            timeout,
            action_dim: None,
        }
    }

    fn call(&self, op: &str, body: serde_json::Value) -> anyhow::Result<Reply> {
        use zenoh::Wait;
        let key = format!("{}/{op}", self.prefix);
        let mut req = body;
        req["schema_version"] = BRIDGE_SCHEMA_VERSION.into();
        // Every queryable on the key answers (no consolidation): exactly one environment
        // server may serve it, so a second (rogue or misconfigured) one is an error instead of
        // a race for the first reply.
        // A server that has just started may not be routed to yet: a query that no queryable
        // matched ends at once with no reply, and is asked again until the timeout (one that a
        // server received and did not answer in time is not).
        let start = std::time::Instant::now();
        let all = loop {
            let replies = self
                .session
                .get(&key)
                .payload(serde_json::to_vec(&req)?)
                .target(zenoh::query::QueryTarget::All)
                .consolidation(zenoh::query::ConsolidationMode::None)
                .timeout(self.timeout)
                .wait()
                .map_err(|e| anyhow::anyhow!("remote env: query {key} failed: {e}"))?;
            let mut all = Vec::new();
            while let Ok(r) = replies.recv() {
                all.push(r);
            }
            if !all.is_empty() || start.elapsed() + Duration::from_millis(50) >= self.timeout {
                break all;
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut all = all;
        anyhow::ensure!(
            all.len() <= 1,
            "remote env: {} servers answered on {key}; exactly one environment server may serve \
             it (another process serves the same key: stop it, or restrict the key with zenoh \
             access control, docs/security.md)",
            all.len()
        );
        let reply = all.pop().ok_or_else(|| {
            anyhow::anyhow!(
                "remote env: no answer on {key} within {:?}; is the environment server running?",
                self.timeout
            )
        })?;
        let sample = reply.result().map_err(|e| {
            anyhow::anyhow!(
                "remote env: {key} answered with an error: {:?}",
                e.payload().to_bytes()
            )
        })?;
        let bytes = sample.payload().to_bytes();
        let r: Reply = serde_json::from_slice(&bytes).map_err(|e| {
            anyhow::anyhow!(
                "remote env: {key} replied with malformed JSON ({e}); see docs/env-bridge.md"
            )
        })?;
        anyhow::ensure!(
            r.schema_version == BRIDGE_SCHEMA_VERSION,
            "remote env: {key} speaks bridge schema {}, this actor speaks {BRIDGE_SCHEMA_VERSION}",
            r.schema_version
        );
        if let Some(e) = &r.error {
            anyhow::bail!("remote env: {key}: {e}");
        }
        Ok(r)
    }
}

impl Environment for RemoteEnv {
    fn tasks(&self) -> Vec<String> {
        self.call("tasks", serde_json::json!({}))
            .ok()
            .and_then(|r| r.tasks)
            .unwrap_or_default()
    }

    fn spec(&self, task: &str) -> anyhow::Result<EnvSpec> {
        self.call("spec", serde_json::json!({ "task": task }))?
            .spec
            .ok_or_else(|| anyhow::anyhow!("remote env: the spec reply has no `spec`"))
    }

    fn reset(&mut self, task: &str, seed: u64) -> anyhow::Result<Observation> {
        self.action_dim = Some(self.spec(task)?.action_dim);
        self.call("reset", serde_json::json!({ "task": task, "seed": seed }))?
            .observation
            .ok_or_else(|| anyhow::anyhow!("remote env: the reset reply has no `observation`"))
    }

    fn step(&mut self, action: &[f32]) -> anyhow::Result<StepResult> {
        if let Some(d) = self.action_dim {
            anyhow::ensure!(
                action.len() == d,
                "remote env: action has {} values, the environment takes {d}",
                action.len()
            );
        }
        anyhow::ensure!(
            action.iter().all(|a| a.is_finite()),
            "remote env: refusing to send a non-finite action"
        );
        let r = self.call("step", serde_json::json!({ "action": action }))?;
        Ok(StepResult {
            observation: r.observation.ok_or_else(|| {
                anyhow::anyhow!("remote env: the step reply has no `observation`")
            })?,
            events: r.events.unwrap_or_default(),
            done: r.done.unwrap_or(false),
        })
    }
}
