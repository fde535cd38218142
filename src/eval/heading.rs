//! Heading convergence from an unknown initial heading, on simulated flights: per seed, the initial
//! heading error is drawn uniformly in ±180° (the hypothesis grid, or the sin/cos filter's first guess,
//! is centred on the true heading plus that error), the filter flies the scenario, and its published
//! yaw and σ are compared with the truth at every IMU epoch.
//!
//! Convergence time ("stayed"): the first time after which |yaw error| stays below the threshold (2°)
//! until the end. "Reached": the first time from which it stays below the threshold for at least
//! `REACH_HOLD_S` (10 s). Latencies are measured from the first turn or acceleration of the flight (the
//! first truth epoch with a horizontal acceleration above 0.5 m/s² or a yaw rate above 2 °/s). False
//! confidence: an epoch that reports σ_yaw below 2° while the error exceeds 5°.

use super::compare::{Estimate, epoch_error};
use super::flight::{engine_config_for_sim, run_flight, truth_records};
use crate::nav::align::aligner::{AlignConfig, AlignMethod};
use crate::nav::engine::{Mode, YawInit};
use crate::nav::imu_spec::ImuSpec;
use crate::nav::rotation::wrap_pi;
use crate::sim::errors::{ImuErrorModel, Stream, rng_for};
use crate::sim::motion::Trajectory;
use crate::sim::scenario::{Scenario, simulate};
use rand_distr::{Distribution, Uniform};
use serde::Serialize;

/// How long the error must stay below the threshold to count as "reached" [s].
pub const REACH_HOLD_S: f64 = 10.0;

/// Which convergence time decides a success.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SuccessRule {
    /// Below the threshold from then on, to the end of the flight.
    Stayed,
    /// Below the threshold for at least [`REACH_HOLD_S`].
    Reached,
}

/// Thresholds of the heading score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HeadingThresholds {
    pub converged_deg: f64,
    pub confident_deg: f64,
    pub wrong_deg: f64,
}

impl Default for HeadingThresholds {
    fn default() -> Self {
        HeadingThresholds {
            converged_deg: 2.0,
            confident_deg: 2.0,
            wrong_deg: 5.0,
        }
    }
}

/// One flight's heading history and score.
#[derive(Debug, Clone, Serialize)]
pub struct HeadingRun {
    pub seed: u64,
    /// Initial heading error of the guess the aligner was centred on [deg].
    pub initial_error_deg: f64,
    /// First turn or acceleration, seconds from the start.
    pub t_event_s: f64,
    /// First time the mode was `nav`, seconds from the start.
    pub t_nav_s: Option<f64>,
    /// Seconds from the start after which |error| < threshold to the end.
    pub t_converged_s: Option<f64>,
    /// `t_converged_s − t_event_s`.
    pub latency_s: Option<f64>,
    /// Seconds from the start from which |error| < threshold for at least [`REACH_HOLD_S`].
    pub t_reached_s: Option<f64>,
    pub reach_latency_s: Option<f64>,
    pub false_confidence_epochs: u64,
    pub non_finite: u64,
    pub yaw_rms_after_deg: Option<f64>,
    pub horizontal_rms_after_m: Option<f64>,
    pub final_error_deg: f64,
    /// (t from start, yaw error deg, σ deg, mode) at 10 Hz, for plots.
    #[serde(skip)]
    pub trace: Vec<(f64, f64, f64, Mode)>,
    /// (t from start, bank composite yaw error deg, bank σ deg, bank tilt RMS deg) at 10 Hz, while the
    /// bank runs.
    #[serde(skip)]
    pub bank_trace: Vec<(f64, f64, f64, f64)>,
}

/// The first turn or acceleration of a trajectory, seconds from its start.
pub fn first_event_s(traj: &Trajectory) -> f64 {
    let t0 = traj.truth[0].t_s;
    let step = ((0.1 * traj.imu_rate_hz).round() as usize).max(1);
    for w in traj.truth.windows(step + 1).step_by(1) {
        let (a, b) = (&w[0], &w[step]);
        let dt = b.t_s - a.t_s;
        let acc = (b.v_n - a.v_n) / dt;
        let horiz = (acc.x * acc.x + acc.y * acc.y).sqrt();
        let yaw_rate = wrap_pi(b.euler.z - a.euler.z) / dt;
        if horiz > 0.5 || yaw_rate.abs() > 2f64.to_radians() {
            return a.t_s - t0;
        }
    }
    f64::INFINITY
}

/// One scored epoch: (t, yaw error, σ_yaw, mode, horizontal error).
type ErrEpoch = (f64, f64, f64, Mode, Option<f64>);

