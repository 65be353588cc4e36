//! The process's stop request: SIGTERM, SIGINT or SIGHUP (their handlers are the command
//! line's, `cli::stop_on_signals`) set one flag, and long work polls it between
//! units (a video frame, an image, a split line, a training step) to stop within a second
//! with an error naming the signal, leaving its outputs as the atomic writes leave them.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, LazyLock};

use anyhow::Result;

static FLAG: LazyLock<Arc<AtomicUsize>> = LazyLock::new(|| Arc::new(AtomicUsize::new(0)));

/// The flag a stop signal sets to its number (0: no stop requested).
pub fn flag() -> Arc<AtomicUsize> {
    FLAG.clone()
}

/// Clears a stop request (a new command in the same process starts unstopped).
pub fn clear() {
    FLAG.store(0, Ordering::SeqCst);
}

/// The signal whose stop was requested, if one was.
pub fn requested() -> Option<usize> {
    Some(FLAG.load(Ordering::SeqCst)).filter(|&s| s != 0)
}

/// An error `stop requested by SIGTERM` (or the signal received) where a stop was requested.
pub fn check() -> Result<()> {
    match requested() {
        Some(signal) => Err(anyhow::anyhow!("stop requested by {}", signal_name(signal))),
        None => Ok(()),
    }
}

/// The name of a stop signal for messages.
pub fn signal_name(signal: usize) -> String {
    match signal {
        1 => "SIGHUP".into(),
        2 => "SIGINT".into(),
        15 => "SIGTERM".into(),
        n => format!("signal {n}"),
    }
}
