//! Prometheus metrics: one [`ServiceMetrics`] per service process, where the service registers
//! all its metrics, and a small HTTP server exposing them on `/metrics`.
//!
//! Every metric is named `foresight_<what>` and every service has
//! `foresight_refused_messages_total{service,key,reason}`, counting payloads it refused
//! (the `reason` of a [`crate::protocol::DecodeError`], or a service-specific one such as
//! `checksum`). Its `key` label is the key's pattern ([`key_pattern`]:
//! `<ns>/episodes/raw/*`, not each actor's key), so a sender inventing keys cannot grow the
//! number of series; and refusals are logged at most [`REFUSAL_LOGS_PER_WINDOW`] times per
//! [`REFUSAL_LOG_WINDOW`], with a count of the rest.

use prometheus::{
    Encoder, Gauge, GaugeVec, Histogram, HistogramOpts, HistogramVec, IntCounter, IntCounterVec,
    IntGauge, IntGaugeVec, Opts, Registry, TextEncoder,
};
use std::collections::{HashMap, HashSet};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Refusals logged per window; the rest are counted and summarized once the window ends.
pub const REFUSAL_LOGS_PER_WINDOW: u32 = 10;
/// The refusal log window.
pub const REFUSAL_LOG_WINDOW: Duration = Duration::from_secs(10);
/// Distinct values a label fed from message content may take per metric
/// ([`ServiceMetrics::bounded_label`]); later new values are counted as `other`.
pub const MAX_LABEL_VALUES: usize = 64;

/// The `key` label of a refusal: the key's pattern, with the per-sender chunk (actor id,
/// version, instance) replaced by `*`; a key of no known shape is `other` (a short plain name
/// such as `replay` stays as it is).
pub fn key_pattern(key: &str) -> String {
    let chunks: Vec<&str> = key.split('/').collect();
    let pattern = |i: usize, tail: &str| format!("{}/{tail}", chunks[..i].join("/"));
    for i in 0..chunks.len() {
        let rest = &chunks[i..];
        match rest {
            ["episodes", kind @ ("raw" | "labeled"), _] => {
                return pattern(i, &format!("episodes/{kind}/*"));
            }
            ["ack", _] => return pattern(i, "ack/*"),
            ["weights", "latest"] => return key.to_string(),
            ["weights", "v", _] => return pattern(i, "weights/v/*"),
            ["status", _, _] => return pattern(i, "status/*/*"),
            ["env", _, ..] => return pattern(i, "env/*/**"),
            _ => {}
        }
    }
    let plain = !key.is_empty()
        && key.len() <= 32
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if plain {
        key.to_string()
    } else {
        "other".into()
    }
}

#[derive(Debug)]
struct LogLimit {
    window_start: Instant,
    logged: u32,
    suppressed: u64,
}

/// The metrics registry of one service process.
#[derive(Clone)]
pub struct ServiceMetrics {
    pub service: String,
    pub registry: Registry,
    /// `foresight_refused_messages_total{service,key,reason}`.
    pub refused: IntCounterVec,
    /// `foresight_up{service}`: 1 while the service runs.
    pub up: IntGaugeVec,
    log_limit: Arc<Mutex<LogLimit>>,
    label_values: Arc<Mutex<HashMap<String, HashSet<String>>>>,
}

fn register<C: prometheus::core::Collector + Clone + 'static>(
    registry: &Registry,
    c: C,
    name: &str,
) -> C {
    registry
        .register(Box::new(c.clone()))
        .unwrap_or_else(|e| panic!("metric `{name}` registered twice or invalid: {e}"));
    c
}

impl ServiceMetrics {
    /// A registry for `service` with the shared metrics already registered.
    pub fn new(service: &str) -> Self {
        let registry = Registry::new();
        let refused = register(
            &registry,
            IntCounterVec::new(
                Opts::new(
                    "foresight_refused_messages_total",
                    "Payloads refused by this service, by key and reason",
                ),
                &["service", "key", "reason"],
            )
            .expect("valid metric"),
            "foresight_refused_messages_total",
        );
        let up = register(
            &registry,
            IntGaugeVec::new(
                Opts::new("foresight_up", "1 while the service runs"),
                &["service"],
            )
            .expect("valid metric"),
            "foresight_up",
        );
        up.with_label_values(&[service]).set(1);
        ServiceMetrics {
            service: service.to_string(),
            registry,
            refused,
            up,
            log_limit: Arc::new(Mutex::new(LogLimit {
                window_start: Instant::now(),
                logged: 0,
                suppressed: 0,
            })),
            label_values: Arc::default(),
        }
    }

