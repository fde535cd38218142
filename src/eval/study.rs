//! Monte Carlo studies (pure): a study file (`config/studies/*.toml`) expands into *cases* (a scenario
//! with a set of parameter values) × alignment methods × seeds = *runs*, numbered in that order. One
//! run — simulate the flight with its seed, run the filter, score it against the truth — depends on the
//! study and its run index only, so any run reproduces bit for bit alone, in any shard, on any machine.
//!
//! Seeds are common random numbers: seed `k` draws the same IMU/GNSS noise sequences and the same
//! initial heading error in every case, so differences between cases are the parameters', not luck's.
//!
//! A group's cases: its *central* case (the group's base settings), then for each `[[group.sweep]]` one
//! case per value with every other parameter central (the seed's one-at-a-time design), or, with
//! `[group.grid]`, the cartesian product of the listed values. Parameters in two vocabularies:
//!
//! | parameter | meaning |
//! |---|---|
//! | `imu.grade` | `consumer`, `mid`, `tactical`, `navigation` (a physical spec) |
//! | `imu.gyro_arw_deg_per_sqrt_h`, `imu.gyro_bias_instability_deg_per_h`, `imu.gyro_bias_corr_time_s`, `imu.gyro_bias_initial_deg_per_h`, `imu.gyro_scale_factor_ppm`, `imu.accel_vrw_mps_per_sqrt_h`, `imu.accel_bias_instability_mg`, `imu.accel_bias_corr_time_s`, `imu.accel_bias_initial_mg`, `imu.accel_scale_factor_ppm` | the datasheet terms of `[imu]` |
//! | `imu.rate_hz` | IMU rate (the trajectory is regenerated) |
//! | `accel.A` … `accel.sP`, `gyro.A` … `gyro.sP` | the seed's scalar state-space model per axis (x[k+1] = A·x + B·w, out = u + C·x + D·v, initial σ sP, at the IMU step) |
//! | `gnss.obs_error_scale` | the seed's GNSS error factor: scales the position σ (0.5, 0.5, 1.5 m) and, because our filter also uses the receiver's velocity, the velocity σ |
//! | `gnss.grade` | `rtk` (0.02 m, 0.01 m/s), `standard` (0.5 m, 0.05 m/s), `degraded` (3 m, 0.3 m/s); vertical σ 3× |
//! | `gnss.std_pos_m` (horizontal; vertical 3×), `gnss.std_vel_mps`, `gnss.rate_hz`, `gnss.latency_s`, `gnss.lever_arm_x_m` / `_y_m` / `_z_m` | the simulated receiver (the filter is told the σ and the lever arm, not the latency) |
//! | `filter.time_offset_state`, `filter.lever_arm_state` | 1 gives the filter its GNSS time-offset / lever-arm states from the start (0: off, the default) |
//! | `filter.time_offset_state_auto` | 0: the time-offset state does not switch itself on above 5 m/s (1, the default) |
//! | `filter.time_offset_sigma_s` | the time-offset state's initial σ [s] (0.1, the default) |
//! | `init.heading_error_deg` | initial heading error of the aligner's first guess [deg], or `"uniform"` (±180°, drawn from the seed: the default) |
//!
//! `filter_model = "central"` (the seed's design) keeps the filter's IMU model at the group's central
//! value while the simulated sensor is swept: it measures what a mismatched model costs.
//! `"matched"` gives the filter the swept sensor's model, as a buyer who configures the datasheet.

use super::flight::{engine_config_for_sim, run_flight, truth_records};
use super::score::{RunScore, RunScorer, ScoreConfig, TracePoint};
use crate::nav::align::aligner::{AlignConfig, AlignMethod};
use crate::nav::engine::{InitMethod, YawInit};
use crate::nav::imu_spec::{ImuSpec, ImuSpecConfig, PerAxis, StateSpaceSpec};
use crate::nav::rotation::wrap_pi;
use crate::sim::errors::{ImuErrorModel, Stream, Vibration, rng_for};
use crate::sim::gnss::GnssSimConfig;
use crate::sim::motion::Trajectory;
use crate::sim::scenario::{Scenario, simulate_vibrating};
use rand_distr::{Distribution, Uniform};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// A parameter value as written in the study file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ParamValue {
    Num(f64),
    Text(String),
}

