//! Checkpointed tiles, the checkpoint watermark of each map and upload-log compaction.

use hrmap_core::TileKey;
use hrmap_proto::Bytes;
use sqlx::any::AnyRow;
use sqlx::Row;

use super::{Store, Writer};
use crate::error::{Result, ServerError};

/// Column `i` of a tile row as a tile coordinate.
fn tile_coord(row: &AnyRow, i: usize, name: &str) -> Result<i32> {
    i32::try_from(row.try_get::<i64, _>(i)?)
        .map_err(|_| ServerError::Corrupt(format!("tile {name} out of range")))
}

/// Column `i` of a tile row as a tile version.
fn tile_version(row: &AnyRow, i: usize) -> Result<u64> {
    let version = row.try_get::<i64, _>(i)?;
    u64::try_from(version).map_err(|_| ServerError::Corrupt(format!("tile version {version}")))
}

impl Store {
    /// Calls `check` on a map's stored tiles, `(key, zstd planes)`, `chunk` at a time, streamed
    /// (at most one chunk in memory); stops at its first error.
    pub async fn check_tiles<F, Fut>(&self, map_id: i64, chunk: usize, mut check: F) -> Result<()>
    where
        F: FnMut(Vec<(TileKey, Vec<u8>)>) -> Fut,
        Fut: std::future::Future<Output = Result<()>>,
    {
        use tokio_stream::StreamExt as _;
        let mut rows = sqlx::query("SELECT tx, ty, data FROM tiles WHERE map_id = $1")
            .bind(map_id)
            .fetch(&self.pool);
        let mut batch = Vec::with_capacity(chunk);
        while let Some(row) = rows.next().await {
            let row = row?;
            let key = TileKey::new(tile_coord(&row, 0, "tx")?, tile_coord(&row, 1, "ty")?);
            batch.push((key, row.try_get::<Vec<u8>, _>(2)?));
            if batch.len() == chunk {
                check(std::mem::take(&mut batch)).await?;
            }
        }
        if !batch.is_empty() {
            check(batch).await?;
        }
        Ok(())
    }

    /// The keys of a map's stored tiles (without their planes).
    pub async fn tile_keys(&self, map_id: i64) -> Result<Vec<TileKey>> {
        let rows = sqlx::query("SELECT tx, ty FROM tiles WHERE map_id = $1")
            .bind(map_id)
            .fetch_all(&self.pool)
            .await?;
        rows.iter()
            .map(|row| {
                Ok(TileKey::new(
                    tile_coord(row, 0, "tx")?,
                    tile_coord(row, 1, "ty")?,
                ))
            })
            .collect()
    }

    /// The keys and versions of a map's stored tiles with `min <= (tx, ty) <= max` on both
    /// axes (without their planes).
    pub async fn tile_versions(
        &self,
        map_id: i64,
        min: TileKey,
        max: TileKey,
    ) -> Result<Vec<(TileKey, u64)>> {
        let rows = sqlx::query(
            "SELECT tx, ty, version FROM tiles WHERE map_id = $1 \
             AND tx BETWEEN $2 AND $3 AND ty BETWEEN $4 AND $5",
        )
        .bind(map_id)
        .bind(i64::from(min.tx))
        .bind(i64::from(max.tx))
        .bind(i64::from(min.ty))
        .bind(i64::from(max.ty))
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|row| {
                let key = TileKey::new(tile_coord(row, 0, "tx")?, tile_coord(row, 1, "ty")?);
                Ok((key, tile_version(row, 2)?))
            })
            .collect()
    }

    /// The stored tiles among `keys`: `(key, version, zstd planes)` (absent ones are left out).
    pub async fn load_tiles_at(
        &self,
        map_id: i64,
        keys: &[TileKey],
    ) -> Result<Vec<(TileKey, u64, Vec<u8>)>> {
        let mut out = Vec::with_capacity(keys.len());
        let mut conn = self.pool.acquire().await?;
        for &key in keys {
            let row = sqlx::query(
                "SELECT version, data FROM tiles WHERE map_id = $1 AND tx = $2 AND ty = $3",
            )
            .bind(map_id)
            .bind(i64::from(key.tx))
            .bind(i64::from(key.ty))
            .fetch_optional(&mut *conn)
            .await?;
            if let Some(row) = row {
                out.push((key, tile_version(&row, 0)?, row.try_get::<Vec<u8>, _>(1)?));
            }
        }
        Ok(out)
    }

    /// Writes tiles (each only if newer than the stored version), in one transaction.
    pub async fn write_tiles(&self, map_id: i64, tiles: &[(TileKey, u64, Bytes)]) -> Result<()> {
        let mut tx = self.write_tx(Writer::Checkpoint).await?;
        for (key, version, data) in tiles {
            super::cluster_log::write_tile(&mut tx, map_id, *key, *version, data).await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// Empties the stored rasters of a map's uploads up to its checkpoint (they are in the tiles);
    /// ids, poses, times and raster hashes stay. Returns the rows compacted.
    pub async fn compact_uploads(&self, map_id: i64) -> Result<u64> {
        let mut tx = self.write_tx(Writer::Checkpoint).await?;
        let row = sqlx::query("SELECT compacted_seq, checkpoint_seq FROM maps WHERE id = $1")
            .bind(map_id)
            .fetch_one(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?;
        let (from, to): (i64, i64) = (row.get(0), row.get(1));
        if to <= from {
            tx.commit().await?;
            return Ok(0);
        }
        let done = sqlx::query(
            "UPDATE uploads SET raster = $1, raster_zstd = $2 \
             WHERE seq > $3 AND seq <= $4 AND map_id = $5",
        )
        .bind(&[][..] as &[u8])
        .bind(false)
        .bind(from)
        .bind(to)
        .bind(map_id)
        .execute(tx.conn())
        .await
        .map_err(|e| tx.fail(e))?
        .rows_affected();
        sqlx::query("UPDATE maps SET compacted_seq = $1 WHERE id = $2")
            .bind(to)
            .bind(map_id)
            .execute(tx.conn())
            .await
            .map_err(|e| tx.fail(e))?;
        tx.commit().await?;
        Ok(done)
    }

    /// Advances a map's checkpoint: every stored tile includes the uploads up to `seq`.
    pub async fn advance_checkpoint(&self, map_id: i64, seq: u64) -> Result<()> {
        let mut tx = self.write_tx(Writer::Checkpoint).await?;
        sqlx::query(
            "UPDATE maps SET checkpoint_seq = CASE WHEN checkpoint_seq < $1 THEN $1 \
             ELSE checkpoint_seq END WHERE id = $2",
        )
        .bind(seq as i64)
        .bind(map_id)
        .execute(tx.conn())
        .await
        .map_err(|e| tx.fail(e))?;
        tx.commit().await?;
        Ok(())
    }
}
