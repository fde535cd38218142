//! `navfuse calibrate`: identifies the sensors from one recorded flight (src/eval/calibrate.rs measures)
//! and writes a config whose comments say how each value was obtained; with `--report`, an HTML page
//! with the plots behind each value and the filter's innovation statistics before and after.

use super::files::open;
use anyhow::Context;
use navfuse::config::Config;
use navfuse::eval::allan::{GM_PEAK_ADEV, identify_pooled};
use navfuse::eval::calibrate::{CalibrateConfig, Calibration, calibrate};
use navfuse::eval::course::{CourseCheck, CourseCheckConfig, CourseReport};
use navfuse::nav::eskf::MeasKind;
use navfuse::nav::imu_spec::{DEFAULT_SPEC_CONFIG, PerAxis};
use navfuse::nav::mech::ImuIncrement;
use navfuse::nav::{Engine, GnssFix};
use navfuse::sensors::logs::{GnssLogReader, ImuLogReader, IncrementBuilder};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub struct CalibrateArgs {
    pub imu: PathBuf,
    pub gnss: PathBuf,
    pub config: Option<PathBuf>,
    pub out: PathBuf,
    pub report: Option<PathBuf>,
    /// Initial σ of the lever-arm states in the refinement pass [m].
    pub lever_arm_sigma_m: f64,
    /// Also write the mounting's yaw and pitch from the velocity's direction in the body frame (a
    /// vehicle without sideslip).
    pub mounting_from_course: bool,
}

/// A lever-arm axis is written when the refinement pass's σ for it is below this [m]: the filter
/// saw it (the other axes the motion did not show, e.g. the vertical one in level turns).
const MAX_LEVER_SIGMA_M: f64 = 0.03;

/// An estimate is written when its σ is below this (the filter's own threshold for using one, s).
const MAX_TIMING_SIGMA_S: f64 = 0.01;

fn read_imu(path: &Path, cfg: &Config) -> anyhow::Result<(Vec<ImuIncrement>, u64)> {
    let opts = cfg.replay_options()?;
    let mut b = IncrementBuilder::default();
    let (mut out, mut bad) = (Vec::new(), 0u64);
    for r in ImuLogReader::new(open(path)?).with_context(|| path.display().to_string())? {
        match r {
            // Raw stamps: the latency found replaces any configured IMU offset.
            Ok(rec) => out.extend(b.push(rec.transformed(0.0, &opts.c_bs))),
            Err(e) => {
                bad += 1;
                if bad <= 3 {
                    eprintln!("{}: {e} (row skipped)", path.display());
                }
            }
        }
    }
    // A log whose stamps go back (a logger restart) is cut into its increasing part.
    let before = out.len();
    let mut last = f64::NEG_INFINITY;
    out.retain(|i| {
        let ok = i.t_s > last;
        if ok {
            last = i.t_s;
        }
        ok
    });
    let dropped = (before - out.len()) as u64;
    Ok((out, bad + dropped))
}

