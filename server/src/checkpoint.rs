//! Checkpoints: periodically write the tiles changed since the last checkpoint and advance each
//! map's `checkpoint_seq`, which bounds the replay at the next start.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hrmap_core::TileKey;
use hrmap_proto::Bytes;
use tokio::sync::watch;

use crate::error::Result;
use crate::fatal::Fatal;
use crate::metrics::Metrics;
use crate::state::{MapState, Registry, TileCell};
use crate::store::Store;

/// Tiles per checkpoint transaction: small, so upload commits interleave with a checkpoint
/// instead of waiting for all of it.
const TILES_PER_TRANSACTION: usize = 8;

/// Writes one checkpoint: for every map merged into since its last checkpoint (the registry's
/// change queue), the tiles it changed, then its watermark. Maps and tiles that did not change
/// cost nothing (not even a visit), so an idle server is idle whatever the number of maps.
///
/// Every upload with `seq <= merged_seq` (read first) is in the tiles collected after it, so
/// once they are all stored the map's checkpoint can advance to it. A crash between the tile
/// transactions and the advance leaves some tiles newer than the checkpoint, which replay
/// handles (it skips uploads at or below a tile's version). A failed transaction gives its
/// tiles back to the map's work list for the next checkpoint.
pub async fn checkpoint_all(
    store: &Store,
    registry: &Registry,
    merged_seq: &AtomicU64,
    metrics: &Metrics,
    compact: bool,
) -> Result<usize> {
    let watermark = merged_seq.load(Ordering::Acquire);
    let mut written = 0;
    let maps = registry.take_changed();
    for (n, map) in maps.iter().enumerate() {
        let keys = map.take_dirty();
        let advance = map.last_seq() > map.checkpoint_seq();
        let compact_due = compact && map.checkpoint_seq() > map.compacted_seq();
        if keys.is_empty() && !advance && !compact_due {
            continue;
        }
        match checkpoint_map(store, map, keys, watermark, advance, compact).await {
            Ok(tiles) => written += tiles,
            Err(e) => {
                // This map and the ones not reached yet stay on the work list.
                for m in &maps[n..] {
                    m.enqueue();
                }
                return Err(e);
            }
        }
    }
    metrics.tiles_checkpointed.inc_by(written as u64);
    Ok(written)
}

/// Tiles compressed at their current versions: `(key, version, zstd planes, cell)`.
pub type EncodedTiles = Vec<(TileKey, u64, Bytes, Arc<TileCell>)>;

/// Compresses `cells` at their current versions (blocking work; each once per version).
pub fn encode_cells(cells: Vec<(TileKey, Arc<TileCell>)>) -> EncodedTiles {
    cells
        .into_iter()
        .map(|(key, cell)| {
            let (version, zstd) = cell.zstd();
            (key, version, zstd, cell)
        })
        .collect()
}

/// Writes encoded tiles of map `map_id` in one transaction, then records each version as
/// stored (checkpoints, and evictions under a tile bound).
pub async fn write_encoded(store: &Store, map_id: i64, encoded: &EncodedTiles) -> Result<()> {
    let rows: Vec<_> = encoded
        .iter()
        .map(|(k, v, z, _)| (*k, *v, z.clone()))
        .collect();
    store.write_tiles(map_id, &rows).await?;
    for (_, version, _, cell) in encoded {
        cell.mark_persisted(*version);
    }
    Ok(())
}

/// One map's checkpoint; returns the tiles written.
async fn checkpoint_map(
    store: &Store,
    map: &Arc<MapState>,
    keys: Vec<TileKey>,
    watermark: u64,
    advance: bool,
    compact: bool,
) -> Result<usize> {
    let mut written = 0;
    for (n, chunk) in keys.chunks(TILES_PER_TRANSACTION).enumerate() {
        // Looked up chunk by chunk: a tile evicted meanwhile was written by its eviction, and
        // is not kept in memory by this checkpoint.
        let chunk_cells: Vec<_> = map
            .peek_cells(chunk.iter().copied())
            .into_iter()
            .filter(|(_, c)| c.is_dirty())
            .collect();
        if chunk_cells.is_empty() {
            continue;
        }
        let encoded = tokio::task::spawn_blocking(move || encode_cells(chunk_cells))
            .await
            .expect("tile encoding panicked");
        if let Err(e) = write_encoded(store, map.id, &encoded).await {
            map.restore_dirty(keys[n * TILES_PER_TRANSACTION..].iter().copied());
            return Err(e);
        }
        written += encoded.len();
    }
    if advance {
        store.advance_checkpoint(map.id, watermark).await?;
        map.set_checkpoint_seq(watermark);
    }
    if compact && map.checkpoint_seq() > map.compacted_seq() {
        let upto = map.checkpoint_seq();
        store.compact_uploads(map.id).await?;
        map.set_compacted_seq(upto);
    }
    Ok(written)
}

