//! The ROS 2 messages navfuse publishes, CDR-encoded as rmw_zenoh puts them on the wire, and how a
//! navfuse solution row becomes each of them.
//!
//! Frames (REP-103 / REP-105): the world frame (`map` by default) is ENU with its origin at a fixed
//! geodetic point (the first row published unless `--origin` is given); the body frame (`base_link`)
//! is FLU at the IMU. navfuse's FRD → NED attitude becomes FLU → ENU
//! ([`navfuse_proto::frames::enu_flu`]); quaternions are written x, y, z, w as ROS orders them.
//!
//! - `NavSatFix`: latitude, longitude [deg], altitude above the WGS84 ellipsoid [m] (as the message
//!   defines it); covariance ENU diagonal from σ (type DIAGONAL_KNOWN, UNKNOWN when the row has no σ);
//!   status FIX, NO_FIX while navfuse says `degraded` (not to be trusted to its σ); service GPS;
//!   `frame_id` the body frame (the solution is at the IMU, not the antenna).
//! - `Odometry`: pose in the world frame (ENU position from the origin, exact ellipsoidal ENU, not a
//!   flat-earth approximation); twist in the body frame (REP-105: `child_frame_id`), the velocity
//!   rotated into FLU and its covariance rotated with it (`R Σ_enu Rᵀ`); angular rate FLU. Pose
//!   covariance: ENU position variances, then σ² of roll, pitch and yaw (about the body's x, y and
//!   the world's z, as robot_localization reads them); cross terms are not on the wire (zero).
//!   The angular-rate covariance is not known to navfuse: zero, which ROS reads as "unknown".
//! - `Imu`: orientation and its covariance as in `Odometry`, angular rate FLU (covariance unknown:
//!   zero), no linear acceleration (the pose has none: covariance element 0 = −1, as
//!   sensor_msgs/Imu asks).
//! - `/tf`: one `TransformStamped` world → body (translation ENU, rotation FLU → ENU).
//!
//! The angular rate is the pose's (live: the IMU's rate, w.r.t. inertial space, which differs from
//! the rate w.r.t. the world frame by the Earth's 15 °/h) or, from a file, the rate between
//! consecutive rows' attitudes.

use crate::graph::MsgType;
use navfuse_proto::Mode;
use navfuse_proto::frames::{body_rate, enu_flu, enu_of_ned, flu_of_frd, quat_from_euler, rotate};
use navfuse_proto::solution::SolutionRow;
use serde::{Serialize, Serializer};

pub const NAV_SAT_FIX: MsgType = MsgType {
    ros_name: "sensor_msgs/msg/NavSatFix",
    dds_name: "sensor_msgs::msg::dds_::NavSatFix_",
    rihs01: "RIHS01_62223ab3fe210a15976021da7afddc9e200dc9ec75231c1b6a557fc598a65404",
};
pub const ODOMETRY: MsgType = MsgType {
    ros_name: "nav_msgs/msg/Odometry",
    dds_name: "nav_msgs::msg::dds_::Odometry_",
    rihs01: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
};
pub const IMU: MsgType = MsgType {
    ros_name: "sensor_msgs/msg/Imu",
    dds_name: "sensor_msgs::msg::dds_::Imu_",
    rihs01: "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b",
};
pub const TF_MESSAGE: MsgType = MsgType {
    ros_name: "tf2_msgs/msg/TFMessage",
    dds_name: "tf2_msgs::msg::dds_::TFMessage_",
    rihs01: "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
};

#[derive(Serialize, Debug, Clone, Copy, PartialEq)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn of_ns(ns: i64) -> Time {
        Time {
            sec: ns.div_euclid(1_000_000_000) as i32,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        }
    }
}

#[derive(Serialize, Debug, Clone)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

#[derive(Serialize, Debug, Clone, Copy)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Serialize, Debug, Clone, Copy)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// A 6×6 row-major covariance (serde's arrays stop at 32 elements; CDR writes a fixed array as its
/// elements, no length).
#[derive(Debug, Clone, Copy)]
pub struct Cov6(pub [f64; 36]);

impl Serialize for Cov6 {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let mut t = s.serialize_tuple(36)?;
        for x in &self.0 {
            t.serialize_element(x)?;
        }
        t.end()
    }
}

#[derive(Serialize, Debug, Clone, Copy)]
pub struct NavSatStatus {
    pub status: i8,
    pub service: u16,
}

#[derive(Serialize, Debug, Clone)]
pub struct NavSatFix {
    pub header: Header,
    pub status: NavSatStatus,
    pub latitude: f64,
    pub longitude: f64,
    pub altitude: f64,
    pub position_covariance: [f64; 9],
    pub position_covariance_type: u8,
}

#[derive(Serialize, Debug, Clone, Copy)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

#[derive(Serialize, Debug, Clone, Copy)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: Cov6,
}

#[derive(Serialize, Debug, Clone, Copy)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

#[derive(Serialize, Debug, Clone, Copy)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    pub covariance: Cov6,
}

