//! The labeler service: subscribes to raw episodes, labels them, publishes labeled episodes.
//!
//! - A payload that does not decode is counted in `foresight_refused_messages_total` and
//!   dropped; the service never stops for bad input.
//! - An episode that can't be labeled (no stage events and no annotation, or a label source
//!   that is invalid) is written to the hold directory, counted and logged, and retried every
//!   `rescan_s` against the annotation directory; it is never dropped. Its actor keeps it too,
//!   since no ack comes for it.
//! - Idempotent by episode id: a duplicate raw episode (an actor retrying because the ack has
//!   not reached it yet) is answered by republishing the labeled episode from a bounded cache,
//!   which the learner deduplicates. The same id with other content is not a resend: it is
//!   quarantined (`duplicate_conflict`) and not labeled.
//! - Every raw episode passes [`check_episode`] against the configured limits before it is
//!   labeled (so `num_stages = 2^28` is refused before any allocation); one that fails is
//!   quarantined to `quarantine_dir`, counted by reason, and never labeled or acked.
//! - Every labeled episode is signed with the labeler's key (`signing_key`); the learner
//!   accepts labeled episodes signed by that key only.
//! - Bounded by bytes: the hold directory by `hold_max_bytes` (an episode that would pass it
//!   is not held, counted as `hold_full`; nothing held is evicted and the actor keeps it), the
//!   duplicate cache by `dedup_cache_max_bytes` as well as by `dedup_cache` entries. An
//!   episode's size is its payload's length, taken once when it arrives.

use crate::annotation::AnnotationDir;
use crate::config::LabelerConfig;
use crate::label::{LabelOutcome, label_in_place};
use foresight_common::durable::{remove_durable, remove_temp_files, write_atomic};
use foresight_common::metrics::{ServiceMetrics, latency_buckets};
use foresight_common::protocol::{
    Keys, LabeledEpisode, RawEpisode, SignedMessage, StatusMsg, WireMessage, episode_digest, hex,
    sha256, unix_ms,
};
use foresight_common::quarantine::Quarantine;
use foresight_common::signing::{Sig, Signer};
use foresight_common::validate::{EpisodeLimits, check_episode};
use prometheus::{Histogram, IntCounter, IntCounterVec, IntGauge};
use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The labeler's metrics, registered in one place.
#[derive(Clone)]
pub struct LabelerMetrics {
    pub base: ServiceMetrics,
    /// `foresight_labeler_episodes_total{task,source,outcome}`: episodes labeled and published.
    pub labeled: IntCounterVec,
    /// `foresight_labeler_stage_completed_total{task,stage}`: stages completed in labeled
    /// episodes.
    pub stage_completed: IntCounterVec,
    /// `foresight_labeler_unlabeled_total{reason}`: arrivals that were held.
    pub unlabeled: IntCounterVec,
    /// `foresight_labeler_held_episodes`: episodes in the hold directory now.
    pub held: IntGauge,
    /// `foresight_labeler_held_bytes`: bytes of the episodes in the hold directory.
    pub held_bytes: IntGauge,
    /// `foresight_labeler_cache_bytes`: bytes of labeled payloads in the duplicate cache.
    pub cache_bytes: IntGauge,
    /// `foresight_labeler_duplicates_total`: raw episodes seen before, answered from cache.
    pub duplicates: IntCounter,
    /// `foresight_labeler_published_total`: labeled messages published (duplicates included).
    pub published: IntCounter,
    /// `foresight_labeler_label_seconds`: time to decode, label and encode one episode.
    pub label_seconds: Histogram,
}

