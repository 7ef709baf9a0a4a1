//! The upload log: group commits of uploads (idempotent on `(map, upload_id)`, refusing a
//! repeated id with other content) and the reads that recovery replays.

use std::collections::HashMap;

use hrmap_core::{decode_raster_payload, Pose2};
use hrmap_proto::Bytes;
use sha2::{Digest, Sha256};
use sqlx::any::AnyRow;
use sqlx::Row;

use super::backend::get_flag;
use super::{Store, WriteTx, Writer};
use crate::error::{Result, ServerError};

/// Rows per multi-row INSERT (12 parameters each, far below SQLite's and PostgreSQL's limits).
pub const INSERT_CHUNK: usize = 256;

/// Columns of a multi-row upload INSERT.
const INSERT_COLUMNS: usize = 12;

/// `INSERT INTO uploads ... VALUES ($1, ..., $10), ($11, ...) ... RETURNING ...` for `rows` rows.
fn insert_sql(rows: usize) -> String {
    let mut sql = String::from(
        "INSERT INTO uploads (map_id, upload_id, vehicle_id, timestamp_ns, x_m, y_m, yaw_rad, \
         raster, raster_zstd, raster_sha256, buckets, compact) VALUES ",
    );
    for r in 0..rows {
        if r > 0 {
            sql.push_str(", ");
        }
        sql.push('(');
        for c in 0..INSERT_COLUMNS {
            if c > 0 {
                sql.push_str(", ");
            }
            sql.push('$');
            sql.push_str(&(r * INSERT_COLUMNS + c + 1).to_string());
        }
        sql.push(')');
    }
    sql.push_str(" ON CONFLICT (map_id, upload_id) DO NOTHING RETURNING map_id, upload_id, seq");
    sql
}

/// The PostgreSQL advisory lock key every cluster node's upload commit holds (the bytes of
/// "hrmaplog").
pub const UPLOAD_COMMIT_LOCK: i64 = 0x6872_6d61_706c_6f67;

/// SHA-256 of a decoded bit-packed raster: the content a repeated upload id is compared by
/// (the stored payload may be compressed differently, or emptied by compaction).
pub fn raster_sha256(packed: &[u8]) -> [u8; 32] {
    Sha256::digest(packed).into()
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
    pub raster: Bytes,
    /// Whether `raster` is zstd-compressed.
    pub raster_zstd: bool,
    /// [`raster_sha256`] of the decoded raster (of a compact update's body).
    pub raster_sha256: [u8; 32],
    /// Whether `raster` is a compact update.
    pub compact: bool,
    /// The lease buckets its tiles fall in (bit b = bucket b; `cluster::partition`).
    pub buckets: u64,
}

impl NewUpload {
    fn same_content(&self, other: &NewUpload) -> bool {
        same_pose(&self.pose, &other.pose)
            && self.raster_sha256 == other.raster_sha256
            && self.compact == other.compact
    }
}

/// Bitwise equality of poses (a retry sends the very same numbers).
fn same_pose(a: &Pose2, b: &Pose2) -> bool {
    a.x_m.to_bits() == b.x_m.to_bits()
        && a.y_m.to_bits() == b.y_m.to_bits()
        && a.yaw_rad.to_bits() == b.yaw_rad.to_bits()
}

/// What committing one upload did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Committed {
    /// Stored now with this sequence number.
    New(u64),
    /// The same upload (id, pose and raster) is stored with this sequence number; nothing new
    /// was written.
    Duplicate(u64),
    /// The id is stored with this sequence number but another pose or raster; refused.
    Conflict(u64),
}

impl Committed {
    /// The sequence number (of the stored original for a duplicate or a conflict).
    pub fn seq(self) -> u64 {
        match self {
            Self::New(s) | Self::Duplicate(s) | Self::Conflict(s) => s,
        }
    }
}

/// Takes the database-wide upload-commit lock ([`UPLOAD_COMMIT_LOCK`], PostgreSQL), held by
/// `tx` until it ends.
pub(super) async fn lock_upload_commits(tx: &mut WriteTx<'_>) -> Result<()> {
    sqlx::query("SELECT pg_advisory_xact_lock($1)")
        .bind(UPLOAD_COMMIT_LOCK)
        .execute(tx.conn())
        .await
        .map_err(|e| tx.fail(e))?;
    Ok(())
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
    /// Whether `raster` is a compact update.
    pub compact: bool,
    /// What it votes with on a `fresh` map (its vehicle id and capture time).
    pub voter: hrmap_core::Voter,
}

impl StoredUpload {
    /// The row's update, decoded.
    pub fn update(&self) -> Result<hrmap_core::Update> {
        decode_stored(
            self.seq,
            self.pose,
            &self.raster,
            self.raster_zstd,
            self.compact,
            self.voter,
        )
    }
}

