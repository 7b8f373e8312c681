//! Certificate slots: an actor replica without a fixed id (compose `--scale actor=N`) claims
//! one of a pool's per-actor certificates (`foresight certs init --actor-slots N` makes
//! `actor.a1` .. `actor.aN`), so that the router's access control confines it to its own
//! episodes and acks (docs/security.md).
//!
//! The pool is a directory shared by the replicas: the pairs, and `claims/<id>` files naming
//! each slot's holder and its last heartbeat. A replica remembers its slot in a file beside
//! its spool, so a restart (`docker kill` + `start`) takes the same slot back and its spooled
//! episodes keep their actor id; a slot whose holder stopped heart-beating for `stale_after`
//! is free again (a container removed by `down`). Claims are decided under an exclusive lock
//! on `claims/.lock`, so two replicas starting at once never take the same slot.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// How often a holder renews its claim.
pub const HEARTBEAT: Duration = Duration::from_secs(20);
/// A claim not renewed for this long is free (several heartbeats missed: its holder is gone).
pub const STALE_AFTER: Duration = Duration::from_secs(90);

/// The actor id of pool slot `i` (1-based): `a<i>`, as `certs init --actor-slots` and the
/// router's `access_control.actor_slots` name them.
pub use foresight_common::tls::slot_actor_id;

/// Why no slot could be claimed now.
#[derive(Debug)]
pub enum SlotError {
    /// Every slot (or the one this actor remembers) is held by a live holder: try again later.
    Busy(String),
    /// The pool cannot serve this actor at all (no pairs, unreadable): a configuration error.
    Fatal(String),
}

impl std::fmt::Display for SlotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SlotError::Busy(s) | SlotError::Fatal(s) => f.write_str(s),
        }
    }
}

/// A claimed slot; its heartbeat runs until this is dropped (the claim itself stays, so a
/// restart takes it back before it goes stale).
pub struct SlotClaim {
    pub id: String,
    pub cert: PathBuf,
    pub key: PathBuf,
    stop: Arc<AtomicBool>,
    heartbeat: Option<std::thread::JoinHandle<()>>,
}

impl Drop for SlotClaim {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.heartbeat.take() {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

fn now_ms() -> u128 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0)
}

/// The slot ids with a whole pair (`actor.<id>.pem` and `.key`) in `pool`, in slot order.
fn pool_ids(pool: &Path) -> Result<Vec<String>, SlotError> {
    let entries = std::fs::read_dir(pool).map_err(|e| {
        SlotError::Fatal(format!(
            "cannot read the certificate pool {} ({e}); it is made by `foresight certs init \
             DIR --actor-slots N` (the compose `certs` service)",
            pool.display()
        ))
    })?;
    let mut ids: Vec<(usize, String)> = entries
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter_map(|name| {
            let id = name
                .strip_prefix("actor.")?
                .strip_suffix(".pem")?
                .to_string();
            let n = id.strip_prefix('a')?.parse::<usize>().ok()?;
            (slot_actor_id(n) == id && pool.join(format!("actor.{id}.key")).is_file())
                .then_some((n, id))
        })
        .collect();
    ids.sort();
    if ids.is_empty() {
        return Err(SlotError::Fatal(format!(
            "the certificate pool {} holds no slot pair (actor.a1.pem + actor.a1.key, ...); \
             make them with `foresight certs init DIR --actor-slots N`",
            pool.display()
        )));
    }
    Ok(ids.into_iter().map(|(_, id)| id).collect())
}

/// `claims/<id>`: "<holder>\n<unix ms>\n".
fn read_claim(path: &Path) -> Option<(String, u128)> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut lines = text.lines();
    let holder = lines.next()?.to_string();
    let at = lines.next()?.trim().parse().ok()?;
    Some((holder, at))
}

/// Writes a file whole or not at all (a temporary file renamed over it).
fn write_atomically(path: &Path, text: &str) -> std::io::Result<()> {
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    {
        let mut f = File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)
}

fn write_claim(claims: &Path, id: &str, holder: &str) -> std::io::Result<()> {
    write_atomically(&claims.join(id), &format!("{holder}\n{}\n", now_ms()))
}

