//! `foresight router`: a Zenoh router for multi-machine deployments.

use foresight_common::config::{self, RouterConfig, ServiceArgs};
use foresight_common::metrics::ServiceMetrics;
use zenoh::Wait;

#[derive(clap::Args)]
pub struct RouterArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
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
