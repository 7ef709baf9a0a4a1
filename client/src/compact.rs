//! The `compact` upload strategy (DESIGN.md "Compact uploads"): the vehicle fuses its frames
//! into one operation per pixel and channel of the tiles they reach ([`FusedTile`], exact),
//! and every [`CompactConfig::every_m`] metres driven (or [`CompactConfig::max_frames`]
//! frames) sends what it fused as compact updates in format 3: only the pixels whose
//! operation is not the identity, in runs, so the server's work is what the update changes
//! (the updates also carry a footprint of the stretch's poses, which format 2 codes with).
//! Before it sends, each pixel whose operation leaves the value the vehicle holds for it
//! unchanged (its cached tile, or the initial value, with its own updates sent since that
//! tile's version applied) is set to the identity: on a map that already agrees with what the
//! vehicle saw, almost nothing is left to send.

use std::collections::BTreeMap;

use hrmap_core::{
    footprint_tiles, identity_op, CompactTile, CompactUpdate, FootprintPose, FusedOp, FusedTile,
    PixelMasks, Policy, Pose2, Tile, TileKey, TileSource, MAX_COMPACT_TILES, MAX_FOOTPRINT_POSES,
    TILE_BYTES,
};

use crate::error::{ClientError, Result};

/// When and how a vehicle sends compact uploads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompactConfig {
    /// Distance driven between uploads, metres (finite, in `[1, 10,000]`).
    pub every_m: f64,
    /// Most frames fused into one upload (a vehicle standing still still reports), >= 1.
    pub max_frames: u32,
    /// Leave out the pixels whose operation does not change the value held for them.
    pub skip_agreeing: bool,
    /// zstd level of the payload (1 to 22).
    pub zstd_level: i32,
    /// How a stretch's frames become one operation per pixel.
    pub fusion: Fusion,
}

/// How a compact upload combines the frames of its stretch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fusion {
    /// The frames' updates composed: exactly the frames uploaded one by one.
    Exact,
    /// One update per pixel and channel, with the value most of the stretch's frames saw
    /// there (none on a tie): a stretch counts as one observation, not as the hundred
    /// overlapping frames that saw each pixel.
    Vote {
        /// Leave out a vote on a pixel already settled on its side: the value held is on the
        /// vote's side of the threshold and would stay there after `settle` opposite updates
        /// (0: send every vote). [`DEFAULT_SETTLE`] by default.
        settle: u8,
    },
}

impl Default for Fusion {
    /// [`Fusion::Vote`] with [`DEFAULT_SETTLE`]: the measured best with the `evidence` policy.
    fn default() -> Self {
        Self::Vote {
            settle: DEFAULT_SETTLE,
        }
    }
}

/// The default [`Fusion::Vote`] `settle`: every vote is sent (settling saves bytes on roads
/// the map knows, but the map then stops averaging their errors; see docs/results.md).
pub const DEFAULT_SETTLE: u8 = 0;

/// Whether a `seen` vote on a pixel holding `v` is already settled under `policy`: `v` is on
/// the vote's side of `s_th` and stays there after `settle` updates of the other value.
fn settled(policy: &Policy, v: u8, seen: bool, settle: u8) -> bool {
    if settle == 0 {
        return false;
    }
    let prior = |x: u8| x > policy.params.s_th;
    let against = FusedOp::of_update(policy, !seen);
    let after = (0..settle).fold(v, |w, _| against.apply(w));
    prior(v) == seen && prior(after) == seen
}

impl Default for CompactConfig {
    /// Every 200 m or 3,000 frames (5 minutes at 10 Hz), skipping agreeing pixels, zstd 19,
    /// fusion by vote (every vote sent).
    fn default() -> Self {
        Self {
            every_m: 200.0,
            max_frames: 3000,
            skip_agreeing: true,
            zstd_level: 19,
            fusion: Fusion::default(),
        }
    }
}

impl CompactConfig {
    /// Checks the bounds documented on the fields.
    pub fn validate(&self) -> Result<()> {
        if !(self.every_m.is_finite() && (1.0..=10_000.0).contains(&self.every_m)) {
            return Err(ClientError::Config(format!(
                "compact every_m must be a distance in [1, 10000] m, got {}",
                self.every_m
            )));
        }
        if self.max_frames == 0 {
            return Err(ClientError::Config(
                "compact max_frames must be at least 1".into(),
            ));
        }
        if !(1..=22).contains(&self.zstd_level) {
            return Err(ClientError::Config(format!(
                "compact zstd_level must be in 1..=22, got {}",
                self.zstd_level
            )));
        }
        Ok(())
    }
}

