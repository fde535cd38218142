//! navfuse-proto: the wire types and key expressions of the navfuse node, encoded with postcard.
//!
//! A subscriber (gimbal controller, logger) depends on this crate only: no zenoh, no tokio, no nalgebra.
//!
//! **Versions.** Every message starts with `schema` = [`SCHEMA_VERSION`] (the major version) and
//! `minor` = [`SCHEMA_MINOR`]. Within a major version a layout only grows: a minor version appends
//! fields at the end of a top-level message, never in a nested one (`PortHealth`, the `Pose` inside
//! `Status`), and every appended field has a meaningful zero. So an older decoder reads a newer
//! message (postcard ignores the bytes after the fields it knows) and a newer decoder reads an older
//! one (the fields it lacks read as zero, [`Versioned::decode`]). Anything else — a field removed,
//! reordered or retyped — is a new major version, which decoders refuse rather than misread.
//!
//! Conventions on the wire: attitude quaternion `(w, x, y, z)` rotating body FRD → NED; Euler angles ZYX
//! (roll, pitch, yaw) in radians, yaw 0 = north, clockwise positive, in (−π, π]; positions WGS84 in
//! degrees and ellipsoidal metres; velocities NED in m/s. Times of validity as GPS week + seconds of
//! week, as TAI nanoseconds since 1970-01-01 00:00:00 TAI (the PTP time scale: no leap seconds; UTC =
//! TAI − 37 s since 2017), and as the node host's `CLOCK_MONOTONIC` and `CLOCK_REALTIME` (UNIX)
//! nanoseconds.

use serde::{Deserialize, Serialize};

pub mod frames;
#[cfg(feature = "recording")]
pub mod recording;
pub mod solution;

/// Major version of the message layouts below: bumped on any change an older decoder cannot read.
pub const SCHEMA_VERSION: u16 = 2;
/// Minor version: bumped when fields are appended at the end of a message (see the crate docs).
/// 2.1 appended the filter's adaptation figures to [`Health`], 2.2 the heading audit's gyro noise
/// scale.
pub const SCHEMA_MINOR: u16 = 2;

/// Seconds from 1970-01-01 00:00:00 TAI to the GPS epoch (1980-01-06 00:00:00 UTC = 00:00:19 TAI).
pub const GPS_EPOCH_TAI_S: u64 = 315_964_819;

/// TAI nanoseconds (PTP time scale) of a GPS week and second of week.
pub fn tai_ns_of_gps(week: u16, tow_s: f64) -> u64 {
    let s = week as f64 * 604_800.0 + tow_s;
    if !(s.is_finite() && s >= 0.0) {
        return 0;
    }
    GPS_EPOCH_TAI_S * 1_000_000_000 + (s * 1e9).round() as u64
}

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
/// `navfuse.Pose.v2.2` — a subscriber can tell the message type and layout version before decoding.
pub fn encoding_schema(message: &str) -> String {
    format!("navfuse.{message}.v{SCHEMA_VERSION}.{SCHEMA_MINOR}")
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
    pub minor: u16,
    pub seq: u64,
    /// Time of validity: GPS week (0: not known yet) …
    pub gps_week: u16,
    /// … and GPS seconds of week (NaN before the first GNSS time).
    pub t_gps_s: f64,
    /// Time of validity in TAI nanoseconds since 1970-01-01 TAI (0: not known yet).
    pub t_tai_ns: u64,
    /// Time of validity on the node host's `CLOCK_MONOTONIC` [ns] (comparable with any process on
    /// that host: `clock_gettime(CLOCK_MONOTONIC)`, Python `time.monotonic_ns()`).
    pub t_host_ns: u64,
    /// The same instant on the node host's `CLOCK_REALTIME` [ns since 1970-01-01 UTC] (comparable
    /// across hosts as far as their clocks are synchronized, NTP/PTP).
    pub t_host_unix_ns: u64,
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
    pub minor: u16,
    pub seq: u64,
    pub gps_week: u16,
    pub t_gps_s: f64,
    pub t_tai_ns: u64,
    pub t_host_ns: u64,
    pub t_host_unix_ns: u64,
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
    pub minor: u16,
    pub seq: u64,
    /// Host `CLOCK_MONOTONIC` and `CLOCK_REALTIME` [ns] of the report.
    pub t_host_ns: u64,
    pub t_host_unix_ns: u64,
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
    // ---- appended in 2.1 (zero from a 2.0 sender) ----
    /// Adaptation in force: the fading factor applied to the covariance (1: none) and the scales of
    /// the GNSS position and velocity noise (1: as configured); 0: not reported.
    pub fading: f32,
    pub gnss_pos_noise_scale: f32,
    pub gnss_vel_noise_scale: f32,
    /// Since start: single-fix outliers refused, divergences (consecutive fixes agreeing with each
    /// other and not with the filter: covariance inflated), position/velocity resets, engine
    /// re-initializations (long IMU gap, time back), IMU gaps coasted over.
    pub outliers: u64,
    pub divergences: u64,
    pub resets: u64,
    pub reinits: u64,
    pub imu_gaps: u64,
    // ---- appended in 2.2 (zero from an older sender) ----
    /// The heading audit's scale on the gyro's process noise (1: as configured; above 1 when the
    /// heading's corrections in turns were larger than its σ allowed); 0: not reported.
    pub gyro_noise_scale: f32,
}

