//! The actor's spool: no finished episode is lost.
//!
//! 1. [`Spool::put`] writes the episode (as its [`RawEpisode`] wire message) to the actor's own
//!    disk, fsyncs the file and the directory, and only then returns.
//! 2. The sender publishes it on `<ns>/episodes/raw/<actor>` and again with exponential
//!    backoff (plus jitter) until an [`EpisodeAck`] for its id arrives on `<ns>/ack/<actor>`.
//! 3. [`Spool::ack`] deletes the file (and fsyncs the directory).
//!
//! On restart [`Spool::open`] finds every pending file and sends them all again. A file that
//! can't be read back is renamed `*.bad`, logged and counted, never deleted.
//!
//! Bounded (docs/security.md):
//! - a byte quota ([`Spool::set_quota`], `spool_max_bytes`): at or over it [`Spool::is_full`]
//!   is true and `foresight_spool_full` is 1, and the actor pauses rollouts until acks bring
//!   it under. A finished episode is always written (the quota may be passed by one episode),
//!   so nothing is lost;
//! - a resend window: at most `resend_bytes_per_s` bytes are published per second, read
//!   outside the spool lock, so a learner back after an outage is not flooded;
//! - an ack is acted on only when it carries a valid signature by the pinned learner key and
//!   names this actor; anything else is refused and counted, and deletes nothing.

use foresight_common::durable::{remove_durable, remove_temp_files, write_atomic};
use foresight_common::episode::Episode;
use foresight_common::metrics::ServiceMetrics;
use foresight_common::protocol::{
    EpisodeAck, Keys, RawEpisode, SignedMessage, WireMessage, hex, sha256, validate_key_chunk,
};
use foresight_common::signing::Verifier;
use prometheus::{IntCounter, IntGauge};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Retry schedule: `initial`, then times `multiplier` per attempt, capped at `max`, each delay
/// stretched by a random factor in `[1, 1 + jitter]` so that actors don't resend in lockstep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Backoff {
    pub initial: Duration,
    pub max: Duration,
    pub multiplier: f64,
    pub jitter: f64,
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff {
            initial: Duration::from_millis(500),
            max: Duration::from_secs(10),
            multiplier: 2.0,
            jitter: 0.2,
        }
    }
}

impl Backoff {
    /// The delay before attempt `attempt + 1`, given a uniform sample `u` in [0, 1).
    pub fn delay(&self, attempt: u32, u: f64) -> Duration {
        let base = self.initial.as_secs_f64() * self.multiplier.max(1.0).powi(attempt as i32);
        let capped = base.min(self.max.as_secs_f64());
        Duration::from_secs_f64(capped * (1.0 + self.jitter.max(0.0) * u.clamp(0.0, 1.0)))
    }
}

/// The spool's metrics.
#[derive(Clone)]
pub struct SpoolMetrics {
    /// `foresight_spool_depth`: episodes waiting for an ack.
    pub depth: IntGauge,
    /// `foresight_spool_sends_total`: publications, first sends and retries.
    pub sends: IntCounter,
    /// `foresight_spool_retries_total`: publications after the first.
    pub retries: IntCounter,
    /// `foresight_spool_acked_total`: episodes acked and deleted.
    pub acked: IntCounter,
    /// `foresight_spool_bad_files_total`: spool files that could not be read back.
    pub bad_files: IntCounter,
    /// `foresight_spool_bytes`: bytes of the episodes waiting for an ack.
    pub bytes: IntGauge,
    /// `foresight_spool_full`: 1 while the spool is at its byte quota (rollouts paused).
    pub full: IntGauge,
    /// `foresight_spool_write_errors_total`: writes that failed (a full disk), every try
    /// counted; the actor keeps the episode in memory and tries again.
    pub write_errors: IntCounter,
    /// `foresight_spool_write_failing`: 1 while the last write failed (rollouts paused).
    pub write_failing: IntGauge,
}

