//! Glue with the outside world — files, serial ports, pseudo-terminals, Zenoh, the clock: everything
//! that does I/O lives here or in the binary, never in the pure core. Async tasks only move bytes and
//! samples between bounded channels and call the core.

pub mod clock;
pub mod node;
pub mod pty;
pub mod recorder;
pub mod serial;
pub mod study;
pub mod zenoh_io;

/// Peak resident memory of this process [KiB], from /proc (Linux); none elsewhere.
pub fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
}
