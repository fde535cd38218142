//! `navfuse bench`: replay throughput and memory, printed as figures (medians of repeated runs).
//!
//! 1. The engine alone on an in-memory flight (200 Hz IMU, 10 Hz GNSS), the default filter (16
//!    states: it carries the time-offset state, which switches itself on).
//!    Once with the heading given, once unknown (the GSF bank aligns it, then keeps monitoring), once
//!    given without the calibration block (15 states: what that state costs, in the same run), and
//!    once given with the time-offset and lever-arm states on from the start.
//! 2. The full replay from CSV files (parsing included, no solution written), and end to end with
//!    the heading given and the solution CSV written at every sample: with the IMU parsed and the
//!    solution written on threads of their own (the default, src/cli/pipeline.rs), and all on one
//!    thread (`--single-thread`).
//! 3. `navfuse post` end to end on the same logs (forward pass, backward pass, the smoothed CSV, SBET
//!    and smrmsg at every sample), in a child process.
//! 4. Peak memory of `navfuse replay` on a log and on one six times as long (an hour with the default
//!    600 s), and of `navfuse post` on the long one, each in a child process.

use super::files::{create, peak_rss_kib};
use navfuse::eval::flight::{engine_config_for_sim, run_flight};
use navfuse::nav::align::aligner::AlignConfig;
use navfuse::nav::engine::{InitMethod, YawInit};
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::sensors::logs::{GNSS_HEADER, write_gnss_row, write_imu_rates};
use navfuse::sim::Scenario;
use navfuse::sim::scenario::{SimulatedFlight, survey_pattern};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

