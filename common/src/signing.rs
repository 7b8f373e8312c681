//! End-to-end signatures on the messages that change what other services do (docs/security.md):
//! the learner signs every weights message and every episode ack, the labeler signs every
//! labeled episode, with ed25519 (`ed25519-dalek`). Receivers pin the signer's public key and
//! refuse anything unsigned or signed by another key, whatever the transport let through.
//!
//! Key files are text, one key per line:
//!
//! ```text
//! foresight-ed25519-secret-v1 <64 hex digits: the 32-byte seed>      (ROLE.key, mode 0600)
//! foresight-ed25519-public-v1 <64 hex digits: the 32-byte public key> (ROLE.pub)
//! ```
//!
//! A public key file may hold several lines: a receiver accepts any of them, which is how a
//! key is rotated without downtime (docs/security.md). `#` starts a comment line.

use ed25519_dalek::{Signature, Signer as _, SigningKey, Verifier as _, VerifyingKey};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// First word of a secret key file line.
pub const SECRET_TAG: &str = "foresight-ed25519-secret-v1";
/// First word of a public key file line.
pub const PUBLIC_TAG: &str = "foresight-ed25519-public-v1";
/// Length of an ed25519 signature.
pub const SIGNATURE_LEN: usize = 64;

/// The roles that sign: their key files are `<dir>/<role>.key` and `<dir>/<role>.pub`.
pub const SIGNING_ROLES: [&str; 2] = ["learner", "labeler"];

/// A message's signature: who signed (the public key) and the 64 signature bytes. Empty bytes
/// mean unsigned.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Sig {
    pub signer: [u8; 32],
    pub bytes: Vec<u8>,
}

impl Sig {
    pub fn is_unsigned(&self) -> bool {
        self.bytes.is_empty()
    }
}

/// Why a signature was refused; [`SigError::reason`] is the metric label.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SigError {
    /// No signature at all.
    Unsigned,
    /// Signed, but by a key this service does not pin.
    UnknownSigner { signer: String },
    /// Signed by a pinned key, but the signature does not match the content (forged or
    /// tampered with).
    BadSignature,
}

impl SigError {
    pub fn reason(&self) -> &'static str {
        match self {
            SigError::Unsigned => "unsigned",
            SigError::UnknownSigner { .. } => "unknown_signer",
            SigError::BadSignature => "bad_signature",
        }
    }
}

impl std::fmt::Display for SigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SigError::Unsigned => write!(
                f,
                "the message is not signed; only the service holding the pinned key may send it"
            ),
            SigError::UnknownSigner { signer } => write!(
                f,
                "the message is signed by key {signer}, which this service does not pin; if \
                 the key was rotated, add its .pub line to this service's public key file"
            ),
            SigError::BadSignature => write!(
                f,
                "the signature does not match the message (forged or altered in transit)"
            ),
        }
    }
}

impl std::error::Error for SigError {}

/// A private signing key.
pub struct Signer {
    key: SigningKey,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Signer({})", crate::protocol::hex(&self.public()))
    }
}

