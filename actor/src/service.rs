//! The actor service: roll the current weights out in the environment, spool every finished
//! episode durably, publish it until the learner acks it.

use crate::config::ActorConfig;
use crate::policy_weights::PolicyDecoder;
use crate::rollout::{PolicySource, RolloutSettings, run_episode};
use crate::spool::{Backoff, Spool, SpoolMetrics, SpoolSender};
use crate::weights::{WeightsListener, WeightsMetrics, WeightsReceiver};
use foresight_common::Environment;
use foresight_common::metrics::ServiceMetrics;
use foresight_common::protocol::{StatusMsg, WireMessage, unix_ms};
use foresight_policy::Policy;
use foresight_policy::wire::Interface;
use prometheus::{HistogramVec, IntCounterVec, IntGauge};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The actor's own metrics (spool and weights metrics are registered by their modules).
#[derive(Clone)]
pub struct ActorMetrics {
    pub base: ServiceMetrics,
    /// `foresight_actor_episodes_total{task,outcome}`.
    pub episodes: IntCounterVec,
    /// `foresight_actor_stage_completions_total{task,stage}`.
    pub stage_completions: IntCounterVec,
    /// `foresight_actor_decision_latency_seconds{k}`.
    pub decision_latency: HistogramVec,
    /// `foresight_actor_weights_staleness`: newest accepted version minus the version that
    /// drove the last chunk.
    pub staleness: IntGauge,
    /// `foresight_actor_env_steps_total`.
    pub env_steps: prometheus::IntCounter,
    /// `foresight_actor_paused_seconds_total`: time rollouts waited for a full spool.
    pub paused_seconds: prometheus::Counter,
}

impl ActorMetrics {
    pub fn new(base: &ServiceMetrics) -> Self {
        ActorMetrics {
            episodes: base.counter_vec(
                "foresight_actor_episodes_total",
                "Finished episodes by task and outcome",
                &["task", "outcome"],
            ),
            stage_completions: base.counter_vec(
                "foresight_actor_stage_completions_total",
                "Stages completed at the end of finished episodes, by task and stage",
                &["task", "stage"],
            ),
            decision_latency: base.histogram_vec(
                "foresight_actor_decision_latency_seconds",
                "Best-of-K decision latency (K batched candidates, NFE Euler steps)",
                &["k"],
                foresight_common::metrics::latency_buckets(),
            ),
            staleness: base.int_gauge(
                "foresight_actor_weights_staleness",
                "Newest accepted weights version minus the version that drove the last chunk",
            ),
            env_steps: base.counter(
                "foresight_actor_env_steps_total",
                "Environment control steps",
            ),
            paused_seconds: {
                let c = prometheus::Counter::new(
                    "foresight_actor_paused_seconds_total",
                    "Seconds rollouts were paused because the spool was at its byte quota",
                )
                .expect("valid metric");
                base.registry
                    .register(Box::new(c.clone()))
                    .expect("registered once");
                c
            },
            base: base.clone(),
        }
    }
}

struct FromReceiver {
    receiver: Arc<WeightsReceiver<PolicyDecoder>>,
    staleness: IntGauge,
}

impl PolicySource for FromReceiver {
    fn current(&mut self) -> anyhow::Result<(Arc<Policy>, u64)> {
        let c = self
            .receiver
            .current()
            .ok_or_else(|| anyhow::anyhow!("no weights yet"))?;
        self.staleness
            .set(self.receiver.version().unwrap_or(c.version) as i64 - c.version as i64);
        Ok((c.model, c.version))
    }
}

