//! What every entry point shares: the failure type and its code, the calling thread's last
//! message, the guard that turns a panic into a code, and C string arguments.

use std::cell::RefCell;
use std::ffi::{c_char, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};

use hrmap_client::ClientError;

use crate::codes::*;

/// A failed call: its code (one of the `HRMAP_ERR_*` values) and message. The C functions
/// return the code and keep the message for `hrmap_last_error`; the Rust calls return it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Failure {
    /// The `HRMAP_ERR_*` code.
    pub code: i32,
    /// What failed.
    pub message: String,
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} (code {})", self.message, self.code)
    }
}

impl std::error::Error for Failure {}

impl Failure {
    pub(crate) fn new(code: i32, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
        }
    }

    pub(crate) fn null(what: &str) -> Self {
        Self::new(HRMAP_ERR_NULL, format!("{what} is NULL"))
    }

    pub(crate) fn invalid(message: impl Into<String>) -> Self {
        Self::new(HRMAP_ERR_INVALID_ARGUMENT, message)
    }
}

impl From<ClientError> for Failure {
    fn from(e: ClientError) -> Self {
        let code = match &e {
            ClientError::Connect { .. } => HRMAP_ERR_CONNECT,
            ClientError::Status { code, .. } => match code {
                tonic::Code::NotFound => HRMAP_ERR_NOT_FOUND,
                tonic::Code::InvalidArgument => HRMAP_ERR_INVALID_ARGUMENT,
                tonic::Code::Unavailable => HRMAP_ERR_CONNECT,
                _ => HRMAP_ERR_SERVER,
            },
            ClientError::Core(_) | ClientError::Config(_) => HRMAP_ERR_INVALID_ARGUMENT,
            ClientError::QueueClosed => HRMAP_ERR_CLOSED,
            _ => HRMAP_ERR_INTERNAL,
        };
        Self::new(code, e.to_string())
    }
}

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn set_last_error(message: &str) {
    // A message with a NUL in it is cut there rather than lost.
    let text = message.split('\0').next().unwrap_or_default();
    let c = CString::new(text).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = c);
}

/// Runs `body` for an entry point: its `Ok` code (0 or more) is returned, a failure's code is
/// returned with its message kept for this thread, and a panic becomes [`HRMAP_ERR_PANIC`].
/// A success clears the thread's message unless it is a [`HRMAP_STALE`] warning (whose reason
/// `body` set).
pub(crate) fn guard(body: impl FnOnce() -> Result<i32, Failure>) -> i32 {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(code)) => {
            if code == HRMAP_OK {
                set_last_error("");
            }
            code
        }
        Ok(Err(f)) => {
            set_last_error(&f.message);
            f.code
        }
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown".into());
            set_last_error(&format!("internal error (panic): {what}"));
            HRMAP_ERR_PANIC
        }
    }
}

/// Keeps `message` as this thread's last message (for a [`HRMAP_STALE`] result).
pub(crate) fn warn(message: &str) {
    set_last_error(message);
}

/// The UTF-8 string at `ptr`, which must not be NULL.
///
/// # Safety
/// `ptr` is NULL or points to a NUL-terminated string that stays valid for the call.
pub(crate) unsafe fn required_str<'a>(ptr: *const c_char, what: &str) -> Result<&'a str, Failure> {
    // SAFETY: the caller's contract above.
    unsafe { optional_str(ptr, what) }?.ok_or_else(|| Failure::null(what))
}

/// The UTF-8 string at `ptr`, or `None` when it is NULL.
///
/// # Safety
/// As [`required_str`].
pub(crate) unsafe fn optional_str<'a>(
    ptr: *const c_char,
    what: &str,
) -> Result<Option<&'a str>, Failure> {
    if ptr.is_null() {
        return Ok(None);
    }
    // SAFETY: not NULL, and NUL-terminated and valid for the call by the caller's contract.
    let c = unsafe { CStr::from_ptr(ptr) };
    c.to_str()
        .map(Some)
        .map_err(|_| Failure::invalid(format!("{what} is not UTF-8")))
}

/// The calling thread's last failure message: empty when its last call succeeded. The string
/// belongs to the library and stays valid until this thread's next call; never NULL.
#[no_mangle]
pub extern "C" fn hrmap_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// The library's version, `MAJOR.MINOR.PATCH` (a static string; never NULL).
#[no_mangle]
pub extern "C" fn hrmap_version() -> *const c_char {
    static VERSION: &CStr =
        match CStr::from_bytes_with_nul(concat!(env!("CARGO_PKG_VERSION"), "\0").as_bytes()) {
            Ok(v) => v,
            Err(_) => c"unknown",
        };
    VERSION.as_ptr()
}

/// The ABI version this library implements ([`HRMAP_ABI_VERSION`]).
#[no_mangle]
pub extern "C" fn hrmap_abi_version() -> std::ffi::c_int {
    HRMAP_ABI_VERSION
}

/// Makes writing to a socket its peer closed an error rather than the end of the host process:
/// SIGPIPE is ignored when its disposition is still the default (as gRPC's C core does); a host
/// that handles SIGPIPE itself keeps its handler. Called by every connect.
pub(crate) fn ignore_sigpipe() {
    // SAFETY: sigaction with a NULL new action only reads the current one into `old`; the
    // second call installs SIG_IGN, a valid disposition, with an empty mask.
    unsafe {
        let mut old: libc::sigaction = std::mem::zeroed();
        if libc::sigaction(libc::SIGPIPE, std::ptr::null(), &mut old) == 0
            && old.sa_sigaction == libc::SIG_DFL
        {
            let mut ignore: libc::sigaction = std::mem::zeroed();
            ignore.sa_sigaction = libc::SIG_IGN;
            libc::sigemptyset(&mut ignore.sa_mask);
            libc::sigaction(libc::SIGPIPE, &ignore, std::ptr::null_mut());
        }
    }
}
