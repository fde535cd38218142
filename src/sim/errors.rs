//! IMU error models applied to error-free increments, seeded and deterministic.
//!
//! Two vocabularies:
//! - **Physical** ([`ImuSpec`]): per axis a constant turn-on bias, a first-order Gauss–Markov bias, a bias
//!   random walk, white noise (ARW/VRW) and a constant scale-factor error;
//!   `Δθ̃ = (1 + s)·Δθ + b·Δt + n`, the same for Δv.
//! - **The seed's state-space model** ([`StateSpaceSpec`]), applied exactly as its `AddIMUErr`: per axis
//!   x[k+1] = A·x[k] + B·w[k], rate output = u + C·x[k] + D·v[k], x[0] ~ N(0, sP²), at the IMU step.
//!
//! Random numbers come from ChaCha8 streams keyed by (seed, stream), so the IMU noise of a seed does not
//! change when, say, the GNSS settings do.

use crate::nav::imu_spec::{ErrorProcess, ImuSpec, StateSpaceModel, StateSpaceSpec};
use crate::nav::mech::ImuIncrement;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Independent random streams of one simulated flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    Imu = 1,
    Gnss = 2,
    Init = 3,
    Outliers = 4,
    Vibration = 5,
    GnssCorrelated = 6,
}

/// A seeded generator for `stream` of flight `seed`.
pub fn rng_for(seed: u64, stream: Stream) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream as u64);
    r
}

#[inline]
pub fn gauss(r: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(r)
}

pub fn gauss3(r: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(gauss(r), gauss(r), gauss(r))
}

/// The error model to apply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ImuErrorModel {
    Physical(ImuSpec),
    StateSpace(StateSpaceSpec),
}

/// One bias channel (3 axes) of the physical model.
#[derive(Debug, Clone)]
struct BiasChannel {
    constant: Vector3<f64>,
    gm: Vector3<f64>,
    rw: Vector3<f64>,
    proc: ErrorProcess,
}

impl BiasChannel {
    /// `turn_on` is the constant part's σ per axis (the same draws as a scalar σ when they agree).
    fn new(proc: &ErrorProcess, turn_on: [f64; 3], r: &mut ChaCha8Rng) -> Self {
        BiasChannel {
            constant: gauss3(r).component_mul(&Vector3::from(turn_on)),
            gm: gauss3(r) * proc.gm_sigma,
            rw: Vector3::zeros(),
            proc: *proc,
        }
    }
    fn value(&self) -> Vector3<f64> {
        self.constant + self.gm + self.rw
    }
    fn step(&mut self, dt: f64, r: &mut ChaCha8Rng) {
        if self.proc.gm_sigma > 0.0 && self.proc.gm_tau_s.is_finite() {
            let a = (-dt / self.proc.gm_tau_s).exp();
            let s = self.proc.gm_sigma * (1.0 - a * a).sqrt();
            self.gm = self.gm * a + gauss3(r) * s;
        }
        if self.proc.rw_density > 0.0 {
            self.rw += gauss3(r) * (self.proc.rw_density * dt.sqrt());
        }
    }
}

// One per simulated flight, touched at every sample: the 300 bytes of difference cost nothing and
// boxing would add an indirection on the hot path.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum State {
    Physical {
        spec: ImuSpec,
        gyro_bias: BiasChannel,
        accel_bias: BiasChannel,
        gyro_scale: Vector3<f64>,
        accel_scale: Vector3<f64>,
    },
    StateSpace {
        spec: StateSpaceSpec,
        x_gyro: Vector3<f64>,
        x_accel: Vector3<f64>,
    },
}

/// Applies an error model to a stream of error-free increments.
#[derive(Debug, Clone)]
pub struct ImuCorruptor {
    state: State,
    rng: ChaCha8Rng,
    vibration: Option<VibrationState>,
}

/// Vibration of the airframe (rotors, engine) as the IMU feels it: per axis a sum of sinusoids with
/// random frequencies in a band and random phases, integrated exactly over each sample interval (so
/// it aliases as a real sensor's does). Simulation only: the filter is not told.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Vibration {
    /// RMS specific force per axis [m/s²] and angular rate per axis [rad/s].
    pub accel_rms_mps2: f64,
    pub gyro_rms_radps: f64,
    /// Band [Hz].
    pub band_hz: [f64; 2],
}

impl Default for Vibration {
    /// None, in the rotor/engine band of 20–80 Hz once switched on.
    fn default() -> Self {
        Vibration {
            accel_rms_mps2: 0.0,
            gyro_rms_radps: 0.0,
            band_hz: [20.0, 80.0],
        }
    }
}

/// Sinusoids per axis and sensor.
const VIB_TONES: usize = 6;

#[derive(Debug, Clone)]
struct VibrationState {
    /// Per sensor (gyro, accel), axis and tone: (amplitude, angular frequency [rad/s], phase).
    tones: [[[(f64, f64, f64); VIB_TONES]; 3]; 2],
}

