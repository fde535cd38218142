//! A Gaussian-sum yaw estimator (the EKF-GSF design of PX4 and ArduPilot): a bank of `N` small filters
//! with yaw hypotheses spread over ±180°, each a tilt-holding AHRS plus a [vN, vE, ψ] EKF driven by
//! GNSS velocity, weighted by the likelihood of its innovations. Its weighted composite yaw and σ are
//! what the node publishes while aligning, and what initializes (or checks) the main filter's heading.
//!
//! Frames: each hypothesis carries `c_nb` (body FRD → NED). Heading becomes observable when the
//! horizontal specific force, rotated by a hypothesis' attitude, predicts the GNSS velocity change:
//! only the right yaw does so while the vehicle accelerates or turns.
//!
//! Tilt: PX4 corrects its AHRS tilt for the centripetal acceleration with the true airspeed along body
//! x, which a helicopter does not have. Here the acceleration the accelerometer must be corrected for
//! comes from GNSS: each hypothesis rotates the GNSS-derived acceleration into its own body frame and
//! low-passes it there, exactly as the accelerometer is low-passed (in a steady turn both are constant
//! in the body frame, so neither lags the other). The accelerometer's low-pass is never shorter than the
//! GNSS interval: a velocity difference held until the next epoch is on average one interval old, and
//! at 1 Hz a 0.5 s low-pass made every acceleration onset a tilt error (hand-over after the second
//! turn of the s-turns flight instead of the first). That compensates turns and speed changes alike, also in
//! wind (where ω × v_ground would be wrong by ω × v_wind); until GNSS has given an acceleration it falls
//! back to the centripetal term ω × v of its own velocity.
//!
//! Honest σ under unmodelled accelerations: a hypothesis' tilt is only as good as the acceleration it
//! is corrected for, and at low accelerations a 1° tilt error is a 10° yaw error. Each AHRS therefore
//! keeps a running mean square of the angle between the measured and its estimated vertical (τ 2 s).
//! Part of it is only the noise of the GNSS-differenced acceleration, whose size follows from the
//! velocity σ and the GNSS interval; the excess over that floor is unexplained acceleration, and the
//! velocity error it implies, (g·tilt)², is added to the hypothesis' velocity prediction noise. A
//! walker's gait (2 Hz accelerations that 4 Hz GNSS cannot resolve: tilt disagreement 2° median
//! against 0.9° in smooth flight) then widens the composite σ instead of letting it shrink on
//! information that is not there.
//!
//! Sensor noise: the configured prediction noise fits a quiet MEMS. The engine floors it at the white
//! noise its vibration meter measures on the IMU stream (the horizontal accelerometer axes, the yaw
//! gyro: [`GsfBank::set_noise_floor`]); believing the quiet figure on a shaking airframe, the bank
//! weighed its hypotheses on velocity changes that were noise and converged, within a second of the
//! first turn, to a heading 6–8° off with a σ under 2° (the mismatch study's vibration cells).
//!
//! GNSS gaps: without GNSS the acceleration the accelerometer sees is unknown (the hypotheses' own
//! velocities drift), so the AHRS run on the gyros alone, and the first velocity after the gap re-seeds
//! the hypotheses' velocities while keeping their yaws and weights: a gap is no evidence against any.
//! So is one velocity that every hypothesis finds inconsistent (an acceleration none models, such as
//! a time-stamp error in a hard turn); a second in a row means the bank itself is wrong and starts it
//! again.
//!
//! Gyro bias: while aligning, each AHRS learns the bias from its tilt corrections (PX4's scheme); once
//! a main filter exists its bias estimate is fed in instead ([`GsfBank::set_gyro_bias`]) — in banked
//! turns the tilt-correction axis has a component along body z, and a learned z bias would make the
//! hypotheses' headings drift on the next straight leg.

