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

use crate::protocol::{Keys, validate_key_chunk};
use figment::providers::{Format, Serialized, Toml};
use figment::value::{Dict, Map, Value};
use figment::{Figment, Metadata, Profile, Provider};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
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
    /// TLS with mutual authentication (docs/security.md): the CA, this service's certificate
    /// and its key, as `foresight certs init DIR` writes them. Endpoints are then `tls/...`.
    pub tls: TlsConfig,
    /// A zenoh configuration file (zenoh's own JSON5 format) the session starts from, for
    /// any zenoh setting foresight has no key for. The keys of this section are applied on
    /// top of it (mode, endpoints, scouting, retries, TLS), then `raw`.
    pub config_file: Option<PathBuf>,
    /// zenoh settings passed through as they are, applied last (they win over everything):
    /// `"<zenoh key path>" = value`, e.g. `"transport/link/tls/so_sndbuf" = 65536` or a
    /// nested table `[zenoh.raw.transport.link.tls]`; every leaf is set at its `/`-joined
    /// path with zenoh's `insert_json5`.
    pub raw: BTreeMap<String, serde_json::Value>,
}

/// `[zenoh.tls]`: the three PEM files of one service (`foresight certs init DIR` writes
/// `DIR/ca.pem`, `DIR/<role>.pem`, `DIR/<role>.key`). Set all three or none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TlsConfig {
    /// The CA certificate every peer's certificate must be signed by.
    pub ca: Option<PathBuf>,
    /// This service's certificate; its common name is its role for the router's access
    /// control.
    pub cert: Option<PathBuf>,
    /// This service's private key (keep it mode 0600, on this service only).
    pub key: Option<PathBuf>,
    /// Check that the certificate of the router (or peer) connected to names the host in the
    /// endpoint (`tls/<host>:<port>`); `foresight certs init --host` adds names.
    pub verify_name: bool,
}

impl Default for TlsConfig {
    fn default() -> Self {
        TlsConfig {
            ca: None,
            cert: None,
            key: None,
            verify_name: true,
        }
    }
}

impl TlsConfig {
    /// True when any of the three files is set.
    pub fn enabled(&self) -> bool {
        self.ca.is_some() || self.cert.is_some() || self.key.is_some()
    }

    fn validate(&self) -> Result<(), String> {
        if !self.enabled() {
            return Ok(());
        }
        for (key, v) in [
            ("zenoh.tls.ca", &self.ca),
            ("zenoh.tls.cert", &self.cert),
            ("zenoh.tls.key", &self.key),
        ] {
            let Some(path) = v else {
                return Err(format!(
                    "{key} is not set but other zenoh.tls keys are; TLS needs the CA, the \
                     service's certificate and its key (`foresight certs init DIR` writes \
                     DIR/ca.pem, DIR/<role>.pem, DIR/<role>.key), e.g. \
                     FORESIGHT_ZENOH__{}=DIR/...",
                    key.trim_start_matches("zenoh.")
                        .to_ascii_uppercase()
                        .replace('.', "__")
                ));
            };
            std::fs::File::open(path).map_err(|e| {
                format!(
                    "{key}: cannot read {}: {e}; fix the path or make the files with \
                     `foresight certs init DIR`",
                    path.display()
                )
            })?;
        }
        Ok(())
    }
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
            tls: TlsConfig::default(),
            config_file: None,
            raw: BTreeMap::new(),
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
        self.tls.validate()?;
        let passed_through = self.config_file.is_some() || !self.raw.is_empty();
        for (key, eps) in [
            ("zenoh.connect", &self.connect),
            ("zenoh.listen", &self.listen),
        ] {
            for ep in eps {
                let tls = ep.starts_with("tls/");
                if self.tls.enabled() && !tls {
                    return Err(format!(
                        "{key}: `{ep}` is not TLS but zenoh.tls is set, so it would be refused \
                         (or bypass TLS); write it as `tls/<host>:<port>`"
                    ));
                }
                if tls && !self.tls.enabled() && !passed_through {
                    return Err(format!(
                        "{key}: `{ep}` is TLS but zenoh.tls is not set; set zenoh.tls.ca, \
                         zenoh.tls.cert and zenoh.tls.key (`foresight certs init DIR`)"
                    ));
                }
            }
        }
        if let Some(p) = &self.config_file {
            std::fs::File::open(p).map_err(|e| {
                format!(
                    "zenoh.config_file: cannot read {}: {e}; fix the path or remove the key",
                    p.display()
                )
            })?;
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
        self.to_zenoh_with(&[])
    }