/// A stored row's update, decoded (a row that does not decode is corrupt).
pub(crate) fn decode_stored(
    seq: u64,
    pose: Pose2,
    raster: &[u8],
    zstd: bool,
    compact: bool,
    voter: hrmap_core::Voter,
) -> Result<hrmap_core::Update> {
    hrmap_core::Update::decode(pose, raster, zstd, compact, voter)
        .map_err(|e| ServerError::Corrupt(format!("upload {seq}: {e}")))
}

/// The voter of a row whose columns `first` and `first + 1` are `vehicle_id` and
/// `timestamp_ns`.
pub(crate) fn row_voter(row: &sqlx::any::AnyRow, first: usize) -> Result<hrmap_core::Voter> {
    let vehicle: String = row.try_get(first)?;
    Ok(hrmap_core::Voter::of(&vehicle, row.try_get(first + 1)?))
}

/// Counters of one map.
#[derive(Debug, Clone, Copy, Default)]
pub struct MapCounts {
    /// Uploads stored.
    pub uploads: u64,
    /// Highest sequence number stored (0 when none).
    pub last_seq: u64,
}

/// Whether a stored row holds the same content as `u`.
fn stored_matches(row: &AnyRow, u: &NewUpload) -> Result<bool> {
    let pose = Pose2 {
        x_m: row.try_get(1)?,
        y_m: row.try_get(2)?,
        yaw_rad: row.try_get(3)?,
    };
    if !same_pose(&pose, &u.pose) || get_flag(row, 7)? != u.compact {
        return Ok(false);
    }
    let hash: Option<Vec<u8>> = row.try_get(4)?;
    if let Some(h) = hash {
        return Ok(h == u.raster_sha256);
    }
    // Stored before hashes were kept: hash the raster when it is still there.
    let raster: Vec<u8> = row.try_get(5)?;
    if raster.is_empty() {
        return Ok(true);
    }
    let bits = decode_raster_payload(&raster, get_flag(row, 6)?)
        .map_err(|e| ServerError::Corrupt(format!("stored upload '{}': {e}", u.upload_id)))?;
    Ok(raster_sha256(&bits) == u.raster_sha256)
}

