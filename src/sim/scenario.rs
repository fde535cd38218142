//! Scenario files (`config/scenarios/*.toml`): a motion table, the start, and the sensor errors to simulate.
//! The built-in scenarios are those files, embedded in the binary.

use super::errors::{ImuCorruptor, ImuErrorModel, Vibration};
use super::gnss::{self, GnssSimConfig};
use super::motion::{self, MotionError, MotionSetup, Segment, Trajectory};
use crate::nav::gnss::GnssFix;
use crate::nav::imu_spec::{ImuSpec, ImuSpecConfig, SpecError};
use crate::nav::mech::ImuIncrement;
use serde::{Deserialize, Serialize};

/// Expected figures of a flight (checked by the tests against the generated trajectory).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expect {
    pub duration_s: f64,
    pub distance_m: f64,
    pub mean_speed_mps: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    #[serde(default = "default_imu_rate")]
    pub imu_rate_hz: f64,
    /// RK4 steps per IMU interval for the truth.
    #[serde(default = "default_substeps")]
    pub substeps: usize,
    /// Time of the first sample [s] (e.g. a GPS time of week).
    #[serde(default)]
    pub t0_s: f64,
    pub start: MotionSetup,
    /// Rows `[mode, p1, p2, p3, p4, max_time_s]`, angles in degrees, speeds in m/s.
    pub segments: Vec<Vec<f64>>,
    /// IMU errors to simulate (default: the mid-grade MEMS). A `state_space` table is applied exactly
    /// as the seed's discrete model; the other forms through the physical model.
    #[serde(default)]
    pub imu: Option<ImuSpecConfig>,
    #[serde(default)]
    pub gnss: GnssSimConfig,
    /// Time from the flight start over which the vehicle is known to be still (levelling time).
    #[serde(default)]
    pub still_s: f64,
    #[serde(default)]
    pub expect: Option<Expect>,
}

