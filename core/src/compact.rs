//! Compact uploads (DESIGN.md "Compact uploads"). A vehicle fuses a run of its frames into
//! one [`FusedOp`] per pixel and channel of every tile they touch ([`FusedTile`]: exact, its
//! result on any value a map can hold is that of the frames' updates applied one by one),
//! leaves out the pixels whose operation would not change the value it holds for them, and
//! sends the rest as [`CompactUpdate`]: per tile a palette of at most 256 operations and one
//! palette index per pixel and channel, the indices either plain (format 1) or range-coded
//! under a context model (format 2, [`crate::compact_code`]), zstd-compressed.

use crate::compact_code;
use crate::footprint::{self, FootprintPose};
use crate::merge::TileWindow;
use crate::tile_index::TileIndex;
use crate::{
    codec, CoreError, FusedOp, PixelMasks, Policy, Pose2, Tile, TileKey, CHANNELS, TILE_BYTES,
    TILE_PLANE,
};

/// The format byte of a body whose indices are plain bytes.
pub const COMPACT_FORMAT: u8 = 1;
/// The format byte of a body whose indices are all range-coded
/// ([`CompactUpdate::encode_coded`]).
pub const COMPACT_FORMAT_CODED: u8 = 2;
/// The format byte of a body that codes only its listed pixels (those whose index is not 0),
/// each tile's count of them in its header: what [`CompactUpdate::encode`] writes, and what
/// costs the server in proportion to what the update changes.
pub const COMPACT_FORMAT_LISTED: u8 = 3;
/// The decode cost of one tile of a compact update beyond its runs and pixels, in
/// [cost units](CompactUpdate::cost) (zeroing its indices and scanning them when it applies).
pub const TILE_COST: u64 = 128;
/// Most tiles in one compact update (a vehicle sends more as several uploads).
pub const MAX_COMPACT_TILES: usize = 16;
/// Most operations in one tile's palette.
pub const MAX_PALETTE: usize = 256;
/// Bytes of a tile's header in the body: `tx`, `ty` (i32), palette length (u16).
const TILE_HEADER: usize = 10;
/// Bytes of one palette entry: `add` (i16), `lo`, `hi`.
const OP_BYTES: usize = 4;
/// The largest body a compact update can have (the decompression bound).
pub const MAX_COMPACT_BODY: usize =
    2 + MAX_COMPACT_TILES * (TILE_HEADER + MAX_PALETTE * OP_BYTES + TILE_BYTES);
/// Bytes of format 3's per-tile counts of runs and of listed pixels (u32 each), after the
/// palette.
const LISTED_BYTES: usize = 8;
/// Listed pixels of format 3 per cost unit (writing and applying a pixel of a run costs about
/// that fraction of decoding a run).
pub const LISTED_PER_UNIT: u64 = 64;
/// Most bytes the range coder can spend on one run of format 3 (at most 84 binary decisions,
/// each at most 16 bits, with room to spare).
const MAX_RUN_BYTES: usize = 192;
/// Bytes the range coder adds to any stream (its first byte and flush).
const STREAM_FLUSH_BYTES: usize = 5;

/// The operation that leaves every value of `policy`'s range unchanged: `(0, v_min, v_max)`.
pub fn identity_op(policy: &Policy) -> FusedOp {
    FusedOp {
        add: 0,
        lo: policy.params.v_min,
        hi: policy.params.v_max,
    }
}

/// One tile's fused operations, `[3, 256, 256]` in the tile layout ([`Tile::index`]).
#[derive(Clone, PartialEq, Eq)]
pub struct FusedTile {
    ops: Box<[FusedOp]>,
}

impl std::fmt::Debug for FusedTile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedTile").finish_non_exhaustive()
    }
}

impl FusedTile {
    /// Every pixel at `policy`'s identity ([`identity_op`]).
    pub fn new(policy: &Policy) -> Self {
        Self {
            ops: vec![identity_op(policy); TILE_BYTES].into_boxed_slice(),
        }
    }

    /// The operations, [`Tile::index`] order.
    pub fn ops(&self) -> &[FusedOp] {
        &self.ops
    }

    /// Mutable operations, [`Tile::index`] order.
    pub fn ops_mut(&mut self) -> &mut [FusedOp] {
        &mut self.ops
    }

    /// Composes one frame of `policy` (the window at `pose` with local values `masks`) after
    /// the operations held: each pixel the update of DESIGN.md's inverse mapping reaches
    /// (the same pixels and local cells as [`crate::merge_into_tile`]) gets the frame's hit
    /// or miss operation per channel. Returns the pixels reached.
    pub fn fuse_window(
        &mut self,
        key: TileKey,
        pose: &Pose2,
        masks: &PixelMasks,
        policy: &Policy,
    ) -> usize {
        let ops = [
            FusedOp::of_update(policy, false),
            FusedOp::of_update(policy, true),
        ];
        let mut reached = 0;
        visit_window(key, pose, masks, |n, seen| {
            let slot = &mut self.ops[n];
            *slot = slot.then(ops[usize::from(seen)]);
            reached += 1;
        });
        reached / CHANNELS
    }

    /// Applies the operations to `tile` in place.
    pub fn apply(&self, tile: &mut Tile) {
        for (v, op) in tile.as_mut_bytes().iter_mut().zip(self.ops.iter()) {
            *v = op.apply(*v);
        }
    }
}

/// Calls `visit(n, seen)` for each pixel and channel of tile `key` that the window at `pose`
/// reaches (DESIGN.md's inverse mapping, as [`crate::merge_into_tile`]): `n` its
/// [`Tile::index`], `seen` its local value in `masks`.
pub fn visit_window(
    key: TileKey,
    pose: &Pose2,
    masks: &PixelMasks,
    mut visit: impl FnMut(usize, bool),
) {
    let masks = masks.padded();
    reach(key, pose, |local, pixel| {
        let m = masks[local];
        for k in 0..CHANNELS {
            visit(k * TILE_PLANE + pixel, m >> k & 1 == 1);
        }
    });
}

