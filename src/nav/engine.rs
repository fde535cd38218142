//! The navigation engine: three verbs, as in KF-GINS — [`Engine::push_imu`], [`Engine::push_gnss`] and the
//! solution that each IMU step returns. It owns initialization (static levelling, heading source), the
//! filter, the placement of every GNSS fix at its own time of validity (the IMU interval is split at the
//! fix time), gating statistics, resets, zero-velocity updates and the navigation mode.
//!
//! Pure: no clock, no I/O. Time is the IMU's time base in seconds; GNSS fixes must be on the same base.

use super::adapt::{
    AdaptConfig, Adapter, GnssKind, NoiseScales, Verdict, VibrationConfig, VibrationMeter,
};
use super::align::aligner::{
    AlignConfig, AlignContext, Aligner, Handover, Monitor, MonitorAction, MonitorStats,
};
use super::align::gsf::GsfYaw;
use super::earth::Geodetic;
use super::eskf::{
    Eskf, InitialSigma, MeasKind, ProcessModel, RejectReason, SensorErrors, StateStd, UpdateReport,
    idx,
};
use super::gnss::{GnssFix, check_position, check_sigma, check_velocity};
use super::imu_spec::ImuSpec;
use super::mech::{EarthAt, ImuIncrement, NavState};
use super::rotation::{euler_from_quat, quat_from_euler, quat_from_rotvec, wrap_pi};
use super::timing::{TimeEstimate, TimingConfig, TimingEstimator};
use nalgebra::{SMatrix, UnitQuaternion, Vector3};
use std::collections::VecDeque;

/// Navigation mode, as published.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Not yet navigating: levelling, or waiting for a heading.
    Align,
    /// Navigating with GNSS aiding.
    Nav,
    /// Navigating on the IMU alone for a short while (GNSS missing or rejected).
    Coast,
    /// The solution can no longer be trusted to its nominal accuracy.
    Degraded,
}

impl Mode {
    pub fn as_str(&self) -> &'static str {
        match self {
            Mode::Align => "align",
            Mode::Nav => "nav",
            Mode::Coast => "coast",
            Mode::Degraded => "degraded",
        }
    }
}

/// Where the initial heading comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum YawInit {
    /// Known heading [rad] with its 1-σ [rad].
    Given { yaw_rad: f64, sigma_rad: f64 },
    /// The GNSS course once the speed exceeds `min_speed_mps` (valid for vehicles without sideslip).
    GnssCourse { min_speed_mps: f64, sigma_rad: f64 },
    /// Unknown: align in motion (GSF bank, or the seed's sin/cos filter).
    Unknown(AlignConfig),
}

