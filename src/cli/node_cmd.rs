//! `navfuse run`, `navfuse echo`, and the replay of recordings (into the fuser, or onto
//! pseudo-terminals at the recorded pace) and of CSV logs onto pseudo-terminals.

use super::files::{create, open};
use anyhow::{Context, bail};
use navfuse::fuse::record::{Record, RecordingReader};
use navfuse::fuse::{Fuser, Output};
use navfuse::io::node::{NodeMsg, RunOptions};
use navfuse::io::pty::FakePort;
use navfuse::node_config::{LoadedNode, NodeConfig, ZenohSection};
use navfuse::sensors::logs::{GnssLogReader, ImuLogReader, IncrementBuilder};
use navfuse::sensors::synth;
use navfuse_proto::{self as proto, Versioned, keys};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("tokio runtime")
}

pub fn run(config: &Path, record_dir: Option<String>) -> anyhow::Result<()> {
    let cfg = NodeConfig::load(config)?;
    eprintln!(
        "navfuse {}: node '{}' — {}",
        env!("CARGO_PKG_VERSION"),
        cfg.node.node.name,
        cfg.summary()
    );
    runtime()?.block_on(navfuse::io::node::run(cfg, RunOptions { record_dir }))
}

pub struct EchoArgs {
    pub key: Option<String>,
    pub node: Option<String>,
    pub json: bool,
    pub count: Option<u64>,
    pub status: bool,
    pub zenoh_config: Option<PathBuf>,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    pub no_scouting: bool,
    pub timeout_s: Option<f64>,
}

fn zenoh_section(a: &EchoArgs) -> ZenohSection {
    ZenohSection {
        config: a
            .zenoh_config
            .as_ref()
            .map(|p| p.to_string_lossy().into_owned())
            .unwrap_or_default(),
        mode: "peer".into(),
        listen: a.listen.clone(),
        // Nothing said: the node's default endpoint on this computer.
        connect: if a.connect.is_empty() && a.listen.is_empty() && a.zenoh_config.is_none() {
            vec![navfuse::node_config::DEFAULT_LISTEN.into()]
        } else {
            a.connect.clone()
        },
        scouting: !a.no_scouting,
    }
}

fn print_pose(p: &proto::Pose, json: bool) -> String {
    if json {
        return serde_json::json!({
            "seq": p.seq, "t_gps_s": p.t_gps_s, "t_host_ns": p.t_host_ns,
            "lat_deg": p.lat_deg, "lon_deg": p.lon_deg, "alt_m": p.alt_m,
            "vel_ned_mps": p.vel_ned_mps, "q_nb_wxyz": p.q_nb,
            "roll_deg": (p.euler_rad[0] as f64).to_degrees(),
            "pitch_deg": (p.euler_rad[1] as f64).to_degrees(),
            "yaw_deg": (p.euler_rad[2] as f64).to_degrees(),
            "std_pos_ned_m": p.std_pos_ned_m,
            "std_yaw_deg": (p.std_euler_rad[2] as f64).to_degrees(),
            "mode": p.mode.as_str(),
        })
        .to_string();
    }
    format!(
        "pose #{:<7} t_gps {:>12.3}  {:>12.7}° {:>12.7}° {:>8.2} m  v ({:>6.2} {:>6.2} {:>6.2}) m/s  rpy ({:>6.2} {:>6.2} {:>7.2})° σyaw {:>5.2}°  {}",
        p.seq,
        p.t_gps_s,
        p.lat_deg,
        p.lon_deg,
        p.alt_m,
        p.vel_ned_mps[0],
        p.vel_ned_mps[1],
        p.vel_ned_mps[2],
        (p.euler_rad[0] as f64).to_degrees(),
        (p.euler_rad[1] as f64).to_degrees(),
        (p.euler_rad[2] as f64).to_degrees(),
        (p.std_euler_rad[2] as f64).to_degrees(),
        p.mode.as_str()
    )
}

