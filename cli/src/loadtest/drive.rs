//! A simulated vehicle of `--upload-strategy compact`: it drives its route at its speed, a
//! frame every metre, fuses each frame with the vehicle library's compactor, and every 200 m
//! (`--compact-every-m`) driven refreshes the tiles the stretch reached (as its cache holds them for its priors)
//! and sends what the compactor leaves, encoded by the library (the payloads vehicles send).

use std::collections::{BTreeSet, HashMap};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use hrmap_client::connection::{TileSelector, UploadRequest};
use hrmap_client::upload::{CompactConfig, Compactor, Fusion};
use hrmap_core::{decode_raster_payload, footprint_tiles, PixelMasks, Tile, TileKey, TileSource};
use tokio::sync::Semaphore;
use tokio::time::Instant;

use super::run::{now_ns, Shared, STEP_M};
use crate::error::{CliError, Result};

/// Most tiles one refresh asks for (the server's bound per GetTiles).
const TILES_PER_READ: usize = 256;

/// The tiles a vehicle holds, with their versions.
#[derive(Default)]
struct Held(HashMap<TileKey, (u64, Tile)>);

impl TileSource for Held {
    fn tile(&self, key: TileKey) -> Option<&Tile> {
        self.0.get(&key).map(|(_, t)| t)
    }
}

impl Held {
    fn version(&self, key: TileKey) -> u64 {
        self.0.get(&key).map_or(0, |(v, _)| *v)
    }
}

/// Drives vehicle `v` until the end of the run (see the module docs).
pub(super) async fn drive(
    shared: Arc<Shared>,
    v: usize,
    fusion: Fusion,
    in_flight: Arc<Semaphore>,
) -> Result<()> {
    let speed = shared
        .options
        .speed_mps
        .ok_or_else(|| CliError::Config("compact uploads need --speed-mps".into()))?;
    let interval = Duration::from_secs_f64(STEP_M / speed);
    let phase = interval.mul_f64(v as f64 / shared.options.vehicles as f64);
    let defaults = CompactConfig::default();
    let config = CompactConfig {
        fusion,
        every_m: shared.options.compact_every_m.unwrap_or(defaults.every_m),
        ..defaults
    };
    let mut compactor = Compactor::new(shared.policy, config)?;
    let mut held = Held::default();
    let mut reached: BTreeSet<TileKey> = BTreeSet::new();
    let route = shared.routes[v % shared.routes.len()].clone();
    let offset = (v / shared.routes.len()) * 37;
    let mut conn = shared.conn(v);
    for f in 0u64.. {
        let at = shared.start + phase + interval.mul_f64(f as f64);
        if at >= shared.end {
            break;
        }
        tokio::time::sleep_until(at).await;
        let lag_us = Instant::now().saturating_duration_since(at).as_micros() as u64;
        shared.max_lag_us.fetch_max(lag_us, Ordering::Relaxed);
        let i = (offset + f as usize) % route.poses.len();
        let pose = route.poses[i];
        let masks = PixelMasks::from_packed(&decode_raster_payload(&route.payloads[i], true)?)?;
        compactor.add_frame(&pose, &masks, now_ns());
        reached.extend(footprint_tiles(&pose));
        shared.drove(at);
        if !compactor.due() {
            continue;
        }
        let keys: Vec<TileKey> = std::mem::take(&mut reached).into_iter().collect();
        for chunk in keys.chunks(TILES_PER_READ) {
            let have: Vec<(TileKey, u64)> = chunk
                .iter()
                .filter_map(|k| held.0.get(k).map(|(v, _)| (*k, *v)))
                .collect();
            let selector = TileSelector::Keys(chunk.to_vec());
            // A refresh that fails leaves the tiles as held (the vehicle drives on).
            if let Ok(reply) = conn.get_tiles(&shared.options.map, &selector, &have).await {
                for (key, version, zstd) in reply.tiles {
                    if let Ok(tile) = Tile::decode_zstd(&zstd) {
                        held.0.insert(key, (version, tile));
                    }
                }
            }
        }
        let pending = compactor.take_versioned(&held, &|k| held.version(k));
        for p in pending {
            let k = {
                let mut sent = shared.compact[v].lock().unwrap_or_else(|e| e.into_inner());
                let k = sent.len() as u64;
                sent.push(UploadRequest {
                    map: shared.options.map.clone(),
                    vehicle_id: format!("loadtest-v{v}"),
                    upload_id: format!("{}-v{v}-{k}", shared.run_id),
                    timestamp_ns: p.timestamp_ns,
                    pose: p.pose,
                    raster: p.update.encode(config.zstd_level).into(),
                    zstd: true,
                    compact: true,
                });
                k
            };
            let Ok(permit) = in_flight.clone().acquire_owned().await else {
                return Ok(());
            };
            let shared = shared.clone();
            tokio::spawn(async move {
                shared.send(v, k, Instant::now()).await;
                drop(permit);
            });
        }
    }
    Ok(())
}