fn parse_hex32(text: &str) -> Option<[u8; 32]> {
    if text.len() != 64 || !text.is_ascii() {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

/// The meaningful lines of a key file: `(line number, tag, value)`.
fn key_lines(text: &str) -> impl Iterator<Item = (usize, &str, &str)> {
    text.lines().enumerate().filter_map(|(i, l)| {
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') {
            return None;
        }
        let (tag, value) = l.split_once(char::is_whitespace).unwrap_or((l, ""));
        Some((i + 1, tag, value.trim()))
    })
}

fn read_key_file(path: &Path, what: &str) -> Result<String, String> {
    let meta = std::fs::metadata(path).map_err(|e| {
        format!(
            "{what} {}: {e}; make keys with `foresight keys init DIR` and point the config at \
             them",
            path.display()
        )
    })?;
    if meta.len() > 64 * 1024 {
        return Err(format!(
            "{what} {} is {} bytes, not a key file",
            path.display(),
            meta.len()
        ));
    }
    std::fs::read_to_string(path).map_err(|e| format!("{what} {}: {e}", path.display()))
}

impl Signer {
    /// A fresh key from the operating system's random source.
    pub fn generate() -> Result<Self, String> {
        use rand::TryRngCore;
        let mut seed = [0u8; 32];
        rand::rngs::OsRng
            .try_fill_bytes(&mut seed)
            .map_err(|e| format!("the operating system's random source failed: {e}"))?;
        Ok(Self::from_seed(seed))
    }

    /// The key of a 32-byte seed (tests use fixed seeds).
    pub fn from_seed(seed: [u8; 32]) -> Self {
        Signer {
            key: SigningKey::from_bytes(&seed),
        }
    }

    /// Reads a secret key file.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = read_key_file(path, "secret key file")?;
        let mut found = None;
        for (line, tag, value) in key_lines(&text) {
            if tag != SECRET_TAG {
                return Err(format!(
                    "secret key file {} line {line}: expected `{SECRET_TAG} <64 hex digits>`{}",
                    path.display(),
                    if tag == PUBLIC_TAG {
                        "; this is a public key: give the ROLE.key file, not ROLE.pub"
                    } else {
                        ""
                    }
                ));
            }
            if found.is_some() {
                return Err(format!(
                    "secret key file {} holds more than one key; keep one per file",
                    path.display()
                ));
            }
            found = Some(parse_hex32(value).ok_or_else(|| {
                format!(
                    "secret key file {} line {line}: the key is not 64 hex digits",
                    path.display()
                )
            })?);
        }
        let seed = found.ok_or_else(|| {
            format!(
                "secret key file {} holds no key; make one with `foresight keys init DIR`",
                path.display()
            )
        })?;
        Ok(Self::from_seed(seed))
    }

    /// The public key.
    pub fn public(&self) -> [u8; 32] {
        self.key.verifying_key().to_bytes()
    }

    /// The public key file's line for this key.
    pub fn public_line(&self) -> String {
        format!("{PUBLIC_TAG} {}", crate::protocol::hex(&self.public()))
    }

    /// Writes `<dir>/<role>.key` (mode 0600) and `<dir>/<role>.pub`; refuses to overwrite an
    /// existing secret key unless `force`.
    pub fn save(&self, dir: &Path, role: &str, force: bool) -> Result<(PathBuf, PathBuf), String> {
        self.save_split(dir, dir, role, force)
    }

    /// Writes `<secret_dir>/<role>.key` (mode 0600) and `<public_dir>/<role>.pub`.
    pub fn save_split(
        &self,
        secret_dir: &Path,
        public_dir: &Path,
        role: &str,
        force: bool,
    ) -> Result<(PathBuf, PathBuf), String> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        for dir in [secret_dir, public_dir] {
            std::fs::create_dir_all(dir)
                .map_err(|e| format!("cannot create the key directory {}: {e}", dir.display()))?;
        }
        let dir = secret_dir;
        let secret = secret_dir.join(format!("{role}.key"));
        let public = public_dir.join(format!("{role}.pub"));
        if secret.exists() && !force {
            return Err(format!(
                "{} exists; keep it, remove it, or pass --force to replace it (receivers pinning \
                 the old public key will then refuse this role's messages)",
                secret.display()
            ));
        }
        let text = format!(
            "# foresight {role} signing key: keep it secret, readable by the {role} only\n\
             {SECRET_TAG} {}\n",
            crate::protocol::hex(&self.key.to_bytes())
        );
        let tmp = dir.join(format!(".{role}.key.tmp"));
        let _ = std::fs::remove_file(&tmp);
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&tmp)
            .map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
        f.write_all(text.as_bytes())
            .and_then(|_| f.sync_all())
            .map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
        std::fs::rename(&tmp, &secret)
            .map_err(|e| format!("cannot write {}: {e}", secret.display()))?;
        crate::durable::write_atomic(
            &public,
            format!(
                "# foresight {role} public key: give it to the services that verify the {role}\n{}\n",
                self.public_line()
            )
            .as_bytes(),
        )
        .map_err(|e| format!("cannot write {}: {e}", public.display()))?;
        Ok((secret, public))
    }

    /// Signs `content` under `domain` (a per-message-kind tag, so that a signature made for
    /// one kind of message never verifies as another).
    pub fn sign(&self, domain: &[u8], content: &[u8]) -> Sig {
        let sig = self.key.sign(&framed(domain, content));
        Sig {
            signer: self.public(),
            bytes: sig.to_bytes().to_vec(),
        }
    }
}

fn framed(domain: &[u8], content: &[u8]) -> Vec<u8> {
    let mut m = Vec::with_capacity(domain.len() + content.len() + 9);
    m.extend_from_slice(&(domain.len() as u64).to_le_bytes());
    m.extend_from_slice(domain);
    m.push(0);
    m.extend_from_slice(content);
    m
}

/// The public keys a service pins for one signing role.
#[derive(Clone)]
pub struct Verifier {
    keys: Vec<VerifyingKey>,
}

impl std::fmt::Debug for Verifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let keys: Vec<String> = self
            .keys
            .iter()
            .map(|k| crate::protocol::hex(k.as_bytes()))
            .collect();
        write!(f, "Verifier({keys:?})")
    }
}

