//! `navfuse post`: the forward filter over a whole flight, then the Rauch–Tung–Striebel backward pass
//! (src/nav/smoother.rs); the smoothed and forward solutions as CSV and the smoothed one as SBET with
//! its smrmsg accuracy file (src/sensors/sbet.rs). Scores both against a reference when given.
//!
//! Passes: the forward filter (heading unknown: then a second one from the carried-back heading),
//! the backward pass, and an output pass over the last forward pass's solutions. What a pass leaves
//! for the next — the parsed IMU log, the forward solutions, the smoother's record — goes to scratch
//! files in the output directory (src/cli/spill.rs), so that memory stays flat over the flight; the
//! outputs are formatted on threads of their own (src/cli/pipeline.rs).

use super::files::{create, open, read_truth};
use super::pipeline::WriteBehind;
use super::post_report;
use super::spill::{FileEpochStore, Spill, SpillWriter, Tee};
use anyhow::Context;
use nalgebra::Vector3;
use navfuse::config::Config;
use navfuse::eval::compare::{Comparer, Estimate, epoch_error};
use navfuse::eval::outage::OutageScorer;
use navfuse::nav::engine::StoreFactory;
use navfuse::nav::eskf::{UpdateReport, euler_std_from_phi_cov};
use navfuse::nav::smoother::EpochStore;
use navfuse::nav::smoother::{SmoothedRun, apply, correction_at};
use navfuse::nav::{Engine, Solution};
use navfuse::replay::{self, OutagePlan};
use navfuse::sensors::logs::{
    GnssLogReader, ImuLogReader, ImuRecord, solution_header, write_solution_row,
};
use navfuse::sensors::sbet;
use navfuse::sensors::table::RowError;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

pub struct PostArgs {
    pub imu: Option<PathBuf>,
    pub gnss: Option<PathBuf>,
    /// A recording of `navfuse run` instead of the CSV logs: replayed through the fuser as live.
    pub recording: Option<PathBuf>,
    pub config: Option<PathBuf>,
    pub out: PathBuf,
    pub gnss_outages: Option<String>,
    pub reference: Option<PathBuf>,
    /// The point the reference describes.
    pub reference_point: super::ReferencePoint,
    /// Rows per second written (0: every IMU sample; default: the config's `output.rate_hz`).
    pub rate_hz: Option<f64>,
}

/// Writes a row when `t` has reached the next output time (every row with a period of 0).
struct Decimator {
    period: f64,
    next: f64,
}

impl Decimator {
    fn due(&mut self, t: f64) -> bool {
        if t < self.next - 1e-9 {
            return false;
        }
        self.next = if self.period > 0.0 {
            t + self.period
        } else {
            t
        };
        true
    }
}

/// A solution CSV with its decimation.
struct CsvOut {
    w: BufWriter<File>,
    calib: bool,
    dec: Decimator,
}

impl CsvOut {
    /// Writes the row if it is due; true when it was.
    fn put(&mut self, s: &Solution) -> std::io::Result<bool> {
        let due = self.dec.due(s.t_s);
        if due {
            write_solution_row(&mut self.w, s, self.calib)?;
        }
        Ok(due)
    }
}

/// A pass's forward solutions into their scratch copy and, in the first pass, forward.csv.
struct ForwardSink {
    csv: Option<CsvOut>,
    spill: SpillWriter<Solution>,
}

impl super::pipeline::Sink for ForwardSink {
    fn put(&mut self, s: &Solution) -> std::io::Result<()> {
        self.spill.push(s);
        if let Some(c) = &mut self.csv {
            c.put(s)?;
        }
        Ok(())
    }
    fn finish(&mut self) -> std::io::Result<()> {
        self.spill.finish();
        match &mut self.csv {
            Some(c) => c.w.flush(),
            None => Ok(()),
        }
    }
}

/// The smoothed outputs, written on a thread of their own ([`WriteBehind`]): every smoothed solution
/// comes in (the SBET's acceleration differences the previous one), the decimated ones go out.
struct SmoothedSink {
    csv: CsvOut,
    sbet: BufWriter<File>,
    smrmsg: BufWriter<File>,
    prev: Option<Solution>,
}

