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
//!   `p̃ = p + C_nb·(l + δl) − v^n·δt`, `ṽ = v_ant(l + δl) − a^n·δt`, with `a^n` the kinematic
//!   acceleration of the mechanization over the last 0.2 s (Li & Mourikis, "Online temporal
//!   calibration for camera–IMU systems", IJRR 2014, do the same for a camera's time offset).
//!
//! Sensor model: `ω̃ = (I + diag(s_g))·ω + b_g + n_g`, `f̃ = (I + diag(s_a))·f + b_a + n_a`.

use super::earth::{normal_gravity_dh, normal_gravity_dlat};
use super::imu_spec::ImuSpec;
use super::mech::{EarthAt, ImuIncrement, NavState, mechanize};
use super::rotation::{quat_from_rotvec, skew};
use super::stats::chi2_quantile;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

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
#[derive(Debug, Clone, Copy, PartialEq, Default)]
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
        if Self::HAS_LEVER {
            for k in c + 1..c + 4 {
                self.set_uncorrelated_sigma(k, lever_m);
            }
        }
        self.apply_floors();
    }

    /// Starts the time-offset state (no-op without the calibration block): 1-σ `s` [s], uncorrelated
    /// with the rest; the lever-arm states keep what they have.
    pub fn set_time_offset_sigma(&mut self, s: f64) {
        if !Self::HAS_CAL {
            return;
        }
        self.flush_covariance();
        self.set_uncorrelated_sigma(idx::cal(N), s);
        self.apply_floors();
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
    pub fn enable_smoother(&mut self, max_segment_s: f64) {
        self.flush_covariance();
        let nom = super::smoother::Nominal {
            nav: self.nav,
            err: self.err,
        };
        self.rts = Some(Box::new(super::smoother::RtsRecorder::new(
            nom,
            &self.p,
            max_segment_s,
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
    /// of attitude, 10 °/s and 1 g of bias, a scale error of 1, 1 s of time offset, 10 m of lever arm),
    /// scaling its row and column alike
    /// (P ← D·P·D, still positive definite). Repeated fading or divergence inflation could otherwise
    /// grow P without bound until the corrections overflow to non-finite states.
    fn apply_ceilings(&mut self) {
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
            cap(idx::cal(N), 1, 1.0);
            if Self::HAS_LEVER {
                cap(idx::cal(N) + 1, 3, 100.0);
            }
        }
    }

    /// Antenna position predicted from the state, and its Jacobian w.r.t. the error state.
    /// The innovation is expressed as a NED vector [m] by [`Self::position_innovation`].
    pub fn position_jacobian(&self, lever_arm_b: &Vector3<f64>) -> SMatrix<f64, 3, N> {
        let c_nb = self.nav.q_nb.to_rotation_matrix().into_inner();
        let lever_arm_b = &self.lever(lever_arm_b);
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, idx::POS)
            .copy_from(&Matrix3::identity());
        h.fixed_view_mut::<3, 3>(0, idx::ATT)
            .copy_from(&(-skew(&(c_nb * lever_arm_b))));
        if Self::HAS_CAL {
            let c = idx::cal(N);
            h.fixed_view_mut::<3, 3>(0, idx::VEL)
                .copy_from(&(-Matrix3::identity() * self.time_offset()));
            h.fixed_view_mut::<3, 1>(0, c).copy_from(&(-self.nav.v_n));
            if Self::HAS_LEVER {
                h.fixed_view_mut::<3, 3>(0, c + 1).copy_from(&c_nb);
            }
        }
        h
    }

    /// Innovation of a GNSS antenna position: measured − predicted, NED [m].
    pub fn position_innovation(
        &self,
        meas: &crate::nav::earth::Geodetic,
        lever_arm_b: &Vector3<f64>,
    ) -> Vector3<f64> {
        let c_nb = self.nav.q_nb.to_rotation_matrix().into_inner();
        let e = EarthAt::new(&self.nav.pos);
        let l_n = c_nb * self.lever(lever_arm_b);
        let mut dlon = meas.lon_rad - self.nav.pos.lon_rad;
        if dlon > std::f64::consts::PI {
            dlon -= 2.0 * std::f64::consts::PI;
        } else if dlon < -std::f64::consts::PI {
            dlon += 2.0 * std::f64::consts::PI;
        }
        Vector3::new(
            (meas.lat_rad - self.nav.pos.lat_rad) * e.rm_h,
            dlon * e.rn_h * e.cos_lat,
            -(meas.alt_m - self.nav.pos.alt_m),
        ) - l_n
            + self.nav.v_n * self.time_offset()
    }

    /// Antenna velocity predicted from the state, NED [m/s], for the corrected body rate `omega_ib_b`
    /// (at `gnss_dt_s` before now: the velocity measurement's model).
    pub fn antenna_velocity(
        &self,
        lever_arm_b: &Vector3<f64>,
        omega_ib_b: &Vector3<f64>,
    ) -> Vector3<f64> {
        let c_nb = self.nav.q_nb.to_rotation_matrix().into_inner();
        let e = EarthAt::new(&self.nav.pos);
        let w_in = e.omega_ie_n + e.omega_en_n(&self.nav.v_n);
        let lever_arm_b = &self.lever(lever_arm_b);
        self.nav.v_n + c_nb * omega_ib_b.cross(lever_arm_b)
            - w_in.cross(&(c_nb * lever_arm_b))
            - self.acc_n * self.time_offset()
    }

    /// The kinematic acceleration the time-offset state's velocity model uses, NED [m/s²].
    pub fn kinematic_acceleration(&self) -> &Vector3<f64> {
        &self.acc_n
    }

    /// Jacobian of [`Self::antenna_velocity`] w.r.t. the error state.
    pub fn velocity_jacobian(
        &self,
        lever_arm_b: &Vector3<f64>,
        omega_ib_b: &Vector3<f64>,
    ) -> SMatrix<f64, 3, N> {
        let c_nb = self.nav.q_nb.to_rotation_matrix().into_inner();
        let e = EarthAt::new(&self.nav.pos);
        let w_in = e.omega_ie_n + e.omega_en_n(&self.nav.v_n);
        let lever_arm_b = &self.lever(lever_arm_b);
        let l_n = c_nb * lever_arm_b;
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, idx::VEL)
            .copy_from(&Matrix3::identity());
        let h_att = -skew(&(c_nb * omega_ib_b.cross(lever_arm_b))) + skew(&w_in) * skew(&l_n);
        h.fixed_view_mut::<3, 3>(0, idx::ATT).copy_from(&h_att);
        let inv_sg = self.err.sg_b.map(|s| 1.0 / (1.0 + s));
        let h_bg = c_nb * skew(lever_arm_b) * Matrix3::from_diagonal(&inv_sg);
        h.fixed_view_mut::<3, 3>(0, idx::BG).copy_from(&h_bg);
        if Self::HAS_SCALE {
            h.fixed_view_mut::<3, 3>(0, idx::SG)
                .copy_from(&(h_bg * Matrix3::from_diagonal(omega_ib_b)));
        }
        if Self::HAS_CAL {
            let c = idx::cal(N);
            h.fixed_view_mut::<3, 1>(0, c).copy_from(&(-self.acc_n));
            if Self::HAS_LEVER {
                h.fixed_view_mut::<3, 3>(0, c + 1)
                    .copy_from(&(c_nb * skew(omega_ib_b) - skew(&w_in) * c_nb));
            }
        }
        h
    }

    /// tr(H·P·Hᵀ) of a GNSS position (`velocity` false) or velocity update now: the filter's own share
    /// of the innovation variance, before the update (for the adaptive fading factor).
    pub fn gnss_hph_trace(&mut self, lever_arm_b: &Vector3<f64>, velocity: bool) -> f64 {
        self.flush_covariance();
        let h = if velocity {
            let omega = self.omega_ib_b();
            self.velocity_jacobian(lever_arm_b, &omega)
        } else {
            self.position_jacobian(lever_arm_b)
        };
        (h * self.p * h.transpose()).trace()
    }

    /// A generic linear(ized) update `y = H·δx + v`, `v ~ N(0, R)`, gated at χ² threshold `gate`.
    /// On any failure the state and covariance are left untouched and the report says why.
    pub fn update<const M: usize>(
        &mut self,
        kind: MeasKind,
        y: &SVector<f64, M>,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
        gate: f64,
    ) -> UpdateReport {
        let t_s = self.nav.t_s;
        self.flush_covariance();
        let (dx, p, mut report) = match kalman_gain_step(kind, t_s, &self.p, y, h, r, gate) {
            Ok(v) => v,
            Err(report) => return report,
        };
        let saved = (self.nav, self.err);
        self.inject(&dx);
        if !self.nav.is_finite() || !self.err.is_finite() {
            (self.nav, self.err) = saved;
            report.reason = Some(RejectReason::Numerical);
            return report;
        }
        self.p = p;
        self.apply_floors();
        report.accepted = true;
        report
    }

    /// Adds an estimated error state to the nominal state.
    pub fn inject(&mut self, dx: &SVector<f64, N>) {
        let e = EarthAt::new(&self.nav.pos);
        let nav = &mut self.nav;
        nav.pos.lat_rad += dx[idx::POS] / e.rm_h;
        nav.pos.lon_rad += dx[idx::POS + 1] / (e.rn_h * e.cos_lat);
        nav.pos.alt_m -= dx[idx::POS + 2];
        let dv = dx.fixed_rows::<3>(idx::VEL);
        nav.v_n += dv;
        // The correction is no acceleration.
        self.v_at_flush += dv;
        let phi: Vector3<f64> = dx.fixed_rows::<3>(idx::ATT).into();
        nav.q_nb = quat_from_rotvec(&phi) * nav.q_nb;
        nav.q_nb.renormalize();
        self.err.bg_b += dx.fixed_rows::<3>(idx::BG);
        self.err.ba_b += dx.fixed_rows::<3>(idx::BA);
        if Self::HAS_SCALE {
            self.err.sg_b += dx.fixed_rows::<3>(idx::SG);
            self.err.sa_b += dx.fixed_rows::<3>(idx::SA);
        }
        if Self::HAS_CAL {
            let c = idx::cal(N);
            self.err.gnss_dt_s += dx[c];
            if Self::HAS_LEVER {
                self.err.dlever_b += dx.fixed_rows::<3>(c + 1);
            }
        }
    }

    /// GNSS antenna position update. `std_ned_m` is the measurement 1-σ (N, E, D).
    pub fn update_position(
        &mut self,
        meas: &crate::nav::earth::Geodetic,
        std_ned_m: &Vector3<f64>,
        lever_arm_b: &Vector3<f64>,
    ) -> UpdateReport {
        let y = self.position_innovation(meas, lever_arm_b);
        let h = self.position_jacobian(lever_arm_b);
        let r = Matrix3::from_diagonal(&std_ned_m.component_mul(std_ned_m));
        self.update(MeasKind::GnssPosition, &y, &h, &r, self.gate.threshold(3))
    }

    /// GNSS antenna velocity update (NED).
    pub fn update_velocity(
        &mut self,
        meas_v_n: &Vector3<f64>,
        std_v_n: &Vector3<f64>,
        lever_arm_b: &Vector3<f64>,
    ) -> UpdateReport {
        let omega = self.omega_ib_b();
        let y = meas_v_n - self.antenna_velocity(lever_arm_b, &omega);
        let h = self.velocity_jacobian(lever_arm_b, &omega);
        let r = Matrix3::from_diagonal(&std_v_n.component_mul(std_v_n));
        self.update(MeasKind::GnssVelocity, &y, &h, &r, self.gate.threshold(3))
    }

    /// Zero-velocity update of the IMU (the vehicle stands still).
    pub fn update_zero_velocity(&mut self, std_mps: f64) -> UpdateReport {
        let y = -self.nav.v_n;
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, idx::VEL)
            .copy_from(&Matrix3::identity());
        let r = Matrix3::identity() * std_mps * std_mps;
        self.update(MeasKind::ZeroVelocity, &y, &h, &r, self.gate.threshold(3))
    }

    /// Non-holonomic constraint of a wheeled vehicle (Sukkarieh 2000; Shin 2001): at the point
    /// `point_b` [m, body frame from the IMU] — the middle of the rear axle — the vehicle moves
    /// neither sideways nor through its floor: rows y and z of `v^b = C_bn·v^n + ω^b × l` are zero.
    /// With `C_bn,true = C_bn·(I − [φ×])` and `ω_true = ω − δb_g`:
    /// `δv^b = C_bn·δv^n + C_bn·[v^n×]·φ + [l×]·δb_g`.
    pub fn update_nonholonomic(
        &mut self,
        point_b: &Vector3<f64>,
        std_mps: &nalgebra::Vector2<f64>,
    ) -> UpdateReport {
        let (v, h) = self.nonholonomic_model(point_b, &self.omega_ib_b());
        let r = SMatrix::<f64, 2, 2>::from_diagonal(&std_mps.component_mul(std_mps));
        self.update(
            MeasKind::NonHolonomic,
            &(-v),
            &h,
            &r,
            self.gate.threshold(2),
        )
    }

    /// The sideways and vertical velocity at `point_b` for the corrected body rate `omega_ib_b`, and
    /// its Jacobian w.r.t. the error state.
    pub fn nonholonomic_model(
        &self,
        point_b: &Vector3<f64>,
        omega_ib_b: &Vector3<f64>,
    ) -> (nalgebra::Vector2<f64>, SMatrix<f64, 2, N>) {
        let c_bn = self.nav.q_nb.to_rotation_matrix().into_inner().transpose();
        let v_b = c_bn * self.nav.v_n + omega_ib_b.cross(point_b);
        let h_att = c_bn * skew(&self.nav.v_n);
        let inv_sg = self.err.sg_b.map(|s| 1.0 / (1.0 + s));
        let h_bg = skew(point_b) * Matrix3::from_diagonal(&inv_sg);
        let h_sg = h_bg * Matrix3::from_diagonal(omega_ib_b);
        let mut h = SMatrix::<f64, 2, N>::zeros();
        for (row, axis) in [1usize, 2].into_iter().enumerate() {
            for j in 0..3 {
                h[(row, idx::VEL + j)] = c_bn[(axis, j)];
                h[(row, idx::ATT + j)] = h_att[(axis, j)];
                h[(row, idx::BG + j)] = h_bg[(axis, j)];
                if Self::HAS_SCALE {
                    h[(row, idx::SG + j)] = h_sg[(axis, j)];
                }
            }
        }
        (nalgebra::Vector2::new(v_b.y, v_b.z), h)
    }

    /// Replaces position and velocity by a GNSS fix (after a long run of rejections), dropping their
    /// correlations with the rest of the state.
    pub fn reset_position_velocity(
        &mut self,
        antenna: &crate::nav::earth::Geodetic,
        std_pos: &Vector3<f64>,
        v_n: Option<(&Vector3<f64>, &Vector3<f64>)>,
        lever_arm_b: &Vector3<f64>,
    ) {
        if self.rts.is_some() {
            // The reset must fall on a covariance epoch for the backward pass to carry it.
            self.flush_covariance();
        }
        let l_n = self.nav.q_nb * self.lever(lever_arm_b);
        self.nav.pos = antenna.offset_ned(&(-l_n));
        let mut clear = |base: usize, s: &Vector3<f64>| {
            for i in 0..3 {
                for j in 0..N {
                    self.p[(base + i, j)] = 0.0;
                    self.p[(j, base + i)] = 0.0;
                }
                self.p[(base + i, base + i)] = s[i] * s[i];
            }
        };
        clear(idx::POS, std_pos);
        if let Some((v, s)) = v_n {
            self.nav.v_n = *v;
            self.v_at_flush = *v;
            clear(idx::VEL, s);
        }
        self.apply_floors();
    }

    /// Moves the state `dt_s` back along its own motion (position by v·dt, velocity by a·dt, attitude
    /// by the body rate × dt): what the GNSS updates made the state at one IMU time describe, it
    /// describes `dt_s` later once the fixes are mapped `dt_s` later onto the IMU's time base (a latency
    /// estimate that grows). Without it every latency step in motion is a position jump of v·dt that
    /// the gate refuses.
    pub fn retard(&mut self, dt_s: f64) {
        if !dt_s.is_finite() || dt_s == 0.0 {
            return;
        }
        self.nav.pos = self.nav.pos.offset_ned(&(-self.nav.v_n * dt_s));
        let dv = -self.acc_n * dt_s;
        self.nav.v_n += dv;
        self.v_at_flush += dv;
        let omega = self.omega_ib_b();
        self.nav.q_nb *= quat_from_rotvec(&(-omega * dt_s));
        self.nav.q_nb.renormalize();
    }

    /// Multiplies the whole covariance by `s` (≥ 1): the filter admits it was overconfident, keeping the
    /// correlations it learned (used on divergence, so that the next fix passes the gate).
    pub fn inflate_covariance(&mut self, s: f64) {
        if !(s.is_finite() && s >= 1.0) {
            return;
        }
        self.flush_covariance();
        self.p *= s;
        self.apply_floors();
    }

    /// Adds `var` to the diagonal of the 3-state block at `base` (e.g. after an IMU gap: the motion
    /// during the gap is unknown).
    pub fn add_block_variance(&mut self, base: usize, var: f64) {
        if !(var.is_finite() && var > 0.0) || base + 3 > N {
            return;
        }
        self.flush_covariance();
        for i in base..base + 3 {
            self.p[(i, i)] += var;
        }
        self.apply_floors();
    }

    /// Replaces the heading by `yaw_rad` with variance `var_yaw`, rotating the rest of the attitude
    /// covariance consistently and removing the heading's correlations (it is new information).
    pub fn reset_heading(&mut self, yaw_rad: f64, var_yaw: f64) {
        if self.rts.is_some() {
            self.flush_covariance();
        }
        let (_, _, yaw_old) = super::rotation::euler_from_quat(&self.nav.q_nb);
        let dpsi = super::rotation::wrap_pi(yaw_rad - yaw_old);
        let rz = super::rotation::rot_z(dpsi);
        self.nav.q_nb = nalgebra::UnitQuaternion::from_rotation_matrix(
            &nalgebra::Rotation3::from_matrix_unchecked(rz),
        ) * self.nav.q_nb;
        // The NED-frame errors of position/velocity do not rotate; the attitude error does:
        // φ_new = Rz·φ_old for the tilt part, and the heading part is replaced.
        let mut t = SMatrix::<f64, N, N>::identity();
        t.fixed_view_mut::<3, 3>(idx::ATT, idx::ATT).copy_from(&rz);
        let mut p = t * self.p * t.transpose();
        let d = idx::ATT + 2;
        for i in 0..N {
            p[(d, i)] = 0.0;
            p[(i, d)] = 0.0;
        }
        p[(d, d)] = var_yaw;
        symmetrize(&mut p);
        self.p = p;
        self.apply_floors();
    }
}

