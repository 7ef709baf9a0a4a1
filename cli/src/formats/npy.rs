//! NumPy `.npy` reading and writing through `npyz` (C order; uint8, bool, int64 and float32,
//! the dtypes the priors, images and model references use).

use std::io::Write;
use std::path::Path;

use crate::error::{CliError, Result};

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
    /// Bytes per element.
    pub fn size(self) -> usize {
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

fn bad(path: &Path, reason: impl Into<String>) -> CliError {
    CliError::BadFile {
        path: path.display().to_string(),
        reason: reason.into(),
    }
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

/// The dtype a type string names, when it is one of those handled.
fn dtype_of(descr: &str) -> Option<Dtype> {
    match descr {
        "|u1" | "<u1" | ">u1" => Some(Dtype::U8),
        "|b1" | "<b1" | ">b1" => Some(Dtype::Bool),
        "<i8" => Some(Dtype::I64),
        "<f4" => Some(Dtype::F32),
        _ => None,
    }
}

/// The longest header read, as numpy's `max_header_size`.
const MAX_HEADER_BYTES: usize = 10_000;

/// Parses a `.npy` file's bytes (the header by `npyz`; the data is kept as little-endian bytes).
pub fn parse(path: &Path, bytes: &[u8]) -> Result<NpyArray> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad(path, "not a .npy file (bad magic)"));
    }
    // The header's length, checked against the file before npyz reads it: npyz allocates what
    // the length field says, and a 4-byte field (format 2 and 3) can say 4 GiB in a tiny file.
    let (len_at, len_bytes) = match bytes[6] {
        1 => (8, 2),
        2 | 3 => (8, 4),
        v => return Err(bad(path, format!("unknown .npy format version {v}"))),
    };
    let header_end = bytes
        .get(len_at..len_at + len_bytes)
        .map(|b| {
            b.iter()
                .rev()
                .fold(0usize, |n, &x| (n << 8) | usize::from(x))
        })
        .map(|len| len_at + len_bytes + len);
    if header_end.is_none_or(|end| end > bytes.len()) {
        return Err(bad(path, "truncated .npy header"));
    }
    // numpy itself refuses headers over 10,000 bytes (`max_header_size`); so does this.
    if header_end.is_some_and(|end| end - len_at - len_bytes > MAX_HEADER_BYTES) {
        return Err(bad(
            path,
            format!("the .npy header is over {MAX_HEADER_BYTES} bytes, as numpy refuses"),
        ));
    }
    // A plain array's header is a dict holding a shape tuple: nesting deeper is refused before
    // npyz parses it (its parser backtracks exponentially on nested brackets: a 200-byte
    // header of '{{{...' ran for minutes).
    let header_text = &bytes[len_at + len_bytes..header_end.unwrap_or(0)];
    let mut depth = 0usize;
    for &b in header_text {
        match b {
            b'{' | b'(' | b'[' => depth += 1,
            b'}' | b')' | b']' => depth = depth.saturating_sub(1),
            _ => {}
        }
        if depth > 2 {
            return Err(bad(
                path,
                "the .npy header nests deeper than a plain array's (a dict with a shape tuple)",
            ));
        }
    }
    let mut data = bytes;
    let header = npyz::NpyHeader::from_reader(&mut data)
        .map_err(|e| bad(path, format!("bad .npy header: {e}")))?;
    // `data` now starts at the array's bytes.
    let file = npyz::NpyFile::with_header(header, data);
    let descr = match file.dtype() {
        npyz::DType::Plain(ty) => ty.to_string(),
        other => other.descr(),
    };
    let dtype = dtype_of(&descr).ok_or_else(|| {
        bad(
            path,
            format!("dtype '{descr}' is not supported (use uint8)"),
        )
    })?;
    if file.order() != npyz::Order::C {
        return Err(bad(path, "Fortran-order arrays are not supported"));
    }
    let shape = file
        .shape()
        .iter()
        .map(|&d| usize::try_from(d).map_err(|_| bad(path, format!("shape entry {d} too large"))))
        .collect::<Result<Vec<_>>>()?;
    let want = shape
        .iter()
        .try_fold(dtype.size(), |n, &d| n.checked_mul(d))
        .ok_or_else(|| bad(path, format!("shape {shape:?} is too large")))?;
    if data.len() != want {
        return Err(bad(
            path,
            format!(
                "shape {shape:?} needs {want} bytes of data, file has {}",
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
    let bytes = std::fs::read(path).map_err(|source| CliError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse(path, &bytes)
}

/// Encodes an array as `.npy` bytes (by `npyz`; the data starts on a 64-byte boundary).
/// `data` holds the elements as little-endian bytes, `shape`'s product of them.
pub fn encode(shape: &[usize], dtype: Dtype, data: &[u8]) -> Vec<u8> {
    assert_eq!(
        shape.iter().product::<usize>() * dtype.size(),
        data.len(),
        "data of {} bytes does not fill shape {shape:?} of {dtype:?}",
        data.len()
    );
    let shape: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    let mut out = Vec::with_capacity(128 + data.len());
    let written = match dtype {
        Dtype::U8 => write_items(&mut out, &shape, data.iter().copied()),
        Dtype::Bool => write_items(&mut out, &shape, data.iter().map(|&b| b != 0)),
        Dtype::I64 => write_items(
            &mut out,
            &shape,
            data.chunks_exact(8)
                .map(|b| i64::from_le_bytes(b.try_into().expect("8 bytes"))),
        ),
        Dtype::F32 => write_items(
            &mut out,
            &shape,
            data.chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes"))),
        ),
    };
    written.expect("writing into memory cannot fail");
    out
}

fn write_items<T: npyz::AutoSerialize>(
    out: &mut Vec<u8>,
    shape: &[u64],
    items: impl IntoIterator<Item = T>,
) -> std::io::Result<()> {
    use npyz::WriterBuilder;
    let mut writer = npyz::WriteOptions::new()
        .default_dtype()
        .shape(shape)
        .writer(out)
        .begin_nd()?;
    writer.extend(items)?;
    writer.finish()
}

/// A uint8 `.npy` file written as its rows arrive (a rendered data set's images, too large to
/// hold in memory): the shape is fixed at the start, `finish` checks it was filled.
pub struct U8Writer {
    path: std::path::PathBuf,
    writer: npyz::NpyWriter<u8, std::io::BufWriter<std::fs::File>>,
    left: usize,
}

impl U8Writer {
    /// Creates `path` for an array of `shape`.
    pub fn create(path: &Path, shape: &[usize]) -> Result<Self> {
        use npyz::WriterBuilder;
        let io = |source| CliError::Io {
            path: path.display().to_string(),
            source,
        };
        let file = std::fs::File::create(path).map_err(io)?;
        let dims: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
        let writer = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&dims)
            .writer(std::io::BufWriter::new(file))
            .begin_nd()
            .map_err(io)?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            left: shape.iter().product(),
        })
    }

    /// Appends elements.
    pub fn push(&mut self, data: &[u8]) -> Result<()> {
        if data.len() > self.left {
            return Err(CliError::BadFile {
                path: self.path.display().to_string(),
                reason: format!("{} more bytes than the shape holds", data.len() - self.left),
            });
        }
        self.left -= data.len();
        self.writer
            .extend(data.iter().copied())
            .map_err(|source| CliError::Io {
                path: self.path.display().to_string(),
                source,
            })
    }

    /// Finishes the file (every element written).
    pub fn finish(self) -> Result<()> {
        let path = self.path.display().to_string();
        if self.left != 0 {
            return Err(CliError::BadFile {
                path,
                reason: format!("{} bytes short of the shape", self.left),
            });
        }
        self.writer
            .finish()
            .map_err(|source| CliError::Io { path, source })
    }
}

/// Writes a `.npy` file.
pub fn write(path: &Path, shape: &[usize], dtype: Dtype, data: &[u8]) -> Result<()> {
    let io = |source| CliError::Io {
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
    fn a_streamed_array_reads_back_equal_to_an_encoded_one() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.npy");
        let data: Vec<u8> = (0..2 * 3 * 5).map(|v| v as u8).collect();
        let mut w = U8Writer::create(&path, &[2, 3, 5]).unwrap();
        w.push(&data[..7]).unwrap();
        w.push(&data[7..]).unwrap();
        assert!(w.push(&[1]).is_err());
        w.finish().unwrap();
        assert_eq!(
            std::fs::read(&path).unwrap(),
            encode(&[2, 3, 5], Dtype::U8, &data)
        );
        let mut short = U8Writer::create(&dir.path().join("b.npy"), &[4]).unwrap();
        short.push(&[1, 2]).unwrap();
        assert!(short
            .finish()
            .unwrap_err()
            .to_string()
            .contains("2 bytes short"));
    }

    #[test]
    fn a_header_length_past_the_file_is_refused_before_any_allocation() {
        // Found by libFuzzer (fuzz/regressions/cli_npy): 130 bytes whose format-3 header
        // length says 4 GiB; npyz would allocate that much before failing.
        let input = include_bytes!("../../../fuzz/regressions/cli_npy/header-length-4gib");
        let e = parse(Path::new("x.npy"), input).unwrap_err().to_string();
        assert!(e.contains("truncated .npy header"), "{e}");
        for version in [1u8, 2, 3] {
            let mut v = input.to_vec();
            v[6] = version;
            assert!(parse(Path::new("x.npy"), &v).is_err());
        }
        let mut v = input.to_vec();
        v[6] = 9;
        let e = parse(Path::new("x.npy"), &v).unwrap_err().to_string();
        assert!(e.contains("unknown .npy format version 9"), "{e}");
    }

    #[test]
    fn a_header_nested_past_a_plain_arrays_is_refused_at_once() {
        // Found by libFuzzer (fuzz/regressions/cli_npy): nested '{' in the shape made npyz's
        // header parser run for minutes.
        let input = include_bytes!("../../../fuzz/regressions/cli_npy/nested-header-hang");
        let started = std::time::Instant::now();
        let e = parse(Path::new("x.npy"), input).unwrap_err().to_string();
        assert!(e.contains("nests deeper"), "{e}");
        assert!(started.elapsed() < std::time::Duration::from_secs(1));
        // Real headers still parse.
        let ok = encode(&[2, 3, 4], Dtype::U8, &[0; 24]);
        assert_eq!(parse(Path::new("x.npy"), &ok).unwrap().shape, [2, 3, 4]);
        // A header over numpy's 10,000 bytes is refused (format 2: a 4-byte length).
        let mut long = b"\x93NUMPY\x02\x00".to_vec();
        long.extend_from_slice(&20_000u32.to_le_bytes());
        long.extend(std::iter::repeat_n(b' ', 20_000));
        let e = parse(Path::new("x.npy"), &long).unwrap_err().to_string();
        assert!(e.contains("over 10000 bytes"), "{e}");
    }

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
