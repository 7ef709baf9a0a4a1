//! The server's error type, its one mapping to gRPC status codes ([`ServerError::code`]) and
//! its one mapping to HTTP statuses ([`ServerError::http_status`], derived from the gRPC code).

use hrmap_core::CoreError;
use hrmap_proto::ConvertError;

/// Everything a request can fail with.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServerError {
    /// A malformed field.
    #[error("{0}")]
    InvalidArgument(String),
    /// A setting the server does not start with (it names the flag, or the file and key).
    #[error("{0}")]
    Config(String),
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
    /// A map that has an anchor, asked to take another without `force`.
    #[error("map '{map}' already has the anchor {anchor}; an admin may replace it with force")]
    AnchorExists {
        /// The map.
        map: String,
        /// Its anchor.
        anchor: String,
    },
    /// The database failed; nothing was acknowledged. (Not a `source`: the message already
    /// carries the cause, and chains would print it twice.)
    #[error("storage error: {0}")]
    Store(sqlx::Error),
    /// A write transaction failed and was rolled back; nothing was stored, the request may be
    /// retried (an upload with the same id).
    #[error("not stored, retry: {0}")]
    CommitFailed(String),
    /// A `COMMIT` failed in a way that leaves its outcome unknown (an I/O error while syncing):
    /// the server stops, so that a restart replays exactly what is on disk.
    #[error("commit outcome unknown, the server stops: {0}")]
    CommitUnknown(String),
    /// A `COMMIT` whose outcome is unknown (the connection to PostgreSQL broke before it
    /// answered); the server finds out once the database answers again and merges the upload
    /// if it was stored. Retrying with the same upload id is safe: it is stored at most once.
    #[error("commit outcome unknown (the database connection broke); retry with the same upload_id: {0}")]
    CommitInDoubt(String),
    /// Cluster: the upload is stored but the owners of its partitions did not apply it in
    /// time (a node is being replaced). Retrying with the same upload id is safe: the retry is
    /// answered as a duplicate once it is applied.
    #[error("stored but not yet applied by the owners of its partitions after {waited_s} s; retry with the same upload_id")]
    NotYetApplied {
        /// Seconds waited.
        waited_s: u64,
    },
    /// The server stopped on a fatal condition (a commit of unknown outcome, a dead pipeline
    /// task): a restart replays exactly what is on disk.
    #[error("the server stopped: {0}")]
    Fatal(String),
    /// The database file fails SQLite's integrity check.
    #[error("database '{url}' fails its integrity check (PRAGMA quick_check): {}", problems.join("; "))]
    Integrity {
        /// The URL given.
        url: String,
        /// What SQLite reports.
        problems: Vec<String>,
    },
    /// The map's stored rows did not decode at start; it serves nothing until repaired.
    #[error("map '{name}' is quarantined: {reason}")]
    MapQuarantined {
        /// The map.
        name: String,
        /// What did not decode.
        reason: String,
    },
    /// The database's file system has less free space than the reserve; nothing was stored.
    #[error("upload refused, nothing stored: {0}")]
    DiskReserve(String),
    /// Creating the map would exceed `--max-maps`.
    #[error("the server holds {limit} maps, the most --max-maps allows")]
    TooManyMaps {
        /// The bound.
        limit: usize,
    },
    /// The upload id is stored with another pose or raster.
    #[error("upload_id '{upload_id}' of map '{map}' is stored (seq {seq}) with a different pose or raster; use a new id for a new upload")]
    UploadConflict {
        /// The map.
        map: String,
        /// The id.
        upload_id: String,
        /// The stored upload's sequence number.
        seq: u64,
    },
    /// The database could not be opened or migrated.
    #[error("cannot open database '{url}': {reason}")]
    Open {
        /// The URL given.
        url: String,
        /// Why.
        reason: String,
    },
    /// Another server process serves the database (the SQLite file's lock, or its connections
    /// to the PostgreSQL database).
    #[error("the database '{url}' is in use by another hrmap-server ({holder}; {how}): one server serves a database, unless every server is a cluster node of PostgreSQL (--node-id, each id once)")]
    DatabaseInUse {
        /// The URL given.
        url: String,
        /// Who holds it: its pid (and host, on PostgreSQL).
        holder: String,
        /// How it was found: the lock file, or the connections.
        how: String,
    },
    /// Stored data that does not decode (a corrupt database).
    #[error("corrupt stored data: {0}")]
    Corrupt(String),
    /// A listener or server failed.
    #[error("serving failed: {0}")]
    Serve(String),
    /// The server is past capacity (its uploads in flight or its commit queue at their
    /// bound); nothing was stored. The status carries `retry-after-ms` in its metadata.
    #[error("server busy: {limit} uploads {what}, the most it takes; nothing stored, retry after {retry_after_ms} ms")]
    Overloaded {
        /// Which bound: "in flight" (`--max-inflight-uploads`) or "queued for commit"
        /// (`--max-queued-uploads`).
        what: &'static str,
        /// The bound.
        limit: usize,
        /// The suggested wait.
        retry_after_ms: u64,
    },
    /// The vehicle uploads faster than `--vehicle-rate` allows; retry after the wait.
    #[error(
        "vehicle '{vehicle}' is over its upload rate ({rate}/s); retry after {retry_after_ms} ms"
    )]
    VehicleRateLimited {
        /// The vehicle.
        vehicle: String,
        /// The rate.
        rate: f64,
        /// The wait.
        retry_after_ms: u64,
    },
    /// The vehicle's budget of compact-update work holds less than this upload costs.
    #[error(
        "vehicle '{vehicle}' has spent its compact-update budget ({rate} cost units a second); \
         this update costs {cost} cost units; retry in {retry_after_ms} ms"
    )]
    CompactBudget {
        /// The vehicle.
        vehicle: String,
        /// The update's cost.
        cost: u64,
        /// The budget's rate.
        rate: f64,
        /// The wait.
        retry_after_ms: u64,
    },
    /// The server's budget of compact-update work (all vehicles together) holds less than
    /// this upload costs.
    #[error(
        "the server has spent its compact-update budget ({rate} cost units a second, all \
         vehicles together); this update costs {cost} cost units; retry in {retry_after_ms} ms"
    )]
    ServerCompactBudget {
        /// The update's cost.
        cost: u64,
        /// The budget's rate.
        rate: f64,
        /// The wait.
        retry_after_ms: u64,
    },
    /// The upload's pose is implausibly far from the vehicle's previous one.
    #[error("implausible upload: {0}")]
    Implausible(String),
    /// No valid token (`--auth tokens`): missing, malformed, unknown, expired or revoked.
    #[error("unauthenticated: {0}")]
    Unauthenticated(String),
    /// The token does not allow the call.
    #[error("permission denied: {0}")]
    PermissionDenied(String),
    /// The TLS files (`--tls-cert`, `--tls-key`, `--client-ca`) are missing or unusable.
    #[error("TLS: {0}")]
    Tls(String),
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
            Self::Unauthenticated(_) => tonic::Code::Unauthenticated,
            Self::PermissionDenied(_) => tonic::Code::PermissionDenied,
            Self::MapExists(_) | Self::UploadConflict { .. } => tonic::Code::AlreadyExists,
            // The database out of reach (restarting, its pool empty): retry later.
            Self::Store(
                sqlx::Error::Io(_) | sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed,
            ) => tonic::Code::Unavailable,
            Self::Store(_)
            | Self::Open { .. }
            | Self::DatabaseInUse { .. }
            | Self::Config(_)
            | Self::Integrity { .. }
            | Self::Corrupt(_)
            | Self::Tls(_)
            | Self::Serve(_) => tonic::Code::Internal,
            Self::ShuttingDown
            | Self::CommitFailed(_)
            | Self::CommitUnknown(_)
            | Self::CommitInDoubt(_)
            | Self::NotYetApplied { .. }
            | Self::Fatal(_)
            | Self::MapQuarantined { .. } => tonic::Code::Unavailable,
            Self::DiskReserve(_)
            | Self::TooManyMaps { .. }
            | Self::Overloaded { .. }
            | Self::VehicleRateLimited { .. }
            | Self::CompactBudget { .. }
            | Self::ServerCompactBudget { .. } => tonic::Code::ResourceExhausted,
            Self::Implausible(_) | Self::AnchorExists { .. } => tonic::Code::FailedPrecondition,
        }
    }
}