impl VibrationState {
    fn new(v: &Vibration, r: &mut ChaCha8Rng) -> Self {
        let mut u = |lo: f64, hi: f64| -> f64 {
            let x: f64 = rand_distr::StandardUniform.sample(r);
            lo + (hi - lo) * x
        };
        let mut tones = [[[(0.0, 0.0, 0.0); VIB_TONES]; 3]; 2];
        for (s, rms) in [v.gyro_rms_radps, v.accel_rms_mps2].into_iter().enumerate() {
            // N sinusoids of amplitude a have an RMS of a·√(N/2).
            let a = rms * (2.0 / VIB_TONES as f64).sqrt();
            for axis in tones[s].iter_mut() {
                for t in axis.iter_mut() {
                    let f = u(v.band_hz[0], v.band_hz[1]);
                    let ph = u(0.0, std::f64::consts::TAU);
                    *t = (a, std::f64::consts::TAU * f, ph);
                }
            }
        }
        VibrationState { tones }
    }

    /// The integral over (t − dt, t] per axis of the gyro (0) or accelerometer (1) vibration.
    fn increment(&self, sensor: usize, t: f64, dt: f64) -> Vector3<f64> {
        let mut out = Vector3::zeros();
        for (i, axis) in self.tones[sensor].iter().enumerate() {
            out[i] = axis
                .iter()
                .map(|&(a, w, ph)| a / w * ((w * (t - dt) + ph).cos() - (w * t + ph).cos()))
                .sum();
        }
        out
    }
}

/// The true sensor errors at one sample, for analysis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrueImuErrors {
    pub gyro_bias_b: Vector3<f64>,
    pub accel_bias_b: Vector3<f64>,
}

impl ImuCorruptor {
    pub fn new(model: &ImuErrorModel, seed: u64) -> Self {
        let mut rng = rng_for(seed, Stream::Imu);
        let state = match model {
            ImuErrorModel::Physical(spec) => State::Physical {
                spec: *spec,
                gyro_bias: BiasChannel::new(&spec.gyro_bias, spec.turn_on_axes().0, &mut rng),
                accel_bias: BiasChannel::new(&spec.accel_bias, spec.turn_on_axes().1, &mut rng),
                gyro_scale: gauss3(&mut rng) * spec.gyro_scale_sigma,
                accel_scale: gauss3(&mut rng) * spec.accel_scale_sigma,
            },
            ImuErrorModel::StateSpace(ss) => State::StateSpace {
                spec: *ss,
                x_gyro: gauss3(&mut rng) * ss.gyro.sp,
                x_accel: gauss3(&mut rng) * ss.accel.sp,
            },
        };
        ImuCorruptor {
            state,
            rng,
            vibration: None,
        }
    }

    /// Adds airframe vibration (its own random stream: the other errors stay as they were).
    pub fn with_vibration(mut self, v: &Vibration, seed: u64) -> Self {
        if (v.accel_rms_mps2 > 0.0 || v.gyro_rms_radps > 0.0) && v.band_hz[0] > 0.0 {
            let mut r = rng_for(seed, Stream::Vibration);
            self.vibration = Some(VibrationState::new(v, &mut r));
        }
        self
    }

    /// The current true bias (rate units), before the next sample.
    pub fn true_errors(&self) -> TrueImuErrors {
        match &self.state {
            State::Physical {
                gyro_bias,
                accel_bias,
                ..
            } => TrueImuErrors {
                gyro_bias_b: gyro_bias.value(),
                accel_bias_b: accel_bias.value(),
            },
            State::StateSpace {
                spec,
                x_gyro,
                x_accel,
            } => TrueImuErrors {
                gyro_bias_b: x_gyro * spec.gyro.c,
                accel_bias_b: x_accel * spec.accel.c,
            },
        }
    }

    /// The measured increment for an error-free one.
    pub fn corrupt(&mut self, ideal: &ImuIncrement) -> ImuIncrement {
        let mut out = self.corrupt_sensor(ideal);
        if let Some(v) = &self.vibration {
            out.dtheta_b += v.increment(0, ideal.t_s, ideal.dt_s);
            out.dvel_b += v.increment(1, ideal.t_s, ideal.dt_s);
        }
        out
    }

