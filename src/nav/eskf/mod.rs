//! Error-state extended Kalman filter for loosely coupled INS/GNSS.
//!
//! The nominal state (position, velocity, attitude, sensor errors) is propagated by the strapdown
//! mechanization at the IMU rate; the error state and its covariance are propagated at a lower rate
//! (every `cov_interval_s`, and always right before an update).
//!
//! Error state `δx = true − estimate`, named blocks (see [`idx`]):
//! - `POS` δr^n: NED position error [m] (δN = (R_M+h)·δlat, δE = (R_N+h)·cos lat·δlon, δD = −δh);
//! - `VEL` δv^n [m/s];
//! - `ATT` φ^n [rad]: attitude error in NED, `C_nb,true = (I + [φ×])·C_nb,est`, so the correction is
//!   `q_nb ← Exp(φ) ⊗ q_nb`;
//! - `BG`, `BA`: gyro [rad/s] and accelerometer [m/s²] bias, body frame, first-order Gauss–Markov
//!   (random walk when τ = ∞);
//! - `SG`, `SA` (21-state filter only): gyro and accelerometer scale-factor errors [-];
//! - the calibration block ([`idx::cal`], after the IMU states): the GNSS time offset `δt` [s] (16-
//!   and 22-state filters: it alone; 19 and 25: with the lever arm) (a measurement applied at filter time t describes the antenna at t − δt:
//!   whatever latency the configuration and the timing estimator did not remove) and the correction
//!   `δl^b` [m] to the configured lever arm, both random walks. Measurement model:
//!   `p̃ = p(t − δt) + C_nb·(l + δl)`, `ṽ = v(t − δt) + (lever-arm terms of l + δl)`, with the
//!   delayed position and velocity read off the mechanization's own velocity over the last 2 s
//!   (`history.rs`; first order, `p − v·δt` and `v − a^n·δt`, where it does not reach), and the
//!   Jacobians `∂/∂δt = −v(t − δt)`, `−a^n`, `a^n` the kinematic acceleration low-passed over 0.2 s
//!   (Li & Mourikis, "Online temporal calibration for camera–IMU systems", IJRR 2014, do the same for
//!   a camera's time offset).
//!
//! Sensor model: `ω̃ = (I + diag(s_g))·ω + b_g + n_g`, `f̃ = (I + diag(s_a))·f + b_a + n_a`.

use super::earth::{normal_gravity_dh, normal_gravity_dlat};
use super::imu_spec::ImuSpec;
use super::mech::{EarthAt, ImuIncrement, NavState, mechanize};
use super::rotation::{quat_from_rotvec, skew};
use super::stats::chi2_quantile;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

mod dynamics;
mod history;
mod measure;
pub use dynamics::{error_dynamics, euler_std_from_phi_cov, kalman_gain_step, symmetrize};
use history::VelocityHistory;

/// Indices of the error-state blocks.
pub mod idx {
    pub const POS: usize = 0;
    pub const VEL: usize = 3;
    pub const ATT: usize = 6;
    pub const BG: usize = 9;
    pub const BA: usize = 12;
    pub const SG: usize = 15;
    pub const SA: usize = 18;
    /// Size of the filter without scale factors.
    pub const N15: usize = 15;
    /// Size of the filter with gyro and accelerometer scale factors.
    pub const N21: usize = 21;
    /// 15 states and the time offset (the default's: it switches itself on in motion).
    pub const N16: usize = 16;
    /// 21 states and the time offset.
    pub const N22: usize = 22;
    /// 15 states and the whole calibration block (time offset, lever-arm correction).
    pub const N19: usize = 19;
    /// 21 states and the whole calibration block.
    pub const N25: usize = 25;
    /// Whether a filter of size `n` has the scale-factor states.
    pub const fn has_scale(n: usize) -> bool {
        n == N21 || n == N22 || n == N25
    }
    /// Whether a filter of size `n` has the calibration block (at least its time offset).
    pub const fn has_cal(n: usize) -> bool {
        n == N16 || n == N22 || n == N19 || n == N25
    }
    /// Whether the calibration block of a filter of size `n` has the lever-arm correction.
    pub const fn has_lever(n: usize) -> bool {
        n == N19 || n == N25
    }
    /// Index of the time offset in a filter of size `n` with the calibration block; the lever-arm
    /// correction (x, y, z body), where present, follows it.
    pub const fn cal(n: usize) -> usize {
        if has_scale(n) { N21 } else { N15 }
    }
}

