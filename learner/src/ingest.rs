//! Online ingest: labeled episodes from Zenoh into the replay store, then acks to their actors.
//!
//! The ack for an episode is published only after [`ReplayStore::append`] returned, i.e. after
//! the record was fsynced, so an actor deletes nothing the learner could still lose. A
//! duplicate (an actor resending because an ack was lost) is acked again and not stored twice.
//! Payloads that don't decode are counted and dropped; a store error is logged and not acked,
//! so the actor sends the episode again.
//!
//! Before anything is stored (docs/security.md):
//! - the labeled episode must carry a valid signature by the pinned labeler key (refused and
//!   counted by reason `unsigned`, `unknown_signer` or `bad_signature` otherwise), and its
//!   actor id must be the actor of the key it arrived on (`actor_mismatch`);
//! - it must pass [`check_episode`] against the configured limits and the policy's shape; one
//!   that fails is quarantined, counted by reason and never acked;
//! - the same id with other content than the stored copy is kept aside in the quarantine
//!   (`duplicate_conflict`) and acked, since it is then on disk; the stored copy stands.
//!
//! Every ack is signed with the learner's key and names the actor it is for.

use crate::replay::{Appended, ReplayError, ReplayStore};
use foresight_common::metrics::ServiceMetrics;
use foresight_common::protocol::{
    EpisodeAck, Keys, LabeledEpisode, SignedMessage, WireMessage, episode_digest, unix_ms,
};
use foresight_common::quarantine::Quarantine;
use foresight_common::signing::{Sig, Signer, Verifier};
use foresight_common::validate::{EpisodeLimits, EpisodeShape, check_episode};
use prometheus::{Histogram, IntCounter, IntCounterVec};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// Ingest metrics.
#[derive(Clone)]
pub struct IngestMetrics {
    pub base: ServiceMetrics,
    /// `foresight_learner_episodes_total{task,outcome}`: episodes newly stored.
    pub stored: IntCounterVec,
    /// `foresight_learner_acks_total`: ack messages published.
    pub acks: IntCounter,
    /// `foresight_learner_store_errors_total`: appends that failed (not acked).
    pub store_errors: IntCounter,
    /// `foresight_learner_ingest_lag_seconds`: from the actor finishing an episode to its
    /// record being durable in the replay store (labeling, transport and resends included).
    pub ingest_lag: Histogram,
}

impl IngestMetrics {
    pub fn new(base: &ServiceMetrics) -> Self {
        IngestMetrics {
            stored: base.counter_vec(
                "foresight_learner_episodes_total",
                "Episodes newly stored in the replay store, by task and outcome",
                &["task", "outcome"],
            ),
            acks: base.counter("foresight_learner_acks_total", "Ack messages published"),
            store_errors: base.counter(
                "foresight_learner_store_errors_total",
                "Episodes that could not be stored (not acked; the actor resends)",
            ),
            ingest_lag: base.histogram(
                "foresight_learner_ingest_lag_seconds",
                "Seconds from an actor finishing an episode to the episode stored in the replay store",
                vec![0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0],
            ),
            base: base.clone(),
        }
    }
}

/// What ingest checks before it stores and how it acks.
pub struct IngestGuard {
    /// The labeler's pinned public key(s).
    pub labeler: Verifier,
    /// The learner's key, for acks.
    pub signer: Arc<Signer>,
    pub limits: EpisodeLimits,
    /// The policy's observation and action lengths and tasks; `None`: sizes are only capped.
    pub shape: Option<EpisodeShape>,
    pub quarantine: Arc<Quarantine>,
    /// The namespace's keys, to check a message's actor against its key.
    pub keys: Keys,
}

impl IngestGuard {
    /// Checks one decoded message received on `key`: `Err((reason, detail, quarantine))`.
    fn check(&self, key: &str, msg: &LabeledEpisode) -> Result<(), (&'static str, String, bool)> {
        msg.verify_with(&self.labeler).map_err(|e| {
            (
                e.reason(),
                format!(
                    "labeled episode `{}` on `{key}`: {e}",
                    msg.episode.id.chars().take(64).collect::<String>()
                ),
                false,
            )
        })?;
        if let Some(actor) = self.keys.actor_of_key(key)
            && actor != msg.actor_id
        {
            return Err((
                "actor_mismatch",
                format!(
                    "labeled episode on `{key}` is for actor `{}`; the labeler publishes each \
                     actor's episodes on that actor's key",
                    msg.actor_id
                ),
                false,
            ));
        }
        check_episode(&msg.episode, &self.limits, self.shape.as_ref(), true)
            .map_err(|bad| (bad.reason, bad.detail, true))
    }

    /// The signed ack of `ids` for `actor`.
    pub fn ack(
        &self,
        learner_id: &str,
        actor: &str,
        ids: Vec<String>,
        replay_len: u64,
    ) -> EpisodeAck {
        EpisodeAck {
            learner_id: learner_id.to_string(),
            actor_id: actor.to_string(),
            episode_ids: ids,
            replay_len,
            signature: Sig::default(),
        }
        .signed(&self.signer)
    }
}