fn bench_flight(seconds: f64, rate_hz: f64) -> anyhow::Result<(Scenario, SimulatedFlight)> {
    let sc = survey_pattern(seconds, rate_hz)?;
    let f = sc.fly(1)?;
    Ok((sc, f))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn write_logs(dir: &Path, f: &SimulatedFlight) -> anyhow::Result<()> {
    let mut w = create(&dir.join("imu.csv"))?;
    write_imu_rates(&mut w, f.traj.truth[0].t_s, &f.imu)?;
    w.flush()?;
    let mut w = create(&dir.join("gnss.csv"))?;
    writeln!(w, "{GNSS_HEADER}")?;
    for g in &f.gnss {
        write_gnss_row(&mut w, g)?;
    }
    w.flush()?;
    Ok(())
}

/// Runs `navfuse replay --json` (with `extra` arguments) in a child process and returns (wall s,
/// samples/s, peak RSS KiB).
fn child_replay(dir: &Path, extra: &[&std::ffi::OsStr]) -> anyhow::Result<(f64, f64, u64)> {
    let exe = std::env::current_exe()?;
    let out = std::process::Command::new(exe)
        .args(["replay", "--json", "--imu"])
        .arg(dir.join("imu.csv"))
        .arg("--gnss")
        .arg(dir.join("gnss.csv"))
        .args(extra)
        .output()?;
    if !out.status.success() {
        anyhow::bail!(
            "child replay failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    Ok((
        v["wall_time_s"].as_f64().unwrap_or(f64::NAN),
        v["imu_samples_per_s"].as_f64().unwrap_or(f64::NAN),
        v["peak_rss_kib"].as_u64().unwrap_or(0),
    ))
}

/// The long flight of the memory figures, in multiples of `--seconds` (the default 600 s: one hour).
const LONG: f64 = 6.0;

/// Runs `navfuse post` on the logs in `dir` with `config` in a child process and returns the
/// (IMU samples/s, peak RSS KiB) it reports.
fn child_post(dir: &Path, config: &Path) -> anyhow::Result<(f64, u64)> {
    let out = std::process::Command::new(std::env::current_exe()?)
        .args(["post", "--config"])
        .arg(config)
        .arg("--imu")
        .arg(dir.join("imu.csv"))
        .arg("--gnss")
        .arg(dir.join("gnss.csv"))
        .arg("--out")
        .arg(dir.join("post"))
        .output()?;
    if !out.status.success() {
        anyhow::bail!(
            "child post failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    // "  N IMU samples/s over all passes; peak memory M KiB"
    let line = text
        .lines()
        .find(|l| l.contains("IMU samples/s over all passes"))
        .ok_or_else(|| anyhow::anyhow!("child post printed no throughput line"))?;
    let num = |after: &str| -> Option<f64> {
        line.split(after)
            .next()?
            .split_whitespace()
            .last()?
            .parse()
            .ok()
    };
    let rate = num(" IMU samples/s").unwrap_or(f64::NAN);
    let rss = num(" KiB").unwrap_or(0.0) as u64;
    Ok((rate, rss))
}

pub fn bench(seconds: f64, repeat: usize) -> anyhow::Result<()> {
    let repeat = repeat.max(1);
    println!(
        "navfuse bench: {seconds:.0} s survey flight, IMU 200 Hz, GNSS 10 Hz, mid-grade MEMS, the default filter (16 states: the time-offset state switches itself on)"
    );
    let (sc, f) = bench_flight(seconds, 200.0)?;
    let given = engine_config_for_sim(&f.traj, &ImuSpec::mems_mid_grade(), &sc.gnss, 5.0, 5.0, 1);
    let mut unknown = given;
    if let InitMethod::Level(y) = &mut unknown.init.method {
        *y = YawInit::Unknown(AlignConfig::default());
    }
    // Without the calibration block (15 states, `time_offset_state_auto = false`): what the
    // time-offset state that switches itself on costs.
    let mut plain = given;
    plain.calib.time_offset_from_speed_mps = None;
    // Both calibration states on from the start (19 states).
    let mut calib = given;
    calib.calib.time_offset = true;
    calib.calib.lever_arm = true;
    // The configuration the end-to-end replays below read (as `navfuse sim --heading given` writes
    // it, the true initial heading): their ratio to the engine is taken against this row.
    let yaw_deg = f.traj.truth[0].euler.z.to_degrees();
    let replay_cfg = super::sim_cmd::config_for(&sc, Some(yaw_deg))?;
    let as_replayed = replay_cfg.to_engine()?;
    let t0 = f.traj.truth[0].t_s;
    let mut engine_given = f64::NAN;
    for (label, cfg) in [
        ("heading given", &given),
        ("heading unknown", &unknown),
        ("given, 15 states", &plain),
        ("given, both calib", &calib),
        ("replay's config", &as_replayed),
    ] {
        let mut rates = Vec::new();
        for _ in 0..repeat {
            let t = Instant::now();
            let sum = run_flight(cfg, t0, &f.imu, &f.gnss, |s| {
                std::hint::black_box(s);
            });
            let wall = t.elapsed().as_secs_f64();
            rates.push(sum.engine.imu_samples as f64 / wall);
        }
        let m = median(rates.clone());
        // The end-to-end ratios are to the engine on the very configuration the replays read.
        if label == "replay's config" {
            engine_given = m;
        }
        println!(
            "  engine, {label:<17}: median {:>10.0} IMU samples/s = {:.3} µs per sample  (min {:.0}, max {:.0}; {} runs of {} samples)",
            m,
            1e6 / m,
            rates.iter().cloned().fold(f64::INFINITY, f64::min),
            rates.iter().cloned().fold(0.0, f64::max),
            repeat,
            f.imu.len()
        );
    }

    let dir = std::env::temp_dir().join(format!("navfuse-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    write_logs(&dir, &f)?;
    let mut csv = Vec::new();
    let mut rss1 = 0;
    for _ in 0..repeat {
        let (_, r, rss) = child_replay(&dir, &[])?;
        csv.push(r);
        rss1 = rss1.max(rss);
    }
    println!(
        "  replay from CSV (heading unknown): median {:>10.0} IMU samples/s = {:.3} µs per sample (parsing included, no output)",
        median(csv.clone()),
        1e6 / median(csv)
    );
    // End to end as a user runs it: the flight's config with the true initial heading, the solution
    // CSV written at every IMU sample.
    let cfg_path = dir.join("given.toml");
    std::fs::write(&cfg_path, toml::to_string_pretty(&replay_cfg)?)?;
    let sol_path = dir.join("solution.csv");
    // Parsing and writing on threads of their own (the default), then all on the navigation
    // thread (`--single-thread`, one core's figure).
    for (label, extra) in [
        ("I/O threads", None),
        ("one thread", Some("--single-thread")),
    ] {
        let mut out_rates = Vec::new();
        for _ in 0..repeat {
            let mut args: Vec<&std::ffi::OsStr> = vec![
                "--config".as_ref(),
                cfg_path.as_os_str(),
                "--out".as_ref(),
                sol_path.as_os_str(),
            ];
            args.extend(extra.map(std::ffi::OsStr::new));
            let (_, r, _) = child_replay(&dir, &args)?;
            out_rates.push(r);
        }
        let m = median(out_rates);
        println!(
            "  replay from CSV (heading given), solution CSV at every sample, {label:<11}: median {m:>10.0} IMU samples/s = {:.3} µs per sample, {:.2}× the engine alone (the replay's config, {:.3} µs)",
            1e6 / m,
            engine_given / m,
            1e6 / engine_given
        );
    }
    // `navfuse post` (forward, backward, the smoothed CSV, SBET and smrmsg at every sample) on the
    // same logs and config.
    let mut post_rates = Vec::new();
    for _ in 0..repeat {
        let (r, _) = child_post(&dir, &cfg_path)?;
        post_rates.push(r);
    }
    let m = median(post_rates);
    println!(
        "  post from CSV (heading given), forward + backward + smoothed CSV, SBET and smrmsg at every sample: median {m:>10.0} IMU samples/s = {:.3} µs per sample, {:.2}× the engine alone",
        1e6 / m,
        engine_given / m
    );
    drop(f);
    let (_, f4) = bench_flight(LONG * seconds, 200.0)?;
    let dir4 = dir.join("x4");
    std::fs::create_dir_all(&dir4)?;
    write_logs(&dir4, &f4)?;
    let n4 = f4.imu.len();
    drop(f4);
    let (_, _, rss4) = child_replay(&dir4, &[])?;
    println!(
        "  peak memory of `navfuse replay`: {} KiB for {:.0} s, {} KiB for {:.0} s ({} samples): ratio {:.2}",
        rss1,
        seconds,
        rss4,
        LONG * seconds,
        n4,
        rss4 as f64 / rss1.max(1) as f64
    );
    std::fs::write(
        dir4.join("given.toml"),
        toml::to_string_pretty(&super::sim_cmd::config_for(&sc, Some(yaw_deg))?)?,
    )?;
    let (post_rate4, post_rss4) = child_post(&dir4, &dir4.join("given.toml"))?;
    println!(
        "  peak memory of `navfuse post` for {:.0} s: {} KiB ({:.0} MiB; {:.0} IMU samples/s)",
        LONG * seconds,
        post_rss4,
        post_rss4 as f64 / 1024.0,
        post_rate4
    );
    let _ = std::fs::remove_dir_all(&dir);
    println!(
        "  (this process peaked at {} KiB while generating the flights)",
        peak_rss_kib().unwrap_or(0)
    );
    Ok(())
}

/// CPU time (user + system) of a process [s], from /proc.
pub(super) fn cpu_s(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may contain spaces) in parentheses.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    let hz: f64 = std::process::Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse().ok())
        .unwrap_or(100.0);
    Some(ticks / hz)
}

fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
}

/// A scratch directory (`pty/` inside) and a free loopback port, with a `node.toml` for a node
/// `bench` reading `pty/imu` (navfuse frames, 200 Hz) and `pty/gnss`, listening on that port and
/// recording into `record_dir` (empty: no recording); `node_extra` goes into its `[node]` table.
pub(super) fn bench_node_setup(
    tag: &str,
    node_extra: &str,
    record_dir: &str,
) -> anyhow::Result<(std::path::PathBuf, u16)> {
    let dir = std::env::temp_dir().join(format!("navfuse-bench-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("pty"))?;
    let zport = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    std::fs::write(
        dir.join("node.toml"),
        format!(
            "[node]\nname = \"bench\"\n{node_extra}[[port]]\nname = \"imu\"\npath = \"pty/imu\"\nkind = \"imu\"\nprotocol = \"navfuse\"\nrate_hz = 200.0\n[[port]]\nname = \"gnss\"\npath = \"pty/gnss\"\nkind = \"gnss\"\n[zenoh]\nscouting = false\nlisten = [\"tcp/127.0.0.1:{zport}\"]\n[record]\ndir = \"{record_dir}\"\n"
        ),
    )?;
    Ok((dir, zport))
}

/// `navfuse run` (this executable) on the `node.toml` of [`bench_node_setup`], output discarded.
pub(super) fn spawn_bench_node(dir: &std::path::Path) -> anyhow::Result<std::process::Child> {
    Ok(std::process::Command::new(std::env::current_exe()?)
        .args(["run", "--config"])
        .arg(dir.join("node.toml"))
        .current_dir(dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()?)
}

/// A runtime with a Zenoh peer connected to the node on `zport` (retried until it listens) and
/// subscribed to `key`: every sample (arrival instant, key, payload) goes to `on`. Returns once
/// subscribed.
pub(super) fn node_subscriber(
    zport: u16,
    key: &'static str,
    mut on: impl FnMut(Instant, &str, &[u8]) + Send + 'static,
) -> anyhow::Result<tokio::runtime::Runtime> {
    use std::time::Duration;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    rt.spawn(async move {
        let session = navfuse::io::zenoh_io::connect_peer(
            &format!("tcp/127.0.0.1:{zport}"),
            Duration::from_millis(100),
        )
        .await;
        let Ok(sub) = session.declare_subscriber(key).await else {
            return;
        };
        let _ = ready_tx.send(());
        while let Ok(s) = sub.recv_async().await {
            on(
                Instant::now(),
                s.key_expr().as_str(),
                &s.payload().to_bytes(),
            );
        }
    });
    ready_rx
        .recv_timeout(Duration::from_secs(30))
        .map_err(|_| anyhow::anyhow!("no Zenoh session with the node"))?;
    Ok(rt)
}

/// `navfuse bench node`: a 200 Hz IMU and a 10 Hz receiver written in real time into pseudo-terminals,
/// a `navfuse run` child reading them, a Zenoh subscriber in this process. Latency: from the moment
/// the last byte of an IMU frame was written to the moment the pose it produced arrived.
pub fn bench_node(seconds: f64) -> anyhow::Result<()> {
    use navfuse::io::pty::FakePort;
    use navfuse_proto::Versioned;
    use std::sync::{Arc, Mutex};
    use std::time::Duration;
    if !(seconds >= 5.0 && seconds.is_finite()) {
        anyhow::bail!("--seconds must be ≥ 5");
    }
    let warmup = 5.0;
    let sc = survey_pattern(seconds + warmup + 2.0, 200.0)?;
    let f = sc.fly(1)?;
    let (dir, zport) = bench_node_setup("node", "", "")?;
    let mut child = spawn_bench_node(&dir)?;
    let pid = child.id();
    let mut imu = FakePort::create(&dir.join("pty/imu"))?;
    let mut gnss = FakePort::create(&dir.join("pty/gnss"))?;
    let recv: Arc<Mutex<Vec<(Instant, f64)>>> = Arc::new(Mutex::new(Vec::with_capacity(20_000)));
    let r2 = recv.clone();
    let rt = node_subscriber(zport, "navfuse/bench/pose", move |t, _, b| {
        if let Ok(p) = navfuse_proto::Pose::decode(b) {
            if let Ok(mut v) = r2.lock() {
                v.push((t, p.t_gps_s));
            }
        }
    })?;
    std::thread::sleep(Duration::from_millis(500));
    let mut writes: Vec<Instant> = Vec::with_capacity(f.imu.len());
    let t0 = Instant::now();
    let cpu0 = cpu_s(pid).unwrap_or(0.0);
    let mut rss_start = None;
    let (mut i, mut j) = (0, 0);
    let end = seconds + warmup;
    let mut t_cpu_start = None;
    let mut rss_series: Vec<(f64, u64)> = Vec::new();
    let mut next_rss_t = warmup;
    while i < f.imu.len() && f.imu[i].t_s < end {
        let ti = f.imu[i].t_s;
        let tj = f.gnss.get(j).map(|g| g.t_s + 0.05).unwrap_or(f64::INFINITY);
        let (t, is_imu) = if ti <= tj { (ti, true) } else { (tj, false) };
        let target = t0 + Duration::from_secs_f64(t);
        let now = Instant::now();
        if target > now {
            std::thread::sleep(target - now);
        }
        if is_imu {
            let frame = navfuse::sensors::synth::imu_frame(i as u32, &f.imu[i]);
            // Stamped just before the write (one syscall for the whole frame): a stamp taken after
            // it could follow the pose's arrival if this thread is preempted, and would understate
            // the latency; this way preemption can only overstate it.
            writes.push(Instant::now());
            imu.write_all(&frame)?;
            i += 1;
        } else {
            gnss.write_all(&navfuse::sensors::synth::nav_pvt(&f.gnss[j], 2381, 18, 14))?;
            j += 1;
        }
        if t_cpu_start.is_none() && t >= warmup {
            t_cpu_start = Some((Instant::now(), cpu_s(pid).unwrap_or(cpu0)));
            rss_start = rss_kib(pid);
        }
        // Sample the node's resident memory once per simulated minute, for the soak figure.
        if t >= next_rss_t {
            if let Some(r) = rss_kib(pid) {
                rss_series.push((t, r));
            }
            next_rss_t += 60.0;
        }
    }
    std::thread::sleep(Duration::from_millis(300));
    let (tc0, c0) = t_cpu_start.unwrap_or((t0, cpu0));
    let cpu = (cpu_s(pid).unwrap_or(c0) - c0) / tc0.elapsed().as_secs_f64();
    let rss_end = rss_kib(pid);
    if let Some(r) = rss_end {
        rss_series.push((end, r));
    }
    // The node publishes one last `degraded` pose on shutdown; it is not part of the latency figure.
    let t_stop = Instant::now();
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status();
    let _ = child.wait();
    drop(rt);
    let recv = recv.lock().map(|v| v.clone()).unwrap_or_default();
    let t_warm = t0 + Duration::from_secs_f64(warmup);
    // Pair each pose with the IMU frame it was computed from by its time of validity (the synthetic
    // receiver's GPS time of week equals the simulation time), not by arrival order, so a late pose
    // is never credited to a newer frame.
    let mut lat: Vec<f64> = Vec::new();
    let mut lat_at: Vec<(f64, f64)> = Vec::new();
    let mut unmatched = 0usize;
    // Poses that arrived before their frame's stamp (impossible unless the pairing is wrong).
    let mut early = 0usize;
    let mut unmatched_dt: Vec<f64> = Vec::new();
    for (r, t_gps) in recv.iter().filter(|(r, _)| *r > t_warm && *r < t_stop) {
        let k = f.imu[..writes.len()].partition_point(|s| s.t_s < *t_gps);
        let best = [k.saturating_sub(1), k]
            .into_iter()
            .filter(|&k| k < writes.len())
            .min_by(|&a, &b| {
                (f.imu[a].t_s - t_gps)
                    .abs()
                    .total_cmp(&(f.imu[b].t_s - t_gps).abs())
            });
        match best {
            Some(k) if (f.imu[k].t_s - t_gps).abs() < 1e-3 => {
                if writes[k] > *r {
                    early += 1;
                    continue;
                }
                let l = (*r - writes[k]).as_secs_f64() * 1e6;
                lat.push(l);
                lat_at.push(((*r - t0).as_secs_f64(), l));
            }
            Some(k) => {
                unmatched += 1;
                unmatched_dt.push((f.imu[k].t_s - t_gps).abs() * 1e3);
            }
            None => unmatched += 1,
        }
    }
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| {
        lat.get(((p * (lat.len().max(1) - 1) as f64).round()) as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    println!(
        "navfuse bench node: {seconds:.0} s of a 200 Hz IMU (navfuse frames) + 10 Hz u-blox NAV-PVT on pseudo-terminals → navfuse run → Zenoh (peer, tcp/127.0.0.1) → subscriber"
    );
    println!(
        "  latency, last IMU byte written → pose received: p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs over {} poses ({} IMU frames written after the {warmup:.0} s warm-up, {unmatched} poses not matched to a frame, {early} before their frame)",
        q(0.5),
        q(0.99),
        lat.last().copied().unwrap_or(f64::NAN),
        lat.len(),
        writes.iter().filter(|w| **w > t_warm).count()
    );
    if !unmatched_dt.is_empty() {
        unmatched_dt.sort_by(f64::total_cmp);
        println!(
            "  unmatched poses: time of validity {:.3} ms (median) to {:.3} ms (max) from the nearest frame",
            unmatched_dt[unmatched_dt.len() / 2],
            unmatched_dt[unmatched_dt.len() - 1]
        );
    }
    let slow: Vec<String> = lat_at
        .iter()
        .filter(|(_, l)| *l > 1000.0)
        .take(10)
        .map(|(t, l)| format!("{l:.0} µs at {:.1} s", t - warmup))
        .collect();
    println!(
        "  {} poses over 1 ms{}{}",
        lat.iter().filter(|l| **l > 1000.0).count(),
        if slow.is_empty() { "" } else { ": " },
        slow.join(", ")
    );
    println!(
        "  node CPU {:.2} % of one core; resident memory {} KiB after the warm-up, {} KiB at the end",
        100.0 * cpu,
        rss_start
            .map(|v| v.to_string())
            .unwrap_or_else(|| "?".into()),
        rss_end.map(|v| v.to_string()).unwrap_or_else(|| "?".into())
    );
    if rss_series.len() >= 2 {
        let min = rss_series.iter().map(|r| r.1).min().unwrap_or(0);
        let max = rss_series.iter().map(|r| r.1).max().unwrap_or(0);
        let series: Vec<String> = rss_series
            .iter()
            .map(|(t, r)| format!("{:.0}s:{r}", t - warmup))
            .collect();
        println!(
            "  resident memory sampled each minute: min {min} KiB, max {max} KiB (growth {} KiB): {}",
            max - min,
            series.join(" ")
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