impl LabelerMetrics {
    pub fn new(base: ServiceMetrics) -> Self {
        LabelerMetrics {
            labeled: base.counter_vec(
                "foresight_labeler_episodes_total",
                "Episodes labeled and published, by task, label source and outcome",
                &["task", "source", "outcome"],
            ),
            stage_completed: base.counter_vec(
                "foresight_labeler_stage_completed_total",
                "Stages completed in labeled episodes, by task and stage",
                &["task", "stage"],
            ),
            unlabeled: base.counter_vec(
                "foresight_labeler_unlabeled_total",
                "Episodes held because they could not be labeled, by reason",
                &["reason"],
            ),
            held: base.int_gauge(
                "foresight_labeler_held_episodes",
                "Episodes waiting in the hold directory for labels",
            ),
            held_bytes: base.int_gauge(
                "foresight_labeler_held_bytes",
                "Bytes of the episodes waiting in the hold directory (bounded by hold_max_bytes)",
            ),
            cache_bytes: base.int_gauge(
                "foresight_labeler_cache_bytes",
                "Bytes of labeled payloads in the duplicate cache (bounded by dedup_cache_max_bytes)",
            ),
            duplicates: base.counter(
                "foresight_labeler_duplicates_total",
                "Raw episodes received again, republished from the cache",
            ),
            published: base.counter(
                "foresight_labeler_published_total",
                "Labeled episode messages published, duplicates included",
            ),
            label_seconds: base.histogram(
                "foresight_labeler_label_seconds",
                "Time to decode, label and encode one raw episode",
                latency_buckets(),
            ),
            base,
        }
    }
}

/// A message to publish.
#[derive(Debug, Clone, PartialEq)]
pub struct Publish {
    pub key: String,
    pub payload: Vec<u8>,
}

