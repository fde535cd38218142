//! End to end, on real pseudo-terminals and a real Zenoh session (peer mode, scouting off, on
//! 127.0.0.1): simulated IMU and GNSS bytes written at real pace into PTYs → `navfuse run` → a
//! subscriber in this process receives the poses; the node's raw recording, replayed through the pure
//! fuser, gives the same poses bit for bit. A second test unplugs the GNSS port mid-run.

mod common;

use common::*;
use navfuse::io::pty::FakePort;
use navfuse_proto::{self as proto, Versioned};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[test]
fn ptys_to_node_to_zenoh_and_the_recording_replays_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let ev = flight(dir, 20.0);
    let mut ports = fake_ports(dir);
    let zport = free_port();
    let (mono0, unix0) = host_clocks_ns();
    let child = start(dir, zport);
    let (got, _rt) = subscribe(zport);
    let t0 = Instant::now();
    for (t, p, b) in &ev {
        sleep_until(t0, *t);
        ports[*p].write_all(b).unwrap();
    }
    std::thread::sleep(Duration::from_millis(1500));
    stop(child);
    std::thread::sleep(Duration::from_millis(300));
    let want = replay(dir);
    let r = got.lock().unwrap();
    compare(&r.poses, &want);
    let last = proto::Pose::decode(want.values().last().unwrap()).unwrap();
    assert_eq!(
        last.mode,
        proto::Mode::Degraded,
        "the last pose at shutdown is degraded"
    );
    let nav = r
        .poses
        .values()
        .filter(|b| proto::Pose::decode(b).unwrap().mode == proto::Mode::Nav)
        .count();
    assert!(
        nav > 500,
        "the heading was found and the node navigates: {nav} nav poses"
    );
    assert!(r.health.len() >= 15, "1 Hz health: {}", r.health.len());
    let h = r.health.last().unwrap();
    assert!(h.ports.iter().all(|p| p.connected && p.parse_errors == 0));
    // Times a subscriber can use: the receiver's GPS week, TAI, and the host's clocks, which this
    // process reads too (each stamp lies between the test's start and its end).
    let (mono1, unix1) = host_clocks_ns();
    let navp: Vec<proto::Pose> = r
        .poses
        .values()
        .map(|b| proto::Pose::decode(b).unwrap())
        .filter(|p| p.mode == proto::Mode::Nav)
        .collect();
    for p in &navp {
        assert_eq!(p.gps_week, 2381, "the receiver's week");
        assert_eq!(p.t_tai_ns, proto::tai_ns_of_gps(2381, p.t_gps_s));
        assert!(
            (mono0..mono1).contains(&p.t_host_ns),
            "{} not in {mono0}..{mono1}",
            p.t_host_ns
        );
        assert!((unix0..unix1).contains(&p.t_host_unix_ns));
    }
    assert!((mono0..mono1).contains(&h.t_host_ns) && (unix0..unix1).contains(&h.t_host_unix_ns));
    // The adaptation figures in health (2.1, 2.2): a scale in force, never zero from this node.
    assert!(h.fading >= 1.0 && h.gnss_pos_noise_scale > 0.0, "{h:?}");
    assert!(h.gyro_noise_scale >= 1.0, "{h:?}");
    // The node's own latency (last byte in → pose out), over the periods that had IMU samples.
    let lat: Vec<f32> = r
        .health
        .iter()
        .map(|h| h.latency_p99_us)
        .filter(|l| *l > 0.0)
        .collect();
    assert!(
        lat.len() >= 10 && lat.iter().all(|l| *l < 20_000.0),
        "{lat:?}"
    );
    // The recording post-processes as the CSV logs do (`navfuse post --recording`): the node's
    // fuser, then the backward pass.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_navfuse"))
        .arg("post")
        .arg("--recording")
        .arg(dir.join("rec"))
        .arg("--out")
        .arg(dir.join("post"))
        .output()
        .unwrap();
    println!("{}", String::from_utf8_lossy(&o.stdout));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = std::fs::read_to_string(dir.join("post/smoothed.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    assert!(rows > 1000, "{rows} smoothed rows from the recording");
    let sbet = std::fs::metadata(dir.join("post/trajectory.sbet"))
        .unwrap()
        .len();
    assert_eq!(sbet, rows as u64 * 136);
}

#[test]
fn an_unplugged_gnss_port_is_reported_the_node_coasts_and_reconnects() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let ev = flight(dir, 40.0);
    std::fs::create_dir_all(dir.join("pty")).unwrap();
    let gnss_link = dir.join("pty/gnss");
    let mut imu = FakePort::create(&dir.join("pty/imu")).unwrap();
    let mut gnss = Some(FakePort::create(&gnss_link).unwrap());
    let zport = free_port();
    let child = start(dir, zport);
    let (got, _rt) = subscribe(zport);
    let t0 = Instant::now();
    let (unplug_at, replug_at) = (15.0, 30.0);
    for (t, p, b) in &ev {
        sleep_until(t0, *t);
        if *t >= unplug_at && *t < replug_at {
            if let Some(g) = gnss.take() {
                g.unplug();
            }
        }
        if *t >= replug_at && gnss.is_none() {
            gnss = Some(FakePort::create(&gnss_link).unwrap());
        }
        match p {
            0 => imu.write_all(b).unwrap(),
            _ => {
                if let Some(g) = gnss.as_mut() {
                    g.write_all(b).unwrap();
                }
            }
        }
    }
    std::thread::sleep(Duration::from_millis(1500));
    stop(child);
    let r = got.lock().unwrap();
    let gnss_health: Vec<&proto::PortHealth> = r.health.iter().map(|h| &h.ports[1]).collect();
    assert!(
        gnss_health.iter().any(|p| !p.connected),
        "health reports the loss"
    );
    let last = gnss_health.last().unwrap();
    assert!(
        last.connected && last.lost_count >= 1,
        "reconnected: {last:?}"
    );
    // Poses kept coming through the gap, coasting and then degraded, and navigate again after it.
    let modes: Vec<(f64, proto::Mode)> = r
        .poses
        .values()
        .map(|b| proto::Pose::decode(b).unwrap())
        .map(|p| (p.t_gps_s, p.mode))
        .collect();
    let in_gap: Vec<proto::Mode> = modes
        .iter()
        .filter(|(t, _)| *t > unplug_at + 1.0 && *t < replug_at - 1.0)
        .map(|m| m.1)
        .collect();
    assert!(
        in_gap.len() > 1000,
        "poses during the outage: {}",
        in_gap.len()
    );
    assert!(
        in_gap.contains(&proto::Mode::Coast),
        "coast during the outage"
    );
    assert!(in_gap.contains(&proto::Mode::Degraded), "then degraded");
    assert!(
        modes
            .iter()
            .any(|(t, m)| *t > replug_at + 3.0 && *m == proto::Mode::Nav),
        "back in nav after the port returned"
    );
    drop(r);
    let want = replay(dir);
    compare(&got.lock().unwrap().poses, &want);
}

