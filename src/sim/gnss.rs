//! Simulated GNSS fixes from a truth trajectory: antenna position and velocity (with the lever arm), white
//! noise of the configured σ, rate, latency (the fix written at `t` is the truth of `t − latency`),
//! outages and outliers. Seeded and deterministic.

use super::errors::{Stream, gauss, gauss3, rng_for};
use super::motion::Trajectory;
use crate::nav::earth;
use crate::nav::gnss::GnssFix;
use nalgebra::Vector3;
use rand_distr::{Distribution, StandardUniform};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssSimConfig {
    pub rate_hz: f64,
    /// 1-σ white position noise N, E, D [m].
    pub std_pos_ned_m: [f64; 3],
    /// 1-σ white velocity noise N, E, D [m/s].
    pub std_vel_ned_mps: [f64; 3],
    /// The fix stamped `t` describes the antenna at `t − latency_s`.
    pub latency_s: f64,
    /// Antenna position in the body frame [m].
    pub lever_arm_b_m: [f64; 3],
    /// The velocity's time of validity relative to the position's [s]: a receiver that averages its
    /// velocity over the last epoch reports the motion of half an epoch earlier (negative).
    pub velocity_time_offset_s: f64,
    /// Write the velocity columns.
    pub velocity: bool,
    /// Write the σ columns (otherwise the filter uses its configured default).
    pub report_std: bool,
    /// No fixes in these windows, seconds from the flight start: `[[start, end], …]`.
    pub outages_s: Vec<[f64; 2]>,
    /// Epochs (seconds from the start) whose position gets `outlier_offset_ned_m` added.
    pub outlier_times_s: Vec<f64>,
    pub outlier_offset_ned_m: [f64; 3],
    /// Probability of a random outlier per epoch, and its horizontal size [m].
    pub outlier_probability: f64,
    pub outlier_size_m: f64,
    /// First fix after this long from the start [s].
    pub first_fix_s: f64,
    /// Time-correlated position error on top of the white noise (multipath, atmosphere): a
    /// first-order Gauss–Markov process per axis N, E, D with this σ [m] and correlation time [s].
    /// Not in the reported σ: a filter must find it (0: none).
    #[serde(default)]
    pub gm_sigma_m: f64,
    #[serde(default = "default_gm_tau_s")]
    pub gm_tau_s: f64,
}

fn default_gm_tau_s() -> f64 {
    60.0
}

impl Default for GnssSimConfig {
    fn default() -> Self {
        GnssSimConfig {
            rate_hz: 10.0,
            std_pos_ned_m: [0.5, 0.5, 1.5],
            std_vel_ned_mps: [0.05, 0.05, 0.05],
            latency_s: 0.0,
            lever_arm_b_m: [0.0, 0.0, 0.0],
            velocity_time_offset_s: 0.0,
            velocity: true,
            report_std: true,
            outages_s: Vec::new(),
            outlier_times_s: Vec::new(),
            outlier_offset_ned_m: [50.0, 0.0, 0.0],
            outlier_probability: 0.0,
            outlier_size_m: 50.0,
            first_fix_s: 0.0,
            gm_sigma_m: 0.0,
            gm_tau_s: default_gm_tau_s(),
        }
    }
}

impl GnssSimConfig {
    /// Positive rate, non-negative σ, finite values.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.rate_hz > 0.0 && self.rate_hz.is_finite()) {
            return Err(format!(
                "gnss.rate_hz must be positive, got {}",
                self.rate_hz
            ));
        }
        let all = self
            .std_pos_ned_m
            .iter()
            .chain(self.std_vel_ned_mps.iter())
            .chain(self.lever_arm_b_m.iter())
            .chain(self.outlier_offset_ned_m.iter());
        if all.clone().any(|v| !v.is_finite())
            || self.std_pos_ned_m.iter().any(|v| *v < 0.0)
            || self.std_vel_ned_mps.iter().any(|v| *v < 0.0)
        {
            return Err("gnss σ and offsets must be finite, σ non-negative".into());
        }
        if !(0.0..=1.0).contains(&self.outlier_probability) {
            return Err("gnss.outlier_probability must be in [0, 1]".into());
        }
        if !self.velocity_time_offset_s.is_finite() || self.velocity_time_offset_s.abs() > 1.0 {
            return Err("gnss.velocity_time_offset_s must be within ±1 s".into());
        }
        if !self.latency_s.is_finite() || self.latency_s < 0.0 {
            return Err("gnss.latency_s must be ≥ 0".into());
        }
        Ok(())
    }
}

