//! The learner service: offline pretraining (or resume), then online decoupled-AWR training on
//! a mix of offline and replayed online chunks, publishing weight versions as it goes.
//!
//! Every weights version is signed with the learner's key (`signing_key`), labeled episodes are
//! taken only with the labeler's signature (`labeler_public_key`), see [`crate::ingest`]. Bad
//! data never stops the service: a stored episode the policy can't use is skipped and counted
//! (at start and online), and a batch that is not finite or whose loss is not finite is skipped
//! and counted in `foresight_learner_skipped_batches_total{reason}`; after
//! [`MAX_CONSECUTIVE_SKIPS`] in a row the trainer is restored from its last checkpoint.

use crate::config::LearnerConfig;
use crate::ingest::{Ingest, IngestGuard, IngestMetrics};
use crate::interface::{EnvInterface, policy_config};
use crate::offline::{chunk_dataset, fit_normalizer, load_labeled_dataset, mixed_batch, pretrain};
use crate::replay::{ReplayMetrics, ReplayStore};
use crate::weights::WeightsPublisher;
use anyhow::Context as _;
use foresight_common::Episode;
use foresight_common::metrics::ServiceMetrics;
use foresight_common::protocol::{SignedMessage, StatusMsg, WeightsMsg, WireMessage, unix_ms};
use foresight_common::validate::{EpisodeShape, check_episode};
use foresight_policy::wire::{Interface, encode_payload};
use foresight_policy::{ChunkDataset, StepStats, Trainer, load_trainer, save_checkpoint};
use prometheus::{Gauge, GaugeVec, IntCounter, IntCounterVec, IntGauge};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Clone)]
pub struct LearnerMetrics {
    pub base: ServiceMetrics,
    /// `foresight_learner_train_steps_total`.
    pub steps: IntCounter,
    /// `foresight_learner_train_step` (the trainer's step, restored on resume).
    pub step: IntGauge,
    /// `foresight_learner_start_step`: the trainer's step when this process built or restored
    /// it (its checkpoint's on a resume, 0 for a new run); set once, before any training step.
    pub start_step: IntGauge,
    /// `foresight_learner_train_steps_per_second`.
    pub steps_per_s: Gauge,
    /// `foresight_learner_learning_rate`.
    pub learning_rate: Gauge,
    /// `foresight_learner_loss{component=total|action|potential}`.
    pub loss: GaugeVec,
    /// `foresight_learner_awr_weight_mean`, `foresight_learner_awr_clip_fraction`.
    pub weight_mean: Gauge,
    pub clip_fraction: Gauge,
    /// `foresight_learner_potential{labels=failure|success}`: mean one-step V_hat by label.
    pub potential: GaugeVec,
    /// `foresight_learner_weights_version`.
    pub version: IntGauge,
    /// `foresight_learner_online_episodes`: replayed episodes in the online training set
    /// (under filtered BC the successful ones: a failure's chunks are not drawn).
    pub online_episodes: IntGauge,
    /// `foresight_learner_skipped_batches_total{reason}`: batches not trained on
    /// (`non_finite_batch`, `train_error`).
    pub skipped_batches: IntCounterVec,
    /// `foresight_learner_skipped_episodes_total`: stored episodes the policy can't use.
    pub skipped_episodes: IntCounter,
    /// `foresight_learner_restores_total`: trainer restored from its checkpoint after
    /// [`MAX_CONSECUTIVE_SKIPS`] skipped batches in a row.
    pub restores: IntCounter,
    /// `foresight_learner_disk_errors_total{what=checkpoint|weights_version}`: writes that
    /// failed (a full disk); the learner goes on training.
    pub disk_errors: IntCounterVec,
}

/// Skipped batches in a row after which the trainer is restored from its last checkpoint.
pub const MAX_CONSECUTIVE_SKIPS: u32 = 20;