/// Runs one seed of a scenario with the heading unknown.
#[allow(clippy::too_many_arguments)]
pub fn run_heading(
    sc: &Scenario,
    traj: &Trajectory,
    sim_model: &ImuErrorModel,
    filter_spec: &ImuSpec,
    align: &AlignConfig,
    seed: u64,
    thr: &HeadingThresholds,
    t_event_s: f64,
) -> HeadingRun {
    let (imu, gnss) = simulate(traj, sim_model, &sc.gnss, seed);
    let mut r = rng_for(seed, Stream::Init);
    let u: f64 = Uniform::new(-180.0, 180.0)
        .expect("valid range")
        .sample(&mut r);
    let yaw_true0 = traj.truth[0].euler.z;
    let mut a = *align;
    a.yaw_guess_rad = wrap_pi(yaw_true0 + u.to_radians());
    let mut cfg = engine_config_for_sim(traj, filter_spec, &sc.gnss, sc.still_s, 5.0, seed);
    if let crate::nav::engine::InitMethod::Level(y) = &mut cfg.init.method {
        *y = YawInit::Unknown(a);
    }
    let truth = truth_records(traj);
    let t0 = traj.truth[0].t_s;
    let mut errs: Vec<ErrEpoch> = Vec::with_capacity(imu.len());
    let mut non_finite = 0;
    let mut k = 0u64;
    let decim = ((traj.imu_rate_hz / 10.0).round() as u64).max(1);
    let mut trace = Vec::new();
    let mut bank_trace = Vec::new();
    let mut t_nav = None;
    run_flight(&cfg, t0, &imu, &gnss, |s| {
        k += 1;
        let Some(tr) = truth.at(s.t_s, 1.0) else {
            return;
        };
        let e = epoch_error(&Estimate::from(s), &tr);
        let (Some(yaw), Some(d)) = (e.yaw, e.pos_ned_m) else {
            non_finite += 1;
            return;
        };
        if !yaw.is_finite() || !s.std_euler_rad.z.is_finite() {
            non_finite += 1;
            return;
        }
        let rel = s.t_s - t0;
        if s.mode == Mode::Nav && t_nav.is_none() {
            t_nav = Some(rel);
        }
        let err = yaw.to_degrees();
        let sig = s.std_euler_rad.z.to_degrees();
        errs.push((rel, err, sig, s.mode, Some((d.x * d.x + d.y * d.y).sqrt())));
        if k % decim == 0 {
            trace.push((rel, err, sig, s.mode));
            if let (Some(g), Some(ty)) = (s.gsf, tr.yaw_deg) {
                bank_trace.push((
                    rel,
                    wrap_pi(g.yaw_rad - ty.to_radians()).to_degrees(),
                    g.var_rad2.sqrt().to_degrees(),
                    g.tilt_rms_rad.to_degrees(),
                ));
            }
        }
    });
    let false_conf = errs
        .iter()
        .filter(|(_, e, s, _, _)| *s < thr.confident_deg && e.abs() > thr.wrong_deg)
        .count() as u64;
    // The last epoch whose error is above the threshold; convergence is just after it.
    let t_conv = match errs
        .iter()
        .rposition(|(_, e, _, _, _)| e.abs() >= thr.converged_deg)
    {
        None => errs.first().map(|x| x.0),
        Some(i) if i + 1 < errs.len() => Some(errs[i + 1].0),
        Some(_) => None,
    };
    // "Reached": the first epoch starting a run of at least REACH_HOLD_S below the threshold.
    let mut t_reach = None;
    let mut run_start: Option<f64> = None;
    for (t, e, _, _, _) in &errs {
        if e.abs() < thr.converged_deg {
            let s0 = *run_start.get_or_insert(*t);
            if t - s0 >= REACH_HOLD_S {
                t_reach = Some(s0);
                break;
            }
        } else {
            run_start = None;
        }
    }
    if t_reach.is_none() {
        // A run that lasts to the end of the flight counts when the flight ends first.
        t_reach = run_start.filter(|_| t_conv.is_some());
    }
    let after: Vec<_> = t_conv
        .map(|tc| errs.iter().filter(|x| x.0 >= tc).collect())
        .unwrap_or_default();
    let rms = |f: &dyn Fn(&&ErrEpoch) -> f64| {
        (!after.is_empty())
            .then(|| (after.iter().map(|x| f(x).powi(2)).sum::<f64>() / after.len() as f64).sqrt())
    };
    HeadingRun {
        seed,
        initial_error_deg: u,
        t_event_s,
        t_nav_s: t_nav,
        t_converged_s: t_conv,
        latency_s: t_conv.map(|t| t - t_event_s),
        t_reached_s: t_reach,
        reach_latency_s: t_reach.map(|t| t - t_event_s),
        false_confidence_epochs: false_conf,
        non_finite,
        yaw_rms_after_deg: rms(&|x| x.1),
        horizontal_rms_after_m: rms(&|x| x.4.unwrap_or(0.0)),
        final_error_deg: errs.last().map(|x| x.1).unwrap_or(f64::NAN),
        trace,
        bank_trace,
    }
}

