//! Sensor identification from one recorded flight or drive, with no truth: what `navfuse calibrate`
//! measures before it writes a config. Pure, no I/O; the increments are in the body frame (FRD, the
//! config's mounting applied), the fixes on the GNSS time base.
//!
//! - **Stationary stretches**: GNSS epochs slower than `static_max_speed_mps` (horizontal and vertical)
//!   for at least `static_min_s`, trimmed by `static_trim_s` at both ends (the vehicle settling), cut
//!   into 1 s windows of which only those whose mean rate is below `static_max_rate_rad_s` and whose
//!   specific force is within `static_max_force_err_mps2` of normal gravity are kept (a hovering
//!   helicopter or a turning platform is not still). Per stretch: the mean rate (the turn-on gyro bias
//!   plus the earth rate's projection, ≤ 15 °/h) and |mean f| − γ (the accelerometer bias along the
//!   vertical). The longest stretch gets the overlapping Allan deviation (src/eval/allan.rs).
//! - **Moving noise**: per 1 s block faster than `moving_min_speed_mps`, the white-noise density² of
//!   each axis from second differences of the sampled rate (the estimator of the filter's vibration
//!   meter, src/nav/adapt.rs): q = mean(d²)/6 · dt̄. Median and 90th percentile over the blocks.
//! - **Timing**: the IMU latency against GNSS and the velocity's time of validity, by the estimator the
//!   filter runs in flight (src/nav/timing.rs), fed with the whole record in time order; its cost curve
//!   (the correlation of the gyro's vertical rate with the GNSS course rate at each lag) is kept for
//!   the report.

use crate::eval::allan::{AllanPoint, AllanStream, NoiseTerms, identify};
use crate::nav::GnssFix;
use crate::nav::earth::normal_gravity;
use crate::nav::mech::ImuIncrement;
use crate::nav::timing::{TimeEstimate, TimingConfig, TimingEstimator};
use nalgebra::Vector3;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrateConfig {
    pub static_max_speed_mps: f64,
    pub static_min_s: f64,
    pub static_trim_s: f64,
    pub static_max_rate_rad_s: f64,
    pub static_max_force_err_mps2: f64,
    pub moving_min_speed_mps: f64,
    /// Block length of the moving-noise estimate [s].
    pub block_s: f64,
}

impl Default for CalibrateConfig {
    fn default() -> Self {
        CalibrateConfig {
            static_max_speed_mps: 0.2,
            static_min_s: 5.0,
            static_trim_s: 1.0,
            static_max_rate_rad_s: 2f64.to_radians(),
            static_max_force_err_mps2: 0.5,
            moving_min_speed_mps: 1.0,
            block_s: 1.0,
        }
    }
}

/// One stationary stretch.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StaticStretch {
    pub t0_s: f64,
    pub t1_s: f64,
    pub samples: u64,
    /// Mean angular rate [rad/s] (turn-on bias + earth rate).
    pub gyro_mean_b: [f64; 3],
    /// Mean specific force [m/s²].
    pub accel_mean_b: [f64; 3],
    /// |mean f| − normal gravity [m/s²]: the accelerometer bias along the vertical.
    pub force_excess_mps2: f64,
}

impl StaticStretch {
    pub fn duration_s(&self) -> f64 {
        self.t1_s - self.t0_s
    }
}

/// One moving block: (end time [s], q_gyro, q_accel).
pub type NoiseBlock = (f64, [f64; 3], [f64; 3]);

