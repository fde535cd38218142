//! The engine's settings (SI), its solution and its counters.

use super::super::adapt::{AdaptConfig, NoiseScales, VibrationConfig};
use super::super::align::aligner::AlignConfig;
use super::super::align::gsf::GsfYaw;
use super::super::earth::Geodetic;
use super::super::eskf::{InitialSigma, SensorErrors};
use super::super::imu_spec::ImuSpec;
use super::super::rotation::euler_from_quat;
use super::super::timing::TimingConfig;
use nalgebra::{UnitQuaternion, Vector3};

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
    /// Widen the accelerometer bias σ when the stationary |f| − γ contradicts the spec.
    pub level_accel_check: bool,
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
    /// Measure the position error that is correlated over seconds (from the receiver's velocity,
    /// [`crate::nav::gnss_corr`]) and add its variance to the published position σ.
    pub consider_correlated: bool,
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

/// The non-holonomic constraint of a wheeled vehicle (off by default: aircraft slip sideways).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NhcConfig {
    pub enabled: bool,
    /// The point without sideways or vertical motion (middle of the rear axle), body frame from the
    /// IMU [m].
    pub point_b_m: Vector3<f64>,
    /// Measurement σ sideways and vertical [m/s]: what suspension, tyre slip and road bumps allow.
    pub std_mps: [f64; 2],
    /// … plus the body rate times this [m]: the uncertainty of `point_b_m` in turns.
    pub point_uncertainty_m: f64,
    /// Update period [s].
    pub period_s: f64,
    /// Applied above this speed only [m/s] (standing still is the zero-velocity update's).
    pub min_speed_mps: f64,
}

impl Default for NhcConfig {
    fn default() -> Self {
        NhcConfig {
            enabled: false,
            point_b_m: Vector3::zeros(),
            std_mps: [0.2, 0.2],
            point_uncertainty_m: 1.0,
            period_s: 0.2,
            min_speed_mps: 1.0,
        }
    }
}

/// The speed from which the time-offset state switches itself on by default [m/s].
pub const TIME_OFFSET_FROM_SPEED_MPS: f64 = 5.0;

/// Optional filter states that estimate the installation in flight: the time offset switches itself
/// on once the vehicle moves fast enough to show it (by default); the lever arm is off by default.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibStates {
    /// Estimate the GNSS–IMU time offset left after the configured and estimated latency from the
    /// start.
    pub time_offset: bool,
    /// Otherwise, switch the time-offset state on once the filter's horizontal speed reaches this
    /// [m/s] (`None`: never), unless the velocity random walk in force (spec or measured vibration)
    /// exceeds 2 m/s/√h. Below that speed a timing error of 0.1 s is centimetres, which GNSS noise
    /// and a walker's sideslip hide, while in a tight turn it trades against the heading (a·δt
    /// against v·δψ); above it every turn and speed change shows it.
    pub time_offset_from_speed_mps: Option<f64>,
    /// Estimate a correction to the configured antenna lever arm.
    pub lever_arm: bool,
    /// Initial 1-σ of the time offset [s] and of the lever-arm correction per axis [m].
    pub time_offset_sigma_s: f64,
    pub lever_arm_sigma_m: f64,
    /// Random-walk densities [s/√s], [m/√s].
    pub time_offset_rw: f64,
    pub lever_arm_rw: f64,
}

impl CalibStates {
    /// Whether the filter carries the calibration block (from the start or switched on later).
    pub fn any(&self) -> bool {
        self.time_offset || self.time_offset_from_speed_mps.is_some() || self.lever_arm
    }
}

impl Default for CalibStates {
    fn default() -> Self {
        CalibStates {
            time_offset: false,
            time_offset_from_speed_mps: Some(TIME_OFFSET_FROM_SPEED_MPS),
            lever_arm: false,
            // A receiver pipeline or a USB adapter adds up to ~0.2 s; an installer's tape measure
            // is good to a few decimetres.
            time_offset_sigma_s: 0.1,
            lever_arm_sigma_m: 0.3,
            time_offset_rw: (1e-6f64 / 60.0).sqrt(),
            lever_arm_rw: (1e-6f64 / 60.0).sqrt(),
        }
    }
}

/// The calibration states' estimate, as published: the total time offset and lever arm in force.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CalibEstimate {
    /// The state's time offset: a fix applied at t describes t − this [s].
    pub time_offset_s: f64,
    pub std_time_offset_s: f64,
    /// Configured lever arm plus the state's correction, body frame [m].
    pub lever_arm_b: Vector3<f64>,
    pub std_lever_arm_m: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EngineConfig {
    pub imu: ImuSpec,
    /// 21 states (gyro and accelerometer scale factors) instead of 15.
    pub scale_factor_states: bool,
    /// Covariance propagation period [s].
    pub cov_interval_s: f64,
    /// Record what a backward (RTS) pass needs (post-processing; `Engine::finish_smoother`).
    pub smoother: bool,
    /// χ² gate probability.
    pub gate_prob: f64,
    pub gnss: GnssUse,
    pub init: InitConfig,
    pub zupt: ZuptConfig,
    pub nhc: NhcConfig,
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
    /// Time-offset and lever-arm states.
    pub calib: CalibStates,
}

impl EngineConfig {
    /// Defaults for a given IMU; level start, known heading.
    pub fn new(imu: ImuSpec, yaw: YawInit) -> Self {
        EngineConfig {
            imu,
            scale_factor_states: false,
            cov_interval_s: 0.05,
            smoother: false,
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
                consider_correlated: true,
            },
            init: InitConfig {
                method: InitMethod::Level(yaw),
                level_time_s: 2.0,
                level_gyro_bias: true,
                level_accel_check: true,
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
            nhc: NhcConfig::default(),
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
            calib: CalibStates::default(),
        }
    }
}

/// The solution at one IMU time.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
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
    /// The adaptation in force: last fading factor, GNSS noise scales.
    pub noise: NoiseScales,
    /// (filter run, IMU step) when the engine records for the smoother (`EngineConfig::smoother`).
    pub filter_step: Option<(u32, u64)>,
    /// The calibration states, when the filter has them and is running.
    pub calib: Option<CalibEstimate>,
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
    /// Non-holonomic constraint updates.
    pub nhc_accepted: u64,
    pub nhc_rejected: u64,
    /// Times the time-offset state switched itself on (`calib.time_offset_from_speed_mps`).
    pub time_offset_started: u64,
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
    /// Heading episodes the audit judged, and the largest heading scale it reached.
    pub heading_audits: u64,
    pub max_heading_scale: f64,
    /// Times a significant heading drift over a straight raised the vertical gyro bias' variance
    /// to the rate it implies (src/nav/adapt.rs, the heading audit).
    #[serde(default)]
    pub heading_bias_floors: u64,
    /// Starts without a stationary period.
    pub motion_starts: u64,
    /// Times the heading bank was run again with its fixes placed by the offset between the time
    /// bases (`engine/bank_log.rs`).
    pub bank_replays: u64,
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
