//! Service configuration: one struct per service, read from (lowest to highest precedence)
//!
//! 1. the struct's defaults,
//! 2. a TOML file (`--config PATH` or `FORESIGHT_CONFIG=PATH`),
//! 3. `FORESIGHT_*` environment variables,
//! 4. command-line flags (`--router`, `--peer`, `--listen`, `--metrics`, `--namespace`,
//!    `--set key=value`).
//!
//! Environment variables: `FORESIGHT_<SERVICE>__<KEY>` sets a key of that service
//! (`FORESIGHT_LABELER__ANNOTATION_DIR=/data/ann`), `FORESIGHT_ZENOH__<KEY>` and
//! `FORESIGHT_METRICS__<KEY>` set the shared sections (`__` separates nesting levels), and the
//! shortcuts `FORESIGHT_ROUTER=tcp/host:7447[,tcp/...]` (client of those routers),
//! `FORESIGHT_PEERS=tcp/127.0.0.1:7450[,...]` (a peer connecting to those peers),
//! `FORESIGHT_LISTEN=tcp/0.0.0.0:7447[,...]`, `FORESIGHT_NAMESPACE`, `FORESIGHT_METRICS=addr:port`.
//! Variables of other services are ignored, so one environment can serve a whole compose file.
//!
//! Unknown keys are errors; every error names the key, where its value came from, and a fix.

use crate::protocol::{Keys, validate_key_chunk};
use figment::providers::{Format, Serialized, Toml};
use figment::value::{Dict, Map, Value};
use figment::{Figment, Metadata, Profile, Provider};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// A service's configuration struct. It must `#[serde(deny_unknown_fields)]` and have a
/// `zenoh: ZenohConfig` and a `metrics: MetricsConfig` field, which the shared flags and
/// variables set.
pub trait ServiceConfig: Serialize + DeserializeOwned + Default {
    /// The service name: `router`, `actor`, `labeler`, `learner`; also the env prefix
    /// `FORESIGHT_<SERVICE>__`.
    const SERVICE: &'static str;

    /// Checks across keys, run after loading; the error text names the key and the fix.
    fn validate(&self) -> Result<(), String> {
        Ok(())
    }
}

/// A configuration error: every problem found, each naming its key, source and a fix.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    pub service: String,
    pub problems: Vec<String>,
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "invalid {} configuration:", self.service)?;
        for p in &self.problems {
            write!(f, "\n  - {p}")?;
        }
        Ok(())
    }
}

impl std::error::Error for ConfigError {}

/// The Zenoh role of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ZenohMode {
    /// Talks to other peers directly (the all-in-one mode on loopback).
    Peer,
    /// Talks through the routers in `connect` (a cluster).
    Client,
    /// Routes for others (`foresight router`).
    Router,
}

impl ZenohMode {
    fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
            ZenohMode::Router => "router",
        }
    }
}

/// The `[zenoh]` section every service has.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohConfig {
    pub mode: ZenohMode,
    /// Endpoints to connect to, e.g. `tcp/10.0.0.5:7447`. Required in client mode.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7450`.
    pub listen: Vec<String>,
    /// Prefix of every key expression; services only hear each other within one namespace.
    pub namespace: String,
    /// UDP multicast discovery of peers and routers; off by default so that separate
    /// deployments (and parallel tests) on one host never meet by accident.
    pub multicast_scouting: bool,
    /// Initial period between connection retries, in milliseconds.
    pub retry_period_ms: u64,
    /// Maximum period between connection retries, in milliseconds.
    pub retry_period_max_ms: u64,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        ZenohConfig {
            mode: ZenohMode::Peer,
            connect: vec![],
            listen: vec![],
            namespace: crate::protocol::DEFAULT_NAMESPACE.to_string(),
            multicast_scouting: false,
            retry_period_ms: 250,
            retry_period_max_ms: 2000,
        }
    }
}

impl ZenohConfig {
    /// A client of the routers at `endpoints`.
    pub fn client(endpoints: &[&str]) -> Self {
        ZenohConfig {
            mode: ZenohMode::Client,
            connect: endpoints.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        }
    }

