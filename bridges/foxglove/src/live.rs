//! A node's topics as they are published (`--node NAME`), recorded into an MCAP file (`--mcap`),
//! served live to Foxglove over its WebSocket protocol (`--ws HOST:PORT`, the server of `ws.rs`), or
//! both: its poses (the pose channels of `schemas.rs` and every
//! field on `/navfuse/pose/wire`), its 1 Hz health on `/navfuse/health` and its heading on
//! `/navfuse/heading`, each message as JSON of the navfuse-proto type, serialized once for both
//! sinks. A recording (`navfuse run --config` of a replay config) replays into a node, so this also
//! exports or shows a recording with the health the node computed for it.
//!
//! The WebSocket sends a channel's messages only to the clients subscribed to it; a slow client's
//! queue drops its oldest messages, so a viewer never holds the bridge back. On exit each client is
//! sent what is queued for it before its connection closes.
//!
//! Times: `log_time` is the message's own stamp on the node host's CLOCK_REALTIME
//! (`t_host_unix_ns`: a pose's time of validity, a health report's time), `publish_time` the arrival
//! here. Runs until `--count` poses, Ctrl-C or SIGTERM, then finishes the file (summary and index),
//! so a recording stopped by a signal is complete.

use crate::schemas::{any_object_schema, pose_channel_specs, pose_messages};
use crate::ws;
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
    /// The MCAP file to write, if any.
    pub out: Option<String>,
    /// `HOST:PORT` of the Foxglove WebSocket server, if any (port 0: any free port).
    pub ws: Option<String>,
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

/// One channel in the MCAP file, if one is written.
struct Channel {
    mcap: Option<u16>,
    seq: u32,
}

/// Where the messages go: the MCAP file, the WebSocket server, or both. Channel `i` (0-based) of
/// `channels` is the server's channel `i + 1`.
struct Sinks {
    mcap: Option<(mcap::Writer<BufWriter<std::fs::File>>, String)>,
    ws: Option<ws::Server>,
    channels: Vec<Channel>,
}

impl Sinks {
    /// A JSON channel on `topic` with the schema `name` in the MCAP file; `put`'s index for it is
    /// the number of channels added before it.
    fn add(&mut self, name: &str, schema: &[u8], topic: &str) -> Result<(), String> {
        let mcap = match &mut self.mcap {
            Some((w, out)) => {
                let e = |x: mcap::McapError| format!("{out}: {x}");
                let s = w.add_schema(name, "jsonschema", schema).map_err(e)?;
                Some(
                    w.add_channel(s, topic, "json", &BTreeMap::new())
                        .map_err(e)?,
                )
            }
            None => None,
        };
        self.channels.push(Channel { mcap, seq: 0 });
        Ok(())
    }

    /// `m` on channel `ch`, stamped `log_ns` (ns since the Unix epoch).
    fn put(&mut self, ch: usize, log_ns: u64, m: &Value) -> Result<(), String> {
        let data = serde_json::to_vec(m).map_err(|x| x.to_string())?;
        let c = &mut self.channels[ch];
        c.seq = c.seq.wrapping_add(1);
        if let (Some((w, out)), Some(id)) = (&mut self.mcap, c.mcap) {
            let header = MessageHeader {
                channel_id: id,
                sequence: c.seq,
                log_time: log_ns,
                publish_time: unix_ns(),
            };
            w.write_to_known_channel(&header, &data)
                .map_err(|x| format!("{out}: {x}"))?;
        }
        if let Some(ws) = &self.ws {
            ws.send(ch as u32 + 1, log_ns, &data);
        }
        Ok(())
    }

    /// Finishes the MCAP file (summary and index).
    fn finish(&mut self) -> Result<(), String> {
        match &mut self.mcap {
            Some((w, out)) => w.finish().map(|_| ()).map_err(|x| format!("{out}: {x}")),
            None => Ok(()),
        }
    }
}

/// `HOST:PORT` → (host, port).
fn host_port(a: &str) -> Result<(String, u16), String> {
    a.rsplit_once(':')
        .and_then(|(h, p)| Some((h.trim_matches(['[', ']']).to_string(), p.parse().ok()?)))
        .filter(|(h, _)| !h.is_empty())
        .ok_or_else(|| format!("--ws {a}: expected HOST:PORT (e.g. 127.0.0.1:8765)"))
}

