//! A binary range coder with adaptive, count-based probabilities (DESIGN.md "Compact uploads",
//! format 2): the entropy coder under compact updates' palette indices.
//!
//! The coder is LZMA's (32-bit range, carry propagation through a cached byte, 5 flush bytes);
//! the probabilities are 16-bit, estimated from per-context counts as
//! `p0 = (16 n0 + 1) / (16 n + 2)` (an additive estimator with 1/16 of a count for each bit:
//! a long run makes its bit nearly certain quickly), the counts halved (rounding up) when
//! their sum reaches [`COUNT_LIMIT`]. Counts rather than LZMA's
//! shift-by-5 update matter here: a tile is mostly one long run of identities, which counts
//! code in a few bits and a fixed-rate update codes at about 0.0007 bits per pixel. All of it
//! is integer arithmetic, so the encoder and every decoder agree bit for bit.

/// The count sum past which a context's counts are halved.
pub(crate) const COUNT_LIMIT: u32 = 1 << 15;

const TOP: u32 = 1 << 24;

/// One binary context: how often it has coded 0 and 1.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct BitModel {
    n0: u16,
    n1: u16,
}

impl BitModel {
    /// The probability of a 0 in 1/65,536 (1 to 65,535).
    #[inline]
    fn p0(self) -> u32 {
        let (n0, n1) = (u64::from(self.n0), u64::from(self.n1));
        let p = ((16 * n0 + 1) << 16) / (16 * (n0 + n1) + 2);
        p.clamp(1, 65_535) as u32
    }

    #[inline]
    fn update(&mut self, bit: bool) {
        if bit {
            self.n1 += 1;
        } else {
            self.n0 += 1;
        }
        if u32::from(self.n0) + u32::from(self.n1) >= COUNT_LIMIT {
            self.n0 = self.n0.div_ceil(2);
            self.n1 = self.n1.div_ceil(2);
        }
    }
}

/// Encodes bits into bytes.
pub(crate) struct Encoder {
    low: u64,
    range: u32,
    cache: u8,
    cache_size: u64,
    out: Vec<u8>,
}

impl Encoder {
    pub(crate) fn new() -> Self {
        Self {
            low: 0,
            range: u32::MAX,
            cache: 0,
            cache_size: 1,
            out: Vec::new(),
        }
    }

    /// Codes `bit` under `model`, then updates the model.
    #[inline]
    pub(crate) fn encode(&mut self, model: &mut BitModel, bit: bool) {
        let bound = (self.range >> 16) * model.p0();
        if bit {
            self.low += u64::from(bound);
            self.range -= bound;
        } else {
            self.range = bound;
        }
        model.update(bit);
        while self.range < TOP {
            self.range <<= 8;
            self.shift_low();
        }
    }

    fn shift_low(&mut self) {
        if self.low < 0xFF00_0000 || self.low >= 1 << 32 {
            let carry = (self.low >> 32) as u8;
            let mut byte = self.cache;
            loop {
                self.out.push(byte.wrapping_add(carry));
                byte = 0xFF;
                self.cache_size -= 1;
                if self.cache_size == 0 {
                    break;
                }
            }
            self.cache = ((self.low >> 24) & 0xFF) as u8;
        }
        self.cache_size += 1;
        self.low = (self.low & 0x00FF_FFFF) << 8;
    }

    /// Flushes and returns the coded bytes.
    pub(crate) fn finish(mut self) -> Vec<u8> {
        for _ in 0..5 {
            self.shift_low();
        }
        self.out
    }
}

/// Decodes bits from bytes; past the end it reads zeros (the caller compares
/// [`Decoder::consumed`] with the stream's length).
pub(crate) struct Decoder<'a> {
    input: &'a [u8],
    at: usize,
    range: u32,
    code: u32,
}

impl<'a> Decoder<'a> {
    pub(crate) fn new(input: &'a [u8]) -> Self {
        let mut d = Self {
            input,
            at: 0,
            range: u32::MAX,
            code: 0,
        };
        for _ in 0..5 {
            d.code = (d.code << 8) | u32::from(d.next_byte());
        }
        d
    }

