//! `foresight labeler` configuration (TOML, `FORESIGHT_LABELER__*`, flags; see
//! `foresight_common::config`). Its tests are also those of the shared loader's layers.

use foresight_common::config::{MetricsConfig, ServiceConfig, ZenohConfig};
use foresight_common::protocol::validate_key_chunk;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// `foresight labeler`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LabelerConfig {
    /// Instance name, part of the status and liveliness keys.
    pub instance: String,
    /// Directory of annotation files for robot episodes (docs/labeling.md); optional.
    pub annotation_dir: Option<PathBuf>,
    /// Where episodes that can't be labeled yet are kept until an annotation arrives.
    pub hold_dir: PathBuf,
    /// How often held episodes are retried against the annotation directory, in seconds.
    pub rescan_s: f64,
    /// How many recently labeled episodes are kept to answer duplicates without relabeling.
    pub dedup_cache: usize,
    /// Byte bound of that cache (the labeled payloads it holds in memory); the oldest entries
    /// leave first (a duplicate of one is labeled again, identically).
    pub dedup_cache_max_bytes: u64,
    /// Byte bound of the hold directory: an unlabeled episode that would take it past this is
    /// not held (`foresight_labeler_unlabeled_total{reason="hold_full"}`, and
    /// `foresight_refused_messages_total{reason="hold_full"}`); nothing held is evicted, and
    /// the actor keeps the refused episode in its spool (no ack comes for it).
    pub hold_max_bytes: u64,
    /// Period of the status message, in seconds.
    pub status_period_s: f64,
    /// The labeler's ed25519 secret key file (`foresight keys init DIR` makes
    /// `DIR/labeler.key`); every labeled episode is signed with it and the learner refuses
    /// any other. Required to run.
    pub signing_key: Option<PathBuf>,
    /// Where raw episodes refused for their content are kept for inspection (never labeled);
    /// default `<hold_dir>/quarantine`.
    pub quarantine_dir: Option<PathBuf>,
    /// Byte cap of the quarantine directory.
    pub quarantine_max_bytes: u64,
    /// Bounds every raw episode must keep (docs/security.md).
    pub limits: foresight_common::validate::EpisodeLimits,
    pub zenoh: ZenohConfig,
    pub metrics: MetricsConfig,
}

impl Default for LabelerConfig {
    fn default() -> Self {
        LabelerConfig {
            instance: "labeler".into(),
            annotation_dir: None,
            hold_dir: PathBuf::from("runs/labeler/unlabeled"),
            rescan_s: 5.0,
            dedup_cache: 4096,
            dedup_cache_max_bytes: 256 << 20,
            hold_max_bytes: 1 << 30,
            status_period_s: 2.0,
            signing_key: None,
            quarantine_dir: None,
            quarantine_max_bytes: foresight_common::quarantine::DEFAULT_QUARANTINE_BYTES,
            limits: foresight_common::validate::EpisodeLimits::default(),
            zenoh: ZenohConfig::default(),
            metrics: MetricsConfig::on_port(9102),
        }
    }
}

impl LabelerConfig {
    /// `quarantine_dir`, or `<hold_dir>/quarantine`.
    pub fn quarantine_dir(&self) -> PathBuf {
        self.quarantine_dir
            .clone()
            .unwrap_or_else(|| self.hold_dir.join("quarantine"))
    }
}

impl ServiceConfig for LabelerConfig {
    const SERVICE: &'static str = "labeler";

    fn validate(&self) -> Result<(), String> {
        validate_key_chunk("instance", &self.instance)?;
        if !self.rescan_s.is_finite() || self.rescan_s <= 0.0 {
            return Err(format!("rescan_s is {}; it must be > 0", self.rescan_s));
        }
        if self.hold_max_bytes == 0 || self.dedup_cache_max_bytes == 0 {
            return Err(
                "hold_max_bytes and dedup_cache_max_bytes must be > 0 (defaults 1 GiB and \
                 256 MiB)"
                    .into(),
            );
        }
        if !self.status_period_s.is_finite() || self.status_period_s <= 0.0 {
            return Err(format!(
                "status_period_s is {}; it must be > 0",
                self.status_period_s
            ));
        }
        self.limits.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use foresight_common::config::{ServiceArgs, ZenohMode, env_of, load_from};

    #[test]
    fn defaults_load_and_validate() {
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &[]).unwrap();
        assert_eq!(c, LabelerConfig::default());
        c.zenoh.to_zenoh().unwrap();
    }