impl LearnerMetrics {
    pub fn new(base: &ServiceMetrics) -> Self {
        LearnerMetrics {
            steps: base.counter("foresight_learner_train_steps_total", "Gradient steps taken by this process"),
            step: base.int_gauge("foresight_learner_train_step", "The trainer's step (restored on resume)"),
            start_step: base.int_gauge("foresight_learner_start_step", "The trainer's step when this process built or restored it (the checkpoint's step on a resume)"),
            steps_per_s: base.gauge("foresight_learner_train_steps_per_second", "Gradient steps per second (last status period)"),
            learning_rate: base.gauge("foresight_learner_learning_rate", "Learning rate of the last step (its schedule: warm-up, then cosine over steps or over schedule_seconds)"),
            loss: base.gauge_vec("foresight_learner_loss", "Loss of the last step by component", &["component"]),
            weight_mean: base.gauge("foresight_learner_awr_weight_mean", "Mean AWR weight of the last batch"),
            clip_fraction: base.gauge("foresight_learner_awr_clip_fraction", "Fraction of AWR weights at the clip M"),
            potential: base.gauge_vec(
                "foresight_learner_potential",
                "Mean one-step baseline V_hat on failure- vs success-labelled chunks of the last batch",
                &["label"],
            ),
            version: base.int_gauge("foresight_learner_weights_version", "Latest published weights version"),
            online_episodes: base.int_gauge("foresight_learner_online_episodes", "Replayed episodes in the online training set"),
            skipped_batches: base.counter_vec(
                "foresight_learner_skipped_batches_total",
                "Batches skipped instead of trained on, by reason (non_finite_batch, train_error)",
                &["reason"],
            ),
            skipped_episodes: base.counter(
                "foresight_learner_skipped_episodes_total",
                "Stored episodes skipped because the policy can't use them",
            ),
            restores: base.counter(
                "foresight_learner_restores_total",
                "Trainer restored from its last checkpoint after repeated skipped batches",
            ),
            disk_errors: base.counter_vec(
                "foresight_learner_disk_errors_total",
                "Checkpoint and weights-version writes that failed (a full disk); training goes on",
                &["what"],
            ),
            base: base.clone(),
        }
    }

    fn record(&self, s: &StepStats) {
        self.steps.inc();
        self.step.set(s.step as i64);
        self.learning_rate.set(s.learning_rate as f64);
        self.loss.with_label_values(&["total"]).set(s.loss as f64);
        self.loss
            .with_label_values(&["action"])
            .set(s.action_loss as f64);
        self.loss
            .with_label_values(&["potential"])
            .set(s.potential_loss as f64);
        self.weight_mean.set(s.mean_weight as f64);
        self.clip_fraction.set(s.clip_fraction as f64);
        if s.potential_on_failures.is_finite() {
            self.potential
                .with_label_values(&["failure"])
                .set(s.potential_on_failures as f64);
        }
        if s.potential_on_successes.is_finite() {
            self.potential
                .with_label_values(&["success"])
                .set(s.potential_on_successes as f64);
        }
    }
}

