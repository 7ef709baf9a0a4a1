//! What one upload changes: a window (a pose and its local raster, merged by the policy's
//! rule) or a compact update (explicit operations per pixel). Every path that applies uploads
//! to tiles (live merge, recovery replay, cluster reads) goes through [`Update`].

use crate::fresh::{fresh_apply_update, fresh_merge_window};
use crate::{
    decode_raster_payload, footprint_tiles, merge_into_tile, CompactUpdate, CoreError, MergeLut,
    PixelMasks, Pose2, Tile, TileKey, Voter,
};

/// One upload's content, decoded, with the tag it votes with on a `fresh` map
/// ([`Voter::of`] its vehicle id and capture time; the other rules ignore it).
#[derive(Debug, Clone)]
pub enum Update {
    /// A frame: the window at `pose` with local values `masks`.
    Window {
        /// The ego pose.
        pose: Pose2,
        /// The decoded local raster.
        masks: PixelMasks,
        /// Its voter.
        voter: Voter,
    },
    /// A compact update.
    Compact {
        /// The operations.
        update: CompactUpdate,
        /// Its voter.
        voter: Voter,
    },
}

impl Update {
    /// Decodes an upload's payload: a local raster (bit-packed, zstd when `zstd`) at `pose`,
    /// or with `compact` a compact update (always zstd).
    pub fn decode(
        pose: Pose2,
        payload: &[u8],
        zstd: bool,
        compact: bool,
        voter: Voter,
    ) -> Result<Self, CoreError> {
        if compact {
            if !zstd {
                return Err(CoreError::InvalidCompact(
                    "a compact update is always zstd-compressed; the zstd flag is not set".into(),
                ));
            }
            return Ok(Self::Compact {
                update: CompactUpdate::decode(payload)?,
                voter,
            });
        }
        let bits = decode_raster_payload(payload, zstd)?;
        Ok(Self::Window {
            pose,
            masks: PixelMasks::from_packed(&bits)?,
            voter,
        })
    }

    /// Bytes its decoded content holds (what a queue keeping it decoded holds per upload).
    pub fn decoded_bytes(&self) -> usize {
        match self {
            Self::Window { .. } => crate::PixelMasks::LEN,
            Self::Compact { update: c, .. } => {
                c.tiles
                    .iter()
                    .map(|t| {
                        std::mem::size_of_val(t)
                            + t.palette.capacity() * std::mem::size_of::<crate::FusedOp>()
                            + t.index.heap_bytes()
                    })
                    .sum::<usize>()
                    + c.footprint.capacity() * std::mem::size_of::<crate::FootprintPose>()
            }
        }
    }

    /// The tiles it may update (for a window a superset: [`footprint_tiles`]).
    pub fn tiles(&self) -> Vec<TileKey> {
        match self {
            Self::Window { pose, .. } => footprint_tiles(pose),
            Self::Compact { update, .. } => update.keys(),
        }
    }

    /// Applies it to tile `key` in place by the map's rule `lut`; whether it touched the tile
    /// (a window reached one of its pixels; a compact update lists it).
    pub fn apply_to_tile(&self, tile: &mut Tile, key: TileKey, lut: &MergeLut) -> bool {
        match (self, lut.voted) {
            (Self::Window { pose, masks, .. }, false) => {
                merge_into_tile(tile, key, pose, masks, lut) > 0
            }
            (Self::Window { pose, masks, voter }, true) => {
                fresh_merge_window(tile, key, pose, masks, *voter)
            }
            (Self::Compact { update, .. }, false) => update.apply_to_tile(tile, key),
            (Self::Compact { update, voter }, true) => {
                fresh_apply_update(tile, key, update, *voter)
            }
        }
    }
}