#[derive(Serialize, Debug, Clone)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

#[derive(Serialize, Debug, Clone)]
pub struct Imu {
    pub header: Header,
    pub orientation: Quaternion,
    pub orientation_covariance: [f64; 9],
    pub angular_velocity: Vector3,
    pub angular_velocity_covariance: [f64; 9],
    pub linear_acceleration: Vector3,
    pub linear_acceleration_covariance: [f64; 9],
}

#[derive(Serialize, Debug, Clone, Copy)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

#[derive(Serialize, Debug, Clone)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

#[derive(Serialize, Debug, Clone)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// A message as a ROS 2 serialized message: the CDR little-endian encapsulation header
/// (0x00 0x01, options 0x00 0x00), then the message aligned from the byte after the header.
pub fn cdr<T: Serialize>(msg: &T) -> Vec<u8> {
    let mut buf = vec![0x00, 0x01, 0x00, 0x00];
    // Writing plain data into a Vec cannot fail: no I/O error and every type above is
    // representable in CDR.
    cdr_encoding::to_writer::<_, byteorder::LittleEndian, _>(&mut buf, msg)
        .expect("CDR of a plain message into memory");
    buf
}

/// WGS84 geodetic [deg, deg, m] → ECEF [m].
fn ecef(lat_deg: f64, lon_deg: f64, h_m: f64) -> [f64; 3] {
    const A: f64 = 6_378_137.0;
    const F: f64 = 1.0 / 298.257_223_563;
    let e2 = F * (2.0 - F);
    let (sl, cl) = lat_deg.to_radians().sin_cos();
    let (so, co) = lon_deg.to_radians().sin_cos();
    let n = A / (1.0 - e2 * sl * sl).sqrt();
    [
        (n + h_m) * cl * co,
        (n + h_m) * cl * so,
        (n * (1.0 - e2) + h_m) * sl,
    ]
}

/// The world frame's origin: a geodetic point and its ECEF position.
#[derive(Debug, Clone, Copy)]
pub struct Origin {
    pub lat_deg: f64,
    pub lon_deg: f64,
    ecef: [f64; 3],
}