/// Claims a slot of `pool` for `holder` (this host and spool), preferring the one
/// remembered in `remembered` and remembering the one taken there.
pub fn claim(
    pool: &Path,
    remembered: &Path,
    holder: &str,
    stale_after: Duration,
) -> Result<SlotClaim, SlotError> {
    let ids = pool_ids(pool)?;
    let claims = pool.join("claims");
    let io = |what: &str, e: std::io::Error| {
        SlotError::Fatal(format!(
            "{what} in the certificate pool {} failed ({e}); the pool must be writable by \
             every actor",
            pool.display()
        ))
    };
    std::fs::create_dir_all(&claims).map_err(|e| io("creating claims/", e))?;
    let lock = OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(claims.join(".lock"))
        .map_err(|e| io("opening claims/.lock", e))?;
    lock.lock().map_err(|e| io("locking claims/.lock", e))?;
    let now = now_ms();
    // Free: never claimed, claimed by this holder, or its holder stopped heart-beating.
    let holder_of = |id: &str| -> Option<(String, u128)> {
        read_claim(&claims.join(id))
            .filter(|(h, at)| h != holder && now.saturating_sub(*at) < stale_after.as_millis())
    };
    let mine = std::fs::read_to_string(remembered)
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty());
    let id = match mine {
        Some(id) => {
            if !ids.contains(&id) {
                return Err(SlotError::Fatal(format!(
                    "this actor's slot `{id}` (remembered in {}) has no pair in the certificate \
                     pool {}; its spooled episodes carry that id: add the pair again (`certs \
                     init --actor-slots N` with N covering it) or delete {} to take a new slot",
                    remembered.display(),
                    pool.display(),
                    remembered.display()
                )));
            }
            if let Some((other, at)) = holder_of(&id) {
                return Err(SlotError::Busy(format!(
                    "this actor's slot `{id}` (remembered in {}) is held by `{other}` (heartbeat \
                     {:.0} s ago); its spooled episodes carry that id, so it waits for the slot",
                    remembered.display(),
                    now.saturating_sub(at) as f64 / 1e3
                )));
            }
            id
        }
        None => match ids.iter().find(|id| holder_of(id).is_none()) {
            Some(id) => id.clone(),
            None => {
                return Err(SlotError::Busy(format!(
                    "all {} certificate slots of {} are held by live actors: scale to at most \
                     {} actors, or make more slots (`certs init --actor-slots M` and the \
                     router's access_control.actor_slots = M)",
                    ids.len(),
                    pool.display(),
                    ids.len()
                )));
            }
        },
    };
    write_claim(&claims, &id, holder).map_err(|e| io("writing the claim", e))?;
    write_atomically(remembered, &format!("{id}\n")).map_err(|e| {
        SlotError::Fatal(format!(
            "cannot remember slot `{id}` in {} ({e})",
            remembered.display()
        ))
    })?;
    drop(lock);

    let stop = Arc::new(AtomicBool::new(false));
    let heartbeat = {
        let (stop, claims, id, holder) =
            (stop.clone(), claims.clone(), id.clone(), holder.to_string());
        let period = (stale_after / 4).min(HEARTBEAT);
        std::thread::Builder::new()
            .name("slot-heartbeat".into())
            .spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    std::thread::park_timeout(period);
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    match read_claim(&claims.join(&id)) {
                        Some((h, _)) if h != holder => tracing::error!(
                            "certificate slot `{id}` was taken over by `{h}` (this actor's \
                             heartbeat stalled past the stale limit); two actors now share it"
                        ),
                        _ => {
                            if let Err(e) = write_claim(&claims, &id, &holder) {
                                tracing::warn!("cannot renew certificate slot `{id}`: {e}");
                            }
                        }
                    }
                }
            })
            .map_err(|e| SlotError::Fatal(format!("cannot start the slot heartbeat: {e}")))?
    };
    Ok(SlotClaim {
        cert: pool.join(format!("actor.{id}.pem")),
        key: pool.join(format!("actor.{id}.key")),
        id,
        stop,
        heartbeat: Some(heartbeat),
    })
}

