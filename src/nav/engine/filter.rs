//! The error-state filter with 15 or 21 states, with or without the calibration block (the time offset
//! alone, or with the lever arm), behind one type.

use super::super::earth::Geodetic;
use super::super::eskf::{Eskf, ProcessModel, SensorErrors, StateStd, UpdateReport, idx};
use super::super::mech::{ImuIncrement, NavState};
use nalgebra::Vector3;

/// The filter with 15 or 21 states, and either with the time offset (16, 22) or the whole
/// calibration block (19, 25).
#[derive(Debug, Clone)]
pub enum Filter {
    S15(Box<Eskf<{ idx::N15 }>>),
    S21(Box<Eskf<{ idx::N21 }>>),
    S16(Box<Eskf<{ idx::N16 }>>),
    S22(Box<Eskf<{ idx::N22 }>>),
    S19(Box<Eskf<{ idx::N19 }>>),
    S25(Box<Eskf<{ idx::N25 }>>),
}

/// The filter of a size (scale factors, calibration block): `$make` is expanded once per size, so
/// that the `Eskf<N>` it builds is inferred from the variant.
/// `$cal`: the time offset (and, with `$lever`, the lever arm) as states.
macro_rules! sized_filter {
    ($scale:expr, $cal:expr, $lever:expr, $make:expr) => {
        match ($scale, $cal, $lever) {
            (false, false, _) => Filter::S15(Box::new($make)),
            (true, false, _) => Filter::S21(Box::new($make)),
            (false, true, false) => Filter::S16(Box::new($make)),
            (true, true, false) => Filter::S22(Box::new($make)),
            (false, true, true) => Filter::S19(Box::new($make)),
            (true, true, true) => Filter::S25(Box::new($make)),
        }
    };
}
pub(super) use sized_filter;

/// Calls the same method on whichever filter size is in use.
macro_rules! with_filter {
    ($f:expr, $k:ident => $body:expr) => {
        match $f {
            Filter::S15($k) => $body,
            Filter::S21($k) => $body,
            Filter::S16($k) => $body,
            Filter::S22($k) => $body,
            Filter::S19($k) => $body,
            Filter::S25($k) => $body,
        }
    };
}

impl Filter {
    pub fn nav(&self) -> &NavState {
        with_filter!(self, f => &f.nav)
    }
    pub fn sensor(&self) -> &SensorErrors {
        with_filter!(self, f => &f.err)
    }
    pub fn std(&self) -> &StateStd {
        with_filter!(self, f => f.std())
    }
    pub fn omega_ib_b(&self) -> Vector3<f64> {
        with_filter!(self, f => f.omega_ib_b())
    }
    pub fn predict(&mut self, inc: &ImuIncrement) {
        with_filter!(self, f => f.predict(inc))
    }
    pub fn update_position(
        &mut self,
        p: &Geodetic,
        std: &Vector3<f64>,
        lever: &Vector3<f64>,
    ) -> UpdateReport {
        with_filter!(self, f => f.update_position(p, std, lever))
    }
    pub fn update_velocity(
        &mut self,
        v: &Vector3<f64>,
        std: &Vector3<f64>,
        lever: &Vector3<f64>,
    ) -> UpdateReport {
        with_filter!(self, f => f.update_velocity(v, std, lever))
    }
    pub fn update_zero_velocity(&mut self, std: f64) -> UpdateReport {
        with_filter!(self, f => f.update_zero_velocity(std))
    }
    pub fn update_nonholonomic(
        &mut self,
        point_b: &Vector3<f64>,
        std: &nalgebra::Vector2<f64>,
    ) -> UpdateReport {
        with_filter!(self, f => f.update_nonholonomic(point_b, std))
    }
    pub fn set_calibration_sigma(&mut self, time_offset_s: f64, lever_m: f64) {
        with_filter!(self, f => f.set_calibration_sigma(time_offset_s, lever_m))
    }
    pub fn add_time_offset(&mut self, ds: f64) {
        with_filter!(self, f => f.add_time_offset(ds))
    }
    pub fn set_time_offset_sigma(&mut self, s: f64) {
        with_filter!(self, f => f.set_time_offset_sigma(s))
    }
    /// 1-σ of the calibration states (time offset [s], lever-arm correction [m]), if present.
    pub fn calibration_std(&self) -> Option<(f64, Vector3<f64>)> {
        with_filter!(self, f => f.calibration_std())
    }
    pub fn set_gate_probability(&mut self, p: f64) {
        with_filter!(self, f => f.set_gate_probability(p))
    }
    pub fn gate_threshold(&self, dof: usize) -> f64 {
        with_filter!(self, f => f.gate().threshold(dof))
    }
    pub fn set_model(&mut self, m: ProcessModel) {
        with_filter!(self, f => f.model = m)
    }
    pub fn retard(&mut self, dt_s: f64) {
        with_filter!(self, f => f.retard(dt_s))
    }
    pub fn absorb_latency_step(&mut self, step_s: f64) -> f64 {
        with_filter!(self, f => f.absorb_latency_step(step_s))
    }
    pub fn inflate_covariance(&mut self, s: f64) {
        with_filter!(self, f => f.inflate_covariance(s))
    }
    pub fn gnss_hph_trace(&mut self, lever: &Vector3<f64>, velocity: bool) -> f64 {
        with_filter!(self, f => f.gnss_hph_trace(lever, velocity))
    }
    pub fn add_block_variance(&mut self, base: usize, var: f64) {
        with_filter!(self, f => f.add_block_variance(base, var))
    }
    pub fn floor_block_variance_along(&mut self, base: usize, u: &Vector3<f64>, var: f64) {
        with_filter!(self, f => f.floor_block_variance_along(base, u, var))
    }
    /// Propagates the covariance over the IMU steps since its last propagation.
    pub fn flush_covariance(&mut self) {
        with_filter!(self, f => f.flush_covariance())
    }
    /// Variance of the heading error (the down component of φ) [rad²].
    pub fn heading_variance(&self) -> f64 {
        with_filter!(self, f => f.p[(idx::ATT + 2, idx::ATT + 2)])
    }

    pub fn enable_smoother(
        &mut self,
        max_segment_s: f64,
        store: Option<crate::nav::smoother::SharedStore>,
    ) {
        with_filter!(self, f => f.enable_smoother(max_segment_s, store))
    }
    pub fn finish_smoother(&mut self, run: u32) -> Option<crate::nav::smoother::SmoothedRun> {
        with_filter!(self, f => f.finish_smoother(run))
    }
    pub fn smoother_step(&self) -> Option<u64> {
        with_filter!(self, f => f.smoother_step())
    }

    pub fn reset_heading(&mut self, yaw_rad: f64, var: f64) {
        with_filter!(self, f => f.reset_heading(yaw_rad, var))
    }
    pub fn reset_pos_vel(
        &mut self,
        pos: &Geodetic,
        std_pos: &Vector3<f64>,
        v_n: Option<(&Vector3<f64>, &Vector3<f64>)>,
        lever: &Vector3<f64>,
    ) {
        with_filter!(self, f => f.reset_position_velocity(pos, std_pos, v_n, lever))
    }
}