impl Verifier {
    /// Pins `keys` (32-byte ed25519 public keys).
    pub fn new(keys: &[[u8; 32]]) -> Result<Self, String> {
        if keys.is_empty() {
            return Err("no public key to pin".into());
        }
        let keys = keys
            .iter()
            .map(|k| {
                VerifyingKey::from_bytes(k).map_err(|e| {
                    format!(
                        "{} is not an ed25519 public key: {e}",
                        crate::protocol::hex(k)
                    )
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Verifier { keys })
    }

    /// Pins the public key(s) of `signer` (tests, and a service verifying itself).
    pub fn of(signer: &Signer) -> Self {
        Verifier {
            keys: vec![signer.key.verifying_key()],
        }
    }

    /// Reads a public key file (one or more keys).
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = read_key_file(path, "public key file")?;
        let mut keys = Vec::new();
        for (line, tag, value) in key_lines(&text) {
            if tag == SECRET_TAG {
                return Err(format!(
                    "public key file {} line {line} is a secret key; give the ROLE.pub file and \
                     keep ROLE.key on the signing service only",
                    path.display()
                ));
            }
            if tag != PUBLIC_TAG {
                return Err(format!(
                    "public key file {} line {line}: expected `{PUBLIC_TAG} <64 hex digits>`",
                    path.display()
                ));
            }
            keys.push(parse_hex32(value).ok_or_else(|| {
                format!(
                    "public key file {} line {line}: the key is not 64 hex digits",
                    path.display()
                )
            })?);
        }
        if keys.is_empty() {
            return Err(format!(
                "public key file {} holds no key; copy ROLE.pub from `foresight keys init DIR`",
                path.display()
            ));
        }
        Self::new(&keys).map_err(|e| format!("public key file {}: {e}", path.display()))
    }

    /// The pinned keys.
    pub fn keys(&self) -> Vec<[u8; 32]> {
        self.keys.iter().map(|k| k.to_bytes()).collect()
    }

    /// Checks that `sig` is a signature of `content` under `domain` by a pinned key.
    pub fn verify(&self, sig: &Sig, domain: &[u8], content: &[u8]) -> Result<(), SigError> {
        if sig.is_unsigned() {
            return Err(SigError::Unsigned);
        }
        let Some(key) = self.keys.iter().find(|k| k.as_bytes() == &sig.signer) else {
            return Err(SigError::UnknownSigner {
                signer: crate::protocol::hex(&sig.signer),
            });
        };
        let bytes: [u8; SIGNATURE_LEN] = sig
            .bytes
            .as_slice()
            .try_into()
            .map_err(|_| SigError::BadSignature)?;
        key.verify(&framed(domain, content), &Signature::from_bytes(&bytes))
            .map_err(|_| SigError::BadSignature)
    }
}

/// Makes a key pair per signing role in `dir` ([`SIGNING_ROLES`]); returns the files written.
pub fn init_keys(dir: &Path, force: bool) -> Result<Vec<PathBuf>, String> {
    init_keys_in(dir, false, force)
}

/// [`init_keys`]; with `per_role`, each secret key goes to `<dir>/<role>/<role>.key` and the
/// public keys to `<dir>/public/`, so that a deployment can give each service only its own
/// directory (compose mounts one volume per directory).
pub fn init_keys_in(dir: &Path, per_role: bool, force: bool) -> Result<Vec<PathBuf>, String> {
    let mut out = Vec::new();
    for role in SIGNING_ROLES {
        let (secret, public) = if per_role {
            (dir.join(role), dir.join("public"))
        } else {
            (dir.to_path_buf(), dir.to_path_buf())
        };
        let (k, p) = Signer::generate()?.save_split(&secret, &public, role, force)?;
        out.extend([k, p]);
    }
    Ok(out)
}

/// The secret key files [`init_keys_in`] writes, and whether each exists.
pub fn existing_keys(dir: &Path, per_role: bool) -> Vec<(PathBuf, bool)> {
    SIGNING_ROLES
        .iter()
        .map(|role| {
            let p = if per_role {
                dir.join(role).join(format!("{role}.key"))
            } else {
                dir.join(format!("{role}.key"))
            };
            let e = p.exists();
            (p, e)
        })
        .collect()
}

/// Loads the secret key named by config key `key` (e.g. `learner.signing_key`); `None` is an
/// error that says how to make and set one.
pub fn load_signer(path: Option<&Path>, key: &str, env: &str) -> Result<Signer, String> {
    let path = path.ok_or_else(|| missing(key, env, "key"))?;
    Signer::load(path).map_err(|e| format!("{key}: {e}"))
}

/// Loads the public key file named by config key `key`; `None` is an error that says how to
/// make and set one.
pub fn load_verifier(path: Option<&Path>, key: &str, env: &str) -> Result<Verifier, String> {
    let path = path.ok_or_else(|| missing(key, env, "pub"))?;
    Verifier::load(path).map_err(|e| format!("{key}: {e}"))
}

fn missing(key: &str, env: &str, ext: &str) -> String {
    let role = if key.contains("labeler") || key.starts_with("labeler.") {
        "labeler"
    } else {
        "learner"
    };
    format!(
        "{key} is not set: messages are signed end to end (docs/security.md). Make keys with \
         `foresight keys init DIR` and set {env}=DIR/{role}.{ext} (or `{}` in the config file)",
        key.split_once('.').map(|(_, k)| k).unwrap_or(key)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sign_verify_and_every_refusal() {
        let a = Signer::from_seed([1; 32]);
        let b = Signer::from_seed([2; 32]);
        let v = Verifier::of(&a);
        let sig = a.sign(b"weights", b"content");
        assert_eq!(v.verify(&sig, b"weights", b"content"), Ok(()));
        assert_eq!(
            v.verify(&sig, b"weights", b"contenT"),
            Err(SigError::BadSignature)
        );
        assert_eq!(
            v.verify(&sig, b"ack", b"content"),
            Err(SigError::BadSignature),
            "a signature of one kind never verifies as another"
        );
        assert_eq!(
            v.verify(&Sig::default(), b"weights", b"content"),
            Err(SigError::Unsigned)
        );
        let other = b.sign(b"weights", b"content");
        assert_eq!(
            v.verify(&other, b"weights", b"content")
                .unwrap_err()
                .reason(),
            "unknown_signer"
        );
        // A pinned signer id with someone else's signature bytes.
        let forged = Sig {
            signer: a.public(),
            bytes: other.bytes.clone(),
        };
        assert_eq!(
            v.verify(&forged, b"weights", b"content"),
            Err(SigError::BadSignature)
        );
        let short = Sig {
            signer: a.public(),
            bytes: vec![0; 10],
        };
        assert_eq!(
            v.verify(&short, b"weights", b"content"),
            Err(SigError::BadSignature)
        );
    }

    #[test]
    fn key_files_roundtrip_and_errors_name_the_fix() {
        let dir = tempfile::tempdir().unwrap();
        let files = init_keys(dir.path(), false).unwrap();
        assert_eq!(files.len(), 4);
        let signer = Signer::load(&dir.path().join("learner.key")).unwrap();
        let v = Verifier::load(&dir.path().join("learner.pub")).unwrap();
        assert_eq!(v.keys(), vec![signer.public()]);
        let sig = signer.sign(b"d", b"c");
        v.verify(&sig, b"d", b"c").unwrap();
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(dir.path().join("learner.key"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600);
        let e = init_keys(dir.path(), false).unwrap_err();
        assert!(e.contains("--force"), "{e}");

        // Rotation: two keys in one public file, both accepted.
        let new = Signer::from_seed([9; 32]);
        let both = dir.path().join("both.pub");
        std::fs::write(
            &both,
            format!(
                "# rotation\n{}\n{}\n",
                signer.public_line(),
                new.public_line()
            ),
        )
        .unwrap();
        let v2 = Verifier::load(&both).unwrap();
        v2.verify(&new.sign(b"d", b"c"), b"d", b"c").unwrap();
        v2.verify(&sig, b"d", b"c").unwrap();

        let e = Verifier::load(&dir.path().join("learner.key")).unwrap_err();
        assert!(e.contains("secret key"), "{e}");
        let e = Signer::load(&dir.path().join("learner.pub")).unwrap_err();
        assert!(e.contains("ROLE.key"), "{e}");
        let e = Signer::load(&dir.path().join("absent.key")).unwrap_err();
        assert!(e.contains("foresight keys init"), "{e}");
        let bad = dir.path().join("bad.pub");
        std::fs::write(&bad, format!("{PUBLIC_TAG} xyz\n")).unwrap();
        assert!(Verifier::load(&bad).unwrap_err().contains("64 hex"));
        let e = load_verifier(
            None,
            "actor.learner_public_key",
            "FORESIGHT_ACTOR__LEARNER_PUBLIC_KEY",
        )
        .unwrap_err();
        assert!(
            e.contains("FORESIGHT_ACTOR__LEARNER_PUBLIC_KEY=DIR/learner.pub"),
            "{e}"
        );
    }
}