/// [`claim`], waiting while every slot is held (`Busy`), logging why every 30 s, until `stop`.
pub fn claim_waiting(
    pool: &Path,
    remembered: &Path,
    holder: &str,
    stop: &AtomicBool,
) -> anyhow::Result<SlotClaim> {
    let mut last_log: Option<std::time::Instant> = None;
    loop {
        match claim(pool, remembered, holder, STALE_AFTER) {
            Ok(c) => return Ok(c),
            Err(SlotError::Fatal(e)) => anyhow::bail!(e),
            Err(SlotError::Busy(e)) => {
                if last_log.is_none_or(|t| t.elapsed() >= Duration::from_secs(30)) {
                    tracing::warn!("waiting for a certificate slot: {e}");
                    last_log = Some(std::time::Instant::now());
                }
                if stop.load(Ordering::Relaxed) {
                    anyhow::bail!("stopped while waiting for a certificate slot: {e}");
                }
                std::thread::sleep(Duration::from_secs(2));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pool(n: usize) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for i in 1..=n {
            let id = slot_actor_id(i);
            std::fs::write(dir.path().join(format!("actor.{id}.pem")), "cert").unwrap();
            std::fs::write(dir.path().join(format!("actor.{id}.key")), "key").unwrap();
        }
        // Not slots: the shared pair, a pem without its key.
        std::fs::write(dir.path().join("actor.pem"), "cert").unwrap();
        std::fs::write(dir.path().join("actor.a9.pem"), "cert").unwrap();
        dir
    }

    const LONG: Duration = Duration::from_secs(3600);

    #[test]
    fn replicas_take_distinct_slots_and_a_restart_takes_its_own_back() {
        let p = pool(2);
        let state = tempfile::tempdir().unwrap();
        let mem = |h: &str| state.path().join(format!("{h}.slot"));
        let a = claim(p.path(), &mem("h1"), "h1", LONG).unwrap();
        let b = claim(p.path(), &mem("h2"), "h2", LONG).unwrap();
        assert_eq!((a.id.as_str(), b.id.as_str()), ("a1", "a2"));
        assert!(b.cert.ends_with("actor.a2.pem") && b.key.ends_with("actor.a2.key"));
        // A third replica finds none free, and says how many there are.
        match claim(p.path(), &mem("h3"), "h3", LONG) {
            Err(SlotError::Busy(e)) => assert!(e.contains("all 2 certificate slots"), "{e}"),
            other => panic!("expected Busy, got {:?}", other.map(|c| c.id.clone())),
        }
        // h2 restarts (a new process, same container): it takes a2 again.
        drop(b);
        let b = claim(p.path(), &mem("h2"), "h2", LONG).unwrap();
        assert_eq!(b.id, "a2");
        drop(a);
        drop(b);
    }

    #[test]
    fn a_stale_slot_is_taken_over_but_a_remembered_live_one_is_waited_for() {
        let p = pool(1);
        let state = tempfile::tempdir().unwrap();
        let mem = |h: &str| state.path().join(format!("{h}.slot"));
        let a = claim(p.path(), &mem("old"), "old", LONG).unwrap();
        drop(a); // its heartbeat stops: the container was removed
        // Not stale yet: a new replica waits.
        assert!(matches!(
            claim(p.path(), &mem("new"), "new", LONG),
            Err(SlotError::Busy(_))
        ));
        std::thread::sleep(Duration::from_millis(60));
        let b = claim(p.path(), &mem("new"), "new", Duration::from_millis(50)).unwrap();
        assert_eq!(b.id, "a1");
        // The old container comes back while `new` heart-beats: it waits for its own slot
        // (its spool carries `a1`) instead of taking another.
        match claim(p.path(), &mem("old"), "old", LONG) {
            Err(SlotError::Busy(e)) => assert!(e.contains("held by `new`"), "{e}"),
            other => panic!("expected Busy, got {:?}", other.map(|c| c.id.clone())),
        }
    }

    #[test]
    fn a_live_holder_keeps_its_slot_by_heartbeat() {
        let p = pool(1);
        let state = tempfile::tempdir().unwrap();
        let stale = Duration::from_millis(400);
        let a = claim(p.path(), &state.path().join("a"), "a", stale).unwrap();
        // Three stale periods later the heartbeat (every stale/4) still holds it.
        std::thread::sleep(stale * 3);
        assert!(matches!(
            claim(p.path(), &state.path().join("b"), "b", stale),
            Err(SlotError::Busy(_))
        ));
        drop(a);
    }

    #[test]
    fn a_pool_without_pairs_is_a_configuration_error() {
        let empty = tempfile::tempdir().unwrap();
        let state = tempfile::tempdir().unwrap();
        match claim(empty.path(), &state.path().join("s"), "h", LONG) {
            Err(SlotError::Fatal(e)) => assert!(e.contains("--actor-slots"), "{e}"),
            other => panic!("expected Fatal, got {:?}", other.map(|c| c.id.clone())),
        }
        let gone = state.path().join("no-such-pool");
        assert!(matches!(
            claim(&gone, &state.path().join("s"), "h", LONG),
            Err(SlotError::Fatal(_))
        ));
    }
}