fn read_gnss(path: &Path, cfg: &Config) -> anyhow::Result<(Vec<GnssFix>, u64)> {
    let opts = cfg.replay_options()?;
    let (mut out, mut bad) = (Vec::new(), 0u64);
    for r in GnssLogReader::new(open(path)?).with_context(|| path.display().to_string())? {
        match r {
            Ok(mut f) => {
                f.t_s += opts.gnss_time_offset_s;
                if out.last().is_none_or(|l: &GnssFix| f.t_s > l.t_s) {
                    out.push(f);
                } else {
                    bad += 1;
                }
            }
            Err(_) => bad += 1,
        }
    }
    Ok((out, bad))
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Three significant digits (the values are measurements, not exact numbers).
fn sig3(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let p = 10f64.powi(2 - x.abs().log10().floor() as i32);
    (x * p).round() / p
}

/// The values calibrate writes, with the comment lines that say where each came from.
struct Written {
    table: toml::Table,
    comments: BTreeMap<(String, String), Vec<String>>,
}

impl Written {
    fn set(&mut self, section: &str, key: &str, v: toml::Value, why: &[String]) {
        let t = self
            .table
            .entry(section)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let toml::Value::Table(t) = t {
            t.insert(key.into(), v);
        }
        self.comments
            .insert((section.into(), key.into()), why.to_vec());
    }
}

const RAD_S_TO_DEG_H: f64 = 180.0 / std::f64::consts::PI * 3600.0;

/// Decides the calibrated values (the procedure is the module doc's and the README's).
fn decide(base: &Config, base_table: toml::Table, cal: &Calibration) -> Written {
    let mut w = Written {
        table: base_table,
        comments: BTreeMap::new(),
    };
    let deg = 180.0 / std::f64::consts::PI;
    // [imu]: the base's datasheet keys, or the default spec's when the base has none (or another form).
    let mut imu = match &base.imu {
        Some(c) if c.vendor_table.is_none() && c.state_space.is_none() => c.clone(),
        _ => DEFAULT_SPEC_CONFIG,
    };
    let mut why: BTreeMap<&str, Vec<String>> = BTreeMap::new();
    if let Some(m) = &cal.moving {
        // The white noise the filter must carry in motion is what the sensor shows in motion
        // (vibration included): the median over the moving blocks, never below the static ARW.
        let stat = cal.allan.as_ref().map(|(_, _, t)| *t);
        let g: [f64; 3] = std::array::from_fn(|ax| {
            let s = stat.and_then(|t| t[ax].random_walk).unwrap_or(0.0);
            m.q_gyro_median[ax].sqrt().max(s) * deg * 60.0
        });
        let a: [f64; 3] = std::array::from_fn(|ax| {
            let s = stat.and_then(|t| t[3 + ax].random_walk).unwrap_or(0.0);
            m.q_accel_median[ax].sqrt().max(s) * 60.0
        });
        imu.gyro_arw_deg_per_sqrt_h = Some(PerAxis::Axes(g.map(sig3)));
        imu.accel_vrw_mps_per_sqrt_h = Some(PerAxis::Axes(a.map(sig3)));
        let p90g = m.q_gyro_p90.map(|q| sig3(q.sqrt() * deg * 60.0));
        let p90a = m.q_accel_p90.map(|q| sig3(q.sqrt() * 60.0));
        why.insert(
            "gyro_arw_deg_per_sqrt_h",
            vec![format!(
                "median over {} moving 1 s blocks of the second-difference density (vibration included); p90 {:?} °/√h",
                m.blocks, p90g
            )],
        );
        why.insert(
            "accel_vrw_mps_per_sqrt_h",
            vec![format!(
                "median over {} moving 1 s blocks, as the gyro's; p90 {:?} m/s/√h",
                m.blocks, p90a
            )],
        );
    }
    if !cal.statics.is_empty() {
        let total: f64 = cal.statics.iter().map(|s| s.duration_s()).sum();
        let gmax = cal
            .statics
            .iter()
            .flat_map(|s| s.gyro_mean_b.map(f64::abs))
            .fold(0.0, f64::max)
            * RAD_S_TO_DEG_H;
        let amax = cal
            .statics
            .iter()
            .map(|s| s.force_excess_mps2.abs())
            .fold(0.0, f64::max)
            / (1e-3 * navfuse::nav::imu_spec::G0);
        // One power-up shows one draw of the turn-on bias: it does not identify the σ for the next
        // power-up, and this one's is removed by levelling (`init.level_gyro_bias`). The prior σ is
        // kept unless the bias seen is more than 3 of it away, then it becomes a third of what was
        // seen (so that the next power-up's bias, if alike, is inside 3σ).
        let dg = DEFAULT_SPEC_CONFIG
            .gyro_bias_initial_deg_per_h
            .unwrap_or(360.0);
        let da = DEFAULT_SPEC_CONFIG.accel_bias_initial_mg.unwrap_or(20.0);
        let g_prior = imu.gyro_bias_initial_deg_per_h.unwrap_or(dg);
        let a_prior = imu.accel_bias_initial_mg.unwrap_or(da);
        let (g_init, a_init) = (g_prior.max(gmax / 3.0), a_prior.max(amax / 3.0));
        imu.gyro_bias_initial_deg_per_h = Some(sig3(g_init));
        imu.accel_bias_initial_mg = Some(sig3(a_init));
        let verdict = |v: f64, p: f64| {
            if v > p {
                "raised to a third of it".to_string()
            } else {
                format!("within 3σ of the prior {p}: kept")
            }
        };
        why.insert(
            "gyro_bias_initial_deg_per_h",
            vec![format!(
                "largest |mean rate| of {} stationary stretch(es) ({:.0} s, earth rate included): {:.1} °/h, {}",
                cal.statics.len(),
                total,
                gmax,
                verdict(g_init, g_prior)
            )],
        );
        why.insert(
            "accel_bias_initial_mg",
            vec![format!(
                "largest | |mean f| − normal gravity | at rest: {amax:.2} mg, {}",
                verdict(a_init, a_prior)
            )],
        );
    }
    if let Some((k, pts, _)) = &cal.allan {
        let s = &cal.statics[*k];
        // One value per sensor type, as the table has them: the fit to the axes' mean variance.
        let (g, a) = (
            identify_pooled(pts, &[0, 1, 2]),
            identify_pooled(pts, &[3, 4, 5]),
        );
        let (gb, gtau, ab, atau) = (
            g.bias_instability,
            g.tau_min_s,
            a.bias_instability,
            a.tau_min_s,
        );
        let from = format!(
            "the Allan deviation of the stationary stretch {:.1}–{:.1} s ({} points up to τ = {:.0} s)",
            s.t0_s,
            s.t1_s,
            pts.len(),
            pts.last().map(|p| p.tau_s).unwrap_or(0.0)
        );
        // A flat minimum read as a Gauss–Markov process (src/eval/allan.rs): σ = 0.664·B / 0.6174.
        if let (Some(b), Some(tau)) = (gb, gtau) {
            imu.gyro_bias_instability_deg_per_h =
                Some(sig3(b * 0.664 / GM_PEAK_ADEV * RAD_S_TO_DEG_H));
            imu.gyro_bias_corr_time_s = Some(sig3(tau / 1.89));
            why.insert(
                "gyro_bias_instability_deg_per_h",
                vec![format!("flat minimum of {from}")],
            );
        }
        if let (Some(b), Some(tau)) = (ab, atau) {
            imu.accel_bias_instability_mg = Some(sig3(
                b * 0.664 / GM_PEAK_ADEV / (1e-3 * navfuse::nav::imu_spec::G0),
            ));
            imu.accel_bias_corr_time_s = Some(sig3(tau / 1.89));
            why.insert(
                "accel_bias_instability_mg",
                vec![format!("flat minimum of {from}")],
            );
        }
    }
    // The bias processes: when neither the base nor the data gives one, the default spec's, so that
    // the biases may still move.
    if imu.gyro_bias_instability_deg_per_h.is_none()
        && imu.gyro_bias_rw_deg_per_h_per_sqrt_h.is_none()
    {
        imu.gyro_bias_instability_deg_per_h = DEFAULT_SPEC_CONFIG.gyro_bias_instability_deg_per_h;
        imu.gyro_bias_corr_time_s = DEFAULT_SPEC_CONFIG.gyro_bias_corr_time_s;
    }
    if imu.accel_bias_instability_mg.is_none() && imu.accel_bias_rw_mps2_per_sqrt_h.is_none() {
        imu.accel_bias_instability_mg = DEFAULT_SPEC_CONFIG.accel_bias_instability_mg;
        imu.accel_bias_corr_time_s = DEFAULT_SPEC_CONFIG.accel_bias_corr_time_s;
    }
    let imu_value = toml::Value::try_from(&imu).unwrap_or(toml::Value::Table(toml::Table::new()));
    w.table.insert("imu".into(), imu_value);
    let kept = match &base.imu {
        Some(c) if c.vendor_table.is_some() || c.state_space.is_some() => {
            "the base's vendor/state-space form is replaced by datasheet keys"
        }
        Some(_) => "other keys from the base config",
        None => "other keys from navfuse's default spec (the base had no [imu])",
    };
    if let toml::Value::Table(t) = &w.table["imu"] {
        for k in t.keys() {
            let c = why
                .get(k.as_str())
                .cloned()
                .unwrap_or_else(|| vec![kept.to_string()]);
            w.comments.insert(("imu".into(), k.clone()), c);
        }
    }
    let fmt_est = |e: &navfuse::nav::timing::TimeEstimate| {
        format!(
            "{:+.4} ± {:.4} s over {} epochs",
            e.value_s, e.sigma_s, e.epochs
        )
    };
    match cal.imu_latency {
        Some(l) if l.sigma_s <= MAX_TIMING_SIGMA_S => w.set(
            "timing",
            "imu_offset_s",
            toml::Value::Float((-l.value_s * 1e4).round() / 1e4),
            &[format!(
                "the IMU latency against GNSS: gyro vertical rate vs GNSS course rate, best lag {} (src/nav/timing.rs)",
                fmt_est(&l)
            )],
        ),
        Some(l) => eprintln!(
            "calibrate: IMU latency {} too uncertain to write (σ above {MAX_TIMING_SIGMA_S} s); the base's value is kept",
            fmt_est(&l)
        ),
        None => eprintln!(
            "calibrate: the IMU latency is not determined (not enough turning above 3 m/s); the base's value is kept"
        ),
    }
    match cal.velocity_offset {
        Some(v) if v.sigma_s <= MAX_TIMING_SIGMA_S => w.set(
            "gnss",
            "velocity_time_offset_s",
            toml::Value::Float((v.value_s * 1e4).round() / 1e4),
            &[format!(
                "the GNSS velocity's time of validity: reported velocity vs central differences of positions, {}",
                fmt_est(&v)
            )],
        ),
        Some(v) => eprintln!(
            "calibrate: velocity time of validity {} too uncertain to write; the base's value is kept",
            fmt_est(&v)
        ),
        None => eprintln!(
            "calibrate: the velocity time of validity is not determined (no accelerations with positions and velocities); the base's value is kept"
        ),
    }
    // What the correlation leaves (its σ, and a latency that moves with the receiver's load) the
    // filter refines in flight as a state (src/nav/eskf.rs, the calibration block) — only where the
    // motion timed the latency: at walking pace the state has little to see and, started wide,
    // wanders (the walk: 96 confidently wrong epochs with it from σ 0.1 s, 54 without).
    match cal.imu_latency.filter(|l| l.sigma_s <= MAX_TIMING_SIGMA_S) {
        Some(l) => {
            let sigma_dt = (3.0 * l.sigma_s).max(0.02);
            w.set(
                "filter",
                "time_offset_state",
                toml::Value::Boolean(true),
                &["refine the GNSS–IMU time offset in flight as a filter state (its σ is in the solution)".into()],
            );
            w.set(
                "filter",
                "time_offset_sigma_s",
                toml::Value::Float((sigma_dt * 1e4).round() / 1e4),
                &["its initial σ: three times the latency estimate's σ, at least 0.02 s".into()],
            );
        }
        None => eprintln!(
            "calibrate: the time-offset state is left off (the latency was not determined)"
        ),
    }
    w
}

/// The document: a header, then every table with the comment lines before each calibrated key.
fn render(w: &Written, header: &str) -> String {
    fn emit(
        out: &mut String,
        path: &str,
        t: &toml::Table,
        comments: &BTreeMap<(String, String), Vec<String>>,
    ) {
        let (subs, keys): (Vec<_>, Vec<_>) = t.iter().partition(|(_, v)| v.is_table());
        if !path.is_empty() && (!keys.is_empty() || subs.is_empty()) {
            let _ = writeln!(out, "\n[{path}]");
        }
        for (k, v) in keys {
            if let Some(c) = comments.get(&(path.to_string(), k.clone())) {
                for l in c {
                    let _ = writeln!(out, "# {l}");
                }
            }
            let _ = writeln!(out, "{k} = {v}");
        }
        for (k, v) in subs {
            if let toml::Value::Table(s) = v {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                emit(out, &p, s, comments);
            }
        }
    }
    let mut out = String::new();
    for l in header.lines() {
        let _ = writeln!(out, "# {l}");
    }
    emit(&mut out, "", &w.table, &w.comments);
    out
}

/// What the filter does with a config on this record (no outages): for the before/after comparison.
#[derive(Debug, Default, serde::Serialize)]
pub struct RunStats {
    pub pos_accepted: u64,
    pub pos_rejected: u64,
    pub vel_accepted: u64,
    pub vel_rejected: u64,
    pub resets: u64,
    pub divergences: u64,
    /// GNSS updates (position and velocity) with a finite NIS, and those inside the two-sided 95 %
    /// χ² interval of their dimension.
    pub nis_updates: u64,
    pub nis_inside_95: u64,
    /// NIS / dimension of every GNSS update (for the histogram).
    #[serde(skip)]
    pub nis_per_dof: Vec<f64>,
    /// NIS / its χ² median, position and velocity updates (1 in the median when the model fits).
    #[serde(skip)]
    pub nis_ratio: [Vec<f64>; 2],
    pub course: Option<CourseReport>,
    /// The calibration states at the end of the record, when the config has them.
    #[serde(skip)]
    pub calib: Option<navfuse::nav::CalibEstimate>,
    /// Direction of the velocity in the body frame (yaw, pitch above the body x–y plane) [rad] at
    /// navigating epochs faster than 5 m/s and turning slower than 2 °/s: for a vehicle without
    /// sideslip, the mounting's error.
    #[serde(skip)]
    pub v_body_dir: Vec<(f64, f64)>,
}

impl RunStats {
    pub fn nis_inside_fraction(&self) -> f64 {
        self.nis_inside_95 as f64 / (self.nis_updates.max(1)) as f64
    }

    /// Median NIS / χ² median of position (0) or velocity (1) updates: below 1, the innovations are
    /// smaller than the filter predicts (under-confident), above 1 larger.
    pub fn nis_median_ratio(&self, kind: usize) -> f64 {
        median(self.nis_ratio[kind].clone())
    }
}

pub fn run_stats(cfg: &Config, imu: &Path, gnss: &Path) -> anyhow::Result<RunStats> {
    use navfuse::nav::stats::chi2_quantile;
    let ecfg = cfg.to_engine()?;
    let opts = cfg.replay_options()?;
    let fixes: Vec<GnssFix> = read_gnss(gnss, cfg)?.0;
    let mut course = CourseCheck::new(
        &fixes,
        ecfg.gnss.velocity_time_offset_s,
        CourseCheckConfig::default(),
    );
    drop(fixes);
    let mut engine = Engine::new(ecfg);
    let bounds: Vec<(f64, f64)> = (1..=3)
        .map(|d| (chi2_quantile(d, 0.025), chi2_quantile(d, 0.975)))
        .collect();
    let medians: Vec<f64> = (1..=3).map(|d| chi2_quantile(d, 0.5)).collect();
    let mut st = RunStats::default();
    let sum = navfuse::replay::run(
        &mut engine,
        ImuLogReader::new(open(imu)?)?,
        GnssLogReader::new(open(gnss)?)?,
        &opts,
        |s, reps| {
            course.push(s.t_s, s.euler().2, s.mode);
            if s.calib.is_some() {
                st.calib = s.calib;
            }
            let speed = s.v_n.x.hypot(s.v_n.y);
            if s.mode == navfuse::nav::Mode::Nav
                && speed > 5.0
                && s.omega_ib_b.z.abs() < 2f64.to_radians()
            {
                let v_b = s.q_nb.inverse() * s.v_n;
                st.v_body_dir
                    .push((v_b.y.atan2(v_b.x), (-v_b.z).atan2(v_b.x.hypot(v_b.y))));
            }
            for r in reps {
                if !matches!(r.kind, MeasKind::GnssPosition | MeasKind::GnssVelocity)
                    || !r.nis.is_finite()
                    || r.dim == 0
                    || r.dim > 3
                {
                    continue;
                }
                st.nis_updates += 1;
                let (lo, hi) = bounds[r.dim - 1];
                if r.nis >= lo && r.nis <= hi {
                    st.nis_inside_95 += 1;
                }
                st.nis_per_dof.push(r.nis / r.dim as f64);
                let k = usize::from(r.kind == MeasKind::GnssVelocity);
                st.nis_ratio[k].push(r.nis / medians[r.dim - 1]);
            }
        },
    )?;
    let e = &sum.engine;
    st.pos_accepted = e.pos_accepted;
    st.pos_rejected = e.pos_rejected;
    st.vel_accepted = e.vel_accepted;
    st.vel_rejected = e.vel_rejected;
    st.resets = e.resets;
    st.divergences = e.divergences;
    st.course = Some(course.finish()).filter(|c| c.epochs > 0);
    Ok(st)
}

fn stats_text(name: &str, s: &RunStats) -> String {
    format!(
        "{name}: GNSS position {} accepted / {} rejected, velocity {} / {}; resets {}, divergences {}; NIS inside its 95 % χ² interval on {:.1} % of {} GNSS updates (median NIS / χ² median: position {:.2}, velocity {:.2}){}",
        s.pos_accepted,
        s.pos_rejected,
        s.vel_accepted,
        s.vel_rejected,
        s.resets,
        s.divergences,
        100.0 * s.nis_inside_fraction(),
        s.nis_updates,
        s.nis_median_ratio(0),
        s.nis_median_ratio(1),
        s.course
            .as_ref()
            .map(|c| format!(
                "; yaw − course median {:.2}°, p95 {:.2}°",
                c.median_abs_deg, c.p95_abs_deg
            ))
            .unwrap_or_default()
    )
}

pub fn run(a: CalibrateArgs) -> anyhow::Result<()> {
    let (base, base_table) = match &a.config {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            let t: toml::Table =
                toml::from_str(&text).with_context(|| format!("{}", p.display()))?;
            (Config::load(p)?, t)
        }
        None => (Config::default(), toml::Table::new()),
    };
    let (imu, bad_imu) = read_imu(&a.imu, &base)?;
    let (gnss, bad_gnss) = read_gnss(&a.gnss, &base)?;
    if imu.len() < 100 || gnss.len() < 10 {
        anyhow::bail!(
            "{} IMU samples and {} GNSS fixes: too few to calibrate from",
            imu.len(),
            gnss.len()
        );
    }
    let cal = calibrate(&imu, &gnss, &CalibrateConfig::default());
    print_summary(&cal, bad_imu, bad_gnss);
    let w = decide(&base, base_table, &cal);
    let header = format!(
        "Written by `navfuse calibrate` {} from\n  --imu {}\n  --gnss {}\n  base config: {}\n\
         Each measured value has a comment saying how it was obtained; everything else is the base's.\n\
         The filter keeps estimating the IMU latency and the velocity time of validity in flight.",
        env!("CARGO_PKG_VERSION"),
        a.imu.display(),
        a.gnss.display(),
        a.config
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "none (navfuse's defaults)".into())
    );
    let mut w = w;
    let doc = render(&w, &header);
    // What is written must load: a value that does not would only show at the next replay.
    let cal_cfg = Config::from_toml(&doc).context("the calibrated config does not load (a bug)")?;
    let v_dir = refine_lever_arm(&mut w, &cal_cfg, &a)?;
    if a.mounting_from_course {
        mounting_from_course(&mut w, &cal_cfg, &v_dir);
    }
    let doc = render(&w, &header);
    let cal_cfg = Config::from_toml(&doc).context("the calibrated config does not load (a bug)")?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&a.out, &doc).with_context(|| format!("cannot write {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    if let Some(dir) = &a.report {
        let before = run_stats(&base, &a.imu, &a.gnss)?;
        let after = run_stats(&cal_cfg, &a.imu, &a.gnss)?;
        println!("{}", stats_text("  before (base config)", &before));
        println!("{}", stats_text("  after (calibrated)  ", &after));
        super::calibrate_report::write(dir, &cal, &before, &after, &doc, &header)?;
        println!("wrote {}/index.html", dir.display());
    }
    Ok(())
}

