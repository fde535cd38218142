//! The host's monotonic clock, in nanoseconds since the node started: the time stamp of every chunk.
//! Its origin on the host's `CLOCK_MONOTONIC` and `CLOCK_REALTIME` goes into the recording header and
//! the wire's host stamps.

use crate::fuse::fuser::HostOrigin;
use std::time::Instant;

#[derive(Debug, Clone, Copy)]
pub struct HostClock {
    origin: Instant,
    host: HostOrigin,
}

impl HostClock {
    pub fn new() -> Self {
        // `Instant` is CLOCK_MONOTONIC on Linux: read both at the same moment (within a microsecond).
        let origin = Instant::now();
        let monotonic_ns = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
            .map(|t| t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64)
            .unwrap_or(0);
        let realtime_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        HostClock {
            origin,
            host: HostOrigin {
                monotonic_ns,
                realtime_ns,
            },
        }
    }
    /// The host clocks at time 0 of [`HostClock::now_ns`].
    pub fn host_origin(&self) -> HostOrigin {
        self.host
    }
    pub fn now_ns(&self) -> u64 {
        self.origin.elapsed().as_nanos() as u64
    }
    pub fn at(&self, i: Instant) -> u64 {
        i.saturating_duration_since(self.origin).as_nanos() as u64
    }
}

impl Default for HostClock {
    fn default() -> Self {
        Self::new()
    }
}

/// The wall clock as RFC 3339 UTC (for recording headers).
pub fn utc_now_rfc3339() -> String {
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let secs = d.as_secs() as i64;
    let (y, m, day) = crate::sensors::gpstime::civil_from_days(secs.div_euclid(86_400));
    let sod = secs.rem_euclid(86_400);
    format!(
        "{y:04}-{m:02}-{day:02}T{:02}:{:02}:{:02}Z",
        sod / 3600,
        (sod % 3600) / 60,
        sod % 60
    )
}
