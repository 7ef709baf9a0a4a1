//! Third-party decoders behind a guard: the Arrow IPC and Parquet readers and geo's polygon
//! union can panic on corrupt input (an `unwrap` on a negative length in a feather footer was
//! found by fuzzing), so the dataset readers run them through [`guarded`], which turns such a
//! panic into an error naming the file instead of a crash.
//!
//! [`in_guard`] says whether the current thread is inside a guard, so a fuzz target's panic
//! hook can abort on every other panic (`crate::fuzzing::abort_on_unguarded_panics`).

use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};

thread_local! {
    static DEPTH: Cell<u32> = const { Cell::new(0) };
}

/// Runs `f`; a panic inside it is returned as `Err(message)`.
pub fn guarded<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    DEPTH.with(|d| d.set(d.get() + 1));
    let result = catch_unwind(AssertUnwindSafe(f));
    DEPTH.with(|d| d.set(d.get() - 1));
    result.map_err(|payload| {
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".to_owned());
        format!("the decoder failed on corrupt data ({message})")
    })
}

/// Whether the current thread runs inside [`guarded`].
pub fn in_guard() -> bool {
    DEPTH.with(|d| d.get() > 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_inside_becomes_an_error_and_the_depth_is_restored() {
        assert!(!in_guard());
        assert_eq!(guarded(|| 7), Ok(7));
        let e = guarded(|| {
            assert!(in_guard());
            let lengths: Vec<u8> = Vec::new();
            lengths.first().copied().expect("length")
        })
        .unwrap_err();
        assert!(e.contains("length"), "{e}");
        assert!(!in_guard());
    }
}
