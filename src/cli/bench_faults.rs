//! `navfuse bench node --faults`: the live node on pseudo-terminals through a scripted sequence of
//! installation faults, judged against the simulation's truth. One table row per fault: when the node
//! showed it (a pose mode other than `nav`, or a health counter or port state that moved), when it was
//! back (the first `nav` pose after the fault's end within 1 m of the truth), the poses lost (IMU
//! frames written in the fault's window with no pose received for them), and the poses published as
//! `nav` that were wrong (horizontal error beyond 3σ + 0.3 m, or more than 0.2 s old on arrival); then
//! the latency and CPU outside the fault windows.

use navfuse::io::pty::FakePort;
use navfuse::nav::gnss::GnssFix;
use navfuse::sensors::synth;
use navfuse::sim::scenario::survey_pattern;
use navfuse_proto::{self as proto, Versioned};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// One scripted fault: what happens to the byte streams from `start_s` for `length_s`.
#[derive(Debug, Clone, Copy)]
enum Fault {
    /// No IMU frames.
    ImuGap,
    /// The IMU's serial port disappears (and comes back at the end).
    ImuUnplug,
    /// The IMU reboots at the start: its time stamps start again from zero.
    ImuReboot,
    /// Frames with absurd rates (10⁴ rad/s) instead of the real ones.
    ImuAbsurd,
    /// The receiver's port disappears.
    GnssUnplug,
    /// Random bytes on the receiver's port between the epochs.
    GnssGarbage,
    /// One epoch stamped 5000 s in the future at the start.
    GnssFuture,
    /// One epoch stamped 100 s in the past at the start.
    GnssBack,
    /// Every epoch sent twice.
    GnssDuplicate,
    /// The receiver has no fix (NAV-PVT without a position).
    GnssNoFix,
    /// The receiver drops from 10 Hz to 1 Hz.
    GnssRate1Hz,
}

struct Scripted {
    fault: Fault,
    name: &'static str,
    start_s: f64,
    length_s: f64,
}

/// The faults and the flight's end [s]. `quick`: one of each family in 180 s, for the test suite.
fn script(quick: bool) -> (Vec<Scripted>, f64) {
    let s = |fault, name, start_s, length_s| Scripted {
        fault,
        name,
        start_s,
        length_s,
    };
    if quick {
        return (
            vec![
                s(Fault::ImuGap, "IMU gap 1.5 s", 50.0, 1.5),
                s(Fault::ImuUnplug, "IMU port unplugged 2 s", 60.0, 2.0),
                s(Fault::GnssUnplug, "GNSS port unplugged 3 s", 70.0, 3.0),
                s(
                    Fault::GnssFuture,
                    "GNSS fix 5000 s in the future",
                    80.0,
                    0.0,
                ),
                s(Fault::GnssGarbage, "GNSS line noise 3 s", 90.0, 3.0),
                s(Fault::ImuReboot, "IMU reboot (time restarts)", 100.0, 0.0),
                s(Fault::ImuGap, "IMU gap 12 s (re-initialize)", 110.0, 12.0),
            ],
            // The survey lines are straight from 35 to 155 s: after the re-initialization the
            // heading is unobservable until the turn that starts at 155 s.
            180.0,
        );
    }
    let v = vec![
        s(Fault::ImuGap, "IMU gap 0.5 s", 80.0, 0.5),
        s(Fault::ImuGap, "IMU gap 1.5 s", 95.0, 1.5),
        s(Fault::ImuAbsurd, "IMU absurd values 0.1 s", 110.0, 0.1),
        s(Fault::ImuUnplug, "IMU port unplugged 3 s", 125.0, 3.0),
        s(Fault::ImuReboot, "IMU reboot (time restarts)", 145.0, 0.0),
        s(Fault::GnssUnplug, "GNSS port unplugged 5 s", 165.0, 5.0),
        s(Fault::GnssGarbage, "GNSS line noise 5 s", 185.0, 5.0),
        s(
            Fault::GnssFuture,
            "GNSS fix 5000 s in the future",
            200.0,
            0.0,
        ),
        s(Fault::GnssBack, "GNSS fix 100 s in the past", 215.0, 0.0),
        s(
            Fault::GnssDuplicate,
            "GNSS epochs duplicated 5 s",
            230.0,
            5.0,
        ),
        s(Fault::GnssRate1Hz, "GNSS rate 10 → 1 Hz 20 s", 245.0, 20.0),
        // Re-initialized on a straight line: the heading returns with the turn at 305 s.
        s(Fault::ImuGap, "IMU gap 12 s (re-initialize)", 275.0, 12.0),
        s(Fault::GnssNoFix, "GNSS without fix 20 s", 350.0, 20.0),
    ];
    (v, 420.0)
}