impl super::pipeline::Sink for SmoothedSink {
    fn put(&mut self, s: &Solution) -> std::io::Result<()> {
        if self.csv.put(s)? {
            sbet::write_record(
                &mut self.sbet,
                &sbet::Record::from_solution(s, self.prev.as_ref()),
            )?;
            sbet::write_accuracy(&mut self.smrmsg, s)?;
        }
        self.prev = Some(*s);
        Ok(())
    }
    fn finish(&mut self) -> std::io::Result<()> {
        self.csv.w.flush()?;
        self.sbet.flush()?;
        self.smrmsg.flush()
    }
}

/// The smoothed solution of one forward solution (the forward one where no backward pass covers it:
/// alignment, or a run too short to smooth). `corr_var_ned_m2`, the correlated GNSS error's variance
/// over the whole flight, is added to the smoothed position's (the smoother, like the filter, follows
/// that error).
fn smoothed(s: &Solution, runs: &[SmoothedRun], corr_var_ned_m2: &Vector3<f64>) -> Solution {
    let Some((run, step)) = s.filter_step else {
        return *s;
    };
    let Some(r) = runs.iter().find(|r| r.run == run) else {
        return *s;
    };
    let Some((dx, std, p_att)) =
        correction_at(r, step, [s.pos.lat_rad, s.pos.lon_rad, s.pos.alt_m])
    else {
        return *s;
    };
    let (pos, v_n, q_nb) = apply(&s.pos, &s.v_n, &s.q_nb, &dx);
    let mut o = *s;
    o.pos = pos;
    o.v_n = v_n;
    o.q_nb = q_nb;
    o.std_pos_ned_m =
        Vector3::new(std[0], std[1], std[2]).zip_map(corr_var_ned_m2, |s, c| (s * s + c).sqrt());
    o.std_v_n_mps = Vector3::new(std[3], std[4], std[5]);
    o.std_euler_rad = euler_std_from_phi_cov(&q_nb, &p_att);
    o.sensor.bg_b += Vector3::new(dx[9], dx[10], dx[11]);
    o.sensor.ba_b += Vector3::new(dx[12], dx[13], dx[14]);
    o
}

/// The heading at the first solution, carried back from the first smoothed one through the gyro
/// (bias from the smoothed solution, the Earth and transport rates removed): (yaw, σ) [rad].
fn start_heading(forward: &[Solution], runs: &[SmoothedRun]) -> Option<(f64, f64)> {
    use navfuse::nav::earth::{omega_en_n, omega_ie_n};
    let i_nav = forward.iter().position(|s| s.filter_step.is_some())?;
    let s_nav = smoothed(&forward[i_nav], runs, &Vector3::zeros());
    if s_nav.filter_step.is_none() || s_nav.std_euler_rad.z > 2f64.to_radians() {
        return None;
    }
    let (_, _, mut yaw) = s_nav.euler();
    let bg = s_nav.sensor.bg_b;
    let mut t_back = 0.0;
    for i in (1..=i_nav).rev() {
        let s = &forward[i];
        let dt = s.t_s - forward[i - 1].t_s;
        if !(dt > 0.0 && dt < 0.5) {
            return None;
        }
        let w = s.omega_ib_b + s.sensor.bg_b - bg;
        let w_in = omega_ie_n(s.pos.lat_rad) + omega_en_n(&s.pos, &s.v_n);
        let w_nb = w - s.q_nb.inverse() * w_in;
        let (roll, pitch, _) = s.euler();
        yaw -= (w_nb.y * roll.sin() + w_nb.z * roll.cos()) / pitch.cos() * dt;
        t_back += dt;
    }
    // σ: the smoothed heading's, and the smoothed gyro bias σ over the time carried back.
    let (_, std, _) = correction_at(
        runs.iter()
            .find(|r| Some(r.run) == s_nav.filter_step.map(|x| x.0))?,
        s_nav.filter_step?.1,
        [f64::NAN; 3],
    )?;
    let sb = std[11].max(std[9]).max(std[10]);
    let sigma = (s_nav.std_euler_rad.z.powi(2) + (sb * t_back).powi(2))
        .sqrt()
        .max(0.05f64.to_radians());
    Some((navfuse::nav::rotation::wrap_pi(yaw), sigma))
}

