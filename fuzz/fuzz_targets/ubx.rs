//! UBX framing and payload decoding on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;
use navfuse::sensors::ubx;

fuzz_target!(|data: &[u8]| {
    let mut v = vec![0xB5, 0x62];
    v.extend_from_slice(data);
    let _ = ubx::frame(&v);
    if data.len() >= 2 {
        let _ = ubx::decode(data[0], data[1], &data[2..]);
    }
});