pub fn run(a: &LiveArgs) -> Result<Counts, String> {
    if a.out.is_none() && a.ws.is_none() {
        return Err("give --mcap OUT.mcap, --ws HOST:PORT or both".into());
    }
    let cfg = zenoh_config(a.zenoh_config.as_deref(), &a.connect)?;
    let ws_at = a.ws.as_deref().map(host_port).transpose()?;
    let mcap = match &a.out {
        Some(out) => {
            let file =
                std::fs::File::create(out).map_err(|e| format!("cannot create {out}: {e}"))?;
            let w = mcap::Writer::new(BufWriter::new(file)).map_err(|e| format!("{out}: {e}"))?;
            Some((w, out.clone()))
        }
        None => None,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|x| format!("runtime: {x}"))?;
    let mut sinks = Sinks {
        mcap,
        ws: None,
        channels: Vec::new(),
    };
    let node = a.node.clone();
    let count = a.count;
    let mut c = Counts {
        poses: 0,
        health: 0,
        heading: 0,
        skipped: 0,
    };
    let result = rt.block_on(async {
        // Every channel, in this order: the pose's three, its every field, health, heading.
        let mut specs: Vec<(&str, Vec<u8>, &str)> = pose_channel_specs().into();
        specs.extend([
            ("navfuse.Pose", any_object_schema(), "/navfuse/pose/wire"),
            ("navfuse.Health", any_object_schema(), "/navfuse/health"),
            ("navfuse.Heading", any_object_schema(), "/navfuse/heading"),
        ]);
        if let Some((host, port)) = &ws_at {
            let channels: Vec<ws::ChannelSpec> = specs
                .iter()
                .map(|(name, schema, topic)| ws::ChannelSpec {
                    topic: topic.to_string(),
                    schema_name: name.to_string(),
                    schema: String::from_utf8_lossy(schema).into_owned(),
                })
                .collect();
            let s = ws::Server::start(host, *port, "navfuse-export", &channels)
                .await
                .map_err(|x| format!("--ws {host}:{port}: {x}"))?;
            eprintln!(
                "navfuse-export: Foxglove WebSocket on ws://{} (open it in Foxglove: Open connection)",
                s.addr
            );
            if s.addr.ip().is_unspecified() {
                eprintln!(
                    "navfuse-export: warning: the WebSocket has no TLS or authentication and listens on every interface: anyone who can reach port {} sees the poses",
                    s.addr.port()
                );
            }
            sinks.ws = Some(s);
        }
        for (name, schema, topic) in &specs {
            sinks.add(name, schema, topic)?;
        }
        // The channels' indices: their places in `specs`.
        let (pose_ch, wire_ch, health_ch, heading_ch) = ([0, 1, 2], 3, 4, 5);
        let z = |x: zenoh::Error| format!("zenoh: {x}");
        let session = zenoh::open(cfg).await.map_err(z)?;
        let poses = session.declare_subscriber(keys::pose(&node)).await.map_err(z)?;
        let health = session.declare_subscriber(keys::health(&node)).await.map_err(z)?;
        let heading = session.declare_subscriber(keys::heading(&node)).await.map_err(z)?;
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .map_err(|x| format!("signal: {x}"))?;
        let to = [a.out.clone(), a.ws.as_ref().map(|w| format!("ws {w}"))]
            .into_iter()
            .flatten()
            .collect::<Vec<_>>()
            .join(" and ");
        eprintln!("navfuse-export: navfuse/{node}/{{pose,health,heading}} → {to}");
        let mut filter = PoseFilter::default();
        let mut origin = None;
        let looped = loop {
            tokio::select! {
                s = poses.recv_async() => {
                    let Ok(s) = s else { break Ok(()) };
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
                    let wire = serde_json::to_value(p).map_err(|x| x.to_string())?;
                    let put = pose_ch.iter().zip(&msgs).chain([(&wire_ch, &wire)])
                        .try_for_each(|(ch, m)| sinks.put(*ch, t, m));
                    if let Err(x) = put {
                        break Err(x);
                    }
                    c.poses += 1;
                    if count > 0 && c.poses >= count {
                        break Ok(());
                    }
                }
                s = health.recv_async() => {
                    let Ok(s) = s else { break Ok(()) };
                    match Health::decode(&s.payload().to_bytes()) {
                        Ok(h) => {
                            let v = serde_json::to_value(&h).map_err(|x| x.to_string())?;
                            if let Err(x) = sinks.put(health_ch, h.t_host_unix_ns, &v) {
                                break Err(x);
                            }
                            c.health += 1;
                        }
                        Err(x) => {
                            c.skipped += 1;
                            eprintln!("navfuse-export: {}: {x} (skipped)", s.key_expr());
                        }
                    }
                }
                s = heading.recv_async() => {
                    let Ok(s) = s else { break Ok(()) };
                    match Heading::decode(&s.payload().to_bytes()) {
                        Ok(h) => {
                            let v = serde_json::to_value(h).map_err(|x| x.to_string())?;
                            if let Err(x) = sinks.put(heading_ch, h.t_host_unix_ns, &v) {
                                break Err(x);
                            }
                            c.heading += 1;
                        }
                        Err(_) => c.skipped += 1,
                    }
                }
                _ = tokio::signal::ctrl_c() => break Ok(()),
                _ = term.recv() => break Ok(()),
            }
        };
        c.skipped += filter.skipped;
        if let Some(s) = sinks.ws.take() {
            s.stop().await;
        }
        session.close().await.map_err(z)?;
        looped
    });
    // Whatever stopped the loop, what was recorded is kept: finish the file.
    let fin = sinks.finish();
    result?;
    fin?;
    Ok(c)
}
