//! The raw flight recording: every byte every port delivered, with its host arrival time, and the
//! node's other inputs (port lost/restored, the 10 Hz tick), in the order the fuser consumed them — so
//! that replaying a recording through the fuser reproduces the live run bit for bit. The format, its
//! reader and writer live in `navfuse_proto::recording` (so that tools reading a flight need that
//! crate only); this adds what ties a recording to the fuser.

pub use navfuse_proto::recording::*;

use crate::fuse::fuser::HostOrigin;

/// The host clocks at the records' time 0 of the recording with header `h`.
pub fn host_origin(h: &RecordingHeader) -> HostOrigin {
    HostOrigin {
        monotonic_ns: h.host_monotonic_origin_ns,
        realtime_ns: h.host_realtime_origin_ns,
    }
}