    /// [`ZenohConfig::to_zenoh`] with `extra` settings (zenoh key path, JSON value) applied
    /// after foresight's keys and before `raw`, e.g. the router's `access_control`.
    pub fn to_zenoh_with(
        &self,
        extra: &[(&str, serde_json::Value)],
    ) -> anyhow::Result<zenoh::Config> {
        self.validate().map_err(anyhow::Error::msg)?;
        let mut c = match &self.config_file {
            Some(p) => zenoh::Config::from_file(p).map_err(|e| {
                anyhow::anyhow!(
                    "zenoh.config_file {}: {e}; it must be a zenoh configuration file \
                     (JSON5, zenoh's DEFAULT_CONFIG.json5 format)",
                    p.display()
                )
            })?,
            None => zenoh::Config::default(),
        };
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
        // Never give up on a router or peer that is down or restarting. With no timeout and no
        // exit on failure a peer opens at once and keeps trying in the background (a zero
        // timeout would make one try only, so a peer started before the one it connects to
        // would never reach it); a client can't run without its router, so opening waits
        // (retrying) until the router answers. Metrics are served before the session opens.
        set(&mut c, "connect/timeout_ms", "-1".into())?;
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
        if self.tls.enabled() {
            let path = |p: &Option<PathBuf>| json(&p.as_ref().map(|p| p.display().to_string()));
            let (ca, cert, key) = (
                path(&self.tls.ca),
                path(&self.tls.cert),
                path(&self.tls.key),
            );
            for (k, v) in [
                ("transport/link/protocols", json(&["tls"])),
                ("transport/link/tls/root_ca_certificate", ca),
                ("transport/link/tls/listen_certificate", cert.clone()),
                ("transport/link/tls/listen_private_key", key.clone()),
                ("transport/link/tls/connect_certificate", cert),
                ("transport/link/tls/connect_private_key", key),
                ("transport/link/tls/enable_mtls", "true".into()),
                (
                    "transport/link/tls/verify_name_on_connect",
                    json(&self.tls.verify_name),
                ),
            ] {
                set(&mut c, k, v)?;
            }
        }
        for (k, v) in extra {
            set(&mut c, k, v.to_string())?;
        }
        let mut leaves = Vec::new();
        for (k, v) in &self.raw {
            flatten(k.trim_matches('/'), v, &mut leaves);
        }
        for (k, v) in leaves {
            c.insert_json5(&k, &v.to_string()).map_err(|e| {
                anyhow::anyhow!(
                    "zenoh.raw `{k}` = {v}: zenoh refuses it ({e}); check the key path and \
                     value against zenoh's DEFAULT_CONFIG.json5, e.g. \
                     \"transport/link/tls/so_sndbuf\" = 65536"
                )
            })?;
        }
        Ok(c)
    }

    /// Opens a Zenoh session with this configuration.
    pub fn open(&self) -> anyhow::Result<zenoh::Session> {
        self.open_with(&[])
    }

    /// Opens a Zenoh session of [`ZenohConfig::to_zenoh_with`].
    pub fn open_with(&self, extra: &[(&str, serde_json::Value)]) -> anyhow::Result<zenoh::Session> {
        use zenoh::Wait;
        let config = self.to_zenoh_with(extra)?;
        zenoh::open(config).wait().map_err(|e| {
            anyhow::anyhow!(
                "cannot open the Zenoh session ({} mode, listen {:?}, connect {:?}): {e}; \
                 check that the listen ports are free and the endpoints are well formed{}",
                self.mode.as_str(),
                self.listen,
                self.connect,
                if self.tls.enabled() {
                    ", and that zenoh.tls.cert and zenoh.tls.key are a pair signed by zenoh.tls.ca"
                } else {
                    ""
                }
            )
        })
    }
}

