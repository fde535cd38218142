//! The mixed-stream decoder (NMEA + UBX + GREIS) on arbitrary bytes, split at a fuzzed point.
#![no_main]
use libfuzzer_sys::fuzz_target;
use navfuse::sensors::gnss_decode::GnssDecoder;
use navfuse::sensors::stream::Protocols;

fuzz_target!(|data: &[u8]| {
    let cut = data.first().copied().unwrap_or(0) as usize % (data.len() + 1);
    let mut d = GnssDecoder::new(Protocols::ALL);
    d.push(&data[..cut], |_| {});
    d.push(&data[cut..], |_| {});
    d.finish(|_| {});
});
