//! Evaluation (pure): error metrics against truth, and running simulated flights through the engine.

pub mod allan;
pub mod calibrate;
pub mod compare;
pub mod course;
pub mod flight;
pub mod heading;
pub mod outage;
pub mod plot;
pub mod report;
pub mod score;
pub mod study;