/// Calls `visit(pixel)` once for each pixel of tile `key` that the window at `pose` reaches
/// (the pixels [`visit_window`] visits, whatever the masks), `pixel` its index in one channel's
/// plane (`jl * 256 + il`, [`Tile::index`] of channel 0).
pub fn window_reach(key: TileKey, pose: &Pose2, mut visit: impl FnMut(usize)) {
    reach(key, pose, |_, pixel| visit(pixel));
}

/// The inverse mapping's walk over tile `key` for the window at `pose`: `visit(local, pixel)`
/// with the padded local cell and the in-plane pixel index.
fn reach(key: TileKey, pose: &Pose2, mut visit: impl FnMut(usize, usize)) {
    let Some(win) = TileWindow::new(key, pose) else {
        return;
    };
    let (ti0, tj0) = (key.i0(), key.j0());
    for j in win.j_lo..=win.j_hi {
        let Some((dy, ia, ib)) = win.row_run(j) else {
            continue;
        };
        for i in ia..=ib {
            let Some(local) = win.exact_local(i, dy) else {
                continue;
            };
            let (il, jl) = ((i - ti0) as usize, (j - tj0) as usize);
            visit(local, Tile::index(0, il, jl));
        }
    }
}

/// One tile of a compact update: a palette and one index per pixel and channel.
#[derive(Clone, PartialEq, Eq)]
pub struct CompactTile {
    /// The tile.
    pub key: TileKey,
    /// 1 to [`MAX_PALETTE`] operations.
    pub palette: Vec<FusedOp>,
    /// A palette index per pixel and channel, [`Tile::index`] order.
    pub index: TileIndex,
}

impl std::fmt::Debug for CompactTile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CompactTile")
            .field("key", &self.key)
            .field("palette", &self.palette.len())
            .finish_non_exhaustive()
    }
}

impl CompactTile {
    /// Applies the tile's operations to `tile` in place. When the operation of index 0
    /// leaves the tile's values as they are (a clamp they are already within, as the identity
    /// on the map's range is), only the listed pixels are visited: with runs, the work is what
    /// they list plus one scan of the values for their range (none for `(0, 0, 255)`).
    pub fn apply(&self, tile: &mut Tile) {
        let first = self.palette[0];
        let values = tile.as_mut_bytes();
        let first_is_identity = first.add == 0
            && (first.lo == 0 && first.hi == 255 || {
                let (min, max) = values
                    .iter()
                    .fold((u8::MAX, u8::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
                first.lo <= min && max <= first.hi
            });
        match &self.index {
            TileIndex::Runs(runs) => {
                let mut next = 0usize;
                for r in runs {
                    let (start, end) = (r.start as usize, (r.start + r.len) as usize);
                    if !first_is_identity {
                        for v in &mut values[next..start] {
                            *v = first.apply(*v);
                        }
                    }
                    let op = self.palette[usize::from(r.index)];
                    for v in &mut values[start..end] {
                        *v = op.apply(*v);
                    }
                    next = end;
                }
                if !first_is_identity {
                    for v in &mut values[next..] {
                        *v = first.apply(*v);
                    }
                }
            }
            TileIndex::Dense(index) => {
                const CHUNK: usize = 64;
                for (v, n) in values.chunks_mut(CHUNK).zip(index.chunks(CHUNK)) {
                    if first_is_identity && n.iter().fold(0u8, |a, &b| a | b) == 0 {
                        continue;
                    }
                    for (v, &n) in v.iter_mut().zip(n) {
                        *v = self.palette[usize::from(n)].apply(*v);
                    }
                }
            }
        }
    }

    /// Its listed pixels: those whose index is not 0.
    pub fn listed(&self) -> usize {
        self.index.listed()
    }

    /// Writes the tile's header: `tx`, `ty`, the palette's length and entries.
    fn write_header(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.key.tx.to_le_bytes());
        out.extend_from_slice(&self.key.ty.to_le_bytes());
        out.extend_from_slice(&(self.palette.len() as u16).to_le_bytes());
        for op in &self.palette {
            out.extend_from_slice(&op.add.to_le_bytes());
            out.push(op.lo);
            out.push(op.hi);
        }
    }

    /// The operation of channel `k` at in-tile column `il`, row `jl`.
    pub fn op(&self, k: usize, il: usize, jl: usize) -> FusedOp {
        self.palette[usize::from(self.index.get(Tile::index(k, il, jl)))]
    }

    /// `fused` as compact tiles of at most [`MAX_PALETTE`] operations each (several when it
    /// holds more distinct operations; applied in order they give `fused`'s result, since each
    /// pixel's operation is in exactly one of them and the others hold `identity` there).
    /// Each operation is listed in its canonical form on `identity`'s range
    /// ([`FusedOp::canonical`]; the same function there), and those equal to `identity` are
    /// not listed; none when every operation is.
    pub fn from_fused(key: TileKey, fused: &FusedTile, identity: FusedOp) -> Vec<CompactTile> {
        let mut out: Vec<CompactTile> = Vec::new();
        let mut place: std::collections::HashMap<FusedOp, (usize, u8)> =
            std::collections::HashMap::new();
        for (n, &op) in fused.ops().iter().enumerate() {
            let op = op.canonical(identity.lo, identity.hi);
            if op == identity {
                continue;
            }
            let (layer, slot) = match place.get(&op) {
                Some(&p) => p,
                None => {
                    if out.last().is_none_or(|t| t.palette.len() == MAX_PALETTE) {
                        out.push(CompactTile {
                            key,
                            palette: vec![identity],
                            index: TileIndex::Dense(vec![0u8; TILE_BYTES].into_boxed_slice()),
                        });
                    }
                    let layer = out.len() - 1;
                    let tile = &mut out[layer];
                    tile.palette.push(op);
                    let p = (layer, (tile.palette.len() - 1) as u8);
                    place.insert(op, p);
                    p
                }
            };
            if let TileIndex::Dense(index) = &mut out[layer].index {
                index[n] = slot;
            }
        }
        for t in &mut out {
            t.sort_palette();
        }
        out
    }

    /// Orders the palette after its first entry (the identity, as [`Self::from_fused`] lists
    /// it) by use, most used first (ties in listed order), and renumbers the indices: the same
    /// function per pixel, and what format 2's context model codes best.
    fn sort_palette(&mut self) {
        let TileIndex::Dense(index) = &mut self.index else {
            return;
        };
        if self.palette.len() < 3 {
            return;
        }
        let mut uses = vec![0usize; self.palette.len()];
        for &n in index.iter() {
            uses[usize::from(n)] += 1;
        }
        let mut order: Vec<usize> = (0..self.palette.len()).collect();
        order[1..].sort_by_key(|&e| std::cmp::Reverse(uses[e]));
        let mut renumber = vec![0u8; self.palette.len()];
        for (new, &old) in order.iter().enumerate() {
            renumber[old] = new as u8;
        }
        self.palette = order.iter().map(|&e| self.palette[e]).collect();
        for n in index.iter_mut() {
            *n = renumber[usize::from(*n)];
        }
    }
}

/// What a compact payload costs to decode and apply ([`CompactUpdate::cost`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CompactCost {
    /// Tiles it lists (each [`TILE_COST`] of the units).
    pub tiles: usize,
    /// Cost units in all.
    pub units: u64,
}