/// Maps an NED attitude-error covariance to ZYX Euler angle σ (roll, pitch, yaw).
pub fn euler_std_from_phi_cov(
    q_nb: &nalgebra::UnitQuaternion<f64>,
    p_att: &Matrix3<f64>,
) -> Vector3<f64> {
    let (_, pitch, yaw) = super::rotation::euler_from_quat(q_nb);
    // φ = e_roll·δroll + e_pitch·δpitch + e_yaw·δyaw with the Euler axes expressed in NED.
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let e_roll = Vector3::new(cy * cp, sy * cp, -sp);
    let e_pitch = Vector3::new(-sy, cy, 0.0);
    let e_yaw = Vector3::new(0.0, 0.0, 1.0);
    let m = Matrix3::from_columns(&[e_roll, e_pitch, e_yaw]);
    match m.try_inverse() {
        Some(j) if cp.abs() > 1e-3 => {
            let c = j * p_att * j.transpose();
            Vector3::new(
                c[(0, 0)].max(0.0).sqrt(),
                c[(1, 1)].max(0.0).sqrt(),
                c[(2, 2)].max(0.0).sqrt(),
            )
        }
        // At ±90° pitch roll and yaw are not separable: report the total.
        _ => {
            let s = p_att.trace().max(0.0).sqrt();
            Vector3::new(s, s, s)
        }
    }
}

