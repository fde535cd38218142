//! IMU error specification in SI units, built from any of three written forms:
//!
//! 1. **Datasheet terms** (`[imu]` keys with human units): gyro ARW [°/√h], accel VRW [m/s/√h], bias
//!    instability and correlation time, initial (turn-on) bias σ, scale-factor σ [ppm].
//! 2. **A vendor's "initial σ + spectral density" table** (the form the seed study received and could not
//!    convert): misalignment [°, °/√s], accelerometer bias [m/s², m/s²/√s], gyro drift [°/s, °/s/√s],
//!    velocity [m/s, m/s/√s], position [m, m/√s]. Each row is a state with an initial σ and a random-walk
//!    driving density. The densities map to: misalignment → angle random walk (the attitude error
//!    random-walks at the gyro white-noise density), velocity → velocity random walk (accelerometer
//!    white noise), accelerometer bias / gyro drift → bias random walk, position → position random walk.
//!    The initial σ go to the matching state blocks (the seed put them in the wrong ones).
//! 3. **The seed's discrete state-space model** per sensor axis at step `dt`: x[k+1] = A·x[k] + B·w[k],
//!    output = u + C·x[k] + D·v[k], initial σ sP. It converts to a first-order Gauss–Markov bias with
//!    τ = −dt / ln A (A = 1: random walk), output gain C, and white noise density |D|·√dt. A state that
//!    decorrelates within a few steps (τ < 3·dt) is white noise for any filter and is folded into it.
//!
//! Bias instability is modelled as a first-order Gauss–Markov process whose steady-state σ is the quoted
//! value (the usual engineering reading of an Allan-deviation floor), with the quoted correlation time
//! (1 h when none is given).

use serde::{Deserialize, Serialize};

const DEG: f64 = std::f64::consts::PI / 180.0;
/// Standard gravity, for milli-g units [m/s²].
pub const G0: f64 = 9.806_65;

/// A bias (or scale-factor) error process: constant turn-on part + Gauss–Markov + random walk.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct ErrorProcess {
    /// σ of the constant part drawn at switch-on.
    pub initial_sigma: f64,
    /// Steady-state σ of the Gauss–Markov part.
    pub gm_sigma: f64,
    /// Correlation time of the Gauss–Markov part [s] (infinite: none).
    pub gm_tau_s: f64,
    /// Random-walk density [unit/√s].
    pub rw_density: f64,
}

impl ErrorProcess {
    pub const ZERO: ErrorProcess = ErrorProcess {
        initial_sigma: 0.0,
        gm_sigma: 0.0,
        gm_tau_s: f64::INFINITY,
        rw_density: 0.0,
    };

    /// Correlation time the filter uses for the state (infinite = random walk / random constant).
    pub fn filter_tau_s(&self) -> f64 {
        if self.gm_sigma > 0.0 && self.gm_tau_s.is_finite() {
            self.gm_tau_s
        } else {
            f64::INFINITY
        }
    }

    /// Driving-noise density² of the filter state [unit²/s]: 2σ²/τ for the GM part plus the random walk.
    pub fn filter_q(&self) -> f64 {
        let gm = if self.gm_sigma > 0.0 && self.gm_tau_s.is_finite() && self.gm_tau_s > 0.0 {
            2.0 * self.gm_sigma * self.gm_sigma / self.gm_tau_s
        } else {
            0.0
        };
        gm + self.rw_density * self.rw_density
    }

    /// Initial filter variance of the state: the turn-on part plus the stationary GM part.
    pub fn initial_variance(&self) -> f64 {
        self.initial_sigma * self.initial_sigma + self.gm_sigma * self.gm_sigma
    }

    fn is_valid(&self) -> bool {
        self.initial_sigma.is_finite()
            && self.initial_sigma >= 0.0
            && self.gm_sigma.is_finite()
            && self.gm_sigma >= 0.0
            && self.gm_tau_s > 0.0
            && !self.gm_tau_s.is_nan()
            && self.rw_density.is_finite()
            && self.rw_density >= 0.0
    }
}

/// The IMU error specification in SI units; the single form the filter and the simulator consume.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuSpec {
    /// Gyro angle random walk per body axis [rad/√s] (vibration makes it anisotropic).
    pub gyro_arw: [f64; 3],
    /// Accelerometer velocity random walk per body axis [m/s/√s].
    pub accel_vrw: [f64; 3],
    /// Gyro bias [rad/s].
    pub gyro_bias: ErrorProcess,
    /// Accelerometer bias [m/s²].
    pub accel_bias: ErrorProcess,
    /// Gyro scale-factor error σ [-].
    pub gyro_scale_sigma: f64,
    /// Accelerometer scale-factor error σ [-].
    pub accel_scale_sigma: f64,
    /// Initial attitude σ [rad] when the spec says (vendor table); otherwise the initializer decides.
    pub initial_attitude_sigma: Option<f64>,
    pub initial_velocity_sigma: Option<f64>,
    pub initial_position_sigma: Option<f64>,
    /// Position random walk [m/√s] (vendor table), usually zero.
    pub position_rw: f64,
    /// Per-axis initial σ where the spec gives them (a vendor table with per-axis rows); the scalar
    /// `initial_sigma` of the bias processes and `initial_attitude_sigma` are then their largest.
    #[serde(default)]
    pub initial_axes: Option<InitialAxes>,
}