/// A complete initial state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GivenState {
    pub pos: Geodetic,
    pub v_n: Vector3<f64>,
    pub q_nb: UnitQuaternion<f64>,
    pub sigma: InitialSigma,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InitMethod {
    /// Start from a given state at the first IMU sample.
    Given(GivenState),
    /// Level from the averaged accelerometer while stationary, take the position from GNSS and the
    /// heading from `yaw`.
    Level(YawInit),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitConfig {
    pub method: InitMethod,
    /// Stationary time averaged for levelling [s].
    pub level_time_s: f64,
    /// Also take the gyro bias from the stationary average.
    pub level_gyro_bias: bool,
    /// Initial velocity σ when starting from GNSS [m/s].
    pub vel_sigma_mps: f64,
    /// Floor of the initial position σ when starting from GNSS [m].
    pub pos_sigma_min_m: f64,
    /// Tilt σ after levelling [rad] (at least what the accelerometer bias implies).
    pub tilt_sigma_rad: f64,
    /// No stationary period for this long while levelling → start in motion: the tilt from the mean
    /// specific force since the start, with σ `motion_tilt_sigma_rad`, corrected by the GNSS-aided
    /// alignment [s].
    pub motion_start_after_s: f64,
    pub motion_tilt_sigma_rad: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssUse {
    /// Antenna position in the body frame, from the IMU [m].
    pub lever_arm_b: Vector3<f64>,
    pub use_position: bool,
    pub use_velocity: bool,
    /// σ used when a fix carries none [m], [m/s].
    pub default_std_pos_ned_m: Vector3<f64>,
    pub default_std_v_n_mps: Vector3<f64>,
    /// Receivers are often optimistic: their σ is scaled, then floored.
    pub std_scale: f64,
    pub min_std_pos_m: f64,
    pub min_std_vel_mps: f64,
    /// Fixes later than this behind the filter time are stale [s].
    pub max_lag_s: f64,
    /// Time of validity of the velocity relative to the fix's stamp [s]: receivers that derive velocity
    /// over the last epoch interval report it half an interval late (−0.125 s at 4 Hz).
    pub velocity_time_offset_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZuptConfig {
    pub enabled: bool,
    /// Detector window [s].
    pub window_s: f64,
    /// Max σ of the specific-force magnitude over the window [m/s²].
    pub max_accel_std_mps2: f64,
    /// Max mean angular rate magnitude (bias-corrected) [rad/s].
    pub max_gyro_radps: f64,
    /// Measurement σ [m/s].
    pub std_mps: f64,
    /// Update period [s].
    pub period_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EngineConfig {
    pub imu: ImuSpec,
    /// 21 states (gyro and accelerometer scale factors) instead of 15.
    pub scale_factor_states: bool,
    /// Covariance propagation period [s].
    pub cov_interval_s: f64,
    /// χ² gate probability.
    pub gate_prob: f64,
    pub gnss: GnssUse,
    pub init: InitConfig,
    pub zupt: ZuptConfig,
    /// No accepted GNSS update for this long → `Coast` [s].
    pub coast_after_s: f64,
    /// … and for this long, or a horizontal σ above `degraded_std_m` → `Degraded`.
    pub degraded_after_s: f64,
    pub degraded_std_m: f64,
    /// Position fixes rejected continuously for this long → reset position/velocity to GNSS [s].
    pub reset_after_s: f64,
    /// IMU gaps up to this are coasted over with the next sample's mean rates [s]; longer ones are
    /// coasted too, with the covariance inflated for the unknown motion and the mode `degraded` until
    /// GNSS is accepted again …
    pub max_imu_gap_s: f64,
    /// … and gaps longer than this (or the IMU's time jumping back by more than `max_imu_gap_s`: a
    /// reboot) re-initialize the engine: it levels (or starts in motion) and aligns again [s].
    pub reinit_after_gap_s: f64,
    /// GNSS fixes stamped more than this ahead of the IMU are refused as future (a bad receiver time)
    /// and do not move the out-of-order check [s].
    pub max_gnss_lead_s: f64,
    /// The process-noise floor measured from the IMU stream.
    pub vibration: VibrationConfig,
    /// Innovation-based noise adaptation and divergence handling.
    pub adapt: AdaptConfig,
    /// Online estimation of the IMU latency and the GNSS velocity's time of validity.
    pub timing: TimingConfig,
}

impl EngineConfig {
    /// Defaults for a given IMU; level start, known heading.
    pub fn new(imu: ImuSpec, yaw: YawInit) -> Self {
        EngineConfig {
            imu,
            scale_factor_states: false,
            cov_interval_s: 0.05,
            gate_prob: 0.9999,
            gnss: GnssUse {
                lever_arm_b: Vector3::zeros(),
                use_position: true,
                use_velocity: true,
                default_std_pos_ned_m: Vector3::new(2.0, 2.0, 4.0),
                default_std_v_n_mps: Vector3::new(0.2, 0.2, 0.3),
                std_scale: 1.0,
                min_std_pos_m: 0.01,
                // Receivers' speed accuracy (a few cm/s) leaves out what the antenna's own motion
                // (sway, vibration) adds: 5 cm/s keeps a slow vehicle's heading honest.
                min_std_vel_mps: 0.05,
                max_lag_s: 0.05,
                velocity_time_offset_s: 0.0,
            },
            init: InitConfig {
                method: InitMethod::Level(yaw),
                level_time_s: 2.0,
                level_gyro_bias: true,
                vel_sigma_mps: 0.2,
                pos_sigma_min_m: 0.1,
                tilt_sigma_rad: 0.5f64.to_radians(),
                motion_start_after_s: 20.0,
                motion_tilt_sigma_rad: 10f64.to_radians(),
            },
            zupt: ZuptConfig {
                enabled: false,
                window_s: 0.5,
                max_accel_std_mps2: 0.05,
                max_gyro_radps: 0.5f64.to_radians(),
                std_mps: 0.02,
                period_s: 0.1,
            },
            coast_after_s: 1.0,
            degraded_after_s: 30.0,
            degraded_std_m: 50.0,
            reset_after_s: 5.0,
            max_imu_gap_s: 1.0,
            reinit_after_gap_s: 10.0,
            max_gnss_lead_s: 2.0,
            vibration: VibrationConfig::default(),
            adapt: AdaptConfig::default(),
            timing: TimingConfig::default(),
        }
    }
}

/// The solution at one IMU time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solution {
    pub t_s: f64,
    pub mode: Mode,
    pub pos: Geodetic,
    pub v_n: Vector3<f64>,
    pub q_nb: UnitQuaternion<f64>,
    /// Body angular rate w.r.t. inertial space, corrected [rad/s].
    pub omega_ib_b: Vector3<f64>,
    pub std_pos_ned_m: Vector3<f64>,
    pub std_v_n_mps: Vector3<f64>,
    /// 1-σ roll, pitch, yaw [rad].
    pub std_euler_rad: Vector3<f64>,
    pub sensor: SensorErrors,
    /// The GSF bank's composite yaw and variance, while it runs (aligning or monitoring).
    pub gsf: Option<GsfYaw>,
}

impl Solution {
    /// (roll, pitch, yaw) [rad], yaw in (−π, π].
    pub fn euler(&self) -> (f64, f64, f64) {
        euler_from_quat(&self.q_nb)
    }
}

/// Counters of everything the engine accepted, rejected or did.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct EngineStats {
    pub imu_samples: u64,
    pub imu_rejected: u64,
    pub imu_gaps: u64,
    pub gnss_fixes: u64,
    pub gnss_invalid: u64,
    pub gnss_stale: u64,
    pub pos_accepted: u64,
    pub pos_rejected: u64,
    pub vel_accepted: u64,
    pub vel_rejected: u64,
    pub zupt_accepted: u64,
    pub zupt_rejected: u64,
    pub resets: u64,
    /// IMU gaps longer than `max_imu_gap_s` (coasted with inflated covariance, or re-initialized).
    pub imu_long_gaps: u64,
    /// Re-initializations (long gap, IMU time restarted).
    pub reinits: u64,
    /// GNSS fixes refused because they were stamped too far ahead of the IMU.
    pub gnss_future: u64,
    /// Rejected fixes followed by an accepted one (outliers).
    pub outliers: u64,
    /// Runs of agreeing rejected fixes that inflated the covariance (divergence).
    pub divergences: u64,
    /// Starts without a stationary period.
    pub motion_starts: u64,
    /// Updates before which the covariance was faded (the filter was overconfident), and the largest
    /// fading factor.
    pub fadings: u64,
    pub max_fading: f64,
    /// The largest GNSS noise scales the adaptation reached.
    pub max_gnss_pos_scale: f64,
    pub max_gnss_vel_scale: f64,
}

impl EngineStats {
    pub fn updates_accepted(&self) -> u64 {
        self.pos_accepted + self.vel_accepted
    }
    pub fn updates_rejected(&self) -> u64 {
        self.pos_rejected + self.vel_rejected
    }
}

/// The filter with either 15 or 21 states.
#[derive(Debug, Clone)]
pub enum Filter {
    S15(Box<Eskf<{ idx::N15 }>>),
    S21(Box<Eskf<{ idx::N21 }>>),
}

/// Calls the same method on whichever filter size is in use.
macro_rules! with_filter {
    ($f:expr, $k:ident => $body:expr) => {
        match $f {
            Filter::S15($k) => $body,
            Filter::S21($k) => $body,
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
    pub fn set_gate_probability(&mut self, p: f64) {
        with_filter!(self, f => f.set_gate_probability(p))
    }
    pub fn gate_threshold(&self, dof: usize) -> f64 {
        with_filter!(self, f => f.gate().threshold(dof))
    }
    pub fn set_model(&mut self, m: ProcessModel) {
        with_filter!(self, f => f.model = m)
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
    /// Variance of the heading error (the down component of φ) [rad²].
    pub fn heading_variance(&self) -> f64 {
        with_filter!(self, f => f.p[(idx::ATT + 2, idx::ATT + 2)])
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

/// Stationarity detector over a sliding window of IMU samples.
#[derive(Debug, Clone)]
struct StillDetector {
    window_s: f64,
    samples: VecDeque<(f64, f64, Vector3<f64>)>, // (dt, |f|, ω)
    sum_dt: f64,
    sum_f: f64,
    sum_f2: f64,
    sum_w: Vector3<f64>,
}

impl StillDetector {
    fn new(window_s: f64) -> Self {
        StillDetector {
            window_s,
            samples: VecDeque::new(),
            sum_dt: 0.0,
            sum_f: 0.0,
            sum_f2: 0.0,
            sum_w: Vector3::zeros(),
        }
    }
    fn push(&mut self, inc: &ImuIncrement) {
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
    fn full(&self) -> bool {
        self.sum_dt >= 0.95 * self.window_s
    }
    /// (σ of |f|, mean ω)
    fn stats(&self) -> (f64, Vector3<f64>) {
        let n = self.samples.len().max(1) as f64;
        let mean = self.sum_f / n;
        let var = (self.sum_f2 / n - mean * mean).max(0.0);
        (var.sqrt(), self.sum_w / n)
    }
}

/// Accumulates the stationary specific force and rate for levelling.
#[derive(Debug, Clone, Default)]
struct Leveller {
    sum_dv: Vector3<f64>,
    sum_dtheta: Vector3<f64>,
    sum_t: f64,
}

impl Leveller {
    fn push(&mut self, inc: &ImuIncrement) {
        self.sum_dv += inc.dvel_b;
        self.sum_dtheta += inc.dtheta_b;
        self.sum_t += inc.dt_s;
    }
    /// Roll and pitch from the mean specific force (a level IMU reads (0, 0, −g)).
    fn roll_pitch(&self) -> (f64, f64) {
        let f = self.sum_dv / self.sum_t;
        let roll = (-f.y).atan2(-f.z);
        let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
        (roll, pitch)
    }
}

#[derive(Debug, Clone)]
enum Phase {
    /// Averaging the accelerometer while stationary.
    Levelling(Leveller),
    /// Levelled; the attitude is carried by the gyros while waiting for a heading.
    Heading {
        q_nb: UnitQuaternion<f64>,
        bg_b: Vector3<f64>,
    },
    /// Levelled, heading unknown: aligning in motion.
    Aligning(Box<Aligner>),
    Running(Filter),
}

/// The navigation engine.
#[derive(Debug, Clone)]
pub struct Engine {
    cfg: EngineConfig,
    phase: Phase,
    /// Time of the last accepted IMU sample.
    t_s: Option<f64>,
    pending: VecDeque<GnssFix>,
    last_fix: Option<GnssFix>,
    /// The latest GNSS velocity (time, NED), for an initial heading from the course.
    last_vel: Option<(f64, Vector3<f64>, Vector3<f64>)>,
    last_gnss_t: Option<f64>,
    last_pos_accept_s: Option<f64>,
    first_pos_reject_s: Option<f64>,
    still: StillDetector,
    last_zupt_s: f64,
    stats: EngineStats,
    reports: VecDeque<UpdateReport>,
    /// Whether the mean rates of the last sample are known (for coasting over gaps).
    last_raw: Option<ImuIncrement>,
    /// After a GSF hand-over: the bank, watching the main filter's heading.
    monitor: Option<Monitor>,
    vib: VibrationMeter,
    adapter: Adapter,
    /// The spec's process model (before the vibration floor and the adaptive scale).
    base_model: ProcessModel,
    /// Since a long IMU gap: `degraded` until a GNSS position is accepted again.
    degraded_until_fix: bool,
    /// Time of the first sample since (re)initialization, for the start in motion.
    init_t0: Option<f64>,
    /// The levelling was forced in motion: wide tilt σ.
    motion_start: bool,
    /// The gyro bias σ per axis after levelling (the axes whose stationary mean beat the spec) [rad/s].
    levelled_bias_sigma: Option<Vector3<f64>>,
    /// The mean specific force since (re)initialization, for a start in motion.
    motion_lev: Leveller,
    /// The vibration floor or the adaptive scales changed: the filter's model is refreshed.
    model_dirty: bool,
    timing: TimingEstimator,
    /// The IMU latency applied: GNSS fixes move this much later onto the IMU's time line, and the
    /// solution's time of validity this much earlier [s]. Follows the estimate at a bounded rate.
    latency_s: f64,
}

const PENDING_MAX: usize = 64;
/// Update reports kept for [`Engine::take_reports`].
pub const REPORTS_MAX: usize = 256;
/// Two times closer than this are the same instant [s].
const T_EPS: f64 = 1e-9;

impl Engine {
    pub fn new(cfg: EngineConfig) -> Self {
        let mut e = Engine {
            cfg,
            phase: Phase::Levelling(Leveller::default()),
            t_s: None,
            pending: VecDeque::new(),
            last_fix: None,
            last_vel: None,
            last_gnss_t: None,
            last_pos_accept_s: None,
            first_pos_reject_s: None,
            still: StillDetector::new(cfg.zupt.window_s.max(0.1)),
            last_zupt_s: f64::NEG_INFINITY,
            stats: EngineStats::default(),
            reports: VecDeque::new(),
            last_raw: None,
            monitor: None,
            vib: VibrationMeter::new(cfg.vibration),
            adapter: Adapter::new(cfg.adapt),
            base_model: ProcessModel::from_spec(&cfg.imu),
            degraded_until_fix: false,
            init_t0: None,
            motion_start: false,
            levelled_bias_sigma: None,
            motion_lev: Leveller::default(),
            model_dirty: true,
            timing: TimingEstimator::new(cfg.timing),
            latency_s: 0.0,
        };
        if let InitMethod::Given(g) = cfg.init.method {
            let filter = e.make_filter(
                NavState {
                    t_s: 0.0,
                    pos: g.pos,
                    v_n: g.v_n,
                    q_nb: g.q_nb,
                },
                SensorErrors::default(),
                &g.sigma,
            );
            e.phase = Phase::Running(filter);
        }
        e
    }

    pub fn config(&self) -> &EngineConfig {
        &self.cfg
    }
    pub fn stats(&self) -> &EngineStats {
        &self.stats
    }
    /// Reports of the updates done since the last call (drained; the most recent
    /// [`REPORTS_MAX`] are kept when nobody drains them).
    pub fn take_reports(&mut self) -> Vec<UpdateReport> {
        std::mem::take(&mut self.reports).into()
    }

    /// Moves the pending reports into `out` (no allocation when `out` has capacity).
    pub fn drain_reports_into(&mut self, out: &mut Vec<UpdateReport>) {
        out.extend(self.reports.drain(..));
    }

    fn report(&mut self, r: UpdateReport) {
        if self.reports.len() >= REPORTS_MAX {
            self.reports.pop_front();
        }
        self.reports.push_back(r);
    }
    pub fn filter(&self) -> Option<&Filter> {
        match &self.phase {
            Phase::Running(f) => Some(f),
            _ => None,
        }
    }
    pub fn time_s(&self) -> Option<f64> {
        self.t_s
    }

    fn make_filter(&self, nav: NavState, err: SensorErrors, sigma: &InitialSigma) -> Filter {
        let model = self.process_model();
        let mut f = self.make_filter_sized(nav, err, sigma, model);
        f.set_gate_probability(self.cfg.gate_prob);
        f
    }

    fn make_filter_sized(
        &self,
        nav: NavState,
        err: SensorErrors,
        sigma: &InitialSigma,
        model: ProcessModel,
    ) -> Filter {
        if self.cfg.scale_factor_states {
            Filter::S21(Box::new(Eskf::new(
                nav,
                err,
                sigma,
                model,
                self.cfg.cov_interval_s,
            )))
        } else {
            Filter::S15(Box::new(Eskf::new(
                nav,
                err,
                sigma,
                model,
                self.cfg.cov_interval_s,
            )))
        }
    }

    /// Queues a GNSS fix; it is applied when the IMU reaches its time of validity.
    pub fn push_gnss(&mut self, raw_fix: &GnssFix) {
        self.stats.gnss_fixes += 1;
        if !raw_fix.t_s.is_finite() {
            self.stats.gnss_invalid += 1;
            return;
        }
        let future = self
            .t_s
            .is_some_and(|t| raw_fix.t_s + self.latency_s > t + self.cfg.max_gnss_lead_s);
        if !future && check_position_opt(raw_fix) && check_velocity_opt(raw_fix) {
            self.timing.push_gnss(
                raw_fix.t_s,
                raw_fix.pos.map(|p| (p.lat_rad, p.lon_rad, p.alt_m)),
                raw_fix.v_n.as_ref(),
                self.cfg.gnss.velocity_time_offset_s,
            );
        }
        // Onto the IMU's time line.
        let fix = &GnssFix {
            t_s: raw_fix.t_s + self.latency_s,
            ..*raw_fix
        };
        // A fix stamped far ahead of the IMU is a bad receiver time: refusing it keeps it from
        // making every later (good) fix look out of order.
        if let Some(t) = self.t_s {
            if fix.t_s > t + self.cfg.max_gnss_lead_s {
                self.stats.gnss_future += 1;
                self.report(UpdateReport::rejected(
                    MeasKind::GnssPosition,
                    fix.t_s,
                    3,
                    RejectReason::Future,
                ));
                return;
            }
        }
        // Duplicated or out-of-order epochs never reach the filter. (A last time that is itself far
        // ahead of the IMU came before the IMU started and cannot be trusted to order anything.)
        let last_ok = match (self.last_gnss_t, self.t_s) {
            (Some(last), Some(t)) if last > t + self.cfg.max_gnss_lead_s => None,
            (last, _) => last,
        };
        if let Some(last) = last_ok {
            if fix.t_s <= last + T_EPS {
                self.stats.gnss_stale += 1;
                self.report(UpdateReport::rejected(
                    MeasKind::GnssPosition,
                    fix.t_s,
                    3,
                    RejectReason::Stale,
                ));
                return;
            }
        }
        if let Some(t) = self.t_s {
            if fix.t_s < t - self.cfg.gnss.max_lag_s {
                self.stats.gnss_stale += 1;
                self.report(UpdateReport::rejected(
                    MeasKind::GnssPosition,
                    fix.t_s,
                    3,
                    RejectReason::Stale,
                ));
                return;
            }
        }
        // Nothing invalid reaches the time line (it would split an IMU interval for nothing).
        let Some(fix) = self.sanitize(fix) else {
            return;
        };
        self.last_gnss_t = Some(fix.t_s);
        // Position and velocity each go to the time line at their own time of validity.
        let off = self.velocity_time_offset_s();
        if off != 0.0 && fix.v_n.is_some() {
            let vel = GnssFix {
                t_s: fix.t_s + off,
                pos: None,
                std_pos_ned_m: None,
                ..fix
            };
            if fix.pos.is_some() {
                self.enqueue(GnssFix {
                    v_n: None,
                    std_v_n_mps: None,
                    ..fix
                });
            }
            self.enqueue(vel);
        } else {
            self.enqueue(fix);
        }
    }

    /// Puts a (part of a) fix on the time line: applied now when the filter is already at or past it
    /// (within the allowed lag), queued in time order otherwise.
    fn enqueue(&mut self, fix: GnssFix) {
        if let Some(t) = self.t_s {
            if fix.t_s <= t + T_EPS {
                if fix.t_s < t - self.cfg.gnss.max_lag_s {
                    self.stats.gnss_stale += 1;
                    self.report(UpdateReport::rejected(
                        if fix.pos.is_some() {
                            MeasKind::GnssPosition
                        } else {
                            MeasKind::GnssVelocity
                        },
                        fix.t_s,
                        3,
                        RejectReason::Stale,
                    ));
                } else {
                    self.handle_gnss(&fix);
                }
                return;
            }
        }
        if self.pending.len() >= PENDING_MAX {
            self.pending.pop_front();
            self.stats.gnss_stale += 1;
        }
        let at = self.pending.partition_point(|f| f.t_s <= fix.t_s);
        self.pending.insert(at, fix);
    }

    /// Advances over one IMU increment; returns the solution at its end time once navigating.
    pub fn push_imu(&mut self, raw: &ImuIncrement) -> Option<Solution> {
        if !raw.is_finite() || raw.dt_s <= 0.0 {
            self.stats.imu_rejected += 1;
            return None;
        }
        let mut inc = *raw;
        let mut long_gap = None;
        if let Some(t) = self.t_s {
            let gap = inc.t_s - t;
            let running = matches!(self.phase, Phase::Running(_));
            if gap < -self.cfg.max_imu_gap_s {
                // The IMU's time went back: it restarted (reboot, counter reset). A new time line.
                self.reinitialize();
            } else if gap <= T_EPS {
                // Duplicate or out of order.
                self.stats.imu_rejected += 1;
                return None;
            } else if gap > self.cfg.reinit_after_gap_s
                || (gap > self.cfg.max_imu_gap_s && !running)
            {
                // Too long to coast over (or nothing to coast yet): start again from this sample.
                self.stats.imu_gaps += 1;
                self.stats.imu_long_gaps += 1;
                self.reinitialize();
            } else {
                if gap > self.cfg.max_imu_gap_s {
                    self.stats.imu_long_gaps += 1;
                    long_gap = Some(gap);
                }
                self.coast_scale(&mut inc, gap);
            }
        }
        // Magnitudes no IMU on an aircraft can produce (100 g, 50 rad/s) are corrupt samples.
        if inc.dvel_b.norm() > 1000.0 * inc.dt_s || inc.dtheta_b.norm() > 50.0 * inc.dt_s {
            self.stats.imu_rejected += 1;
            return None;
        }
        if let Some(gap) = long_gap {
            self.after_long_gap(gap);
        }
        self.timing
            .push_imu(raw.t_s, inc.dt_s, &raw.omega_b(), &raw.f_b());
        if let Some(e) = self.timing.imu_latency() {
            // At most a fifth of the sample interval per sample: the solution's times stay increasing.
            let step = (e.value_s - self.latency_s).clamp(-0.2 * inc.dt_s, 0.2 * inc.dt_s);
            self.latency_s += step;
        }
        self.stats.imu_samples += 1;
        if self.vib.push(inc.dt_s, &raw.omega_b(), &raw.f_b()) {
            self.model_dirty = true;
        }
        self.still.push(&inc);
        self.push_imu_timeline(inc, raw)
    }

    /// Stretches an increment that does not start where the last one ended over the gap (coasting on
    /// its own mean rates).
    fn coast_scale(&mut self, inc: &mut ImuIncrement, gap: f64) {
        if (gap - inc.dt_s).abs() > 1e-6 {
            // The increment does not start where the last one ended: a gap in the log. Coast over
            // it with the increment's own mean rates.
            if gap > inc.dt_s {
                self.stats.imu_gaps += 1;
            }
            let s = gap / inc.dt_s;
            inc.dtheta_b *= s;
            inc.dvel_b *= s;
            inc.dt_s = gap;
        }
    }

    /// After coasting over a gap longer than `max_imu_gap_s`: the motion during it is unknown, so the
    /// covariance grows by what a manoeuvring aircraft can do in that time (2 m/s², 5 °/s), and the
    /// solution is `degraded` until GNSS is accepted again.
    fn after_long_gap(&mut self, gap: f64) {
        const ACCEL_MPS2: f64 = 2.0;
        const RATE_RADPS: f64 = 5.0 * std::f64::consts::PI / 180.0;
        if let Phase::Running(f) = &mut self.phase {
            f.add_block_variance(idx::POS, (0.5 * ACCEL_MPS2 * gap * gap).powi(2));
            f.add_block_variance(idx::VEL, (ACCEL_MPS2 * gap).powi(2));
            f.add_block_variance(idx::ATT, (RATE_RADPS * gap).powi(2));
            self.degraded_until_fix = true;
        }
        self.vib.restart_differences();
    }

    /// Forgets everything learned on the old time line; keeps the configuration, the counters and the
    /// last GNSS position (for levelling).
    fn reinitialize(&mut self) {
        self.stats.reinits += 1;
        self.phase = Phase::Levelling(Leveller::default());
        self.t_s = None;
        self.pending.clear();
        self.last_gnss_t = None;
        self.last_vel = None;
        self.last_pos_accept_s = None;
        self.first_pos_reject_s = None;
        self.still = StillDetector::new(self.cfg.zupt.window_s.max(0.1));
        self.last_zupt_s = f64::NEG_INFINITY;
        self.last_raw = None;
        self.monitor = None;
        self.vib.restart_differences();
        self.adapter = Adapter::new(self.cfg.adapt);
        self.model_dirty = true;
        self.degraded_until_fix = false;
        self.init_t0 = None;
        self.motion_lev = Leveller::default();
        self.motion_start = false;
        // The IMU's old time line is gone; the latency found on it is kept until a new estimate.
        self.timing = TimingEstimator::new(self.cfg.timing);
    }

    fn push_imu_timeline(&mut self, mut inc: ImuIncrement, raw: &ImuIncrement) -> Option<Solution> {
        while let Some(front) = self.pending.front() {
            if front.t_s > inc.t_s + T_EPS {
                break;
            }
            let fix = self.pending.pop_front().expect("non-empty");
            let t0 = inc.t_s - inc.dt_s;
            if fix.t_s > t0 + T_EPS && fix.t_s < inc.t_s - T_EPS {
                let (a, b) = inc.split_at(fix.t_s);
                self.advance(&a);
                inc = b;
            } else if fix.t_s >= inc.t_s - T_EPS {
                self.advance(&inc);
                inc.dt_s = 0.0;
            }
            self.handle_gnss(&fix);
        }
        if inc.dt_s > T_EPS {
            self.advance(&inc);
        }
        self.t_s = Some(raw.t_s);
        self.last_raw = Some(*raw);
        self.maybe_zupt(raw.t_s);
        self.solution()
    }

    fn advance(&mut self, inc: &ImuIncrement) {
        match &mut self.phase {
            Phase::Levelling(lev) => {
                let t0 = *self.init_t0.get_or_insert(inc.t_s - inc.dt_s);
                self.motion_lev.push(inc);
                let (fstd, w) = self.still.stats();
                let moving = self.still.full()
                    && (fstd > 4.0 * self.cfg.zupt.max_accel_std_mps2
                        || w.norm() > 4.0 * self.cfg.zupt.max_gyro_radps);
                if moving {
                    // Levelling needs stillness: start again.
                    *lev = Leveller::default();
                } else {
                    lev.push(inc);
                }
                // No stillness for long: the aircraft is flying (or the rotors turn). The mean specific
                // force since the start is the tilt's best guess (accelerations average out); the
                // GNSS-aided alignment corrects it from a wide σ.
                let in_motion = lev.sum_t < self.cfg.init.level_time_s
                    && inc.t_s - t0 >= self.cfg.init.motion_start_after_s;
                if lev.sum_t >= self.cfg.init.level_time_s || in_motion {
                    if in_motion {
                        *lev = std::mem::take(&mut self.motion_lev);
                        self.motion_start = true;
                        self.stats.motion_starts += 1;
                    }
                    let (roll, pitch) = lev.roll_pitch();
                    let mean_w = lev.sum_dtheta / lev.sum_t;
                    let lev_t = lev.sum_t;
                    let mut bg = Vector3::zeros();
                    let q = quat_from_euler(roll, pitch, 0.0);
                    // The stationary mean rate is bias + Earth rate + white noise averaged over the
                    // levelling time. Without a heading only the Earth rate's vertical part is known,
                    // so the estimate is off by up to Ω·cos(lat) (11.5 °/h at 40°); with a given
                    // heading it is exact.
                    self.levelled_bias_sigma = None;
                    if self.cfg.init.level_gyro_bias && !in_motion {
                        let spec_sigma = self.cfg.imu.gyro_bias.initial_variance().sqrt();
                        let q_gyro = self.process_model().q_gyro;
                        let given_yaw = match self.level_yaw() {
                            YawInit::Given { yaw_rad, .. } => Some(yaw_rad),
                            _ => None,
                        };
                        let lat = self.last_fix.and_then(|f| f.pos).map(|p| p.lat_rad);
                        let omega = crate::nav::earth::OMEGA_IE;
                        let (w_ie_b, earth_err) = match (given_yaw, lat) {
                            (Some(yaw), Some(lat)) => {
                                let w_ie_n = omega * Vector3::new(lat.cos(), 0.0, -lat.sin());
                                (quat_from_euler(roll, pitch, yaw).inverse() * w_ie_n, 0.0)
                            }
                            (None, Some(lat)) => (
                                q.inverse() * Vector3::new(0.0, 0.0, -omega * lat.sin()),
                                omega * lat.cos(),
                            ),
                            (_, None) => (Vector3::zeros(), omega),
                        };
                        // Per axis, the stationary mean is a measurement of the bias, with a σ from
                        // the white noise in force (vibration included) over the levelling time and
                        // the unknown part of the Earth rate. It replaces the spec's turn-on prior
                        // (zero): MEMS turn-on biases are what datasheets understate most. Its σ is
                        // the larger of its own and the prior's — unless the mean is more than 3σ
                        // from the prior, which says the spec is wrong (a MEMS configured as tactical
                        // grade) and leaves the measurement's σ alone.
                        let mut sigma = Vector3::repeat(spec_sigma);
                        for i in 0..3 {
                            let m2 = q_gyro[i] / lev_t + earth_err * earth_err;
                            let p2 = spec_sigma * spec_sigma;
                            let z = mean_w[i] - w_ie_b[i];
                            bg[i] = z;
                            sigma[i] = if z * z > 9.0 * (p2 + m2) {
                                m2.sqrt()
                            } else {
                                m2.max(p2).sqrt()
                            };
                        }
                        self.levelled_bias_sigma = Some(sigma);
                    }
                    self.phase = match self.level_yaw() {
                        YawInit::Unknown(acfg) => {
                            let lat = self
                                .last_fix
                                .and_then(|f| f.pos)
                                .map(|p| p.lat_rad)
                                .unwrap_or(0.0);
                            Phase::Aligning(Box::new(Aligner::new(
                                acfg,
                                self.align_context(),
                                &q,
                                &bg,
                                lat,
                                inc.t_s,
                            )))
                        }
                        _ => Phase::Heading { q_nb: q, bg_b: bg },
                    };
                }
            }
            Phase::Heading { q_nb, bg_b, .. } => {
                let (fstd, w) = self.still.stats();
                let still = self.still.full()
                    && fstd < self.cfg.zupt.max_accel_std_mps2
                    && w.norm() < self.cfg.zupt.max_gyro_radps;
                let dth = inc.dtheta_b - *bg_b * inc.dt_s;
                *q_nb *= quat_from_rotvec(&dth);
                if still {
                    // While still, keep the tilt pinned to the accelerometer (gently, 1 s constant).
                    let f = inc.f_b();
                    let roll = (-f.y).atan2(-f.z);
                    let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
                    let (r0, p0, y0) = euler_from_quat(q_nb);
                    let k = (inc.dt_s / 1.0).min(1.0);
                    *q_nb = quat_from_euler(r0 + k * wrap_pi(roll - r0), p0 + k * (pitch - p0), y0);
                }
            }
            Phase::Aligning(a) => a.predict(inc),
            Phase::Running(f) => {
                if self.model_dirty {
                    f.set_model(effective_model(&self.base_model, &self.vib));
                    self.model_dirty = false;
                }
                f.predict(inc);
                if let Some(m) = self.monitor.as_mut() {
                    m.predict(inc, &f.sensor().bg_b);
                }
            }
        }
    }

    /// The heading source after levelling (a restart of an engine given its state aligns in motion).
    fn level_yaw(&self) -> YawInit {
        match self.cfg.init.method {
            // After a re-initialization a given heading is stale: align again.
            InitMethod::Level(YawInit::Given { .. }) if self.stats.reinits > 0 => {
                YawInit::Unknown(AlignConfig::default())
            }
            InitMethod::Level(y) => y,
            InitMethod::Given(_) => YawInit::Unknown(AlignConfig::default()),
        }
    }

    /// Tilt σ at the start of navigation.
    fn start_tilt_sigma(&self) -> f64 {
        let t = self
            .cfg
            .imu
            .initial_attitude_sigma
            .unwrap_or(self.cfg.init.tilt_sigma_rad)
            .max(self.cfg.init.tilt_sigma_rad)
            // Levelling reads a horizontal accelerometer bias as tilt.
            .max(self.cfg.imu.accel_bias.initial_variance().sqrt() / super::imu_spec::G0);
        if self.motion_start {
            t.max(self.cfg.init.motion_tilt_sigma_rad)
        } else {
            t
        }
    }

    /// The process model in force: the spec's, floored by the measured vibration.
    pub fn process_model(&self) -> ProcessModel {
        effective_model(&self.base_model, &self.vib)
    }

    /// The velocity's time of validity in use: the estimate once determined, else the configured one.
    pub fn velocity_time_offset_s(&self) -> f64 {
        self.timing
            .velocity_offset()
            .map(|e| e.value_s)
            .unwrap_or(self.cfg.gnss.velocity_time_offset_s)
    }

    /// The IMU latency applied (and the estimate behind it).
    pub fn imu_latency(&self) -> (f64, Option<TimeEstimate>) {
        (self.latency_s, self.timing.imu_latency())
    }

    /// The velocity time-of-validity estimate, once determined.
    pub fn velocity_offset_estimate(&self) -> Option<TimeEstimate> {
        self.timing.velocity_offset()
    }

    /// The adaptive noise scales in force.
    pub fn noise_scales(&self) -> NoiseScales {
        self.adapter.scales()
    }

    /// The vibration measured on the IMU stream (white-noise densities² per axis), once known.
    pub fn vibration(&self) -> Option<super::adapt::Vibration> {
        self.vib.measured()
    }

    fn align_context(&self) -> AlignContext {
        let spec = &self.cfg.imu;
        AlignContext {
            lever_arm_b: self.cfg.gnss.lever_arm_b,
            model: self.process_model(),
            gyro_bias_sigma: self
                .levelled_bias_sigma
                .unwrap_or_else(|| Vector3::repeat(spec.gyro_bias.initial_variance().sqrt())),
            accel_bias_sigma: spec.accel_bias.initial_variance().sqrt(),
            gyro_scale_sigma: spec.gyro_scale_sigma,
            accel_scale_sigma: spec.accel_scale_sigma,
            tilt_sigma_rad: self.start_tilt_sigma(),
            vel_sigma_min_mps: self.cfg.init.vel_sigma_mps,
            pos_sigma_min_m: self.cfg.init.pos_sigma_min_m,
            cov_interval_s: self.cfg.cov_interval_s,
            gate: crate::nav::stats::chi2_quantile(3, self.cfg.gate_prob),
        }
    }

    /// Starts the main filter from an alignment hand-over.
    fn start_from(&self, h: Handover) -> Filter {
        let model = self.process_model();
        let mut f = match h {
            Handover::Sigma { nav, err, sigma } => self.make_filter(nav, err, &sigma),
            Handover::Covariance(start) => {
                let spec = &self.cfg.imu;
                if self.cfg.scale_factor_states {
                    let mut p = SMatrix::<f64, { idx::N21 }, { idx::N21 }>::zeros();
                    p.fixed_view_mut::<15, 15>(0, 0).copy_from(&start.p15);
                    for i in 0..3 {
                        p[(idx::SG + i, idx::SG + i)] = spec.gyro_scale_sigma.powi(2);
                        p[(idx::SA + i, idx::SA + i)] = spec.accel_scale_sigma.powi(2);
                    }
                    Filter::S21(Box::new(Eskf::with_covariance(
                        start.nav,
                        start.err,
                        p,
                        model,
                        self.cfg.cov_interval_s,
                    )))
                } else {
                    Filter::S15(Box::new(Eskf::with_covariance(
                        start.nav,
                        start.err,
                        start.p15,
                        model,
                        self.cfg.cov_interval_s,
                    )))
                }
            }
        };
        f.set_gate_probability(self.cfg.gate_prob);
        f
    }

    fn gnss_sigmas(&self, fix: &GnssFix) -> (Vector3<f64>, Vector3<f64>) {
        let g = &self.cfg.gnss;
        let sp = fix
            .std_pos_ned_m
            .filter(|s| check_sigma(s).is_ok())
            .unwrap_or(g.default_std_pos_ned_m)
            .map(|v| (v * g.std_scale).max(g.min_std_pos_m));
        let sv = fix
            .std_v_n_mps
            .filter(|s| check_sigma(s).is_ok())
            .unwrap_or(g.default_std_v_n_mps)
            .map(|v| (v * g.std_scale).max(g.min_std_vel_mps));
        (sp, sv)
    }

    /// Drops the parts of a fix that are not physical, reporting them; `None` when nothing is left.
    fn sanitize(&mut self, raw_fix: &GnssFix) -> Option<GnssFix> {
        let mut fix = *raw_fix;
        if let Some(p) = &fix.pos {
            if check_position(p).is_err() {
                fix.pos = None;
                self.stats.gnss_invalid += 1;
                self.report(UpdateReport::rejected(
                    MeasKind::GnssPosition,
                    fix.t_s,
                    3,
                    RejectReason::Absurd,
                ));
            }
        }
        if let Some(v) = &fix.v_n {
            if check_velocity(v).is_err() {
                fix.v_n = None;
                self.stats.gnss_invalid += 1;
                self.report(UpdateReport::rejected(
                    MeasKind::GnssVelocity,
                    fix.t_s,
                    3,
                    RejectReason::Absurd,
                ));
            }
        }
        (fix.pos.is_some() || fix.v_n.is_some()).then_some(fix)
    }

    fn handle_gnss(&mut self, fix: &GnssFix) {
        let fix = *fix;
        let (std_p, std_v) = self.gnss_sigmas(&fix);
        if let Some(v) = fix.v_n {
            self.last_vel = Some((fix.t_s, v, std_v));
        }
        // A velocity from at most half a second ago completes a position-only part of a fix.
        let recent_vel = self
            .last_vel
            .filter(|(t, _, _)| (fix.t_s - t).abs() <= 0.5)
            .map(|(_, v, s)| (v, s));
        let lever = self.cfg.gnss.lever_arm_b;
        let level_yaw = self.level_yaw();
        let tilt_sigma = self.start_tilt_sigma();
        let mut done: Vec<UpdateReport> = Vec::new();
        if let Phase::Aligning(a) = &mut self.phase {
            let (reps, handover) = a.on_fix(&fix, &std_p, &std_v);
            done.extend(reps);
            if let Some(h) = handover {
                let filter = self.start_from(h);
                let old = std::mem::replace(&mut self.phase, Phase::Running(filter));
                if let Phase::Aligning(a) = old {
                    self.monitor = a.into_monitor();
                }
                self.last_pos_accept_s = Some(fix.t_s);
            }
            for r in done {
                self.report(r);
            }
            self.last_fix = Some(fix);
            return;
        }
        match &mut self.phase {
            Phase::Levelling(_) | Phase::Aligning(_) => {}
            Phase::Heading { q_nb, bg_b } => {
                let Some(pos) = fix.pos else {
                    self.last_fix = Some(fix);
                    return;
                };
                let yaw = match level_yaw {
                    YawInit::Given { yaw_rad, sigma_rad } => Some((yaw_rad, sigma_rad)),
                    YawInit::GnssCourse {
                        min_speed_mps,
                        sigma_rad,
                    } => recent_vel
                        .map(|(v, _)| (v.y.atan2(v.x), (v.x * v.x + v.y * v.y).sqrt()))
                        .filter(|(_, speed)| *speed >= min_speed_mps)
                        .map(|(c, _)| (c, sigma_rad)),
                    YawInit::Unknown(_) => None,
                };
                if let Some((yaw, yaw_sigma)) = yaw {
                    let (roll, pitch, _) = euler_from_quat(q_nb);
                    let q = quat_from_euler(roll, pitch, yaw);
                    let l_n = q * lever;
                    let v_n = recent_vel.map(|(v, _)| v).unwrap_or_else(Vector3::zeros);
                    let nav = NavState {
                        t_s: fix.t_s,
                        pos: pos.offset_ned(&(-l_n)),
                        v_n,
                        q_nb: q,
                    };
                    let spec = &self.cfg.imu;
                    let tilt = tilt_sigma;
                    let pos_sigma = std_p.map(|s| s.max(self.cfg.init.pos_sigma_min_m));
                    let vel_sigma = if let Some((_, sv)) = recent_vel {
                        sv.map(|s| s.max(self.cfg.init.vel_sigma_mps))
                    } else {
                        Vector3::repeat(self.cfg.init.vel_sigma_mps.max(1.0))
                    };
                    let gb_sigma = self.levelled_bias_sigma.unwrap_or_else(|| {
                        Vector3::repeat(spec.gyro_bias.initial_variance().sqrt())
                    });
                    let sigma = InitialSigma {
                        pos_ned_m: pos_sigma,
                        vel_ned_mps: vel_sigma,
                        att_rad: Vector3::new(tilt, tilt, yaw_sigma),
                        gyro_bias: gb_sigma,
                        accel_bias: spec.accel_bias.initial_variance().sqrt(),
                        gyro_scale: spec.gyro_scale_sigma,
                        accel_scale: spec.accel_scale_sigma,
                    };
                    let err = SensorErrors {
                        bg_b: *bg_b,
                        ..Default::default()
                    };
                    let filter = self.make_filter(nav, err, &sigma);
                    self.phase = Phase::Running(filter);
                    self.last_pos_accept_s = Some(fix.t_s);
                }
            }
            Phase::Running(filter) => {
                let scales = self.adapter.scales();
                let std_p = std_p * scales.gnss_position.sqrt();
                let std_v = std_v * scales.gnss_velocity.sqrt();
                if self.cfg.gnss.use_position {
                    if let Some(pos) = &fix.pos {
                        // Overconfident and drifting: fade the covariance before the update.
                        let lambda = self.adapter.fading(
                            GnssKind::Position,
                            filter.gnss_hph_trace(&lever, false),
                            std_p.norm_squared(),
                        );
                        if lambda > 1.0 {
                            filter.inflate_covariance(lambda);
                            self.stats.fadings += 1;
                            self.stats.max_fading = self.stats.max_fading.max(lambda);
                        }
                        let mut r = filter.update_position(pos, &std_p, &lever);
                        self.adapter.on_update(
                            GnssKind::Position,
                            r.nis,
                            r.dim,
                            filter.gate_threshold(3),
                            &Vector3::from(r.innovation),
                            &normalized_innovation(&r),
                        );
                        if !r.accepted && r.reason == Some(RejectReason::Gate) {
                            let innov = Vector3::from(r.innovation);
                            let sigma = Vector3::from(r.innovation_std).norm();
                            if self
                                .adapter
                                .on_rejected(GnssKind::Position, fix.t_s, &innov, sigma)
                                == Verdict::Diverged
                            {
                                // Consecutive fixes agree with each other and not with the filter:
                                // the filter is overconfident. Inflate so that this fix passes.
                                filter.inflate_covariance(divergence_inflation(&r));
                                self.stats.divergences += 1;
                                done.push(r);
                                r = filter.update_position(pos, &std_p, &lever);
                            }
                        }
                        if r.accepted {
                            self.adapter.on_accepted(GnssKind::Position);
                            self.stats.pos_accepted += 1;
                            self.last_pos_accept_s = Some(fix.t_s);
                            self.first_pos_reject_s = None;
                            self.degraded_until_fix = false;
                        } else {
                            self.stats.pos_rejected += 1;
                            let first = *self.first_pos_reject_s.get_or_insert(fix.t_s);
                            if fix.t_s - first >= self.cfg.reset_after_s {
                                // Inflation did not bring the filter back: trust GNSS, and admit that
                                // attitude and biases are uncertain too.
                                filter.inflate_covariance(100.0);
                                let v = fix.v_n.as_ref().map(|v| (v, &std_v));
                                filter.reset_pos_vel(pos, &std_p, v, &lever);
                                self.stats.resets += 1;
                                self.first_pos_reject_s = None;
                                self.last_pos_accept_s = Some(fix.t_s);
                            }
                        }
                        done.push(r);
                    }
                }
                if self.cfg.gnss.use_velocity {
                    if let Some(v) = &fix.v_n {
                        // Overconfident and drifting: fade the covariance before the update.
                        let lambda = self.adapter.fading(
                            GnssKind::Velocity,
                            filter.gnss_hph_trace(&lever, true),
                            std_v.norm_squared(),
                        );
                        if lambda > 1.0 {
                            filter.inflate_covariance(lambda);
                            self.stats.fadings += 1;
                            self.stats.max_fading = self.stats.max_fading.max(lambda);
                        }
                        let mut r = filter.update_velocity(v, &std_v, &lever);
                        self.adapter.on_update(
                            GnssKind::Velocity,
                            r.nis,
                            r.dim,
                            filter.gate_threshold(3),
                            &Vector3::from(r.innovation),
                            &normalized_innovation(&r),
                        );
                        if !r.accepted && r.reason == Some(RejectReason::Gate) {
                            let innov = Vector3::from(r.innovation);
                            let sigma = Vector3::from(r.innovation_std).norm();
                            if self
                                .adapter
                                .on_rejected(GnssKind::Velocity, fix.t_s, &innov, sigma)
                                == Verdict::Diverged
                            {
                                filter.inflate_covariance(divergence_inflation(&r));
                                self.stats.divergences += 1;
                                done.push(r);
                                r = filter.update_velocity(v, &std_v, &lever);
                            }
                        }
                        if r.accepted {
                            self.adapter.on_accepted(GnssKind::Velocity);
                            self.stats.vel_accepted += 1;
                            if !self.cfg.gnss.use_position {
                                self.last_pos_accept_s = Some(fix.t_s);
                                self.degraded_until_fix = false;
                            }
                        } else {
                            self.stats.vel_rejected += 1;
                        }
                        if let Some(m) = self.monitor.as_mut() {
                            let lat = filter.nav().pos.lat_rad;
                            let (_, _, yaw) = euler_from_quat(&filter.nav().q_nb);
                            // Aided: this epoch's (or a very recent) position fix was accepted.
                            let aided = self
                                .last_pos_accept_s
                                .is_some_and(|t| fix.t_s - t <= self.cfg.coast_after_s);
                            match m.on_velocity(
                                fix.t_s,
                                v,
                                &std_v,
                                lat,
                                yaw,
                                filter.heading_variance(),
                                r.accepted,
                                aided,
                            ) {
                                MonitorAction::None | MonitorAction::Distrust => {}
                                MonitorAction::ResetHeading { yaw_rad, var_rad2 } => {
                                    filter.reset_heading(yaw_rad, var_rad2)
                                }
                            }
                        }
                        done.push(r);
                    }
                }
            }
        }
        self.model_dirty = true;
        self.stats.outliers = self.adapter.outliers;
        let sc = self.adapter.scales();
        self.stats.max_gnss_pos_scale = self.stats.max_gnss_pos_scale.max(sc.gnss_position);
        self.stats.max_gnss_vel_scale = self.stats.max_gnss_vel_scale.max(sc.gnss_velocity);
        for r in done {
            self.report(r);
        }
        self.last_fix = Some(fix);
    }

    fn maybe_zupt(&mut self, t_s: f64) {
        let z = self.cfg.zupt;
        if !z.enabled || t_s - self.last_zupt_s < z.period_s || !self.still.full() {
            return;
        }
        let Phase::Running(filter) = &mut self.phase else {
            return;
        };
        let (fstd, w) = self.still.stats();
        let w = w - filter.sensor().bg_b;
        if fstd < z.max_accel_std_mps2 && w.norm() < z.max_gyro_radps {
            let r = filter.update_zero_velocity(z.std_mps);
            if r.accepted {
                self.stats.zupt_accepted += 1;
            } else {
                self.stats.zupt_rejected += 1;
            }
            self.report(r);
            self.last_zupt_s = t_s;
        }
    }

    /// The current solution, once navigating.
    pub fn solution(&self) -> Option<Solution> {
        if let Phase::Aligning(a) = &self.phase {
            let s = a.snapshot()?;
            return Some(Solution {
                t_s: s.t_s - self.latency_s,
                mode: Mode::Align,
                pos: s.pos,
                v_n: s.v_n,
                q_nb: s.q_nb,
                omega_ib_b: self
                    .last_raw
                    .map(|r| r.omega_b() - s.sensor.bg_b)
                    .unwrap_or_else(Vector3::zeros),
                std_pos_ned_m: s.std_pos_ned_m,
                std_v_n_mps: s.std_v_n_mps,
                std_euler_rad: s.std_euler_rad,
                sensor: s.sensor,
                gsf: a.gsf_yaw(),
            });
        }
        let Phase::Running(f) = &self.phase else {
            return None;
        };
        let nav = f.nav();
        let std = f.std();
        let std_pos = std.pos_ned_m;
        let since = self
            .last_pos_accept_s
            .map(|t| nav.t_s - t)
            .unwrap_or(f64::INFINITY);
        let horiz = (std_pos.x * std_pos.x + std_pos.y * std_pos.y).sqrt();
        let realigning = self.monitor.as_ref().is_some_and(|m| m.realigning());
        let mut std_euler = std.euler_rad;
        if realigning {
            // Distrusted: publish the larger of the two estimators' σ.
            if let Some(m) = &self.monitor {
                std_euler.z = std_euler.z.max(m.gsf_yaw().var_rad2.sqrt());
            }
        }
        let mode = if realigning {
            Mode::Align
        } else if self.degraded_until_fix
            || since > self.cfg.degraded_after_s
            || horiz > self.cfg.degraded_std_m
        {
            Mode::Degraded
        } else if since > self.cfg.coast_after_s {
            Mode::Coast
        } else {
            Mode::Nav
        };
        Some(Solution {
            t_s: nav.t_s - self.latency_s,
            mode,
            pos: nav.pos,
            v_n: nav.v_n,
            q_nb: nav.q_nb,
            omega_ib_b: f.omega_ib_b(),
            std_pos_ned_m: std_pos,
            std_v_n_mps: std.vel_ned_mps,
            std_euler_rad: std_euler,
            sensor: *f.sensor(),
            gsf: self.monitor.as_ref().map(|m| m.gsf_yaw()),
        })
    }

    /// The GSF bank's composite yaw (aligning, or monitoring after hand-over).
    pub fn gsf_yaw(&self) -> Option<GsfYaw> {
        match (&self.phase, &self.monitor) {
            (Phase::Aligning(a), _) => a.gsf_yaw(),
            (_, Some(m)) => Some(m.gsf_yaw()),
            _ => None,
        }
    }

    /// What the heading monitor did.
    pub fn monitor_stats(&self) -> Option<MonitorStats> {
        self.monitor.as_ref().map(|m| m.stats)
    }

    /// The current mode (Align until the filter runs).
    pub fn mode(&self) -> Mode {
        self.solution().map(|s| s.mode).unwrap_or(Mode::Align)
    }

    /// Earth quantities at the current position, for callers that need them (e.g. simulation checks).
    pub fn earth(&self) -> Option<EarthAt> {
        self.filter().map(|f| EarthAt::new(&f.nav().pos))
    }
}

/// The spec's process model floored by the measured vibration.
fn effective_model(base: &ProcessModel, vib: &VibrationMeter) -> ProcessModel {
    let mut m = *base;
    if let Some(v) = vib.floor() {
        for i in 0..3 {
            m.q_gyro[i] = m.q_gyro[i].max(v.q_gyro[i]);
            m.q_accel[i] = m.q_accel[i].max(v.q_accel[i]);
        }
    }
    m
}

/// The innovation divided by its σ, per component.
fn normalized_innovation(r: &UpdateReport) -> Vector3<f64> {
    Vector3::from_fn(|i, _| {
        if i < r.dim && r.innovation_std[i] > 0.0 {
            r.innovation[i] / r.innovation_std[i]
        } else {
            0.0
        }
    })
}

/// How much to inflate the covariance on divergence: enough that the rejected innovation would have
/// been at a quarter of the gate (bounded).
fn divergence_inflation(r: &UpdateReport) -> f64 {
    (4.0 * r.test_ratio).clamp(2.0, 1e6)
}

fn check_position_opt(f: &GnssFix) -> bool {
    f.pos.as_ref().is_none_or(|p| check_position(p).is_ok())
}

fn check_velocity_opt(f: &GnssFix) -> bool {
    f.v_n.as_ref().is_none_or(|v| check_velocity(v).is_ok())
}
