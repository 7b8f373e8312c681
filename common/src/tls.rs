//! Transport security (docs/security.md): the certificates of `foresight certs init` (a CA and
//! a certificate per role, made with rcgen, no openssl) and the router's access-control rules,
//! which give each role's certificate common name only its own keys.

use std::path::{Path, PathBuf};

/// The roles that get a certificate; each certificate's common name is the role's name, which
/// the router's access-control rules name. `policy` is a policy server (`foresight serve`,
/// docs/serve.md), `policy-client` a robot's control loop that asks it for chunks.
pub const CERT_ROLES: [&str; 7] = [
    "router",
    "learner",
    "labeler",
    "actor",
    "env",
    "policy",
    "policy-client",
];

/// Options of [`init_certs`].
#[derive(Debug, Clone)]
pub struct CertOptions {
    /// Extra DNS names or IP addresses every certificate is valid for (the router's host name
    /// as clients write it in `tls/<host>:7447`), besides the role's name, `localhost`,
    /// `127.0.0.1` and `::1`.
    pub hosts: Vec<String>,
    /// Validity of the role certificates, in days (the CA's is 10 times as long).
    pub days: u32,
    /// Replace existing files.
    pub force: bool,
    /// Actor ids that get a certificate of their own, `actor.<id>.pem` with common name
    /// `actor.<id>`, which the router's `access_control.actor_ids` confines to that actor's
    /// keys.
    pub actors: Vec<String>,
    /// Sign with the CA in this directory (`ca.pem`, `ca.key` of an earlier `certs init`)
    /// instead of making a new one: new role certificates that every service still trusts.
    pub ca_from: Option<PathBuf>,
}

impl Default for CertOptions {
    fn default() -> Self {
        CertOptions {
            hosts: Vec::new(),
            days: 365,
            force: false,
            actors: Vec::new(),
            ca_from: None,
        }
    }
}

/// The most certificate slots a pool (and the router's `access_control.actor_slots`) holds.
pub const MAX_ACTOR_SLOTS: usize = 1024;

/// The actor id of certificate slot `i` (1-based) of a pool: `a<i>` (`certs init
/// --actor-slots N` makes `a1` .. `aN`; the actor's `certificate_pool` claims one).
pub fn slot_actor_id(i: usize) -> String {
    format!("a{i}")
}

/// The common name (and file stem) of actor `id`'s own certificate.
pub fn actor_cert_name(id: &str) -> String {
    format!("actor.{id}")
}

/// The files [`init_certs`] writes in `dir`: `ca.pem`, `ca.key` (first), and `<name>.pem`,
/// `<name>.key` for every role and every actor id in `actors` (`actor.<id>`).
pub fn cert_files(dir: &Path, actors: &[String]) -> Vec<PathBuf> {
    let mut files = vec![dir.join("ca.pem"), dir.join("ca.key")];
    let names = CERT_ROLES
        .iter()
        .map(|r| r.to_string())
        .chain(actors.iter().map(|a| actor_cert_name(a)));
    for name in names {
        files.push(dir.join(format!("{name}.pem")));
        files.push(dir.join(format!("{name}.key")));
    }
    files
}

fn write_file(path: &Path, text: &str, secret: bool) -> Result<(), String> {
    let err = |e: std::io::Error| format!("cannot write {}: {e}", path.display());
    let tmp = path.with_extension("tmp");
    // A stale temporary file would keep its old mode.
    let _ = std::fs::remove_file(&tmp);
    {
        use std::io::Write;
        let mut opts = std::fs::OpenOptions::new();
        opts.write(true).create_new(true);
        #[cfg(unix)]
        if secret {
            use std::os::unix::fs::OpenOptionsExt;
            opts.mode(0o600);
        }
        let _ = secret;
        let mut f = opts.open(&tmp).map_err(err)?;
        f.write_all(text.as_bytes()).map_err(err)?;
        f.sync_all().map_err(err)?;
    }
    std::fs::rename(&tmp, path).map_err(err)
}

