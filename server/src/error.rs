//! The server's error type and its one mapping to gRPC statuses.

use hrmap_core::CoreError;
use hrmap_proto::ConvertError;

/// Everything a request can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// A malformed field.
    #[error("{0}")]
    InvalidArgument(String),
    /// A wire message that does not convert.
    #[error(transparent)]
    Convert(#[from] ConvertError),
    /// Input the core rejects.
    #[error(transparent)]
    Core(#[from] CoreError),
    /// No map of that name.
    #[error("map '{0}' not found")]
    MapNotFound(String),
    /// A map of that name exists.
    #[error("map '{0}' already exists")]
    MapExists(String),
    /// The database failed; nothing was acknowledged. (Not a `source`: the message already
    /// carries the cause, and chains would print it twice.)
    #[error("storage error: {0}")]
    Store(sqlx::Error),
    /// A group commit failed; the upload was not stored and may be retried with the same id.
    #[error("upload not stored, retry: {0}")]
    CommitFailed(String),
    /// The database could not be opened or migrated.
    #[error("cannot open database '{url}': {reason}")]
    Open {
        /// The URL given.
        url: String,
        /// Why.
        reason: String,
    },
    /// Stored data that does not decode (a corrupt database).
    #[error("corrupt stored data: {0}")]
    Corrupt(String),
    /// A listener or server failed.
    #[error("serving failed: {0}")]
    Serve(String),
    /// The server is shutting down and takes no more uploads.
    #[error("server is shutting down")]
    ShuttingDown,
}

impl ServerError {
    /// The gRPC status code of this error.
    pub fn code(&self) -> tonic::Code {
        match self {
            Self::InvalidArgument(_) | Self::Convert(_) | Self::Core(_) => {
                tonic::Code::InvalidArgument
            }
            Self::MapNotFound(_) => tonic::Code::NotFound,
            Self::MapExists(_) => tonic::Code::AlreadyExists,
            Self::Store(_) | Self::Open { .. } | Self::Corrupt(_) | Self::Serve(_) => {
                tonic::Code::Internal
            }
            Self::ShuttingDown | Self::CommitFailed(_) => tonic::Code::Unavailable,
        }
    }
}

impl From<sqlx::Error> for ServerError {
    fn from(e: sqlx::Error) -> Self {
        Self::Store(e)
    }
}

impl From<ServerError> for tonic::Status {
    fn from(e: ServerError) -> Self {
        tonic::Status::new(e.code(), e.to_string())
    }
}

/// Result type of the server.
pub type Result<T, E = ServerError> = std::result::Result<T, E>;