    /// A peer listening on `listen` and connecting to `connect`, e.g. for the all-in-one mode
    /// on loopback (one service listens on `tcp/127.0.0.1:<port>`, the others connect to it;
    /// peers then find each other by gossip).
    pub fn peer(listen: &[&str], connect: &[&str]) -> Self {
        ZenohConfig {
            mode: ZenohMode::Peer,
            listen: listen.iter().map(|s| s.to_string()).collect(),
            connect: connect.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        }
    }

    /// A router listening on `listen`.
    pub fn router(listen: &[&str]) -> Self {
        ZenohConfig {
            mode: ZenohMode::Router,
            listen: listen.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        }
    }

    /// The key expressions of this deployment.
    pub fn keys(&self) -> Result<Keys, String> {
        Keys::new(&self.namespace).map_err(|e| format!("zenoh.namespace: {e}"))
    }

    /// Checks the endpoints and the mode; errors name the key and the fix.
    pub fn validate(&self) -> Result<(), String> {
        self.keys()?;
        for (key, eps) in [
            ("zenoh.connect", &self.connect),
            ("zenoh.listen", &self.listen),
        ] {
            for ep in eps {
                ep.parse::<zenoh::config::EndPoint>().map_err(|e| {
                    format!(
                        "{key}: `{ep}` is not a Zenoh endpoint ({e}); write it as \
                         `tcp/<host>:<port>`, e.g. `tcp/127.0.0.1:7447`"
                    )
                })?;
            }
        }
        if self.mode == ZenohMode::Client && self.connect.is_empty() {
            return Err(
                "zenoh.connect is empty but zenoh.mode is `client`; set the router with \
                 FORESIGHT_ROUTER=tcp/<host>:7447, --router, or zenoh.connect in the config file"
                    .into(),
            );
        }
        if self.mode == ZenohMode::Router && self.listen.is_empty() {
            return Err("zenoh.listen is empty but zenoh.mode is `router`; set \
                 FORESIGHT_LISTEN=tcp/0.0.0.0:7447, --listen, or zenoh.listen"
                .into());
        }
        Ok(())
    }

    /// The Zenoh session configuration.
    pub fn to_zenoh(&self) -> anyhow::Result<zenoh::Config> {
        self.validate().map_err(anyhow::Error::msg)?;
        let mut c = zenoh::Config::default();
        fn json<T: Serialize + ?Sized>(v: &T) -> String {
            serde_json::to_string(v).expect("config values serialize to JSON")
        }
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| anyhow::anyhow!("zenoh config `{key}` = {value}: {e}"))
        };
        set(&mut c, "mode", json(self.mode.as_str()))?;
        set(&mut c, "connect/endpoints", json(&self.connect))?;
        set(&mut c, "listen/endpoints", json(&self.listen))?;
        set(
            &mut c,
            "scouting/multicast/enabled",
            json(&self.multicast_scouting),
        )?;
        // Never give up on a router that is down or restarting. A peer opens at once and keeps
        // trying in the background; a client can't run without its router, so opening waits
        // (retrying) until the router answers. Metrics are served before the session opens.
        let timeout = if self.mode == ZenohMode::Client {
            "-1"
        } else {
            "0"
        };
        set(&mut c, "connect/timeout_ms", timeout.into())?;
        set(&mut c, "connect/exit_on_failure", "false".into())?;
        set(
            &mut c,
            "connect/retry",
            format!(
                "{{\"period_init_ms\": {}, \"period_max_ms\": {}, \"period_increase_factor\": 2.0}}",
                self.retry_period_ms,
                self.retry_period_max_ms.max(self.retry_period_ms)
            ),
        )?;
        Ok(c)
    }

    /// Opens a Zenoh session with this configuration.
    pub fn open(&self) -> anyhow::Result<zenoh::Session> {
        use zenoh::Wait;
        let config = self.to_zenoh()?;
        zenoh::open(config).wait().map_err(|e| {
            anyhow::anyhow!(
                "cannot open the Zenoh session ({} mode, listen {:?}, connect {:?}): {e}; \
                 check that the listen ports are free and the endpoints are well formed",
                self.mode.as_str(),
                self.listen,
                self.connect
            )
        })
    }
}

/// The `[metrics]` section every service has.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsConfig {
    /// `host:port` of the Prometheus `/metrics` endpoint; port 0 picks a free one (printed at
    /// start); an empty string disables the endpoint.
    pub listen: String,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig {
            listen: "0.0.0.0:9100".into(),
        }
    }
}