/// The longest alignment whose heading is carried back to the start [s]: beyond, the gyro's drift
/// over the carry makes the start heading no better than the forward filter's.
const MAX_CARRY_BACK_S: f64 = 600.0;

/// Share of epochs whose north and east errors are both within 3σ (the smoothed σ's consistency).
struct Within3Sigma {
    n: u64,
    inside: u64,
}

/// Where the sensor data come from.
enum Source {
    Csv {
        imu: PathBuf,
        gnss: PathBuf,
        opts: Box<replay::ReplayOptions>,
        /// The parsed IMU log the first pass left for the later ones.
        imu_spill: Option<Spill<ImuItem>>,
    },
    Recording {
        fuser: Box<navfuse::fuse::fuser::FuserConfig>,
        records: Vec<navfuse::fuse::record::Record>,
    },
}

type ImuItem = Result<ImuRecord, RowError>;

/// Names the scratch files (src/cli/spill.rs) in the output directory.
struct Scratch {
    dir: PathBuf,
    n: u32,
}

impl Scratch {
    fn next(&mut self, what: &str) -> PathBuf {
        self.n += 1;
        self.dir.join(format!(
            ".navfuse-post-{}-{}-{what}.spill",
            std::process::id(),
            self.n
        ))
    }
}

/// What a forward pass leaves: the backward passes, the duration [s], the IMU samples used, the
/// correlated GNSS error's variance at the end (NED [m²], [`navfuse::nav::gnss_corr`]) and the
/// forward solutions in a scratch file.
struct PassOut {
    runs: Vec<SmoothedRun>,
    duration_s: f64,
    imu_samples: u64,
    corr_var_ned_m2: Vector3<f64>,
    solutions: Spill<Solution>,
}

