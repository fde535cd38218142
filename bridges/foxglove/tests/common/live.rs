//! What the live tests share: a Zenoh peer standing in for a node, and the poses and health it
//! publishes.

use navfuse_proto::{
    Heading, Health, Mode, PortHealth, Pose, SCHEMA_MINOR, SCHEMA_VERSION, Versioned, keys,
};
use std::collections::BTreeMap;
use std::net::TcpListener;
use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

/// A Zenoh config that `listen`s on or `connect`s to 127.0.0.1:`port`, multicast scouting off.
pub fn loopback_config(endpoints: &str, port: u16) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5(
        &format!("{endpoints}/endpoints"),
        &format!("[\"tcp/127.0.0.1:{port}\"]"),
    )
    .unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    c
}

/// A runtime and a Zenoh peer listening on 127.0.0.1 (multicast scouting off), with its port.
pub fn zenoh_peer() -> (tokio::runtime::Runtime, zenoh::Session, u16) {
    let zport = free_port();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let session =
        rt.block_on(async { zenoh::open(loopback_config("listen", zport)).await.unwrap() });
    (rt, session, zport)
}

/// What a node publishes, sent from `session` as node `node` would.
pub struct NodeStandIn {
    pose: zenoh::pubsub::Publisher<'static>,
    health: zenoh::pubsub::Publisher<'static>,
    heading: zenoh::pubsub::Publisher<'static>,
}

/// What the stand-in published, by `t_host_unix_ns`, and how the exporter exited.
pub struct Published {
    pub status: ExitStatus,
    pub poses: BTreeMap<u64, Pose>,
    pub healths: BTreeMap<u64, Health>,
}

impl NodeStandIn {
    pub fn declare(rt: &tokio::runtime::Runtime, session: &zenoh::Session, node: &str) -> Self {
        rt.block_on(async {
            NodeStandIn {
                pose: session.declare_publisher(keys::pose(node)).await.unwrap(),
                health: session.declare_publisher(keys::health(node)).await.unwrap(),
                heading: session
                    .declare_publisher(keys::heading(node))
                    .await
                    .unwrap(),
            }
        })
    }

    /// Poses and headings at 100 Hz and health at 10 Hz, each stamped now, until `exporter` exits
    /// (within 60 s).
    pub fn publish_until_exit(
        &self,
        rt: &tokio::runtime::Runtime,
        exporter: &mut Child,
    ) -> Published {
        let mut poses = BTreeMap::new();
        let mut healths = BTreeMap::new();
        let deadline = Instant::now() + Duration::from_secs(60);
        let mut k = 0u64;
        let status = loop {
            let t = unix_ns();
            let p = pose(k, t);
            rt.block_on(async {
                self.pose.put(p.encode()).await.unwrap();
                let h = Heading {
                    schema: SCHEMA_VERSION,
                    minor: SCHEMA_MINOR,
                    seq: k,
                    gps_week: p.gps_week,
                    t_gps_s: p.t_gps_s,
                    t_tai_ns: 0,
                    t_host_ns: p.t_host_ns,
                    t_host_unix_ns: t,
                    yaw_rad: p.euler_rad[2],
                    std_yaw_rad: 0.01,
                    mode: Mode::Nav,
                };
                self.heading.put(h.encode()).await.unwrap();
                if k.is_multiple_of(10) {
                    let hl = health(k, t);
                    self.health.put(hl.encode()).await.unwrap();
                    healths.insert(t, hl);
                }
            });
            poses.insert(t, p);
            k += 1;
            std::thread::sleep(Duration::from_millis(10));
            if let Some(st) = exporter.try_wait().unwrap() {
                break st;
            }
            assert!(Instant::now() < deadline, "the exporter did not finish");
        };
        Published {
            status,
            poses,
            healths,
        }
    }
}

pub fn pose(k: u64, t: u64) -> Pose {
    let yaw = (0.5 * k as f64).to_radians();
    let q = navfuse_proto::frames::quat_from_euler(0.1, -0.05, yaw);
    Pose {
        schema: SCHEMA_VERSION,
        minor: SCHEMA_MINOR,
        seq: k,
        gps_week: 2400,
        t_gps_s: 300_000.0 + 0.01 * k as f64,
        t_tai_ns: 0,
        t_host_ns: 1_000_000_000 + 10_000_000 * k,
        t_host_unix_ns: t,
        lat_deg: 47.3977 + 1e-6 * k as f64,
        lon_deg: 8.5456,
        alt_m: 900.0,
        vel_ned_mps: [10.0, 0.0, 0.0],
        q_nb: q.map(|x| x as f32),
        euler_rad: [0.1, -0.05, yaw as f32],
        omega_b_radps: [0.0; 3],
        std_pos_ned_m: [0.05, 0.06, 0.1],
        std_vel_ned_mps: [0.02, 0.03, 0.04],
        std_euler_rad: [0.002, 0.002, 0.01],
        mode: Mode::Nav,
    }
}

pub fn health(k: u64, t: u64) -> Health {
    Health {
        schema: SCHEMA_VERSION,
        minor: SCHEMA_MINOR,
        seq: k,
        t_host_ns: 5,
        t_host_unix_ns: t,
        uptime_s: k as f64,
        mode: Mode::Nav,
        ports: vec![PortHealth {
            name: "imu0".into(),
            kind: "imu".into(),
            connected: true,
            lost_count: 0,
            rate_hz: 100.0,
            last_seen_age_s: 0.01,
            bytes: 1000 * k,
            frames: 10 * k,
            parse_errors: 0,
            skipped_bytes: 0,
            rejected: 0,
        }],
        gnss_quality: "rtk_fixed".into(),
        gnss_std_h_m: 0.02,
        gnss_num_sv: 17,
        pos_test_ratio: 0.3,
        vel_test_ratio: 0.4,
        updates_accepted: 10 * k,
        updates_rejected: k,
        imu_dropped: 0,
        gnss_late: 0,
        latency_p50_us: 40.0,
        latency_p99_us: 90.0,
        latency_max_us: 300.0,
        fading: 1.0,
        gnss_pos_noise_scale: 1.0,
        gnss_vel_noise_scale: 1.0,
        outliers: 0,
        divergences: 0,
        resets: 0,
        reinits: 0,
        imu_gaps: 0,
        gyro_noise_scale: 1.0,
    }
}
