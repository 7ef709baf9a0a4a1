//! Durable storage through sqlx, on SQLite (WAL, `synchronous = FULL`; the embedded default)
//! or PostgreSQL: maps, the upload log and checkpointed tiles. Schema in `migrations/sqlite` and
//! `migrations/postgres`, applied at open (after an integrity check on SQLite). Every query is
//! written once and runs on both through sqlx's `Any` driver ([`backend`] holds what differs).
//!
//! Every write goes through [`WriteTx`]: a connection of its own, `BEGIN`, `COMMIT`, and a
//! connection that failed is closed, never reused. [`StoreHealth`] records whether the last
//! write committed; [`DiskSpace`] watches the SQLite file's file system against the reserve.

mod anchors;
mod backend;
mod cluster_log;
mod health;
mod import;
mod leases;
mod node_lock;
mod tiles;
mod tokens;
mod uploads;
mod views;
mod write_tx;

use std::path::PathBuf;
use std::str::FromStr;
use std::sync::Arc;

use hrmap_core::{Policy, PolicyKind, PolicyParams};
use sqlx::any::AnyRow;
use sqlx::AnyPool;
use sqlx::Row;

use crate::error::{Result, ServerError};

pub use backend::{Backend, NODE_IDLE_IN_TRANSACTION_TIMEOUT};
pub use cluster_log::{BucketRow, LogRow};
pub use health::{DiskSpace, StoreHealth, Writer, DEFAULT_RESERVE_BYTES};
pub use import::IMPORT_UPLOAD_ID;
pub use leases::{fair_share, Lease, NodeRow, LEASE_BUCKETS};
pub use node_lock::{check_cluster_node, lock_single_node, NodeLock, POSTGRES_APPLICATION_NAME};
pub use uploads::{raster_sha256, Committed, MapCounts, NewUpload, StoredUpload, INSERT_CHUNK};
pub use views::UploadPose;
pub use write_tx::{TxError, WriteTx};

/// A map as stored.
#[derive(Debug, Clone)]
pub struct MapRow {
    /// Database id.
    pub id: i64,
    /// Unique name.
    pub name: String,
    /// Merge policy with its parameters.
    pub policy: Policy,
    /// All stored tiles include every upload with `seq <= checkpoint_seq`.
    pub checkpoint_seq: u64,
    /// The rasters of uploads with `seq <= compacted_seq` have been emptied.
    pub compacted_seq: u64,
}

/// A stored map whose row does not decode: it is quarantined, the others are served.
#[derive(Debug, Clone)]
pub struct BadMapRow {
    /// Database id.
    pub id: i64,
    /// Name.
    pub name: String,
    /// What does not decode.
    pub reason: String,
}

/// The database.
#[derive(Clone)]
pub struct Store {
    pool: AnyPool,
    backend: Backend,
    health: Arc<StoreHealth>,
    disk: Arc<DiskSpace>,
    /// Upload commits take one database-wide lock, so that the log's sequence numbers are in
    /// commit order across every writer (a cluster of nodes).
    serialize_commits: bool,
}

impl Store {
    /// Opens the database at `url`: `sqlite://PATH` (created if missing, checked with
    /// `PRAGMA quick_check`) or `postgres://USER@HOST:PORT/DB` (the database must exist), and
    /// migrates it. Uploads are refused while the SQLite file's file system has fewer than
    /// `disk_reserve_bytes` free (None: the default rule of [`DiskSpace`]).
    pub async fn open(url: &str, disk_reserve_bytes: Option<u64>) -> Result<Self> {
        Self::open_as(url, disk_reserve_bytes, None).await
    }

    /// [`Store::open`] for the cluster node `node_id` when given (PostgreSQL only): its
    /// connections are named after the node and upload commits take the log's lock
    /// ([`uploads::UPLOAD_COMMIT_LOCK`]) so that sequence numbers are in commit order across
    /// the nodes.
    pub async fn open_as(
        url: &str,
        disk_reserve_bytes: Option<u64>,
        node_id: Option<&str>,
    ) -> Result<Self> {
        let backend = Backend::of_url(url)?;
        if node_id.is_some() && backend != Backend::Postgres {
            return Err(ServerError::InvalidArgument(
                "a cluster node (--node-id) needs PostgreSQL (--db postgres://...); a SQLite \
                 database has one server"
                    .into(),
            ));
        }
        let pool = backend::open(url, backend, node_id).await?;
        let file = match backend {
            Backend::Sqlite => sqlite_file(url),
            Backend::Postgres => None,
        };
        Ok(Self {
            pool,
            backend,
            health: Arc::new(StoreHealth::default()),
            disk: Arc::new(DiskSpace::new(file, disk_reserve_bytes)),
            serialize_commits: node_id.is_some(),
        })
    }

    /// Which database this is.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// Whether the last write committed.
    pub fn health(&self) -> &StoreHealth {
        &self.health
    }

    /// The database's file system against the reserve.
    pub fn disk(&self) -> &DiskSpace {
        &self.disk
    }

