//! The wire protocol between foresight services: Zenoh key expressions and the messages sent on
//! them. Documented for people in `docs/protocol.md`; keep the two in step.
//!
//! Every message is `header ++ body`, both encoded with bincode 2 (serde, standard config):
//! the header is `(magic: u32, kind: u8, schema_version: u32)`. Decoding checks the magic, the
//! kind expected on that key and the schema version before it touches the body, and reports a
//! [`DecodeError`] that names the key, what was wrong and how to fix it.
//!
//! `keys` names where each message goes, `wire` frames and checks every message, `messages`
//! holds the message types.

mod keys;
mod messages;
mod wire;

pub use keys::*;
pub use messages::*;
pub use wire::*;

use sha2::{Digest, Sha256};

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

#[cfg(test)]
mod tests {
    use super::messages::episode_wire;
    use super::*;
    use crate::episode::{
        EPISODE_SCHEMA_VERSION, Episode, EpisodeSource, EpisodeStep, StageLabels,
    };
    use crate::signing::{Sig, SigError, Signer, Verifier};
    use serde::Serialize;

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

    /// [`episode`] labelled by sim events: stages 0, 0, 1 with targets `y`.
    fn labeled_episode(id: &str, y: [f32; 3]) -> Episode {
        let mut ep = episode(id);
        ep.labels = Some(StageLabels {
            stage_of_step: vec![0, 0, 1],
            y: y.to_vec(),
            source: "sim_events".into(),
        });
        ep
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

        let ep = labeled_episode("e2", [1.0, 1.0, 0.0]);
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

        let ep = labeled_episode("e9", [0.0; 3]);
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
        let ep = labeled_episode("old", [1.0, 1.0, 0.0]);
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