/// Builds (or restores) the trainer and the offline chunks.
pub fn prepare(
    cfg: &LearnerConfig,
    env: &EnvInterface,
    metrics: Option<&LearnerMetrics>,
    on_step: &mut dyn FnMut(&StepStats),
) -> anyhow::Result<(Trainer, ChunkDataset)> {
    let ckpt = cfg.checkpoint_dir();
    let have_dataset = cfg.dataset_dir.exists();
    let episodes: Vec<Episode> = if have_dataset {
        let (eps, unlabeled) = load_labeled_dataset(&cfg.dataset_dir, &|_, _| {})?;
        tracing::info!(
            "offline dataset {}: {} episodes ({unlabeled} without labels, skipped)",
            cfg.dataset_dir.display(),
            eps.len()
        );
        eps
    } else {
        Vec::new()
    };
    let resume = foresight_policy::checkpoint::resolve_checkpoint(&ckpt);
    let trainer = match (resume, &cfg.init_checkpoint) {
        (Some(dir), _) => {
            let t = load_trainer(&dir, None)?;
            // Tasks from the data: the checkpoint's own list (chunk_dataset names any episode
            // of a task it lacks).
            anyhow::ensure!(
                env.is_from_data() || t.config.action_anchors == env.action_anchors,
                "checkpoint {} learns actions relative to the anchors {:?}, the environment reports {:?}; \
                 use a fresh run_dir (or a matching init_checkpoint)",
                dir.display(),
                t.config.action_anchors,
                env.action_anchors
            );
            tracing::info!("resumed from {} at step {}", dir.display(), t.step);
            t
        }
        (None, Some(init)) => {
            // Fine-tuning: the learner's own objective, seed and schedule from step 0, on the
            // base's weights and with its normalizer (the weights are tied to it).
            let base = foresight_policy::load_policy(init, None)
                .with_context(|| format!("loading the init checkpoint {}", init.display()))?;
            let (obs_dim, action_dim) = match episodes.first().and_then(|e| e.steps.first()) {
                Some(s) => (s.obs.len(), s.action.len()),
                None => (base.config.obs_dim, base.config.action_dim),
            };
            let env = if env.is_from_data() && episodes.is_empty() {
                EnvInterface::unanchored(base.config.tasks.clone())
            } else {
                env.resolve(&episodes, &cfg.dataset_dir)?
            };
            let config = policy_config(cfg, obs_dim, action_dim, &env);
            let t = crate::pretrain::fine_tune(config, &base, init)?;
            tracing::info!(
                "fine-tuning from {} (its weights and normalizer)",
                init.display()
            );
            t
        }
        (None, None) => {
            anyhow::ensure!(
                !episodes.is_empty(),
                "no checkpoint in {} and no dataset at {}: generate one with `foresight dataset generate`",
                ckpt.display(),
                cfg.dataset_dir.display()
            );
            let first = &episodes[0].steps[0];
            let env = env.resolve(&episodes, &cfg.dataset_dir)?;
            let config = policy_config(cfg, first.obs.len(), first.action.len(), &env);
            let normalizer = fit_normalizer(&episodes, &config)?;
            Trainer::new(config, normalizer)?
        }
    };
    if let Some(m) = metrics {
        m.start_step.set(trainer.step as i64);
    }
    let offline = chunk_dataset(&trainer.config, &trainer.normalizer, &episodes)?;
    let (params, head) = foresight_policy::parameter_counts(&trainer.model);
    tracing::info!(
        "policy {}: {params} parameters, potential head {head}; tasks {:?}",
        trainer.config.shape_signature(),
        trainer.config.tasks
    );
    let mut trainer = trainer;
    trainer.set_train_threads(cfg.train_threads);
    if trainer.step < cfg.offline_steps && !offline.is_empty() {
        let remaining = cfg.offline_steps - trainer.step;
        tracing::info!(
            "offline pretraining: {remaining} steps on {} chunks",
            offline.len()
        );
        let t0 = Instant::now();
        pretrain(
            &mut trainer,
            &offline,
            remaining,
            cfg.batch_size,
            &mut |s| {
                if let Some(m) = metrics {
                    m.record(s);
                }
                on_step(s);
                if s.step % 500 == 0 {
                    tracing::info!(
                        "offline step {} loss {:.4} ({:.1} steps/s)",
                        s.step,
                        s.loss,
                        s.step as f64 / t0.elapsed().as_secs_f64()
                    );
                }
            },
        )?;
        save_checkpoint(&trainer, &cfg.checkpoint_dir())?;
    }
    Ok((trainer, offline))
}

fn read_version(path: &Path) -> u64 {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(0)
}

/// Saves a checkpoint; a failure (a full disk) is logged and counted, and training goes on
/// from the last checkpoint that was saved.
fn checkpoint(trainer: &Trainer, cfg: &LearnerConfig, metrics: &LearnerMetrics) {
    if let Err(e) = save_checkpoint(trainer, &cfg.checkpoint_dir()) {
        metrics.disk_errors.with_label_values(&["checkpoint"]).inc();
        tracing::error!(
            "cannot save the checkpoint of step {} in {}: {e:#}; training goes on, the last \
             saved checkpoint stands (free space on the run_dir's disk)",
            trainer.step,
            cfg.checkpoint_dir().display()
        );
    }
}

