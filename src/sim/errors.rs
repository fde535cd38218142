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
    fn new(proc: &ErrorProcess, r: &mut ChaCha8Rng) -> Self {
        BiasChannel {
            constant: gauss3(r) * proc.initial_sigma,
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
                gyro_bias: BiasChannel::new(&spec.gyro_bias, &mut rng),
                accel_bias: BiasChannel::new(&spec.accel_bias, &mut rng),
                gyro_scale: gauss3(&mut rng) * spec.gyro_scale_sigma,
                accel_scale: gauss3(&mut rng) * spec.accel_scale_sigma,
            },
            ImuErrorModel::StateSpace(ss) => State::StateSpace {
                spec: *ss,
                x_gyro: gauss3(&mut rng) * ss.gyro.sp,
                x_accel: gauss3(&mut rng) * ss.accel.sp,
            },
        };
        ImuCorruptor { state, rng }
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
