//! The filter on the real recordings in ../shared/data/flights (a car drive and a handheld walk, MEMS IMU
//! + u-blox RTK), with the shipped configs of config/flights/.
//!
//! The references are the receivers' own RTK fixes: good truth for dead reckoning through GNSS outages
//! (the data author's evaluation: 15 s windows every 60 s), not an independent check of the GNSS-aided
//! solution.

use navfuse::config::Config;
use navfuse::eval::compare::{Comparer, Estimate, Truth};
use navfuse::eval::outage::OutageScorer;
use navfuse::nav::Engine;
use navfuse::replay::{self, OutagePlan};
use navfuse::sensors::logs::{GnssLogReader, ImuLogReader, NavLogReader};
use std::fs::File;
use std::io::BufReader;
use std::path::PathBuf;

fn flight_dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/flights")
        .join(name);
    assert!(
        d.join("imu.csv").exists(),
        "the real recordings are missing: expected {} (CI has ../shared beside the repository)",
        d.display()
    );
    d
}

fn open(p: PathBuf) -> BufReader<File> {
    BufReader::new(File::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
}

struct Run {
    sum: replay::ReplaySummary,
    errors: navfuse::eval::compare::ErrorReport,
    outages: Option<navfuse::eval::outage::OutageReport>,
}

fn run(name: &str, outages: Option<&str>) -> Run {
    let d = flight_dir(name);
    let cfg_path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("config/flights/{name}.toml"));
    let cfg = Config::load(&cfg_path).unwrap();
    let mut opts = cfg.replay_options().unwrap();
    if let Some(plan) = outages {
        let plan = OutagePlan::parse(plan).unwrap();
        let (fast, end) = replay::scan_gnss_span(
            GnssLogReader::new(open(d.join("gnss.csv"))).unwrap(),
            plan.speed_mps().unwrap_or(0.0),
            opts.gnss_time_offset_s,
        );
        opts.outages = Some(OutagePlan {
            periodic: None,
            windows: plan.resolve(fast, end),
        });
    }
    let truth = Truth::new(
        NavLogReader::new(open(d.join("reference.csv")))
            .unwrap()
            .map(|r| r.unwrap())
            .collect(),
    );
    let mut cmp = Comparer::new(&truth, 0.0);
    let mut scorer = opts
        .outages
        .as_ref()
        .map(|o| OutageScorer::new(&truth, &o.windows));
    let mut engine = Engine::new(cfg.to_engine().unwrap());
    let sum = replay::run(
        &mut engine,
        ImuLogReader::new(open(d.join("imu.csv"))).unwrap(),
        GnssLogReader::new(open(d.join("gnss.csv"))).unwrap(),
        &opts,
        |s, _| {
            let e = Estimate::from(s);
            cmp.push(&e);
            if let Some(o) = scorer.as_mut() {
                o.push(&e);
            }
        },
    )
    .unwrap();
    Run {
        sum,
        errors: cmp.finish(),
        outages: scorer.map(|s| s.finish()),
    }
}

#[test]
fn drive_with_gnss_tracks_the_rtk_reference_without_nan_or_divergence() {
    let r = run("rtklibexplorer-drive-0708", None);
    let st = &r.sum.engine;
    println!("drive: {st:?}\n{}", r.errors.to_text());
    assert_eq!(r.sum.non_finite_solutions, 0);
    assert_eq!(r.errors.non_finite, 0);
    assert_eq!(
        st.resets, 0,
        "no reset: the filter never lost GNSS agreement"
    );
    assert!(st.pos_rejected * 100 <= st.pos_accepted, "{st:?}");
    assert!(
        r.errors.horizontal_m.rms < 0.3,
        "{}",
        r.errors.horizontal_m.rms
    );
    assert!(
        r.errors.within_3sigma_north.fraction > 0.95 && r.errors.within_3sigma_east.fraction > 0.95
    );
}

#[test]
fn drive_dead_reckons_through_15_s_outages_every_60_s() {
    // The data author's evaluation, and the KF-GINS anchor (14.2 m mean, 35.5 m max on these windows).
    let r = run(
        "rtklibexplorer-drive-0708",
        Some("period=60,length=15,speed=3"),
    );
    let o = r.outages.unwrap();
    print!("{}", o.to_text());
    assert_eq!(
        o.windows.len(),
        8,
        "windows at 60, 120, … 480 s after the first epoch faster than 3 m/s"
    );
    assert_eq!(o.unscored, 0);
    assert!(o.mean_horizontal_m < 7.0, "mean {} m", o.mean_horizontal_m);
    assert!(o.max_horizontal_m < 18.0, "max {} m", o.max_horizontal_m);
    assert_eq!(r.sum.non_finite_solutions, 0);
}

#[test]
fn walk_finishes_without_nan_or_divergence() {
    let r = run("rtklibexplorer-walk-0827", None);
    println!("walk: {:?}\n{}", r.sum.engine, r.errors.to_text());
    assert_eq!(r.sum.non_finite_solutions, 0);
    assert_eq!(r.sum.engine.resets, 0);
    assert!(r.errors.epochs > 5000);
    assert!(
        r.errors.horizontal_m.max < 1.0,
        "{}",
        r.errors.horizontal_m.max
    );
}

