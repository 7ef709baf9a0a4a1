//! Whether the store can commit, and how much disk space its file system has left.
//!
//! Every write transaction reports its outcome here: a failure marks the store failing (with
//! the writer and the reason) until the next transaction that commits. `/readyz` answers 503
//! while the store is failing or the free space is below the reserve, and uploads are refused
//! below the reserve before they reach the database.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Commit health of the store.
#[derive(Debug, Default)]
pub struct StoreHealth {
    failure: Mutex<Option<String>>,
    failures: AtomicU64,
}

impl StoreHealth {
    /// Records a failed write transaction of `what`.
    pub fn failed(&self, what: &str, reason: &str) {
        self.failures.fetch_add(1, Ordering::Relaxed);
        let mut f = self.failure.lock().unwrap_or_else(|e| e.into_inner());
        if f.is_none() {
            tracing::error!(writer = what, reason, "the store cannot commit");
        }
        *f = Some(format!("{what}: {reason}"));
    }

    /// Records a committed write transaction.
    pub fn committed(&self) {
        let mut f = self.failure.lock().unwrap_or_else(|e| e.into_inner());
        if f.take().is_some() {
            tracing::info!("the store commits again");
        }
    }

    /// The last failure, while the store has not committed since.
    pub fn failure(&self) -> Option<String> {
        self.failure
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Write transactions that failed since start.
    pub fn failures(&self) -> u64 {
        self.failures.load(Ordering::Relaxed)
    }
}

/// Free space of the file system holding the database, against a reserve.
#[derive(Debug)]
pub struct DiskSpace {
    /// The database file's directory (None for an in-memory database).
    dir: Option<PathBuf>,
    /// Uploads are refused while fewer bytes than this are free.
    reserve_bytes: u64,
}

impl DiskSpace {
    /// Watches the directory of the SQLite file at `path` (None: nothing to watch).
    pub fn new(path: Option<PathBuf>, reserve_bytes: u64) -> Self {
        let dir = path.map(|p| match p.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        });
        Self { dir, reserve_bytes }
    }

    /// Bytes available to the server on the database's file system (None when there is no file
    /// or it cannot be asked).
    pub fn free_bytes(&self) -> Option<u64> {
        let dir = self.dir.as_ref()?;
        let st = rustix::fs::statvfs(dir).ok()?;
        Some(st.f_bavail.saturating_mul(st.f_frsize))
    }

    /// The reserve, bytes.
    pub fn reserve_bytes(&self) -> u64 {
        self.reserve_bytes
    }

    /// `Err(message)` when the free space is below the reserve.
    pub fn check_reserve(&self) -> Result<(), String> {
        match self.free_bytes() {
            Some(free) if free < self.reserve_bytes => Err(format!(
                "the database's disk has {:.1} MiB free, below the reserve of {:.1} MiB \
                 (--disk-reserve-mb)",
                free as f64 / MIB,
                self.reserve_bytes as f64 / MIB
            )),
            _ => Ok(()),
        }
    }
}

const MIB: f64 = 1024.0 * 1024.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failure_lasts_until_the_next_commit() {
        let h = StoreHealth::default();
        assert_eq!(h.failure(), None);
        h.failed("commit", "database or disk is full");
        h.failed("checkpoint", "database or disk is full");
        assert_eq!(
            h.failure().as_deref(),
            Some("checkpoint: database or disk is full")
        );
        assert_eq!(h.failures(), 2);
        h.committed();
        assert_eq!(h.failure(), None);
    }

    #[test]
    fn the_reserve_compares_with_the_free_space() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("x.db");
        let none = DiskSpace::new(Some(db.clone()), 0);
        assert!(none.free_bytes().is_some_and(|b| b > 0));
        assert!(none.check_reserve().is_ok());
        let huge = DiskSpace::new(Some(db), u64::MAX);
        let msg = huge.check_reserve().unwrap_err();
        assert!(msg.contains("below the reserve"), "{msg}");
        assert_eq!(DiskSpace::new(None, u64::MAX).free_bytes(), None);
    }
}