    fn corrupt_sensor(&mut self, ideal: &ImuIncrement) -> ImuIncrement {
        let dt = ideal.dt_s;
        let r = &mut self.rng;
        match &mut self.state {
            State::Physical {
                spec,
                gyro_bias,
                accel_bias,
                gyro_scale,
                accel_scale,
            } => {
                let sq = dt.sqrt();
                let n_g = gauss3(r).component_mul(&Vector3::from(spec.gyro_arw)) * sq;
                let n_a = gauss3(r).component_mul(&Vector3::from(spec.accel_vrw)) * sq;
                let out = ImuIncrement {
                    t_s: ideal.t_s,
                    dt_s: dt,
                    dtheta_b: ideal.dtheta_b.component_mul(&gyro_scale.add_scalar(1.0))
                        + gyro_bias.value() * dt
                        + n_g,
                    dvel_b: ideal.dvel_b.component_mul(&accel_scale.add_scalar(1.0))
                        + accel_bias.value() * dt
                        + n_a,
                };
                gyro_bias.step(dt, r);
                accel_bias.step(dt, r);
                out
            }
            State::StateSpace {
                spec,
                x_gyro,
                x_accel,
            } => {
                let step = |m: &StateSpaceModel, x: &mut Vector3<f64>, r: &mut ChaCha8Rng| {
                    let out = *x * m.c + gauss3(r) * m.d;
                    *x = *x * m.a + gauss3(r) * m.b;
                    out
                };
                let eg = step(&spec.gyro, x_gyro, r);
                let ea = step(&spec.accel, x_accel, r);
                ImuIncrement {
                    t_s: ideal.t_s,
                    dt_s: dt,
                    dtheta_b: ideal.dtheta_b + eg * dt,
                    dvel_b: ideal.dvel_b + ea * dt,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_noise_different_seed_different() {
        let spec = ImuSpec::mems_mid_grade();
        let ideal = ImuIncrement {
            t_s: 0.01,
            dt_s: 0.01,
            dtheta_b: Vector3::zeros(),
            dvel_b: Vector3::new(0.0, 0.0, -0.098),
        };
        let run = |seed| {
            let mut c = ImuCorruptor::new(&ImuErrorModel::Physical(spec), seed);
            (0..100).map(|_| c.corrupt(&ideal)).collect::<Vec<_>>()
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }

    #[test]
    fn white_noise_has_the_specified_density() {
        let mut spec = ImuSpec::perfect();
        spec.gyro_arw = [1e-3; 3];
        let mut c = ImuCorruptor::new(&ImuErrorModel::Physical(spec), 1);
        let ideal = ImuIncrement {
            t_s: 0.0,
            dt_s: 0.01,
            ..Default::default()
        };
        let n = 20_000;
        let var: f64 = (0..n)
            .map(|_| c.corrupt(&ideal).dtheta_b.x.powi(2))
            .sum::<f64>()
            / n as f64;
        // σ² of an increment = ARW²·dt.
        let expect = 1e-6 * 0.01;
        assert!((var / expect - 1.0).abs() < 0.05, "{var} vs {expect}");
    }
}

#[cfg(test)]
mod vibration_tests {
    use super::*;

    #[test]
    fn vibration_has_its_rms_and_a_seed_of_its_own() {
        // A perfect IMU at rest, 1 kHz, with 2 m/s² and 2 °/s RMS of 20–80 Hz vibration.
        let v = Vibration {
            accel_rms_mps2: 2.0,
            gyro_rms_radps: 2f64.to_radians(),
            band_hz: [20.0, 80.0],
        };
        let ideal = |k: usize| ImuIncrement {
            t_s: (k + 1) as f64 * 1e-3,
            dt_s: 1e-3,
            dtheta_b: Vector3::zeros(),
            dvel_b: Vector3::zeros(),
        };
        let model = ImuErrorModel::Physical(ImuSpec::perfect());
        let mut c = ImuCorruptor::new(&model, 3).with_vibration(&v, 3);
        let n = 20_000;
        let (mut sa, mut sg) = (0.0, 0.0);
        for k in 0..n {
            let o = c.corrupt(&ideal(k));
            sa += (o.dvel_b / o.dt_s).norm_squared();
            sg += (o.dtheta_b / o.dt_s).norm_squared();
        }
        // RMS per axis; the mean over 1 ms lowers it by sinc(f·dt) ≤ 1 % in this band (measured
        // 1.967 m/s², 1.991 °/s: 6 tones per axis, finite sums).
        let rms_a = (sa / (3 * n) as f64).sqrt();
        let rms_g = (sg / (3 * n) as f64).sqrt().to_degrees();
        println!("RMS {rms_a:.4} m/s², {rms_g:.4} °/s");
        assert!((rms_a - 2.0).abs() < 0.06, "{rms_a}");
        assert!((rms_g - 2.0).abs() < 0.06, "{rms_g}");
        // Without vibration the same seed gives the same sensor errors as before it existed.
        let mut a = ImuCorruptor::new(&ImuErrorModel::Physical(ImuSpec::mems_mid_grade()), 5);
        let mut b = ImuCorruptor::new(&ImuErrorModel::Physical(ImuSpec::mems_mid_grade()), 5)
            .with_vibration(&Vibration::default(), 5);
        assert_eq!(a.corrupt(&ideal(0)), b.corrupt(&ideal(0)));
    }
}