/// Checks every stored episode against the policy; the ones it can't use are logged (the
/// log file, index and id), counted in `foresight_learner_skipped_episodes_total` and
/// `foresight_refused_messages_total{key="replay",reason}`, and moved out of the log
/// ([`ReplayStore::set_aside`]). `consumed` is lowered by those below it. Returns the ids of
/// the ones that could not be moved (to skip without counting them again).
fn set_aside_unusable(
    store: &mut ReplayStore,
    cfg: &LearnerConfig,
    shape: &EpisodeShape,
    metrics: &LearnerMetrics,
    consumed: &mut usize,
) -> std::collections::HashSet<String> {
    let log = cfg.replay_dir().join(crate::replay::LOG_FILE);
    let mut bad = Vec::new();
    for i in 0..store.len() {
        let problem = match store.get(i) {
            Err(e) => Some(("undecodable", e.to_string())),
            Ok(msg) => check_episode(&msg.episode, &cfg.limits, Some(shape), true)
                .err()
                .map(|b| (b.reason, b.detail)),
        };
        if let Some((reason, detail)) = problem {
            let id = store.id_at(i).unwrap_or_default().to_string();
            tracing::error!(
                "replay store {}: stored episode {i} (`{id}`) is unusable ({reason}: {detail}); \
                 skipped and moved to {}",
                log.display(),
                cfg.replay_dir()
                    .join(crate::replay::QUARANTINE_DIR)
                    .display()
            );
            metrics.skipped_episodes.inc();
            metrics.base.refuse("replay", reason, &detail);
            bad.push((i, id));
        }
    }
    if bad.is_empty() {
        return Default::default();
    }
    let indices: Vec<usize> = bad.iter().map(|(i, _)| *i).collect();
    match store.set_aside(&indices, "unusable") {
        Ok(files) => {
            for f in files {
                tracing::warn!("unusable stored episode kept as {}", f.display());
            }
            *consumed -= indices.iter().filter(|&&i| i < *consumed).count();
            Default::default()
        }
        Err(e) => {
            tracing::error!(
                "cannot move unusable episodes out of {}: {e}; they stay in the log and are \
                 skipped",
                log.display()
            );
            bad.into_iter().map(|(_, id)| id).collect()
        }
    }
}