/// The Python example subscriber (eclipse-zenoh) against the live node: every pose it prints is the
/// pose the Rust subscriber received, field for field.
#[test]
fn the_python_subscriber_decodes_the_live_poses() {
    let has_zenoh = std::process::Command::new("python3")
        .args(["-c", "import zenoh"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_zenoh {
        // An optional tool: skip, loudly, unless the caller (.ci/run) says it must be there.
        let msg = "SKIPPED the_python_subscriber_decodes_the_live_poses: python3 with the eclipse-zenoh \
                   module is not installed (pip install eclipse-zenoh==1.10.2; .ci/run installs it)";
        assert!(
            std::env::var_os("NAVFUSE_REQUIRE_OPTIONAL").is_none(),
            "{msg}, and NAVFUSE_REQUIRE_OPTIONAL is set"
        );
        eprintln!("{msg}");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let ev = flight(dir, 8.0);
    let mut ports = fake_ports(dir);
    let zport = free_port();
    let child = start(dir, zport);
    let (got, _rt) = subscribe(zport);
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/python/navfuse_subscriber.py");
    let mut py = std::process::Command::new("python3")
        .arg(&script)
        .args(["--connect", &format!("tcp/127.0.0.1:{zport}")])
        .args(["--key", "navfuse/e2e/pose", "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Read its output as it comes (a full pipe would stall it).
    let mut stdout = py.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stdout, &mut s).unwrap();
        s
    });
    // Wait for "listening on …", then give the session a moment to connect.
    let mut err = std::io::BufReader::new(py.stderr.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut err, &mut line).unwrap();
    assert!(line.starts_with("listening on"), "python: {line}");
    std::thread::sleep(Duration::from_millis(1000));
    let t0 = Instant::now();
    for (t, p, b) in &ev {
        sleep_until(t0, *t);
        ports[*p].write_all(b).unwrap();
    }
    std::thread::sleep(Duration::from_millis(1000));
    stop(child);
    std::thread::sleep(Duration::from_millis(300));
    let _ = py.kill();
    let _ = py.wait();
    let text = reader.join().unwrap();
    let r = got.lock().unwrap();
    let mut n = 0;
    for l in text.lines() {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        let m = &v["msg"];
        let seq = m["seq"].as_u64().unwrap();
        let Some(b) = r.poses.get(&seq) else { continue };
        let p = proto::Pose::decode(b).unwrap();
        let f32s = |k: &str| -> Vec<f32> {
            m[k].as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect()
        };
        assert_eq!(m["t_gps_s"].as_f64().unwrap(), p.t_gps_s, "seq {seq}");
        assert_eq!(m["t_host_ns"].as_u64().unwrap(), p.t_host_ns, "seq {seq}");
        assert_eq!(m["lat_deg"].as_f64().unwrap(), p.lat_deg, "seq {seq}");
        assert_eq!(m["lon_deg"].as_f64().unwrap(), p.lon_deg, "seq {seq}");
        assert_eq!(m["alt_m"].as_f64().unwrap(), p.alt_m, "seq {seq}");
        assert_eq!(f32s("vel_ned_mps"), p.vel_ned_mps, "seq {seq}");
        assert_eq!(f32s("q_nb"), p.q_nb, "seq {seq}");
        assert_eq!(f32s("euler_rad"), p.euler_rad, "seq {seq}");
        assert_eq!(f32s("omega_b_radps"), p.omega_b_radps, "seq {seq}");
        assert_eq!(f32s("std_pos_ned_m"), p.std_pos_ned_m, "seq {seq}");
        assert_eq!(f32s("std_vel_ned_mps"), p.std_vel_ned_mps, "seq {seq}");
        assert_eq!(f32s("std_euler_rad"), p.std_euler_rad, "seq {seq}");
        assert_eq!(m["mode"].as_str().unwrap(), p.mode.as_str(), "seq {seq}");
        n += 1;
    }
    println!("the Python subscriber printed {n} poses, each equal to the Rust subscriber's");
    // The node publishes from the end of its levelling on; nearly all of those poses reach both.
    assert!(r.poses.len() >= 200, "{} poses", r.poses.len());
    assert!(
        n as f64 >= 0.9 * r.poses.len() as f64,
        "only {n} poses from python (of {} received in Rust)",
        r.poses.len()
    );
}

#[test]
fn a_node_started_before_its_zenoh_peer_records_and_publishes_once_it_appears() {
    // GIVEN a node in client mode whose router (here a listening peer) is not up at start,
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let ev = flight(dir, 10.0);
    let mut ports = fake_ports(dir);
    let zport = free_port();
    let cfg = node_config(dir, zport);
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        &format!("scouting = false\nlisten = [\"tcp/127.0.0.1:{zport}\"]"),
        &format!("mode = \"client\"\nscouting = false\nconnect = [\"tcp/127.0.0.1:{zport}\"]"),
    );
    assert!(text.contains("mode = \"client\""));
    std::fs::write(&cfg, text).unwrap();
    let child = spawn_node(dir, &cfg, &[]);
    let t0 = Instant::now();
    let mut sub: Option<(Arc<Mutex<Received>>, tokio::runtime::Runtime)> = None;
    for (t, p, b) in &ev {
        sleep_until(t0, *t);
        ports[*p].write_all(b).unwrap();
        // WHEN the peer appears 4 s later,
        if *t > 4.0 && sub.is_none() {
            sub = Some(listen_and_subscribe(zport));
        }
    }
    std::thread::sleep(Duration::from_millis(3000));
    stop(child);
    std::thread::sleep(Duration::from_millis(300));
    // THEN the node was running all along (the old node exited before recording anything): the
    // recording holds the whole flight, and the poses reach the peer once the session opens.
    let want = replay(dir);
    let (got, _rt) = sub.unwrap();
    let r = got.lock().unwrap();
    println!(
        "{} poses in the recording's replay, {} received after the peer appeared",
        want.len(),
        r.poses.len()
    );
    // (measured: 514 poses in the replay, 404 received on a quiet machine, all 514 under load, when the
    // alignment took longer than the peer's 4 s)
    assert!(want.len() > 450, "{}", want.len());
    assert!(r.poses.len() > 300, "publishing resumed: {}", r.poses.len());
    for (seq, b) in &r.poses {
        assert_eq!(Some(b), want.get(seq), "pose {seq}");
    }
}

/// A peer that listens on `port` (as a router would) and subscribes to the node.
fn listen_and_subscribe(port: u16) -> (Arc<Mutex<Received>>, tokio::runtime::Runtime) {
    subscribe_with(async move {
        let z = navfuse::node_config::ZenohSection {
            config: String::new(),
            mode: "peer".into(),
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            connect: vec![],
            scouting: false,
        };
        navfuse::io::zenoh_io::open(&z, Path::new("."))
            .await
            .unwrap()
    })
}

#[test]
fn a_panicking_task_stops_the_node_non_zero_with_the_recording_flushed() {
    // GIVEN a node whose fuser panics after 300 messages (fault injection),
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let ev = flight(dir, 8.0);
    let mut ports = fake_ports(dir);
    let zport = free_port();
    let mut child = spawn_node(
        dir,
        &node_config(dir, zport),
        &[("NAVFUSE_INJECT_PANIC_AFTER_MSGS", "300")],
    );
    let t0 = Instant::now();
    for (t, p, b) in &ev {
        sleep_until(t0, *t);
        // Once the node is gone nobody reads the ports (a write would block on a full buffer).
        if child.try_wait().unwrap().is_some() {
            break;
        }
        let _ = ports[*p].write_all(b);
    }
    // THEN the process exits by itself, non-zero (so systemd's Restart=on-failure fires) — the old
    // node stayed alive answering status with stale data —
    let deadline = Instant::now() + Duration::from_secs(15);
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        assert!(
            Instant::now() < deadline,
            "the node did not exit after the panic"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    println!("exit status after the injected panic: {status:?}");
    assert!(!status.success());
    // AND the recording was flushed: it replays without a torn tail (replay() checks).
    let poses = replay(dir);
    println!("{} poses replay from the recording", poses.len());
}

#[test]
fn the_node_announces_itself_and_labels_its_payloads() {
    // GIVEN a subscriber watching the node's liveliness token and its poses' encoding,
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let ev = flight(dir, 8.0);
    let mut ports = fake_ports(dir);
    let zport = free_port();
    let child = start(dir, zport);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let seen = Arc::new(Mutex::new((Vec::<String>::new(), Vec::<String>::new())));
    let s2 = seen.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    rt.spawn(async move {
        let session = navfuse::io::zenoh_io::connect_peer(
            &format!("tcp/127.0.0.1:{zport}"),
            Duration::from_millis(200),
        )
        .await;
        // history: a token declared before this session met the node's is delivered as a
        // Put too; without it the first event depends on which side's declarations arrive first.
        let alive = session
            .liveliness()
            .declare_subscriber("navfuse/*/alive")
            .history(true)
            .await
            .unwrap();
        let poses = session
            .declare_subscriber("navfuse/e2e/pose")
            .await
            .unwrap();
        ready_tx.send(()).unwrap();
        loop {
            tokio::select! {
                s = alive.recv_async() => {
                    let Ok(s) = s else { break };
                    s2.lock().unwrap().0.push(format!("{:?} {}", s.kind(), s.key_expr()));
                }
                s = poses.recv_async() => {
                    let Ok(s) = s else { break };
                    let mut g = s2.lock().unwrap();
                    if g.1.len() < 3 {
                        g.1.push(s.encoding().to_string());
                    }
                }
            }
        }
    });
    ready_rx.recv_timeout(Duration::from_secs(20)).unwrap();
    let t0 = Instant::now();
    for (t, p, b) in &ev {
        sleep_until(t0, *t);
        ports[*p].write_all(b).unwrap();
    }
    std::thread::sleep(Duration::from_millis(500));
    stop(child);
    std::thread::sleep(Duration::from_millis(1500));
    let g = seen.lock().unwrap();
    println!("liveliness: {:?}; pose encodings: {:?}", g.0, g.1);
    // THEN the token appears when the node runs and vanishes when it stops,
    assert_eq!(
        g.0.first().map(String::as_str),
        Some("Put navfuse/e2e/alive")
    );
    assert_eq!(
        g.0.last().map(String::as_str),
        Some("Delete navfuse/e2e/alive")
    );
    // AND every pose says what it is.
    assert!(!g.1.is_empty());
    assert!(
        g.1.iter()
            .all(|e| e == "application/octet-stream;navfuse.Pose.v2.2"),
        "{:?}",
        g.1
    );
}