/// Estimated IMU errors (body frame) and, with the calibration states, the installation's.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct SensorErrors {
    pub bg_b: Vector3<f64>,
    pub ba_b: Vector3<f64>,
    pub sg_b: Vector3<f64>,
    pub sa_b: Vector3<f64>,
    /// GNSS time offset left after the configured and estimated latency: a fix applied at t
    /// describes t − `gnss_dt_s` [s] (0 without the calibration states).
    pub gnss_dt_s: f64,
    /// Correction to the configured lever arm, body frame [m] (0 without the calibration states).
    pub dlever_b: Vector3<f64>,
}

impl SensorErrors {
    /// Applies the inverse sensor model to raw increments.
    #[inline]
    pub fn correct(&self, raw: &ImuIncrement) -> ImuIncrement {
        let dth = (raw.dtheta_b - self.bg_b * raw.dt_s).component_div(&self.sg_b.add_scalar(1.0));
        let dv = (raw.dvel_b - self.ba_b * raw.dt_s).component_div(&self.sa_b.add_scalar(1.0));
        ImuIncrement {
            t_s: raw.t_s,
            dt_s: raw.dt_s,
            dtheta_b: dth,
            dvel_b: dv,
        }
    }
    fn is_finite(&self) -> bool {
        self.bg_b
            .iter()
            .chain(self.ba_b.iter())
            .chain(self.sg_b.iter())
            .chain(self.sa_b.iter())
            .chain(self.dlever_b.iter())
            .all(|v| v.is_finite())
            && self.gnss_dt_s.is_finite()
    }
}

/// Continuous-time process model of one error state: first-order Gauss–Markov.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Markov {
    pub tau_s: f64,
    /// Driving noise density² [unit²/s].
    pub q: f64,
}

impl Markov {
    /// Discrete transition and noise variance over `t` seconds (exact, so τ may be shorter than `t`).
    #[inline]
    pub fn discrete(&self, t: f64) -> (f64, f64) {
        if self.tau_s.is_finite() {
            let a = (-t / self.tau_s).exp();
            (a, 0.5 * self.q * self.tau_s * (1.0 - a * a))
        } else {
            (1.0, self.q * t)
        }
    }
}

/// The filter's process noise, derived from an [`ImuSpec`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcessModel {
    /// Gyro white noise density² per body axis [rad²/s].
    pub q_gyro: Vector3<f64>,
    /// Accelerometer white noise density² per body axis [m²/s³].
    pub q_accel: Vector3<f64>,
    pub gyro_bias: Markov,
    pub accel_bias: Markov,
    pub gyro_scale: Markov,
    pub accel_scale: Markov,
    /// Position random walk density² [m²/s].
    pub q_pos: f64,
    /// Random-walk densities² of the calibration states: time offset [s²/s], lever arm [m²/s]
    /// (0 holds a state where it started).
    pub q_time_offset: f64,
    pub q_lever: f64,
}

impl ProcessModel {
    pub fn from_spec(spec: &ImuSpec) -> Self {
        ProcessModel {
            q_gyro: Vector3::from(spec.gyro_arw).map(|v| v * v),
            q_accel: Vector3::from(spec.accel_vrw).map(|v| v * v),
            gyro_bias: Markov {
                tau_s: spec.gyro_bias.filter_tau_s(),
                q: spec.gyro_bias.filter_q(),
            },
            accel_bias: Markov {
                tau_s: spec.accel_bias.filter_tau_s(),
                q: spec.accel_bias.filter_q(),
            },
            // Scale factors are modelled as random constants with a slow drift allowance.
            gyro_scale: Markov {
                tau_s: f64::INFINITY,
                q: (spec.gyro_scale_sigma * 1e-3).powi(2) / 3600.0,
            },
            accel_scale: Markov {
                tau_s: f64::INFINITY,
                q: (spec.accel_scale_sigma * 1e-3).powi(2) / 3600.0,
            },
            q_pos: spec.position_rw * spec.position_rw,
            // A latency that wanders by 1 ms and a lever arm by 1 mm per √minute: enough to follow a
            // changed USB or receiver pipeline without letting noise move them.
            q_time_offset: 1e-6 / 60.0,
            q_lever: 1e-6 / 60.0,
        }
    }
}

