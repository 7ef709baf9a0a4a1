//! The `fresh` rule's application (DESIGN.md "Policies"): a window upload votes on exactly the
//! pixels the other rules' kernel updates, with the local values it reads, and a compact
//! update of one frame votes as that frame's window does.

use hrmap_core::fresh::fresh_vote;
use hrmap_core::{
    footprint_tiles, identity_op, merge_into_tile, CompactTile, CompactUpdate, FusedTile,
    LocalRaster, Policy, PolicyKind, PolicyParams, Pose2, Tile, Update, Voter, TILE_PLANE,
};

/// A counter that moves 100 by one each way: the pixels it changes are the kernel's, and the
/// direction is the local value.
fn probe() -> Policy {
    Policy {
        kind: PolicyKind::Paper,
        params: PolicyParams {
            initial: 100,
            s_plus: 1,
            s_minus: 1,
            s_th: 100,
            v_min: 0,
            v_max: 255,
        },
    }
}

fn raster(seed: usize) -> LocalRaster {
    let mut r = LocalRaster::zeros();
    for row in 0..200 {
        for col in 0..100 {
            let h = (row * 131 + col * 31 + seed * 17) % 97;
            for k in 0..3 {
                if h.is_multiple_of(k + 3) {
                    r.set(k, row, col, 1);
                }
            }
        }
    }
    r
}

#[test]
fn windows_vote_on_the_kernels_pixels_and_compacts_agree() {
    let fresh = Policy::fresh();
    let lut = fresh.lut();
    let probe_lut = probe().lut();
    let voter = Voter::of("vehicle", 3);
    let mut checked = 0;
    for (n, (x, y, yaw)) in [(10.3, -4.2, 0.3), (-77.0, 130.5, 2.9), (0.0, 0.0, -1.2)]
        .into_iter()
        .enumerate()
    {
        let pose = Pose2::new(x, y, yaw).unwrap();
        let masks = raster(n).pixel_masks();
        for key in footprint_tiles(&pose) {
            // A start with varied levels and voters.
            let start: Vec<u8> = (0..3 * TILE_PLANE)
                .map(|i| ((i * 7919) % 252) as u8)
                .collect();
            let mut probe_tile = Tile::filled(100);
            merge_into_tile(&mut probe_tile, key, &pose, &masks, &probe_lut);
            let mut want = Tile::from_bytes(start.clone()).unwrap();
            {
                let data = want.as_mut_bytes();
                for p in 0..TILE_PLANE {
                    let moved = [0, 1, 2].map(|k| probe_tile.as_bytes()[k * TILE_PLANE + p]);
                    if moved == [100; 3] {
                        continue;
                    }
                    checked += 1;
                    let votes = moved.map(|v| Some(v > 100));
                    let pixel = [0, 1, 2].map(|k| data[k * TILE_PLANE + p]);
                    let out = fresh_vote(pixel, votes, voter);
                    for k in 0..3 {
                        data[k * TILE_PLANE + p] = out[k];
                    }
                }
            }
            let mut got = Tile::from_bytes(start.clone()).unwrap();
            let window = Update::Window {
                pose,
                masks: masks.clone(),
                voter,
            };
            window.apply_to_tile(&mut got, key, &lut);
            assert!(got == want, "window at {pose:?}, tile {key:?}");
            // The same frame as a compact update.
            let mut fused = FusedTile::new(&fresh);
            fused.fuse_window(key, &pose, &masks, &fresh);
            let tiles = CompactTile::from_fused(key, &fused, identity_op(&fresh));
            let compact = Update::Compact {
                update: CompactUpdate {
                    tiles,
                    footprint: Vec::new(),
                },
                voter,
            };
            let mut via_compact = Tile::from_bytes(start).unwrap();
            if !compact.tiles().is_empty() {
                compact.apply_to_tile(&mut via_compact, key, &lut);
            }
            assert!(via_compact == want, "compact at {pose:?}, tile {key:?}");
        }
    }
    assert!(checked > 10_000, "{checked}");
}