/// The refinement pass: the filter runs over the record with the calibrated timing and noise and its
/// lever-arm (and time-offset) states on, from the base's lever arm with σ `--lever-arm-sigma`; each
/// axis whose σ ends below [`MAX_LEVER_SIGMA_M`] is written with the estimate, the others keep the
/// base's value (the motion did not show them).
fn refine_lever_arm(
    w: &mut Written,
    cal_cfg: &Config,
    a: &CalibrateArgs,
) -> anyhow::Result<Vec<(f64, f64)>> {
    if !(a.lever_arm_sigma_m.is_finite() && a.lever_arm_sigma_m > 0.0) {
        anyhow::bail!("--lever-arm-sigma must be > 0 m");
    }
    let mut cfg = cal_cfg.clone();
    cfg.filter.lever_arm_state = true;
    cfg.filter.lever_arm_sigma_m = a.lever_arm_sigma_m;
    cfg.filter.time_offset_state = true;
    // Wide: at constant speed a forward lever-arm error is a time offset (l_x / v), which the
    // correlation above read as latency; the filter re-splits them where the speed changes.
    cfg.filter.time_offset_sigma_s = 0.1;
    let st = run_stats(&cfg, &a.imu, &a.gnss)?;
    let Some(c) = st.calib else {
        eprintln!("calibrate: the refinement pass never navigated; the base's lever arm is kept");
        return Ok(st.v_body_dir);
    };
    let base = cal_cfg.gnss.lever_arm_b_m;
    let mut lever = base;
    let mut why = vec![format!(
        "the filter's lever-arm states over the whole record (refinement pass from the base's {base:?} with σ {} m; the time offset ended at {:+.4} ± {:.4} s):",
        a.lever_arm_sigma_m, c.time_offset_s, c.std_time_offset_s
    )];
    for (i, axis) in ["x (forward)", "y (right)", "z (down)"].iter().enumerate() {
        let (v, s) = (c.lever_arm_b[i], c.std_lever_arm_m[i]);
        if s < MAX_LEVER_SIGMA_M {
            lever[i] = (v * 1e3).round() / 1e3;
            why.push(format!("  {axis}: {v:+.3} ± {s:.3} m, written"));
        } else {
            why.push(format!(
                "  {axis}: {v:+.3} ± {s:.3} m — not shown by the motion (σ ≥ {MAX_LEVER_SIGMA_M} m): the base's {:+.3} m is kept",
                base[i]
            ));
        }
    }
    println!("lever arm: {}", why.join("\n"));
    w.set(
        "gnss",
        "lever_arm_b_m",
        toml::Value::Array(lever.iter().map(|v| toml::Value::Float(*v)).collect()),
        &why,
    );
    Ok(st.v_body_dir)
}

