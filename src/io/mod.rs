//! Glue with the outside world (files, later serial ports and Zenoh): everything that does I/O lives
//! here or in the binary, never in the pure core.

pub mod study;

/// Peak resident memory of this process [KiB], from /proc (Linux); none elsewhere.
pub fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
}