/// One forward pass with the smoother's record (its older chunks in a scratch file), then its
/// backward pass. Each solution goes to `on` (with its update reports) as it comes, to the scratch
/// copy and, given `forward_csv`, to forward.csv; nothing is kept per sample in memory.
/// `keep_input`: the first pass over CSV logs leaves the parsed IMU log for a later pass.
fn pass<F: FnMut(&Solution, &[UpdateReport]) -> anyhow::Result<()>>(
    src: &mut Source,
    ecfg: navfuse::nav::EngineConfig,
    scratch: &mut Scratch,
    keep_input: bool,
    forward_csv: Option<CsvOut>,
    mut on: F,
) -> anyhow::Result<PassOut> {
    let sol_path = scratch.next("solutions");
    let (solutions, spill) = Spill::<Solution>::create(&sol_path)
        .with_context(|| format!("cannot create {}", sol_path.display()))?;
    // The scratch copy and the forward CSV are written on a thread of their own
    // (src/cli/pipeline.rs); a write error comes back when the pass is over.
    let mut behind = WriteBehind::with(ForwardSink {
        csv: forward_csv,
        spill,
    });
    // The smoother's record keeps its older chunks in scratch files too (one per filter run).
    let record_base = scratch.next("record");
    let record_error: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
    let store = {
        let (base, error) = (record_base.clone(), record_error.clone());
        let runs = AtomicU32::new(0);
        StoreFactory(Arc::new(move || {
            let k = runs.fetch_add(1, Ordering::Relaxed);
            let path = base.with_extension(format!("{k}.spill"));
            Box::new(FileEpochStore::create(&path, error.clone())) as Box<dyn EpochStore>
        }))
    };
    let mut err: Option<anyhow::Error> = None;
    let mut each = |s: &Solution, reps: &[UpdateReport]| {
        behind.push(s);
        if err.is_none() {
            if let Err(e) = on(s, reps) {
                err = Some(e);
            }
        }
    };
    let out = match src {
        Source::Csv {
            imu,
            gnss,
            opts,
            imu_spill,
        } => {
            let gnss_r = GnssLogReader::new(open(gnss)?)
                .with_context(|| format!("reading {}", gnss.display()))?;
            let mut engine = Engine::new(ecfg);
            engine.set_smoother_store(store);
            let sum = match imu_spill {
                // A later pass reads the records the first one parsed.
                Some(sp) => {
                    let imu_r = sp.read().context("the IMU log's scratch copy")?.map(|r| {
                        r.unwrap_or_else(|e| {
                            Err(RowError {
                                line: 0,
                                msg: format!("reading the IMU log's scratch copy back: {e}"),
                            })
                        })
                    });
                    replay::run(&mut engine, imu_r, gnss_r, opts, &mut each)?
                }
                None => {
                    let imu_r = ImuLogReader::new(open(imu)?)
                        .with_context(|| format!("reading {}", imu.display()))?;
                    // Parsed ahead on a thread of its own, as in `navfuse replay`
                    // (src/cli/pipeline.rs), and copied there into a scratch file for a later pass.
                    if keep_input {
                        let path = scratch.next("imu");
                        let (sp, w) = Spill::create(&path)
                            .with_context(|| format!("cannot create {}", path.display()))?;
                        *imu_spill = Some(sp);
                        let imu_r = super::pipeline::read_ahead(Tee::new(imu_r, w));
                        replay::run(&mut engine, imu_r, gnss_r, opts, &mut each)?
                    } else {
                        let imu_r = super::pipeline::read_ahead(imu_r);
                        replay::run(&mut engine, imu_r, gnss_r, opts, &mut each)?
                    }
                }
            };
            let runs = engine.finish_smoother();
            let corr = engine.gnss_correlated_var_ned_m2();
            (runs, sum.duration_s(), sum.engine.imu_samples, corr)
        }
        Source::Recording { fuser, records } => {
            let mut f = fuser.as_ref().clone();
            f.engine = ecfg;
            let mut fu = navfuse::fuse::fuser::Fuser::new(f);
            fu.engine_mut().set_smoother_store(store);
            fu.keep_solutions();
            let mut out = Vec::new();
            let (mut first, mut last) = (None, 0.0);
            for r in records.iter().cloned() {
                let m = navfuse::io::node::NodeMsg::from_record(r);
                fu.push(m.as_input(), &mut out);
                out.clear();
                for s in fu.take_solutions() {
                    first.get_or_insert(s.t_s);
                    last = s.t_s;
                    each(&s, &[]);
                }
            }
            let runs = fu.engine_mut().finish_smoother();
            let n = fu.engine().stats().imu_samples;
            let corr = fu.engine().gnss_correlated_var_ned_m2();
            (runs, first.map(|f| last - f).unwrap_or(0.0), n, corr)
        }
    };
    if let Some(e) = err {
        return Err(e);
    }
    // The scratch files first: when they fill the disk, forward.csv fails too, but they are why.
    let csv = behind.finish();
    if let Some(e) = record_error.lock().ok().and_then(|e| e.clone()) {
        anyhow::bail!("the smoother's record: {e}");
    }
    if let Some(e) = solutions.write_error() {
        anyhow::bail!(
            "writing the forward solutions' scratch copy {}: {e} (it takes about 400 bytes per IMU sample until the end of the run)",
            sol_path.display()
        );
    }
    csv.context("writing forward.csv")?;
    Ok(PassOut {
        runs: out.0,
        duration_s: out.1,
        imu_samples: out.2,
        corr_var_ned_m2: out.3,
        solutions,
    })
}

