//! The bridge fed live: a Zenoh peer publishes navfuse poses on `navfuse/<node>/pose` (as a node
//! does), the bridge follows them and sends MAVLink over UDP to 127.0.0.1. Every frame must decode
//! (CRC), carry the attitude of a published pose, the pose's age as the estimated delay, and refuse
//! attitude while the pose is aligning.

use mavlink::dialects::common::{EstimatorStatusFlags, MavMessage};
use navfuse_proto::{Mode, Pose, SCHEMA_MINOR, SCHEMA_VERSION, Versioned, keys};
use std::net::{TcpListener, UdpSocket};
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

/// Pose `k` of a 100 Hz stream: yaw turning at 10 °/s from 170° (crossing ±180°), aligning for the
/// first 100 poses (σ_yaw 30°), then navigating (σ_yaw 0.4°).
fn pose(k: u64) -> Pose {
    let yaw = (170.0 + 0.1 * k as f64 + 180.0).rem_euclid(360.0) - 180.0;
    let (roll, pitch) = (5.0f64, -2.0f64);
    let [r, p, y] = [roll, pitch, yaw].map(f64::to_radians);
    let (sr, cr) = (r / 2.0).sin_cos();
    let (sp, cp) = (p / 2.0).sin_cos();
    let (sy, cy) = (y / 2.0).sin_cos();
    let q = [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ];
    let aligning = k < 100;
    Pose {
        schema: SCHEMA_VERSION,
        minor: SCHEMA_MINOR,
        seq: k,
        gps_week: 2400,
        t_gps_s: 300_000.0 + 0.01 * k as f64,
        t_tai_ns: 0,
        t_host_ns: 1_000_000_000 + 10_000_000 * k,
        t_host_unix_ns: unix_ns(),
        lat_deg: 47.3977,
        lon_deg: 8.5456,
        alt_m: 900.0,
        vel_ned_mps: [20.0, 5.0, -1.0],
        q_nb: q.map(|x| x as f32),
        euler_rad: [r as f32, p as f32, y as f32],
        omega_b_radps: [0.0, 0.0, 0.1f32.to_radians()],
        std_pos_ned_m: [0.05, 0.06, 0.1],
        std_vel_ned_mps: [0.02, 0.03, 0.04],
        std_euler_rad: [
            0.1f32.to_radians(),
            0.1f32.to_radians(),
            if aligning { 30.0f32 } else { 0.4 }.to_radians(),
        ],
        mode: if aligning { Mode::Align } else { Mode::Nav },
    }
}

