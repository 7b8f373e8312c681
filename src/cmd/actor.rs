//! `foresight actor`: rolls the current weights out in the embedded simulator and streams the
//! episodes to the labeler and learner.

use super::set_key;
use foresight_actor::config::ActorConfig;
use foresight_common::config::{self, ServiceArgs};
use foresight_common::metrics::ServiceMetrics;

#[derive(clap::Args)]
pub struct ActorArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// Actor id (default: the host name).
    #[arg(long)]
    pub instance: Option<String>,
    /// Best-of-K candidates per decision.
    #[arg(long)]
    pub k: Option<usize>,
    /// Stop after this many episodes.
    #[arg(long)]
    pub max_episodes: Option<u64>,
    /// Spool directory.
    #[arg(long)]
    pub spool_dir: Option<String>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
}

pub fn run(mut args: ActorArgs) -> anyhow::Result<()> {
    set_key(
        &mut args.service,
        "instance",
        args.instance.as_deref().map(super::toml_string),
    );
    set_key(&mut args.service, "k", args.k.map(|v| v.to_string()));
    set_key(
        &mut args.service,
        "max_episodes",
        args.max_episodes.map(|v| v.to_string()),
    );
    set_key(
        &mut args.service,
        "spool_dir",
        args.spool_dir.as_deref().map(super::toml_string),
    );
    let cfg: ActorConfig = config::load(&args.service)?;
    if args.print_config {
        print!("{}", config::to_toml(&cfg));
        return Ok(());
    }
    let base = ServiceMetrics::new("actor");
    let server = super::serve_metrics(&base, &cfg.metrics.listen)?;
    println!(
        "foresight actor {} ({:?} mode); metrics on {server}",
        cfg.actor_id(),
        cfg.zenoh.mode
    );
    let stop = super::stop_on_signal();
    let id = cfg.actor_id();
    let done = match cfg.remote_name() {
        Some(name) => {
            let session = cfg.zenoh.open()?;
            let mut env = foresight_actor::remote_env::RemoteEnv::new(
                session,
                &cfg.zenoh.namespace,
                name,
                std::time::Duration::from_secs_f64(cfg.remote_timeout_s),
            );
            foresight_actor::service::run(cfg, &mut env, base, stop)
        }
        None => foresight_actor::service::run(cfg, &mut foresight_sim::Sim::new(), base, stop),
    }?;
    println!("foresight actor {id}: stopped after {done} finished episodes");
    Ok(())
}