/// One row of the table.
#[derive(serde::Serialize)]
struct FaultRow {
    fault: String,
    start_s: f64,
    length_s: f64,
    /// After the start; `None`: nothing showed.
    detected_after_s: Option<f64>,
    detected_by: String,
    /// After the end: the first `nav` pose within 1 m of the truth; `None`: not before the next fault.
    recovered_after_s: Option<f64>,
    poses_lost: usize,
    wrong_nav_poses: usize,
    /// Modes seen from 1 s before the start to the next fault: (mode, seconds after the start).
    mode_changes: Vec<(String, f64)>,
}

#[derive(serde::Serialize)]
struct FaultReport {
    flight_s: f64,
    first_nav_s: Option<f64>,
    node_exit_ok: bool,
    rows: Vec<FaultRow>,
    latency_p50_us: f64,
    latency_p99_us: f64,
    cpu_percent: f64,
    /// The node's recording replayed through the fuser gives every pose received, bit for bit.
    recording_poses: usize,
    received_poses_not_in_recording: usize,
}

const WEEK: i64 = 2381;
const LEAP_S: i8 = 18;

struct Received {
    at: Instant,
    pose: proto::Pose,
}

#[derive(Default)]
struct Log {
    poses: Vec<Received>,
    health: Vec<(Instant, proto::Health)>,
}

/// A health report's fault counters and port states, to see a fault surface in health.
fn health_signature(h: &proto::Health) -> Vec<u64> {
    let mut v = vec![
        h.updates_rejected,
        h.imu_dropped,
        h.gnss_late,
        h.outliers,
        h.divergences,
        h.resets,
        h.reinits,
        h.imu_gaps,
    ];
    for p in &h.ports {
        v.extend([
            p.connected as u64,
            p.lost_count as u64,
            p.parse_errors,
            p.skipped_bytes,
            p.rejected,
        ]);
    }
    v
}

