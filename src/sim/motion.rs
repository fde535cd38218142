//! Motion definition: a list of segments in the five modes of the seed study's path generator, and the
//! truth generator that turns them into a trajectory with exact IMU increments.
//!
//! The vehicle moves along its body x axis at an air-relative speed `V` (plus a constant wind), its
//! attitude given by ZYX Euler angles (roll, pitch, heading). Each segment commands:
//! 1. `rates`: Euler angle rates [°/s] and a speed rate [m/s²] directly;
//! 2. `abs`: an absolute attitude [°] and speed [m/s] to reach;
//! 3. `rel`: an attitude change and a speed change relative to the segment start;
//! 4. `abs_att_rel_vel`: absolute attitude, relative speed change;
//! 5. `rel_att_abs_vel`: relative attitude, absolute speed;
//!
//! each with a maximum duration. In modes 2–5 every channel follows its target as a critically damped
//! second-order system, and the segment ends when the targets are reached (or at its maximum duration,
//! so the real flight must be checked afterwards, exactly as in the seed). In mode 1 the rates follow
//! the command with a first-order lag. With `coordinated_turns` the roll channel tracks the bank angle
//! of a coordinated turn, atan(V·ψ̇/g), instead of its own command.
//!
//! The truth is the RK4 solution of these ODEs at `substeps` per IMU interval; the IMU increments are
//! integrated by the same RK4 as quadrature states, so truth and IMU are consistent to ~1e−10.

use crate::nav::earth::{self, Geodetic, Radii};
use crate::nav::mech::ImuIncrement;
use crate::nav::rotation::{quat_from_euler, wrap_pi};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// One motion segment, as a row of the seed's table `[mode, p1, p2, p3, p4, max_time_s]` with angles in
/// degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub mode: u8,
    pub p: [f64; 4],
    pub max_time_s: f64,
}

impl Segment {
    pub fn from_row(row: &[f64]) -> Result<Segment, MotionError> {
        if row.len() != 6 {
            return Err(MotionError::RowLength(row.len()));
        }
        let mode = row[0];
        if !(1.0..=5.0).contains(&mode) || mode.fract() != 0.0 {
            return Err(MotionError::Mode(mode));
        }
        if !row.iter().all(|v| v.is_finite()) || row[5] < 0.0 {
            return Err(MotionError::Value);
        }
        Ok(Segment {
            mode: mode as u8,
            p: [row[1], row[2], row[3], row[4]],
            max_time_s: row[5],
        })
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MotionError {
    #[error("a motion row has 6 values [mode, p1, p2, p3, p4, max_time_s], this one has {0}")]
    RowLength(usize),
    #[error("motion mode must be 1…5, got {0}")]
    Mode(f64),
    #[error("motion values must be finite and durations non-negative")]
    Value,
    #[error("IMU rate must be positive and substeps ≥ 1")]
    Rate,
    #[error(
        "the speed became negative at t = {0:.2} s: the motion table asks for flying backwards"
    )]
    NegativeSpeed(f64),
}

/// How a trajectory starts and responds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionSetup {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
    #[serde(default)]
    pub roll_deg: f64,
    #[serde(default)]
    pub pitch_deg: f64,
    #[serde(default)]
    pub yaw_deg: f64,
    #[serde(default)]
    pub speed_mps: f64,
    /// Constant wind, NED [m/s]: ground velocity = C_nb·(V, 0, 0) + wind.
    #[serde(default)]
    pub wind_ned_mps: [f64; 3],
    /// Natural frequency of the attitude response in modes 2–5 [rad/s].
    #[serde(default = "default_att_wn")]
    pub attitude_wn_radps: f64,
    /// Natural frequency of the speed response in modes 2–5 [rad/s].
    #[serde(default = "default_speed_wn")]
    pub speed_wn_radps: f64,
    /// Time constant of the rate response in mode 1 [s].
    #[serde(default = "default_rate_tau")]
    pub rate_tau_s: f64,
    /// Bank into turns (roll follows atan(V·ψ̇/g)).
    #[serde(default)]
    pub coordinated_turns: bool,
}

fn default_att_wn() -> f64 {
    1.0
}
fn default_speed_wn() -> f64 {
    0.5
}
fn default_rate_tau() -> f64 {
    0.1
}

