//! The cluster's reads and writes of the shared log and of the lease rows (PostgreSQL): the
//! tail a node applies (rows after its cursor touching the buckets it holds), the suffix a read
//! applies over stored tiles, what a node publishes (its applied sequence number, a bucket made
//! ready) and the fenced checkpoint of the buckets it holds.

use std::collections::HashMap;

use hrmap_core::{Pose2, TileKey};
use hrmap_proto::Bytes;
use sqlx::Row;

use super::backend::get_flag;
use super::leases::Lease;
use super::{Store, WriteTx, Writer};
use crate::error::{Result, ServerError};

/// A row of the log read by a cluster node.
#[derive(Debug, Clone)]
pub struct LogRow {
    /// Commit order.
    pub seq: u64,
    /// Map id.
    pub map_id: i64,
    /// Pose.
    pub pose: Pose2,
    /// Raster payload as received.
    pub raster: Vec<u8>,
    /// Whether `raster` is zstd-compressed.
    pub raster_zstd: bool,
    /// Whether `raster` is a compact update.
    pub compact: bool,
    /// What it votes with on a `fresh` map (its vehicle id and capture time).
    pub voter: hrmap_core::Voter,
}

impl LogRow {
    /// The row's update, decoded.
    pub fn update(&self) -> Result<hrmap_core::Update> {
        super::uploads::decode_stored(
            self.seq,
            self.pose,
            &self.raster,
            self.raster_zstd,
            self.compact,
            self.voter,
        )
    }
}

/// One bucket as the lease table has it.
#[derive(Debug, Clone, PartialEq)]
pub struct BucketRow {
    /// Bucket.
    pub bucket: u32,
    /// Holder (None: free).
    pub node_id: Option<String>,
    /// Fencing token of the holding.
    pub epoch: u64,
    /// Whether the holder has replayed the bucket under this epoch.
    pub ready: bool,
    /// Whether the lease is unexpired (database clock).
    pub live: bool,
    /// Stored tiles of the bucket include its uploads up to this.
    pub checkpoint_seq: u64,
    /// The holder's published applied sequence number (0 when free).
    pub applied_seq: u64,
}

fn u64_col(row: &sqlx::any::AnyRow, i: usize, what: &str) -> Result<u64> {
    let v: i64 = row.try_get(i)?;
    u64::try_from(v).map_err(|_| ServerError::Corrupt(format!("{what} = {v}")))
}

fn log_row(row: &sqlx::any::AnyRow) -> Result<LogRow> {
    let seq = u64_col(row, 0, "seq")?;
    let pose = Pose2::stored(row.try_get(2)?, row.try_get(3)?, row.try_get(4)?)
        .map_err(|e| ServerError::Corrupt(format!("upload {seq}: stored pose: {e}")))?;
    Ok(LogRow {
        seq,
        map_id: row.try_get(1)?,
        pose,
        raster: row.try_get(5)?,
        raster_zstd: get_flag(row, 6)?,
        compact: get_flag(row, 7)?,
        voter: super::uploads::row_voter(row, 8)?,
    })
}

/// A 64-bit bucket mask as the signed column stores it.
fn mask_i64(mask: u64) -> i64 {
    mask as i64
}

impl Store {
    /// Log rows with `after < seq <= upto` that touch a bucket of `mask` (or whose mask is
    /// unknown), in commit order, at most `limit`.
    pub async fn log_range(
        &self,
        after: u64,
        upto: u64,
        mask: u64,
        limit: usize,
    ) -> Result<Vec<LogRow>> {
        let rows = sqlx::query(
            "SELECT seq, map_id, x_m, y_m, yaw_rad, raster, raster_zstd, compact, vehicle_id, \
             timestamp_ns FROM uploads \
             WHERE seq > $1 AND seq <= $2 AND (buckets IS NULL OR (buckets & $3) <> 0) \
             ORDER BY seq LIMIT $4",
        )
        .bind(after as i64)
        .bind(upto as i64)
        .bind(mask_i64(mask))
        .bind(limit as i64)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(log_row).collect()
    }

