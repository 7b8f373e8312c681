//! The weights codec: a [`Policy`] as the payload of a weights message and back. The payload is
//! a bincode [`WeightsBlob`] whose own content hash and finiteness are checked before the policy
//! may be used; the learner encodes it, the actor decodes it (`foresight_actor::policy_weights`).
//!
//! The architecture travels inside the blob (its config), so actors run whatever network the
//! learner trains; what must agree is the environment interface, which the model-config hash
//! covers: observation and action dimensions, the task list and the action anchors.

use crate::{Policy, PolicyConfig, WeightsBlob};
use foresight_common::protocol::{hex, sha256};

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
    // Bounded: a length prefix can't make this allocate more than a multiple of the payload.
    let (blob, _): (WeightsBlob, usize) = foresight_common::protocol::decode_limited(bytes)
        .map_err(|e| anyhow::anyhow!("weights payload is not a WeightsBlob: {e}"))?;
    let policy = blob.into_policy(None)?;
    let got = Interface::of(&policy.config);
    anyhow::ensure!(
        got == *interface,
        "weights are for {got:?}, this actor's environment is {interface:?}"
    );
    Ok(policy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Normalizer, Trainer};

    fn tiny() -> (Policy, Interface) {
        let config = PolicyConfig::new(2, 3, vec!["t".into()])
            .with_d_model(8)
            .with_depth(1)
            .with_horizon(2);
        let interface = Interface::of(&config);
        let policy = Trainer::new(config, Normalizer::identity(3, 2))
            .unwrap()
            .policy();
        (policy, interface)
    }

    /// Re-encodes `blob` after `f` with a consistent content hash: what a forger with a real
    /// blob could send.
    fn forged(
        blob: &WeightsBlob,
        f: impl Fn(&mut serde_json::Value, &mut serde_json::Value),
    ) -> Vec<u8> {
        let mut b = blob.clone();
        let mut cfg: serde_json::Value = serde_json::from_str(&b.config_json).unwrap();
        let mut norm: serde_json::Value = serde_json::from_str(&b.normalizer_json).unwrap();
        f(&mut cfg, &mut norm);
        b.config_json = cfg.to_string();
        b.normalizer_json = norm.to_string();
        b.content_hash = b.computed_hash();
        bincode::serde::encode_to_vec(&b, bincode::config::standard()).unwrap()
    }

    #[test]
    fn bad_normalizers_and_configs_are_refused_without_panic() {
        let (policy, interface) = tiny();
        let bytes = encode_payload(&policy).unwrap();
        decode_payload(&bytes, &interface).expect("the real blob decodes");
        let (blob, _): (WeightsBlob, usize) =
            bincode::serde::decode_from_slice(&bytes, bincode::config::standard()).unwrap();
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (
                forged(&blob, |_, n| n["obs"]["q99"] = serde_json::json!([1.0])),
                "obs.q99 has 1 values",
            ),
            (
                forged(&blob, |_, n| {
                    n["action"]["mean"] = serde_json::json!([0.0, 0.0, 0.0, 0.0])
                }),
                "action.mean has 4 values",
            ),
            (
                forged(&blob, |_, n| n["range_floor"] = serde_json::json!(-1.0)),
                "range_floor",
            ),
            (
                forged(&blob, |c, _| c["nfe"] = serde_json::json!(1_000_000)),
                "`nfe` is 1000000",
            ),
            (
                forged(&blob, |c, _| c["d_model"] = serde_json::json!(1usize << 20)),
                "`d_model`",
            ),
            (
                forged(&blob, |c, _| c["horizon"] = serde_json::json!(0)),
                "horizon",
            ),
        ];
        for (bytes, want) in cases {
            let err = decode_payload(&bytes, &interface).unwrap_err();
            assert!(format!("{err:#}").contains(want), "{want}: {err:#}");
        }
    }
}