    /// Counts one refused payload on `key` (under its [`key_pattern`]) for `reason`, and logs
    /// it at warn level, rate-limited.
    pub fn refuse(&self, key: &str, reason: &str, detail: &dyn std::fmt::Display) {
        self.refused
            .with_label_values(&[self.service.as_str(), &key_pattern(key), reason])
            .inc();
        if let Some(suppressed) = self.may_log() {
            if suppressed > 0 {
                tracing::warn!(
                    service = %self.service,
                    "{suppressed} more refused messages were not logged in the last {:?} \
                     (see foresight_refused_messages_total)",
                    REFUSAL_LOG_WINDOW
                );
            }
            tracing::warn!(service = %self.service, key, reason, "refused message: {detail}");
        }
    }

    /// `Some(suppressed since the last window)` when a refusal may be logged now.
    fn may_log(&self) -> Option<u64> {
        let mut l = self.log_limit.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        let mut carried = 0;
        if now.duration_since(l.window_start) >= REFUSAL_LOG_WINDOW {
            carried = l.suppressed;
            *l = LogLimit {
                window_start: now,
                logged: 0,
                suppressed: 0,
            };
        }
        if l.logged < REFUSAL_LOGS_PER_WINDOW {
            l.logged += 1;
            Some(carried)
        } else {
            l.suppressed += 1;
            None
        }
    }

    /// How many payloads on `key` (its pattern) were refused for `reason` so far.
    pub fn refused_count(&self, key: &str, reason: &str) -> u64 {
        self.refused
            .with_label_values(&[self.service.as_str(), &key_pattern(key), reason])
            .get()
    }

    /// `value` as a label of `metric` when it is one of the first [`MAX_LABEL_VALUES`]
    /// distinct values seen for it, else `other`: for labels fed from message content (a task
    /// name), so that no sender can grow the number of series.
    pub fn bounded_label(&self, metric: &str, value: &str) -> String {
        let mut m = self.label_values.lock().unwrap_or_else(|e| e.into_inner());
        let seen = m.entry(metric.to_string()).or_default();
        if seen.contains(value) {
            return value.to_string();
        }
        if seen.len() < MAX_LABEL_VALUES && value.len() <= 128 {
            seen.insert(value.to_string());
            return value.to_string();
        }
        "other".into()
    }

    pub fn counter(&self, name: &str, help: &str) -> IntCounter {
        register(
            &self.registry,
            IntCounter::new(name, help).expect("valid metric"),
            name,
        )
    }

    pub fn counter_vec(&self, name: &str, help: &str, labels: &[&str]) -> IntCounterVec {
        register(
            &self.registry,
            IntCounterVec::new(Opts::new(name, help), labels).expect("valid metric"),
            name,
        )
    }

    pub fn int_gauge(&self, name: &str, help: &str) -> IntGauge {
        register(
            &self.registry,
            IntGauge::new(name, help).expect("valid metric"),
            name,
        )
    }

    pub fn int_gauge_vec(&self, name: &str, help: &str, labels: &[&str]) -> IntGaugeVec {
        register(
            &self.registry,
            IntGaugeVec::new(Opts::new(name, help), labels).expect("valid metric"),
            name,
        )
    }

    pub fn gauge(&self, name: &str, help: &str) -> Gauge {
        register(
            &self.registry,
            Gauge::new(name, help).expect("valid metric"),
            name,
        )
    }

    pub fn gauge_vec(&self, name: &str, help: &str, labels: &[&str]) -> GaugeVec {
        register(
            &self.registry,
            GaugeVec::new(Opts::new(name, help), labels).expect("valid metric"),
            name,
        )
    }

    /// A histogram with explicit bucket upper bounds (see [`latency_buckets`]).
    pub fn histogram(&self, name: &str, help: &str, buckets: Vec<f64>) -> Histogram {
        register(
            &self.registry,
            Histogram::with_opts(HistogramOpts::new(name, help).buckets(buckets))
                .expect("valid metric"),
            name,
        )
    }

