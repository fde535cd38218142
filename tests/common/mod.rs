//! Helpers of the end-to-end tests: a simulated flight as byte streams, the node process on
//! pseudo-terminals, a Zenoh subscriber, and the replay of the node's recording.
#![allow(dead_code)] // each test file uses a part

use navfuse::fuse::Output;
use navfuse::io::pty::FakePort;
use navfuse_proto::{self as proto, Versioned};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// This process's `CLOCK_MONOTONIC` and `CLOCK_REALTIME` [ns].
pub fn host_clocks_ns() -> (u64, u64) {
    let m = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC).unwrap();
    let r = nix::time::clock_gettime(nix::time::ClockId::CLOCK_REALTIME).unwrap();
    (
        m.tv_sec() as u64 * 1_000_000_000 + m.tv_nsec() as u64,
        r.tv_sec() as u64 * 1_000_000_000 + r.tv_nsec() as u64,
    )
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The first `seconds` of the seed's S-turn flight as byte streams: (time s, port 0 imu / 1 gnss,
/// bytes), and the flight's navigation config.
pub fn flight(dir: &Path, seconds: f64) -> Vec<(f64, usize, Vec<u8>)> {
    let out = dir.join("flight");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_navfuse"))
        .args(["sim", "--scenario", "s-turns", "--seed", "3", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let sc = navfuse::sim::Scenario::builtin("s-turns").unwrap();
    let f = sc.fly(3).unwrap();
    let mut ev = Vec::new();
    for (k, inc) in f.imu.iter().enumerate().filter(|(_, i)| i.t_s <= seconds) {
        ev.push((
            inc.t_s,
            0,
            navfuse::sensors::synth::imu_frame(k as u32, inc),
        ));
    }
    for g in f.gnss.iter().filter(|g| g.t_s <= seconds) {
        // The receiver's output arrives ~60 ms after its time of validity.
        ev.push((
            g.t_s + 0.06,
            1,
            navfuse::sensors::synth::nav_pvt(g, 2381, 18, 14),
        ));
    }
    ev.sort_by(|a, b| a.0.total_cmp(&b.0));
    // The node reports `degraded` after 10 s without GNSS (the default is 30 s).
    let cfg_path = out.join("config.toml");
    let mut c = navfuse::config::Config::load(&cfg_path).unwrap();
    c.filter.degraded_after_s = 10.0;
    std::fs::write(&cfg_path, toml::to_string_pretty(&c).unwrap()).unwrap();
    ev
}

pub fn node_config(dir: &Path, port: u16) -> PathBuf {
    let p = dir.join("node.toml");
    std::fs::write(
        &p,
        format!(
            r#"
[node]
name = "e2e"
navigation = "flight/config.toml"
gnss_latency_s = 0.06
[[port]]
name = "imu"
path = "pty/imu"
kind = "imu"
protocol = "navfuse"
rate_hz = 100.0
[[port]]
name = "gnss"
path = "pty/gnss"
kind = "gnss"
protocol = "auto"
[zenoh]
scouting = false
listen = ["tcp/127.0.0.1:{port}"]
[record]
dir = "{}"
"#,
            dir.join("rec").display()
        ),
    )
    .unwrap();
    p
}

pub struct Received {
    pub poses: BTreeMap<u64, Vec<u8>>,
    pub health: Vec<proto::Health>,
}

/// Subscribes to the node's pose and health in a background runtime (the node may not listen yet:
/// retried).
pub fn subscribe(port: u16) -> (Arc<Mutex<Received>>, tokio::runtime::Runtime) {
    subscribe_with(async move {
        navfuse::io::zenoh_io::connect_peer(
            &format!("tcp/127.0.0.1:{port}"),
            Duration::from_millis(200),
        )
        .await
    })
}

/// Subscribes to the node's pose and health over the session `open` gives, in a background
/// runtime; returns once subscribed.
pub fn subscribe_with(
    open: impl std::future::Future<Output = zenoh::Session> + Send + 'static,
) -> (Arc<Mutex<Received>>, tokio::runtime::Runtime) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let got = Arc::new(Mutex::new(Received {
        poses: BTreeMap::new(),
        health: Vec::new(),
    }));
    let g = got.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    rt.spawn(async move {
        let session = open.await;
        let sub = session.declare_subscriber("navfuse/e2e/**").await.unwrap();
        ready_tx.send(()).unwrap();
        while let Ok(s) = sub.recv_async().await {
            let b = s.payload().to_bytes().to_vec();
            let k = s.key_expr().as_str().to_string();
            let mut r = g.lock().unwrap();
            if k.ends_with("/pose") {
                if let Ok(p) = proto::Pose::decode(&b) {
                    r.poses.insert(p.seq, b);
                }
            } else if k.ends_with("/health") {
                if let Ok(h) = proto::Health::decode(&b) {
                    r.health.push(h);
                }
            }
        }
    });
    ready_rx
        .recv_timeout(Duration::from_secs(20))
        .expect("subscriber up");
    (got, rt)
}

pub fn sleep_until(t0: Instant, s: f64) {
    let t = t0 + Duration::from_secs_f64(s.max(0.0));
    let now = Instant::now();
    if t > now {
        std::thread::sleep(t - now);
    }
}

/// Replays the node's recording through the pure fuser: its poses by sequence number.
pub fn replay(dir: &Path) -> BTreeMap<u64, Vec<u8>> {
    let rec = dir.join("rec");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&rec)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no recording in {}", rec.display());
    let mut out = BTreeMap::new();
    let mut fuser = None;
    let mut buf = Vec::new();
    for f in files {
        let mut rd = navfuse::fuse::record::RecordingReader::new(std::io::BufReader::new(
            std::fs::File::open(&f).unwrap(),
        ))
        .unwrap();
        let fz = fuser.get_or_insert_with(|| {
            let cfg = navfuse::node_config::LoadedNode::from_texts(
                &rd.header.config_toml,
                &rd.header.navigation_toml,
            )
            .unwrap();
            let mut fcfg = cfg.fuser_config().unwrap();
            fcfg.host_origin = navfuse::fuse::record::host_origin(&rd.header);
            navfuse::fuse::Fuser::new(fcfg)
        });
        while let Some(r) = rd.next_record().unwrap() {
            let m = navfuse::io::node::NodeMsg::from_record(r);
            fz.push(m.as_input(), &mut buf);
            for o in buf.drain(..) {
                if let Output::Pose(p) = o {
                    out.insert(p.seq, p.encode());
                }
            }
        }
        assert!(!rd.torn_tail, "the node flushed its recording at shutdown");
    }
    if let Some(p) = fuser.as_mut().and_then(|f| f.final_pose()) {
        out.insert(p.seq, p.encode());
    }
    out
}

