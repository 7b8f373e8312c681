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
//! `FORESIGHT_LISTEN=tcp/0.0.0.0:7447[,...]`, `FORESIGHT_NAMESPACE`, `FORESIGHT_METRICS=addr:port`,
//! `FORESIGHT_METRICS_HOST=0.0.0.0` (the host of the default metrics endpoint, 127.0.0.1).
//! Variables of other services are ignored, so one environment can serve a whole compose file.
//!
//! Unknown keys are errors; every error names the key, where its value came from, and a fix.
//!
//! The loader and the sections every service shares (`[zenoh]`, `[metrics]`) live here; each
//! service's own struct lives beside the service (`actor/src/config.rs`,
//! `labeler/src/config.rs`, `learner/src/config.rs`, the router's in `src/cmd/router.rs`).

mod zenoh_config;

pub use zenoh_config::{DATA_CONGESTION, TlsConfig, ZenohConfig, ZenohMode};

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

    /// The zenoh settings as the service will use them, for the check at load time (an
    /// actor's certificate pool supplies its TLS pair only when it starts).
    fn zenoh_as_used(&self, zenoh: ZenohConfig) -> ZenohConfig {
        zenoh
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

/// The `[metrics]` section every service has.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsConfig {
    /// `host:port` of the Prometheus `/metrics` endpoint; port 0 picks a free one (printed at
    /// start); an empty string disables the endpoint. The default is on 127.0.0.1 (the
    /// service's own port); `FORESIGHT_METRICS_HOST=0.0.0.0` moves the default to another
    /// host (the image sets it, so that compose can publish the ports).
    pub listen: String,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig::on_port(9100)
    }
}

impl MetricsConfig {
    /// The default endpoint of a service: `127.0.0.1:<port>`.
    pub fn on_port(port: u16) -> Self {
        MetricsConfig {
            listen: format!("127.0.0.1:{port}"),
        }
    }
}

/// The layer of `FORESIGHT_METRICS_HOST`: the default metrics endpoint of `T` on that host.
fn metrics_host_layer<T: ServiceConfig>(vars: &[(String, String)]) -> Option<Layer> {
    let host = vars
        .iter()
        .find(|(k, _)| k == "FORESIGHT_METRICS_HOST")
        .map(|(_, v)| v.trim())
        .filter(|v| !v.is_empty())?;
    let default = serde_json::to_value(T::default()).ok()?;
    let listen = default.get("metrics")?.get("listen")?.as_str()?;
    let port = listen.rsplit_once(':')?.1;
    let host = if host.contains(':') && !host.starts_with('[') {
        format!("[{host}]")
    } else {
        host.to_string()
    };
    Some(layer(
        "environment variable FORESIGHT_METRICS_HOST".into(),
        "metrics.listen",
        Value::from(format!("{host}:{port}")),
    ))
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

/// An environment given by hand, in the form [`load_from`] takes: for tests and for tools that
/// build a service's variables themselves.
pub fn env_of(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
    pairs
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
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
    if let Some(l) = metrics_host_layer::<T>(vars) {
        fig = fig.merge(l);
    }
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
        && let Err(p) = config.zenoh_as_used(z).validate()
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