/// `foresight router`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RouterConfig {
    pub zenoh: ZenohConfig,
    pub metrics: MetricsConfig,
}

impl Default for RouterConfig {
    fn default() -> Self {
        RouterConfig {
            zenoh: ZenohConfig::router(&["tcp/0.0.0.0:7447"]),
            metrics: MetricsConfig {
                listen: "0.0.0.0:9101".into(),
            },
        }
    }
}

impl ServiceConfig for RouterConfig {
    const SERVICE: &'static str = "router";

    fn validate(&self) -> Result<(), String> {
        if self.zenoh.mode != ZenohMode::Router {
            return Err(format!(
                "zenoh.mode is `{}` but `foresight router` runs a router; remove the key or \
                 set it to `router`",
                self.zenoh.mode.as_str()
            ));
        }
        Ok(())
    }
}

/// `foresight labeler`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LabelerConfig {
    /// Instance name, part of the status and liveliness keys.
    pub instance: String,
    /// Directory of annotation files for robot episodes (docs/labeling.md); optional.
    pub annotation_dir: Option<PathBuf>,
    /// Where episodes that can't be labeled yet are kept until an annotation arrives.
    pub hold_dir: PathBuf,
    /// How often held episodes are retried against the annotation directory, in seconds.
    pub rescan_s: f64,
    /// How many recently labeled episodes are kept to answer duplicates without relabeling.
    pub dedup_cache: usize,
    /// Period of the status message, in seconds.
    pub status_period_s: f64,
    /// The labeler's ed25519 secret key file (`foresight keys init DIR` makes
    /// `DIR/labeler.key`); every labeled episode is signed with it and the learner refuses
    /// any other. Required to run.
    pub signing_key: Option<PathBuf>,
    /// Where raw episodes refused for their content are kept for inspection (never labeled);
    /// default `<hold_dir>/quarantine`.
    pub quarantine_dir: Option<PathBuf>,
    /// Byte cap of the quarantine directory.
    pub quarantine_max_bytes: u64,
    /// Bounds every raw episode must keep (docs/security.md).
    pub limits: crate::validate::EpisodeLimits,
    pub zenoh: ZenohConfig,
    pub metrics: MetricsConfig,
}

impl Default for LabelerConfig {
    fn default() -> Self {
        LabelerConfig {
            instance: "labeler".into(),
            annotation_dir: None,
            hold_dir: PathBuf::from("runs/labeler/unlabeled"),
            rescan_s: 5.0,
            dedup_cache: 4096,
            status_period_s: 2.0,
            signing_key: None,
            quarantine_dir: None,
            quarantine_max_bytes: crate::quarantine::DEFAULT_QUARANTINE_BYTES,
            limits: crate::validate::EpisodeLimits::default(),
            zenoh: ZenohConfig::default(),
            metrics: MetricsConfig {
                listen: "0.0.0.0:9102".into(),
            },
        }
    }
}

impl LabelerConfig {
    /// `quarantine_dir`, or `<hold_dir>/quarantine`.
    pub fn quarantine_dir(&self) -> PathBuf {
        self.quarantine_dir
            .clone()
            .unwrap_or_else(|| self.hold_dir.join("quarantine"))
    }
}

impl ServiceConfig for LabelerConfig {
    const SERVICE: &'static str = "labeler";

    fn validate(&self) -> Result<(), String> {
        validate_key_chunk("instance", &self.instance)?;
        if !self.rescan_s.is_finite() || self.rescan_s <= 0.0 {
            return Err(format!("rescan_s is {}; it must be > 0", self.rescan_s));
        }
        if !self.status_period_s.is_finite() || self.status_period_s <= 0.0 {
            return Err(format!(
                "status_period_s is {}; it must be > 0",
                self.status_period_s
            ));
        }
        self.limits.validate()
    }
}