/// What a measurement update measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MeasKind {
    GnssPosition,
    GnssVelocity,
    ZeroVelocity,
    Heading,
    /// A wheeled vehicle's zero sideways and vertical velocity.
    NonHolonomic,
}

/// Why an update was not applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RejectReason {
    /// Innovation failed the χ² gate.
    Gate,
    /// The measurement or its σ was NaN/infinite or not positive.
    NonFinite,
    /// A value outside any physical range (e.g. latitude beyond ±90°, speed of sound).
    Absurd,
    /// The update would have produced a non-finite or non-positive covariance.
    Numerical,
    /// The measurement is older than the filter can apply.
    Stale,
    /// Stamped too far ahead of the IMU: a bad receiver time.
    Future,
}

/// The result of one measurement update: the filter's health as data (PX4 style).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct UpdateReport {
    pub kind: MeasKind,
    pub t_s: f64,
    /// Number of used components (≤ 3).
    pub dim: usize,
    /// Innovation (measured − predicted), per component.
    pub innovation: [f64; 3],
    /// √ of the innovation variance, per component.
    pub innovation_std: [f64; 3],
    /// Normalized innovation squared (χ² with `dim` degrees of freedom).
    pub nis: f64,
    /// NIS divided by the gate threshold: above 1 means rejected by the gate.
    pub test_ratio: f64,
    pub accepted: bool,
    pub reason: Option<RejectReason>,
}

impl UpdateReport {
    pub fn rejected(kind: MeasKind, t_s: f64, dim: usize, reason: RejectReason) -> Self {
        UpdateReport {
            kind,
            t_s,
            dim,
            innovation: [f64::NAN; 3],
            innovation_std: [f64::NAN; 3],
            nis: f64::NAN,
            test_ratio: f64::NAN,
            accepted: false,
            reason: Some(reason),
        }
    }
}

/// Lower bounds on the diagonal of P, so that the filter never becomes so sure that it stops learning
/// and never divides by a vanishing variance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VarianceFloors {
    pub pos_m2: f64,
    pub vel_m2ps2: f64,
    pub att_rad2: f64,
    pub bias_gyro: f64,
    pub bias_accel: f64,
    pub scale: f64,
    pub time_offset_s2: f64,
    pub lever_m2: f64,
}

impl Default for VarianceFloors {
    fn default() -> Self {
        VarianceFloors {
            pos_m2: 1e-6,
            vel_m2ps2: 1e-8,
            att_rad2: 1e-10,
            bias_gyro: 1e-18,
            bias_accel: 1e-14,
            scale: 1e-14,
            time_offset_s2: 1e-14,
            lever_m2: 1e-14,
        }
    }
}

/// The error-state filter with `N` = 15 or 21 states, or either with the calibration block (19, 25).
#[derive(Debug, Clone)]
pub struct Eskf<const N: usize> {
    pub nav: NavState,
    pub err: SensorErrors,
    pub p: SMatrix<f64, N, N>,
    pub model: ProcessModel,
    pub floors: VarianceFloors,
    /// Covariance propagation period [s].
    pub cov_interval_s: f64,
    /// The previous corrected increment (for coning/sculling).
    prev: ImuIncrement,
    /// Corrected increments accumulated since the last covariance propagation.
    acc_dtheta: Vector3<f64>,
    acc_dvel: Vector3<f64>,
    acc_t: f64,
    /// 1-σ derived from P, refreshed whenever P changes (not at every IMU sample).
    std: StateStd,
    /// χ² gate thresholds for 1…6 degrees of freedom (computed once: the quantile is a bisection).
    gate: GateTable,
    /// What a backward (RTS) pass needs, when post-processing (src/nav/smoother.rs).
    rts: Option<Box<super::smoother::RtsRecorder<N>>>,
    /// Kinematic acceleration a^n of the mechanization, low-passed over ~0.2 s (for the time-offset
    /// state's velocity Jacobian), and the velocity at the last covariance propagation.
    acc_n: Vector3<f64>,
    v_at_flush: Vector3<f64>,
    /// The velocity at every covariance epoch of the last 2 s (the time-offset state's model).
    hist: VelocityHistory,
    /// The time offset's prior variance [s²], its ceiling (1 s² until a prior is set).
    time_offset_prior_var: f64,
}