/// The continuous-time error dynamics F (`δẋ = F·δx`, the blocks of [`idx`]) at a nominal state with
/// sensor errors `err`, for corrected body rate `omega_ib_b` and specific force `f_b`. The sensor-error
/// diagonals (−1/τ) are left to the discretization, which applies them exactly.
pub fn error_dynamics<const N: usize>(
    nav: &NavState,
    err: &SensorErrors,
    omega_ib_b: &Vector3<f64>,
    f_b: &Vector3<f64>,
) -> SMatrix<f64, N, N> {
    let has_scale = idx::has_scale(N);
    let mut f = SMatrix::<f64, N, N>::zeros();
    let e = EarthAt::new(&nav.pos);
    let v = &nav.v_n;
    let (rm, rn) = (e.rm_h, e.rn_h);
    let tan_l = e.sin_lat / e.cos_lat;
    let w_ie = e.omega_ie_n;
    let w_en = e.omega_en_n(v);
    let w_in = w_ie + w_en;
    let c_nb: Matrix3<f64> = nav.q_nb.to_rotation_matrix().into_inner();
    let f_n = c_nb * f_b;
    let om = crate::nav::earth::OMEGA_IE;

    // ∂ω/∂δr and ∂ω_en/∂δv (δlat = δN/(R_M+h), δh = −δD).
    let mut dwie_dr = Matrix3::zeros();
    dwie_dr[(0, 0)] = -om * e.sin_lat / rm;
    dwie_dr[(2, 0)] = -om * e.cos_lat / rm;
    let mut dwen_dr = Matrix3::zeros();
    dwen_dr[(2, 0)] = -v.y / (rn * e.cos_lat * e.cos_lat) / rm;
    dwen_dr[(0, 2)] = v.y / (rn * rn);
    dwen_dr[(1, 2)] = -v.x / (rm * rm);
    dwen_dr[(2, 2)] = -v.y * tan_l / (rn * rn);
    let dwen_dv = Matrix3::new(
        0.0,
        1.0 / rn,
        0.0,
        -1.0 / rm,
        0.0,
        0.0,
        0.0,
        -tan_l / rn,
        0.0,
    );

    // Position.
    let f_pp = Matrix3::new(
        -v.z / rm,
        0.0,
        v.x / rm,
        v.y * tan_l / rm,
        -(v.z / rn + v.x * tan_l / rm),
        v.y / rn,
        0.0,
        0.0,
        0.0,
    );
    f.fixed_view_mut::<3, 3>(idx::POS, idx::POS)
        .copy_from(&f_pp);
    f.fixed_view_mut::<3, 3>(idx::POS, idx::VEL)
        .copy_from(&Matrix3::identity());

    // Velocity.
    let mut f_vp = skew(v) * (2.0 * dwie_dr + dwen_dr);
    // Gravity varies with height (δh = −δD) and, slightly, with latitude.
    f_vp[(2, 2)] -= normal_gravity_dh(nav.pos.lat_rad, nav.pos.alt_m);
    f_vp[(2, 0)] += normal_gravity_dlat(nav.pos.lat_rad, nav.pos.alt_m) / rm;
    f.fixed_view_mut::<3, 3>(idx::VEL, idx::POS)
        .copy_from(&f_vp);
    let f_vv = -skew(&(2.0 * w_ie + w_en)) + skew(v) * dwen_dv;
    f.fixed_view_mut::<3, 3>(idx::VEL, idx::VEL)
        .copy_from(&f_vv);
    f.fixed_view_mut::<3, 3>(idx::VEL, idx::ATT)
        .copy_from(&(-skew(&f_n)));
    // ∂f/∂b_a = −1/(1+s_a), ∂ω/∂b_g = −1/(1+s_g) per axis.
    let inv_sa = err.sa_b.map(|s| 1.0 / (1.0 + s));
    let inv_sg = err.sg_b.map(|s| 1.0 / (1.0 + s));
    f.fixed_view_mut::<3, 3>(idx::VEL, idx::BA)
        .copy_from(&(-c_nb * Matrix3::from_diagonal(&inv_sa)));

    // Attitude.
    f.fixed_view_mut::<3, 3>(idx::ATT, idx::POS)
        .copy_from(&(-(dwie_dr + dwen_dr)));
    f.fixed_view_mut::<3, 3>(idx::ATT, idx::VEL)
        .copy_from(&(-dwen_dv));
    f.fixed_view_mut::<3, 3>(idx::ATT, idx::ATT)
        .copy_from(&(-skew(&w_in)));
    f.fixed_view_mut::<3, 3>(idx::ATT, idx::BG)
        .copy_from(&(-c_nb * Matrix3::from_diagonal(&inv_sg)));

    if has_scale {
        f.fixed_view_mut::<3, 3>(idx::VEL, idx::SA)
            .copy_from(&(-c_nb * Matrix3::from_diagonal(&f_b.component_mul(&inv_sa))));
        f.fixed_view_mut::<3, 3>(idx::ATT, idx::SG)
            .copy_from(&(-c_nb * Matrix3::from_diagonal(&omega_ib_b.component_mul(&inv_sg))));
    }
    // Sensor-error blocks: the −1/τ diagonals are applied exactly in the discretization.
    f
}

