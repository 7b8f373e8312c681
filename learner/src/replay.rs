//! The durable, append-only replay store of labeled episodes.
//!
//! One file, `<dir>/replay.log`:
//!
//! ```text
//! file header   b"FSREPLAY" ++ u32 LE format version (1)
//! record        u32 LE magic "FSRR" ++ u32 LE id length ++ u32 LE payload length
//!               ++ u32 LE crc32(id ++ payload) ++ id (UTF-8) ++ payload
//! ```
//!
//! The payload is a [`LabeledEpisode`] in its wire encoding (so it carries its schema version).
//!
//! - [`ReplayStore::append`] writes a record and fsyncs before it returns: once it returned,
//!   the learner may ack the episode. Idempotent by episode id: a duplicate returns the index
//!   of the stored copy and writes nothing.
//! - On open, the records are scanned and checked; a torn tail (a record cut by a crash
//!   mid-write, the only place a crash can leave one since every append is synced) is copied
//!   to `<dir>/quarantine/` and cut off, logged and counted. A bad record followed by good ones
//!   is corruption, not a crash: its bytes are moved aside the same way (copied to
//!   `<dir>/quarantine/replay.log.at-<offset>.bad`, fsynced, then the log is rewritten
//!   without them), logged with the file and offset, and counted in
//!   `foresight_replay_corrupt_records_total`; every intact record is kept.
//! - [`ReplayStore::set_aside`] moves intact records the learner can't use (NaN, wrong
//!   dimensions, absurd values stored by an older build) out of the log the same way.
//! - A byte bound ([`ReplayStore::set_max_bytes`], `replay_max_bytes`): an append that would
//!   take the log past it is refused ([`ReplayError::Full`]); nothing stored is evicted, so
//!   nothing acked is lost, and the actor's spool keeps what was refused.
//! - Records are read back by index with positioned reads; [`ReplayPosition`] identifies a
//!   prefix of the store exactly (length and a chained digest of the ids), for checkpoints.

use foresight_common::durable::{sync_dir, write_atomic};
use foresight_common::metrics::{ServiceMetrics, latency_buckets};
use foresight_common::protocol::{LabeledEpisode, WireMessage, sha256};
use prometheus::{Histogram, IntCounter, IntGauge};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::Instant;

const FILE_MAGIC: &[u8; 8] = b"FSREPLAY";
const FORMAT_VERSION: u32 = 1;
const FILE_HEADER_LEN: u64 = 12;
const RECORD_MAGIC: u32 = u32::from_le_bytes(*b"FSRR");
const RECORD_HEADER_LEN: u64 = 16;
/// Largest id and payload a record may hold; larger lengths in a header mean a torn or
/// corrupt record.
const MAX_ID_LEN: u32 = 4096;
const MAX_PAYLOAD_LEN: u32 = 1 << 30;

/// The file name of the log inside the store directory.
pub const LOG_FILE: &str = "replay.log";
/// Where bytes taken out of the log (torn tails, corrupt or unusable records) are kept,
/// inside the store directory.
pub const QUARANTINE_DIR: &str = "quarantine";

/// Metrics of a replay store, registered on the service's registry.
#[derive(Clone)]
pub struct ReplayMetrics {
    /// `foresight_replay_episodes`: episodes stored.
    pub episodes: IntGauge,
    /// `foresight_replay_bytes`: size of the log.
    pub bytes: IntGauge,
    /// `foresight_replay_duplicates_total`: appends of an id already stored.
    pub duplicates: IntCounter,
    /// `foresight_replay_torn_tail_total`: torn tails cut off on open.
    pub torn_tails: IntCounter,
    /// `foresight_replay_torn_tail_bytes_total`: bytes cut off on open.
    pub torn_bytes: IntCounter,
    /// `foresight_replay_append_seconds`: write + fsync time per stored episode.
    pub append_seconds: Histogram,
    /// `foresight_replay_corrupt_records_total`: corrupt regions found on open and moved aside.
    pub corrupt: IntCounter,
    /// `foresight_replay_set_aside_total`: intact records moved out of the log because the
    /// learner can't use them.
    pub set_aside: IntCounter,
    /// `foresight_replay_full`: 1 while the log is at its byte bound (`replay_max_bytes`).
    pub full: IntGauge,
    /// `foresight_replay_max_bytes`: the byte bound.
    pub max_bytes: IntGauge,
}

