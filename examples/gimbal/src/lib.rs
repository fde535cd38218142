//! An example gimbal controller for navfuse: it subscribes to a node's `pose` and turns each pose into
//! the pan/tilt that keeps a camera on a fixed ground target.
//!
//! Frames: the target and the vehicle are WGS84 (degrees, ellipsoidal metres); the line of sight is
//! formed in ECEF, rotated into the vehicle's local NED, then into body FRD with the pose's quaternion
//! (body → NED). Pan is about body z (positive to the right of the nose), tilt is the depression
//! below the body x–y plane (positive down). A real gimbal adds its own mounting rotation.

use navfuse_proto::{Mode, Pose, Versioned, keys};

/// A point on the ground (or anywhere) to keep in view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

/// What the gimbal is told for one pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GimbalCommand {
    /// Rotation about body z from the nose to the target, positive right, in (−π, π].
    pub pan_rad: f64,
    /// Depression of the target below the body x–y plane, positive down.
    pub tilt_rad: f64,
    pub range_m: f64,
    /// The pose was `degraded`: the command is the best available, not to nominal accuracy.
    pub degraded: bool,
}

/// Why no command was produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Hold {
    /// The heading is not known yet (mode `align`), or its σ is above the limit.
    HeadingUnknown { std_yaw_rad: f32 },
    /// The quaternion is not a rotation (corrupt or uninitialized).
    BadAttitude,
}

const WGS84_A: f64 = 6_378_137.0;
const WGS84_E2: f64 = 6.694_379_990_141_33e-3;

fn ecef(lat_deg: f64, lon_deg: f64, alt_m: f64) -> [f64; 3] {
    let (sl, cl) = lat_deg.to_radians().sin_cos();
    let (so, co) = lon_deg.to_radians().sin_cos();
    let n = WGS84_A / (1.0 - WGS84_E2 * sl * sl).sqrt();
    [
        (n + alt_m) * cl * co,
        (n + alt_m) * cl * so,
        (n * (1.0 - WGS84_E2) + alt_m) * sl,
    ]
}

/// Line of sight from `pose` to `target` in the vehicle's NED [m].
pub fn line_of_sight_ned(pose: &Pose, target: &Target) -> [f64; 3] {
    let a = ecef(pose.lat_deg, pose.lon_deg, pose.alt_m);
    let b = ecef(target.lat_deg, target.lon_deg, target.alt_m);
    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let (sl, cl) = pose.lat_deg.to_radians().sin_cos();
    let (so, co) = pose.lon_deg.to_radians().sin_cos();
    [
        -sl * co * d[0] - sl * so * d[1] + cl * d[2],
        -so * d[0] + co * d[1],
        -cl * co * d[0] - cl * so * d[1] - sl * d[2],
    ]
}

/// Rotates an NED vector into body FRD: v_b = C_nbᵀ v_n, with q_nb (w, x, y, z) body → NED.
fn ned_to_body(q: [f32; 4], v: [f64; 3]) -> Option<[f64; 3]> {
    let [w, x, y, z] = q.map(f64::from);
    let n = (w * w + x * x + y * y + z * z).sqrt();
    if !(n.is_finite() && (n - 1.0).abs() < 1e-3) {
        return None;
    }
    let (w, x, y, z) = (w / n, x / n, y / n, z / n);
    // Rows of C_nb (body → NED); v_b is v_n dotted with its columns.
    let c = [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ];
    Some([0, 1, 2].map(|j| c[0][j] * v[0] + c[1][j] * v[1] + c[2][j] * v[2]))
}

