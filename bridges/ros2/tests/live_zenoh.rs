//! The bridge fed live: a Zenoh peer publishes navfuse poses on `navfuse/<node>/pose` (as a node
//! does) and, as a ROS 2 subscriber would, listens on the Odometry topic's rmw_zenoh key. Every pose
//! must come out as one Odometry sample stamped with the pose's time of validity (its
//! `t_host_unix_ns`), carrying its attitude as FLU → ENU; the age of each sample when it arrives
//! (publish → Zenoh → bridge → Zenoh → subscriber) is printed.

use navfuse_proto::frames::enu_flu;
use navfuse_proto::{Mode, Pose, SCHEMA_MINOR, SCHEMA_VERSION, Versioned, keys};
use std::collections::HashMap;
use std::net::TcpListener;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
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

/// Pose `k` of a 100 Hz stream turning at 10 °/s, stamped now.
fn pose(k: u64) -> Pose {
    let yaw = (170.0f64 + 0.1 * k as f64 + 180.0).rem_euclid(360.0) - 180.0;
    let [r, p, y] = [5.0f64, -2.0, yaw].map(f64::to_radians);
    let q = navfuse_proto::frames::quat_from_euler(r, p, y);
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
        std_euler_rad: [0.002, 0.002, 0.01],
        mode: if k < 50 { Mode::Align } else { Mode::Nav },
    }
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}

#[test]
fn live_poses_over_zenoh_become_odometry_stamped_with_their_time_of_validity() {
    let zport = free_port();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    // GIVEN a Zenoh peer (the node's side and the ROS 2 side) listening on 127.0.0.1,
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
    type Received = Vec<(Vec<u8>, u64)>;
    let got: Arc<Mutex<Received>> = Arc::default();
    let sink = got.clone();
    let _sub = rt
        .block_on(async {
            session
                .declare_subscriber("0/navfuse/odom/nav_msgs::msg::dds_::Odometry_/*")
                .callback(move |s| {
                    let t = unix_ns();
                    sink.lock()
                        .unwrap()
                        .push((s.payload().to_bytes().to_vec(), t));
                })
                .await
        })
        .unwrap();
    // WHEN the bridge follows it for 300 poses,
    let mut bridge = Command::new(env!("CARGO_BIN_EXE_navfuse-ros2"))
        .args([
            "--node",
            "live-test",
            "--connect",
            &format!("tcp/127.0.0.1:{zport}"),
            "--count",
            "300",
            "--domain",
            "0",
        ])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut sent: HashMap<u64, Pose> = HashMap::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut k = 0u64;
    let status = loop {
        // 100 Hz; the first poses may go out before the bridge has subscribed.
        let p = pose(k);
        rt.block_on(async { publisher.put(p.encode()).await })
            .unwrap();
        sent.insert(p.t_host_unix_ns, p);
        k += 1;
        std::thread::sleep(Duration::from_millis(10));
        if let Some(st) = bridge.try_wait().unwrap() {
            break st;
        }
        assert!(Instant::now() < deadline, "the bridge did not finish");
    };
    std::thread::sleep(Duration::from_millis(200));
    let err = std::io::read_to_string(bridge.stderr.take().unwrap()).unwrap();
    assert!(status.success(), "{err}");
    // THEN 300 Odometry samples, each stamped with a published pose's time of validity and
    // carrying its attitude.
    let got = got.lock().unwrap();
    assert_eq!(got.len(), 300, "{err}");
    let mut ages_us: Vec<u64> = Vec::new();
    let mut worst_q: f64 = 0.0;
    for (b, t_rx) in got.iter() {
        assert_eq!(&b[..4], &[0, 1, 0, 0], "CDR little-endian encapsulation");
        let sec = i32::from_le_bytes(b[4..8].try_into().unwrap());
        let nsec = u32::from_le_bytes(b[8..12].try_into().unwrap());
        let stamp = sec as u64 * 1_000_000_000 + u64::from(nsec);
        let p = sent.get(&stamp).expect("the stamp of a published pose");
        // header "map" ends at body byte 16, child "base_link" at 30, the position at 32 + 24.
        assert_eq!(&b[4 + 12..4 + 16], b"map\0");
        let q_ros = [56, 64, 72, 80].map(|o| f64_at(b, 4 + o));
        let q = enu_flu(&p.q_nb.map(f64::from));
        let d = [q[1], q[2], q[3], q[0]]
            .iter()
            .zip(q_ros)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        worst_q = worst_q.max(d);
        ages_us.push(t_rx.saturating_sub(p.t_host_unix_ns) / 1000);
    }
    ages_us.sort_unstable();
    let pct = |f: f64| ages_us[((ages_us.len() - 1) as f64 * f).round() as usize];
    println!(
        "{} Odometry samples of {k} poses published, largest quaternion difference {worst_q:.1e}; \
         age on arrival (publish → Zenoh → bridge → Zenoh → subscriber) p50 {} µs, p99 {} µs, max {} µs; bridge: {}",
        got.len(),
        pct(0.5),
        pct(0.99),
        ages_us.last().unwrap(),
        err.trim().lines().last().unwrap_or("")
    );
    // The wire carries f32 angles: the attitudes agree to f32 rounding.
    assert!(worst_q < 1e-6, "{worst_q}");
    // Of the order of two Zenoh hops over loopback plus the bridge's own work; how fast is a
    // benchmark's question, here only that the sample is the pose's and not a stale one.
    assert!(*ages_us.last().unwrap() < 50_000, "{ages_us:?}");
}