/// Generates the fixes of a flight. Epochs are on the grid `t0 + k/rate`.
pub fn generate(traj: &Trajectory, cfg: &GnssSimConfig, seed: u64) -> Vec<GnssFix> {
    let mut rng = rng_for(seed, Stream::Gnss);
    let mut out_rng = rng_for(seed, Stream::Outliers);
    let Some(first) = traj.truth.first() else {
        return Vec::new();
    };
    let t0 = first.t_s;
    let t_end = traj.truth.last().map(|s| s.t_s).unwrap_or(t0);
    let lever = Vector3::from(cfg.lever_arm_b_m);
    let sp = Vector3::from(cfg.std_pos_ned_m);
    let sv = Vector3::from(cfg.std_vel_ned_mps);
    let period = 1.0 / cfg.rate_hz;
    // Its own stream: switching the correlated error on leaves the white noise as it was.
    let mut gm_rng = rng_for(seed, Stream::GnssCorrelated);
    let gm_a = (-period / cfg.gm_tau_s.max(1e-9)).exp();
    let mut gm = gauss3(&mut gm_rng) * cfg.gm_sigma_m;
    let mut fixes = Vec::new();
    let mut k: u64 = 0;
    loop {
        let t = t0 + k as f64 * period;
        k += 1;
        if t > t_end + 1e-9 {
            break;
        }
        // Draw the noise for every epoch, used or not, so that outages do not shift the noise sequence.
        let n_pos = gauss3(&mut rng).component_mul(&sp) + gm;
        if cfg.gm_sigma_m > 0.0 {
            gm = gm * gm_a + gauss3(&mut gm_rng) * (cfg.gm_sigma_m * (1.0 - gm_a * gm_a).sqrt());
        }
        let n_vel = gauss3(&mut rng).component_mul(&sv);
        let u: f64 = StandardUniform.sample(&mut out_rng);
        let ang = gauss(&mut out_rng);
        let rel = t - t0;
        if rel < cfg.first_fix_s - 1e-9 {
            continue;
        }
        if cfg
            .outages_s
            .iter()
            .any(|w| rel >= w[0] - 1e-9 && rel < w[1] - 1e-9)
        {
            continue;
        }
        let Some(tr) = traj.truth_at(t - cfg.latency_s) else {
            continue;
        };
        let c_nb = tr.q_nb.to_rotation_matrix().into_inner();
        let l_n = c_nb * lever;
        let mut d_n = l_n + n_pos;
        if cfg
            .outlier_times_s
            .iter()
            .any(|o| (o - rel).abs() < 0.5 * period)
        {
            d_n += Vector3::from(cfg.outlier_offset_ned_m);
        }
        if u < cfg.outlier_probability {
            let a = ang * std::f64::consts::PI;
            d_n += Vector3::new(a.cos(), a.sin(), 0.0) * cfg.outlier_size_m;
        }
        let pos = tr.pos.offset_ned(&d_n);
        let tv = if cfg.velocity_time_offset_s == 0.0 {
            tr
        } else {
            match traj.truth_at(t - cfg.latency_s + cfg.velocity_time_offset_s) {
                Some(x) => x,
                None => continue,
            }
        };
        let c_nb_v = tv.q_nb.to_rotation_matrix().into_inner();
        let w_in = earth::omega_ie_n(tv.pos.lat_rad) + earth::omega_en_n(&tv.pos, &tv.v_n);
        let v_ant = tv.v_n + c_nb_v * tv.omega_ib_b.cross(&lever) - w_in.cross(&(c_nb_v * lever));
        fixes.push(GnssFix {
            t_s: t,
            pos: Some(pos),
            std_pos_ned_m: cfg.report_std.then_some(sp.map(|v| v.max(1e-3))),
            v_n: cfg.velocity.then_some(v_ant + n_vel),
            std_v_n_mps: (cfg.velocity && cfg.report_std).then_some(sv.map(|v| v.max(1e-3))),
        });
    }
    fixes
}

#[cfg(test)]
mod correlated_error_tests {
    use super::*;
    use crate::sim::scenario::Scenario;

    #[test]
    fn the_correlated_position_error_has_its_sigma_and_correlation_time() {
        let mut sc = Scenario::builtin("s-turns").unwrap();
        sc.imu_rate_hz = 10.0;
        let traj = sc.trajectory().unwrap();
        let white = GnssSimConfig {
            rate_hz: 1.0,
            std_pos_ned_m: [0.0; 3],
            ..GnssSimConfig::default()
        };
        let gm = GnssSimConfig {
            gm_sigma_m: 1.0,
            gm_tau_s: 60.0,
            ..white.clone()
        };
        // North error of the correlated runs against the error-free one, over 20 seeds.
        let a = generate(&traj, &white, 7);
        let (mut s2, mut s11, mut n) = (0.0, 0.0, 0.0);
        for seed in 0..20 {
            let b = generate(&traj, &gm, seed);
            let e: Vec<f64> = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (y.pos.unwrap().lat_rad - x.pos.unwrap().lat_rad) * 6_378_137.0)
                .collect();
            s2 += e.iter().map(|v| v * v).sum::<f64>();
            s11 += e.windows(2).map(|w| w[0] * w[1]).sum::<f64>();
            n += e.len() as f64;
        }
        let sigma = (s2 / n).sqrt();
        let lag1 = s11 / s2;
        println!("σ {sigma:.3} m, lag-1 {lag1:.4}");
        // σ 1 m and the one-second correlation exp(−1/60) = 0.983 (each 314 s flight holds only a
        // few correlation times: the sample values are loose; measured 0.993 m, 0.9796).
        assert!((sigma - 1.0).abs() < 0.1, "σ {sigma}");
        assert!((lag1 - 0.98).abs() < 0.006, "lag-1 {lag1}");
    }
}
