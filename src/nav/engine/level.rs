//! Stationarity detection and levelling (roll and pitch from the mean specific force, body FRD), and
//! what a stationary specific force says about the accelerometer bias the spec assumed.

use super::super::mech::ImuIncrement;
use nalgebra::Vector3;
use std::collections::VecDeque;

/// Stationarity detector over a sliding window of IMU samples.
#[derive(Debug, Clone)]
pub(super) struct StillDetector {
    window_s: f64,
    samples: VecDeque<(f64, f64, Vector3<f64>)>, // (dt, |f|, ω)
    sum_dt: f64,
    sum_f: f64,
    sum_f2: f64,
    sum_w: Vector3<f64>,
}

impl StillDetector {
    pub(super) fn new(window_s: f64) -> Self {
        StillDetector {
            window_s,
            samples: VecDeque::new(),
            sum_dt: 0.0,
            sum_f: 0.0,
            sum_f2: 0.0,
            sum_w: Vector3::zeros(),
        }
    }
    pub(super) fn push(&mut self, inc: &ImuIncrement) {
        let f = inc.f_b().norm();
        let w = inc.omega_b();
        self.samples.push_back((inc.dt_s, f, w));
        self.sum_dt += inc.dt_s;
        self.sum_f += f;
        self.sum_f2 += f * f;
        self.sum_w += w;
        while self.sum_dt > self.window_s && self.samples.len() > 1 {
            let (dt, f, w) = self.samples.pop_front().expect("non-empty");
            self.sum_dt -= dt;
            self.sum_f -= f;
            self.sum_f2 -= f * f;
            self.sum_w -= w;
        }
    }
    pub(super) fn full(&self) -> bool {
        self.sum_dt >= 0.95 * self.window_s
    }
    /// (σ of |f|, mean ω)
    pub(super) fn stats(&self) -> (f64, Vector3<f64>) {
        let n = self.samples.len().max(1) as f64;
        let mean = self.sum_f / n;
        let var = (self.sum_f2 / n - mean * mean).max(0.0);
        (var.sqrt(), self.sum_w / n)
    }
}

/// Accumulates the stationary specific force and rate for levelling.
#[derive(Debug, Clone, Default)]
pub(super) struct Leveller {
    pub(super) sum_dv: Vector3<f64>,
    pub(super) sum_dtheta: Vector3<f64>,
    pub(super) sum_t: f64,
}

impl Leveller {
    pub(super) fn push(&mut self, inc: &ImuIncrement) {
        self.sum_dv += inc.dvel_b;
        self.sum_dtheta += inc.dtheta_b;
        self.sum_t += inc.dt_s;
    }
    /// Roll and pitch from the mean specific force (a level IMU reads (0, 0, −g)).
    pub(super) fn roll_pitch(&self) -> (f64, f64) {
        let f = self.sum_dv / self.sum_t;
        let roll = (-f.y).atan2(-f.z);
        let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
        (roll, pitch)
    }
}

/// At rest the accelerometer measures gravity, so |mean f| − γ is the bias along the vertical
/// (plus the white noise averaged over the levelling, `var_mean` [(m/s²)²], and — without a
/// position — the ±0.026 m/s² by which normal gravity varies between equator and pole). Where it
/// lies more than 3σ beyond the spec's initial bias σ along that vertical (the body axes' σ
/// projected on the measured f, whatever way the IMU is mounted), the spec is contradicted by the
/// one component a
/// levelling can see: every axis' σ becomes at least |that bias| (a sensor whose vertical bias is
/// 100 times its datasheet's is no better horizontally, where levelling reads the bias as tilt), so
/// that the first turns can separate bias from tilt instead of the velocity innovations exceeding
/// an overconfident covariance — the ×100 turn-on bias spiral of the mismatch study. `None`: the
/// spec fits (the value is not taken: the filter estimates the vertical bias from GNSS in seconds).
pub(super) fn level_accel_sigma(
    f_mean_b: &Vector3<f64>,
    pos: Option<(f64, f64)>,
    var_mean: f64,
    spec_sigma: &Vector3<f64>,
) -> Option<Vector3<f64>> {
    use crate::nav::earth::normal_gravity;
    let (gamma, gamma_unc) = match pos {
        Some((lat, alt)) => (normal_gravity(lat, alt), 0.0),
        None => {
            let (eq, pole) = (
                normal_gravity(0.0, 0.0),
                normal_gravity(std::f64::consts::FRAC_PI_2, 0.0),
            );
            (0.5 * (eq + pole), 0.5 * (pole - eq))
        }
    };
    let f_norm = f_mean_b.norm();
    let e = f_norm - gamma;
    let u = f_mean_b / f_norm;
    let spec_v = u.component_mul(spec_sigma).norm_squared();
    let noise = var_mean + gamma_unc * gamma_unc;
    (e.is_finite() && e * e > 9.0 * (spec_v + noise))
        .then(|| spec_sigma.map(|s| s.max(e.abs() - gamma_unc)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stationary_specific_force_far_from_gravity_widens_the_accelerometer_bias_sigma() {
        let lat = 40f64.to_radians();
        let g = crate::nav::earth::normal_gravity(lat, 1500.0);
        let spec = Vector3::repeat(0.5e-3 * 9.80665); // 0.5 mg
        let mg = 9.80665e-3;
        // A level IMU at rest reads (0, 0, −|f|).
        let up = |f: f64| Vector3::new(0.0, 0.0, -f);
        // 40 mg off with the position known: every axis' σ becomes 40 mg.
        let s = level_accel_sigma(&up(g + 40.0 * mg), Some((lat, 1500.0)), 1e-10, &spec).unwrap();
        assert!(s.iter().all(|v| (v - 40.0 * mg).abs() < 1e-9), "{s:?}");
        // Below it the sign does not matter.
        assert!(level_accel_sigma(&up(g - 40.0 * mg), Some((lat, 1500.0)), 1e-10, &spec).is_some());
        // Within 3σ of the spec (1.2 mg against 0.5 mg): the spec stands.
        assert_eq!(
            level_accel_sigma(&up(g + 1.2 * mg), Some((lat, 1500.0)), 1e-10, &spec),
            None
        );
        // Without a position the latitude's ±2.65 mg of normal gravity is in the noise: 5 mg off
        // is not evidence, 40 mg is (less the unknown part).
        assert_eq!(
            level_accel_sigma(&up(g + 5.0 * mg), None, 1e-10, &spec),
            None
        );
        let s = level_accel_sigma(&up(g + 40.0 * mg), None, 1e-10, &spec).unwrap();
        assert!((30.0 * mg..40.0 * mg).contains(&s.x), "{s:?}");
        // A spec that covers it (20 mg, navfuse's default) is left alone at 14 mg (the drive's).
        let wide = Vector3::repeat(20.0 * mg);
        assert_eq!(
            level_accel_sigma(&up(g + 14.0 * mg), Some((lat, 1500.0)), 1e-10, &wide),
            None
        );
        // The σ compared is the one along the measured vertical: an IMU mounted with its x axis
        // down, whose x accelerometer is specified at 20 mg and the others at 0.5 mg, is judged
        // by the 20 mg.
        let mixed = Vector3::new(20.0 * mg, 0.5 * mg, 0.5 * mg);
        let x_down = Vector3::new(-(g + 14.0 * mg), 0.0, 0.0);
        assert_eq!(
            level_accel_sigma(&x_down, Some((lat, 1500.0)), 1e-10, &mixed),
            None
        );
        assert!(
            level_accel_sigma(&up(g + 14.0 * mg), Some((lat, 1500.0)), 1e-10, &mixed).is_some()
        );
    }
}