/// Solutions at their IMU times: (t, yaw, σ_yaw, mode, vertical rate from the corrected gyros).
fn yaw_history(name: &str) -> Vec<(f64, f64, f64, navfuse::nav::Mode, f64)> {
    let d = flight_dir(name);
    let cfg = Config::load(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("config/flights/{name}.toml")),
    )
    .unwrap();
    assert!(
        matches!(
            cfg.to_engine().unwrap().init.method,
            navfuse::nav::engine::InitMethod::Level(navfuse::nav::engine::YawInit::Unknown(_))
        ),
        "the flight configs start with the heading unknown"
    );
    let opts = cfg.replay_options().unwrap();
    let mut engine = Engine::new(cfg.to_engine().unwrap());
    let mut out = Vec::new();
    replay::run(
        &mut engine,
        ImuLogReader::new(open(d.join("imu.csv"))).unwrap(),
        GnssLogReader::new(open(d.join("gnss.csv"))).unwrap(),
        &opts,
        |s, _| {
            let (_, _, yaw) = s.euler();
            let rate = (s.q_nb * s.omega_ib_b).z;
            out.push((s.t_s, yaw, s.std_euler_rad.z, s.mode, rate));
        },
    )
    .unwrap();
    out
}

fn wrap(a: f64) -> f64 {
    navfuse::nav::rotation::wrap_pi(a)
}

#[test]
fn drive_aligns_from_an_unknown_heading_and_agrees_with_the_course() {
    let name = "rtklibexplorer-drive-0708";
    let hist = yaw_history(name);
    let fixes: Vec<_> = GnssLogReader::new(open(flight_dir(name).join("gnss.csv")))
        .unwrap()
        .map(|f| f.unwrap())
        .collect();
    let t_gnss0 = fixes[0].t_s;
    // The first stop of the car is 200 s after the first GNSS epoch: "the first drive" ends there.
    let t_nav = hist
        .iter()
        .find(|h| h.3 == navfuse::nav::Mode::Nav)
        .map(|h| h.0)
        .expect("reaches nav");
    println!(
        "mode nav at {:.1} s after the first GNSS epoch",
        t_nav - t_gnss0
    );
    assert!(t_nav - t_gnss0 < 200.0);
    // Straight stretches above 5 m/s after that: the course over ±1 s changes by less than 2°.
    // The receiver's velocity describes the motion 0.125 s before its stamp (config/flights/…).
    let course = |i: usize| {
        fixes[i]
            .v_n
            .map(|v| (v.y.atan2(v.x), (v.x * v.x + v.y * v.y).sqrt()))
    };
    let mut diffs = Vec::new();
    let mut signed = Vec::new();
    let mut j = 0;
    for (i, fix) in fixes.iter().enumerate().take(fixes.len() - 4).skip(4) {
        let (Some((c, v)), Some((c0, _)), Some((c1, _))) =
            (course(i), course(i - 4), course(i + 4))
        else {
            continue;
        };
        let t = fix.t_s - 0.125;
        if v < 5.0 || t < t_nav || wrap(c1 - c0).abs() > 2f64.to_radians() {
            continue;
        }
        while j + 1 < hist.len() && hist[j + 1].0 <= t {
            j += 1;
        }
        diffs.push(wrap(hist[j].1 - c).abs().to_degrees());
        signed.push(wrap(hist[j].1 - c).to_degrees());
    }
    signed.sort_by(f64::total_cmp);
    println!(
        "signed yaw − course: median {:+.2}°",
        signed[signed.len() / 2]
    );
    diffs.sort_by(f64::total_cmp);
    let med = diffs[diffs.len() / 2];
    let p95 = diffs[(0.95 * (diffs.len() - 1) as f64) as usize];
    println!(
        "yaw − course on {} straight epochs above 5 m/s: median {med:.2}°, p95 {p95:.2}°",
        diffs.len()
    );
    assert!(diffs.len() > 200);
    assert!(med <= 1.0, "median {med}");
    assert!(p95 <= 3.0, "p95 {p95}");
}

#[test]
fn walk_never_reports_a_confident_wrong_heading() {
    // No attitude reference exists. The reference here is the filter's final heading carried backwards
    // through the bias-corrected gyro rate (relative heading over 2 minutes from a MEMS gyro whose
    // bias the filter estimated: good to a degree or two). It catches a heading that was confidently
    // wrong and corrected later; it cannot catch one wrong from start to end.
    let hist = yaw_history("rtklibexplorer-walk-0827");
    let n = hist.len();
    let mut reference = vec![0.0; n];
    reference[n - 1] = hist[n - 1].1;
    for k in (0..n - 1).rev() {
        let dt = hist[k + 1].0 - hist[k].0;
        reference[k] = wrap(reference[k + 1] - hist[k + 1].4 * dt);
    }
    let mut confident = 0;
    let mut confident_wrong = 0;
    let mut worst: f64 = 0.0;
    for (k, h) in hist.iter().enumerate() {
        let err = wrap(h.1 - reference[k]).abs().to_degrees();
        if h.2.to_degrees() < 2.0 {
            confident += 1;
            worst = worst.max(err);
            if err > 5.0 {
                confident_wrong += 1;
            }
        }
    }
    println!(
        "walk: {confident} of {n} epochs with σ_yaw < 2°; the largest error among them {worst:.2}°"
    );
    assert_eq!(confident_wrong, 0, "epochs with σ < 2° and an error > 5°");
}
