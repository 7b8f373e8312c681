//! The messages: raw and labeled episodes, acks, weights and status, each with its kind, schema
//! version, validation and (where signed) the content its signature covers.

use super::*;
use crate::episode::{EPISODE_SCHEMA_VERSION, Episode};
use crate::signing::Sig;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// sha256 of an episode's wire encoding: what labeled-episode signatures cover, and how a
/// duplicate id with other content is told from a resend.
pub fn episode_digest(ep: &Episode) -> [u8; 32] {
    struct Wire<'a>(&'a Episode);
    impl Serialize for Wire<'_> {
        fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            episode_wire::serialize(self.0, s)
        }
    }
    sha256(&content_bytes(&Wire(ep)))
}

fn validate_episode(ep: &Episode) -> Result<(), String> {
    if ep.schema_version != EPISODE_SCHEMA_VERSION {
        return Err(format!(
            "episode `{}` has episode schema version {}, this build reads {}; run the same \
             foresight version on every service",
            ep.id, ep.schema_version, EPISODE_SCHEMA_VERSION
        ));
    }
    if ep.id.is_empty() {
        return Err("episode id is empty; every episode needs a globally unique id".into());
    }
    Ok(())
}

/// [`Episode`] in bincode: the same fields in the same order, except that [`EpisodeSource`]
/// (internally tagged for JSON, which bincode can't decode) goes as an externally tagged enum.
pub(super) mod episode_wire {
    use crate::episode::{
        ChunkDecision, Episode, EpisodeSource, EpisodeStep, StageEvent, StageLabels,
    };
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    enum Source {
        Expert,
        Autonomous {
            failure_mode: Option<String>,
        },
        Policy {
            actor_id: String,
            policy_version: u64,
            k: u32,
        },
    }

    #[derive(Serialize)]
    struct Ref<'a> {
        schema_version: u32,
        id: &'a str,
        task: &'a str,
        instruction: &'a str,
        seed: u64,
        source: Source,
        control_hz: f32,
        num_stages: u32,
        steps: &'a [EpisodeStep],
        stage_events: &'a [StageEvent],
        decisions: &'a [ChunkDecision],
        labels: &'a Option<StageLabels>,
    }

    #[derive(Deserialize)]
    struct Owned {
        schema_version: u32,
        id: String,
        task: String,
        instruction: String,
        seed: u64,
        source: Source,
        control_hz: f32,
        num_stages: u32,
        steps: Vec<EpisodeStep>,
        stage_events: Vec<StageEvent>,
        decisions: Vec<ChunkDecision>,
        labels: Option<StageLabels>,
    }

    pub fn serialize<S: Serializer>(ep: &Episode, s: S) -> Result<S::Ok, S::Error> {
        let source = match &ep.source {
            EpisodeSource::Expert => Source::Expert,
            EpisodeSource::Autonomous { failure_mode } => Source::Autonomous {
                failure_mode: failure_mode.clone(),
            },
            EpisodeSource::Policy {
                actor_id,
                policy_version,
                k,
            } => Source::Policy {
                actor_id: actor_id.clone(),
                policy_version: *policy_version,
                k: *k,
            },
        };
        Ref {
            schema_version: ep.schema_version,
            id: &ep.id,
            task: &ep.task,
            instruction: &ep.instruction,
            seed: ep.seed,
            source,
            control_hz: ep.control_hz,
            num_stages: ep.num_stages,
            steps: &ep.steps,
            stage_events: &ep.stage_events,
            decisions: &ep.decisions,
            labels: &ep.labels,
        }
        .serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Episode, D::Error> {
        let o = Owned::deserialize(d)?;
        let source = match o.source {
            Source::Expert => EpisodeSource::Expert,
            Source::Autonomous { failure_mode } => EpisodeSource::Autonomous { failure_mode },
            Source::Policy {
                actor_id,
                policy_version,
                k,
            } => EpisodeSource::Policy {
                actor_id,
                policy_version,
                k,
            },
        };
        Ok(Episode {
            schema_version: o.schema_version,
            id: o.id,
            task: o.task,
            instruction: o.instruction,
            seed: o.seed,
            source,
            control_hz: o.control_hz,
            num_stages: o.num_stages,
            steps: o.steps,
            stage_events: o.stage_events,
            decisions: o.decisions,
            labels: o.labels,
        })
    }
}

