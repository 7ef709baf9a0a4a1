//! Loading ONNX Runtime: the shared library named by `ORT_DYLIB_PATH` (the one in the
//! `onnxruntime` wheel; `scripts/ort-lib` fetches it), once per process. Every way this can go
//! wrong is an error that names the variable and the fix, never a panic.

use std::path::Path;
use std::sync::OnceLock;

use ort::environment::Environment;

use crate::error::{ClientError, Result};

/// The variable naming the ONNX Runtime shared library.
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

const FIX: &str = "set ORT_DYLIB_PATH to the libonnxruntime.so of the onnxruntime 1.31 wheel: \
                   `export ORT_DYLIB_PATH=$(scripts/ort-lib)`";

static ENVIRONMENT: OnceLock<std::result::Result<Environment, String>> = OnceLock::new();

/// The process's ONNX Runtime environment, loading the library on first use.
pub fn environment() -> Result<&'static Environment> {
    ENVIRONMENT
        .get_or_init(load)
        .as_ref()
        .map_err(|e| ClientError::RuntimeUnavailable(e.clone()))
}

fn load() -> std::result::Result<Environment, String> {
    let path = match std::env::var(ORT_DYLIB_ENV) {
        Ok(p) if !p.is_empty() => p,
        _ => return Err(format!("{ORT_DYLIB_ENV} is not set; {FIX}")),
    };
    if !Path::new(&path).is_file() {
        return Err(format!("{ORT_DYLIB_ENV}={path} is not a file; {FIX}"));
    }
    let builder = ort::init_from(&path).map_err(|e| {
        format!("{ORT_DYLIB_ENV}={path} is not a usable ONNX Runtime library ({e}); {FIX}")
    })?;
    builder
        .with_name("hrmap")
        .build()
        .map_err(|e| format!("ONNX Runtime from {path} failed to start: {e}"))
}
