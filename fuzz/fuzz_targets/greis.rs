//! GREIS framing and message decoding on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;
use navfuse::sensors::greis;

fuzz_target!(|data: &[u8]| {
    if data.is_empty() {
        return;
    }
    if let greis::Framed::Message { len, ok: true, .. } = greis::frame(data) {
        let _ = greis::decode(&data[..len]);
    }
});
