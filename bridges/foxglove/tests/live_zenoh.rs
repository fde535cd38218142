//! The exporter fed live: a Zenoh peer publishes a node's poses (100 Hz), health (10 Hz here) and
//! headings on `navfuse/<node>/…` as a node does; `navfuse-export --node` records them until
//! `--count` poses. Read back with the mcap crate: Foxglove's pose channels and the JSON channels of
//! the wire pose, the health and the heading, each message the one published (fields equal, stamped
//! with its own `t_host_unix_ns`).

#[path = "common/live.rs"]
mod live;

use live::{NodeStandIn, Published, zenoh_peer};
use navfuse_proto::Health;
use std::collections::BTreeMap;
use std::process::{Command, Stdio};

#[test]
fn a_live_node_s_poses_health_and_heading_are_recorded_as_published() {
    let (rt, session, zport) = zenoh_peer();
    let node = NodeStandIn::declare(&rt, &session, "rec");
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
    let Published {
        status,
        poses,
        healths,
    } = node.publish_until_exit(&rt, &mut exporter);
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
