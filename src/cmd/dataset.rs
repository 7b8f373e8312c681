//! `foresight dataset generate|inspect`.

use clap::Subcommand;

#[derive(Subcommand)]
pub enum DatasetCommand {}

pub fn run(command: DatasetCommand) -> anyhow::Result<()> {
    match command {}
}
