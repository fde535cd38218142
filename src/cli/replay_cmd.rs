//! `navfuse replay` and `navfuse compare`.

use super::files::{create, open, peak_rss_kib, read_truth};
use anyhow::Context;
use navfuse::config::Config;
use navfuse::eval::compare::{Comparer, Estimate};
use navfuse::eval::course::{CourseCheck, CourseCheckConfig};
use navfuse::eval::outage::OutageScorer;
use navfuse::nav::{Engine, Mode};
use navfuse::replay::{self, OutagePlan};
use navfuse::sensors::logs::{
    GnssLogReader, ImuLogReader, NavLogReader, REPORT_HEADER, solution_header, write_report_row,
    write_solution_row,
};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub struct ReplayArgs {
    pub imu: PathBuf,
    pub gnss: PathBuf,
    pub config: Option<PathBuf>,
    pub out: Option<PathBuf>,
    pub gnss_outages: Option<String>,
    pub reference: Option<PathBuf>,
    /// The point the reference describes.
    pub reference_point: super::ReferencePoint,
    pub json: bool,
    /// Write every measurement update report here (CSV).
    pub reports: Option<PathBuf>,
    /// Parsing and writing on the navigation thread (src/cli/pipeline.rs).
    pub single_thread: bool,
}

/// The solution CSV: written on this thread, or behind it on one of its own.
enum SolutionOut {
    Here(std::io::BufWriter<std::fs::File>),
    Behind(super::pipeline::WriteBehind),
}

/// When the solution left `align` and whether it fell back.
#[derive(Debug, Default, Serialize)]
struct ModeTrace {
    /// Time of the first solution out of mode `align` [s, filter time].
    first_aligned_s: Option<f64>,
    /// Switches align → nav/coast/degraded, and back to align (the monitor's fall-backs).
    aligned_switches: u64,
    fallbacks_to_align: u64,
    #[serde(skip)]
    last: Option<Mode>,
}

impl ModeTrace {
    fn push(&mut self, t_s: f64, m: Mode) {
        match (self.last, m) {
            (Some(Mode::Align) | None, m) if m != Mode::Align => {
                self.aligned_switches += 1;
                self.first_aligned_s.get_or_insert(t_s);
            }
            (Some(p), Mode::Align) if p != Mode::Align => self.fallbacks_to_align += 1,
            _ => {}
        }
        self.last = Some(m);
    }
}

#[derive(Serialize)]
struct ReplayOutput<'a> {
    summary: &'a replay::ReplaySummary,
    modes: &'a ModeTrace,
    wall_time_s: f64,
    imu_samples_per_s: f64,
    peak_rss_kib: Option<u64>,
    errors: Option<navfuse::eval::compare::ErrorReport>,
    /// The same errors over the epochs out of mode `align` only.
    errors_aligned: Option<navfuse::eval::compare::ErrorReport>,
    outages: Option<navfuse::eval::outage::OutageReport>,
    /// Yaw against the GNSS course on straight stretches (vehicles without sideslip).
    course: Option<navfuse::eval::course::CourseReport>,
    /// The noise scales in force at the end, and the measured vibration (white-noise densities²).
    noise_scales: navfuse::nav::adapt::NoiseScales,
    vibration: Option<navfuse::nav::adapt::Vibration>,
    /// The IMU latency applied at the end, its estimate, and the velocity time of validity in use.
    imu_latency_s: f64,
    imu_latency_estimate: Option<navfuse::nav::timing::TimeEstimate>,
    velocity_time_offset_s: f64,
    /// The calibration states at the end (`filter.time_offset_state`, `filter.lever_arm_state`).
    calibration: Option<CalibJson>,
}

#[derive(serde::Serialize)]
struct CalibJson {
    time_offset_s: f64,
    std_time_offset_s: f64,
    lever_arm_b_m: [f64; 3],
    std_lever_arm_m: [f64; 3],
}

impl From<navfuse::nav::CalibEstimate> for CalibJson {
    fn from(c: navfuse::nav::CalibEstimate) -> Self {
        CalibJson {
            time_offset_s: c.time_offset_s,
            std_time_offset_s: c.std_time_offset_s,
            lever_arm_b_m: c.lever_arm_b.into(),
            std_lever_arm_m: c.std_lever_arm_m.into(),
        }
    }
}

