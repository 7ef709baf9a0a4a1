//! `hrmap map export` and `hrmap map import`: a server's map to a map file
//! ([`crate::formats::map_file`]) and a map file into a server as a new map.
//!
//! Export reads the map's tile list (`ListTiles`), then the tiles in batches (`GetTiles`),
//! then the list again, fetching the tiles that changed meanwhile (up to
//! [`EXPORT_ROUNDS`] rounds): exported while no uploads arrive, the file is the map as it is;
//! exported during uploads, each tile as of its last read (the command says so).
//! Import checks the file whole, then streams it (`ImportMap`) in messages of at most
//! [`IMPORT_MESSAGE_BYTES`]; the server creates the map all or nothing.

use std::collections::BTreeMap;

use hrmap_client::connection::{Bytes, CreateMap, ImportChunk, MapInfo, TileSelector};
use hrmap_client::MapConnection;
use hrmap_core::TileKey;

use crate::error::CliError;
use crate::formats::map_file::{MapFile, MapHeader};

/// Tiles per `GetTiles` during export.
const EXPORT_BATCH: usize = 64;
/// Rounds of re-reading tiles that changed during the export.
pub const EXPORT_ROUNDS: usize = 4;
/// Largest `ImportMap` message the client builds (the server's default limit is 1 MiB).
pub const IMPORT_MESSAGE_BYTES: usize = 512 << 10;

/// What an export read.
#[derive(Debug)]
pub struct Exported {
    /// The file's contents.
    pub file: MapFile,
    /// Whether tiles were still changing after the last round (uploads arriving).
    pub changing: bool,
}

/// Reads map `name` from the server into a map file.
pub async fn export_map(conn: &mut MapConnection, name: &str) -> Result<Exported, CliError> {
    let info = conn.get_map(name).await?;
    let mut tiles: BTreeMap<TileKey, (u64, Bytes)> = BTreeMap::new();
    let mut changing = true;
    for _ in 0..EXPORT_ROUNDS {
        let listed = conn.list_tiles(name).await?;
        let stale: Vec<TileKey> = listed
            .iter()
            .filter(|(k, v)| *v > 0 && tiles.get(k).is_none_or(|(have, _)| have != v))
            .map(|(k, _)| *k)
            .collect();
        if stale.is_empty() {
            changing = false;
            break;
        }
        for batch in stale.chunks(EXPORT_BATCH) {
            let have: Vec<(TileKey, u64)> = batch
                .iter()
                .filter_map(|k| tiles.get(k).map(|(v, _)| (*k, *v)))
                .collect();
            let reply = conn
                .get_tiles(name, &TileSelector::Keys(batch.to_vec()), &have)
                .await?;
            for (key, version, data) in reply.tiles {
                if version > 0 {
                    tiles.insert(key, (version, data));
                }
            }
        }
    }
    let source = serde_json::json!({
        "exported_by": "hrmap map export",
        "map": info.name,
        "uploads": info.uploads,
        "last_seq": info.last_seq,
    });
    let header = MapHeader::new(&info.name, &info.policy, tiles.len() as u64, source);
    let tiles = tiles
        .into_iter()
        .map(|(k, (v, data))| (k, v, data.to_vec()))
        .collect();
    Ok(Exported {
        file: MapFile { header, tiles },
        changing,
    })
}

/// Creates map `name` (default: the file's) on the server from `file`.
pub async fn import_map(
    conn: &mut MapConnection,
    file: &MapFile,
    name: Option<&str>,
) -> Result<MapInfo, CliError> {
    let policy = file
        .header
        .policy
        .policy()
        .map_err(|reason| CliError::Config(format!("the map file's {reason}")))?;
    let name = name.unwrap_or(&file.header.name).to_owned();
    let mut chunks = vec![ImportChunk {
        map: Some(CreateMap { name, policy }),
        tiles: Vec::new(),
    }];
    let mut bytes = 0usize;
    for (key, version, data) in &file.tiles {
        if bytes + data.len() > IMPORT_MESSAGE_BYTES && !chunks.last().unwrap().tiles.is_empty() {
            chunks.push(ImportChunk {
                map: None,
                tiles: Vec::new(),
            });
            bytes = 0;
        }
        bytes += data.len() + 24;
        chunks
            .last_mut()
            .unwrap()
            .tiles
            .push((*key, *version, Bytes::from(data.clone())));
    }
    Ok(conn.admin().import_map(chunks).await?)
}