    /// A write transaction on a connection of its own (see [`WriteTx`]); `writer` reports its
    /// outcome to [`Store::health`].
    pub async fn write_tx(&self, writer: Writer) -> Result<WriteTx<'_>, TxError> {
        WriteTx::begin(&self.pool, self.backend, &self.health, writer).await
    }

    /// A round trip to the database.
    pub async fn ping(&self) -> Result<()> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    /// A small write transaction standing in for the request path: whether the store can
    /// commit again (used while it is failing and no upload arrives to find out).
    pub async fn probe(&self) -> Result<()> {
        let mut tx = self.write_tx(Writer::Requests).await?;
        sqlx::query("UPDATE store_probe SET n = n + 1 WHERE id = 1")
            .execute(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?;
        tx.commit().await?;
        Ok(())
    }

    /// Closes the pool (after the last write).
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Creates a map; `MapExists` when the name is taken.
    pub async fn create_map(&self, name: &str, policy: &Policy) -> Result<MapRow> {
        let mut tx = self.write_tx(Writer::Requests).await?;
        let id = insert_map(&mut tx, name, policy).await?;
        tx.commit().await?;
        Ok(MapRow {
            id,
            name: name.to_owned(),
            policy: *policy,
            checkpoint_seq: 0,
            compacted_seq: 0,
        })
    }

    /// All maps, ordered by id; a row that does not decode is returned as a [`BadMapRow`].
    pub async fn list_maps(&self) -> Result<Vec<std::result::Result<MapRow, BadMapRow>>> {
        let rows = sqlx::query(
            "SELECT id, name, policy, initial, s_plus, s_minus, s_th, v_min, v_max, \
             checkpoint_seq, compacted_seq FROM maps ORDER BY id",
        )
        .fetch_all(&self.pool)
        .await?;
        Ok(rows
            .iter()
            .map(|row| {
                let id: i64 = row.get(0);
                let name: String = row.get(1);
                decode_map_row(row).map_err(|reason| BadMapRow { id, name, reason })
            })
            .collect())
    }
}

/// Inserts map `name`'s row inside `tx`; its id, or `MapExists` when the name is taken.
async fn insert_map(tx: &mut WriteTx<'_>, name: &str, policy: &Policy) -> Result<i64> {
    let p = &policy.params;
    let now_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    let res = sqlx::query(
        "INSERT INTO maps (name, policy, initial, s_plus, s_minus, s_th, v_min, v_max, \
         created_at_ns) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9) RETURNING id",
    )
    .bind(name)
    .bind(policy.kind.as_str())
    .bind(i64::from(p.initial))
    .bind(i64::from(p.s_plus))
    .bind(i64::from(p.s_minus))
    .bind(i64::from(p.s_th))
    .bind(i64::from(p.v_min))
    .bind(i64::from(p.v_max))
    .bind(now_ns)
    .fetch_one(tx.conn())
    .await;
    match res {
        Ok(row) => Ok(row.get(0)),
        Err(sqlx::Error::Database(e)) if e.is_unique_violation() => {
            Err(ServerError::MapExists(name.to_owned()))
        }
        Err(e) => Err(tx.fail(e).into()),
    }
}

/// The SQLite file a `sqlite:` URL names (None for an in-memory database).
fn sqlite_file(url: &str) -> Option<PathBuf> {
    if url.contains(":memory:") || url.contains("mode=memory") {
        return None;
    }
    sqlx::sqlite::SqliteConnectOptions::from_str(url)
        .ok()
        .map(|o| o.get_filename().to_path_buf())
}

fn decode_map_row(row: &AnyRow) -> std::result::Result<MapRow, String> {
    let kind = row
        .try_get::<String, _>(2)
        .map_err(|e| format!("policy: {e}"))
        .and_then(|k| PolicyKind::parse(&k).map_err(|e| e.to_string()))?;
    let names = ["initial", "s_plus", "s_minus", "s_th", "v_min", "v_max"];
    let mut values = [0u8; 6];
    for (n, v) in values.iter_mut().enumerate() {
        let raw: i64 = row
            .try_get(3 + n)
            .map_err(|e| format!("{}: {e}", names[n]))?;
        *v = u8::try_from(raw).map_err(|_| format!("{} = {raw} is outside 0..=255", names[n]))?;
    }
    let policy = Policy {
        kind,
        params: PolicyParams {
            initial: values[0],
            s_plus: values[1],
            s_minus: values[2],
            s_th: values[3],
            v_min: values[4],
            v_max: values[5],
        },
    };
    policy.validate().map_err(|e| e.to_string())?;
    let seq_col = |i: usize, name: &str| -> std::result::Result<u64, String> {
        let v: i64 = row.try_get(i).map_err(|e| format!("{name}: {e}"))?;
        u64::try_from(v).map_err(|_| format!("{name} = {v} is negative"))
    };
    Ok(MapRow {
        id: row.get(0),
        name: row.get(1),
        policy,
        checkpoint_seq: seq_col(9, "checkpoint_seq")?,
        compacted_seq: seq_col(10, "compacted_seq")?,
    })
}