/// Low-pass time constant of [`Eskf`]'s kinematic acceleration [s].
const ACC_N_TAU_S: f64 = 0.2;

/// χ² thresholds of an innovation gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateTable {
    pub probability: f64,
    chi2: [f64; 6],
}

impl GateTable {
    pub fn new(probability: f64) -> Self {
        let mut chi2 = [0.0; 6];
        for (i, c) in chi2.iter_mut().enumerate() {
            *c = chi2_quantile(i + 1, probability);
        }
        GateTable { probability, chi2 }
    }
    /// Threshold for `dof` degrees of freedom.
    pub fn threshold(&self, dof: usize) -> f64 {
        self.chi2[dof.clamp(1, 6) - 1]
    }
}

/// 1-σ of the navigation errors, as published.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StateStd {
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_mps: Vector3<f64>,
    /// Roll, pitch, yaw [rad].
    pub euler_rad: Vector3<f64>,
}

/// Initial 1-σ of the error state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialSigma {
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_mps: Vector3<f64>,
    /// Attitude error σ (north, east, down axes) [rad]; the down axis is the heading.
    pub att_rad: Vector3<f64>,
    /// Per body axis (levelling can know one axis far better than another).
    pub gyro_bias: Vector3<f64>,
    pub accel_bias: Vector3<f64>,
    pub gyro_scale: f64,
    pub accel_scale: f64,
}

impl<const N: usize> Eskf<N> {
    const HAS_SCALE: bool = idx::has_scale(N);
    const HAS_CAL: bool = idx::has_cal(N);
    const HAS_LEVER: bool = idx::has_lever(N);

    pub fn new(
        nav: NavState,
        err: SensorErrors,
        sigma: &InitialSigma,
        model: ProcessModel,
        cov_interval_s: f64,
    ) -> Self {
        assert!(
            N == idx::N15
                || N == idx::N21
                || N == idx::N16
                || N == idx::N22
                || N == idx::N19
                || N == idx::N25,
            "the filter has 15, 16, 19, 21, 22 or 25 states"
        );
        let mut p = SMatrix::<f64, N, N>::zeros();
        for i in 0..3 {
            p[(idx::POS + i, idx::POS + i)] = sigma.pos_ned_m[i].powi(2);
            p[(idx::VEL + i, idx::VEL + i)] = sigma.vel_ned_mps[i].powi(2);
            p[(idx::ATT + i, idx::ATT + i)] = sigma.att_rad[i].powi(2);
            p[(idx::BG + i, idx::BG + i)] = sigma.gyro_bias[i].powi(2);
            p[(idx::BA + i, idx::BA + i)] = sigma.accel_bias[i].powi(2);
            if Self::HAS_SCALE {
                p[(idx::SG + i, idx::SG + i)] = sigma.gyro_scale.powi(2);
                p[(idx::SA + i, idx::SA + i)] = sigma.accel_scale.powi(2);
            }
        }
        let mut f = Eskf {
            nav,
            err,
            p,
            model,
            floors: VarianceFloors::default(),
            cov_interval_s,
            prev: ImuIncrement::default(),
            acc_dtheta: Vector3::zeros(),
            acc_dvel: Vector3::zeros(),
            acc_t: 0.0,
            std: StateStd::default(),
            gate: GateTable::new(0.9999),
            rts: None,
            acc_n: Vector3::zeros(),
            v_at_flush: nav.v_n,
            hist: VelocityHistory::default(),
            time_offset_prior_var: 1.0,
        };
        f.apply_floors();
        f
    }

    /// Initial 1-σ of the calibration states (no-op without them): time offset [s], lever-arm
    /// correction per axis [m]. A σ of 0 holds that state at its value.
    pub fn set_calibration_sigma(&mut self, time_offset_s: f64, lever_m: f64) {
        if !Self::HAS_CAL {
            return;
        }
        let c = idx::cal(N);
        self.set_uncorrelated_sigma(c, time_offset_s);
        self.set_time_offset_prior(time_offset_s);
        self.correlate_time_offset();
        if Self::HAS_LEVER {
            for k in c + 1..c + 4 {
                self.set_uncorrelated_sigma(k, lever_m);
            }
        }
        self.apply_floors();
    }