/// Truth at one IMU epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    pub t_s: f64,
    pub pos: Geodetic,
    pub v_n: Vector3<f64>,
    pub q_nb: UnitQuaternion<f64>,
    /// Euler angles (roll, pitch, yaw) [rad], yaw wrapped.
    pub euler: Vector3<f64>,
    /// Body angular rate w.r.t. inertial space [rad/s] and specific force [m/s²] at this instant.
    pub omega_ib_b: Vector3<f64>,
    pub f_b: Vector3<f64>,
}

/// A generated flight: truth at every IMU epoch and the error-free IMU increments between them
/// (`imu[k]` covers `(truth[k].t_s, truth[k+1].t_s]`).
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub imu_rate_hz: f64,
    pub truth: Vec<TruthSample>,
    pub imu: Vec<ImuIncrement>,
    pub wind_n: Vector3<f64>,
}

impl Trajectory {
    pub fn duration_s(&self) -> f64 {
        match (self.truth.first(), self.truth.last()) {
            (Some(a), Some(b)) => b.t_s - a.t_s,
            _ => 0.0,
        }
    }
    /// Ground distance flown [m].
    pub fn distance_m(&self) -> f64 {
        self.truth
            .windows(2)
            .map(|w| 0.5 * (w[0].v_n.norm() + w[1].v_n.norm()) * (w[1].t_s - w[0].t_s))
            .sum()
    }
    /// Truth interpolated at `t_s` (linear in position/velocity, slerp in attitude).
    pub fn truth_at(&self, t_s: f64) -> Option<TruthSample> {
        let first = self.truth.first()?;
        let dt = 1.0 / self.imu_rate_hz;
        let x = (t_s - first.t_s) / dt;
        if x < -1e-9 || x > (self.truth.len() - 1) as f64 + 1e-9 {
            return None;
        }
        let k = (x.floor() as usize).min(self.truth.len().saturating_sub(2));
        let a = &self.truth[k];
        let b = &self.truth[(k + 1).min(self.truth.len() - 1)];
        let u = (x - k as f64).clamp(0.0, 1.0);
        Some(interpolate(a, b, u))
    }
}

/// Linear/slerp interpolation between two truth samples at fraction `u`.
pub fn interpolate(a: &TruthSample, b: &TruthSample, u: f64) -> TruthSample {
    let pos = Geodetic {
        lat_rad: a.pos.lat_rad + u * (b.pos.lat_rad - a.pos.lat_rad),
        lon_rad: a.pos.lon_rad + u * wrap_pi(b.pos.lon_rad - a.pos.lon_rad),
        alt_m: a.pos.alt_m + u * (b.pos.alt_m - a.pos.alt_m),
    };
    let q = a.q_nb.slerp(&b.q_nb, u);
    let (r, p, y) = crate::nav::rotation::euler_from_quat(&q);
    TruthSample {
        t_s: a.t_s + u * (b.t_s - a.t_s),
        pos,
        v_n: a.v_n.lerp(&b.v_n, u),
        q_nb: q,
        euler: Vector3::new(r, p, y),
        omega_ib_b: a.omega_ib_b.lerp(&b.omega_ib_b, u),
        f_b: a.f_b.lerp(&b.f_b, u),
    }
}

/// The ODE state: Euler angles, their rates, speed, its rate, position, and the IMU quadratures.
#[derive(Debug, Clone, Copy)]
struct State {
    att: Vector3<f64>,
    att_rate: Vector3<f64>,
    speed: f64,
    speed_rate: f64,
    lat: f64,
    lon: f64,
    alt: f64,
    int_omega: Vector3<f64>,
    int_f: Vector3<f64>,
}

impl State {
    fn axpy(&self, k: f64, d: &State) -> State {
        State {
            att: self.att + d.att * k,
            att_rate: self.att_rate + d.att_rate * k,
            speed: self.speed + d.speed * k,
            speed_rate: self.speed_rate + d.speed_rate * k,
            lat: self.lat + d.lat * k,
            lon: self.lon + d.lon * k,
            alt: self.alt + d.alt * k,
            int_omega: self.int_omega + d.int_omega * k,
            int_f: self.int_f + d.int_f * k,
        }
    }
}