pub fn stop(mut child: std::process::Child) {
    let ok = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            assert!(st.success(), "the node exits 0 on SIGTERM: {st:?}");
            return;
        }
        assert!(Instant::now() < deadline, "the node did not stop");
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub fn start(dir: &Path, port: u16) -> std::process::Child {
    spawn_node(dir, &node_config(dir, port), &[])
}

/// `navfuse run --config cfg` in `dir`, with extra environment variables.
pub fn spawn_node(dir: &Path, cfg: &Path, env: &[(&str, &str)]) -> std::process::Child {
    std::process::Command::new(env!("CARGO_BIN_EXE_navfuse"))
        .arg("run")
        .arg("--config")
        .arg(cfg)
        .current_dir(dir)
        .envs(env.iter().copied())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::inherit())
        .spawn()
        .unwrap()
}

/// The IMU and GNSS pseudo-terminals of `node_config` (`dir/pty/imu`, `dir/pty/gnss`).
pub fn fake_ports(dir: &Path) -> [FakePort; 2] {
    std::fs::create_dir_all(dir.join("pty")).unwrap();
    [
        FakePort::create(&dir.join("pty/imu")).unwrap(),
        FakePort::create(&dir.join("pty/gnss")).unwrap(),
    ]
}

pub fn compare(got: &BTreeMap<u64, Vec<u8>>, want: &BTreeMap<u64, Vec<u8>>) {
    assert!(!want.is_empty());
    let mut same = 0;
    for (seq, b) in got {
        let w = want
            .get(seq)
            .unwrap_or_else(|| panic!("pose {seq} not in the replay"));
        assert_eq!(b, w, "pose {seq} differs from the replay");
        same += 1;
    }
    println!(
        "{same} poses received, {} in the replay: all received equal bit for bit",
        want.len()
    );
    assert!(
        same as f64 >= 0.95 * want.len() as f64,
        "{same} of {}",
        want.len()
    );
}
