//! Quarantine: payloads refused for their content (an episode out of bounds, a duplicate id
//! with other content) are kept on disk for inspection instead of being stored, acked or
//! silently dropped.
//!
//! Each payload is `<dir>/<sha256 of the payload>.bin`, with `<same>.txt` saying when, on which
//! key, why and what was wrong. The directory is capped in bytes (a sender that floods bad
//! episodes can't fill the disk): over the cap, payloads are counted in
//! `foresight_quarantine_full_total` and not written. Every quarantined payload is counted in
//! `foresight_quarantined_total{reason}`.

use crate::durable::write_atomic;
use crate::metrics::ServiceMetrics;
use crate::protocol::{hex, sha256, unix_ms};
use prometheus::{IntCounter, IntCounterVec, IntGauge};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The default byte cap of a quarantine directory.
pub const DEFAULT_QUARANTINE_BYTES: u64 = 256 << 20;

/// A quarantine directory.
pub struct Quarantine {
    dir: PathBuf,
    max_bytes: u64,
    used: Mutex<u64>,
    /// `foresight_quarantined_total{reason}`.
    pub quarantined: IntCounterVec,
    /// `foresight_quarantine_full_total`: payloads not written because the cap was reached.
    pub full: IntCounter,
    /// `foresight_quarantine_bytes`.
    pub bytes: IntGauge,
}

impl Quarantine {
    /// Opens (creates) `dir` with a cap of `max_bytes`; metrics go to `metrics`.
    pub fn open(dir: &Path, max_bytes: u64, metrics: &ServiceMetrics) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| {
            anyhow::anyhow!(
                "cannot create the quarantine directory {} ({e}); set quarantine_dir to a \
                 writable path",
                dir.display()
            )
        })?;
        crate::durable::remove_temp_files(dir)?;
        let mut used = 0;
        for e in std::fs::read_dir(dir)? {
            if let Ok(m) = e?.metadata() {
                used += m.len();
            }
        }
        let q = Quarantine {
            dir: dir.to_path_buf(),
            max_bytes,
            used: Mutex::new(used),
            quarantined: metrics.counter_vec(
                "foresight_quarantined_total",
                "Payloads kept aside in the quarantine directory instead of being stored, by reason",
                &["reason"],
            ),
            full: metrics.counter(
                "foresight_quarantine_full_total",
                "Payloads to quarantine that were not written because the directory was at its cap",
            ),
            bytes: metrics.int_gauge(
                "foresight_quarantine_bytes",
                "Bytes in the quarantine directory",
            ),
        };
        q.bytes.set(used as i64);
        Ok(q)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Counts `payload` under `reason` and writes it (with a note naming `key` and `detail`)
    /// unless the cap is reached or it is already there. Returns the payload's file when it
    /// is on disk.
    pub fn put(&self, key: &str, reason: &str, detail: &str, payload: &[u8]) -> Option<PathBuf> {
        let kept = self.write(key, reason, detail, payload);
        // counted after the write, so a scrape that shows it finds the file on disk
        self.quarantined.with_label_values(&[reason]).inc();
        kept
    }

    fn write(&self, key: &str, reason: &str, detail: &str, payload: &[u8]) -> Option<PathBuf> {
        let name = hex(&sha256(payload));
        let bin = self.dir.join(format!("{name}.bin"));
        if bin.exists() {
            return Some(bin);
        }
        let note = format!(
            "unix_ms: {}\nkey: {key}\nreason: {reason}\ndetail: {}\n",
            unix_ms(),
            detail.chars().take(4096).collect::<String>()
        );
        let size = payload.len() as u64 + note.len() as u64;
        let mut used = self.used.lock().unwrap_or_else(|e| e.into_inner());
        if *used + size > self.max_bytes {
            self.full.inc();
            return None;
        }
        let txt = self.dir.join(format!("{name}.txt"));
        if let Err(e) =
            write_atomic(&txt, note.as_bytes()).and_then(|_| write_atomic(&bin, payload))
        {
            tracing::error!("cannot quarantine a payload in {}: {e}", self.dir.display());
            return None;
        }
        *used += size;
        self.bytes.set(*used as i64);
        Some(bin)
    }

    /// Payloads in quarantine now.
    pub fn count(&self) -> usize {
        std::fs::read_dir(&self.dir)
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .filter(|e| e.path().extension().is_some_and(|x| x == "bin"))
                    .count()
            })
            .unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_counts_dedups_and_caps() {
        let dir = tempfile::tempdir().unwrap();
        let m = ServiceMetrics::new("learner");
        let q = Quarantine::open(dir.path(), 400, &m).unwrap();
        let f = q.put(
            "ns/episodes/labeled/a",
            "non_finite",
            "obs[0] is NaN",
            b"payload-1",
        );
        let f = f.expect("written");
        assert_eq!(std::fs::read(&f).unwrap(), b"payload-1");
        let note = std::fs::read_to_string(f.with_extension("txt")).unwrap();
        assert!(
            note.contains("non_finite") && note.contains("obs[0] is NaN"),
            "{note}"
        );
        assert_eq!(q.put("k", "non_finite", "again", b"payload-1"), Some(f));
        assert_eq!(q.count(), 1);
        assert_eq!(q.quarantined.with_label_values(&["non_finite"]).get(), 2);
        // Over the cap: counted, not written.
        assert!(q.put("k", "too_large", "big", &[7u8; 500]).is_none());
        assert_eq!(q.full.get(), 1);
        assert_eq!(q.count(), 1);
        drop(q);
        let q = Quarantine::open(dir.path(), 400, &ServiceMetrics::new("learner")).unwrap();
        assert!(q.bytes.get() > 9, "reopened with its usage");
    }
}