pub fn replay(a: ReplayArgs) -> anyhow::Result<()> {
    let cfg = match &a.config {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    };
    let ecfg = cfg.to_engine()?;
    let mut opts = cfg.replay_options()?;
    if let Some(s) = &a.gnss_outages {
        let plan = OutagePlan::parse(s).map_err(|e| anyhow::anyhow!("--gnss-outages: {e}"))?;
        // Resolve periodic windows up front (a quick pass over the GNSS log), so that the outage ends
        // can be scored while streaming.
        let (t_fast, t_end) = scan_gnss(
            &a.gnss,
            plan.speed_mps().unwrap_or(0.0),
            opts.gnss_time_offset_s,
        )?;
        opts.outages = Some(OutagePlan {
            periodic: None,
            windows: plan.resolve(t_fast, t_end),
        });
    }
    let imu =
        ImuLogReader::new(open(&a.imu)?).with_context(|| format!("reading {}", a.imu.display()))?;
    let imu: Box<dyn Iterator<Item = _>> = if a.single_thread {
        Box::new(imu)
    } else {
        Box::new(super::pipeline::read_ahead(imu))
    };
    let gnss = GnssLogReader::new(open(&a.gnss)?)
        .with_context(|| format!("reading {}", a.gnss.display()))?;
    let truth = match &a.reference {
        Some(p) => Some(read_truth(p)?.0),
        None => None,
    };
    let point = a.reference_point.offset_b(&cfg);
    let at = |s: &navfuse::nav::Solution| Estimate::at_point(s, point.as_ref());
    let mut cmp = truth.as_ref().map(|t| Comparer::new(t, 0.0));
    let mut cmp_aligned = truth.as_ref().map(|t| Comparer::new(t, 0.0));
    let mut modes = ModeTrace::default();
    let mut outage_scorer = match (&truth, &opts.outages) {
        (Some(t), Some(o)) => Some(OutageScorer::new(t, &o.windows)),
        _ => None,
    };
    let calib_cols = cfg.calibration_states();
    let mut writer = match &a.out {
        Some(p) => {
            let mut w = create(p)?;
            writeln!(w, "{}", solution_header(cfg.calibration_states()))?;
            Some(if a.single_thread {
                SolutionOut::Here(w)
            } else {
                SolutionOut::Behind(super::pipeline::WriteBehind::new(w, calib_cols))
            })
        }
        None => None,
    };
    let period = if cfg.output.rate_hz > 0.0 {
        1.0 / cfg.output.rate_hz
    } else {
        0.0
    };
    let mut next_out = f64::NEG_INFINITY;
    let mut write_err: Option<std::io::Error> = None;
    // The fixes stream through: only their courses are kept (a whole flight's fixes were 9 MB per
    // hour at 10 Hz, the replay's largest allocation).
    let fixes = GnssLogReader::new(open(&a.gnss)?)
        .with_context(|| format!("reading {}", a.gnss.display()))?
        .flatten()
        .map(|mut f| {
            f.t_s += opts.gnss_time_offset_s;
            f
        });
    let mut course = CourseCheck::new(
        fixes,
        ecfg.gnss.velocity_time_offset_s,
        CourseCheckConfig::default(),
    );
    if cfg.imu.is_none() {
        eprintln!("{}", navfuse::nav::imu_spec::DEFAULT_SPEC_NOTE);
    }
    let mut engine = Engine::new(ecfg);
    let t_wall = Instant::now();
    let mut rep_writer = match &a.reports {
        Some(p) => {
            let mut w = create(p)?;
            writeln!(w, "{REPORT_HEADER}")?;
            Some(w)
        }
        None => None,
    };
    let sum = replay::run(&mut engine, imu, gnss, &opts, |s, reps| {
        if let Some(w) = rep_writer.as_mut() {
            for r in reps {
                if let Err(e) = write_report_row(w, r, &s.noise) {
                    write_err.get_or_insert(e);
                }
            }
        }
        if let Some(w) = writer.as_mut() {
            if s.t_s >= next_out - 1e-9 {
                match w {
                    SolutionOut::Here(w) => {
                        if let Err(e) = write_solution_row(w, s, calib_cols) {
                            write_err.get_or_insert(e);
                        }
                    }
                    SolutionOut::Behind(w) => w.push(s),
                }
                next_out = if period > 0.0 { s.t_s + period } else { s.t_s };
            }
        }
        modes.push(s.t_s, s.mode);
        course.push(s.t_s, s.euler().2, s.mode);
        if let Some(c) = cmp.as_mut() {
            c.push(&at(s));
        }
        if let Some(c) = cmp_aligned.as_mut().filter(|_| s.mode != Mode::Align) {
            c.push(&at(s));
        }
        if let Some(o) = outage_scorer.as_mut() {
            o.push(&at(s), reps);
        }
    })?;
    if let Some(e) = write_err {
        return Err(e).context("writing the solution");
    }
    match writer {
        Some(SolutionOut::Here(mut w)) => w.flush().context("writing the solution")?,
        Some(SolutionOut::Behind(w)) => w.finish().context("writing the solution")?,
        None => {}
    }
    if let Some(mut w) = rep_writer {
        w.flush().context("writing the reports")?;
    }
    // After the last row is written: the time a user waits for the file.
    let wall = t_wall.elapsed().as_secs_f64();
    let errors = cmp.map(|c| c.finish());
    let errors_aligned = cmp_aligned.map(|c| c.finish());
    let outages = outage_scorer.map(|s| s.finish());
    let course = Some(course.finish()).filter(|c| c.epochs > 0);
    let rate = sum.engine.imu_samples as f64 / wall.max(1e-9);
    if a.json {
        let o = ReplayOutput {
            summary: &sum,
            modes: &modes,
            wall_time_s: wall,
            imu_samples_per_s: rate,
            peak_rss_kib: peak_rss_kib(),
            errors,
            errors_aligned,
            outages,
            course,
            noise_scales: engine.noise_scales(),
            vibration: engine.vibration(),
            imu_latency_s: engine.imu_latency().0,
            imu_latency_estimate: engine.imu_latency().1,
            velocity_time_offset_s: engine.velocity_time_offset_s(),
            calibration: engine.solution().and_then(|s| s.calib).map(CalibJson::from),
        };
        println!("{}", serde_json::to_string_pretty(&o)?);
        return Ok(());
    }
    let st = &sum.engine;
    println!(
        "replayed {:.1} s: {} IMU samples, {} GNSS fixes ({} withheld by the outage plan)",
        sum.duration_s(),
        st.imu_samples,
        sum.gnss_rows,
        sum.gnss_withheld
    );
    println!(
        "  GNSS updates: position {} accepted / {} rejected, velocity {} / {}; resets {}; zero-velocity {}; non-holonomic {} / {}",
        st.pos_accepted,
        st.pos_rejected,
        st.vel_accepted,
        st.vel_rejected,
        st.resets,
        st.zupt_accepted,
        st.nhc_accepted,
        st.nhc_rejected
    );
    println!(
        "  GNSS rejections: {} outlier(s) (one fix off), {} divergence(s) (fixes agreeing with each other, not the filter: covariance inflated); rejected position {:.1} %, velocity {:.1} %",
        st.outliers,
        st.divergences,
        pct(st.pos_rejected, st.pos_accepted + st.pos_rejected),
        pct(st.vel_rejected, st.vel_accepted + st.vel_rejected),
    );
    let sc = engine.noise_scales();
    println!(
        "  adaptation: covariance faded before {} update(s) (largest factor {:.1}); GNSS noise scales position {:.2} (max {:.2}), velocity {:.2} (max {:.2}); gyro noise scale from the heading audit {:.2} (max {:.2}, {} episodes; a straight's drift widened the vertical gyro bias {} time(s))",
        st.fadings,
        st.max_fading.max(1.0),
        sc.gnss_position,
        st.max_gnss_pos_scale,
        sc.gnss_velocity,
        st.max_gnss_vel_scale,
        sc.heading,
        st.max_heading_scale.max(1.0),
        st.heading_audits,
        st.heading_bias_floors
    );
    let (lat, lat_est) = engine.imu_latency();
    let fmt_est = |e: Option<navfuse::nav::timing::TimeEstimate>| match e {
        Some(e) => format!(
            "{:+.3} ± {:.3} s over {} epochs",
            e.value_s, e.sigma_s, e.epochs
        ),
        None => "not determined".into(),
    };
    println!(
        "  timing (estimated in flight): IMU latency applied {:+.3} s (estimate {}); GNSS velocity time of validity {:+.3} s (estimate {})",
        lat,
        fmt_est(lat_est),
        engine.velocity_time_offset_s(),
        fmt_est(engine.velocity_offset_estimate())
    );
    if engine.config().gnss.consider_correlated {
        let c = engine.gnss_correlated_var_ned_m2().map(f64::sqrt);
        println!(
            "  GNSS position error correlated over seconds (receiver's position against its velocity, lags 1–64 s; added to the published σ): σ N/E/D [{:.3}, {:.3}, {:.3}] m; velocity time of validity {:+.3} s off",
            c.x,
            c.y,
            c.z,
            engine.gnss_corr_velocity_offset_s()
        );
    }
    if let Some(c) = engine.solution().and_then(|s| s.calib) {
        let (l, sl) = (c.lever_arm_b, c.std_lever_arm_m);
        println!(
            "  calibration states at the end: GNSS time offset {:+.4} ± {:.4} s; lever arm [{:.3}, {:.3}, {:.3}] ± [{:.3}, {:.3}, {:.3}] m",
            c.time_offset_s, c.std_time_offset_s, l.x, l.y, l.z, sl.x, sl.y, sl.z
        );
    }
    if let Some(v) = engine.vibration() {
        let g = v.q_gyro.map(|q| q.sqrt().to_degrees() * 60.0);
        let f = v.q_accel.map(|q| q.sqrt() * 60.0);
        println!(
            "  IMU white noise measured on the stream (last 10 s): gyro [{:.2}, {:.2}, {:.2}] °/√h, accel [{:.3}, {:.3}, {:.3}] m/s/√h",
            g[0], g[1], g[2], f[0], f[1], f[2]
        );
    }
    println!(
        "  rejected input: IMU {} (gaps {}, long {}), GNSS invalid {} stale {} future {}; re-initializations {}, starts in motion {}; malformed rows IMU {} GNSS {}",
        st.imu_rejected,
        st.imu_gaps,
        st.imu_long_gaps,
        st.gnss_invalid,
        st.gnss_stale,
        st.gnss_future,
        st.reinits,
        st.motion_starts,
        sum.bad_imu_rows,
        sum.bad_gnss_rows
    );
    for e in &sum.row_errors {
        println!("    {e}");
    }
    println!(
        "  {} solutions ({} non-finite); wall time {:.3} s, {:.0} IMU samples/s; peak RSS {} KiB",
        sum.solutions,
        sum.non_finite_solutions,
        wall,
        rate,
        peak_rss_kib()
            .map(|v| v.to_string())
            .unwrap_or_else(|| "?".into())
    );
    match modes.first_aligned_s {
        Some(t) => println!(
            "  mode align → nav at {:.2} s ({:.2} s after the start); {} switch(es) out of align, {} fall-back(s) to align",
            t,
            t - sum.first_t_s.unwrap_or(t),
            modes.aligned_switches,
            modes.fallbacks_to_align
        ),
        None => println!(
            "  mode stayed align: no heading was found (the flight never turned or accelerated enough)"
        ),
    }
    if let Some(e) = &errors {
        println!(
            "errors against {}:",
            a.reference.as_ref().expect("with truth").display()
        );
        print!("{}", e.to_text());
    }
    if let (Some(e), Some(_)) = (&errors_aligned, modes.first_aligned_s) {
        println!(
            "  once aligned (mode ≠ align, {} epochs): yaw RMS {:.3}° max {:.3}°, horizontal RMS {:.3} m",
            e.epochs, e.yaw_deg.rms, e.yaw_deg.max, e.horizontal_m.rms
        );
    }
    if let Some(o) = &outages {
        print!("{}", o.to_text());
    }
    if let Some(c) = &course {
        print!("{}", c.to_text());
    }
    Ok(())
}

