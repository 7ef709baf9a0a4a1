//! Durable storage through sqlx on SQLite (WAL, `synchronous = FULL`): maps, the upload log
//! and checkpointed tiles. Schema in `migrations/`, applied at open.

use std::collections::HashMap;
use std::str::FromStr;
use std::time::Duration;

use hrmap_core::{Policy, PolicyKind, PolicyParams, Pose2, TileKey};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::Row;

use crate::error::{Result, ServerError};

/// Rows per multi-row INSERT (9 parameters each, far below SQLite's limit).
pub const INSERT_CHUNK: usize = 256;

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
}

/// An upload to commit.
#[derive(Debug, Clone)]
pub struct NewUpload {
    /// Map id.
    pub map_id: i64,
    /// Client-chosen id, unique per map.
    pub upload_id: String,
    /// Uploading vehicle.
    pub vehicle_id: String,
    /// Client timestamp, ns.
    pub timestamp_ns: i64,
    /// Pose of the ego in the map.
    pub pose: Pose2,
    /// The raster payload as received.
    pub raster: Vec<u8>,
    /// Whether `raster` is zstd-compressed.
    pub raster_zstd: bool,
}

/// What committing one upload did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Committed {
    /// The upload's sequence number (of the original, for a duplicate).
    pub seq: u64,
    /// The id was already stored; nothing new was written.
    pub duplicate: bool,
}

/// A stored upload read back for replay.
#[derive(Debug, Clone)]
pub struct StoredUpload {
    /// Commit order.
    pub seq: u64,
    /// Pose.
    pub pose: Pose2,
    /// Raster payload as received.
    pub raster: Vec<u8>,
    /// Whether `raster` is zstd-compressed.
    pub raster_zstd: bool,
}

/// Counters of one map.
#[derive(Debug, Clone, Copy, Default)]
pub struct MapCounts {
    /// Uploads stored.
    pub uploads: u64,
    /// Highest sequence number stored (0 when none).
    pub last_seq: u64,
}

/// The database.
#[derive(Clone)]
pub struct Store {
    pool: SqlitePool,
}

impl Store {
    /// Opens (creating if missing) the database at `url` (`sqlite://PATH`) and migrates it.
    pub async fn open(url: &str) -> Result<Self> {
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
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(options)
            .await
            .map_err(|e| open_err(e.to_string()))?;
        sqlx::migrate!("../migrations")
            .run(&pool)
            .await
            .map_err(|e| open_err(format!("migration failed: {e}")))?;
        Ok(Self { pool })
    }

