//! Deterministic randomness: a 64-bit mixer (SplitMix64's finalizer), a small generator on
//! it, and value noise over the map plane. Everything the renderer draws at random goes
//! through these, so the same seed gives the same bytes on every machine.

/// Mixes 64 bits (SplitMix64's finalizer): every input bit affects every output bit.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A hash of two values.
#[inline]
pub fn hash2(a: u64, b: u64) -> u64 {
    mix64(a ^ mix64(b.wrapping_add(0x9e37_79b9_7f4a_7c15)))
}

/// A uniform value in `[0, 1)` from a hash.
#[inline]
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A small deterministic generator (SplitMix64).
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator for a seed.
    pub fn new(seed: u64) -> Self {
        Self(mix64(seed ^ 0x5851_f42d_4c95_7f2d))
    }

    /// The next 64 bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        mix64(self.0)
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        unit(self.next_u64())
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// Uniform integer in `lo..=hi`.
    pub fn int(&mut self, lo: usize, hi: usize) -> usize {
        lo + (self.next_u64() % (hi - lo + 1) as u64) as usize
    }
}

/// `x.floor()` for |x| below 2^52 without a libm call (the baseline x86-64 target has no
/// rounding instruction).
#[inline]
pub fn fast_floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// Side of the noise table (its values repeat every this many lattice units).
const TABLE: usize = 64;

/// Value noise in `[0, 1)` from a seeded table of lattice values, smoothly interpolated (the
/// renderer's textures and shade read it for every pixel, so a lookup is a few loads, not a
/// hash per lattice corner). Each `layer` reads the table at its own offset.
#[derive(Debug, Clone)]
pub struct NoiseTable {
    values: Vec<f32>,
}

impl NoiseTable {
    /// A table for a seed.
    pub fn new(seed: u64) -> Self {
        let values = (0..TABLE * TABLE)
            .map(|k| unit(hash2(seed, k as u64)) as f32)
            .collect();
        Self { values }
    }

    /// Noise in `[0, 1)` at `(x, y)` (lattice spacing 1) of layer `layer`.
    #[inline]
    pub fn at(&self, layer: u32, x: f64, y: f64) -> f64 {
        let off = f64::from(layer) * 23.37;
        let (x, y) = (x + off, y + off * 1.618);
        let (fx, fy) = (fast_floor(x), fast_floor(y));
        let (tx, ty) = ((x - fx) as f32, (y - fy) as f32);
        let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
        let m = TABLE as i64 - 1;
        let (i0, j0) = ((fx as i64 & m) as usize, (fy as i64 & m) as usize);
        let (i1, j1) = ((i0 + 1) & m as usize, (j0 + 1) & m as usize);
        let v = &self.values;
        let (a, b) = (v[j0 * TABLE + i0], v[j0 * TABLE + i1]);
        let (c, d) = (v[j1 * TABLE + i0], v[j1 * TABLE + i1]);
        let top = a + (b - a) * sx;
        let bottom = c + (d - c) * sx;
        f64::from(top + (bottom - top) * sy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_and_repeatable() {
        let t = NoiseTable::new(5);
        let v: Vec<f64> = (0..1000)
            .map(|k| t.at(2, k as f64 * 0.37, -(k as f64) * 0.11))
            .collect();
        assert!(v.iter().all(|x| (0.0..1.0).contains(x)));
        assert!(v.iter().any(|&x| x < 0.3) && v.iter().any(|&x| x > 0.7));
        let mut a = Rng::new(3);
        let mut b = Rng::new(3);
        assert_eq!(a.next_u64(), b.next_u64());
        assert_ne!(Rng::new(3).next_u64(), Rng::new(4).next_u64());
    }
}
