//! `foresight certs init DIR`: the TLS certificates of a cluster (docs/security.md): a CA and
//! a certificate + key per role (router, learner, labeler, actor, env, policy, policy-client),
//! PEM, made in Rust (rcgen). Each certificate's common name is its role, which the router's
//! access control names.

use foresight_common::tls::{
    CERT_ROLES, CertOptions, MAX_ACTOR_SLOTS, cert_files, init_certs, slot_actor_id,
};
use std::path::{Path, PathBuf};

#[derive(clap::Subcommand)]
pub enum CertsCommand {
    /// Make a CA and a certificate per role in DIR.
    Init {
        /// Directory for the PEM files (created if absent).
        dir: PathBuf,
        /// Another DNS name or IP address every certificate is valid for, e.g. the router's
        /// host name as clients write it in `tls/<host>:7447` (repeatable; the role's name,
        /// localhost, 127.0.0.1 and ::1 are always in).
        #[arg(long = "host", value_name = "NAME")]
        hosts: Vec<String>,
        /// An actor id that gets a certificate of its own, `actor.<ID>.pem` (common name
        /// `actor.<ID>`), which the router's `access_control.actor_ids` confines to that
        /// actor's episodes and acks (repeatable).
        #[arg(long = "actor", value_name = "ID")]
        actors: Vec<String>,
        /// Also N certificate slots, `actor.a1` .. `actor.aN`: a pool that actor replicas
        /// without fixed ids claim one each of (`actor.certificate_pool`; the router's
        /// `access_control.actor_slots` = N confines each; the compose cluster's default).
        #[arg(long, value_name = "N", default_value_t = 0)]
        actor_slots: usize,
        /// Validity of the role certificates in days (the CA's: 10 times as long).
        #[arg(long, default_value_t = 365)]
        days: u32,
        /// Replace existing files (a new CA: every service needs the new files).
        #[arg(long, conflicts_with = "if_missing")]
        force: bool,
        /// Sign with the CA of an earlier `certs init` in this directory (its ca.pem and
        /// ca.key) instead of making a new one: new role certificates every service trusts.
        #[arg(long = "ca", value_name = "DIR")]
        ca_from: Option<PathBuf>,
        /// Do nothing when every file exists already (for a deployment's init step); with the
        /// CA there, make only the pairs that are missing (a role added since), from that CA.
        #[arg(long)]
        if_missing: bool,
    },
}

pub fn run(cmd: CertsCommand) -> anyhow::Result<()> {
    match cmd {
        CertsCommand::Init {
            dir,
            hosts,
            mut actors,
            actor_slots,
            days,
            force,
            ca_from,
            if_missing,
        } => {
            anyhow::ensure!(
                actor_slots <= MAX_ACTOR_SLOTS,
                "--actor-slots {actor_slots}: at most {MAX_ACTOR_SLOTS}"
            );
            actors.extend((1..=actor_slots).map(slot_actor_id));
            let files = cert_files(&dir, &actors);
            if if_missing && files.iter().all(|f| f.exists()) {
                println!("certificates in {} exist; kept", dir.display());
                return Ok(());
            }
            if if_missing && files[..2].iter().all(|f| f.exists()) {
                // A CA from an earlier init, some roles without their pair (a role this
                // version added, e.g. `policy`): those pairs from the same CA, the rest kept.
                let written = add_missing(&dir, &actors, hosts, days)?;
                for f in &written {
                    println!("wrote {}", f.display());
                }
                println!("{}", settings(&dir));
                return Ok(());
            }
            let written = init_certs(
                &dir,
                &CertOptions {
                    hosts,
                    actors,
                    days,
                    force,
                    ca_from,
                },
            )
            .map_err(anyhow::Error::msg)?;
            for f in &written {
                println!("wrote {}", f.display());
            }
            println!("{}", settings(&dir));
            Ok(())
        }
    }
}

/// Makes, from the CA in `dir`, the certificate pair of every role (and actor id) that lacks
/// one of its two files; the other pairs are kept. Returns the files written.
fn add_missing(
    dir: &Path,
    actors: &[String],
    hosts: Vec<String>,
    days: u32,
) -> anyhow::Result<Vec<PathBuf>> {
    let files = cert_files(dir, actors);
    let missing: Vec<&PathBuf> = files[2..]
        .chunks(2)
        .filter(|pair| pair.iter().any(|f| !f.exists()))
        .flatten()
        .collect();
    // Every pair is made in a directory beside the others, from the same CA, and only the
    // missing ones are moved in (a rename within one directory tree).
    let tmp = dir.join(format!(".certs-missing-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let made = init_certs(
        &tmp,
        &CertOptions {
            hosts,
            actors: actors.to_vec(),
            days,
            force: false,
            ca_from: Some(dir.to_path_buf()),
        },
    )
    .map_err(anyhow::Error::msg);
    let moved = made.and_then(|_| {
        let mut written = Vec::new();
        for f in missing {
            let name = f.file_name().expect("a certificate file name");
            std::fs::rename(tmp.join(name), f)
                .map_err(|e| anyhow::anyhow!("cannot move {} into place: {e}", f.display()))?;
            written.push(f.clone());
        }
        foresight_common::durable::sync_dir(dir)
            .map_err(|e| anyhow::anyhow!("cannot sync {}: {e}", dir.display()))?;
        Ok(written)
    });
    let _ = std::fs::remove_dir_all(&tmp);
    moved
}

/// The variables that point each role at its certificate in `dir`.
pub fn settings(dir: &Path) -> String {
    let d = dir.display();
    let mut s = format!("set, per service (ROLE = {}):", CERT_ROLES[..].join(", "));
    s.push_str(&format!(
        "\n  FORESIGHT_ZENOH__TLS__CA={d}/ca.pem FORESIGHT_ZENOH__TLS__CERT={d}/ROLE.pem \
         FORESIGHT_ZENOH__TLS__KEY={d}/ROLE.key, endpoints tls/<host>:7447"
    ));
    s.push_str("\n  router: FORESIGHT_ROUTER__ACCESS_CONTROL__ENABLED=true for the per-role rules");
    s.push_str(&format!(
        "\nroles: {}; keep ca.key offline (it signs new certificates)",
        CERT_ROLES.join(", ")
    ));
    s
}