#[test]
fn live_poses_over_zenoh_become_gimbal_messages_with_their_age_as_the_delay() {
    let zport = free_port();
    let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
    udp.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let uport = udp.local_addr().unwrap().port();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    // GIVEN a Zenoh peer (the node's side) listening on 127.0.0.1,
    let session = rt.block_on(async {
        let mut c = zenoh::Config::default();
        c.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{zport}\"]"))
            .unwrap();
        c.insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        zenoh::open(c).await.unwrap()
    });
    let publisher = rt
        .block_on(async { session.declare_publisher(keys::pose("live-test")).await })
        .unwrap();
    // WHEN the bridge follows it for 400 poses,
    let mut bridge = Command::new(env!("CARGO_BIN_EXE_navfuse-mavlink"))
        .args([
            "--node",
            "live-test",
            "--connect",
            &format!("tcp/127.0.0.1:{zport}"),
            "--udp",
            &format!("127.0.0.1:{uport}"),
            "--count",
            "400",
            "--attitude-hz",
            "50",
            "--gimbal-hz",
            "50",
        ])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut frames: Vec<Vec<u8>> = Vec::new();
    let mut buf = [0u8; 512];
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut k = 0u64;
    let mut next = Instant::now();
    let status = loop {
        // 100 Hz; the first poses may go out before the bridge has subscribed.
        if Instant::now() >= next {
            rt.block_on(async { publisher.put(pose(k).encode()).await })
                .unwrap();
            k += 1;
            next += Duration::from_millis(10);
        }
        udp.set_read_timeout(Some(
            next.saturating_duration_since(Instant::now())
                .max(Duration::from_millis(1)),
        ))
        .unwrap();
        if let Ok(n) = udp.recv(&mut buf) {
            frames.push(buf[..n].to_vec());
        }
        if let Some(st) = bridge.try_wait().unwrap() {
            break st;
        }
        assert!(Instant::now() < deadline, "the bridge did not finish");
    };
    while let Ok(n) = udp.recv(&mut buf) {
        frames.push(buf[..n].to_vec());
    }
    let err = std::io::read_to_string(bridge.stderr.take().unwrap()).unwrap();
    assert!(status.success(), "{err}");
    // THEN every frame decodes, and each gimbal message is one of the published poses' attitudes,
    // stamped with its age, with attitude refused while aligning.
    let mut n_gimbal = 0;
    let mut n_att_ok = 0;
    let mut delays_us: Vec<u32> = Vec::new();
    let mut worst_q: f64 = 0.0;
    for f in &frames {
        // One datagram, one frame: a CRC failure leaves nothing to read.
        let (_, msg) = mavlink::MavlinkReader::new(&f[..])
            .read_message::<MavMessage>(mavlink::MavlinkVersion::V2)
            .expect("a valid MAVLink 2 frame");
        if let MavMessage::AUTOPILOT_STATE_FOR_GIMBAL_DEVICE(g) = msg {
            n_gimbal += 1;
            delays_us.push(g.q_estimated_delay_us);
            assert_eq!(g.q_estimated_delay_us, g.v_estimated_delay_us);
            // The published pose with this attitude: yaw identifies it (0.1° steps).
            let q = g.q.map(f64::from);
            let yaw = (2.0 * (q[0] * q[3] + q[1] * q[2]))
                .atan2(1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]))
                .to_degrees();
            let kk = ((yaw - 170.0).rem_euclid(360.0) / 0.1).round() as u64;
            let p = pose(kk);
            let d = p
                .q_nb
                .iter()
                .zip(g.q)
                .map(|(a, b)| f64::from(a - b).abs())
                .fold(0.0, f64::max);
            worst_q = worst_q.max(d);
            let attitude = g
                .estimator_status
                .contains(EstimatorStatusFlags::ESTIMATOR_ATTITUDE);
            assert_eq!(attitude, p.mode == Mode::Nav, "pose {kk}");
            if attitude {
                n_att_ok += 1;
            }
            assert!((g.vx - 20.0).abs() < 1e-6 && (g.vy - 5.0).abs() < 1e-6);
        }
    }
    delays_us.sort_unstable();
    let pct = |p: f64| delays_us[((delays_us.len() - 1) as f64 * p).round() as usize];
    let max_delay_us = *delays_us.last().unwrap();
    println!(
        "{} frames, {n_gimbal} gimbal messages ({n_att_ok} with attitude), largest quaternion difference {worst_q:.2e}; estimated delay (pose age: publish → Zenoh → bridge → frame out) p50 {} µs, p99 {} µs, max {max_delay_us} µs; bridge: {}",
        frames.len(),
        pct(0.5),
        pct(0.99),
        err.trim()
    );
    // 400 poses at 100 Hz → 4 s → 200 gimbal messages at 50 Hz.
    assert!((195..=205).contains(&n_gimbal), "{n_gimbal}");
    assert!(n_att_ok > 100, "{n_att_ok}");
    assert!(worst_q < 1e-6, "{worst_q}");
    // The delay is the pose's age: never 0 live (a file's is), and of the order of Zenoh over
    // loopback plus the bridge's own work (measured: p50 306 µs, p99 814 µs, max 970 µs). How fast
    // is a benchmark's question; here only that the field is the age, not a stale or absurd one.
    assert!(delays_us[0] > 0, "a live pose has an age");
    assert!(max_delay_us < 50_000, "{max_delay_us} µs");
}