impl ParamValue {
    /// The label of the value in tables and CSV (shortest exact form of a number).
    pub fn label(&self) -> String {
        match self {
            ParamValue::Num(v) => format!("{v:?}"),
            ParamValue::Text(s) => s.clone(),
        }
    }
    fn num(&self, name: &str) -> Result<f64, StudyError> {
        match self {
            ParamValue::Num(v) if v.is_finite() => Ok(*v),
            other => Err(StudyError::Param(
                name.into(),
                format!("needs a finite number, not {}", other.label()),
            )),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    pub param: String,
    pub values: Vec<ParamValue>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FilterModel {
    /// The filter keeps the group's central IMU model while the sensor is swept.
    Central,
    /// The filter is given the simulated sensor's model.
    #[default]
    Matched,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Group {
    pub name: String,
    /// Built-in scenario names or scenario files (relative to the working directory).
    pub scenarios: Vec<String>,
    /// The simulated IMU: `mems-mid` (default), `mems-consumer`, `tactical`, `navigation`, `seed`
    /// (the seed's state-space defaults), or an IMU config file with an `[imu]` table.
    #[serde(default)]
    pub imu: Option<String>,
    #[serde(default)]
    pub filter_model: FilterModel,
    /// Include the central case (the base settings) as its own case.
    #[serde(default = "yes")]
    pub central: bool,
    /// Base settings of the group (applied to sensor and filter alike).
    #[serde(default)]
    pub set: BTreeMap<String, ParamValue>,
    #[serde(default)]
    pub sweep: Vec<Sweep>,
    /// Cartesian product of these parameters' values.
    #[serde(default)]
    pub grid: BTreeMap<String, Vec<ParamValue>>,
}

fn yes() -> bool {
    true
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Study {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Seeds 1..=seeds per case and method.
    pub seeds: u64,
    /// Alignment methods: `gsf`, `sincos`.
    #[serde(default = "default_methods")]
    pub methods: Vec<String>,
    /// |yaw error| threshold of the convergence time [deg].
    #[serde(default = "default_converged")]
    pub converged_deg: f64,
    #[serde(rename = "group")]
    pub groups: Vec<Group>,
}

fn default_methods() -> Vec<String> {
    vec!["gsf".into()]
}
fn default_converged() -> f64 {
    2.0
}

#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error("study file: {0}")]
    Toml(#[from] toml::de::Error),
    #[error("study: {0}")]
    Invalid(String),
    #[error("study parameter {0}: {1}")]
    Param(String, String),
    #[error("study scenario {0}: {1}")]
    Scenario(String, String),
}

/// One case: a scenario with all its settings resolved.
#[derive(Debug, Clone)]
pub struct Case {
    pub group: String,
    pub scenario: String,
    /// The swept parameter (`central`, a parameter name, or `grid`) and its value label.
    pub param: String,
    pub value: String,
    pub setup: RunSetup,
}

/// What one case simulates and how the filter is set up.
#[derive(Debug, Clone)]
pub struct RunSetup {
    pub scenario: Scenario,
    pub sim_imu: ImuErrorModel,
    pub filter_imu: ImuSpec,
    pub gnss: GnssSimConfig,
    /// Fixed initial heading error [deg]; none: uniform in ±180° from the seed.
    pub heading_error_deg: Option<f64>,
    /// Airframe vibration on the simulated IMU.
    pub vibration: Vibration,
    /// The filter's calibration states (time offset, lever arm).
    pub calib: crate::nav::CalibStates,
}

/// One run's identity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunId {
    pub index: usize,
    pub case: usize,
    pub method: usize,
    pub seed: u64,
}

/// A study expanded into its cases.
#[derive(Debug, Clone)]
pub struct Plan {
    pub study: Study,
    pub cases: Vec<Case>,
    pub methods: Vec<AlignMethod>,
}

type Variant = (String, String, Vec<(String, ParamValue)>);

/// The sensor side of a setup while parameters are applied.
// A few per study case, built once: boxing the larger variant would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Sensor {
    Physical(ImuSpecConfig),
    StateSpace(StateSpaceSpec),
}

impl Sensor {
    fn from_name(name: Option<&str>) -> Result<Sensor, StudyError> {
        let phys = |s: ImuSpec| Ok(Sensor::Physical(ImuSpecConfig::from_spec(&s)));
        match name.unwrap_or("mems-mid") {
            "mems-mid" | "mid" => phys(ImuSpec::mems_mid_grade()),
            "mems-consumer" | "consumer" => phys(ImuSpec::mems_consumer_grade()),
            "tactical" => phys(ImuSpec::tactical_grade()),
            "navigation" => phys(ImuSpec::navigation_grade()),
            "seed" => Ok(Sensor::StateSpace(StateSpaceSpec {
                dt_s: 0.01,
                accel: crate::nav::imu_spec::StateSpaceModel::SEED_ACCEL,
                gyro: crate::nav::imu_spec::StateSpaceModel::SEED_GYRO,
            })),
            path => {
                let text = std::fs::read_to_string(path).map_err(|e| {
                    StudyError::Invalid(format!("IMU file {path}: {e} (or use mems-mid, mems-consumer, tactical, navigation, seed)"))
                })?;
                #[derive(Deserialize)]
                struct F {
                    imu: ImuSpecConfig,
                }
                let f: F = toml::from_str(&text)
                    .map_err(|e| StudyError::Invalid(format!("IMU file {path}: {e}")))?;
                Ok(match f.imu.state_space {
                    Some(ss) => Sensor::StateSpace(ss),
                    None => Sensor::Physical(f.imu),
                })
            }
        }
    }

    fn model(&self) -> Result<ImuErrorModel, String> {
        match self {
            Sensor::Physical(c) => c
                .to_spec()
                .map(ImuErrorModel::Physical)
                .map_err(|e| e.to_string()),
            Sensor::StateSpace(ss) => Ok(ImuErrorModel::StateSpace(*ss)),
        }
    }

    /// The filter's view of this sensor.
    fn filter_spec(&self) -> Result<ImuSpec, String> {
        match self {
            Sensor::Physical(c) => c.to_spec().map_err(|e| e.to_string()),
            Sensor::StateSpace(ss) => ImuSpecConfig {
                state_space: Some(*ss),
                ..Default::default()
            }
            .to_spec()
            .map_err(|e| e.to_string()),
        }
    }
}

/// Everything a parameter can change.
#[derive(Debug, Clone)]
struct Draft {
    scenario: Scenario,
    sensor: Sensor,
    gnss: GnssSimConfig,
    heading_error_deg: Option<f64>,
    /// The simulated sensor's white noise, bias instability and turn-on bias, as multiples of the
    /// model's (the filter keeps the central model): the mismatch study's factors.
    scale: [f64; 3],
    vibration: Vibration,
    /// The filter gets navfuse's default spec, as a user who gives no `[imu]` table.
    filter_default: bool,
    calib: crate::nav::CalibStates,
}

/// A physical sensor model with its error terms multiplied by `k` (white, instability, turn-on).
fn scaled(model: ImuErrorModel, k: [f64; 3]) -> Result<ImuErrorModel, String> {
    if k == [1.0; 3] {
        return Ok(model);
    }
    let ImuErrorModel::Physical(mut m) = model else {
        return Err("mismatch.* needs a physical IMU model, not the state-space one".into());
    };
    for v in m.gyro_arw.iter_mut().chain(m.accel_vrw.iter_mut()) {
        *v *= k[0];
    }
    for b in [&mut m.gyro_bias, &mut m.accel_bias] {
        b.gm_sigma *= k[1];
        b.rw_density *= k[1];
        b.initial_sigma *= k[2];
    }
    Ok(ImuErrorModel::Physical(m))
}

fn apply(d: &mut Draft, name: &str, v: &ParamValue) -> Result<(), StudyError> {
    let perr = |m: &str| StudyError::Param(name.into(), m.into());
    if let Some(field) = name
        .strip_prefix("accel.")
        .or_else(|| name.strip_prefix("gyro."))
    {
        let Sensor::StateSpace(ss) = &mut d.sensor else {
            return Err(perr(
                "needs the seed's state-space IMU model (imu = \"seed\")",
            ));
        };
        let m = if name.starts_with("accel.") {
            &mut ss.accel
        } else {
            &mut ss.gyro
        };
        let x = v.num(name)?;
        match field {
            "A" => m.a = x,
            "B" => m.b = x,
            "C" => m.c = x,
            "D" => m.d = x,
            "sP" => m.sp = x,
            _ => return Err(perr("unknown: use A, B, C, D or sP")),
        }
        return Ok(());
    }
    match name {
        "imu.grade" => {
            let g = match v {
                ParamValue::Text(t) => t.as_str(),
                _ => return Err(perr("consumer, mid, tactical or navigation")),
            };
            if !matches!(g, "consumer" | "mid" | "tactical" | "navigation") {
                return Err(perr("consumer, mid, tactical or navigation"));
            }
            d.sensor = Sensor::from_name(Some(g))?;
        }
        "imu.rate_hz" => {
            let x = v.num(name)?;
            if !(10.0..=2000.0).contains(&x) {
                return Err(perr("between 10 and 2000 Hz"));
            }
            d.scenario.imu_rate_hz = x;
        }
        "gnss.obs_error_scale" => {
            let k = v.num(name)?;
            if k <= 0.0 {
                return Err(perr("must be > 0"));
            }
            d.gnss.std_pos_ned_m = d.gnss.std_pos_ned_m.map(|s| s * k);
            d.gnss.std_vel_ned_mps = d.gnss.std_vel_ned_mps.map(|s| s * k);
        }
        "gnss.grade" => {
            // Receiver classes a buyer chooses between: (horizontal σ, velocity σ).
            let (p, v) = match v {
                ParamValue::Text(t) if t == "rtk" => (0.02, 0.01),
                ParamValue::Text(t) if t == "standard" => (0.5, 0.05),
                ParamValue::Text(t) if t == "degraded" => (3.0, 0.3),
                _ => {
                    return Err(perr(
                        "rtk (0.02 m, 0.01 m/s), standard (0.5 m, 0.05 m/s) or degraded (3 m, 0.3 m/s)",
                    ));
                }
            };
            d.gnss.std_pos_ned_m = [p, p, 3.0 * p];
            d.gnss.std_vel_ned_mps = [v; 3];
        }
        "gnss.std_pos_m" => {
            let x = v.num(name)?;
            d.gnss.std_pos_ned_m = [x, x, 3.0 * x];
        }
        "gnss.std_vel_mps" => d.gnss.std_vel_ned_mps = [v.num(name)?; 3],
        "gnss.rate_hz" => d.gnss.rate_hz = v.num(name)?,
        "gnss.latency_s" => d.gnss.latency_s = v.num(name)?,
        "gnss.lever_arm_x_m" => d.gnss.lever_arm_b_m[0] = v.num(name)?,
        "gnss.lever_arm_y_m" => d.gnss.lever_arm_b_m[1] = v.num(name)?,
        "gnss.lever_arm_z_m" => d.gnss.lever_arm_b_m[2] = v.num(name)?,
        "mismatch.white"
        | "mismatch.bias_instability"
        | "mismatch.turn_on_bias"
        | "mismatch.all" => {
            let k = v.num(name)?;
            if !(k > 0.0 && k.is_finite()) {
                return Err(perr("a positive factor"));
            }
            match name {
                "mismatch.white" => d.scale[0] = k,
                "mismatch.bias_instability" => d.scale[1] = k,
                "mismatch.turn_on_bias" => d.scale[2] = k,
                _ => d.scale = [k; 3],
            }
        }
        "vibration.level" => {
            // The pairing: x m/s² of specific force and x °/s of rate, RMS per axis.
            let x = v.num(name)?;
            d.vibration.accel_rms_mps2 = x;
            d.vibration.gyro_rms_radps = x.to_radians();
        }
        "vibration.accel_rms_mps2" => d.vibration.accel_rms_mps2 = v.num(name)?,
        "vibration.gyro_rms_dps" => d.vibration.gyro_rms_radps = v.num(name)?.to_radians(),
        "vibration.band_low_hz" => d.vibration.band_hz[0] = v.num(name)?.max(0.1),
        "vibration.band_high_hz" => d.vibration.band_hz[1] = v.num(name)?,
        "gnss.gm_sigma_m" => d.gnss.gm_sigma_m = v.num(name)?,
        "gnss.gm_tau_s" => d.gnss.gm_tau_s = v.num(name)?,
        "filter.spec" => {
            d.filter_default = match v {
                ParamValue::Text(t) if t == "default" => true,
                ParamValue::Text(t) if t == "study" => false,
                _ => return Err(perr("\"default\" (navfuse's default spec) or \"study\"")),
            }
        }
        "filter.time_offset_state" => d.calib.time_offset = v.num(name)? != 0.0,
        "filter.time_offset_state_auto" => {
            d.calib.time_offset_from_speed_mps =
                (v.num(name)? != 0.0).then_some(crate::nav::engine::TIME_OFFSET_FROM_SPEED_MPS)
        }
        "filter.lever_arm_state" => d.calib.lever_arm = v.num(name)? != 0.0,
        "filter.time_offset_sigma_s" => d.calib.time_offset_sigma_s = v.num(name)?,
        "init.heading_error_deg" => {
            d.heading_error_deg = match v {
                ParamValue::Text(t) if t == "uniform" => None,
                other => Some(other.num(name)?),
            }
        }
        _ => {
            let Some(field) = name.strip_prefix("imu.") else {
                return Err(perr(
                    "unknown parameter (see `navfuse study --help` or src/eval/study.rs)",
                ));
            };
            let Sensor::Physical(c) = &mut d.sensor else {
                return Err(perr("needs a physical IMU model, not the state-space one"));
            };
            let x = v.num(name)?;
            match field {
                "gyro_arw_deg_per_sqrt_h" => c.gyro_arw_deg_per_sqrt_h = Some(PerAxis::All(x)),
                "gyro_bias_instability_deg_per_h" => c.gyro_bias_instability_deg_per_h = Some(x),
                "gyro_bias_corr_time_s" => c.gyro_bias_corr_time_s = Some(x),
                "gyro_bias_initial_deg_per_h" => c.gyro_bias_initial_deg_per_h = Some(x),
                "gyro_scale_factor_ppm" => c.gyro_scale_factor_ppm = Some(x),
                "accel_vrw_mps_per_sqrt_h" => c.accel_vrw_mps_per_sqrt_h = Some(PerAxis::All(x)),
                "accel_bias_instability_mg" => c.accel_bias_instability_mg = Some(x),
                "accel_bias_corr_time_s" => c.accel_bias_corr_time_s = Some(x),
                "accel_bias_initial_mg" => c.accel_bias_initial_mg = Some(x),
                "accel_scale_factor_ppm" => c.accel_scale_factor_ppm = Some(x),
                _ => return Err(perr("unknown IMU parameter")),
            }
        }
    }
    Ok(())
}

impl Study {
    pub fn from_toml(text: &str) -> Result<Study, StudyError> {
        let s: Study = toml::from_str(text)?;
        Ok(s)
    }

    /// Expands the study into its cases (loads every scenario, applies and checks every value).
    pub fn plan(&self) -> Result<Plan, StudyError> {
        if self.seeds == 0 {
            return Err(StudyError::Invalid("seeds must be ≥ 1".into()));
        }
        if self.groups.is_empty() {
            return Err(StudyError::Invalid("no [[group]]".into()));
        }
        let methods = self
            .methods
            .iter()
            .map(|m| match m.as_str() {
                "gsf" => Ok(AlignMethod::Gsf),
                "sincos" => Ok(AlignMethod::SinCos),
                o => Err(StudyError::Invalid(format!(
                    "method {o:?}: use \"gsf\" or \"sincos\""
                ))),
            })
            .collect::<Result<Vec<_>, _>>()?;
        if methods.is_empty() {
            return Err(StudyError::Invalid("no methods".into()));
        }
        let mut cases = Vec::new();
        for g in &self.groups {
            if g.scenarios.is_empty() {
                return Err(StudyError::Invalid(format!(
                    "group {}: no scenarios",
                    g.name
                )));
            }
            if !g.sweep.is_empty() && !g.grid.is_empty() {
                return Err(StudyError::Invalid(format!(
                    "group {}: sweeps and a grid cannot be mixed (use two groups)",
                    g.name
                )));
            }
            for sc_name in &g.scenarios {
                let scenario = Scenario::load(sc_name)
                    .map_err(|e| StudyError::Scenario(sc_name.clone(), e.to_string()))?;
                let mut base = Draft {
                    gnss: scenario.gnss.clone(),
                    scenario,
                    sensor: Sensor::from_name(g.imu.as_deref())?,
                    heading_error_deg: None,
                    scale: [1.0; 3],
                    vibration: Vibration::default(),
                    filter_default: false,
                    calib: crate::nav::CalibStates::default(),
                };
                for (k, v) in &g.set {
                    apply(&mut base, k, v)?;
                }
                // (parameter label, value label, settings)
                let mut variants: Vec<Variant> = Vec::new();
                if g.central || (g.sweep.is_empty() && g.grid.is_empty()) {
                    variants.push(("central".into(), String::new(), vec![]));
                }
                for sw in &g.sweep {
                    if sw.values.is_empty() {
                        return Err(StudyError::Param(sw.param.clone(), "no values".into()));
                    }
                    for v in &sw.values {
                        variants.push((
                            sw.param.clone(),
                            v.label(),
                            vec![(sw.param.clone(), v.clone())],
                        ));
                    }
                }
                if !g.grid.is_empty() {
                    let keys: Vec<_> = g.grid.keys().cloned().collect();
                    let mut combos: Vec<Vec<(String, ParamValue)>> = vec![vec![]];
                    for k in &keys {
                        let vals = &g.grid[k];
                        if vals.is_empty() {
                            return Err(StudyError::Param(k.clone(), "no values".into()));
                        }
                        combos = combos
                            .into_iter()
                            .flat_map(|c| {
                                vals.iter().map(move |v| {
                                    let mut c = c.clone();
                                    c.push((k.clone(), v.clone()));
                                    c
                                })
                            })
                            .collect();
                    }
                    for c in combos {
                        let label = c
                            .iter()
                            .map(|(k, v)| format!("{k}={}", v.label()))
                            .collect::<Vec<_>>()
                            .join(";");
                        variants.push(("grid".into(), label, c));
                    }
                }
                let central_filter = base.sensor.filter_spec().map_err(|e| {
                    StudyError::Invalid(format!("group {}: central IMU model: {e}", g.name))
                })?;
                for (param, value, settings) in variants {
                    let mut d = base.clone();
                    for (k, v) in &settings {
                        apply(&mut d, k, v)?;
                    }
                    let sim_imu = d
                        .sensor
                        .model()
                        .and_then(|m| scaled(m, d.scale))
                        .map_err(|e| StudyError::Param(param.clone(), e))?;
                    let filter_imu = match g.filter_model {
                        _ if d.filter_default => ImuSpec::mems_default(),
                        FilterModel::Central => central_filter,
                        // A model the filter cannot represent (e.g. |A| > 1) keeps the central one.
                        FilterModel::Matched => d.sensor.filter_spec().unwrap_or(central_filter),
                    };
                    d.gnss
                        .validate()
                        .map_err(|e| StudyError::Param(param.clone(), e))?;
                    d.scenario
                        .validate()
                        .map_err(|e| StudyError::Param(param.clone(), e.to_string()))?;
                    cases.push(Case {
                        group: g.name.clone(),
                        scenario: d.scenario.name.clone(),
                        param,
                        value,
                        setup: RunSetup {
                            scenario: d.scenario,
                            sim_imu,
                            filter_imu,
                            gnss: d.gnss,
                            heading_error_deg: d.heading_error_deg,
                            vibration: d.vibration,
                            calib: d.calib,
                        },
                    });
                }
            }
        }
        Ok(Plan {
            study: self.clone(),
            cases,
            methods,
        })
    }
}

/// The key of a trajectory: scenario name and IMU rate (bits).
pub type TrajKey = (String, u64);

impl RunSetup {
    pub fn traj_key(&self) -> TrajKey {
        (
            format!("{:?}", self.scenario.segments) + &self.scenario.name,
            self.scenario.imu_rate_hz.to_bits(),
        )
    }
}

impl Plan {
    pub fn n_runs(&self) -> usize {
        self.cases.len() * self.methods.len() * self.study.seeds as usize
    }

    pub fn run_id(&self, index: usize) -> Option<RunId> {
        if index >= self.n_runs() {
            return None;
        }
        let seeds = self.study.seeds as usize;
        let per_case = seeds * self.methods.len();
        Some(RunId {
            index,
            case: index / per_case,
            method: (index % per_case) / seeds,
            seed: (index % seeds) as u64 + 1,
        })
    }

    /// Index of the (case, method, seed) run.
    pub fn index_of(&self, case: usize, method: usize, seed: u64) -> usize {
        let seeds = self.study.seeds as usize;
        (case * self.methods.len() + method) * seeds + (seed as usize - 1)
    }

    pub fn method_name(&self, m: usize) -> &'static str {
        match self.methods[m] {
            AlignMethod::Gsf => "gsf",
            AlignMethod::SinCos => "sincos",
        }
    }

    /// Runs one run on its (pre-generated) trajectory. `trace_interval_s` > 0 records a plot trace.
    pub fn run(&self, id: RunId, traj: &Trajectory, trace_interval_s: f64) -> RunResult {
        let case = &self.cases[id.case];
        let s = &case.setup;
        let (imu, gnss) = simulate_vibrating(traj, &s.sim_imu, &s.vibration, &s.gnss, id.seed);
        let mut r = rng_for(id.seed, Stream::Init);
        let uniform: f64 = Uniform::new(-180.0, 180.0)
            .expect("valid range")
            .sample(&mut r);
        let err_deg = s.heading_error_deg.unwrap_or(uniform);
        let yaw_true0 = traj.truth[0].euler.z;
        let align = AlignConfig {
            method: self.methods[id.method],
            yaw_guess_rad: wrap_pi(yaw_true0 + err_deg.to_radians()),
            ..AlignConfig::default()
        };
        let mut cfg = engine_config_for_sim(
            traj,
            &s.filter_imu,
            &s.gnss,
            s.scenario.still_s,
            5.0,
            id.seed,
        );
        if let InitMethod::Level(y) = &mut cfg.init.method {
            *y = YawInit::Unknown(align);
        }
        cfg.calib = s.calib;
        let truth = truth_records(traj);
        let t0 = traj.truth[0].t_s;
        let t1 = traj.truth.last().map(|t| t.t_s).unwrap_or(t0);
        let mut scorer = RunScorer::new(
            &truth,
            (t0, t1),
            ScoreConfig {
                converged_deg: self.study.converged_deg,
                diverge_horizontal_m: (50.0 * s.gnss.std_pos_ned_m[0]).max(1000.0),
                trace_interval_s,
                ..ScoreConfig::default()
            },
        );
        let sum = run_flight(&cfg, t0, &imu, &gnss, |sol| {
            scorer.push(&super::compare::Estimate::from(sol), sol.mode)
        });
        let trace = std::mem::take(&mut scorer.trace);
        let score = scorer.finish(&sum.engine);
        RunResult {
            id,
            initial_heading_error_deg: err_deg,
            score,
            trace,
        }
    }

    /// Generates the trajectory of a case.
    pub fn trajectory(&self, case: usize) -> Result<Trajectory, StudyError> {
        let sc = &self.cases[case].setup.scenario;
        sc.trajectory()
            .map_err(|e| StudyError::Scenario(sc.name.clone(), e.to_string()))
    }

    /// The CSV row of a result (see [`CSV_HEADER`]).
    pub fn csv_row(&self, r: &RunResult) -> String {
        let case = &self.cases[r.id.case];
        let clean = |s: &str| s.replace([',', '\n', '\r'], ";");
        let mut out = format!(
            "{},{},{},{},{},{},{},",
            r.id.index,
            clean(&case.group),
            clean(&case.scenario),
            clean(&case.param),
            clean(&case.value),
            self.method_name(r.id.method),
            r.id.seed
        );
        for (i, v) in score_fields(r).iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            match v {
                Field::Num(Some(x)) if x.is_finite() => {
                    let _ = write!(out, "{x:?}");
                }
                Field::Num(_) => {}
                Field::Text(t) => out.push_str(&clean(t)),
            }
        }
        out
    }
}

/// One run's outcome.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub id: RunId,
    pub initial_heading_error_deg: f64,
    pub score: RunScore,
    pub trace: Vec<TracePoint>,
}

