//! The policy server (`foresight serve`): a checkpoint's best-of-K decisions for a robot stack
//! that owns its control loop. A Zenoh queryable on `<ns>/policy/<name>/*` answers `info` and
//! `act` queries in JSON (docs/serve.md): observation and task in; action chunk, its potential
//! and the policy version out. Every request is untrusted: its size, shape, values, task and K
//! are checked before the policy sees it, and anything wrong gets an error reply that says what
//! and how to fix it; the server never stops on a request.

use foresight_common::config::{MetricsConfig, ServiceConfig, ZenohConfig};
use foresight_common::metrics::ServiceMetrics;
use foresight_common::protocol::validate_key_chunk;
use foresight_policy::Policy;
use prometheus::{Histogram, IntCounterVec};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The serve protocol's version; a request with another one gets an error reply.
pub const SERVE_SCHEMA_VERSION: u32 = 1;

/// Longest `request_id` echoed back, in bytes.
pub const MAX_REQUEST_ID: usize = 128;

/// `foresight serve` configuration (TOML, `FORESIGHT_SERVE__*`, flags; see common::config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServeConfig {
    /// The server's name: it answers on `<namespace>/policy/<name>/*`.
    pub name: String,
    /// The checkpoint served (a ForesightFlow checkpoint: `train`, the learner, `reproduce`).
    pub checkpoint: PathBuf,
    /// Best-of-K candidates per decision when a request gives no `k`.
    pub k: usize,
    /// The largest `k` a request may ask for (K candidates cost K times the compute).
    pub max_k: usize,
    /// Largest request payload, in bytes; larger ones get an error reply unread.
    pub max_request_bytes: usize,
    /// Requests waiting for the worker at most; beyond it a request gets a `busy` error reply
    /// at once (the network is never blocked by a slow policy).
    pub queue: usize,
    /// Seed of the sampling noise of requests that give no `seed`.
    pub seed: u64,
    pub zenoh: ZenohConfig,
    pub metrics: MetricsConfig,
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            name: "default".into(),
            checkpoint: PathBuf::new(),
            k: 5,
            max_k: 64,
            max_request_bytes: 1 << 20,
            queue: 64,
            seed: 0,
            zenoh: ZenohConfig::default(),
            metrics: MetricsConfig::on_port(9105),
        }
    }
}

impl ServiceConfig for ServeConfig {
    const SERVICE: &'static str = "serve";

    fn validate(&self) -> Result<(), String> {
        validate_key_chunk("name", &self.name)?;
        if self.checkpoint.as_os_str().is_empty() {
            return Err(
                "checkpoint is not set; pass --checkpoint DIR (e.g. runs/<run>/checkpoints/latest)"
                    .into(),
            );
        }
        if self.k == 0 || self.max_k == 0 || self.k > self.max_k {
            return Err(format!(
                "k is {} and max_k {}; both must be >= 1 and k <= max_k",
                self.k, self.max_k
            ));
        }
        if self.max_request_bytes < 64 || self.queue == 0 {
            return Err("max_request_bytes must be >= 64 and queue >= 1".into());
        }
        Ok(())
    }
}

/// Which weights answer: the checkpoint's trainer step, its content hash (config, normalizer
/// and weights) and, for a learner's checkpoint, the weights version it had published.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyVersion {
    pub step: u64,
    pub content_hash: String,
    pub weights_version: Option<u64>,
}

