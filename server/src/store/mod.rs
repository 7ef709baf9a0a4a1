//! Durable storage through sqlx on SQLite (WAL, `synchronous = FULL`): maps, the upload log
//! and checkpointed tiles. Schema in `migrations/`, applied at open after an integrity check.
//!
//! Every write goes through [`WriteTx`]: a connection of its own, `BEGIN IMMEDIATE`, `COMMIT`,
//! and a connection that failed is closed, never reused. [`StoreHealth`] records whether the
//! last write committed; [`DiskSpace`] watches the file system against the reserve.

mod health;
mod tiles;
mod uploads;
mod write_tx;

use std::str::FromStr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use hrmap_core::{Policy, PolicyKind, PolicyParams};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::Row;

use crate::error::{Result, ServerError};

pub use health::{DiskSpace, StoreHealth, Writer, DEFAULT_RESERVE_BYTES};
pub use uploads::{raster_sha256, Committed, MapCounts, NewUpload, StoredUpload, INSERT_CHUNK};
pub use write_tx::{TxError, WriteTx};

/// Most problems an integrity check lists in its error.
const INTEGRITY_PROBLEMS_SHOWN: usize = 10;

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
    pool: SqlitePool,
    health: Arc<StoreHealth>,
    disk: Arc<DiskSpace>,
}

impl Store {
    /// Opens (creating if missing) the database at `url` (`sqlite://PATH`), checks its integrity
    /// (`PRAGMA quick_check`) and migrates it. Uploads are refused while the file system has
    /// fewer than `disk_reserve_bytes` free (None: the default rule of [`DiskSpace`]).
    pub async fn open(url: &str, disk_reserve_bytes: Option<u64>) -> Result<Self> {
        if !url.starts_with("sqlite:") {
            return Err(ServerError::InvalidArgument(format!(
                "unsupported database URL '{url}': use sqlite://PATH"
            )));
        }
        let open_err = |reason: String| ServerError::Open {
            url: url.to_owned(),
            reason,
        };
        let options = SqliteConnectOptions::from_str(url)
            .map_err(|e| open_err(e.to_string()))?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .busy_timeout(Duration::from_secs(30))
            .foreign_keys(true);
        let file = options.get_filename().to_path_buf();
        let in_memory = url.contains(":memory:") || url.contains("mode=memory");
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(options)
            .await
            .map_err(|e| open_err(e.to_string()))?;
        integrity_check(&pool)
            .await
            .map_err(|problems| ServerError::Integrity {
                url: url.to_owned(),
                problems,
            })?;
        sqlx::migrate!("../migrations")
            .run(&pool)
            .await
            .map_err(|e| open_err(format!("migration failed: {e}")))?;
        Ok(Self {
            pool,
            health: Arc::new(StoreHealth::default()),
            disk: Arc::new(DiskSpace::new(
                (!in_memory).then_some(file),
                disk_reserve_bytes,
            )),
        })
    }

    /// Whether the last write committed.
    pub fn health(&self) -> &StoreHealth {
        &self.health
    }

    /// The database's file system against the reserve.
    pub fn disk(&self) -> &DiskSpace {
        &self.disk
    }

    pub(crate) async fn write_tx(&self, writer: Writer) -> Result<WriteTx<'_>, TxError> {
        WriteTx::begin(&self.pool, &self.health, writer).await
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
        let p = &policy.params;
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        let mut tx = self.write_tx(Writer::Requests).await?;
        let res = sqlx::query(
            "INSERT INTO maps (name, policy, initial, s_plus, s_minus, s_th, v_min, v_max, \
             created_at_ns) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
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
        let id: i64 = match res {
            Ok(row) => row.get(0),
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => {
                return Err(ServerError::MapExists(name.to_owned()))
            }
            Err(e) => return Err(tx.fail(e).into()),
        };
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

fn decode_map_row(row: &sqlx::sqlite::SqliteRow) -> std::result::Result<MapRow, String> {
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