/// When checkpoints run and whether they compact the upload log.
#[derive(Debug, Clone, Copy)]
pub struct CheckpointConfig {
    /// Time between checks whether a checkpoint is due.
    pub interval: Duration,
    /// A checkpoint is due once this many uploads merged since the last one (at least 1)...
    pub uploads: u64,
    /// ... or once this long passed since the last one.
    pub max_interval: Duration,
    /// Each checkpoint also empties the rasters of the uploads it covers.
    pub compact: bool,
}

impl CheckpointConfig {
    /// Whether a checkpoint is due `elapsed` after the last one, `merged` uploads later (one
    /// with nothing to write visits nothing).
    fn due(&self, merged: u64, elapsed: Duration) -> bool {
        merged >= self.uploads.max(1) || elapsed >= self.max_interval
    }
}

/// Every `interval`, writes a checkpoint when one is due ([`CheckpointConfig::due`]: the
/// uploads a restart would replay are bounded in number and in age), until `stop` flips, then
/// writes a final one. A checkpoint rewrites every tile changed since the last, so on a map
/// that a fleet changes everywhere a little at a time, checkpoints spaced by uploads instead of
/// by time compress and store each tile once for many uploads. Once `fatal` is raised no
/// checkpoint is written: the map in memory may lack a batch that is on disk, and a checkpoint
/// past it would make the next start skip that batch.
pub async fn checkpoint_loop(
    store: Store,
    registry: Arc<Registry>,
    merged_seq: Arc<AtomicU64>,
    metrics: Arc<Metrics>,
    config: CheckpointConfig,
    fatal: Fatal,
    mut stop: watch::Receiver<bool>,
) {
    // The first checkpoint comes at the first interval: it covers what recovery replayed.
    let mut last: Option<(Instant, u64)> = None;
    loop {
        tokio::select! {
            _ = tokio::time::sleep(config.interval) => {}
            _ = crate::listener::stopped(&mut stop) => break,
        }
        if fatal.is_raised() {
            return;
        }
        let seq = merged_seq.load(Ordering::Acquire);
        if last.is_some_and(|(at, s)| !config.due(seq.saturating_sub(s), at.elapsed())) {
            continue;
        }
        match checkpoint_all(&store, &registry, &merged_seq, &metrics, config.compact).await {
            // Everything up to `seq` (read before) is in what it wrote.
            Ok(_) => last = Some((Instant::now(), seq)),
            Err(e) => tracing::warn!(error = %e, "checkpoint failed; will retry"),
        }
    }
    if fatal.is_raised() {
        return;
    }
    match checkpoint_all(&store, &registry, &merged_seq, &metrics, config.compact).await {
        Ok(n) => tracing::info!(tiles = n, "final checkpoint written"),
        Err(e) => {
            tracing::error!(error = %e, "final checkpoint failed; the upload log still has every upload")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_checkpoint_is_due_after_enough_uploads_or_time() {
        let config = CheckpointConfig {
            interval: Duration::from_secs(1),
            uploads: 100,
            max_interval: Duration::from_secs(60),
            compact: false,
        };
        assert!(!config.due(0, Duration::from_secs(1)));
        assert!(!config.due(99, Duration::from_secs(59)));
        assert!(config.due(100, Duration::from_secs(1)));
        assert!(config.due(1, Duration::from_secs(60)));
        assert!(config.due(0, Duration::from_secs(61)));
        // 0 uploads is taken as 1: every interval that merged any.
        let every = CheckpointConfig {
            uploads: 0,
            ..config
        };
        assert!(!every.due(0, Duration::from_secs(1)));
        assert!(every.due(1, Duration::ZERO));
    }
}
