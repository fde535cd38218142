//! Sensor data in (pure): byte and text parsers that turn logs into typed records. This part:
//! the plain-text logs (FORMATS.md CSV and the KF-GINS text formats).

pub mod clock;
pub mod logs;
pub mod table;