enum Field {
    Num(Option<f64>),
    Text(String),
}

const IDENT_COLUMNS: [&str; 7] = [
    "run", "group", "scenario", "param", "value", "method", "seed",
];

fn score_columns() -> Vec<String> {
    let mut c: Vec<String> = [
        "initial_heading_error_deg",
        "diverged",
        "diverged_reason",
        "epochs",
        "rel_position_mean",
        "rel_position_std",
        "rel_roll_mean",
        "rel_roll_std",
        "rel_pitch_mean",
        "rel_pitch_std",
        "rel_heading_mean",
        "rel_heading_std",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for w in ["whole", "steady"] {
        for q in [
            "horizontal_m",
            "vertical_m",
            "velocity_mps",
            "roll_deg",
            "pitch_deg",
            "yaw_deg",
        ] {
            for s in ["mean", "std", "rms", "max"] {
                c.push(format!("{w}_{q}_{s}"));
            }
        }
    }
    for s in [
        "t_converged_s",
        "heading_slope_deg_per_min",
        "final_yaw_error_deg",
        "within_3sigma_pos",
        "within_3sigma_yaw",
        "nees_pos",
        "false_confidence_epochs",
        "false_confidence",
        "t_nav_s",
        "imu_rejected",
        "non_finite",
        "resets",
        "divergences",
        "fix_rejected_fraction",
        "gyro_noise_scale_max",
        "nees_yaw",
        "nees_yaw_dof",
        "nees_yaw_band_p",
        "false_confidence_expected",
        "heading_bias_floors",
    ] {
        c.push(s.into());
    }
    c
}

fn score_fields(r: &RunResult) -> Vec<Field> {
    let s = &r.score;
    let n = |v: Option<f64>| Field::Num(v);
    let pair = |p: Option<(f64, f64)>| [n(p.map(|x| x.0)), n(p.map(|x| x.1))];
    let mut f = vec![
        n(Some(r.initial_heading_error_deg)),
        n(Some(s.diverged as u8 as f64)),
        Field::Text(s.diverged_reason.clone()),
        n(Some(s.epochs as f64)),
    ];
    for p in [s.rel_position, s.rel_roll, s.rel_pitch, s.rel_heading] {
        f.extend(pair(p));
    }
    for w in [&s.whole, &s.steady] {
        for q in [
            w.horizontal_m,
            w.vertical_m,
            w.velocity_mps,
            w.roll_deg,
            w.pitch_deg,
            w.yaw_deg,
        ] {
            f.push(n(q.map(|x| x.mean)));
            f.push(n(q.map(|x| x.std)));
            f.push(n(q.map(|x| x.rms)));
            f.push(n(q.map(|x| x.max)));
        }
    }
    f.extend([
        n(s.t_converged_s),
        n(s.heading_slope_deg_per_min),
        n(s.final_yaw_error_deg),
        n(s.within_3sigma_pos),
        n(s.within_3sigma_yaw),
        n(s.nees_pos),
        n(Some(s.false_confidence_epochs as f64)),
        n(Some((s.false_confidence_epochs > 0) as u8 as f64)),
        n(s.t_nav_s),
        n(Some(s.imu_rejected as f64)),
        n(Some(s.non_finite as f64)),
        n(Some(s.resets as f64)),
        n(Some(s.divergences as f64)),
        n(s.fix_rejected_fraction),
        n(Some(s.gyro_noise_scale_max)),
        n(s.nees_yaw),
        n(s.nees_yaw_dof),
        n(s.nees_yaw_band_p),
        n(Some(s.false_confidence_expected)),
        n(Some(s.heading_bias_floors as f64)),
    ]);
    f
}

/// The header line of a study's CSV.
pub fn csv_header() -> String {
    IDENT_COLUMNS
        .iter()
        .map(|s| s.to_string())
        .chain(score_columns())
        .collect::<Vec<_>>()
        .join(",")
}

/// One parsed CSV row: identity and the numeric columns by name.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRow {
    pub index: usize,
    pub group: String,
    pub scenario: String,
    pub param: String,
    pub value: String,
    pub method: String,
    pub seed: u64,
    pub diverged_reason: String,
    /// Score columns in header order (none: empty).
    pub values: Vec<Option<f64>>,
    /// The line as written.
    pub line: String,
}