/// Makes a CA and a certificate + private key per role in `dir` (created if absent), PEM,
/// keys mode 0600; returns the files written. Refuses to overwrite unless `opts.force`.
pub fn init_certs(dir: &Path, opts: &CertOptions) -> Result<Vec<PathBuf>, String> {
    use rcgen::{
        BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose,
        IsCa, Issuer, KeyPair, KeyUsagePurpose,
    };
    if opts.days == 0 {
        return Err("certificate validity is 0 days; give --days 1 or more".into());
    }
    for h in &opts.hosts {
        let dns = !h.is_empty()
            && h.len() <= 253
            && h.split('.').all(|l| {
                !l.is_empty()
                    && l.len() <= 63
                    && l.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
            });
        if !dns && h.parse::<std::net::IpAddr>().is_err() {
            return Err(format!(
                "--host `{h}` is neither a DNS name nor an IP address; give e.g. --host \
                 router.lab.example or --host 10.0.0.5"
            ));
        }
    }
    for id in &opts.actors {
        crate::protocol::validate_key_chunk("--actor", id)?;
    }
    let files = cert_files(dir, &opts.actors);
    let reuses_here = opts.ca_from.as_deref() == Some(dir);
    if !opts.force
        && let Some(p) = files
            .iter()
            .skip(if reuses_here { 2 } else { 0 })
            .find(|p| p.exists())
    {
        return Err(format!(
            "{} exists; keep it, use another directory, or pass --force to replace every \
             certificate (services then need the new files; see rotation in docs/security.md)",
            p.display()
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let e = |what: &str, err: rcgen::Error| format!("cannot make {what}: {err}");
    let now = time::OffsetDateTime::now_utc();
    let start = now - time::Duration::hours(1);
    let day = time::Duration::days(1);

    let issuer = match &opts.ca_from {
        Some(from) => {
            let read = |name: &str| {
                let p = from.join(name);
                std::fs::read_to_string(&p).map_err(|err| {
                    format!(
                        "cannot read {}: {err}; --ca takes the directory of an earlier \
                         `foresight certs init` (ca.pem and ca.key)",
                        p.display()
                    )
                })
            };
            let (pem, key_pem) = (read("ca.pem")?, read("ca.key")?);
            let key = KeyPair::from_pem(&key_pem)
                .map_err(|err| format!("{}/ca.key: {err}", from.display()))?;
            let issuer = Issuer::from_ca_cert_pem(&pem, key)
                .map_err(|err| format!("{}/ca.pem: {err}", from.display()))?;
            if from.join("ca.pem") != dir.join("ca.pem") {
                write_file(&dir.join("ca.pem"), &pem, false)?;
                write_file(&dir.join("ca.key"), &key_pem, true)?;
            }
            issuer
        }
        None => {
            let ca_key = KeyPair::generate().map_err(|err| e("the CA key", err))?;
            let mut ca = CertificateParams::default();
            ca.distinguished_name = DistinguishedName::new();
            ca.distinguished_name
                .push(DnType::CommonName, "foresight CA");
            ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
            ca.key_usages = vec![
                KeyUsagePurpose::KeyCertSign,
                KeyUsagePurpose::CrlSign,
                KeyUsagePurpose::DigitalSignature,
            ];
            ca.not_before = start;
            ca.not_after = now + day * (opts.days as i32).saturating_mul(10);
            let ca_cert = ca
                .self_signed(&ca_key)
                .map_err(|err| e("the CA certificate", err))?;
            write_file(&dir.join("ca.pem"), &ca_cert.pem(), false)?;
            write_file(&dir.join("ca.key"), &ca_key.serialize_pem(), true)?;
            Issuer::new(ca, ca_key)
        }
    };

    let cert_names = CERT_ROLES
        .iter()
        .map(|r| r.to_string())
        .chain(opts.actors.iter().map(|a| actor_cert_name(a)));
    for role in cert_names {
        let role = role.as_str();
        let mut names = vec![
            role.to_string(),
            "localhost".into(),
            "127.0.0.1".into(),
            "::1".into(),
        ];
        for h in &opts.hosts {
            if !names.contains(h) {
                names.push(h.clone());
            }
        }
        let mut p = CertificateParams::new(names).map_err(|err| {
            format!(
                "cannot make the {role} certificate: {err}; --host takes DNS names or IP \
                 addresses, e.g. --host router.lab.example --host 10.0.0.5"
            )
        })?;
        p.distinguished_name = DistinguishedName::new();
        p.distinguished_name.push(DnType::CommonName, role);
        p.is_ca = IsCa::ExplicitNoCa;
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        p.use_authority_key_identifier_extension = true;
        p.not_before = start;
        p.not_after = now + day * opts.days as i32;
        let key = KeyPair::generate().map_err(|err| e(&format!("the {role} key"), err))?;
        let cert = p
            .signed_by(&key, &issuer)
            .map_err(|err| e(&format!("the {role} certificate"), err))?;
        write_file(&dir.join(format!("{role}.pem")), &cert.pem(), false)?;
        write_file(&dir.join(format!("{role}.key")), &key.serialize_pem(), true)?;
    }
    crate::durable::sync_dir(dir).map_err(|e| format!("cannot sync {}: {e}", dir.display()))?;
    Ok(files)
}

/// Adds an access-control rule (id, flow, messages, key expressions); returns its id.
type RuleFn<'a> = dyn FnMut(String, &str, &[&str], Vec<String>) -> String + 'a;

/// The certificate common names the router's access control gives each role's keys
/// (`[access_control]` of `foresight router`); each defaults to the role's name, as
/// `foresight certs init` writes it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AccessControlConfig {
    /// Turn the rules on: a connection may then only do what its certificate's role may;
    /// anything else (and any connection without a known certificate) is denied.
    pub enabled: bool,
    pub learners: Vec<String>,
    pub labelers: Vec<String>,
    pub actors: Vec<String>,
    /// Actors with a certificate of their own (`foresight certs init --actor ID`, common name
    /// `actor.<ID>`): each may only put `<ns>/episodes/raw/<ID>` and hear `<ns>/ack/<ID>`
    /// (besides weights and the env bridge, as every actor).
    pub actor_ids: Vec<String>,
    /// Also the `N` certificate slots of a pool (`foresight certs init --actor-slots N`):
    /// actor ids `a1` .. `aN`, each confined as an `actor_ids` entry (the compose cluster's
    /// replicas each claim one, docs/security.md).
    pub actor_slots: usize,
    /// Environment servers (docs/env-bridge.md) allowed to serve `<ns>/env/**`.
    pub env_servers: Vec<String>,
    /// Policy servers (`foresight serve`, docs/serve.md) allowed to serve `<ns>/policy/**`.
    pub policy_servers: Vec<String>,
    /// Clients of the policy servers (a robot's control loop): may query `<ns>/policy/**`.
    pub policy_clients: Vec<String>,
}

impl Default for AccessControlConfig {
    fn default() -> Self {
        let one = |s: &str| vec![s.to_string()];
        AccessControlConfig {
            enabled: false,
            learners: one("learner"),
            labelers: one("labeler"),
            actors: one("actor"),
            actor_ids: Vec::new(),
            actor_slots: 0,
            env_servers: one("env"),
            policy_servers: one("policy"),
            policy_clients: one("policy-client"),
        }
    }
}

impl AccessControlConfig {
    /// Every list non-empty when enabled.
    pub fn validate(&self) -> Result<(), String> {
        if !self.enabled {
            return Ok(());
        }
        for id in &self.actor_ids {
            crate::protocol::validate_key_chunk("access_control.actor_ids", id)?;
        }
        if self.actor_slots > MAX_ACTOR_SLOTS {
            return Err(format!(
                "access_control.actor_slots is {}; at most {MAX_ACTOR_SLOTS} (one zenoh policy \
                 each)",
                self.actor_slots
            ));
        }
        for (key, v, made) in [
            ("learners", &self.learners, "learner"),
            ("labelers", &self.labelers, "labeler"),
            ("actors", &self.actors, "actor"),
            ("env_servers", &self.env_servers, "env"),
            ("policy_servers", &self.policy_servers, "policy"),
            ("policy_clients", &self.policy_clients, "policy-client"),
        ] {
            if v.is_empty() || v.iter().any(|s| s.trim().is_empty()) {
                return Err(format!(
                    "access_control.{key} is empty or has an empty name; give the certificate \
                     common names of that role (`foresight certs init` makes `{made}`)"
                ));
            }
        }
        Ok(())
    }

    /// The actor ids with a certificate of their own: `actor_ids`, then the pool's slots.
    pub fn confined_actor_ids(&self) -> Vec<String> {
        let slots = (1..=self.actor_slots).map(slot_actor_id);
        let mut ids: Vec<String> = self.actor_ids.iter().cloned().chain(slots).collect();
        let mut seen = std::collections::HashSet::new();
        ids.retain(|id| seen.insert(id.clone()));
        ids
    }

    /// zenoh's `access_control` section for namespace `ns`: default deny, and per role the
    /// messages it may send into the router (ingress) and receive from it (egress).
    ///
    /// | role | sends | receives |
    /// |---|---|---|
    /// | actor | put `raw/*`, subscribe `ack/*` and `weights/**`, get `weights/**` and `env/**` | `ack/*`, `weights/**`, replies, the labeler's subscription |
    /// | labeler | put `labeled/*`, subscribe `raw/*` | `raw/*`, the learner's subscription |
    /// | learner | put `ack/*` and `weights/**`, queryable and replies on `weights/**`, subscribe `labeled/*` | `labeled/*`, weights queries, the actors' subscriptions |
    /// | env | queryable and replies on `env/**` | queries on `env/**` |
    /// | policy | queryable and replies on `policy/**` | queries on `policy/**` |
    /// | policy-client | get `policy/**` | replies and queryables on `policy/**` |
    ///
    /// Every role but `policy-client` also puts its own `status/<role>/*` and holds
    /// `alive/<role>/*`.
    pub fn zenoh_json(&self, ns: &str) -> serde_json::Value {
        use serde_json::json;
        let k = |s: &str| format!("{ns}/{s}");
        let mut rules = Vec::new();
        let mut subjects = Vec::new();
        let mut policies = Vec::new();
        let mut rule = |id: String, flow: &str, messages: &[&str], keys: Vec<String>| {
            rules.push(json!({
                "id": id, "permission": "allow", "flows": [flow],
                "messages": messages, "key_exprs": keys,
            }));
            id
        };
        // What every actor may do, whatever its certificate: weights and the env bridge.
        let actor_shared = vec![
            rule(
                "actor_sub_weights".into(),
                "ingress",
                &["declare_subscriber"],
                vec![k("weights/**")],
            ),
            rule(
                "actor_get".into(),
                "ingress",
                &["query"],
                vec![k("weights/**"), k("env/**")],
            ),
            rule(
                "actor_weights".into(),
                "egress",
                &["put"],
                vec![k("weights/**")],
            ),
            rule(
                "actor_replies".into(),
                "egress",
                &["reply", "declare_queryable"],
                vec![k("weights/**"), k("env/**")],
            ),
            rule(
                "actor_sees_labeler".into(),
                "egress",
                &["declare_subscriber"],
                vec![k("episodes/raw/*")],
            ),
        ];
        // An actor's own keys: `id` is `*` for the shared `actor` name, else one actor id.
        fn actor_own(
            rule: &mut RuleFn<'_>,
            k: &dyn Fn(&str) -> String,
            tag: &str,
            id: &str,
        ) -> Vec<String> {
            vec![
                rule(
                    format!("{tag}_put"),
                    "ingress",
                    &["put"],
                    vec![
                        k(&format!("episodes/raw/{id}")),
                        k(&format!("status/actor/{id}")),
                    ],
                ),
                rule(
                    format!("{tag}_sub_acks"),
                    "ingress",
                    &["declare_subscriber"],
                    vec![k(&format!("ack/{id}"))],
                ),
                rule(
                    format!("{tag}_acks"),
                    "egress",
                    &["put"],
                    vec![k(&format!("ack/{id}"))],
                ),
                rule(
                    format!("{tag}_alive"),
                    "ingress",
                    &["liveliness_token"],
                    vec![k(&format!("alive/actor/{id}"))],
                ),
            ]
        }
        let mut per_actor = Vec::new();
        for id in self.confined_actor_ids() {
            let name = actor_cert_name(&id);
            let ids = [actor_own(&mut rule, &k, &name, &id), actor_shared.clone()].concat();
            per_actor.push((name, ids));
        }
        let roles: Vec<(&str, &Vec<String>, Vec<String>)> = vec![
            (
                "actor",
                &self.actors,
                [actor_own(&mut rule, &k, "actor", "*"), actor_shared.clone()].concat(),
            ),
            (
                "labeler",
                &self.labelers,
                vec![
                    rule(
                        "labeler_put".into(),
                        "ingress",
                        &["put"],
                        vec![k("episodes/labeled/*")],
                    ),
                    rule(
                        "labeler_sub".into(),
                        "ingress",
                        &["declare_subscriber"],
                        vec![k("episodes/raw/*")],
                    ),
                    rule(
                        "labeler_in".into(),
                        "egress",
                        &["put"],
                        vec![k("episodes/raw/*")],
                    ),
                    rule(
                        "labeler_sees_learner".into(),
                        "egress",
                        &["declare_subscriber"],
                        vec![k("episodes/labeled/*")],
                    ),
                ],
            ),
            (
                "learner",
                &self.learners,
                vec![
                    rule(
                        "learner_put".into(),
                        "ingress",
                        &["put"],
                        vec![k("ack/*"), k("weights/**")],
                    ),
                    rule(
                        "learner_serve".into(),
                        "ingress",
                        &["declare_queryable", "reply"],
                        vec![k("weights/**")],
                    ),
                    rule(
                        "learner_sub".into(),
                        "ingress",
                        &["declare_subscriber"],
                        vec![k("episodes/labeled/*")],
                    ),
                    rule(
                        "learner_in".into(),
                        "egress",
                        &["put"],
                        vec![k("episodes/labeled/*")],
                    ),
                    rule(
                        "learner_queries".into(),
                        "egress",
                        &["query"],
                        vec![k("weights/**")],
                    ),
                    rule(
                        "learner_sees_actors".into(),
                        "egress",
                        &["declare_subscriber"],
                        vec![k("ack/*"), k("weights/**")],
                    ),
                ],
            ),
            (
                "env",
                &self.env_servers,
                vec![
                    rule(
                        "env_serve".into(),
                        "ingress",
                        &["declare_queryable", "reply"],
                        vec![k("env/**")],
                    ),
                    rule(
                        "env_queries".into(),
                        "egress",
                        &["query"],
                        vec![k("env/**")],
                    ),
                ],
            ),
            (
                "policy",
                &self.policy_servers,
                vec![
                    rule(
                        "policy_serve".into(),
                        "ingress",
                        &["declare_queryable", "reply"],
                        vec![k("policy/**")],
                    ),
                    rule(
                        "policy_queries".into(),
                        "egress",
                        &["query"],
                        vec![k("policy/**")],
                    ),
                ],
            ),
            (
                "policy-client",
                &self.policy_clients,
                vec![
                    rule(
                        "policy_client_get".into(),
                        "ingress",
                        &["query"],
                        vec![k("policy/**")],
                    ),
                    rule(
                        "policy_client_replies".into(),
                        "egress",
                        &["reply", "declare_queryable"],
                        vec![k("policy/**")],
                    ),
                ],
            ),
        ];
        for (role, names, mut ids) in roles {
            if role != "actor" && role != "policy-client" {
                ids.push(rule(
                    format!("{role}_status"),
                    "ingress",
                    &["put", "liveliness_token"],
                    vec![
                        k(&format!("status/{role}/*")),
                        k(&format!("alive/{role}/*")),
                    ],
                ));
            }
            subjects.push(json!({"id": role, "cert_common_names": names}));
            policies.push(json!({"id": role, "rules": ids, "subjects": [role]}));
        }
        for (name, ids) in per_actor {
            subjects.push(json!({"id": name, "cert_common_names": [name]}));
            policies.push(json!({"id": name, "rules": ids, "subjects": [name]}));
        }
        json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn certs_are_written_once_and_parse() {
        let dir = tempfile::tempdir().unwrap();
        let files = init_certs(dir.path(), &CertOptions::default()).unwrap();
        assert_eq!(files.len(), 2 + 2 * CERT_ROLES.len());
        for f in &files {
            let text = std::fs::read_to_string(f).unwrap();
            assert!(text.starts_with("-----BEGIN "), "{}", f.display());
        }
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(dir.path().join("actor.key"))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        let before = std::fs::read(dir.path().join("ca.pem")).unwrap();
        let e = init_certs(dir.path(), &CertOptions::default()).unwrap_err();
        assert!(e.contains("--force"), "{e}");
        assert_eq!(std::fs::read(dir.path().join("ca.pem")).unwrap(), before);
        let opts = CertOptions {
            force: true,
            hosts: vec!["router.lab".into()],
            ..Default::default()
        };
        init_certs(dir.path(), &opts).unwrap();
        assert_ne!(std::fs::read(dir.path().join("ca.pem")).unwrap(), before);
        let bad = CertOptions {
            force: true,
            hosts: vec!["not a name".into()],
            ..Default::default()
        };
        assert!(init_certs(dir.path(), &bad).unwrap_err().contains("--host"));
        // New role certificates from the same CA.
        let ca = std::fs::read(dir.path().join("ca.pem")).unwrap();
        let actor = std::fs::read(dir.path().join("actor.pem")).unwrap();
        let next = tempfile::tempdir().unwrap();
        let again = CertOptions {
            ca_from: Some(dir.path().to_path_buf()),
            ..Default::default()
        };
        init_certs(next.path(), &again).unwrap();
        assert_eq!(std::fs::read(next.path().join("ca.pem")).unwrap(), ca);
        assert_ne!(std::fs::read(next.path().join("actor.pem")).unwrap(), actor);
        let missing = CertOptions {
            ca_from: Some(next.path().join("nope")),
            ..Default::default()
        };
        let e = init_certs(tempfile::tempdir().unwrap().path(), &missing).unwrap_err();
        assert!(e.contains("--ca"), "{e}");
    }

    #[test]
    fn acl_is_a_valid_zenoh_section() {
        let acl = AccessControlConfig {
            enabled: true,
            ..Default::default()
        };
        acl.validate().unwrap();
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &acl.zenoh_json("lab/a").to_string())
            .unwrap();
        let text = acl.zenoh_json("lab/a").to_string();
        assert!(text.contains("lab/a/episodes/raw/*"), "{text}");
        assert!(text.contains("lab/a/policy/**"), "{text}");
        assert!(
            text.contains(r#""cert_common_names":["policy-client"]"#),
            "{text}"
        );
        let empty = AccessControlConfig {
            enabled: true,
            actors: vec![],
            ..Default::default()
        };
        assert!(empty.validate().unwrap_err().contains("actors"));
        let no_clients = AccessControlConfig {
            enabled: true,
            policy_clients: vec![],
            ..Default::default()
        };
        let e = no_clients.validate().unwrap_err();
        assert!(
            e.contains("policy_clients") && e.contains("`policy-client`"),
            "{e}"
        );
    }

    #[test]
    fn actor_slots_are_confined_actor_ids() {
        let acl = AccessControlConfig {
            enabled: true,
            actor_ids: vec!["gpu1".into(), "a2".into()],
            actor_slots: 3,
            ..Default::default()
        };
        acl.validate().unwrap();
        assert_eq!(acl.confined_actor_ids(), ["gpu1", "a2", "a1", "a3"]);
        let text = acl.zenoh_json("ns").to_string();
        for id in ["gpu1", "a1", "a2", "a3"] {
            assert!(
                text.contains(&format!(r#""cert_common_names":["actor.{id}"]"#)),
                "{id}: {text}"
            );
            assert!(text.contains(&format!("ns/ack/{id}")), "{id}: {text}");
        }
        assert!(!text.contains("actor.a4"), "{text}");
        let too_many = AccessControlConfig {
            enabled: true,
            actor_slots: MAX_ACTOR_SLOTS + 1,
            ..Default::default()
        };
        assert!(too_many.validate().unwrap_err().contains("actor_slots"));
    }
}
