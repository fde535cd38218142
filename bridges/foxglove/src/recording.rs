//! A node's raw flight recording (`--recording DIR|FILE`: the `.nfrec` files of
//! `navfuse_proto::recording`) as MCAP, so the bytes every port delivered open in Foxglove beside
//! the solution:
//! - `/navfuse/raw/<port>` — one message per serial read (schema `navfuse.RawBytes`, JSON): the port's
//!   name, kind and protocol, the host arrival time `t_host_ns` (the recording's monotonic clock), and
//!   the bytes base64-encoded (`contentEncoding: base64`, as Foxglove's JSON schemas carry bytes);
//! - `/navfuse/raw/events` — a port lost or restored (schema `navfuse.PortEvent`);
//! - the recording's header (node, navfuse version, start, ports, the configurations it ran with) as
//!   the MCAP metadata record `navfuse.recording`.
//!
//! The node's 10 Hz ticks carry no data and are not exported. Log times: the header's host wall clock
//! at the records' time 0 plus `t_host_ns` (UTC nanoseconds; the records' own clock when the
//! recording predates that origin). A file cut off by a power cut exports everything before its torn
//! record, and a corrupt record ends its file's export with the reason; both are reported.

use base64::Engine as _;
use mcap::records::{MessageHeader, Metadata};
use navfuse_proto::recording::{Record, RecordingHeader, RecordingReader, recording_files};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::{BufReader, BufWriter, Seek, Write};
use std::path::Path;

/// What an export wrote.
#[derive(Debug, Default)]
pub struct RecordingCounts {
    pub files: usize,
    /// Data records per port (index = the header's port list).
    pub data: Vec<u64>,
    pub bytes: u64,
    pub events: u64,
    pub ticks: u64,
    /// Data records of a port the header does not list (skipped).
    pub unknown_port: u64,
    /// Files that ended in a torn record or at a corrupt one (what came before was exported).
    pub damaged: Vec<String>,
}

fn raw_schema() -> Vec<u8> {
    crate::schemas::schema(json!({
        "port": {"type": "string"}, "kind": {"type": "string"}, "protocol": {"type": "string"},
        "t_host_ns": {"type": "integer", "minimum": 0},
        "data": {"type": "string", "contentEncoding": "base64"}
    }))
}

fn event_schema() -> Vec<u8> {
    crate::schemas::schema(json!({
        "port": {"type": "string"}, "event": {"type": "string", "enum": ["lost", "restored"]},
        "t_host_ns": {"type": "integer", "minimum": 0}
    }))
}

fn header_metadata(h: &RecordingHeader) -> Metadata {
    let ports = h
        .ports
        .iter()
        .map(|p| json!({"name": p.name, "kind": p.kind, "protocol": p.protocol, "path": p.path}))
        .collect::<Vec<Value>>();
    let kv = [
        ("node", h.node.clone()),
        ("navfuse_version", h.navfuse_version.clone()),
        ("started_utc", h.started_utc.clone()),
        ("ports", Value::Array(ports).to_string()),
        ("config_toml", h.config_toml.clone()),
        ("navigation_toml", h.navigation_toml.clone()),
        (
            "host_realtime_origin_ns",
            h.host_realtime_origin_ns.to_string(),
        ),
    ];
    Metadata {
        name: "navfuse.recording".into(),
        metadata: kv.into_iter().map(|(k, v)| (k.to_string(), v)).collect(),
    }
}

