//! The wire protocol between foresight services: Zenoh key expressions and the messages sent on
//! them. Documented for people in `docs/protocol.md`; keep the two in step.
//!
//! Every message is `header ++ body`, both encoded with bincode 2 (serde, standard config):
//! the header is `(magic: u32, kind: u8, schema_version: u32)`. Decoding checks the magic, the
//! kind expected on that key and the schema version before it touches the body, and reports a
//! [`DecodeError`] that names the key, what was wrong and how to fix it.

use crate::episode::{EPISODE_SCHEMA_VERSION, Episode};
use crate::signing::{Sig, SigError, Signer, Verifier};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::fmt;

/// First four bytes of every foresight message (`b"FSF\x01"` little-endian as bincode writes it).
pub const WIRE_MAGIC: u32 = u32::from_le_bytes(*b"FSF\x01");

/// The largest message this build accepts (weights included): 512 MiB. Larger length prefixes
/// are refused before any allocation.
pub const MAX_MESSAGE_BYTES: usize = 512 << 20;

/// The default key-expression prefix. Tests and multi-tenant clusters use another one.
pub const DEFAULT_NAMESPACE: &str = "foresight";

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_MESSAGE_BYTES>()
}

/// Which message a payload claims to be; the byte after the magic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum MessageKind {
    RawEpisode = 1,
    LabeledEpisode = 2,
    EpisodeAck = 3,
    Weights = 4,
    Status = 5,
}

impl MessageKind {
    pub fn as_str(self) -> &'static str {
        match self {
            MessageKind::RawEpisode => "raw_episode",
            MessageKind::LabeledEpisode => "labeled_episode",
            MessageKind::EpisodeAck => "episode_ack",
            MessageKind::Weights => "weights",
            MessageKind::Status => "status",
        }
    }

    fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            1 => MessageKind::RawEpisode,
            2 => MessageKind::LabeledEpisode,
            3 => MessageKind::EpisodeAck,
            4 => MessageKind::Weights,
            5 => MessageKind::Status,
            _ => return None,
        })
    }
}

impl fmt::Display for MessageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What was wrong with a payload. [`DecodeProblem::reason`] is the short label used for the
/// `reason` of `foresight_refused_messages_total`.
#[derive(Debug, Clone, PartialEq)]
pub enum DecodeProblem {
    /// Shorter than the header, or the magic is not [`WIRE_MAGIC`]: not a foresight message.
    NotForesight { len: usize },
    /// A foresight message, but of another kind than this key carries.
    WrongKind {
        expected: MessageKind,
        found: String,
    },
    /// The schema version differs from the one this build speaks.
    SchemaVersion { expected: u32, found: u32 },
    /// The body does not decode as the expected type.
    Malformed { detail: String },
    /// The body decoded but bytes were left over.
    TrailingBytes { extra: usize },
    /// The body decoded but its content is invalid (e.g. an episode with the wrong episode
    /// schema version, a checksum that does not match).
    Invalid { detail: String },
}

impl DecodeProblem {
    pub fn reason(&self) -> &'static str {
        match self {
            DecodeProblem::NotForesight { .. } => "not_foresight",
            DecodeProblem::WrongKind { .. } => "wrong_kind",
            DecodeProblem::SchemaVersion { .. } => "schema_version",
            DecodeProblem::Malformed { .. } => "malformed",
            DecodeProblem::TrailingBytes { .. } => "trailing_bytes",
            DecodeProblem::Invalid { .. } => "invalid",
        }
    }
}

/// A payload on `key` could not be decoded as a `kind` message.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodeError {
    pub key: String,
    pub kind: MessageKind,
    pub problem: DecodeProblem,
}