impl SpoolMetrics {
    pub fn new(m: &ServiceMetrics) -> Self {
        SpoolMetrics {
            depth: m.int_gauge(
                "foresight_spool_depth",
                "Episodes on disk waiting for an ack",
            ),
            sends: m.counter(
                "foresight_spool_sends_total",
                "Episode publications, retries included",
            ),
            retries: m.counter(
                "foresight_spool_retries_total",
                "Episode publications after the first",
            ),
            acked: m.counter(
                "foresight_spool_acked_total",
                "Episodes acked by the learner and deleted",
            ),
            bad_files: m.counter(
                "foresight_spool_bad_files_total",
                "Spool files that could not be read back (renamed *.bad, kept)",
            ),
            bytes: m.int_gauge(
                "foresight_spool_bytes",
                "Bytes of the episodes on disk waiting for an ack",
            ),
            full: m.int_gauge(
                "foresight_spool_full",
                "1 while the spool is at its byte quota and the actor pauses rollouts",
            ),
            write_errors: m.counter(
                "foresight_spool_write_errors_total",
                "Spool writes of finished episodes that failed (full disk); each is tried again",
            ),
            write_failing: m.int_gauge(
                "foresight_spool_write_failing",
                "1 while the spool cannot write (full disk): rollouts paused, resends and acks go on",
            ),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SpoolError {
    #[error(
        "spool {path}: {source}; check that the spool directory is on a writable disk with free space"
    )]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}")]
    Invalid(String),
}

#[derive(Debug, Clone)]
struct Pending {
    path: PathBuf,
    bytes: u64,
    attempts: u32,
    next_attempt: Instant,
}

/// The default spool byte quota (1 GiB).
pub const DEFAULT_SPOOL_MAX_BYTES: u64 = 1 << 30;

/// The on-disk spool of one actor.
pub struct Spool {
    dir: PathBuf,
    actor_id: String,
    backoff: Backoff,
    pending: BTreeMap<String, Pending>,
    metrics: Option<SpoolMetrics>,
    rng: u64,
    bytes: u64,
    max_bytes: u64,
}

fn file_for(dir: &Path, id: &str) -> PathBuf {
    dir.join(format!("{}.ep", hex(&sha256(id.as_bytes()))))
}

