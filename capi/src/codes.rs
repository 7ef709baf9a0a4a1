//! The return codes of every function (stable: new ones are only ever added) and the ABI
//! version.

/// The version of this C surface: raised when a function's meaning changes.
pub const HRMAP_ABI_VERSION: std::ffi::c_int = 1;

/// Success.
pub const HRMAP_OK: std::ffi::c_int = 0;
/// Success, with the priors computed from the tiles already cached: the refresh failed or did
/// not answer in time (`hrmap_last_error` says why).
pub const HRMAP_STALE: std::ffi::c_int = 1;
/// A pointer that must not be NULL was NULL.
pub const HRMAP_ERR_NULL: std::ffi::c_int = -1;
/// An argument is invalid: a string not UTF-8, a pose not finite, a raster value other than
/// 0 or 1, a malformed URL or certificate.
pub const HRMAP_ERR_INVALID_ARGUMENT: std::ffi::c_int = -2;
/// The server could not be reached.
pub const HRMAP_ERR_CONNECT: std::ffi::c_int = -3;
/// The map does not exist on the server.
pub const HRMAP_ERR_NOT_FOUND: std::ffi::c_int = -4;
/// The server refused the call (permission, bad request, unavailable...: see the message).
pub const HRMAP_ERR_SERVER: std::ffi::c_int = -5;
/// `hrmap_flush`: the queue was not acknowledged within the time given.
pub const HRMAP_ERR_TIMEOUT: std::ffi::c_int = -6;
/// The client is shutting down or its upload queue has stopped.
pub const HRMAP_ERR_CLOSED: std::ffi::c_int = -7;
/// The library panicked; the call had no effect the caller can rely on.
pub const HRMAP_ERR_PANIC: std::ffi::c_int = -8;
/// Any other failure (see the message).
pub const HRMAP_ERR_INTERNAL: std::ffi::c_int = -9;
