//! Minimal NumPy `.npy` reading and writing (C order; uint8, bool, int64 and float32).

use std::io::Write;
use std::path::Path;

use crate::error::{ClientError, Result};

/// Element types handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// `|u1`.
    U8,
    /// `|b1` (read as 0/1 bytes).
    Bool,
    /// `<i8`.
    I64,
    /// `<f4`.
    F32,
}

impl Dtype {
    fn descr(self) -> &'static str {
        match self {
            Self::U8 => "|u1",
            Self::Bool => "|b1",
            Self::I64 => "<i8",
            Self::F32 => "<f4",
        }
    }

    fn size(self) -> usize {
        match self {
            Self::U8 | Self::Bool => 1,
            Self::I64 => 8,
            Self::F32 => 4,
        }
    }
}

/// An array read from a `.npy` file: shape, dtype and raw little-endian data.
#[derive(Debug, Clone)]
pub struct NpyArray {
    /// Shape.
    pub shape: Vec<usize>,
    /// Element type.
    pub dtype: Dtype,
    /// Raw data, C order.
    pub data: Vec<u8>,
}

fn bad(path: &Path, reason: impl Into<String>) -> ClientError {
    ClientError::BadFile {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

fn header_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let start = header.find(&format!("'{key}'"))? + key.len() + 2;
    let rest = header[start..].trim_start().strip_prefix(':')?.trim_start();
    if let Some(tuple) = rest.strip_prefix('(') {
        return Some(&tuple[..tuple.find(')')?]);
    }
    let end = rest.find([',', '}']).unwrap_or(rest.len());
    Some(rest[..end].trim())
}

impl NpyArray {
    /// The data as float32 (the dtype must be `<f4`).
    pub fn to_f32(&self) -> Option<Vec<f32>> {
        (self.dtype == Dtype::F32).then(|| {
            self.data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect()
        })
    }

    /// The data as int64 (the dtype must be `<i8`).
    pub fn to_i64(&self) -> Option<Vec<i64>> {
        (self.dtype == Dtype::I64).then(|| {
            self.data
                .chunks_exact(8)
                .map(|b| i64::from_le_bytes(b.try_into().expect("8 bytes")))
                .collect()
        })
    }
}

/// Parses a `.npy` file's bytes.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<NpyArray> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad(path, "not a .npy file (bad magic)"));
    }
    let (header_len, start) = match bytes[6] {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(path, format!("unsupported .npy version {v}"))),
    };
    let header = bytes
        .get(start..start + header_len)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad(path, "truncated or non-text .npy header"))?;
    let descr = header_value(header, "descr")
        .ok_or_else(|| bad(path, "header has no 'descr'"))?
        .trim_matches(|c| c == '\'' || c == '"');
    let dtype = match descr {
        "|u1" | "<u1" | "u1" | "B" => Dtype::U8,
        "|b1" | "b1" | "?" => Dtype::Bool,
        "<i8" | "i8" => Dtype::I64,
        "<f4" | "f4" => Dtype::F32,
        other => {
            return Err(bad(
                path,
                format!("dtype '{other}' is not supported (use uint8)"),
            ))
        }
    };
    if header_value(header, "fortran_order") != Some("False") {
        return Err(bad(path, "Fortran-order arrays are not supported"));
    }
    let shape = header_value(header, "shape")
        .ok_or_else(|| bad(path, "header has no 'shape'"))?
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| bad(path, format!("bad shape entry '{s}'")))
        })
        .collect::<Result<Vec<_>>>()?;
    let count: usize = shape.iter().product();
    let data = &bytes[start + header_len..];
    if data.len() != count * dtype.size() {
        return Err(bad(
            path,
            format!(
                "shape {shape:?} needs {} bytes of data, file has {}",
                count * dtype.size(),
                data.len()
            ),
        ));
    }
    Ok(NpyArray {
        shape,
        dtype,
        data: data.to_vec(),
    })
}

/// Reads a `.npy` file.
pub fn read(path: &Path) -> Result<NpyArray> {
    let bytes = std::fs::read(path).map_err(|source| ClientError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse(path, &bytes)
}

/// Encodes an array as `.npy` (version 1.0) bytes.
pub fn encode(shape: &[usize], dtype: Dtype, data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_str = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape_str}, }}",
        dtype.descr()
    );
    // Pad so that the data starts on a 64-byte boundary; the header ends with '\n'.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

/// Writes a `.npy` file.
pub fn write(path: &Path, shape: &[usize], dtype: Dtype, data: &[u8]) -> Result<()> {
    debug_assert_eq!(shape.iter().product::<usize>() * dtype.size(), data.len());
    let io = |source| ClientError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut f = std::fs::File::create(path).map_err(io)?;
    f.write_all(&encode(shape, dtype, data)).map_err(io)?;
    f.sync_all().map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let data: Vec<u8> = (0..24).collect();
        let bytes = encode(&[2, 3, 4], Dtype::U8, &data);
        assert_eq!(
            (bytes.len() - 24) % 64,
            0,
            "data starts on a 64-byte boundary"
        );
        let a = parse(Path::new("x.npy"), &bytes).unwrap();
        assert_eq!(a.shape, vec![2, 3, 4]);
        assert_eq!(a.data, data);
        let one = encode(&[8], Dtype::I64, &[0; 64]);
        assert_eq!(parse(Path::new("y.npy"), &one).unwrap().shape, vec![8]);
    }

    #[test]
    fn rejects_bad_files() {
        let p = Path::new("bad.npy");
        assert!(parse(p, b"hello world").is_err());
        let mut bytes = encode(&[2, 2], Dtype::U8, &[0; 4]);
        bytes.pop();
        assert!(parse(p, &bytes).is_err());
        // An unsupported dtype (float64, big-endian int64) is refused by name. (The header is
        // edited as bytes: the magic string is not UTF-8.)
        let with_descr = |bytes: Vec<u8>, from: &str, to: &str| -> Vec<u8> {
            let at = bytes
                .windows(from.len())
                .position(|w| w == from.as_bytes())
                .expect("descr in the header");
            [&bytes[..at], to.as_bytes(), &bytes[at + from.len()..]].concat()
        };
        for descr in ["<f8", ">i8"] {
            let bytes = with_descr(encode(&[1], Dtype::I64, &[0; 8]), "<i8", descr);
            let e = parse(p, &bytes).unwrap_err().to_string();
            assert!(
                e.contains(&format!("dtype '{descr}' is not supported")),
                "{e}"
            );
        }
        // A supported dtype whose data is short of the shape is refused too.
        let short = with_descr(encode(&[1], Dtype::U8, &[0]), "|u1", "<f4");
        let e = parse(p, &short).unwrap_err().to_string();
        assert!(!e.contains("magic") && !e.contains("dtype"), "{e}");
    }

    #[test]
    fn float32_and_bool_arrays_read_as_their_dtype() {
        let values = [1.5f32, -2.0, 0.25];
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let a = parse(Path::new("f.npy"), &encode(&[3], Dtype::F32, &bytes)).unwrap();
        assert_eq!(a.dtype, Dtype::F32);
        assert_eq!(a.to_f32().unwrap(), values);
        assert_eq!(a.to_i64(), None);
        let b = parse(Path::new("b.npy"), &encode(&[2], Dtype::Bool, &[1, 0])).unwrap();
        assert_eq!(b.dtype, Dtype::Bool);
        assert_eq!(b.data, [1, 0]);
    }
}
