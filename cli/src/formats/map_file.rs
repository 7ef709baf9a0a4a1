//! The map file of `hrmap map export` and `hrmap map import` (and of the model's
//! `hrmapnet.convert_official`): one self-describing file per map, format version 1
//! (normative in docs/DESIGN.md, "Map files"):
//!
//! ```text
//! magic     8 bytes   "HRMAPMAP"
//! version   u32 LE    1
//! hlen      u32 LE    length of the header
//! header    hlen      UTF-8 JSON: format, name, policy {kind, initial, s_plus, s_minus, s_th,
//!                     v_min, v_max}, res_m, tile_px, channels, tiles (the count), source
//! tiles     N times   tx i32 LE, ty i32 LE, version u64 LE, len u32 LE, len bytes: the tile's
//!                     3 x 256 x 256 planes (channel-major, row = j, column = i), zstd
//! sha256    32 bytes  SHA-256 of every byte before it
//! ```
//!
//! Tiles are in `(tx, ty)` order, each key once. A reader refuses anything else: another
//! magic or version, a header that is not that JSON, a tile count that differs, a tile whose
//! planes do not decode to exactly 196,608 bytes or hold a value outside the policy's
//! `[v_min, v_max]`, keys out of order or repeated, a wrong checksum, bytes after it.

use std::path::Path;

use hrmap_core::{decompress_exact, Policy, PolicyKind, PolicyParams, TileKey, TILE_BYTES};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::CliError;

/// The file's first 8 bytes.
pub const MAGIC: &[u8; 8] = b"HRMAPMAP";
/// The format version this code writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// `header.format`.
pub const FORMAT_NAME: &str = "hrmap-map";
/// Largest header accepted, bytes.
const MAX_HEADER_BYTES: usize = 1 << 20;

/// A policy as the header spells it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PolicyHeader {
    /// `paper` or `hrmapnet`.
    pub kind: String,
    /// Parameters.
    pub initial: u8,
    /// S+.
    pub s_plus: u8,
    /// S-.
    pub s_minus: u8,
    /// S_th.
    pub s_th: u8,
    /// Lower clamp.
    pub v_min: u8,
    /// Upper clamp.
    pub v_max: u8,
}

/// The file's JSON header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapHeader {
    /// Always [`FORMAT_NAME`].
    pub format: String,
    /// The map's name where it came from.
    pub name: String,
    /// Its policy.
    pub policy: PolicyHeader,
    /// Pixel size, metres (0.3).
    pub res_m: f64,
    /// Tile side, pixels (256).
    pub tile_px: u32,
    /// Channel names in plane order.
    pub channels: Vec<String>,
    /// Number of tiles that follow.
    pub tiles: u64,
    /// Where the map came from: free-form (an export: the server's map and its counters; a
    /// conversion: the official map's file, city and bounds).
    pub source: serde_json::Value,
}

/// A map file in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct MapFile {
    /// Header.
    pub header: MapHeader,
    /// `(key, version, zstd planes)` in key order.
    pub tiles: Vec<(TileKey, u64, Vec<u8>)>,
}

impl PolicyHeader {
    /// The header form of `policy`.
    pub fn of(policy: &Policy) -> Self {
        let p = &policy.params;
        Self {
            kind: policy.kind.as_str().to_owned(),
            initial: p.initial,
            s_plus: p.s_plus,
            s_minus: p.s_minus,
            s_th: p.s_th,
            v_min: p.v_min,
            v_max: p.v_max,
        }
    }

    /// The policy, checked as a new map's.
    pub fn policy(&self) -> Result<Policy, String> {
        let kind = PolicyKind::parse(&self.kind).map_err(|e| format!("policy.kind: {e}"))?;
        let policy = Policy {
            kind,
            params: PolicyParams {
                initial: self.initial,
                s_plus: self.s_plus,
                s_minus: self.s_minus,
                s_th: self.s_th,
                v_min: self.v_min,
                v_max: self.v_max,
            },
        };
        policy
            .validate_for_new_map()
            .map_err(|e| format!("policy: {e}"))?;
        Ok(policy)
    }
}

impl MapHeader {
    /// A header for `tiles` tiles of map `name` with `policy`.
    pub fn new(name: &str, policy: &Policy, tiles: u64, source: serde_json::Value) -> Self {
        Self {
            format: FORMAT_NAME.into(),
            name: name.into(),
            policy: PolicyHeader::of(policy),
            res_m: hrmap_core::RES_M,
            tile_px: hrmap_core::TILE_PX as u32,
            channels: ["divider", "ped_crossing", "boundary"]
                .map(String::from)
                .to_vec(),
            tiles,
            source,
        }
    }
}