impl Store {
    /// Upload count and last sequence number of a map.
    pub async fn map_counts(&self, map_id: i64) -> Result<MapCounts> {
        let row =
            sqlx::query("SELECT COUNT(*), COALESCE(MAX(seq), 0) FROM uploads WHERE map_id = $1")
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
    /// or earlier in the batch, is a [`Committed::Duplicate`] of the original when its pose and
    /// raster are the same, a [`Committed::Conflict`] otherwise.
    pub async fn commit_uploads(&self, batch: &[&NewUpload]) -> Result<Vec<Committed>> {
        let mut tx = self.write_tx(Writer::Requests).await?;
        if self.serialize_commits {
            // Held to the commit: no other writer takes sequence numbers meanwhile, so a row
            // is visible only after every row numbered before it (the tail relies on it).
            lock_upload_commits(&mut tx).await?;
        }
        // The seq of each first occurrence this batch stores.
        let mut new_seq: Vec<Option<u64>> = vec![None; batch.len()];
        let mut first_of: HashMap<(i64, &str), usize> = HashMap::new();
        for (n, u) in batch.iter().enumerate() {
            first_of
                .entry((u.map_id, u.upload_id.as_str()))
                .or_insert(n);
        }
        let mut order: Vec<usize> = first_of.values().copied().collect();
        order.sort_unstable();
        for chunk in order.chunks(INSERT_CHUNK) {
            let sql = insert_sql(chunk.len());
            let mut q = sqlx::query(&sql);
            for u in chunk.iter().map(|&n| batch[n]) {
                q = q
                    .bind(u.map_id)
                    .bind(u.upload_id.as_str())
                    .bind(u.vehicle_id.as_str())
                    .bind(u.timestamp_ns)
                    .bind(u.pose.x_m)
                    .bind(u.pose.y_m)
                    .bind(u.pose.yaw_rad)
                    .bind(&u.raster[..])
                    .bind(u.raster_zstd)
                    .bind(u.raster_sha256.as_slice())
                    .bind(u.buckets as i64)
                    .bind(u.compact);
            }
            let rows = q.fetch_all(tx.conn()).await.map_err(|e| tx.fail(e))?;
            for row in rows {
                let key: (i64, String) = (row.get(0), row.get(1));
                if let Some(&n) = first_of.get(&(key.0, key.1.as_str())) {
                    new_seq[n] = Some(row.get::<i64, _>(2) as u64);
                }
            }
        }
        // Ids stored before this batch: the original's sequence number and content.
        let mut stored = HashMap::new();
        for &n in &order {
            if new_seq[n].is_none() {
                let u = batch[n];
                let row = sqlx::query(
                    "SELECT seq, x_m, y_m, yaw_rad, raster_sha256, raster, raster_zstd, compact \
                     FROM uploads WHERE map_id = $1 AND upload_id = $2",
                )
                .bind(u.map_id)
                .bind(&u.upload_id)
                .fetch_one(tx.conn())
                .await
                .map_err(|e| tx.fail(e))?;
                stored.insert(n, row);
            }
        }
        // Every occurrence is compared with the original: the stored row, or the first
        // occurrence when this batch stores it. Before the commit, so that a stored row that
        // does not decode fails the batch with nothing written.
        let outcomes = batch
            .iter()
            .enumerate()
            .map(|(n, u)| {
                let first = first_of[&(u.map_id, u.upload_id.as_str())];
                if let Some(row) = stored.get(&first) {
                    let seq = row.get::<i64, _>(0) as u64;
                    return Ok(if stored_matches(row, u)? {
                        Committed::Duplicate(seq)
                    } else {
                        Committed::Conflict(seq)
                    });
                }
                let seq = new_seq[first].expect("a first occurrence not stored before is new");
                Ok(if first == n {
                    Committed::New(seq)
                } else if u.same_content(batch[first]) {
                    Committed::Duplicate(seq)
                } else {
                    Committed::Conflict(seq)
                })
            })
            .collect::<Result<Vec<_>>>()?;
        tx.commit().await?;
        Ok(outcomes)
    }

    /// For each `(map, upload_id)`, the sequence number of its stored row when it is above
    /// `after_seq` (None otherwise): which uploads of a commit of unknown outcome are stored.
    pub async fn stored_seqs(
        &self,
        keys: &[(i64, &str)],
        after_seq: u64,
    ) -> Result<Vec<Option<u64>>> {
        let mut conn = self.pool.acquire().await?;
        let mut out = Vec::with_capacity(keys.len());
        for &(map_id, upload_id) in keys {
            let seq: Option<i64> = sqlx::query_scalar(
                "SELECT seq FROM uploads WHERE map_id = $1 AND upload_id = $2 AND seq > $3",
            )
            .bind(map_id)
            .bind(upload_id)
            .bind(after_seq as i64)
            .fetch_optional(&mut *conn)
            .await?;
            out.push(seq.map(|s| s as u64));
        }
        Ok(out)
    }

    /// Uploads of a map after `seq`, in commit order.
    pub async fn uploads_after(&self, map_id: i64, seq: u64) -> Result<Vec<StoredUpload>> {
        let rows = sqlx::query(
            "SELECT seq, x_m, y_m, yaw_rad, raster, raster_zstd, compact, vehicle_id, \
             timestamp_ns FROM uploads WHERE map_id = $1 AND seq > $2 ORDER BY seq",
        )
        .bind(map_id)
        .bind(seq as i64)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|row| {
                let seq = row.try_get::<i64, _>(0)? as u64;
                let corrupt = |what: String| ServerError::Corrupt(format!("upload {seq}: {what}"));
                let pose = Pose2::stored(row.try_get(1)?, row.try_get(2)?, row.try_get(3)?)
                    .map_err(|e| corrupt(format!("stored pose: {e}")))?;
                Ok(StoredUpload {
                    seq,
                    pose,
                    raster: row.try_get(4)?,
                    raster_zstd: get_flag(row, 5)?,
                    compact: get_flag(row, 6)?,
                    voter: row_voter(row, 7)?,
                })
            })
            .collect()
    }

    /// Rows of the upload log and bytes of raster they still hold.
    pub async fn upload_log_size(&self) -> Result<(u64, u64)> {
        let row = sqlx::query("SELECT COUNT(*), COALESCE(SUM(LENGTH(raster)), 0) FROM uploads")
            .fetch_one(&self.pool)
            .await?;
        Ok((row.get::<i64, _>(0) as u64, row.get::<i64, _>(1) as u64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_compare_bitwise() {
        let a = Pose2::new(1.0, 2.0, 0.5).unwrap();
        let b = Pose2::new(1.0, 2.0, 0.5 + 1e-12).unwrap();
        assert!(same_pose(&a, &a));
        assert!(!same_pose(&a, &b));
    }

    #[test]
    fn inserts_number_their_placeholders_row_by_row() {
        let sql = insert_sql(2);
        assert!(
            sql.contains("($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12), ($13,"),
            "{sql}"
        );
        assert!(sql.contains("$24)"), "{sql}");
        assert!(!sql.contains("$25"), "{sql}");
    }

    #[test]
    fn the_hash_is_sha256() {
        // SHA-256 of the empty input.
        let h = raster_sha256(b"");
        assert_eq!(h[..4], [0xe3, 0xb0, 0xc4, 0x42]);
    }
}