/// How a vehicle uploads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UploadStrategy {
    /// One upload per frame (its local raster).
    EveryFrame,
    /// Fused compact uploads.
    Compact(CompactConfig),
    /// Nothing uploaded: the vehicle only reads its priors (a fixed, pre-built map, as the
    /// paper's evaluation with a pre-built map uses it, or a vehicle that may not write).
    ReadOnly,
}

impl Default for UploadStrategy {
    /// Compact uploads with [`CompactConfig::default`] (every 200 m, fused by vote): on the
    /// committed AV2 sensor log about 17 KB/km against 1,260-1,330 KB/km for every frame, and,
    /// with the `evidence` policy, the best map measured (docs/results.md).
    fn default() -> Self {
        Self::Compact(CompactConfig::default())
    }
}

/// A compact update ready to send: its content and the pose and time of its last frame.
#[derive(Debug, Clone)]
pub struct PendingCompact {
    /// What to send.
    pub update: CompactUpdate,
    /// Pose of the last frame fused.
    pub pose: Pose2,
    /// Timestamp of the last frame fused, ns.
    pub timestamp_ns: i64,
    /// Frames fused.
    pub frames: u32,
}

/// The frames fused since the last upload.
pub struct Compactor {
    policy: Policy,
    config: CompactConfig,
    tiles: BTreeMap<TileKey, FusedTile>,
    /// Under [`Fusion::Vote`]: per tile, pixel and channel, frames that saw it and hits.
    votes: BTreeMap<TileKey, Vec<(u16, u16)>>,
    frames: u32,
    driven_m: f64,
    last: Option<(Pose2, i64)>,
    /// Per tile sent since its held version: that version and the values expected there.
    sent: BTreeMap<TileKey, (u64, Tile)>,
    /// Poses of some of the frames (the footprint format 2 codes with, carried in each
    /// update; format 3, what is sent, does not use it): the first, then one every
    /// [`FOOTPRINT_EVERY_M`] or [`FOOTPRINT_EVERY_MRAD`] of turn, and the last at `take`.
    footprint: Vec<FootprintPose>,
}

/// Most tiles whose expected values a compactor keeps (about 12 MB).
const MAX_EXPECTED: usize = 64;

/// Distance between the footprint's poses, metres.
const FOOTPRINT_EVERY_M: f64 = 5.0;
/// Turn between the footprint's poses, milliradians.
const FOOTPRINT_EVERY_MRAD: i32 = 50;

