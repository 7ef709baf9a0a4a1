//! Partitions: the tile grid of each map is cut into blocks of [`BLOCK_TILES`] x
//! [`BLOCK_TILES`] tiles, and each block hashes into one of the [`LEASE_BUCKETS`] lease
//! buckets. A bucket is merged by one node at a time. The function is part of the log's
//! contract (the `buckets` mask of each stored upload), written in docs/DESIGN.md.

use hrmap_core::{footprint_tiles, Pose2, TileKey};

use crate::store::LEASE_BUCKETS;

/// Tiles per side of a partition block (8 x 76.8 m = 614.4 m).
pub const BLOCK_TILES: i32 = 8;

/// splitmix64's finalizer: a well-mixed 64-bit hash of `x`.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The bucket of tile `key` of map `map_id`.
pub fn bucket_of(map_id: i64, key: TileKey) -> u32 {
    let bx = key.tx.div_euclid(BLOCK_TILES);
    let by = key.ty.div_euclid(BLOCK_TILES);
    let block = (u64::from(bx as u32) << 32) | u64::from(by as u32);
    (mix(mix(map_id as u64) ^ block) % LEASE_BUCKETS as u64) as u32
}

/// The mask (bit b = bucket b) of the buckets an upload at `pose` of map `map_id` touches.
pub fn upload_mask(map_id: i64, pose: &Pose2) -> u64 {
    tiles_mask(map_id, footprint_tiles(pose))
}

/// The mask of the buckets tiles `keys` of map `map_id` fall in (a compact upload's).
pub fn tiles_mask(map_id: i64, keys: impl IntoIterator<Item = TileKey>) -> u64 {
    keys.into_iter()
        .fold(0, |m, key| m | 1 << bucket_of(map_id, key))
}

/// The mask of a set of buckets.
pub fn mask_of(buckets: impl IntoIterator<Item = u32>) -> u64 {
    buckets.into_iter().fold(0, |m, b| m | 1 << b)
}

/// The buckets of a mask, ascending.
pub fn buckets_in(mask: u64) -> impl Iterator<Item = u32> {
    (0..LEASE_BUCKETS as u32).filter(move |b| mask & (1 << b) != 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_of_one_block_share_a_bucket_and_blocks_spread() {
        let b = bucket_of(1, TileKey::new(0, 0));
        for tx in 0..BLOCK_TILES {
            for ty in 0..BLOCK_TILES {
                assert_eq!(bucket_of(1, TileKey::new(tx, ty)), b);
            }
        }
        // Negative coordinates round down to their block.
        assert_eq!(
            bucket_of(1, TileKey::new(-1, -1)),
            bucket_of(1, TileKey::new(-8, -8))
        );
        let mut seen = [0usize; LEASE_BUCKETS];
        for bx in -16..16 {
            for by in -16..16 {
                seen[bucket_of(7, TileKey::new(bx * BLOCK_TILES, by * BLOCK_TILES)) as usize] += 1;
            }
        }
        // 1024 blocks over 64 buckets: every bucket used, none with more than 3x its share.
        assert!(seen.iter().all(|&n| n > 0 && n < 48), "{seen:?}");
    }

    #[test]
    fn the_hash_is_the_documented_one() {
        // docs/DESIGN.md, "Cluster": these values pin the function.
        assert_eq!(mix(0), 0xE220_A839_7B1D_CDAF);
        assert_eq!(bucket_of(1, TileKey::new(0, 0)), (mix(mix(1)) % 64) as u32);
        let b = bucket_of(3, TileKey::new(-9, 17));
        let block = (u64::from((-2i32) as u32) << 32) | 2;
        assert_eq!(b, (mix(mix(3) ^ block) % 64) as u32);
    }

    #[test]
    fn masks_round_trip() {
        let m = mask_of([0, 5, 63]);
        assert_eq!(buckets_in(m).collect::<Vec<_>>(), vec![0, 5, 63]);
        let pose = Pose2::new(10.0, 20.0, 0.3).unwrap();
        let mask = upload_mask(2, &pose);
        assert_ne!(mask, 0);
        for key in footprint_tiles(&pose) {
            assert_ne!(mask & (1 << bucket_of(2, key)), 0);
        }
    }
}