/// Writes `episode` to the spool; while that fails (a full disk: ENOSPC, or a file size
/// limit) it logs, counts (`foresight_spool_write_errors_total`, `foresight_spool_write_failing`)
/// and tries again every second with the episode in memory, no new rollout started, while the
/// sender goes on resending and acks go on deleting. False when `stop` came first (the
/// episode was never stored nor acked; it is lost with the process, and said so).
fn spool_durably(
    sender: &SpoolSender,
    episode: &foresight_common::Episode,
    stop: &AtomicBool,
) -> anyhow::Result<bool> {
    let mut failing: Option<Instant> = None;
    let mut last_log: Option<Instant> = None;
    loop {
        match sender.put(episode) {
            Ok(()) => {
                if let Some(since) = failing {
                    tracing::info!(
                        "spool writes again after {:?}; episode `{}` stored, rollouts resume",
                        since.elapsed(),
                        episode.id
                    );
                }
                return Ok(true);
            }
            // Not a disk problem: the episode itself breaks the wire limits.
            Err(e @ crate::spool::SpoolError::Invalid(_)) => return Err(e.into()),
            Err(e) => {
                failing.get_or_insert_with(Instant::now);
                if last_log.is_none_or(|t| t.elapsed() >= Duration::from_secs(30)) {
                    tracing::error!(
                        "cannot spool episode `{}`: {e}; kept in memory and tried again every \
                         second, rollouts paused, resends and acks go on",
                        episode.id
                    );
                    last_log = Some(Instant::now());
                }
            }
        }
        if stop.load(Ordering::Relaxed) {
            tracing::error!(
                "stopping with episode `{}` not spooled (the spool could not write it); it is \
                 lost",
                episode.id
            );
            return Ok(false);
        }
        std::thread::sleep(Duration::from_secs(1));
    }
}

/// The interface weights must match: the environment's dimensions and anchors, and the
/// policy's task list (`policy_tasks`, or the environment's tasks), which must hold every task
/// this actor rolls out and be served by the environment.
fn actor_interface(
    cfg: &ActorConfig,
    env: &dyn Environment,
    tasks: &[String],
) -> anyhow::Result<Interface> {
    let served = env.tasks();
    let policy_tasks = if cfg.policy_tasks.is_empty() {
        served.clone()
    } else {
        cfg.policy_tasks.clone()
    };
    for t in tasks {
        anyhow::ensure!(
            served.contains(t),
            "task `{t}` is not served by the environment `{}` (it serves {served:?}); set \
             `tasks` to some of those",
            cfg.env
        );
        anyhow::ensure!(
            policy_tasks.contains(t),
            "task `{t}` is not among policy_tasks {policy_tasks:?}; list the learner's tasks \
             there, in its order"
        );
    }
    let spec = env.spec(&tasks[0])?;
    for t in &tasks[1..] {
        let other = env.spec(t)?;
        anyhow::ensure!(
            (other.obs_dim, other.action_dim) == (spec.obs_dim, spec.action_dim),
            "the environment's tasks `{}` and `{t}` have different dimensions (obs {} / action \
             {} against {} / {}); one policy takes one interface",
            tasks[0],
            spec.obs_dim,
            spec.action_dim,
            other.obs_dim,
            other.action_dim
        );
    }
    Ok(Interface {
        obs_dim: spec.obs_dim,
        action_dim: spec.action_dim,
        tasks: policy_tasks,
        action_anchors: spec.action_anchors.clone(),
    })
}