impl ReplayMetrics {
    pub fn new(m: &ServiceMetrics) -> Self {
        ReplayMetrics {
            episodes: m.int_gauge("foresight_replay_episodes", "Episodes in the replay store"),
            bytes: m.int_gauge("foresight_replay_bytes", "Size of the replay log in bytes"),
            duplicates: m.counter(
                "foresight_replay_duplicates_total",
                "Episodes received again after being stored (acked again, not stored twice)",
            ),
            torn_tails: m.counter(
                "foresight_replay_torn_tail_total",
                "Torn tails (records cut by a crash) found and truncated on open",
            ),
            torn_bytes: m.counter(
                "foresight_replay_torn_tail_bytes_total",
                "Bytes truncated from torn tails on open",
            ),
            append_seconds: m.histogram(
                "foresight_replay_append_seconds",
                "Time to write and fsync one episode",
                latency_buckets(),
            ),
            corrupt: m.counter(
                "foresight_replay_corrupt_records_total",
                "Corrupt regions of the replay log found on open and moved to its quarantine directory",
            ),
            set_aside: m.counter(
                "foresight_replay_set_aside_total",
                "Intact stored episodes moved out of the replay log because the learner can't use them",
            ),
            full: m.int_gauge(
                "foresight_replay_full",
                "1 while the replay log is at its byte bound (new episodes refused, not acked)",
            ),
            max_bytes: m.int_gauge(
                "foresight_replay_max_bytes",
                "The replay log's byte bound (replay_max_bytes)",
            ),
        }
    }
}

/// What [`ReplayStore::open`] found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OpenReport {
    /// Intact records.
    pub records: usize,
    /// Bytes of torn tail cut off (0 when the log was clean).
    pub truncated_bytes: u64,
    /// Files in `<dir>/quarantine/` that the corrupt regions and torn tail found on this open
    /// were moved to.
    pub moved_aside: Vec<PathBuf>,
}

/// An exact prefix of the store, to save in a checkpoint and check on resume.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReplayPosition {
    /// Number of episodes in the prefix.
    pub len: u64,
    /// Chained sha256 of the ids: `d_0 = 0`, `d_i = sha256(d_{i-1} ++ id_i)`.
    pub digest: [u8; 32],
}

/// The result of an append.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Appended {
    /// Newly stored at this index, durably.
    Stored(usize),
    /// Already stored at this index; nothing written.
    Duplicate(usize),
}

impl Appended {
    pub fn index(self) -> usize {
        match self {
            Appended::Stored(i) | Appended::Duplicate(i) => i,
        }
    }
}

#[derive(Debug, Clone)]
struct Entry {
    id: String,
    payload_offset: u64,
    payload_len: u32,
}

/// The replay store. One writer per directory (an exclusive file lock enforces it).
pub struct ReplayStore {
    dir: PathBuf,
    file: File,
    end: u64,
    entries: Vec<Entry>,
    by_id: HashMap<String, usize>,
    digests: Vec<[u8; 32]>,
    metrics: Option<ReplayMetrics>,
    max_bytes: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("replay store {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "replay store {path} is not a foresight replay log (bad file header); point the learner \
         at another replay directory or move the file away"
    )]
    NotAReplayLog { path: String },
    #[error(
        "replay store {path} has format version {found}, this build reads {FORMAT_VERSION}; use \
         the foresight version that wrote it"
    )]
    Version { path: String, found: u32 },
    #[error("replay store {path}: another process holds it; run one learner per replay directory")]
    Locked { path: String },
    #[error("replay store {path}: record {index} does not decode: {detail}")]
    BadRecord {
        path: String,
        index: usize,
        detail: String,
    },
    #[error("replay index {index} is out of range; the store has {len} episodes")]
    OutOfRange { index: usize, len: usize },
    #[error("episode id is {len} bytes; at most {MAX_ID_LEN} are allowed")]
    IdTooLong { len: usize },
    #[error("episode `{id}` encodes to {len} bytes; at most {MAX_PAYLOAD_LEN} are allowed")]
    TooLarge { id: String, len: usize },
    #[error(
        "replay store {path} is at its byte bound: {bytes} bytes stored, episode `{id}` needs \
         {need} more, replay_max_bytes is {max}; not stored and not acked (the actor keeps it). \
         Raise replay_max_bytes (FORESIGHT_LEARNER__REPLAY_MAX_BYTES) or start a new run_dir"
    )]
    Full {
        path: String,
        id: String,
        bytes: u64,
        need: u64,
        max: u64,
    },
    #[error(
        "checkpoint replay position (len {want_len}) does not match this store ({have}); the \
         checkpoint belongs to another replay directory"
    )]
    PositionMismatch { want_len: u64, have: String },
}

/// One record as found by the scanner.
enum Scan {
    Record {
        id: String,
        payload_offset: u64,
        payload_len: u32,
        next: u64,
    },
    End,
    Bad(String),
}

fn crc(id: &[u8], payload: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(id);
    h.update(payload);
    h.finalize()
}

fn chain(prev: &[u8; 32], id: &str) -> [u8; 32] {
    let mut buf = Vec::with_capacity(32 + id.len());
    buf.extend_from_slice(prev);
    buf.extend_from_slice(id.as_bytes());
    sha256(&buf)
}

