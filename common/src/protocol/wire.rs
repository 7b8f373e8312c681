//! The frame every message travels in: `header ++ body` in bincode 2, the header checked
//! (magic, kind, schema version) before the body is touched, sizes bounded before any
//! allocation, and the signing of a message's content.

use crate::signing::{Sig, SigError, Signer, Verifier};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::fmt;

/// First four bytes of every foresight message (`b"FSF\x01"` little-endian as bincode writes it).
pub const WIRE_MAGIC: u32 = u32::from_le_bytes(*b"FSF\x01");

/// The largest message this build accepts (weights included): 512 MiB. Larger length prefixes
/// are refused before any allocation.
pub const MAX_MESSAGE_BYTES: usize = 512 << 20;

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
pub(super) struct Header {
    pub(super) magic: u32,
    pub(super) kind: u8,
    pub(super) schema_version: u32,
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
        msg.validated(key)
    }

    /// `self` when its content checks pass, else the error that names `key` and the problem.
    fn validated(self, key: &str) -> Result<Self, DecodeError> {
        match self.validate() {
            Ok(()) => Ok(self),
            Err(detail) => Err(DecodeError {
                key: key.to_string(),
                kind: Self::KIND,
                problem: DecodeProblem::Invalid { detail },
            }),
        }
    }
}

/// Checks magic and kind; returns the schema version and the body.
pub(super) fn decode_header<'a>(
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
pub(super) fn decode_body<T: DeserializeOwned>(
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

pub(super) fn content_bytes<T: Serialize>(value: &T) -> Vec<u8> {
    bincode::serde::encode_to_vec(value, bincode_config()).expect("encoding into a Vec cannot fail")
}