/// Initial σ per axis: attitude (roll, pitch, yaw) [rad], gyro bias [rad/s] and accelerometer bias
/// [m/s²] per body axis (the turn-on constants; the Gauss–Markov part adds to them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InitialAxes {
    pub attitude_rad: [f64; 3],
    pub gyro_bias: [f64; 3],
    pub accel_bias: [f64; 3],
}

impl ImuSpec {
    /// Turn-on (constant) bias σ per axis: gyro [rad/s], accelerometer [m/s²].
    pub fn turn_on_axes(&self) -> ([f64; 3], [f64; 3]) {
        match &self.initial_axes {
            Some(a) => (a.gyro_bias, a.accel_bias),
            None => (
                [self.gyro_bias.initial_sigma; 3],
                [self.accel_bias.initial_sigma; 3],
            ),
        }
    }

    /// Bias σ at start per axis (turn-on and Gauss–Markov parts): the filter's initial covariance.
    pub fn initial_bias_sigma_axes(&self) -> ([f64; 3], [f64; 3]) {
        let (g, a) = self.turn_on_axes();
        let with = |x: [f64; 3], gm: f64| x.map(|v| (v * v + gm * gm).sqrt());
        (
            with(g, self.gyro_bias.gm_sigma),
            with(a, self.accel_bias.gm_sigma),
        )
    }

    /// The mid-grade MEMS of the project's acceptance tests: gyro ARW 0.15 °/√h, bias instability
    /// 3 °/h; accel VRW 0.05 m/s/√h, bias σ 0.5 mg.
    pub fn mems_mid_grade() -> ImuSpec {
        ImuSpecConfig {
            gyro_arw_deg_per_sqrt_h: Some(PerAxis::All(0.15)),
            gyro_bias_instability_deg_per_h: Some(3.0),
            gyro_bias_corr_time_s: Some(3600.0),
            gyro_bias_initial_deg_per_h: Some(3.0),
            accel_vrw_mps_per_sqrt_h: Some(PerAxis::All(0.05)),
            accel_bias_instability_mg: Some(0.05),
            accel_bias_corr_time_s: Some(3600.0),
            accel_bias_initial_mg: Some(0.5),
            ..Default::default()
        }
        .to_spec()
        .expect("built-in spec is valid")
    }

    /// The spec assumed when a configuration gives none: the MEMS IMUs that fly on drones and
    /// helicopters, from consumer to industrial grade. Gyro: ARW 0.3 °/√h, turn-on bias σ 0.1 °/s
    /// (biases up to 0.2–0.3 °/s are within 2–3 σ), bias instability 10 °/h over 10 min; accelerometer:
    /// VRW 0.1 m/s/√h, turn-on bias σ 20 mg (50 mg within 2.5 σ), instability 0.5 mg over 10 min. The
    /// white noise is a floor only: the filter raises it to the vibration it measures on the stream
    /// (src/nav/adapt.rs).
    pub fn mems_default() -> ImuSpec {
        DEFAULT_SPEC_CONFIG
            .to_spec()
            .expect("built-in spec is valid")
    }

    /// A consumer-grade MEMS: gyro ARW 0.75 °/√h, bias instability 10 °/h.
    pub fn mems_consumer_grade() -> ImuSpec {
        ImuSpecConfig {
            gyro_arw_deg_per_sqrt_h: Some(PerAxis::All(0.75)),
            gyro_bias_instability_deg_per_h: Some(10.0),
            gyro_bias_corr_time_s: Some(1800.0),
            gyro_bias_initial_deg_per_h: Some(20.0),
            accel_vrw_mps_per_sqrt_h: Some(PerAxis::All(0.12)),
            accel_bias_instability_mg: Some(0.2),
            accel_bias_corr_time_s: Some(1800.0),
            accel_bias_initial_mg: Some(2.0),
            ..Default::default()
        }
        .to_spec()
        .expect("built-in spec is valid")
    }

    /// A tactical-grade IMU (FOG / high-end MEMS): gyro ARW 0.05 °/√h, bias instability 0.5 °/h;
    /// accel VRW 0.03 m/s/√h, bias σ 0.3 mg.
    pub fn tactical_grade() -> ImuSpec {
        ImuSpecConfig {
            gyro_arw_deg_per_sqrt_h: Some(PerAxis::All(0.05)),
            gyro_bias_instability_deg_per_h: Some(0.5),
            gyro_bias_corr_time_s: Some(3600.0),
            gyro_bias_initial_deg_per_h: Some(1.0),
            accel_vrw_mps_per_sqrt_h: Some(PerAxis::All(0.03)),
            accel_bias_instability_mg: Some(0.02),
            accel_bias_corr_time_s: Some(3600.0),
            accel_bias_initial_mg: Some(0.3),
            ..Default::default()
        }
        .to_spec()
        .expect("built-in spec is valid")
    }