/// Runs the actor until `stop` is set or `max_episodes` are done; returns how many episodes it
/// finished (each is stored by the learner or still in the spool).
pub fn run(
    mut cfg: ActorConfig,
    env: &mut dyn Environment,
    base: ServiceMetrics,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<u64> {
    use zenoh::Wait;
    foresight_policy::device::select_unless_chosen(cfg.device)?;
    let _slot = cfg.claim_certificate_slot(&stop)?;
    let actor_id = cfg.actor_id();
    let keys = cfg.zenoh.keys().map_err(|e| anyhow::anyhow!(e))?;
    let tasks = if cfg.tasks.is_empty() {
        env.tasks()
    } else {
        cfg.tasks.clone()
    };
    anyhow::ensure!(!tasks.is_empty(), "the environment serves no tasks");
    let interface = actor_interface(&cfg, env, &tasks)?;
    let learner = foresight_common::signing::load_verifier(
        cfg.learner_public_key.as_deref(),
        "actor.learner_public_key",
        "FORESIGHT_ACTOR__LEARNER_PUBLIC_KEY",
    )
    .map_err(anyhow::Error::msg)?;
    let metrics = ActorMetrics::new(&base);

    let session = cfg.zenoh.open()?;
    let mut spool = Spool::open(
        &cfg.spool_dir,
        &actor_id,
        Backoff::default(),
        Some(SpoolMetrics::new(&base)),
    )?;
    spool.set_quota(cfg.spool_max_bytes);
    let pending = spool.len();
    let sender = SpoolSender::start_with(
        &session,
        &keys,
        spool,
        &base,
        learner.clone(),
        cfg.resend_bytes_per_s,
    )?;
    let receiver = Arc::new(WeightsReceiver::new(
        PolicyDecoder { interface },
        WeightsMetrics::new(&base),
        learner,
    ));
    let _listener = WeightsListener::start(
        &session,
        &keys,
        receiver.clone(),
        Duration::from_millis(250),
    )?;
    let _token = session
        .liveliness()
        .declare_token(keys.alive("actor", &actor_id))
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare the liveliness token: {e}"))?;
    tracing::info!(
        "actor `{actor_id}` up: tasks {tasks:?}, K = {}, {pending} spooled episodes to re-send",
        cfg.k
    );

    let waited = Instant::now();
    while receiver.current().is_none() {
        if stop.load(Ordering::Relaxed) {
            return Ok(0);
        }
        if cfg.weights_timeout_s > 0.0 && waited.elapsed().as_secs_f64() > cfg.weights_timeout_s {
            anyhow::bail!(
                "no weights arrived within {} s; is the learner running and reachable?",
                cfg.weights_timeout_s
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }

    let run_start = unix_ms();
    let mut rng = ChaCha8Rng::seed_from_u64(
        run_start ^ foresight_common::protocol::sha256(actor_id.as_bytes())[0] as u64,
    );
    let settings = RolloutSettings {
        k: cfg.k,
        execute_steps: cfg.execute_steps,
    };
    let mut source = FromReceiver {
        receiver: receiver.clone(),
        staleness: metrics.staleness.clone(),
    };
    let started = Instant::now();
    let mut next_status = Instant::now();
    let mut done = 0u64;
    while !stop.load(Ordering::Relaxed) && (cfg.max_episodes == 0 || done < cfg.max_episodes) {
        if sender.is_full() {
            // Backpressure: no new episode until acks bring the spool under its quota.
            let paused = Instant::now();
            tracing::warn!(
                "spool at its quota ({} bytes >= spool_max_bytes {}); rollouts paused until the \
                 learner acks",
                sender.bytes(),
                cfg.spool_max_bytes
            );
            while !stop.load(Ordering::Relaxed)
                && !sender.wait_not_full(&stop, Duration::from_secs(1))
            {}
            metrics
                .paused_seconds
                .inc_by(paused.elapsed().as_secs_f64());
            tracing::info!("rollouts resumed after {:?}", paused.elapsed());
            if stop.load(Ordering::Relaxed) {
                break;
            }
        }
        let task = &tasks[(done as usize) % tasks.len()];
        let seed = rand::Rng::random::<u64>(&mut rng);
        // Random 128-bit ids (uuid v4): unique across actors and restarts, and not guessable
        // from earlier ones.
        let id = uuid::Uuid::new_v4().to_string();
        let latency = metrics.decision_latency.clone();
        let episode = run_episode(
            env,
            &mut source,
            task,
            seed,
            id,
            &actor_id,
            settings,
            &mut rng,
            &mut |k, s| latency.with_label_values(&[&k.to_string()]).observe(s),
        )?;
        metrics.env_steps.inc_by(episode.steps.len() as u64);
        metrics
            .episodes
            .with_label_values(&[task, episode.outcome().as_str()])
            .inc();
        for (stage, p) in episode.stage_points().iter().enumerate() {
            if *p >= 1.0 {
                metrics
                    .stage_completions
                    .with_label_values(&[task, &stage.to_string()])
                    .inc();
            }
        }
        if !spool_durably(&sender, &episode, &stop)? {
            break;
        }
        done += 1;
        if Instant::now() >= next_status {
            let status = StatusMsg {
                service: "actor".into(),
                instance: actor_id.clone(),
                state: "running".into(),
                uptime_s: started.elapsed().as_secs_f64(),
                values: [
                    ("episodes".to_string(), done as f64),
                    (
                        "weights_version".to_string(),
                        receiver.version().unwrap_or(0) as f64,
                    ),
                    ("spool_depth".to_string(), sender.depth() as f64),
                ]
                .into_iter()
                .collect(),
                unix_ms: unix_ms(),
            };
            let _ = session
                .put(keys.status("actor", &actor_id), status.encode())
                .wait();
            next_status = Instant::now() + Duration::from_secs_f64(cfg.status_period_s);
        }
    }
    // Give the sender a moment to deliver what is spooled; what is not acked stays on disk.
    sender.wait_empty(Duration::from_secs(10));
    tracing::info!(
        "actor `{actor_id}` stops: {done} episodes finished, {} not yet acked (kept in the spool)",
        sender.depth()
    );
    sender.stop();
    let _ = session.close().wait();
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;
    use foresight_common::env::{EnvSpec, Observation, StepResult};

    /// An environment server's answers to `tasks` and `spec`: one task, obs 4, action 3.
    struct OneTask;
    impl Environment for OneTask {
        fn tasks(&self) -> Vec<String> {
            vec!["pick".into()]
        }
        fn spec(&self, task: &str) -> anyhow::Result<EnvSpec> {
            Ok(EnvSpec {
                task: task.into(),
                instruction: String::new(),
                obs_dim: 4,
                action_dim: 3,
                privileged_dim: 0,
                control_hz: 10.0,
                max_steps: 40,
                stage_names: vec!["pick".into()],
                action_anchors: Vec::new(),
                binary_actions: Vec::new(),
            })
        }
        fn reset(&mut self, _: &str, _: u64) -> anyhow::Result<Observation> {
            anyhow::bail!("not rolled out here")
        }
        fn step(&mut self, _: &[f32]) -> anyhow::Result<StepResult> {
            anyhow::bail!("not rolled out here")
        }
    }

    fn interface(policy_tasks: &[&str], tasks: &[&str]) -> anyhow::Result<Interface> {
        let cfg = ActorConfig {
            env: "remote:arm-pick".into(),
            policy_tasks: policy_tasks.iter().map(|t| t.to_string()).collect(),
            ..Default::default()
        };
        let tasks: Vec<String> = tasks.iter().map(|t| t.to_string()).collect();
        actor_interface(&cfg, &OneTask, &tasks)
    }

    #[test]
    fn the_policy_task_list_sets_the_interface_and_every_rolled_task_must_be_in_it() {
        // Without policy_tasks the interface is the server's own task list.
        assert_eq!(interface(&[], &["pick"]).unwrap().tasks, vec!["pick"]);
        // With it, the learner's list in its order: the hash the learner's weights carry.
        let two = interface(&["drawer", "pick"], &["pick"]).unwrap();
        assert_eq!(two.tasks, vec!["drawer", "pick"]);
        assert_eq!((two.obs_dim, two.action_dim), (4, 3));
        assert_ne!(
            two.hash(),
            interface(&[], &["pick"]).unwrap().hash(),
            "a different task list must give another model-config hash"
        );
        let err = interface(&["drawer"], &["pick"]).unwrap_err().to_string();
        assert!(
            err.contains("task `pick` is not among policy_tasks"),
            "{err}"
        );
        let err = interface(&["drawer", "pick"], &["drawer"])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("task `drawer` is not served by the environment `remote:arm-pick`"),
            "{err}"
        );
    }
}
