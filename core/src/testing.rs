//! Deterministic inputs for tests, benchmarks and fuzz checks across the workspace, written
//! once: a seeded pseudo-random raster, the distance from a point to a segment (the oracle the
//! rasterizers are checked against), and seeded mutations of a byte string. Nothing in the
//! map's own code uses them.

use crate::{LocalRaster, CHANNELS, LOCAL_COLS, LOCAL_ROWS};

/// A xorshift64 stream from `seed` (never the all-zero state).
fn xorshift(seed: u64) -> impl FnMut() -> u64 {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    }
}

/// A raster with about `per_mille` / 1000 of its pixels set, the same for the same seed.
pub fn pseudo_random_raster(seed: u64, per_mille: u64) -> LocalRaster {
    let mut next = xorshift(seed);
    let mut raster = LocalRaster::zeros();
    for k in 0..CHANNELS {
        for r in 0..LOCAL_ROWS {
            for c in 0..LOCAL_COLS {
                if next() % 1000 < per_mille {
                    raster.set(k, r, c, 1);
                }
            }
        }
    }
    raster
}

/// The distance from `p` to the segment `a`-`b` (metres when they are), computed the plain way.
pub fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 == 0.0 {
        0.0
    } else {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    };
    ((p[0] - a[0] - t * dx).powi(2) + (p[1] - a[1] - t * dy).powi(2)).sqrt()
}

/// `n` deterministic mutations of `seed`, in turn: bit flips, a truncation, a byte run, and
/// appended noise (the stable fuzz checks of `fuzz/tests/corpus.rs` and
/// `cli/tests/fuzz_inputs.rs`).
pub fn mutations(seed: &[u8], n: usize) -> Vec<Vec<u8>> {
    let mut x = 0x9E37_79B9_7F4A_7C15u64 ^ seed.len() as u64;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    (0..n)
        .map(|k| {
            let mut m = seed.to_vec();
            match k % 4 {
                0 if !m.is_empty() => {
                    for _ in 0..1 + next() % 4 {
                        let i = (next() as usize) % m.len();
                        m[i] ^= 1 << (next() % 8);
                    }
                }
                1 => m.truncate((next() as usize) % (seed.len() + 1)),
                2 if !m.is_empty() => {
                    let i = (next() as usize) % m.len();
                    let len = (next() as usize % 16).min(m.len() - i);
                    let b = next() as u8;
                    m[i..i + len].iter_mut().for_each(|v| *v = b);
                }
                _ => {
                    let extra = (next() % 64) as usize;
                    m.extend((0..extra).map(|_| next() as u8));
                }
            }
            m
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_inputs_are_deterministic_and_as_dense_as_asked() {
        let a = pseudo_random_raster(7, 100);
        assert_eq!(a, pseudo_random_raster(7, 100));
        assert_ne!(a, pseudo_random_raster(8, 100));
        let set = a.as_slice().iter().filter(|&&v| v == 1).count();
        assert!((5_000..7_000).contains(&set), "{set} of 60,000 set at 10 %");
        assert_eq!(
            point_segment_distance([0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]),
            1.0
        );
        assert_eq!(
            point_segment_distance([3.0, 4.0], [0.0, 0.0], [0.0, 0.0]),
            5.0
        );
        assert_eq!(
            point_segment_distance([4.0, 3.0], [0.0, 0.0], [1.0, 0.0]),
            4.242640687119285
        );
        let m = mutations(b"hello", 8);
        assert_eq!(m.len(), 8);
        assert_eq!(m, mutations(b"hello", 8));
        assert!(m.iter().any(|x| x.as_slice() != b"hello"));
    }
}
