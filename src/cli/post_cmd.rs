//! `navfuse post`: the forward filter over a whole flight, then the Rauch–Tung–Striebel backward pass
//! (src/nav/smoother.rs); the smoothed and forward solutions as CSV and the smoothed one as SBET with
//! its smrmsg accuracy file (src/sensors/sbet.rs). Scores both against a reference when given.

use super::files::{create, open, read_truth};
use anyhow::Context;
use nalgebra::Vector3;
use navfuse::config::Config;
use navfuse::eval::compare::{Comparer, Estimate, epoch_error};
use navfuse::eval::outage::OutageScorer;
use navfuse::nav::eskf::euler_std_from_phi_cov;
use navfuse::nav::smoother::{SmoothedRun, apply, correction_at};
use navfuse::nav::{Engine, Solution};
use navfuse::replay::{self, OutagePlan};
use navfuse::sensors::logs::{GnssLogReader, ImuLogReader, SOLUTION_HEADER, write_solution_row};
use navfuse::sensors::sbet;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

pub struct PostArgs {
    pub imu: PathBuf,
    pub gnss: PathBuf,
    pub config: Option<PathBuf>,
    pub out: PathBuf,
    pub gnss_outages: Option<String>,
    pub reference: Option<PathBuf>,
}

/// The smoothed solution of one forward solution (the forward one where no backward pass covers it:
/// alignment, or a run too short to smooth).
fn smoothed(s: &Solution, runs: &[SmoothedRun]) -> Solution {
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
    o.std_pos_ned_m = Vector3::new(std[0], std[1], std[2]);
    o.std_v_n_mps = Vector3::new(std[3], std[4], std[5]);
    o.std_euler_rad = euler_std_from_phi_cov(&q_nb, &p_att);
    o.sensor.bg_b += Vector3::new(dx[9], dx[10], dx[11]);
    o.sensor.ba_b += Vector3::new(dx[12], dx[13], dx[14]);
    o
}

/// Share of epochs whose north and east errors are both within 3σ (the smoothed σ's consistency).
struct Within3Sigma {
    n: u64,
    inside: u64,
}