/// For a vehicle without sideslip the velocity points along the body x axis: its direction in the
/// filter's body frame on straight stretches (median over the epochs) is the mounting's yaw and pitch
/// error. The new mounting C_b's = C_b'b·C_bs, with b' the frame whose x axis is that direction
/// (C_bb' = R_z(yaw)·R_y(pitch)); the velocity does not show the roll, which changes only as the
/// composition's ZYX angles do. The lever arm and noise written before are in the base's body axes
/// (a few degrees apart).
fn mounting_from_course(w: &mut Written, cal_cfg: &Config, v_dir: &[(f64, f64)]) {
    use navfuse::nav::rotation::{euler_from_quat, quat_from_euler};
    if v_dir.len() < 500 {
        eprintln!(
            "calibrate: {} straight epochs above 5 m/s: too few for the mounting from the course; the base's is kept",
            v_dir.len()
        );
        return;
    }
    let yaw = median(v_dir.iter().map(|d| d.0).collect());
    let pitch = median(v_dir.iter().map(|d| d.1).collect());
    // The epochs' own spread (interquartile range / 1.349), for the comment: the epochs are
    // correlated, so the median's error is not this over √n.
    let spread = |k: usize| {
        let mut v: Vec<f64> = v_dir
            .iter()
            .map(|d| if k == 0 { d.0 } else { d.1 })
            .collect();
        v.sort_by(f64::total_cmp);
        (v[3 * v.len() / 4] - v[v.len() / 4]) / 1.349
    };
    let m = cal_cfg.mounting.imu_rpy_deg.map(f64::to_radians);
    let q_bs = quat_from_euler(m[0], m[1], m[2]);
    let q_bb2 = quat_from_euler(0.0, pitch, yaw);
    let (r, p, y) = euler_from_quat(&(q_bb2.inverse() * q_bs));
    let rpy = [r, p, y].map(|v| (v.to_degrees() * 1e3).round() / 1e3);
    println!(
        "mounting from the course: velocity in the body frame {:+.3}° yaw, {:+.3}° pitch over {} straight epochs → imu_rpy_deg {rpy:?}",
        yaw.to_degrees(),
        pitch.to_degrees(),
        v_dir.len()
    );
    w.set(
        "mounting",
        "imu_rpy_deg",
        toml::Value::Array(rpy.iter().map(|v| toml::Value::Float(*v)).collect()),
        &[format!(
            "the velocity's direction in the body frame, median of {} straight epochs above 5 m/s (a vehicle without sideslip): yaw {:+.3}°, pitch {:+.3}° (epoch spread {:.2}° / {:.2}°) from the base's {:?}; the velocity does not show the roll",
            v_dir.len(),
            yaw.to_degrees(),
            pitch.to_degrees(),
            spread(0).to_degrees(),
            spread(1).to_degrees(),
            cal_cfg.mounting.imu_rpy_deg
        )],
    );
}

