//! NMEA framing and sentence decoding on arbitrary bytes after a '$'.
#![no_main]
use libfuzzer_sys::fuzz_target;
use navfuse::sensors::nmea;

fuzz_target!(|data: &[u8]| {
    let mut v = vec![b'$'];
    v.extend_from_slice(data);
    if let (nmea::Framed::Sentence { start, end, .. }, _) = nmea::frame(&v) {
        let _ = nmea::decode(&v[start..end]);
    }
    let _ = nmea::decode(&v);
});
