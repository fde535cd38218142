//! The example over a real Zenoh session (peer, scouting off, 127.0.0.1): poses published with
//! navfuse-proto reach `follow`, which turns them into gimbal commands.

use navfuse_gimbal_example::{Hold, Target, follow};
use navfuse_proto::{Mode, Pose, SCHEMA_MINOR, SCHEMA_VERSION, Versioned, keys};
use std::time::Duration;

fn pose(seq: u64, yaw_deg: f64, mode: Mode) -> Pose {
    let h = yaw_deg.to_radians() / 2.0;
    Pose {
        schema: SCHEMA_VERSION,
        minor: SCHEMA_MINOR,
        seq,
        gps_week: 2400,
        t_gps_s: seq as f64 * 0.005,
        t_tai_ns: navfuse_proto::tai_ns_of_gps(2400, seq as f64 * 0.005),
        t_host_ns: seq,
        t_host_unix_ns: seq,
        lat_deg: 47.0,
        lon_deg: 8.0,
        alt_m: 1000.0,
        vel_ned_mps: [0.0; 3],
        q_nb: [h.cos() as f32, 0.0, 0.0, h.sin() as f32],
        euler_rad: [0.0, 0.0, yaw_deg.to_radians() as f32],
        omega_b_radps: [0.0; 3],
        std_pos_ned_m: [0.1; 3],
        std_vel_ned_mps: [0.01; 3],
        std_euler_rad: [0.001, 0.001, if mode == Mode::Align { 1.8 } else { 0.004 }],
        mode,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn follows_poses_over_zenoh() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut pc = zenoh::Config::default();
    pc.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
        .unwrap();
    pc.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    let publisher_session = zenoh::open(pc).await.unwrap();
    let mut sc = zenoh::Config::default();
    sc.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
        .unwrap();
    sc.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    let sub_session = zenoh::open(sc).await.unwrap();

    // Target 1 km north of the vehicle, 1 km below it.
    let target = Target {
        lat_deg: 47.0 + 1000.0 / 111_200.0,
        lon_deg: 8.0,
        alt_m: 0.0,
    };
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let follower = tokio::spawn(async move {
        let mut n = 0;
        follow(&sub_session, "t", target, 0.035, |p, c| {
            let _ = tx.send((p.seq, c));
            n += 1;
            n < 6
        })
        .await
        .unwrap();
    });
    let publisher = publisher_session
        .declare_publisher(keys::pose("t"))
        .await
        .unwrap();
    // Publish until the subscriber is connected and has taken six poses: align, then heading east,
    // then a garbage payload (skipped), then heading north.
    let mut got = Vec::new();
    for round in 0..100u64 {
        let base = round * 10;
        publisher
            .put(pose(base, 0.0, Mode::Align).encode())
            .await
            .unwrap();
        publisher
            .put(pose(base + 1, 90.0, Mode::Nav).encode())
            .await
            .unwrap();
        publisher.put(vec![9u8, 9, 9]).await.unwrap();
        publisher
            .put(pose(base + 2, 0.0, Mode::Degraded).encode())
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
        while let Ok(x) = rx.try_recv() {
            got.push(x);
        }
        if got.len() >= 6 {
            break;
        }
    }
    follower.await.unwrap();
    assert_eq!(got.len(), 6, "poses taken by the follower");
    // Six poses span at least one whole round (the first may be partly lost while the sessions
    // connect): every kind was seen, and the garbage payload was skipped, not decoded.
    for kind in 0..3 {
        assert!(
            got.iter().any(|(s, _)| s % 10 == kind),
            "no pose of kind {kind}: {got:?}"
        );
    }
    for (seq, c) in &got {
        match seq % 10 {
            0 => assert!(matches!(c, Err(Hold::HeadingUnknown { .. })), "{c:?}"),
            1 => {
                let c = c.unwrap();
                assert!((c.pan_rad.to_degrees() + 90.0).abs() < 0.05, "{c:?}");
                assert!((c.tilt_rad.to_degrees() - 45.0).abs() < 0.1, "{c:?}");
                assert!(!c.degraded);
            }
            2 => {
                let c = c.unwrap();
                assert!(c.pan_rad.to_degrees().abs() < 0.05 && c.degraded, "{c:?}");
            }
            s => panic!("unexpected seq {s}"),
        }
    }
}
