//! The navigation engine: three verbs, as in KF-GINS — [`Engine::push_imu`], [`Engine::push_gnss`] and the
//! solution that each IMU step returns. It owns initialization (static levelling, heading source), the
//! filter, the placement of every GNSS fix at its own time of validity (the IMU interval is split at the
//! fix time), gating statistics, resets, zero-velocity updates and the navigation mode.
//!
//! Pure: no clock, no I/O. Time is the IMU's time base in seconds; GNSS fixes must be on the same base.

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
    /// IMU gaps longer than this are coasted over with the last rates [s]; longer than
    /// `max_imu_gap_s` the sample is refused.
    pub max_imu_gap_s: f64,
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
                min_std_vel_mps: 0.01,
                max_lag_s: 0.05,
                velocity_time_offset_s: 0.0,
            },
            init: InitConfig {
                method: InitMethod::Level(yaw),
                level_time_s: 2.0,
                level_gyro_bias: false,
                vel_sigma_mps: 0.2,
                pos_sigma_min_m: 0.1,
                tilt_sigma_rad: 0.5f64.to_radians(),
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
        let model = ProcessModel::from_spec(&self.cfg.imu);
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
    pub fn push_gnss(&mut self, fix: &GnssFix) {
        self.stats.gnss_fixes += 1;
        if !fix.t_s.is_finite() {
            self.stats.gnss_invalid += 1;
            return;
        }
        // Duplicated or out-of-order epochs never reach the filter.
        if let Some(last) = self.last_gnss_t {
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
        let off = self.cfg.gnss.velocity_time_offset_s;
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
        if let Some(t) = self.t_s {
            let gap = inc.t_s - t;
            if gap <= T_EPS {
                // Duplicate or out of order.
                self.stats.imu_rejected += 1;
                return None;
            }
            if gap > self.cfg.max_imu_gap_s {
                self.stats.imu_rejected += 1;
                self.stats.imu_gaps += 1;
                return None;
            }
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
        // Magnitudes no IMU on an aircraft can produce (100 g, 50 rad/s) are corrupt samples.
        if inc.dvel_b.norm() > 1000.0 * inc.dt_s || inc.dtheta_b.norm() > 50.0 * inc.dt_s {
            self.stats.imu_rejected += 1;
            return None;
        }
        self.stats.imu_samples += 1;
        self.still.push(&inc);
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
                if lev.sum_t >= self.cfg.init.level_time_s {
                    let (roll, pitch) = lev.roll_pitch();
                    let mean_w = lev.sum_dtheta / lev.sum_t;
                    let mut bg = Vector3::zeros();
                    let q = quat_from_euler(roll, pitch, 0.0);
                    if self.cfg.init.level_gyro_bias {
                        // Earth rate: only its vertical part is known without a heading.
                        if let Some(fix) = &self.last_fix {
                            if let Some(p) = fix.pos {
                                let down = Vector3::new(
                                    0.0,
                                    0.0,
                                    -crate::nav::earth::OMEGA_IE * p.lat_rad.sin(),
                                );
                                bg = mean_w - q.inverse() * down;
                            }
                        } else {
                            bg = mean_w;
                        }
                    }
                    self.phase = match self.cfg.init.method {
                        InitMethod::Level(YawInit::Unknown(acfg)) => {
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
                f.predict(inc);
                if let Some(m) = self.monitor.as_mut() {
                    m.predict(inc, &f.sensor().bg_b);
                }
            }
        }
    }

    fn align_context(&self) -> AlignContext {
        let spec = &self.cfg.imu;
        AlignContext {
            lever_arm_b: self.cfg.gnss.lever_arm_b,
            model: ProcessModel::from_spec(spec),
            gyro_bias_sigma: if self.cfg.init.level_gyro_bias {
                spec.gyro_bias
                    .initial_variance()
                    .sqrt()
                    .max(crate::nav::earth::OMEGA_IE)
            } else {
                spec.gyro_bias.initial_variance().sqrt()
            },
            accel_bias_sigma: spec.accel_bias.initial_variance().sqrt(),
            gyro_scale_sigma: spec.gyro_scale_sigma,
            accel_scale_sigma: spec.accel_scale_sigma,
            tilt_sigma_rad: spec
                .initial_attitude_sigma
                .unwrap_or(self.cfg.init.tilt_sigma_rad)
                .max(self.cfg.init.tilt_sigma_rad),
            vel_sigma_min_mps: self.cfg.init.vel_sigma_mps,
            pos_sigma_min_m: self.cfg.init.pos_sigma_min_m,
            cov_interval_s: self.cfg.cov_interval_s,
            gate: crate::nav::stats::chi2_quantile(3, self.cfg.gate_prob),
        }
    }

    /// Starts the main filter from an alignment hand-over.
    fn start_from(&self, h: Handover) -> Filter {
        let model = ProcessModel::from_spec(&self.cfg.imu);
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
                let yaw = match self.cfg.init.method {
                    InitMethod::Level(YawInit::Given { yaw_rad, sigma_rad }) => {
                        Some((yaw_rad, sigma_rad))
                    }
                    InitMethod::Level(YawInit::GnssCourse {
                        min_speed_mps,
                        sigma_rad,
                    }) => recent_vel
                        .map(|(v, _)| (v.y.atan2(v.x), (v.x * v.x + v.y * v.y).sqrt()))
                        .filter(|(_, speed)| *speed >= min_speed_mps)
                        .map(|(c, _)| (c, sigma_rad)),
                    InitMethod::Given(_) | InitMethod::Level(YawInit::Unknown(_)) => None,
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
                    let tilt = spec
                        .initial_attitude_sigma
                        .unwrap_or(self.cfg.init.tilt_sigma_rad)
                        .max(self.cfg.init.tilt_sigma_rad);
                    let pos_sigma = std_p.map(|s| s.max(self.cfg.init.pos_sigma_min_m));
                    let vel_sigma = if let Some((_, sv)) = recent_vel {
                        sv.map(|s| s.max(self.cfg.init.vel_sigma_mps))
                    } else {
                        Vector3::repeat(self.cfg.init.vel_sigma_mps.max(1.0))
                    };
                    let gb_sigma = if self.cfg.init.level_gyro_bias {
                        // The horizontal Earth rate was not removed.
                        spec.gyro_bias
                            .initial_variance()
                            .sqrt()
                            .max(crate::nav::earth::OMEGA_IE)
                    } else {
                        spec.gyro_bias.initial_variance().sqrt()
                    };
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
                if self.cfg.gnss.use_position {
                    if let Some(pos) = &fix.pos {
                        let r = filter.update_position(pos, &std_p, &lever);
                        if r.accepted {
                            self.stats.pos_accepted += 1;
                            self.last_pos_accept_s = Some(fix.t_s);
                            self.first_pos_reject_s = None;
                        } else {
                            self.stats.pos_rejected += 1;
                            let first = *self.first_pos_reject_s.get_or_insert(fix.t_s);
                            if fix.t_s - first >= self.cfg.reset_after_s {
                                // The filter and GNSS disagree persistently: trust GNSS.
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
                        let r = filter.update_velocity(v, &std_v, &lever);
                        if r.accepted {
                            self.stats.vel_accepted += 1;
                            if !self.cfg.gnss.use_position {
                                self.last_pos_accept_s = Some(fix.t_s);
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
                t_s: s.t_s,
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
        } else if since > self.cfg.degraded_after_s || horiz > self.cfg.degraded_std_m {
            Mode::Degraded
        } else if since > self.cfg.coast_after_s {
            Mode::Coast
        } else {
            Mode::Nav
        };
        Some(Solution {
            t_s: nav.t_s,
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