    pub fn histogram_vec(
        &self,
        name: &str,
        help: &str,
        labels: &[&str],
        buckets: Vec<f64>,
    ) -> HistogramVec {
        register(
            &self.registry,
            HistogramVec::new(HistogramOpts::new(name, help).buckets(buckets), labels)
                .expect("valid metric"),
            name,
        )
    }

    /// The text exposition format of every registered metric.
    pub fn render(&self) -> String {
        render(&self.registry)
    }

    /// Serves `/metrics` on `listen` (`host:port`; port 0 picks one).
    pub fn serve(&self, listen: &str) -> anyhow::Result<MetricsServer> {
        MetricsServer::start(self.registry.clone(), listen)
    }
}

/// Bucket bounds in seconds from 0.5 ms to 10 s, for latencies.
pub fn latency_buckets() -> Vec<f64> {
    vec![
        0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
    ]
}

/// The text exposition format of `registry`.
pub fn render(registry: &Registry) -> String {
    let mut buf = Vec::new();
    TextEncoder::new()
        .encode(&registry.gather(), &mut buf)
        .expect("text encoding into a Vec cannot fail");
    String::from_utf8(buf).expect("the text format is UTF-8")
}

/// A running `/metrics` HTTP server; stops when dropped.
pub struct MetricsServer {
    addr: SocketAddr,
    server: Arc<tiny_http::Server>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl MetricsServer {
    /// Binds `listen` and serves `registry` on `GET /metrics` (and `/` for a pointer to it).
    pub fn start(registry: Registry, listen: &str) -> anyhow::Result<Self> {
        let server = tiny_http::Server::http(listen).map_err(|e| {
            anyhow::anyhow!(
                "cannot serve metrics on `{listen}`: {e}; set metrics.listen (FORESIGHT_METRICS, \
                 --metrics) to a free host:port, or port 0 for any free port"
            )
        })?;
        let addr = server
            .server_addr()
            .to_ip()
            .ok_or_else(|| anyhow::anyhow!("metrics server on `{listen}` has no IP address"))?;
        let server = Arc::new(server);
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let server = server.clone();
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("metrics-http".into())
                .spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        let Ok(req) = server.recv() else { break };
                        let response = match (req.method(), req.url()) {
                            (tiny_http::Method::Get, "/metrics") => {
                                tiny_http::Response::from_string(render(&registry)).with_header(
                                    "Content-Type: text/plain; version=0.0.4; charset=utf-8"
                                        .parse::<tiny_http::Header>()
                                        .expect("static header"),
                                )
                            }
                            (tiny_http::Method::Get, "/") => {
                                tiny_http::Response::from_string("foresight: see /metrics\n")
                            }
                            _ => tiny_http::Response::from_string("not found; try /metrics\n")
                                .with_status_code(404),
                        };
                        let _ = req.respond(response);
                    }
                })?
        };
        tracing::info!("metrics on http://{addr}/metrics");
        Ok(MetricsServer {
            addr,
            server,
            stop,
            thread: Some(thread),
        })
    }

    /// The bound address (the real port when 0 was asked for).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for MetricsServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.server.unblock();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Fetches `http://<addr>/metrics` with a plain blocking request (for tests and `foresight up`'s
/// metrics snapshot).
pub fn scrape(addr: SocketAddr) -> anyhow::Result<String> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect_timeout(&addr, std::time::Duration::from_secs(5))?;
    s.set_read_timeout(Some(std::time::Duration::from_secs(5)))?;
    write!(
        s,
        "GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )?;
    let mut out = String::new();
    s.read_to_string(&mut out)?;
    let (head, body) = out
        .split_once("\r\n\r\n")
        .ok_or_else(|| anyhow::anyhow!("metrics response from {addr} has no body"))?;
    if !head.starts_with("HTTP/1.1 200") {
        anyhow::bail!(
            "metrics request to {addr} failed: {}",
            head.lines().next().unwrap_or("")
        );
    }
    Ok(decode_chunked_if_needed(head, body))
}

fn decode_chunked_if_needed(head: &str, body: &str) -> String {
    if !head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        return body.to_string();
    }
    let mut out = String::new();
    let mut rest = body;
    while let Some((size_line, after)) = rest.split_once("\r\n") {
        let Ok(size) = usize::from_str_radix(size_line.trim(), 16) else {
            break;
        };
        if size == 0 || after.len() < size {
            break;
        }
        out.push_str(&after[..size]);
        rest = after[size..].trim_start_matches("\r\n");
    }
    out
}

