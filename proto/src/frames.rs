//! Frame conversions of the wire's attitude for subscribers that speak other conventions.
//!
//! navfuse: body FRD → local NED, quaternion `(w, x, y, z)`, ZYX Euler angles. ROS (REP-103) and
//! Foxglove: body FLU → ENU. The conversion is a fixed rotation on each side:
//! `q_enu_flu = q_enu_ned ⊗ q_nb ⊗ q_frd_flu`, with `q_enu_ned` the 180° turn about the axis
//! (1, 1, 0)/√2 (swaps north and east, flips down to up) and `q_frd_flu` the 180° turn about x.

/// Hamilton product `a ⊗ b` of `(w, x, y, z)` quaternions.
pub fn quat_mul(a: &[f64; 4], b: &[f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// Body FRD → NED `(w, x, y, z)` of ZYX Euler angles (roll, pitch, yaw) [rad].
pub fn quat_from_euler(roll: f64, pitch: f64, yaw: f64) -> [f64; 4] {
    let (sr, cr) = (0.5 * roll).sin_cos();
    let (sp, cp) = (0.5 * pitch).sin_cos();
    let (sy, cy) = (0.5 * yaw).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

/// Body FLU → ENU `(w, x, y, z)` of a body FRD → NED attitude.
pub fn enu_flu(q_nb: &[f64; 4]) -> [f64; 4] {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    quat_mul(&quat_mul(&[0.0, h, h, 0.0], q_nb), &[0.0, 1.0, 0.0, 0.0])
}

/// `v` rotated by the unit quaternion `q`: `q ⊗ (0, v) ⊗ q*`.
pub fn rotate(q: &[f64; 4], v: [f64; 3]) -> [f64; 3] {
    let p = quat_mul(
        &quat_mul(q, &[0.0, v[0], v[1], v[2]]),
        &[q[0], -q[1], -q[2], -q[3]],
    );
    [p[1], p[2], p[3]]
}

/// NED → ENU of a vector: (n, e, d) → (e, n, −d).
pub fn enu_of_ned(v: [f64; 3]) -> [f64; 3] {
    [v[1], v[0], -v[2]]
}

/// FRD → FLU of a body vector: (x, y, z) → (x, −y, −z).
pub fn flu_of_frd(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// Body rate [rad/s, in the body axes of `q0`] that turns `q0` into `q1` over `dt` seconds.
pub fn body_rate(q0: &[f64; 4], q1: &[f64; 4], dt: f64) -> [f64; 3] {
    let inv = [q0[0], -q0[1], -q0[2], -q0[3]];
    let mut d = quat_mul(&inv, q1);
    if d[0] < 0.0 {
        d = d.map(|x| -x);
    }
    let s = (d[1] * d[1] + d[2] * d[2] + d[3] * d[3]).sqrt();
    if s < 1e-15 || dt <= 0.0 || !dt.is_finite() {
        return [0.0; 3];
    }
    let angle = 2.0 * s.atan2(d[0]);
    [d[1], d[2], d[3]].map(|x| x / s * angle / dt)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12)
    }

    #[test]
    fn enu_flu_maps_the_body_axes_as_rep_103_says() {
        // Heading 30° east of north, level: the body's forward axis points along (sin 30°, cos 30°, 0)
        // in ENU, its left axis is forward turned 90° counter-clockwise, its up axis is up.
        let q = enu_flu(&quat_from_euler(0.0, 0.0, 30f64.to_radians()));
        let (s, c) = 30f64.to_radians().sin_cos();
        assert!(close(rotate(&q, [1.0, 0.0, 0.0]), [s, c, 0.0]));
        assert!(close(rotate(&q, [0.0, 1.0, 0.0]), [-c, s, 0.0]));
        assert!(close(rotate(&q, [0.0, 0.0, 1.0]), [0.0, 0.0, 1.0]));
        // Any attitude: the FLU→ENU rotation of a body vector equals FRD→NED done on the converted
        // vector.
        let q_nb = quat_from_euler(0.3, -0.2, 2.5);
        let q = enu_flu(&q_nb);
        let v_frd = [0.4, -1.2, 2.0];
        assert!(close(
            rotate(&q, flu_of_frd(v_frd)),
            enu_of_ned(rotate(&q_nb, v_frd))
        ));
    }

    #[test]
    fn body_rate_recovers_a_constant_rate() {
        let q0 = quat_from_euler(0.1, 0.2, 0.3);
        let w: [f64; 3] = [0.01, -0.02, 0.5];
        let dt: f64 = 0.01;
        let n = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        let (s, c) = (0.5 * n * dt).sin_cos();
        let dq = [c, w[0] / n * s, w[1] / n * s, w[2] / n * s];
        let r = body_rate(&q0, &quat_mul(&q0, &dq), dt);
        assert!(r.iter().zip(&w).all(|(a, b)| (a - b).abs() < 1e-9), "{r:?}");
    }
}
