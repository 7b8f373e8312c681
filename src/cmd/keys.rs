//! `foresight keys init DIR`: the ed25519 signing keys of the learner and the labeler
//! (docs/security.md). `DIR/learner.key` and `DIR/labeler.key` (mode 0600) stay with their
//! service; `DIR/learner.pub` goes to every actor, `DIR/labeler.pub` to the learner.

use std::path::{Path, PathBuf};

#[derive(clap::Subcommand)]
pub enum KeysCommand {
    /// Make a key pair per signing role (learner, labeler) in DIR.
    Init {
        /// Directory for the key files (created if absent).
        dir: PathBuf,
        /// Replace existing keys (services pinning the old public keys then refuse the new
        /// signatures until they get the new .pub files; see key rotation in docs/security.md).
        #[arg(long, conflicts_with = "if_missing")]
        force: bool,
        /// Do nothing when the keys exist already (for a deployment's init step).
        #[arg(long)]
        if_missing: bool,
        /// One directory per role: DIR/learner/learner.key, DIR/labeler/labeler.key and
        /// DIR/public/{learner,labeler}.pub, so that each service mounts only its own.
        #[arg(long)]
        per_role: bool,
    },
}

pub fn run(cmd: KeysCommand) -> anyhow::Result<()> {
    match cmd {
        KeysCommand::Init {
            dir,
            force,
            if_missing,
            per_role,
        } => {
            let existing = foresight_common::signing::existing_keys(&dir, per_role);
            if if_missing && existing.iter().all(|(_, e)| *e) {
                println!("keys in {} exist; kept", dir.display());
                return Ok(());
            }
            if if_missing && let Some((p, _)) = existing.iter().find(|(_, e)| *e) {
                anyhow::bail!(
                    "{} exists but not every role's key does; remove the partial set or run \
                     `foresight keys init {} --force`",
                    p.display(),
                    dir.display()
                );
            }
            let files = foresight_common::signing::init_keys_in(&dir, per_role, force)
                .map_err(anyhow::Error::msg)?;
            for f in &files {
                println!("wrote {}", f.display());
            }
            if !per_role {
                println!("{}", settings(&dir));
            }
            Ok(())
        }
    }
}

/// The environment variables that point each service at its keys in `dir`.
pub fn settings(dir: &Path) -> String {
    let d = dir.display();
    format!(
        "set:\n  learner: FORESIGHT_LEARNER__SIGNING_KEY={d}/learner.key \
         FORESIGHT_LEARNER__LABELER_PUBLIC_KEY={d}/labeler.pub\n  labeler: \
         FORESIGHT_LABELER__SIGNING_KEY={d}/labeler.key\n  actor:   \
         FORESIGHT_ACTOR__LEARNER_PUBLIC_KEY={d}/learner.pub"
    )
}

/// The `--set` flags that point `role` at its keys in `dir` (for `foresight up`).
pub fn set_flags(role: &str, dir: &Path) -> Vec<String> {
    let f = |key: &str, file: &str| {
        vec![
            "--set".to_string(),
            format!(
                "{key}={}",
                super::toml_string(&dir.join(file).display().to_string())
            ),
        ]
    };
    match role {
        "learner" => [
            f("signing_key", "learner.key"),
            f("labeler_public_key", "labeler.pub"),
        ]
        .concat(),
        "labeler" => f("signing_key", "labeler.key"),
        "actor" => f("learner_public_key", "learner.pub"),
        _ => Vec::new(),
    }
}
