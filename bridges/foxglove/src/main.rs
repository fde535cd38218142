//! navfuse → Foxglove: a solution CSV (the layout of ../shared/FORMATS.md), a live node's topics
//! (`--node`, see `live.rs`), or a node's raw recording (`--recording`, see `recording.rs`), as an
//! MCAP file with
//! Foxglove's well-known schemas (JSON encoding), so that Foxglove opens a flight with no custom code.
//!
//! Channels:
//! - `/navfuse/location` — `foxglove.LocationFix`: latitude, longitude [deg], altitude [m, ellipsoidal],
//!   the position covariance in east, north, up [m²] (diagonal, `position_covariance_type` 2).
//! - `/navfuse/pose` — `foxglove.PoseInFrame` in frame `map`: position east, north, up [m] from the
//!   first row, orientation of the body as REP-103 `base_link` (x forward, y left, z up) in ENU.
//! - `/tf` — `foxglove.FrameTransform` `map` → `base_link`, the same transform.
//! - `/navfuse/solution` — every column of the row (mode, σ, biases) as JSON (schema `navfuse.Solution`).
//!
//! With the flight's raw sensor logs (`--imu FILE`, `--gnss FILE`: the CSVs of FORMATS.md):
//! - `/navfuse/imu` — every IMU row as JSON (schema `navfuse.ImuSample`: rates or increments, as the
//!   file has them, in the IMU's axes);
//! - `/navfuse/gnss` — every GNSS row as JSON (schema `navfuse.GnssFix`), and `/navfuse/gnss/fix`
//!   the rows with a position as `foxglove.LocationFix` (covariance from their σ when given, else
//!   `position_covariance_type` 0), so the receiver's track shows beside the solution's.
//!
//! Frames: navfuse's attitude is body FRD → NED; q_ENU←FLU = q_ENU←NED · q_NED←FRD · q_FRD←FLU, with
//! q_ENU←NED = (w 0, x √½, y √½, z 0) and q_FRD←FLU = 180° about x = (0, 1, 0, 0). Times: the message's
//! `log_time` and the `timestamp` are the row's `t_s` (the solution's time base: GPS seconds of week
//! for GNSS-timed logs).

mod live;
mod recording;
mod schemas;
mod ws;

use mcap::records::MessageHeader;
use navfuse_proto::frames::{enu_flu, quat_from_euler};
use schemas::{PoseChannels, pose_messages, schema};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, BufWriter};

const USAGE: &str = "usage: navfuse-export --solution FILE --mcap OUT.mcap [--imu IMU.csv] [--gnss GNSS.csv]\n       \
navfuse-export --node NAME [--connect ENDPOINT]… [--zenoh-config FILE] [--count N] [--mcap OUT.mcap] [--ws HOST:PORT]\n       \
navfuse-export --recording DIR|FILE --mcap OUT.mcap";

/// A CSV row as a JSON object: numbers where a field parses as a finite number, text otherwise
/// (`mode`), null where empty.
fn row_json(cols: &[String], f: &[&str]) -> Value {
    Value::Object(
        cols.iter()
            .zip(f)
            .map(|(c, x)| {
                let val = match x.parse::<f64>() {
                    Ok(n) if c != "mode" && n.is_finite() => json!(n),
                    _ if x.is_empty() => Value::Null,
                    _ => json!(x),
                };
                (c.clone(), val)
            })
            .collect(),
    )
}

/// A Foxglove time of `t` seconds (≥ 0).
fn stamp(t: f64) -> Value {
    let sec = t.floor();
    json!({"sec": sec as u64, "nsec": ((t - sec) * 1e9).round().min(999_999_999.0) as u64})
}