use crate::nav::earth::OMEGA_IE;
use crate::nav::mech::ImuIncrement;
use crate::nav::rotation::{heading_of, quat_from_rotvec, rot_z, wrap_pi};
use nalgebra::{Matrix2, Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use std::f64::consts::PI;

/// The step at which the configured noise σ of the bank are per-step values [s]; the bank scales them to
/// densities so that its behaviour does not depend on the IMU rate.
pub const NOISE_REF_DT_S: f64 = 0.01;

/// Settings of the bank (all have documented defaults, see [`GsfConfig::default`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GsfConfig {
    /// Number of yaw hypotheses.
    pub n_models: usize,
    /// Horizontal acceleration noise of the velocity prediction [m/s²]: sensor noise plus what tilt
    /// errors of the simple AHRS put into the horizontal specific force.
    pub accel_noise_mps2: f64,
    /// Yaw-rate noise of the yaw prediction [rad/s].
    pub gyro_noise_radps: f64,
    /// Tilt correction gain of the AHRS [1/s].
    pub tilt_gain: f64,
    /// Gyro bias learning gain of the AHRS [1/s].
    pub gyro_bias_gain: f64,
    /// Floor of the GNSS velocity σ [m/s].
    pub vel_std_min_mps: f64,
    /// Innovations beyond this many σ are clipped (spikes).
    pub innov_clip_sigma: f64,
    /// A GNSS velocity older than this is a gap [s].
    pub gap_s: f64,
    /// Share of the tilt-implied velocity noise added to the prediction (0: off).
    pub tilt_noise_factor: f64,
    /// Weight floor: a hypothesis never dies, so the bank can recover from a wrong convergence.
    pub min_weight: f64,
}

impl Default for GsfConfig {
    fn default() -> Self {
        GsfConfig {
            n_models: 6,
            accel_noise_mps2: 1.0,
            gyro_noise_radps: 0.02,
            tilt_gain: 0.2,
            gyro_bias_gain: 0.04,
            vel_std_min_mps: 0.05,
            innov_clip_sigma: 5.0,
            // A 1 Hz receiver that misses one epoch is not a gap.
            gap_s: 2.5,
            tilt_noise_factor: 1.0,
            min_weight: 1e-5,
        }
    }
}

#[derive(Debug, Clone)]
struct Model {
    /// AHRS attitude, body → NED.
    c_nb: Matrix3<f64>,
    gyro_bias: Vector3<f64>,
    /// [vN, vE, ψ]
    x: Vector3<f64>,
    p: Matrix3<f64>,
    weight: f64,
    /// Last innovation, its inverse covariance and determinant (for the likelihood).
    innov: Vector2<f64>,
    s_inv: Matrix2<f64>,
    s_det: f64,
    /// GNSS-derived acceleration, in this hypothesis' body frame, low-passed.
    a_b_lp: Option<Vector3<f64>>,
    /// Running mean square of the tilt disagreement [rad²].
    tilt_ms: f64,
}

/// The composite estimate.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GsfYaw {
    pub yaw_rad: f64,
    pub var_rad2: f64,
    /// Weight of the strongest hypothesis.
    pub max_weight: f64,
    /// RMS tilt disagreement of the strongest hypothesis' AHRS [rad] (how well the accelerations
    /// are explained).
    pub tilt_rms_rad: f64,
}

/// The bank.
#[derive(Debug, Clone)]
pub struct GsfBank {
    cfg: GsfConfig,
    models: Vec<Model>,
    /// The EKF part runs from the first GNSS velocity on.
    ekf_started: bool,
    /// Low-passed specific force (body).
    f_lp: Vector3<f64>,
    /// Whether the AHRS learn their gyro bias (while aligning) or take the main filter's.
    learn_bias: bool,
    last_vel: Option<(f64, Vector3<f64>)>,
    vel_d: f64,
    sin_lat: f64,
    composite: GsfYaw,
    updates: u64,
    /// Velocities that every hypothesis found inconsistent, in all and in a row.
    inconsistent: u64,
    inconsistent_run: u32,
    /// The hypotheses before the current update.
    undo: Vec<Model>,
    /// Time of the last IMU sample seen.
    t_imu: f64,
    /// The tilt mean square that GNSS-acceleration noise alone explains [rad²].
    tilt_floor_ms: f64,
    /// The last GNSS velocity interval [s] (sets the accelerometer's low-pass, see `predict`).
    gnss_dt_s: f64,
    /// The heading change integrated from the gyros alone (no corrections) [rad]: the composite
    /// yaw minus this is what a converged bank holds constant while the vehicle turns.
    psi_free: f64,
    /// The white noise measured on the IMU stream, densities² [m²/s³ horizontal, rad²/s]: a floor
    /// under the configured prediction noise (see [`GsfBank::set_noise_floor`]).
    noise_floor: (f64, f64),
}

