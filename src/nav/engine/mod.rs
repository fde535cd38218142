//! The navigation engine: three verbs, as in KF-GINS — [`Engine::push_imu`], [`Engine::push_gnss`] and the
//! solution that each IMU step returns. It owns initialization (static levelling or a start in motion,
//! heading source), the filter, the placement of every GNSS fix at its own time of validity (the IMU
//! interval is split at the fix time), gating statistics, divergence handling, resets, zero-velocity
//! updates and the navigation mode.
//!
//! Pure: no clock, no I/O. Time is the IMU's time base in seconds; GNSS fixes must be on the same base
//! (the estimated IMU latency moves them onto it, and the solution's time back onto theirs). When that
//! latency changes in motion, the running state and the queued fixes move with it (`Eskf::retard`):
//! the state the GNSS updates made describes the vehicle at the fixes' times, and a fix mapped 0.1 s
//! later would otherwise meet it v·0.1 s off — a 2 m step the gate refuses and the divergence
//! inflation then spreads into the biases. Frames: body FRD, navigation NED.
//!
//! Files: `config.rs` (settings, solution, counters), `filter.rs` (the 15/21-state filter behind one
//! type), `level.rs` (stationarity and levelling), `updates.rs` (GNSS and zero-velocity updates,
//! adaptation, divergence), `time_bases.rs` (the IMU latency and the GNSS–IMU offset followed),
//! `bank_log.rs` (the heading bank's record and replay), `solution.rs` (the published solution);
//! this file the time line, initialization and the mode.

mod bank_log;
mod config;
mod filter;
mod level;
mod solution;
mod time_bases;
mod updates;

pub use config::*;
pub use filter::Filter;
use filter::sized_filter;
use level::{Leveller, StillDetector};

use super::adapt::{Adapter, NoiseScales, VibrationMeter};
use super::align::aligner::{AlignConfig, AlignContext, Aligner, Handover, Monitor, MonitorStats};
use super::align::gsf::GsfYaw;
use super::eskf::{Eskf, InitialSigma, ProcessModel, SensorErrors, UpdateReport, idx};
use super::gnss::GnssFix;
use super::gnss_corr::GnssCorrMeter;
use super::mech::{EarthAt, ImuIncrement, NavState};
use super::rotation::{euler_from_quat, quat_from_euler, quat_from_rotvec, wrap_pi};
use super::smoother::{EpochStore, SharedStore, SmoothedRun};
use super::timing::{TimeEstimate, TimingEstimator};
use nalgebra::{SMatrix, UnitQuaternion, Vector3};
use std::collections::VecDeque;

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

/// A re-initialization at more than this speed [m/s] happened in flight.
const RESTART_MOVING_MPS: f64 = 2.0;
/// … and then starts in motion after this long [s]: enough specific force to average for a tilt
/// guess, which the GNSS-aided alignment corrects from its wide σ.
const RESTART_MOTION_WAIT_S: f64 = 3.0;
/// Longest stretch the smoother's record merges when nothing happens in it [s].
const SMOOTHER_SEGMENT_S: f64 = 1.0;