/// Encodes `file` (its tiles sorted by key first).
pub fn encode(file: &MapFile) -> Result<Vec<u8>, CliError> {
    let mut tiles: Vec<&(TileKey, u64, Vec<u8>)> = file.tiles.iter().collect();
    tiles.sort_by_key(|(k, _, _)| *k);
    let mut header = file.header.clone();
    header.tiles = tiles.len() as u64;
    let json = serde_json::to_vec(&header)?;
    let mut out = Vec::with_capacity(
        16 + json.len() + tiles.iter().map(|t| 20 + t.2.len()).sum::<usize>() + 32,
    );
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    for (key, version, data) in tiles {
        out.extend_from_slice(&key.tx.to_le_bytes());
        out.extend_from_slice(&key.ty.to_le_bytes());
        out.extend_from_slice(&version.to_le_bytes());
        out.extend_from_slice(&(data.len() as u32).to_le_bytes());
        out.extend_from_slice(data);
    }
    let digest = Sha256::digest(&out);
    out.extend_from_slice(&digest);
    Ok(out)
}

/// Reads little-endian fields off the front of a slice.
struct Reader<'a> {
    data: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        if self.data.len() - self.at < n {
            return Err(format!(
                "the file ends inside {what} (at byte {} of {})",
                self.at,
                self.data.len()
            ));
        }
        let s = &self.data[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u32(&mut self, what: &str) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    fn i32(&mut self, what: &str) -> Result<i32, String> {
        Ok(i32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    fn u64(&mut self, what: &str) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.take(8, what)?.try_into().unwrap()))
    }
}

/// Decodes and checks a map file (see the module docs for what is refused).
pub fn decode(data: &[u8]) -> Result<MapFile, String> {
    if data.len() < MAGIC.len() || &data[..MAGIC.len()] != MAGIC {
        return Err("not an HRMap map file (no HRMAPMAP magic)".into());
    }
    if data.len() < 16 + 32 {
        return Err(format!("{} bytes is too short for a map file", data.len()));
    }
    let body = &data[..data.len() - 32];
    let digest = Sha256::digest(body);
    let mut r = Reader { data: body, at: 8 };
    let version = r.u32("the format version")?;
    if version != FORMAT_VERSION {
        return Err(format!(
            "format version {version}; this hrmap reads version {FORMAT_VERSION}"
        ));
    }
    let hlen = r.u32("the header length")? as usize;
    if hlen > MAX_HEADER_BYTES {
        return Err(format!(
            "header of {hlen} bytes; at most {MAX_HEADER_BYTES}"
        ));
    }
    let header: MapHeader =
        serde_json::from_slice(r.take(hlen, "the header")?).map_err(|e| format!("header: {e}"))?;
    if header.format != FORMAT_NAME {
        return Err(format!(
            "header.format is '{}', not '{FORMAT_NAME}'",
            header.format
        ));
    }
    if header.res_m != hrmap_core::RES_M || header.tile_px != hrmap_core::TILE_PX as u32 {
        return Err(format!(
            "grid of {} m pixels and {}-pixel tiles; HRMap maps have {} m and {}",
            header.res_m,
            header.tile_px,
            hrmap_core::RES_M,
            hrmap_core::TILE_PX
        ));
    }
    let policy = header.policy.policy()?;
    // Every tile record is at least 20 bytes: a count beyond that is a lie, not an allocation.
    let remaining = (body.len() - r.at) as u64;
    if header.tiles > remaining / 20 {
        return Err(format!(
            "header.tiles is {} but the file holds at most {} tile records",
            header.tiles,
            remaining / 20
        ));
    }
    let mut tiles = Vec::with_capacity(header.tiles as usize);
    let mut last: Option<TileKey> = None;
    for n in 0..header.tiles {
        let what = format!("tile record {n}");
        let key = TileKey::new(r.i32(&what)?, r.i32(&what)?);
        let version = r.u64(&what)?;
        let len = r.u32(&what)? as usize;
        let planes = r.take(len, &what)?;
        if last.is_some_and(|l| l >= key) {
            return Err(format!(
                "tile {key} (record {n}) is out of order or repeated: tiles are in (tx, ty) order, each once"
            ));
        }
        last = Some(key);
        let tile = decompress_exact(planes, TILE_BYTES, "zstd tile")
            .map_err(|e| format!("tile {key}: {e}"))?;
        let (lo, hi) = (policy.params.v_min, policy.params.v_max);
        if let Some(v) = tile.iter().find(|&&v| v < lo || v > hi) {
            return Err(format!(
                "tile {key} holds the value {v}, outside the policy's [{lo}, {hi}]"
            ));
        }
        tiles.push((key, version, planes.to_vec()));
    }
    if r.at != body.len() {
        return Err(format!(
            "{} bytes after the last tile record before the checksum",
            body.len() - r.at
        ));
    }
    if data[data.len() - 32..] != digest[..] {
        return Err("the SHA-256 checksum does not match: the file is damaged".into());
    }
    Ok(MapFile { header, tiles })
}