/// A finished episode, published by an actor until the learner acks it (actor → labeler).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RawEpisode {
    /// The actor that owns the spool entry; the ack goes to this actor's ack key.
    pub actor_id: String,
    #[serde(with = "episode_wire")]
    pub episode: Episode,
    /// Unix time in milliseconds when the actor finished the episode (and spooled it); the
    /// learner's ingest lag is measured from here.
    pub finished_unix_ms: u64,
}

impl WireMessage for RawEpisode {
    const KIND: MessageKind = MessageKind::RawEpisode;
    const SCHEMA_VERSION: u32 = 2;

    fn validate(&self) -> Result<(), String> {
        validate_key_chunk("actor_id", &self.actor_id)?;
        validate_episode(&self.episode)
    }
}

/// An episode with its stage labels attached (labeler → learner), signed by the labeler.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabeledEpisode {
    pub actor_id: String,
    /// `episode.labels` is always `Some`, with one stage id and one y per step.
    #[serde(with = "episode_wire")]
    pub episode: Episode,
    /// Copied from the [`RawEpisode`].
    pub finished_unix_ms: u64,
    /// The labeler's signature over actor id, finish time and [`episode_digest`].
    pub signature: Sig,
}

/// Schema 2 of [`LabeledEpisode`] (before signatures), still read from replay stores.
#[derive(Deserialize)]
struct LabeledEpisodeV2 {
    actor_id: String,
    #[serde(with = "episode_wire")]
    episode: Episode,
    finished_unix_ms: u64,
}

impl LabeledEpisode {
    /// Decodes a record of the learner's own replay store: this schema, or schema 2 written
    /// before signatures (returned unsigned; the store is local and was verified on ingest).
    pub fn decode_stored(key: &str, bytes: &[u8]) -> Result<Self, DecodeError> {
        let (version, body) = decode_header(key, Self::KIND, bytes)?;
        if version != 2 {
            return Self::decode(key, bytes);
        }
        let old: LabeledEpisodeV2 = decode_body(key, Self::KIND, body)?;
        let msg = LabeledEpisode {
            actor_id: old.actor_id,
            episode: old.episode,
            finished_unix_ms: old.finished_unix_ms,
            signature: Sig::default(),
        };
        msg.validated(key)
    }
}

impl SignedMessage for LabeledEpisode {
    const DOMAIN: &'static [u8] = b"foresight/labeled_episode/v3";
    fn signed_content(&self) -> Vec<u8> {
        content_bytes(&(
            &self.actor_id,
            self.finished_unix_ms,
            episode_digest(&self.episode),
        ))
    }
    fn sig(&self) -> &Sig {
        &self.signature
    }
    fn sig_mut(&mut self) -> &mut Sig {
        &mut self.signature
    }
}

impl WireMessage for LabeledEpisode {
    const KIND: MessageKind = MessageKind::LabeledEpisode;
    const SCHEMA_VERSION: u32 = 3;

    fn validate(&self) -> Result<(), String> {
        validate_key_chunk("actor_id", &self.actor_id)?;
        validate_episode(&self.episode)?;
        let Some(labels) = &self.episode.labels else {
            return Err(format!(
                "episode `{}` carries no labels; only labeled episodes go on this key",
                self.episode.id
            ));
        };
        let n = self.episode.steps.len();
        if labels.stage_of_step.len() != n || labels.y.len() != n {
            return Err(format!(
                "episode `{}` has {n} steps but {} stage ids and {} targets",
                self.episode.id,
                labels.stage_of_step.len(),
                labels.y.len()
            ));
        }
        Ok(())
    }
}

