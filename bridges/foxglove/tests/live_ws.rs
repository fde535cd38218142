//! The live Foxglove WebSocket: a Zenoh peer publishes a node's poses (100 Hz), health (10 Hz) and
//! headings as a node does; `navfuse-export --node … --ws 127.0.0.1:0 --mcap F` serves them and
//! records them. An independent client (Python, written from the protocol's specification, with the
//! `websockets` package, subprotocol `foxglove.websocket.v1`) subscribes to every channel. Every message it receives is one that was
//! published (fields equal, stamped with the pose's own `t_host_unix_ns`), none is lost, the pose
//! channels carry Foxglove's schema names, and each payload equals the MCAP file's message for the
//! same channel and time. The age of each pose on arrival at the client is printed, and again at a
//! second, Rust client (tungstenite) that subscribes to one channel: that one's figure is the
//! latency the bridge adds without Python's own (subprotocol `foxglove.sdk.v1`, the Foxglove app's).
//! A client that offers neither subprotocol is refused.

mod common;
#[path = "common/live.rs"]
mod live;

use live::{NodeStandIn, Published, zenoh_peer};
use navfuse_proto::frames::enu_flu;
use navfuse_proto::{Health, Pose, Versioned, keys};
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

/// The next line from `rx` that contains `what`, within `secs`.
fn wait_line(rx: &mpsc::Receiver<String>, what: &str, secs: u64, seen: &mut Vec<String>) -> String {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(l) => {
                seen.push(l.clone());
                if l.contains(what) {
                    return l;
                }
            }
            Err(_) => panic!("no line with {what:?} within {secs} s; saw {seen:?}"),
        }
    }
}

/// A second client (tungstenite, the same protocol): subscribes to `topic` only, says so on `ready`,
/// and returns (Message Data timestamp, arrival time) of the next `count` messages, both in ns.
fn rust_client(url: &str, topic: &str, count: usize, ready: mpsc::Sender<()>) -> Vec<(u64, u64)> {
    use tungstenite::client::IntoClientRequest;
    let mut req = url.into_client_request().unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, _) = tungstenite::connect(req).expect("the WebSocket accepts a second client");
    let channel = loop {
        let m = ws.read().unwrap();
        let Ok(text) = m.to_text() else { continue };
        let v: Value = serde_json::from_str(text).unwrap();
        if v["op"] != "advertise" {
            continue;
        }
        if let Some(c) = v["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["topic"] == topic)
        {
            break c["id"].as_u64().unwrap();
        }
    };
    let sub =
        serde_json::json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel}]});
    ws.send(tungstenite::Message::text(sub.to_string()))
        .unwrap();
    ready.send(()).unwrap();
    let mut got = Vec::with_capacity(count);
    while got.len() < count {
        let tungstenite::Message::Binary(b) = ws.read().unwrap() else {
            continue;
        };
        let rx_ns = live::unix_ns();
        // Message Data: opcode 1, subscription id (u32 LE), log time (u64 LE), payload.
        if b.first() == Some(&1) && b.len() >= 13 {
            got.push((u64::from_le_bytes(b[5..13].try_into().unwrap()), rx_ns));
        }
    }
    got
}

/// The `f` quantile of `sorted` (nearest rank).
fn quantile<T: Copy>(sorted: &[T], f: f64) -> T {
    sorted[((sorted.len() - 1) as f64 * f).round() as usize]
}

fn lines_of(r: impl std::io::Read + Send + 'static) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(r).lines().map_while(Result::ok) {
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    rx
}