/// What drives each channel during a segment.
#[derive(Debug, Clone, Copy)]
enum Drive {
    /// Track targets (attitude [rad], speed [m/s]) with second-order dynamics.
    Track { att: Vector3<f64>, speed: f64 },
    /// Follow commanded rates (attitude [rad/s], speed [m/s²]) with a first-order lag.
    Rates { att: Vector3<f64>, speed: f64 },
}

/// Euler-angle rates → body angular rate relative to NED, for ZYX angles.
fn omega_nb_b(att: &Vector3<f64>, rate: &Vector3<f64>) -> Vector3<f64> {
    let (sr, cr) = att.x.sin_cos();
    let (sp, cp) = att.y.sin_cos();
    Vector3::new(
        rate.x - sp * rate.z,
        cr * rate.y + sr * cp * rate.z,
        -sr * rate.y + cr * cp * rate.z,
    )
}

struct Model {
    setup: MotionSetup,
    wind_n: Vector3<f64>,
}

/// Kinematics at a state: (ground velocity NED, ω_ib^b, f^b, C_nb).
fn kinematics(m: &Model, s: &State) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>, Matrix3<f64>) {
    let q = quat_from_euler(s.att.x, s.att.y, s.att.z);
    let c_nb = q.to_rotation_matrix().into_inner();
    let v_b = Vector3::new(s.speed, 0.0, 0.0);
    let v_n = c_nb * v_b + m.wind_n;
    let w_nb_b = omega_nb_b(&s.att, &s.att_rate);
    let pos = Geodetic::new(s.lat, s.lon, s.alt);
    let w_ie = earth::omega_ie_n(s.lat);
    let w_en = earth::omega_en_n(&pos, &v_n);
    let c_bn = c_nb.transpose();
    let omega_ib_b = w_nb_b + c_bn * (w_ie + w_en);
    // d/dt(C_nb·v_b) = C_nb·(ω_nb^b × v_b + v̇_b); the wind is constant.
    let vdot_n = c_nb * (w_nb_b.cross(&v_b) + Vector3::new(s.speed_rate, 0.0, 0.0));
    let g_n = earth::gravity_n(&pos);
    let f_n = vdot_n + (2.0 * w_ie + w_en).cross(&v_n) - g_n;
    (v_n, omega_ib_b, c_bn * f_n, c_nb)
}

fn derivative(m: &Model, s: &State, drive: &Drive) -> State {
    let wn = m.setup.attitude_wn_radps;
    let wv = m.setup.speed_wn_radps;
    let tau = m.setup.rate_tau_s;
    let (mut att_acc, speed_acc) = match drive {
        Drive::Track { att, speed } => {
            let mut e = att - s.att;
            e.z = wrap_pi(e.z);
            (
                e * (wn * wn) - s.att_rate * (2.0 * wn),
                (speed - s.speed) * wv * wv - 2.0 * wv * s.speed_rate,
            )
        }
        Drive::Rates { att, speed } => ((att - s.att_rate) / tau, (speed - s.speed_rate) / tau),
    };
    if m.setup.coordinated_turns {
        // Roll tracks the coordinated-turn bank angle with a faster response.
        let g = earth::normal_gravity(s.lat, s.alt);
        let bank = (s.speed * s.att_rate.z / g).atan();
        let wr = 3.0 * wn;
        att_acc.x = (bank - s.att.x) * wr * wr - 2.0 * wr * s.att_rate.x;
    }
    let (v_n, omega_ib_b, f_b, _) = kinematics(m, s);
    let r = Radii::at(s.lat);
    State {
        att: s.att_rate,
        att_rate: att_acc,
        speed: s.speed_rate,
        speed_rate: speed_acc,
        lat: v_n.x / (r.meridian_m + s.alt),
        lon: v_n.y / ((r.normal_m + s.alt) * s.lat.cos()),
        alt: -v_n.z,
        int_omega: omega_ib_b,
        int_f: f_b,
    }
}

fn rk4(m: &Model, s: &State, drive: &Drive, h: f64) -> State {
    let k1 = derivative(m, s, drive);
    let k2 = derivative(m, &s.axpy(0.5 * h, &k1), drive);
    let k3 = derivative(m, &s.axpy(0.5 * h, &k2), drive);
    let k4 = derivative(m, &s.axpy(h, &k3), drive);
    let mut out = *s;
    out = out.axpy(h / 6.0, &k1);
    out = out.axpy(h / 3.0, &k2);
    out = out.axpy(h / 3.0, &k3);
    out = out.axpy(h / 6.0, &k4);
    out
}