/// The learner has stored these episodes durably (learner → actor); the actor may delete them.
/// Signed by the learner; an actor acts only on a valid signature for its own id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeAck {
    pub learner_id: String,
    /// The actor whose episodes these are (the ack key's actor).
    pub actor_id: String,
    pub episode_ids: Vec<String>,
    /// Replay store length after storing them.
    pub replay_len: u64,
    /// The learner's signature over every field above.
    pub signature: Sig,
}

impl WireMessage for EpisodeAck {
    const KIND: MessageKind = MessageKind::EpisodeAck;
    const SCHEMA_VERSION: u32 = 2;
}

impl SignedMessage for EpisodeAck {
    const DOMAIN: &'static [u8] = b"foresight/episode_ack/v2";
    fn signed_content(&self) -> Vec<u8> {
        content_bytes(&(
            &self.learner_id,
            &self.actor_id,
            &self.episode_ids,
            self.replay_len,
        ))
    }
    fn sig(&self) -> &Sig {
        &self.signature
    }
    fn sig_mut(&mut self) -> &mut Sig {
        &mut self.signature
    }
}

/// A version of the policy weights (learner → actors). `payload` is opaque here: the policy
/// crate encodes and decodes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WeightsMsg {
    /// Monotonically increasing; actors only move forward.
    pub version: u64,
    /// The learner's training step that produced these weights.
    pub train_step: u64,
    /// Hash of the model configuration the payload was built for; an actor refuses weights for
    /// another architecture.
    pub model_config_hash: String,
    /// sha256 of `payload`.
    pub sha256: [u8; 32],
    pub payload: Vec<u8>,
    /// Unix time in milliseconds when the learner published this version.
    pub created_unix_ms: u64,
    /// The learner's signature over version, train step, config hash, payload digest and
    /// creation time; actors accept a version only with it.
    pub signature: Sig,
}

impl WeightsMsg {
    /// Builds a message and computes the checksum of `payload`.
    pub fn new(version: u64, train_step: u64, model_config_hash: String, payload: Vec<u8>) -> Self {
        WeightsMsg {
            version,
            train_step,
            model_config_hash,
            sha256: sha256(&payload),
            payload,
            created_unix_ms: unix_ms(),
            signature: Sig::default(),
        }
    }

    /// True when `sha256` matches the payload.
    pub fn checksum_ok(&self) -> bool {
        sha256(&self.payload) == self.sha256
    }
}

impl WireMessage for WeightsMsg {
    const KIND: MessageKind = MessageKind::Weights;
    const SCHEMA_VERSION: u32 = 2;
    // The signature and the checksum are checked by the receiver (actor::weights) so that a
    // failure is counted under its own reason.
}

impl SignedMessage for WeightsMsg {
    const DOMAIN: &'static [u8] = b"foresight/weights/v2";
    fn signed_content(&self) -> Vec<u8> {
        content_bytes(&(
            self.version,
            self.train_step,
            &self.model_config_hash,
            self.sha256,
            self.created_unix_ms,
        ))
    }
    fn sig(&self) -> &Sig {
        &self.signature
    }
    fn sig_mut(&mut self) -> &mut Sig {
        &mut self.signature
    }
}

/// Periodic status of one service instance, for dashboards and `foresight up`'s progress line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusMsg {
    pub service: String,
    pub instance: String,
    /// e.g. `starting`, `running`, `draining`.
    pub state: String,
    pub uptime_s: f64,
    /// Service-specific numbers (episodes labeled, replay size, weights version, ...).
    pub values: BTreeMap<String, f64>,
    pub unix_ms: u64,
}

impl WireMessage for StatusMsg {
    const KIND: MessageKind = MessageKind::Status;
    const SCHEMA_VERSION: u32 = 1;
}
