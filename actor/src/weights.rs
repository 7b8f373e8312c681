//! Receiving policy weights: validate, then swap.
//!
//! A [`WeightsMsg`] is accepted only when it decodes, carries a valid signature by the pinned
//! learner key (reasons `unsigned`, `unknown_signer`, `bad_signature`: checked first, so a
//! forged version, however high, changes nothing), its sha256 matches the payload, its model
//! config hash is the actor's, it is newer than the current version, and the policy's own
//! decode and check ([`WeightsDecoder`]: shapes, normalizer sizes, config limits, every value
//! finite) succeeds. Anything else is refused: the old weights stay, the refusal is counted in
//! `foresight_refused_messages_total{service="actor",key,reason}` and logged (rate-limited).
//!
//! The actor loop calls [`WeightsReceiver::current`] between chunks, so a swap never happens
//! in the middle of a chunk.

use foresight_common::metrics::ServiceMetrics;
use foresight_common::protocol::{Keys, SignedMessage, WeightsMsg, WireMessage};
use foresight_common::signing::Verifier;
use prometheus::{IntCounter, IntGauge};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The policy's side of weight loading (implemented by the lead's actor on the policy crate).
pub trait WeightsDecoder: Send + Sync + 'static {
    type Model: Send + Sync + 'static;
    /// The hash of the model configuration this actor runs.
    fn model_config_hash(&self) -> String;
    /// Builds a model from `msg.payload` (already checksum-verified) and checks it, e.g. that
    /// every parameter is finite. `Err` explains why the weights are unusable.
    fn decode(&self, msg: &WeightsMsg) -> Result<Self::Model, String>;
}

/// What happened to offered weights.
#[derive(Debug, Clone, PartialEq)]
pub enum Offer {
    /// Now the current weights.
    Accepted { version: u64 },
    /// Not newer than the current version; ignored (not a refusal).
    Stale { current: u64, offered: u64 },
    /// Refused for `reason` (`unsigned`, `unknown_signer`, `bad_signature`, `checksum`,
    /// `config_hash`, `policy_check`, or a decode reason such as `malformed`); the old weights
    /// stay.
    Refused {
        reason: &'static str,
        detail: String,
    },
}

/// The weights an actor runs now.
pub struct Current<M> {
    pub version: u64,
    pub train_step: u64,
    pub model: Arc<M>,
    pub received: Instant,
}

impl<M> Clone for Current<M> {
    fn clone(&self) -> Self {
        Current {
            version: self.version,
            train_step: self.train_step,
            model: self.model.clone(),
            received: self.received,
        }
    }
}

/// Weight metrics on the actor.
#[derive(Clone)]
pub struct WeightsMetrics {
    pub base: ServiceMetrics,
    /// `foresight_actor_weights_version`: version in use (-1 before the first).
    pub version: IntGauge,
    /// `foresight_actor_weights_accepted_total`.
    pub accepted: IntCounter,
    /// `foresight_actor_weights_stale_total`: offers not newer than the current version.
    pub stale: IntCounter,
}

impl WeightsMetrics {
    pub fn new(base: &ServiceMetrics) -> Self {
        let version = base.int_gauge(
            "foresight_actor_weights_version",
            "Weights version this actor runs (-1 before the first)",
        );
        version.set(-1);
        WeightsMetrics {
            version,
            accepted: base.counter(
                "foresight_actor_weights_accepted_total",
                "Weight versions accepted",
            ),
            stale: base.counter(
                "foresight_actor_weights_stale_total",
                "Weight offers not newer than the version in use",
            ),
            base: base.clone(),
        }
    }
}

/// Validates offered weights and holds the current ones.
pub struct WeightsReceiver<D: WeightsDecoder> {
    decoder: D,
    learner: Verifier,
    current: Mutex<Option<Current<D::Model>>>,
    metrics: WeightsMetrics,
}

