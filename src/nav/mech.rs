//! Strapdown mechanization in the local-level NED frame, with Earth rate and transport rate.
//!
//! The input is an [`ImuIncrement`]: angular and velocity increments (Δθ, Δv) of the body FRD frame with
//! respect to inertial space, integrated over one IMU interval `(t_s − dt_s, t_s]`. Rate samples are turned
//! into increments before they get here ([`ImuIncrement::from_rates`]). Attitude is a unit quaternion
//! `q_nb` (body → NED), updated by rotation vectors with two-sample coning compensation; the velocity
//! increment gets the rotation and two-sample sculling compensation (the KF-GINS / Savage formulation).

use super::earth::{self, Geodetic};
use super::rotation::{quat_from_rotvec, skew};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// IMU increments over one interval ending at `t_s`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuIncrement {
    /// End of the interval (time of validity of the sample) [s].
    pub t_s: f64,
    /// Interval length [s].
    pub dt_s: f64,
    /// Angular increment ∫ω_ib^b dt [rad].
    pub dtheta_b: Vector3<f64>,
    /// Velocity increment ∫f^b dt [m/s].
    pub dvel_b: Vector3<f64>,
}

impl ImuIncrement {
    /// An increment from rates held constant over the interval.
    pub fn from_rates(t_s: f64, dt_s: f64, omega_ib_b: &Vector3<f64>, f_b: &Vector3<f64>) -> Self {
        ImuIncrement {
            t_s,
            dt_s,
            dtheta_b: omega_ib_b * dt_s,
            dvel_b: f_b * dt_s,
        }
    }

    /// Magnitudes no IMU on an aircraft can produce (100 g, 50 rad/s) mark a corrupt sample.
    pub fn is_plausible(&self) -> bool {
        self.is_finite()
            && self.dvel_b.norm() <= 1000.0 * self.dt_s
            && self.dtheta_b.norm() <= 50.0 * self.dt_s
    }

    pub fn is_finite(&self) -> bool {
        self.t_s.is_finite()
            && self.dt_s.is_finite()
            && self.dtheta_b.iter().all(|v| v.is_finite())
            && self.dvel_b.iter().all(|v| v.is_finite())
    }

    /// Mean angular rate over the interval [rad/s].
    pub fn omega_b(&self) -> Vector3<f64> {
        self.dtheta_b / self.dt_s
    }

    /// Mean specific force over the interval [m/s²].
    pub fn f_b(&self) -> Vector3<f64> {
        self.dvel_b / self.dt_s
    }

    /// Splits the interval at `t_split` (strictly inside it) by linear interpolation of the increments,
    /// as KF-GINS does to apply a GNSS fix at its own time of validity.
    pub fn split_at(&self, t_split: f64) -> (ImuIncrement, ImuIncrement) {
        let t0 = self.t_s - self.dt_s;
        let a = ((t_split - t0) / self.dt_s).clamp(0.0, 1.0);
        let first = ImuIncrement {
            t_s: t_split,
            dt_s: t_split - t0,
            dtheta_b: self.dtheta_b * a,
            dvel_b: self.dvel_b * a,
        };
        let second = ImuIncrement {
            t_s: self.t_s,
            dt_s: self.t_s - t_split,
            dtheta_b: self.dtheta_b * (1.0 - a),
            dvel_b: self.dvel_b * (1.0 - a),
        };
        (first, second)
    }
}

/// The nominal navigation state: position, velocity and attitude at a time.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NavState {
    pub t_s: f64,
    pub pos: Geodetic,
    /// Velocity w.r.t. the Earth, NED [m/s].
    pub v_n: Vector3<f64>,
    /// Attitude, body FRD → NED.
    pub q_nb: UnitQuaternion<f64>,
}

impl NavState {
    pub fn is_finite(&self) -> bool {
        self.t_s.is_finite()
            && self.pos.is_finite()
            && self.v_n.iter().all(|v| v.is_finite())
            && self.q_nb.coords.iter().all(|v| v.is_finite())
    }
}

/// Earth quantities at one point, computed once per step (each needs trigonometry).
#[derive(Debug, Clone, Copy)]
pub struct EarthAt {
    pub sin_lat: f64,
    pub cos_lat: f64,
    /// R_M + h [m].
    pub rm_h: f64,
    /// R_N + h [m].
    pub rn_h: f64,
    /// Normal gravity [m/s²] (down).
    pub g: f64,
    pub omega_ie_n: Vector3<f64>,
}

impl EarthAt {
    pub fn new(pos: &Geodetic) -> Self {
        // One sine/cosine serves the radii, gravity and Earth rate (this runs at the IMU rate).
        let (s, c) = pos.lat_rad.sin_cos();
        let s2 = s * s;
        let w2 = 1.0 - earth::WGS84_E2 * s2;
        let w = w2.sqrt();
        let rn = earth::WGS84_A / w;
        let rm = rn * (1.0 - earth::WGS84_E2) / w2;
        EarthAt {
            sin_lat: s,
            cos_lat: c,
            rm_h: rm + pos.alt_m,
            rn_h: rn + pos.alt_m,
            g: earth::normal_gravity_s2(s2, w, pos.alt_m),
            omega_ie_n: Vector3::new(earth::OMEGA_IE * c, 0.0, -earth::OMEGA_IE * s),
        }
    }

    /// Transport rate for a velocity at this point [rad/s].
    #[inline]
    pub fn omega_en_n(&self, v_n: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            v_n.y / self.rn_h,
            -v_n.x / self.rm_h,
            -v_n.y * self.sin_lat / (self.cos_lat * self.rn_h),
        )
    }
}

