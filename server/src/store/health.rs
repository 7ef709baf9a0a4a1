//! Whether the store can commit, and how much disk space its file system has left.
//!
//! Every write transaction reports its outcome here: a failure marks its writer failing (with
//! the reason) until that writer's next transaction commits. `/readyz` answers 503
//! while the store is failing or the free space is below the reserve, and uploads are refused
//! below the reserve before they reach the database.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Who writes: each kind is failing from its failed transaction until its next committed one.
/// The request path (upload commits, map creation, the probe standing in for them while no
/// uploads come) and the checkpoints are told apart: a small probe that commits says nothing
/// about a checkpoint's larger transactions, which the checkpoint loop retries itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Writer {
    /// Upload group commits, map creation and the probe.
    Requests,
    /// Checkpoints (tiles, watermarks, compaction).
    Checkpoint,
    /// Cluster lease rounds.
    Cluster,
}

impl Writer {
    fn as_str(self) -> &'static str {
        match self {
            Self::Requests => "commit",
            Self::Checkpoint => "checkpoint",
            Self::Cluster => "cluster",
        }
    }
}

/// Commit health of the store.
#[derive(Debug, Default)]
pub struct StoreHealth {
    failing: Mutex<BTreeMap<Writer, String>>,
    failures: AtomicU64,
}

impl StoreHealth {
    /// Records a failed write transaction of `writer`.
    pub fn failed(&self, writer: Writer, reason: &str) {
        self.failures.fetch_add(1, Ordering::Relaxed);
        let mut f = self.failing.lock().unwrap_or_else(|e| e.into_inner());
        if !f.contains_key(&writer) {
            tracing::error!(writer = writer.as_str(), reason, "the store cannot commit");
        }
        f.insert(writer, reason.to_owned());
    }

    /// Records a committed write transaction of `writer`.
    pub fn committed(&self, writer: Writer) {
        let mut f = self.failing.lock().unwrap_or_else(|e| e.into_inner());
        if f.remove(&writer).is_some() {
            tracing::info!(writer = writer.as_str(), "the store commits again");
        }
    }

    /// The failures of the writers whose last transaction failed (`writer: reason; ...`), or
    /// None when every writer's last transaction committed.
    pub fn failure(&self) -> Option<String> {
        let f = self.failing.lock().unwrap_or_else(|e| e.into_inner());
        (!f.is_empty()).then(|| {
            f.iter()
                .map(|(w, r)| format!("{}: {r}", w.as_str()))
                .collect::<Vec<_>>()
                .join("; ")
        })
    }

    /// Whether `writer`'s last transaction failed.
    pub fn is_failing(&self, writer: Writer) -> bool {
        self.failing
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains_key(&writer)
    }

    /// Write transactions that failed since start.
    pub fn failures(&self) -> u64 {
        self.failures.load(Ordering::Relaxed)
    }
}

/// The reserve when none is given: 64 MiB, or 5 % of the file system when that is less (a small
/// volume still takes uploads up to near its end, a large one keeps 64 MiB).
pub const DEFAULT_RESERVE_BYTES: u64 = 64 << 20;

/// Free space of the file system holding the database, against a reserve.
#[derive(Debug)]
pub struct DiskSpace {
    /// The database file's directory (None for an in-memory database).
    dir: Option<PathBuf>,
    /// Uploads are refused while fewer bytes than this are free; None: the default rule.
    reserve: Option<u64>,
}

impl DiskSpace {
    /// Watches the directory of the SQLite file at `path` (None: nothing to watch) against
    /// `reserve` bytes (None: [`DEFAULT_RESERVE_BYTES`] or 5 % of the file system, the less).
    pub fn new(path: Option<PathBuf>, reserve: Option<u64>) -> Self {
        let dir = path.map(|p| match p.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        });
        Self { dir, reserve }
    }

    fn statvfs(&self) -> Option<rustix::fs::StatVfs> {
        rustix::fs::statvfs(self.dir.as_ref()?).ok()
    }

    /// The reserve for a file system of `total` bytes.
    fn reserve_of(&self, total: u64) -> u64 {
        self.reserve
            .unwrap_or_else(|| DEFAULT_RESERVE_BYTES.min(total / 20))
    }

    /// Bytes available to the server on the database's file system (None when there is no file
    /// or it cannot be asked).
    pub fn free_bytes(&self) -> Option<u64> {
        let st = self.statvfs()?;
        Some(st.f_bavail.saturating_mul(st.f_frsize))
    }

    /// The reserve in force, bytes.
    pub fn reserve_bytes(&self) -> u64 {
        let total = self
            .statvfs()
            .map_or(u64::MAX, |st| st.f_blocks.saturating_mul(st.f_frsize));
        self.reserve_of(total)
    }

    /// `Err(message)` when the free space is below the reserve (one `statvfs` for both).
    pub fn check_reserve(&self) -> Result<(), String> {
        let Some(st) = self.statvfs() else {
            return Ok(());
        };
        let free = st.f_bavail.saturating_mul(st.f_frsize);
        let reserve = self.reserve_of(st.f_blocks.saturating_mul(st.f_frsize));
        if free < reserve {
            return Err(format!(
                "the database's disk has {:.2} MiB free, below the reserve of {:.2} MiB \
                 (--disk-reserve-mb)",
                free as f64 / MIB,
                reserve as f64 / MIB
            ));
        }
        Ok(())
    }
}

const MIB: f64 = 1024.0 * 1024.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failure_lasts_until_the_same_writer_commits() {
        let h = StoreHealth::default();
        assert_eq!(h.failure(), None);
        h.failed(Writer::Requests, "database or disk is full");
        h.failed(Writer::Checkpoint, "disk I/O error");
        assert_eq!(
            h.failure().as_deref(),
            Some("commit: database or disk is full; checkpoint: disk I/O error")
        );
        assert_eq!(h.failures(), 2);
        h.committed(Writer::Requests);
        assert_eq!(h.failure().as_deref(), Some("checkpoint: disk I/O error"));
        h.committed(Writer::Checkpoint);
        assert_eq!(h.failure(), None);
    }

    #[test]
    fn the_reserve_compares_with_the_free_space() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("x.db");
        let none = DiskSpace::new(Some(db.clone()), Some(0));
        assert!(none.free_bytes().is_some_and(|b| b > 0));
        assert!(none.check_reserve().is_ok());
        let huge = DiskSpace::new(Some(db.clone()), Some(u64::MAX));
        let msg = huge.check_reserve().unwrap_err();
        assert!(msg.contains("below the reserve"), "{msg}");
        assert_eq!(DiskSpace::new(None, Some(u64::MAX)).free_bytes(), None);
        // The default: 64 MiB, or 5 % of the file system when less.
        let auto = DiskSpace::new(Some(db), None).reserve_bytes();
        assert!(auto > 0 && auto <= DEFAULT_RESERVE_BYTES, "{auto}");
    }
}
