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
    Reproduce(cmd::reproduce::ReproduceArgs),
    /// Pretrain the base policy every method fine-tunes from: BC on a separate set of scripted
    /// expert demonstrations, cached in --out (default data/base-v4) with base.json.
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
    let cli = Cli::parse();
    match cli.command {
        Command::Up(a) => cmd::up::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Reproduce(a) => cmd::reproduce::run(a),
        Command::Pretrain(a) => cmd::pretrain::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::Dataset(c) => cmd::dataset::run(c),
        Command::Export(a) => cmd::export::run(a),
        Command::Router(a) => cmd::router::run(a),
        Command::Labeler(a) => cmd::labeler::run(a),
        Command::Actor(a) => cmd::actor::run(a),
        Command::Learner(a) => cmd::learner::run(a),
        Command::Keys(c) => cmd::keys::run(c),
        Command::Certs(c) => cmd::certs::run(c),
    }
}