    /// A navigation-grade IMU (RLG / high-end FOG): gyro ARW 0.003 °/√h, bias instability 0.01 °/h;
    /// accel VRW 0.005 m/s/√h, bias σ 0.025 mg.
    pub fn navigation_grade() -> ImuSpec {
        ImuSpecConfig {
            gyro_arw_deg_per_sqrt_h: Some(PerAxis::All(0.003)),
            gyro_bias_instability_deg_per_h: Some(0.01),
            gyro_bias_corr_time_s: Some(3600.0),
            gyro_bias_initial_deg_per_h: Some(0.01),
            accel_vrw_mps_per_sqrt_h: Some(PerAxis::All(0.005)),
            accel_bias_instability_mg: Some(0.005),
            accel_bias_corr_time_s: Some(3600.0),
            accel_bias_initial_mg: Some(0.025),
            ..Default::default()
        }
        .to_spec()
        .expect("built-in spec is valid")
    }

    /// A perfect IMU (no errors): for truth-consistency tests.
    pub fn perfect() -> ImuSpec {
        ImuSpec {
            gyro_arw: [0.0; 3],
            accel_vrw: [0.0; 3],
            gyro_bias: ErrorProcess::ZERO,
            accel_bias: ErrorProcess::ZERO,
            gyro_scale_sigma: 0.0,
            accel_scale_sigma: 0.0,
            initial_attitude_sigma: None,
            initial_velocity_sigma: None,
            initial_position_sigma: None,
            position_rw: 0.0,
            initial_axes: None,
        }
    }

    pub fn validate(&self) -> Result<(), SpecError> {
        let nonneg = |name: &'static str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(SpecError::Invalid(name, v))
            }
        };
        for i in 0..3 {
            nonneg("gyro_arw", self.gyro_arw[i])?;
            nonneg("accel_vrw", self.accel_vrw[i])?;
        }
        nonneg("gyro_scale_sigma", self.gyro_scale_sigma)?;
        nonneg("accel_scale_sigma", self.accel_scale_sigma)?;
        nonneg("position_rw", self.position_rw)?;
        if !self.gyro_bias.is_valid() {
            return Err(SpecError::Invalid("gyro_bias", self.gyro_bias.gm_sigma));
        }
        if !self.accel_bias.is_valid() {
            return Err(SpecError::Invalid("accel_bias", self.accel_bias.gm_sigma));
        }
        for v in [
            self.initial_attitude_sigma,
            self.initial_velocity_sigma,
            self.initial_position_sigma,
        ]
        .into_iter()
        .flatten()
        {
            nonneg("initial sigma", v)?;
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SpecError {
    #[error("IMU spec: {0} must be finite and non-negative (got {1})")]
    Invalid(&'static str, f64),
    #[error(
        "IMU spec: give either datasheet keys, a vendor_table or a state_space model, not several"
    )]
    Ambiguous,
    #[error("IMU spec: the state-space model needs 0 ≤ A ≤ 1 (got A = {0})")]
    UnstableStateSpace(f64),
    #[error("IMU spec: state-space dt_s must be positive (got {0})")]
    BadStep(f64),
}

/// One row of a vendor's table: initial σ and spectral density, for all axes or per axis `[x, y, z]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct VendorRow {
    #[serde(default)]
    pub initial_std: PerAxis,
    #[serde(default)]
    pub spectral_density: PerAxis,
}

/// The vendor's "initial standard deviation + spectral density" table, in the vendor's units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct VendorTable {
    /// [deg], [deg/√s]
    pub misalignment_deg: VendorRow,
    /// [m/s²], [m/s²/√s]
    pub accel_bias_mps2: VendorRow,
    /// [deg/s], [deg/s/√s]
    pub gyro_drift_deg_per_s: VendorRow,
    /// [m/s], [m/s/√s]
    pub velocity_mps: VendorRow,
    /// [m], [m/√s]
    pub position_m: VendorRow,
}

/// The seed's scalar state-space error model of one sensor type (same on its three axes).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateSpaceModel {
    #[serde(rename = "A")]
    pub a: f64,
    #[serde(rename = "B")]
    pub b: f64,
    #[serde(rename = "C")]
    pub c: f64,
    #[serde(rename = "D")]
    pub d: f64,
    #[serde(rename = "sP")]
    pub sp: f64,
}

