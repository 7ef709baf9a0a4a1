//! One server process per SQLite file: `hrmap-server serve` holds an exclusive `flock` on
//! `PATH.lock` beside the database for as long as it runs, so a second process on the same file
//! is refused at start with a clear error instead of serving a map that diverges from the
//! first's. (SQLite's own locks order transactions; they do not stop two servers from each
//! merging into a map of their own.) Several nodes share PostgreSQL instead.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::path::PathBuf;

use rustix::fs::{flock, FlockOperation};
use rustix::io::Errno;

use super::backend::Backend;
use super::sqlite_file;
use crate::error::{Result, ServerError};

/// The held lock; released when dropped (or when the process dies, whatever the signal).
#[derive(Debug)]
pub struct NodeLock {
    _file: File,
    /// The lock file.
    pub path: PathBuf,
}

/// Takes the single-node lock of the SQLite database `url` (None for PostgreSQL or an
/// in-memory database). Refused with [`ServerError::DatabaseInUse`] while another process holds
/// it; the lock file records the holder's pid for the message.
pub fn lock_single_node(url: &str) -> Result<Option<NodeLock>> {
    if Backend::of_url(url)? != Backend::Sqlite {
        return Ok(None);
    }
    let Some(db) = sqlite_file(url) else {
        return Ok(None);
    };
    let mut name = db.file_name().unwrap_or_default().to_os_string();
    name.push(".lock");
    let path = db.with_file_name(name);
    let open_err = |reason: String| ServerError::Open {
        url: url.to_owned(),
        reason,
    };
    let mut file = OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(&path)
        .map_err(|e| open_err(format!("{}: {e}", path.display())))?;
    match flock(&file, FlockOperation::NonBlockingLockExclusive) {
        Ok(()) => {}
        Err(Errno::WOULDBLOCK) => {
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            return Err(ServerError::DatabaseInUse {
                url: url.to_owned(),
                lock: path.display().to_string(),
                holder: holder.trim().to_owned(),
            });
        }
        Err(e) => return Err(open_err(format!("locking {}: {e}", path.display()))),
    }
    // Ours now: record who holds it.
    let _ = file.set_len(0);
    let _ = file.rewind();
    let _ = write!(file, "pid {}", std::process::id());
    Ok(Some(NodeLock { _file: file, path }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_holder_is_refused_until_the_first_lets_go() {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("m.db").display());
        let first = lock_single_node(&url).unwrap().expect("a lock for a file");
        assert!(first.path.ends_with("m.db.lock"));
        // A second open file description conflicts, as a second process would.
        let err = lock_single_node(&url).unwrap_err().to_string();
        assert!(err.contains("in use by another hrmap-server"), "{err}");
        assert!(
            err.contains(&format!("pid {}", std::process::id())),
            "{err}"
        );
        drop(first);
        assert!(lock_single_node(&url).unwrap().is_some());
        assert!(lock_single_node("postgres://u@h/db").unwrap().is_none());
        assert!(lock_single_node("sqlite::memory:").unwrap().is_none());
    }
}
