//! navfuse-proto: the wire types and key expressions of the navfuse node, encoded with postcard.
//!
//! A subscriber (gimbal controller, logger) depends on this crate only: no zenoh, no tokio, no nalgebra.
//! Every message starts with [`SCHEMA_VERSION`]; a decoder refuses other versions rather than
//! misreading them.
//!
//! Conventions on the wire: attitude quaternion `(w, x, y, z)` rotating body FRD → NED; Euler angles ZYX
//! (roll, pitch, yaw) in radians, yaw 0 = north, clockwise positive, in (−π, π]; positions WGS84 in
//! degrees and ellipsoidal metres; velocities NED in m/s; times as GPS seconds of week and host
//! monotonic nanoseconds.

use serde::{Deserialize, Serialize};

/// Version of the message layouts below. Bumped on any change of a layout.
pub const SCHEMA_VERSION: u16 = 1;

/// Key expressions, for a node named `node`.
pub mod keys {
    /// Full-rate pose.
    pub fn pose(node: &str) -> String {
        format!("navfuse/{node}/pose")
    }
    /// Compact heading for the gimbal controller.
    pub fn heading(node: &str) -> String {
        format!("navfuse/{node}/heading")
    }
    /// 1 Hz health.
    pub fn health(node: &str) -> String {
        format!("navfuse/{node}/health")
    }
    /// Queryable status.
    pub fn status(node: &str) -> String {
        format!("navfuse/{node}/status")
    }
    /// The node's liveliness token: present while the node runs (subscribers see it appear and
    /// vanish, also when the node dies).
    pub fn alive(node: &str) -> String {
        format!("navfuse/{node}/alive")
    }
    /// Everything every node publishes.
    pub const ALL: &str = "navfuse/**";
}

/// The Zenoh encoding every payload carries: `application/octet-stream` with this schema, e.g.
/// `navfuse.Pose.v1` — a subscriber can tell the message type and layout version before decoding.
pub fn encoding_schema(message: &str) -> String {
    format!("navfuse.{message}.v{SCHEMA_VERSION}")
}

/// Navigation mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mode {
    /// Not yet navigating (levelling, or the heading is not known yet).
    Align,
    /// Navigating with GNSS aiding.
    Nav,
    /// Inertial only for a short while.
    Coast,
    /// Not to be trusted to its nominal accuracy.
    Degraded,
}

/// The full navigation solution at one IMU time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub schema: u16,
    pub seq: u64,
    /// Time of validity: GPS seconds of week.
    pub t_gps_s: f64,
    /// Time of validity on the host's monotonic clock [ns].
    pub t_host_ns: u64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
    pub vel_ned_mps: [f32; 3],
    /// Body → NED, (w, x, y, z).
    pub q_nb: [f32; 4],
    /// Roll, pitch, yaw [rad].
    pub euler_rad: [f32; 3],
    /// Body angular rate w.r.t. inertial space, body axes [rad/s].
    pub omega_b_radps: [f32; 3],
    pub std_pos_ned_m: [f32; 3],
    pub std_vel_ned_mps: [f32; 3],
    /// 1-σ roll, pitch, yaw [rad].
    pub std_euler_rad: [f32; 3],
    pub mode: Mode,
}

/// The compact message a gimbal controller needs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Heading {
    pub schema: u16,
    pub seq: u64,
    pub t_gps_s: f64,
    pub t_host_ns: u64,
    pub yaw_rad: f32,
    pub std_yaw_rad: f32,
    pub mode: Mode,
}

/// One sensor port in [`Health`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PortHealth {
    pub name: String,
    /// `imu` or `gnss`.
    pub kind: String,
    /// The port is open and delivering.
    pub connected: bool,
    /// Times the port was lost (unplugged, cable cut) since start.
    pub lost_count: u32,
    /// Messages per second over the last health period.
    pub rate_hz: f32,
    /// Seconds since the last message; negative: never.
    pub last_seen_age_s: f32,
    pub bytes: u64,
    pub frames: u64,
    /// Frames with a bad checksum plus malformed ones.
    pub parse_errors: u64,
    pub skipped_bytes: u64,
    /// Samples or fixes refused before the filter: out of order, duplicated, time jumps.
    pub rejected: u64,
}

/// Node health, published at 1 Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Health {
    pub schema: u16,
    pub seq: u64,
    pub t_host_ns: u64,
    pub uptime_s: f64,
    pub mode: Mode,
    pub ports: Vec<PortHealth>,
    /// Latest GNSS fix: quality (`no_fix`, `fix3d`, `dgps`, `rtk_float`, `rtk_fixed`, …), horizontal
    /// σ [m] (negative: unknown), satellites used.
    pub gnss_quality: String,
    pub gnss_std_h_m: f32,
    pub gnss_num_sv: u32,
    /// Last test ratios (NIS / gate) of the GNSS position and velocity updates; negative: none yet.
    pub pos_test_ratio: f32,
    pub vel_test_ratio: f32,
    /// Updates accepted / rejected since start.
    pub updates_accepted: u64,
    pub updates_rejected: u64,
    /// IMU samples dropped before the filter (out of order, gaps, impossible values).
    pub imu_dropped: u64,
    /// GNSS fixes that arrived too late for the fusion horizon.
    pub gnss_late: u64,
    /// Node latency, last byte of an IMU sample in → pose published [µs]: median, 99th percentile,
    /// max over the last period (negative: no sample).
    pub latency_p50_us: f32,
    pub latency_p99_us: f32,
    pub latency_max_us: f32,
}