    /// Moves `ds` [s] into the time-offset state's estimate (no-op without the calibration block):
    /// the fixes will be applied `ds` earlier on the IMU's time line, so that they are `ds` later
    /// than where they are applied.
    pub fn add_time_offset(&mut self, ds: f64) {
        if Self::HAS_CAL && ds.is_finite() {
            self.err.gnss_dt_s += ds;
        }
    }

    /// Starts the time-offset state (no-op without the calibration block): 1-σ `s` [s], correlated
    /// with the position as [`Self::correlate_time_offset`] says; the lever-arm states keep what
    /// they have.
    pub fn set_time_offset_sigma(&mut self, s: f64) {
        if !Self::HAS_CAL {
            return;
        }
        self.flush_covariance();
        self.set_uncorrelated_sigma(idx::cal(N), s);
        self.set_time_offset_prior(s);
        self.correlate_time_offset();
        self.apply_floors();
    }

    /// A time-offset state started after fixes were applied without it: those fixes put the
    /// position at p − v·δt (δt the unknown offset, as the measurement model of `measure.rs` has
    /// it), so the position error is v·δt plus what it had: P_pδ = v·σ², P_pp grown by v·vᵀσ².
    /// Without this the state starts uncorrelated, the fixes agree with the shifted position, and on
    /// a straight leg nothing moves it: the mismatch study's 5 Hz flights with 0.2 s of untold
    /// latency published a 0.4 m σ against 3–6 m of error until the first turn. The velocity's
    /// a·δt is left out: started in a banked turn (a of 5–17 m/s²) it added up to 1.7 m/s of
    /// velocity σ against RTK fixes, and the RTK banked-turn latency test then refused fixes and
    /// inflated the covariance (seed 2: 2 refused, 1 inflation, largest yaw error 0.07 → 0.14°).
    fn correlate_time_offset(&mut self) {
        let c = idx::cal(N);
        let var = self.p[(c, c)];
        let mut j = SVector::<f64, N>::zeros();
        j.fixed_rows_mut::<3>(idx::POS).copy_from(&self.nav.v_n);
        // (j[c] = 0: the offset's own variance stays as set)
        self.p += j * j.transpose() * var;
        for k in 0..N {
            self.p[(k, c)] += j[k] * var;
            self.p[(c, k)] += j[k] * var;
        }
    }

    /// A GNSS–IMU time offset is a constant of the installation: what is learned in flight only
    /// narrows it, so no inflation or fading takes its σ past the prior it started from. Scaled
    /// with the rest, a divergence inflation took it from 0.04 s to 0.4 s in the mismatch study's
    /// ×100 turn-on bias cell (seed 2, the state started correlated), and the state then absorbed
    /// the filter's errors (estimates of 1–2 s, the position 66 km off).
    fn set_time_offset_prior(&mut self, s: f64) {
        if s > 0.0 {
            self.time_offset_prior_var = (s * s).min(1.0);
        }
    }

    fn set_uncorrelated_sigma(&mut self, k: usize, s: f64) {
        for j in 0..N {
            self.p[(k, j)] = 0.0;
            self.p[(j, k)] = 0.0;
        }
        self.p[(k, k)] = s * s;
    }

    /// 1-σ of the calibration states (time offset [s], lever-arm correction [m]), if present.
    pub fn calibration_std(&self) -> Option<(f64, Vector3<f64>)> {
        if !Self::HAS_CAL {
            return None;
        }
        let c = idx::cal(N);
        let d = |i: usize| self.p[(i, i)].max(0.0).sqrt();
        let lever = if Self::HAS_LEVER {
            Vector3::new(d(c + 1), d(c + 2), d(c + 3))
        } else {
            Vector3::zeros()
        };
        Some((d(c), lever))
    }

    /// The lever arm the measurement model uses: the configured one plus the estimated correction.
    fn lever(&self, configured_b: &Vector3<f64>) -> Vector3<f64> {
        if Self::HAS_LEVER {
            configured_b + self.err.dlever_b
        } else {
            *configured_b
        }
    }

    /// The time offset the measurement model uses (0 without the calibration states).
    fn time_offset(&self) -> f64 {
        if Self::HAS_CAL {
            self.err.gnss_dt_s
        } else {
            0.0
        }
    }