/// Collects the leaves of `v` under `path` as (`a/b/c`, value); a table nests paths.
fn flatten(path: &str, v: &serde_json::Value, out: &mut Vec<(String, serde_json::Value)>) {
    match v {
        serde_json::Value::Object(m) if !m.is_empty() => {
            for (k, v) in m {
                let k = k.trim_matches('/');
                let p = if path.is_empty() {
                    k.to_string()
                } else {
                    format!("{path}/{k}")
                };
                flatten(&p, v, out);
            }
        }
        _ => out.push((path.to_string(), v.clone())),
    }
}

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

/// `foresight router`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RouterConfig {
    /// Which certificate common names may publish and subscribe which keys (docs/security.md);
    /// needs `zenoh.tls`.
    pub access_control: crate::tls::AccessControlConfig,
    pub zenoh: ZenohConfig,
    pub metrics: MetricsConfig,
}

impl Default for RouterConfig {
    fn default() -> Self {
        RouterConfig {
            access_control: Default::default(),
            zenoh: ZenohConfig::router(&["tcp/0.0.0.0:7447"]),
            metrics: MetricsConfig::on_port(9101),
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
        self.access_control.validate()?;
        if self.access_control.enabled
            && !self.zenoh.tls.enabled()
            && self.zenoh.config_file.is_none()
            && self.zenoh.raw.is_empty()
        {
            return Err(
                "access_control.enabled is true but zenoh.tls is not set; the rules \
                 name certificate common names, so set zenoh.tls.ca, zenoh.tls.cert and \
                 zenoh.tls.key (`foresight certs init DIR`) and listen on tls/..."
                    .into(),
            );
        }
        Ok(())
    }
}

impl RouterConfig {
    /// The router's extra zenoh settings: its access-control rules when enabled.
    pub fn zenoh_extra(&self) -> Result<Vec<(&'static str, serde_json::Value)>, String> {
        if !self.access_control.enabled {
            return Ok(vec![]);
        }
        let keys = self.zenoh.keys()?;
        Ok(vec![(
            "access_control",
            self.access_control.zenoh_json(&keys.namespace),
        )])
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
    /// Byte bound of that cache (the labeled payloads it holds in memory); the oldest entries
    /// leave first (a duplicate of one is labeled again, identically).
    pub dedup_cache_max_bytes: u64,
    /// Byte bound of the hold directory: an unlabeled episode that would take it past this is
    /// not held (`foresight_labeler_unlabeled_total{reason="hold_full"}`, and
    /// `foresight_refused_messages_total{reason="hold_full"}`); nothing held is evicted, and
    /// the actor keeps the refused episode in its spool (no ack comes for it).
    pub hold_max_bytes: u64,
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
            dedup_cache_max_bytes: 256 << 20,
            hold_max_bytes: 1 << 30,
            status_period_s: 2.0,
            signing_key: None,
            quarantine_dir: None,
            quarantine_max_bytes: crate::quarantine::DEFAULT_QUARANTINE_BYTES,
            limits: crate::validate::EpisodeLimits::default(),
            zenoh: ZenohConfig::default(),
            metrics: MetricsConfig::on_port(9102),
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
        if self.hold_max_bytes == 0 || self.dedup_cache_max_bytes == 0 {
            return Err(
                "hold_max_bytes and dedup_cache_max_bytes must be > 0 (defaults 1 GiB and \
                 256 MiB)"
                    .into(),
            );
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

    #[test]
    fn metrics_default_to_loopback_unless_a_host_is_given() {
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &[]).unwrap();
        assert_eq!(c.metrics.listen, "127.0.0.1:9102");
        let env = vars(&[("FORESIGHT_METRICS_HOST", "0.0.0.0")]);
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(c.metrics.listen, "0.0.0.0:9102");
        let r: RouterConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(r.metrics.listen, "0.0.0.0:9101");
        // An explicit endpoint still wins.
        let env = vars(&[
            ("FORESIGHT_METRICS_HOST", "::"),
            ("FORESIGHT_LABELER__METRICS__LISTEN", "127.0.0.1:0"),
        ]);
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(c.metrics.listen, "127.0.0.1:0");
        let env = vars(&[("FORESIGHT_METRICS_HOST", "::")]);
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(c.metrics.listen, "[::]:9102");
    }

    #[test]
    fn raw_zenoh_settings_pass_through_and_bad_ones_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.toml");
        std::fs::write(
            &path,
            "[zenoh.raw]\n\"transport/link/tx/lease\" = 12345\n\
             [zenoh.raw.transport.unicast]\nmax_links = 3\n",
        )
        .unwrap();
        let args = ServiceArgs {
            config: Some(path.clone()),
            ..Default::default()
        };
        let c: LabelerConfig = load_from(&args, &[]).unwrap();
        let z = c.zenoh.to_zenoh().unwrap();
        assert_eq!(z.get_json("transport/link/tx/lease").unwrap(), "12345");
        assert_eq!(z.get_json("transport/unicast/max_links").unwrap(), "3");
        // The same from variables: `__` nests.
        let env = vars(&[("FORESIGHT_ZENOH__RAW__TRANSPORT__LINK__TX__LEASE", "23456")]);
        let v: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        let zv = v.zenoh.to_zenoh().unwrap();
        assert_eq!(zv.get_json("transport/link/tx/lease").unwrap(), "23456");
        let mut bad = c.zenoh.clone();
        bad.raw
            .insert("transport/link/tx/leese".into(), serde_json::json!(1));
        let e = bad.to_zenoh().unwrap_err().to_string();
        assert!(e.contains("zenoh.raw") && e.contains("leese"), "{e}");
        // A zenoh config file is the base; foresight's keys go on top.
        let file = dir.path().join("z.json5");
        std::fs::write(&file, "{ transport: { link: { tx: { lease: 4321 } } } }").unwrap();
        let mut f = ZenohConfig {
            config_file: Some(file),
            ..Default::default()
        };
        let z = f.to_zenoh().unwrap();
        assert_eq!(z.get_json("transport/link/tx/lease").unwrap(), "4321");
        assert_eq!(z.get_json("mode").unwrap(), "\"peer\"");
        f.config_file = Some(dir.path().join("missing.json5"));
        assert!(f.validate().unwrap_err().contains("zenoh.config_file"));
    }