/// The reply of the status queryable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    pub schema: u16,
    pub node: String,
    pub version: String,
    /// A one-line summary of the configuration (ports, filter, alignment).
    pub config: String,
    pub uptime_s: f64,
    pub mode: Mode,
    pub last_pose: Option<Pose>,
}

#[derive(Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// Not a postcard encoding of the type.
    Malformed,
    /// A message of another schema version.
    Version(u16),
}

impl std::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DecodeError::Malformed => write!(f, "malformed message"),
            DecodeError::Version(v) => {
                write!(f, "schema version {v}, this decoder reads {SCHEMA_VERSION}")
            }
        }
    }
}

impl std::error::Error for DecodeError {}

/// A message with a schema field.
pub trait Versioned: Serialize + for<'de> Deserialize<'de> {
    fn schema(&self) -> u16;

    fn encode(&self) -> Vec<u8> {
        postcard::to_allocvec(self).expect("wire types always serialize")
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        // The schema is the first field: read it alone first so that a newer layout is reported as
        // such rather than as garbage.
        let (schema, _): (u16, _) =
            postcard::take_from_bytes(bytes).map_err(|_| DecodeError::Malformed)?;
        if schema != SCHEMA_VERSION {
            return Err(DecodeError::Version(schema));
        }
        postcard::from_bytes(bytes).map_err(|_| DecodeError::Malformed)
    }
}

impl Versioned for Pose {
    fn schema(&self) -> u16 {
        self.schema
    }
}

impl Versioned for Heading {
    fn schema(&self) -> u16 {
        self.schema
    }
}

impl Versioned for Health {
    fn schema(&self) -> u16 {
        self.schema
    }
}

impl Versioned for Status {
    fn schema(&self) -> u16 {
        self.schema
    }
}

impl Mode {
    pub fn as_str(&self) -> &'static str {
        match self {
            Mode::Align => "align",
            Mode::Nav => "nav",
            Mode::Coast => "coast",
            Mode::Degraded => "degraded",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose() -> Pose {
        Pose {
            schema: SCHEMA_VERSION,
            seq: 7,
            t_gps_s: 243_300.125,
            t_host_ns: 1_000_000_007,
            lat_deg: 40.0966,
            lon_deg: -105.1474,
            alt_m: 1580.25,
            vel_ned_mps: [1.0, -2.0, 0.5],
            q_nb: [1.0, 0.0, 0.0, 0.0],
            euler_rad: [0.0, 0.0, 0.0],
            omega_b_radps: [0.0, 0.0, 0.1],
            std_pos_ned_m: [0.1, 0.1, 0.2],
            std_vel_ned_mps: [0.01, 0.01, 0.02],
            std_euler_rad: [0.001, 0.001, 0.01],
            mode: Mode::Nav,
        }
    }

    #[test]
    fn roundtrip_and_version_check() {
        let p = pose();
        let b = p.encode();
        assert_eq!(Pose::decode(&b).unwrap(), p);
        let mut other = p;
        other.schema = SCHEMA_VERSION + 1;
        assert_eq!(
            Pose::decode(&other.encode()),
            Err(DecodeError::Version(SCHEMA_VERSION + 1))
        );
        assert_eq!(Pose::decode(&b[..5]), Err(DecodeError::Malformed));
        assert_eq!(keys::pose("heli1"), "navfuse/heli1/pose");
    }

    #[test]
    fn golden_bytes_of_a_heading() {
        // The byte layout is part of the contract with subscribers (see proto/README.md).
        let h = Heading {
            schema: 1,
            seq: 300,
            t_gps_s: 1.5,
            t_host_ns: 2,
            yaw_rad: 0.5,
            std_yaw_rad: 0.25,
            mode: Mode::Coast,
        };
        let b = h.encode();
        assert_eq!(
            b,
            vec![
                1, // schema (varint)
                0xac, 0x02, // seq 300 (varint)
                0, 0, 0, 0, 0, 0, 0xf8, 0x3f, // 1.5 f64 LE
                2,    // t_host_ns (varint)
                0, 0, 0, 0x3f, // 0.5 f32 LE
                0, 0, 0x80, 0x3e, // 0.25 f32 LE
                2,    // mode Coast (varint index)
            ]
        );
    }
}