    /// Sets the χ² gate probability of the GNSS and zero-velocity updates.
    pub fn set_gate_probability(&mut self, p: f64) {
        self.gate = GateTable::new(p);
    }

    pub fn gate(&self) -> &GateTable {
        &self.gate
    }

    /// A filter with a full initial covariance (e.g. re-projected from an alignment filter).
    pub fn with_covariance(
        nav: NavState,
        err: SensorErrors,
        p: SMatrix<f64, N, N>,
        model: ProcessModel,
        cov_interval_s: f64,
    ) -> Self {
        let zero = InitialSigma {
            pos_ned_m: Vector3::zeros(),
            vel_ned_mps: Vector3::zeros(),
            att_rad: Vector3::zeros(),
            gyro_bias: Vector3::zeros(),
            accel_bias: Vector3::zeros(),
            gyro_scale: 0.0,
            accel_scale: 0.0,
        };
        let mut f = Eskf::new(nav, err, &zero, model, cov_interval_s);
        f.p = p;
        symmetrize(&mut f.p);
        f.apply_floors();
        f
    }

    /// The current 1-σ (refreshed at each covariance propagation and update).
    pub fn std(&self) -> &StateStd {
        &self.std
    }

    fn refresh_std(&mut self) {
        let p = &self.p;
        let d = |i: usize| p[(i, i)].max(0.0).sqrt();
        let p_att = p.fixed_view::<3, 3>(idx::ATT, idx::ATT).into_owned();
        self.std = StateStd {
            pos_ned_m: Vector3::new(d(0), d(1), d(2)),
            vel_ned_mps: Vector3::new(d(3), d(4), d(5)),
            euler_rad: euler_std_from_phi_cov(&self.nav.q_nb, &p_att),
        };
    }

    /// The last corrected IMU increment (its mean rate is the current body rate).
    pub fn last_increment(&self) -> &ImuIncrement {
        &self.prev
    }

    /// Current body angular rate w.r.t. inertial space, corrected [rad/s].
    pub fn omega_ib_b(&self) -> Vector3<f64> {
        if self.prev.dt_s > 0.0 {
            self.prev.omega_b()
        } else {
            Vector3::zeros()
        }
    }

    /// Propagates the nominal state over one raw IMU increment; the covariance follows every
    /// `cov_interval_s`.
    pub fn predict(&mut self, raw: &ImuIncrement) {
        if let Some(r) = self.rts.as_mut() {
            r.on_step(
                super::smoother::Nominal {
                    nav: self.nav,
                    err: self.err,
                },
                &self.p,
            );
        }
        let inc = self.err.correct(raw);
        self.nav = mechanize(&self.nav, &self.prev, &inc);
        self.prev = inc;
        self.acc_dtheta += inc.dtheta_b;
        self.acc_dvel += inc.dvel_b;
        self.acc_t += inc.dt_s;
        if self.acc_t >= self.cov_interval_s {
            self.flush_covariance();
        }
    }

    /// Propagates the covariance over the increments accumulated so far (call before an update).
    pub fn flush_covariance(&mut self) {
        let t = self.acc_t;
        if t <= 0.0 {
            return;
        }
        let omega = self.acc_dtheta / t;
        let f_b = self.acc_dvel / t;
        let a = (
            (self.nav.v_n - self.v_at_flush) / t,
            (t / ACC_N_TAU_S).min(1.0),
        );
        self.acc_n += (a.0 - self.acc_n) * a.1;
        self.v_at_flush = self.nav.v_n;
        if Self::HAS_CAL {
            self.hist.push(self.nav.t_s, self.nav.v_n);
        }
        self.propagate_covariance(&omega, &f_b, t);
        self.acc_dtheta = Vector3::zeros();
        self.acc_dvel = Vector3::zeros();
        self.acc_t = 0.0;
    }

    /// The continuous-time error dynamics matrix F at the current state, for corrected body rate
    /// `omega_ib_b` and specific force `f_b`.
    pub fn error_dynamics(
        &self,
        omega_ib_b: &Vector3<f64>,
        f_b: &Vector3<f64>,
    ) -> SMatrix<f64, N, N> {
        error_dynamics::<N>(&self.nav, &self.err, omega_ib_b, f_b)
    }