impl StateSpaceModel {
    /// The toolkit's accelerometer default at 100 Hz [m/s²].
    pub const SEED_ACCEL: StateSpaceModel = StateSpaceModel {
        a: 1.0,
        b: 3e-6,
        c: 1.0,
        d: 1e-3 / 0.1,
        sp: 7.141_428_428_542_85e-4, // √5.1e−7
    };
    /// The toolkit's gyroscope default at 100 Hz [rad/s].
    pub const SEED_GYRO: StateSpaceModel = StateSpaceModel {
        a: 0.999_980_000_199_999,
        b: 1.999_980_000_165_8e-6,
        c: 1.0,
        d: 0.0006 / 0.1,
        sp: 3.162_277_660_168_379_5e-4, // √1e−7
    };

    /// Converts to (white-noise density, bias process) as seen by a continuous-time filter.
    pub fn to_continuous(&self, dt_s: f64) -> Result<(f64, ErrorProcess), SpecError> {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return Err(SpecError::BadStep(dt_s));
        }
        let a = self.a;
        if !(a.is_finite() && (0.0..=1.0).contains(&a)) {
            return Err(SpecError::UnstableStateSpace(a));
        }
        let (b, c, d, sp) = (self.b.abs(), self.c.abs(), self.d.abs(), self.sp.abs());
        for (name, v) in [("B", b), ("C", c), ("D", d), ("sP", sp)] {
            if !v.is_finite() {
                return Err(SpecError::Invalid(name, v));
            }
        }
        let white_var_per_step = d * d;
        let tau = if a >= 1.0 {
            f64::INFINITY
        } else if a <= 0.0 {
            0.0
        } else {
            -dt_s / a.ln()
        };
        if tau < 3.0 * dt_s {
            // Decorrelates within a few steps: a white sequence of variance C²·σx² on each output.
            let sx2 = if a < 1.0 { b * b / (1.0 - a * a) } else { 0.0 };
            let var = white_var_per_step + c * c * sx2;
            return Ok((
                (var * dt_s).sqrt(),
                ErrorProcess {
                    initial_sigma: 0.0,
                    gm_sigma: 0.0,
                    gm_tau_s: f64::INFINITY,
                    rw_density: 0.0,
                },
            ));
        }
        let white = (white_var_per_step * dt_s).sqrt();
        let proc = if tau.is_infinite() {
            ErrorProcess {
                initial_sigma: c * sp,
                gm_sigma: 0.0,
                gm_tau_s: f64::INFINITY,
                rw_density: c * b / dt_s.sqrt(),
            }
        } else {
            let stationary = b / (1.0 - a * a).sqrt();
            ErrorProcess {
                // The part of the initial σ beyond the stationary σ acts as a turn-on offset.
                initial_sigma: c * (sp * sp - stationary * stationary).max(0.0).sqrt(),
                gm_sigma: c * stationary,
                gm_tau_s: tau,
                rw_density: 0.0,
            }
        };
        Ok((white, proc))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateSpaceSpec {
    /// The model's step [s] (the seed used 0.01 s).
    #[serde(default = "default_ss_dt")]
    pub dt_s: f64,
    pub accel: StateSpaceModel,
    pub gyro: StateSpaceModel,
}

fn default_ss_dt() -> f64 {
    0.01
}

/// A density given for all three axes, or per axis `[x, y, z]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PerAxis {
    All(f64),
    Axes([f64; 3]),
}

impl Default for PerAxis {
    fn default() -> Self {
        PerAxis::All(0.0)
    }
}

impl PerAxis {
    /// The largest axis.
    pub fn max(&self) -> f64 {
        self.axes().into_iter().fold(0.0, f64::max)
    }
    pub fn axes(&self) -> [f64; 3] {
        match *self {
            PerAxis::All(v) => [v; 3],
            PerAxis::Axes(a) => a,
        }
    }
    fn scaled(&self, k: f64) -> [f64; 3] {
        self.axes().map(|v| v * k)
    }
    /// The compact form: one value when all axes agree.
    fn of(a: [f64; 3]) -> PerAxis {
        if a[0] == a[1] && a[1] == a[2] {
            PerAxis::All(a[0])
        } else {
            PerAxis::Axes(a)
        }
    }
}

/// The datasheet form of [`ImuSpec::mems_default`].
pub const DEFAULT_SPEC_CONFIG: ImuSpecConfig = ImuSpecConfig {
    gyro_arw_deg_per_sqrt_h: Some(PerAxis::All(0.3)),
    gyro_bias_instability_deg_per_h: Some(10.0),
    gyro_bias_corr_time_s: Some(600.0),
    gyro_bias_initial_deg_per_h: Some(360.0),
    gyro_bias_rw_deg_per_h_per_sqrt_h: None,
    gyro_scale_factor_ppm: None,
    accel_vrw_mps_per_sqrt_h: Some(PerAxis::All(0.1)),
    accel_bias_instability_mg: Some(0.5),
    accel_bias_corr_time_s: Some(600.0),
    accel_bias_initial_mg: Some(20.0),
    accel_bias_rw_mps2_per_sqrt_h: None,
    accel_scale_factor_ppm: None,
    vendor_table: None,
    state_space: None,
};