impl DecodeError {
    pub fn reason(&self) -> &'static str {
        self.problem.reason()
    }
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (key, kind) = (&self.key, self.kind);
        match &self.problem {
            DecodeProblem::NotForesight { len } => write!(
                f,
                "payload on `{key}` ({len} bytes) is not a foresight message (bad header); \
                 only foresight services may publish on foresight keys: check what else \
                 publishes there or use another namespace"
            ),
            DecodeProblem::WrongKind { expected, found } => write!(
                f,
                "payload on `{key}` is a {found} message, but this key carries {expected}; \
                 the sender publishes on the wrong key"
            ),
            DecodeProblem::SchemaVersion { expected, found } => write!(
                f,
                "{kind} message on `{key}` has schema version {found}, this build speaks \
                 version {expected}; run the same foresight version on every service"
            ),
            DecodeProblem::Malformed { detail } => write!(
                f,
                "{kind} message on `{key}` has a malformed body ({detail}); the sender \
                 is broken or runs another foresight version"
            ),
            DecodeProblem::TrailingBytes { extra } => write!(
                f,
                "{kind} message on `{key}` has {extra} unexpected bytes after its body; \
                 the sender runs another foresight version"
            ),
            DecodeProblem::Invalid { detail } => {
                write!(f, "{kind} message on `{key}` is invalid: {detail}")
            }
        }
    }
}

impl std::error::Error for DecodeError {}

#[derive(Serialize, Deserialize)]
struct Header {
    magic: u32,
    kind: u8,
    schema_version: u32,
}

/// A message type of the protocol: its kind and schema version, and its own content checks.
pub trait WireMessage: Serialize + DeserializeOwned {
    const KIND: MessageKind;
    /// Bumped whenever the layout or meaning of this message changes.
    const SCHEMA_VERSION: u32;

    /// Content checks run after a successful decode; the error text says what is wrong.
    fn validate(&self) -> Result<(), String> {
        Ok(())
    }

    /// Header plus body, ready to publish.
    fn encode(&self) -> Vec<u8> {
        let header = Header {
            magic: WIRE_MAGIC,
            kind: Self::KIND as u8,
            schema_version: Self::SCHEMA_VERSION,
        };
        let mut out = bincode::serde::encode_to_vec(&header, bincode_config())
            .expect("encoding a header into a Vec cannot fail");
        bincode::serde::encode_into_std_write(self, &mut out, bincode_config())
            .expect("encoding a message into a Vec cannot fail");
        out
    }

    /// Decode a payload received on `key`, checking header, schema version and content.
    fn decode(key: &str, bytes: &[u8]) -> Result<Self, DecodeError> {
        let (version, body) = decode_header(key, Self::KIND, bytes)?;
        if version != Self::SCHEMA_VERSION {
            return Err(DecodeError {
                key: key.to_string(),
                kind: Self::KIND,
                problem: DecodeProblem::SchemaVersion {
                    expected: Self::SCHEMA_VERSION,
                    found: version,
                },
            });
        }
        let msg: Self = decode_body(key, Self::KIND, body)?;
        msg.validate().map_err(|detail| DecodeError {
            key: key.to_string(),
            kind: Self::KIND,
            problem: DecodeProblem::Invalid { detail },
        })?;
        Ok(msg)
    }
}

/// Checks magic and kind; returns the schema version and the body.
fn decode_header<'a>(
    key: &str,
    kind: MessageKind,
    bytes: &'a [u8],
) -> Result<(u32, &'a [u8]), DecodeError> {
    let err = |problem| DecodeError {
        key: key.to_string(),
        kind,
        problem,
    };
    let (header, used): (Header, usize) =
        bincode::serde::decode_from_slice(bytes, bincode_config())
            .map_err(|_| err(DecodeProblem::NotForesight { len: bytes.len() }))?;
    if header.magic != WIRE_MAGIC {
        return Err(err(DecodeProblem::NotForesight { len: bytes.len() }));
    }
    if header.kind != kind as u8 {
        let found = MessageKind::from_u8(header.kind)
            .map(|k| k.as_str().to_string())
            .unwrap_or_else(|| format!("unknown (kind byte {})", header.kind));
        return Err(err(DecodeProblem::WrongKind {
            expected: kind,
            found,
        }));
    }
    Ok((header.schema_version, &bytes[used..]))
}

/// How many bytes a body may claim while decoding, per byte of its length: a length prefix
/// may not make the decoder allocate more than this multiple of what was received (a 12-byte
/// message claiming a 16 MiB string is refused before the allocation). In-memory episodes are
/// at most ~24x their encoding (a step with empty vectors: 3 bytes on the wire, 72 in memory).
const CLAIM_PER_BYTE: usize = 64;