/// The table over seeds.
#[derive(Debug, Clone, Serialize)]
pub struct HeadingTable {
    pub scenario: String,
    pub method: String,
    pub imu_grade: String,
    pub seeds: usize,
    pub rule: SuccessRule,
    /// Allowed latency for a success [s].
    pub success_within_s: f64,
    pub successes: usize,
    pub success_rate: f64,
    /// Latencies by the table's rule.
    pub latency_median_s: Option<f64>,
    pub latency_p95_s: Option<f64>,
    pub latency_max_s: Option<f64>,
    /// Runs that stayed within the threshold to the end, reached within `success_within_s`, whatever
    /// the rule.
    pub stayed: usize,
    pub never_converged: usize,
    pub false_confidence_runs: usize,
    pub false_confidence_epochs: u64,
    pub non_finite_runs: usize,
    pub yaw_rms_after_deg: Option<f64>,
    pub horizontal_rms_after_m: Option<f64>,
    pub runs: Vec<HeadingRun>,
}

fn percentile(v: &[f64], p: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let i = ((p * (s.len() - 1) as f64).round() as usize).min(s.len() - 1);
    Some(s[i])
}

impl HeadingTable {
    pub fn new(
        scenario: &str,
        method: AlignMethod,
        grade: &str,
        rule: SuccessRule,
        success_within_s: f64,
        runs: Vec<HeadingRun>,
    ) -> Self {
        let latency = |r: &HeadingRun| match rule {
            SuccessRule::Stayed => r.latency_s,
            SuccessRule::Reached => r.reach_latency_s,
        };
        let lat: Vec<f64> = runs.iter().filter_map(latency).collect();
        let successes = runs
            .iter()
            .filter(|r| latency(r).is_some_and(|l| l <= success_within_s) && r.non_finite == 0)
            .count();
        let all = |f: &dyn Fn(&HeadingRun) -> Option<f64>| {
            let v: Vec<f64> = runs.iter().filter_map(f).collect();
            (!v.is_empty()).then(|| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt())
        };
        HeadingTable {
            scenario: scenario.to_string(),
            method: match method {
                AlignMethod::Gsf => "gsf".into(),
                AlignMethod::SinCos => "sincos".into(),
            },
            imu_grade: grade.to_string(),
            seeds: runs.len(),
            rule,
            success_within_s,
            successes,
            success_rate: successes as f64 / runs.len().max(1) as f64,
            latency_median_s: percentile(&lat, 0.5),
            latency_p95_s: percentile(&lat, 0.95),
            latency_max_s: lat.iter().cloned().reduce(f64::max),
            stayed: runs
                .iter()
                .filter(|r| r.latency_s.is_some_and(|l| l <= success_within_s))
                .count(),
            never_converged: runs.iter().filter(|r| latency(r).is_none()).count(),
            false_confidence_runs: runs
                .iter()
                .filter(|r| r.false_confidence_epochs > 0)
                .count(),
            false_confidence_epochs: runs.iter().map(|r| r.false_confidence_epochs).sum(),
            non_finite_runs: runs.iter().filter(|r| r.non_finite > 0).count(),
            yaw_rms_after_deg: all(&|r| r.yaw_rms_after_deg),
            horizontal_rms_after_m: all(&|r| r.horizontal_rms_after_m),
            runs,
        }
    }

    pub fn to_text(&self) -> String {
        let f =
            |v: Option<f64>, d: usize| v.map(|x| format!("{x:.d$}")).unwrap_or_else(|| "–".into());
        format!(
            "{} / {} / {}-grade IMU, {} seeds, initial heading error uniform in ±180°\n  |yaw error| < 2° {} within {:.0} s of the first turn or acceleration: {} of {} ({:.0} %); and stayed below 2° to the end: {}\n  latency after that event: median {} s, 95th percentile {} s, max {} s; never: {}\n  false confidence (σ < 2° while the error is > 5°): {} runs, {} epochs; runs with a non-finite output: {}\n  after convergence: yaw RMS {}°, horizontal position RMS {} m\n",
            self.scenario,
            self.method,
            self.imu_grade,
            self.seeds,
            match self.rule {
                SuccessRule::Stayed => "and stayed there",
                SuccessRule::Reached => "for 10 s or more",
            },
            self.success_within_s,
            self.successes,
            self.seeds,
            100.0 * self.success_rate,
            self.stayed,
            f(self.latency_median_s, 2),
            f(self.latency_p95_s, 2),
            f(self.latency_max_s, 2),
            self.never_converged,
            self.false_confidence_runs,
            self.false_confidence_epochs,
            self.non_finite_runs,
            f(self.yaw_rms_after_deg, 3),
            f(self.horizontal_rms_after_m, 3),
        )
    }
}