/// Column lookup for [`RunRow::values`].
#[derive(Debug, Clone)]
pub struct Columns {
    names: Vec<String>,
}

impl Default for Columns {
    fn default() -> Self {
        Columns {
            names: score_columns(),
        }
    }
}

impl Columns {
    pub fn index(&self, name: &str) -> usize {
        self.names
            .iter()
            .position(|n| n == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    }
}

impl RunRow {
    pub fn get(&self, cols: &Columns, name: &str) -> Option<f64> {
        self.values.get(cols.index(name)).copied().flatten()
    }
    pub fn diverged(&self, cols: &Columns) -> bool {
        self.get(cols, "diverged") == Some(1.0)
    }
}

/// Parses one CSV line (without its newline); `None` for a malformed (e.g. torn) line.
pub fn parse_row(line: &str) -> Option<RunRow> {
    let f: Vec<&str> = line.split(',').collect();
    let n_score = score_columns().len();
    if f.len() != IDENT_COLUMNS.len() + n_score {
        return None;
    }
    let reason_col = IDENT_COLUMNS.len() + 2;
    let mut values = Vec::with_capacity(n_score);
    for (i, s) in f[IDENT_COLUMNS.len()..].iter().enumerate() {
        if IDENT_COLUMNS.len() + i == reason_col {
            values.push(None);
            continue;
        }
        values.push(if s.is_empty() {
            None
        } else {
            Some(s.parse::<f64>().ok()?)
        });
    }
    Some(RunRow {
        index: f[0].parse().ok()?,
        group: f[1].into(),
        scenario: f[2].into(),
        param: f[3].into(),
        value: f[4].into(),
        method: f[5].into(),
        seed: f[6].parse().ok()?,
        diverged_reason: f[reason_col].into(),
        values,
        line: line.into(),
    })
}

/// `K/N` (0-based K), as `--shard` takes it.
pub fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (k, n) = s
        .split_once('/')
        .ok_or_else(|| format!("--shard {s:?}: expected K/N, e.g. 0/3"))?;
    let k: usize = k
        .trim()
        .parse()
        .map_err(|_| format!("--shard {s:?}: K is not a number"))?;
    let n: usize = n
        .trim()
        .parse()
        .map_err(|_| format!("--shard {s:?}: N is not a number"))?;
    if n == 0 || k >= n {
        return Err(format!("--shard {s:?}: need 0 ≤ K < N"));
    }
    Ok((k, n))
}

/// Whether run `index` belongs to shard (k, n): round robin, so every shard gets a fair mix of cases.
pub fn in_shard(index: usize, shard: Option<(usize, usize)>) -> bool {
    shard.is_none_or(|(k, n)| index % n == k)
}