/// White-noise densities² measured while moving [unit²/Hz]: per axis, over the moving blocks.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MovingNoise {
    pub blocks: usize,
    pub q_gyro_median: [f64; 3],
    pub q_gyro_p90: [f64; 3],
    pub q_accel_median: [f64; 3],
    pub q_accel_p90: [f64; 3],
    /// Every moving block, for the report.
    #[serde(skip)]
    pub series: Vec<NoiseBlock>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct Calibration {
    pub imu_samples: u64,
    pub gnss_fixes: u64,
    /// Median IMU sample interval [s].
    pub imu_dt_s: f64,
    pub statics: Vec<StaticStretch>,
    /// The Allan deviation of the longest stationary stretch and its noise terms (six channels).
    #[serde(skip)]
    pub allan: Option<(usize, Vec<AllanPoint>, [NoiseTerms; 6])>,
    pub moving: Option<MovingNoise>,
    /// The IMU's stamps are late by this much (positive: samples older than their stamps).
    pub imu_latency: Option<TimeEstimate>,
    /// The latency estimator's cost per lag (lag [s], residual Σ(r − x)²), empty when not determined.
    #[serde(skip)]
    pub latency_cost: Vec<(f64, f64)>,
    /// The GNSS velocity's time of validity relative to its stamp.
    pub velocity_offset: Option<TimeEstimate>,
}

fn horizontal_speed(v: &Vector3<f64>) -> f64 {
    v.x.hypot(v.y)
}

/// The GNSS epochs' stationary runs [t0, t1] (untrimmed).
fn static_runs(gnss: &[GnssFix], cfg: &CalibrateConfig) -> Vec<(f64, f64)> {
    let mut runs = Vec::new();
    let mut cur: Option<(f64, f64)> = None;
    for f in gnss {
        let still = f.v_n.is_some_and(|v| {
            horizontal_speed(&v) < cfg.static_max_speed_mps && v.z.abs() < cfg.static_max_speed_mps
        });
        cur = match (cur, still) {
            (Some((a, b)), true) if f.t_s - b <= 1.5 => Some((a, f.t_s)),
            (c, s) => {
                if let Some(r) = c {
                    runs.push(r);
                }
                s.then_some((f.t_s, f.t_s))
            }
        };
    }
    runs.extend(cur);
    runs
}

