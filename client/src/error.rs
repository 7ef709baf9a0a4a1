//! The one error type of the client crate.

use hrmap_core::CoreError;

/// Everything the client can fail with.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ClientError {
    /// The server URL is malformed or the connection failed.
    #[error("cannot connect to {url}: {reason}")]
    Connect {
        /// The URL.
        url: String,
        /// Why.
        reason: String,
    },
    /// The server answered with an error status.
    #[error("server error ({}): {message}", code_name(*code))]
    Status {
        /// gRPC code.
        code: tonic::Code,
        /// The server's message.
        message: String,
        /// The wait the server asked for before a retry (`retry-after-ms` metadata of a
        /// refusal past capacity).
        retry_after: Option<std::time::Duration>,
    },
    /// Core validation failed (pose, raster, codec).
    #[error(transparent)]
    Core(#[from] CoreError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A configuration value out of range.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// The perception stage failed for a frame.
    #[error("perception failed: {0}")]
    Perception(Box<dyn std::error::Error + Send + Sync>),
    /// The upload queue is shut down.
    #[error("the upload queue is shut down")]
    QueueClosed,
    /// ONNX Runtime's library could not be loaded (`ORT_DYLIB_PATH` unset, wrong or not
    /// ONNX Runtime); the message says how to fix it. Nothing can run until it is.
    #[error("ONNX Runtime is not available: {0}")]
    RuntimeUnavailable(String),
    /// ONNX Runtime could not load a model file (not ONNX, an operator it lacks).
    #[error("{path}: ONNX Runtime cannot load the model: {reason}")]
    ModelLoad {
        /// The model file.
        path: String,
        /// ONNX Runtime's message.
        reason: String,
    },
    /// ONNX Runtime failed while setting up a session or running one.
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
    /// A model file that breaks the model contract.
    #[error("{path} does not satisfy the model contract v1:\n  - {}", problems.join("\n  - "))]
    Contract {
        /// The model file.
        path: String,
        /// Every mismatch.
        problems: Vec<String>,
    },
    /// A server reply that breaks the protocol.
    #[error("protocol error: {0}")]
    Protocol(String),
    /// A server reply whose fields do not convert to domain values.
    #[error("bad reply from the server: {0}")]
    BadReply(#[from] hrmap_proto::ConvertError),
}

/// An error and its causes, `outer: inner: ...`, each cause once (tonic's own message is only
/// "transport error", and its causes often repeat each other), with a hint when the cause is
/// a TLS mismatch.
pub(crate) fn error_chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let text = s.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        source = s.source();
    }
    if let Some(hint) = tls_hint(&out) {
        out.push_str(" (");
        out.push_str(hint);
        out.push(')');
    }
    out
}

/// What to do about a TLS failure described by `message`, if it is one.
fn tls_hint(message: &str) -> Option<&'static str> {
    if message.contains("UnknownIssuer") {
        Some("the server's certificate is not signed by the CA given with --ca-cert")
    } else if message.contains("NotValidForName") {
        Some("the server's certificate does not name the host of the URL")
    } else if message.contains("insufficient transport security") {
        Some("the server speaks TLS: use an https:// URL and --ca-cert")
    } else if message.contains("CertificateRequired") {
        Some("the server wants a client certificate: --client-cert and --client-key")
    } else if message.contains("UnknownCA")
        || message.contains("BadCertificate")
        || message.contains("DecryptError")
    {
        Some("the server refused the client certificate: it is not signed by the server's --client-ca")
    } else if message.ends_with("connection closed") {
        Some(
            "the server closed the connection before answering: it may serve TLS (use an \
             https:// URL) or have refused this client's certificate",
        )
    } else if message.contains("InvalidContentType") || message.contains("CorruptMessage") {
        Some("the server does not speak TLS: use an http:// URL")
    } else {
        None
    }
}

impl From<tonic::Status> for ClientError {
    fn from(s: tonic::Status) -> Self {
        // A transport failure reaches the caller as a status whose causes say what happened.
        let message = match std::error::Error::source(&s) {
            Some(cause) => {
                let chain = error_chain(cause);
                if s.message().is_empty() {
                    chain
                } else {
                    format!("{}: {chain}", s.message())
                }
            }
            None => s.message().to_owned(),
        };
        let retry_after = s
            .metadata()
            .get(hrmap_proto::RETRY_AFTER_MS_KEY)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse::<u64>().ok())
            .map(std::time::Duration::from_millis);
        Self::Status {
            code: s.code(),
            message,
            retry_after,
        }
    }
}

impl ClientError {
    /// The wait the server asked for before a retry, if it asked.
    pub fn retry_after(&self) -> Option<std::time::Duration> {
        match self {
            Self::Status { retry_after, .. } => *retry_after,
            _ => None,
        }
    }

    /// Whether retrying the same request may succeed (the server was unreachable or busy, or
    /// its disk was below the reserve).
    pub fn is_transient(&self) -> bool {
        match self {
            Self::Status { code, .. } => matches!(
                code,
                tonic::Code::Unavailable
                    | tonic::Code::ResourceExhausted
                    | tonic::Code::DeadlineExceeded
                    | tonic::Code::Aborted
                    | tonic::Code::Unknown
                    | tonic::Code::Internal
            ),
            Self::Connect { .. } => true,
            _ => false,
        }
    }
}

/// Result type of the client.
pub type Result<T, E = ClientError> = std::result::Result<T, E>;

/// The canonical gRPC name of a status code (`UNAUTHENTICATED`, `RESOURCE_EXHAUSTED`, ...).
pub fn code_name(code: tonic::Code) -> String {
    let debug = format!("{code:?}");
    let mut out = String::with_capacity(debug.len() + 4);
    for (i, c) in debug.chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            out.push('_');
        }
        out.push(c.to_ascii_uppercase());
    }
    out
}

#[cfg(test)]
mod code_tests {
    #[test]
    fn codes_have_their_canonical_names() {
        use tonic::Code;
        assert_eq!(super::code_name(Code::Unauthenticated), "UNAUTHENTICATED");
        assert_eq!(
            super::code_name(Code::PermissionDenied),
            "PERMISSION_DENIED"
        );
        assert_eq!(
            super::code_name(Code::ResourceExhausted),
            "RESOURCE_EXHAUSTED"
        );
        assert_eq!(super::code_name(Code::Ok), "OK");
    }
}
