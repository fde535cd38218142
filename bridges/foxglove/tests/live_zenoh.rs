//! The exporter fed live: a Zenoh peer publishes a node's poses (100 Hz), health (10 Hz here) and
//! headings on `navfuse/<node>/…` as a node does; `navfuse-export --node` records them until
//! `--count` poses. Read back with the mcap crate: Foxglove's pose channels and the JSON channels of
//! the wire pose, the health and the heading, each message the one published (fields equal, stamped
//! with its own `t_host_unix_ns`).

use navfuse_proto::{
    Heading, Health, Mode, PortHealth, Pose, SCHEMA_MINOR, SCHEMA_VERSION, Versioned, keys,
};
use std::collections::BTreeMap;
use std::net::TcpListener;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

fn pose(k: u64, t: u64) -> Pose {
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

fn health(k: u64, t: u64) -> Health {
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
    }
}

#[test]
fn a_live_node_s_poses_health_and_heading_are_recorded_as_published() {
    let zport = free_port();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let session = rt.block_on(async {
        let mut c = zenoh::Config::default();
        c.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{zport}\"]"))
            .unwrap();
        c.insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        zenoh::open(c).await.unwrap()
    });
    let (pub_pose, pub_health, pub_heading) = rt.block_on(async {
        (
            session.declare_publisher(keys::pose("rec")).await.unwrap(),
            session
                .declare_publisher(keys::health("rec"))
                .await
                .unwrap(),
            session
                .declare_publisher(keys::heading("rec"))
                .await
                .unwrap(),
        )
    });
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("live.mcap");
    let mut exporter = Command::new(env!("CARGO_BIN_EXE_navfuse-export"))
        .args(["--node", "rec", "--connect"])
        .arg(format!("tcp/127.0.0.1:{zport}"))
        .args(["--count", "150", "--mcap"])
        .arg(&out)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut poses: BTreeMap<u64, Pose> = BTreeMap::new();
    let mut healths: BTreeMap<u64, Health> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut k = 0u64;
    let status = loop {
        let t = unix_ns();
        let p = pose(k, t);
        rt.block_on(async {
            pub_pose.put(p.encode()).await.unwrap();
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
            pub_heading.put(h.encode()).await.unwrap();
            if k.is_multiple_of(10) {
                let hl = health(k, t);
                pub_health.put(hl.encode()).await.unwrap();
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
    let err = std::io::read_to_string(exporter.stderr.take().unwrap()).unwrap();
    assert!(status.success(), "{err}");
    // THEN the file is complete and each message is one that was published.
    let bytes = std::fs::read(&out).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a finished file has a summary");
    let mut topic = BTreeMap::new();
    for (id, c) in &summary.channels {
        topic.insert(*id, c.topic.clone());
    }
    let mut n: BTreeMap<String, u64> = BTreeMap::new();
    let mut health_seen = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let t = &topic[&m.channel.id];
        *n.entry(t.clone()).or_default() += 1;
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        match t.as_str() {
            "/navfuse/location" => {
                let p = &poses[&m.log_time];
                assert_eq!(v["latitude"].as_f64().unwrap(), p.lat_deg);
                assert_eq!(
                    v["timestamp"]["sec"].as_u64().unwrap(),
                    m.log_time / 1_000_000_000
                );
            }
            "/navfuse/pose/wire" => {
                let p = &poses[&m.log_time];
                assert_eq!(v["seq"].as_u64().unwrap(), p.seq);
                assert_eq!(v["mode"], "Nav");
                assert_eq!(v["euler_rad"][2].as_f64().unwrap() as f32, p.euler_rad[2]);
            }
            "/navfuse/health" => {
                let h = &healths[&m.log_time];
                let back: Health = serde_json::from_value(v).unwrap();
                assert_eq!(&back, h, "health field for field");
                health_seen += 1;
            }
            "/navfuse/heading" => {
                assert!(poses.contains_key(&m.log_time));
            }
            _ => {}
        }
    }
    println!(
        "{n:?}; exporter: {}",
        err.trim().lines().last().unwrap_or("")
    );
    for t in [
        "/navfuse/location",
        "/navfuse/pose",
        "/tf",
        "/navfuse/pose/wire",
    ] {
        assert_eq!(n.get(t), Some(&150), "{t}: {n:?}");
    }
    // Health at 10 Hz over the 1.5 s of the 150 poses, give or take the first and the last.
    assert!((13..=17).contains(&health_seen), "{n:?}");
    assert!(
        n.get("/navfuse/heading").is_some_and(|h| *h >= 140),
        "{n:?}"
    );
}