fn median_of(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// Accumulates one 1 s window of a stationary run.
#[derive(Default, Clone, Copy)]
struct Window {
    n: u64,
    t0: f64,
    t1: f64,
    w: Vector3<f64>,
    f: Vector3<f64>,
}

/// The stationary stretches: GNSS-still runs, then IMU-checked 1 s windows joined where contiguous.
fn stretches(
    imu: &[ImuIncrement],
    runs: &[(f64, f64)],
    gamma: f64,
    cfg: &CalibrateConfig,
) -> Vec<StaticStretch> {
    let mut out = Vec::new();
    for &(a, b) in runs {
        let (a, b) = (a + cfg.static_trim_s, b - cfg.static_trim_s);
        if b - a < cfg.static_min_s {
            continue;
        }
        let i0 = imu.partition_point(|i| i.t_s - i.dt_s < a);
        let i1 = imu.partition_point(|i| i.t_s <= b);
        let mut windows: Vec<Window> = Vec::new();
        for inc in &imu[i0..i1] {
            let k = ((inc.t_s - a) / 1.0).floor() as usize;
            if windows.len() <= k {
                windows.resize(k + 1, Window::default());
            }
            let w = &mut windows[k];
            if w.n == 0 {
                w.t0 = inc.t_s - inc.dt_s;
            }
            w.n += 1;
            w.t1 = inc.t_s;
            w.w += inc.dtheta_b;
            w.f += inc.dvel_b;
        }
        let ok = |w: &Window| {
            let dt = w.t1 - w.t0;
            w.n >= 5
                && dt > 0.5
                && (w.w / dt).norm() < cfg.static_max_rate_rad_s
                && ((w.f / dt).norm() - gamma).abs() < cfg.static_max_force_err_mps2
        };
        let mut k = 0;
        while k < windows.len() {
            if !ok(&windows[k]) {
                k += 1;
                continue;
            }
            let mut acc = windows[k];
            let mut j = k + 1;
            while j < windows.len() && ok(&windows[j]) {
                acc.n += windows[j].n;
                acc.t1 = windows[j].t1;
                acc.w += windows[j].w;
                acc.f += windows[j].f;
                j += 1;
            }
            let dt = acc.t1 - acc.t0;
            if dt >= cfg.static_min_s {
                let w = acc.w / dt;
                let f = acc.f / dt;
                out.push(StaticStretch {
                    t0_s: acc.t0,
                    t1_s: acc.t1,
                    samples: acc.n,
                    gyro_mean_b: [w.x, w.y, w.z],
                    accel_mean_b: [f.x, f.y, f.z],
                    force_excess_mps2: f.norm() - gamma,
                });
            }
            k = j;
        }
    }
    out
}

/// Speed at `t` from the nearest fix with a velocity (None when the nearest is more than 1.5 s away).
fn speed_at(gnss: &[GnssFix], t: f64) -> Option<f64> {
    let i = gnss.partition_point(|f| f.t_s < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|k| gnss.get(k))
        .filter(|f| (f.t_s - t).abs() <= 1.5)
        .min_by(|x, y| (x.t_s - t).abs().total_cmp(&(y.t_s - t).abs()))
        .and_then(|f| f.v_n.map(|v| horizontal_speed(&v)))
}

fn moving_noise(
    imu: &[ImuIncrement],
    gnss: &[GnssFix],
    cfg: &CalibrateConfig,
) -> Option<MovingNoise> {
    let mut series = Vec::new();
    let mut k = 0;
    while k + 3 <= imu.len() {
        let t_start = imu[k].t_s;
        let mut j = k;
        while j < imu.len() && imu[j].t_s - t_start < cfg.block_s {
            j += 1;
        }
        let block = &imu[k..j];
        k = j.max(k + 1);
        if block.len() < 8
            || speed_at(gnss, t_start + 0.5 * cfg.block_s)
                .is_none_or(|s| s < cfg.moving_min_speed_mps)
        {
            continue;
        }
        let dt_mean = (block[block.len() - 1].t_s - block[0].t_s) / (block.len() - 1) as f64;
        // A gap inside the block (more than twice the mean interval) makes its differences meaningless.
        if block
            .windows(2)
            .any(|p| p[1].t_s - p[0].t_s > 2.5 * dt_mean)
            || dt_mean <= 0.0
        {
            continue;
        }
        let (mut sg, mut sa, mut n) = ([0.0; 3], [0.0; 3], 0usize);
        for t in block.windows(3) {
            let (w0, w1, w2) = (t[0].omega_b(), t[1].omega_b(), t[2].omega_b());
            let (f0, f1, f2) = (t[0].f_b(), t[1].f_b(), t[2].f_b());
            let dw = w2 - 2.0 * w1 + w0;
            let df = f2 - 2.0 * f1 + f0;
            for ax in 0..3 {
                sg[ax] += dw[ax] * dw[ax];
                sa[ax] += df[ax] * df[ax];
            }
            n += 1;
        }
        let q = |s: [f64; 3]| s.map(|x| x / n as f64 / 6.0 * dt_mean);
        series.push((block[block.len() - 1].t_s, q(sg), q(sa)));
    }
    if series.is_empty() {
        return None;
    }
    let col = |f: &dyn Fn(&NoiseBlock) -> f64| series.iter().map(f).collect::<Vec<f64>>();
    let per_axis = |gyro: bool, p: Option<f64>| {
        std::array::from_fn(|ax| {
            let v = col(&|s| if gyro { s.1[ax] } else { s.2[ax] });
            match p {
                Some(p) => percentile(v, p),
                None => median_of(v),
            }
        })
    };
    Some(MovingNoise {
        blocks: series.len(),
        q_gyro_median: per_axis(true, None),
        q_gyro_p90: per_axis(true, Some(0.9)),
        q_accel_median: per_axis(false, None),
        q_accel_p90: per_axis(false, Some(0.9)),
        series,
    })
}

/// Chords of about half a second (at least one epoch): on the drive's 4 Hz RTK a one-epoch chord
/// (0.25 s, 2.5 m at 10 m/s) leaves a course rate so noisy that the latency came out 0.214 ± 0.012 s,
/// two epochs 0.262 ± 0.003 s, three and four 0.264 / 0.266 s; the in-flight velocity-based estimator
/// says 0.256 s, and the heading against the course on straight stretches is steadiest at 0.256–0.265.
fn chord_epochs(gnss: &[GnssFix]) -> usize {
    let dt = median_of(
        gnss.windows(2)
            .take(2000)
            .map(|w| w[1].t_s - w[0].t_s)
            .filter(|d| *d > 0.0)
            .collect(),
    );
    if dt.is_finite() && dt > 0.0 {
        ((0.5 / dt).round() as usize).clamp(1, 10)
    } else {
        1
    }
}

/// Runs the timing estimator over the whole record in time order.
fn timing(imu: &[ImuIncrement], gnss: &[GnssFix]) -> TimingEstimator {
    let mut e = TimingEstimator::new(TimingConfig {
        imu_latency: true,
        velocity_offset: true,
        // Report an estimate however uncertain; the caller decides what to write from its σ.
        max_sigma_s: 1.0,
        gated_up: true,
        // The course of the positions, as the hand procedure: no receiver velocity filter enters.
        course_chord_epochs: chord_epochs(gnss),
        ..TimingConfig::default()
    });
    let mut g = gnss.iter().peekable();
    for inc in imu {
        while let Some(f) = g.next_if(|f| f.t_s <= inc.t_s) {
            e.push_gnss(
                f.t_s,
                f.pos.map(|p| (p.lat_rad, p.lon_rad, p.alt_m)),
                f.v_n.as_ref(),
                0.0,
            );
        }
        e.push_imu(inc.t_s, inc.dt_s, &inc.omega_b(), &inc.f_b());
    }
    e
}

/// Everything `calibrate` measures. `imu` in time order (body frame), `gnss` in time order.
pub fn calibrate(imu: &[ImuIncrement], gnss: &[GnssFix], cfg: &CalibrateConfig) -> Calibration {
    let imu_dt_s = median_of(imu.iter().take(5000).map(|i| i.dt_s).collect());
    let gamma = gnss
        .iter()
        .find_map(|f| f.pos)
        .map(|p| normal_gravity(p.lat_rad, p.alt_m))
        .unwrap_or(crate::nav::imu_spec::G0);
    let statics = stretches(imu, &static_runs(gnss, cfg), gamma, cfg);
    let allan = statics
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.duration_s().total_cmp(&b.1.duration_s()))
        .map(|(k, s)| {
            let i0 = imu.partition_point(|i| i.t_s - i.dt_s < s.t0_s);
            let i1 = imu.partition_point(|i| i.t_s <= s.t1_s);
            let mut a = AllanStream::new(imu_dt_s, (i1 - i0) as u64);
            for inc in &imu[i0..i1] {
                let (w, f) = (inc.omega_b(), inc.f_b());
                a.push(&[w.x, w.y, w.z, f.x, f.y, f.z]);
            }
            let pts = a.result();
            let terms: [NoiseTerms; 6] = std::array::from_fn(|ch| identify(&pts, ch));
            (k, pts, terms)
        });
    let moving = moving_noise(imu, gnss, cfg);
    let te = timing(imu, gnss);
    Calibration {
        imu_samples: imu.len() as u64,
        gnss_fixes: gnss.len() as u64,
        imu_dt_s,
        statics,
        allan,
        moving,
        imu_latency: te.imu_latency(),
        latency_cost: te.latency_cost(),
        velocity_offset: te.velocity_offset(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scenario::Scenario;

    /// The s-turns flight (10 s on the pad, four sharp turns) with its IMU stamped `latency` late and an
    /// RTK receiver (2 cm; the velocity's time of validity needs positions good to centimetres) whose
    /// velocity is valid `tov` after its stamp.
    fn flight(seed: u64, latency: f64, tov: f64) -> (Vec<ImuIncrement>, Vec<GnssFix>) {
        flight_still(seed, latency, tov, None)
    }

    fn flight_still(
        seed: u64,
        latency: f64,
        tov: f64,
        still_s: Option<f64>,
    ) -> (Vec<ImuIncrement>, Vec<GnssFix>) {
        let mut sc = Scenario::builtin("s-turns").unwrap();
        if let Some(s) = still_s {
            // The first segment is the time on the pad.
            sc.segments[0][5] = s;
            sc.still_s = s;
        }
        sc.gnss.rate_hz = 5.0;
        sc.gnss.latency_s = 0.0;
        sc.gnss.std_pos_ned_m = [0.02, 0.02, 0.04];
        sc.gnss.velocity_time_offset_s = tov;
        let f = sc.fly(seed).unwrap();
        let imu = f
            .imu
            .into_iter()
            .map(|mut i| {
                i.t_s += latency;
                i
            })
            .collect();
        (imu, f.gnss)
    }

    #[test]
    fn latency_and_velocity_time_of_validity_are_recovered_on_simulated_flights() {
        // Measured (31 seeds each at 0.05, 0.15, 0.3 s): worst latency error 3.25 ms from the
        // chords of the positions (from the velocity's course before them: 5.3 ms, consistently
        // ~5 ms short), velocity offset 2.8 ms; the issue asks 5 and 10 ms.
        let mut worst = (0.0f64, 0.0f64);
        for latency in [0.05, 0.15, 0.3] {
            for seed in 1..=31 {
                let (imu, gnss) = flight(seed, latency, -0.1);
                let c = calibrate(&imu, &gnss, &CalibrateConfig::default());
                let l = c.imu_latency.expect("latency found");
                let v = c.velocity_offset.expect("velocity offset found");
                worst.0 = worst.0.max((l.value_s - latency).abs());
                worst.1 = worst.1.max((v.value_s + 0.1).abs());
                assert!(l.sigma_s < 0.01 && v.sigma_s < 0.01, "{l:?} {v:?}");
            }
        }
        println!(
            "worst latency error {:.5} s, velocity offset {:.5} s",
            worst.0, worst.1
        );
        assert!(worst.0 < 0.0045, "latency off by {} s", worst.0);
        assert!(worst.1 < 0.01, "velocity offset off by {} s", worst.1);
    }

    #[test]
    fn the_pad_is_found_and_the_white_noise_in_motion_is_the_sensor_s() {
        let (imu, gnss) = flight_still(3, 0.0, 0.0, Some(30.0));
        let c = calibrate(&imu, &gnss, &CalibrateConfig::default());
        assert!(!c.statics.is_empty(), "no stationary stretch");
        // 30 s still from t = 0, trimmed by 1 s at either end.
        let s = c.statics[0];
        assert!(s.t0_s < 1.5 && s.t1_s > 28.0 && s.t1_s <= 30.0, "{s:?}");
        // In motion the white noise is the simulated sensor's (no vibration here).
        let crate::sim::errors::ImuErrorModel::Physical(spec) = Scenario::builtin("s-turns")
            .unwrap()
            .imu_error_model()
            .unwrap()
        else {
            panic!("s-turns simulates a physical model")
        };
        let m = c.moving.as_ref().expect("moving blocks");
        assert!(m.blocks > 200, "{} moving blocks", m.blocks);
        for ax in 0..3 {
            let g = m.q_gyro_median[ax].sqrt() / spec.gyro_arw[ax];
            let a = m.q_accel_median[ax].sqrt() / spec.accel_vrw[ax];
            println!("axis {ax}: measured / simulated white noise gyro {g:.3}, accel {a:.3}");
            assert!(
                (g - 1.0).abs() < 0.05 && (a - 1.0).abs() < 0.05,
                "axis {ax}: {g} {a}"
            );
        }
    }
}