fn print_sample(key: &str, b: &[u8], json: bool) -> String {
    if key.ends_with("/pose") {
        match proto::Pose::decode(b) {
            Ok(p) => print_pose(&p, json),
            Err(e) => format!("{key}: {e}"),
        }
    } else if key.ends_with("/heading") {
        match proto::Heading::decode(b) {
            Ok(h) if json => serde_json::json!({"seq": h.seq, "t_gps_s": h.t_gps_s, "yaw_deg": (h.yaw_rad as f64).to_degrees(), "std_yaw_deg": (h.std_yaw_rad as f64).to_degrees(), "mode": h.mode.as_str()}).to_string(),
            Ok(h) => format!(
                "heading #{:<7} {:>8.3}° ± {:.3}°  {}",
                h.seq,
                (h.yaw_rad as f64).to_degrees(),
                (h.std_yaw_rad as f64).to_degrees(),
                h.mode.as_str()
            ),
            Err(e) => format!("{key}: {e}"),
        }
    } else if key.ends_with("/health") {
        match proto::Health::decode(b) {
            Ok(h) => {
                let v = serde_json::to_value(&h).unwrap_or_default();
                if json {
                    v.to_string()
                } else {
                    let ports: Vec<String> = h
                        .ports
                        .iter()
                        .map(|p| {
                            format!(
                                "{} {} {:.0} Hz age {:.2} s errors {} lost {}",
                                p.name,
                                if p.connected { "up" } else { "DOWN" },
                                p.rate_hz,
                                p.last_seen_age_s,
                                p.parse_errors,
                                p.lost_count
                            )
                        })
                        .collect();
                    format!(
                        "health #{} {} | {} | GNSS {} σh {:.2} m | latency p50 {:.0} µs p99 {:.0} µs",
                        h.seq,
                        h.mode.as_str(),
                        ports.join(" | "),
                        h.gnss_quality,
                        h.gnss_std_h_m,
                        h.latency_p50_us,
                        h.latency_p99_us
                    )
                }
            }
            Err(e) => format!("{key}: {e}"),
        }
    } else {
        format!("{key}: {} bytes", b.len())
    }
}

pub fn echo(a: EchoArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async move {
        let session = navfuse::io::zenoh_io::open(&zenoh_section(&a), Path::new(".")).await?;
        let node = a.node.clone().unwrap_or_else(|| "*".into());
        if a.status {
            let replies = session
                .get(keys::status(&node))
                .await
                .map_err(|e| anyhow::anyhow!("zenoh get: {e}"))?;
            let mut n = 0;
            while let Ok(r) = replies.recv_async().await {
                if let Ok(s) = r.result() {
                    let b = s.payload().to_bytes();
                    match proto::Status::decode(&b) {
                        Ok(st) => println!("{}", serde_json::to_string_pretty(&st)?),
                        Err(e) => println!("status: {e}"),
                    }
                    n += 1;
                }
            }
            if n == 0 {
                bail!("no node answered on {}", keys::status(&node));
            }
            return Ok(());
        }
        let key = a
            .key
            .clone()
            .unwrap_or_else(|| format!("navfuse/{node}/**"));
        let sub = session
            .declare_subscriber(key.clone())
            .await
            .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?;
        eprintln!("listening on {key}");
        let mut n = 0u64;
        let deadline = a
            .timeout_s
            .map(|s| Instant::now() + Duration::from_secs_f64(s));
        loop {
            let next = sub.recv_async();
            let s = match deadline {
                Some(d) => match tokio::time::timeout_at(d.into(), next).await {
                    Ok(s) => s,
                    Err(_) => break,
                },
                None => next.await,
            };
            let Ok(s) = s else { break };
            let b = s.payload().to_bytes();
            println!("{}", print_sample(s.key_expr().as_str(), &b, a.json));
            n += 1;
            if a.count.is_some_and(|c| n >= c) {
                break;
            }
        }
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("zenoh close: {e}"))?;
        Ok(())
    })
}

/// Every record of a recording (all its files) and its header.
pub fn read_recording(
    p: &Path,
) -> anyhow::Result<(navfuse::fuse::record::RecordingHeader, Vec<Record>, bool)> {
    let mut header = None;
    let mut recs = Vec::new();
    let mut torn = false;
    for f in navfuse::fuse::record::recording_files(p)? {
        let file =
            std::fs::File::open(&f).with_context(|| format!("cannot open {}", f.display()))?;
        let mut rd = RecordingReader::new(std::io::BufReader::new(file))
            .with_context(|| f.display().to_string())?;
        header.get_or_insert(rd.header.clone());
        loop {
            match rd.next_record() {
                Ok(Some(r)) => recs.push(r),
                Ok(None) => break,
                Err(e) => {
                    eprintln!("{}: {e} (replaying what came before)", f.display());
                    torn = true;
                    break;
                }
            }
        }
        torn |= rd.torn_tail;
    }
    Ok((header.context("empty recording")?, recs, torn))
}