/// The navigation engine.
#[derive(Debug, Clone)]
pub struct Engine {
    cfg: EngineConfig,
    phase: Phase,
    /// Backward passes of the filter runs that ended (re-initializations), when smoothing.
    smoothed: Vec<SmoothedRun>,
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
    last_nhc_s: f64,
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
    /// Re-initialized while navigating above [`RESTART_MOVING_MPS`]: start in motion after
    /// [`RESTART_MOTION_WAIT_S`] instead of waiting `motion_start_after_s` for stillness.
    restart_in_motion: bool,
    /// The gyro bias σ per axis after levelling (the axes whose stationary mean beat the spec) [rad/s].
    levelled_bias_sigma: Option<Vector3<f64>>,
    /// The accelerometer bias σ per axis after a levelling whose specific force contradicted the
    /// spec [m/s²] (see [`level::level_accel_sigma`]).
    levelled_accel_sigma: Option<Vector3<f64>>,
    /// The mean specific force since (re)initialization, for a start in motion.
    motion_lev: Leveller,
    /// The vibration floor or the adaptive scales changed: the filter's model is refreshed.
    model_dirty: bool,
    timing: TimingEstimator,
    /// The receiver's position error correlated over seconds, for the published σ.
    gnss_corr: GnssCorrMeter,
    /// The IMU latency applied: GNSS fixes move this much later onto the IMU's time line, and the
    /// solution's time of validity this much earlier [s]. Follows the estimate at a bounded rate.
    latency_s: f64,
    /// The time-offset state is estimating (configured so, or switched on by the speed).
    time_offset_on: bool,
    /// A further shift of the fixes onto the IMU's time line that leaves the solution's time alone
    /// [s]: while the bank aligns, the offset between the two time bases as soon as it is clear
    /// ([`TimingEstimator::relative_offset`]: at 1 Hz GNSS with 0.2 s of untold latency only 2 of 31
    /// s-turns flights converged otherwise; the one traced stayed aligning until 275 s). Settled at the first
    /// sample after the hand-over ([`Self::settle_gnss_shift`]); 0 from then on.
    gnss_shift_s: f64,
    /// What the bank was fed since it started, until the offset between the time bases is known
    /// ([`bank_log`]): then it is run again with the fixes placed by the offset, once.
    bank_log: Option<bank_log::BankLog>,
    /// Gives each filter run's smoother record a store for its older chunks (post-processing).
    smoother_store: Option<StoreFactory>,
}

/// Makes an [`EpochStore`] for each filter run's smoother record ([`Engine::set_smoother_store`]).
#[derive(Clone)]
pub struct StoreFactory(pub std::sync::Arc<dyn Fn() -> Box<dyn EpochStore> + Send + Sync>);

impl std::fmt::Debug for StoreFactory {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("StoreFactory")
    }
}

/// The bank is run again when the offset moves its fixes by more than this [s] …
const BANK_REPLAY_MIN_S: f64 = 0.02;
/// … and is known to this σ [s] (the replay is done once: 30 ms is 1° of course in a 33 °/s turn;
/// the coarse offset's first value may be 50 ms uncertain).
const BANK_REPLAY_MAX_SIGMA_S: f64 = 0.03;

const PENDING_MAX: usize = 64;
/// The time-offset state does not switch itself on above this velocity random walk (the spec's or
/// the measured vibration's, whichever is larger) [m/s/√h].
/// Between the simulator's clean mid-grade MEMS (0.06) and the 1–3 m/s² vibration cells of the
/// mismatch study (5–15). On the car drive the measured vibration starts near 3.8; the state
/// switches on later, on a quieter stretch, and ends within 0.001 s of zero.
const TIME_OFFSET_MAX_VRW_MPS_PER_SQRT_H: f64 = 2.0;
/// Update reports kept for [`Engine::take_reports`].
pub const REPORTS_MAX: usize = 256;
/// Two times closer than this are the same instant [s].
const T_EPS: f64 = 1e-9;