impl Compactor {
    /// An empty compactor for a map with `policy`.
    pub fn new(policy: Policy, config: CompactConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            policy,
            config,
            tiles: BTreeMap::new(),
            votes: BTreeMap::new(),
            frames: 0,
            driven_m: 0.0,
            last: None,
            sent: BTreeMap::new(),
            footprint: Vec::new(),
        })
    }

    /// Frames fused since the last upload.
    pub fn frames(&self) -> u32 {
        self.frames
    }

    /// Fuses one frame (the window at `pose` with local values `masks`).
    pub fn add_frame(&mut self, pose: &Pose2, masks: &PixelMasks, timestamp_ns: i64) {
        for key in footprint_tiles(pose) {
            let policy = self.policy;
            match self.config.fusion {
                Fusion::Exact => {
                    self.tiles
                        .entry(key)
                        .or_insert_with(|| FusedTile::new(&policy))
                        .fuse_window(key, pose, masks, &policy);
                }
                Fusion::Vote { .. } => {
                    let votes = self
                        .votes
                        .entry(key)
                        .or_insert_with(|| vec![(0, 0); TILE_BYTES]);
                    hrmap_core::visit_window(key, pose, masks, |n, seen| {
                        let (frames, hits) = &mut votes[n];
                        *frames = frames.saturating_add(1);
                        *hits = hits.saturating_add(u16::from(seen));
                    });
                }
            }
        }
        if let Some((prev, _)) = self.last {
            self.driven_m += (pose.x_m - prev.x_m).hypot(pose.y_m - prev.y_m);
        }
        if let Some(q) = FootprintPose::quantize(pose) {
            let far = self.footprint.last().is_none_or(|p| {
                let (dx, dy) = (f64::from(q.x_dm - p.x_dm), f64::from(q.y_dm - p.y_dm));
                dx.hypot(dy) >= FOOTPRINT_EVERY_M * 10.0
                    || (i32::from(q.yaw_mrad) - i32::from(p.yaw_mrad)).abs() >= FOOTPRINT_EVERY_MRAD
            });
            if far {
                self.push_footprint(q);
            }
        }
        self.last = Some((*pose, timestamp_ns));
        self.frames += 1;
    }

    /// Appends `q` to the footprint when there is room and it can follow the last pose (a
    /// jump too long for the format ends the footprint: it only guides the coding).
    fn push_footprint(&mut self, q: FootprintPose) {
        let fits = self.footprint.last().is_none_or(|p| p.can_precede(&q));
        if fits && self.footprint.len() < MAX_FOOTPRINT_POSES && self.footprint.last() != Some(&q) {
            self.footprint.push(q);
        }
    }

    /// Whether an upload is due (the distance or the frame count reached).
    pub fn due(&self) -> bool {
        self.frames >= self.config.max_frames || self.driven_m >= self.config.every_m
    }

    /// [`Self::take_versioned`] for a `held` that already holds what the vehicle sent (a map
    /// the caller applies the updates to): its values are compared as they are.
    pub fn take(&mut self, held: &dyn TileSource) -> Vec<PendingCompact> {
        self.take_with(held, None)
    }

    /// Takes what was fused as compact updates of at most [`MAX_COMPACT_TILES`] tiles each
    /// (in tile order; an empty list when nothing would change), and starts over. `held` gives
    /// the values the vehicle holds (absent tiles hold the initial value) and `version` the
    /// version of each held tile. Where the vehicle sent an update of a tile since it last
    /// held a new version of it, the values compared are the held ones with its own updates
    /// applied (what the server holds once they commit, if no other vehicle's do first), so a
    /// cache not yet refreshed does not make it leave out what changed.
    pub fn take_versioned(
        &mut self,
        held: &dyn TileSource,
        version: &dyn Fn(TileKey) -> u64,
    ) -> Vec<PendingCompact> {
        self.take_with(held, Some(version))
    }

    fn take_with(
        &mut self,
        held: &dyn TileSource,
        version: Option<&dyn Fn(TileKey) -> u64>,
    ) -> Vec<PendingCompact> {
        match version {
            Some(version) => self.sent.retain(|key, (v, _)| *v == version(*key)),
            None => self.sent.clear(),
        }
        let sent = std::mem::take(&mut self.sent);
        let base = |key: TileKey| -> Option<&Tile> {
            sent.get(&key).map(|(_, t)| t).or_else(|| held.tile(key))
        };
        let mut tiles = std::mem::take(&mut self.tiles);
        let settle = match self.config.fusion {
            Fusion::Vote { settle } => settle,
            Fusion::Exact => 0,
        };
        let initial = self.policy.params.initial;
        for (key, votes) in std::mem::take(&mut self.votes) {
            let (hit, miss) = (
                FusedOp::of_update(&self.policy, true),
                FusedOp::of_update(&self.policy, false),
            );
            let held_tile = base(key);
            let mut fused = FusedTile::new(&self.policy);
            for (n, (op, &(frames, hits))) in fused.ops_mut().iter_mut().zip(&votes).enumerate() {
                let (hits, misses) = (u32::from(hits), u32::from(frames) - u32::from(hits));
                if hits == misses {
                    continue;
                }
                let seen = hits > misses;
                let v = held_tile.map_or(initial, |t| t.as_bytes()[n]);
                if !settled(&self.policy, v, seen, settle) {
                    *op = if seen { hit } else { miss };
                }
            }
            tiles.insert(key, fused);
        }
        let frames = std::mem::replace(&mut self.frames, 0);
        self.driven_m = 0.0;
        let Some((pose, timestamp_ns)) = self.last else {
            self.sent = sent;
            return Vec::new();
        };
        if let Some(q) = FootprintPose::quantize(&pose) {
            self.push_footprint(q);
        }
        let footprint = std::mem::take(&mut self.footprint);
        let identity = identity_op(&self.policy);
        let mut compact: Vec<CompactTile> = Vec::new();
        let mut expected: BTreeMap<TileKey, (u64, Tile)> = BTreeMap::new();
        for (key, mut fused) in tiles {
            let mut tile = base(key).cloned().unwrap_or_else(|| Tile::filled(initial));
            // On a fresh map a vote moves the pixel's tag even where its level stays: every
            // vote is sent.
            if self.config.skip_agreeing && self.policy.kind != hrmap_core::PolicyKind::Fresh {
                for (v, op) in tile.as_bytes().iter().zip(fused.ops_mut()) {
                    if op.apply(*v) == *v {
                        *op = identity;
                    }
                }
            }
            let listed = CompactTile::from_fused(key, &fused, identity);
            if let (Some(version), false) = (version, listed.is_empty()) {
                fused.apply(&mut tile);
                expected.insert(key, (version(key), tile));
            }
            compact.extend(listed);
        }
        // What the vehicle expects the server to hold: its updates on the held tiles, kept
        // until a new version of the tile is held, at most MAX_EXPECTED tiles.
        let mut sent = sent;
        sent.extend(expected);
        while sent.len() > MAX_EXPECTED {
            sent.pop_first();
        }
        self.sent = sent;
        let mut out = Vec::new();
        let mut rest = compact.into_iter().peekable();
        while rest.peek().is_some() {
            out.push(PendingCompact {
                update: CompactUpdate {
                    tiles: rest.by_ref().take(MAX_COMPACT_TILES).collect(),
                    footprint: footprint.clone(),
                },
                pose,
                timestamp_ns,
                frames,
            });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrmap_core::{LocalRaster, TileMap};

    /// Pixels and channels an update changes (index 0 is the identity, as from_fused lists it).
    fn pixels_sent(update: &CompactUpdate) -> usize {
        update.tiles.iter().map(|t| t.listed()).sum()
    }

    /// A vehicle driving along its heading past a static divider 3 m to its left.
    fn frame(n: usize) -> (Pose2, PixelMasks) {
        let (yaw, d) = (0.1f64, 0.4 * n as f64);
        let pose = Pose2::new(2.0 + d * yaw.cos(), 1.0 + d * yaw.sin(), yaw).unwrap();
        let mut r = LocalRaster::zeros();
        for row in 0..200 {
            for col in 38..41 {
                r.set(0, row, col, 1);
            }
        }
        (pose, r.pixel_masks())
    }

    #[test]
    fn an_upload_applied_gives_the_frames_result_and_a_second_pass_sends_less() {
        for policy in [Policy::paper(), Policy::hrmapnet()] {
            let config = CompactConfig {
                every_m: 10.0,
                fusion: Fusion::Exact,
                ..CompactConfig::default()
            };
            let mut c = Compactor::new(policy, config).unwrap();
            let (mut reference, mut map) = (TileMap::new(policy), TileMap::new(policy));
            let mut sent = Vec::new();
            let mut seq = 0;
            for pass in 0..2 {
                let mut pixels = 0usize;
                for n in 0..60 {
                    let (pose, masks) = frame(n);
                    seq += 1;
                    reference.apply_upload(&pose, &masks, seq);
                    c.add_frame(&pose, &masks, n as i64);
                    if c.due() || n == 59 {
                        for p in c.take(&map) {
                            pixels += pixels_sent(&p.update);
                            assert!(!p.update.encode(3).is_empty());
                            map.apply_compact(&p.update, seq);
                        }
                    }
                }
                sent.push(pixels);
                // Skipping agreeing pixels is exact here: one vehicle holds the map's values.
                for (key, tile, _) in reference.iter() {
                    assert!(map.tile_or_initial(key) == *tile, "{policy:?} pass {pass}");
                }
            }
            // The second pass over the same world finds the map agreeing almost everywhere.
            assert!(sent[0] > 0 && sent[1] * 2 < sent[0], "{policy:?} {sent:?}");
        }
    }

    #[test]
    fn a_vote_applies_the_rule_once_with_the_majority_value() {
        let policy = Policy::paper();
        let config = CompactConfig {
            fusion: Fusion::Vote { settle: 0 },
            ..CompactConfig::default()
        };
        let mut c = Compactor::new(policy, config).unwrap();
        let mut reference = TileMap::new(policy);
        for n in 0..40 {
            let (pose, masks) = frame(n);
            c.add_frame(&pose, &masks, n as i64);
            reference.apply_upload(&pose, &masks, n as u64 + 1);
        }
        let mut map = TileMap::new(policy);
        for p in c.take(&map) {
            map.apply_compact(&p.update, 1);
        }
        // The divider's pixels took one hit (30), whatever the 40 frames' count; nothing else
        // changed (a miss on 0 is 0). The frames one by one saturate them instead.
        let values: Vec<u8> = map
            .iter()
            .flat_map(|(_, t, _)| t.as_bytes().to_vec())
            .collect();
        assert!(values.contains(&30) && values.iter().all(|&v| v == 0 || v == 30));
        assert!(reference
            .iter()
            .any(|(_, t, _)| t.as_bytes().iter().any(|&v| v > 30)));
    }

    #[test]
    fn a_stale_cache_does_not_make_it_leave_out_changes() {
        let policy = Policy::paper();
        let config = CompactConfig {
            every_m: 10.0,
            fusion: Fusion::Exact,
            ..CompactConfig::default()
        };
        // The vehicle's cache never refreshes (an empty map at version 0); the server applies
        // what it sends. Only the vehicle's own expected values keep the skip exact.
        let drive = |versioned: bool| {
            let mut c = Compactor::new(policy, config).unwrap();
            let (mut reference, mut server) = (TileMap::new(policy), TileMap::new(policy));
            let stale = TileMap::new(policy);
            let mut seq = 0;
            for pass in 0..2 {
                for n in 0..60 {
                    // The divider is gone on the second pass: only misses are left to send.
                    let (pose, mut masks) = frame(n);
                    if pass == 1 {
                        masks = LocalRaster::zeros().pixel_masks();
                    }
                    seq += 1;
                    reference.apply_upload(&pose, &masks, seq);
                    c.add_frame(&pose, &masks, n as i64);
                    if c.due() || n == 59 {
                        let pending = if versioned {
                            c.take_versioned(&stale, &|_| 0)
                        } else {
                            c.take(&stale)
                        };
                        for p in pending {
                            server.apply_compact(&p.update, seq);
                        }
                    }
                }
            }
            let same = reference
                .iter()
                .all(|(key, tile, _)| server.tile_or_initial(key) == *tile);
            assert!(reference.iter().next().is_some());
            same
        };
        assert!(drive(true));
        assert!(!drive(false));
    }

    #[test]
    fn settled_votes_are_left_out() {
        let policy = Policy::evidence();
        let sent_per_stretch = |settle: u8| {
            let config = CompactConfig {
                fusion: Fusion::Vote { settle },
                ..CompactConfig::default()
            };
            let mut c = Compactor::new(policy, config).unwrap();
            let mut map = TileMap::new(policy);
            let mut sent = Vec::new();
            for stretch in 0..5u64 {
                for n in 0..40 {
                    let (pose, masks) = frame(n);
                    c.add_frame(&pose, &masks, n as i64);
                }
                let mut pixels = 0;
                for p in c.take(&map) {
                    pixels += pixels_sent(&p.update);
                    map.apply_compact(&p.update, stretch + 1);
                }
                sent.push(pixels);
            }
            (sent, map)
        };
        let (all, all_map) = sent_per_stretch(0);
        let (settled, settled_map) = sent_per_stretch(2);
        // Every vote is sent without settling (hits saturate after 8, misses after 8).
        assert!(all.iter().all(|&n| n > 0), "{all:?}");
        assert_eq!(settled[0], all[0]);
        // Hits settle after 2 votes (162 - 2 * 16 > 128), misses after 3 (80 + 2 * 17 <= 128):
        // from the fourth stretch on nothing is left to send.
        assert!(settled[1] == all[1] && settled[2] > 0 && settled[2] < all[2]);
        assert_eq!(&settled[3..], &[0, 0], "{settled:?}");
        // The priors (v > s_th) are the same either way.
        for (key, tile, _) in all_map.iter() {
            let other = settled_map.tile_or_initial(key);
            for (a, b) in tile.as_bytes().iter().zip(other.as_bytes()) {
                assert_eq!(*a > policy.params.s_th, *b > policy.params.s_th);
            }
        }
    }

    #[test]
    fn bad_configs_are_refused() {
        let p = Policy::paper();
        for bad in [
            CompactConfig {
                every_m: 0.5,
                ..Default::default()
            },
            CompactConfig {
                every_m: f64::NAN,
                ..Default::default()
            },
            CompactConfig {
                max_frames: 0,
                ..Default::default()
            },
            CompactConfig {
                zstd_level: 23,
                ..Default::default()
            },
        ] {
            assert!(Compactor::new(p, bad).is_err(), "{bad:?}");
        }
    }
}
