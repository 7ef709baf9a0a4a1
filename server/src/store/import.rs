//! Map import: a new map with its tiles, in one transaction, so that a reader (another
//! cluster node included) sees either no map or the whole map.
//!
//! The import takes one sequence number `S` from the upload log, as a row with no raster
//! (upload id `#import`, vehicle `#import`, no lease buckets: no log reader replays it), and
//! stores every tile at version `S` with the map's checkpoint and compaction at `S`. Every
//! upload to the map after it has a larger sequence number, so it applies on top of the
//! imported tiles (an upload at or below a tile's version is skipped), on this server, after
//! a restart and on every cluster node.

use hrmap_core::{Policy, TileKey};
use hrmap_proto::Bytes;

use super::uploads::{lock_upload_commits, raster_sha256};
use super::{MapRow, Store, Writer};
use crate::error::Result;

/// Upload id and vehicle id of the log row an import takes its sequence number with.
pub const IMPORT_UPLOAD_ID: &str = "#import";

impl Store {
    /// Creates map `name` with `policy` holding `tiles` (`(key, zstd planes)`, checked by the
    /// caller); returns the map's row (its checkpoint is the import's sequence number).
    /// `MapExists` when the name is taken; nothing is written then.
    pub async fn import_map(
        &self,
        name: &str,
        policy: &Policy,
        tiles: &[(TileKey, Bytes)],
    ) -> Result<MapRow> {
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        let mut tx = self.write_tx(Writer::Requests).await?;
        if self.serialize_commits {
            // As an upload commit: no other writer takes sequence numbers meanwhile.
            lock_upload_commits(&mut tx).await?;
        }
        let id = super::insert_map(&mut tx, name, policy).await?;
        let row = sqlx::query(
            "INSERT INTO uploads (map_id, upload_id, vehicle_id, timestamp_ns, x_m, y_m, yaw_rad, \
             raster, raster_zstd, raster_sha256, buckets) \
             VALUES ($1, $2, $3, $4, 0.0, 0.0, 0.0, $5, $6, $7, 0) RETURNING seq",
        )
        .bind(id)
        .bind(IMPORT_UPLOAD_ID)
        .bind(IMPORT_UPLOAD_ID)
        .bind(now_ns)
        .bind(&[][..] as &[u8])
        .bind(false)
        .bind(raster_sha256(&[]).as_slice())
        .fetch_one(tx.conn())
        .await
        .map_err(|e| tx.fail(e))?;
        let seq: i64 = sqlx::Row::get(&row, 0);
        for (key, data) in tiles {
            super::cluster_log::write_tile(&mut tx, id, *key, seq as u64, data).await?;
        }
        sqlx::query("UPDATE maps SET checkpoint_seq = $1, compacted_seq = $1 WHERE id = $2")
            .bind(seq)
            .bind(id)
            .execute(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?;
        tx.commit().await?;
        Ok(MapRow {
            id,
            name: name.to_owned(),
            policy: *policy,
            checkpoint_seq: seq as u64,
            compacted_seq: seq as u64,
        })
    }
}