/// Cost units beyond its tiles' fixed cost any compact upload may have, whatever its size
/// (DESIGN.md "What a compact update may cost").
pub const COST_FLOOR: u64 = 4096;
/// Cost units beyond its tiles' fixed cost a compact upload may have per byte of its payload
/// (as sent, compressed), beyond the floor: what keeps a server's work per byte received
/// small.
pub const COST_PER_BYTE: u64 = 64;

impl CompactCost {
    /// The units beyond the tiles' fixed cost: what its runs and pixels cost.
    pub fn beyond_tiles(&self) -> u64 {
        self.units - self.tiles as u64 * TILE_COST
    }

    /// The most units beyond its tiles' a payload of `payload_len` bytes may have.
    pub fn bound(payload_len: usize) -> u64 {
        COST_FLOOR.saturating_add(COST_PER_BYTE.saturating_mul(payload_len as u64))
    }

    /// Whether a payload of `payload_len` bytes with this cost is within the per-request
    /// bound ([`Self::bound`]).
    pub fn within_bound(&self, payload_len: usize) -> bool {
        self.beyond_tiles() <= Self::bound(payload_len)
    }
}

/// A compact upload's content: tiles applied in the order listed (a key may repeat).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct CompactUpdate {
    /// 1 to [`MAX_COMPACT_TILES`] tiles.
    pub tiles: Vec<CompactTile>,
    /// Poses of some of the frames fused (at most [`crate::MAX_FOOTPRINT_POSES`], each able to
    /// precede the next): format 2 codes the indices knowing where their windows reached.
    /// It changes what the update costs, not what it does; format 1 does not carry it.
    pub footprint: Vec<FootprintPose>,
}

impl CompactUpdate {
    /// The tiles it updates, each once, in first-listed order.
    pub fn keys(&self) -> Vec<TileKey> {
        let mut keys: Vec<TileKey> = Vec::with_capacity(self.tiles.len());
        for t in &self.tiles {
            if !keys.contains(&t.key) {
                keys.push(t.key);
            }
        }
        keys
    }

    /// Applies its tiles at `key` to `tile`, in order; whether any is listed.
    pub fn apply_to_tile(&self, tile: &mut Tile, key: TileKey) -> bool {
        let mut listed = false;
        for t in self.tiles.iter().filter(|t| t.key == key) {
            t.apply(tile);
            listed = true;
        }
        listed
    }

    /// Checks the update against `policy`: every palette operation keeps values within
    /// `[v_min, v_max]` (`v_min <= lo <= hi <= v_max`). For `fresh`, every operation is also
    /// a vote or nothing (`add` of +1, -1 or 0, read by its sign), and index 0 is nothing
    /// (`add = 0`).
    pub fn check_policy(&self, policy: &Policy) -> Result<(), CoreError> {
        let (v_min, v_max) = (policy.params.v_min, policy.params.v_max);
        if policy.kind == crate::PolicyKind::Fresh {
            for (n, t) in self.tiles.iter().enumerate() {
                let bad = t
                    .palette
                    .iter()
                    .enumerate()
                    .find(|(i, op)| op.add.abs() > 1 || *i == 0 && op.add != 0);
                if let Some((i, op)) = bad {
                    return Err(CoreError::InvalidCompact(format!(
                        "tile {n} ({}, {}): operation {i} ({}, {}, {}) is not a vote of the \
                         fresh rule (a shift of +1, -1 or, first in the palette, 0)",
                        t.key.tx, t.key.ty, op.add, op.lo, op.hi
                    )));
                }
            }
        }
        for (n, t) in self.tiles.iter().enumerate() {
            if let Some(op) = t.palette.iter().find(|op| op.lo < v_min || op.hi > v_max) {
                return Err(CoreError::InvalidCompact(format!(
                    "tile {n} ({}, {}): operation ({}, {}, {}) leaves the policy's range \
                     [{v_min}, {v_max}]",
                    t.key.tx, t.key.ty, op.add, op.lo, op.hi
                )));
            }
        }
        Ok(())
    }