pub fn bench_node_faults(quick: bool, json: Option<&std::path::Path>) -> anyhow::Result<()> {
    let (faults, end_s) = script(quick);
    let sc = survey_pattern(end_s + 5.0, 200.0)?;
    let f = sc.fly(1)?;
    let (dir, zport) = super::bench::bench_node_setup("faults", "gnss_latency_s = 0.05\n", "rec")?;
    let mut imu = Some(FakePort::create(&dir.join("pty/imu"))?);
    let mut gnss = Some(FakePort::create(&dir.join("pty/gnss"))?);
    let mut child = super::bench::spawn_bench_node(&dir)?;
    let pid = child.id();
    let log = Arc::new(Mutex::new(Log::default()));
    let l2 = log.clone();
    let rt = super::bench::node_subscriber(zport, "navfuse/bench/**", move |at, key, b| {
        let Ok(mut g) = l2.lock() else { return };
        if key.ends_with("/pose") {
            if let Ok(pose) = proto::Pose::decode(b) {
                g.poses.push(Received { at, pose });
            }
        } else if key.ends_with("/health") {
            if let Ok(h) = proto::Health::decode(b) {
                g.health.push((at, h));
            }
        }
    })?;
    std::thread::sleep(Duration::from_millis(500));

    let active = |t: f64, kind: fn(&Fault) -> bool| {
        faults
            .iter()
            .find(|s| kind(&s.fault) && t >= s.start_s && t < s.start_s + s.length_s.max(1e-9))
    };
    // Real time of each simulated instant: the write schedule.
    let t0 = Instant::now();
    let at = |t: f64| t0 + Duration::from_secs_f64(t);
    let mut writes: Vec<Option<Instant>> = vec![None; f.imu.len()];
    let mut rng: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut reboot_t: Option<f64> = None;
    let mut once_done = vec![false; faults.len()];
    let (mut i, mut j) = (0usize, 0usize);
    let cpu0 = super::bench::cpu_s(pid).unwrap_or(0.0);
    while i < f.imu.len() && f.imu[i].t_s < end_s {
        let ti = f.imu[i].t_s;
        let tj = f.gnss.get(j).map(|g| g.t_s + 0.05).unwrap_or(f64::INFINITY);
        let (t, is_imu) = if ti <= tj { (ti, true) } else { (tj, false) };
        let now = Instant::now();
        if at(t) > now {
            std::thread::sleep(at(t) - now);
        }
        // Ports unplugged and re-plugged.
        let imu_out = active(t, |f| matches!(f, Fault::ImuUnplug)).is_some();
        if imu_out && imu.is_some() {
            imu = None;
        } else if !imu_out && imu.is_none() {
            imu = Some(FakePort::create(&dir.join("pty/imu"))?);
        }
        let gnss_out = active(t, |f| matches!(f, Fault::GnssUnplug)).is_some();
        if gnss_out && gnss.is_some() {
            gnss = None;
        } else if !gnss_out && gnss.is_none() {
            gnss = Some(FakePort::create(&dir.join("pty/gnss"))?);
        }
        if is_imu {
            let mut inc = f.imu[i];
            if active(t, |f| matches!(f, Fault::ImuGap)).is_some() || imu_out {
                i += 1;
                continue;
            }
            for (k, s) in faults.iter().enumerate() {
                if matches!(s.fault, Fault::ImuReboot) && !once_done[k] && t >= s.start_s {
                    once_done[k] = true;
                    reboot_t = Some(t);
                }
            }
            if let Some(r) = reboot_t {
                inc.t_s -= r;
            }
            if active(t, |f| matches!(f, Fault::ImuAbsurd)).is_some() {
                inc.dtheta_b *= 1e4 / inc.dtheta_b.norm().max(1e-9) * inc.dt_s;
            }
            let frame = synth::imu_frame(i as u32, &inc);
            writes[i] = Some(Instant::now());
            if let Some(p) = imu.as_mut() {
                let _ = p.write_all(&frame);
            }
            i += 1;
            continue;
        }
        let g = f.gnss[j];
        j += 1;
        let Some(port) = gnss.as_mut() else { continue };
        if active(t, |f| matches!(f, Fault::GnssRate1Hz)).is_some()
            && (g.t_s.fract() > 0.05 && g.t_s.fract() < 0.95)
        {
            continue;
        }
        let mut fix: GnssFix = g;
        if active(t, |f| matches!(f, Fault::GnssNoFix)).is_some() {
            fix.pos = None;
            fix.v_n = None;
        }
        for (k, s) in faults.iter().enumerate() {
            if once_done[k] || t < s.start_s {
                continue;
            }
            let shift = match s.fault {
                Fault::GnssFuture => 5000.0,
                Fault::GnssBack => -100.0,
                _ => continue,
            };
            once_done[k] = true;
            let mut odd = fix;
            odd.t_s += shift;
            let _ = port.write_all(&synth::nav_pvt(&odd, WEEK, LEAP_S, 14));
        }
        let bytes = synth::nav_pvt(&fix, WEEK, LEAP_S, 14);
        let _ = port.write_all(&bytes);
        if active(t, |f| matches!(f, Fault::GnssDuplicate)).is_some() {
            let _ = port.write_all(&bytes);
        }
        if active(t, |f| matches!(f, Fault::GnssGarbage)).is_some() {
            let noise: Vec<u8> = (0..200)
                .map(|_| {
                    rng ^= rng << 13;
                    rng ^= rng >> 7;
                    rng ^= rng << 17;
                    rng as u8
                })
                .collect();
            let _ = port.write_all(&noise);
        }
    }
    std::thread::sleep(Duration::from_millis(500));
    let cpu = (super::bench::cpu_s(pid).unwrap_or(cpu0) - cpu0) / t0.elapsed().as_secs_f64();
    let t_stop = Instant::now();
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status();
    let status = child.wait()?;
    drop(rt);
    let log = log
        .lock()
        .map_err(|_| anyhow::anyhow!("subscriber panicked"))?;
    let poses: Vec<&Received> = log.poses.iter().filter(|r| r.at < t_stop).collect();

    // Each pose against the truth at its time of validity (GPS time of week = simulation time).
    let truth = &f.traj.truth;
    let err_h = |p: &proto::Pose| -> Option<f64> {
        let k = truth.partition_point(|s| s.t_s < p.t_gps_s);
        let s = truth.get(k)?;
        if (s.t_s - p.t_gps_s).abs() > 0.01 {
            return None;
        }
        let r = 6_378_137.0;
        let dn = (p.lat_deg.to_radians() - s.pos.lat_rad) * r;
        let de = (p.lon_deg.to_radians() - s.pos.lon_rad) * r * s.pos.lat_rad.cos();
        Some(dn.hypot(de))
    };
    let frame_of = |p: &proto::Pose| -> Option<usize> {
        let k = f.imu.partition_point(|s| s.t_s < p.t_gps_s - 1e-4);
        (k < f.imu.len() && (f.imu[k].t_s - p.t_gps_s).abs() < 1e-3).then_some(k)
    };
    let sim_t = |i: Instant| i.saturating_duration_since(t0).as_secs_f64();
    let wrong = |r: &Received| -> bool {
        if r.pose.mode != proto::Mode::Nav {
            return false;
        }
        let stale = frame_of(&r.pose)
            .and_then(|k| writes[k])
            .is_some_and(|w| r.at.saturating_duration_since(w).as_secs_f64() > 0.2);
        let s = r.pose.std_pos_ned_m;
        let sigma_h = (s[0] as f64).hypot(s[1] as f64);
        stale || err_h(&r.pose).is_some_and(|e| e > 3.0 * sigma_h + 0.3)
    };
    let first_nav_s = poses
        .iter()
        .find(|r| r.pose.mode == proto::Mode::Nav)
        .map(|r| sim_t(r.at));
    let mut windows = Vec::new();
    let mut rows = Vec::new();
    let got: std::collections::HashSet<usize> =
        poses.iter().filter_map(|r| frame_of(&r.pose)).collect();
    for (k, s) in faults.iter().enumerate() {
        let (ts, te) = (s.start_s, s.start_s + s.length_s);
        let next = faults.get(k + 1).map(|n| n.start_s).unwrap_or(end_s);
        let in_win = |r: &&&Received| sim_t(r.at) >= ts && sim_t(r.at) < next;
        // Detection: a pose mode other than nav, or health moving.
        let by_mode = poses
            .iter()
            .filter(in_win)
            .find(|r| r.pose.mode != proto::Mode::Nav)
            .map(|r| sim_t(r.at) - ts);
        let before = log
            .health
            .iter()
            .rev()
            .find(|(a, _)| sim_t(*a) < ts)
            .map(|(_, h)| health_signature(h));
        let by_health = log
            .health
            .iter()
            .filter(|(a, _)| sim_t(*a) >= ts && sim_t(*a) < next)
            .find(|(_, h)| before.as_ref().is_some_and(|b| *b != health_signature(h)))
            .map(|(a, _)| sim_t(*a) - ts);
        let (detect, by) = match (by_mode, by_health) {
            (Some(m), Some(h)) if h < m => (Some(h), "health"),
            (Some(m), _) => (Some(m), "mode"),
            (None, Some(h)) => (Some(h), "health"),
            (None, None) => (None, "—"),
        };
        // Recovery: the first nav pose after the end, within 1 m of the truth.
        let rec = poses
            .iter()
            .filter(|r| sim_t(r.at) >= te && sim_t(r.at) < next)
            .find(|r| r.pose.mode == proto::Mode::Nav && err_h(&r.pose).is_some_and(|e| e < 1.0))
            .map(|r| sim_t(r.at) - te);
        let until = te + rec.unwrap_or(next - te);
        windows.push((ts, until.max(te + 1.0)));
        // Frames written in [ts, until) without a pose.
        let lost = (0..f.imu.len())
            .filter(|&i| f.imu[i].t_s >= ts && f.imu[i].t_s < until && writes[i].is_some())
            .filter(|i| !got.contains(i))
            .count();
        let wrong_n = poses.iter().filter(in_win).filter(|r| wrong(r)).count();
        let mut last = None;
        let mut mode_changes = Vec::new();
        for r in poses
            .iter()
            .filter(|r| sim_t(r.at) >= ts - 1.0 && sim_t(r.at) < next)
        {
            if last != Some(r.pose.mode) {
                last = Some(r.pose.mode);
                mode_changes.push((r.pose.mode.as_str().to_string(), sim_t(r.at) - ts));
            }
        }
        rows.push(FaultRow {
            fault: s.name.to_string(),
            start_s: ts,
            length_s: s.length_s,
            detected_after_s: detect,
            detected_by: by.to_string(),
            recovered_after_s: rec,
            poses_lost: lost,
            wrong_nav_poses: wrong_n,
            mode_changes,
        });
    }
    // Latency outside the fault windows (and after the first nav pose).
    let t_nav = first_nav_s.unwrap_or(f64::INFINITY);
    let quiet = |t: f64| t > t_nav && !windows.iter().any(|(a, b)| t >= *a && t < *b);
    let mut lat: Vec<f64> = poses
        .iter()
        .filter(|r| quiet(sim_t(r.at)))
        .filter_map(|r| {
            let w = writes[frame_of(&r.pose)?]?;
            (r.at >= w).then(|| (r.at - w).as_secs_f64() * 1e6)
        })
        .collect();
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| {
        lat.get(((p * (lat.len().max(1) - 1) as f64).round()) as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    // Nothing recorded is lost: the recording, replayed, holds every pose the subscriber received.
    let replayed = replay_recording(&dir.join("rec"))?;
    let missing = poses
        .iter()
        .filter(|r| replayed.get(&r.pose.seq) != Some(&r.pose))
        .count();
    let report = FaultReport {
        flight_s: end_s,
        first_nav_s,
        node_exit_ok: status.success(),
        rows,
        latency_p50_us: q(0.5),
        latency_p99_us: q(0.99),
        cpu_percent: 100.0 * cpu,
        recording_poses: replayed.len(),
        received_poses_not_in_recording: missing,
    };
    print_report(&report, faults.len());
    if let Some(p) = json {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)?;
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

fn print_report(r: &FaultReport, n: usize) {
    let fmt = |v: Option<f64>| v.map(|v| format!("{v:.2}")).unwrap_or_else(|| "—".into());
    println!(
        "navfuse bench node --faults: a {:.0} s survey flight (200 Hz IMU, 10 Hz NAV-PVT) on pseudo-terminals → navfuse run → Zenoh → subscriber, {n} scripted faults; first nav pose at {} s; node exit {}",
        r.flight_s,
        fmt(r.first_nav_s),
        if r.node_exit_ok { "0" } else { "non-zero" }
    );
    println!(
        "| fault | at [s] | detected after [s] | by | recovered after the end [s] | poses lost | wrong `nav` poses |"
    );
    println!("|---|---|---|---|---|---|---|");
    for w in &r.rows {
        println!(
            "| {} | {:.0} | {} | {} | {} | {} | {} |",
            w.fault,
            w.start_s,
            fmt(w.detected_after_s),
            w.detected_by,
            w.recovered_after_s
                .map(|v| format!("{v:.2}"))
                .unwrap_or_else(|| "not before the next fault".into()),
            w.poses_lost,
            w.wrong_nav_poses
        );
    }
    println!("  mode changes seen by the subscriber (seconds after the fault's start):");
    for w in &r.rows {
        let c: Vec<String> = w
            .mode_changes
            .iter()
            .map(|(m, t)| format!("{m} {t:+.2}"))
            .collect();
        println!("    {}: {}", w.fault, c.join(" → "));
    }
    println!(
        "  outside the fault windows: latency p50 {:.0} µs, p99 {:.0} µs; node CPU {:.2} % of one core over the run",
        r.latency_p50_us, r.latency_p99_us, r.cpu_percent
    );
    println!(
        "  wrong `nav` poses in all: {}; the recording replays to {} poses, {} received poses not among them",
        r.rows.iter().map(|w| w.wrong_nav_poses).sum::<usize>(),
        r.recording_poses,
        r.received_poses_not_in_recording
    );
}

/// The node's recording replayed through the fuser: its poses by sequence number.
fn replay_recording(
    dir: &std::path::Path,
) -> anyhow::Result<std::collections::HashMap<u64, proto::Pose>> {
    use navfuse::fuse::record::RecordingReader;
    let mut files: Vec<_> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    files.sort();
    let mut out = std::collections::HashMap::new();
    let mut fuser: Option<navfuse::fuse::Fuser> = None;
    let mut buf = Vec::new();
    for f in files {
        let mut rd = RecordingReader::new(std::io::BufReader::new(std::fs::File::open(&f)?))?;
        let fz = match fuser.as_mut() {
            Some(fz) => fz,
            None => {
                let cfg = navfuse::node_config::LoadedNode::from_texts(
                    &rd.header.config_toml,
                    &rd.header.navigation_toml,
                )?;
                let mut fcfg = cfg.fuser_config()?;
                fcfg.host_origin = navfuse::fuse::record::host_origin(&rd.header);
                fuser.insert(navfuse::fuse::Fuser::new(fcfg))
            }
        };
        while let Some(r) = rd.next_record()? {
            let m = navfuse::io::node::NodeMsg::from_record(r);
            fz.push(m.as_input(), &mut buf);
            for o in buf.drain(..) {
                if let navfuse::fuse::Output::Pose(p) = o {
                    out.insert(p.seq, p);
                }
            }
        }
    }
    if let Some(p) = fuser.as_mut().and_then(|f| f.final_pose()) {
        out.insert(p.seq, p);
    }
    Ok(out)
}
