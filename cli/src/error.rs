//! The one error type of the tools crate (file formats, dataset readers, replays, commands).

use hrmap_client::ClientError;
use hrmap_core::CoreError;

/// Everything the tools can fail with.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CliError {
    /// The vehicle library failed (connection, server status, ONNX Runtime, model contract).
    #[error(transparent)]
    Client(#[from] ClientError),
    /// Core validation failed (pose, raster, codec).
    #[error(transparent)]
    Core(#[from] CoreError),
    /// An anchor, a projection or a GIS format failed.
    #[error(transparent)]
    Gis(#[from] hrmap_gis::GisError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A file with bad contents (CSV, .npy, JSON, a dataset table).
    #[error("{path}: {reason}")]
    BadFile {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// An option or argument out of range.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// The camera renderer refused a setting or a scene.
    #[error(transparent)]
    Render(#[from] hrmap_render::RenderError),
    /// A report could not be encoded as JSON.
    #[error("cannot encode JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// A task of a run (a simulated vehicle, the monitor) panicked or was cancelled.
    #[error("{task} failed: {source}")]
    Task {
        /// Which task.
        task: &'static str,
        /// Why it ended.
        source: tokio::task::JoinError,
    },
    /// A server process started by the tools misbehaved (exited early, printed no address).
    #[error("local server: {0}")]
    LocalServer(String),
}

/// Result type of the tools.
pub type Result<T, E = CliError> = std::result::Result<T, E>;

/// Reads a text file; an I/O error names the file.
pub(crate) fn read_text(path: &std::path::Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| CliError::Io {
        path: path.display().to_string(),
        source,
    })
}