    #[test]
    fn layers_in_order_file_env_flags() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("labeler.toml");
        std::fs::write(
            &path,
            "instance = \"from-file\"\nrescan_s = 9.0\n[zenoh]\nnamespace = \"filens\"\n",
        )
        .unwrap();
        let args = ServiceArgs {
            config: Some(path.clone()),
            ..Default::default()
        };
        let c: LabelerConfig = load_from(&args, &[]).unwrap();
        assert_eq!(c.instance, "from-file");
        assert_eq!(c.rescan_s, 9.0);
        assert_eq!(c.zenoh.namespace, "filens");

        let env = env_of(&[
            ("FORESIGHT_LABELER__INSTANCE", "from-env"),
            ("FORESIGHT_ROUTER", "tcp/10.1.2.3:7447, tcp/10.1.2.4:7447"),
            ("FORESIGHT_ZENOH__RETRY_PERIOD_MS", "50"),
            ("FORESIGHT_ACTOR__K", "5"), // another service's: ignored
            ("FORESIGHT_METRICS", "127.0.0.1:0"),
        ]);
        let c: LabelerConfig = load_from(&args, &env).unwrap();
        assert_eq!(c.instance, "from-env");
        assert_eq!(c.zenoh.mode, ZenohMode::Client);
        assert_eq!(
            c.zenoh.connect,
            vec!["tcp/10.1.2.3:7447", "tcp/10.1.2.4:7447"]
        );
        assert_eq!(c.zenoh.retry_period_ms, 50);
        assert_eq!(c.metrics.listen, "127.0.0.1:0");
        assert_eq!(c.rescan_s, 9.0);