#[test]
fn a_live_node_is_served_over_foxglove_s_websocket_to_an_independent_client() {
    if !common::have_python("websockets.sync.client", "websockets") {
        return;
    }
    const N: u64 = 500;
    let (rt, session, zport) = zenoh_peer();
    let node = NodeStandIn::declare(&rt, &session, "ws");
    // A Zenoh subscriber beside the bridge, connected as it is: when each pose reaches the bridge's
    // side of Zenoh, so that what the bridge itself adds can be told apart from the Zenoh hop.
    let at_zenoh: Arc<Mutex<BTreeMap<u64, u64>>> = Arc::default();
    let _twin = rt.block_on(async {
        let s = zenoh::open(live::loopback_config("connect", zport))
            .await
            .unwrap();
        let seen = at_zenoh.clone();
        let sub = s
            .declare_subscriber(keys::pose("ws"))
            .callback(move |m| {
                let rx = live::unix_ns();
                if let Ok(p) = Pose::decode(&m.payload().to_bytes()) {
                    seen.lock().unwrap().insert(p.t_host_unix_ns, rx);
                }
            })
            .await
            .unwrap();
        (s, sub)
    });
    let dir = tempfile::tempdir().unwrap();
    let mcap_path = dir.path().join("live.mcap");
    let mut exporter = Command::new(env!("CARGO_BIN_EXE_navfuse-export"))
        .args(["--node", "ws", "--connect"])
        .arg(format!("tcp/127.0.0.1:{zport}"))
        .args(["--count", &N.to_string(), "--ws", "127.0.0.1:0", "--mcap"])
        .arg(&mcap_path)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let err_rx = lines_of(exporter.stderr.take().unwrap());
    let mut err = Vec::new();
    let ws_line = wait_line(&err_rx, "Foxglove WebSocket on ws://", 30, &mut err);
    let url = ws_line
        .split_whitespace()
        .find(|w| w.starts_with("ws://"))
        .unwrap()
        .to_string();
    wait_line(&err_rx, "navfuse/ws/{pose,health,heading}", 30, &mut err);
    match tungstenite::connect(url.as_str()) {
        Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 400),
        other => panic!("a client without the subprotocol is refused: {other:?}"),
    }
    // WHEN the independent client has subscribed to every channel
    let got = dir.path().join("ws.jsonl");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/read_ws_with_python.py");
    let mut client = Command::new("python3")
        .arg(script)
        .arg(&url)
        .arg(N.to_string())
        .arg(&got)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let out_rx = lines_of(client.stdout.take().unwrap());
    wait_line(&out_rx, "subscribed", 30, &mut Vec::new());
    let (ready_tx, ready_rx) = mpsc::channel();
    let rust = {
        let url = url.clone();
        std::thread::spawn(move || rust_client(&url, "/navfuse/pose/wire", N as usize, ready_tx))
    };
    ready_rx
        .recv_timeout(Duration::from_secs(30))
        .expect("the Rust client subscribed");
    std::thread::sleep(Duration::from_millis(300));
    // AND the node publishes until the exporter has relayed N poses
    let Published {
        status,
        poses,
        healths,
    } = node.publish_until_exit(&rt, &mut exporter);
    while let Ok(l) = err_rx.recv_timeout(Duration::from_secs(5)) {
        err.push(l);
    }
    assert!(status.success(), "{err:?}");
    let cs = client.wait().unwrap();
    assert!(cs.success(), "the client did not receive {N} poses");
    let rust = rust.join().expect("the Rust client received every pose");
    // THEN the channels are advertised with Foxglove's schemas
    let text = std::fs::read_to_string(&got).unwrap();
    let mut lines = text.lines();
    let head: Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    assert_eq!(head["serverInfo"]["name"], "navfuse-export");
    let mut schema_of = BTreeMap::new();
    for c in head["channels"].as_array().unwrap() {
        assert_eq!(c["encoding"], "json", "{c}");
        assert_eq!(c["schemaEncoding"], "jsonschema", "{c}");
        let s: Value = serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
        assert_eq!(s["type"], "object", "{c}");
        schema_of.insert(
            c["topic"].as_str().unwrap().to_string(),
            (c["schemaName"].as_str().unwrap().to_string(), s),
        );
    }
    for (topic, name, field) in [
        ("/navfuse/location", "foxglove.LocationFix", "latitude"),
        ("/navfuse/pose", "foxglove.PoseInFrame", "pose"),
        ("/tf", "foxglove.FrameTransform", "child_frame_id"),
    ] {
        let (n, s) = &schema_of[topic];
        assert_eq!(n, name);
        assert!(s["properties"].get(field).is_some(), "{topic}: {s}");
    }
    // AND every message is one that was published, equal to the MCAP file's
    let bytes = std::fs::read(&mcap_path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let mut in_file: BTreeMap<(String, u64), Value> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let topic = summary.channels[&m.channel.id].topic.clone();
        in_file.insert(
            (topic, m.log_time),
            serde_json::from_slice(&m.data).unwrap(),
        );
    }
    let mut n: BTreeMap<String, u64> = BTreeMap::new();
    let mut ages_us = Vec::new();
    let mut worst_q = 0.0f64;
    for l in lines {
        let m: Value = serde_json::from_str(l).unwrap();
        let topic = m["topic"].as_str().unwrap().to_string();
        let t = m["timestamp"].as_u64().unwrap();
        let v = &m["data"];
        assert_eq!(
            in_file.get(&(topic.clone(), t)),
            Some(v),
            "{topic} at {t}: the WebSocket's payload is the file's"
        );
        *n.entry(topic.clone()).or_default() += 1;
        match topic.as_str() {
            "/navfuse/pose/wire" => {
                let back: Pose = serde_json::from_value(v.clone()).unwrap();
                assert_eq!(&back, &poses[&t], "the pose field for field");
                ages_us.push((m["recv_ns"].as_u64().unwrap().saturating_sub(t)) / 1000);
            }
            "/navfuse/location" => {
                let p = &poses[&t];
                assert_eq!(v["latitude"].as_f64().unwrap(), p.lat_deg);
                assert_eq!(v["longitude"].as_f64().unwrap(), p.lon_deg);
                assert_eq!(v["altitude"].as_f64().unwrap(), p.alt_m);
                let s = p.std_pos_ned_m.map(f64::from);
                let cov: Vec<f64> =
                    serde_json::from_value(v["position_covariance"].clone()).unwrap();
                assert_eq!(
                    [cov[0], cov[4], cov[8]],
                    [s[1] * s[1], s[0] * s[0], s[2] * s[2]]
                );
            }
            "/navfuse/pose" | "/tf" => {
                let q = enu_flu(&poses[&t].q_nb.map(f64::from));
                let o = if topic == "/tf" {
                    &v["rotation"]
                } else {
                    &v["pose"]["orientation"]
                };
                for (i, c) in ["w", "x", "y", "z"].iter().enumerate() {
                    worst_q = worst_q.max((o[c].as_f64().unwrap() - q[i]).abs());
                }
            }
            "/navfuse/health" => {
                let back: Health = serde_json::from_value(v.clone()).unwrap();
                assert_eq!(&back, &healths[&t], "health field for field");
            }
            "/navfuse/heading" => {
                let p = &poses[&t];
                assert_eq!(v["yaw_rad"].as_f64().unwrap() as f32, p.euler_rad[2]);
            }
            other => panic!("unexpected topic {other}"),
        }
    }
    ages_us.sort_unstable();
    let pct = |f: f64| quantile(&ages_us, f);
    println!(
        "{n:?}; orientation vs ENU←FLU of the pose: largest difference {worst_q:.1e}; \
         age on arrival (publish → Zenoh → bridge → WebSocket → Python client) p50 {} µs, p99 {} µs, max {} µs; exporter: {}",
        pct(0.5),
        pct(0.99),
        ages_us.last().unwrap(),
        err.last().map(String::as_str).unwrap_or("")
    );
    // The Rust client: every pose, each one published, in order.
    assert_eq!(rust.len(), N as usize);
    assert!(rust.iter().all(|(t, _)| poses.contains_key(t)));
    assert!(rust.windows(2).all(|w| w[0].0 < w[1].0));
    let mut rust_us: Vec<u64> = rust
        .iter()
        .map(|(t, rx)| rx.saturating_sub(*t) / 1000)
        .collect();
    rust_us.sort_unstable();
    let rpct = |f: f64| quantile(&rust_us, f);
    println!(
        "Rust client (publish → Zenoh → bridge → WebSocket → tungstenite): age p50 {} µs, p99 {} µs, max {} µs",
        rpct(0.5),
        rpct(0.99),
        rust_us.last().unwrap()
    );
    // What the bridge adds: the WebSocket client's receipt less the Zenoh subscriber's beside it.
    let at_zenoh = at_zenoh.lock().unwrap();
    let mut added_us: Vec<i64> = rust
        .iter()
        .filter_map(|(t, rx)| Some((*rx as i64 - *at_zenoh.get(t)? as i64) / 1000))
        .collect();
    added_us.sort_unstable();
    let apct = |f: f64| quantile(&added_us, f);
    println!(
        "added by the bridge (the Rust client's receipt − a Zenoh subscriber's beside the bridge, {} poses): p50 {} µs, p99 {} µs, max {} µs",
        added_us.len(),
        apct(0.5),
        apct(0.99),
        added_us.last().unwrap()
    );
    assert!(
        added_us.len() as u64 >= N - 5,
        "the Zenoh subscriber saw the poses"
    );
    // None lost: every pose the exporter relayed reached the client on every pose channel.
    for t in [
        "/navfuse/location",
        "/navfuse/pose",
        "/tf",
        "/navfuse/pose/wire",
    ] {
        assert_eq!(n.get(t), Some(&N), "{t}: {n:?}");
    }
    assert!(
        n.get("/navfuse/heading").is_some_and(|h| *h >= N - 2),
        "{n:?}"
    );
    assert!(
        n.get("/navfuse/health")
            .is_some_and(|h| (N / 10 - 2..=N / 10 + 1).contains(h)),
        "{n:?}"
    );
    assert!(worst_q < 1e-15, "orientation off by {worst_q}");
    // Relayed as it comes, not batched: the middle pose arrives within a few ms (measured 0.77–0.94
    // at the Python client), and no frame waits for the previous one's ACK (Nagle's algorithm on the
    // server's socket held them up to 40 ms: Rust client p99 34 ms; measured 0.80–1.14 ms without,
    // 5.7 ms while the machine compiled alongside, 8.1 ms with a Monte Carlo study and a build on
    // both cores: the limit tells the two apart under load).
    assert!(pct(0.5) < 4_000, "{ages_us:?}");
    assert!(rpct(0.99) < 15_000, "{rust_us:?}");
}