impl Engine {
    pub fn new(cfg: EngineConfig) -> Self {
        let mut e = Engine {
            cfg,
            phase: Phase::Levelling(Leveller::default()),
            smoothed: Vec::new(),
            t_s: None,
            pending: VecDeque::new(),
            last_fix: None,
            last_vel: None,
            last_gnss_t: None,
            last_pos_accept_s: None,
            first_pos_reject_s: None,
            still: StillDetector::new(cfg.zupt.window_s.max(0.1)),
            last_zupt_s: f64::NEG_INFINITY,
            last_nhc_s: f64::NEG_INFINITY,
            stats: EngineStats::default(),
            reports: VecDeque::new(),
            last_raw: None,
            monitor: None,
            vib: VibrationMeter::new(cfg.vibration),
            adapter: Adapter::new(cfg.adapt),
            base_model: base_model(&cfg, cfg.calib.time_offset),
            degraded_until_fix: false,
            init_t0: None,
            restart_in_motion: false,
            motion_start: false,
            levelled_bias_sigma: None,
            levelled_accel_sigma: None,
            motion_lev: Leveller::default(),
            model_dirty: true,
            timing: TimingEstimator::new(cfg.timing),
            gnss_corr: GnssCorrMeter::new(),
            latency_s: 0.0,
            time_offset_on: cfg.calib.time_offset,
            gnss_shift_s: 0.0,
            bank_log: None,
            smoother_store: None,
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
        if self.cfg.smoother {
            f.enable_smoother(SMOOTHER_SEGMENT_S, self.new_smoother_store());
        }
        f
    }

    fn make_filter_sized(
        &self,
        nav: NavState,
        err: SensorErrors,
        sigma: &InitialSigma,
        model: ProcessModel,
    ) -> Filter {
        let dt = self.cfg.cov_interval_s;
        let mut f = sized_filter!(
            self.cfg.scale_factor_states,
            self.cfg.calib.any(),
            self.cfg.calib.lever_arm,
            Eskf::new(nav, err, sigma, model, dt)
        );
        self.init_calibration(&mut f);
        f
    }

    /// The calibration block's initial σ (a switched-off half is held at 0 by a zero σ and noise).
    fn init_calibration(&self, f: &mut Filter) {
        let c = &self.cfg.calib;
        f.set_calibration_sigma(
            if self.time_offset_on {
                c.time_offset_sigma_s
            } else {
                0.0
            },
            if c.lever_arm {
                c.lever_arm_sigma_m
            } else {
                0.0
            },
        );
    }

    /// A filter of the configured size from a 15-state covariance (the rest from the spec).
    fn filter_from_p15(
        &self,
        nav: NavState,
        err: SensorErrors,
        p15: &SMatrix<f64, 15, 15>,
        model: ProcessModel,
    ) -> Filter {
        fn embed<const N: usize>(
            p15: &SMatrix<f64, 15, 15>,
            spec: &super::imu_spec::ImuSpec,
        ) -> SMatrix<f64, N, N> {
            let mut p = SMatrix::<f64, N, N>::zeros();
            p.fixed_view_mut::<15, 15>(0, 0).copy_from(p15);
            if idx::has_scale(N) {
                for i in 0..3 {
                    p[(idx::SG + i, idx::SG + i)] = spec.gyro_scale_sigma.powi(2);
                    p[(idx::SA + i, idx::SA + i)] = spec.accel_scale_sigma.powi(2);
                }
            }
            p
        }
        let (dt, spec) = (self.cfg.cov_interval_s, &self.cfg.imu);
        let mut f = sized_filter!(
            self.cfg.scale_factor_states,
            self.cfg.calib.any(),
            self.cfg.calib.lever_arm,
            Eskf::with_covariance(nav, err, embed(p15, spec), model, dt)
        );
        self.init_calibration(&mut f);
        f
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
        if !inc.is_plausible() {
            self.stats.imu_rejected += 1;
            return None;
        }
        if let Some(gap) = long_gap {
            self.after_long_gap(gap);
        }
        self.follow_time_bases(&inc, raw);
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
        // Navigating and moving when the time line broke: still in flight, most likely. No
        // stillness will come to level on, so the start in motion need not wait for it.
        self.restart_in_motion = self
            .filter()
            .is_some_and(|f| f.nav().v_n.norm() > RESTART_MOVING_MPS);
        let run = self.smoothed.len() as u32;
        if let Phase::Running(f) = &mut self.phase {
            if let Some(r) = f.finish_smoother(run) {
                self.smoothed.push(r);
            }
        }
        self.phase = Phase::Levelling(Leveller::default());
        self.t_s = None;
        self.pending.clear();
        self.last_gnss_t = None;
        self.last_vel = None;
        self.last_pos_accept_s = None;
        self.first_pos_reject_s = None;
        self.still = StillDetector::new(self.cfg.zupt.window_s.max(0.1));
        self.last_zupt_s = f64::NEG_INFINITY;
        self.last_nhc_s = f64::NEG_INFINITY;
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
        self.time_offset_on = self.cfg.calib.time_offset;
        self.base_model = base_model(&self.cfg, self.time_offset_on);
    }

    fn push_imu_timeline(&mut self, mut inc: ImuIncrement, raw: &ImuIncrement) -> Option<Solution> {
        while let Some(front) = self.pending.front() {
            if front.t_s > inc.t_s + T_EPS {
                break;
            }
            let fix = self.pending.pop_front().expect("non-empty");
            if let Some(before) = before_fix(&mut inc, fix.t_s) {
                self.advance(&before);
            }
            self.handle_gnss(&fix);
        }
        if inc.dt_s > T_EPS {
            self.advance(&inc);
        }
        self.t_s = Some(raw.t_s);
        self.last_raw = Some(*raw);
        self.maybe_zupt(raw.t_s);
        self.maybe_nhc(raw.t_s);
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
                let wait_s = if self.restart_in_motion {
                    RESTART_MOTION_WAIT_S.min(self.cfg.init.motion_start_after_s)
                } else {
                    self.cfg.init.motion_start_after_s
                };
                let in_motion = lev.sum_t < self.cfg.init.level_time_s && inc.t_s - t0 >= wait_s;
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
                    self.levelled_accel_sigma = None;
                    if self.cfg.init.level_accel_check && !in_motion {
                        let f_mean = lev.sum_dv / lev.sum_t;
                        let pos = self.last_fix.and_then(|f| f.pos);
                        let q_accel = self.process_model().q_accel.max();
                        self.levelled_accel_sigma = level::level_accel_sigma(
                            &f_mean,
                            pos.map(|p| (p.lat_rad, p.alt_m)),
                            q_accel / lev_t,
                            &Vector3::from(self.cfg.imu.initial_bias_sigma_axes().1),
                        );
                    }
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
                    // Recorded for a replay only where the latency is being estimated.
                    self.bank_log = match &self.phase {
                        Phase::Aligning(a) if self.cfg.timing.imu_latency => {
                            Some(bank_log::BankLog::new(a))
                        }
                        _ => None,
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
            Phase::Aligning(a) => {
                let floor = bank_noise_floor(&self.vib);
                if let Some((qa, qg)) = floor {
                    a.set_noise_floor(qa, qg);
                }
                if let Some(log) = self.bank_log.as_mut() {
                    if !log.push_imu(inc, floor) {
                        self.bank_log = None;
                    }
                }
                a.predict(inc)
            }
            Phase::Running(f) => {
                if self.model_dirty {
                    f.set_model(effective_model(
                        &self.base_model,
                        &self.vib,
                        self.adapter.scales().heading,
                    ));
                    self.model_dirty = false;
                }
                f.predict(inc);
                if let Some(m) = self.monitor.as_mut() {
                    if let Some((qa, qg)) = bank_noise_floor(&self.vib) {
                        m.set_noise_floor(qa, qg);
                    }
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
            .max(self.accel_bias_sigma().xy().max() / super::imu_spec::G0);
        if self.motion_start {
            t.max(self.cfg.init.motion_tilt_sigma_rad)
        } else {
            t
        }
    }

    /// The accelerometer bias σ the filter starts with, per body axis [m/s²]: the spec's, or what
    /// the levelling's specific force showed it to be.
    pub(super) fn accel_bias_sigma(&self) -> Vector3<f64> {
        self.levelled_accel_sigma
            .unwrap_or_else(|| Vector3::from(self.cfg.imu.initial_bias_sigma_axes().1))
    }

    /// The process model in force: the spec's, floored by the measured vibration, the gyro's
    /// scaled by the heading audit.
    pub fn process_model(&self) -> ProcessModel {
        effective_model(&self.base_model, &self.vib, self.adapter.scales().heading)
    }

    /// The adaptive noise scales in force.
    pub fn noise_scales(&self) -> NoiseScales {
        self.adapter.scales()
    }

    /// The variance of the GNSS position error that the receiver's velocity shows to be correlated
    /// over seconds, per NED axis [m²] (0 when `gnss.consider_correlated` is off).
    pub fn gnss_correlated_var_ned_m2(&self) -> Vector3<f64> {
        if self.cfg.gnss.consider_correlated {
            self.gnss_corr.variance_ned_m2()
        } else {
            Vector3::zeros()
        }
    }

    /// The residual velocity time of validity the correlated-error meter corrects for [s].
    pub fn gnss_corr_velocity_offset_s(&self) -> f64 {
        self.gnss_corr.residual_velocity_offset_s()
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
                .unwrap_or_else(|| Vector3::from(spec.initial_bias_sigma_axes().0)),
            accel_bias_sigma: self.accel_bias_sigma(),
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
                self.filter_from_p15(start.nav, start.err, &start.p15, model)
            }
        };
        f.set_gate_probability(self.cfg.gate_prob);
        if self.cfg.smoother {
            f.enable_smoother(SMOOTHER_SEGMENT_S, self.new_smoother_store());
        }
        f
    }

    /// Keep the older chunks of each filter run's smoother record in the stores `make` gives (set
    /// before the first sample): memory then stays flat over the flight.
    pub fn set_smoother_store(&mut self, make: StoreFactory) {
        self.smoother_store = Some(make);
    }

    fn new_smoother_store(&self) -> Option<SharedStore> {
        self.smoother_store
            .as_ref()
            .map(|m| SharedStore::new((m.0)()))
    }

    /// Runs the backward pass of every filter run so far (the current one included, which stops
    /// recording): the smoothed corrections, per run.
    pub fn finish_smoother(&mut self) -> Vec<SmoothedRun> {
        let run = self.smoothed.len() as u32;
        if let Phase::Running(f) = &mut self.phase {
            if let Some(r) = f.finish_smoother(run) {
                self.smoothed.push(r);
            }
        }
        std::mem::take(&mut self.smoothed)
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

/// The part of `inc` to advance before a fix at `t_fix_s`, `inc` keeping the rest: none when the
/// fix is at (or before) the increment's start, all of it (`inc` left empty) when at or after its
/// end, else the increment split at the fix.
fn before_fix(inc: &mut ImuIncrement, t_fix_s: f64) -> Option<ImuIncrement> {
    let t0 = inc.t_s - inc.dt_s;
    if t_fix_s > t0 + T_EPS && t_fix_s < inc.t_s - T_EPS {
        let (a, b) = inc.split_at(t_fix_s);
        *inc = b;
        Some(a)
    } else if t_fix_s >= inc.t_s - T_EPS {
        let a = *inc;
        inc.dt_s = 0.0;
        Some(a)
    } else {
        None
    }
}

/// The spec's process model, with the calibration states' random walks (0 where switched off or not
/// yet on).
fn base_model(cfg: &EngineConfig, time_offset_on: bool) -> ProcessModel {
    let mut m = ProcessModel::from_spec(&cfg.imu);
    let c = &cfg.calib;
    m.q_time_offset = if time_offset_on {
        c.time_offset_rw.powi(2)
    } else {
        0.0
    };
    m.q_lever = if c.lever_arm {
        c.lever_arm_rw.powi(2)
    } else {
        0.0
    };
    m
}

/// The yaw bank's noise floor from the measured vibration: the horizontal accelerometer axes'
/// density² (body x, y) and the yaw gyro's (body z), the axes nearest the horizontal and the
/// vertical in level flight. Not the largest gyro axis: on the car drive the road's real pitching
/// makes body y's second differences 50–150 times the bank's configured yaw noise, and a bank that
/// took that as yaw noise handed over a minute later (the first outage inside alignment: 110 m).
fn bank_noise_floor(vib: &VibrationMeter) -> Option<(f64, f64)> {
    vib.floor()
        .map(|v| (v.q_accel[0].max(v.q_accel[1]), v.q_gyro[2]))
}

/// The spec's process model floored by the measured vibration, the gyro's (white noise and bias
/// driving noise) scaled by the heading audit.
fn effective_model(base: &ProcessModel, vib: &VibrationMeter, heading_scale: f64) -> ProcessModel {
    let mut m = *base;
    if let Some(v) = vib.floor() {
        for i in 0..3 {
            m.q_gyro[i] = m.q_gyro[i].max(v.q_gyro[i]);
            m.q_accel[i] = m.q_accel[i].max(v.q_accel[i]);
        }
    }
    m.q_gyro *= heading_scale;
    m.gyro_bias.q *= heading_scale;
    m
}
