//! Runtime CPU-feature dispatch for the two hot loops, chosen once per call by
//! `is_x86_feature_detected!`: the merge kernel written in AVX2 intrinsics (`merge_avx2.rs`),
//! and retrieval, the same Rust code compiled for AVX-512 and AVX2 as well as the baseline. FMA
//! is never enabled, and LLVM does not contract a multiply and an add without it being asked
//! to, so every copy computes bit-for-bit the same results.

#![allow(unsafe_code)]

use crate::merge_avx2::merge_into_tile_avx2;
use crate::retrieve::retrieve_local_impl;
use crate::{LocalValues, MergeLut, PixelMasks, Pose2, Tile, TileKey, TileSource};

fn has_avx512() -> bool {
    is_x86_feature_detected!("avx512f")
        && is_x86_feature_detected!("avx512dq")
        && is_x86_feature_detected!("avx512vl")
        && is_x86_feature_detected!("avx512bw")
}

/// The merge kernel on the best available features; `None` when only the baseline is.
pub(crate) fn merge_into_tile_x86(
    tile: &mut Tile,
    key: TileKey,
    pose: &Pose2,
    masks: &PixelMasks,
    lut: &MergeLut,
) -> Option<usize> {
    if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("popcnt") {
        // SAFETY: the CPU supports AVX2 and POPCNT.
        return Some(unsafe { merge_into_tile_avx2(tile, key, pose, masks, lut) });
    }
    None
}

/// Retrieval on the best available features; `false` when only the baseline is.
pub(crate) fn retrieve_local_x86<S: TileSource + ?Sized>(
    source: &S,
    pose: &Pose2,
    initial: u8,
    out: &mut LocalValues,
) -> bool {
    if has_avx512() {
        // SAFETY: the CPU supports every feature `retrieve_avx512` is compiled for.
        unsafe { retrieve_avx512(source, pose, initial, out) };
        return true;
    }
    if is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2.
        unsafe { retrieve_avx2(source, pose, initial, out) };
        return true;
    }
    false
}

#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx512bw")]
fn retrieve_avx512<S: TileSource + ?Sized>(s: &S, p: &Pose2, i: u8, o: &mut LocalValues) {
    retrieve_local_impl(s, p, i, o)
}

#[target_feature(enable = "avx2")]
fn retrieve_avx2<S: TileSource + ?Sized>(s: &S, p: &Pose2, i: u8, o: &mut LocalValues) {
    retrieve_local_impl(s, p, i, o)
}
