//! The two databases behind [`super::Store`]: which one a URL names, how each is opened
//! (integrity check and migrations on its own driver, then a pool of sqlx's `Any` driver that
//! every query goes through), and the few statements whose SQL differs between them.
//!
//! Every query is written once with `$N` placeholders, which both drivers accept. What differs:
//! how a write transaction starts (`BEGIN IMMEDIATE` on SQLite takes the write lock at once;
//! `BEGIN` on PostgreSQL, whose row locks need no upgrade), which error codes mean a full disk,
//! and whether an ambiguous `COMMIT` can be resolved by asking the database again.

use std::str::FromStr;
use std::time::{Duration, Instant};

use sqlx::any::AnyPoolOptions;
use sqlx::postgres::{PgConnection, PgPoolOptions};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::AnyPool;
use sqlx::{Connection, Executor, Row};

use crate::error::{Result, ServerError};

/// Most problems an integrity check lists in its error.
const INTEGRITY_PROBLEMS_SHOWN: usize = 10;

/// How long a statement waits for SQLite's write lock before it fails.
const SQLITE_BUSY_TIMEOUT: Duration = Duration::from_secs(30);

/// How long a request waits for a PostgreSQL connection (a new one when the database restarted)
/// before it fails with UNAVAILABLE.
const POSTGRES_ACQUIRE_TIMEOUT: Duration = Duration::from_secs(3);

/// How long a cluster node's PostgreSQL session may sit idle inside a transaction before the
/// database ends it (`idle_in_transaction_session_timeout`): far above any pause between a
/// healthy transaction's statements, well under the seconds a takeover may take.
pub const NODE_IDLE_IN_TRANSACTION_TIMEOUT: Duration = Duration::from_secs(8);

/// SQLite's primary result code for "database or disk is full".
const SQLITE_FULL: i64 = 13;

/// PostgreSQL's SQLSTATE `disk_full`.
const POSTGRES_DISK_FULL: &str = "53100";

/// Which database a [`super::Store`] uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// One SQLite file (WAL, `synchronous = FULL`), the embedded default.
    Sqlite,
    /// A PostgreSQL database (which must exist; the schema is created).
    Postgres,
}

impl Backend {
    /// The backend a URL names: `sqlite:...` or `postgres://` / `postgresql://`.
    pub fn of_url(url: &str) -> Result<Self> {
        if url.starts_with("sqlite:") {
            Ok(Self::Sqlite)
        } else if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            Ok(Self::Postgres)
        } else {
            Err(ServerError::InvalidArgument(format!(
                "unsupported database URL '{url}': use sqlite://PATH or \
                 postgres://USER@HOST:PORT/DB"
            )))
        }
    }

    /// Its name in logs and metrics.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Sqlite => "sqlite",
            Self::Postgres => "postgres",
        }
    }

    /// The statement that opens a write transaction.
    pub fn begin_sql(self) -> &'static str {
        match self {
            Self::Sqlite => "BEGIN IMMEDIATE",
            Self::Postgres => "BEGIN",
        }
    }

    /// Whether `e` says the database's disk is full.
    pub fn is_disk_full(self, e: &sqlx::Error) -> bool {
        let sqlx::Error::Database(d) = e else {
            return false;
        };
        let Some(code) = d.code() else {
            return false;
        };
        match self {
            Self::Sqlite => code.parse::<i64>().is_ok_and(|c| c & 0xff == SQLITE_FULL),
            Self::Postgres => code == POSTGRES_DISK_FULL,
        }
    }

    /// Whether a failed `COMMIT` that answered `e` certainly wrote nothing. SQLite: only a full
    /// disk (an I/O error while syncing leaves the commit record's fate unknown). PostgreSQL:
    /// an error the server answered about the transaction itself (a constraint, a
    /// serialization failure, a full disk: it rolled back); a connection that broke before the
    /// answer, or an answer of SQLSTATE class 08 (connection), 57 (operator intervention, e.g.
    /// a shutdown), 58 (system) or XX (internal) leaves the outcome unknown.
    pub fn commit_failure_is_clean(self, e: &sqlx::Error) -> bool {
        match self {
            Self::Sqlite => self.is_disk_full(e),
            Self::Postgres => match e {
                sqlx::Error::Database(d) => d.code().is_some_and(|code| {
                    !["08", "57", "58", "XX"]
                        .iter()
                        .any(|class| code.starts_with(class))
                }),
                _ => false,
            },
        }
    }

    /// Whether a commit of unknown outcome can be resolved while the server runs, by asking the
    /// database which of the batch's rows exist once it answers again. PostgreSQL's answer is
    /// authoritative after a reconnect; SQLite's outcome is only known after reopening the file,
    /// so there the server stops and a restart replays the file.
    pub fn resolves_unknown_commits(self) -> bool {
        matches!(self, Self::Postgres)
    }
}