    /// `F·X` using the block sparsity of F (navigation rows couple to a few blocks; sensor-error rows
    /// are diagonal): about a third of the dense product's work.
    fn f_times(f: &SMatrix<f64, N, N>, x: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
        let mut out = SMatrix::<f64, N, N>::zeros();
        let with_scale = |base: &'static [usize], s: usize| -> ([usize; 5], usize) {
            let mut a = [0; 5];
            a[..base.len()].copy_from_slice(base);
            let mut n = base.len();
            if Self::HAS_SCALE {
                a[n] = s;
                n += 1;
            }
            (a, n)
        };
        let rows: [(usize, ([usize; 5], usize)); 3] = [
            (idx::POS, ([idx::POS, idx::VEL, 0, 0, 0], 2)),
            (
                idx::VEL,
                with_scale(&[idx::POS, idx::VEL, idx::ATT, idx::BA], idx::SA),
            ),
            (
                idx::ATT,
                with_scale(&[idx::POS, idx::VEL, idx::ATT, idx::BG], idx::SG),
            ),
        ];
        for (r, (cols, n)) in rows {
            let mut acc = SMatrix::<f64, 3, N>::zeros();
            for &c in &cols[..n] {
                acc += f.fixed_view::<3, 3>(r, c) * x.fixed_view::<3, N>(c, 0);
            }
            out.fixed_view_mut::<3, N>(r, 0).copy_from(&acc);
        }
        for i in idx::BG..N {
            let d = f[(i, i)];
            if d != 0.0 {
                for j in 0..N {
                    out[(i, j)] = d * x[(i, j)];
                }
            }
        }
        out
    }

    fn propagate_covariance(&mut self, omega_ib_b: &Vector3<f64>, f_b: &Vector3<f64>, t: f64) {
        let mut f = self.error_dynamics(omega_ib_b, f_b);
        // Sensor-error states: exact first-order Gauss–Markov transition a = e^{−t/τ}, written into F
        // as (a − 1)/t so that Φ = I + F·t carries it exactly even when τ is shorter than t.
        let mut qd = SVector::<f64, N>::zeros();
        let mut set_markov = |f: &mut SMatrix<f64, N, N>, base: usize, m: &Markov| {
            let (a, q) = m.discrete(t);
            for i in 0..3 {
                f[(base + i, base + i)] = (a - 1.0) / t;
                qd[base + i] = q;
            }
        };
        set_markov(&mut f, idx::BG, &self.model.gyro_bias);
        set_markov(&mut f, idx::BA, &self.model.accel_bias);
        if Self::HAS_SCALE {
            set_markov(&mut f, idx::SG, &self.model.gyro_scale);
            set_markov(&mut f, idx::SA, &self.model.accel_scale);
        }
        for i in 0..3 {
            qd[idx::POS + i] = self.model.q_pos * t;
        }
        if Self::HAS_CAL {
            let c = idx::cal(N);
            qd[c] = self.model.q_time_offset * t;
            if Self::HAS_LEVER {
                for i in 1..4 {
                    qd[c + i] = self.model.q_lever * t;
                }
            }
        }
        // Φ·P·Φᵀ with Φ = I + F·t: A = P + t·F·P, then A·Φᵀ = A + t·(F·Aᵀ)ᵀ.
        let a = self.p + Self::f_times(&f, &self.p) * t;
        let mut p = a + Self::f_times(&f, &a.transpose()).transpose() * t;
        for i in 0..N {
            p[(i, i)] += qd[i];
        }
        // White sensor noise enters in body axes: its NED covariance is C·diag(q)·Cᵀ·t.
        let c_nb: Matrix3<f64> = self.nav.q_nb.to_rotation_matrix().into_inner();
        let q_v = c_nb * Matrix3::from_diagonal(&self.model.q_accel) * c_nb.transpose() * t;
        let q_a = c_nb * Matrix3::from_diagonal(&self.model.q_gyro) * c_nb.transpose() * t;
        let mut blk = p.fixed_view_mut::<3, 3>(idx::VEL, idx::VEL);
        blk += q_v;
        let mut blk = p.fixed_view_mut::<3, 3>(idx::ATT, idx::ATT);
        blk += q_a;
        symmetrize(&mut p);
        if p.iter().all(|v| v.is_finite()) {
            self.p = p;
            self.apply_floors();
            if let Some(r) = self.rts.as_mut() {
                let phi = SMatrix::<f64, N, N>::identity() + f * t;
                r.on_propagate(
                    &phi,
                    &self.p,
                    super::smoother::Nominal {
                        nav: self.nav,
                        err: self.err,
                    },
                );
            }
        }
    }

    /// Starts recording for the backward pass (post-processing): from now on every covariance epoch
    /// is kept (merged up to `max_segment_s` where nothing happens).
    pub fn enable_smoother(
        &mut self,
        max_segment_s: f64,
        store: Option<super::smoother::SharedStore>,
    ) {
        self.flush_covariance();
        let nom = super::smoother::Nominal {
            nav: self.nav,
            err: self.err,
        };
        self.rts = Some(Box::new(super::smoother::RtsRecorder::new(
            nom,
            &self.p,
            max_segment_s,
            store,
        )));
    }

    /// IMU steps since recording started (identifies a solution to the backward pass).
    pub fn smoother_step(&self) -> Option<u64> {
        self.rts.as_ref().map(|r| r.steps())
    }

    /// Runs the backward pass over what was recorded (and stops recording).
    pub fn finish_smoother(&mut self, run: u32) -> Option<super::smoother::SmoothedRun> {
        let r = self.rts.take()?;
        let nom = super::smoother::Nominal {
            nav: self.nav,
            err: self.err,
        };
        Some(r.smooth(run, nom, &self.p))
    }

    fn apply_floors(&mut self) {
        let fl = self.floors;
        let mut floor_n = |base: usize, n: usize, v: f64| {
            for i in base..base + n {
                // NaN compares false: it is replaced too.
                if self.p[(i, i)].is_nan() || self.p[(i, i)] < v {
                    self.p[(i, i)] = v;
                }
            }
        };
        let mut floor = |base: usize, v: f64| floor_n(base, 3, v);
        floor(idx::POS, fl.pos_m2);
        floor(idx::VEL, fl.vel_m2ps2);
        floor(idx::ATT, fl.att_rad2);
        floor(idx::BG, fl.bias_gyro);
        floor(idx::BA, fl.bias_accel);
        if Self::HAS_SCALE {
            floor(idx::SG, fl.scale);
            floor(idx::SA, fl.scale);
        }
        if Self::HAS_CAL {
            let c = idx::cal(N);
            floor_n(c, 1, fl.time_offset_s2);
            if Self::HAS_LEVER {
                floor_n(c + 1, 3, fl.lever_m2);
            }
        }
        self.apply_ceilings();
        self.refresh_std();
    }

    /// Caps each variance at what no aircraft state can be uncertain beyond (10 km, 300 m/s, 5 rad
    /// of attitude, 10 °/s and 1 g of bias, a scale error of 1, the time offset's prior σ (at most
    /// 1 s), 10 m of lever arm),
    /// scaling its row and column alike
    /// (P ← D·P·D, still positive definite). Repeated fading or divergence inflation could otherwise
    /// grow P without bound until the corrections overflow to non-finite states.
    fn apply_ceilings(&mut self) {
        let time_offset_max_var = self.time_offset_prior_var;
        let mut cap = |base: usize, n: usize, max_var: f64| {
            for i in base..base + n {
                let v = self.p[(i, i)];
                if v > max_var {
                    let d = (max_var / v).sqrt();
                    for j in 0..N {
                        self.p[(i, j)] *= d;
                        self.p[(j, i)] *= d;
                    }
                }
            }
        };
        cap(idx::POS, 3, 1e8);
        cap(idx::VEL, 3, 9e4);
        cap(idx::ATT, 3, 25.0);
        cap(idx::BG, 3, 10f64.to_radians().powi(2));
        cap(idx::BA, 3, 96.2);
        if Self::HAS_SCALE {
            cap(idx::SG, 3, 1.0);
            cap(idx::SA, 3, 1.0);
        }
        if Self::HAS_CAL {
            cap(idx::cal(N), 1, time_offset_max_var);
            if Self::HAS_LEVER {
                cap(idx::cal(N) + 1, 3, 100.0);
            }
        }
    }
}

#[cfg(test)]
mod tests;