    #[inline]
    fn next_byte(&mut self) -> u8 {
        let b = self.input.get(self.at).copied().unwrap_or(0);
        self.at += 1;
        b
    }

    /// Bytes read so far (past the end included): after the last bit, the length of the
    /// stream the encoder wrote for them.
    pub(crate) fn consumed(&self) -> usize {
        self.at
    }

    /// Decodes one bit under `model`, then updates the model.
    #[inline]
    pub(crate) fn decode(&mut self, model: &mut BitModel) -> bool {
        let bound = (self.range >> 16) * model.p0();
        let bit = self.code >= bound;
        if bit {
            self.code -= bound;
            self.range -= bound;
        } else {
            self.range = bound;
        }
        model.update(bit);
        while self.range < TOP {
            self.range <<= 8;
            self.code = (self.code << 8) | u32::from(self.next_byte());
        }
        bit
    }
}

/// One side of the coder: the encoder codes the bit it is given and returns it, the decoder
/// returns the bit it reads. Code written once over `BitCoder` serves both sides.
pub(crate) trait BitCoder {
    /// Codes or reads one bit under `model` (`bit` is ignored when reading).
    fn bit(&mut self, model: &mut BitModel, bit: bool) -> bool;
}

impl BitCoder for Encoder {
    #[inline]
    fn bit(&mut self, model: &mut BitModel, bit: bool) -> bool {
        self.encode(model, bit);
        bit
    }
}

impl BitCoder for Decoder<'_> {
    #[inline]
    fn bit(&mut self, model: &mut BitModel, _bit: bool) -> bool {
        self.decode(model)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bits_round_trip_and_runs_cost_little() {
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        let mut bits = Vec::new();
        for n in 0..200_000u32 {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            // A skewed stretch, a long run, a fair stretch.
            let bit = match n {
                0..50_000 => rng.is_multiple_of(10),
                50_000..150_000 => false,
                _ => rng.is_multiple_of(2),
            };
            bits.push(bit);
        }
        let mut models = [BitModel::default(); 3];
        let ctx = |n: usize| match n {
            0..50_000 => 0,
            50_000..150_000 => 1,
            _ => 2,
        };
        let mut enc = Encoder::new();
        for (n, &b) in bits.iter().enumerate() {
            enc.encode(&mut models[ctx(n)], b);
        }
        let out = enc.finish();
        // Entropy: 50,000 * 0.469 + 50,000 * 1 bits = 9,181 bytes; the run is nearly free.
        assert!(out.len() < 9_400, "{}", out.len());
        assert!(out.len() > 9_000, "{}", out.len());
        let mut models = [BitModel::default(); 3];
        let mut dec = Decoder::new(&out);
        for (n, &b) in bits.iter().enumerate() {
            assert_eq!(dec.decode(&mut models[ctx(n)]), b, "bit {n}");
        }
        assert_eq!(dec.consumed(), out.len());
    }

    #[test]
    fn the_decoder_reads_exactly_what_the_encoder_wrote() {
        let mut rng = 0x1234_5678_9abc_def1u64;
        for case in 0..2_000 {
            let mut next = || {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                rng
            };
            let len = (next() % 3_000) as usize;
            let skew = next() % 64;
            let bits: Vec<bool> = (0..len).map(|_| next() % 64 < skew).collect();
            let mut models = [BitModel::default(); 2];
            let mut enc = Encoder::new();
            for (n, &b) in bits.iter().enumerate() {
                enc.encode(&mut models[n % 2], b);
            }
            let out = enc.finish();
            let mut models = [BitModel::default(); 2];
            let mut dec = Decoder::new(&out);
            for (n, &b) in bits.iter().enumerate() {
                assert_eq!(dec.decode(&mut models[n % 2]), b, "case {case} bit {n}");
            }
            assert_eq!(dec.consumed(), out.len(), "case {case}");
        }
    }
}