/// Writes every row of a raw sensor CSV on `channel` (and, for GNSS rows with a position, a
/// LocationFix on `fix`): (rows written, rows skipped).
fn raw_stream<W: std::io::Write + std::io::Seek>(
    w: &mut mcap::Writer<W>,
    path: &str,
    channel: u16,
    fix: Option<u16>,
) -> Result<(u64, u64), String> {
    let f = std::fs::File::open(path).map_err(|e| format!("cannot open {path}: {e}"))?;
    let mut lines = BufReader::new(f).lines();
    let header = loop {
        let l = lines
            .next()
            .ok_or_else(|| format!("{path}: empty"))?
            .map_err(|e| format!("{path}: {e}"))?;
        if !l.trim().is_empty() && !l.starts_with('#') {
            break l;
        }
    };
    let cols: Vec<String> = header
        .trim()
        .split(',')
        .map(|c| c.trim().to_string())
        .collect();
    let t_col = cols
        .iter()
        .position(|c| c == "t_s")
        .ok_or_else(|| format!("{path}: no column t_s (is it a FORMATS.md CSV?)"))?;
    let at = |n: &str| cols.iter().position(|c| c == n);
    let pos = [at("lat_deg"), at("lon_deg"), at("alt_m")];
    let std = [at("std_n_m"), at("std_e_m"), at("std_d_m")];
    let (mut rows, mut bad, mut seq) = (0u64, 0u64, 0u32);
    for line in lines {
        let Ok(line) = line else {
            bad += 1;
            continue;
        };
        if line.trim().is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line.trim().split(',').map(str::trim).collect();
        let Some(t) = f
            .get(t_col)
            .and_then(|x| x.parse::<f64>().ok())
            .filter(|t| t.is_finite() && *t >= 0.0)
        else {
            bad += 1;
            continue;
        };
        let t_ns = (t * 1e9).round() as u64;
        let mut put = |ch: u16, m: &Value| -> Result<(), String> {
            let data = serde_json::to_vec(m).map_err(|x| x.to_string())?;
            w.write_to_known_channel(
                &MessageHeader {
                    channel_id: ch,
                    sequence: seq,
                    log_time: t_ns,
                    publish_time: t_ns,
                },
                &data,
            )
            .map_err(|x| format!("{path}: {x}"))
        };
        put(channel, &row_json(&cols, &f))?;
        let num = |i: Option<usize>| {
            i.and_then(|i| f.get(i))
                .and_then(|x| x.parse::<f64>().ok())
                .filter(|x| x.is_finite())
        };
        if let (Some(ch), [Some(lat), Some(lon), Some(alt)]) = (fix, pos.map(num)) {
            let (cov, kind) = match std.map(num) {
                [Some(n), Some(e), Some(d)] => {
                    (vec![e * e, 0.0, 0.0, 0.0, n * n, 0.0, 0.0, 0.0, d * d], 2)
                }
                _ => (vec![0.0; 9], 0),
            };
            put(
                ch,
                &json!({"timestamp": stamp(t), "frame_id": "gnss", "latitude": lat, "longitude": lon,
                        "altitude": alt, "position_covariance": cov, "position_covariance_type": kind}),
            )?;
        }
        seq = seq.wrapping_add(1);
        rows += 1;
    }
    Ok((rows, bad))
}

