//! zstd codecs with hard bounds: nothing decodes to more than its declared size.

use crate::{CoreError, PACKED_LEN};

use std::cell::RefCell;

thread_local! {
    /// One compression context per thread and level: creating one costs more than compressing
    /// a sparse raster.
    static COMPRESSOR: RefCell<Option<(i32, zstd::bulk::Compressor<'static>)>> =
        const { RefCell::new(None) };
    static DECOMPRESSOR: RefCell<Option<zstd::bulk::Decompressor<'static>>> =
        const { RefCell::new(None) };
}

/// zstd-compresses `data` at `level` (1 is fast and plenty for sparse rasters).
pub fn compress(data: &[u8], level: i32) -> Vec<u8> {
    COMPRESSOR.with(|cell| {
        let mut cell = cell.borrow_mut();
        if cell.as_ref().is_none_or(|(l, _)| *l != level) {
            let c = zstd::bulk::Compressor::new(level).expect("zstd compression context");
            *cell = Some((level, c));
        }
        let (_, c) = cell.as_mut().expect("compressor just set");
        // Compressing an in-memory buffer cannot fail short of allocation failure.
        let mut out = c
            .compress(data)
            .expect("zstd compression of an in-memory buffer");
        // The buffer was sized for the worst case (the input and then some): a compressed
        // tile kept beside its planes would otherwise hold 192 KiB for its few hundred bytes.
        out.shrink_to_fit();
        out
    })
}

/// Decompresses `data`, which must decode to exactly `expected` bytes. At most `expected` bytes
/// are ever allocated: a small message that expands past it is rejected.
pub fn decompress_exact(
    data: &[u8],
    expected: usize,
    what: &'static str,
) -> Result<Vec<u8>, CoreError> {
    let out = decompress_bounded(data, expected, what)?;
    if out.len() != expected {
        return Err(CoreError::WrongSize {
            what,
            expected,
            got: out.len(),
        });
    }
    Ok(out)
}

/// Decompresses `data` to at most `limit` bytes (never allocating more): larger output is
/// rejected.
pub fn decompress_bounded(
    data: &[u8],
    limit: usize,
    what: &'static str,
) -> Result<Vec<u8>, CoreError> {
    DECOMPRESSOR
        .with(|cell| {
            let mut cell = cell.borrow_mut();
            if cell.is_none() {
                *cell = Some(zstd::bulk::Decompressor::new()?);
            }
            cell.as_mut()
                .expect("decompressor just set")
                .decompress(data, limit)
        })
        .map_err(|e| CoreError::Zstd {
            what,
            limit,
            reason: e.to_string(),
        })
}

/// The bit-packed raster carried by an upload, decompressed (bounded) when `zstd` is set.
pub fn decode_raster_payload(payload: &[u8], zstd: bool) -> Result<Vec<u8>, CoreError> {
    if zstd {
        decompress_exact(payload, PACKED_LEN, "zstd raster")
    } else if payload.len() == PACKED_LEN {
        Ok(payload.to_vec())
    } else {
        Err(CoreError::WrongSize {
            what: "bit-packed raster",
            expected: PACKED_LEN,
            got: payload.len(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_bounds() {
        let raw = vec![7u8; PACKED_LEN];
        let z = compress(&raw, 1);
        assert_eq!(decode_raster_payload(&z, true).unwrap(), raw);
        // A bomb: tiny message, large output.
        let bomb = compress(&vec![0u8; 10_000_000], 19);
        assert!(bomb.len() < 1000);
        assert!(matches!(
            decode_raster_payload(&bomb, true),
            Err(CoreError::Zstd { .. })
        ));
        // Too small after decompression.
        let short = compress(&raw[..100], 1);
        assert!(matches!(
            decode_raster_payload(&short, true),
            Err(CoreError::WrongSize { got: 100, .. })
        ));
        assert!(decode_raster_payload(b"not zstd at all", true).is_err());
        assert!(decode_raster_payload(&raw[1..], false).is_err());
    }
}