fn print_summary(cal: &Calibration, bad_imu: u64, bad_gnss: u64) {
    println!(
        "{} IMU samples (median interval {:.4} s, {} rows skipped), {} GNSS fixes ({} skipped)",
        cal.imu_samples, cal.imu_dt_s, bad_imu, cal.gnss_fixes, bad_gnss
    );
    println!("stationary stretches: {}", cal.statics.len());
    for s in &cal.statics {
        println!(
            "  {:9.1} – {:9.1} s ({:5.1} s): gyro mean [{:+.1}, {:+.1}, {:+.1}] °/h, |f| − γ {:+.2} mg",
            s.t0_s,
            s.t1_s,
            s.duration_s(),
            s.gyro_mean_b[0] * RAD_S_TO_DEG_H,
            s.gyro_mean_b[1] * RAD_S_TO_DEG_H,
            s.gyro_mean_b[2] * RAD_S_TO_DEG_H,
            s.force_excess_mps2 / (1e-3 * navfuse::nav::imu_spec::G0)
        );
    }
    if let Some((_, _, t)) = &cal.allan {
        let g = |ch: usize| {
            t[ch]
                .random_walk
                .map(|v| format!("{:.3}", v.to_degrees() * 60.0))
                .unwrap_or("–".into())
        };
        let a = |ch: usize| {
            t[ch]
                .random_walk
                .map(|v| format!("{:.4}", v * 60.0))
                .unwrap_or("–".into())
        };
        println!(
            "  at rest (Allan, longest stretch): gyro ARW [{}, {}, {}] °/√h, accel VRW [{}, {}, {}] m/s/√h",
            g(0),
            g(1),
            g(2),
            a(3),
            a(4),
            a(5)
        );
    }
    if let Some(m) = &cal.moving {
        let g = m.q_gyro_median.map(|q| q.sqrt().to_degrees() * 60.0);
        let a = m.q_accel_median.map(|q| q.sqrt() * 60.0);
        println!(
            "moving ({} blocks): white noise median gyro [{:.2}, {:.2}, {:.2}] °/√h, accel [{:.3}, {:.3}, {:.3}] m/s/√h",
            m.blocks, g[0], g[1], g[2], a[0], a[1], a[2]
        );
    }
    let e = |x: &Option<navfuse::nav::timing::TimeEstimate>| match x {
        Some(e) => format!(
            "{:+.4} ± {:.4} s ({} epochs)",
            e.value_s, e.sigma_s, e.epochs
        ),
        None => "not determined".into(),
    };
    println!(
        "timing: IMU latency {} (imu_offset_s = −latency); GNSS velocity time of validity {}",
        e(&cal.imu_latency),
        e(&cal.velocity_offset)
    );
}
