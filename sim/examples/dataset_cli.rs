//! The `foresight dataset` subcommand compiled alone (src/cmd/dataset.rs), so it can be run
//! without building the whole CLI: `cargo run --release -p foresight-sim --example dataset_cli -- generate`.
#[path = "../../src/cmd/dataset.rs"]
mod dataset;

use clap::Parser;

#[derive(Parser)]
struct Cli {
    #[command(subcommand)]
    command: dataset::DatasetCommand,
}

fn main() -> anyhow::Result<()> {
    dataset::run(Cli::parse().command)
}