/// `bincode::serde::decode_from_slice` (standard config) with a size limit of
/// [`CLAIM_PER_BYTE`] times the input (at least 64 KiB, at most [`MAX_MESSAGE_BYTES`]): for
/// every bincode decode of bytes from the network (e.g. the weights blob inside a payload).
pub fn decode_limited<T: DeserializeOwned>(
    bytes: &[u8],
) -> Result<(T, usize), bincode::error::DecodeError> {
    use bincode::config::standard;
    use bincode::serde::decode_from_slice;
    let need = bytes.len().saturating_mul(CLAIM_PER_BYTE);
    if need <= 1 << 16 {
        decode_from_slice(bytes, standard().with_limit::<{ 1 << 16 }>())
    } else if need <= 1 << 20 {
        decode_from_slice(bytes, standard().with_limit::<{ 1 << 20 }>())
    } else if need <= 1 << 24 {
        decode_from_slice(bytes, standard().with_limit::<{ 1 << 24 }>())
    } else if need <= 1 << 27 {
        decode_from_slice(bytes, standard().with_limit::<{ 1 << 27 }>())
    } else {
        decode_from_slice(bytes, bincode_config())
    }
}

/// Decodes a whole body as `T`.
fn decode_body<T: DeserializeOwned>(
    key: &str,
    kind: MessageKind,
    body: &[u8],
) -> Result<T, DecodeError> {
    let err = |problem| DecodeError {
        key: key.to_string(),
        kind,
        problem,
    };
    let (msg, read): (T, usize) = decode_limited(body).map_err(|e| {
        err(DecodeProblem::Malformed {
            detail: e.to_string(),
        })
    })?;
    if read != body.len() {
        return Err(err(DecodeProblem::TrailingBytes {
            extra: body.len() - read,
        }));
    }
    Ok(msg)
}

/// A message signed end to end by the service that made it (crate::signing): the learner
/// signs weights and acks, the labeler labeled episodes.
pub trait SignedMessage: WireMessage {
    /// Domain separation: a signature over one kind of message never verifies as another.
    const DOMAIN: &'static [u8];
    /// The bytes the signature covers (every field but the signature itself).
    fn signed_content(&self) -> Vec<u8>;
    fn sig(&self) -> &Sig;
    fn sig_mut(&mut self) -> &mut Sig;

    /// Signs the message in place.
    fn sign_with(&mut self, signer: &Signer) {
        let content = self.signed_content();
        *self.sig_mut() = signer.sign(Self::DOMAIN, &content);
    }

    /// The message signed, by value.
    fn signed(mut self, signer: &Signer) -> Self
    where
        Self: Sized,
    {
        self.sign_with(signer);
        self
    }

    /// Checks the signature against the pinned keys.
    fn verify_with(&self, verifier: &Verifier) -> Result<(), SigError> {
        verifier.verify(self.sig(), Self::DOMAIN, &self.signed_content())
    }
}

fn content_bytes<T: Serialize>(value: &T) -> Vec<u8> {
    bincode::serde::encode_to_vec(value, bincode_config()).expect("encoding into a Vec cannot fail")
}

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