/// Schema of a raw CSV's rows: any columns (the file's header names them).
fn raw_schema() -> Vec<u8> {
    let mut s =
        json!({"type": "object", "additionalProperties": {"type": ["number", "string", "null"]}});
    s["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    serde_json::to_vec(&s).unwrap_or_default()
}

fn run(
    solution: &str,
    out: &str,
    imu: Option<&str>,
    gnss: Option<&str>,
) -> Result<(u64, u64), String> {
    let f = std::fs::File::open(solution).map_err(|e| format!("cannot open {solution}: {e}"))?;
    let mut lines = BufReader::new(f).lines();
    let header = lines
        .next()
        .ok_or_else(|| format!("{solution}: empty"))?
        .map_err(|e| format!("{solution}: {e}"))?;
    let cols: Vec<String> = header.trim().split(',').map(String::from).collect();
    let col = |n: &str| {
        cols.iter()
            .position(|c| c == n)
            .ok_or_else(|| format!("{solution}: no column {n} (is it a navfuse solution CSV?)"))
    };
    let need = [
        "t_s",
        "lat_deg",
        "lon_deg",
        "alt_m",
        "roll_deg",
        "pitch_deg",
        "yaw_deg",
        "std_n_m",
        "std_e_m",
        "std_d_m",
    ];
    let idx: Vec<usize> = need.iter().map(|n| col(n)).collect::<Result<_, _>>()?;
    let file = std::fs::File::create(out).map_err(|e| format!("cannot create {out}: {e}"))?;
    let mut w = mcap::Writer::new(BufWriter::new(file)).map_err(|e| format!("{out}: {e}"))?;
    let e = |x: mcap::McapError| format!("{out}: {x}");
    let pc = PoseChannels::add(&mut w).map_err(e)?;
    let props: serde_json::Map<String, Value> = cols
        .iter()
        .map(|c| {
            let t = if c == "mode" { "string" } else { "number" };
            (c.clone(), json!({"type": t}))
        })
        .collect();
    let sol_s = w
        .add_schema(
            "navfuse.Solution",
            "jsonschema",
            &schema(Value::Object(props)),
        )
        .map_err(e)?;
    let md = BTreeMap::new();
    let ch = [
        pc.location,
        pc.pose,
        pc.tf,
        w.add_channel(sol_s, "/navfuse/solution", "json", &md)
            .map_err(e)?,
    ];
    let (mut rows, mut bad, mut seq) = (0u64, 0u64, 0u32);
    let mut origin: Option<[f64; 3]> = None;
    let mut last_t = f64::NEG_INFINITY;
    for line in lines {
        let Ok(line) = line else {
            bad += 1;
            continue;
        };
        let f: Vec<&str> = line.trim().split(',').collect();
        let v: Option<Vec<f64>> = idx.iter().map(|&i| f.get(i)?.parse::<f64>().ok()).collect();
        let Some(v) = v.filter(|v| v.iter().all(|x| x.is_finite()) && v[0] > last_t && v[0] >= 0.0)
        else {
            bad += 1;
            continue;
        };
        last_t = v[0];
        let (t, lat, lon, alt) = (v[0], v[1], v[2], v[3]);
        let deg = std::f64::consts::PI / 180.0;
        let q = enu_flu(&quat_from_euler(v[4] * deg, v[5] * deg, v[6] * deg));
        let [loc, pose, tf] = pose_messages(
            &stamp(t),
            [lat, lon, alt],
            q,
            [v[7], v[8], v[9]],
            &mut origin,
        );
        let msgs = [loc, pose, tf, row_json(&cols, &f)];
        let t_ns = (t * 1e9).round() as u64;
        for (c, m) in ch.iter().zip(&msgs) {
            let data = serde_json::to_vec(m).map_err(|x| x.to_string())?;
            w.write_to_known_channel(
                &MessageHeader {
                    channel_id: *c,
                    sequence: seq,
                    log_time: t_ns,
                    publish_time: t_ns,
                },
                &data,
            )
            .map_err(e)?;
        }
        seq = seq.wrapping_add(1);
        rows += 1;
    }
    for (path, name, topic, fix) in [
        (imu, "navfuse.ImuSample", "/navfuse/imu", false),
        (gnss, "navfuse.GnssFix", "/navfuse/gnss", true),
    ] {
        let Some(path) = path else { continue };
        let s = w.add_schema(name, "jsonschema", &raw_schema()).map_err(e)?;
        let c = w.add_channel(s, topic, "json", &md).map_err(e)?;
        let fc = if fix {
            Some(
                w.add_channel(pc.loc_schema, "/navfuse/gnss/fix", "json", &md)
                    .map_err(e)?,
            )
        } else {
            None
        };
        let (n, b) = raw_stream(&mut w, path, c, fc)?;
        eprintln!("navfuse-export: {path}: {n} rows ({b} skipped) → {topic}");
    }
    w.finish().map_err(e)?;
    Ok((rows, bad))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let get = |k: &str| {
        args.iter()
            .position(|a| a == k)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let out = get("--mcap");
    let ws = get("--ws");
    if out.is_none() && ws.is_none() {
        eprintln!("{USAGE}");
        std::process::exit(2);
    }
    let file_only = |what: &str| {
        format!(
            "{what} writes an MCAP file: give --mcap OUT.mcap (--ws serves a live node, with --node)\n{USAGE}"
        )
    };
    let r = match (get("--solution"), get("--node"), get("--recording")) {
        (None, None, Some(rec)) => match (&out, &ws) {
            (Some(out), None) => recording::run(&rec, out),
            _ => Err(file_only("--recording")),
        },
        (Some(sol), None, None) => match (&out, &ws) {
            (Some(out), None) => run(&sol, out, get("--imu").as_deref(), get("--gnss").as_deref())
                .map(|(rows, bad)| format!("{rows} rows ({bad} skipped) → {out}")),
            _ => Err(file_only("--solution")),
        },
        (None, Some(node), None) => {
            let connect = args
                .windows(2)
                .filter(|p| p[0] == "--connect")
                .map(|p| p[1].clone())
                .collect();
            match get("--count").map(|c| c.parse::<u64>()) {
                Some(Err(_)) => Err(format!("--count: not a count\n{USAGE}")),
                count => live::run(&live::LiveArgs {
                    node,
                    connect,
                    zenoh_config: get("--zenoh-config"),
                    count: count.and_then(Result::ok).unwrap_or(0),
                    out: out.clone(),
                    ws: ws.clone(),
                })
                .map(|c| {
                    format!(
                        "{} poses, {} health reports, {} headings ({} skipped)",
                        c.poses, c.health, c.heading, c.skipped
                    )
                }),
            }
        }
        _ => Err(format!(
            "give one of --solution FILE, --node NAME, --recording DIR|FILE\n{USAGE}"
        )),
    };
    match r {
        Ok(m) => eprintln!("navfuse-export: {m}"),
        Err(e) => {
            eprintln!("navfuse-export: {e}");
            std::process::exit(2);
        }
    }
}