/// Flags every service subcommand takes; `#[command(flatten)]` it into the subcommand's args.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ServiceArgs {
    /// TOML configuration file (also `FORESIGHT_CONFIG`).
    #[arg(long, value_name = "PATH")]
    pub config: Option<PathBuf>,
    /// Be a client of these routers, e.g. `tcp/10.0.0.5:7447` (also `FORESIGHT_ROUTER`).
    #[arg(long, value_name = "ENDPOINT", value_delimiter = ',')]
    pub router: Vec<String>,
    /// Be a peer connecting to these peers' endpoints, e.g. `tcp/127.0.0.1:7450` (the
    /// all-in-one mode on loopback; also `FORESIGHT_PEERS`).
    #[arg(long = "peer", value_name = "ENDPOINT", value_delimiter = ',')]
    pub peers: Vec<String>,
    /// Listen on these Zenoh endpoints (also `FORESIGHT_LISTEN`).
    #[arg(long, value_name = "ENDPOINT", value_delimiter = ',')]
    pub listen: Vec<String>,
    /// Key-expression namespace (also `FORESIGHT_NAMESPACE`).
    #[arg(long)]
    pub namespace: Option<String>,
    /// `host:port` of the /metrics endpoint (also `FORESIGHT_METRICS`).
    #[arg(long, value_name = "ADDR")]
    pub metrics: Option<String>,
    /// Set any key, e.g. `--set zenoh.retry_period_ms=100` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// One layer of values with a name that says where they came from, for error messages.
struct Layer {
    name: String,
    dict: Dict,
}

impl Provider for Layer {
    fn metadata(&self) -> Metadata {
        Metadata::named(self.name.clone())
    }
    fn data(&self) -> Result<Map<Profile, Dict>, figment::Error> {
        Ok(Profile::Default.collect(self.dict.clone()))
    }
}

fn layer(name: String, key: &str, value: Value) -> Layer {
    let dict = match figment::util::nest(key, value) {
        Value::Dict(_, d) => d,
        _ => unreachable!("nest of a non-empty key is a dict"),
    };
    Layer { name, dict }
}

fn list_value(s: &str) -> Value {
    let items: Vec<String> = s
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(String::from)
        .collect();
    Value::from(items)
}

/// A value from a variable or `--set`: figment's parsing, except that a number in exponent
/// form (`1e-3`, `2.5E4`), which figment leaves a string, is a float.
fn scalar_value(text: &str) -> Value {
    let numeric = text.starts_with(|c: char| c.is_ascii_digit() || "+-.".contains(c))
        && text.contains(['e', 'E']);
    match text.parse::<f64>() {
        Ok(x) if numeric && x.is_finite() => Value::from(x),
        _ => Value::from_str(text).expect("infallible"),
    }
}

/// `zenoh.mode` and `zenoh.connect` from one source: a client of routers or a peer of peers.
fn connect_layers(source: String, mode: ZenohMode, endpoints: Value) -> [Layer; 2] {
    [
        layer(source.clone(), "zenoh.mode", Value::from(mode.as_str())),
        layer(source, "zenoh.connect", endpoints),
    ]
}

/// The layers from environment variables `vars` (usually `std::env::vars()`) for `service`.
fn env_layers(service: &str, vars: &[(String, String)]) -> Vec<Layer> {
    let own = format!("FORESIGHT_{}__", service.to_ascii_uppercase());
    let mut layers = Vec::new();
    let mut sorted: Vec<&(String, String)> = vars.iter().collect();
    sorted.sort();
    for (name, value) in sorted {
        let var = format!("environment variable {name}");
        let key = match name.as_str() {
            "FORESIGHT_ROUTER" => {
                layers.extend(connect_layers(var, ZenohMode::Client, list_value(value)));
                continue;
            }
            "FORESIGHT_PEERS" => {
                layers.extend(connect_layers(var, ZenohMode::Peer, list_value(value)));
                continue;
            }
            "FORESIGHT_LISTEN" => {
                layers.push(layer(var, "zenoh.listen", list_value(value)));
                continue;
            }
            "FORESIGHT_NAMESPACE" => "zenoh.namespace".to_string(),
            "FORESIGHT_METRICS" => "metrics.listen".to_string(),
            _ => {
                if let Some(rest) = name.strip_prefix(&own) {
                    rest.to_ascii_lowercase().replace("__", ".")
                } else if let Some(rest) = name
                    .strip_prefix("FORESIGHT_ZENOH__")
                    .or_else(|| name.strip_prefix("FORESIGHT_METRICS__"))
                {
                    let section = if name.starts_with("FORESIGHT_ZENOH__") {
                        "zenoh"
                    } else {
                        "metrics"
                    };
                    format!("{section}.{}", rest.to_ascii_lowercase().replace("__", "."))
                } else {
                    continue;
                }
            }
        };
        if key.is_empty() || key.split('.').any(str::is_empty) {
            continue;
        }
        layers.push(layer(var, &key, scalar_value(value)));
    }
    layers
}