/// Reads the record at `offset` of `bytes_len`-long `file`.
fn scan_at(file: &File, offset: u64, file_len: u64) -> std::io::Result<Scan> {
    if offset == file_len {
        return Ok(Scan::End);
    }
    if file_len - offset < RECORD_HEADER_LEN {
        return Ok(Scan::Bad(format!(
            "record header cut short ({} of {RECORD_HEADER_LEN} bytes)",
            file_len - offset
        )));
    }
    let mut h = [0u8; RECORD_HEADER_LEN as usize];
    file.read_exact_at(&mut h, offset)?;
    let word = |i: usize| u32::from_le_bytes(h[i * 4..i * 4 + 4].try_into().expect("4 bytes"));
    let (magic, id_len, payload_len, want_crc) = (word(0), word(1), word(2), word(3));
    if magic != RECORD_MAGIC {
        return Ok(Scan::Bad("bad record magic".into()));
    }
    if id_len == 0 || id_len > MAX_ID_LEN || payload_len > MAX_PAYLOAD_LEN {
        return Ok(Scan::Bad(format!(
            "implausible lengths (id {id_len}, payload {payload_len})"
        )));
    }
    let body = id_len as u64 + payload_len as u64;
    if file_len - offset - RECORD_HEADER_LEN < body {
        return Ok(Scan::Bad(format!(
            "record body cut short ({} of {body} bytes)",
            file_len - offset - RECORD_HEADER_LEN
        )));
    }
    let mut buf = vec![0u8; body as usize];
    file.read_exact_at(&mut buf, offset + RECORD_HEADER_LEN)?;
    let (id, payload) = buf.split_at(id_len as usize);
    if crc(id, payload) != want_crc {
        return Ok(Scan::Bad("checksum mismatch".into()));
    }
    let Ok(id) = std::str::from_utf8(id) else {
        return Ok(Scan::Bad("id is not UTF-8".into()));
    };
    Ok(Scan::Record {
        id: id.to_string(),
        payload_offset: offset + RECORD_HEADER_LEN + id_len as u64,
        payload_len,
        next: offset + RECORD_HEADER_LEN + body,
    })
}

/// Where the first intact record after `offset` starts, if any.
fn next_intact_record(file: &File, offset: u64, file_len: u64) -> std::io::Result<Option<u64>> {
    let magic = RECORD_MAGIC.to_le_bytes();
    let mut data = Vec::new();
    let mut f = file.try_clone()?;
    f.seek(SeekFrom::Start(offset + 1))?;
    f.read_to_end(&mut data)?;
    let mut i = 0;
    while i + 4 <= data.len() {
        if data[i..i + 4] == magic {
            let at = offset + 1 + i as u64;
            if let Scan::Record { .. } = scan_at(file, at, file_len)? {
                return Ok(Some(at));
            }
        }
        i += 1;
    }
    Ok(None)
}

/// Copies `len` bytes at `offset` of `file` to `<dir>/quarantine/<name>`, durably.
fn move_aside(
    file: &File,
    dir: &Path,
    name: &str,
    offset: u64,
    len: u64,
) -> std::io::Result<PathBuf> {
    let qdir = dir.join(QUARANTINE_DIR);
    std::fs::create_dir_all(&qdir)?;
    let mut buf = vec![0u8; len as usize];
    file.read_exact_at(&mut buf, offset)?;
    let path = qdir.join(name);
    write_atomic(&path, &buf)?;
    Ok(path)
}