    /// Log rows of map `map_id` with `after < seq <= upto` touching a bucket of `mask`, in
    /// commit order (a read's suffix over stored tiles).
    pub async fn map_log_range(
        &self,
        map_id: i64,
        after: u64,
        upto: u64,
        mask: u64,
    ) -> Result<Vec<LogRow>> {
        let rows = sqlx::query(
            "SELECT seq, map_id, x_m, y_m, yaw_rad, raster, raster_zstd, compact, vehicle_id, \
             timestamp_ns FROM uploads \
             WHERE map_id = $1 AND seq > $2 AND seq <= $3 \
             AND (buckets IS NULL OR (buckets & $4) <> 0) ORDER BY seq",
        )
        .bind(map_id)
        .bind(after as i64)
        .bind(upto as i64)
        .bind(mask_i64(mask))
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(log_row).collect()
    }

    /// The lowest checkpoint watermark over all maps (every stored tile of every map includes
    /// the uploads up to it; 0 without maps).
    pub async fn min_map_checkpoint(&self) -> Result<u64> {
        let row = sqlx::query("SELECT COALESCE(MIN(checkpoint_seq), 0) FROM maps")
            .fetch_one(&self.pool)
            .await?;
        u64_col(&row, 0, "checkpoint_seq")
    }

    /// The keys of every stored tile, with their map.
    pub async fn all_tile_keys(&self) -> Result<Vec<(i64, TileKey)>> {
        let rows = sqlx::query("SELECT map_id, tx, ty FROM tiles")
            .fetch_all(&self.pool)
            .await?;
        rows.iter()
            .map(|row| {
                let coord = |i: usize| -> Result<i32> {
                    i32::try_from(row.try_get::<i64, _>(i)?)
                        .map_err(|_| ServerError::Corrupt("tile coordinate out of range".into()))
                };
                Ok((row.try_get(0)?, TileKey::new(coord(1)?, coord(2)?)))
            })
            .collect()
    }

    /// Every bucket's lease row joined with its holder's published applied sequence number.
    pub async fn buckets(&self) -> Result<Vec<BucketRow>> {
        let rows = sqlx::query(
            "SELECT l.bucket, l.node_id, l.epoch, l.ready, l.expires_at > now(), \
             l.checkpoint_seq, COALESCE(n.applied_seq, 0) FROM cluster_leases l \
             LEFT JOIN cluster_nodes n ON n.node_id = l.node_id ORDER BY l.bucket",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|row| {
                Ok(BucketRow {
                    bucket: u64_col(row, 0, "bucket")? as u32,
                    node_id: row.try_get(1)?,
                    epoch: u64_col(row, 2, "epoch")?,
                    ready: get_flag(row, 3)?,
                    live: get_flag(row, 4)?,
                    checkpoint_seq: u64_col(row, 5, "checkpoint_seq")?,
                    applied_seq: u64_col(row, 6, "applied_seq")?,
                })
            })
            .collect()
    }