impl Spool {
    /// Opens the spool in `dir` (created if absent) for `actor_id`; every episode found there
    /// is pending and due at once.
    pub fn open(
        dir: &Path,
        actor_id: &str,
        backoff: Backoff,
        metrics: Option<SpoolMetrics>,
    ) -> Result<Self, SpoolError> {
        validate_key_chunk("actor_id", actor_id).map_err(SpoolError::Invalid)?;
        let io = |source| SpoolError::Io {
            path: dir.display().to_string(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        remove_temp_files(dir).map_err(io)?;
        let now = Instant::now();
        let mut pending = BTreeMap::new();
        let mut names: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(io)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "ep"))
            .collect();
        names.sort();
        for path in names {
            let key = path.display().to_string();
            let decoded = std::fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|b| RawEpisode::decode(&key, &b).map_err(|e| e.to_string()));
            match decoded {
                Ok(raw) => {
                    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
                    pending.insert(
                        raw.episode.id.clone(),
                        Pending {
                            path,
                            bytes,
                            attempts: 0,
                            next_attempt: now,
                        },
                    );
                }
                Err(e) => {
                    let bad = path.with_extension("bad");
                    tracing::error!(
                        "spool file {key} can't be read back ({e}); kept as {}",
                        bad.display()
                    );
                    let _ = std::fs::rename(&path, &bad);
                    if let Some(m) = &metrics {
                        m.bad_files.inc();
                    }
                }
            }
        }
        if !pending.is_empty() {
            tracing::info!(
                "spool {}: {} episodes pending from before, sending them again",
                dir.display(),
                pending.len()
            );
        }
        let seed =
            now.elapsed().as_nanos() as u64 ^ std::process::id() as u64 ^ 0x9e37_79b9_7f4a_7c15;
        let bytes = pending.values().map(|p| p.bytes).sum();
        let spool = Spool {
            dir: dir.to_path_buf(),
            actor_id: actor_id.to_string(),
            backoff,
            pending,
            metrics,
            rng: seed | 1,
            bytes,
            max_bytes: DEFAULT_SPOOL_MAX_BYTES,
        };
        spool.update_depth();
        Ok(spool)
    }

    /// Sets the byte quota (at least 1).
    pub fn set_quota(&mut self, max_bytes: u64) {
        self.max_bytes = max_bytes.max(1);
        self.update_depth();
    }

    /// Bytes of the pending episodes.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// True at or over the byte quota: the actor should not start another episode.
    pub fn is_full(&self) -> bool {
        self.bytes >= self.max_bytes
    }

    fn update_depth(&self) {
        if let Some(m) = &self.metrics {
            m.depth.set(self.pending.len() as i64);
            m.bytes.set(self.bytes as i64);
            m.full.set(self.is_full() as i64);
        }
    }

    fn uniform(&mut self) -> f64 {
        // xorshift64*: jitter only, no statistical demands.
        self.rng ^= self.rng >> 12;
        self.rng ^= self.rng << 25;
        self.rng ^= self.rng >> 27;
        (self.rng.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn actor_id(&self) -> &str {
        &self.actor_id
    }

    /// Episodes waiting for an ack.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// Ids waiting for an ack, sorted.
    pub fn pending_ids(&self) -> Vec<String> {
        self.pending.keys().cloned().collect()
    }

    /// Writes `episode` durably; it is due for sending at once. Putting an id that is already
    /// pending replaces nothing and returns Ok (ids are unique per episode).
    pub fn put(&mut self, episode: &Episode) -> Result<(), SpoolError> {
        if self.pending.contains_key(&episode.id) {
            return Ok(());
        }
        let msg = RawEpisode {
            actor_id: self.actor_id.clone(),
            episode: episode.clone(),
            finished_unix_ms: foresight_common::protocol::unix_ms(),
        };
        msg.validate().map_err(SpoolError::Invalid)?;
        let path = file_for(&self.dir, &episode.id);
        let bytes = msg.encode();
        if let Err(source) = write_atomic(&path, &bytes) {
            if let Some(m) = &self.metrics {
                m.write_errors.inc();
                m.write_failing.set(1);
            }
            return Err(SpoolError::Io {
                path: path.display().to_string(),
                source,
            });
        }
        if let Some(m) = &self.metrics {
            m.write_failing.set(0);
        }
        self.bytes += bytes.len() as u64;
        self.pending.insert(
            episode.id.clone(),
            Pending {
                path,
                bytes: bytes.len() as u64,
                attempts: 0,
                next_attempt: Instant::now(),
            },
        );
        self.update_depth();
        Ok(())
    }

    /// The episodes due at `now`, as `(id, payload)`, and reschedules each with the backoff.
    /// A file that vanished or can't be read any more is dropped from the pending set with an
    /// error log (it was acked by another process or the disk failed).
    pub fn take_due(&mut self, now: Instant) -> Vec<(String, Vec<u8>)> {
        let due = self.take_due_window(now, u64::MAX);
        let mut out = Vec::with_capacity(due.len());
        for (id, path) in due {
            match std::fs::read(&path) {
                Ok(bytes) => out.push((id, bytes)),
                Err(e) => self.unreadable(&id, &path, &e, now),
            }
        }
        out
    }

    /// Like [`Spool::take_due`], but at most `max_bytes` of episodes (at least one when any is
    /// due), returned as paths to read outside the spool lock; the rest stay due.
    pub fn take_due_window(&mut self, now: Instant, max_bytes: u64) -> Vec<(String, PathBuf)> {
        let mut due = Vec::new();
        let mut total = 0u64;
        for (id, p) in &self.pending {
            if p.next_attempt > now {
                continue;
            }
            if !due.is_empty() && total.saturating_add(p.bytes) > max_bytes {
                break;
            }
            total = total.saturating_add(p.bytes);
            due.push(id.clone());
        }
        let mut out = Vec::with_capacity(due.len());
        for id in due {
            let u = self.uniform();
            let Some(p) = self.pending.get_mut(&id) else {
                continue;
            };
            if let Some(m) = &self.metrics {
                m.sends.inc();
                if p.attempts > 0 {
                    m.retries.inc();
                }
            }
            p.next_attempt = now + self.backoff.delay(p.attempts, u);
            p.attempts = p.attempts.saturating_add(1);
            out.push((id, p.path.clone()));
        }
        out
    }

    /// A due file could not be read: retried after the longest backoff.
    fn unreadable(&mut self, id: &str, path: &Path, e: &std::io::Error, now: Instant) {
        tracing::error!(
            "spool file {} of episode `{id}` can't be read: {e}",
            path.display()
        );
        if let Some(p) = self.pending.get_mut(id) {
            p.next_attempt = now + self.backoff.max;
        }
    }

    /// When the next episode is due, if any is pending.
    pub fn next_due(&self) -> Option<Instant> {
        self.pending.values().map(|p| p.next_attempt).min()
    }

    /// How many times `id` was sent so far.
    pub fn attempts(&self, id: &str) -> Option<u32> {
        self.pending.get(id).map(|p| p.attempts)
    }

    /// The learner stored `id`: delete its file. Returns whether it was pending.
    pub fn ack(&mut self, id: &str) -> Result<bool, SpoolError> {
        let Some(p) = self.pending.get(id) else {
            return Ok(false);
        };
        remove_durable(&p.path).map_err(|source| SpoolError::Io {
            path: p.path.display().to_string(),
            source,
        })?;
        if let Some(p) = self.pending.remove(id) {
            self.bytes = self.bytes.saturating_sub(p.bytes);
        }
        if let Some(m) = &self.metrics {
            m.acked.inc();
        }
        self.update_depth();
        Ok(true)
    }
}

struct Shared {
    spool: Mutex<Spool>,
    wake: Condvar,
    stop: AtomicBool,
    resend_bytes_per_s: u64,
}

/// The default resend window: bytes published per second at most (16 MiB).
pub const DEFAULT_RESEND_BYTES_PER_S: u64 = 16 << 20;

/// A spool with its sender running over Zenoh: `put` episodes, the sender does the rest.
pub struct SpoolSender {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    _ack_sub: zenoh::pubsub::Subscriber<()>,
}

impl SpoolSender {
    /// Starts sending `spool`'s episodes on `session` and listening for acks signed by
    /// `learner`, publishing at most [`DEFAULT_RESEND_BYTES_PER_S`]. `base` counts refused
    /// ack payloads.
    pub fn start(
        session: &zenoh::Session,
        keys: &Keys,
        spool: Spool,
        base: &ServiceMetrics,
        learner: Verifier,
    ) -> anyhow::Result<Self> {
        Self::start_with(
            session,
            keys,
            spool,
            base,
            learner,
            DEFAULT_RESEND_BYTES_PER_S,
        )
    }

    /// [`SpoolSender::start`] with a resend window of `resend_bytes_per_s`.
    pub fn start_with(
        session: &zenoh::Session,
        keys: &Keys,
        spool: Spool,
        base: &ServiceMetrics,
        learner: Verifier,
        resend_bytes_per_s: u64,
    ) -> anyhow::Result<Self> {
        use zenoh::Wait;
        let actor = spool.actor_id().to_string();
        let shared = Arc::new(Shared {
            spool: Mutex::new(spool),
            wake: Condvar::new(),
            stop: AtomicBool::new(false),
            resend_bytes_per_s: resend_bytes_per_s.max(1),
        });
        let ack_key = keys.ack(&actor);
        let ack_sub = {
            let shared = shared.clone();
            let base = base.clone();
            session
                .declare_subscriber(&ack_key)
                .callback(move |sample| {
                    let key = sample.key_expr().as_str().to_string();
                    let ack = match EpisodeAck::decode(&key, &sample.payload().to_bytes()) {
                        Ok(ack) => ack,
                        Err(e) => return base.refuse(&key, e.reason(), &e),
                    };
                    if let Err(e) = ack.verify_with(&learner) {
                        return base.refuse(
                            &key,
                            e.reason(),
                            &format!(
                                "ack of {} episodes on `{key}`: {e}; nothing deleted",
                                ack.episode_ids.len()
                            ),
                        );
                    }
                    let mut spool = shared.spool.lock().expect("spool lock");
                    if ack.actor_id != spool.actor_id() {
                        return base.refuse(
                            &key,
                            "actor_mismatch",
                            &format!(
                                "ack on `{key}` is for actor `{}`; nothing deleted",
                                ack.actor_id
                            ),
                        );
                    }
                    for id in &ack.episode_ids {
                        if let Err(e) = spool.ack(id) {
                            tracing::error!("cannot delete acked episode `{id}`: {e}");
                        }
                    }
                    drop(spool);
                    shared.wake.notify_all();
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("cannot subscribe to {ack_key}: {e}"))?
        };
        let raw_key = keys.raw_episode(&actor);
        let thread = {
            let shared = shared.clone();
            let session = session.clone();
            std::thread::Builder::new()
                .name(format!("spool-{actor}"))
                .spawn(move || send_loop(&shared, &session, &raw_key))?
        };
        Ok(SpoolSender {
            shared,
            thread: Some(thread),
            _ack_sub: ack_sub,
        })
    }

    /// Writes `episode` to disk (durably) and wakes the sender.
    pub fn put(&self, episode: &Episode) -> Result<(), SpoolError> {
        self.shared.spool.lock().expect("spool lock").put(episode)?;
        self.shared.wake.notify_one();
        Ok(())
    }

    /// Episodes waiting for an ack.
    pub fn depth(&self) -> usize {
        self.shared.spool.lock().expect("spool lock").len()
    }

    /// Bytes waiting for an ack.
    pub fn bytes(&self) -> u64 {
        self.shared.spool.lock().expect("spool lock").bytes()
    }

    /// True while the spool is at its byte quota.
    pub fn is_full(&self) -> bool {
        self.shared.spool.lock().expect("spool lock").is_full()
    }

    /// Waits until the spool is under its quota, `stop` is set or `timeout` passes; returns
    /// whether it is under its quota.
    pub fn wait_not_full(&self, stop: &AtomicBool, timeout: Duration) -> bool {
        let end = Instant::now() + timeout;
        let mut spool = self.shared.spool.lock().expect("spool lock");
        while spool.is_full() && !stop.load(Ordering::Relaxed) {
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            spool = self
                .shared
                .wake
                .wait_timeout(spool, left.min(Duration::from_millis(100)))
                .expect("spool lock")
                .0;
        }
        !spool.is_full()
    }

    /// Ids waiting for an ack.
    pub fn pending_ids(&self) -> Vec<String> {
        self.shared.spool.lock().expect("spool lock").pending_ids()
    }

    /// Waits until the spool is empty or `timeout` passes; returns whether it is empty.
    pub fn wait_empty(&self, timeout: Duration) -> bool {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if self.depth() == 0 {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.depth() == 0
    }

    /// Stops sending; pending episodes stay on disk for the next start.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.shared.wake.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for SpoolSender {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn send_loop(shared: &Shared, session: &zenoh::Session, raw_key: &str) {
    use zenoh::Wait;
    // The resend window: at most `resend_bytes_per_s` per one-second window.
    let mut window = (Instant::now(), 0u64);
    while !shared.stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if now.duration_since(window.0) >= Duration::from_secs(1) {
            window = (now, 0);
        }
        let budget = shared.resend_bytes_per_s.saturating_sub(window.1);
        if budget == 0 {
            let left = (window.0 + Duration::from_secs(1)).saturating_duration_since(now);
            std::thread::sleep(left.min(Duration::from_millis(100)));
            continue;
        }
        let due = {
            let mut spool = shared.spool.lock().expect("spool lock");
            let due = spool.take_due_window(now, budget);
            if due.is_empty() {
                let wait = spool
                    .next_due()
                    .map(|t| t.saturating_duration_since(now))
                    .unwrap_or(Duration::from_millis(500))
                    .clamp(Duration::from_millis(5), Duration::from_millis(500));
                let _ = shared.wake.wait_timeout(spool, wait).expect("spool lock");
                continue;
            }
            due
        };
        for (id, path) in due {
            // Read outside the lock; a file acked meanwhile is simply gone.
            let bytes = match std::fs::read(&path) {
                Ok(b) => b,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                Err(e) => {
                    let mut spool = shared.spool.lock().expect("spool lock");
                    spool.unreadable(&id, &path, &e, Instant::now());
                    continue;
                }
            };
            window.1 = window.1.saturating_add(bytes.len() as u64);
            if let Err(e) = session
                .put(raw_key, bytes)
                .congestion_control(foresight_common::config::DATA_CONGESTION)
                .wait()
            {
                // It stays pending and is retried on schedule.
                tracing::warn!("cannot publish episode `{id}` on {raw_key}: {e}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use foresight_common::episode::{EPISODE_SCHEMA_VERSION, EpisodeSource, EpisodeStep};

    pub(crate) fn episode(id: &str) -> Episode {
        Episode {
            schema_version: EPISODE_SCHEMA_VERSION,
            id: id.into(),
            task: "cube_stack".into(),
            instruction: "stack".into(),
            seed: 1,
            source: EpisodeSource::Policy {
                actor_id: "a0".into(),
                policy_version: 0,
                k: 5,
            },
            control_hz: 10.0,
            num_stages: 2,
            steps: vec![
                EpisodeStep {
                    obs: vec![1.0; 4],
                    action: vec![0.0; 2],
                    privileged: vec![],
                };
                3
            ],
            stage_events: vec![],
            decisions: vec![],
            labels: None,
        }
    }

    fn fast() -> Backoff {
        Backoff {
            initial: Duration::from_millis(100),
            max: Duration::from_millis(800),
            multiplier: 2.0,
            jitter: 0.0,
        }
    }

    #[test]
    fn backoff_grows_and_caps() {
        let b = fast();
        assert_eq!(b.delay(0, 0.5), Duration::from_millis(100));
        assert_eq!(b.delay(1, 0.5), Duration::from_millis(200));
        assert_eq!(b.delay(3, 0.5), Duration::from_millis(800));
        assert_eq!(b.delay(30, 0.5), Duration::from_millis(800));
        let j = Backoff { jitter: 0.5, ..b };
        assert_eq!(j.delay(0, 1.0), Duration::from_millis(150));
    }

    #[test]
    fn put_send_retry_ack_and_restart() {
        let dir = tempfile::tempdir().unwrap();
        let m = SpoolMetrics::new(&ServiceMetrics::new("actor"));
        let mut s = Spool::open(dir.path(), "a0", fast(), Some(m.clone())).unwrap();
        s.put(&episode("e1")).unwrap();
        s.put(&episode("e2")).unwrap();
        s.put(&episode("e2")).unwrap();
        assert_eq!(m.depth.get(), 2);
        let t0 = Instant::now();
        let sent = s.take_due(t0);
        assert_eq!(sent.len(), 2);
        let raw = RawEpisode::decode("k", &sent[0].1).unwrap();
        assert_eq!(raw.actor_id, "a0");
        assert_eq!(raw.episode, episode("e1"));
        // Not due again before the backoff.
        assert!(s.take_due(t0 + Duration::from_millis(50)).is_empty());
        assert_eq!(s.take_due(t0 + Duration::from_millis(100)).len(), 2);
        // Second retry waits 200 ms more.
        assert!(s.take_due(t0 + Duration::from_millis(250)).is_empty());
        assert_eq!(s.take_due(t0 + Duration::from_millis(300)).len(), 2);
        assert_eq!(s.attempts("e1"), Some(3));
        assert_eq!(m.sends.get(), 6);
        assert_eq!(m.retries.get(), 4);

        assert!(s.ack("e1").unwrap());
        assert!(!s.ack("e1").unwrap());
        assert!(!s.ack("never").unwrap());
        assert_eq!(s.pending_ids(), vec!["e2".to_string()]);
        assert_eq!(m.acked.get(), 1);
        drop(s);

        // Restart: e2 is still there and due at once; e1 is gone for good.
        let mut s = Spool::open(dir.path(), "a0", fast(), None).unwrap();
        assert_eq!(s.pending_ids(), vec!["e2".to_string()]);
        let sent = s.take_due(Instant::now());
        assert_eq!(sent.len(), 1);
        assert_eq!(sent[0].0, "e2");
    }

    #[test]
    fn quota_marks_full_and_acks_drain_it() {
        let dir = tempfile::tempdir().unwrap();
        let m = SpoolMetrics::new(&ServiceMetrics::new("actor"));
        let mut s = Spool::open(dir.path(), "a0", fast(), Some(m.clone())).unwrap();
        s.put(&episode("q0")).unwrap();
        let one = s.bytes();
        assert!(one > 0);
        s.set_quota(2 * one + 1);
        s.put(&episode("q1")).unwrap();
        assert!(!s.is_full());
        s.put(&episode("q2")).unwrap();
        assert!(s.is_full(), "three episodes exceed a quota of two");
        assert_eq!(m.full.get(), 1);
        assert_eq!(m.bytes.get() as u64, 3 * one);
        // The window: one episode's bytes take one episode, the rest stay due.
        let t = Instant::now();
        assert_eq!(s.take_due_window(t, one).len(), 1);
        assert_eq!(s.take_due_window(t, 2 * one).len(), 2);
        assert!(s.take_due_window(t, u64::MAX).is_empty());
        s.ack("q0").unwrap();
        s.ack("q1").unwrap();
        assert!(!s.is_full());
        assert_eq!(m.full.get(), 0);
        drop(s);
        let s = Spool::open(dir.path(), "a0", fast(), None).unwrap();
        assert_eq!(s.bytes(), one, "bytes counted again on open");
    }

    #[test]
    fn leftovers_and_bad_files_are_handled() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut s = Spool::open(dir.path(), "a0", fast(), None).unwrap();
            s.put(&episode("good")).unwrap();
        }
        std::fs::write(dir.path().join(".x.ep.1.tmp"), b"half").unwrap();
        std::fs::write(dir.path().join("deadbeef.ep"), b"garbage").unwrap();
        let m = SpoolMetrics::new(&ServiceMetrics::new("actor"));
        let s = Spool::open(dir.path(), "a0", fast(), Some(m.clone())).unwrap();
        assert_eq!(s.pending_ids(), vec!["good".to_string()]);
        assert_eq!(m.bad_files.get(), 1);
        assert!(dir.path().join("deadbeef.bad").exists(), "bad file kept");
        assert!(!dir.path().join(".x.ep.1.tmp").exists());
    }

    #[test]
    fn invalid_actor_and_episode_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        assert!(Spool::open(dir.path(), "a/b", fast(), None).is_err());
        let mut s = Spool::open(dir.path(), "a0", fast(), None).unwrap();
        let mut e = episode("");
        assert!(s.put(&e).is_err());
        e.id = "x".into();
        e.schema_version = 99;
        assert!(s.put(&e).is_err());
        assert!(s.is_empty());
    }
}
