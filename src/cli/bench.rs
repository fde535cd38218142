//! `navfuse bench`: replay throughput and memory, printed as figures (medians of repeated runs).
//!
//! 1. The engine alone on an in-memory flight (200 Hz IMU, 10 Hz GNSS, 15 states), as the design
//!    target states it.
//!    Once with the heading given, once unknown (the GSF bank aligns it, then keeps monitoring).
//! 2. The full replay from CSV files (parsing included, no solution written).
//! 3. Peak memory of `navfuse replay` on a log and on one four times as long, each in a child process.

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

/// Runs `navfuse replay --json` in a child process and returns (wall s, samples/s, peak RSS KiB).
fn child_replay(dir: &Path) -> anyhow::Result<(f64, f64, u64)> {
    let exe = std::env::current_exe()?;
    let out = std::process::Command::new(exe)
        .args(["replay", "--json", "--imu"])
        .arg(dir.join("imu.csv"))
        .arg("--gnss")
        .arg(dir.join("gnss.csv"))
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

pub fn bench(seconds: f64, repeat: usize) -> anyhow::Result<()> {
    let repeat = repeat.max(1);
    println!(
        "navfuse bench: {seconds:.0} s survey flight, IMU 200 Hz, GNSS 10 Hz, 15-state filter, mid-grade MEMS"
    );
    let (sc, f) = bench_flight(seconds, 200.0)?;
    let given = engine_config_for_sim(&f.traj, &ImuSpec::mems_mid_grade(), &sc.gnss, 5.0, 5.0, 1);
    let mut unknown = given;
    if let InitMethod::Level(y) = &mut unknown.init.method {
        *y = YawInit::Unknown(AlignConfig::default());
    }
    let t0 = f.traj.truth[0].t_s;
    for (label, cfg) in [("heading given", &given), ("heading unknown", &unknown)] {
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
        println!(
            "  engine, {label:<15}: median {:>10.0} IMU samples/s = {:.3} µs per sample  (min {:.0}, max {:.0}; {} runs of {} samples)",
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
        let (_, r, rss) = child_replay(&dir)?;
        csv.push(r);
        rss1 = rss1.max(rss);
    }
    println!(
        "  replay from CSV (heading unknown): median {:>10.0} IMU samples/s = {:.3} µs per sample (parsing included, no output)",
        median(csv.clone()),
        1e6 / median(csv)
    );
    drop(f);
    let (_, f4) = bench_flight(4.0 * seconds, 200.0)?;
    let dir4 = dir.join("x4");
    std::fs::create_dir_all(&dir4)?;
    write_logs(&dir4, &f4)?;
    let n4 = f4.imu.len();
    drop(f4);
    let (_, _, rss4) = child_replay(&dir4)?;
    println!(
        "  peak memory of `navfuse replay`: {} KiB for {:.0} s, {} KiB for {:.0} s ({} samples): ratio {:.2}",
        rss1,
        seconds,
        rss4,
        4.0 * seconds,
        n4,
        rss4 as f64 / rss1.max(1) as f64
    );
    let _ = std::fs::remove_dir_all(&dir);
    println!(
        "  (this process peaked at {} KiB while generating the flights)",
        peak_rss_kib().unwrap_or(0)
    );
    Ok(())
}