/// Reads and checks a map file.
pub fn read(path: &Path) -> Result<MapFile, CliError> {
    let data = std::fs::read(path).map_err(|source| CliError::Io {
        path: path.display().to_string(),
        source,
    })?;
    decode(&data).map_err(|reason| CliError::BadFile {
        path: path.display().to_string(),
        reason,
    })
}

/// Writes a map file whole or not at all: to a temporary file beside `path`, synced, then
/// renamed over it.
pub fn write(path: &Path, file: &MapFile) -> Result<(), CliError> {
    use std::io::Write;
    let bytes = encode(file)?;
    let io = |source| CliError::Io {
        path: path.display().to_string(),
        source,
    };
    let tmp = path.with_extension("partial");
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(&bytes).map_err(io)?;
    f.sync_all().map_err(io)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrmap_core::Tile;

    fn sample() -> MapFile {
        let mut t = Tile::filled(0);
        t.as_mut_bytes()[5] = 200;
        MapFile {
            header: MapHeader::new("m", &Policy::paper(), 2, serde_json::json!({"x": 1})),
            tiles: vec![
                (TileKey::new(-1, 3), 7, t.encode_zstd(3)),
                (TileKey::new(0, 0), 9, Tile::filled(30).encode_zstd(3)),
            ],
        }
    }

    #[test]
    fn a_file_round_trips() {
        let file = sample();
        assert_eq!(decode(&encode(&file).unwrap()).unwrap(), file);
    }

    #[test]
    fn damaged_and_malformed_files_are_refused() {
        let good = encode(&sample()).unwrap();
        let refused = |bytes: &[u8], why: &str| {
            let e = decode(bytes).unwrap_err();
            assert!(e.contains(why), "expected '{why}', got '{e}'");
        };
        refused(b"HRMAPNOT........", "magic");
        let mut v2 = good.clone();
        v2[8] = 2;
        refused(&v2, "format version 2");
        let mut flipped = good.clone();
        let n = flipped.len() - 40;
        flipped[n] ^= 1;
        assert!(decode(&flipped).is_err());
        let mut sum = good.clone();
        let n = sum.len() - 1;
        sum[n] ^= 1;
        refused(&sum, "checksum");
        refused(&good[..good.len() - 33], "");
        let mut extra = good[..good.len() - 32].to_vec();
        extra.push(0);
        let d = Sha256::digest(&extra);
        extra.extend_from_slice(&d);
        refused(&extra, "after the last tile record");
        // Out of range for the policy, repeated keys.
        let mut bad = sample();
        bad.header.policy = PolicyHeader::of(&Policy::hrmapnet());
        refused(&encode(&bad).unwrap(), "outside the policy's [2, 240]");
        let mut twice = sample();
        twice.tiles[1].0 = twice.tiles[0].0;
        refused(&encode(&twice).unwrap(), "out of order or repeated");
        let mut lie = sample();
        lie.tiles.truncate(1);
        let mut bytes = encode(&lie).unwrap();
        // Claim 10^9 tiles: refused before any allocation.
        let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let header = String::from_utf8(bytes[16..16 + hlen].to_vec()).unwrap();
        let header = header.replace("\"tiles\":1", "\"tiles\":999999999");
        let mut forged = bytes[..12].to_vec();
        forged.extend_from_slice(&(header.len() as u32).to_le_bytes());
        forged.extend_from_slice(header.as_bytes());
        forged.extend_from_slice(&bytes[16 + hlen..bytes.len() - 32]);
        let d = Sha256::digest(&forged);
        forged.extend_from_slice(&d);
        refused(&forged, "holds at most");
        bytes.clear();
    }
}