/// Advances `s` over the increment `cur`; `prev` is the previous increment (zero at start), used by the
/// two-sample coning and sculling terms. Both increments must already be corrected for sensor errors.
pub fn mechanize(s: &NavState, prev: &ImuIncrement, cur: &ImuIncrement) -> NavState {
    let dt = cur.dt_s;
    let dth = &cur.dtheta_b;
    let dv = &cur.dvel_b;

    // Rotation + sculling compensated velocity increment, and coning compensated rotation vector.
    let dv_b = dv + 0.5 * dth.cross(dv) + (prev.dtheta_b.cross(dv) + prev.dvel_b.cross(dth)) / 12.0;
    let phi_b = dth + prev.dtheta_b.cross(dth) / 12.0;

    let e = EarthAt::new(&s.pos);
    let c_nb: Matrix3<f64> = s.q_nb.to_rotation_matrix().into_inner();

    // Predictor with the old velocity, then corrector with the mid-interval velocity, so that the
    // Coriolis and transport terms are second-order accurate.
    let w_en0 = e.omega_en_n(&s.v_n);
    let w_in0 = e.omega_ie_n + w_en0;
    let dvf_n = (Matrix3::identity() - 0.5 * dt * skew(&w_in0)) * (c_nb * dv_b);
    let g_n = Vector3::new(0.0, 0.0, e.g);
    let dvg0 = (g_n - (2.0 * e.omega_ie_n + w_en0).cross(&s.v_n)) * dt;
    let v_mid0 = s.v_n + 0.5 * (dvf_n + dvg0);
    let w_en_mid = e.omega_en_n(&v_mid0);
    let w_in_mid = e.omega_ie_n + w_en_mid;
    let dvf_n = (Matrix3::identity() - 0.5 * dt * skew(&w_in_mid)) * (c_nb * dv_b);
    let dvg = (g_n - (2.0 * e.omega_ie_n + w_en_mid).cross(&v_mid0)) * dt;
    let v_new = s.v_n + dvf_n + dvg;
    let v_mid = 0.5 * (s.v_n + v_new);

    // Position by the trapezoid rule on the curvilinear coordinates.
    let h_mid = s.pos.alt_m - 0.5 * v_mid.z * dt;
    let dh = h_mid - s.pos.alt_m;
    // cos(lat + δ) ≈ cos lat − δ·sin lat; δ < 1e−5 rad per step, so the error is below 1e−10.
    let dlat_half = 0.5 * v_mid.x * dt / e.rm_h;
    let cos_lat_mid = e.cos_lat - dlat_half * e.sin_lat;
    let pos = Geodetic {
        lat_rad: s.pos.lat_rad + v_mid.x * dt / (e.rm_h + dh),
        lon_rad: s.pos.lon_rad + v_mid.y * dt / ((e.rn_h + dh) * cos_lat_mid),
        alt_m: s.pos.alt_m - v_mid.z * dt,
    };

    // Attitude: body rotation on the right, navigation-frame rotation (Earth + transport rate) on the left.
    let w_in = e.omega_ie_n + e.omega_en_n(&v_mid);
    let q_nn = quat_from_rotvec(&(-w_in * dt));
    let q_bb = quat_from_rotvec(&phi_b);
    let mut q = q_nn * s.q_nb * q_bb;
    q.renormalize_fast();

    NavState {
        t_s: cur.t_s,
        pos,
        v_n: v_new,
        q_nb: q,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::rotation::quat_from_euler;

    /// The increments a perfect IMU at rest on the Earth measures.
    fn at_rest_increment(s: &NavState, t: f64, dt: f64) -> ImuIncrement {
        let e = EarthAt::new(&s.pos);
        let c_bn = s.q_nb.to_rotation_matrix().into_inner().transpose();
        let omega_b = c_bn * e.omega_ie_n;
        let f_b = c_bn * Vector3::new(0.0, 0.0, -e.g);
        // Earth rate also turns gravity seen from the body over the interval; the first order is enough.
        ImuIncrement::from_rates(t, dt, &omega_b, &f_b)
    }

    #[test]
    fn at_rest_the_position_is_held_with_earth_rate() {
        let mut s = NavState {
            t_s: 0.0,
            pos: Geodetic::from_deg(45.0, 7.0, 300.0),
            v_n: Vector3::zeros(),
            q_nb: quat_from_euler(0.02, -0.03, 1.0),
        };
        let dt = 0.01;
        let mut prev = ImuIncrement::default();
        let start = s;
        for k in 1..=60_000 {
            let inc = at_rest_increment(&start, k as f64 * dt, dt);
            s = mechanize(&s, &prev, &inc);
            prev = inc;
        }
        // 600 s at rest with a perfect IMU: a few centimetres at most.
        let d = s.pos.ned_from(&start.pos);
        assert!(d.norm() < 0.05, "drift {d:?}");
        assert!(s.v_n.norm() < 1e-3, "velocity {:?}", s.v_n);
        let dq = start.q_nb.inverse() * s.q_nb;
        assert!(dq.angle() < 1e-6, "attitude drift {}", dq.angle());
    }

    #[test]
    fn split_increment_adds_up() {
        let inc = ImuIncrement {
            t_s: 1.0,
            dt_s: 0.01,
            dtheta_b: Vector3::new(0.01, 0.02, -0.03),
            dvel_b: Vector3::new(0.1, 0.0, -0.098),
        };
        let (a, b) = inc.split_at(0.9975);
        assert!((a.dt_s - 0.0075).abs() < 1e-12 && (b.dt_s - 0.0025).abs() < 1e-12);
        assert!((a.dtheta_b + b.dtheta_b - inc.dtheta_b).norm() < 1e-15);
        assert!((a.dvel_b + b.dvel_b - inc.dvel_b).norm() < 1e-15);
        assert_eq!(a.t_s, 0.9975);
        assert_eq!(b.t_s, 1.0);
    }
}
