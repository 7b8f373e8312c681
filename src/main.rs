//! `foresight`: one binary, a subcommand per role, so one image serves every container.

mod cmd;

/// Tensor buffers are allocated and freed every step; mimalloc reuses them where glibc's
/// malloc returns them to the OS (docs/benchmarks.md: 1.44-1.49x train steps/s).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "foresight",
    version,
    about = "ForesightFlow policy improvement from mixed-quality robot experience"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// More log output: -v debug, -vv trace (foresight's own messages; zenoh's stay at info).
    /// RUST_LOG, when set, wins over -v and -q.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Less log output: -q warnings and errors only, -qq errors only.
    #[arg(short, long, action = clap::ArgAction::Count, global = true, conflicts_with = "verbose")]
    quiet: u8,
    /// Where policies train and decide: cpu (burn's flex backend), cuda[:N], wgpu[:N|:cpu] or
    /// ndarray (builds with `--features cuda` / `wgpu` / `ndarray`); the services `up` starts
    /// inherit it. Without it, a service's `device` key, else cpu.
    #[arg(long, global = true, env = "FORESIGHT_DEVICE")]
    device: Option<foresight_policy::device::DeviceChoice>,
}

/// The log filter of `-v`/`-q`: info by default.
fn log_filter(verbose: u8, quiet: u8) -> String {
    match i16::from(verbose) - i16::from(quiet) {
        i16::MIN..=-2 => "error".into(),
        -1 => "warn".into(),
        0 => "info".into(),
        1 => "info,foresight=debug".into(),
        _ => "info,foresight=trace".into(),
    }
}

/// Tracing for every command, as the services have always logged (zenoh's format, to stdout;
/// colours only on a terminal):
/// RUST_LOG if set, else the `-v`/`-q` level.
fn init_tracing(verbose: u8, quiet: u8) {
    use tracing_subscriber::EnvFilter;
    let filter = match std::env::var("RUST_LOG") {
        Ok(v) if !v.trim().is_empty() => EnvFilter::try_new(&v).unwrap_or_else(|e| {
            eprintln!("RUST_LOG={v} is not a valid filter ({e}); logging at info");
            EnvFilter::new("info")
        }),
        _ => EnvFilter::new(log_filter(verbose, quiet)),
    };
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_thread_ids(true)
        .with_thread_names(true)
        .with_target(true)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stdout()))
        .try_init();
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole loop locally: dataset, pretraining, router, labeler, learner, actors over
    /// Zenoh on loopback, online improvement, success rate before and after.
    Up(cmd::up::UpArgs),
    /// Evaluate a checkpoint: success rate and stage score per task, best-of-K.
    Eval(cmd::eval::EvalArgs),
    /// Reproduce the paper's tables and figures on the embedded suite: train BC, filtered BC and
    /// ForesightFlow (coupled, decoupled), evaluate, analyse, write reports/<name>/report.md.
    Reproduce(Box<cmd::reproduce::ReproduceArgs>),
    /// Pretrain the base policy every method fine-tunes from: BC on a separate set of scripted
    /// expert demonstrations, cached in --out (default data/base-v12) with base.json.
    Pretrain(cmd::pretrain::PretrainArgs),
    /// Train a policy offline on a dataset directory (the embedded suite's or an imported
    /// one): tasks and dimensions from the data; the checkpoint the learner, serve and eval use.
    Train(cmd::train::TrainArgs),
    /// Generate or inspect episode datasets (MCAP).
    #[command(subcommand)]
    Dataset(cmd::dataset::DatasetCommand),
    /// Export a policy checkpoint for other frameworks: safetensors weights plus a JSON of the
    /// configuration and normalization statistics.
    Export(cmd::export::ExportArgs),
    /// Serve a checkpoint to a robot's own control loop: a Zenoh queryable, observation and
    /// task in, best-of-K action chunk, its potential and the policy version out.
    Serve(cmd::serve::ServeArgs),
    /// Run a Zenoh router for a multi-machine deployment.
    Router(cmd::router::RouterArgs),
    /// Run the labeler service: raw episodes in, labeled episodes out.
    Labeler(cmd::labeler::LabelerArgs),
    /// Run an actor: roll the current policy out in the simulator, stream episodes.
    Actor(cmd::actor::ActorArgs),
    /// Run the learner: pretrain offline, then improve online from the actors' episodes.
    Learner(cmd::learner::LearnerArgs),
    /// Make the signing keys of the learner and the labeler (docs/security.md).
    #[command(subcommand)]
    Keys(cmd::keys::KeysCommand),
    /// Make the TLS certificates of a cluster: a CA and one per role (docs/security.md).
    #[command(subcommand)]
    Certs(cmd::certs::CertsCommand),
}

fn main() -> anyhow::Result<()> {
    // A file size limit (`ulimit -f`, RLIMIT_FSIZE) must reach the services as a write error
    // (EFBIG), handled like a full disk, not kill the process with SIGXFSZ.
    // SAFETY: setting a signal's disposition to SIG_IGN at start, before any thread exists.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    let cli = Cli::parse();
    if let Some(device) = cli.device {
        // The services `up` starts are this binary: they take the same device.
        // SAFETY: no other thread exists yet, as for the signal disposition above.
        unsafe {
            std::env::set_var("FORESIGHT_DEVICE", device.to_string());
        }
        foresight_policy::device::select(device)?;
    }
    init_tracing(cli.verbose, cli.quiet);
    match cli.command {
        Command::Up(a) => cmd::up::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Reproduce(a) => cmd::reproduce::run(*a),
        Command::Pretrain(a) => cmd::pretrain::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::Dataset(c) => cmd::dataset::run(c),
        Command::Export(a) => cmd::export::run(a),
        Command::Serve(a) => cmd::serve::run(a),
        Command::Router(a) => cmd::router::run(a),
        Command::Labeler(a) => cmd::labeler::run(a),
        Command::Actor(a) => cmd::actor::run(a),
        Command::Learner(a) => cmd::learner::run(a),
        Command::Keys(c) => cmd::keys::run(c),
        Command::Certs(c) => cmd::certs::run(c),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verbosity_flags_set_the_log_level() {
        assert_eq!(log_filter(0, 0), "info");
        assert_eq!(log_filter(1, 0), "info,foresight=debug");
        assert_eq!(log_filter(3, 0), "info,foresight=trace");
        assert_eq!(log_filter(0, 1), "warn");
        assert_eq!(log_filter(0, 2), "error");
        let cli = Cli::try_parse_from(["foresight", "eval", "--checkpoint", "x", "-vv"]).unwrap();
        assert_eq!((cli.verbose, cli.quiet), (2, 0));
        let cli = Cli::try_parse_from(["foresight", "-q", "up"]).unwrap();
        assert_eq!((cli.verbose, cli.quiet), (0, 1));
        assert!(Cli::try_parse_from(["foresight", "-q", "-v", "up"]).is_err());
    }
}
