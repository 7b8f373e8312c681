//! Decoding weights messages into a [`Policy`]: the payload is a bincode [`WeightsBlob`] whose
//! own content hash and finiteness are checked before the actor may use it.
//!
//! The architecture travels inside the blob (its config), so actors run whatever network the
//! learner trains; what must agree is the environment interface, which the model-config hash
//! covers: observation and action dimensions, the task list and the action anchors.

use crate::weights::WeightsDecoder;
use foresight_common::protocol::{WeightsMsg, hex, sha256};
use foresight_policy::{Policy, PolicyConfig, WeightsBlob};

/// What an actor's environment fixes about a policy.
#[derive(Debug, Clone, PartialEq)]
pub struct Interface {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub tasks: Vec<String>,
    /// `EnvSpec::action_anchors`: which action dimensions are chunk-relative targets.
    pub action_anchors: Vec<[usize; 2]>,
}

impl Interface {
    pub fn of(config: &PolicyConfig) -> Self {
        Self {
            obs_dim: config.obs_dim,
            action_dim: config.action_dim,
            tasks: config.tasks.clone(),
            action_anchors: config.action_anchors.clone(),
        }
    }

    /// The model-config hash of weights messages.
    pub fn hash(&self) -> String {
        let mut text = format!(
            "obs_dim={} action_dim={} tasks={}",
            self.obs_dim,
            self.action_dim,
            self.tasks.join(",")
        );
        // Unanchored interfaces keep the hash they always had.
        if !self.action_anchors.is_empty() {
            text.push_str(&format!(" action_anchors={:?}", self.action_anchors));
        }
        hex(&sha256(text.as_bytes()))
    }
}

/// Encodes a policy as a weights payload.
pub fn encode_payload(policy: &Policy) -> anyhow::Result<Vec<u8>> {
    let blob = WeightsBlob::from_policy(policy)?;
    Ok(bincode::serde::encode_to_vec(
        &blob,
        bincode::config::standard(),
    )?)
}

/// Decodes and validates a payload (hash, shapes, finiteness) for `interface`.
pub fn decode_payload(bytes: &[u8], interface: &Interface) -> anyhow::Result<Policy> {
    let (blob, _): (WeightsBlob, usize) =
        bincode::serde::decode_from_slice(bytes, bincode::config::standard())
            .map_err(|e| anyhow::anyhow!("weights payload is not a WeightsBlob: {e}"))?;
    let policy = blob.into_policy(None)?;
    let got = Interface::of(&policy.config);
    anyhow::ensure!(
        got == *interface,
        "weights are for {got:?}, this actor's environment is {interface:?}"
    );
    Ok(policy)
}

/// The actor's decoder.
pub struct PolicyDecoder {
    pub interface: Interface,
}

impl WeightsDecoder for PolicyDecoder {
    type Model = Policy;

    fn model_config_hash(&self) -> String {
        self.interface.hash()
    }

    fn decode(&self, msg: &WeightsMsg) -> Result<Policy, String> {
        decode_payload(&msg.payload, &self.interface).map_err(|e| e.to_string())
    }
}