/// Runs the learner until `stop` is set or `max_steps` is reached.
pub fn run(
    cfg: LearnerConfig,
    env: EnvInterface,
    base: ServiceMetrics,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<()> {
    use zenoh::Wait;
    foresight_policy::device::select_unless_chosen(cfg.device)?;
    let keys = cfg.zenoh.keys().map_err(|e| anyhow::anyhow!(e))?;
    // Keys first: a missing key is a config error, found before any training.
    let signer = Arc::new(
        foresight_common::signing::load_signer(
            cfg.signing_key.as_deref(),
            "learner.signing_key",
            "FORESIGHT_LEARNER__SIGNING_KEY",
        )
        .map_err(anyhow::Error::msg)?,
    );
    let labeler = foresight_common::signing::load_verifier(
        cfg.labeler_public_key.as_deref(),
        "learner.labeler_public_key",
        "FORESIGHT_LEARNER__LABELER_PUBLIC_KEY",
    )
    .map_err(anyhow::Error::msg)?;
    tracing::info!(
        "weights and acks are signed with key {}; labeled episodes are taken from {labeler:?}",
        foresight_common::protocol::hex(&signer.public())
    );
    let quarantine = Arc::new(foresight_common::quarantine::Quarantine::open(
        &cfg.quarantine_dir(),
        cfg.quarantine_max_bytes,
        &base,
    )?);
    let metrics = LearnerMetrics::new(&base);
    let (mut trainer, offline) = prepare(&cfg, &env, Some(&metrics), &mut |_| {})?;
    let interface = Interface::of(&trainer.config);
    let shape = EpisodeShape {
        obs_dim: trainer.config.obs_dim,
        action_dim: trainer.config.action_dim,
        tasks: trainer.config.tasks.clone(),
    };

    let (mut store, report) =
        ReplayStore::open(&cfg.replay_dir(), Some(ReplayMetrics::new(&base)))?;
    store.set_max_bytes(cfg.replay_max_bytes);
    tracing::info!("replay store {}: {report:?}", cfg.replay_dir().display());
    let mut consumed = trainer
        .extra
        .get("replay_consumed")
        .and_then(|v| v.as_u64())
        .unwrap_or(0) as usize;
    // Stored episodes the policy can't use (NaN, 3e38, wrong dimensions, a record that does
    // not decode: written by an older build, or a disk that changed it) are skipped, counted
    // and moved out of the log into its quarantine directory before anything else: the
    // learner always starts and trains on the rest.
    let known_bad = set_aside_unusable(&mut store, &cfg, &shape, &metrics, &mut consumed);
    let store = Arc::new(Mutex::new(store));
    let session = cfg.zenoh.open()?;
    let _ingest = Ingest::start(
        &session,
        &keys,
        store.clone(),
        &cfg.instance,
        IngestMetrics::new(&base),
        IngestGuard {
            labeler,
            signer: signer.clone(),
            limits: cfg.limits.clone(),
            shape: Some(shape.clone()),
            quarantine,
            keys: keys.clone(),
        },
    )?;
    let publisher = WeightsPublisher::start(&session, &keys, cfg.keep_versions)?;
    let _token = session
        .liveliness()
        .declare_token(keys.alive("learner", &cfg.instance))
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare the liveliness token: {e}"))?;

    // Versions only increase, across restarts too: the last one is kept on disk.
    let version_file = cfg.run_dir.join("weights_version");
    let mut version = read_version(&version_file);
    let publish = |trainer: &Trainer, version: &mut u64| -> anyhow::Result<()> {
        // The version is on disk before it is published, so versions only increase across
        // restarts; when it can't be written (a full disk) this version is not published and
        // training goes on.
        if let Err(e) = foresight_common::durable::write_atomic(
            &version_file,
            (*version + 1).to_string().as_bytes(),
        ) {
            metrics
                .disk_errors
                .with_label_values(&["weights_version"])
                .inc();
            tracing::error!(
                "cannot write {} ({e}); weights version {} not published, training goes on \
                 (free space on the run_dir's disk)",
                version_file.display(),
                *version + 1
            );
            return Ok(());
        }
        *version += 1;
        let payload = encode_payload(&trainer.policy())?;
        publisher.publish(
            &WeightsMsg::new(*version, trainer.step, interface.hash(), payload).signed(&signer),
        )?;
        metrics.version.set(*version as i64);
        tracing::info!(
            "published weights version {version} (step {})",
            trainer.step
        );
        Ok(())
    };
    publish(&trainer, &mut version)?;

    // Online chunks: replay entries [0, consumed) in replay order; restored on resume.
    let mut online = ChunkDataset::new(&trainer.config, trainer.normalizer.clone());
    // A stored episode the policy can't use (a bad record, or one stored before validation)
    // is skipped and counted: the learner always starts.
    let usable = |i: usize, s: &ReplayStore, online: &mut ChunkDataset| {
        if s.id_at(i).is_some_and(|id| known_bad.contains(id)) {
            return;
        }
        let result = s.get(i).map_err(anyhow::Error::from).and_then(|msg| {
            check_episode(&msg.episode, &cfg.limits, Some(&shape), true)?;
            online.push(&msg.episode)
        });
        if let Err(e) = result {
            metrics.skipped_episodes.inc();
            metrics.base.refuse("replay", "unusable_episode", &e);
        }
    };
    {
        let s = store.lock().expect("replay lock");
        let upto = consumed.min(s.len());
        for i in 0..upto {
            usable(i, &s, &mut online);
        }
        consumed = upto;
    }
    let mut skips_in_a_row = 0u32;
    // When the first online step was taken (`schedule_seconds`' clock).
    let mut online_clock: Option<Instant> = None;
    let started = Instant::now();
    let mut last_status = (Instant::now(), trainer.step);
    let publish_floor = Duration::from_secs_f64(cfg.publish_min_interval_s);
    let mut last_publish: Option<Instant> = None;
    let mut next_publish_step = (trainer.step / cfg.publish_every + 1) * cfg.publish_every;
    while !stop.load(Ordering::Relaxed) && (cfg.max_steps == 0 || trainer.step < cfg.max_steps) {
        {
            let s = store.lock().expect("replay lock");
            while consumed < s.len() {
                usable(consumed, &s, &mut online);
                consumed += 1;
            }
        }
        metrics.online_episodes.set(online.num_episodes() as i64);
        let batch = mixed_batch(
            &offline,
            &online,
            cfg.batch_size,
            crate::offline::online_share(
                cfg.online_mixing,
                cfg.online_fraction,
                offline.len(),
                online.len(),
            ),
            &mut trainer.rng,
        );
        if batch.size == 0 {
            std::thread::sleep(Duration::from_millis(100));
            continue;
        }
        let finite = batch.obs.iter().all(|v| v.is_finite())
            && batch.actions.iter().all(|v| v.is_finite())
            && batch.y.iter().all(|v| v.is_finite());
        if cfg.schedule_seconds > 0.0 {
            let clock = *online_clock.get_or_insert_with(Instant::now);
            trainer.schedule_progress = Some(clock.elapsed().as_secs_f64() / cfg.schedule_seconds);
        }
        let stats = if finite {
            trainer.train_step(&batch).map_err(|e| ("train_error", e))
        } else {
            Err((
                "non_finite_batch",
                anyhow::anyhow!("the batch holds non-finite values"),
            ))
        };
        let stats = match stats {
            Ok(s) => {
                skips_in_a_row = 0;
                s
            }
            Err((reason, e)) => {
                metrics.skipped_batches.with_label_values(&[reason]).inc();
                metrics.base.refuse("batch", reason, &e);
                skips_in_a_row += 1;
                if skips_in_a_row >= MAX_CONSECUTIVE_SKIPS
                    && let Some(dir) =
                        foresight_policy::checkpoint::resolve_checkpoint(&cfg.checkpoint_dir())
                {
                    match load_trainer(&dir, None) {
                        Ok(t) => {
                            tracing::warn!(
                                "{skips_in_a_row} batches skipped in a row; trainer restored \
                                 from {} (step {})",
                                dir.display(),
                                t.step
                            );
                            trainer = t;
                            trainer.set_train_threads(cfg.train_threads);
                            metrics.restores.inc();
                        }
                        Err(e) => tracing::error!("cannot restore the trainer: {e:#}"),
                    }
                    skips_in_a_row = 0;
                }
                continue;
            }
        };
        metrics.record(&stats);
        // every `publish_every` steps, but never sooner than the floor after the last one
        if trainer.step >= next_publish_step
            && last_publish.is_none_or(|t: Instant| t.elapsed() >= publish_floor)
        {
            publish(&trainer, &mut version)?;
            last_publish = Some(Instant::now());
            next_publish_step = trainer.step + cfg.publish_every;
        }
        if trainer.step % cfg.checkpoint_every == 0 {
            trainer.extra =
                serde_json::json!({ "replay_consumed": consumed, "weights_version": version });
            checkpoint(&trainer, &cfg, &metrics);
        }
        let now = Instant::now();
        let since = now.duration_since(last_status.0).as_secs_f64();
        if since >= cfg.status_period_s {
            let rate = (trainer.step - last_status.1) as f64 / since;
            metrics.steps_per_s.set(rate);
            let status = StatusMsg {
                service: "learner".into(),
                instance: cfg.instance.clone(),
                state: "training".into(),
                uptime_s: started.elapsed().as_secs_f64(),
                values: [
                    ("step".to_string(), trainer.step as f64),
                    ("weights_version".to_string(), version as f64),
                    ("replay_episodes".to_string(), consumed as f64),
                    ("steps_per_s".to_string(), rate),
                    ("loss".to_string(), stats.loss as f64),
                ]
                .into_iter()
                .collect(),
                unix_ms: unix_ms(),
            };
            let _ = session
                .put(keys.status("learner", &cfg.instance), status.encode())
                .wait();
            last_status = (now, trainer.step);
        }
    }
    trainer.extra = serde_json::json!({ "replay_consumed": consumed, "weights_version": version });
    checkpoint(&trainer, &cfg, &metrics);
    drop(publisher);
    let _ = session.close().wait();
    Ok(())
}