/// The value of the sample `name{labels}` in a text exposition, where `labels` are
/// `key="value"` pairs that must all be present (in any order). `None` when absent.
pub fn sample_value(exposition: &str, name: &str, labels: &[(&str, &str)]) -> Option<f64> {
    exposition.lines().find_map(|line| {
        if line.starts_with('#') {
            return None;
        }
        let (series, value) = line.rsplit_once(' ')?;
        let (metric, label_text) = match series.split_once('{') {
            Some((m, l)) => (m, l.trim_end_matches('}')),
            None => (series, ""),
        };
        if metric != name {
            return None;
        }
        let all = labels
            .iter()
            .all(|(k, v)| label_text.contains(&format!("{k}=\"{v}\"")));
        if all { value.parse().ok() } else { None }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serves_and_parses_metrics() {
        let m = ServiceMetrics::new("test");
        let c = m.counter_vec("foresight_things_total", "things", &["kind"]);
        c.with_label_values(&["a"]).inc_by(3);
        m.refuse("ns/episodes/raw/x", "malformed", &"bad bytes");
        m.refuse("ns/episodes/raw/x", "malformed", &"bad bytes");
        let h = m.histogram("foresight_lat_seconds", "lat", latency_buckets());
        h.observe(0.01);
        assert_eq!(m.refused_count("ns/episodes/raw/x", "malformed"), 2);

        let server = m.serve("127.0.0.1:0").unwrap();
        let text = scrape(server.local_addr()).unwrap();
        assert_eq!(
            sample_value(&text, "foresight_things_total", &[("kind", "a")]),
            Some(3.0)
        );
        assert_eq!(
            sample_value(
                &text,
                "foresight_refused_messages_total",
                &[
                    ("service", "test"),
                    ("key", "ns/episodes/raw/*"),
                    ("reason", "malformed")
                ]
            ),
            Some(2.0)
        );
        assert_eq!(
            sample_value(&text, "foresight_up", &[("service", "test")]),
            Some(1.0)
        );
        assert_eq!(
            sample_value(&text, "foresight_lat_seconds_count", &[]),
            Some(1.0)
        );
        assert_eq!(sample_value(&text, "foresight_absent", &[]), None);
        let addr = server.local_addr();
        drop(server);
        assert!(scrape(addr).is_err(), "server stops when dropped");
    }

    #[test]
    fn refusal_series_are_bounded_by_key_pattern() {
        assert_eq!(key_pattern("ns/a/episodes/raw/x-1"), "ns/a/episodes/raw/*");
        assert_eq!(
            key_pattern("ns/episodes/labeled/y"),
            "ns/episodes/labeled/*"
        );
        assert_eq!(key_pattern("foresight/ack/actor-3"), "foresight/ack/*");
        assert_eq!(
            key_pattern("foresight/weights/latest"),
            "foresight/weights/latest"
        );
        assert_eq!(
            key_pattern("foresight/weights/v/17"),
            "foresight/weights/v/*"
        );
        assert_eq!(key_pattern("replay"), "replay");
        assert_eq!(key_pattern("/tmp/spool/abc.ep"), "other");
        let m = ServiceMetrics::new("labeler");
        for i in 0..10_000 {
            m.refuse(
                &format!("foresight/episodes/raw/a{i}"),
                "not_foresight",
                &"junk",
            );
        }
        assert_eq!(
            m.refused_count("foresight/episodes/raw/zzz", "not_foresight"),
            10_000
        );
        let text = m.render();
        let series = text
            .lines()
            .filter(|l| l.starts_with("foresight_refused_messages_total{"))
            .count();
        assert_eq!(series, 1, "{text}");
        // Logged at most REFUSAL_LOGS_PER_WINDOW times in this window.
        assert_eq!(m.log_limit.lock().unwrap().suppressed, 10_000 - 10);

        for i in 0..1000 {
            m.bounded_label("foresight_x_total", &format!("task{i}"));
        }
        assert_eq!(m.bounded_label("foresight_x_total", "task3"), "task3");
        assert_eq!(m.bounded_label("foresight_x_total", "task999"), "other");
    }

    #[test]
    fn busy_port_is_a_clear_error() {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap().to_string();
        let err = MetricsServer::start(Registry::new(), &addr)
            .err()
            .expect("port is taken");
        assert!(err.to_string().contains("metrics.listen"), "{err}");
    }
}