/// What navfuse says when it assumes [`ImuSpec::mems_default`].
pub const DEFAULT_SPEC_NOTE: &str = "no [imu] spec given: assuming a drone/helicopter MEMS IMU (gyro 0.3 °/√h, turn-on bias σ 0.1 °/s, instability 10 °/h; accel 0.1 m/s/√h, turn-on bias σ 20 mg), with the white noise raised to the vibration measured on the stream";

/// The `[imu]` table of a config file, in human units. Exactly one of the three forms is used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ImuSpecConfig {
    /// One value, or `[x, y, z]` per body axis.
    pub gyro_arw_deg_per_sqrt_h: Option<PerAxis>,
    pub gyro_bias_instability_deg_per_h: Option<f64>,
    pub gyro_bias_corr_time_s: Option<f64>,
    pub gyro_bias_initial_deg_per_h: Option<f64>,
    pub gyro_bias_rw_deg_per_h_per_sqrt_h: Option<f64>,
    pub gyro_scale_factor_ppm: Option<f64>,
    /// One value, or `[x, y, z]` per body axis.
    pub accel_vrw_mps_per_sqrt_h: Option<PerAxis>,
    pub accel_bias_instability_mg: Option<f64>,
    pub accel_bias_corr_time_s: Option<f64>,
    pub accel_bias_initial_mg: Option<f64>,
    pub accel_bias_rw_mps2_per_sqrt_h: Option<f64>,
    pub accel_scale_factor_ppm: Option<f64>,
    pub vendor_table: Option<VendorTable>,
    pub state_space: Option<StateSpaceSpec>,
}

impl ImuSpecConfig {
    /// The datasheet form of an SI spec (what `navfuse sim` writes next to a simulated flight).
    pub fn from_spec(s: &ImuSpec) -> ImuSpecConfig {
        let deg_h = DEG / 3600.0;
        let tau = |p: &ErrorProcess| p.gm_tau_s.is_finite().then_some(p.gm_tau_s);
        ImuSpecConfig {
            gyro_arw_deg_per_sqrt_h: Some(PerAxis::of(s.gyro_arw.map(|v| v * 60.0 / DEG))),
            gyro_bias_instability_deg_per_h: Some(s.gyro_bias.gm_sigma / deg_h),
            gyro_bias_corr_time_s: tau(&s.gyro_bias),
            gyro_bias_initial_deg_per_h: Some(s.gyro_bias.initial_sigma / deg_h),
            gyro_bias_rw_deg_per_h_per_sqrt_h: Some(s.gyro_bias.rw_density * 60.0 / deg_h),
            gyro_scale_factor_ppm: Some(s.gyro_scale_sigma * 1e6),
            accel_vrw_mps_per_sqrt_h: Some(PerAxis::of(s.accel_vrw.map(|v| v * 60.0))),
            accel_bias_instability_mg: Some(s.accel_bias.gm_sigma / (1e-3 * G0)),
            accel_bias_corr_time_s: tau(&s.accel_bias),
            accel_bias_initial_mg: Some(s.accel_bias.initial_sigma / (1e-3 * G0)),
            accel_bias_rw_mps2_per_sqrt_h: Some(s.accel_bias.rw_density * 60.0),
            accel_scale_factor_ppm: Some(s.accel_scale_sigma * 1e6),
            vendor_table: None,
            state_space: None,
        }
    }

    fn has_datasheet_keys(&self) -> bool {
        self.gyro_arw_deg_per_sqrt_h.is_some()
            || self.accel_vrw_mps_per_sqrt_h.is_some()
            || [
                self.gyro_bias_instability_deg_per_h,
                self.gyro_bias_corr_time_s,
                self.gyro_bias_initial_deg_per_h,
                self.gyro_bias_rw_deg_per_h_per_sqrt_h,
                self.accel_bias_instability_mg,
                self.accel_bias_corr_time_s,
                self.accel_bias_initial_mg,
                self.accel_bias_rw_mps2_per_sqrt_h,
            ]
            .iter()
            .any(|v| v.is_some())
    }

