//! Deterministic mutations of a seed input (bit flips, truncations, byte runs, appended
//! noise), shared by the stable fuzz checks of `fuzz/tests/corpus.rs` and
//! `cli/tests/fuzz_inputs.rs`.

/// Deterministic mutations of `seed`: flips, truncations, byte runs, splices.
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