    /// The format 1 body (DESIGN.md "Compact uploads"), before compression: indices as plain
    /// bytes. Also the content the server hashes for idempotency, whatever the format.
    pub fn to_body(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.plain_body_len());
        out.push(COMPACT_FORMAT);
        out.push(self.tiles.len() as u8);
        for t in &self.tiles {
            t.write_header(&mut out);
            out.extend_from_slice(&t.index.to_dense());
        }
        out
    }

    /// The format 3 body, before compression: every tile's header with its count of listed
    /// pixels, then the listed pixels of all tiles range-coded ([`crate::compact_code`]).
    pub fn to_listed_body(&self) -> Vec<u8> {
        let dense: Vec<std::borrow::Cow<'_, [u8]>> =
            self.tiles.iter().map(|t| t.index.to_dense()).collect();
        let indices: Vec<&[u8]> = dense.iter().map(|d| &d[..]).collect();
        let (stream, counts) = compact_code::encode_listed(&indices);
        let mut out = vec![COMPACT_FORMAT_LISTED, self.tiles.len() as u8];
        for (t, (runs, listed)) in self.tiles.iter().zip(counts) {
            t.write_header(&mut out);
            out.extend_from_slice(&runs.to_le_bytes());
            out.extend_from_slice(&listed.to_le_bytes());
        }
        out.extend_from_slice(&stream);
        out
    }

    /// The format 2 body, before compression: every tile's header, the footprint, then the
    /// indices of all tiles range-coded ([`crate::compact_code`]).
    pub fn to_coded_body(&self) -> Vec<u8> {
        let mut out = vec![COMPACT_FORMAT_CODED, self.tiles.len() as u8];
        for t in &self.tiles {
            t.write_header(&mut out);
        }
        footprint::write(&self.footprint, &mut out);
        let dense: Vec<std::borrow::Cow<'_, [u8]>> =
            self.tiles.iter().map(|t| t.index.to_dense()).collect();
        let indices: Vec<&[u8]> = dense.iter().map(|d| &d[..]).collect();
        out.extend_from_slice(&compact_code::encode(&indices, &self.seen_masks()));
        out
    }

    /// Each tile's footprint mask, in listed order.
    fn seen_masks(&self) -> Vec<Vec<u8>> {
        let keys: Vec<TileKey> = self.tiles.iter().map(|t| t.key).collect();
        self.seen_masks_of(&keys)
    }

    /// The footprint mask of each of `keys` (computed once per distinct key).
    fn seen_masks_of(&self, keys: &[TileKey]) -> Vec<Vec<u8>> {
        let mut masks: Vec<(TileKey, Vec<u8>)> = Vec::new();
        keys.iter()
            .map(|&key| {
                if let Some((_, m)) = masks.iter().find(|(k, _)| *k == key) {
                    return m.clone();
                }
                let m = footprint::mask(&self.footprint, key);
                masks.push((key, m.clone()));
                m
            })
            .collect()
    }

    /// The length of [`Self::to_body`].
    fn plain_body_len(&self) -> usize {
        2 + self
            .tiles
            .iter()
            .map(|t| TILE_HEADER + t.palette.len() * OP_BYTES + TILE_BYTES)
            .sum::<usize>()
    }

    /// The payload vehicles send: the format 3 body, zstd-compressed at `level`. Its decode
    /// costs the server in proportion to the pixels it lists ([`Self::cost`]).
    pub fn encode(&self, level: i32) -> Vec<u8> {
        codec::compress(&self.to_listed_body(), level)
    }

    /// A format 1 or 2 payload, zstd-compressed at `level`: the smallest of the format 2 body
    /// with the footprint, without it (when the footprint costs more than it saves, as on a map
    /// that already agrees almost everywhere), and the format 1 body (when zstd's matches beat
    /// the context model, as on long runs of exactly repeated operations). Each costs the
    /// server a full tile per tile listed.
    pub fn encode_coded(&self, level: i32) -> Vec<u8> {
        let mut best = codec::compress(&self.to_coded_body(), level);
        let mut keep = |candidate: Vec<u8>| {
            if candidate.len() < best.len() {
                best = candidate;
            }
        };
        if !self.footprint.is_empty() {
            let bare = Self {
                tiles: self.tiles.clone(),
                footprint: Vec::new(),
            };
            keep(codec::compress(&bare.to_coded_body(), level));
        }
        keep(self.encode_plain(level));
        best
    }

    /// The format 1 payload: the plain body, zstd-compressed at `level`.
    pub fn encode_plain(&self, level: i32) -> Vec<u8> {
        codec::compress(&self.to_body(), level)
    }

    /// Decodes a payload (decompression bounded by [`MAX_COMPACT_BODY`]); see
    /// [`Self::from_body`] for what is checked.
    pub fn decode(payload: &[u8]) -> Result<Self, CoreError> {
        Ok(Self::decode_with_content(payload)?.0)
    }

    /// [`Self::decode`], with the content the update's idempotency is judged by: for formats
    /// 1 and 2 its format 1 body ([`Self::to_body`], whatever the format sent), for format 3
    /// its body as sent (decompressed), which costs in proportion to its size.
    pub fn decode_with_content(payload: &[u8]) -> Result<(Self, Vec<u8>), CoreError> {
        let (_, limit) = Self::peek(payload)?;
        let body = codec::decompress_bounded(payload, limit, "zstd compact update")?;
        let update = Self::from_body(&body)?;
        let content = if body.first() == Some(&COMPACT_FORMAT_LISTED) {
            body
        } else {
            update.to_body()
        };
        Ok((update, content))
    }

    /// What decoding and applying `payload` costs, in units of about one coded pixel or run,
    /// read from the headers alone (at most about 17 KB decompressed, whatever the payload
    /// holds): per listed tile [`TILE_COST`] plus, in format 3, its runs and its listed pixels
    /// over [`LISTED_PER_UNIT`] (rounded up), in formats 1 and 2 every pixel of the tile
    /// ([`TILE_BYTES`]). A payload whose headers do not parse is refused here as
    /// [`Self::decode`] would refuse it.
    pub fn cost(payload: &[u8]) -> Result<CompactCost, CoreError> {
        Ok(Self::peek(payload)?.0)
    }

    /// The cost ([`Self::cost`]) and the largest body the headers allow: in format 3 the
    /// headers plus [`MAX_LISTED_BYTES`] per listed pixel (the range coder's worst case), so
    /// decompression costs in proportion too; otherwise [`MAX_COMPACT_BODY`].
    fn peek(payload: &[u8]) -> Result<(CompactCost, usize), CoreError> {
        use std::io::Read;
        let bad = |what: String| CoreError::InvalidCompact(what);
        let zstd_error = |e: std::io::Error| CoreError::Zstd {
            what: "zstd compact update",
            limit: MAX_COMPACT_BODY,
            reason: e.to_string(),
        };
        let mut body = zstd::stream::read::Decoder::with_buffer(payload).map_err(zstd_error)?;
        let mut read = |n: usize, what: &dyn Fn() -> String| -> Result<Vec<u8>, CoreError> {
            let mut buf = vec![0u8; n];
            body.read_exact(&mut buf).map_err(|e| match e.kind() {
                std::io::ErrorKind::UnexpectedEof => bad(what()),
                _ => zstd_error(e),
            })?;
            Ok(buf)
        };
        let head = read(2, &|| "empty body".into())?;
        let (format, count) = (head[0], usize::from(head[1]));
        if !(COMPACT_FORMAT..=COMPACT_FORMAT_LISTED).contains(&format) {
            return Err(bad(format!(
                "format {format}; this server reads formats {COMPACT_FORMAT} to                  {COMPACT_FORMAT_LISTED}"
            )));
        }
        if count == 0 || count > MAX_COMPACT_TILES {
            return Err(bad(format!(
                "{count} tiles; a compact update holds 1 to {MAX_COMPACT_TILES}"
            )));
        }
        if format != COMPACT_FORMAT_LISTED {
            let units = count as u64 * (TILE_COST + TILE_BYTES as u64);
            return Ok((
                CompactCost {
                    tiles: count,
                    units,
                },
                MAX_COMPACT_BODY,
            ));
        }
        let (mut cost, mut limit) = (0u64, 2usize + STREAM_FLUSH_BYTES);
        for n in 0..count {
            let short = || format!("tile {n} is cut short");
            let h = read(TILE_HEADER, &short)?;
            let p = usize::from(u16::from_le_bytes([h[8], h[9]]));
            if p == 0 || p > MAX_PALETTE {
                return Err(bad(format!(
                    "tile {n}: palette of {p} operations; 1 to {MAX_PALETTE} allowed"
                )));
            }
            read(p * OP_BYTES, &short)?;
            let (runs, listed) = counts_of(&read(LISTED_BYTES, &short)?);
            check_listed(n, runs, listed, p)?;
            cost += TILE_COST + u64::from(runs) + u64::from(listed).div_ceil(LISTED_PER_UNIT);
            limit += TILE_HEADER + p * OP_BYTES + LISTED_BYTES + MAX_RUN_BYTES * runs as usize;
        }
        let cost = CompactCost {
            tiles: count,
            units: cost,
        };
        Ok((cost, limit.min(MAX_COMPACT_BODY)))
    }

    /// Parses a body of either format: the format byte, 1 to [`MAX_COMPACT_TILES`] tiles,
    /// palettes of 1 to [`MAX_PALETTE`] valid operations (`lo <= hi`, `|add| <= 256`),
    /// indices within their palette, and nothing after the last tile (format 2: the body ends
    /// where the coded indices end).
    pub fn from_body(body: &[u8]) -> Result<Self, CoreError> {
        let bad = |what: String| CoreError::InvalidCompact(what);
        let mut r = Reader { body, at: 0 };
        let format = r.take(1).ok_or_else(|| bad("empty body".into()))?[0];
        if !(COMPACT_FORMAT..=COMPACT_FORMAT_LISTED).contains(&format) {
            return Err(bad(format!(
                "format {format}; this server reads formats {COMPACT_FORMAT} to \
                 {COMPACT_FORMAT_LISTED}"
            )));
        }
        let count = usize::from(r.take(1).ok_or_else(|| bad("no tile count".into()))?[0]);
        if count == 0 || count > MAX_COMPACT_TILES {
            return Err(bad(format!(
                "{count} tiles; a compact update holds 1 to {MAX_COMPACT_TILES}"
            )));
        }
        let mut tiles = Vec::with_capacity(count);
        if format == COMPACT_FORMAT_LISTED {
            let mut headers = Vec::with_capacity(count);
            let mut counts = Vec::with_capacity(count);
            for n in 0..count {
                let (key, palette) = read_header(&mut r, n)?;
                let c = r
                    .take(LISTED_BYTES)
                    .ok_or_else(|| bad(format!("tile {n} is cut short")))?;
                let (runs, listed) = counts_of(c);
                check_listed(n, runs, listed, palette.len())?;
                counts.push((runs, listed));
                headers.push((key, palette));
            }
            let lens: Vec<usize> = headers.iter().map(|(_, p)| p.len()).collect();
            let indices = compact_code::decode_listed(&body[r.at..], &lens, &counts)
                .map_err(|e| decode_error(e, &lens))?;
            for ((key, palette), runs) in headers.into_iter().zip(indices) {
                tiles.push(CompactTile {
                    key,
                    palette,
                    index: TileIndex::Runs(runs),
                });
            }
            return Ok(Self {
                tiles,
                footprint: Vec::new(),
            });
        }
        if format == COMPACT_FORMAT {
            for n in 0..count {
                let (key, palette) = read_header(&mut r, n)?;
                let index = r
                    .take(TILE_BYTES)
                    .ok_or_else(|| bad(format!("tile {n} is cut short")))?;
                if let Some(pos) = index.iter().position(|&i| usize::from(i) >= palette.len()) {
                    return Err(bad(format!(
                        "tile {n}: index {} at position {pos} is outside its palette of {}",
                        index[pos],
                        palette.len()
                    )));
                }
                tiles.push(CompactTile {
                    key,
                    palette,
                    index: TileIndex::Dense(index.to_vec().into_boxed_slice()),
                });
            }
            if r.at != body.len() {
                return Err(bad(format!(
                    "{} bytes after the last tile",
                    body.len() - r.at
                )));
            }
        } else {
            let mut headers = Vec::with_capacity(count);
            for n in 0..count {
                headers.push(read_header(&mut r, n)?);
            }
            let (footprint, used) = footprint::read(&body[r.at..])?;
            let stream = &body[r.at + used..];
            let lens: Vec<usize> = headers.iter().map(|(_, p)| p.len()).collect();
            let mut update = Self {
                tiles: Vec::new(),
                footprint,
            };
            let keys: Vec<TileKey> = headers.iter().map(|(k, _)| *k).collect();
            let seen = update.seen_masks_of(&keys);
            let indices =
                compact_code::decode(stream, &lens, &seen).map_err(|e| decode_error(e, &lens))?;
            for ((key, palette), index) in headers.into_iter().zip(indices) {
                update.tiles.push(CompactTile {
                    key,
                    palette,
                    index: TileIndex::Dense(index),
                });
            }
            return Ok(update);
        }
        Ok(Self {
            tiles,
            footprint: Vec::new(),
        })
    }
}