/// One gated Kalman measurement step on covariance `p`: returns the state correction, the Joseph-form
/// covariance and the report (not yet marked accepted), or a rejection report. Shared by every filter
/// of the crate so that gating and the Joseph form exist once.
pub fn kalman_gain_step<const N: usize, const M: usize>(
    kind: MeasKind,
    t_s: f64,
    p: &SMatrix<f64, N, N>,
    y: &SVector<f64, M>,
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
    gate: f64,
) -> Result<(SVector<f64, N>, SMatrix<f64, N, N>, UpdateReport), UpdateReport> {
    let finite = y.iter().all(|v| v.is_finite())
        && h.iter().all(|v| v.is_finite())
        && r.iter().all(|v| v.is_finite())
        && (0..M).all(|i| r[(i, i)] > 0.0);
    if !finite {
        return Err(UpdateReport::rejected(
            kind,
            t_s,
            M,
            RejectReason::NonFinite,
        ));
    }
    let pht = p * h.transpose();
    let s = h * pht + r;
    let Some(chol) = s.cholesky() else {
        return Err(UpdateReport::rejected(
            kind,
            t_s,
            M,
            RejectReason::Numerical,
        ));
    };
    let nis = y.dot(&chol.solve(y));
    let mut report = UpdateReport {
        kind,
        t_s,
        dim: M,
        innovation: [0.0; 3],
        innovation_std: [0.0; 3],
        nis,
        test_ratio: nis / gate,
        accepted: false,
        reason: None,
    };
    for i in 0..M.min(3) {
        report.innovation[i] = y[i];
        report.innovation_std[i] = s[(i, i)].sqrt();
    }
    if !nis.is_finite() {
        report.reason = Some(RejectReason::Numerical);
        return Err(report);
    }
    if nis > gate {
        report.reason = Some(RejectReason::Gate);
        return Err(report);
    }
    // K = P Hᵀ S⁻¹ (solve instead of inverting S).
    let k: SMatrix<f64, N, M> = chol.solve(&pht.transpose()).transpose();
    let dx = k * y;
    // Joseph form (I − KH)·P·(I − KH)ᵀ + K·R·Kᵀ, evaluated as B = (I − KH)·P = P − K·(P Hᵀ)ᵀ and
    // B·(I − KH)ᵀ = B − (B Hᵀ)·Kᵀ: the same product, in O(N²M) instead of O(N³).
    let b = p - k * pht.transpose();
    let mut p_new = b - (b * h.transpose()) * k.transpose() + k * r * k.transpose();
    symmetrize(&mut p_new);
    let p_ok = p_new.iter().all(|v| v.is_finite()) && (0..N).all(|i| p_new[(i, i)] >= 0.0);
    if !p_ok || !dx.iter().all(|v| v.is_finite()) {
        report.reason = Some(RejectReason::Numerical);
        return Err(report);
    }
    Ok((dx, p_new, report))
}

