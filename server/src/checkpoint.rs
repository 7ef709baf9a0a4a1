//! Checkpoints: periodically write the tiles changed since the last checkpoint and advance each
//! map's `checkpoint_seq`, which bounds the replay at the next start.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::watch;

use crate::error::Result;
use crate::metrics::Metrics;
use crate::state::Registry;
use crate::store::Store;

/// Tiles per checkpoint transaction: small, so upload commits interleave with a checkpoint
/// instead of waiting for all of it.
const TILES_PER_TRANSACTION: usize = 8;

/// Writes one checkpoint of every map. Every upload with `seq <= merged_seq` (read first) is in
/// the tiles collected after it, so once they are all stored the map's checkpoint can advance to
/// it. A crash between the tile transactions and the advance leaves some tiles newer than the
/// checkpoint, which replay handles (it skips uploads at or below a tile's version).
pub async fn checkpoint_all(
    store: &Store,
    registry: &Registry,
    merged_seq: &AtomicU64,
    metrics: &Metrics,
    compact: bool,
) -> Result<usize> {
    let watermark = merged_seq.load(Ordering::Acquire);
    let mut written = 0;
    for map in registry.all() {
        for chunk in map.dirty_tiles().chunks(TILES_PER_TRANSACTION) {
            let cells = chunk.to_vec();
            let encoded = tokio::task::spawn_blocking(move || {
                cells
                    .into_iter()
                    .map(|(key, cell)| {
                        let (version, zstd) = cell.zstd();
                        (key, version, zstd, cell)
                    })
                    .collect::<Vec<_>>()
            })
            .await
            .expect("tile encoding panicked");
            let rows: Vec<_> = encoded
                .iter()
                .map(|(k, v, z, _)| (*k, *v, z.clone()))
                .collect();
            store.write_tiles(map.id, &rows).await?;
            for (_, version, _, cell) in &encoded {
                cell.mark_persisted(*version);
            }
            written += rows.len();
        }
        store.advance_checkpoint(map.id, watermark).await?;
        if compact {
            store.compact_uploads(map.id).await?;
        }
    }
    metrics
        .tiles_checkpointed
        .fetch_add(written as u64, Ordering::Relaxed);
    Ok(written)
}

/// Runs checkpoints every `interval` until `stop` flips, then writes a final one; with `compact`,
/// each checkpoint also empties the rasters of the uploads it covers.
pub async fn checkpoint_loop(
    store: Store,
    registry: Arc<Registry>,
    merged_seq: Arc<AtomicU64>,
    metrics: Arc<Metrics>,
    interval: Duration,
    compact: bool,
    mut stop: watch::Receiver<bool>,
) {
    loop {
        tokio::select! {
            _ = tokio::time::sleep(interval) => {}
            _ = stop.changed() => break,
        }
        if let Err(e) = checkpoint_all(&store, &registry, &merged_seq, &metrics, compact).await {
            tracing::warn!(error = %e, "checkpoint failed; will retry");
        }
    }
    match checkpoint_all(&store, &registry, &merged_seq, &metrics, compact).await {
        Ok(n) => tracing::info!(tiles = n, "final checkpoint written"),
        Err(e) => {
            tracing::error!(error = %e, "final checkpoint failed; the upload log still has every upload")
        }
    }
}
