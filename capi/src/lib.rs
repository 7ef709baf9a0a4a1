//! The HRMap vehicle library from C and C++: `libhrmap_c` (a `cdylib` and a `staticlib`) and
//! its header `capi/include/hrmap.h`, generated from this crate by cbindgen (`capi/tests/
//! header.rs` regenerates it and fails when the committed one differs).
//!
//! The surface is small and stable: a client ([`client::hrmap_client`]) made by
//! `hrmap_connect`, freed by `hrmap_client_free`, and calls on it that read the priors at a pose
//! (`hrmap_local_map`: the tile cache and its refresh rules, values exactly those of the Rust
//! API) and queue rasters for upload (`hrmap_upload_raster`, `hrmap_flush`). Every function
//! returns one of the `HRMAP_*` codes below (0 or more is success), keeps the message of its
//! last failure for the calling thread (`hrmap_last_error`), and never unwinds into C: a panic
//! becomes [`HRMAP_ERR_PANIC`]. A client may be shared by several threads; its calls
//! serialize on the cache and the queue.
//!
//! Rust callers (the ROS 2 bridge, `hrmap-ros2`) use the same client through its safe methods
//! ([`client::hrmap_client::connect`] and the calls beside it), which the C functions wrap, so
//! that every language gets the same priors, strategies and queue.
//!
//! Ownership: a `hrmap_client *` is the caller's from `hrmap_connect` until
//! `hrmap_client_free`; every other pointer argument is borrowed for the call only; the
//! strings returned (`hrmap_last_error`, `hrmap_version`) belong to the library.

#![allow(unsafe_code)] // the C boundary: every `unsafe` block says what it relies on

pub mod client;
mod codes;
mod ffi;
pub mod options;
mod uploads;

pub use codes::*;
pub use ffi::{hrmap_last_error, hrmap_version, Failure};