impl<D: WeightsDecoder> WeightsReceiver<D> {
    /// A receiver that accepts weights signed by `learner` only.
    pub fn new(decoder: D, metrics: WeightsMetrics, learner: Verifier) -> Self {
        WeightsReceiver {
            decoder,
            learner,
            current: Mutex::new(None),
            metrics,
        }
    }

    /// The weights to use for the next chunk.
    pub fn current(&self) -> Option<Current<D::Model>> {
        self.current.lock().expect("weights lock").clone()
    }

    /// The version in use.
    pub fn version(&self) -> Option<u64> {
        self.current
            .lock()
            .expect("weights lock")
            .as_ref()
            .map(|c| c.version)
    }

    /// Offers a payload received on `key`.
    pub fn offer_bytes(&self, key: &str, bytes: &[u8]) -> Offer {
        match WeightsMsg::decode(key, bytes) {
            Ok(msg) => self.offer(key, &msg),
            Err(e) => self.refuse(key, e.reason(), e.to_string()),
        }
    }

    fn refuse(&self, key: &str, reason: &'static str, detail: String) -> Offer {
        self.metrics.base.refuse(key, reason, &detail);
        Offer::Refused { reason, detail }
    }

    /// Offers decoded weights received on `key`.
    pub fn offer(&self, key: &str, msg: &WeightsMsg) -> Offer {
        if let Err(e) = msg.verify_with(&self.learner) {
            return self.refuse(
                key,
                e.reason(),
                format!(
                    "weights version {} on `{key}`: {e}; keeping the current weights",
                    msg.version
                ),
            );
        }
        if let Some(current) = self.version()
            && msg.version <= current
        {
            self.metrics.stale.inc();
            return Offer::Stale {
                current,
                offered: msg.version,
            };
        }
        if !msg.checksum_ok() {
            return self.refuse(
                key,
                "checksum",
                format!(
                    "weights version {} on `{key}`: sha256 of the payload does not match the \
                     message's checksum (corrupted in transit or by the sender); keeping the \
                     current weights",
                    msg.version
                ),
            );
        }
        let want = self.decoder.model_config_hash();
        if msg.model_config_hash != want {
            return self.refuse(
                key,
                "config_hash",
                format!(
                    "weights version {} on `{key}` are for model config {}, this actor runs {want}; \
                     start the actor with the learner's interface (the same observation and \
                     action dimensions; `policy_tasks` = the learner's task list when the \
                     policy has tasks this environment does not serve)",
                    msg.version, msg.model_config_hash
                ),
            );
        }
        let model = match self.decoder.decode(msg) {
            Ok(m) => m,
            Err(e) => {
                return self.refuse(
                    key,
                    "policy_check",
                    format!(
                        "weights version {} on `{key}` failed the policy's check: {e}; keeping \
                         the current weights",
                        msg.version
                    ),
                );
            }
        };
        let mut cur = self.current.lock().expect("weights lock");
        // Re-check under the lock: another thread may have installed a newer version.
        if let Some(c) = cur.as_ref()
            && msg.version <= c.version
        {
            self.metrics.stale.inc();
            return Offer::Stale {
                current: c.version,
                offered: msg.version,
            };
        }
        *cur = Some(Current {
            version: msg.version,
            train_step: msg.train_step,
            model: Arc::new(model),
            received: Instant::now(),
        });
        self.metrics.version.set(msg.version as i64);
        self.metrics.accepted.inc();
        tracing::info!(
            "weights version {} (train step {}) in use",
            msg.version,
            msg.train_step
        );
        Offer::Accepted {
            version: msg.version,
        }
    }
}

/// When an actor's weights have not changed for this long, it starts asking the learner for a
/// newer version than its own (a publication may have been lost on the way). The learner
/// publishes far more often than this, so in a healthy cluster the poll never runs.
pub const STALE_AFTER: Duration = Duration::from_secs(30);
/// How often a stale actor asks ([`STALE_AFTER`]); a poll with nothing newer gets no reply.
pub const CATCH_UP_PERIOD: Duration = Duration::from_secs(5);

