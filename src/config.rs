//! The node/replay configuration file (TOML, human units) → typed, validated configuration (SI).
//! Every table and key is optional; the defaults are listed in `config/default.toml`.

use crate::nav::align::aligner::{AlignConfig, AlignMethod, MonitorConfig};
use crate::nav::align::gsf::GsfConfig;
use crate::nav::align::sincos::SinCosConfig;
use crate::nav::earth::Geodetic;
use crate::nav::engine::{
    EngineConfig, GivenState, GnssUse, InitConfig, InitMethod, YawInit, ZuptConfig,
};
use crate::nav::eskf::InitialSigma;
use crate::nav::imu_spec::{ImuSpec, ImuSpecConfig, SpecError};
use crate::nav::rotation::quat_from_euler;
use crate::replay::ReplayOptions;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("config [imu]: {0}")]
    Imu(#[from] SpecError),
    #[error("config: {0}")]
    Invalid(String),
    #[error("reading config {0}: {1}")]
    Io(String, std::io::Error),
}

fn invalid<T>(msg: impl Into<String>) -> Result<T, ConfigError> {
    Err(ConfigError::Invalid(msg.into()))
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Mounting {
    /// Orientation of the IMU case in the body frame, ZYX (roll, pitch, yaw) [deg]: the rotation that
    /// takes IMU axes to body axes.
    pub imu_rpy_deg: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Timing {
    /// Added to every IMU time stamp [s] (negative when samples arrive late).
    pub imu_offset_s: f64,
    /// Added to every GNSS time stamp [s].
    pub gnss_offset_s: f64,
    /// Window of the IMU sample-clock fit [s]; 0 uses the stamps as they are. Turn it on for logs whose
    /// stamps are receive times or coarse counters (see src/sensors/clock.rs).
    pub imu_clock_window_s: f64,
    /// The IMU's output data rate [Hz] for the clock fit; 0 estimates it from the first intervals.
    pub imu_rate_hz: f64,
    /// Centred smoothing of the IMU stamps over ± this many samples (0: off): a local line fit that
    /// removes stamp quantization at the cost of that many samples of delay.
    pub imu_stamp_smoothing: usize,
    /// Estimate the IMU's latency against GNSS in flight, and correct it (src/nav/timing.rs).
    pub estimate_imu_latency: bool,
    /// Estimate the GNSS velocity's time of validity in flight; it replaces
    /// `gnss.velocity_time_offset_s` once determined.
    pub estimate_velocity_offset: bool,
}

impl Default for Timing {
    fn default() -> Self {
        let t = crate::nav::timing::TimingConfig::default();
        Timing {
            imu_offset_s: 0.0,
            gnss_offset_s: 0.0,
            imu_clock_window_s: 0.0,
            imu_rate_hz: 0.0,
            imu_stamp_smoothing: 0,
            estimate_imu_latency: t.imu_latency,
            estimate_velocity_offset: t.velocity_offset,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssSection {
    /// Antenna position in the body frame, from the IMU [m].
    pub lever_arm_b_m: [f64; 3],
    pub use_position: bool,
    pub use_velocity: bool,
    pub default_std_pos_m: [f64; 3],
    pub default_std_vel_mps: [f64; 3],
    pub std_scale: f64,
    pub min_std_pos_m: f64,
    pub min_std_vel_mps: f64,
    pub max_lag_s: f64,
    /// Time of validity of the velocity relative to the fix stamp [s] (negative: it describes an
    /// earlier instant, as a velocity averaged over the last epoch interval does).
    pub velocity_time_offset_s: f64,
    /// Add the variance of the position error that the receiver's velocity shows to be correlated
    /// over seconds to the published position σ.
    pub consider_correlated: bool,
}

impl Default for GnssSection {
    fn default() -> Self {
        let d = EngineConfig::new(
            ImuSpec::perfect(),
            YawInit::Given {
                yaw_rad: 0.0,
                sigma_rad: 0.0,
            },
        )
        .gnss;
        GnssSection {
            lever_arm_b_m: [0.0; 3],
            use_position: d.use_position,
            use_velocity: d.use_velocity,
            default_std_pos_m: d.default_std_pos_ned_m.into(),
            default_std_vel_mps: d.default_std_v_n_mps.into(),
            std_scale: d.std_scale,
            min_std_pos_m: d.min_std_pos_m,
            min_std_vel_mps: d.min_std_vel_mps,
            max_lag_s: d.max_lag_s,
            velocity_time_offset_s: d.velocity_time_offset_s,
            consider_correlated: d.consider_correlated,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterSection {
    /// 15 (position, velocity, attitude, biases) or 21 (+ scale factors).
    pub states: usize,
    pub cov_interval_s: f64,
    pub gate_probability: f64,
    pub reset_after_s: f64,
    pub coast_after_s: f64,
    pub degraded_after_s: f64,
    pub degraded_std_m: f64,
    pub max_imu_gap_s: f64,
    pub reinit_after_gap_s: f64,
    pub max_gnss_lead_s: f64,
    /// Estimate the GNSS–IMU time offset as a filter state (src/nav/eskf.rs, the calibration block):
    /// what the timing offsets and estimators leave [s]; its σ goes into the solution.
    pub time_offset_state: bool,
    /// Otherwise switch that state on by itself once the filter moves at `time_offset_state_speed_mps`
    /// (the default: below it the offset is not observable; src/nav/engine/config.rs, `CalibStates`).
    pub time_offset_state_auto: bool,
    pub time_offset_state_speed_mps: f64,
    /// Its initial 1-σ [s].
    pub time_offset_sigma_s: f64,
    /// Estimate a correction to `gnss.lever_arm_b_m` as filter states.
    pub lever_arm_state: bool,
    /// Its initial 1-σ per axis [m].
    pub lever_arm_sigma_m: f64,
}

impl Default for FilterSection {
    fn default() -> Self {
        let d = EngineConfig::new(
            ImuSpec::perfect(),
            YawInit::Given {
                yaw_rad: 0.0,
                sigma_rad: 0.0,
            },
        );
        FilterSection {
            states: 15,
            cov_interval_s: d.cov_interval_s,
            gate_probability: d.gate_prob,
            reset_after_s: d.reset_after_s,
            coast_after_s: d.coast_after_s,
            degraded_after_s: d.degraded_after_s,
            degraded_std_m: d.degraded_std_m,
            max_imu_gap_s: d.max_imu_gap_s,
            reinit_after_gap_s: d.reinit_after_gap_s,
            max_gnss_lead_s: d.max_gnss_lead_s,
            time_offset_state: d.calib.time_offset,
            time_offset_state_auto: d.calib.time_offset_from_speed_mps.is_some(),
            time_offset_state_speed_mps: d
                .calib
                .time_offset_from_speed_mps
                .unwrap_or(crate::nav::engine::TIME_OFFSET_FROM_SPEED_MPS),
            time_offset_sigma_s: d.calib.time_offset_sigma_s,
            lever_arm_state: d.calib.lever_arm,
            lever_arm_sigma_m: d.calib.lever_arm_sigma_m,
        }
    }
}

/// The heading source: a number [deg], "course" or "unknown".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum YawSetting {
    Deg(f64),
    Word(String),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitSection {
    /// "level" (static levelling + GNSS position) or "given" (the state below).
    pub method: String,
    pub level_time_s: f64,
    pub level_gyro_bias: bool,
    /// Widen the accelerometer bias σ when the stationary |f| − γ contradicts the spec.
    pub level_accel_check: bool,
    /// Initial heading: "unknown" (align in motion, see `[align]`), degrees, or "course" (the GNSS
    /// course once faster than `course_min_speed_mps`: vehicles without sideslip only).
    #[serde(alias = "yaw")]
    pub initial_yaw: YawSetting,
    pub yaw_sigma_deg: f64,
    pub course_min_speed_mps: f64,
    pub tilt_sigma_deg: f64,
    pub vel_sigma_mps: f64,
    pub pos_sigma_min_m: f64,
    /// No stationary period for this long → start in motion, tilt σ `motion_tilt_sigma_deg`.
    pub motion_start_after_s: f64,
    pub motion_tilt_sigma_deg: f64,
    // The state for method = "given".
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
    pub vel_ned_mps: [f64; 3],
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub pos_sigma_m: f64,
}

impl Default for InitSection {
    fn default() -> Self {
        InitSection {
            method: "level".into(),
            level_time_s: 2.0,
            level_gyro_bias: true,
            level_accel_check: true,
            initial_yaw: YawSetting::Word("unknown".into()),
            yaw_sigma_deg: 5.0,
            course_min_speed_mps: 3.0,
            tilt_sigma_deg: 0.5,
            vel_sigma_mps: 0.2,
            pos_sigma_min_m: 0.1,
            motion_start_after_s: 20.0,
            motion_tilt_sigma_deg: 10.0,
            lat_deg: 0.0,
            lon_deg: 0.0,
            alt_m: 0.0,
            vel_ned_mps: [0.0; 3],
            roll_deg: 0.0,
            pitch_deg: 0.0,
            pos_sigma_m: 5.0,
        }
    }
}

/// Alignment from an unknown heading.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlignSection {
    /// "gsf" (the Gaussian-sum yaw estimator bank) or "sincos" (the seed's large-heading filter).
    pub method: String,
    /// Number of yaw hypotheses of the bank.
    pub hypotheses: usize,
    /// Horizontal acceleration noise of the hypotheses' velocity prediction [m/s²].
    pub accel_noise_mps2: f64,
    /// Yaw-rate noise of the hypotheses [°/s].
    pub gyro_noise_dps: f64,
    /// Tilt correction gain of the hypotheses' AHRS [1/s].
    pub tilt_gain: f64,
    /// Share of the velocity noise implied by each hypothesis' tilt disagreement (0: off).
    pub tilt_noise_factor: f64,
    /// Hand-over: the composite σ below this …
    pub handover_std_deg: f64,
    /// … for this long …
    pub handover_hold_s: f64,
    /// … with the composite yaw moving less than this.
    pub handover_max_drift_deg: f64,
    /// The main filter's heading σ at hand-over, in composite σ.
    pub handover_sigma_scale: f64,
    /// Centre of the hypothesis spread / the sin/cos filter's first guess [deg].
    pub yaw_guess_deg: f64,
    /// Watch the main filter's heading with the bank after hand-over.
    pub monitor: bool,
    pub disagree_deg: f64,
    pub disagree_hold_s: f64,
    pub sideslip_max_deg: f64,
    pub sideslip_min_speed_mps: f64,
    pub sideslip_hold_s: f64,
    pub vel_reject_streak: u32,
    /// sin/cos: coarse → fine below this σ of the heading [deg].
    pub sincos_fine_below_deg: f64,
    /// sin/cos: fine → small-angle filter below this σ [deg].
    pub sincos_small_angle_below_deg: f64,
    /// sin/cos: also fuse GNSS velocity (the seed fused position only).
    pub sincos_use_velocity: bool,
}

impl Default for AlignSection {
    fn default() -> Self {
        let a = AlignConfig::default();
        AlignSection {
            method: "gsf".into(),
            hypotheses: a.gsf.n_models,
            accel_noise_mps2: a.gsf.accel_noise_mps2,
            gyro_noise_dps: a.gsf.gyro_noise_radps.to_degrees(),
            tilt_gain: a.gsf.tilt_gain,
            tilt_noise_factor: a.gsf.tilt_noise_factor,
            // Degrees written as in the file (a radian round trip is not exact).
            handover_std_deg: 3.0,
            handover_hold_s: a.handover_hold_s,
            handover_max_drift_deg: 2.0,
            handover_sigma_scale: a.handover_sigma_scale,
            yaw_guess_deg: 0.0,
            monitor: a.monitor.enabled,
            disagree_deg: 10.0,
            disagree_hold_s: a.monitor.disagree_hold_s,
            sideslip_max_deg: 60.0,
            sideslip_min_speed_mps: a.monitor.sideslip_min_speed_mps,
            sideslip_hold_s: a.monitor.sideslip_hold_s,
            vel_reject_streak: a.monitor.vel_reject_streak,
            sincos_fine_below_deg: a.sincos.fine_below_deg,
            sincos_small_angle_below_deg: a.sincos.small_angle_below_deg,
            sincos_use_velocity: a.sincos.use_velocity,
        }
    }
}

impl AlignSection {
    pub fn to_align(&self) -> Result<AlignConfig, ConfigError> {
        let method = match self.method.as_str() {
            "gsf" => AlignMethod::Gsf,
            "sincos" => AlignMethod::SinCos,
            m => {
                return invalid(format!(
                    "align.method must be \"gsf\" or \"sincos\", got \"{m}\""
                ));
            }
        };
        if !(2..=64).contains(&self.hypotheses) {
            return invalid("align.hypotheses must be 2…64");
        }
        let d = AlignConfig::default();
        Ok(AlignConfig {
            method,
            gsf: GsfConfig {
                n_models: self.hypotheses,
                accel_noise_mps2: positive("align.accel_noise_mps2", self.accel_noise_mps2)?,
                gyro_noise_radps: positive("align.gyro_noise_dps", self.gyro_noise_dps)?
                    .to_radians(),
                tilt_gain: positive("align.tilt_gain", self.tilt_gain)?,
                tilt_noise_factor: if self.tilt_noise_factor >= 0.0
                    && self.tilt_noise_factor.is_finite()
                {
                    self.tilt_noise_factor
                } else {
                    return invalid("align.tilt_noise_factor must be ≥ 0");
                },
                ..d.gsf
            },
            sincos: SinCosConfig {
                fine_below_deg: positive(
                    "align.sincos_fine_below_deg",
                    self.sincos_fine_below_deg,
                )?,
                small_angle_below_deg: positive(
                    "align.sincos_small_angle_below_deg",
                    self.sincos_small_angle_below_deg,
                )?,
                use_velocity: self.sincos_use_velocity,
                ..d.sincos
            },
            yaw_guess_rad: if self.yaw_guess_deg.is_finite() {
                self.yaw_guess_deg.to_radians()
            } else {
                return invalid("align.yaw_guess_deg must be finite");
            },
            handover_std_rad: positive("align.handover_std_deg", self.handover_std_deg)?
                .to_radians(),
            handover_hold_s: positive("align.handover_hold_s", self.handover_hold_s)?,
            handover_max_drift_rad: positive(
                "align.handover_max_drift_deg",
                self.handover_max_drift_deg,
            )?
            .to_radians(),
            handover_sigma_scale: positive(
                "align.handover_sigma_scale",
                self.handover_sigma_scale,
            )?,
            tilt_sigma_rad: d.tilt_sigma_rad,
            monitor: MonitorConfig {
                enabled: self.monitor,
                disagree_rad: positive("align.disagree_deg", self.disagree_deg)?.to_radians(),
                disagree_hold_s: positive("align.disagree_hold_s", self.disagree_hold_s)?,
                sideslip_max_rad: positive("align.sideslip_max_deg", self.sideslip_max_deg)?
                    .to_radians(),
                sideslip_min_speed_mps: positive(
                    "align.sideslip_min_speed_mps",
                    self.sideslip_min_speed_mps,
                )?,
                sideslip_hold_s: positive("align.sideslip_hold_s", self.sideslip_hold_s)?,
                vel_reject_streak: self.vel_reject_streak.max(1),
            },
        })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZuptSection {
    pub enabled: bool,
    pub window_s: f64,
    pub max_accel_std_mps2: f64,
    pub max_gyro_dps: f64,
    pub std_mps: f64,
    pub period_s: f64,
}

impl Default for ZuptSection {
    fn default() -> Self {
        ZuptSection {
            enabled: false,
            window_s: 0.5,
            max_accel_std_mps2: 0.05,
            max_gyro_dps: 0.5,
            std_mps: 0.02,
            period_s: 0.1,
        }
    }
}

/// A wheeled vehicle's non-holonomic constraint (src/nav/engine/updates.rs): on for cars and other
/// vehicles that roll without slipping sideways, never for aircraft.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NhcSection {
    pub enabled: bool,
    /// The point that does not slip (middle of the rear axle), body frame from the IMU [m].
    pub point_b_m: [f64; 3],
    /// σ of the sideways and the vertical velocity there [m/s].
    pub std_lateral_mps: f64,
    pub std_vertical_mps: f64,
    /// How far off `point_b_m` may be [m]: the σ grows by the body rate times this.
    pub point_uncertainty_m: f64,
    pub period_s: f64,
    pub min_speed_mps: f64,
}

impl Default for NhcSection {
    fn default() -> Self {
        let d = crate::nav::engine::NhcConfig::default();
        NhcSection {
            enabled: d.enabled,
            point_b_m: d.point_b_m.into(),
            std_lateral_mps: d.std_mps[0],
            std_vertical_mps: d.std_mps[1],
            point_uncertainty_m: d.point_uncertainty_m,
            period_s: d.period_s,
            min_speed_mps: d.min_speed_mps,
        }
    }
}

/// Keeping the filter honest under a wrong IMU model (src/nav/adapt.rs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptSection {
    /// Floor the process noise at the white noise measured on the IMU stream.
    pub vibration_floor: bool,
    /// The measurement: blocks of this length …
    pub vibration_block_s: f64,
    /// … the largest of this many.
    pub vibration_blocks: usize,
    /// Share of the measured density² used as the floor, gyro and accelerometer.
    pub vibration_gyro_factor: f64,
    pub vibration_accel_factor: f64,
    /// Innovation-based scaling of the process / GNSS noise.
    pub adaptive: bool,
    pub window: usize,
    pub max_scale: f64,
    /// Consecutive rejected fixes, agreeing with each other, that mean divergence …
    pub diverge_epochs: u32,
    /// … spanning at least this long.
    pub diverge_min_s: f64,
    /// The heading audit: the gyro's process noise scaled by how much larger the heading's
    /// corrections in turns are than its σ allowed (src/nav/adapt.rs) …
    pub heading_audit: bool,
    /// … over episodes of at most this long [s] …
    pub heading_window_s: f64,
    /// … each ending when the updates removed this share of the heading variance …
    pub heading_observed_share: f64,
    /// … averaged over this many episodes; and a significant drift over a straight raises the
    /// vertical gyro bias' variance to the rate it implies.
    pub heading_episodes: usize,
    pub heading_bias_floor: bool,
}

impl Default for AdaptSection {
    fn default() -> Self {
        let v = crate::nav::adapt::VibrationConfig::default();
        let a = crate::nav::adapt::AdaptConfig::default();
        AdaptSection {
            vibration_floor: v.enabled,
            vibration_block_s: v.block_s,
            vibration_blocks: v.blocks,
            vibration_gyro_factor: v.gyro_factor,
            vibration_accel_factor: v.accel_factor,
            adaptive: a.enabled,
            window: a.window,
            max_scale: a.max_scale,
            diverge_epochs: a.diverge_epochs,
            diverge_min_s: a.diverge_min_s,
            heading_audit: a.heading_audit,
            heading_window_s: a.heading_window_s,
            heading_observed_share: a.heading_observed_share,
            heading_episodes: a.heading_episodes,
            heading_bias_floor: a.heading_bias_floor,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputSection {
    /// Solution rows per second written by replay (0: every IMU sample).
    pub rate_hz: f64,
}

impl Default for OutputSection {
    fn default() -> Self {
        OutputSection { rate_hz: 0.0 }
    }
}

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// IMU error specification; the mid-grade MEMS when absent.
    pub imu: Option<ImuSpecConfig>,
    pub mounting: Mounting,
    pub timing: Timing,
    pub gnss: GnssSection,
    pub filter: FilterSection,
    pub init: InitSection,
    pub align: AlignSection,
    pub zupt: ZuptSection,
    pub nhc: NhcSection,
    pub adapt: AdaptSection,
    pub output: OutputSection,
}

fn finite3(name: &str, v: &[f64; 3]) -> Result<Vector3<f64>, ConfigError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(Vector3::from(*v))
    } else {
        invalid(format!("{name} must be finite"))
    }
}

fn positive(name: &str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        invalid(format!("{name} must be positive, got {v}"))
    }
}

impl Config {
    pub fn from_toml(text: &str) -> Result<Config, ConfigError> {
        let c: Config = toml::from_str(text)?;
        c.to_engine()?;
        Ok(c)
    }

    pub fn load(path: &std::path::Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::Io(path.display().to_string(), e))?;
        Config::from_toml(&text)
    }

    pub fn imu_spec(&self) -> Result<ImuSpec, ConfigError> {
        match &self.imu {
            None => Ok(ImuSpec::mems_default()),
            Some(c) => Ok(c.to_spec()?),
        }
    }

    /// Validates and converts to the engine's SI configuration.
    pub fn to_engine(&self) -> Result<EngineConfig, ConfigError> {
        self.replay_options()?;
        let spec = self.imu_spec()?;
        let i = &self.init;
        let yaw_sigma = positive("init.yaw_sigma_deg", i.yaw_sigma_deg)?.to_radians();
        let align = self.align.to_align()?;
        let yaw = match &i.initial_yaw {
            YawSetting::Deg(d) if d.is_finite() => YawInit::Given {
                yaw_rad: d.to_radians(),
                sigma_rad: yaw_sigma,
            },
            YawSetting::Word(w) if w == "course" => YawInit::GnssCourse {
                min_speed_mps: positive("init.course_min_speed_mps", i.course_min_speed_mps)?,
                sigma_rad: yaw_sigma,
            },
            YawSetting::Word(w) if w == "unknown" => YawInit::Unknown(align),
            other => {
                return invalid(format!(
                    "init.initial_yaw must be \"unknown\", degrees or \"course\", got {other:?}"
                ));
            }
        };
        let mut e = EngineConfig::new(spec, yaw);
        let f = &self.filter;
        e.scale_factor_states = match f.states {
            15 => false,
            21 => true,
            n => return invalid(format!("filter.states must be 15 or 21, got {n}")),
        };
        e.cov_interval_s = positive("filter.cov_interval_s", f.cov_interval_s)?;
        if !(f.gate_probability > 0.5 && f.gate_probability < 1.0) {
            return invalid("filter.gate_probability must be in (0.5, 1)");
        }
        e.gate_prob = f.gate_probability;
        e.reset_after_s = positive("filter.reset_after_s", f.reset_after_s)?;
        e.coast_after_s = positive("filter.coast_after_s", f.coast_after_s)?;
        e.degraded_after_s = positive("filter.degraded_after_s", f.degraded_after_s)?;
        e.degraded_std_m = positive("filter.degraded_std_m", f.degraded_std_m)?;
        e.max_imu_gap_s = positive("filter.max_imu_gap_s", f.max_imu_gap_s)?;
        e.reinit_after_gap_s = positive("filter.reinit_after_gap_s", f.reinit_after_gap_s)?;
        if e.reinit_after_gap_s < e.max_imu_gap_s {
            return invalid("filter.reinit_after_gap_s must be ≥ filter.max_imu_gap_s");
        }
        e.max_gnss_lead_s = positive("filter.max_gnss_lead_s", f.max_gnss_lead_s)?;
        e.calib.time_offset = f.time_offset_state;
        e.calib.time_offset_from_speed_mps = if f.time_offset_state_auto {
            Some(positive(
                "filter.time_offset_state_speed_mps",
                f.time_offset_state_speed_mps,
            )?)
        } else {
            None
        };
        e.calib.lever_arm = f.lever_arm_state;
        e.calib.time_offset_sigma_s =
            positive("filter.time_offset_sigma_s", f.time_offset_sigma_s)?;
        e.calib.lever_arm_sigma_m = positive("filter.lever_arm_sigma_m", f.lever_arm_sigma_m)?;
        e.timing = crate::nav::timing::TimingConfig {
            imu_latency: self.timing.estimate_imu_latency,
            velocity_offset: self.timing.estimate_velocity_offset,
            ..Default::default()
        };
        let ad = &self.adapt;
        let factor = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(v)
            } else {
                invalid(format!("{name} must be ≥ 0, got {v}"))
            }
        };
        e.vibration = crate::nav::adapt::VibrationConfig {
            enabled: ad.vibration_floor,
            block_s: positive("adapt.vibration_block_s", ad.vibration_block_s)?,
            blocks: ad.vibration_blocks.max(1),
            gyro_factor: factor("adapt.vibration_gyro_factor", ad.vibration_gyro_factor)?,
            accel_factor: factor("adapt.vibration_accel_factor", ad.vibration_accel_factor)?,
        };
        if !(ad.max_scale >= 1.0 && ad.max_scale.is_finite()) {
            return invalid("adapt.max_scale must be ≥ 1");
        }
        e.adapt = crate::nav::adapt::AdaptConfig {
            enabled: ad.adaptive,
            window: ad.window.max(2),
            max_scale: ad.max_scale,
            diverge_epochs: ad.diverge_epochs.max(2),
            diverge_min_s: if ad.diverge_min_s >= 0.0 && ad.diverge_min_s.is_finite() {
                ad.diverge_min_s
            } else {
                return invalid("adapt.diverge_min_s must be ≥ 0");
            },
            heading_audit: ad.heading_audit,
            heading_window_s: positive("adapt.heading_window_s", ad.heading_window_s)?,
            heading_observed_share: if ad.heading_observed_share > 0.0
                && ad.heading_observed_share < 1.0
            {
                ad.heading_observed_share
            } else {
                return invalid(format!(
                    "adapt.heading_observed_share must be between 0 and 1 (exclusive), got {}",
                    ad.heading_observed_share
                ));
            },
            heading_episodes: ad.heading_episodes.max(1),
            heading_bias_floor: ad.heading_bias_floor,
            ..Default::default()
        };
        let g = &self.gnss;
        e.gnss = GnssUse {
            lever_arm_b: finite3("gnss.lever_arm_b_m", &g.lever_arm_b_m)?,
            use_position: g.use_position,
            use_velocity: g.use_velocity,
            default_std_pos_ned_m: finite3("gnss.default_std_pos_m", &g.default_std_pos_m)?
                .map(|v| v.max(1e-4)),
            default_std_v_n_mps: finite3("gnss.default_std_vel_mps", &g.default_std_vel_mps)?
                .map(|v| v.max(1e-4)),
            std_scale: positive("gnss.std_scale", g.std_scale)?,
            min_std_pos_m: positive("gnss.min_std_pos_m", g.min_std_pos_m)?,
            min_std_vel_mps: positive("gnss.min_std_vel_mps", g.min_std_vel_mps)?,
            max_lag_s: if g.max_lag_s >= 0.0 && g.max_lag_s.is_finite() {
                g.max_lag_s
            } else {
                return invalid("gnss.max_lag_s must be ≥ 0");
            },
            velocity_time_offset_s: if g.velocity_time_offset_s.is_finite()
                && g.velocity_time_offset_s.abs() <= 1.0
            {
                g.velocity_time_offset_s
            } else {
                return invalid("gnss.velocity_time_offset_s must be within ±1 s");
            },
            consider_correlated: g.consider_correlated,
        };
        let method = match i.method.as_str() {
            "level" => InitMethod::Level(yaw),
            "given" => {
                let YawInit::Given { yaw_rad, sigma_rad } = yaw else {
                    return invalid("init.method = \"given\" needs init.initial_yaw in degrees");
                };
                let pos = Geodetic::from_deg(i.lat_deg, i.lon_deg, i.alt_m);
                if !pos.is_finite() || i.lat_deg.abs() > 90.0 {
                    return invalid("init position must be a valid latitude/longitude/height");
                }
                let tilt = positive("init.tilt_sigma_deg", i.tilt_sigma_deg)?.to_radians();
                InitMethod::Given(GivenState {
                    pos,
                    v_n: finite3("init.vel_ned_mps", &i.vel_ned_mps)?,
                    q_nb: quat_from_euler(
                        i.roll_deg.to_radians(),
                        i.pitch_deg.to_radians(),
                        yaw_rad,
                    ),
                    sigma: InitialSigma {
                        pos_ned_m: Vector3::repeat(positive("init.pos_sigma_m", i.pos_sigma_m)?),
                        vel_ned_mps: Vector3::repeat(positive(
                            "init.vel_sigma_mps",
                            i.vel_sigma_mps,
                        )?),
                        att_rad: Vector3::new(tilt, tilt, sigma_rad),
                        gyro_bias: Vector3::from(spec.initial_bias_sigma_axes().0),
                        accel_bias: Vector3::from(spec.initial_bias_sigma_axes().1),
                        gyro_scale: spec.gyro_scale_sigma,
                        accel_scale: spec.accel_scale_sigma,
                    },
                })
            }
            m => {
                return invalid(format!(
                    "init.method must be \"level\" or \"given\", got \"{m}\""
                ));
            }
        };
        e.init = InitConfig {
            method,
            level_time_s: positive("init.level_time_s", i.level_time_s)?,
            level_gyro_bias: i.level_gyro_bias,
            level_accel_check: i.level_accel_check,
            vel_sigma_mps: positive("init.vel_sigma_mps", i.vel_sigma_mps)?,
            pos_sigma_min_m: positive("init.pos_sigma_min_m", i.pos_sigma_min_m)?,
            tilt_sigma_rad: positive("init.tilt_sigma_deg", i.tilt_sigma_deg)?.to_radians(),
            motion_start_after_s: positive("init.motion_start_after_s", i.motion_start_after_s)?,
            motion_tilt_sigma_rad: positive("init.motion_tilt_sigma_deg", i.motion_tilt_sigma_deg)?
                .to_radians(),
        };
        let z = &self.zupt;
        e.zupt = ZuptConfig {
            enabled: z.enabled,
            window_s: positive("zupt.window_s", z.window_s)?,
            max_accel_std_mps2: positive("zupt.max_accel_std_mps2", z.max_accel_std_mps2)?,
            max_gyro_radps: positive("zupt.max_gyro_dps", z.max_gyro_dps)?.to_radians(),
            std_mps: positive("zupt.std_mps", z.std_mps)?,
            period_s: positive("zupt.period_s", z.period_s)?,
        };
        let n = &self.nhc;
        if !(n.point_uncertainty_m >= 0.0 && n.point_uncertainty_m.is_finite()) {
            return invalid("nhc.point_uncertainty_m must be ≥ 0");
        }
        if !(n.min_speed_mps >= 0.0 && n.min_speed_mps.is_finite()) {
            return invalid("nhc.min_speed_mps must be ≥ 0");
        }
        e.nhc = crate::nav::engine::NhcConfig {
            enabled: n.enabled,
            point_b_m: finite3("nhc.point_b_m", &n.point_b_m)?,
            std_mps: [
                positive("nhc.std_lateral_mps", n.std_lateral_mps)?,
                positive("nhc.std_vertical_mps", n.std_vertical_mps)?,
            ],
            point_uncertainty_m: n.point_uncertainty_m,
            period_s: positive("nhc.period_s", n.period_s)?,
            min_speed_mps: n.min_speed_mps,
        };
        Ok(e)
    }

    /// Whether the filter has the calibration states (the solution CSV then has their columns).
    pub fn calibration_states(&self) -> bool {
        self.filter.time_offset_state || self.filter.lever_arm_state
    }

    /// The replay's mounting and timing.
    pub fn replay_options(&self) -> Result<ReplayOptions, ConfigError> {
        let m = &self.mounting;
        let r = finite3("mounting.imu_rpy_deg", &m.imu_rpy_deg)?;
        let t = &self.timing;
        if !t.imu_offset_s.is_finite() || !t.gnss_offset_s.is_finite() {
            return invalid("timing offsets must be finite");
        }
        if !(t.imu_clock_window_s >= 0.0 && t.imu_clock_window_s.is_finite()) {
            return invalid("timing.imu_clock_window_s must be ≥ 0");
        }
        if !(t.imu_rate_hz >= 0.0 && t.imu_rate_hz.is_finite()) {
            return invalid("timing.imu_rate_hz must be ≥ 0");
        }
        let c_bs = quat_from_euler(r.x.to_radians(), r.y.to_radians(), r.z.to_radians())
            .to_rotation_matrix()
            .into_inner();
        Ok(ReplayOptions {
            c_bs,
            imu_time_offset_s: t.imu_offset_s,
            gnss_time_offset_s: t.gnss_offset_s,
            imu_clock: crate::sensors::clock::ClockFitConfig {
                window_s: t.imu_clock_window_s,
                nominal_period_s: if t.imu_rate_hz > 0.0 {
                    1.0 / t.imu_rate_hz
                } else {
                    0.0
                },
                ..Default::default()
            },
            imu_stamp_smoothing: t.imu_stamp_smoothing,
            // Fixes go to the engine early enough for any velocity time of validity and IMU latency
            // the engine may estimate (it queues them to their time).
            gnss_lead_s: (-self.gnss.velocity_time_offset_s).max(0.0).max(
                if self.timing.estimate_imu_latency || self.timing.estimate_velocity_offset {
                    0.5
                } else {
                    0.0
                },
            ),
            ..Default::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_config_is_valid_and_bad_values_are_named() {
        let c = Config::from_toml("").unwrap();
        assert!(c.to_engine().is_ok());
        let e = Config::from_toml("[filter]\nstates = 17\n").unwrap_err();
        assert!(e.to_string().contains("filter.states"), "{e}");
        let e = Config::from_toml("[gnss]\nstd_scale = -1\n").unwrap_err();
        assert!(e.to_string().contains("gnss.std_scale"), "{e}");
        for bad in [
            "heading_observed_share = 1.0",
            "heading_observed_share = nan",
        ] {
            let e = Config::from_toml(&format!("[adapt]\n{bad}\n")).unwrap_err();
            assert!(
                e.to_string().contains("adapt.heading_observed_share"),
                "{e}"
            );
        }
        let e = Config::from_toml("[adapt]\nheading_window_s = 0\n").unwrap_err();
        assert!(e.to_string().contains("adapt.heading_window_s"), "{e}");
        let e = Config::from_toml("[init]\ninitial_yaw = \"north-ish\"\n").unwrap_err();
        assert!(e.to_string().contains("init.initial_yaw"), "{e}");
        assert!(matches!(
            Config::default().to_engine().unwrap().init.method,
            InitMethod::Level(YawInit::Unknown(_))
        ));
        let e = Config::from_toml("[align]\nmethod = \"magic\"\n").unwrap_err();
        assert!(e.to_string().contains("align.method"), "{e}");
        assert!(Config::from_toml("[nonsense]\nx = 1\n").is_err());
        let c = Config::from_toml("[init]\nyaw = 110.0\n").unwrap();
        assert!(matches!(
            c.to_engine().unwrap().init.method,
            InitMethod::Level(YawInit::Given { .. })
        ));
    }
}

#[cfg(test)]
mod file_tests {
    use super::*;

    #[test]
    fn align_section_defaults_are_the_aligner_defaults() {
        let a = AlignSection::default().to_align().unwrap();
        let d = AlignConfig::default();
        assert!((a.handover_std_rad - d.handover_std_rad).abs() < 1e-12);
        assert!((a.handover_max_drift_rad - d.handover_max_drift_rad).abs() < 1e-12);
        assert!((a.monitor.disagree_rad - d.monitor.disagree_rad).abs() < 1e-12);
        assert!((a.monitor.sideslip_max_rad - d.monitor.sideslip_max_rad).abs() < 1e-12);
        assert!((a.gsf.gyro_noise_radps - d.gsf.gyro_noise_radps).abs() < 1e-12);
        assert_eq!(a.gsf.n_models, d.gsf.n_models);
        assert_eq!(a.method, d.method);
    }

    #[test]
    fn shipped_configs_parse() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
        let default = Config::load(&dir.join("default.toml")).unwrap();
        assert_eq!(
            default,
            Config::default(),
            "config/default.toml must list the real defaults"
        );
        for f in [
            "mems-mid",
            "mems-consumer",
            "vendor-table-example",
            "seed-state-space",
        ] {
            let c = Config::load(&dir.join("imu").join(format!("{f}.toml"))).unwrap();
            assert!(c.imu.is_some(), "{f}");
        }
        let mid = Config::load(&dir.join("imu/mems-mid.toml"))
            .unwrap()
            .imu_spec()
            .unwrap();
        assert_eq!(mid, ImuSpec::mems_mid_grade());
    }
}
