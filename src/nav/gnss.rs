//! GNSS fixes as the filter sees them, and their validation.

use super::earth::Geodetic;
use nalgebra::Vector3;

/// One GNSS epoch: antenna position and/or velocity at its time of validity.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GnssFix {
    /// Time of validity [s] (the time base of the IMU).
    pub t_s: f64,
    pub pos: Option<Geodetic>,
    /// 1-σ of the position, NED [m]; `None`: the configured default.
    pub std_pos_ned_m: Option<Vector3<f64>>,
    /// Antenna velocity, NED [m/s].
    pub v_n: Option<Vector3<f64>>,
    pub std_v_n_mps: Option<Vector3<f64>>,
}

/// Why a fix (or part of it) is unusable before it reaches the filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FixError {
    #[error("non-finite value")]
    NonFinite,
    #[error("latitude/longitude/height outside the physical range")]
    AbsurdPosition,
    #[error("speed outside the physical range")]
    AbsurdVelocity,
    #[error("σ not positive")]
    BadSigma,
}

/// Largest speed accepted from a receiver [m/s] (well above any aircraft navfuse flies on; receivers
/// under export control cut off at 515 m/s).
pub const MAX_SPEED_MPS: f64 = 600.0;

fn vec_ok(v: &Vector3<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Checks a position for physical plausibility.
pub fn check_position(p: &Geodetic) -> Result<(), FixError> {
    if !p.is_finite() {
        return Err(FixError::NonFinite);
    }
    if p.lat_rad.abs() > std::f64::consts::FRAC_PI_2
        || p.lon_rad.abs() > 2.0 * std::f64::consts::PI
        || !(-2_000.0..=100_000.0).contains(&p.alt_m)
    {
        return Err(FixError::AbsurdPosition);
    }
    Ok(())
}

pub fn check_velocity(v: &Vector3<f64>) -> Result<(), FixError> {
    if !vec_ok(v) {
        return Err(FixError::NonFinite);
    }
    if v.norm() > MAX_SPEED_MPS {
        return Err(FixError::AbsurdVelocity);
    }
    Ok(())
}

pub fn check_sigma(s: &Vector3<f64>) -> Result<(), FixError> {
    if !vec_ok(s) {
        return Err(FixError::NonFinite);
    }
    if s.iter().any(|x| *x <= 0.0) {
        return Err(FixError::BadSigma);
    }
    Ok(())
}

impl GnssFix {
    /// Horizontal course over ground [rad] and speed [m/s], when the velocity is known.
    pub fn course(&self) -> Option<(f64, f64)> {
        self.v_n
            .map(|v| (v.y.atan2(v.x), (v.x * v.x + v.y * v.y).sqrt()))
    }
}