impl ServerError {
    /// The HTTP status of this error, from its gRPC code as gRPC's HTTP mapping has it.
    pub fn http_status(&self) -> axum::http::StatusCode {
        use axum::http::StatusCode;
        match self.code() {
            tonic::Code::InvalidArgument | tonic::Code::OutOfRange => StatusCode::BAD_REQUEST,
            tonic::Code::NotFound => StatusCode::NOT_FOUND,
            tonic::Code::AlreadyExists | tonic::Code::Aborted => StatusCode::CONFLICT,
            tonic::Code::ResourceExhausted => StatusCode::TOO_MANY_REQUESTS,
            tonic::Code::Unavailable => StatusCode::SERVICE_UNAVAILABLE,
            tonic::Code::Unauthenticated => StatusCode::UNAUTHORIZED,
            tonic::Code::PermissionDenied => StatusCode::FORBIDDEN,
            tonic::Code::DeadlineExceeded => StatusCode::GATEWAY_TIMEOUT,
            _ => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }
}

impl axum::response::IntoResponse for ServerError {
    /// The HTTP status and the message as plain text.
    fn into_response(self) -> axum::response::Response {
        (self.http_status(), format!("{self}\n")).into_response()
    }
}

impl From<sqlx::Error> for ServerError {
    fn from(e: sqlx::Error) -> Self {
        Self::Store(e)
    }
}

impl From<ServerError> for tonic::Status {
    fn from(e: ServerError) -> Self {
        let mut status = tonic::Status::new(e.code(), e.to_string());
        if let ServerError::Overloaded { retry_after_ms, .. }
        | ServerError::VehicleRateLimited { retry_after_ms, .. }
        | ServerError::CompactBudget { retry_after_ms, .. }
        | ServerError::ServerCompactBudget { retry_after_ms, .. } = e
        {
            status
                .metadata_mut()
                .insert(hrmap_proto::RETRY_AFTER_MS_KEY, retry_after_ms.into());
        }
        status
    }
}

/// Result type of the server.
pub type Result<T, E = ServerError> = std::result::Result<T, E>;
