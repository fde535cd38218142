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
    course: navfuse::eval::course::CourseReport,
    /// Every solution's heading and attitude.
    yaw: Vec<YawRow>,
}

fn run(name: &str, outages: Option<&str>) -> Run {
    run_with(name, &format!("config/flights/{name}.toml"), outages)
}

/// Replays flight `name` with the config file `cfg_rel` (relative to the repository).
fn run_with(name: &str, cfg_rel: &str, outages: Option<&str>) -> Run {
    let cfg_path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(cfg_rel);
    run_config(name, Config::load(&cfg_path).unwrap(), outages, None)
}

/// Replays flight `name` with a configuration, scored at the IMU or at `point_b` (the antenna).
fn run_config(
    name: &str,
    cfg: Config,
    outages: Option<&str>,
    point_b: Option<nalgebra::Vector3<f64>>,
) -> Run {
    let d = flight_dir(name);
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
    let ecfg = cfg.to_engine().unwrap();
    let fixes: Vec<_> = GnssLogReader::new(open(d.join("gnss.csv")))
        .unwrap()
        .flatten()
        .collect();
    let mut course = navfuse::eval::course::CourseCheck::new(
        &fixes,
        ecfg.gnss.velocity_time_offset_s,
        Default::default(),
    );
    let mut yaw = Vec::new();
    let mut engine = Engine::new(ecfg);
    let sum = replay::run(
        &mut engine,
        ImuLogReader::new(open(d.join("imu.csv"))).unwrap(),
        GnssLogReader::new(open(d.join("gnss.csv"))).unwrap(),
        &opts,
        |s, reps| {
            let e = Estimate::at_point(s, point_b.as_ref());
            cmp.push(&e);
            if let Some(o) = scorer.as_mut() {
                o.push(&e, reps);
            }
            let row = YawRow::of(s);
            course.push(s.t_s, row.yaw, s.mode);
            yaw.push(row);
        },
    )
    .unwrap();
    Run {
        sum,
        errors: cmp.finish(),
        outages: scorer.map(|s| s.finish()),
        course: course.finish(),
        yaw,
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
    // The data author's evaluation: 15 s windows every 60 s.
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
    // Scored before any information from the returning epoch (the returning velocity's time of validity
    // is 0.125 s before its stamp, inside the window). Measured 7.288 / 19.390 m at the windows'
    // ends, 7.346 / 19.390 m largest inside (KF-GINS tuned on this drive: 10.2 / 25.2 m at the ends).
    assert!(o.mean_horizontal_m < 7.6, "mean {} m", o.mean_horizontal_m);
    assert!(o.max_horizontal_m < 19.9, "max {} m", o.max_horizontal_m);
    assert!(o.mean_max_inside_m < 7.6 && o.max_max_inside_m < 19.9);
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
fn yaw_history(name: &str) -> Vec<YawRow> {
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
            out.push(YawRow::of(s));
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
        .find(|h| h.mode == navfuse::nav::Mode::Nav)
        .map(|h| h.t_s)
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
        while j + 1 < hist.len() && hist[j + 1].t_s <= t {
            j += 1;
        }
        diffs.push(wrap(hist[j].yaw - c).abs().to_degrees());
        signed.push(wrap(hist[j].yaw - c).to_degrees());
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

/// One solution's heading, with the attitude and bias-corrected body rate that carry the reference
/// of [`confident_wrong`] back in time.
#[derive(Debug, Clone, Copy)]
struct YawRow {
    t_s: f64,
    yaw: f64,
    std: f64,
    mode: navfuse::nav::Mode,
    lat_rad: f64,
    q_nb: nalgebra::UnitQuaternion<f64>,
    omega_b: nalgebra::Vector3<f64>,
}

impl YawRow {
    fn of(s: &navfuse::nav::Solution) -> YawRow {
        let (_, _, yaw) = s.euler();
        YawRow {
            t_s: s.t_s,
            yaw,
            std: s.std_euler_rad.z,
            mode: s.mode,
            lat_rad: s.pos.lat_rad,
            q_nb: s.q_nb,
            omega_b: s.omega_ib_b,
        }
    }
}

/// The filter's final attitude carried back through the bias-corrected gyro increments: the yaw of
/// every row (see [`confident_wrong`]).
fn carried_back_yaw(hist: &[YawRow]) -> Vec<f64> {
    use navfuse::nav::rotation::{euler_from_quat, quat_from_rotvec};
    let n = hist.len();
    // The transport rate of walking, driving or a survey flight is 1e−5 … 1e−6 of the Earth's.
    let lat = hist[n - 1].lat_rad;
    let w_ie_n = navfuse::nav::earth::OMEGA_IE * nalgebra::Vector3::new(lat.cos(), 0.0, -lat.sin());
    let mut q = hist[n - 1].q_nb;
    let mut reference = vec![0.0; n];
    reference[n - 1] = hist[n - 1].yaw;
    for k in (0..n - 1).rev() {
        let dt = hist[k + 1].t_s - hist[k].t_s;
        q = quat_from_rotvec(&(w_ie_n * dt)) * q * quat_from_rotvec(&(-hist[k + 1].omega_b * dt));
        reference[k] = euler_from_quat(&q).2;
    }
    reference
}

/// Epochs with σ_yaw < 2° and an error above 5° against the filter's final attitude carried
/// backwards through the bias-corrected gyro increments, q_k = exp(ω_ie·dt) ⊗ q_k+1 ⊗ exp(−ω_b·dt)
/// (the relative attitude over two minutes from a MEMS gyro whose bias the filter estimated: good to
/// a degree or two). The whole attitude, not the heading through the vertical rate alone: a walker
/// holds the IMU tilted, and in the walk's tight turns the vertical rate differs from the Euler yaw's
/// rate by a few per cent — over its dozens of full turns, degrees. It catches a heading that was
/// confidently wrong and corrected later; it cannot catch one wrong from start to end. (confident,
/// confident and wrong, largest error among the confident.)
fn confident_wrong(hist: &[YawRow]) -> (usize, usize, f64) {
    let reference = carried_back_yaw(hist);
    let mut confident = 0;
    let mut wrong = 0;
    let mut worst: f64 = 0.0;
    for (k, h) in hist.iter().enumerate() {
        let err = wrap(h.yaw - reference[k]).abs().to_degrees();
        if h.std.to_degrees() < 2.0 {
            confident += 1;
            worst = worst.max(err);
            if err > 5.0 {
                wrong += 1;
            }
        }
    }
    (confident, wrong, worst)
}

#[test]
fn the_carried_back_reference_reproduces_a_simulator_s_true_heading() {
    // The reference of `confident_wrong` checked where the truth is known: the s-turn flight (banked
    // turns) with the mid-grade MEMS, heading unknown at the start. Measured over every epoch out of
    // align, seeds 1–3: the carried-back attitude's yaw within 0.27° of the truth (the final heading's
    // own error and the bias residual included); the heading carried back through the vertical rate
    // (this file's reference before) off by up to 1.09°.
    use navfuse::eval::flight::{engine_config_for_sim, run_flight, truth_records};
    use navfuse::sim::Scenario;
    use navfuse::sim::scenario::simulate;
    let sc = Scenario::builtin("s-turns").unwrap();
    let traj = sc.trajectory().unwrap();
    let truth = truth_records(&traj);
    let (mut worst_q, mut worst_rate) = (0.0f64, 0.0f64);
    for seed in 1..=3 {
        let (imu, gnss) = simulate(&traj, &sc.imu_error_model().unwrap(), &sc.gnss, seed);
        let spec = navfuse::nav::imu_spec::ImuSpec::mems_mid_grade();
        let mut cfg = engine_config_for_sim(&traj, &spec, &sc.gnss, sc.still_s, 5.0, seed);
        cfg.init.method = navfuse::nav::engine::InitMethod::Level(
            navfuse::nav::engine::YawInit::Unknown(Default::default()),
        );
        let mut hist = Vec::new();
        run_flight(&cfg, traj.truth[0].t_s, &imu, &gnss, |s| {
            hist.push(YawRow::of(s))
        });
        let reference = carried_back_yaw(&hist);
        // The vertical-rate version, for comparison.
        let n = hist.len();
        let mut by_rate = vec![0.0; n];
        by_rate[n - 1] = hist[n - 1].yaw;
        for k in (0..n - 1).rev() {
            let dt = hist[k + 1].t_s - hist[k].t_s;
            by_rate[k] = wrap(by_rate[k + 1] - (hist[k + 1].q_nb * hist[k + 1].omega_b).z * dt);
        }
        for (k, h) in hist.iter().enumerate() {
            let Some(yaw_true) = truth
                .at(h.t_s, 0.05)
                .and_then(|r| r.euler_deg)
                .map(|e| e.z.to_radians())
            else {
                continue;
            };
            if h.mode == navfuse::nav::Mode::Align {
                continue;
            }
            worst_q = worst_q.max(wrap(reference[k] - yaw_true).abs().to_degrees());
            worst_rate = worst_rate.max(wrap(by_rate[k] - yaw_true).abs().to_degrees());
        }
    }
    println!(
        "carried-back reference against the truth: attitude {worst_q:.3}°, vertical rate {worst_rate:.3}°"
    );
    assert!(worst_q < 0.35, "{worst_q}°");
    assert!(worst_rate > 2.0 * worst_q, "{worst_rate}° {worst_q}°");
}

#[test]
fn walk_never_reports_a_confident_wrong_heading() {
    let hist = yaw_history("rtklibexplorer-walk-0827");
    let (confident, wrong, worst) = confident_wrong(&hist);
    println!(
        "walk: {confident} of {} epochs with σ_yaw < 2°; the largest error among them {worst:.2}°",
        hist.len()
    );
    // Measured: the largest error among the confident epochs 2.21°.
    assert_eq!(wrong, 0, "epochs with σ < 2° and an error > 5°");
    assert!(worst < 2.6, "largest confident error {worst}°");
}

/// The configurations a user really has (config/flights/user/): the installer's mounting and lever
/// arm only; + the IMU datasheet's noise and the data README's latency; + KF-GINS's default noise.
const DRIVE_USER_CONFIGS: [&str; 3] = [
    "config/flights/user/drive-installer.toml",
    "config/flights/user/drive-datasheet.toml",
    "config/flights/user/drive-kfgins-noise.toml",
];

#[test]
fn drive_with_the_settings_a_user_has_dead_reckons_through_outages_without_resets() {
    // 15 s outages every 60 s, scored on the largest horizontal error inside each window before any
    // information from the returning epoch (KF-GINS with its default noise: 13.7 / 33.9 m; tuned on
    // this drive: 10.2 / 25.2 m at the windows' ends). Measured here (mean / max of the largest error
    // inside, resets, yaw − course median / p95): installer 7.26 / 20.0 m, 0, 0.32° / 1.27°;
    // datasheet 8.27 / 20.2 m, 0, 0.56° / 1.33°; KF-GINS noise 8.03 / 20.2 m, 0, 0.32° / 0.85°
    // since the levelling's |f| − γ (+13.7 mg) widens KF-GINS's 2 mg accelerometer bias σ to the
    // 13.7 mg the drive shows (7.06 / 20.9 m, 0.40° / 1.29° with the 2 mg kept; 7.12 / 21.1 m,
    // 0.42° / 1.37° at an earlier stop) (before the latency's cost counted the epochs before τ_v was known: 7.58 / 20.4, 0.34° /
    // 1.44°; 8.49 / 20.2, 0.53° / 1.32°; 7.23 / 21.1, 0.42° / 1.47°; before the latency was applied
    // early and in step with the state: 8.88 / 20.5, 9.17 / 20.5,
    // 7.72 / 21.3 m; the installer's yaw − course 0.84° / 2.56°; before this work: 118.6 / 172.2,
    // 128.9 / 184.2, 100.5 / 164.9 m with 62–71 resets).
    let limits = [
        (7.6, 20.5, 0.37, 1.4),
        (8.6, 20.6, 0.62, 1.45),
        (8.4, 20.7, 0.37, 1.0),
    ];
    for (cfg, (mean_lim, max_lim, med_lim, p95_lim)) in DRIVE_USER_CONFIGS.iter().zip(limits) {
        let r = run_with(
            "rtklibexplorer-drive-0708",
            cfg,
            Some("period=60,length=15,speed=3"),
        );
        let o = r.outages.unwrap();
        let st = &r.sum.engine;
        println!(
            "{cfg}: largest inside mean {:.2} m, max {:.2} m; resets {}, divergences {}, fadings {}; rejected position {} of {}; yaw − course median {:.2}°, p95 {:.2}° ({} epochs)",
            o.mean_max_inside_m,
            o.max_max_inside_m,
            st.resets,
            st.divergences,
            st.fadings,
            st.pos_rejected,
            st.pos_rejected + st.pos_accepted,
            r.course.median_abs_deg,
            r.course.p95_abs_deg,
            r.course.epochs
        );
        assert_eq!(o.windows.len(), 8);
        assert_eq!(r.sum.non_finite_solutions, 0);
        assert!(st.resets <= 2, "{cfg}: {st:?}");
        assert!(st.pos_rejected * 50 <= st.pos_accepted, "{cfg}: {st:?}");
        assert!(
            o.mean_max_inside_m < mean_lim,
            "{cfg}: mean {}",
            o.mean_max_inside_m
        );
        assert!(
            o.max_max_inside_m < max_lim,
            "{cfg}: max {}",
            o.max_max_inside_m
        );
        assert!(r.course.epochs > 800);
        assert!(r.course.median_abs_deg < med_lim, "{cfg}");
        assert!(r.course.p95_abs_deg < p95_lim, "{cfg}");
    }
}

#[test]
fn the_installer_config_s_sigma_is_consistent_when_scored_at_the_antenna_the_reference_describes() {
    // The reference is the receiver's RTK solution: the antenna's point, 5 cm from the IMU. Scored at
    // the IMU, the 5 cm show as errors against the RTK's 1 cm σ (measured: 58.0 % / 64.9 % of the
    // epochs within 3σ north / east); at the antenna 99.75 % / 99.69 %.
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(DRIVE_USER_CONFIGS[0]);
    let cfg = Config::load(&path).unwrap();
    let lever = nalgebra::Vector3::from(cfg.gnss.lever_arm_b_m);
    let outages = Some("period=60,length=15,speed=3");
    let imu = run_config("rtklibexplorer-drive-0708", cfg.clone(), outages, None).errors;
    let ant = run_config("rtklibexplorer-drive-0708", cfg, outages, Some(lever)).errors;
    let (n_i, e_i) = (
        imu.within_3sigma_north.fraction,
        imu.within_3sigma_east.fraction,
    );
    let (n_a, e_a) = (
        ant.within_3sigma_north.fraction,
        ant.within_3sigma_east.fraction,
    );
    println!(
        "within 3σ north / east: at the IMU {:.2} % / {:.2} %, at the antenna {:.2} % / {:.2} %",
        100.0 * n_i,
        100.0 * e_i,
        100.0 * n_a,
        100.0 * e_a
    );
    assert!(n_a > 0.994 && e_a > 0.985, "{n_a} {e_a}");
    assert!(n_i < 0.7 && e_i < 0.75, "{n_i} {e_i}");
}

#[test]
fn drive_as_a_car_dead_reckons_through_outages_to_metres() {
    // The same user configurations and the hand-made one, with the one thing every installer of a
    // car knows: it rolls without slipping (`[nhc] enabled = true`, its default σ, point and rate).
    // Measured (largest error inside the 8 windows, mean / max; yaw − course median / p95): hand-made
    // 1.22 / 1.83 m, 0.09° / 0.36°; installer 1.81 / 3.44 m, 0.11° / 0.42°; datasheet 1.85 / 4.04 m,
    // 0.12° / 0.43°; KF-GINS noise 1.84 / 3.39 m, 0.11° / 0.44°; 0 resets, no update refused.
    let cfgs = [
        (
            "config/flights/rtklibexplorer-drive-0708.toml",
            1.45,
            2.2,
            0.13,
            0.45,
        ),
        (DRIVE_USER_CONFIGS[0], 2.2, 4.2, 0.16, 0.52),
        (DRIVE_USER_CONFIGS[1], 2.2, 4.8, 0.16, 0.52),
        (DRIVE_USER_CONFIGS[2], 2.2, 4.1, 0.16, 0.52),
    ];
    for (cfg_rel, mean_lim, max_lim, med_lim, p95_lim) in cfgs {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(cfg_rel);
        let mut cfg = Config::load(&path).unwrap();
        cfg.nhc.enabled = true;
        let r = run_config(
            "rtklibexplorer-drive-0708",
            cfg,
            Some("period=60,length=15,speed=3"),
            None,
        );
        let o = r.outages.unwrap();
        let st = &r.sum.engine;
        println!(
            "{cfg_rel} + [nhc]: largest inside mean {:.2} m, max {:.2} m; resets {}; non-holonomic {} accepted, {} refused; yaw − course median {:.2}°, p95 {:.2}°",
            o.mean_max_inside_m,
            o.max_max_inside_m,
            st.resets,
            st.nhc_accepted,
            st.nhc_rejected,
            r.course.median_abs_deg,
            r.course.p95_abs_deg
        );
        assert_eq!(o.windows.len(), 8);
        assert_eq!(r.sum.non_finite_solutions, 0);
        assert_eq!(st.resets, 0, "{cfg_rel}");
        assert!(st.nhc_accepted > 2000, "{cfg_rel}: {st:?}");
        assert!(
            st.nhc_rejected * 100 <= st.nhc_accepted,
            "{cfg_rel}: {st:?}"
        );
        assert!(
            o.mean_max_inside_m < mean_lim,
            "{cfg_rel}: mean {}",
            o.mean_max_inside_m
        );
        assert!(
            o.max_max_inside_m < max_lim,
            "{cfg_rel}: max {}",
            o.max_max_inside_m
        );
        assert!(r.course.median_abs_deg < med_lim, "{cfg_rel}");
        assert!(r.course.p95_abs_deg < p95_lim, "{cfg_rel}");
    }
}

#[test]
fn walk_with_the_settings_a_user_has_never_reports_a_confident_wrong_heading() {
    // Measured (epochs with σ_yaw < 2° and more than 5° off; the largest error among the confident):
    // the default and the datasheet (which gets the default's bias terms) 0, 2.48°; KF-GINS noise 0,
    // 2.66° since its 2 mg accelerometer bias σ is widened to the walk's stationary |f| − γ (2.32°
    // with it kept; 2.57° and 2.26° while the audit averaged z without the scale in force; 2.78° and
    // 2.22° before the heading audit, which scales the gyro noise by up to 3 in
    // this walk's tight turns; before the position's R took the RTK-float stretch's correlated errors instead of
    // fading: 3.90° and 3.76°, and 5 398 instead of 12 126 confident epochs). Against the heading carried back through the vertical rate (this file's reference before,
    // off by degrees in the walk's tilted tight turns) the default and the datasheet showed 76.
    for (cfg, worst_lim) in [
        ("config/default.toml", 2.8),
        ("config/flights/user/walk-datasheet.toml", 2.8),
        ("config/flights/user/walk-kfgins-noise.toml", 2.9),
    ] {
        let r = run_with("rtklibexplorer-walk-0827", cfg, None);
        let (confident, wrong, worst) = confident_wrong(&r.yaw);
        println!(
            "{cfg}: {confident} of {} epochs with σ_yaw < 2°, {wrong} of them more than 5° wrong, the largest error among them {worst:.2}°; horizontal max {:.3} m; resets {}",
            r.yaw.len(),
            r.errors.horizontal_m.max,
            r.sum.engine.resets
        );
        assert_eq!(wrong, 0, "{cfg}: {wrong} epochs confidently wrong");
        assert!(worst < worst_lim, "{cfg}: largest confident error {worst}°");
        assert_eq!(r.sum.engine.resets, 0, "{cfg}");
        assert!(r.errors.horizontal_m.max < 0.2, "{cfg}");
    }
}

/// `navfuse calibrate` on one recording (with `base` as its starting config), returning the config it
/// wrote and its table.
fn calibrate_on(
    name: &str,
    base: Option<&str>,
    extra: &[&str],
    dir: &std::path::Path,
) -> (PathBuf, toml::Table) {
    let d = flight_dir(name);
    let out = dir.join(format!("{name}.toml"));
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_navfuse"));
    cmd.arg("calibrate")
        .arg("--imu")
        .arg(d.join("imu.csv"))
        .arg("--gnss")
        .arg(d.join("gnss.csv"))
        .arg("--out")
        .arg(&out)
        .arg("--report")
        .arg(dir.join(format!("{name}-report")))
        .args(extra);
    if let Some(b) = base {
        cmd.arg("--config")
            .arg(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(b));
    }
    let o = cmd.output().unwrap();
    println!("{}", String::from_utf8_lossy(&o.stdout));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(dir.join(format!("{name}-report/index.html")).is_file());
    let t: toml::Table = toml::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    (out, t)
}

#[test]
fn calibrate_from_the_installer_values_finds_the_drive_s_timing_and_holds_the_hand_made_accuracy() {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, t) = calibrate_on(
        "rtklibexplorer-drive-0708",
        Some("config/flights/user/drive-installer.toml"),
        &[],
        dir.path(),
    );
    let imu_offset = t["timing"]["imu_offset_s"].as_float().unwrap();
    let tov = t["gnss"]["velocity_time_offset_s"].as_float().unwrap();
    // Measured: latency 0.2623 ± 0.0034 s from the course of half-second position chords (from the
    // receiver velocity's course 0.2557 ± 0.0035 s; from one-epoch chords, the hand procedure's
    // 0.21–0.24, 0.214 ± 0.012 s), velocity −0.1275 s. The issue asks 0.225 ± 0.02, the hand value:
    // the heading against the course on straight stretches says otherwise (replayed with the latency
    // fixed: p95 of |yaw − course| 1.25° at 0.225 s, 0.66–0.69° at 0.256–0.265 s).
    println!("calibrated: imu_offset_s {imu_offset}, velocity_time_offset_s {tov}");
    assert!(
        (imu_offset + 0.2623).abs() < 0.003,
        "imu_offset_s {imu_offset}"
    );
    assert!((tov + 0.125).abs() < 0.01, "velocity_time_offset_s {tov}");
    // The installer's values are kept.
    assert_eq!(
        t["mounting"]["imu_rpy_deg"].as_array().unwrap()[1].as_float(),
        Some(-6.79)
    );
    let r = run_with(
        "rtklibexplorer-drive-0708",
        cfg.to_str().unwrap(),
        Some("period=60,length=15,speed=3"),
    );
    let o = r.outages.unwrap();
    // The latency was timed: the filter refines it as a state from a σ of 0.02 s.
    assert_eq!(t["filter"]["time_offset_state"].as_bool(), Some(true));
    assert_eq!(t["filter"]["time_offset_sigma_s"].as_float(), Some(0.02));
    // The refinement pass wrote the lever arm the filter's states saw (measured [+0.029, −0.008,
    // +0.023] m, σ 1.1 / 2.1 / 1.2 cm, where the installer wrote [0, −0.05, 0]).
    let lever: Vec<f64> = t["gnss"]["lever_arm_b_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_float().unwrap())
        .collect();
    println!("calibrated lever arm {lever:?}");
    assert!(lever.iter().all(|v| v.abs() < 0.1), "{lever:?}");
    // Measured: largest error inside the 8 windows mean 7.21 m, max 19.93 m (hand-made config
    // 7.35 / 19.39 m, installer only 7.26 / 20.01 m); yaw − course median 0.36°, p95 0.93°; 0 resets
    // (before the latency's cost counted the epochs before τ_v was known 7.31 / 20.15 m, 0.36° /
    // 0.94°; before the previous stop's time-offset changes 7.33 / 20.30 m, 0.35° / 1.01°).
    println!(
        "calibrated drive: largest inside mean {:.2} m, max {:.2} m; yaw − course median {:.2}°, p95 {:.2}°; resets {}",
        o.mean_max_inside_m,
        o.max_max_inside_m,
        r.course.median_abs_deg,
        r.course.p95_abs_deg,
        r.sum.engine.resets
    );
    assert_eq!(r.sum.non_finite_solutions, 0);
    assert_eq!(r.sum.engine.resets, 0);
    assert!(o.mean_max_inside_m < 7.6, "mean {}", o.mean_max_inside_m);
    assert!(o.max_max_inside_m < 20.8, "max {}", o.max_max_inside_m);
    assert!(r.course.median_abs_deg < 0.45, "{:?}", r.course);
    assert!(r.course.p95_abs_deg < 1.15, "{:?}", r.course);
}

#[test]
fn calibrate_finds_the_drive_s_mounting_from_the_course() {
    // GIVEN only the antenna's lever arm (no mounting: the IMU case is 6.8° pitched and 5.4° yawed
    // in the car by the installer's measure),
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("lever-only.toml");
    std::fs::write(&base, "[gnss]\nlever_arm_b_m = [0.0, -0.05, 0.0]\n").unwrap();
    // WHEN calibrate is told the car has no sideslip,
    let (cfg, t) = calibrate_on(
        "rtklibexplorer-drive-0708",
        Some(base.to_str().unwrap()),
        &["--mounting-from-course"],
        dir.path(),
    );
    let m: Vec<f64> = t["mounting"]["imu_rpy_deg"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_float().unwrap())
        .collect();
    let r = run_with(
        "rtklibexplorer-drive-0708",
        cfg.to_str().unwrap(),
        Some("period=60,length=15,speed=3"),
    );
    let o = r.outages.unwrap();
    println!(
        "mounting from the course {m:?} (installer [0, -6.79, 5.35]); outages largest inside mean {:.2} m, max {:.2} m; yaw − course median {:.2}°",
        o.mean_max_inside_m, o.max_max_inside_m, r.course.median_abs_deg
    );
    // THEN the pitch and yaw come back near the installer's (measured −6.845°, 5.656°: 0.06° and
    // 0.31° from the installer's; until this stop's delayed-velocity history and latency hand-over
    // −6.848°, 5.807° — the yaw is the filter's heading against the course, and moves with it;
    // −6.919° and 5.892° with the velocity-timed latency of 0.256 s),
    assert!((m[1] + 6.845).abs() < 0.05, "{m:?}");
    assert!((m[2] - 5.656).abs() < 0.05, "{m:?}");
    // AND the drive navigates as with the installer's mounting (measured 7.32 / 20.23 m, before
    // 7.29 / 20.37 m; with the installer's mounting calibrated 7.33 / 20.30 m).
    assert_eq!(r.sum.engine.resets, 0);
    assert!(o.mean_max_inside_m < 7.55, "{o:?}");
    assert!(o.max_max_inside_m < 20.8, "{o:?}");
}

#[test]
fn calibrate_on_the_walk_gives_a_config_that_navigates_it() {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, t) = calibrate_on("rtklibexplorer-walk-0827", None, &[], dir.path());
    // At walking pace there is no course rate to time the IMU by (the latency needs 3 m/s): only the
    // velocity's time of validity is written (measured −0.134 s).
    assert!(
        t.get("timing")
            .is_none_or(|x| x.get("imu_offset_s").is_none())
    );
    // … and the time-offset state stays off (from a wide σ it wandered: 96 confidently wrong epochs).
    assert!(
        t.get("filter")
            .is_none_or(|x| x.get("time_offset_state").is_none())
    );
    let tov = t["gnss"]["velocity_time_offset_s"].as_float().unwrap();
    assert!((tov + 0.13).abs() < 0.015, "velocity_time_offset_s {tov}");
    let r = run_with("rtklibexplorer-walk-0827", cfg.to_str().unwrap(), None);
    let (confident, wrong, worst) = confident_wrong(&r.yaw);
    println!(
        "calibrated walk: {confident} of {} epochs with σ_yaw < 2°, {wrong} more than 5° wrong, largest {worst:.2}°; horizontal max {:.3} m; resets {}",
        r.yaw.len(),
        r.errors.horizontal_m.max,
        r.sum.engine.resets
    );
    // Measured: 0 epochs with σ_yaw < 2° and more than 5° off, the largest confident error 3.76°
    // (3.54° while the audit averaged z without the scale in force, 3.13–3.16° before the heading
    // audit; 3.80° before the position's R took the float stretch's correlated errors; against the
    // vertical-rate reference of before: 4.38°, and 76 epochs with the default config).
    assert_eq!(wrong, 0, "{wrong} epochs confidently wrong");
    assert!(worst < 4.1, "largest confident error {worst}°");
    assert_eq!(r.sum.engine.resets, 0);
    assert!(r.errors.horizontal_m.max < 0.2);
}

/// `navfuse post` on the drive with 15 s outages every 60 s: (smoothed largest error anywhere inside
/// the windows: mean, max; forward largest inside before the returning epoch: mean, max; share of
/// smoothed epochs within 3σ), and the output directory; `extra` arguments for `navfuse post`.
fn post_drive(cfg: &str, dir: &std::path::Path, extra: &[&str]) -> ([f64; 4], f64) {
    let d = flight_dir("rtklibexplorer-drive-0708");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_navfuse"))
        .arg("post")
        .arg("--config")
        .arg(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(cfg))
        .arg("--imu")
        .arg(d.join("imu.csv"))
        .arg("--gnss")
        .arg(d.join("gnss.csv"))
        .arg("--reference")
        .arg(d.join("reference.csv"))
        .args(["--gnss-outages", "period=60,length=15,speed=3"])
        .args(extra)
        .arg("--out")
        .arg(dir)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    println!("{cfg}:\n{out}");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let num_after = |line: &str, key: &str| -> f64 {
        let i = line.find(key).unwrap_or_else(|| panic!("{key} in {line}")) + key.len();
        line[i..]
            .trim_start()
            .split(|c: char| !(c.is_ascii_digit() || c == '.'))
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let l = out.lines().find(|l| l.starts_with("outages")).unwrap();
    let fwd = &l[..l.find("smoothed").unwrap()];
    let sm = &l[l.find("smoothed").unwrap()..];
    let figs = [
        num_after(sm, "inside mean"),
        num_after(sm, "max"),
        num_after(fwd, "inside mean"),
        num_after(fwd, "max"),
    ];
    let s3 = out.lines().find(|l| l.contains("within 3σ")).unwrap();
    (figs, num_after(s3, "smoothed σ:"))
}

#[test]
fn post_smooths_the_drive_s_outages_to_decimetres() {
    let dir = tempfile::tempdir().unwrap();
    // Measured: hand-made config smoothed 0.333 / 0.556 m (forward 7.346 / 19.390 m, identical to
    // `navfuse replay`), 99.3 % of smoothed epochs within 3σ.
    let (f, w3) = post_drive(
        "config/flights/rtklibexplorer-drive-0708.toml",
        dir.path(),
        &[],
    );
    assert!(f[0] < 0.40 && f[1] < 0.65, "{f:?}");
    assert!(
        (f[2] - 7.346).abs() < 0.01 && (f[3] - 19.390).abs() < 0.01,
        "{f:?}"
    );
    assert!(w3 > 98.0, "{w3} % within 3σ");
    // The outputs: one SBET record and one smrmsg record per solution row, in the documented order.
    let rows = std::fs::read_to_string(dir.path().join("smoothed.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    let sbet = navfuse::sensors::sbet::read_records(
        std::fs::File::open(dir.path().join("trajectory.sbet")).unwrap(),
    )
    .unwrap();
    assert_eq!(sbet.len(), rows);
    let smr = std::fs::metadata(dir.path().join("trajectory.smrmsg"))
        .unwrap()
        .len();
    assert_eq!(smr, rows as u64 * 80);
    let track: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("track.geojson")).unwrap())
            .unwrap();
    let geom = &track["features"][0]["geometry"];
    assert_eq!(geom["type"], "LineString");
    let pts = geom["coordinates"].as_array().unwrap();
    assert!(pts.len() > 500);
    // The KML: the same track (its first LineString), and one stretch per outage window.
    let kml = std::fs::read_to_string(dir.path().join("track.kml")).unwrap();
    let lines: Vec<&str> = kml
        .split("<coordinates>")
        .skip(1)
        .map(|s| s.split("</coordinates>").next().unwrap())
        .collect();
    assert_eq!(lines.len(), 1 + 8, "the track and the 8 outages");
    let first: Vec<Vec<f64>> = lines[0]
        .split(' ')
        .map(|p| p.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(first.len(), pts.len());
    for (k, g) in first.iter().zip(pts) {
        for i in 0..3 {
            assert!((k[i] - g[i].as_f64().unwrap()).abs() < 1e-9);
        }
    }
    // A 15 s outage at one point per second.
    assert!(
        lines[1..]
            .iter()
            .all(|l| (14..=16).contains(&l.split(' ').count()))
    );
    assert!(
        std::fs::read_to_string(dir.path().join("report.html"))
            .unwrap()
            .contains("<svg")
    );
    let r0 = &sbet[sbet.len() / 2];
    assert!((r0.lat_rad.to_degrees() - 40.1).abs() < 0.1, "{r0:?}");
    assert!((r0.lon_rad.to_degrees() + 105.15).abs() < 0.1, "{r0:?}");
    // Installer-only config, scored at the antenna the reference describes. Measured: smoothed
    // 0.451 / 0.901 m (forward 7.573 / 20.402 m), 96.6 % within 3σ (0.419 / 0.741 m before the
    // position's R was scaled, up to 1.11×, where its innovations were correlated and the velocity's
    // not: the forward solution the same to its printed digits, the covariance not; earlier 0.418 /
    // 0.742 m, forward 7.586 / 20.436 m, 94.8 % within 3σ), at the IMU 24.5 % (the 5 cm lever arm
    // against the 1 cm RTK σ). Before the latency was applied early and in step with the
    // state: smoothed 0.656 / 2.571 m.
    let dir2 = tempfile::tempdir().unwrap();
    let inst = "config/flights/user/drive-installer.toml";
    let (f, w3) = post_drive(inst, dir2.path(), &["--reference-point", "antenna"]);
    let (_, w3_imu) = post_drive(inst, dir2.path(), &[]);
    println!("installer: {f:?}, {w3} % within 3σ at the antenna, {w3_imu} % at the IMU");
    assert!(f[0] < 0.50 && f[1] < 0.95, "{f:?}");
    assert!(w3 > 93.5, "{w3} % within 3σ");
    assert!(w3_imu < 30.0, "{w3_imu} % within 3σ at the IMU");
}