/// Checks an id used as one chunk of a key expression (actor ids, service instance names):
/// non-empty, ASCII letters, digits, `-`, `_` and `.` only.
pub fn validate_key_chunk(what: &str, value: &str) -> Result<(), String> {
    if value.is_empty() {
        return Err(format!("{what} is empty; give it a name like `actor-0`"));
    }
    if let Some(c) = value
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
    {
        return Err(format!(
            "{what} `{value}` contains `{c}`; use only ASCII letters, digits, `-`, `_` and `.` \
             (it becomes part of a Zenoh key expression)"
        ));
    }
    Ok(())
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
mod episode_wire {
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
        msg.validate().map_err(|detail| DecodeError {
            key: key.to_string(),
            kind: Self::KIND,
            problem: DecodeProblem::Invalid { detail },
        })?;
        Ok(msg)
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

/// sha256 of `bytes`.
pub fn sha256(bytes: &[u8]) -> [u8; 32] {
    Sha256::digest(bytes).into()
}

/// Lower-case hex of `bytes`.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Milliseconds since the Unix epoch.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// The key expressions of one deployment, all under `namespace` (default `foresight`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    pub namespace: String,
}

impl Default for Keys {
    fn default() -> Self {
        Keys::new(DEFAULT_NAMESPACE).expect("the default namespace is valid")
    }
}

impl Keys {
    /// `namespace` may have several `/`-separated chunks; each must pass [`validate_key_chunk`].
    pub fn new(namespace: &str) -> Result<Self, String> {
        for chunk in namespace.split('/') {
            validate_key_chunk("namespace chunk", chunk)
                .map_err(|e| format!("namespace `{namespace}`: {e}"))?;
        }
        Ok(Keys {
            namespace: namespace.to_string(),
        })
    }

    /// `<ns>/episodes/raw/<actor>`: raw episodes from one actor.
    pub fn raw_episode(&self, actor_id: &str) -> String {
        format!("{}/episodes/raw/{actor_id}", self.namespace)
    }
    /// `<ns>/episodes/raw/*`: what the labeler subscribes to.
    pub fn raw_episodes_all(&self) -> String {
        format!("{}/episodes/raw/*", self.namespace)
    }
    /// `<ns>/episodes/labeled/<actor>`: labeled episodes of one actor's episodes.
    pub fn labeled_episode(&self, actor_id: &str) -> String {
        format!("{}/episodes/labeled/{actor_id}", self.namespace)
    }
    /// `<ns>/episodes/labeled/*`: what the learner subscribes to.
    pub fn labeled_episodes_all(&self) -> String {
        format!("{}/episodes/labeled/*", self.namespace)
    }
    /// `<ns>/ack/<actor>`: acks for one actor's episodes.
    pub fn ack(&self, actor_id: &str) -> String {
        format!("{}/ack/{actor_id}", self.namespace)
    }
    /// `<ns>/weights/latest`: every new weights version is put here; the learner's queryable
    /// answers a get on it with the newest version.
    pub fn weights_latest(&self) -> String {
        format!("{}/weights/latest", self.namespace)
    }
    /// `<ns>/weights/v/<version>`: a get here returns that version, if the learner keeps it.
    pub fn weights_version(&self, version: u64) -> String {
        format!("{}/weights/v/{version}", self.namespace)
    }
    /// `<ns>/weights/**`: what the learner's queryable is declared on.
    pub fn weights_all(&self) -> String {
        format!("{}/weights/**", self.namespace)
    }
    /// `<ns>/status/<service>/<instance>`: periodic [`StatusMsg`].
    pub fn status(&self, service: &str, instance: &str) -> String {
        format!("{}/status/{service}/{instance}", self.namespace)
    }
    /// `<ns>/status/**`.
    pub fn status_all(&self) -> String {
        format!("{}/status/**", self.namespace)
    }
    /// `<ns>/alive/<service>/<instance>`: the liveliness token a service holds while it runs.
    pub fn alive(&self, service: &str, instance: &str) -> String {
        format!("{}/alive/{service}/{instance}", self.namespace)
    }
    /// `<ns>/alive/<service>/*`: liveliness of every instance of a service.
    pub fn alive_service(&self, service: &str) -> String {
        format!("{}/alive/{service}/*", self.namespace)
    }
    /// `<ns>/alive/**`.
    pub fn alive_all(&self) -> String {
        format!("{}/alive/**", self.namespace)
    }

    /// The version asked for by a get on a weights key: `None` for `latest`, `Some(v)` for
    /// `v/<v>`; an error names the key when it is neither.
    pub fn parse_weights_query(&self, key: &str) -> Result<Option<u64>, String> {
        let prefix = format!("{}/weights/", self.namespace);
        let rest = key.strip_prefix(&prefix).ok_or_else(|| {
            format!("`{key}` is not a weights key (expected `{prefix}latest` or `{prefix}v/<n>`)")
        })?;
        if rest == "latest" {
            return Ok(None);
        }
        rest.strip_prefix("v/")
            .and_then(|v| v.parse::<u64>().ok())
            .map(Some)
            .ok_or_else(|| {
                format!(
                    "`{key}` is not a weights key (expected `{prefix}latest` or `{prefix}v/<n>`)"
                )
            })
    }

    /// The actor id in a raw or labeled episode key, or in an ack key.
    pub fn actor_of_key<'a>(&self, key: &'a str) -> Option<&'a str> {
        let rest = key
            .strip_prefix(self.namespace.as_str())?
            .strip_prefix('/')?;
        let id = rest
            .strip_prefix("episodes/raw/")
            .or_else(|| rest.strip_prefix("episodes/labeled/"))
            .or_else(|| rest.strip_prefix("ack/"))?;
        (!id.is_empty() && !id.contains('/')).then_some(id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::{EpisodeSource, EpisodeStep, StageLabels};

    fn episode(id: &str) -> Episode {
        Episode {
            schema_version: EPISODE_SCHEMA_VERSION,
            id: id.into(),
            task: "cube_stack".into(),
            instruction: "stack the cubes".into(),
            seed: 7,
            source: EpisodeSource::Policy {
                actor_id: "actor-0".into(),
                policy_version: 3,
                k: 5,
            },
            control_hz: 10.0,
            num_stages: 2,
            steps: vec![
                EpisodeStep {
                    obs: vec![0.5; 4],
                    action: vec![0.1; 2],
                    privileged: vec![],
                };
                3
            ],
            stage_events: vec![],
            decisions: vec![],
            labels: None,
        }
    }

    #[test]
    fn roundtrip_every_message() {
        let raw = RawEpisode {
            actor_id: "actor-0".into(),
            episode: episode("e1"),
            finished_unix_ms: 1,
        };
        let key = "foresight/episodes/raw/actor-0";
        assert_eq!(RawEpisode::decode(key, &raw.encode()).unwrap(), raw);

        let mut ep = episode("e2");
        ep.labels = Some(StageLabels {
            stage_of_step: vec![0, 0, 1],
            y: vec![1.0, 1.0, 0.0],
            source: "sim_events".into(),
        });
        let labeled = LabeledEpisode {
            actor_id: "actor-0".into(),
            episode: ep,
            finished_unix_ms: 1,
            signature: Sig::default(),
        };
        assert_eq!(
            LabeledEpisode::decode("k", &labeled.encode()).unwrap(),
            labeled
        );

        let ack = EpisodeAck {
            learner_id: "learner".into(),
            actor_id: "actor-0".into(),
            episode_ids: vec!["e1".into(), "e2".into()],
            replay_len: 2,
            signature: Sig::default(),
        };
        assert_eq!(EpisodeAck::decode("k", &ack.encode()).unwrap(), ack);

        let w = WeightsMsg::new(4, 1000, "cfg".into(), vec![1, 2, 3, 255]);
        assert!(w.checksum_ok());
        let back = WeightsMsg::decode("k", &w.encode()).unwrap();
        assert_eq!(back, w);

        let s = StatusMsg {
            service: "labeler".into(),
            instance: "labeler".into(),
            state: "running".into(),
            uptime_s: 1.5,
            values: [("labeled".to_string(), 3.0)].into_iter().collect(),
            unix_ms: 1,
        };
        assert_eq!(StatusMsg::decode("k", &s.encode()).unwrap(), s);
    }

    #[test]
    fn every_episode_source_roundtrips() {
        for source in [
            EpisodeSource::Expert,
            EpisodeSource::Autonomous {
                failure_mode: Some("drop".into()),
            },
            EpisodeSource::Autonomous { failure_mode: None },
            EpisodeSource::Policy {
                actor_id: "a".into(),
                policy_version: 9,
                k: 5,
            },
        ] {
            let mut ep = episode("s");
            ep.source = source;
            let raw = RawEpisode {
                actor_id: "a".into(),
                episode: ep,
                finished_unix_ms: 1,
            };
            assert_eq!(RawEpisode::decode("k", &raw.encode()).unwrap(), raw);
        }
    }

    #[test]
    fn garbage_is_not_foresight_and_names_the_key() {
        let e = RawEpisode::decode("foresight/episodes/raw/a", b"hello world").unwrap_err();
        assert_eq!(e.reason(), "not_foresight");
        assert!(e.to_string().contains("foresight/episodes/raw/a"), "{e}");
        let e = RawEpisode::decode("k", &[]).unwrap_err();
        assert_eq!(e.reason(), "not_foresight");
    }

    #[test]
    fn wrong_kind_and_version_are_named() {
        let ack = EpisodeAck {
            learner_id: "l".into(),
            actor_id: "a".into(),
            episode_ids: vec![],
            replay_len: 0,
            signature: Sig::default(),
        };
        let e = RawEpisode::decode("k", &ack.encode()).unwrap_err();
        assert_eq!(e.reason(), "wrong_kind");
        assert!(e.to_string().contains("episode_ack"), "{e}");

        // Rewrite the schema version in the header: magic (5 bytes: 0xfc + u32), kind (1 byte),
        // then the version as a varint (1 byte for small values).
        let mut bytes = ack.encode();
        assert_eq!(bytes[6], 2);
        bytes[6] = 9;
        let e = EpisodeAck::decode("foresight/ack/a", &bytes).unwrap_err();
        assert_eq!(
            e.problem,
            DecodeProblem::SchemaVersion {
                expected: 2,
                found: 9
            }
        );
        assert!(e.to_string().contains("version 9"), "{e}");
    }

    #[test]
    fn truncated_trailing_and_invalid_bodies() {
        let raw = RawEpisode {
            actor_id: "actor-0".into(),
            episode: episode("e1"),
            finished_unix_ms: 1,
        };
        let bytes = raw.encode();
        for cut in [8, bytes.len() / 2, bytes.len() - 1] {
            let e = RawEpisode::decode("k", &bytes[..cut]).unwrap_err();
            assert_eq!(e.reason(), "malformed", "cut at {cut}: {e}");
        }
        let mut longer = bytes.clone();
        longer.extend_from_slice(&[0, 0]);
        assert_eq!(
            RawEpisode::decode("k", &longer).unwrap_err().problem,
            DecodeProblem::TrailingBytes { extra: 2 }
        );

        let mut old = raw.clone();
        old.episode.schema_version = EPISODE_SCHEMA_VERSION + 1;
        let e = RawEpisode::decode("k", &old.encode()).unwrap_err();
        assert_eq!(e.reason(), "invalid");

        let bad_actor = RawEpisode {
            actor_id: "a/b".into(),
            episode: episode("e1"),
            finished_unix_ms: 1,
        };
        assert_eq!(
            RawEpisode::decode("k", &bad_actor.encode())
                .unwrap_err()
                .reason(),
            "invalid"
        );

        let unlabeled = LabeledEpisode {
            actor_id: "a".into(),
            episode: episode("e3"),
            finished_unix_ms: 1,
            signature: Sig::default(),
        };
        let e = LabeledEpisode::decode("k", &unlabeled.encode()).unwrap_err();
        assert!(e.to_string().contains("no labels"), "{e}");
    }

    #[test]
    fn huge_length_prefix_is_refused_without_allocating() {
        let ack = EpisodeAck {
            learner_id: "l".into(),
            actor_id: "a".into(),
            episode_ids: vec![],
            replay_len: 0,
            signature: Sig::default(),
        };
        let mut bytes = ack.encode();
        // Header is 7 bytes; the body starts with the learner id's length (varint 1 = 0x01).
        bytes.truncate(7);
        bytes.push(0xfd); // u64 varint marker
        bytes.extend_from_slice(&u64::MAX.to_le_bytes());
        let e = EpisodeAck::decode("k", &bytes).unwrap_err();
        assert_eq!(e.reason(), "malformed");
    }

    #[test]
    fn signatures_cover_every_field_and_kind() {
        let learner = Signer::from_seed([3; 32]);
        let v = Verifier::of(&learner);
        let w = WeightsMsg::new(7, 70, "cfg".into(), vec![1, 2, 3]).signed(&learner);
        w.verify_with(&v).unwrap();
        let w2 = WeightsMsg::decode("k", &w.encode()).unwrap();
        w2.verify_with(&v).unwrap();
        let mut forged = w.clone();
        forged.version = 1_000_000_000_000;
        assert_eq!(forged.verify_with(&v), Err(SigError::BadSignature));
        let mut forged = w.clone();
        forged.sha256 = sha256(b"other payload");
        assert_eq!(forged.verify_with(&v), Err(SigError::BadSignature));
        let unsigned = WeightsMsg::new(8, 0, "cfg".into(), vec![]);
        assert_eq!(unsigned.verify_with(&v), Err(SigError::Unsigned));

        let ack = EpisodeAck {
            learner_id: "learner".into(),
            actor_id: "a0".into(),
            episode_ids: vec!["e1".into()],
            replay_len: 1,
            signature: Sig::default(),
        }
        .signed(&learner);
        ack.verify_with(&v).unwrap();
        let mut other = ack.clone();
        other.actor_id = "a1".into();
        assert_eq!(other.verify_with(&v), Err(SigError::BadSignature));
        let mut other = ack.clone();
        other.episode_ids.push("e2".into());
        assert_eq!(other.verify_with(&v), Err(SigError::BadSignature));

        let mut ep = episode("e9");
        ep.labels = Some(StageLabels {
            stage_of_step: vec![0, 0, 1],
            y: vec![0.0, 0.0, 0.0],
            source: "sim_events".into(),
        });
        let labeler = Signer::from_seed([4; 32]);
        let l = LabeledEpisode {
            actor_id: "a0".into(),
            episode: ep,
            finished_unix_ms: 5,
            signature: Sig::default(),
        }
        .signed(&labeler);
        let back = LabeledEpisode::decode("k", &l.encode()).unwrap();
        back.verify_with(&Verifier::of(&labeler)).unwrap();
        assert_eq!(
            back.verify_with(&v).unwrap_err().reason(),
            "unknown_signer",
            "a labeled episode signed by another key than the labeler's"
        );
        let mut relabeled = back.clone();
        relabeled.episode.labels.as_mut().unwrap().y = vec![1.0; 3];
        assert_eq!(
            relabeled.verify_with(&Verifier::of(&labeler)),
            Err(SigError::BadSignature),
            "failure relabeled as success"
        );
        // The same signature bytes don't verify as another kind of message.
        let mut as_ack = ack.clone();
        as_ack.signature = back.signature.clone();
        assert!(as_ack.verify_with(&Verifier::of(&labeler)).is_err());
    }

    #[test]
    fn stored_labeled_episodes_of_schema_2_still_read() {
        #[derive(Serialize)]
        struct V2<'a> {
            actor_id: &'a str,
            #[serde(with = "episode_wire")]
            episode: Episode,
            finished_unix_ms: u64,
        }
        let mut ep = episode("old");
        ep.labels = Some(StageLabels {
            stage_of_step: vec![0, 0, 1],
            y: vec![1.0, 1.0, 0.0],
            source: "sim_events".into(),
        });
        let header = Header {
            magic: WIRE_MAGIC,
            kind: MessageKind::LabeledEpisode as u8,
            schema_version: 2,
        };
        let mut bytes = content_bytes(&header);
        bytes.extend(content_bytes(&V2 {
            actor_id: "a0",
            episode: ep.clone(),
            finished_unix_ms: 3,
        }));
        assert_eq!(
            LabeledEpisode::decode("k", &bytes).unwrap_err().reason(),
            "schema_version",
            "the network takes the signed schema only"
        );
        let back = LabeledEpisode::decode_stored("replay", &bytes).unwrap();
        assert_eq!(back.episode, ep);
        assert!(back.signature.is_unsigned());
    }

    #[test]
    fn checksum_detects_tampering() {
        let mut w = WeightsMsg::new(1, 0, "cfg".into(), vec![0u8; 64]);
        w.payload[10] ^= 1;
        assert!(!w.checksum_ok());
    }

    #[test]
    fn keys() {
        let k = Keys::new("test/ns1").unwrap();
        assert_eq!(k.raw_episode("a-1"), "test/ns1/episodes/raw/a-1");
        assert_eq!(k.actor_of_key("test/ns1/episodes/raw/a-1"), Some("a-1"));
        assert_eq!(k.actor_of_key("test/ns1/ack/a-2"), Some("a-2"));
        assert_eq!(k.actor_of_key("test/ns1/weights/latest"), None);
        assert_eq!(k.parse_weights_query("test/ns1/weights/latest"), Ok(None));
        assert_eq!(k.parse_weights_query("test/ns1/weights/v/12"), Ok(Some(12)));
        assert!(k.parse_weights_query("test/ns1/weights/v/x").is_err());
        assert!(Keys::new("bad*ns").is_err());
        assert!(Keys::new("").is_err());
        assert!(validate_key_chunk("actor_id", "actor 1").is_err());
        assert_eq!(Keys::default().ack("x"), "foresight/ack/x");
    }
}