pub fn run(a: PostArgs) -> anyhow::Result<()> {
    let cfg = match &a.config {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    };
    let mut ecfg = cfg.to_engine()?;
    ecfg.smoother = true;
    let mut opts = cfg.replay_options()?;
    if let Some(s) = &a.gnss_outages {
        let plan = OutagePlan::parse(s).map_err(|e| anyhow::anyhow!("--gnss-outages: {e}"))?;
        let r = GnssLogReader::new(open(&a.gnss)?)
            .with_context(|| format!("reading {}", a.gnss.display()))?;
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
    let windows = opts
        .outages
        .as_ref()
        .map(|o| o.windows.clone())
        .unwrap_or_default();
    let mut fwd_out = match &truth {
        Some(t) if !windows.is_empty() => Some(OutageScorer::new(t, &windows)),
        _ => None,
    };
    let imu =
        ImuLogReader::new(open(&a.imu)?).with_context(|| format!("reading {}", a.imu.display()))?;
    let gnss = GnssLogReader::new(open(&a.gnss)?)
        .with_context(|| format!("reading {}", a.gnss.display()))?;
    if cfg.imu.is_none() {
        eprintln!("{}", navfuse::nav::imu_spec::DEFAULT_SPEC_NOTE);
    }
    let mut engine = Engine::new(ecfg);
    let t0 = Instant::now();
    let mut forward: Vec<Solution> = Vec::new();
    let sum = replay::run(&mut engine, imu, gnss, &opts, |s, reps| {
        if let Some(o) = fwd_out.as_mut() {
            o.push(&Estimate::from(s), reps);
        }
        forward.push(*s);
    })?;
    let t_fwd = t0.elapsed().as_secs_f64();
    let runs = engine.finish_smoother();
    let t_bwd = t0.elapsed().as_secs_f64() - t_fwd;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut wf = create(&a.out.join("forward.csv"))?;
    let mut ws = create(&a.out.join("smoothed.csv"))?;
    let mut wsbet = create(&a.out.join("trajectory.sbet"))?;
    let mut wsmr = create(&a.out.join("trajectory.smrmsg"))?;
    writeln!(wf, "{SOLUTION_HEADER}")?;
    writeln!(ws, "{SOLUTION_HEADER}")?;
    let mut cmp_f = truth.as_ref().map(|t| Comparer::new(t, 0.0));
    let mut cmp_s = truth.as_ref().map(|t| Comparer::new(t, 0.0));
    let mut sm_out = match &truth {
        Some(t) if !windows.is_empty() => Some(OutageScorer::new(t, &windows)),
        _ => None,
    };
    let mut w3 = Within3Sigma { n: 0, inside: 0 };
    let mut prev_sm: Option<Solution> = None;
    for f in &forward {
        let s = smoothed(f, &runs);
        write_solution_row(&mut wf, f)?;
        write_solution_row(&mut ws, &s)?;
        sbet::write_record(
            &mut wsbet,
            &sbet::Record::from_solution(&s, prev_sm.as_ref()),
        )?;
        sbet::write_accuracy(&mut wsmr, &s)?;
        if let Some(c) = cmp_f.as_mut() {
            c.push(&Estimate::from(f));
        }
        if let Some(c) = cmp_s.as_mut() {
            c.push(&Estimate::from(&s));
        }
        if let Some(o) = sm_out.as_mut() {
            // The smoother uses every epoch: its error anywhere inside the window counts.
            o.push(&Estimate::from(&s), &[]);
        }
        if let Some(tr) = truth.as_ref().and_then(|t| t.at(s.t_s, 0.3)) {
            if let Some(e) = epoch_error(&Estimate::from(&s), &tr).pos_ned_m {
                w3.n += 1;
                if e.x.abs() <= 3.0 * s.std_pos_ned_m.x && e.y.abs() <= 3.0 * s.std_pos_ned_m.y {
                    w3.inside += 1;
                }
            }
        }
        prev_sm = Some(s);
    }
    for w in [&mut wf, &mut ws, &mut wsbet, &mut wsmr] {
        w.flush().context("writing the output")?;
    }
    println!(
        "post-processed {:.1} s: {} IMU samples, {} solutions; forward {:.3} s, backward pass over {} epochs in {} run(s) {:.3} s",
        sum.duration_s(),
        sum.engine.imu_samples,
        forward.len(),
        t_fwd,
        runs.iter().map(|r| r.epochs.len()).sum::<usize>(),
        runs.len(),
        t_bwd
    );
    println!(
        "  wrote {}/forward.csv, smoothed.csv, trajectory.sbet, trajectory.smrmsg",
        a.out.display()
    );
    if let (Some(f), Some(s)) = (cmp_f, cmp_s) {
        let (f, s) = (f.finish(), s.finish());
        println!(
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
            println!(
                "  smoothed σ: {:.1} % of {} epochs with north and east within 3σ of the reference",
                100.0 * w3.inside as f64 / w3.n as f64,
                w3.n
            );
        }
    }
    if let (Some(f), Some(s)) = (fwd_out, sm_out) {
        let (f, s) = (f.finish(), s.finish());
        println!(
            "outages ({} windows): forward (before any information from the returning epoch) largest inside mean {:.3} m, max {:.3} m; smoothed largest anywhere inside mean {:.3} m, max {:.3} m",
            f.windows.len(),
            f.mean_max_inside_m,
            f.max_max_inside_m,
            s.mean_max_inside_m,
            s.max_max_inside_m
        );
        for (wf, ws) in f.windows.iter().zip(&s.windows) {
            println!(
                "  {:>12.3} – {:>12.3}: forward {:>8.3} m, smoothed {:>8.3} m",
                wf.start_s, wf.end_s, wf.max_inside_m, ws.max_inside_m
            );
        }
    }
    Ok(())
}
