//! The estimator core (pure): earth model, rotations, strapdown mechanization, error-state EKF, GNSS
//! measurement models, initialization and the navigation engine. See the crate docs for frames.

pub mod adapt;
pub mod align;
pub mod earth;
pub mod engine;
pub mod eskf;
pub mod gnss;
pub mod gnss_corr;
pub mod imu_spec;
pub mod mech;
pub mod rotation;
pub mod smoother;
pub mod stats;
pub mod timing;

pub use engine::{CalibEstimate, CalibStates, Engine, EngineConfig, Mode, Solution};
pub use gnss::GnssFix;
pub use mech::{ImuIncrement, NavState};