/// Stores one decoded batch and returns the acks to publish, per actor.
pub fn store_batch(
    store: &Mutex<ReplayStore>,
    batch: Vec<(String, Vec<u8>)>,
    metrics: &IngestMetrics,
    guard: &IngestGuard,
) -> BTreeMap<String, Vec<String>> {
    let mut acks: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut store = store.lock().expect("replay lock");
    for (key, bytes) in batch {
        let msg = match LabeledEpisode::decode(&key, &bytes) {
            Ok(m) => m,
            Err(e) => {
                metrics.base.refuse(&key, e.reason(), &e);
                continue;
            }
        };
        if let Err((reason, detail, quarantine)) = guard.check(&key, &msg) {
            if quarantine {
                guard.quarantine.put(&key, reason, &detail, &bytes);
            }
            metrics.base.refuse(&key, reason, &detail);
            continue;
        }
        if let Some(i) = store.index_of(&msg.episode.id) {
            let same = store
                .get(i)
                .map(|stored| episode_digest(&stored.episode) == episode_digest(&msg.episode))
                .unwrap_or(true);
            if !same {
                let detail = format!(
                    "episode `{}` arrived with other content than the stored copy; kept aside, \
                     the stored one stands",
                    msg.episode.id
                );
                metrics.base.refuse(&key, "duplicate_conflict", &detail);
                if guard
                    .quarantine
                    .put(&key, "duplicate_conflict", &detail, &bytes)
                    .is_some()
                {
                    acks.entry(msg.actor_id).or_default().push(msg.episode.id);
                }
                continue;
            }
        }
        match store.append(&msg) {
            Ok(a) => {
                if let Appended::Stored(_) = a {
                    let lag_ms = unix_ms().saturating_sub(msg.finished_unix_ms);
                    metrics.ingest_lag.observe(lag_ms as f64 / 1000.0);
                    metrics
                        .stored
                        .with_label_values(&[
                            msg.episode.task.as_str(),
                            msg.episode.outcome().as_str(),
                        ])
                        .inc();
                }
                acks.entry(msg.actor_id).or_default().push(msg.episode.id);
            }
            Err(e @ ReplayError::Full { .. }) => {
                // At the byte bound: refused, not acked, nothing stored is evicted; the
                // actor's spool keeps the episode and sends it again.
                metrics.base.refuse(&key, "replay_full", &e);
            }
            Err(e) => {
                // A write error (a full disk, a file size limit): not acked, the actor
                // resends; the store cut its log back, so the next append starts clean.
                // Counted, and logged rate-limited (resends of a full disk would flood it).
                metrics.store_errors.inc();
                let detail = format!(
                    "cannot store episode `{}`: {e}; not acked (free space on the replay \
                     store's disk; the actor resends)",
                    msg.episode.id
                );
                metrics.base.refuse(&key, "store_error", &detail);
            }
        }
    }
    acks
}

