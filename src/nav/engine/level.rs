//! Stationarity detection and levelling (roll and pitch from the mean specific force, body FRD).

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