impl ReplayStore {
    /// Opens (or creates) the store in `dir`, recovering a torn tail.
    pub fn open(
        dir: &Path,
        metrics: Option<ReplayMetrics>,
    ) -> Result<(Self, OpenReport), ReplayError> {
        let path = dir.join(LOG_FILE);
        let p = path.display().to_string();
        let io = |source| ReplayError::Io {
            path: p.clone(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        let existed = path.exists();
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(ReplayError::Locked { path: p });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
        }
        if !existed {
            sync_dir(dir).map_err(io)?;
        }
        let mut file_len = file.metadata().map_err(io)?.len();
        let mut header = Vec::with_capacity(FILE_HEADER_LEN as usize);
        header.extend_from_slice(FILE_MAGIC);
        header.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        if file_len < FILE_HEADER_LEN {
            // New, or a crash while the header was written: only a prefix of our header (or
            // nothing) may be there.
            let mut have = vec![0u8; file_len as usize];
            file.read_exact_at(&mut have, 0).map_err(io)?;
            if !header.starts_with(&have) {
                return Err(ReplayError::NotAReplayLog { path: p });
            }
            file.set_len(0).map_err(io)?;
            file.write_all_at(&header, 0).map_err(io)?;
            file.sync_all().map_err(io)?;
            file_len = FILE_HEADER_LEN;
        } else {
            let mut have = [0u8; FILE_HEADER_LEN as usize];
            file.read_exact_at(&mut have, 0).map_err(io)?;
            if &have[..8] != FILE_MAGIC {
                return Err(ReplayError::NotAReplayLog { path: p });
            }
            let found = u32::from_le_bytes(have[8..12].try_into().expect("4 bytes"));
            if found != FORMAT_VERSION {
                return Err(ReplayError::Version { path: p, found });
            }
        }

        let mut entries = Vec::new();
        let mut by_id = HashMap::new();
        let mut digests = Vec::new();
        let mut offset = FILE_HEADER_LEN;
        let mut truncated_bytes = 0;
        let mut moved_aside = Vec::new();
        // Corrupt regions followed by intact records: (offset, length, problem).
        let mut corrupt: Vec<(u64, u64, String)> = Vec::new();
        loop {
            match scan_at(&file, offset, file_len).map_err(io)? {
                Scan::End => break,
                Scan::Record {
                    id,
                    payload_offset,
                    payload_len,
                    next,
                } => {
                    let prev = digests.last().copied().unwrap_or([0u8; 32]);
                    digests.push(chain(&prev, &id));
                    by_id.entry(id.clone()).or_insert(entries.len());
                    entries.push(Entry {
                        id,
                        payload_offset,
                        payload_len,
                    });
                    offset = next;
                }
                Scan::Bad(problem) => {
                    if let Some(next) = next_intact_record(&file, offset, file_len).map_err(io)? {
                        corrupt.push((offset, next - offset, problem));
                        offset = next;
                        continue;
                    }
                    truncated_bytes = file_len - offset;
                    // A torn tail is a record whose append never returned (so never acked):
                    // it is cut off even when the copy can't be written (a full disk).
                    let name = format!("{LOG_FILE}.at-{offset}.torn");
                    let kept = match move_aside(&file, dir, &name, offset, truncated_bytes) {
                        Ok(aside) => {
                            let shown = aside.display().to_string();
                            moved_aside.push(aside);
                            format!("moved to {shown}")
                        }
                        Err(e) => format!("not copied aside ({e})"),
                    };
                    tracing::warn!(
                        "replay store {p}: torn tail at byte {offset} ({problem}); {truncated_bytes} \
                         bytes {kept} and cut off, {} intact episodes kept",
                        entries.len()
                    );
                    file.set_len(offset).map_err(io)?;
                    file.sync_all().map_err(io)?;
                    if let Some(m) = &metrics {
                        m.torn_tails.inc();
                        m.torn_bytes.inc_by(truncated_bytes);
                    }
                    break;
                }
            }
        }
        // Corrupt regions: copied aside, then the log is rewritten without them. When a copy
        // or the rewrite fails (a full disk), the log stays as it is and the regions are
        // skipped in memory; the next open tries again.
        let mut all_copied = true;
        for (at, len, problem) in &corrupt {
            if let Some(m) = &metrics {
                m.corrupt.inc();
            }
            match move_aside(&file, dir, &format!("{LOG_FILE}.at-{at}.bad"), *at, *len) {
                Ok(aside) => {
                    tracing::error!(
                        "replay store {p}: corrupt record at byte {at} ({problem}), {len} bytes \
                         up to the next intact record; moved to {} and left out of the log, {} \
                         intact episodes kept",
                        aside.display(),
                        entries.len()
                    );
                    moved_aside.push(aside);
                }
                Err(e) => {
                    all_copied = false;
                    tracing::error!(
                        "replay store {p}: corrupt record at byte {at} ({problem}), {len} bytes; \
                         cannot copy it aside ({e}), so it stays in the log and is skipped"
                    );
                }
            }
        }
        file.seek(SeekFrom::Start(offset)).map_err(io)?;
        let mut store = ReplayStore {
            dir: dir.to_path_buf(),
            file,
            end: offset,
            entries,
            by_id,
            digests,
            metrics,
            max_bytes: u64::MAX,
        };
        if !corrupt.is_empty()
            && all_copied
            && let Err(e) = store.rewrite(&[])
        {
            tracing::error!(
                "replay store {p}: cannot rewrite the log without its corrupt records ({e}); \
                 they stay in it and are skipped"
            );
        }
        store.update_gauges();
        let report = OpenReport {
            records: store.entries.len(),
            truncated_bytes,
            moved_aside,
        };
        Ok((store, report))
    }

    /// Sets the byte bound of the log: appends that would pass it are refused.
    pub fn set_max_bytes(&mut self, max_bytes: u64) {
        self.max_bytes = max_bytes;
        self.update_gauges();
    }

    /// True when the log is at its byte bound (no further record fits).
    pub fn is_full(&self) -> bool {
        self.end.saturating_add(RECORD_HEADER_LEN + 1) > self.max_bytes
    }

    /// Bytes of the log.
    pub fn bytes(&self) -> u64 {
        self.end
    }

    /// Moves the records at `indices` out of the log: each is copied to
    /// `<dir>/quarantine/replay.log.<id digest>.<reason>` (fsynced), then the log is rewritten
    /// without them. Later records move down; returns the files written.
    pub fn set_aside(
        &mut self,
        indices: &[usize],
        reason: &str,
    ) -> Result<Vec<PathBuf>, ReplayError> {
        let p = self.path();
        let io = |source| ReplayError::Io {
            path: p.clone(),
            source,
        };
        let mut files = Vec::new();
        for &i in indices {
            let e = self.entries.get(i).ok_or(ReplayError::OutOfRange {
                index: i,
                len: self.entries.len(),
            })?;
            let start = e.payload_offset - RECORD_HEADER_LEN - e.id.len() as u64;
            let len = RECORD_HEADER_LEN + e.id.len() as u64 + e.payload_len as u64;
            let name = format!(
                "{LOG_FILE}.{}.{reason}",
                foresight_common::protocol::hex(&sha256(e.id.as_bytes()))
            );
            files.push(move_aside(&self.file, &self.dir, &name, start, len).map_err(io)?);
        }
        self.rewrite(indices)?;
        if let Some(m) = &self.metrics {
            m.set_aside.inc_by(indices.len() as u64);
        }
        self.update_gauges();
        Ok(files)
    }

    /// Rewrites the log with every record but those at `drop`: a new file beside it, locked,
    /// written and fsynced, renamed over the log, the directory fsynced. A crash leaves the old
    /// log or the new one.
    fn rewrite(&mut self, drop: &[usize]) -> Result<(), ReplayError> {
        let tmp_path = self.dir.join(format!("{LOG_FILE}.rewrite"));
        let result = self.rewrite_into(&tmp_path, drop);
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp_path);
        }
        result
    }

    fn rewrite_into(&mut self, tmp_path: &Path, drop: &[usize]) -> Result<(), ReplayError> {
        let p = self.path();
        let io = |source| ReplayError::Io {
            path: p.clone(),
            source,
        };
        let tmp = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(tmp_path)
            .map_err(io)?;
        tmp.try_lock().map_err(|e| match e {
            std::fs::TryLockError::WouldBlock => ReplayError::Locked { path: p.clone() },
            std::fs::TryLockError::Error(e) => io(e),
        })?;
        let mut header = Vec::with_capacity(FILE_HEADER_LEN as usize);
        header.extend_from_slice(FILE_MAGIC);
        header.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        tmp.write_all_at(&header, 0).map_err(io)?;
        let mut end = FILE_HEADER_LEN;
        let mut entries = Vec::with_capacity(self.entries.len());
        let mut by_id = HashMap::new();
        let mut digests = Vec::with_capacity(self.entries.len());
        for (i, e) in self.entries.iter().enumerate() {
            if drop.contains(&i) {
                continue;
            }
            let start = e.payload_offset - RECORD_HEADER_LEN - e.id.len() as u64;
            let len = RECORD_HEADER_LEN + e.id.len() as u64 + e.payload_len as u64;
            let mut buf = vec![0u8; len as usize];
            self.file.read_exact_at(&mut buf, start).map_err(io)?;
            tmp.write_all_at(&buf, end).map_err(io)?;
            let prev = digests.last().copied().unwrap_or([0u8; 32]);
            digests.push(chain(&prev, &e.id));
            by_id.entry(e.id.clone()).or_insert(entries.len());
            entries.push(Entry {
                id: e.id.clone(),
                payload_offset: end + RECORD_HEADER_LEN + e.id.len() as u64,
                payload_len: e.payload_len,
            });
            end += len;
        }
        tmp.sync_all().map_err(io)?;
        std::fs::rename(tmp_path, self.dir.join(LOG_FILE)).map_err(io)?;
        sync_dir(&self.dir).map_err(io)?;
        self.file = tmp;
        self.end = end;
        self.entries = entries;
        self.by_id = by_id;
        self.digests = digests;
        Ok(())
    }

    fn path(&self) -> String {
        self.dir.join(LOG_FILE).display().to_string()
    }

    fn update_gauges(&self) {
        if let Some(m) = &self.metrics {
            m.episodes.set(self.entries.len() as i64);
            m.bytes.set(self.end as i64);
            m.full.set(self.is_full() as i64);
            m.max_bytes.set(self.max_bytes.min(i64::MAX as u64) as i64);
        }
    }

    /// Number of episodes stored.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Whether `episode_id` is stored, and at which index.
    pub fn index_of(&self, episode_id: &str) -> Option<usize> {
        self.by_id.get(episode_id).copied()
    }

    /// The id of the episode at `index`.
    pub fn id_at(&self, index: usize) -> Option<&str> {
        self.entries.get(index).map(|e| e.id.as_str())
    }

    /// Stores `msg` durably (written and fsynced when this returns), unless its episode id is
    /// already stored. On a write error the log is cut back to its previous end, so a failed
    /// append leaves no partial record behind; the caller must not ack.
    pub fn append(&mut self, msg: &LabeledEpisode) -> Result<Appended, ReplayError> {
        let id = &msg.episode.id;
        if let Some(&i) = self.by_id.get(id) {
            if let Some(m) = &self.metrics {
                m.duplicates.inc();
            }
            return Ok(Appended::Duplicate(i));
        }
        if id.is_empty() || id.len() > MAX_ID_LEN as usize {
            return Err(ReplayError::IdTooLong { len: id.len() });
        }
        let started = Instant::now();
        let payload = msg.encode();
        if payload.len() > MAX_PAYLOAD_LEN as usize {
            return Err(ReplayError::TooLarge {
                id: id.clone(),
                len: payload.len(),
            });
        }
        let mut rec = Vec::with_capacity(RECORD_HEADER_LEN as usize + id.len() + payload.len());
        rec.extend_from_slice(&RECORD_MAGIC.to_le_bytes());
        rec.extend_from_slice(&(id.len() as u32).to_le_bytes());
        rec.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        rec.extend_from_slice(&crc(id.as_bytes(), &payload).to_le_bytes());
        rec.extend_from_slice(id.as_bytes());
        rec.extend_from_slice(&payload);
        if self.end.saturating_add(rec.len() as u64) > self.max_bytes {
            if let Some(m) = &self.metrics {
                m.full.set(1);
            }
            return Err(ReplayError::Full {
                path: self.path(),
                id: id.clone(),
                bytes: self.end,
                need: rec.len() as u64,
                max: self.max_bytes,
            });
        }
        let result = self
            .file
            .write_all_at(&rec, self.end)
            .and_then(|()| self.file.sync_data());
        if let Err(source) = result {
            // Best effort: remove whatever part of the record reached the file. If this fails
            // too, the next open finds a torn tail and cuts it.
            let _ = self.file.set_len(self.end);
            let _ = self.file.sync_all();
            return Err(ReplayError::Io {
                path: self.path(),
                source,
            });
        }
        let index = self.entries.len();
        let prev = self.digests.last().copied().unwrap_or([0u8; 32]);
        self.digests.push(chain(&prev, id));
        self.entries.push(Entry {
            id: id.clone(),
            payload_offset: self.end + RECORD_HEADER_LEN + id.len() as u64,
            payload_len: payload.len() as u32,
        });
        self.by_id.insert(id.clone(), index);
        self.end += rec.len() as u64;
        if let Some(m) = &self.metrics {
            m.append_seconds.observe(started.elapsed().as_secs_f64());
        }
        self.update_gauges();
        Ok(Appended::Stored(index))
    }

    /// The labeled episode at `index`, read from disk.
    pub fn get(&self, index: usize) -> Result<LabeledEpisode, ReplayError> {
        let e = self.entries.get(index).ok_or(ReplayError::OutOfRange {
            index,
            len: self.entries.len(),
        })?;
        let mut buf = vec![0u8; e.payload_len as usize];
        self.file
            .read_exact_at(&mut buf, e.payload_offset)
            .map_err(|source| ReplayError::Io {
                path: self.path(),
                source,
            })?;
        LabeledEpisode::decode_stored(&self.path(), &buf).map_err(|err| ReplayError::BadRecord {
            path: self.path(),
            index,
            detail: err.to_string(),
        })
    }

    /// The episodes at `indices`, in that order (for a training batch).
    pub fn get_many(&self, indices: &[usize]) -> Result<Vec<LabeledEpisode>, ReplayError> {
        indices.iter().map(|&i| self.get(i)).collect()
    }

    /// The position of the whole store now.
    pub fn position(&self) -> ReplayPosition {
        self.position_at(self.entries.len())
            .expect("the full length is always a valid position")
    }

    /// The position of the first `len` episodes; `None` when `len > self.len()`.
    pub fn position_at(&self, len: usize) -> Option<ReplayPosition> {
        if len > self.entries.len() {
            return None;
        }
        let digest = if len == 0 {
            [0u8; 32]
        } else {
            self.digests[len - 1]
        };
        Some(ReplayPosition {
            len: len as u64,
            digest,
        })
    }

    /// Checks that this store starts with exactly the prefix `pos` (saved in a checkpoint):
    /// resuming may then sample from indices `0..pos.len` and get the same episodes.
    pub fn verify_position(&self, pos: &ReplayPosition) -> Result<(), ReplayError> {
        match self.position_at(pos.len as usize) {
            Some(p) if p == *pos => Ok(()),
            Some(_) => Err(ReplayError::PositionMismatch {
                want_len: pos.len,
                have: "different episodes in that prefix".into(),
            }),
            None => Err(ReplayError::PositionMismatch {
                want_len: pos.len,
                have: format!("only {} episodes", self.entries.len()),
            }),
        }
    }
}