/// The first GNSS epoch faster than `speed` and the last epoch of a GNSS log (on the filter's time base).
fn scan_gnss(path: &Path, speed: f64, offset_s: f64) -> anyhow::Result<(Option<f64>, f64)> {
    let r =
        GnssLogReader::new(open(path)?).with_context(|| format!("reading {}", path.display()))?;
    Ok(replay::scan_gnss_span(r, speed, offset_s))
}

pub fn compare(solution: &Path, truth: &Path, skip: f64, json: bool) -> anyhow::Result<()> {
    let (truth_t, _) = read_truth(truth)?;
    let mut c = Comparer::new(&truth_t, skip);
    let r = NavLogReader::new(open(solution)?)
        .with_context(|| format!("reading {}", solution.display()))?;
    let mut bad = 0u64;
    for rec in r {
        match rec {
            Ok(x) => {
                c.push(&Estimate::from(&x));
            }
            Err(e) => {
                bad += 1;
                if bad <= 3 {
                    eprintln!("{}: {e} (row skipped)", solution.display());
                }
            }
        }
    }
    let rep = c.finish();
    if json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        print!("{}", rep.to_text());
        if bad > 0 {
            println!("  malformed solution rows skipped: {bad}");
        }
    }
    Ok(())
}

fn pct(n: u64, total: u64) -> f64 {
    if total == 0 {
        0.0
    } else {
        100.0 * n as f64 / total as f64
    }
}