    #[test]
    fn tls_keys_set_mutual_tls_and_mistakes_are_named() {
        let dir = tempfile::tempdir().unwrap();
        crate::tls::init_certs(dir.path(), &Default::default()).unwrap();
        let mut z = ZenohConfig::client(&["tls/127.0.0.1:7447"]);
        let e = z.validate().unwrap_err();
        assert!(e.contains("zenoh.tls"), "{e}");
        z.tls.ca = Some(dir.path().join("ca.pem"));
        let e = z.validate().unwrap_err();
        assert!(e.contains("zenoh.tls.cert"), "{e}");
        assert!(e.contains("FORESIGHT_ZENOH__TLS__CERT"), "{e}");
        z.tls.cert = Some(dir.path().join("actor.pem"));
        z.tls.key = Some(dir.path().join("nope.key"));
        assert!(z.validate().unwrap_err().contains("nope.key"));
        z.tls.key = Some(dir.path().join("actor.key"));
        let c = z.to_zenoh().unwrap();
        assert_eq!(
            c.get_json("transport/link/tls/enable_mtls").unwrap(),
            "true"
        );
        assert!(
            c.get_json("transport/link/tls/connect_certificate")
                .unwrap()
                .contains("actor.pem")
        );
        z.connect = vec!["tcp/127.0.0.1:7447".into()];
        assert!(z.validate().unwrap_err().contains("not TLS"));

        let env = vars(&[("FORESIGHT_ROUTER__ACCESS_CONTROL__ENABLED", "true")]);
        let e = load_from::<RouterConfig>(&ServiceArgs::default(), &env).unwrap_err();
        assert!(e.to_string().contains("zenoh.tls"), "{e}");
        let f = |n: &str| dir.path().join(n).display().to_string();
        let env = vars(&[
            ("FORESIGHT_ROUTER__ACCESS_CONTROL__ENABLED", "true"),
            ("FORESIGHT_LISTEN", "tls/127.0.0.1:0"),
            ("FORESIGHT_ZENOH__TLS__CA", &f("ca.pem")),
            ("FORESIGHT_ZENOH__TLS__CERT", &f("router.pem")),
            ("FORESIGHT_ZENOH__TLS__KEY", &f("router.key")),
        ]);
        let r = load_from::<RouterConfig>(&ServiceArgs::default(), &env).unwrap();
        let extra = r.zenoh_extra().unwrap();
        let c = r.zenoh.to_zenoh_with(&extra).unwrap();
        assert_eq!(c.get_json("access_control/enabled").unwrap(), "true");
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