/// The pan/tilt that points the camera from `pose` at `target`, or why the gimbal should hold.
pub fn point_at(pose: &Pose, target: &Target, max_std_yaw_rad: f32) -> Result<GimbalCommand, Hold> {
    let std_yaw_rad = pose.std_euler_rad[2];
    // A NaN σ is not a known heading either.
    if pose.mode == Mode::Align || std_yaw_rad.is_nan() || std_yaw_rad > max_std_yaw_rad {
        return Err(Hold::HeadingUnknown { std_yaw_rad });
    }
    let los_n = line_of_sight_ned(pose, target);
    let b = ned_to_body(pose.q_nb, los_n).ok_or(Hold::BadAttitude)?;
    Ok(GimbalCommand {
        pan_rad: b[1].atan2(b[0]),
        tilt_rad: b[2].atan2(b[0].hypot(b[1])),
        range_m: (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt(),
        degraded: pose.mode == Mode::Degraded,
    })
}

/// Subscribes to `navfuse/<node>/pose` and calls `on_pose` for each pose with its command, until it
/// returns false or the session closes. Messages of another schema version are reported, not misread.
pub async fn follow(
    session: &zenoh::Session,
    node: &str,
    target: Target,
    max_std_yaw_rad: f32,
    mut on_pose: impl FnMut(&Pose, Result<GimbalCommand, Hold>) -> bool,
) -> zenoh::Result<()> {
    let sub = session.declare_subscriber(keys::pose(node)).await?;
    while let Ok(sample) = sub.recv_async().await {
        match Pose::decode(&sample.payload().to_bytes()) {
            Ok(p) => {
                if !on_pose(&p, point_at(&p, &target, max_std_yaw_rad)) {
                    break;
                }
            }
            Err(e) => eprintln!("{}: {e}", sample.key_expr()),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use navfuse_proto::{SCHEMA_MINOR, SCHEMA_VERSION};

    pub fn pose_at(lat: f64, lon: f64, alt: f64, rpy_deg: [f64; 3], mode: Mode) -> Pose {
        let [r, p, y] = rpy_deg.map(f64::to_radians);
        let (sr, cr) = (r / 2.0).sin_cos();
        let (sp, cp) = (p / 2.0).sin_cos();
        let (sy, cy) = (y / 2.0).sin_cos();
        let q = [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ];
        Pose {
            schema: SCHEMA_VERSION,
            minor: SCHEMA_MINOR,
            seq: 0,
            gps_week: 0,
            t_gps_s: 0.0,
            t_tai_ns: 0,
            t_host_ns: 0,
            t_host_unix_ns: 0,
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
            vel_ned_mps: [0.0; 3],
            q_nb: q.map(|v| v as f32),
            euler_rad: [r as f32, p as f32, y as f32],
            omega_b_radps: [0.0; 3],
            std_pos_ned_m: [0.1; 3],
            std_vel_ned_mps: [0.01; 3],
            std_euler_rad: [0.001, 0.001, 0.005],
            mode,
        }
    }

    const LIMIT: f32 = 0.035;

    #[test]
    fn target_straight_below() {
        let t = Target {
            lat_deg: 47.0,
            lon_deg: 8.0,
            alt_m: 400.0,
        };
        let c = point_at(
            &pose_at(47.0, 8.0, 700.0, [0.0, 0.0, 37.0], Mode::Nav),
            &t,
            LIMIT,
        )
        .unwrap();
        assert!((c.tilt_rad.to_degrees() - 90.0).abs() < 1e-6, "{c:?}");
        assert!((c.range_m - 300.0).abs() < 1e-6);
    }

    #[test]
    fn heading_and_roll_move_the_target_in_the_body_frame() {
        // Target 1 km north, 1 km below the horizon-ish; vehicle heading east → target on the left.
        let here = (47.0, 8.0, 1000.0);
        let north = Target {
            lat_deg: 47.0 + 1000.0 / 111_200.0,
            lon_deg: 8.0,
            alt_m: 0.0,
        };
        let east = pose_at(here.0, here.1, here.2, [0.0, 0.0, 90.0], Mode::Nav);
        let c = point_at(&east, &north, LIMIT).unwrap();
        assert!((c.pan_rad.to_degrees() + 90.0).abs() < 0.05, "{c:?}");
        assert!((c.tilt_rad.to_degrees() - 45.0).abs() < 0.1, "{c:?}");
        // Rolled 45° right (right wing down) while heading north: the body y axis dips toward the
        // target 45° below the nose, so it moves right (pan atan(sin 45°)) and up (tilt 30°).
        let rolled = pose_at(here.0, here.1, here.2, [45.0, 0.0, 0.0], Mode::Nav);
        let c = point_at(&rolled, &north, LIMIT).unwrap();
        let pan = 0.5f64.sqrt().atan().to_degrees();
        assert!((c.pan_rad.to_degrees() - pan).abs() < 0.1, "{c:?}");
        assert!((c.tilt_rad.to_degrees() - 30.0).abs() < 0.1, "{c:?}");
    }

    #[test]
    fn holds_without_a_heading_or_with_a_bad_quaternion() {
        let t = Target {
            lat_deg: 47.01,
            lon_deg: 8.0,
            alt_m: 0.0,
        };
        let mut p = pose_at(47.0, 8.0, 500.0, [0.0, 0.0, 0.0], Mode::Align);
        assert!(matches!(
            point_at(&p, &t, LIMIT),
            Err(Hold::HeadingUnknown { .. })
        ));
        p.mode = Mode::Nav;
        p.std_euler_rad[2] = 0.5;
        assert!(matches!(
            point_at(&p, &t, LIMIT),
            Err(Hold::HeadingUnknown { .. })
        ));
        p.std_euler_rad[2] = f32::NAN;
        assert!(matches!(
            point_at(&p, &t, LIMIT),
            Err(Hold::HeadingUnknown { .. })
        ));
        p.std_euler_rad[2] = 0.01;
        p.q_nb = [0.0; 4];
        assert_eq!(point_at(&p, &t, LIMIT), Err(Hold::BadAttitude));
        p.mode = Mode::Degraded;
        p.q_nb = [1.0, 0.0, 0.0, 0.0];
        assert!(point_at(&p, &t, LIMIT).unwrap().degraded);
    }
}