/// Helpers for tests of this crate and of the services built on it.
#[doc(hidden)]
pub mod tests_support {
    use foresight_common::episode::{
        EPISODE_SCHEMA_VERSION, Episode, EpisodeSource, EpisodeStep, StageEvent, StageEventKind,
        StageLabels,
    };
    use foresight_common::protocol::{LabeledEpisode, SignedMessage};
    use foresight_common::signing::{Sig, Signer};

    /// The labeler key [`labeled`] episodes are signed with.
    pub fn labeler_key() -> Signer {
        Signer::from_seed([42; 32])
    }

    /// A successful one-stage labeled episode of `steps` steps from actor `a0`, signed with
    /// [`labeler_key`].
    pub fn labeled(id: &str, steps: usize) -> LabeledEpisode {
        unsigned(id, steps).signed(&labeler_key())
    }

    fn unsigned(id: &str, steps: usize) -> LabeledEpisode {
        LabeledEpisode {
            actor_id: "a0".into(),
            episode: Episode {
                schema_version: EPISODE_SCHEMA_VERSION,
                id: id.into(),
                task: "cube_stack".into(),
                instruction: "stack".into(),
                seed: 3,
                source: EpisodeSource::Expert,
                control_hz: 10.0,
                num_stages: 1,
                steps: (0..steps)
                    .map(|i| EpisodeStep {
                        obs: vec![i as f32; 8],
                        action: vec![0.5; 3],
                        privileged: vec![],
                    })
                    .collect(),
                stage_events: vec![StageEvent {
                    step: 0,
                    stage: 0,
                    kind: StageEventKind::Completed,
                }],
                decisions: vec![],
                labels: Some(StageLabels {
                    stage_of_step: vec![0; steps],
                    y: vec![1.0; steps],
                    source: "sim_events".into(),
                }),
            },
            finished_unix_ms: 1,
            signature: Sig::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::tests_support::labeled;
    use super::*;

    #[test]
    fn append_get_dedup_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let m = ReplayMetrics::new(&ServiceMetrics::new("learner"));
        let (mut s, r) = ReplayStore::open(dir.path(), Some(m.clone())).unwrap();
        assert_eq!(
            r,
            OpenReport {
                records: 0,
                truncated_bytes: 0,
                moved_aside: vec![],
            }
        );
        assert_eq!(s.append(&labeled("a", 5)).unwrap(), Appended::Stored(0));
        assert_eq!(s.append(&labeled("b", 7)).unwrap(), Appended::Stored(1));
        assert_eq!(s.append(&labeled("a", 5)).unwrap(), Appended::Duplicate(0));
        assert_eq!(m.duplicates.get(), 1);
        assert_eq!(m.episodes.get(), 2);
        assert_eq!(s.get(1).unwrap(), labeled("b", 7));
        assert!(matches!(s.get(2), Err(ReplayError::OutOfRange { .. })));
        let pos = s.position();
        let pos1 = s.position_at(1).unwrap();
        drop(s);

        let (s, r) = ReplayStore::open(dir.path(), None).unwrap();
        assert_eq!(r.records, 2);
        assert_eq!(s.get(0).unwrap(), labeled("a", 5));
        assert_eq!(s.index_of("b"), Some(1));
        s.verify_position(&pos).unwrap();
        s.verify_position(&pos1).unwrap();
        let mut wrong = pos;
        wrong.digest[0] ^= 1;
        assert!(s.verify_position(&wrong).is_err());
        assert!(
            s.verify_position(&ReplayPosition {
                len: 3,
                digest: [0; 32]
            })
            .is_err()
        );
    }

    #[test]
    fn second_writer_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (_s, _) = ReplayStore::open(dir.path(), None).unwrap();
        let Err(e) = ReplayStore::open(dir.path(), None) else {
            panic!("second open must fail")
        };
        assert!(matches!(e, ReplayError::Locked { .. }), "{e}");
    }

