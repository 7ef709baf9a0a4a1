//! One write transaction on one pooled connection, with fail-stop rules.
//!
//! The transaction is opened with a plain `BEGIN IMMEDIATE` (SQLite) or `BEGIN` (PostgreSQL)
//! and closed with a plain `COMMIT`
//! on a connection taken from the pool for it alone; sqlx's own transaction bookkeeping (which
//! counts nesting depth itself and turns a second `begin` into a `SAVEPOINT`) is not used. A
//! connection whose transaction did not commit is never given back to the pool: it is closed,
//! which makes the database roll back whatever is still open on it. So a failed `COMMIT` can never
//! leave a transaction open under a later one (whose "commit" would then only release a
//! savepoint and write nothing durable), and `BEGIN IMMEDIATE` on a connection that somehow
//! still had a transaction open fails instead of nesting.

use sqlx::pool::PoolConnection;
use sqlx::{Any, Executor};
use sqlx::{AnyConnection, AnyPool};

use super::backend::Backend;
use super::health::{StoreHealth, Writer};
use crate::error::{Result, ServerError};

/// An open write transaction. Dropping it without [`WriteTx::commit`] closes its connection
/// (the database rolls back), so a cancelled or failed writer never returns a dirty connection.
pub struct WriteTx<'a> {
    conn: Option<PoolConnection<Any>>,
    backend: Backend,
    health: &'a StoreHealth,
    writer: Writer,
}

/// How a write transaction failed.
#[derive(Debug)]
pub enum TxError {
    /// A statement before `COMMIT` failed (or `BEGIN`): nothing was written.
    RolledBack(sqlx::Error),
    /// `COMMIT` itself failed in a way that wrote nothing: a full disk on SQLite (no commit
    /// record), any error PostgreSQL answered (it rolled back).
    CommitClean(sqlx::Error),
    /// `COMMIT` failed otherwise (an I/O error while syncing, a connection that broke before
    /// the answer): the transaction may or may not be durable, so the outcome is unknown until
    /// the database is asked again (PostgreSQL) or reopened (SQLite).
    CommitUnknown(sqlx::Error),
}

impl TxError {
    /// Whether the outcome is unknown (the caller must fail-stop).
    pub fn is_ambiguous(&self) -> bool {
        matches!(self, Self::CommitUnknown(_))
    }
}

impl std::fmt::Display for TxError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::RolledBack(e) => write!(f, "{e}"),
            Self::CommitClean(e) => write!(f, "commit failed: {e}"),
            Self::CommitUnknown(e) => write!(f, "commit outcome unknown: {e}"),
        }
    }
}

impl From<TxError> for ServerError {
    fn from(e: TxError) -> Self {
        if e.is_ambiguous() {
            ServerError::CommitUnknown(e.to_string())
        } else {
            ServerError::CommitFailed(e.to_string())
        }
    }
}

impl<'a> WriteTx<'a> {
    /// Takes a connection and starts the transaction (on SQLite `BEGIN IMMEDIATE`: the write
    /// lock is taken now, so the transaction never fails to upgrade later). `writer` is who
    /// reports to `health`.
    pub async fn begin(
        pool: &AnyPool,
        backend: Backend,
        health: &'a StoreHealth,
        writer: Writer,
    ) -> Result<Self, TxError> {
        let mut conn = pool.acquire().await.map_err(|e| {
            health.failed(writer, &e.to_string());
            TxError::RolledBack(e)
        })?;
        if let Err(e) = conn.execute(backend.begin_sql()).await {
            conn.close_on_drop();
            health.failed(writer, &e.to_string());
            return Err(TxError::RolledBack(e));
        }
        Ok(Self {
            conn: Some(conn),
            backend,
            health,
            writer,
        })
    }

    /// The connection, for the transaction's statements.
    pub fn conn(&mut self) -> &mut AnyConnection {
        self.conn
            .as_mut()
            .expect("an open transaction has its connection")
    }

    /// Marks a statement's failure: the transaction is abandoned (its connection closed on
    /// drop) and the store reported failing. Use as `.map_err(|e| tx.fail(e))`.
    pub fn fail(&mut self, e: sqlx::Error) -> TxError {
        if let Some(conn) = self.conn.as_mut() {
            conn.close_on_drop();
        }
        // Constraint violations are the caller's business, not a failing store.
        if !matches!(&e, sqlx::Error::Database(d) if d.is_unique_violation()) {
            self.health.failed(self.writer, &e.to_string());
        }
        TxError::RolledBack(e)
    }

    /// `COMMIT`. On success the connection goes back to the pool and the store is reported
    /// healthy; on failure it is closed (never reused) and the store reported failing.
    pub async fn commit(mut self) -> Result<(), TxError> {
        // The connection stays in `self` until COMMIT answered: if this future is dropped while
        // waiting, `Drop` closes the connection instead of returning it to the pool.
        let result = self.conn().execute("COMMIT").await;
        match result {
            Ok(_) => {
                self.health.committed(self.writer);
                // Back to the pool: its transaction is closed.
                drop(self.conn.take());
                Ok(())
            }
            Err(e) => {
                self.health.failed(self.writer, &e.to_string());
                Err(if self.backend.commit_failure_is_clean(&e) {
                    TxError::CommitClean(e)
                } else {
                    TxError::CommitUnknown(e)
                })
            }
        }
    }
}

impl Drop for WriteTx<'_> {
    fn drop(&mut self) {
        // Not committed (an error, or the future was cancelled): never reuse the connection.
        if let Some(conn) = self.conn.as_mut() {
            conn.close_on_drop();
        }
    }
}

impl std::fmt::Debug for WriteTx<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WriteTx")
            .field("writer", &self.writer)
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_an_unknown_commit_is_ambiguous() {
        assert!(TxError::CommitUnknown(sqlx::Error::PoolTimedOut).is_ambiguous());
        assert!(!TxError::RolledBack(sqlx::Error::PoolClosed).is_ambiguous());
        assert!(!TxError::CommitClean(sqlx::Error::PoolClosed).is_ambiguous());
    }
}