impl PolicyVersion {
    /// Read from the checkpoint's `manifest.json` and `trainer.json`.
    pub fn of_checkpoint(dir: &Path) -> anyhow::Result<Self> {
        let read = |name: &str| -> anyhow::Result<serde_json::Value> {
            let path = dir.join(name);
            let bytes = std::fs::read(&path)
                .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
            serde_json::from_slice(&bytes)
                .map_err(|e| anyhow::anyhow!("{} is not JSON: {e}", path.display()))
        };
        let manifest = read("manifest.json")?;
        let trainer = read("trainer.json").unwrap_or_default();
        Ok(PolicyVersion {
            step: manifest["step"].as_u64().unwrap_or(0),
            content_hash: manifest["content_hash"].as_str().unwrap_or("").to_string(),
            weights_version: trainer["extra"]["weights_version"].as_u64(),
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ActRequest {
    schema_version: u32,
    task: String,
    observation: Vec<f64>,
    #[serde(default)]
    k: Option<usize>,
    #[serde(default)]
    seed: Option<u64>,
    #[serde(default)]
    request_id: Option<String>,
}

/// The reply to `act`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActReply {
    pub schema_version: u32,
    #[serde(default)]
    pub request_id: Option<String>,
    pub task: String,
    /// The chosen chunk: H rows of action_dim values, in the dataset's units.
    pub actions: Vec<Vec<f32>>,
    /// The chosen chunk's potential, one value per step.
    pub potential: Vec<f32>,
    /// The chunk potential: the mean of `potential`, the score best-of-K ranks by.
    pub chunk_potential: f32,
    /// Every candidate's score; `chosen` is the best.
    pub scores: Vec<f32>,
    pub chosen: usize,
    pub k: usize,
    pub policy_version: PolicyVersion,
    /// Milliseconds the server spent on the request (checks and the K-candidate decision).
    pub server_ms: f64,
}

/// Requests, by outcome, and the time spent on the accepted ones.
#[derive(Clone)]
pub struct ServeMetrics {
    pub base: ServiceMetrics,
    /// `foresight_serve_requests_total{op, outcome=ok|refused|busy}`.
    pub requests: IntCounterVec,
    /// `foresight_serve_decision_seconds`: checks and decision of an `act` request.
    pub decision: Histogram,
}

impl ServeMetrics {
    pub fn new(base: &ServiceMetrics) -> Self {
        ServeMetrics {
            requests: base.counter_vec(
                "foresight_serve_requests_total",
                "Policy server requests by operation and outcome (ok, refused, busy)",
                &["op", "outcome"],
            ),
            decision: base.histogram(
                "foresight_serve_decision_seconds",
                "Seconds from an act request's arrival at the worker to its decision",
                foresight_common::metrics::latency_buckets(),
            ),
            base: base.clone(),
        }
    }
}

/// A request refused: the reason (a metrics label) and the message sent back.
#[derive(Debug)]
pub struct Refused {
    pub reason: &'static str,
    pub message: String,
}

fn refuse(reason: &'static str, message: String) -> Refused {
    Refused { reason, message }
}

/// The policy with what it answers requests with.
pub struct PolicyServer {
    pub policy: Policy,
    pub version: PolicyVersion,
    pub default_k: usize,
    pub max_k: usize,
    pub max_request_bytes: usize,
    rng: ChaCha8Rng,
}

impl PolicyServer {
    /// Loads a ForesightFlow checkpoint (checked as every checkpoint is: shapes, finite
    /// weights, content hash).
    pub fn load(cfg: &ServeConfig) -> anyhow::Result<Self> {
        let dir =
            foresight_policy::checkpoint::resolve_checkpoint(&cfg.checkpoint).ok_or_else(|| {
                anyhow::anyhow!(
                    "no checkpoint at {} (no manifest.json): pass a checkpoint directory, e.g. \
                     runs/<run>/checkpoints/latest from `foresight train` or the learner",
                    cfg.checkpoint.display()
                )
            })?;
        let policy = foresight_policy::load_policy(&dir, None).map_err(|e| {
            anyhow::anyhow!(
                "cannot serve {}: {e:#}\n`foresight serve` serves ForesightFlow checkpoints (the \
                 learner's, `foresight train`'s, `reproduce`'s FF and BC ones); IDQL and FQL \
                 score with a separate critic and have no potential to return",
                dir.display()
            )
        })?;
        Ok(PolicyServer {
            policy,
            version: PolicyVersion::of_checkpoint(&dir)?,
            default_k: cfg.k,
            max_k: cfg.max_k,
            max_request_bytes: cfg.max_request_bytes,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
        })
    }

    /// The `info` reply: what a client must send and what it gets back.
    pub fn info(&self) -> serde_json::Value {
        let c = &self.policy.config;
        serde_json::json!({
            "schema_version": SERVE_SCHEMA_VERSION,
            "tasks": c.tasks,
            "obs_dim": c.obs_dim,
            "action_dim": c.action_dim,
            "horizon": c.horizon,
            "k": self.default_k,
            "max_k": self.max_k,
            "max_request_bytes": self.max_request_bytes,
            "has_potential": c.objective.has_potential(),
            "policy_version": self.version,
        })
    }

    /// Answers one `act` request (the raw payload); every check first, then the decision.
    pub fn act(&mut self, payload: &[u8]) -> Result<ActReply, Refused> {
        let t0 = Instant::now();
        if payload.len() > self.max_request_bytes {
            return Err(refuse(
                "too_large",
                format!(
                    "request has {} bytes, the server takes at most {} (max_request_bytes)",
                    payload.len(),
                    self.max_request_bytes
                ),
            ));
        }
        let req: ActRequest = serde_json::from_slice(payload).map_err(|e| {
            refuse(
                "malformed",
                format!(
                    "request is not a valid act request ({e}); send a JSON object {{\"schema_version\": \
                     {SERVE_SCHEMA_VERSION}, \"task\": NAME, \"observation\": [numbers], \"k\"?, \
                     \"seed\"?, \"request_id\"?}} (NaN and infinity are not JSON numbers: every \
                     observation value must be finite)"
                ),
            )
        })?;
        if req.schema_version != SERVE_SCHEMA_VERSION {
            return Err(refuse(
                "schema_version",
                format!(
                    "request speaks serve schema {}, this server speaks {SERVE_SCHEMA_VERSION}",
                    req.schema_version
                ),
            ));
        }
        let request_id = match req.request_id {
            Some(id) if id.len() > MAX_REQUEST_ID => {
                return Err(refuse(
                    "request_id",
                    format!(
                        "request_id has {} bytes, at most {MAX_REQUEST_ID} are echoed",
                        id.len()
                    ),
                ));
            }
            id => id,
        };
        let c = &self.policy.config;
        let task = c.tasks.iter().position(|t| *t == req.task).ok_or_else(|| {
            let shown: String = req.task.chars().take(64).collect();
            refuse(
                "task",
                format!(
                    "task `{shown}` is not one of this policy's tasks {:?}",
                    c.tasks
                ),
            )
        })?;
        if req.observation.len() != c.obs_dim {
            return Err(refuse(
                "observation_length",
                format!(
                    "observation has {} values, the policy takes obs_dim = {}",
                    req.observation.len(),
                    c.obs_dim
                ),
            ));
        }
        let obs: Vec<f32> = req.observation.iter().map(|&v| v as f32).collect();
        if let Some(i) = obs.iter().position(|v| !v.is_finite()) {
            return Err(refuse(
                "observation_not_finite",
                format!(
                    "observation[{i}] is {:e} (not a finite float32); every value must be finite",
                    req.observation[i]
                ),
            ));
        }
        let k = req.k.unwrap_or(self.default_k);
        if k == 0 || k > self.max_k {
            return Err(refuse(
                "k",
                format!("k is {k}; it must be in 1..={} (max_k)", self.max_k),
            ));
        }
        let decision = match req.seed {
            Some(seed) => self
                .policy
                .decide(&obs, task, k, &mut ChaCha8Rng::seed_from_u64(seed)),
            None => self.policy.decide(&obs, task, k, &mut self.rng),
        }
        .map_err(|e| refuse("policy", format!("the policy refused the request: {e:#}")))?;
        let da = c.action_dim;
        let chunk_potential = if decision.potential.is_empty() {
            f32::NAN
        } else {
            decision.potential.iter().sum::<f32>() / decision.potential.len() as f32
        };
        Ok(ActReply {
            schema_version: SERVE_SCHEMA_VERSION,
            request_id,
            task: req.task,
            actions: decision.chunk.chunks(da).map(|r| r.to_vec()).collect(),
            potential: decision.potential,
            chunk_potential,
            scores: decision.scores,
            chosen: decision.chosen,
            k,
            policy_version: self.version.clone(),
            server_ms: t0.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// The reply bytes for one query on operation `op` with `payload`, counted in `metrics`;
    /// a panic inside the policy is caught and answered as an error.
    pub fn handle(&mut self, op: &str, payload: &[u8], metrics: &ServeMetrics) -> Vec<u8> {
        let t0 = Instant::now();
        let result: Result<serde_json::Value, Refused> = match op {
            "info" => Ok(self.info()),
            "act" => {
                let caught =
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.act(payload)));
                match caught {
                    Ok(r) => {
                        r.map(|reply| serde_json::to_value(reply).expect("a reply serializes"))
                    }
                    Err(_) => Err(refuse(
                        "panic",
                        "internal error while deciding (the server keeps running); please \
                         report it with the request"
                            .into(),
                    )),
                }
            }
            other => {
                let shown: String = other.chars().take(64).collect();
                Err(refuse(
                    "operation",
                    format!("unknown operation `{shown}`; use `act` or `info`"),
                ))
            }
        };
        let op_label = if op == "act" || op == "info" {
            op
        } else {
            "other"
        };
        match result {
            Ok(v) => {
                metrics.requests.with_label_values(&[op_label, "ok"]).inc();
                if op == "act" {
                    metrics.decision.observe(t0.elapsed().as_secs_f64());
                }
                serde_json::to_vec(&v).expect("JSON serializes")
            }
            Err(r) => {
                metrics
                    .requests
                    .with_label_values(&[op_label, "refused"])
                    .inc();
                metrics.base.refuse(op_label, r.reason, &r.message);
                error_reply(&r.message)
            }
        }
    }
}

/// `{"schema_version": 1, "error": message}`.
pub fn error_reply(message: &str) -> Vec<u8> {
    serde_json::to_vec(&serde_json::json!({
        "schema_version": SERVE_SCHEMA_VERSION,
        "error": message,
    }))
    .expect("JSON serializes")
}

/// The key expression a server named `name` answers on in namespace `ns`.
pub fn policy_key(ns: &str, name: &str) -> String {
    format!("{ns}/policy/{name}")
}

/// Serves `server` on `session` under `<cfg.zenoh.namespace>/policy/<cfg.name>/*` until
/// `stop` is set. Queries wait in a bounded queue (`cfg.queue`) for the one worker (this
/// thread); when it is full a query gets a `busy` error reply at once. `ready` is called once
/// the queryable is declared.
pub fn serve(
    session: &zenoh::Session,
    cfg: &ServeConfig,
    mut server: PolicyServer,
    metrics: ServeMetrics,
    stop: Arc<AtomicBool>,
    ready: &mut dyn FnMut(),
) -> anyhow::Result<()> {
    use zenoh::Wait;
    let prefix = policy_key(&cfg.zenoh.namespace, &cfg.name);
    let (tx, rx) = std::sync::mpsc::sync_channel::<zenoh::query::Query>(cfg.queue);
    let early = metrics.clone();
    let max_bytes = server.max_request_bytes;
    let _queryable = session
        .declare_queryable(format!("{prefix}/*"))
        .callback(move |query| {
            // Oversized payloads are refused here, before they are copied anywhere.
            let size = query.payload().map_or(0, |p| p.len());
            let refusal = if size > max_bytes {
                early.base.refuse(
                    query.key_expr().as_str(),
                    "too_large",
                    &format!("{size} bytes"),
                );
                early.requests.with_label_values(&["act", "refused"]).inc();
                format!(
                    "request has {size} bytes, the server takes at most {max_bytes} \
                     (max_request_bytes)"
                )
            } else {
                match tx.try_send(query) {
                    Ok(()) => return,
                    Err(std::sync::mpsc::TrySendError::Full(q)) => {
                        early.requests.with_label_values(&["act", "busy"]).inc();
                        let key = q.key_expr().clone();
                        let _ = q
                            .reply(
                                key,
                                error_reply(
                                    "busy: the server's queue is full; retry later or raise \
                                     `queue`",
                                ),
                            )
                            .wait();
                        return;
                    }
                    Err(std::sync::mpsc::TrySendError::Disconnected(_)) => return,
                }
            };
            let key = query.key_expr().clone();
            let _ = query.reply(key, error_reply(&refusal)).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare the policy queryable on {prefix}/*: {e}"))?;
    ready();
    while !stop.load(Ordering::Relaxed) {
        let query = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(q) => q,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        };
        let key = query.key_expr().clone();
        let op = key
            .as_str()
            .strip_prefix(prefix.as_str())
            .and_then(|r| r.strip_prefix('/'))
            .unwrap_or("")
            .to_string();
        let payload = query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let reply = server.handle(&op, &payload, &metrics);
        if let Err(e) = query.reply(key, reply).wait() {
            tracing::warn!("cannot answer the policy query: {e}");
        }
    }
    Ok(())
}

/// One query to a policy server: `op` (`act` or `info`) with `payload`; the reply's bytes
/// (an `error` reply is still `Ok`: the caller reads it). An error when no server answers
/// within `timeout`; a query that no server was routed to yet is asked again until then.
pub fn request(
    session: &zenoh::Session,
    ns: &str,
    name: &str,
    op: &str,
    payload: Vec<u8>,
    timeout: Duration,
) -> anyhow::Result<Vec<u8>> {
    use zenoh::Wait;
    let key = format!("{}/{op}", policy_key(ns, name));
    let start = Instant::now();
    loop {
        let replies = session
            .get(&key)
            .payload(payload.clone())
            .timeout(timeout)
            .wait()
            .map_err(|e| anyhow::anyhow!("query {key} failed: {e}"))?;
        if let Ok(reply) = replies.recv() {
            let sample = reply.result().map_err(|e| {
                anyhow::anyhow!(
                    "{key} answered with a zenoh error: {:?}",
                    e.payload().to_bytes()
                )
            })?;
            return Ok(sample.payload().to_bytes().into_owned());
        }
        anyhow::ensure!(
            start.elapsed() + Duration::from_millis(50) < timeout,
            "no policy server answered on {key} within {timeout:?}; is `foresight serve --name \
             {name}` running in namespace {ns}?"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