/// What became of one raw payload.
#[derive(Debug, Clone, PartialEq)]
pub enum Handled {
    /// Labeled for the first time; publish this.
    Labeled(Publish),
    /// Seen before; publish the cached labeled episode again.
    Duplicate(Publish),
    /// Could not be labeled; kept in the hold directory.
    Held { episode_id: String, reason: String },
    /// Could not be labeled and could not be held (disk error, or the hold directory at its
    /// byte bound); the actor still has it and will send it again.
    NotHeld { episode_id: String, error: String },
    /// Not a valid raw episode; counted and dropped.
    Refused { reason: &'static str },
    /// Decoded, but its content is out of bounds (or conflicts with an episode of the same id
    /// seen before); counted and kept in the quarantine directory.
    Quarantined { reason: &'static str },
}

/// The labeler's state, without any networking: feed it payloads, publish what it returns.
pub struct LabelerCore {
    keys: Keys,
    annotations: Option<AnnotationDir>,
    hold_dir: PathBuf,
    cache_cap: usize,
    cache_max_bytes: u64,
    cache_bytes: u64,
    hold_max_bytes: u64,
    held_bytes: u64,
    cache_order: VecDeque<String>,
    /// Episode id -> (digest of the raw episode, what was published for it).
    cache: HashMap<String, ([u8; 32], Publish)>,
    limits: EpisodeLimits,
    signer: Signer,
    quarantine: Quarantine,
    pub metrics: LabelerMetrics,
}

fn hold_path(dir: &Path, episode_id: &str) -> PathBuf {
    dir.join(format!("{}.raw", hex(&sha256(episode_id.as_bytes()))))
}

impl LabelerCore {
    /// The labeler's state for `cfg`, signing with `signer` (the key of `cfg.signing_key`).
    pub fn new(
        cfg: &LabelerConfig,
        metrics: LabelerMetrics,
        signer: Signer,
    ) -> anyhow::Result<Self> {
        let keys = cfg.zenoh.keys().map_err(anyhow::Error::msg)?;
        std::fs::create_dir_all(&cfg.hold_dir).map_err(|e| {
            anyhow::anyhow!(
                "cannot create the hold directory {} ({e}); set hold_dir \
                 (FORESIGHT_LABELER__HOLD_DIR) to a writable path",
                cfg.hold_dir.display()
            )
        })?;
        remove_temp_files(&cfg.hold_dir)?;
        let quarantine = Quarantine::open(
            &cfg.quarantine_dir(),
            cfg.quarantine_max_bytes,
            &metrics.base,
        )?;
        let mut core = LabelerCore {
            keys,
            annotations: cfg.annotation_dir.as_ref().map(AnnotationDir::new),
            hold_dir: cfg.hold_dir.clone(),
            cache_cap: cfg.dedup_cache.max(1),
            cache_max_bytes: cfg.dedup_cache_max_bytes.max(1),
            cache_bytes: 0,
            hold_max_bytes: cfg.hold_max_bytes.max(1),
            held_bytes: 0,
            cache_order: VecDeque::new(),
            cache: HashMap::new(),
            limits: cfg.limits.clone(),
            signer,
            quarantine,
            metrics,
        };
        core.update_held()?;
        Ok(core)
    }

    /// The key expressions this labeler uses.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    fn held_files(&self) -> std::io::Result<Vec<PathBuf>> {
        let mut v = Vec::new();
        for e in std::fs::read_dir(&self.hold_dir)? {
            let p = e?.path();
            if p.extension().is_some_and(|x| x == "raw") {
                v.push(p);
            }
        }
        v.sort();
        Ok(v)
    }

    /// How many episodes wait in the hold directory.
    pub fn held_count(&self) -> usize {
        self.held_files().map(|v| v.len()).unwrap_or(0)
    }

    /// Bytes of the episodes in the hold directory (as last counted).
    pub fn held_bytes(&self) -> u64 {
        self.held_bytes
    }

    /// Counts the hold directory again: the gauges and the byte total the bound is checked on.
    fn update_held(&mut self) -> std::io::Result<()> {
        let files = self.held_files()?;
        self.held_bytes = files
            .iter()
            .filter_map(|p| std::fs::metadata(p).ok())
            .map(|m| m.len())
            .sum();
        self.metrics.held.set(files.len() as i64);
        self.metrics.held_bytes.set(self.held_bytes as i64);
        Ok(())
    }

    fn refresh_held(&mut self) {
        if let Err(e) = self.update_held() {
            tracing::error!("cannot list {}: {e}", self.hold_dir.display());
        }
    }

    /// Handles one payload received on `key`.
    pub fn handle_raw(&mut self, key: &str, payload: &[u8]) -> Handled {
        let started = Instant::now();
        let raw = match RawEpisode::decode(key, payload) {
            Ok(r) => r,
            Err(e) => {
                self.metrics.base.refuse(key, e.reason(), &e);
                return Handled::Refused { reason: e.reason() };
            }
        };
        if let Some(actor) = self.keys.actor_of_key(key)
            && actor != raw.actor_id
        {
            let detail = format!(
                "raw episode on `{key}` says it is from actor `{}`; an actor publishes on its \
                 own key only",
                raw.actor_id
            );
            self.metrics.base.refuse(key, "actor_mismatch", &detail);
            return Handled::Refused {
                reason: "actor_mismatch",
            };
        }
        if let Err(bad) = check_episode(&raw.episode, &self.limits, None, false) {
            return self.quarantine(key, bad.reason, &bad.detail, payload);
        }
        let digest = episode_digest(&raw.episode);
        if let Some((seen, p)) = self.cache.get(&raw.episode.id) {
            if *seen != digest {
                let detail = format!(
                    "episode `{}` arrived again with other content; kept aside, the first one \
                     stands",
                    raw.episode.id
                );
                return self.quarantine(key, "duplicate_conflict", &detail, payload);
            }
            self.metrics.duplicates.inc();
            return Handled::Duplicate(p.clone());
        }
        let id = raw.episode.id.clone();
        match self.label(raw) {
            Ok(p) => {
                self.metrics
                    .label_seconds
                    .observe(started.elapsed().as_secs_f64());
                let hp = hold_path(&self.hold_dir, &id);
                if hp.exists() {
                    if let Err(e) = remove_durable(&hp) {
                        tracing::warn!("cannot remove held {}: {e}", hp.display());
                    }
                    self.refresh_held();
                }
                self.remember(id, digest, p.clone());
                Handled::Labeled(p)
            }
            Err((raw, reason, label)) => self.hold(key, &raw, payload, reason, &label),
        }
    }

    fn quarantine(&self, key: &str, reason: &'static str, detail: &str, payload: &[u8]) -> Handled {
        self.quarantine.put(key, reason, detail, payload);
        self.metrics.base.refuse(key, reason, &detail);
        Handled::Quarantined { reason }
    }

    /// Payloads in the quarantine directory.
    pub fn quarantined_count(&self) -> usize {
        self.quarantine.count()
    }

    /// Labels `raw`; on failure returns it with a short reason and the explanation.
    #[allow(clippy::result_large_err)]
    fn label(&self, mut raw: RawEpisode) -> Result<Publish, (RawEpisode, &'static str, String)> {
        let annotation = match &self.annotations {
            Some(dir) => match dir.find(&raw.episode.id) {
                Ok(a) => a,
                Err(e) => return Err((raw, "invalid_annotation", e)),
            },
            None => None,
        };
        let file = annotation
            .as_ref()
            .map(|(_, p)| p.display().to_string())
            .unwrap_or_default();
        let result = label_in_place(
            &mut raw.episode,
            annotation.as_ref().map(|(a, _)| (a, file.as_str())),
        );
        match result {
            Ok(LabelOutcome::Labeled(source)) => {
                let ep = &raw.episode;
                self.metrics
                    .labeled
                    .with_label_values(&[
                        &self
                            .metrics
                            .base
                            .bounded_label("foresight_labeler_episodes_total", &ep.task),
                        source,
                        ep.outcome().as_str(),
                    ])
                    .inc();
                for (stage, p) in ep.stage_points().iter().enumerate() {
                    if *p >= 1.0 {
                        self.metrics
                            .stage_completed
                            .with_label_values(&[
                                &self.metrics.base.bounded_label(
                                    "foresight_labeler_stage_completed_total",
                                    &ep.task,
                                ),
                                &stage.to_string(),
                            ])
                            .inc();
                    }
                }
                let key = self.keys.labeled_episode(&raw.actor_id);
                let msg = LabeledEpisode {
                    actor_id: raw.actor_id,
                    episode: raw.episode,
                    finished_unix_ms: raw.finished_unix_ms,
                    signature: Sig::default(),
                }
                .signed(&self.signer);
                Ok(Publish {
                    key,
                    payload: msg.encode(),
                })
            }
            Ok(LabelOutcome::NoSource) => {
                let why = format!(
                    "episode `{}` of task `{}` has no stage events and no annotation{}; it is \
                     held until an annotation file appears (docs/labeling.md)",
                    raw.episode.id,
                    raw.episode.task,
                    match &self.annotations {
                        Some(d) =>
                            format!(" (looked for {})", d.path_for(&raw.episode.id).display()),
                        None => " (no annotation_dir configured)".into(),
                    }
                );
                Err((raw, "no_label_source", why))
            }
            Err(e) => {
                let reason = if file.is_empty() {
                    "invalid_events"
                } else {
                    "invalid_annotation"
                };
                Err((raw, reason, e.to_string()))
            }
        }
    }

    fn hold(
        &mut self,
        key: &str,
        raw: &RawEpisode,
        payload: &[u8],
        reason: &str,
        why: &str,
    ) -> Handled {
        let id = raw.episode.id.clone();
        let path = hold_path(&self.hold_dir, &id);
        let already = path.exists();
        let size = payload.len() as u64;
        if !already && self.held_bytes.saturating_add(size) > self.hold_max_bytes {
            // At the bound: refuse, evict nothing. No ack comes for it, so its actor keeps it
            // and sends it again; it is held once room is made (held episodes labeled).
            let error = format!(
                "cannot hold unlabeled episode `{id}` ({size} bytes): the hold directory {} \
                 holds {} bytes, hold_max_bytes is {}; the actor keeps it and sends it again. \
                 Add annotations for the held episodes (docs/labeling.md) or raise \
                 hold_max_bytes (FORESIGHT_LABELER__HOLD_MAX_BYTES)",
                self.hold_dir.display(),
                self.held_bytes,
                self.hold_max_bytes
            );
            self.metrics
                .unlabeled
                .with_label_values(&["hold_full"])
                .inc();
            self.metrics.base.refuse(key, "hold_full", &error);
            return Handled::NotHeld {
                episode_id: id,
                error,
            };
        }
        if !already && let Err(e) = write_atomic(&path, payload) {
            let error = format!(
                "cannot hold unlabeled episode `{id}` in {}: {e}; the actor keeps it and sends \
                 it again",
                path.display()
            );
            tracing::error!("{error}");
            self.metrics
                .unlabeled
                .with_label_values(&["hold_failed"])
                .inc();
            return Handled::NotHeld {
                episode_id: id,
                error,
            };
        }
        if !already {
            self.metrics.unlabeled.with_label_values(&[reason]).inc();
            tracing::warn!("unlabeled: {why}");
        }
        self.refresh_held();
        Handled::Held {
            episode_id: id,
            reason: why.to_string(),
        }
    }

    fn remember(&mut self, id: String, digest: [u8; 32], p: Publish) {
        let size = p.payload.len() as u64;
        match self.cache.insert(id.clone(), (digest, p)) {
            None => self.cache_order.push_back(id),
            Some((_, old)) => self.cache_bytes -= old.payload.len() as u64,
        }
        self.cache_bytes += size;
        while self.cache_order.len() > self.cache_cap
            || (self.cache_bytes > self.cache_max_bytes && !self.cache_order.is_empty())
        {
            if let Some(old) = self.cache_order.pop_front()
                && let Some((_, p)) = self.cache.remove(&old)
            {
                self.cache_bytes -= p.payload.len() as u64;
            }
        }
        self.metrics.cache_bytes.set(self.cache_bytes as i64);
    }

    /// Tries every held episode again (annotations may have appeared); returns what to
    /// publish. Labeled ones leave the hold directory.
    pub fn rescan_held(&mut self) -> Vec<Publish> {
        let files = match self.held_files() {
            Ok(f) => f,
            Err(e) => {
                tracing::error!("cannot list {}: {e}", self.hold_dir.display());
                return vec![];
            }
        };
        let mut out = Vec::new();
        for path in files {
            let Ok(bytes) = std::fs::read(&path) else {
                continue;
            };
            let key = path.display().to_string();
            let raw = match RawEpisode::decode(&key, &bytes) {
                Ok(r) => r,
                Err(e) => {
                    // Only this labeler writes here, after decoding; a bad file means disk
                    // corruption or another version. Keep it for inspection, renamed.
                    tracing::error!("held file {key} is unreadable ({e}); renamed to .bad");
                    let _ = std::fs::rename(&path, path.with_extension("bad"));
                    continue;
                }
            };
            let id = raw.episode.id.clone();
            let digest = episode_digest(&raw.episode);
            if let Ok(p) = self.label(raw) {
                if let Err(e) = remove_durable(&path) {
                    tracing::warn!("cannot remove held {}: {e}", path.display());
                }
                tracing::info!("held episode `{id}` labeled after rescan");
                self.remember(id, digest, p.clone());
                out.push(p);
            }
        }
        self.refresh_held();
        out
    }
}

/// Runs the labeler over Zenoh until `stop` is set. Never returns an error for bad input;
/// only for a session that can't be opened.
pub fn run(
    cfg: LabelerConfig,
    metrics: LabelerMetrics,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<()> {
    use prometheus::core::Collector;
    use zenoh::Wait;

    let signer = foresight_common::signing::load_signer(
        cfg.signing_key.as_deref(),
        "labeler.signing_key",
        "FORESIGHT_LABELER__SIGNING_KEY",
    )
    .map_err(anyhow::Error::msg)?;
    tracing::info!(
        "labeled episodes are signed with key {}",
        hex(&signer.public())
    );
    let mut core = LabelerCore::new(&cfg, metrics, signer)?;
    let keys = core.keys().clone();
    let session = cfg.zenoh.open()?;
    let sub = session
        .declare_subscriber(keys.raw_episodes_all())
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e}", keys.raw_episodes_all()))?;
    let _token = session
        .liveliness()
        .declare_token(keys.alive("labeler", &cfg.instance))
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare the liveliness token: {e}"))?;
    tracing::info!(
        "labeler `{}` subscribed to {} (zenoh id {})",
        cfg.instance,
        keys.raw_episodes_all(),
        session.zid()
    );
    let publish = |p: &Publish, m: &LabelerMetrics| {
        match session
            .put(&p.key, p.payload.clone())
            .congestion_control(foresight_common::config::DATA_CONGESTION)
            .wait()
        {
            Ok(()) => m.published.inc(),
            // The actor sends again until it gets an ack, so a failed put loses nothing.
            Err(e) => tracing::warn!("cannot publish on {}: {e}", p.key),
        }
    };
    let started = Instant::now();
    let mut next_rescan = Instant::now() + Duration::from_secs_f64(cfg.rescan_s);
    let mut next_status = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        match sub.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(sample)) => {
                let key = sample.key_expr().as_str().to_string();
                let bytes = sample.payload().to_bytes();
                match core.handle_raw(&key, &bytes) {
                    Handled::Labeled(p) | Handled::Duplicate(p) => publish(&p, &core.metrics),
                    Handled::Held { .. }
                    | Handled::NotHeld { .. }
                    | Handled::Refused { .. }
                    | Handled::Quarantined { .. } => {}
                }
            }
            Ok(None) => {}
            Err(e) => {
                tracing::error!("raw episode subscriber closed: {e}");
                break;
            }
        }
        let now = Instant::now();
        if now >= next_rescan {
            for p in core.rescan_held() {
                publish(&p, &core.metrics);
            }
            next_rescan = now + Duration::from_secs_f64(cfg.rescan_s);
        }
        if now >= next_status {
            let m = &core.metrics;
            let labeled: u64 = m
                .labeled
                .collect()
                .iter()
                .flat_map(|f| f.get_metric())
                .map(|s| s.get_counter().get_value() as u64)
                .sum();
            let status = StatusMsg {
                service: "labeler".into(),
                instance: cfg.instance.clone(),
                state: "running".into(),
                uptime_s: started.elapsed().as_secs_f64(),
                values: [
                    ("labeled".to_string(), labeled as f64),
                    ("held".to_string(), m.held.get() as f64),
                    ("duplicates".to_string(), m.duplicates.get() as f64),
                ]
                .into_iter()
                .collect(),
                unix_ms: unix_ms(),
            };
            let _ = session
                .put(keys.status("labeler", &cfg.instance), status.encode())
                .wait();
            next_status = now + Duration::from_secs_f64(cfg.status_period_s);
        }
    }
    drop(sub);
    let _ = session.close().wait();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use foresight_common::episode::{
        EPISODE_SCHEMA_VERSION, Episode, EpisodeSource, EpisodeStep, StageEvent, StageEventKind,
    };

    fn episode(id: &str, events: bool) -> Episode {
        Episode {
            schema_version: EPISODE_SCHEMA_VERSION,
            id: id.into(),
            task: "cube_stack".into(),
            instruction: "stack".into(),
            seed: 1,
            source: EpisodeSource::Policy {
                actor_id: "a0".into(),
                policy_version: 1,
                k: 5,
            },
            control_hz: 10.0,
            num_stages: 2,
            steps: vec![
                EpisodeStep {
                    obs: vec![0.0],
                    action: vec![0.0],
                    privileged: vec![],
                };
                4
            ],
            stage_events: if events {
                vec![StageEvent {
                    step: 1,
                    stage: 0,
                    kind: StageEventKind::Completed,
                }]
            } else {
                vec![]
            },
            decisions: vec![],
            labels: None,
        }
    }

    fn core(dir: &Path, ann: Option<PathBuf>) -> LabelerCore {
        let cfg = LabelerConfig {
            hold_dir: dir.join("hold"),
            quarantine_dir: Some(dir.join("quarantine")),
            annotation_dir: ann,
            dedup_cache: 2,
            ..Default::default()
        };
        LabelerCore::new(
            &cfg,
            LabelerMetrics::new(ServiceMetrics::new("labeler")),
            Signer::from_seed([5; 32]),
        )
        .unwrap()
    }

    fn raw(id: &str, events: bool) -> Vec<u8> {
        RawEpisode {
            actor_id: "a0".into(),
            episode: episode(id, events),
            finished_unix_ms: 1,
        }
        .encode()
    }

    #[test]
    fn labels_and_dedups() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = core(dir.path(), None);
        let key = "foresight/episodes/raw/a0";
        let Handled::Labeled(p) = c.handle_raw(key, &raw("e1", true)) else {
            panic!("expected labeled")
        };
        assert_eq!(p.key, "foresight/episodes/labeled/a0");
        let l = LabeledEpisode::decode(&p.key, &p.payload).unwrap();
        l.verify_with(&foresight_common::signing::Verifier::of(
            &Signer::from_seed([5; 32]),
        ))
        .expect("signed by the labeler's key");
        assert_eq!(l.episode.labels.unwrap().y, vec![1.0, 1.0, 0.0, 0.0]);
        assert_eq!(c.handle_raw(key, &raw("e1", true)), Handled::Duplicate(p));
        assert_eq!(c.metrics.duplicates.get(), 1);
        assert_eq!(
            c.metrics
                .labeled
                .with_label_values(&["cube_stack", "sim_events", "partial"])
                .get(),
            1
        );
    }

    #[test]
    fn dedup_cache_is_bounded_and_relabels_after_eviction() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = core(dir.path(), None);
        for id in ["a", "b", "c"] {
            assert!(matches!(
                c.handle_raw("k", &raw(id, true)),
                Handled::Labeled(_)
            ));
        }
        // "a" was evicted (cap 2): labeled again, identically.
        assert!(matches!(
            c.handle_raw("k", &raw("a", true)),
            Handled::Labeled(_)
        ));
        assert!(matches!(
            c.handle_raw("k", &raw("c", true)),
            Handled::Duplicate(_)
        ));
    }

    #[test]
    fn out_of_bounds_and_conflicting_episodes_are_quarantined() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = core(dir.path(), None);
        let key = "foresight/episodes/raw/a0";
        let bomb = |id: &str| {
            let mut e = episode(id, true);
            e.num_stages = 1 << 28;
            RawEpisode {
                actor_id: "a0".into(),
                episode: e,
                finished_unix_ms: 1,
            }
            .encode()
        };
        assert_eq!(
            c.handle_raw(key, &bomb("b1")),
            Handled::Quarantined {
                reason: "too_large"
            }
        );
        let mut huge = episode("h1", true);
        huge.steps[1].obs[0] = 3e38;
        let huge = RawEpisode {
            actor_id: "a0".into(),
            episode: huge,
            finished_unix_ms: 1,
        };
        assert_eq!(
            c.handle_raw(key, &huge.encode()),
            Handled::Quarantined {
                reason: "out_of_range"
            }
        );
        assert_eq!(c.quarantined_count(), 2);
        assert_eq!(c.metrics.base.refused_count(key, "too_large"), 1);

        // Same id, other content: kept aside, the first labeled episode stands.
        assert!(matches!(
            c.handle_raw(key, &raw("d1", true)),
            Handled::Labeled(_)
        ));
        assert_eq!(
            c.handle_raw(key, &raw("d1", false)),
            Handled::Quarantined {
                reason: "duplicate_conflict"
            }
        );
        assert!(matches!(
            c.handle_raw(key, &raw("d1", true)),
            Handled::Duplicate(_)
        ));
        assert_eq!(c.quarantined_count(), 3);

        // An episode published on another actor's key.
        assert_eq!(
            c.handle_raw("foresight/episodes/raw/a9", &raw("x1", true)),
            Handled::Refused {
                reason: "actor_mismatch"
            }
        );
    }

    #[test]
    fn malformed_is_refused_and_counted() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = core(dir.path(), None);
        assert_eq!(
            c.handle_raw("foresight/episodes/raw/x", b"junk"),
            Handled::Refused {
                reason: "not_foresight"
            }
        );
        let mut bytes = raw("e1", true);
        bytes.truncate(bytes.len() - 3);
        assert_eq!(
            c.handle_raw("foresight/episodes/raw/x", &bytes),
            Handled::Refused {
                reason: "malformed"
            }
        );
        assert_eq!(
            c.metrics
                .base
                .refused_count("foresight/episodes/raw/x", "not_foresight"),
            1
        );
    }

    #[test]
    fn unlabeled_is_held_then_labeled_when_annotation_appears() {
        let dir = tempfile::tempdir().unwrap();
        let ann_dir = dir.path().join("ann");
        std::fs::create_dir_all(&ann_dir).unwrap();
        let mut c = core(dir.path(), Some(ann_dir.clone()));
        let h = c.handle_raw("k", &raw("robot/1", false));
        assert!(matches!(h, Handled::Held { .. }), "{h:?}");
        // Held again on a resend, stored once.
        assert!(matches!(
            c.handle_raw("k", &raw("robot/1", false)),
            Handled::Held { .. }
        ));
        assert_eq!(c.held_count(), 1);
        assert_eq!(c.metrics.held.get(), 1);
        assert_eq!(
            c.metrics
                .unlabeled
                .with_label_values(&["no_label_source"])
                .get(),
            1
        );
        assert!(c.rescan_held().is_empty());

        // A restarted labeler still has it.
        drop(c);
        let mut c = core(dir.path(), Some(ann_dir.clone()));
        assert_eq!(c.metrics.held.get(), 1);

        std::fs::write(
            ann_dir.join("robot_1.json"),
            r#"{"format":"foresight.annotation","version":1,"episode_id":"robot/1",
                "segments":[{"stage":0,"start":0,"end":2},{"stage":1,"start":2,"end":4}],
                "completed_stages":[0]}"#,
        )
        .unwrap();
        let out = c.rescan_held();
        assert_eq!(out.len(), 1);
        let l = LabeledEpisode::decode("k", &out[0].payload).unwrap();
        let labels = l.episode.labels.unwrap();
        assert_eq!(labels.source, "annotation");
        assert_eq!(labels.y, vec![1.0, 1.0, 0.0, 0.0]);
        assert_eq!(c.held_count(), 0);
        assert_eq!(c.metrics.held.get(), 0);
        assert!(matches!(
            c.handle_raw("k", &raw("robot/1", false)),
            Handled::Duplicate(_)
        ));
    }

    #[test]
    fn hold_and_cache_are_bounded_by_bytes_and_evict_nothing_held() {
        let dir = tempfile::tempdir().unwrap();
        let size = raw("s0", false).len() as u64;
        let cfg = LabelerConfig {
            hold_dir: dir.path().join("hold"),
            quarantine_dir: Some(dir.path().join("quarantine")),
            hold_max_bytes: 3 * size,
            dedup_cache_max_bytes: 2 * raw("s0", true).len() as u64 + 400,
            ..Default::default()
        };
        let mut c = LabelerCore::new(
            &cfg,
            LabelerMetrics::new(ServiceMetrics::new("labeler")),
            Signer::from_seed([5; 32]),
        )
        .unwrap();
        let key = "foresight/episodes/raw/a0";
        for id in ["s0", "s1", "s2"] {
            assert!(matches!(
                c.handle_raw(key, &raw(id, false)),
                Handled::Held { .. }
            ));
        }
        let h = c.handle_raw(key, &raw("s3", false));
        let Handled::NotHeld { error, .. } = h else {
            panic!("{h:?}")
        };
        assert!(error.contains("hold_max_bytes"), "{error}");
        assert_eq!(c.metrics.base.refused_count(key, "hold_full"), 1);
        assert_eq!((c.held_count(), c.held_bytes()), (3, 3 * size));
        // A resend of a held one is still held (no new bytes).
        assert!(matches!(
            c.handle_raw(key, &raw("s1", false)),
            Handled::Held { .. }
        ));
        // A restarted labeler counts the same bytes.
        drop(c);
        let mut c = LabelerCore::new(
            &cfg,
            LabelerMetrics::new(ServiceMetrics::new("labeler")),
            Signer::from_seed([5; 32]),
        )
        .unwrap();
        assert_eq!(c.metrics.held_bytes.get() as u64, 3 * size);
        // The cache keeps about two labeled payloads.
        for id in ["c0", "c1", "c2", "c3"] {
            assert!(matches!(
                c.handle_raw(key, &raw(id, true)),
                Handled::Labeled(_)
            ));
        }
        assert!(c.metrics.cache_bytes.get() as u64 <= cfg.dedup_cache_max_bytes);
        assert!(matches!(
            c.handle_raw(key, &raw("c3", true)),
            Handled::Duplicate(_)
        ));
        assert!(matches!(
            c.handle_raw(key, &raw("c0", true)),
            Handled::Labeled(_)
        ));
    }

    #[test]
    fn invalid_annotation_is_held_with_reason() {
        let dir = tempfile::tempdir().unwrap();
        let ann_dir = dir.path().join("ann");
        std::fs::create_dir_all(&ann_dir).unwrap();
        std::fs::write(
            ann_dir.join("r2.json"),
            r#"{"format":"foresight.annotation","version":1,"episode_id":"r2",
                "segments":[{"stage":0,"start":0,"end":3}]}"#,
        )
        .unwrap();
        let mut c = core(dir.path(), Some(ann_dir));
        let Handled::Held { reason, .. } = c.handle_raw("k", &raw("r2", false)) else {
            panic!("expected held")
        };
        assert!(
            reason.contains("r2.json") && reason.contains("last segment"),
            "{reason}"
        );
        assert_eq!(
            c.metrics
                .unlabeled
                .with_label_values(&["invalid_annotation"])
                .get(),
            1
        );
    }
}