/// The refusal of a stream that does not decode (`lens`: the tiles' palette lengths).
fn decode_error(e: compact_code::DecodeError, lens: &[usize]) -> CoreError {
    CoreError::InvalidCompact(match e {
        compact_code::DecodeError::OutsidePalette {
            tile,
            position,
            index,
        } => format!(
            "tile {tile}: index {index} at position {position} is outside its palette of {}",
            lens[tile]
        ),
        compact_code::DecodeError::Length { needed, len } => format!(
            "the coded indices end after {needed} bytes, the body after {len} (cut short, or \
             bytes after the last tile)"
        ),
        compact_code::DecodeError::OutsideTile { tile } => {
            format!("tile {tile}: its listed pixels run past the tile's {TILE_BYTES} positions")
        }
        compact_code::DecodeError::Listed { tile } => {
            format!("tile {tile}: its runs do not add up to its count of listed pixels")
        }
        compact_code::DecodeError::NotMaximal { tile, position } => format!(
            "tile {tile}: the run at position {position} goes on from the one before with the \
             same index (runs are maximal)"
        ),
    })
}

/// Format 3's counts of a tile's runs and listed pixels (two little-endian u32).
fn counts_of(c: &[u8]) -> (u32, u32) {
    (
        u32::from_le_bytes([c[0], c[1], c[2], c[3]]),
        u32::from_le_bytes([c[4], c[5], c[6], c[7]]),
    )
}