    /// Converts the written form to SI.
    pub fn to_spec(&self) -> Result<ImuSpec, SpecError> {
        let forms = self.has_datasheet_keys() as u8
            + self.vendor_table.is_some() as u8
            + self.state_space.is_some() as u8;
        if forms > 1 {
            return Err(SpecError::Ambiguous);
        }
        let ppm = |v: Option<f64>| v.unwrap_or(0.0) * 1e-6;
        let mut spec = if let Some(t) = &self.vendor_table {
            // Each row to its own state block, per axis where the sheet gives axes. The filter's bias
            // processes carry one random-walk density for the three axes: the largest (conservative).
            let att = t.misalignment_deg.initial_std.scaled(DEG);
            let some = |v: f64| (v > 0.0).then_some(v);
            ImuSpec {
                gyro_arw: t.misalignment_deg.spectral_density.scaled(DEG),
                accel_vrw: t.velocity_mps.spectral_density.axes(),
                gyro_bias: ErrorProcess {
                    initial_sigma: t.gyro_drift_deg_per_s.initial_std.max() * DEG,
                    gm_sigma: 0.0,
                    gm_tau_s: f64::INFINITY,
                    rw_density: t.gyro_drift_deg_per_s.spectral_density.max() * DEG,
                },
                accel_bias: ErrorProcess {
                    initial_sigma: t.accel_bias_mps2.initial_std.max(),
                    gm_sigma: 0.0,
                    gm_tau_s: f64::INFINITY,
                    rw_density: t.accel_bias_mps2.spectral_density.max(),
                },
                gyro_scale_sigma: 0.0,
                accel_scale_sigma: 0.0,
                initial_attitude_sigma: some(att[0].max(att[1])),
                initial_velocity_sigma: some(t.velocity_mps.initial_std.max()),
                initial_position_sigma: some(t.position_m.initial_std.max()),
                position_rw: t.position_m.spectral_density.max(),
                initial_axes: Some(InitialAxes {
                    attitude_rad: att,
                    gyro_bias: t.gyro_drift_deg_per_s.initial_std.scaled(DEG),
                    accel_bias: t.accel_bias_mps2.initial_std.axes(),
                }),
            }
        } else if let Some(ss) = &self.state_space {
            let (vrw, accel_bias) = ss.accel.to_continuous(ss.dt_s)?;
            let (arw, gyro_bias) = ss.gyro.to_continuous(ss.dt_s)?;
            ImuSpec {
                gyro_arw: [arw; 3],
                accel_vrw: [vrw; 3],
                gyro_bias,
                accel_bias,
                gyro_scale_sigma: 0.0,
                accel_scale_sigma: 0.0,
                initial_attitude_sigma: None,
                initial_velocity_sigma: None,
                initial_position_sigma: None,
                position_rw: 0.0,
                initial_axes: None,
            }
        } else {
            // A sensor whose bias (or white noise) the datasheet form leaves out entirely is not
            // perfect: its terms come from the default spec rather than zero.
            let d = &DEFAULT_SPEC_CONFIG;
            let mut c = self.clone();
            if c.gyro_arw_deg_per_sqrt_h.is_none() {
                c.gyro_arw_deg_per_sqrt_h = d.gyro_arw_deg_per_sqrt_h;
            }
            if c.accel_vrw_mps_per_sqrt_h.is_none() {
                c.accel_vrw_mps_per_sqrt_h = d.accel_vrw_mps_per_sqrt_h;
            }
            if c.gyro_bias_initial_deg_per_h.is_none()
                && c.gyro_bias_instability_deg_per_h.is_none()
                && c.gyro_bias_rw_deg_per_h_per_sqrt_h.is_none()
            {
                c.gyro_bias_initial_deg_per_h = d.gyro_bias_initial_deg_per_h;
                c.gyro_bias_instability_deg_per_h = d.gyro_bias_instability_deg_per_h;
                c.gyro_bias_corr_time_s = d.gyro_bias_corr_time_s;
            }
            if c.accel_bias_initial_mg.is_none()
                && c.accel_bias_instability_mg.is_none()
                && c.accel_bias_rw_mps2_per_sqrt_h.is_none()
            {
                c.accel_bias_initial_mg = d.accel_bias_initial_mg;
                c.accel_bias_instability_mg = d.accel_bias_instability_mg;
                c.accel_bias_corr_time_s = d.accel_bias_corr_time_s;
            }
            let deg_h = DEG / 3600.0;
            let tau = |v: Option<f64>| v.unwrap_or(3600.0);
            ImuSpec {
                gyro_arw: self
                    .gyro_arw_deg_per_sqrt_h
                    .map(|v| v.scaled(DEG / 60.0))
                    .unwrap_or([0.0; 3]),
                accel_vrw: self
                    .accel_vrw_mps_per_sqrt_h
                    .map(|v| v.scaled(1.0 / 60.0))
                    .unwrap_or([0.0; 3]),
                gyro_bias: ErrorProcess {
                    initial_sigma: c.gyro_bias_initial_deg_per_h.unwrap_or(0.0) * deg_h,
                    gm_sigma: c.gyro_bias_instability_deg_per_h.unwrap_or(0.0) * deg_h,
                    gm_tau_s: tau(c.gyro_bias_corr_time_s),
                    // [°/h/√h] → [rad/s/√s]
                    rw_density: c.gyro_bias_rw_deg_per_h_per_sqrt_h.unwrap_or(0.0) * deg_h / 60.0,
                },
                accel_bias: ErrorProcess {
                    initial_sigma: c.accel_bias_initial_mg.unwrap_or(0.0) * 1e-3 * G0,
                    gm_sigma: c.accel_bias_instability_mg.unwrap_or(0.0) * 1e-3 * G0,
                    gm_tau_s: tau(c.accel_bias_corr_time_s),
                    rw_density: c.accel_bias_rw_mps2_per_sqrt_h.unwrap_or(0.0) / 60.0,
                },
                gyro_scale_sigma: 0.0,
                accel_scale_sigma: 0.0,
                initial_attitude_sigma: None,
                initial_velocity_sigma: None,
                initial_position_sigma: None,
                position_rw: 0.0,
                initial_axes: None,
            }
        };
        spec.gyro_scale_sigma = ppm(self.gyro_scale_factor_ppm);
        spec.accel_scale_sigma = ppm(self.accel_scale_factor_ppm);
        spec.validate()?;
        Ok(spec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datasheet_units_convert() {
        let s = ImuSpec::mems_mid_grade();
        // 0.15 °/√h = 0.15·π/180/60 rad/√s
        assert!((s.gyro_arw[0] - 4.363_323e-5).abs() < 1e-10);
        assert!((s.accel_vrw[2] - 0.05 / 60.0).abs() < 1e-15);
        let per_axis: ImuSpecConfig =
            toml::from_str("gyro_arw_deg_per_sqrt_h = [11.0, 36.0, 2.2]").unwrap();
        let p = per_axis.to_spec().unwrap();
        assert!((p.gyro_arw[1] - 36.0 * DEG / 60.0).abs() < 1e-15);
        let back = ImuSpecConfig::from_spec(&p).to_spec().unwrap();
        for i in 0..3 {
            // The unit conversion round trip is exact to an ulp.
            assert!((back.gyro_arw[i] - p.gyro_arw[i]).abs() < 1e-18);
        }
        assert!((s.gyro_bias.gm_sigma - 3.0 * DEG / 3600.0).abs() < 1e-15);
        assert!((s.accel_bias.initial_sigma - 0.5e-3 * G0).abs() < 1e-15);
        // GM driving noise 2σ²/τ.
        let q = s.gyro_bias.filter_q();
        assert!((q - 2.0 * (3.0 * DEG / 3600.0f64).powi(2) / 3600.0).abs() < 1e-25);
    }

    #[test]
    fn the_seed_vendor_sheet_lands_per_axis_in_its_own_blocks() {
        let t: toml::Table =
            toml::from_str(include_str!("../../config/imu/seed-vendor-sheet.toml")).unwrap();
        let cfg: ImuSpecConfig = t["imu"].clone().try_into().unwrap();
        let s = cfg.to_spec().unwrap();
        let a = s.initial_axes.expect("per-axis initial σ");
        let close = |x: [f64; 3], y: [f64; 3]| x.iter().zip(y).all(|(a, b)| (a - b).abs() < 1e-18);
        // Misalignment → attitude (roll, pitch, yaw), not position; its density → the gyro ARW.
        assert!(close(a.attitude_rad, [0.5 * DEG, 0.5 * DEG, 10.0 * DEG]));
        assert!((s.initial_attitude_sigma.unwrap() - 0.5 * DEG).abs() < 1e-18);
        assert!(close(s.gyro_arw, [1.76389e-3 * DEG; 3]));
        // Accelerometer bias → the accelerometer bias block, per axis; not velocity.
        assert!(close(a.accel_bias, [0.02, 0.02, 0.05]));
        assert!(close(s.initial_bias_sigma_axes().1, [0.02, 0.02, 0.05]));
        assert!((s.accel_bias.rw_density - 9e-10).abs() < 1e-24);
        // Gyro drift → the gyro bias block; not attitude.
        assert!(close(a.gyro_bias, [9e-5 * DEG; 3]));
        assert!((s.gyro_bias.rw_density - 9e-16 * DEG).abs() < 1e-30);
        // Velocity → the accelerometer white noise per axis; position → a position random walk.
        assert!(close(s.accel_vrw, [2.5e-7, 2.5e-7, 8.1e-7]));
        assert!((s.position_rw - 1e-6).abs() < 1e-20);
        // No initial velocity or position σ on the sheet: the initializer's.
        assert_eq!(s.initial_velocity_sigma, None);
        assert_eq!(s.initial_position_sigma, None);
    }

    #[test]
    fn a_simulated_imu_from_the_sheet_has_its_per_axis_turn_on_biases() {
        use crate::sim::errors::{ImuCorruptor, ImuErrorModel};
        let t: toml::Table =
            toml::from_str(include_str!("../../config/imu/seed-vendor-sheet.toml")).unwrap();
        let cfg: ImuSpecConfig = t["imu"].clone().try_into().unwrap();
        let model = ImuErrorModel::Physical(cfg.to_spec().unwrap());
        let n = 2000;
        let mut ss = [0.0f64; 3];
        for seed in 0..n {
            let b = ImuCorruptor::new(&model, seed).true_errors().accel_bias_b;
            for i in 0..3 {
                ss[i] += b[i] * b[i];
            }
        }
        let sd = ss.map(|v| (v / n as f64).sqrt());
        // 2000 draws: σ within ±5 % (3.2 σ of the estimate's own spread, 1.6 %).
        for (got, want) in sd.iter().zip([0.02, 0.02, 0.05]) {
            assert!((got / want - 1.0).abs() < 0.05, "{sd:?}");
        }
    }

    #[test]
    fn vendor_table_lands_in_the_right_blocks() {
        let cfg: ImuSpecConfig = toml::from_str(
            r#"
            [vendor_table]
            misalignment_deg = { initial_std = 0.5, spectral_density = 0.0025 }
            accel_bias_mps2 = { initial_std = 0.02, spectral_density = 0.0001 }
            gyro_drift_deg_per_s = { initial_std = 0.01, spectral_density = 0.0002 }
            velocity_mps = { initial_std = 0.1, spectral_density = 0.002 }
            position_m = { initial_std = 2.0, spectral_density = 0.0 }
            "#,
        )
        .unwrap();
        let s = cfg.to_spec().unwrap();
        assert!((s.initial_attitude_sigma.unwrap() - 0.5 * DEG).abs() < 1e-15);
        assert!((s.initial_position_sigma.unwrap() - 2.0).abs() < 1e-15);
        assert!((s.initial_velocity_sigma.unwrap() - 0.1).abs() < 1e-15);
        assert!((s.gyro_arw[0] - 0.0025 * DEG).abs() < 1e-15);
        assert!((s.accel_vrw[1] - 0.002).abs() < 1e-15);
        assert!((s.accel_bias.initial_sigma - 0.02).abs() < 1e-15);
        assert!((s.gyro_bias.initial_sigma - 0.01 * DEG).abs() < 1e-15);
        assert!((s.gyro_bias.rw_density - 0.0002 * DEG).abs() < 1e-15);
        assert!(s.gyro_bias.filter_tau_s().is_infinite());
    }

    #[test]
    fn seed_state_space_defaults_convert() {
        let (arw, gb) = StateSpaceModel::SEED_GYRO.to_continuous(0.01).unwrap();
        // D = 0.006 per sample at 100 Hz → 6e−4 rad/√s.
        assert!((arw - 6e-4).abs() < 1e-12);
        // A = 0.99998 → τ = 500 s; stationary σ = B/√(1−A²) ≈ 3.16e−4 rad/s.
        assert!((gb.gm_tau_s - 500.0).abs() < 0.01, "{}", gb.gm_tau_s);
        assert!((gb.gm_sigma - 3.162e-4).abs() < 1e-6, "{}", gb.gm_sigma);
        let (vrw, ab) = StateSpaceModel::SEED_ACCEL.to_continuous(0.01).unwrap();
        assert!((vrw - 1e-3).abs() < 1e-12);
        assert!(ab.gm_tau_s.is_infinite());
        assert!((ab.rw_density - 3e-5).abs() < 1e-12);
        assert!((ab.initial_sigma - 7.1414e-4).abs() < 1e-7);
        // A fast-decorrelating state is folded into the white noise.
        let fast = StateSpaceModel {
            a: 0.02,
            ..StateSpaceModel::SEED_ACCEL
        };
        let (w, p) = fast.to_continuous(0.01).unwrap();
        assert!(w > 1e-3 && p.filter_q() == 0.0);
        assert!(
            StateSpaceModel {
                a: 1.5,
                ..StateSpaceModel::SEED_ACCEL
            }
            .to_continuous(0.01)
            .is_err()
        );
    }

    #[test]
    fn datasheet_form_roundtrips() {
        for s in [ImuSpec::mems_mid_grade(), ImuSpec::mems_consumer_grade()] {
            let back = ImuSpecConfig::from_spec(&s).to_spec().unwrap();
            assert!((back.gyro_arw[0] - s.gyro_arw[0]).abs() < 1e-15);
            assert!((back.gyro_bias.gm_sigma - s.gyro_bias.gm_sigma).abs() < 1e-18);
            assert!((back.accel_bias.initial_sigma - s.accel_bias.initial_sigma).abs() < 1e-15);
            assert_eq!(back.gyro_bias.gm_tau_s, s.gyro_bias.gm_tau_s);
        }
    }

    #[test]
    fn two_forms_at_once_is_an_error() {
        let cfg = ImuSpecConfig {
            gyro_arw_deg_per_sqrt_h: Some(PerAxis::All(0.1)),
            vendor_table: Some(VendorTable::default()),
            ..Default::default()
        };
        assert_eq!(cfg.to_spec(), Err(SpecError::Ambiguous));
        let bad = ImuSpecConfig {
            gyro_arw_deg_per_sqrt_h: Some(PerAxis::All(-1.0)),
            ..Default::default()
        };
        assert!(bad.to_spec().is_err());
    }
}