fn sample_of(m: &Model, s: &State, t: f64) -> TruthSample {
    let (v_n, omega_ib_b, f_b, _) = kinematics(m, s);
    let q = quat_from_euler(s.att.x, s.att.y, s.att.z);
    let (r, p, y) = crate::nav::rotation::euler_from_quat(&q);
    TruthSample {
        t_s: t,
        pos: Geodetic::new(s.lat, s.lon, s.alt),
        v_n,
        q_nb: q,
        euler: Vector3::new(r, p, y),
        omega_ib_b,
        f_b,
    }
}

/// Generates the trajectory of `segments` from `setup`, at `imu_rate_hz` with `substeps` RK4 steps per
/// IMU interval. `t0_s` is the time of the first sample.
pub fn generate(
    setup: &MotionSetup,
    segments: &[Segment],
    imu_rate_hz: f64,
    substeps: usize,
    t0_s: f64,
) -> Result<Trajectory, MotionError> {
    if !(imu_rate_hz > 0.0 && imu_rate_hz.is_finite()) || substeps == 0 {
        return Err(MotionError::Rate);
    }
    let model = Model {
        setup: *setup,
        wind_n: Vector3::from(setup.wind_ned_mps),
    };
    let dt = 1.0 / imu_rate_hz;
    let h = dt / substeps as f64;
    let mut s = State {
        att: Vector3::new(setup.roll_deg, setup.pitch_deg, setup.yaw_deg) * DEG,
        att_rate: Vector3::zeros(),
        speed: setup.speed_mps,
        speed_rate: 0.0,
        lat: setup.lat_deg * DEG,
        lon: setup.lon_deg * DEG,
        alt: setup.alt_m,
        int_omega: Vector3::zeros(),
        int_f: Vector3::zeros(),
    };
    let mut truth = vec![sample_of(&model, &s, t0_s)];
    let mut imu = Vec::new();
    let mut k: u64 = 0;
    let mut sub: usize = 0;
    for seg in segments {
        let start_att = s.att;
        let start_speed = s.speed;
        let p = seg.p;
        let abs_att = Vector3::new(p[0], p[1], p[2]) * DEG;
        let drive = match seg.mode {
            1 => Drive::Rates {
                att: abs_att,
                speed: p[3],
            },
            2 => Drive::Track {
                att: abs_att,
                speed: p[3],
            },
            3 => Drive::Track {
                att: start_att + abs_att,
                speed: start_speed + p[3],
            },
            4 => Drive::Track {
                att: abs_att,
                speed: start_speed + p[3],
            },
            _ => Drive::Track {
                att: start_att + abs_att,
                speed: p[3],
            },
        };
        let n_max = (seg.max_time_s / h).round() as u64;
        let mut n = 0u64;
        while n < n_max {
            s = rk4(&model, &s, &drive, h);
            n += 1;
            sub += 1;
            if sub == substeps {
                sub = 0;
                k += 1;
                let t = t0_s + k as f64 * dt;
                imu.push(ImuIncrement {
                    t_s: t,
                    dt_s: dt,
                    dtheta_b: s.int_omega,
                    dvel_b: s.int_f,
                });
                s.int_omega = Vector3::zeros();
                s.int_f = Vector3::zeros();
                truth.push(sample_of(&model, &s, t));
                if s.speed < -1e-6 {
                    return Err(MotionError::NegativeSpeed(t - t0_s));
                }
                // Targets reached: the segment ends (at an IMU epoch, like the seed's generator).
                if let Drive::Track { att, speed } = drive {
                    let mut e = att - s.att;
                    e.z = wrap_pi(e.z);
                    if model.setup.coordinated_turns {
                        e.x = 0.0;
                    }
                    let rates = if model.setup.coordinated_turns {
                        Vector3::new(0.0, s.att_rate.y, s.att_rate.z)
                    } else {
                        s.att_rate
                    };
                    if e.norm() < 1e-4
                        && rates.norm() < 1e-4
                        && (speed - s.speed).abs() < 1e-3
                        && s.speed_rate.abs() < 1e-4
                    {
                        break;
                    }
                }
            }
        }
    }
    Ok(Trajectory {
        imu_rate_hz,
        truth,
        imu,
        wind_n: model.wind_n,
    })
}
