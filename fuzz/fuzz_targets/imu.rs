//! The three IMU frame decoders on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;
use navfuse::sensors::imu_frames::{ImuDecoder, ImuProtocol};

fuzz_target!(|data: &[u8]| {
    for p in [ImuProtocol::Navfuse, ImuProtocol::Xsens, ImuProtocol::Std] {
        let mut d = ImuDecoder::new(p);
        d.push(data, |_| {});
    }
});