/// Keeps a receiver fed over Zenoh: subscribes to `<ns>/weights/latest`, and asks the
/// learner's queryable for the latest version at start and every `requery` until some version
/// is in use (so an actor that joins late has the current weights at once); then, while its
/// version is older than `stale_after`, for anything newer every [`CATCH_UP_PERIOD`].
pub struct WeightsListener {
    _sub: zenoh::pubsub::Subscriber<()>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl WeightsListener {
    /// [`WeightsListener::start_with`] at [`STALE_AFTER`].
    pub fn start<D: WeightsDecoder>(
        session: &zenoh::Session,
        keys: &Keys,
        receiver: Arc<WeightsReceiver<D>>,
        requery: Duration,
    ) -> anyhow::Result<Self> {
        Self::start_with(session, keys, receiver, requery, STALE_AFTER)
    }

    pub fn start_with<D: WeightsDecoder>(
        session: &zenoh::Session,
        keys: &Keys,
        receiver: Arc<WeightsReceiver<D>>,
        requery: Duration,
        stale_after: Duration,
    ) -> anyhow::Result<Self> {
        use std::sync::atomic::{AtomicBool, Ordering};
        use zenoh::Wait;
        let latest = keys.weights_latest();
        let keys_newer = {
            let keys = keys.clone();
            move |v: u64| keys.weights_newer_than(v)
        };
        let sub = {
            let receiver = receiver.clone();
            session
                .declare_subscriber(&latest)
                .callback(move |sample| {
                    let key = sample.key_expr().as_str().to_string();
                    receiver.offer_bytes(&key, &sample.payload().to_bytes());
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("cannot subscribe to {latest}: {e}"))?
        };
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let session = session.clone();
            let stop = stop.clone();
            let latest = latest.clone();
            std::thread::Builder::new()
                .name("weights-query".into())
                .spawn(move || {
                    let mut last_poll: Option<Instant> = None;
                    while !stop.load(Ordering::Relaxed) {
                        match receiver.current() {
                            None => query_latest(&session, &latest, &receiver),
                            // A publication can be lost on the way (a TLS hop under a burst
                            // drops some, docs/benchmarks.md): once the version in use is
                            // stale, ask for anything newer now and then.
                            Some(c)
                                if c.received.elapsed() >= stale_after
                                    && last_poll.is_none_or(|t| t.elapsed() >= CATCH_UP_PERIOD) =>
                            {
                                last_poll = Some(Instant::now());
                                query_latest(&session, &keys_newer(c.version), &receiver);
                            }
                            Some(_) => {}
                        }
                        let end = Instant::now() + requery;
                        while Instant::now() < end && !stop.load(Ordering::Relaxed) {
                            std::thread::sleep(Duration::from_millis(20));
                        }
                    }
                })?
        };
        Ok(WeightsListener {
            _sub: sub,
            stop,
            thread: Some(thread),
        })
    }
}

fn query_latest<D: WeightsDecoder>(
    session: &zenoh::Session,
    key: &str,
    receiver: &WeightsReceiver<D>,
) {
    use zenoh::Wait;
    // A reply travels with its query's congestion control (zenoh ignores the reply's own).
    let replies = match session
        .get(key)
        .congestion_control(foresight_common::config::DATA_CONGESTION)
        .timeout(Duration::from_secs(2))
        .wait()
    {
        Ok(r) => r,
        Err(e) => {
            tracing::debug!("weights query on {key} failed: {e}");
            return;
        }
    };
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            let k = sample.key_expr().as_str().to_string();
            receiver.offer_bytes(&k, &sample.payload().to_bytes());
        }
    }
}