/// The running ingest.
pub struct Ingest {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Ingest {
    /// Subscribes to `<ns>/episodes/labeled/*` and stores into `store`, acking as
    /// `learner_id`.
    pub fn start(
        session: &zenoh::Session,
        keys: &Keys,
        store: Arc<Mutex<ReplayStore>>,
        learner_id: &str,
        metrics: IngestMetrics,
        guard: IngestGuard,
    ) -> anyhow::Result<Self> {
        use zenoh::Wait;
        let sub = session
            .declare_subscriber(keys.labeled_episodes_all())
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot subscribe to labeled episodes: {e}"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let stop = stop.clone();
            let session = session.clone();
            let keys = keys.clone();
            let learner_id = learner_id.to_string();
            std::thread::Builder::new()
                .name("ingest".into())
                .spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        let first = match sub.recv_timeout(Duration::from_millis(100)) {
                            Ok(Some(s)) => s,
                            Ok(None) => continue,
                            Err(_) => break,
                        };
                        let mut batch = vec![first];
                        while batch.len() < 64 {
                            match sub.try_recv() {
                                Ok(Some(s)) => batch.push(s),
                                _ => break,
                            }
                        }
                        let batch = batch
                            .into_iter()
                            .map(|s| {
                                (
                                    s.key_expr().as_str().to_string(),
                                    s.payload().to_bytes().into_owned(),
                                )
                            })
                            .collect();
                        let acks = store_batch(&store, batch, &metrics, &guard);
                        let replay_len = store.lock().expect("replay lock").len() as u64;
                        for (actor, ids) in acks {
                            let ack = guard.ack(&learner_id, &actor, ids, replay_len);
                            match session
                                .put(keys.ack(&actor), ack.encode())
                                .congestion_control(foresight_common::config::DATA_CONGESTION)
                                .wait()
                            {
                                Ok(()) => metrics.acks.inc(),
                                Err(e) => tracing::warn!("cannot ack to {actor}: {e}"),
                            }
                        }
                    }
                })?
        };
        Ok(Ingest {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for Ingest {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::tests_support::{labeled, labeler_key};

    fn guard(dir: &std::path::Path, m: &ServiceMetrics) -> IngestGuard {
        IngestGuard {
            labeler: Verifier::of(&labeler_key()),
            signer: Arc::new(Signer::from_seed([6; 32])),
            limits: EpisodeLimits::default(),
            shape: None,
            quarantine: Arc::new(Quarantine::open(&dir.join("q"), 1 << 20, m).unwrap()),
            keys: Keys::default(),
        }
    }

    #[test]
    fn batch_stores_dedups_acks_and_refuses() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _) = ReplayStore::open(dir.path(), None).unwrap();
        let store = Mutex::new(store);
        let m = IngestMetrics::new(&ServiceMetrics::new("learner"));
        let g = guard(dir.path(), &m.base);
        let k = "foresight/episodes/labeled/a0";
        let batch = vec![
            (k.to_string(), labeled("e1", 3).encode()),
            (k.to_string(), b"junk".to_vec()),
            (k.to_string(), labeled("e1", 3).encode()),
            (k.to_string(), labeled("e2", 3).encode()),
        ];
        let acks = store_batch(&store, batch, &m, &g);
        assert_eq!(acks["a0"], vec!["e1", "e1", "e2"]);
        assert_eq!(store.lock().unwrap().len(), 2);
        assert_eq!(m.base.refused_count(k, "not_foresight"), 1);
        assert_eq!(
            m.stored.with_label_values(&["cube_stack", "success"]).get(),
            2
        );
        // Stored ones only (not the duplicate); the fixtures finished at unix ms 1, so the lag
        // is the age of the epoch.
        assert_eq!(m.ingest_lag.get_sample_count(), 2);
        let now_s = unix_ms() as f64 / 1000.0;
        assert!((m.ingest_lag.get_sample_sum() - 2.0 * now_s).abs() < 10.0);
    }

    #[test]
    fn unsigned_forged_and_bad_episodes_are_never_stored_or_acked() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _) = ReplayStore::open(dir.path(), None).unwrap();
        let store = Mutex::new(store);
        let m = IngestMetrics::new(&ServiceMetrics::new("learner"));
        let g = guard(dir.path(), &m.base);
        let k = "foresight/episodes/labeled/a0";
        let mut unsigned = labeled("u1", 3);
        unsigned.signature = Sig::default();
        let rogue = labeled("r1", 3).signed(&Signer::from_seed([66; 32]));
        let mut relabeled = labeled("f1", 3);
        relabeled.episode.labels.as_mut().unwrap().y = vec![0.0; 3];
        let mut nan = labeled("n1", 3);
        nan.episode.labels.as_mut().unwrap().y[1] = f32::NAN;
        let nan = nan.signed(&labeler_key());
        let mut huge = labeled("h1", 3);
        huge.episode.steps[0].obs[0] = 3e38;
        let huge = huge.signed(&labeler_key());
        let batch = vec![
            (k.to_string(), unsigned.encode()),
            (k.to_string(), rogue.encode()),
            (k.to_string(), relabeled.encode()),
            (k.to_string(), nan.encode()),
            (k.to_string(), huge.encode()),
            (
                "foresight/episodes/labeled/a9".to_string(),
                labeled("m1", 3).encode(),
            ),
        ];
        let acks = store_batch(&store, batch, &m, &g);
        assert!(acks.is_empty(), "{acks:?}");
        assert_eq!(store.lock().unwrap().len(), 0);
        for reason in [
            "unsigned",
            "unknown_signer",
            "bad_signature",
            "bad_labels",
            "out_of_range",
        ] {
            assert_eq!(m.base.refused_count(k, reason), 1, "{reason}");
        }
        assert_eq!(
            m.base
                .refused_count("foresight/episodes/labeled/a9", "actor_mismatch"),
            1
        );
        assert_eq!(
            g.quarantine.count(),
            2,
            "the content failures are kept aside"
        );

        // Same id, other content: kept aside and acked; the stored copy stands.
        store_batch(
            &store,
            vec![(k.to_string(), labeled("d1", 3).encode())],
            &m,
            &g,
        );
        let mut other = labeled("d1", 3);
        other.episode.steps[0].obs[0] = 9.0;
        let other = other.signed(&labeler_key());
        let acks = store_batch(&store, vec![(k.to_string(), other.encode())], &m, &g);
        assert_eq!(acks["a0"], vec!["d1"]);
        assert_eq!(m.base.refused_count(k, "duplicate_conflict"), 1);
        assert_eq!(g.quarantine.count(), 3);
        let s = store.lock().unwrap();
        assert_eq!(s.len(), 1);
        assert_eq!(s.get(0).unwrap().episode.steps[0].obs[0], 0.0);

        let ack = g.ack("learner", "a0", vec!["d1".into()], 1);
        ack.verify_with(&Verifier::of(&Signer::from_seed([6; 32])))
            .unwrap();
    }
}
