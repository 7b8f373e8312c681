//! One module per subcommand.

pub mod actor;
pub mod certs;
pub mod dataset;
pub mod eval;
pub mod export;
pub mod keys;
pub mod labeler;
pub mod learner;
pub mod pretrain;
pub mod reproduce;
pub mod router;
pub mod serve;
pub mod train;
pub mod up;

use foresight_common::config::ServiceArgs;
use foresight_common::metrics::{MetricsServer, ServiceMetrics};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The embedded simulator's interface for the policy: its tasks, in index order, and the action
/// anchors they share (an error when two tasks report different ones).
pub fn sim_interface() -> anyhow::Result<foresight_learner::interface::EnvInterface> {
    let specs = foresight_sim::TASKS
        .iter()
        .map(|t| foresight_sim::spec(t))
        .collect::<anyhow::Result<Vec<_>>>()?;
    foresight_learner::interface::EnvInterface::from_specs(&specs)
}

/// What the learner trains for on `dataset` (`foresight_learner::offline::dataset_kind`): the
/// embedded simulator's interface for a dataset of the suite, the dataset's own tasks and
/// dimensions otherwise (an imported LeRobotDataset).
pub fn learner_interface(
    dataset: &std::path::Path,
) -> anyhow::Result<foresight_learner::interface::EnvInterface> {
    use foresight_learner::offline::{DatasetKind, dataset_kind};
    match dataset_kind(dataset)? {
        DatasetKind::Embedded => sim_interface(),
        DatasetKind::Own => {
            tracing::info!(
                "dataset {}: not the embedded suite; tasks and dimensions from its episodes",
                dataset.display()
            );
            Ok(foresight_learner::interface::EnvInterface::from_data())
        }
    }
}

/// A TOML string literal of `s`, so a `--set key=value` is always read as a string.
pub fn toml_string(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

/// Turns a typed flag into a `--set key=value` override (flags win over file and env).
pub fn set_key(args: &mut ServiceArgs, key: &str, value: Option<String>) {
    if let Some(v) = value {
        args.set.push(format!("{key}={v}"));
    }
}

/// Starts the /metrics endpoint unless `listen` is empty; returns where it listens. The server
/// lives for the rest of the process.
pub fn serve_metrics(base: &ServiceMetrics, listen: &str) -> anyhow::Result<String> {
    if listen.is_empty() {
        return Ok("(disabled)".into());
    }
    let server: MetricsServer = base.serve(listen)?;
    let at = format!("http://{}/metrics", server.local_addr());
    std::mem::forget(server);
    Ok(at)
}

/// A flag set by SIGINT or SIGTERM, so a service stops cleanly (the learner checkpoints, the
/// actor leaves unacked episodes in its spool) under `docker stop` and Ctrl-C alike.
pub fn stop_on_signal() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!("cannot install the signal handler ({e}); stop with SIGKILL");
    }
    stop
}
