//! `foresight router`: a Zenoh router for multi-machine deployments.

use foresight_common::config::{
    self, MetricsConfig, ServiceArgs, ServiceConfig, ZenohConfig, ZenohMode,
};
use foresight_common::metrics::ServiceMetrics;
use serde::{Deserialize, Serialize};
use zenoh::Wait;

#[derive(clap::Args)]
pub struct RouterArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
}

/// `foresight router`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RouterConfig {
    /// Which certificate common names may publish and subscribe which keys (docs/security.md);
    /// needs `zenoh.tls`.
    pub access_control: foresight_common::tls::AccessControlConfig,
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
                 zenoh.tls.key (`foresight certs init DIR`) and listen on quic/... or tls/..."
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

pub fn run(args: RouterArgs) -> anyhow::Result<()> {
    let cfg: RouterConfig = config::load(&args.service)?;
    if args.print_config {
        print!("{}", config::to_toml(&cfg));
        return Ok(());
    }
    let keys = cfg.zenoh.keys().map_err(anyhow::Error::msg)?;
    let metrics = ServiceMetrics::new("router");
    let alive = metrics.int_gauge_vec(
        "foresight_router_alive_services",
        "Liveliness tokens of foresight services seen by this router, by service",
        &["service"],
    );
    let server = match cfg.metrics.listen.as_str() {
        "" => None,
        listen => Some(metrics.serve(listen)?),
    };
    let extra = cfg.zenoh_extra().map_err(anyhow::Error::msg)?;
    let session = cfg.zenoh.open_with(&extra)?;
    let ns = keys.namespace.clone();
    let _liveliness = session
        .liveliness()
        .declare_subscriber(keys.alive_all())
        .history(true)
        .callback(move |sample| {
            // <ns>/alive/<service>/<instance>
            let key = sample.key_expr().as_str();
            let service = key
                .strip_prefix(ns.as_str())
                .and_then(|r| r.strip_prefix("/alive/"))
                .and_then(|r| r.split('/').next())
                .unwrap_or("unknown")
                .to_string();
            let g = alive.with_label_values(&[service.as_str()]);
            match sample.kind() {
                zenoh::sample::SampleKind::Put => g.inc(),
                zenoh::sample::SampleKind::Delete => g.dec(),
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot watch liveliness: {e}"))?;
    println!(
        "foresight router {} listening on {}; metrics on {}",
        session.zid(),
        cfg.zenoh.listen.join(","),
        server
            .as_ref()
            .map(|s| format!("http://{}/metrics", s.local_addr()))
            .unwrap_or_else(|| "(disabled)".into())
    );
    loop {
        std::thread::park();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use foresight_common::config::{env_of, load_from};

    #[test]
    fn defaults_load_and_validate() {
        let r: RouterConfig = load_from(&ServiceArgs::default(), &[]).unwrap();
        assert_eq!(r.zenoh.listen, vec!["tcp/0.0.0.0:7447"]);
        r.zenoh.to_zenoh().unwrap();
        let env = env_of(&[("FORESIGHT_METRICS_HOST", "0.0.0.0")]);
        let r: RouterConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(r.metrics.listen, "0.0.0.0:9101");
    }

    #[test]
    fn access_control_needs_tls_and_reaches_zenoh() {
        let dir = tempfile::tempdir().unwrap();
        foresight_common::tls::init_certs(dir.path(), &Default::default()).unwrap();
        let env = env_of(&[("FORESIGHT_ROUTER__ACCESS_CONTROL__ENABLED", "true")]);
        let e = load_from::<RouterConfig>(&ServiceArgs::default(), &env).unwrap_err();
        assert!(e.to_string().contains("zenoh.tls"), "{e}");
        let f = |n: &str| dir.path().join(n).display().to_string();
        let env = env_of(&[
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
}
