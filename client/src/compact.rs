//! The `compact` upload strategy (DESIGN.md "Compact uploads"): the vehicle fuses its frames
//! into one operation per pixel and channel of the tiles they reach ([`FusedTile`], exact),
//! and every [`CompactConfig::every_m`] metres driven (or [`CompactConfig::max_frames`]
//! frames) sends what it fused as compact updates. Before it sends, each pixel whose operation
//! leaves the value the vehicle holds for it unchanged (its cached tile, or the initial value)
//! is set to the identity: on a map that already agrees with what the vehicle saw, almost
//! nothing is left to send.

use std::collections::BTreeMap;

use hrmap_core::{
    footprint_tiles, identity_op, CompactTile, CompactUpdate, FusedOp, FusedTile, PixelMasks,
    Policy, Pose2, TileKey, TileSource, MAX_COMPACT_TILES, TILE_BYTES,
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Fusion {
    /// The frames' updates composed: exactly the frames uploaded one by one.
    #[default]
    Exact,
    /// One update per pixel and channel, with the value most of the stretch's frames saw
    /// there (none on a tie): a stretch counts as one observation, not as the hundred
    /// overlapping frames that saw each pixel.
    Vote,
}

impl Default for CompactConfig {
    /// Every 200 m or 3,000 frames (5 minutes at 10 Hz), skipping agreeing pixels, zstd 19,
    /// exact fusion.
    fn default() -> Self {
        Self {
            every_m: 200.0,
            max_frames: 3000,
            skip_agreeing: true,
            zstd_level: 19,
            fusion: Fusion::Exact,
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
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum UploadStrategy {
    /// One upload per frame (its local raster).
    #[default]
    EveryFrame,
    /// Fused compact uploads.
    Compact(CompactConfig),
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
}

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
                Fusion::Vote => {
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
        self.last = Some((*pose, timestamp_ns));
        self.frames += 1;
    }

    /// Whether an upload is due (the distance or the frame count reached).
    pub fn due(&self) -> bool {
        self.frames >= self.config.max_frames || self.driven_m >= self.config.every_m
    }

    /// Takes what was fused as compact updates of at most [`MAX_COMPACT_TILES`] tiles each
    /// (in tile order; an empty list when nothing would change), and starts over. `held` gives
    /// the values the vehicle holds (absent tiles hold the initial value).
    pub fn take(&mut self, held: &dyn TileSource) -> Vec<PendingCompact> {
        let mut tiles = std::mem::take(&mut self.tiles);
        for (key, votes) in std::mem::take(&mut self.votes) {
            let (hit, miss) = (
                FusedOp::of_update(&self.policy, true),
                FusedOp::of_update(&self.policy, false),
            );
            let mut fused = FusedTile::new(&self.policy);
            for (op, &(frames, hits)) in fused.ops_mut().iter_mut().zip(&votes) {
                let (hits, misses) = (u32::from(hits), u32::from(frames) - u32::from(hits));
                if hits > misses {
                    *op = hit;
                } else if misses > hits {
                    *op = miss;
                }
            }
            tiles.insert(key, fused);
        }
        let frames = std::mem::replace(&mut self.frames, 0);
        self.driven_m = 0.0;
        let Some((pose, timestamp_ns)) = self.last else {
            return Vec::new();
        };
        let identity = identity_op(&self.policy);
        let initial = self.policy.params.initial;
        let mut compact: Vec<CompactTile> = Vec::new();
        for (key, mut fused) in tiles {
            if self.config.skip_agreeing {
                let tile = held.tile(key);
                for n in 0..TILE_BYTES {
                    let v = tile.map_or(initial, |t| t.as_bytes()[n]);
                    let op = &mut fused.ops_mut()[n];
                    if op.apply(v) == v {
                        *op = identity;
                    }
                }
            }
            compact.extend(CompactTile::from_fused(key, &fused, identity));
        }
        let mut out = Vec::new();
        let mut rest = compact.into_iter().peekable();
        while rest.peek().is_some() {
            out.push(PendingCompact {
                update: CompactUpdate {
                    tiles: rest.by_ref().take(MAX_COMPACT_TILES).collect(),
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
                ..CompactConfig::default()
            };
            let mut c = Compactor::new(policy, config).unwrap();
            let (mut reference, mut map) = (TileMap::new(policy), TileMap::new(policy));
            let mut sent = Vec::new();
            let mut seq = 0;
            for pass in 0..2 {
                let mut bytes = 0;
                for n in 0..60 {
                    let (pose, masks) = frame(n);
                    seq += 1;
                    reference.apply_upload(&pose, &masks, seq);
                    c.add_frame(&pose, &masks, n as i64);
                    if c.due() || n == 59 {
                        for p in c.take(&map) {
                            bytes += p.update.encode(3).len();
                            map.apply_compact(&p.update, seq);
                        }
                    }
                }
                sent.push(bytes);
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
            fusion: Fusion::Vote,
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