pub struct RecordingArgs {
    pub recording: PathBuf,
    pub realtime: bool,
    pub to_pty: Option<PathBuf>,
    pub out: Option<PathBuf>,
    pub poses: Option<PathBuf>,
}

fn sleep_until(t0: Instant, offset_s: f64) {
    let target = t0 + Duration::from_secs_f64(offset_s.max(0.0));
    let now = Instant::now();
    if target > now {
        std::thread::sleep(target - now);
    }
}

/// `navfuse replay --recording`: straight into the fuser (bit-exact with the live run), or onto PTYs.
pub fn replay_recording(a: RecordingArgs) -> anyhow::Result<()> {
    let (header, recs, torn) = read_recording(&a.recording)?;
    if let Some(dir) = &a.to_pty {
        std::fs::create_dir_all(dir)?;
        let mut ports: Vec<FakePort> = header
            .ports
            .iter()
            .map(|p| FakePort::create(&dir.join(&p.name)))
            .collect::<Result<_, _>>()
            .context("creating pseudo-terminals")?;
        for p in &ports {
            println!("{}", p.link.display());
        }
        eprintln!("writing {} records at the recorded pace", recs.len());
        let t0 = Instant::now();
        let r0 = recs.first().map(|r| r.t_host_ns()).unwrap_or(0);
        for r in &recs {
            if let Record::Data {
                port,
                t_host_ns,
                bytes,
            } = r
            {
                sleep_until(t0, (t_host_ns - r0) as f64 * 1e-9);
                if let Some(p) = ports.get_mut(*port as usize) {
                    p.write_all(bytes)?;
                }
            }
        }
        return Ok(());
    }
    let cfg = LoadedNode::from_texts(&header.config_toml, &header.navigation_toml)
        .context("the configuration stored in the recording")?;
    let mut fcfg = cfg.fuser_config()?;
    fcfg.host_origin = navfuse::fuse::record::host_origin(&header);
    let mut fuser = Fuser::new(fcfg);
    let mut csv = match &a.out {
        Some(p) => {
            let mut w = create(p)?;
            writeln!(
                w,
                "t_gps_s,t_host_s,lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,std_n_m,std_e_m,std_d_m,std_yaw_deg,mode"
            )?;
            Some(w)
        }
        None => None,
    };
    let mut poses_out = match &a.poses {
        Some(p) => Some(create(p)?),
        None => None,
    };
    let mut out = Vec::new();
    let (mut n_pose, mut modes) = (0u64, std::collections::BTreeMap::<&str, u64>::new());
    let t0 = Instant::now();
    let r0 = recs.first().map(|r| r.t_host_ns()).unwrap_or(0);
    for r in recs.iter().cloned() {
        if a.realtime {
            sleep_until(t0, (r.t_host_ns() - r0) as f64 * 1e-9);
        }
        let m = NodeMsg::from_record(r);
        fuser.push(m.as_input(), &mut out);
        for o in out.drain(..) {
            if let Output::Pose(p) = o {
                n_pose += 1;
                *modes.entry(p.mode.as_str()).or_default() += 1;
                if let Some(w) = csv.as_mut() {
                    writeln!(
                        w,
                        "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                        p.t_gps_s,
                        p.t_host_ns as f64 * 1e-9,
                        p.lat_deg,
                        p.lon_deg,
                        p.alt_m,
                        p.vel_ned_mps[0],
                        p.vel_ned_mps[1],
                        p.vel_ned_mps[2],
                        (p.euler_rad[0] as f64).to_degrees(),
                        (p.euler_rad[1] as f64).to_degrees(),
                        (p.euler_rad[2] as f64).to_degrees(),
                        p.std_pos_ned_m[0],
                        p.std_pos_ned_m[1],
                        p.std_pos_ned_m[2],
                        (p.std_euler_rad[2] as f64).to_degrees(),
                        p.mode.as_str()
                    )?;
                }
                if let Some(w) = poses_out.as_mut() {
                    let b = p.encode();
                    w.write_all(&(b.len() as u32).to_le_bytes())?;
                    w.write_all(&b)?;
                }
            }
        }
    }
    if let Some(p) = fuser.final_pose() {
        n_pose += 1;
        if let Some(w) = poses_out.as_mut() {
            let b = p.encode();
            w.write_all(&(b.len() as u32).to_le_bytes())?;
            w.write_all(&b)?;
        }
    }
    if let Some(mut w) = csv {
        w.flush()?;
    }
    if let Some(mut w) = poses_out {
        w.flush()?;
    }
    let span = recs
        .last()
        .map(|r| (r.t_host_ns() - r0) as f64 * 1e-9)
        .unwrap_or(0.0);
    println!(
        "replayed {} records ({span:.1} s of node '{}', ports {}) → {n_pose} poses {:?}{}",
        recs.len(),
        header.node,
        header
            .ports
            .iter()
            .map(|p| format!("{}:{}", p.name, p.protocol))
            .collect::<Vec<_>>()
            .join(", "),
        modes,
        if torn {
            "; the recording ends in a torn record (power cut): everything before it replayed"
        } else {
            ""
        }
    );
    Ok(())
}

