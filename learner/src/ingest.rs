//! Online ingest: labeled episodes from Zenoh into the replay store, then acks to their actors.
//!
//! The ack for an episode is published only after [`ReplayStore::append`] returned, i.e. after
//! the record was fsynced, so an actor deletes nothing the learner could still lose. A
//! duplicate (an actor resending because an ack was lost) is acked again and not stored twice.
//! Payloads that don't decode are counted and dropped; a store error is logged and not acked,
//! so the actor sends the episode again.

use crate::replay::{Appended, ReplayStore};
use foresight_common::metrics::ServiceMetrics;
use foresight_common::protocol::{EpisodeAck, Keys, LabeledEpisode, WireMessage, unix_ms};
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

/// Stores one decoded batch and returns the acks to publish, per actor.
pub fn store_batch(
    store: &Mutex<ReplayStore>,
    batch: Vec<(String, Vec<u8>)>,
    metrics: &IngestMetrics,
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
            Err(e) => {
                metrics.store_errors.inc();
                tracing::error!("cannot store episode `{}`: {e}; not acked", msg.episode.id);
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
    ) -> anyhow::Result<Self> {
        use zenoh::Wait;
        use zenoh::qos::CongestionControl;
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
                        let acks = store_batch(&store, batch, &metrics);
                        let replay_len = store.lock().expect("replay lock").len() as u64;
                        for (actor, ids) in acks {
                            let ack = EpisodeAck {
                                learner_id: learner_id.clone(),
                                episode_ids: ids,
                                replay_len,
                            };
                            match session
                                .put(keys.ack(&actor), ack.encode())
                                .congestion_control(CongestionControl::Block)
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
    use crate::replay::tests_support::labeled;

    #[test]
    fn batch_stores_dedups_acks_and_refuses() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _) = ReplayStore::open(dir.path(), None).unwrap();
        let store = Mutex::new(store);
        let m = IngestMetrics::new(&ServiceMetrics::new("learner"));
        let k = "foresight/episodes/labeled/a0";
        let batch = vec![
            (k.to_string(), labeled("e1", 3).encode()),
            (k.to_string(), b"junk".to_vec()),
            (k.to_string(), labeled("e1", 3).encode()),
            (k.to_string(), labeled("e2", 3).encode()),
        ];
        let acks = store_batch(&store, batch, &m);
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
}
