//! `foresight learner`: offline pretraining (or resume), then online training on what the
//! actors send, publishing weight versions.

use super::set_key;
use foresight_common::config::{self, ServiceArgs};
use foresight_common::metrics::ServiceMetrics;
use foresight_learner::config::LearnerConfig;

#[derive(clap::Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// Offline dataset directory.
    #[arg(long)]
    pub dataset_dir: Option<String>,
    /// Replay store and checkpoints.
    #[arg(long)]
    pub run_dir: Option<String>,
    /// Offline steps before going online (when starting fresh).
    #[arg(long)]
    pub offline_steps: Option<u64>,
    /// Stop after this many total steps.
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
}

pub fn run(mut args: LearnerArgs) -> anyhow::Result<()> {
    set_key(
        &mut args.service,
        "dataset_dir",
        args.dataset_dir.as_deref().map(super::toml_string),
    );
    set_key(
        &mut args.service,
        "run_dir",
        args.run_dir.as_deref().map(super::toml_string),
    );
    set_key(
        &mut args.service,
        "offline_steps",
        args.offline_steps.map(|v| v.to_string()),
    );
    set_key(
        &mut args.service,
        "max_steps",
        args.max_steps.map(|v| v.to_string()),
    );
    let cfg: LearnerConfig = config::load(&args.service)?;
    if args.print_config {
        print!("{}", config::to_toml(&cfg));
        return Ok(());
    }
    let base = ServiceMetrics::new("learner");
    let server = super::serve_metrics(&base, &cfg.metrics.listen)?;
    println!(
        "foresight learner {} ({:?} mode); metrics on {server}",
        cfg.instance, cfg.zenoh.mode
    );
    let env = super::learner_interface(&cfg.dataset_dir)?;
    foresight_learner::service::run(cfg, env, base, super::stop_on_signal())
}