pub struct CsvPtyArgs {
    pub imu: PathBuf,
    pub gnss: PathBuf,
    pub to_pty: PathBuf,
    pub gps_week: i64,
    pub gnss_format: String,
    pub speed: f64,
}

/// `navfuse replay --imu … --gnss … --to-pty DIR`: the CSV logs as live sensors — navfuse IMU frames
/// and u-blox NAV-PVT (or NMEA) frames synthesized from the rows, at the logged pace.
pub fn replay_csv_to_pty(a: CsvPtyArgs) -> anyhow::Result<()> {
    if !(a.speed > 0.0 && a.speed.is_finite()) {
        bail!("--speed must be > 0");
    }
    let nmea = match a.gnss_format.as_str() {
        "ubx" => false,
        "nmea" => true,
        f => bail!("--gnss-format must be ubx or nmea, not {f:?}"),
    };
    let mut incs = Vec::new();
    let mut b = IncrementBuilder::default();
    for r in ImuLogReader::new(open(&a.imu)?).with_context(|| a.imu.display().to_string())? {
        match r {
            Ok(rec) => {
                if let Some(i) = b.push(rec) {
                    incs.push(i);
                }
            }
            Err(e) => eprintln!("{}: {e} (row skipped)", a.imu.display()),
        }
    }
    let mut fixes = Vec::new();
    for r in GnssLogReader::new(open(&a.gnss)?).with_context(|| a.gnss.display().to_string())? {
        match r {
            Ok(f) => fixes.push(f),
            Err(e) => eprintln!("{}: {e} (row skipped)", a.gnss.display()),
        }
    }
    std::fs::create_dir_all(&a.to_pty)?;
    let mut imu_port = FakePort::create(&a.to_pty.join("imu"))?;
    let mut gnss_port = FakePort::create(&a.to_pty.join("gnss"))?;
    println!("{}\n{}", imu_port.link.display(), gnss_port.link.display());
    let t_first = incs
        .first()
        .map(|i| i.t_s)
        .into_iter()
        .chain(fixes.first().map(|f| f.t_s))
        .fold(f64::INFINITY, f64::min);
    if !t_first.is_finite() {
        bail!("no samples");
    }
    let t0 = Instant::now();
    let (mut i, mut j) = (0usize, 0usize);
    while i < incs.len() || j < fixes.len() {
        let ti = incs.get(i).map(|x| x.t_s).unwrap_or(f64::INFINITY);
        let tj = fixes.get(j).map(|x| x.t_s).unwrap_or(f64::INFINITY);
        if ti <= tj {
            sleep_until(t0, (ti - t_first) / a.speed);
            imu_port.write_all(&synth::imu_frame(i as u32, &incs[i]))?;
            i += 1;
        } else {
            sleep_until(t0, (tj - t_first) / a.speed);
            let f = &fixes[j];
            let bytes = if nmea {
                synth::nmea_epoch(f, a.gps_week, 18)
            } else {
                synth::nav_pvt(f, a.gps_week, 18, 14)
            };
            gnss_port.write_all(&bytes)?;
            j += 1;
        }
    }
    eprintln!(
        "wrote {} IMU frames and {} GNSS epochs in {:.1} s",
        incs.len(),
        fixes.len(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