    /// A round trip to the database.
    pub async fn ping(&self) -> Result<()> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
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
        .fetch_one(&self.pool)
        .await;
        match res {
            Ok(row) => Ok(MapRow {
                id: row.get(0),
                name: name.to_owned(),
                policy: *policy,
                checkpoint_seq: 0,
            }),
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => {
                Err(ServerError::MapExists(name.to_owned()))
            }
            Err(e) => Err(e.into()),
        }
    }

    /// All maps.
    pub async fn list_maps(&self) -> Result<Vec<MapRow>> {
        let rows = sqlx::query(
            "SELECT id, name, policy, initial, s_plus, s_minus, s_th, v_min, v_max, \
             checkpoint_seq FROM maps ORDER BY id",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|row| {
                let kind = PolicyKind::parse(row.get::<&str, _>(2))?;
                let u8_col = |i: usize| -> Result<u8> {
                    u8::try_from(row.get::<i64, _>(i))
                        .map_err(|_| ServerError::Corrupt(format!("policy column {i} > 255")))
                };
                let policy = Policy {
                    kind,
                    params: PolicyParams {
                        initial: u8_col(3)?,
                        s_plus: u8_col(4)?,
                        s_minus: u8_col(5)?,
                        s_th: u8_col(6)?,
                        v_min: u8_col(7)?,
                        v_max: u8_col(8)?,
                    },
                };
                Ok(MapRow {
                    id: row.get(0),
                    name: row.get(1),
                    policy,
                    checkpoint_seq: row.get::<i64, _>(9) as u64,
                })
            })
            .collect()
    }

    /// Upload count and last sequence number of a map.
    pub async fn map_counts(&self, map_id: i64) -> Result<MapCounts> {
        let row =
            sqlx::query("SELECT COUNT(*), COALESCE(MAX(seq), 0) FROM uploads WHERE map_id = ?")
                .bind(map_id)
                .fetch_one(&self.pool)
                .await?;
        Ok(MapCounts {
            uploads: row.get::<i64, _>(0) as u64,
            last_seq: row.get::<i64, _>(1) as u64,
        })
    }

    /// Highest sequence number over all maps.
    pub async fn max_seq(&self) -> Result<u64> {
        let row = sqlx::query("SELECT COALESCE(MAX(seq), 0) FROM uploads")
            .fetch_one(&self.pool)
            .await?;
        Ok(row.get::<i64, _>(0) as u64)
    }

    /// Commits a batch of uploads in one transaction (one fsync: the group commit), inserting
    /// up to [`INSERT_CHUNK`] rows per statement. A repeated `(map, upload_id)`, stored before
    /// or earlier in the batch, is reported as a duplicate with the original's `seq`.
    pub async fn commit_uploads(&self, batch: &[&NewUpload]) -> Result<Vec<Committed>> {
        let mut tx = self.pool.begin().await?;
        let mut out: Vec<Option<Committed>> = vec![None; batch.len()];
        let mut first_of: HashMap<(i64, &str), usize> = HashMap::new();
        for (n, u) in batch.iter().enumerate() {
            first_of
                .entry((u.map_id, u.upload_id.as_str()))
                .or_insert(n);
        }
        let mut order: Vec<usize> = first_of.values().copied().collect();
        order.sort_unstable();
        for chunk in order.chunks(INSERT_CHUNK) {
            let mut q = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
                "INSERT INTO uploads (map_id, upload_id, vehicle_id, timestamp_ns, x_m, y_m, \
                 yaw_rad, raster, raster_zstd) ",
            );
            q.push_values(chunk.iter().map(|&n| batch[n]), |mut b, u| {
                b.push_bind(u.map_id)
                    .push_bind(u.upload_id.as_str())
                    .push_bind(u.vehicle_id.as_str())
                    .push_bind(u.timestamp_ns)
                    .push_bind(u.pose.x_m)
                    .push_bind(u.pose.y_m)
                    .push_bind(u.pose.yaw_rad)
                    .push_bind(u.raster.as_slice())
                    .push_bind(u.raster_zstd);
            });
            q.push(" ON CONFLICT (map_id, upload_id) DO NOTHING RETURNING map_id, upload_id, seq");
            for row in q.build().fetch_all(&mut *tx).await? {
                let key: (i64, String) = (row.get(0), row.get(1));
                if let Some(&n) = first_of.get(&(key.0, key.1.as_str())) {
                    out[n] = Some(Committed {
                        seq: row.get::<i64, _>(2) as u64,
                        duplicate: false,
                    });
                }
            }
        }
        // Ids stored before this batch: look up the original sequence number.
        for &n in &order {
            if out[n].is_none() {
                let u = batch[n];
                let row = sqlx::query("SELECT seq FROM uploads WHERE map_id = ? AND upload_id = ?")
                    .bind(u.map_id)
                    .bind(&u.upload_id)
                    .fetch_one(&mut *tx)
                    .await?;
                out[n] = Some(Committed {
                    seq: row.get::<i64, _>(0) as u64,
                    duplicate: true,
                });
            }
        }
        tx.commit().await?;
        // Repeats inside the batch share their first occurrence's seq.
        Ok(batch
            .iter()
            .enumerate()
            .map(|(n, u)| {
                let first = first_of[&(u.map_id, u.upload_id.as_str())];
                let c = out[first].expect("every first occurrence is resolved");
                if first == n {
                    c
                } else {
                    Committed {
                        duplicate: true,
                        ..c
                    }
                }
            })
            .collect())
    }

    /// The stored tiles of a map: `(key, version, zstd planes)`.
    pub async fn load_tiles(&self, map_id: i64) -> Result<Vec<(TileKey, u64, Vec<u8>)>> {
        let rows = sqlx::query("SELECT tx, ty, version, data FROM tiles WHERE map_id = ?")
            .bind(map_id)
            .fetch_all(&self.pool)
            .await?;
        rows.iter()
            .map(|row| {
                let tx = i32::try_from(row.get::<i64, _>(0))
                    .map_err(|_| ServerError::Corrupt("tile tx out of range".into()))?;
                let ty = i32::try_from(row.get::<i64, _>(1))
                    .map_err(|_| ServerError::Corrupt("tile ty out of range".into()))?;
                Ok((
                    TileKey::new(tx, ty),
                    row.get::<i64, _>(2) as u64,
                    row.get::<Vec<u8>, _>(3),
                ))
            })
            .collect()
    }

    /// Uploads of a map after `seq`, in commit order.
    pub async fn uploads_after(&self, map_id: i64, seq: u64) -> Result<Vec<StoredUpload>> {
        let rows = sqlx::query(
            "SELECT seq, x_m, y_m, yaw_rad, raster, raster_zstd FROM uploads \
             WHERE map_id = ? AND seq > ? ORDER BY seq",
        )
        .bind(map_id)
        .bind(seq as i64)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|row| {
                let pose = Pose2::new(row.get(1), row.get(2), row.get(3))
                    .map_err(|e| ServerError::Corrupt(format!("stored pose: {e}")))?;
                Ok(StoredUpload {
                    seq: row.get::<i64, _>(0) as u64,
                    pose,
                    raster: row.get(4),
                    raster_zstd: row.get(5),
                })
            })
            .collect()
    }

    /// Writes tiles (each only if newer than the stored version), in one transaction.
    pub async fn write_tiles(
        &self,
        map_id: i64,
        tiles: &[(TileKey, u64, std::sync::Arc<Vec<u8>>)],
    ) -> Result<()> {
        let mut tx = self.pool.begin().await?;
        for (key, version, data) in tiles {
            sqlx::query(
                "INSERT INTO tiles (map_id, tx, ty, version, data) VALUES (?, ?, ?, ?, ?) \
                 ON CONFLICT (map_id, tx, ty) DO UPDATE SET version = excluded.version, \
                 data = excluded.data WHERE excluded.version > tiles.version",
            )
            .bind(map_id)
            .bind(key.tx)
            .bind(key.ty)
            .bind(*version as i64)
            .bind(data.as_slice())
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// Empties the stored rasters of a map's uploads up to its checkpoint (they are in the tiles);
    /// ids, poses and times stay. Returns the rows compacted.
    pub async fn compact_uploads(&self, map_id: i64) -> Result<u64> {
        let mut tx = self.pool.begin().await?;
        // A write first, so the transaction holds the write lock before it reads.
        sqlx::query("UPDATE maps SET compacted_seq = compacted_seq WHERE id = ?")
            .bind(map_id)
            .execute(&mut *tx)
            .await?;
        let row = sqlx::query("SELECT compacted_seq, checkpoint_seq FROM maps WHERE id = ?")
            .bind(map_id)
            .fetch_one(&mut *tx)
            .await?;
        let (from, to): (i64, i64) = (row.get(0), row.get(1));
        if to <= from {
            return Ok(0);
        }
        let done = sqlx::query(
            "UPDATE uploads SET raster = x'', raster_zstd = 0 \
             WHERE seq > ? AND seq <= ? AND map_id = ?",
        )
        .bind(from)
        .bind(to)
        .bind(map_id)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        sqlx::query("UPDATE maps SET compacted_seq = ? WHERE id = ?")
            .bind(to)
            .bind(map_id)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(done)
    }

    /// Rows of the upload log and bytes of raster they still hold.
    pub async fn upload_log_size(&self) -> Result<(u64, u64)> {
        let row = sqlx::query("SELECT COUNT(*), COALESCE(SUM(LENGTH(raster)), 0) FROM uploads")
            .fetch_one(&self.pool)
            .await?;
        Ok((row.get::<i64, _>(0) as u64, row.get::<i64, _>(1) as u64))
    }

    /// Advances a map's checkpoint: every stored tile includes the uploads up to `seq`.
    pub async fn advance_checkpoint(&self, map_id: i64, seq: u64) -> Result<()> {
        sqlx::query("UPDATE maps SET checkpoint_seq = MAX(checkpoint_seq, ?) WHERE id = ?")
            .bind(seq as i64)
            .bind(map_id)
            .execute(&self.pool)
            .await?;
        Ok(())
    }
}