impl Origin {
    pub fn new(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Origin {
        Origin {
            lat_deg,
            lon_deg,
            ecef: ecef(lat_deg, lon_deg, alt_m),
        }
    }

    /// East, north, up [m] of a geodetic point from the origin.
    pub fn enu(&self, lat_deg: f64, lon_deg: f64, alt_m: f64) -> [f64; 3] {
        let p = ecef(lat_deg, lon_deg, alt_m);
        let d = [
            p[0] - self.ecef[0],
            p[1] - self.ecef[1],
            p[2] - self.ecef[2],
        ];
        let (sl, cl) = self.lat_deg.to_radians().sin_cos();
        let (so, co) = self.lon_deg.to_radians().sin_cos();
        [
            -so * d[0] + co * d[1],
            -sl * co * d[0] - sl * so * d[1] + cl * d[2],
            cl * co * d[0] + cl * so * d[1] + sl * d[2],
        ]
    }
}

/// Frame names of the messages.
#[derive(Debug, Clone)]
pub struct Frames {
    pub world: String,
    pub body: String,
}

/// One row as the four messages.
pub struct Messages {
    pub fix: NavSatFix,
    pub odom: Odometry,
    pub imu: Imu,
    pub tf: TfMessage,
}

fn sq(x: f64) -> f64 {
    if x.is_finite() { x * x } else { 0.0 }
}

/// The row's FRD → NED attitude as a quaternion (w, x, y, z).
pub fn q_nb_of(r: &SolutionRow) -> [f64; 4] {
    let [ro, pi, ya] = r.rpy_deg.map(f64::to_radians);
    quat_from_euler(ro, pi, ya)
}

/// The four messages of row `r` stamped `stamp_ns`; `prev` (the row published before, if any) gives
/// the angular rate when the row has none.
pub fn messages(
    r: &SolutionRow,
    prev: Option<&SolutionRow>,
    origin: &Origin,
    stamp_ns: i64,
    frames: &Frames,
) -> Messages {
    let q_nb = q_nb_of(r);
    let q = enu_flu(&q_nb);
    let orientation = Quaternion {
        x: q[1],
        y: q[2],
        z: q[3],
        w: q[0],
    };
    let p = origin.enu(r.lat_deg, r.lon_deg, r.alt_m);
    let position = Vector3 {
        x: p[0],
        y: p[1],
        z: p[2],
    };
    let header = |frame: &str| Header {
        stamp: Time::of_ns(stamp_ns),
        frame_id: frame.to_string(),
    };
    let omega_frd = if r.omega_b_radps.iter().all(|x| x.is_finite()) {
        r.omega_b_radps
    } else if let Some(p) = prev {
        body_rate(&q_nb_of(p), &q_nb, r.t_s - p.t_s)
    } else {
        [0.0; 3]
    };
    let w = flu_of_frd(omega_frd);
    let angular = Vector3 {
        x: w[0],
        y: w[1],
        z: w[2],
    };
    // World → body: the conjugate of the body's FLU → ENU attitude.
    let q_bw = [q[0], -q[1], -q[2], -q[3]];
    let v = rotate(&q_bw, enu_of_ned(r.v_ned_mps));
    let [sn, se, sd] = r.std_ned_m;
    let var_enu = [sq(se), sq(sn), sq(sd)];
    let [svn, sve, svd] = r.std_v_ned_mps;
    let var_v_enu = [sq(sve), sq(svn), sq(svd)];
    let var_att = r.std_rpy_deg.map(|s| sq(s.to_radians()));
    // Columns of the world → body rotation: R e_k.
    let rc: Vec<[f64; 3]> = (0..3)
        .map(|k| {
            let mut e = [0.0; 3];
            e[k] = 1.0;
            rotate(&q_bw, e)
        })
        .collect();
    let mut pose_cov = [0.0; 36];
    let mut twist_cov = [0.0; 36];
    for i in 0..3 {
        pose_cov[i * 6 + i] = var_enu[i];
        pose_cov[(i + 3) * 6 + i + 3] = var_att[i];
        for j in 0..3 {
            twist_cov[i * 6 + j] = (0..3).map(|k| rc[k][i] * rc[k][j] * var_v_enu[k]).sum();
        }
    }
    let mut att_cov = [0.0; 9];
    for i in 0..3 {
        att_cov[i * 4] = var_att[i];
    }
    let has_sigma = r.std_ned_m.iter().all(|s| s.is_finite());
    let mut fix_cov = [0.0; 9];
    if has_sigma {
        for i in 0..3 {
            fix_cov[i * 4] = var_enu[i];
        }
    }
    let mut no_acc = [0.0; 9];
    no_acc[0] = -1.0;
    Messages {
        fix: NavSatFix {
            header: header(&frames.body),
            status: NavSatStatus {
                status: if r.mode == Mode::Degraded { -1 } else { 0 },
                service: 1,
            },
            latitude: r.lat_deg,
            longitude: r.lon_deg,
            altitude: r.alt_m,
            position_covariance: fix_cov,
            position_covariance_type: if has_sigma { 2 } else { 0 },
        },
        odom: Odometry {
            header: header(&frames.world),
            child_frame_id: frames.body.clone(),
            pose: PoseWithCovariance {
                pose: Pose {
                    position,
                    orientation,
                },
                covariance: Cov6(pose_cov),
            },
            twist: TwistWithCovariance {
                twist: Twist {
                    linear: Vector3 {
                        x: v[0],
                        y: v[1],
                        z: v[2],
                    },
                    angular,
                },
                covariance: Cov6(twist_cov),
            },
        },
        imu: Imu {
            header: header(&frames.body),
            orientation,
            orientation_covariance: att_cov,
            angular_velocity: angular,
            angular_velocity_covariance: [0.0; 9],
            linear_acceleration: Vector3 {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            },
            linear_acceleration_covariance: no_acc,
        },
        tf: TfMessage {
            transforms: vec![TransformStamped {
                header: header(&frames.world),
                child_frame_id: frames.body.clone(),
                transform: Transform {
                    translation: position,
                    rotation: orientation,
                },
            }],
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_of_a_header_has_the_encapsulation_strings_and_alignment_of_the_spec() {
        let h = Header {
            stamp: Time::of_ns(1_500_000_000),
            frame_id: "map".into(),
        };
        // sec 1, nanosec 5e8, string length 4 (with its NUL), "map\0".
        let mut want = vec![0, 1, 0, 0, 1, 0, 0, 0];
        want.extend_from_slice(&500_000_000u32.to_le_bytes());
        want.extend_from_slice(&[4, 0, 0, 0, b'm', b'a', b'p', 0]);
        assert_eq!(cdr(&h), want);
        // A f64 after a header whose "base_link" string ends at byte 22 of the body starts at 24.
        let v = cdr(&(
            Header {
                stamp: Time::of_ns(0),
                frame_id: "base_link".into(),
            },
            1.0f64,
        ));
        assert_eq!(v.len(), 4 + 24 + 8);
        assert_eq!(&v[4 + 24..], &1.0f64.to_le_bytes());
        assert_eq!(
            Time::of_ns(-1),
            Time {
                sec: -1,
                nanosec: 999_999_999
            }
        );
    }

    #[test]
    fn enu_of_a_point_north_and_up_of_the_origin() {
        let o = Origin::new(47.0, 8.0, 500.0);
        let e = o.enu(47.0, 8.0, 600.0);
        assert!(e[0].abs() < 1e-6 && e[1].abs() < 1e-6 && (e[2] - 100.0).abs() < 1e-6);
        // 0.001° of latitude at 47° is 111.2 m north (and the curvature drops it 1 mm).
        let n = o.enu(47.001, 8.0, 500.0);
        assert!(
            n[0].abs() < 1e-6 && (n[1] - 111.2).abs() < 0.1 && n[2].abs() < 0.01,
            "{n:?}"
        );
    }
}