impl Drop for WeightsListener {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stand-in policy: the payload is little-endian f32s; non-finite values fail the check.
    struct F32Decoder;
    impl WeightsDecoder for F32Decoder {
        type Model = Vec<f32>;
        fn model_config_hash(&self) -> String {
            "cfg-a".into()
        }
        fn decode(&self, msg: &WeightsMsg) -> Result<Vec<f32>, String> {
            if !msg.payload.len().is_multiple_of(4) {
                return Err("payload length is not a multiple of 4".into());
            }
            let v: Vec<f32> = msg
                .payload
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect();
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(format!("parameter {i} is not finite"));
            }
            Ok(v)
        }
    }

    use foresight_common::signing::Signer;

    fn learner() -> Signer {
        Signer::from_seed([8; 32])
    }

    fn unsigned(version: u64, values: &[f32]) -> WeightsMsg {
        let payload = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        WeightsMsg::new(version, version * 100, "cfg-a".into(), payload)
    }

    fn msg(version: u64, values: &[f32]) -> WeightsMsg {
        unsigned(version, values).signed(&learner())
    }

    fn receiver() -> WeightsReceiver<F32Decoder> {
        WeightsReceiver::new(
            F32Decoder,
            WeightsMetrics::new(&ServiceMetrics::new("actor")),
            Verifier::of(&learner()),
        )
    }

    #[test]
    fn accepts_newer_ignores_stale() {
        let r = receiver();
        assert!(r.current().is_none());
        let k = "foresight/weights/latest";
        assert_eq!(
            r.offer_bytes(k, &msg(2, &[1.0]).encode()),
            Offer::Accepted { version: 2 }
        );
        assert_eq!(
            r.offer_bytes(k, &msg(1, &[5.0]).encode()),
            Offer::Stale {
                current: 2,
                offered: 1
            }
        );
        assert_eq!(r.offer(k, &msg(3, &[3.0])), Offer::Accepted { version: 3 });
        let c = r.current().unwrap();
        assert_eq!(
            (c.version, c.train_step, c.model.as_slice()),
            (3, 300, &[3.0f32][..])
        );
        assert_eq!(r.metrics.version.get(), 3);
        assert_eq!(r.metrics.accepted.get(), 2);
    }

    #[test]
    fn refusals_keep_old_weights_and_are_counted() {
        let r = receiver();
        let k = "foresight/weights/latest";
        r.offer(k, &msg(1, &[1.0, 2.0]));

        let mut bad_sum = msg(2, &[9.0]);
        bad_sum.payload[0] ^= 1;
        let mut wrong_cfg = unsigned(3, &[9.0]);
        wrong_cfg.model_config_hash = "cfg-b".into();
        let wrong_cfg = wrong_cfg.signed(&learner());
        let nan = msg(4, &[1.0, f32::NAN]);
        // The forged high version of the issue: unsigned, signed by another key, or a real
        // signature with the version raised.
        let forged = unsigned(1_000_000_000_000, &[0.7]);
        let rogue = unsigned(1_000_000_000_000, &[0.7]).signed(&Signer::from_seed([9; 32]));
        let mut raised = msg(6, &[0.7]);
        raised.version = 1_000_000_000_000;
        let cases = [
            (r.offer(k, &bad_sum), "checksum"),
            (r.offer(k, &wrong_cfg), "config_hash"),
            (r.offer(k, &nan), "policy_check"),
            (r.offer_bytes(k, b"not weights"), "not_foresight"),
            (r.offer_bytes(k, &forged.encode()), "unsigned"),
            (r.offer(k, &rogue), "unknown_signer"),
            (r.offer(k, &raised), "bad_signature"),
        ];
        for (offer, want) in cases {
            match offer {
                Offer::Refused { reason, detail } => {
                    assert_eq!(reason, want, "{detail}");
                    assert!(detail.contains(k), "{detail}");
                }
                other => panic!("expected refusal {want}, got {other:?}"),
            }
            assert_eq!(r.metrics.base.refused_count(k, want), 1);
        }
        let c = r.current().unwrap();
        assert_eq!(c.version, 1);
        assert_eq!(c.model.as_slice(), &[1.0, 2.0]);
        // A good newer version still gets through afterwards.
        assert_eq!(r.offer(k, &msg(5, &[0.5])), Offer::Accepted { version: 5 });
    }
}