/// The reply of the status queryable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    pub schema: u16,
    pub minor: u16,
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

/// Zero bytes appended to a message of an older minor version: room for every field appended since
/// 2.0 (the largest, `Health`'s tail of 2.1 and 2.2, takes at most 66 bytes).
const MINOR_PADDING: usize = 128;

/// A message with a schema field.
pub trait Versioned: Serialize + for<'de> Deserialize<'de> {
    fn schema(&self) -> u16;

    fn encode(&self) -> Vec<u8> {
        postcard::to_allocvec(self).expect("wire types always serialize")
    }

    /// Decodes any minor version of this major version: the bytes after the fields this decoder
    /// knows are ignored (a newer sender), and fields this decoder knows but an older sender did not
    /// write read as zero.
    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        // The versions come first: read them alone so that another layout is reported as such
        // rather than as garbage.
        let ((schema, minor), _): ((u16, u16), _) =
            postcard::take_from_bytes(bytes).map_err(|_| DecodeError::Malformed)?;
        if schema != SCHEMA_VERSION {
            return Err(DecodeError::Version(schema));
        }
        if minor >= SCHEMA_MINOR {
            return postcard::from_bytes(bytes).map_err(|_| DecodeError::Malformed);
        }
        // An older minor lacks fields at the end: zero bytes decode as 0, 0.0, false, None and
        // empty, the meaningful zero every appended field has.
        let mut padded = Vec::with_capacity(bytes.len() + MINOR_PADDING);
        padded.extend_from_slice(bytes);
        padded.resize(bytes.len() + MINOR_PADDING, 0);
        postcard::from_bytes(&padded).map_err(|_| DecodeError::Malformed)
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
            minor: SCHEMA_MINOR,
            seq: 7,
            gps_week: 2370,
            t_gps_s: 243_300.125,
            t_tai_ns: tai_ns_of_gps(2370, 243_300.125),
            t_host_ns: 1_000_000_007,
            t_host_unix_ns: 1_781_000_000_000_000_007,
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
        assert_eq!(Pose::decode(&[]), Err(DecodeError::Malformed));
        assert_eq!(keys::pose("heli1"), "navfuse/heli1/pose");
        assert_eq!(encoding_schema("Pose"), "navfuse.Pose.v2.2");
    }

    #[test]
    fn tai_time_of_a_gps_time() {
        // GPS epoch: 315 964 800 s after the UNIX epoch in UTC, + 19 s TAI − GPS.
        assert_eq!(tai_ns_of_gps(0, 0.0), 315_964_819_000_000_000);
        // 2017-01-01 00:00:00 UTC (UNIX 1 483 228 800) was GPS week 1930, 0 s + 18 leap seconds
        // = TAI 1 483 228 837 (TAI − UTC = 37 s).
        assert_eq!(tai_ns_of_gps(1930, 18.0), 1_483_228_837_000_000_000);
        assert_eq!(tai_ns_of_gps(1930, f64::NAN), 0);
    }

    #[test]
    fn golden_bytes_of_a_heading() {
        // The byte layout is part of the contract with subscribers (see proto/README.md).
        let h = Heading {
            schema: 2,
            minor: 1,
            seq: 300,
            gps_week: 2370,
            t_gps_s: 1.5,
            t_tai_ns: 3,
            t_host_ns: 2,
            t_host_unix_ns: 4,
            yaw_rad: 0.5,
            std_yaw_rad: 0.25,
            mode: Mode::Coast,
        };
        let b = h.encode();
        assert_eq!(
            b,
            vec![
                2, 1, // schema 2, minor 1 (varints)
                0xac, 0x02, // seq 300 (varint)
                0xc2, 0x12, // week 2370 (varint)
                0, 0, 0, 0, 0, 0, 0xf8, 0x3f, // 1.5 f64 LE
                3,    // t_tai_ns (varint)
                2,    // t_host_ns (varint)
                4,    // t_host_unix_ns (varint)
                0, 0, 0, 0x3f, // 0.5 f32 LE
                0, 0, 0x80, 0x3e, // 0.25 f32 LE
                2,    // mode Coast (varint index)
            ]
        );
    }

    /// Health as a 2.0 decoder knows it: without 2.1's appended adaptation figures.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct HealthV2_0 {
        schema: u16,
        minor: u16,
        seq: u64,
        t_host_ns: u64,
        t_host_unix_ns: u64,
        uptime_s: f64,
        mode: Mode,
        ports: Vec<PortHealth>,
        gnss_quality: String,
        gnss_std_h_m: f32,
        gnss_num_sv: u32,
        pos_test_ratio: f32,
        vel_test_ratio: f32,
        updates_accepted: u64,
        updates_rejected: u64,
        imu_dropped: u64,
        gnss_late: u64,
        latency_p50_us: f32,
        latency_p99_us: f32,
        latency_max_us: f32,
    }

    impl Versioned for HealthV2_0 {
        fn schema(&self) -> u16 {
            self.schema
        }
    }

    fn health() -> Health {
        Health {
            schema: SCHEMA_VERSION,
            minor: SCHEMA_MINOR,
            seq: 9,
            t_host_ns: 123,
            t_host_unix_ns: 456,
            uptime_s: 2.5,
            mode: Mode::Nav,
            ports: vec![PortHealth {
                name: "imu".into(),
                kind: "imu".into(),
                connected: true,
                lost_count: 1,
                rate_hz: 200.0,
                last_seen_age_s: 0.004,
                bytes: 1 << 40,
                frames: 300,
                parse_errors: 2,
                skipped_bytes: 3,
                rejected: 4,
            }],
            gnss_quality: "rtk_fixed".into(),
            gnss_std_h_m: 0.02,
            gnss_num_sv: 17,
            pos_test_ratio: 0.3,
            vel_test_ratio: 0.4,
            updates_accepted: 1000,
            updates_rejected: 5,
            imu_dropped: 0,
            gnss_late: 1,
            latency_p50_us: 40.0,
            latency_p99_us: 90.0,
            latency_max_us: 300.0,
            fading: 1.5,
            gnss_pos_noise_scale: 2.0,
            gnss_vel_noise_scale: 1.0,
            outliers: 3,
            divergences: 1,
            resets: 0,
            reinits: 2,
            imu_gaps: 7,
            gyro_noise_scale: 2.5,
        }
    }

    #[test]
    fn an_older_decoder_reads_a_newer_minor_version() {
        // A subscriber built against 2.0 receives 2.2: it reads the fields it knows, the appended
        // ones are ignored (the evolution rule of the crate docs).
        let new = health();
        let old = HealthV2_0::decode(&new.encode()).expect("2.0 decoder reads 2.2");
        assert_eq!(old.minor, 2);
        assert_eq!(old.seq, new.seq);
        assert_eq!(old.ports, new.ports);
        assert_eq!(old.gnss_quality, new.gnss_quality);
        assert_eq!(old.latency_max_us, new.latency_max_us);
    }

    #[test]
    fn a_newer_decoder_reads_an_older_minor_version_with_zeros_appended() {
        let new = health();
        let old = HealthV2_0 {
            schema: 2,
            minor: 0,
            seq: new.seq,
            t_host_ns: new.t_host_ns,
            t_host_unix_ns: new.t_host_unix_ns,
            uptime_s: new.uptime_s,
            mode: new.mode,
            ports: new.ports.clone(),
            gnss_quality: new.gnss_quality.clone(),
            gnss_std_h_m: new.gnss_std_h_m,
            gnss_num_sv: new.gnss_num_sv,
            pos_test_ratio: new.pos_test_ratio,
            vel_test_ratio: new.vel_test_ratio,
            updates_accepted: new.updates_accepted,
            updates_rejected: new.updates_rejected,
            imu_dropped: new.imu_dropped,
            gnss_late: new.gnss_late,
            latency_p50_us: new.latency_p50_us,
            latency_p99_us: new.latency_p99_us,
            latency_max_us: new.latency_max_us,
        };
        let read = Health::decode(&old.encode()).expect("2.2 decoder reads 2.0");
        let expect = Health {
            minor: 0,
            fading: 0.0,
            gnss_pos_noise_scale: 0.0,
            gnss_vel_noise_scale: 0.0,
            outliers: 0,
            divergences: 0,
            resets: 0,
            reinits: 0,
            imu_gaps: 0,
            gyro_noise_scale: 0.0,
            ..new
        };
        assert_eq!(read, expect);
        // A message of this minor version that is cut short is still malformed.
        let b = health().encode();
        assert_eq!(
            Health::decode(&b[..b.len() - 1]),
            Err(DecodeError::Malformed)
        );
    }

    #[test]
    fn a_status_with_its_last_pose_roundtrips() {
        let s = Status {
            schema: SCHEMA_VERSION,
            minor: SCHEMA_MINOR,
            node: "heli1".into(),
            version: "0.2.0".into(),
            config: "imu xsens, gnss ubx".into(),
            uptime_s: 10.0,
            mode: Mode::Nav,
            last_pose: Some(pose()),
        };
        assert_eq!(Status::decode(&s.encode()).unwrap(), s);
    }
}
