//! The `[zenoh]` section every service has: the session's role, endpoints, TLS and any zenoh
//! setting passed through, turned into a `zenoh::Config`.

use crate::protocol::Keys;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// How every data-plane put (episodes, labeled episodes, acks, weights) and the weights query
/// meet a full queue: they wait. Drop is no choice for our messages: zenoh fragments anything
/// over a 64 KB batch (an episode, a weights version), and with Drop a fragment that waits
/// longer than `max_wait_before_drop_fragments` (50 ms) loses the whole message, so a 5.6 MB
/// version can fail to arrive on a loaded link (eclipse-zenoh/zenoh#2258); in our compose
/// smoke run Drop also made the router, the learner and an actor abort on a multi-terabyte
/// allocation within minutes (docs/security.md, "Known problems"). Delivery does not rest on
/// these queues anyway: the spool resends until a learner acks.
pub const DATA_CONGESTION: zenoh::qos::CongestionControl = zenoh::qos::CongestionControl::Block;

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
    /// The mode as zenoh and our TOML spell it.
    pub fn as_str(self) -> &'static str {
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
    /// and its key, as `foresight certs init DIR` writes them. Endpoints are then `quic/...` or
    /// `tls/...` ([`SECURE_PROTOCOLS`]).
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

/// The link protocols a service with `zenoh.tls` set speaks, both with mutual authentication
/// from the same `transport/link/tls` settings: QUIC (quinn; the deploy default, since zenoh's
/// TLS-over-TCP link reads and writes one rustls stream concurrently, eclipse-zenoh/zenoh#2557)
/// and TLS over TCP.
pub const SECURE_PROTOCOLS: [&str; 2] = ["quic", "tls"];

/// Whether `endpoint` is one of [`SECURE_PROTOCOLS`].
pub fn is_secure_endpoint(endpoint: &str) -> bool {
    SECURE_PROTOCOLS
        .iter()
        .any(|p| endpoint.strip_prefix(p).is_some_and(|r| r.starts_with('/')))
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
                let tls = is_secure_endpoint(ep);
                if self.tls.enabled() && !tls {
                    return Err(format!(
                        "{key}: `{ep}` is not TLS but zenoh.tls is set, so it would be refused \
                         (or bypass TLS); write it as `quic/<host>:<port>` (QUIC, TLS 1.3) or \
                         `tls/<host>:<port>`"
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
                ("transport/link/protocols", json(&SECURE_PROTOCOLS)),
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

#[cfg(test)]
mod tests {
    use super::*;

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
        assert_eq!(
            c.get_json("transport/link/protocols").unwrap(),
            r#"["quic","tls"]"#
        );
        z.connect = vec!["quic/127.0.0.1:7447".into()];
        z.validate().unwrap();
        z.connect = vec!["tcp/127.0.0.1:7447".into()];
        assert!(z.validate().unwrap_err().contains("not TLS"));
        assert!(!is_secure_endpoint("quicx/127.0.0.1:7447"));
    }
}