fn flag_layers(args: &ServiceArgs) -> Result<Vec<Layer>, String> {
    let mut layers = Vec::new();
    if !args.router.is_empty() {
        layers.extend(connect_layers(
            "flag --router".into(),
            ZenohMode::Client,
            Value::from(args.router.clone()),
        ));
    }
    if !args.peers.is_empty() {
        layers.extend(connect_layers(
            "flag --peer".into(),
            ZenohMode::Peer,
            Value::from(args.peers.clone()),
        ));
    }
    if !args.listen.is_empty() {
        layers.push(layer(
            "flag --listen".into(),
            "zenoh.listen",
            Value::from(args.listen.clone()),
        ));
    }
    if let Some(ns) = &args.namespace {
        layers.push(layer(
            "flag --namespace".into(),
            "zenoh.namespace",
            Value::from(ns.clone()),
        ));
    }
    if let Some(m) = &args.metrics {
        layers.push(layer(
            "flag --metrics".into(),
            "metrics.listen",
            Value::from(m.clone()),
        ));
    }
    for kv in &args.set {
        let Some((k, v)) = kv.split_once('=') else {
            return Err(format!(
                "--set `{kv}` has no `=`; write it as --set key=value, e.g. --set zenoh.namespace=lab"
            ));
        };
        let k = k.trim();
        if k.is_empty() || k.split('.').any(str::is_empty) {
            return Err(format!(
                "--set `{kv}`: `{k}` is not a key; write it as --set section.key=value"
            ));
        }
        layers.push(layer(format!("flag --set {k}"), k, scalar_value(v.trim())));
    }
    Ok(layers)
}

fn describe(service: &str, e: figment::Error) -> Vec<String> {
    let env_prefix = format!("FORESIGHT_{}__", service.to_ascii_uppercase());
    e.into_iter()
        .map(|err| {
            let key = err.path.join(".");
            let source = err
                .metadata
                .as_ref()
                .map(|m| match &m.source {
                    Some(figment::Source::File(p)) => format!(" (from {})", p.display()),
                    _ => format!(" (from {})", m.name),
                })
                .unwrap_or_default();
            let fix = match &err.kind {
                figment::error::Kind::UnknownField(field, expected) => format!(
                    "remove or rename `{field}`; the keys here are: {}",
                    expected.join(", ")
                ),
                figment::error::Kind::MissingField(field) => {
                    let full = if key.is_empty() {
                        field.to_string()
                    } else {
                        format!("{key}.{field}")
                    };
                    format!(
                        "set `{full}` in the config file, as {env_prefix}{} or with --set {full}=...",
                        full.to_ascii_uppercase().replace('.', "__")
                    )
                }
                _ => "give it a value of the expected type".into(),
            };
            let key_text = if key.is_empty() {
                "the top level".to_string()
            } else {
                format!("key `{key}`")
            };
            format!("{key_text}{source}: {}; fix: {fix}", err.kind)
        })
        .collect()
}

/// Loads `T` from defaults, the file, the process environment and `args`.
pub fn load<T: ServiceConfig>(args: &ServiceArgs) -> Result<T, ConfigError> {
    let vars: Vec<(String, String)> = std::env::vars().collect();
    load_from::<T>(args, &vars)
}

/// [`load`] with an explicit environment, for tests.
pub fn load_from<T: ServiceConfig>(
    args: &ServiceArgs,
    vars: &[(String, String)],
) -> Result<T, ConfigError> {
    let service = T::SERVICE;
    let fail = |problems: Vec<String>| ConfigError {
        service: service.to_string(),
        problems,
    };
    let mut fig = Figment::from(Serialized::defaults(T::default()));
    let file: Option<PathBuf> = args.config.clone().or_else(|| {
        vars.iter()
            .find(|(k, _)| k == "FORESIGHT_CONFIG")
            .map(|(_, v)| PathBuf::from(v))
    });
    if let Some(path) = &file {
        check_file(path).map_err(|p| fail(vec![p]))?;
        fig = fig.merge(Toml::file_exact(path));
    }
    for l in env_layers(service, vars) {
        fig = fig.merge(l);
    }
    for l in flag_layers(args).map_err(|p| fail(vec![p]))? {
        fig = fig.merge(l);
    }
    let config: T = fig.extract().map_err(|e| fail(describe(service, e)))?;
    let mut problems = Vec::new();
    if let Err(p) = config.validate() {
        problems.push(p);
    }
    if let Ok(v) = serde_json::to_value(&config)
        && let Some(z) = v.get("zenoh")
        && let Ok(z) = serde_json::from_value::<ZenohConfig>(z.clone())
        && let Err(p) = z.validate()
    {
        problems.push(p);
    }
    if problems.is_empty() {
        Ok(config)
    } else {
        Err(fail(problems))
    }
}