        let args = ServiceArgs {
            config: Some(path),
            router: vec!["tcp/127.0.0.1:9999".into()],
            set: vec!["instance=from-flag".into(), "dedup_cache=7".into()],
            ..Default::default()
        };
        let c: LabelerConfig = load_from(&args, &env).unwrap();
        assert_eq!(c.instance, "from-flag");
        assert_eq!(c.dedup_cache, 7);
        assert_eq!(c.zenoh.connect, vec!["tcp/127.0.0.1:9999"]);
    }

    #[test]
    fn exponent_floats_from_env_and_set() {
        let env = env_of(&[("FORESIGHT_LABELER__RESCAN_S", "2.5e-1")]);
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(c.rescan_s, 0.25);
        let args = ServiceArgs {
            set: vec!["rescan_s=1E1".into(), "instance=e1".into()],
            ..Default::default()
        };
        let c: LabelerConfig = load_from(&args, &[]).unwrap();
        assert_eq!(c.rescan_s, 10.0);
        assert_eq!(
            c.instance, "e1",
            "a name that is not a number stays a string"
        );
    }

    #[test]
    fn peers_from_flag_and_env_make_a_connecting_peer() {
        let env = env_of(&[("FORESIGHT_PEERS", "tcp/127.0.0.1:7450,tcp/127.0.0.1:7451")]);
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(c.zenoh.mode, ZenohMode::Peer);
        assert_eq!(
            c.zenoh.connect,
            vec!["tcp/127.0.0.1:7450", "tcp/127.0.0.1:7451"]
        );
        // A flag wins over the environment, here over a router from it.
        let env = env_of(&[("FORESIGHT_ROUTER", "tcp/10.1.2.3:7447")]);
        let args = ServiceArgs {
            peers: vec!["tcp/127.0.0.1:7452".into()],
            listen: vec!["tcp/127.0.0.1:7453".into()],
            ..Default::default()
        };
        let c: LabelerConfig = load_from(&args, &env).unwrap();
        assert_eq!(c.zenoh.mode, ZenohMode::Peer);
        assert_eq!(c.zenoh.connect, vec!["tcp/127.0.0.1:7452"]);
        assert_eq!(c.zenoh.listen, vec!["tcp/127.0.0.1:7453"]);
        c.zenoh.to_zenoh().unwrap();
    }

    #[test]
    fn unknown_key_in_file_is_named_with_a_fix() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.toml");
        std::fs::write(&path, "[zenoh]\nmdoe = \"peer\"\n").unwrap();
        let args = ServiceArgs {
            config: Some(path.clone()),
            ..Default::default()
        };
        let e = load_from::<LabelerConfig>(&args, &[]).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("zenoh"), "{s}");
        assert!(s.contains("mdoe"), "{s}");
        assert!(s.contains("fix"), "{s}");
        assert!(s.contains("l.toml"), "{s}");
    }

    #[test]
    fn wrong_type_from_env_names_the_variable() {
        let env = env_of(&[("FORESIGHT_LABELER__RESCAN_S", "often")]);
        let e = load_from::<LabelerConfig>(&ServiceArgs::default(), &env).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("rescan_s"), "{s}");
        assert!(s.contains("FORESIGHT_LABELER__RESCAN_S"), "{s}");
    }

    #[test]
    fn invalid_values_are_named() {
        let env = env_of(&[("FORESIGHT_ROUTER", "nonsense")]);
        let e = load_from::<LabelerConfig>(&ServiceArgs::default(), &env).unwrap_err();
        assert!(e.to_string().contains("zenoh.connect"), "{e}");

        let env = env_of(&[("FORESIGHT_ZENOH__MODE", "client")]);
        let e = load_from::<LabelerConfig>(&ServiceArgs::default(), &env).unwrap_err();
        assert!(e.to_string().contains("FORESIGHT_ROUTER"), "{e}");

        let args = ServiceArgs {
            set: vec!["instance".into()],
            ..Default::default()
        };
        let e = load_from::<LabelerConfig>(&args, &[]).unwrap_err();
        assert!(e.to_string().contains("--set"), "{e}");

        let args = ServiceArgs {
            config: Some("/nonexistent/x.toml".into()),
            ..Default::default()
        };
        let e = load_from::<LabelerConfig>(&args, &[]).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.toml"), "{e}");

        let args = ServiceArgs {
            set: vec!["instance=a b".into()],
            ..Default::default()
        };
        let e = load_from::<LabelerConfig>(&args, &[]).unwrap_err();
        assert!(e.to_string().contains("instance"), "{e}");
    }

    #[test]
    fn metrics_default_to_loopback_unless_a_host_is_given() {
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &[]).unwrap();
        assert_eq!(c.metrics.listen, "127.0.0.1:9102");
        let env = env_of(&[("FORESIGHT_METRICS_HOST", "0.0.0.0")]);
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(c.metrics.listen, "0.0.0.0:9102");
        // An explicit endpoint still wins.
        let env = env_of(&[
            ("FORESIGHT_METRICS_HOST", "::"),
            ("FORESIGHT_LABELER__METRICS__LISTEN", "127.0.0.1:0"),
        ]);
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(c.metrics.listen, "127.0.0.1:0");
        let env = env_of(&[("FORESIGHT_METRICS_HOST", "::")]);
        let c: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        assert_eq!(c.metrics.listen, "[::]:9102");
    }

    #[test]
    fn raw_zenoh_settings_pass_through_and_bad_ones_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.toml");
        std::fs::write(
            &path,
            "[zenoh.raw]\n\"transport/link/tx/lease\" = 12345\n\
             [zenoh.raw.transport.unicast]\nmax_links = 3\n",
        )
        .unwrap();
        let args = ServiceArgs {
            config: Some(path.clone()),
            ..Default::default()
        };
        let c: LabelerConfig = load_from(&args, &[]).unwrap();
        let z = c.zenoh.to_zenoh().unwrap();
        assert_eq!(z.get_json("transport/link/tx/lease").unwrap(), "12345");
        assert_eq!(z.get_json("transport/unicast/max_links").unwrap(), "3");
        // The same from variables: `__` nests.
        let env = env_of(&[("FORESIGHT_ZENOH__RAW__TRANSPORT__LINK__TX__LEASE", "23456")]);
        let v: LabelerConfig = load_from(&ServiceArgs::default(), &env).unwrap();
        let zv = v.zenoh.to_zenoh().unwrap();
        assert_eq!(zv.get_json("transport/link/tx/lease").unwrap(), "23456");
        let mut bad = c.zenoh.clone();
        bad.raw
            .insert("transport/link/tx/leese".into(), serde_json::json!(1));
        let e = bad.to_zenoh().unwrap_err().to_string();
        assert!(e.contains("zenoh.raw") && e.contains("leese"), "{e}");
        // A zenoh config file is the base; foresight's keys go on top.
        let file = dir.path().join("z.json5");
        std::fs::write(&file, "{ transport: { link: { tx: { lease: 4321 } } } }").unwrap();
        let mut f = ZenohConfig {
            config_file: Some(file),
            ..Default::default()
        };
        let z = f.to_zenoh().unwrap();
        assert_eq!(z.get_json("transport/link/tx/lease").unwrap(), "4321");
        assert_eq!(z.get_json("mode").unwrap(), "\"peer\"");
        f.config_file = Some(dir.path().join("missing.json5"));
        assert!(f.validate().unwrap_err().contains("zenoh.config_file"));
    }
}