/// Checks format 3's counts of tile `n` (palette of `p`): at most a tile's positions listed,
/// in at least one and at most as many runs as pixels (none when none is listed), and none
/// when the palette holds only the unlisted pixels' operation.
fn check_listed(n: usize, runs: u32, listed: u32, p: usize) -> Result<(), CoreError> {
    if listed as usize > TILE_BYTES
        || runs > listed
        || (runs == 0) != (listed == 0)
        || (p == 1 && listed > 0)
    {
        return Err(CoreError::InvalidCompact(format!(
            "tile {n}: {listed} listed pixels in {runs} runs with a palette of {p}; at most \
             {TILE_BYTES} pixels, in 1 to as many runs (none when none), and none with a \
             palette of 1"
        )));
    }
    Ok(())
}

/// Reads tile `n`'s header: its key and palette.
fn read_header(r: &mut Reader<'_>, n: usize) -> Result<(TileKey, Vec<FusedOp>), CoreError> {
    let bad = |what: String| CoreError::InvalidCompact(what);
    let short = || bad(format!("tile {n} is cut short"));
    let h = r.take(TILE_HEADER).ok_or_else(short)?;
    let tx = i32::from_le_bytes([h[0], h[1], h[2], h[3]]);
    let ty = i32::from_le_bytes([h[4], h[5], h[6], h[7]]);
    let p = usize::from(u16::from_le_bytes([h[8], h[9]]));
    if p == 0 || p > MAX_PALETTE {
        return Err(bad(format!(
            "tile {n}: palette of {p} operations; 1 to {MAX_PALETTE} allowed"
        )));
    }
    let raw = r.take(p * OP_BYTES).ok_or_else(short)?;
    let palette = raw
        .chunks_exact(OP_BYTES)
        .enumerate()
        .map(|(e, c)| {
            let add = i16::from_le_bytes([c[0], c[1]]);
            FusedOp::new(add, c[2], c[3]).ok_or_else(|| {
                bad(format!(
                    "tile {n}: palette entry {e} ({add}, {}, {}) is not an operation \
                     (lo <= hi, |add| <= 256)",
                    c[2], c[3]
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((TileKey::new(tx, ty), palette))
}

struct Reader<'a> {
    body: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let out = self.body.get(self.at..self.at.checked_add(n)?)?;
        self.at += n;
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{LocalRaster, TileMap};

    fn frames() -> Vec<(Pose2, PixelMasks)> {
        (0..40)
            .map(|n| {
                let pose = Pose2::new(5.0 + 0.4 * n as f64, -3.0 + 0.05 * n as f64, 0.3).unwrap();
                let mut r = LocalRaster::zeros();
                for row in 0..200 {
                    r.set(0, row, 50 + (row + n) % 7, 1);
                    r.set(2, row, (row * 3 + n) % 100, 1);
                }
                (pose, r.pixel_masks())
            })
            .collect()
    }

    #[test]
    fn fused_frames_equal_frames_one_by_one() {
        for policy in [Policy::paper(), Policy::hrmapnet()] {
            let mut reference = TileMap::new(policy);
            let mut fused = std::collections::BTreeMap::<TileKey, FusedTile>::new();
            for (seq, (pose, masks)) in frames().iter().enumerate() {
                reference.apply_upload(pose, masks, seq as u64 + 1);
                for key in crate::footprint_tiles(pose) {
                    fused
                        .entry(key)
                        .or_insert_with(|| FusedTile::new(&policy))
                        .fuse_window(key, pose, masks, &policy);
                }
            }
            assert!(!fused.is_empty());
            let identity = identity_op(&policy);
            let tiles: Vec<CompactTile> = fused
                .iter()
                .flat_map(|(k, f)| CompactTile::from_fused(*k, f, identity))
                .collect();
            assert!(!tiles.is_empty());
            // The frames' poses as the footprint: the coding knows where they reached.
            let footprint: Vec<FootprintPose> = frames()
                .iter()
                .step_by(8)
                .map(|(pose, _)| FootprintPose::quantize(pose).unwrap())
                .collect();
            let sent = CompactUpdate { tiles, footprint };
            let bare = CompactUpdate {
                footprint: Vec::new(),
                ..sent.clone()
            };
            let (with, without) = (sent.to_coded_body(), bare.to_coded_body());
            assert!(
                with.len() < without.len(),
                "{} {}",
                with.len(),
                without.len()
            );
            assert_eq!(CompactUpdate::from_body(&with).unwrap(), sent);
            assert_eq!(CompactUpdate::from_body(&without).unwrap(), bare);
            let update = CompactUpdate::decode(&sent.encode(3)).unwrap();
            assert_eq!(update.tiles, sent.tiles);
            update.check_policy(&policy).unwrap();
            for (key, _) in fused {
                let mut tile = Tile::filled(policy.params.initial);
                assert!(update.apply_to_tile(&mut tile, key));
                let want = reference.tile_or_initial(key);
                assert!(tile == want, "{policy:?} {key:?}");
            }
        }
    }

    #[test]
    fn palettes_split_past_256_operations() {
        let p = Policy::paper();
        let mut f = FusedTile::new(&p);
        for (n, op) in f.ops_mut().iter_mut().enumerate().take(600) {
            *op = FusedOp::new((n % 300) as i16 - 150, 0, 255).unwrap();
        }
        let tiles = CompactTile::from_fused(TileKey::new(0, 0), &f, identity_op(&p));
        assert_eq!(tiles.len(), 2);
        let mut a = Tile::filled(100);
        let mut b = Tile::filled(100);
        f.apply(&mut a);
        for t in &tiles {
            t.apply(&mut b);
        }
        assert!(a == b);
    }

    #[test]
    fn malformed_bodies_are_refused() {
        let p = Policy::paper();
        let mut f = FusedTile::new(&p);
        f.ops_mut()[7] = FusedOp::new(30, 0, 255).unwrap();
        let good = CompactUpdate {
            tiles: CompactTile::from_fused(TileKey::new(-2, 3), &f, identity_op(&p)),
            footprint: Vec::new(),
        };
        let body = good.to_body();
        assert_eq!(CompactUpdate::from_body(&body).unwrap(), good);
        let mut cases: Vec<(Vec<u8>, &str)> = vec![
            (vec![], "empty"),
            ([&[4u8][..], &body[1..]].concat(), "format 4"),
            ([&[1u8, 0][..]].concat(), "0 tiles"),
            ([&[1u8, 17][..], &body[2..]].concat(), "17 tiles"),
            (body[..body.len() - 1].to_vec(), "cut short"),
            ([&body[..], &[0u8][..]].concat(), "after the last tile"),
        ];
        let mut zero_palette = body.clone();
        zero_palette[10..12].copy_from_slice(&0u16.to_le_bytes());
        cases.push((zero_palette, "palette of 0"));
        let mut bad_op = body.clone();
        bad_op[16] = 200; // lo of entry 1
        bad_op[17] = 100; // hi
        cases.push((bad_op, "not an operation"));
        let mut bad_index = body.clone();
        let last = bad_index.len() - 1;
        bad_index[last] = 9;
        cases.push((bad_index, "outside its palette"));
        for (b, want) in cases {
            let e = CompactUpdate::from_body(&b).unwrap_err().to_string();
            assert!(e.contains(want), "{want}: {e}");
        }
        assert!(CompactUpdate::decode(b"not zstd").is_err());
        let bomb = codec::compress(&vec![0u8; MAX_COMPACT_BODY + 1], 19);
        assert!(CompactUpdate::decode(&bomb).is_err());
        // Out of the hrmapnet range.
        assert!(good.check_policy(&Policy::hrmapnet()).is_err());
        good.check_policy(&p).unwrap();
    }

    /// Two tiles with strokes and a palette past 3 entries (literals coded too).
    fn coded_sample() -> CompactUpdate {
        let p = Policy::paper();
        let mut tiles = Vec::new();
        let mut rng = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            rng
        };
        for tx in [4, 5] {
            let mut f = FusedTile::new(&p);
            // Per channel, strokes wandering down the rows, each row's edge moving at random.
            let mut at = [[40usize, 120, 200]; CHANNELS];
            let mut edge = 10usize;
            for jl in 20..200 {
                edge = (edge + (next() % 3) as usize)
                    .saturating_sub(1)
                    .clamp(5, 20);
                for (k, strokes) in at.iter_mut().enumerate() {
                    for c in strokes.iter_mut() {
                        *c = (*c + (next() % 3) as usize)
                            .saturating_sub(1)
                            .clamp(30, 230);
                    }
                    for il in edge..240 {
                        let stroke = strokes.iter().any(|&c| il.abs_diff(c) < 2);
                        f.ops_mut()[Tile::index(k, il, jl)] = if stroke {
                            FusedOp::new(30 + (next() % 5) as i16, 0, 255).unwrap()
                        } else {
                            FusedOp::new(-1, 0, 255).unwrap()
                        };
                    }
                }
            }
            tiles.extend(CompactTile::from_fused(
                TileKey::new(tx, -7),
                &f,
                identity_op(&p),
            ));
        }
        CompactUpdate {
            tiles,
            footprint: Vec::new(),
        }
    }

    #[test]
    fn coded_bodies_round_trip_smaller_than_plain() {
        let update = coded_sample();
        assert_eq!(update.tiles.len(), 2);
        assert!(update.tiles.iter().all(|t| t.palette.len() == 7));
        let coded = update.to_coded_body();
        assert_eq!(coded[0], COMPACT_FORMAT_CODED);
        assert_eq!(CompactUpdate::from_body(&coded).unwrap(), update);
        let (coded_z, plain_z) = (update.encode_coded(19), update.encode_plain(19));
        assert_eq!(CompactUpdate::decode(&coded_z).unwrap(), update);
        assert_eq!(CompactUpdate::decode(&plain_z).unwrap(), update);
        assert!(
            coded_z.len() * 3 < plain_z.len() * 2,
            "coded {} plain {}",
            coded_z.len(),
            plain_z.len()
        );
    }

    #[test]
    fn tampered_coded_bodies_are_refused() {
        let update = coded_sample();
        let body = update.to_coded_body();
        let header_end = 2 + 2 * (TILE_HEADER + 7 * OP_BYTES);
        let mut cases: Vec<(Vec<u8>, &str)> = vec![
            (body[..body.len() - 1].to_vec(), ""),
            (body[..header_end].to_vec(), ""),
            (
                [&body[..], &[0u8][..]].concat(),
                "bytes after the last tile",
            ),
            (body[..header_end - 3].to_vec(), "cut short"),
        ];
        let mut flipped = body.clone();
        flipped[header_end + 40] ^= 0x10;
        cases.push((flipped, ""));
        let mut small_palette = body.clone();
        small_palette[10..12].copy_from_slice(&2u16.to_le_bytes());
        cases.push((small_palette, ""));
        for (b, want) in cases {
            let e = CompactUpdate::from_body(&b).unwrap_err().to_string();
            assert!(e.contains(want), "{want}: {e}");
        }
    }

    #[test]
    fn listed_bodies_round_trip_and_cost_what_they_list() {
        let update = coded_sample();
        let body = update.to_listed_body();
        assert_eq!(body[0], COMPACT_FORMAT_LISTED);
        assert_eq!(CompactUpdate::from_body(&body).unwrap(), update);
        let payload = update.encode(19);
        let (decoded, content) = CompactUpdate::decode_with_content(&payload).unwrap();
        assert_eq!(decoded, update);
        assert_eq!(content, body, "format 3's idempotency content is its body");
        let listed: u64 = update.tiles.iter().map(|t| t.listed() as u64).sum();
        assert!(listed > 10_000, "{listed}");
        let runs: u64 = (0..2)
            .map(|t| {
                let at = 2
                    + t * (TILE_HEADER + 7 * OP_BYTES + LISTED_BYTES)
                    + TILE_HEADER
                    + 7 * OP_BYTES;
                let (runs, tile_listed) = counts_of(&body[at..at + LISTED_BYTES]);
                assert_eq!(tile_listed as usize, update.tiles[t].listed());
                u64::from(runs) + u64::from(tile_listed).div_ceil(LISTED_PER_UNIT)
            })
            .sum();
        assert!(
            runs < listed / 2,
            "runs and pixels {runs} of {listed} pixels"
        );
        let cost = CompactUpdate::cost(&payload).unwrap();
        assert_eq!((cost.tiles, cost.units), (2, 2 * TILE_COST + runs));
        assert_eq!(cost.beyond_tiles(), runs);
        // Formats 1 and 2 cost every pixel of every tile, and keep their content.
        for old in [update.encode_coded(19), update.encode_plain(19)] {
            assert_eq!(
                CompactUpdate::cost(&old).unwrap().units,
                2 * (TILE_COST + TILE_BYTES as u64)
            );
            assert_eq!(
                CompactUpdate::decode_with_content(&old).unwrap().1,
                update.to_body()
            );
        }
        // An update that lists nothing costs its tiles only.
        let p = Policy::paper();
        let empty = CompactUpdate {
            tiles: vec![CompactTile {
                key: TileKey::new(1, 1),
                palette: vec![identity_op(&p)],
                index: TileIndex::zeros(),
            }],
            footprint: Vec::new(),
        };
        assert_eq!(
            CompactUpdate::cost(&empty.encode(3)).unwrap().units,
            TILE_COST
        );
        assert_eq!(CompactUpdate::decode(&empty.encode(3)).unwrap(), empty);
    }

    #[test]
    fn tampered_listed_bodies_are_refused_and_cost_nothing_more() {
        let update = coded_sample();
        let body = update.to_listed_body();
        let count_at = 2 + TILE_HEADER + 7 * OP_BYTES;
        let header_end = 2 + 2 * (TILE_HEADER + 7 * OP_BYTES + LISTED_BYTES);
        let with_count = |n: u32| {
            let mut b = body.clone();
            b[count_at + 4..count_at + 8].copy_from_slice(&n.to_le_bytes());
            b
        };
        let with_runs = |n: u32| {
            let mut b = body.clone();
            b[count_at..count_at + 4].copy_from_slice(&n.to_le_bytes());
            b
        };
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (body[..body.len() - 1].to_vec(), ""),
            (body[..header_end].to_vec(), ""),
            (
                [&body[..], &[0u8][..]].concat(),
                "bytes after the last tile",
            ),
            (body[..header_end - 3].to_vec(), "cut short"),
            (with_count(TILE_BYTES as u32 + 1), "listed pixels"),
            (with_count(0), "listed pixels"),
            (with_count(5), "listed pixels"),
            (with_count(counts_of(&body[count_at..]).1 - 1), "add up"),
            (with_runs(0), "runs"),
            (with_runs(counts_of(&body[count_at..]).0 + 1), ""),
        ];
        for (b, want) in cases {
            let e = CompactUpdate::from_body(&b).unwrap_err().to_string();
            assert!(e.contains(want), "{want}: {e}");
        }
        // The cost comes from the headers: a count past a tile is refused there; a header cut
        // short too, before any coded pixel is read.
        let e = CompactUpdate::cost(&codec::compress(&with_count(u32::MAX), 3)).unwrap_err();
        assert!(e.to_string().contains("listed pixels"), "{e}");
        let e = CompactUpdate::cost(&codec::compress(&body[..header_end - 3], 3)).unwrap_err();
        assert!(e.to_string().contains("cut short"), "{e}");
        assert!(CompactUpdate::cost(b"not zstd").is_err());
        // Decompression stops where the listed pixels' coding must have ended.
        let p = Policy::paper();
        let mut f = FusedTile::new(&p);
        for n in 0..100 {
            f.ops_mut()[n * 997] = FusedOp::new(30, 0, 255).unwrap();
        }
        let few = CompactUpdate {
            tiles: CompactTile::from_fused(TileKey::new(0, 0), &f, identity_op(&p)),
            footprint: Vec::new(),
        };
        let body = few.to_listed_body();
        assert_eq!(CompactUpdate::from_body(&body).unwrap(), few);
        let padded = [&body[..], &vec![0u8; MAX_RUN_BYTES * 100 + 64][..]].concat();
        assert!(padded.len() < MAX_COMPACT_BODY);
        let e = CompactUpdate::decode(&codec::compress(&padded, 3)).unwrap_err();
        assert!(e.to_string().contains("larger than"), "{e}");
        // A palette of 1 lists nothing.
        let mut one = body.clone();
        one[10..12].copy_from_slice(&1u16.to_le_bytes());
        assert!(CompactUpdate::from_body(&one).is_err());
    }
}