fn default_imu_rate() -> f64 {
    100.0
}
fn default_substeps() -> usize {
    10
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("scenario file: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("scenario motion: {0}")]
    Motion(#[from] MotionError),
    #[error("scenario IMU: {0}")]
    Imu(#[from] SpecError),
    #[error("scenario GNSS: {0}")]
    Gnss(String),
    #[error("unknown scenario '{0}': not a built-in ({names}) and no such file", names = builtin_names())]
    Unknown(String),
    #[error("reading scenario {0}: {1}")]
    Io(String, std::io::Error),
}

/// The built-in scenarios, from `config/scenarios/`.
pub const BUILTIN: &[(&str, &str)] = &[
    (
        "s-turns",
        include_str!("../../config/scenarios/s-turns.toml"),
    ),
    (
        "semicircle",
        include_str!("../../config/scenarios/semicircle.toml"),
    ),
    (
        "straight-steps",
        include_str!("../../config/scenarios/straight-steps.toml"),
    ),
    (
        "lawnmower",
        include_str!("../../config/scenarios/lawnmower.toml"),
    ),
    (
        "no-turn",
        include_str!("../../config/scenarios/no-turn.toml"),
    ),
    ("wind", include_str!("../../config/scenarios/wind.toml")),
    ("hover", include_str!("../../config/scenarios/hover.toml")),
];

/// The names of the built-in scenarios, comma separated.
pub fn builtin_names() -> String {
    BUILTIN
        .iter()
        .map(|(n, _)| *n)
        .collect::<Vec<_>>()
        .join(", ")
}

impl Scenario {
    pub fn from_toml(text: &str) -> Result<Scenario, ScenarioError> {
        let s: Scenario = toml::from_str(text)?;
        s.validate()?;
        Ok(s)
    }

    /// A built-in scenario by name.
    pub fn builtin(name: &str) -> Result<Scenario, ScenarioError> {
        BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| Scenario::from_toml(t))
            .unwrap_or_else(|| Err(ScenarioError::Unknown(name.to_string())))
    }

    /// A built-in name, or a path to a scenario file.
    pub fn load(name_or_path: &str) -> Result<Scenario, ScenarioError> {
        if BUILTIN.iter().any(|(n, _)| *n == name_or_path) {
            return Scenario::builtin(name_or_path);
        }
        let p = std::path::Path::new(name_or_path);
        if p.exists() {
            let text = std::fs::read_to_string(p)
                .map_err(|e| ScenarioError::Io(name_or_path.to_string(), e))?;
            return Scenario::from_toml(&text);
        }
        Err(ScenarioError::Unknown(name_or_path.to_string()))
    }

    pub fn validate(&self) -> Result<(), ScenarioError> {
        for row in &self.segments {
            Segment::from_row(row)?;
        }
        if !(self.imu_rate_hz > 0.0 && self.imu_rate_hz.is_finite()) || self.substeps == 0 {
            return Err(MotionError::Rate.into());
        }
        self.gnss.validate().map_err(ScenarioError::Gnss)?;
        self.imu_error_model()?;
        Ok(())
    }

    pub fn segments(&self) -> Result<Vec<Segment>, MotionError> {
        self.segments.iter().map(|r| Segment::from_row(r)).collect()
    }

    /// The IMU error model of this scenario.
    pub fn imu_error_model(&self) -> Result<ImuErrorModel, SpecError> {
        match &self.imu {
            None => Ok(ImuErrorModel::Physical(ImuSpec::mems_mid_grade())),
            Some(c) => match &c.state_space {
                Some(ss) => {
                    c.to_spec()?;
                    Ok(ImuErrorModel::StateSpace(*ss))
                }
                None => Ok(ImuErrorModel::Physical(c.to_spec()?)),
            },
        }
    }

    /// Generates the error-free trajectory (the same for every seed).
    pub fn trajectory(&self) -> Result<Trajectory, ScenarioError> {
        Ok(motion::generate(
            &self.start,
            &self.segments()?,
            self.imu_rate_hz,
            self.substeps,
            self.t0_s,
        )?)
    }
}

/// A survey pattern of any length at any IMU rate, for benchmarks: the lawnmower's start, 120 s lines
/// joined by banked 180° turns (6 °/s), 35 m/s, mid-grade MEMS, GNSS 10 Hz.
pub fn survey_pattern(seconds: f64, imu_rate_hz: f64) -> Result<Scenario, ScenarioError> {
    let mut sc = Scenario::builtin("lawnmower")?;
    sc.name = format!("survey-{seconds:.0}s-{imu_rate_hz:.0}hz");
    sc.imu_rate_hz = imu_rate_hz;
    sc.substeps = 4;
    sc.expect = None;
    let mut rows = vec![
        vec![1.0, 0.0, 0.0, 0.0, 0.0, 5.0],
        vec![5.0, 0.0, 0.0, 0.0, 35.0, 30.0],
    ];
    let mut t = 35.0;
    let mut dir = 1.0;
    while t < seconds {
        let leg = (seconds - t).min(120.0);
        rows.push(vec![1.0, 0.0, 0.0, 0.0, 0.0, leg]);
        t += leg;
        if t < seconds {
            let turn = (seconds - t).min(30.0);
            rows.push(vec![1.0, 0.0, 0.0, 6.0 * dir, 0.0, turn]);
            t += turn;
            dir = -dir;
        }
    }
    sc.segments = rows;
    sc.gnss = GnssSimConfig::default();
    sc.imu = None;
    sc.validate()?;
    Ok(sc)
}

/// One simulated flight: truth, measured IMU and GNSS.
#[derive(Debug, Clone)]
pub struct SimulatedFlight {
    pub traj: Trajectory,
    pub imu: Vec<ImuIncrement>,
    pub gnss: Vec<GnssFix>,
}

/// Applies the sensor errors of `seed` to a trajectory.
pub fn simulate(
    traj: &Trajectory,
    imu_model: &ImuErrorModel,
    gnss_cfg: &GnssSimConfig,
    seed: u64,
) -> (Vec<ImuIncrement>, Vec<GnssFix>) {
    simulate_vibrating(traj, imu_model, &Vibration::default(), gnss_cfg, seed)
}

/// [`simulate`] with airframe vibration on the IMU.
pub fn simulate_vibrating(
    traj: &Trajectory,
    imu_model: &ImuErrorModel,
    vibration: &Vibration,
    gnss_cfg: &GnssSimConfig,
    seed: u64,
) -> (Vec<ImuIncrement>, Vec<GnssFix>) {
    let mut c = ImuCorruptor::new(imu_model, seed).with_vibration(vibration, seed);
    let imu = traj.imu.iter().map(|i| c.corrupt(i)).collect();
    let fixes = gnss::generate(traj, gnss_cfg, seed);
    (imu, fixes)
}

impl Scenario {
    /// Trajectory + sensor data of one seed.
    pub fn fly(&self, seed: u64) -> Result<SimulatedFlight, ScenarioError> {
        let traj = self.trajectory()?;
        let (imu, gnss) = simulate(&traj, &self.imu_error_model()?, &self.gnss, seed);
        Ok(SimulatedFlight { traj, imu, gnss })
    }
}