    #[test]
    fn foreign_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(LOG_FILE),
            b"hello, this is not a replay log",
        )
        .unwrap();
        let Err(e) = ReplayStore::open(dir.path(), None) else {
            panic!()
        };
        assert!(matches!(e, ReplayError::NotAReplayLog { .. }), "{e}");
        std::fs::write(dir.path().join(LOG_FILE), b"FSR").unwrap();
        // A torn file header (crash at creation) is repaired.
        let (s, _) = ReplayStore::open(dir.path(), None).unwrap();
        assert!(s.is_empty());
    }

    /// Truncating the log at every kind of offset keeps exactly the records that are whole
    /// before it, and the store accepts new appends and reopens cleanly afterwards.
    #[test]
    fn truncation_at_random_offsets_recovers_the_intact_prefix() {
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("src");
        let mut ends = vec![FILE_HEADER_LEN];
        {
            let (mut s, _) = ReplayStore::open(&src, None).unwrap();
            for i in 0..12 {
                s.append(&labeled(&format!("ep-{i}"), 3 + i)).unwrap();
                ends.push(s.end);
            }
        }
        let full = std::fs::read(src.join(LOG_FILE)).unwrap();
        // Deterministic pseudo-random offsets plus every record boundary and its neighbours.
        let mut offsets: Vec<u64> = (0..60u64)
            .map(|k| (k.wrapping_mul(2654435761) % full.len() as u64) + 1)
            .collect();
        for &e in &ends {
            offsets.extend([e.saturating_sub(1), e, e + 1]);
        }
        for (n, cut) in offsets.into_iter().enumerate() {
            let cut = cut.min(full.len() as u64);
            if cut < FILE_HEADER_LEN {
                continue;
            }
            let d = dir.path().join(format!("cut-{n}"));
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join(LOG_FILE), &full[..cut as usize]).unwrap();
            let whole = ends.iter().filter(|&&e| e <= cut).count() - 1;
            let m = ReplayMetrics::new(&ServiceMetrics::new("learner"));
            let (mut s, r) = ReplayStore::open(&d, Some(m.clone())).unwrap();
            assert_eq!(r.records, whole, "cut at {cut}");
            let torn = !ends.contains(&cut);
            assert_eq!(r.truncated_bytes > 0, torn, "cut at {cut}");
            assert_eq!(m.torn_tails.get(), torn as u64);
            if torn {
                // The cut-off bytes are kept aside, not deleted.
                assert_eq!(r.moved_aside.len(), 1);
                assert_eq!(
                    std::fs::read(&r.moved_aside[0]).unwrap(),
                    full[ends.iter().filter(|&&e| e <= cut).max().copied().unwrap() as usize
                        ..cut as usize]
                );
            }
            for i in 0..whole {
                assert_eq!(s.get(i).unwrap(), labeled(&format!("ep-{i}"), 3 + i));
            }
            // The next record after the intact prefix is stored once.
            assert_eq!(
                s.append(&labeled(&format!("ep-{whole}"), 3 + whole))
                    .unwrap(),
                Appended::Stored(whole)
            );
            drop(s);
            let (s, r) = ReplayStore::open(&d, None).unwrap();
            assert_eq!(
                r,
                OpenReport {
                    records: whole + 1,
                    truncated_bytes: 0,
                    moved_aside: vec![],
                }
            );
            assert_eq!(s.get(whole).unwrap().episode.id, format!("ep-{whole}"));
        }
    }

    #[test]
    fn corruption_in_the_middle_is_moved_aside_and_the_rest_kept() {
        let dir = tempfile::tempdir().unwrap();
        let (mut s, _) = ReplayStore::open(dir.path(), None).unwrap();
        for i in 0..4 {
            s.append(&labeled(&format!("e{i}"), 4)).unwrap();
        }
        let second = s.entries[1].payload_offset;
        let record_start = second - RECORD_HEADER_LEN - 2;
        let third = s.entries[2].payload_offset - RECORD_HEADER_LEN - 2;
        drop(s);
        let path = dir.path().join(LOG_FILE);
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[second as usize + 5] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap();
        let m = ReplayMetrics::new(&ServiceMetrics::new("learner"));
        let (mut s, r) = ReplayStore::open(dir.path(), Some(m.clone())).unwrap();
        assert_eq!(r.records, 3);
        assert_eq!(m.corrupt.get(), 1);
        assert_eq!(r.moved_aside.len(), 1);
        assert_eq!(
            std::fs::read(&r.moved_aside[0]).unwrap(),
            &bytes[record_start as usize..third as usize],
            "the corrupt record's bytes are kept aside"
        );
        let ids: Vec<&str> = (0..3).map(|i| s.id_at(i).unwrap()).collect();
        assert_eq!(ids, ["e0", "e2", "e3"]);
        assert_eq!(s.get(2).unwrap(), labeled("e3", 4));
        s.append(&labeled("e4", 4)).unwrap();
        drop(s);
        let (s, r) = ReplayStore::open(dir.path(), Some(m.clone())).unwrap();
        assert_eq!((r.records, r.moved_aside.len()), (4, 0), "clean after");
        assert_eq!(m.corrupt.get(), 1);
        assert_eq!(s.get(3).unwrap(), labeled("e4", 4));
    }

    #[test]
    fn set_aside_moves_records_out_and_the_byte_bound_refuses() {
        let dir = tempfile::tempdir().unwrap();
        let m = ReplayMetrics::new(&ServiceMetrics::new("learner"));
        let (mut s, _) = ReplayStore::open(dir.path(), Some(m.clone())).unwrap();
        for i in 0..3 {
            s.append(&labeled(&format!("e{i}"), 4)).unwrap();
        }
        let files = s.set_aside(&[1], "unusable").unwrap();
        assert_eq!(files.len(), 1);
        assert!(files[0].exists());
        assert_eq!(
            (s.len(), s.index_of("e2"), s.index_of("e1")),
            (2, Some(1), None)
        );
        assert_eq!(m.set_aside.get(), 1);
        let one = s.bytes() / 2;
        s.set_max_bytes(s.bytes() + one);
        let Err(e) = s.append(&labeled("big", 40)) else {
            panic!("past the bound")
        };
        assert!(matches!(e, ReplayError::Full { .. }), "{e}");
        assert!(e.to_string().contains("replay_max_bytes"), "{e}");
        assert_eq!(m.full.get(), 1);
        assert_eq!(s.len(), 2, "nothing evicted");
        s.set_max_bytes(u64::MAX);
        assert_eq!(m.full.get(), 0);
        s.append(&labeled("big", 40)).unwrap();
        drop(s);
        let (s, _) = ReplayStore::open(dir.path(), None).unwrap();
        let ids: Vec<&str> = (0..3).map(|i| s.id_at(i).unwrap()).collect();
        assert_eq!(ids, ["e0", "e2", "big"]);
    }
}
