//! One server process per database. SQLite: `hrmap-server serve` holds an exclusive `flock` on
//! `PATH.lock` beside the database for as long as it runs, so a second process on the same file
//! is refused at start with a clear error instead of serving a map that diverges from the
//! first's. (SQLite's own locks order transactions; they do not stop two servers from each
//! merging into a map of their own.) PostgreSQL: every connection of a server is named
//! `hrmap-server pid N` (`application_name`), and a server starting while another one's
//! connections are open on the same database is refused the same way. That is a guard against
//! starting a second node by mistake, not a lock: two servers started in the same instant can
//! both pass it. Several nodes dividing the work on one PostgreSQL is the cluster's job.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use rustix::fs::{flock, FlockOperation};
use rustix::io::Errno;
use sqlx::{Connection, Row};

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

/// The `application_name` prefix of a server's PostgreSQL connections.
pub const POSTGRES_APPLICATION_NAME: &str = "hrmap-server";

/// How long a start waits for another server's PostgreSQL connections to go (a server killed
/// just now leaves them for a moment) before it is refused.
const POSTGRES_GONE_WAIT: Duration = Duration::from_secs(5);

/// Takes the single-node lock of the SQLite database `url` (None for an in-memory database),
/// or checks that no other server is connected to the PostgreSQL database `url` (None).
/// Refused with [`ServerError::DatabaseInUse`] while another process holds it; the lock file
/// (SQLite) or the connection's name (PostgreSQL) gives the holder's pid for the message.
pub async fn lock_single_node(url: &str) -> Result<Option<NodeLock>> {
    if Backend::of_url(url)? == Backend::Postgres {
        no_other_postgres_server(url, None).await?;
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
                holder: holder.trim().to_owned(),
                how: format!("lock {}", path.display()),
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

/// For the cluster node `node_id` on the PostgreSQL database `url`: refused while a single
/// server (started without `--node-id`) or another process with the same node id is
/// connected to it. Other nodes are welcome.
pub async fn check_cluster_node(url: &str, node_id: &str) -> Result<()> {
    if Backend::of_url(url)? != Backend::Postgres {
        return Err(ServerError::InvalidArgument(
            "a cluster node (--node-id) needs PostgreSQL (--db postgres://...); a SQLite \
             database has one server"
                .into(),
        ));
    }
    no_other_postgres_server(url, Some(node_id)).await
}

/// Err while the connections of another server are open on the PostgreSQL database `url`
/// (after waiting [`POSTGRES_GONE_WAIT`] for them to go): any server's for a single server
/// (`node` None); for the cluster node `node`, a single server's or one with the same id.
async fn no_other_postgres_server(url: &str, node: Option<&str>) -> Result<()> {
    let mut conn = sqlx::PgConnection::connect(url)
        .await
        .map_err(|e| ServerError::Open {
            url: url.to_owned(),
            reason: e.to_string(),
        })?;
    let deadline = Instant::now() + POSTGRES_GONE_WAIT;
    let result = loop {
        let (any_server, same_node) = match node {
            None => (format!("{POSTGRES_APPLICATION_NAME}%"), String::new()),
            Some(n) => (
                format!("{POSTGRES_APPLICATION_NAME} pid %"),
                format!("{POSTGRES_APPLICATION_NAME} node {n} pid "),
            ),
        };
        let others = sqlx::query(
            "SELECT application_name, COALESCE(host(client_addr), 'local') FROM pg_stat_activity \
             WHERE datname = current_database() AND pid <> pg_backend_pid() \
             AND (application_name LIKE $1 \
             OR ($2 <> '' AND left(application_name, length($2)) = $2))",
        )
        .bind(any_server)
        .bind(same_node)
        .fetch_all(&mut conn)
        .await?;
        let Some(row) = others.first() else {
            break Ok(());
        };
        if Instant::now() >= deadline {
            let name: String = row.try_get(0)?;
            let host: String = row.try_get(1)?;
            // "pid N" for a single server, "node NAME pid N" for a cluster node.
            let pid = name
                .strip_prefix(POSTGRES_APPLICATION_NAME)
                .unwrap_or("")
                .trim();
            break Err(ServerError::DatabaseInUse {
                url: url.to_owned(),
                holder: format!("{pid} on {host}"),
                how: format!(
                    "{} connections named {POSTGRES_APPLICATION_NAME}",
                    others.len()
                ),
            });
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let _ = conn.close().await;
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_second_holder_is_refused_until_the_first_lets_go() {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("m.db").display());
        let first = lock_single_node(&url)
            .await
            .unwrap()
            .expect("a lock for a file");
        assert!(first.path.ends_with("m.db.lock"));
        // A second open file description conflicts, as a second process would.
        let err = lock_single_node(&url).await.unwrap_err().to_string();
        assert!(err.contains("in use by another hrmap-server"), "{err}");
        assert!(
            err.contains(&format!("pid {}", std::process::id())),
            "{err}"
        );
        drop(first);
        assert!(lock_single_node(&url).await.unwrap().is_some());
        assert!(lock_single_node("sqlite::memory:").await.unwrap().is_none());
    }
}