fn check_file(path: &Path) -> Result<(), String> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        format!(
            "config file {}: {e}; fix the path given with --config or FORESIGHT_CONFIG",
            path.display()
        )
    })?;
    text.parse::<toml::Table>()
        .map_err(|e| format!("config file {} is not valid TOML: {e}", path.display()))?;
    Ok(())
}

/// The whole configuration as TOML, e.g. for `--print-config` or a run directory.
pub fn to_toml<T: Serialize>(config: &T) -> String {
    toml::to_string_pretty(config).unwrap_or_else(|e| format!("# cannot render config: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vars(v: &[(&str, &str)]) -> Vec<(String, String)> {
        v.iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect()
    }

    #[test]
    fn defaults_load_and_validate() {
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &[]).unwrap();
        assert_eq!(c, LabelerConfig::default());
        let r: RouterConfig = load_from(&ServiceArgs::default(), &[]).unwrap();
        assert_eq!(r.zenoh.listen, vec!["tcp/0.0.0.0:7447"]);
        r.zenoh.to_zenoh().unwrap();
    }

    #[test]
    fn layers_in_order_file_env_flags() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("labeler.toml");
        std::fs::write(
            &path,
            "instance = \"from-file\"\nrescan_s = 9.0\n[zenoh]\nnamespace = \"filens\"\n",
        )
        .unwrap();
        let args = ServiceArgs {
            config: Some(path.clone()),
            ..Default::default()
        };
        let c: LabelerConfig = load_from(&args, &[]).unwrap();
        assert_eq!(c.instance, "from-file");
        assert_eq!(c.rescan_s, 9.0);
        assert_eq!(c.zenoh.namespace, "filens");

        let env = vars(&[
            ("FORESIGHT_LABELER__INSTANCE", "from-env"),
            ("FORESIGHT_ROUTER", "tcp/10.1.2.3:7447, tcp/10.1.2.4:7447"),
            ("FORESIGHT_ZENOH__RETRY_PERIOD_MS", "50"),
            ("FORESIGHT_ACTOR__K", "5"), // another service's: ignored
            ("FORESIGHT_METRICS", "127.0.0.1:0"),
        ]);
        let c: LabelerConfig = load_from(&args, &env).unwrap();
        assert_eq!(c.instance, "from-env");
        assert_eq!(c.zenoh.mode, ZenohMode::Client);
        assert_eq!(
            c.zenoh.connect,
            vec!["tcp/10.1.2.3:7447", "tcp/10.1.2.4:7447"]
        );
        assert_eq!(c.zenoh.retry_period_ms, 50);
        assert_eq!(c.metrics.listen, "127.0.0.1:0");
        assert_eq!(c.rescan_s, 9.0);

        let args = ServiceArgs {
            config: Some(path),
            router: vec!["tcp/127.0.0.1:9999".into()],
            set: vec!["instance=from-flag".into(), "dedup_cache=7".into()],
            ..Default::default()
        };
        let c: LabelerConfig = load_from(&args, &env).unwrap();
        assert_eq!(c.instance, "from-flag");
        assert_eq!(c.dedup_cache, 7);
        assert_eq!(c.zenoh.connect, vec!["tcp/127.0.0.1:9999"]);
    }

    #[test]
    fn exponent_floats_from_env_and_set() {
        let env = vars(&[("FORESIGHT_LABELER__RESCAN_S", "2.5e-1")]);
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(c.rescan_s, 0.25);
        let args = ServiceArgs {
            set: vec!["rescan_s=1E1".into(), "instance=e1".into()],
            ..Default::default()
        };
        let c: LabelerConfig = load_from(&args, &[]).unwrap();
        assert_eq!(c.rescan_s, 10.0);
        assert_eq!(
            c.instance, "e1",
            "a name that is not a number stays a string"
        );
    }

    #[test]
    fn peers_from_flag_and_env_make_a_connecting_peer() {
        let env = vars(&[("FORESIGHT_PEERS", "tcp/127.0.0.1:7450,tcp/127.0.0.1:7451")]);
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(c.zenoh.mode, ZenohMode::Peer);
        assert_eq!(
            c.zenoh.connect,
            vec!["tcp/127.0.0.1:7450", "tcp/127.0.0.1:7451"]
        );
        // A flag wins over the environment, here over a router from it.
        let env = vars(&[("FORESIGHT_ROUTER", "tcp/10.1.2.3:7447")]);
        let args = ServiceArgs {
            peers: vec!["tcp/127.0.0.1:7452".into()],
            listen: vec!["tcp/127.0.0.1:7453".into()],
            ..Default::default()
        };
        let c: LabelerConfig = load_from(&args, &env).unwrap();
        assert_eq!(c.zenoh.mode, ZenohMode::Peer);
        assert_eq!(c.zenoh.connect, vec!["tcp/127.0.0.1:7452"]);
        assert_eq!(c.zenoh.listen, vec!["tcp/127.0.0.1:7453"]);
        c.zenoh.to_zenoh().unwrap();
    }

    #[test]
    fn unknown_key_in_file_is_named_with_a_fix() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.toml");
        std::fs::write(&path, "[zenoh]\nmdoe = \"peer\"\n").unwrap();
        let args = ServiceArgs {
            config: Some(path.clone()),
            ..Default::default()
        };
        let e = load_from::<LabelerConfig>(&args, &[]).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("zenoh"), "{s}");
        assert!(s.contains("mdoe"), "{s}");
        assert!(s.contains("fix"), "{s}");
        assert!(s.contains("l.toml"), "{s}");
    }

    #[test]
    fn wrong_type_from_env_names_the_variable() {
        let env = vars(&[("FORESIGHT_LABELER__RESCAN_S", "often")]);
        let e = load_from::<LabelerConfig>(&ServiceArgs::default(), &env).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("rescan_s"), "{s}");
        assert!(s.contains("FORESIGHT_LABELER__RESCAN_S"), "{s}");
    }

    #[test]
    fn invalid_values_are_named() {
        let env = vars(&[("FORESIGHT_ROUTER", "nonsense")]);
        let e = load_from::<LabelerConfig>(&ServiceArgs::default(), &env).unwrap_err();
        assert!(e.to_string().contains("zenoh.connect"), "{e}");

        let env = vars(&[("FORESIGHT_ZENOH__MODE", "client")]);
        let e = load_from::<LabelerConfig>(&ServiceArgs::default(), &env).unwrap_err();
        assert!(e.to_string().contains("FORESIGHT_ROUTER"), "{e}");

        let args = ServiceArgs {
            set: vec!["instance".into()],
            ..Default::default()
        };
        let e = load_from::<LabelerConfig>(&args, &[]).unwrap_err();
        assert!(e.to_string().contains("--set"), "{e}");

        let args = ServiceArgs {
            config: Some("/nonexistent/x.toml".into()),
            ..Default::default()
        };
        let e = load_from::<LabelerConfig>(&args, &[]).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.toml"), "{e}");

        let args = ServiceArgs {
            set: vec!["instance=a b".into()],
            ..Default::default()
        };
        let e = load_from::<LabelerConfig>(&args, &[]).unwrap_err();
        assert!(e.to_string().contains("instance"), "{e}");
    }

    #[derive(Debug, Default, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct NeedsKey {
        actor_id: String,
        #[serde(default)]
        zenoh: ZenohConfig,
        #[serde(default)]
        metrics: MetricsConfig,
    }
    impl ServiceConfig for NeedsKey {
        const SERVICE: &'static str = "actor";
    }

    #[test]
    fn missing_key_names_env_var_and_flag() {
        // Serialized defaults provide every key, so remove one through a file-less figment.
        let fig = Figment::new().merge(Layer {
            name: "test".into(),
            dict: Dict::new(),
        });
        let e = fig.extract::<NeedsKey>().unwrap_err();
        let s = describe("actor", e).join("\n");
        assert!(s.contains("FORESIGHT_ACTOR__ACTOR_ID"), "{s}");
        assert!(s.contains("--set actor_id="), "{s}");
    }
}