#[inline]
pub fn symmetrize<const N: usize>(p: &mut SMatrix<f64, N, N>) {
    for i in 0..N {
        for j in (i + 1)..N {
            let m = 0.5 * (p[(i, j)] + p[(j, i)]);
            p[(i, j)] = m;
            p[(j, i)] = m;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::earth::Geodetic;
    use crate::nav::mech::EarthAt;
    use crate::nav::rotation::{quat_from_euler, rotvec_from_quat};
    use nalgebra::UnitQuaternion;

    /// A state away from any special case: moving, tilted, with sensor errors.
    fn state() -> (NavState, SensorErrors) {
        (
            NavState {
                t_s: 0.0,
                pos: Geodetic::from_deg(52.0, 13.0, 1500.0),
                v_n: Vector3::new(35.0, -20.0, 3.0),
                q_nb: quat_from_euler(0.3, -0.2, 2.0),
            },
            SensorErrors {
                bg_b: Vector3::new(1e-4, -2e-4, 5e-5),
                ba_b: Vector3::new(0.02, -0.01, 0.03),
                sg_b: Vector3::new(1e-3, -2e-3, 5e-4),
                sa_b: Vector3::new(-1e-3, 2e-3, 1e-3),
                gnss_dt_s: 0.03,
                dlever_b: Vector3::new(0.05, -0.02, 0.1),
            },
        )
    }

    fn filter<const N: usize>() -> Eskf<N> {
        let (nav, err) = state();
        let sigma = InitialSigma {
            pos_ned_m: Vector3::repeat(1.0),
            vel_ned_mps: Vector3::repeat(0.1),
            att_rad: Vector3::repeat(0.01),
            gyro_bias: Vector3::repeat(1e-4),
            accel_bias: Vector3::repeat(1e-2),
            gyro_scale: 1e-3,
            accel_scale: 1e-3,
        };
        Eskf::<N>::new(
            nav,
            err,
            &sigma,
            ProcessModel::from_spec(&ImuSpec::mems_mid_grade()),
            0.05,
        )
    }

    /// true ⊟ estimate for the NED-metre position, velocity, φ and sensor errors.
    fn boxminus<const N: usize>(
        t: &NavState,
        te: &SensorErrors,
        e: &NavState,
        ee: &SensorErrors,
    ) -> SVector<f64, N> {
        let mut d = SVector::<f64, N>::zeros();
        let ea = EarthAt::new(&e.pos);
        d[0] = (t.pos.lat_rad - e.pos.lat_rad) * ea.rm_h;
        d[1] = (t.pos.lon_rad - e.pos.lon_rad) * ea.rn_h * ea.cos_lat;
        d[2] = -(t.pos.alt_m - e.pos.alt_m);
        d.fixed_rows_mut::<3>(idx::VEL).copy_from(&(t.v_n - e.v_n));
        let phi = rotvec_from_quat(&(t.q_nb * e.q_nb.inverse()));
        d.fixed_rows_mut::<3>(idx::ATT).copy_from(&phi);
        d.fixed_rows_mut::<3>(idx::BG)
            .copy_from(&(te.bg_b - ee.bg_b));
        d.fixed_rows_mut::<3>(idx::BA)
            .copy_from(&(te.ba_b - ee.ba_b));
        if idx::has_scale(N) {
            d.fixed_rows_mut::<3>(idx::SG)
                .copy_from(&(te.sg_b - ee.sg_b));
            d.fixed_rows_mut::<3>(idx::SA)
                .copy_from(&(te.sa_b - ee.sa_b));
        }
        if idx::has_cal(N) {
            let c = idx::cal(N);
            d[c] = te.gnss_dt_s - ee.gnss_dt_s;
            if idx::has_lever(N) {
                d.fixed_rows_mut::<3>(c + 1)
                    .copy_from(&(te.dlever_b - ee.dlever_b));
            }
        }
        d
    }

    /// Finite-difference step per state of a filter of size `N`.
    fn fd_scales<const N: usize>(nav: &[f64; 15], scale: f64, cal: [f64; 2]) -> [f64; N] {
        let mut s = [0.0; N];
        s[..15].copy_from_slice(nav);
        if idx::has_scale(N) {
            s[15..21].fill(scale);
        }
        if idx::has_cal(N) {
            let c = idx::cal(N);
            s[c] = cal[0];
            if idx::has_lever(N) {
                s[c + 1..].fill(cal[1]);
            }
        }
        s
    }

    fn check_f<const N: usize>() {
        let f0 = filter::<N>();
        // True kinematics seen by the sensor, and the raw measurement it produces with the true errors.
        let omega_true = Vector3::new(0.05, -0.1, 0.3);
        let f_true = Vector3::new(1.5, -0.8, -9.6);
        // A short horizon: F changes as the body turns (0.3 rad/s here).
        let dt = 1e-4;
        let steps = 10;
        let scales = fd_scales::<N>(
            &[
                1000.0, 1000.0, 1000.0, 0.5, 0.5, 0.5, 2e-3, 2e-3, 2e-3, 1e-4, 1e-4, 1e-4, 0.05,
                0.05, 0.05,
            ],
            2e-3,
            [0.01, 0.1],
        );
        let mut fd = SMatrix::<f64, N, N>::zeros();
        for j in 0..N {
            let mut cols = [SVector::<f64, N>::zeros(); 2];
            for (k, sign) in [1.0, -1.0].iter().enumerate() {
                let mut dx = SVector::<f64, N>::zeros();
                dx[j] = sign * scales[j];
                let mut tru = f0.clone();
                tru.inject(&dx);
                // Raw sensor output from the true state's errors.
                let raw_w = omega_true.component_mul(&tru.err.sg_b.add_scalar(1.0)) + tru.err.bg_b;
                let raw_f = f_true.component_mul(&tru.err.sa_b.add_scalar(1.0)) + tru.err.ba_b;
                let raw = ImuIncrement {
                    t_s: 0.0,
                    dt_s: dt,
                    dtheta_b: raw_w * dt,
                    dvel_b: raw_f * dt,
                };
                let mut est = f0.clone();
                let d0 = boxminus::<N>(&tru.nav, &tru.err, &est.nav, &est.err);
                for _ in 0..steps {
                    // The truth integrates its true rates (its own errors removed); the estimate its own.
                    let inc_t = tru.err.correct(&raw);
                    tru.nav = mechanize(&tru.nav, &ImuIncrement::default(), &inc_t);
                    let inc_e = est.err.correct(&raw);
                    est.nav = mechanize(&est.nav, &ImuIncrement::default(), &inc_e);
                }
                let d1 = boxminus::<N>(&tru.nav, &tru.err, &est.nav, &est.err);
                cols[k] = (d1 - d0) / (dt * steps as f64);
            }
            let col = (cols[0] - cols[1]) / (2.0 * scales[j]);
            fd.set_column(j, &col);
        }
        let est = f0.err.correct(&ImuIncrement {
            t_s: 0.0,
            dt_s: 1.0,
            dtheta_b: omega_true.component_mul(&f0.err.sg_b.add_scalar(1.0)) + f0.err.bg_b,
            dvel_b: f_true.component_mul(&f0.err.sa_b.add_scalar(1.0)) + f0.err.ba_b,
        });
        let f = f0.error_dynamics(&est.dtheta_b, &est.dvel_b);
        // The finite difference sees (e^{FT} − I)/T over its horizon T, not F: compare with that.
        let t = dt * steps as f64;
        let ft = f * t;
        let f = (ft + ft * ft / 2.0 + ft * ft * ft / 6.0) / t;
        for i in 0..N {
            for j in 0..N {
                // 0.1 % of the entry, or an effect below 1e−7 of the row's scale per second for an
                // error of the column's scale (the dropped ∂R/∂lat terms are of that order).
                let tol =
                    1e-3 * (fd[(i, j)].abs().max(f[(i, j)].abs())) + 1e-7 * scales[i] / scales[j];
                assert!(
                    (fd[(i, j)] - f[(i, j)]).abs() <= tol,
                    "F[{i},{j}]: analytic {:e}, finite difference {:e}",
                    f[(i, j)],
                    fd[(i, j)]
                );
            }
        }
    }

    #[test]
    fn repeated_inflation_is_capped_and_keeps_the_covariance_positive_definite() {
        // A hundred fading steps of ×100 (what a run with a wrong time stamp asked for): P stops at
        // the ceilings instead of reaching 1e200 and overflowing the corrections.
        let mut f = filter::<15>();
        for _ in 0..100 {
            f.inflate_covariance(100.0);
        }
        f.flush_covariance();
        let s = f.std();
        assert!(
            s.pos_ned_m.iter().all(|v| (*v - 1e4).abs() < 1e-6),
            "{:?}",
            s.pos_ned_m
        );
        assert!(
            s.vel_ned_mps.iter().all(|v| (*v - 300.0).abs() < 1e-6),
            "{:?}",
            s.vel_ned_mps
        );
        assert!(s.euler_rad.iter().all(|v| v.is_finite()));
        assert!(f.p.cholesky().is_some(), "still positive definite");
    }

    #[test]
    fn error_dynamics_match_finite_differences_15() {
        check_f::<15>();
    }

    #[test]
    fn error_dynamics_match_finite_differences_21() {
        check_f::<21>();
    }

    #[test]
    fn error_dynamics_match_finite_differences_with_the_calibration_states() {
        check_f::<16>();
        check_f::<22>();
        check_f::<19>();
        check_f::<25>();
    }

    fn check_h<const N: usize>() {
        let f0 = filter::<N>();
        let lever = Vector3::new(0.8, -0.3, -1.2);
        let raw_w = Vector3::new(0.2, -0.4, 0.6);
        let origin = f0.nav.pos;
        let scales = fd_scales::<N>(
            &[
                1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 0.01, 0.01, 0.01,
            ],
            1e-3,
            [1e-3, 1e-2],
        );
        let mut f0 = f0;
        // A turning, accelerating body, so that every column of the time offset's Jacobian is seen.
        f0.acc_n = Vector3::new(1.5, -2.0, 0.3);
        // What a GNSS receiver reports for a state, by the measurement model written out here rather
        // than through the filter's own functions: the antenna (configured lever arm plus the state's
        // correction) in NED metres from a fixed origin, `gnss_dt_s` earlier; and its velocity.
        let meas = |e: &Eskf<N>| {
            let dt = if idx::has_cal(N) {
                e.err.gnss_dt_s
            } else {
                0.0
            };
            let dl = if idx::has_lever(N) {
                e.err.dlever_b
            } else {
                Vector3::zeros()
            };
            let l_b = lever + dl;
            let l_n = e.nav.q_nb * l_b;
            let p = e.nav.pos.ned_from(&origin) + l_n - e.nav.v_n * dt;
            let w = (raw_w - e.err.bg_b).component_div(&e.err.sg_b.add_scalar(1.0));
            let ea = EarthAt::new(&e.nav.pos);
            let w_in = ea.omega_ie_n + ea.omega_en_n(&e.nav.v_n);
            let v = e.nav.v_n + e.nav.q_nb * w.cross(&l_b) - w_in.cross(&l_n) - e.acc_n * dt;
            (p, v)
        };
        let w0 = (raw_w - f0.err.bg_b).component_div(&f0.err.sg_b.add_scalar(1.0));
        let hp = f0.position_jacobian(&lever);
        let hv = f0.velocity_jacobian(&lever, &w0);
        // The non-holonomic constraint's sideways and vertical body velocity at a point behind and
        // below the IMU.
        let axle = Vector3::new(-1.4, 0.2, 0.9);
        let nhc = |e: &Eskf<N>| {
            let w = (raw_w - e.err.bg_b).component_div(&e.err.sg_b.add_scalar(1.0));
            let v = e.nav.q_nb.inverse() * e.nav.v_n + w.cross(&axle);
            nalgebra::Vector2::new(v.y, v.z)
        };
        let (v_nhc, hn) = f0.nonholonomic_model(&axle, &w0);
        assert!((v_nhc - nhc(&f0)).norm() < 1e-12);
        for j in 0..N {
            let mut dx = SVector::<f64, N>::zeros();
            dx[j] = scales[j];
            let (mut a, mut b) = (f0.clone(), f0.clone());
            a.inject(&dx);
            b.inject(&(-dx));
            let (pa, va) = meas(&a);
            let (pb, vb) = meas(&b);
            let cp = (pa - pb) / (2.0 * scales[j]);
            let cv = (va - vb) / (2.0 * scales[j]);
            let cn = (nhc(&a) - nhc(&b)) / (2.0 * scales[j]);
            for i in 0..2 {
                assert!(
                    (cn[i] - hn[(i, j)]).abs() < 1e-4 * (1.0 + hn[(i, j)].abs()),
                    "Hnhc[{i},{j}] {} vs {}",
                    hn[(i, j)],
                    cn[i]
                );
            }
            for i in 0..3 {
                assert!(
                    (cp[i] - hp[(i, j)]).abs() < 1e-4 * (1.0 + hp[(i, j)].abs()),
                    "Hp[{i},{j}] {} vs {}",
                    hp[(i, j)],
                    cp[i]
                );
                assert!(
                    (cv[i] - hv[(i, j)]).abs() < 1e-4 * (1.0 + hv[(i, j)].abs()),
                    "Hv[{i},{j}] {} vs {}",
                    hv[(i, j)],
                    cv[i]
                );
            }
        }
        // And the innovation of a measurement at the predicted antenna is zero, the velocity's too.
        let (p0, v0) = meas(&f0);
        let ant = origin.offset_ned(&p0);
        assert!(f0.position_innovation(&ant, &lever).norm() < 1e-3);
        assert!((f0.antenna_velocity(&lever, &w0) - v0).norm() < 1e-9);
    }

    #[test]
    fn measurement_jacobians_match_finite_differences() {
        check_h::<15>();
        check_h::<21>();
        check_h::<16>();
        check_h::<22>();
        check_h::<19>();
        check_h::<25>();
    }

    #[test]
    fn retard_moves_the_state_back_along_its_own_motion() {
        let mut f = filter::<15>();
        f.acc_n = Vector3::new(1.0, -2.0, 0.5);
        f.prev = ImuIncrement {
            t_s: 0.0,
            dt_s: 0.01,
            dtheta_b: Vector3::new(0.0, 0.0, 0.3) * 0.01,
            dvel_b: Vector3::zeros(),
        };
        let before = f.nav;
        let omega = f.omega_ib_b();
        f.retard(0.1);
        let d = f.nav.pos.ned_from(&before.pos);
        assert!((d - before.v_n * -0.1).norm() < 1e-6, "{d}");
        assert!((f.nav.v_n - (before.v_n - f.acc_n * 0.1)).norm() < 1e-12);
        let back = before.q_nb * quat_from_rotvec(&(-omega * 0.1));
        assert!(f.nav.q_nb.angle_to(&back) < 1e-12);
        // And forward again: where it was, to second order (the velocity moved too: |a|·δ²).
        f.retard(-0.1);
        assert!(f.nav.pos.ned_from(&before.pos).norm() < 0.03);
        assert!(f.nav.q_nb.angle_to(&before.q_nb) < 1e-12);
    }

    #[test]
    fn updates_reject_non_finite_input_and_leave_the_state_untouched() {
        let mut f = filter::<15>();
        let before = (f.nav, f.p);
        let r = f.update_position(
            &Geodetic::new(f64::NAN, 0.2, 10.0),
            &Vector3::repeat(1.0),
            &Vector3::zeros(),
        );
        assert!(!r.accepted && r.reason == Some(RejectReason::NonFinite));
        let r = f.update_velocity(
            &Vector3::zeros(),
            &Vector3::new(0.1, 0.0, 0.1),
            &Vector3::zeros(),
        );
        assert!(!r.accepted && r.reason == Some(RejectReason::NonFinite));
        assert_eq!((f.nav, f.p), before);
        // A 50 m outlier against a 1 m σ is gated out.
        let mut p = f.nav.pos.offset_ned(&Vector3::new(50.0, 0.0, 0.0));
        p.alt_m = f.nav.pos.alt_m;
        let r = f.update_position(&p, &Vector3::repeat(1.0), &Vector3::zeros());
        assert!(!r.accepted && r.reason == Some(RejectReason::Gate), "{r:?}");
        assert!(r.test_ratio > 1.0);
        assert_eq!(f.nav, before.0);
        // A consistent one is accepted and shrinks the variance.
        let p = f.nav.pos.offset_ned(&Vector3::new(0.5, -0.3, 0.2));
        let r = f.update_position(&p, &Vector3::repeat(1.0), &Vector3::zeros());
        assert!(r.accepted && r.test_ratio < 1.0);
        assert!(f.p[(0, 0)] < before.1[(0, 0)]);
    }

    #[test]
    fn heading_reset_keeps_tilt_and_sets_variance() {
        let mut f = filter::<15>();
        let (r0, p0, _) = crate::nav::rotation::euler_from_quat(&f.nav.q_nb);
        f.reset_heading(-1.0, 0.01);
        let (r1, p1, y1) = crate::nav::rotation::euler_from_quat(&f.nav.q_nb);
        assert!((r0 - r1).abs() < 1e-12 && (p0 - p1).abs() < 1e-12 && (y1 + 1.0).abs() < 1e-12);
        assert!((f.p[(idx::ATT + 2, idx::ATT + 2)] - 0.01).abs() < 1e-15);
        assert_eq!(f.p[(idx::ATT + 2, idx::BG)], 0.0);
        let _ = UnitQuaternion::<f64>::identity();
    }
}
