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