    /// Publishes that `node_id` has applied every upload up to `seq` to
    /// the buckets it holds ready. Not made durable before it returns (asynchronous commit):
    /// a value lost with a database crash only makes acknowledgements wait for the next one.
    pub async fn publish_applied(&self, node_id: &str, seq: u64) -> Result<()> {
        let mut tx = self.write_tx(Writer::Cluster).await?;
        sqlx::query("SET LOCAL synchronous_commit = off")
            .execute(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?;
        sqlx::query(
            "UPDATE cluster_nodes SET applied_seq = $2 WHERE node_id = $1 AND applied_seq < $2",
        )
        .bind(node_id)
        .bind(seq as i64)
        .execute(tx.conn())
        .await
        .map_err(|e| tx.fail(e))?;
        tx.commit().await?;
        Ok(())
    }

    /// A node (re)starting: what an earlier process of the same id held is freed (its memory
    /// is gone) and its applied sequence number is reset.
    pub async fn reset_node(&self, node_id: &str) -> Result<()> {
        let mut tx = self.write_tx(Writer::Cluster).await?;
        sqlx::query(
            "UPDATE cluster_leases SET node_id = NULL, ready = false, expires_at = now() \
             WHERE node_id = $1",
        )
        .bind(node_id)
        .execute(tx.conn())
        .await
        .map_err(|e| tx.fail(e))?;
        sqlx::query("UPDATE cluster_nodes SET applied_seq = 0 WHERE node_id = $1")
            .bind(node_id)
            .execute(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?;
        tx.commit().await?;
        Ok(())
    }

    /// Marks `lease` ready (its tiles replayed by `node_id`) while it is still held; returns
    /// whether it was.
    pub async fn mark_ready(&self, node_id: &str, lease: Lease) -> Result<bool> {
        let done = sqlx::query(
            "UPDATE cluster_leases SET ready = true WHERE bucket = $1 AND node_id = $2 \
             AND epoch = $3 AND expires_at > now()",
        )
        .bind(i64::from(lease.bucket))
        .bind(node_id)
        .bind(lease.epoch as i64)
        .execute(&self.pool)
        .await?
        .rows_affected();
        Ok(done == 1)
    }

    /// A bucket's checkpoint watermark.
    pub async fn bucket_checkpoint(&self, bucket: u32) -> Result<u64> {
        let row = sqlx::query("SELECT checkpoint_seq FROM cluster_leases WHERE bucket = $1")
            .bind(i64::from(bucket))
            .fetch_one(&self.pool)
            .await?;
        u64_col(&row, 0, "checkpoint_seq")
    }

    /// One fenced checkpoint of the buckets `node_id` holds, in one transaction: for each
    /// lease still held, its tiles in `tiles` (each only if newer than the stored version) and
    /// its watermark raised to `seq`. Returns the buckets whose lease was no longer held when
    /// the checkpoint began: nothing of theirs was written.
    ///
    /// The lease rows are locked (`FOR SHARE`, until the commit) only after the tiles are
    /// written, and only while `lease_rows` is held: a node's lease round, which updates those
    /// rows and takes `lease_rows` too, then waits for the watermarks' last statements, not for
    /// every tile write of a large checkpoint (a wait that had let a loaded node's own leases
    /// lapse). A lease lost between the first check and the lock rolls the whole checkpoint
    /// back: an error, and its tiles stay changed for the next one.
    pub async fn checkpoint_buckets(
        &self,
        node_id: &str,
        leases: &[Lease],
        tiles: &HashMap<u32, Vec<(i64, TileKey, u64, Bytes)>>,
        seq: u64,
        lease_rows: &tokio::sync::Mutex<()>,
    ) -> Result<Vec<u32>> {
        let mut tx = self.write_tx(Writer::Checkpoint).await?;
        let mut fenced = Vec::new();
        let mut held = Vec::new();
        for &lease in leases {
            if self.holds(&mut tx, node_id, lease).await? {
                held.push(lease);
            } else {
                fenced.push(lease.bucket);
            }
        }
        for lease in &held {
            for (map_id, key, version, data) in tiles.get(&lease.bucket).into_iter().flatten() {
                write_tile(&mut tx, *map_id, *key, *version, data).await?;
            }
        }
        let _rows = lease_rows.lock().await;
        for lease in held {
            if !self.fence(&mut tx, node_id, lease).await? {
                drop(tx); // closes its connection: the database rolls it back
                return Err(ServerError::CommitFailed(format!(
                    "the lease of bucket {} was lost during the checkpoint; rolled back",
                    lease.bucket
                )));
            }
            sqlx::query(
                "UPDATE cluster_leases SET checkpoint_seq = $2 WHERE bucket = $1 \
                 AND checkpoint_seq < $2",
            )
            .bind(i64::from(lease.bucket))
            .bind(seq as i64)
            .execute(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?;
        }
        tx.commit().await?;
        Ok(fenced)
    }
}

/// Writes one tile inside `tx` unless the stored version is as new.
pub(super) async fn write_tile(
    tx: &mut WriteTx<'_>,
    map_id: i64,
    key: TileKey,
    version: u64,
    data: &[u8],
) -> Result<()> {
    sqlx::query(
        "INSERT INTO tiles (map_id, tx, ty, version, data) VALUES ($1, $2, $3, $4, $5) \
         ON CONFLICT (map_id, tx, ty) DO UPDATE SET version = excluded.version, \
         data = excluded.data WHERE excluded.version > tiles.version",
    )
    .bind(map_id)
    .bind(i64::from(key.tx))
    .bind(i64::from(key.ty))
    .bind(version as i64)
    .bind(data)
    .execute(tx.conn())
    .await
    .map_err(|e| tx.fail(e))?;
    Ok(())
}