/// Opens the pool for `url`: SQLite is created if missing, checked (`PRAGMA quick_check`) and
/// migrated from `migrations/sqlite`; PostgreSQL is migrated from `migrations/postgres`.
pub async fn open(url: &str, backend: Backend, node_id: Option<&str>) -> Result<AnyPool> {
    sqlx::any::install_default_drivers();
    let open_err = |reason: String| ServerError::Open {
        url: url.to_owned(),
        reason,
    };
    match backend {
        Backend::Sqlite => {
            let options = SqliteConnectOptions::from_str(url)
                .map_err(|e| open_err(e.to_string()))?
                .create_if_missing(true)
                .journal_mode(SqliteJournalMode::Wal)
                .synchronous(SqliteSynchronous::Full)
                .busy_timeout(SQLITE_BUSY_TIMEOUT)
                .foreign_keys(true);
            // Its own driver for the check and the migrations (and WAL, which the file keeps).
            let native = SqlitePoolOptions::new()
                .max_connections(1)
                .connect_with(options)
                .await
                .map_err(|e| open_err(e.to_string()))?;
            integrity_check(&native)
                .await
                .map_err(|problems| ServerError::Integrity {
                    url: url.to_owned(),
                    problems,
                })?;
            sqlx::migrate!("../migrations/sqlite")
                .run(&native)
                .await
                .map_err(|e| open_err(format!("migration failed: {e}")))?;
            native.close().await;
            let pragmas = format!(
                "PRAGMA synchronous = FULL; PRAGMA foreign_keys = ON; PRAGMA busy_timeout = {}",
                SQLITE_BUSY_TIMEOUT.as_millis()
            );
            AnyPoolOptions::new()
                .max_connections(4)
                // A file has no connection to lose: the round trip to the connection's worker
                // thread that tests it at every acquire only costs CPU (two thread wake-ups).
                .test_before_acquire(false)
                .after_connect(move |conn, _| {
                    let pragmas = pragmas.clone();
                    Box::pin(async move {
                        conn.execute(pragmas.as_str()).await?;
                        Ok(())
                    })
                })
                .connect(url)
                .await
                .map_err(|e| open_err(e.to_string()))
        }
        Backend::Postgres => {
            // One plain connection first: its error names the cause (refused, unknown
            // database, authentication), where a pool only reports that it timed out.
            let probe = PgConnection::connect(url)
                .await
                .map_err(|e| open_err(e.to_string()))?;
            let _ = probe.close().await;
            let native = PgPoolOptions::new()
                .max_connections(1)
                .acquire_timeout(Duration::from_secs(10))
                .connect(url)
                .await
                .map_err(|e| open_err(e.to_string()))?;
            sqlx::migrate!("../migrations/postgres")
                .run(&native)
                .await
                .map_err(|e| open_err(format!("migration failed: {e}")))?;
            native.close().await;
            // Every connection named after this server (node_lock's guard looks for them).
            let mut named = with_application_name(url, node_id);
            if node_id.is_some() {
                // A cluster node's transaction left open (the process paused or hung between
                // statements) is ended by the database, so the lease rows it locked (the
                // checkpoint's fence) are freed for the other nodes to take over; the node's
                // own commit then fails and writes nothing.
                let sep = if named.contains('?') { '&' } else { '?' };
                named = format!(
                    "{named}{sep}options[idle_in_transaction_session_timeout]={}",
                    NODE_IDLE_IN_TRANSACTION_TIMEOUT.as_millis()
                );
            }
            AnyPoolOptions::new()
                .max_connections(8)
                .acquire_timeout(POSTGRES_ACQUIRE_TIMEOUT)
                // A connection broken by a database restart is found and replaced here, not
                // by the statement that would use it.
                .test_before_acquire(true)
                .connect(&named)
                .await
                .map_err(|e| open_err(e.to_string()))
        }
    }
}

