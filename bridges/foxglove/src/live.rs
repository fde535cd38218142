//! Records a node's topics as they are published (`--node NAME`): its poses (the pose channels of
//! `schemas.rs` and every field on `/navfuse/pose/wire`), its 1 Hz health on `/navfuse/health` and
//! its heading on `/navfuse/heading`, each message as JSON of the navfuse-proto type. A recording
//! (`navfuse run --config` of a replay config) replays into a node, so this also exports a recording
//! with the health the node computed for it.
//!
//! Times: `log_time` is the message's own stamp on the node host's CLOCK_REALTIME
//! (`t_host_unix_ns`: a pose's time of validity, a health report's time), `publish_time` the arrival
//! here. Runs until `--count` poses, Ctrl-C or SIGTERM, then finishes the file (summary and index),
//! so a recording stopped by a signal is complete.

use crate::schemas::{PoseChannels, any_object_schema, pose_messages};
use mcap::records::MessageHeader;
use navfuse_proto::frames::enu_flu;
use navfuse_proto::solution::PoseFilter;
use navfuse_proto::{Heading, Health, Versioned, keys};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::BufWriter;

pub struct LiveArgs {
    pub node: String,
    pub connect: Vec<String>,
    pub zenoh_config: Option<String>,
    pub count: u64,
    pub out: String,
}

fn zenoh_config(file: Option<&str>, connect: &[String]) -> Result<zenoh::Config, String> {
    if let Some(f) = file {
        return zenoh::Config::from_file(f).map_err(|e| format!("{f}: {e}"));
    }
    let mut c = zenoh::Config::default();
    if !connect.is_empty() {
        let list: Vec<String> = connect.iter().map(|e| format!("{e:?}")).collect();
        c.insert_json5("connect/endpoints", &format!("[{}]", list.join(",")))
            .map_err(|e| e.to_string())?;
        c.insert_json5("scouting/multicast/enabled", "false")
            .map_err(|e| e.to_string())?;
    }
    Ok(c)
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

fn stamp_ns(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// What was recorded: poses, health reports, headings, and samples skipped.
pub struct Counts {
    pub poses: u64,
    pub health: u64,
    pub heading: u64,
    pub skipped: u64,
}

pub fn run(a: &LiveArgs) -> Result<Counts, String> {
    let cfg = zenoh_config(a.zenoh_config.as_deref(), &a.connect)?;
    let out = &a.out;
    let file = std::fs::File::create(out).map_err(|e| format!("cannot create {out}: {e}"))?;
    let mut w = mcap::Writer::new(BufWriter::new(file)).map_err(|e| format!("{out}: {e}"))?;
    let e = |x: mcap::McapError| format!("{out}: {x}");
    let pc = PoseChannels::add(&mut w).map_err(e)?;
    let md = BTreeMap::new();
    let mut channel = |schema: &str, topic: &str| -> Result<u16, String> {
        let s = w
            .add_schema(schema, "jsonschema", &any_object_schema())
            .map_err(e)?;
        w.add_channel(s, topic, "json", &md).map_err(e)
    };
    let wire_ch = channel("navfuse.Pose", "/navfuse/pose/wire")?;
    let health_ch = channel("navfuse.Health", "/navfuse/health")?;
    let heading_ch = channel("navfuse.Heading", "/navfuse/heading")?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|x| format!("runtime: {x}"))?;
    let node = a.node.clone();
    let count = a.count;
    let mut c = Counts {
        poses: 0,
        health: 0,
        heading: 0,
        skipped: 0,
    };
    let result = rt.block_on(async {
        let z = |x: zenoh::Error| format!("zenoh: {x}");
        let session = zenoh::open(cfg).await.map_err(z)?;
        let poses = session.declare_subscriber(keys::pose(&node)).await.map_err(z)?;
        let health = session.declare_subscriber(keys::health(&node)).await.map_err(z)?;
        let heading = session.declare_subscriber(keys::heading(&node)).await.map_err(z)?;
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .map_err(|x| format!("signal: {x}"))?;
        eprintln!("navfuse-export: recording navfuse/{node}/{{pose,health,heading}} → {out}");
        let mut filter = PoseFilter::default();
        let mut origin = None;
        let mut seq = [0u32; 3];
        let mut put = |w: &mut mcap::Writer<_>, ch: u16, k: usize, log_ns: u64, m: &Value| {
            let data = serde_json::to_vec(m).map_err(|x| x.to_string())?;
            seq[k] = seq[k].wrapping_add(1);
            w.write_to_known_channel(
                &MessageHeader {
                    channel_id: ch,
                    sequence: seq[k],
                    log_time: log_ns,
                    publish_time: unix_ns(),
                },
                &data,
            )
            .map_err(|x| format!("{out}: {x}"))
        };
        loop {
            tokio::select! {
                s = poses.recv_async() => {
                    let Ok(s) = s else { break };
                    let (p, r) = match filter.accept(&s.payload().to_bytes()) {
                        Ok(x) => x,
                        Err(reason) => {
                            if let Some(msg) = reason {
                                eprintln!("navfuse-export: {}: {msg} (skipped)", s.key_expr());
                            }
                            continue;
                        }
                    };
                    let t = p.t_host_unix_ns;
                    let q = enu_flu(&p.q_nb.map(f64::from));
                    let msgs = pose_messages(&stamp_ns(t), [r.lat_deg, r.lon_deg, r.alt_m], q, r.std_ned_m, &mut origin);
                    for (ch, m) in [pc.location, pc.pose, pc.tf].into_iter().zip(&msgs) {
                        put(&mut w, ch, 0, t, m)?;
                    }
                    let wire = serde_json::to_value(p).map_err(|x| x.to_string())?;
                    put(&mut w, wire_ch, 0, t, &wire)?;
                    c.poses += 1;
                    if count > 0 && c.poses >= count {
                        break;
                    }
                }
                s = health.recv_async() => {
                    let Ok(s) = s else { break };
                    match Health::decode(&s.payload().to_bytes()) {
                        Ok(h) => {
                            let v = serde_json::to_value(&h).map_err(|x| x.to_string())?;
                            put(&mut w, health_ch, 1, h.t_host_unix_ns, &v)?;
                            c.health += 1;
                        }
                        Err(x) => {
                            c.skipped += 1;
                            eprintln!("navfuse-export: {}: {x} (skipped)", s.key_expr());
                        }
                    }
                }
                s = heading.recv_async() => {
                    let Ok(s) = s else { break };
                    match Heading::decode(&s.payload().to_bytes()) {
                        Ok(h) => {
                            let v = serde_json::to_value(h).map_err(|x| x.to_string())?;
                            put(&mut w, heading_ch, 2, h.t_host_unix_ns, &v)?;
                            c.heading += 1;
                        }
                        Err(_) => c.skipped += 1,
                    }
                }
                _ = tokio::signal::ctrl_c() => break,
                _ = term.recv() => break,
            }
        }
        c.skipped += filter.skipped;
        session.close().await.map_err(z)?;
        Ok::<(), String>(())
    });
    // Whatever stopped the loop, what was recorded is kept: finish the file.
    let fin = w.finish().map_err(e);
    result?;
    fin?;
    Ok(c)
}
