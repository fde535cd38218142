//! Sensor data in (pure): parsers that turn bytes and text into typed records, in chunks of any size,
//! never panicking on input from outside.
//! - text logs: FORMATS.md CSV and the KF-GINS formats ([`logs`], [`table`]), IMU stamps ([`clock`]);
//! - receiver streams: NMEA 0183 ([`nmea`]), u-blox UBX ([`ubx`]), Javad GREIS ([`greis`]), mixed on one
//!   port ([`stream`]), gathered into fixes ([`gnss_decode`]) on GPS time ([`gpstime`]);
//! - IMU binary frames ([`imu_frames`]).

pub mod clock;
pub mod fastfmt;
pub mod gnss_decode;
pub mod gpstime;
pub mod greis;
pub mod imu_frames;
pub mod logs;
pub mod nmea;
pub mod num;
pub mod sbet;
pub mod stream;
pub mod synth;
pub mod table;
pub mod ubx;