impl GsfBank {
    /// A bank whose AHRS start from the levelled attitude `q_level` (its yaw is irrelevant) with gyro
    /// bias `gyro_bias_b`; the yaw hypotheses are spread evenly around `yaw_center_rad`.
    pub fn new(
        cfg: GsfConfig,
        q_level: &UnitQuaternion<f64>,
        gyro_bias_b: &Vector3<f64>,
        yaw_center_rad: f64,
        lat_rad: f64,
    ) -> Self {
        let n = cfg.n_models.max(2);
        let c0 = q_level.to_rotation_matrix().into_inner();
        let yaw0 = heading_of(&c0);
        let step = 2.0 * PI / n as f64;
        let models = (0..n)
            .map(|i| {
                let psi = wrap_pi(yaw_center_rad - PI + (i as f64 + 0.5) * step);
                let c_nb = rot_z(psi - yaw0) * c0;
                Model {
                    c_nb,
                    gyro_bias: *gyro_bias_b,
                    x: Vector3::new(0.0, 0.0, psi),
                    p: Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, (0.5 * step).powi(2))),
                    weight: 1.0 / n as f64,
                    innov: Vector2::zeros(),
                    s_inv: Matrix2::identity(),
                    s_det: 1.0,
                    a_b_lp: None,
                    tilt_ms: 0.0,
                }
            })
            .collect();
        let f0 = c0.transpose() * Vector3::new(0.0, 0.0, -9.80665);
        GsfBank {
            cfg,
            models,
            ekf_started: false,
            f_lp: f0,
            learn_bias: true,
            last_vel: None,
            vel_d: 0.0,
            sin_lat: lat_rad.sin(),
            composite: GsfYaw {
                yaw_rad: yaw_center_rad,
                var_rad2: (PI / 2.0).powi(2),
                max_weight: 1.0 / n as f64,
                tilt_rms_rad: 0.0,
            },
            updates: 0,
            inconsistent: 0,
            inconsistent_run: 0,
            undo: Vec::new(),
            t_imu: f64::NEG_INFINITY,
            tilt_floor_ms: 0.0,
            gnss_dt_s: 0.0,
            psi_free: 0.0,
            noise_floor: (0.0, 0.0),
        }
    }

    /// Floors the prediction noise at the white noise measured on the IMU stream (the engine's
    /// vibration meter, src/nav/adapt.rs): the horizontal specific force's density² [m²/s³] and the
    /// gyro's [rad²/s]. The configured noise fits a quiet MEMS; on a shaking airframe, or a sensor
    /// noisier than that, a bank that believes the quiet figure weighs its hypotheses on velocity
    /// changes that are noise, and one converges to a wrong yaw with a σ of a few degrees.
    pub fn set_noise_floor(&mut self, q_accel_mps2_2_per_s: f64, q_gyro_rad2_per_s: f64) {
        let ok = |q: f64| if q.is_finite() { q.max(0.0) } else { 0.0 };
        self.noise_floor = (ok(q_accel_mps2_2_per_s), ok(q_gyro_rad2_per_s));
    }

    pub fn config(&self) -> &GsfConfig {
        &self.cfg
    }

    /// Spreads the hypotheses again around `yaw_center_rad`, keeping the AHRS tilt and biases.
    pub fn respread(&mut self, yaw_center_rad: f64) {
        let n = self.models.len();
        let step = 2.0 * PI / n as f64;
        for (i, m) in self.models.iter_mut().enumerate() {
            let psi = wrap_pi(yaw_center_rad - PI + (i as f64 + 0.5) * step);
            m.c_nb = rot_z(psi - heading_of(&m.c_nb)) * m.c_nb;
            m.x[2] = psi;
            m.p = Matrix3::from_diagonal(&Vector3::new(
                m.p[(0, 0)],
                m.p[(1, 1)],
                (0.5 * step).powi(2),
            ));
            m.p[(0, 1)] = 0.0;
            m.p[(1, 0)] = 0.0;
            m.weight = 1.0 / n as f64;
        }
        self.composite = GsfYaw {
            yaw_rad: yaw_center_rad,
            var_rad2: (PI / 2.0).powi(2),
            max_weight: 1.0 / n as f64,
            tilt_rms_rad: self.composite.tilt_rms_rad,
        };
    }

    /// Uses the main filter's gyro bias from now on (and stops learning one).
    pub fn set_gyro_bias(&mut self, bg_b: &Vector3<f64>) {
        self.learn_bias = false;
        for m in &mut self.models {
            m.gyro_bias = *bg_b;
        }
    }

    /// Propagates every hypothesis over one (bias-uncorrected) IMU increment.
    pub fn predict(&mut self, inc: &ImuIncrement) {
        let dt = inc.dt_s;
        if dt <= 0.0 {
            return;
        }
        let cfg = self.cfg;
        self.t_imu = inc.t_s;
        // Within a GNSS gap the motion acceleration is unknown: gyros only.
        let in_gap = self.last_vel.is_some_and(|(t, _)| inc.t_s - t > cfg.gap_s);
        // The accelerometer is low-passed at ten times the tilt loop's bandwidth, against vibration,
        // and never faster than the GNSS acceleration it is compared with can follow: that one is a
        // velocity difference over the last interval held until the next, on average one interval
        // old — at 1 Hz twice the 0.5 s of the low-pass, and the mismatch in every acceleration onset
        // read as tilt error whose noise drowned the heading information of a whole turn.
        let tau_lp = (1.0 / (10.0 * cfg.tilt_gain)).max(self.gnss_dt_s);
        let k_lp = (dt / tau_lp).min(1.0);
        self.f_lp += (inc.f_b() - self.f_lp) * k_lp;
        let g = 9.80665;
        let earth_d = Vector3::new(0.0, 0.0, -OMEGA_IE * self.sin_lat);
        // Free-running heading: the vertical rotation rate through the strongest AHRS' tilt.
        if let Some(best) = self
            .models
            .iter()
            .max_by(|a, b| a.weight.total_cmp(&b.weight))
        {
            let w_n = best.c_nb * (inc.omega_b() - best.gyro_bias) + earth_d;
            self.psi_free = wrap_pi(self.psi_free + w_n.z * dt);
        }
        // Noise per unit time, not per step: the same bank at 100, 200 or 1000 Hz. The densities are the
        // configured σ over the reference step (the 100 Hz the defaults were measured at).
        let q_var = (cfg.accel_noise_mps2.powi(2) * NOISE_REF_DT_S).max(self.noise_floor.0) * dt;
        let yaw_var = (cfg.gyro_noise_radps.powi(2) * NOISE_REF_DT_S).max(self.noise_floor.1) * dt;
        for m in &mut self.models {
            let omega = inc.omega_b() - m.gyro_bias;
            let c_bn = m.c_nb.transpose();
            // The acceleration the accelerometer sees besides gravity, in this hypothesis' body frame.
            let a_b = match m.a_b_lp {
                Some(a) => a,
                None => {
                    let v_b = c_bn * Vector3::new(m.x[0], m.x[1], self.vel_d);
                    omega.cross(&v_b)
                }
            };
            let down_meas = a_b - self.f_lp;
            let norm = down_meas.norm();
            let mut corr = Vector3::zeros();
            if norm > 0.5 * g && !in_gap {
                // Less correction the further the gravity estimate is from 1 g (quadratic fall-off).
                let dg = ((norm - g) / g).abs();
                let gain = cfg.tilt_gain * (1.0 - (2.0 * dg).min(1.0)).powi(2);
                let d_est = c_bn.column(2).into_owned();
                let cross = (down_meas / norm).cross(&d_est);
                corr = cross * gain;
                // sin² of the tilt disagreement, averaged over ~2 s.
                let k = (dt / 2.0).min(1.0);
                m.tilt_ms += (cross.norm_squared() - m.tilt_ms) * k;
            }
            if self.learn_bias && omega.norm() < 10f64.to_radians() {
                m.gyro_bias -= corr * (cfg.gyro_bias_gain * dt);
                m.gyro_bias = m.gyro_bias.map(|b| b.clamp(-0.05, 0.05));
            }
            let rot = quat_from_rotvec(&((omega + corr) * dt));
            let r_b = rot.to_rotation_matrix().into_inner();
            // Earth rate about the local vertical keeps the hypotheses' headings from drifting while
            // the bank monitors a long flight.
            let r_n = quat_from_rotvec(&(-earth_d * dt))
                .to_rotation_matrix()
                .into_inner();
            m.c_nb = r_n * m.c_nb * r_b;
            orthonormalize(&mut m.c_nb);
            if !self.ekf_started {
                continue;
            }
            m.x[2] = heading_of(&m.c_nb);
            let dv_n = m.c_nb * inc.dvel_b;
            let mut f = Matrix3::identity();
            f[(0, 2)] = -dv_n.y;
            f[(1, 2)] = dv_n.x;
            m.p = f * m.p * f.transpose();
            // The velocity error the unexplained tilt implies, as noise with a 1 s correlation.
            let excess = (m.tilt_ms - self.tilt_floor_ms).max(0.0);
            let q_tilt = cfg.tilt_noise_factor * g * g * excess * dt;
            m.p[(0, 0)] += q_var + q_tilt;
            m.p[(1, 1)] += q_var + q_tilt;
            m.p[(2, 2)] += yaw_var;
            sym3(&mut m.p);
            m.x[0] += dv_n.x;
            m.x[1] += dv_n.y;
        }
    }

    /// Fuses a GNSS velocity (NED) with horizontal σ `std_h`. Returns false if it was not used.
    pub fn update(&mut self, t_s: f64, v_n: &Vector3<f64>, std_h: f64, lat_rad: f64) -> bool {
        if !v_n.iter().all(|x| x.is_finite()) || !std_h.is_finite() {
            return false;
        }
        self.sin_lat = lat_rad.sin();
        self.vel_d = v_n.z;
        let gap = self
            .last_vel
            .is_some_and(|(t0, _)| t_s - t0 > self.cfg.gap_s);
        // GNSS acceleration into each body frame, low-passed there with the accelerometer's constant.
        if let Some((t0, v0)) = self.last_vel {
            let dt = t_s - t0;
            let k = (10.0 * dt * self.cfg.tilt_gain).min(1.0);
            if dt > 1e-3 && dt <= self.cfg.gap_s {
                self.gnss_dt_s = dt;
                // Noise of the low-passed differenced velocity on two axes, over g²: 4·σ_v²·k /
                // (g²·Δt²·(2 − k)); ×0.35 calibrates it to the noise-only case (smooth simulated
                // flight, 10 Hz, σ_v 0.05 m/s: 0.9° measured, 1.15° floor).
                let var_v = std_h.max(self.cfg.vel_std_min_mps).powi(2);
                self.tilt_floor_ms =
                    0.35 * 4.0 * var_v * k / (9.80665f64.powi(2) * dt * dt * (2.0 - k));
            }
            for m in &mut self.models {
                if dt > 1e-3 && dt <= self.cfg.gap_s {
                    let a_b = m.c_nb.transpose() * ((v_n - v0) / dt);
                    m.a_b_lp = Some(match m.a_b_lp {
                        Some(prev) => prev + (a_b - prev) * k,
                        None => a_b,
                    });
                } else {
                    m.a_b_lp = None;
                }
            }
        }
        self.last_vel = Some((t_s, *v_n));
        let var = std_h.max(self.cfg.vel_std_min_mps).powi(2);
        if gap && self.ekf_started {
            // After a gap: re-seed the velocities, keep yaws and weights.
            self.reseed_velocities(v_n, var);
            // The hypotheses turned with the gyros since the last update.
            self.composite = self.compose();
            return true;
        }
        if !self.ekf_started {
            for m in &mut self.models {
                m.x[0] = v_n.x;
                m.x[1] = v_n.y;
                m.p[(0, 0)] = var;
                m.p[(1, 1)] = var;
            }
            self.ekf_started = true;
            return true;
        }
        let clip2 = self.cfg.innov_clip_sigma.powi(2);
        // Kept to undo an epoch that every hypothesis finds inconsistent (below); reuses its buffer.
        self.undo.clone_from(&self.models);
        for m in &mut self.models {
            let innov = Vector2::new(v_n.x - m.x[0], v_n.y - m.x[1]);
            let s = m.p.fixed_view::<2, 2>(0, 0).into_owned() + Matrix2::identity() * var;
            let Some(s_inv) = s.try_inverse() else {
                return false;
            };
            let k = m.p.fixed_view::<3, 2>(0, 0).into_owned() * s_inv;
            let test = innov.dot(&(s_inv * innov));
            let scale = if test > clip2 {
                (clip2 / test).sqrt()
            } else {
                1.0
            };
            let dx = k * innov * scale;
            let yaw_old = m.x[2];
            m.x += dx;
            m.x[2] = wrap_pi(m.x[2]);
            // Joseph form with H = [I₂ 0].
            let mut ikh = Matrix3::identity();
            ikh.fixed_view_mut::<3, 2>(0, 0).copy_from(&(-k));
            ikh[(0, 0)] += 1.0;
            ikh[(1, 1)] += 1.0;
            m.p = ikh * m.p * ikh.transpose() + k * k.transpose() * var;
            sym3(&mut m.p);
            for i in 0..3 {
                m.p[(i, i)] = m.p[(i, i)].max(1e-9);
            }
            m.c_nb = rot_z(wrap_pi(m.x[2] - yaw_old)) * m.c_nb;
            m.innov = innov;
            m.s_inv = s_inv;
            m.s_det = s.determinant();
        }
        // Bayes: weight × Gaussian likelihood of the innovation, normalized, floored.
        let mut total = 0.0;
        let mut clipped = 0;
        for m in &mut self.models {
            let d2 = m.innov.dot(&(m.s_inv * m.innov));
            let lik = (-0.5 * d2).exp() / (2.0 * PI * m.s_det.max(1e-300).sqrt());
            m.weight *= lik;
            // A NaN weight (underflowed likelihood of a diverged model) is clipped too.
            if m.weight.is_nan() || m.weight < self.cfg.min_weight {
                m.weight = self.cfg.min_weight;
                clipped += 1;
            }
            total += m.weight;
        }
        if clipped == self.models.len() {
            self.inconsistent += 1;
            self.inconsistent_run += 1;
            if self.inconsistent_run == 1 {
                // Every hypothesis is inconsistent with this velocity: once, that is an acceleration
                // none of them models (a time-stamp error in a hard turn: 0.1 s at 17 m/s² is
                // 1.7 m/s), not evidence for any yaw. As after a gap: the update is undone, yaws
                // and weights kept, the velocities re-seeded. (Spreading the hypotheses again here
                // threw a converged heading away: at 1 Hz with 0.1 s of untold latency the bank
                // re-converged 7° off.)
                std::mem::swap(&mut self.models, &mut self.undo);
                self.reseed_velocities(v_n, var);
                self.composite = self.compose();
                return false;
            }
            // Again at the next epoch: the bank itself is wrong (a start in motion on a shaking
            // airframe): start it again from this velocity.
            let center = self.composite.yaw_rad;
            self.respread(center);
            self.ekf_started = false;
            self.update(t_s, v_n, std_h, lat_rad);
            return false;
        }
        self.inconsistent_run = 0;
        for m in &mut self.models {
            m.weight /= total;
        }
        self.updates += 1;
        self.composite = self.compose();
        true
    }

    fn compose(&self) -> GsfYaw {
        let (mut s, mut c, mut wmax, mut tilt) = (0.0, 0.0, 0.0f64, 0.0);
        for m in &self.models {
            s += m.weight * m.x[2].sin();
            c += m.weight * m.x[2].cos();
            if m.weight > wmax {
                wmax = m.weight;
                tilt = m.tilt_ms.max(0.0).sqrt();
            }
        }
        let yaw = s.atan2(c);
        let var = self
            .models
            .iter()
            .map(|m| m.weight * (m.p[(2, 2)] + wrap_pi(m.x[2] - yaw).powi(2)))
            .sum();
        GsfYaw {
            yaw_rad: yaw,
            var_rad2: var,
            max_weight: wmax,
            tilt_rms_rad: tilt,
        }
    }

    /// The composite yaw and its variance.
    pub fn yaw(&self) -> GsfYaw {
        self.composite
    }

    /// The composite yaw relative to the gyro-integrated heading [rad]: constant for a converged
    /// bank, whatever the vehicle does.
    pub fn yaw_offset(&self) -> f64 {
        wrap_pi(self.composite.yaw_rad - self.psi_free)
    }

    /// Whether the EKF part has started (a GNSS velocity has been seen).
    pub fn started(&self) -> bool {
        self.ekf_started
    }

    /// Sets every hypothesis' velocity to `v_n` with variance `var`, uncorrelated with its yaw.
    fn reseed_velocities(&mut self, v_n: &Vector3<f64>, var: f64) {
        for m in &mut self.models {
            m.x[0] = v_n.x;
            m.x[1] = v_n.y;
            m.p[(0, 0)] = var;
            m.p[(1, 1)] = var;
            m.p[(0, 1)] = 0.0;
            m.p[(1, 0)] = 0.0;
            m.p[(0, 2)] = 0.0;
            m.p[(2, 0)] = 0.0;
            m.p[(1, 2)] = 0.0;
            m.p[(2, 1)] = 0.0;
        }
    }

    /// Velocities that every hypothesis found inconsistent (undone, see `update`).
    pub fn inconsistent_updates(&self) -> u64 {
        self.inconsistent
    }

    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Attitude of the strongest hypothesis' AHRS with the composite yaw (for the align-mode solution
    /// and the hand-over), and the AHRS gyro bias.
    pub fn attitude(&self) -> (UnitQuaternion<f64>, Vector3<f64>) {
        let best = self
            .models
            .iter()
            .max_by(|a, b| a.weight.total_cmp(&b.weight))
            .expect("at least two models");
        let c = rot_z(wrap_pi(self.composite.yaw_rad - heading_of(&best.c_nb))) * best.c_nb;
        (
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c)),
            best.gyro_bias,
        )
    }

    /// (yaw, weight) of every hypothesis, for plots and tests.
    pub fn hypotheses(&self) -> Vec<(f64, f64)> {
        self.models.iter().map(|m| (m.x[2], m.weight)).collect()
    }
}

fn sym3(p: &mut Matrix3<f64>) {
    for i in 0..3 {
        for j in (i + 1)..3 {
            let m = 0.5 * (p[(i, j)] + p[(j, i)]);
            p[(i, j)] = m;
            p[(j, i)] = m;
        }
    }
}

/// Re-orthonormalizes a DCM (Gram–Schmidt on the columns), against rounding drift.
fn orthonormalize(c: &mut Matrix3<f64>) {
    let x = c.column(0).normalize();
    let mut y = c.column(1).into_owned();
    y -= x * x.dot(&y);
    let y = y.normalize();
    let z = x.cross(&y);
    c.set_column(0, &x);
    c.set_column(1, &y);
    c.set_column(2, &z);
}
