//! Rotation helpers: skew matrices, rotation vectors, ZYX Euler angles (for display only), angle wrapping.
//!
//! Conventions: `q_nb` / `c_nb` rotate body FRD → NED (`v_n = c_nb · v_b`). Euler angles are ZYX
//! (yaw about down, then pitch about the new y, then roll about x); yaw 0 = north, clockwise positive.
//! Attitude is always carried as a unit quaternion; Euler angles are computed from it, never integrated.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use std::f64::consts::PI;

/// The skew-symmetric cross-product matrix: `skew(a) * b == a × b`.
#[inline]
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Quaternion of a rotation vector (exponential map). Below 0.01 rad (every IMU step of a flying
/// vehicle) the series cos(θ/2) = 1 − θ²/8 + θ⁴/384, sin(θ/2)/θ = ½ − θ²/48 + θ⁴/3840 is exact to double
/// precision (the next terms are below 1e−18) and avoids the trigonometry of the general map.
#[inline]
pub fn quat_from_rotvec(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    let a2 = v.norm_squared();
    if a2 < 1e-4 {
        let a4 = a2 * a2;
        let c = 1.0 - a2 / 8.0 + a4 / 384.0;
        let s = 0.5 - a2 / 48.0 + a4 / 3840.0;
        UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(c, s * v.x, s * v.y, s * v.z))
    } else {
        UnitQuaternion::from_scaled_axis(*v)
    }
}

/// Rotation vector of a quaternion (logarithm map), angle in [0, π].
#[inline]
pub fn rotvec_from_quat(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    q.scaled_axis()
}

/// ZYX Euler angles (roll, pitch, yaw) [rad] → quaternion `q_nb`.
#[inline]
pub fn quat_from_euler(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> UnitQuaternion<f64> {
    // nalgebra composes yaw · pitch · roll, which is the aerospace ZYX body→NED rotation.
    UnitQuaternion::from_euler_angles(roll_rad, pitch_rad, yaw_rad)
}

/// Quaternion `q_nb` → ZYX Euler angles (roll, pitch, yaw) [rad]; yaw in (−π, π].
#[inline]
pub fn euler_from_quat(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    euler_from_dcm(&q.to_rotation_matrix().into_inner())
}

/// DCM `c_nb` → ZYX Euler angles (roll, pitch, yaw). Pitch is clamped at ±90° so a rounding excess
/// never produces NaN.
pub fn euler_from_dcm(c: &Matrix3<f64>) -> (f64, f64, f64) {
    let s = (-c[(2, 0)]).clamp(-1.0, 1.0);
    let pitch = s.asin();
    let roll = c[(2, 1)].atan2(c[(2, 2)]);
    let yaw = c[(1, 0)].atan2(c[(0, 0)]);
    (roll, pitch, yaw)
}

/// Wraps an angle to (−π, π].
#[inline]
pub fn wrap_pi(a: f64) -> f64 {
    if !a.is_finite() {
        return a;
    }
    let mut x = a % (2.0 * PI);
    if x <= -PI {
        x += 2.0 * PI;
    } else if x > PI {
        x -= 2.0 * PI;
    }
    x
}

/// Wraps an angle in degrees to (−180, 180].
#[inline]
pub fn wrap_180(a_deg: f64) -> f64 {
    wrap_pi(a_deg.to_radians()).to_degrees()
}

/// Heading (yaw) of the body x axis projected on the horizontal plane, robust near ±90° pitch.
pub fn heading_of(c_nb: &Matrix3<f64>) -> f64 {
    c_nb[(1, 0)].atan2(c_nb[(0, 0)])
}

/// Rotation matrix about the NED down axis by `yaw` (a pure heading rotation).
pub fn rot_z(yaw_rad: f64) -> Matrix3<f64> {
    let (s, c) = yaw_rad.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_roundtrip() {
        for &(r, p, y) in &[
            (0.1, -0.2, 3.0),
            (-1.0, 0.5, -2.5),
            (0.0, 0.0, PI),
            (0.3, 1.2, -0.1),
        ] {
            let q = quat_from_euler(r, p, y);
            let (r2, p2, y2) = euler_from_quat(&q);
            assert!((r - r2).abs() < 1e-12 && (p - p2).abs() < 1e-12);
            assert!(wrap_pi(y - y2).abs() < 1e-12);
        }
        // Yaw 90° maps body x to east.
        let q = quat_from_euler(0.0, 0.0, PI / 2.0);
        let e = q * Vector3::x();
        assert!((e - Vector3::y()).norm() < 1e-12);
        // Pitch up maps body x to up (−down).
        let q = quat_from_euler(0.0, 0.3, 0.0);
        assert!((q * Vector3::x()).z < 0.0);
    }

    #[test]
    fn wrap_and_rotvec() {
        assert!((wrap_pi(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(-PI) - PI).abs() < 1e-12);
        assert!((wrap_180(270.0) + 90.0).abs() < 1e-9);
        assert!(wrap_pi(f64::NAN).is_nan());
        let v = Vector3::new(0.3, -0.2, 0.9);
        assert!((rotvec_from_quat(&quat_from_rotvec(&v)) - v).norm() < 1e-12);
        let tiny = Vector3::new(1e-10, -2e-10, 3e-11);
        assert!((rotvec_from_quat(&quat_from_rotvec(&tiny)) - tiny).norm() < 1e-20);
        // The series branch agrees with the exponential map at its edge.
        let edge = Vector3::new(0.006, -0.005, 0.0055);
        let q = quat_from_rotvec(&edge);
        let r = UnitQuaternion::from_scaled_axis(edge);
        assert!(
            (q.coords - r.coords).norm() < 5e-16,
            "{}",
            (q.coords - r.coords).norm()
        );
        assert!((q.norm() - 1.0).abs() < 1e-16);
        let a = Vector3::new(1.0, 2.0, 3.0);
        let b = Vector3::new(-0.5, 0.1, 2.0);
        assert!((skew(&a) * b - a.cross(&b)).norm() < 1e-15);
    }
}
