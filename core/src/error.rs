//! The one error type of the core crate.

/// Everything that can be wrong with input to the core.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CoreError {
    /// A buffer has the wrong length.
    #[error("{what} must be {expected} bytes, got {got}")]
    WrongSize {
        /// What the buffer is.
        what: &'static str,
        /// Expected length in bytes.
        expected: usize,
        /// Actual length in bytes.
        got: usize,
    },
    /// A raster value other than 0 or 1.
    #[error("raster value at flat index {index} is {value}; local rasters hold only 0 or 1")]
    NotBinary {
        /// Flat index into `[3, 200, 100]`.
        index: usize,
        /// The offending value.
        value: u8,
    },
    /// zstd data that does not decode, or decodes to more than allowed.
    #[error("{what}: invalid zstd data or larger than {limit} bytes: {reason}")]
    Zstd {
        /// What was being decoded.
        what: &'static str,
        /// The hard bound on the decompressed size.
        limit: usize,
        /// The decoder's message.
        reason: String,
    },
    /// A pose component that is NaN or infinite.
    #[error("pose {field} is not finite ({value})")]
    PoseNotFinite {
        /// The field name.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// A pose coordinate outside the supported range.
    #[error("pose {field} = {value} m is outside the supported range of +-{limit} m")]
    PoseOutOfRange {
        /// The field name.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The bound.
        limit: f64,
    },
    /// A yaw outside the supported range.
    #[error("pose yaw_rad = {value} rad is outside the supported range of +-{limit:.3} rad (4 pi); wrap it into (-pi, pi]")]
    YawOutOfRange {
        /// The value.
        value: f64,
        /// The bound.
        limit: f64,
    },
    /// Policy parameters that do not make sense.
    #[error("invalid policy parameters: {0}")]
    InvalidPolicy(String),
    /// A region request that is empty or too large.
    #[error("invalid region: {0}")]
    InvalidRegion(String),
    /// A vectorized map element that cannot be rasterized.
    #[error("invalid map element{}: {reason}", element_label(.index))]
    InvalidElement {
        /// Position of the element in its list, when known.
        index: Option<usize>,
        /// What is wrong.
        reason: String,
    },
    /// Evaluation input that cannot be scored.
    #[error("invalid evaluation input: {0}")]
    InvalidEval(String),
    /// A rasterizer half width that is not a positive distance of at most 15 m.
    #[error("half width must be a finite distance in (0, 15] m, got {0}")]
    InvalidHalfWidth(f64),
    /// A compact update that does not parse or breaks its contract.
    #[error("invalid compact update: {0}")]
    InvalidCompact(String),
    /// A query-prior capacity of 0 or above the 5,000 cells of the 0.6 m grid.
    #[error("query prior capacity must be in 1..=5000, got {0}")]
    InvalidCapacity(usize),
}

fn element_label(index: &Option<usize>) -> String {
    index.map(|i| format!(" {i}")).unwrap_or_default()
}
