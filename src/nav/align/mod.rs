//! Alignment from an unknown heading (pure): the Gaussian-sum yaw estimator bank that is the default,
//! and the seed study's sin/cos large-heading filter that is the baseline.

pub mod aligner;
pub mod gsf;
pub mod sincos;