pub fn run(a: PostArgs) -> anyhow::Result<()> {
    let (cfg, src) = match (&a.recording, &a.imu, &a.gnss) {
        (Some(rec), None, None) => {
            if a.gnss_outages.is_some() {
                anyhow::bail!(
                    "--gnss-outages needs CSV logs (--imu, --gnss): a recording replays as it was received"
                );
            }
            let (header, records, torn) = super::node_cmd::read_recording(rec)?;
            if torn {
                eprintln!(
                    "{}: the recording ends in a torn record (power cut): everything before it is used",
                    rec.display()
                );
            }
            let node = navfuse::node_config::LoadedNode::from_texts(
                &header.config_toml,
                &header.navigation_toml,
            )
            .context("the configuration stored in the recording")?;
            let mut fuser = node.fuser_config()?;
            fuser.host_origin = navfuse::fuse::record::host_origin(&header);
            (
                node.navigation.clone(),
                Source::Recording {
                    fuser: Box::new(fuser),
                    records,
                },
            )
        }
        (None, Some(imu), Some(gnss)) => {
            let cfg = match &a.config {
                Some(p) => Config::load(p)?,
                None => Config::default(),
            };
            let opts = Box::new(cfg.replay_options()?);
            (
                cfg,
                Source::Csv {
                    imu: imu.clone(),
                    gnss: gnss.clone(),
                    opts,
                    imu_spill: None,
                },
            )
        }
        _ => anyhow::bail!("give either --imu and --gnss, or --recording"),
    };
    let mut ecfg = match &src {
        Source::Recording { fuser, .. } => fuser.engine,
        Source::Csv { .. } => cfg.to_engine()?,
    };
    ecfg.smoother = true;
    let mut src = src;
    if let (Some(s), Source::Csv { gnss, opts, .. }) = (&a.gnss_outages, &mut src) {
        let plan = OutagePlan::parse(s).map_err(|e| anyhow::anyhow!("--gnss-outages: {e}"))?;
        let r = GnssLogReader::new(open(gnss)?)
            .with_context(|| format!("reading {}", gnss.display()))?;
        let (t_fast, t_end) =
            replay::scan_gnss_span(r, plan.speed_mps().unwrap_or(0.0), opts.gnss_time_offset_s);
        opts.outages = Some(OutagePlan {
            periodic: None,
            windows: plan.resolve(t_fast, t_end),
        });
    }
    let truth = match &a.reference {
        Some(p) => Some(read_truth(p)?.0),
        None => None,
    };
    let windows = match &src {
        Source::Csv { opts, .. } => opts
            .outages
            .as_ref()
            .map(|o| o.windows.clone())
            .unwrap_or_default(),
        Source::Recording { .. } => Vec::new(),
    };
    let mut fwd_out = match &truth {
        Some(t) if !windows.is_empty() => Some(OutageScorer::new(t, &windows)),
        _ => None,
    };
    if cfg.imu.is_none() {
        eprintln!("{}", navfuse::nav::imu_spec::DEFAULT_SPEC_NOTE);
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut wf = create(&a.out.join("forward.csv"))?;
    let mut ws = create(&a.out.join("smoothed.csv"))?;
    let wsbet = create(&a.out.join("trajectory.sbet"))?;
    let wsmr = create(&a.out.join("trajectory.smrmsg"))?;
    let calib_cols = cfg.calibration_states();
    writeln!(wf, "{}", solution_header(calib_cols))?;
    writeln!(ws, "{}", solution_header(calib_cols))?;
    let mut cmp_f = truth.as_ref().map(|t| Comparer::new(t, 0.0));
    let mut cmp_s = truth.as_ref().map(|t| Comparer::new(t, 0.0));
    let mut sm_out = match &truth {
        Some(t) if !windows.is_empty() => Some(OutageScorer::new(t, &windows)),
        _ => None,
    };
    let mut w3 = Within3Sigma { n: 0, inside: 0 };
    let rate = a.rate_hz.unwrap_or(cfg.output.rate_hz);
    if !(rate.is_finite() && rate >= 0.0) {
        anyhow::bail!("--rate must be ≥ 0 (0: every IMU sample), got {rate}");
    }
    let period = if rate > 0.0 { 1.0 / rate } else { 0.0 };
    let mut trace = post_report::Trace::default();
    // The error against the reference at a solution (NED [m]) and the reference's position.
    let point = a.reference_point.offset_b(&cfg);
    let at = |s: &Solution| Estimate::at_point(s, point.as_ref());
    let err_ned = |s: &Solution| -> Option<(Vector3<f64>, navfuse::nav::earth::Geodetic)> {
        let tr = truth.as_ref()?.at(s.t_s, 0.3)?;
        let e = epoch_error(&at(s), &tr).pos_ned_m?;
        Some((e, tr.pos?))
    };
    let t0 = Instant::now();
    // Pass 1: the forward solution is written and scored as it comes; only the alignment's solutions
    // (up to the first the smoother covers) are kept, for the heading carried back — at most
    // MAX_CARRY_BACK_S of them: a flight that never aligns keeps nothing per sample either.
    let mut prefix: Vec<Solution> = Vec::new();
    let mut prefix_dropped = false;
    let mut scratch = Scratch {
        dir: a.out.clone(),
        n: 0,
    };
    let heading_unknown = matches!(
        ecfg.init.method,
        navfuse::nav::engine::InitMethod::Level(navfuse::nav::engine::YawInit::Unknown(_))
    );
    let forward_csv = CsvOut {
        w: wf,
        calib: calib_cols,
        dec: Decimator {
            period,
            next: f64::NEG_INFINITY,
        },
    };
    let first = pass(
        &mut src,
        ecfg,
        &mut scratch,
        heading_unknown,
        Some(forward_csv),
        |f, reps| {
            if !prefix_dropped && prefix.last().is_none_or(|p| p.filter_step.is_none()) {
                if prefix
                    .first()
                    .is_some_and(|p| f.t_s - p.t_s > MAX_CARRY_BACK_S)
                {
                    prefix_dropped = true;
                    prefix = Vec::new();
                } else {
                    prefix.push(*f);
                }
            }
            if let Some(c) = cmp_f.as_mut() {
                c.push(&at(f));
            }
            if let Some(o) = fwd_out.as_mut() {
                o.push(&at(f), reps);
            }
            trace.push_forward(f, err_ned(f).map(|x| x.0.x.hypot(x.0.y)));
            Ok(())
        },
    )?;
    // With the heading unknown at the start, the first pass smooths only from the alignment's end.
    // The heading there is then known to the smoothed σ: carried back to the start through the
    // bias-corrected gyro, it lets a second pass start the filter at once with it, and that pass's
    // smoothing covers the whole flight.
    let (duration_s, imu_samples) = (first.duration_s, first.imu_samples);
    let mut fin = first;
    if heading_unknown {
        if let Some((yaw_rad, sigma_rad)) = start_heading(&prefix, &fin.runs) {
            let mut e2 = ecfg;
            e2.init.method =
                navfuse::nav::engine::InitMethod::Level(navfuse::nav::engine::YawInit::Given {
                    yaw_rad,
                    sigma_rad,
                });
            // The first pass's scratch copy of the solutions goes when this one replaces it.
            fin = pass(&mut src, e2, &mut scratch, false, None, |_, _| Ok(()))?;
            println!(
                "  heading at the start from the first pass's smoothed solution: {:.3}° ± {:.3}°; second pass from the start with it",
                yaw_rad.to_degrees(),
                sigma_rad.to_degrees()
            );
        }
    }
    drop(prefix);
    if let Source::Csv { imu_spill, .. } = &mut src {
        *imu_spill = None;
    }
    let (final_runs, corr) = (&fin.runs, &fin.corr_var_ned_m2);
    // The output pass: the final pass's forward solutions read back from their scratch file, each
    // smoothed as it comes — so that no pass keeps the flight's solutions in memory.
    let mut n_smoothed = 0u64;
    let mut ws_behind = WriteBehind::with(SmoothedSink {
        csv: CsvOut {
            w: ws,
            calib: calib_cols,
            dec: Decimator {
                period,
                next: f64::NEG_INFINITY,
            },
        },
        sbet: wsbet,
        smrmsg: wsmr,
        prev: None,
    });
    for f in fin
        .solutions
        .read()
        .context("the forward solutions' scratch copy")?
    {
        let f = f.context("reading the forward solutions' scratch copy back")?;
        n_smoothed += 1;
        let s = smoothed(&f, final_runs, corr);
        ws_behind.push(&s);
        let err = err_ned(&s);
        trace.push_smoothed(
            &s,
            err.as_ref().map(|x| &x.1),
            err.map(|x| x.0.x.hypot(x.0.y)),
        );
        if let Some(c) = cmp_s.as_mut() {
            c.push(&at(&s));
        }
        if let Some(o) = sm_out.as_mut() {
            // The smoother uses every epoch: its error anywhere inside the window counts.
            o.push(&at(&s), &[]);
        }
        if let Some((e, _)) = err {
            w3.n += 1;
            if e.x.abs() <= 3.0 * s.std_pos_ned_m.x && e.y.abs() <= 3.0 * s.std_pos_ned_m.y {
                w3.inside += 1;
            }
        }
    }
    drop(fin.solutions);
    ws_behind
        .finish()
        .context("writing smoothed.csv, trajectory.sbet or trajectory.smrmsg")?;
    let t_all = t0.elapsed().as_secs_f64();
    let mut summary = String::new();
    macro_rules! say {
        ($($arg:tt)*) => {{
            let line = format!($($arg)*);
            println!("{line}");
            summary.push_str(&line);
            summary.push('\n');
        }};
    }
    say!(
        "post-processed {:.1} s: {} IMU samples, {} smoothed solutions over {} epochs in {} run(s); {:.3} s",
        duration_s,
        imu_samples,
        n_smoothed,
        final_runs.iter().map(|r| r.epochs.len()).sum::<usize>(),
        final_runs.len(),
        t_all
    );
    say!(
        "  {:.0} IMU samples/s over all passes; peak memory {} KiB",
        imu_samples as f64 / t_all.max(1e-9),
        super::files::peak_rss_kib().unwrap_or(0)
    );
    say!(
        "  wrote {}/forward.csv, smoothed.csv, trajectory.sbet, trajectory.smrmsg, track.geojson, track.kml, report.html",
        a.out.display()
    );
    if let (Some(f), Some(s)) = (cmp_f, cmp_s) {
        let (f, s) = (f.finish(), s.finish());
        say!(
            "errors against {}: forward horizontal RMS {:.3} m (max {:.3}), yaw RMS {:.3}°; smoothed horizontal RMS {:.3} m (max {:.3}), yaw RMS {:.3}°",
            a.reference
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            f.horizontal_m.rms,
            f.horizontal_m.max,
            f.yaw_deg.rms,
            s.horizontal_m.rms,
            s.horizontal_m.max,
            s.yaw_deg.rms
        );
        if w3.n > 0 {
            say!(
                "  smoothed σ: {:.1} % of {} epochs with north and east within 3σ of the reference",
                100.0 * w3.inside as f64 / w3.n as f64,
                w3.n
            );
        }
    }
    if let (Some(f), Some(s)) = (fwd_out, sm_out) {
        let (f, s) = (f.finish(), s.finish());
        say!(
            "outages ({} windows): forward (before any information from the returning epoch) largest inside mean {:.3} m, max {:.3} m; smoothed largest anywhere inside mean {:.3} m, max {:.3} m",
            f.windows.len(),
            f.mean_max_inside_m,
            f.max_max_inside_m,
            s.mean_max_inside_m,
            s.max_max_inside_m
        );
        for (wf, ws) in f.windows.iter().zip(&s.windows) {
            say!(
                "  {:>12.3} – {:>12.3}: forward {:>8.3} m, smoothed {:>8.3} m",
                wf.start_s,
                wf.end_s,
                wf.max_inside_m,
                ws.max_inside_m
            );
        }
    }
    std::fs::write(
        a.out.join("track.geojson"),
        post_report::geojson(&trace, &windows),
    )
    .context("writing the track")?;
    std::fs::write(a.out.join("track.kml"), post_report::kml(&trace, &windows))
        .context("writing the KML track")?;
    post_report::html(&a.out, &trace, &summary, &windows).context("writing the report")?;
    Ok(())
}
