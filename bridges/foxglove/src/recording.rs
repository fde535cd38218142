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

/// The channels of a recording, made from its first file's header.
struct Channels {
    header: RecordingHeader,
    /// One per port (index = the header's port list).
    raw: Vec<u16>,
    events: u16,
    /// Next sequence number per raw channel, then the events channel's.
    seq: Vec<u32>,
}

impl Channels {
    fn add<W: Write + Seek>(
        w: &mut mcap::Writer<W>,
        header: RecordingHeader,
    ) -> Result<Self, mcap::McapError> {
        w.write_metadata(&header_metadata(&header))?;
        let rs = w.add_schema("navfuse.RawBytes", "jsonschema", &raw_schema())?;
        let raw = header
            .ports
            .iter()
            .map(|p| {
                let pm: BTreeMap<String, String> = [
                    ("kind".to_string(), p.kind.clone()),
                    ("protocol".to_string(), p.protocol.clone()),
                    ("path".to_string(), p.path.clone()),
                ]
                .into();
                w.add_channel(rs, &format!("/navfuse/raw/{}", p.name), "json", &pm)
            })
            .collect::<Result<Vec<u16>, _>>()?;
        let es = w.add_schema("navfuse.PortEvent", "jsonschema", &event_schema())?;
        let events = w.add_channel(es, "/navfuse/raw/events", "json", &BTreeMap::new())?;
        let seq = vec![0; raw.len() + 1];
        Ok(Channels {
            header,
            raw,
            events,
            seq,
        })
    }
}

/// Writes every file of the recording at `path` into `w`.
pub fn export<W: Write + Seek>(
    w: &mut mcap::Writer<W>,
    path: &Path,
) -> Result<RecordingCounts, String> {
    let files = recording_files(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let e = |x: mcap::McapError| x.to_string();
    let mut c = RecordingCounts::default();
    let mut chans: Option<Channels> = None;
    for f in &files {
        let file =
            std::fs::File::open(f).map_err(|x| format!("cannot open {}: {x}", f.display()))?;
        let mut rd = RecordingReader::new(BufReader::new(file))
            .map_err(|x| format!("{}: {x}", f.display()))?;
        let ch = match &mut chans {
            Some(ch) if rd.header.ports != ch.header.ports => {
                return Err(format!(
                    "{}: its ports differ from the first file's (not one recording)",
                    f.display()
                ));
            }
            Some(ch) => ch,
            None => {
                let ch = Channels::add(w, rd.header.clone()).map_err(e)?;
                c.data = vec![0; ch.raw.len()];
                chans.insert(ch)
            }
        };
        c.files += 1;
        let origin = ch.header.host_realtime_origin_ns;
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
            let (channel_id, k, msg) = match &r {
                Record::Data {
                    port,
                    t_host_ns,
                    bytes,
                } => {
                    let k = *port as usize;
                    let Some(p) = ch.header.ports.get(k) else {
                        c.unknown_port += 1;
                        continue;
                    };
                    c.data[k] += 1;
                    c.bytes += bytes.len() as u64;
                    let m = json!({"port": p.name, "kind": p.kind, "protocol": p.protocol,
                        "t_host_ns": t_host_ns,
                        "data": base64::engine::general_purpose::STANDARD.encode(bytes)});
                    (ch.raw[k], k, m)
                }
                Record::PortLost { port, t_host_ns } | Record::PortRestored { port, t_host_ns } => {
                    let ev = if matches!(r, Record::PortLost { .. }) {
                        "lost"
                    } else {
                        "restored"
                    };
                    c.events += 1;
                    let name = ch.header.ports.get(*port as usize).map(|p| p.name.as_str());
                    let m = json!({"port": name.unwrap_or("?"), "event": ev,
                        "t_host_ns": t_host_ns});
                    (ch.events, ch.raw.len(), m)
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
                    channel_id,
                    sequence: ch.seq[k],
                    log_time: t,
                    publish_time: t,
                },
                &data,
            )
            .map_err(e)?;
            ch.seq[k] = ch.seq[k].wrapping_add(1);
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
