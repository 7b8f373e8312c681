//! `foresight labeler`: labels raw episodes and publishes them for the learner.

use foresight_common::config::{self, ServiceArgs};
use foresight_common::metrics::ServiceMetrics;
use foresight_labeler::LabelerMetrics;
use foresight_labeler::config::LabelerConfig;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct LabelerArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// Directory of annotation files for robot episodes (docs/labeling.md).
    #[arg(long, value_name = "DIR")]
    pub annotation_dir: Option<PathBuf>,
    /// Where unlabeled episodes are held until they can be labeled.
    #[arg(long, value_name = "DIR")]
    pub hold_dir: Option<PathBuf>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
}

pub fn run(mut args: LabelerArgs) -> anyhow::Result<()> {
    for (key, value) in [
        ("annotation_dir", &args.annotation_dir),
        ("hold_dir", &args.hold_dir),
    ] {
        if let Some(v) = value {
            // Quoted so that the value is always read as a string.
            args.service.set.push(format!(
                "{key}={}",
                super::toml_string(&v.display().to_string())
            ));
        }
    }
    let cfg: LabelerConfig = config::load(&args.service)?;
    if args.print_config {
        print!("{}", config::to_toml(&cfg));
        return Ok(());
    }
    let base = ServiceMetrics::new("labeler");
    let metrics = LabelerMetrics::new(base.clone());
    let server = match cfg.metrics.listen.as_str() {
        "" => None,
        listen => Some(base.serve(listen)?),
    };
    println!(
        "foresight labeler {} ({:?} mode); metrics on {}",
        cfg.instance,
        cfg.zenoh.mode,
        server
            .as_ref()
            .map(|s| format!("http://{}/metrics", s.local_addr()))
            .unwrap_or_else(|| "(disabled)".into())
    );
    foresight_labeler::service::run(cfg, metrics, super::stop_on_signal())
}