/// `url` with `application_name=hrmap-server pid N` (a single server) or
/// `hrmap-server node NAME pid N` (a cluster node) added, unless it names one already.
fn with_application_name(url: &str, node_id: Option<&str>) -> String {
    if url.contains("application_name=") {
        return url.to_owned();
    }
    let sep = if url.contains('?') { '&' } else { '?' };
    let node = node_id.map_or(String::new(), |n| {
        format!("%20node%20{}", urlencoding_min(n))
    });
    format!(
        "{url}{sep}application_name={}{node}%20pid%20{}",
        super::POSTGRES_APPLICATION_NAME,
        std::process::id()
    )
}

/// Percent-encodes every byte of `s` outside `[A-Za-z0-9._-]` (node ids in a URL).
fn urlencoding_min(s: &str) -> String {
    s.bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-') {
                (b as char).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect()
}

/// `PRAGMA quick_check`: `Ok` when SQLite reports `ok`, else the problems it lists.
async fn integrity_check(pool: &SqlitePool) -> std::result::Result<(), Vec<String>> {
    let started = Instant::now();
    let rows = sqlx::query("PRAGMA quick_check")
        .fetch_all(pool)
        .await
        .map_err(|e| vec![e.to_string()])?;
    let lines: Vec<String> = rows
        .iter()
        .map(|r| r.try_get::<String, _>(0).unwrap_or_else(|e| e.to_string()))
        .collect();
    tracing::info!(
        seconds = started.elapsed().as_secs_f64(),
        "database integrity check"
    );
    if lines.len() == 1 && lines[0] == "ok" {
        return Ok(());
    }
    let more = lines.len().saturating_sub(INTEGRITY_PROBLEMS_SHOWN);
    let mut problems: Vec<String> = lines.into_iter().take(INTEGRITY_PROBLEMS_SHOWN).collect();
    if more > 0 {
        problems.push(format!("... and {more} more"));
    }
    Err(problems)
}

/// A boolean column: PostgreSQL's `BOOLEAN`, SQLite's `INTEGER` 0/1.
pub fn get_flag(row: &sqlx::any::AnyRow, i: usize) -> std::result::Result<bool, sqlx::Error> {
    match row.try_get::<bool, _>(i) {
        Ok(b) => Ok(b),
        Err(_) => Ok(row.try_get::<i64, _>(i)? != 0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_name_their_backend() {
        assert_eq!(Backend::of_url("sqlite://x.db").unwrap(), Backend::Sqlite);
        assert_eq!(
            Backend::of_url("postgres://u@127.0.0.1:5432/db").unwrap(),
            Backend::Postgres
        );
        assert_eq!(
            Backend::of_url("postgresql://u@h/db").unwrap(),
            Backend::Postgres
        );
        let e = Backend::of_url("mysql://h/db").unwrap_err().to_string();
        assert!(e.contains("unsupported database URL"), "{e}");
    }

    #[test]
    fn only_a_full_disk_is_a_clean_sqlite_commit_failure() {
        assert!(!Backend::Sqlite.commit_failure_is_clean(&sqlx::Error::PoolTimedOut));
        assert!(!Backend::Postgres.commit_failure_is_clean(&sqlx::Error::PoolTimedOut));
        assert!(!Backend::Sqlite.resolves_unknown_commits());
        assert!(Backend::Postgres.resolves_unknown_commits());
    }
}
