//! The simulator (pure): motion segments → truth trajectory with exact IMU increments → IMU error
//! models → noisy IMU and GNSS logs. Everything is seeded and deterministic.

pub mod errors;
pub mod gnss;
pub mod motion;
pub mod scenario;
pub mod static_imu;

pub use scenario::{Scenario, SimulatedFlight};