/// Writes every file of the recording at `path` into `w`.
pub fn export<W: Write + Seek>(
    w: &mut mcap::Writer<W>,
    path: &Path,
) -> Result<RecordingCounts, String> {
    let files = recording_files(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let e = |x: mcap::McapError| x.to_string();
    let md = BTreeMap::new();
    let mut c = RecordingCounts::default();
    // Channels are made from the first file's header; a later file's ports must be the same.
    let mut chans: Option<(RecordingHeader, Vec<u16>, u16)> = None;
    let mut seq: Vec<u32> = Vec::new();
    for f in &files {
        let file =
            std::fs::File::open(f).map_err(|x| format!("cannot open {}: {x}", f.display()))?;
        let mut rd = RecordingReader::new(BufReader::new(file))
            .map_err(|x| format!("{}: {x}", f.display()))?;
        let (header, ports, events) = match &chans {
            Some((h, p, ev)) => {
                if rd.header.ports != h.ports {
                    return Err(format!(
                        "{}: its ports differ from the first file's (not one recording)",
                        f.display()
                    ));
                }
                (h.clone(), p.clone(), *ev)
            }
            None => {
                let h = rd.header.clone();
                w.write_metadata(&header_metadata(&h)).map_err(e)?;
                let rs = w
                    .add_schema("navfuse.RawBytes", "jsonschema", &raw_schema())
                    .map_err(e)?;
                let mut ports = Vec::new();
                for p in &h.ports {
                    let pm: BTreeMap<String, String> = [
                        ("kind".to_string(), p.kind.clone()),
                        ("protocol".to_string(), p.protocol.clone()),
                        ("path".to_string(), p.path.clone()),
                    ]
                    .into();
                    ports.push(
                        w.add_channel(rs, &format!("/navfuse/raw/{}", p.name), "json", &pm)
                            .map_err(e)?,
                    );
                }
                let es = w
                    .add_schema("navfuse.PortEvent", "jsonschema", &event_schema())
                    .map_err(e)?;
                let ev = w
                    .add_channel(es, "/navfuse/raw/events", "json", &md)
                    .map_err(e)?;
                c.data = vec![0; ports.len()];
                seq = vec![0; ports.len() + 1];
                chans = Some((h.clone(), ports.clone(), ev));
                (h, ports, ev)
            }
        };
        c.files += 1;
        let origin = header.host_realtime_origin_ns;
        let name = |port: u8| header.ports.get(port as usize).map(|p| p.name.as_str());
        loop {
            let r = match rd.next_record() {
                Ok(Some(r)) => r,
                Ok(None) => {
                    if rd.torn_tail {
                        c.damaged
                            .push(format!("{}: ends in a torn record", f.display()));
                    }
                    break;
                }
                Err(x) => {
                    c.damaged.push(format!("{}: {x}", f.display()));
                    break;
                }
            };
            let (ch, k, msg) = match &r {
                Record::Data {
                    port,
                    t_host_ns,
                    bytes,
                } => {
                    let Some(n) = name(*port) else {
                        c.unknown_port += 1;
                        continue;
                    };
                    let p = &header.ports[*port as usize];
                    c.data[*port as usize] += 1;
                    c.bytes += bytes.len() as u64;
                    let m = json!({"port": n, "kind": p.kind, "protocol": p.protocol,
                        "t_host_ns": t_host_ns,
                        "data": base64::engine::general_purpose::STANDARD.encode(bytes)});
                    (ports[*port as usize], *port as usize, m)
                }
                Record::PortLost { port, t_host_ns } | Record::PortRestored { port, t_host_ns } => {
                    let ev = if matches!(r, Record::PortLost { .. }) {
                        "lost"
                    } else {
                        "restored"
                    };
                    c.events += 1;
                    let m = json!({"port": name(*port).unwrap_or("?"), "event": ev,
                        "t_host_ns": t_host_ns});
                    (events, ports.len(), m)
                }
                Record::Tick { .. } => {
                    c.ticks += 1;
                    continue;
                }
            };
            let t = origin.saturating_add(r.t_host_ns());
            let data = serde_json::to_vec(&msg).map_err(|x| x.to_string())?;
            w.write_to_known_channel(
                &MessageHeader {
                    channel_id: ch,
                    sequence: seq[k],
                    log_time: t,
                    publish_time: t,
                },
                &data,
            )
            .map_err(e)?;
            seq[k] = seq[k].wrapping_add(1);
        }
    }
    Ok(c)
}

/// `navfuse-export --recording PATH --mcap OUT`.
pub fn run(path: &str, out: &str) -> Result<String, String> {
    // Refuse a path that holds no recording before anything is written.
    for f in recording_files(Path::new(path)).map_err(|e| format!("{path}: {e}"))? {
        let file =
            std::fs::File::open(&f).map_err(|x| format!("cannot open {}: {x}", f.display()))?;
        RecordingReader::new(BufReader::new(file)).map_err(|x| format!("{}: {x}", f.display()))?;
    }
    let file = std::fs::File::create(out).map_err(|e| format!("cannot create {out}: {e}"))?;
    let mut w = mcap::Writer::new(BufWriter::new(file)).map_err(|e| format!("{out}: {e}"))?;
    let c = export(&mut w, Path::new(path))?;
    w.finish().map_err(|e| format!("{out}: {e}"))?;
    if c.unknown_port > 0 {
        eprintln!(
            "navfuse-export: {} reads of a port the header does not list were skipped",
            c.unknown_port
        );
    }
    for d in &c.damaged {
        eprintln!("navfuse-export: {d} (exported what came before)");
    }
    Ok(format!(
        "{} file(s): {} reads ({} bytes) on {} port(s), {} port events, {} ticks not exported → {out}",
        c.files,
        c.data.iter().sum::<u64>(),
        c.bytes,
        c.data.len(),
        c.events,
        c.ticks
    ))
}
