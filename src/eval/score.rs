//! The per-run score of a study (and of `navfuse eval run`): every figure the seed study computed, the
//! absolute errors, heading convergence and consistency, from one stream of solutions against a truth.
//!
//! Definitions (errors are estimate − truth; positions NED metres, attitude wrapped ZYX Euler angles):
//! - **Relative errors** as the seed defined them: |position error| (3-D) divided by the largest
//!   distance from the start the truth reaches; |roll| and |pitch| error / 90°; |heading| error / 180°.
//!   Mean and σ over the run's epochs.
//! - **Absolute errors**: horizontal and vertical position [m], velocity norm [m/s], |roll|, |pitch|,
//!   |yaw| [deg]: mean, σ, RMS, max over the whole run and over the *steady window* — the last two
//!   thirds of the run (the seed's window for its heading slope: the first third is the transient).
//! - **Heading convergence time**: seconds from the start after which |yaw error| stays below
//!   `converged_deg` (2°) to the end; none if it never does.
//! - **Heading slope**: least-squares slope of |yaw error| over the steady window [deg/min] — the seed's
//!   convergence indicator (≈ 0 converged, > 0 diverging).
//! - **Consistency**: fraction of epochs whose N, E and D errors all lie within 3σ; the same for yaw;
//!   the mean position NEES (Σ (e/σ)² over N, E, D with the filter's σ, diagonal; 3 when consistent).
//! - **False confidence**: epochs reporting σ_yaw < 2° while the yaw error exceeds 5°.
//! - **Diverged**: a non-finite solution (state or σ), no solution at all, more than 1 % of the IMU samples rejected
//!   as impossible, a horizontal error beyond `diverge_horizontal_m`, more than 1 % of the epochs
//!   falsely confident, or a yaw RMS above `diverge_yaw_deg` (45°) over the steady window (the heading
//!   is lost, even if GNSS keeps the position). A diverged run keeps its (finite) scores and carries the
//!   flag and the reason.

use super::compare::{Estimate, Truth, epoch_error};
use crate::nav::Mode;
use crate::nav::earth::Geodetic;
use serde::{Deserialize, Serialize};

/// Running mean / σ / RMS / max of one non-negative error.
#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    n: u64,
    sum: f64,
    sum2: f64,
    max: f64,
}

impl Acc {
    fn push(&mut self, x: f64) {
        if x.is_finite() {
            self.n += 1;
            self.sum += x;
            self.sum2 += x * x;
            self.max = self.max.max(x);
        }
    }
    fn stats(&self) -> Option<ErrStats> {
        (self.n > 0).then(|| {
            let n = self.n as f64;
            let mean = self.sum / n;
            ErrStats {
                mean,
                std: (self.sum2 / n - mean * mean).max(0.0).sqrt(),
                rms: (self.sum2 / n).sqrt(),
                max: self.max,
            }
        })
    }
}

/// Mean, σ, RMS and max of an error magnitude.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrStats {
    pub mean: f64,
    pub std: f64,
    pub rms: f64,
    pub max: f64,
}

/// The absolute errors of one window.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct WindowErrors {
    pub horizontal_m: Option<ErrStats>,
    pub vertical_m: Option<ErrStats>,
    pub velocity_mps: Option<ErrStats>,
    pub roll_deg: Option<ErrStats>,
    pub pitch_deg: Option<ErrStats>,
    pub yaw_deg: Option<ErrStats>,
}

/// A run whose filter needed more than this many resets, or divergence inflations, or rejected more
/// than this fraction of its GNSS updates, did not work, whatever its errors: it is diverged.
pub const MAX_RESETS: u64 = 2;
pub const MAX_DIVERGENCES: u64 = 5;
pub const MAX_FIX_REJECTED: f64 = 0.2;

/// Everything one run is scored by.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RunScore {
    pub epochs: u64,
    pub diverged: bool,
    /// Why the run counts as diverged (empty when it does not).
    pub diverged_reason: String,
    pub rel_position: Option<(f64, f64)>,
    pub rel_roll: Option<(f64, f64)>,
    pub rel_pitch: Option<(f64, f64)>,
    pub rel_heading: Option<(f64, f64)>,
    pub whole: WindowErrors,
    pub steady: WindowErrors,
    pub t_converged_s: Option<f64>,
    pub heading_slope_deg_per_min: Option<f64>,
    pub final_yaw_error_deg: Option<f64>,
    pub within_3sigma_pos: Option<f64>,
    pub within_3sigma_yaw: Option<f64>,
    pub nees_pos: Option<f64>,
    pub false_confidence_epochs: u64,
    /// How many `false_confidence_epochs` a filter whose heading σ fits would have by chance on the
    /// same epochs: Σ over the epochs with σ_yaw below the confidence threshold of
    /// P(|N(0, σ_yaw²)| > the error threshold). A σ just under 2° is wrong by more than 5° on 1.2 %
    /// of the epochs when it fits exactly, so the count alone cannot tell bad luck from a misfit;
    /// this expectation is exact whatever the errors' time correlation (a sum of marginals).
    #[serde(default)]
    pub false_confidence_expected: f64,
    /// First time out of mode `align`, seconds from the start.
    pub t_nav_s: Option<f64>,
    pub imu_rejected: u64,
    pub non_finite: u64,
    /// The engine's position/velocity resets, divergence inflations, and the fraction of GNSS
    /// position and velocity updates it rejected (`None`: no update tried).
    #[serde(default)]
    pub resets: u64,
    #[serde(default)]
    pub divergences: u64,
    #[serde(default)]
    pub fix_rejected_fraction: Option<f64>,
    /// The largest gyro noise scale the heading audit reached (1: none).
    #[serde(default)]
    pub gyro_noise_scale_max: f64,
    /// Times a straight's significant heading drift widened the vertical gyro bias' variance.
    #[serde(default)]
    pub heading_bias_floors: u64,
    /// Mean of (yaw error / σ_yaw)² over the epochs with a σ (expectation 1 when the published σ
    /// fits; the "within a factor 2" is 0.5 … 2).
    #[serde(default)]
    pub nees_yaw: Option<f64>,
    /// The effective number of independent samples in `nees_yaw` (the epochs' count over twice the
    /// integrated autocorrelation time of yaw error / σ_yaw, sampled every 0.1 s): a flight's heading
    /// error is correlated over whole straights, so a run's yaw NEES is, for a filter whose σ fits,
    /// about χ²ᵥ/ν with this ν — not the epochs' count.
    #[serde(default)]
    pub nees_yaw_dof: Option<f64>,
    /// The probability that a filter whose σ fits has `nees_yaw` within a factor 2 (0.5 … 2) with
    /// `nees_yaw_dof` samples: summed over runs, what the "within a factor 2" can be.
    #[serde(default)]
    pub nees_yaw_band_p: Option<f64>,
}

/// The spacing of the normalized yaw errors kept for [`RunScore::nees_yaw_dof`] [s].
const YAW_Z_INTERVAL_S: f64 = 0.1;

/// The longest lag of [`effective_dof`]'s autocorrelation sum [samples]: 10 min at
/// [`YAW_Z_INTERVAL_S`], so that an hours-long run whose error never decorrelates costs
/// O(n · 6000), not O(n²).
const MAX_LAG: usize = 6000;

/// (ν, P(0.5 ≤ χ²ᵥ/ν ≤ 2)) of a series of normalized errors: ν = n / (2 τ), τ the integrated
/// autocorrelation time in samples (½ + the sum of the autocorrelations up to the first below 0.05,
/// the initial positive sequence, at most [`MAX_LAG`]), ν at most n.
pub fn effective_dof(z: &[f64]) -> Option<(f64, f64)> {
    let n = z.len();
    if n < 2 {
        return None;
    }
    let c0 = z.iter().map(|v| v * v).sum::<f64>() / n as f64;
    if !(c0 > 0.0 && c0.is_finite()) {
        return None;
    }
    let mut tau = 0.5;
    for lag in 1..(n / 2).min(MAX_LAG) {
        let c = z[lag..].iter().zip(z).map(|(a, b)| a * b).sum::<f64>() / (n - lag) as f64 / c0;
        if c < 0.05 {
            break;
        }
        tau += c;
    }
    let nu = (n as f64 / (2.0 * tau)).min(n as f64);
    let p =
        crate::nav::stats::gamma_p(0.5 * nu, nu) - crate::nav::stats::gamma_p(0.5 * nu, 0.25 * nu);
    Some((nu, p))
}

/// P(|Z| > k) for a standard normal Z: the χ²₁ upper tail at k², Q(½, k²/2). Through the
/// regularized upper gamma function directly, not 1 − P, so that the tails far below 1e−16 that
/// most epochs contribute stay tails instead of rounding noise.
fn normal_two_sided_tail(k: f64) -> f64 {
    crate::nav::stats::gamma_q(0.5, 0.5 * k * k)
}

/// Thresholds of the score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoreConfig {
    pub converged_deg: f64,
    pub confident_deg: f64,
    pub wrong_deg: f64,
    pub diverge_horizontal_m: f64,
    /// A yaw RMS above this over the steady window: the heading is lost [deg].
    pub diverge_yaw_deg: f64,
    /// Record a trace for plots every this many seconds (0: none).
    pub trace_interval_s: f64,
}

impl Default for ScoreConfig {
    fn default() -> Self {
        ScoreConfig {
            converged_deg: 2.0,
            confident_deg: 2.0,
            wrong_deg: 5.0,
            diverge_horizontal_m: 1000.0,
            diverge_yaw_deg: 45.0,
            trace_interval_s: 0.0,
        }
    }
}

/// One traced epoch (for plots): seconds from the start, truth and estimate NE positions relative to
/// the truth's start [m], NED error and σ [m], yaw error and σ [deg].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TracePoint {
    pub t_s: f64,
    pub truth_ne_m: [f64; 2],
    pub est_ne_m: [f64; 2],
    pub err_ned_m: [f64; 3],
    pub std_ned_m: [f64; 3],
    pub yaw_err_deg: Option<f64>,
    pub yaw_std_deg: Option<f64>,
    pub mode: Mode,
}

/// Accumulates a [`RunScore`] from a stream of solutions.
#[derive(Debug, Clone)]
pub struct RunScorer<'a> {
    truth: &'a Truth,
    cfg: ScoreConfig,
    t_start: f64,
    steady_from: f64,
    origin: Option<Geodetic>,
    max_extent_m: f64,
    rel: [Acc; 4],
    whole: [Acc; 6],
    steady: [Acc; 6],
    /// The first epoch with |yaw| below the threshold since the last one above it.
    conv_candidate: Option<f64>,
    slope: [f64; 5],
    final_yaw: Option<f64>,
    within_pos: (u64, u64),
    within_yaw: (u64, u64),
    nees: Acc,
    nees_yaw: Acc,
    /// yaw error / σ_yaw every [`YAW_Z_INTERVAL_S`], and the time of the next.
    yaw_z: Vec<f64>,
    next_yaw_z: f64,
    false_conf: u64,
    false_conf_expected: f64,
    t_nav: Option<f64>,
    non_finite: u64,
    max_horizontal: f64,
    next_trace: f64,
    pub trace: Vec<TracePoint>,
}

impl<'a> RunScorer<'a> {
    /// `span` = (start, end) of the run [s]; the steady window is its last two thirds.
    pub fn new(truth: &'a Truth, span: (f64, f64), cfg: ScoreConfig) -> Self {
        let origin = truth.records().first().and_then(|r| r.pos);
        let max_extent_m = origin
            .map(|o| {
                truth
                    .records()
                    .iter()
                    .filter_map(|r| r.pos.map(|p| p.ned_from(&o).norm()))
                    .fold(0.0, f64::max)
            })
            .unwrap_or(0.0);
        RunScorer {
            truth,
            cfg,
            t_start: span.0,
            steady_from: span.0 + (span.1 - span.0) / 3.0,
            origin,
            max_extent_m,
            rel: [Acc::default(); 4],
            whole: [Acc::default(); 6],
            steady: [Acc::default(); 6],
            conv_candidate: None,
            slope: [0.0; 5],
            final_yaw: None,
            within_pos: (0, 0),
            within_yaw: (0, 0),
            nees: Acc::default(),
            nees_yaw: Acc::default(),
            yaw_z: Vec::new(),
            next_yaw_z: f64::NEG_INFINITY,
            false_conf: 0,
            false_conf_expected: 0.0,
            t_nav: None,
            non_finite: 0,
            max_horizontal: 0.0,
            next_trace: f64::NEG_INFINITY,
            trace: Vec::new(),
        }
    }

    pub fn push(&mut self, est: &Estimate, mode: Mode) {
        // A non-finite σ is as broken as a non-finite state: the run has diverged.
        let finite = est.pos.is_none_or(|p| p.is_finite())
            && est.v_n.is_none_or(|v| v.iter().all(|x| x.is_finite()))
            && est.euler.is_none_or(|v| v.iter().all(|x| x.is_finite()))
            && est
                .std_pos_ned_m
                .is_none_or(|v| v.iter().all(|x| x.is_finite()))
            && est
                .std_euler
                .is_none_or(|v| v.iter().all(|x| x.is_finite()));
        if !finite {
            self.non_finite += 1;
            return;
        }
        if mode != Mode::Align && self.t_nav.is_none() {
            self.t_nav = Some(est.t_s - self.t_start);
        }
        let Some(tr) = self.truth.at(est.t_s, 1.0) else {
            return;
        };
        let e = epoch_error(est, &tr);
        let steady = est.t_s >= self.steady_from;
        let mut vals = [f64::NAN; 6];
        if let Some(d) = e.pos_ned_m {
            let h = (d.x * d.x + d.y * d.y).sqrt();
            self.max_horizontal = self.max_horizontal.max(h);
            vals[0] = h;
            vals[1] = d.z.abs();
            if self.max_extent_m > 0.0 {
                self.rel[0].push(d.norm() / self.max_extent_m);
            }
            if let Some(s) = est.std_pos_ned_m {
                if s.iter().all(|v| *v > 0.0 && v.is_finite()) {
                    self.within_pos.1 += 1;
                    if (0..3).all(|i| d[i].abs() <= 3.0 * s[i]) {
                        self.within_pos.0 += 1;
                    }
                    self.nees.push((0..3).map(|i| (d[i] / s[i]).powi(2)).sum());
                }
            }
        }
        if let Some(v) = e.vel_mps {
            vals[2] = v.norm();
        }
        if let Some(a) = e.euler {
            vals[3] = a.x.to_degrees().abs();
            vals[4] = a.y.to_degrees().abs();
            self.rel[1].push(vals[3] / 90.0);
            self.rel[2].push(vals[4] / 90.0);
        }
        let yaw_std = est.std_euler.map(|s| s.z.to_degrees());
        if let Some(y) = e.yaw {
            let yd = y.to_degrees();
            vals[5] = yd.abs();
            self.rel[3].push(yd.abs() / 180.0);
            if yd.abs() >= self.cfg.converged_deg {
                self.conv_candidate = None;
            } else {
                self.conv_candidate.get_or_insert(est.t_s);
            }
            self.final_yaw = Some(yd);
            if steady {
                let x = (est.t_s - self.steady_from) / 60.0;
                let s = &mut self.slope;
                s[0] += 1.0;
                s[1] += x;
                s[2] += x * x;
                s[3] += yd.abs();
                s[4] += x * yd.abs();
            }
            if let Some(s) = yaw_std {
                if s.is_finite() && s > 0.0 {
                    self.within_yaw.1 += 1;
                    if yd.abs() <= 3.0 * s {
                        self.within_yaw.0 += 1;
                    }
                    self.nees_yaw.push((yd / s).powi(2));
                    if est.t_s >= self.next_yaw_z {
                        self.next_yaw_z = est.t_s + YAW_Z_INTERVAL_S - 1e-9;
                        self.yaw_z.push(yd / s);
                    }
                    if s < self.cfg.confident_deg {
                        if yd.abs() > self.cfg.wrong_deg {
                            self.false_conf += 1;
                        }
                        self.false_conf_expected += normal_two_sided_tail(self.cfg.wrong_deg / s);
                    }
                }
            }
        }
        for (i, v) in vals.iter().enumerate() {
            self.whole[i].push(*v);
            if steady {
                self.steady[i].push(*v);
            }
        }
        if self.cfg.trace_interval_s > 0.0 && est.t_s >= self.next_trace {
            self.next_trace = est.t_s + self.cfg.trace_interval_s - 1e-9;
            let ne = |p: Option<Geodetic>| match (p, self.origin) {
                (Some(p), Some(o)) => {
                    let d = p.ned_from(&o);
                    [d.x, d.y]
                }
                _ => [f64::NAN; 2],
            };
            let d = e
                .pos_ned_m
                .map(|d| [d.x, d.y, d.z])
                .unwrap_or([f64::NAN; 3]);
            let s = est
                .std_pos_ned_m
                .map(|s| [s.x, s.y, s.z])
                .unwrap_or([f64::NAN; 3]);
            self.trace.push(TracePoint {
                t_s: est.t_s - self.t_start,
                truth_ne_m: ne(tr.pos),
                est_ne_m: ne(est.pos),
                err_ned_m: d,
                std_ned_m: s,
                yaw_err_deg: e.yaw.map(f64::to_degrees),
                yaw_std_deg: yaw_std,
                mode,
            });
        }
    }

    /// The score, with the engine's counters.
    pub fn finish(self, st: &crate::nav::engine::EngineStats) -> RunScore {
        let (imu_samples, imu_rejected) = (st.imu_samples, st.imu_rejected);
        let dof = effective_dof(&self.yaw_z);
        let tried = st.pos_accepted + st.pos_rejected + st.vel_accepted + st.vel_rejected;
        let fix_rejected =
            (tried > 0).then(|| (st.pos_rejected + st.vel_rejected) as f64 / tried as f64);
        let stats = |a: &[Acc; 6]| WindowErrors {
            horizontal_m: a[0].stats(),
            vertical_m: a[1].stats(),
            velocity_mps: a[2].stats(),
            roll_deg: a[3].stats(),
            pitch_deg: a[4].stats(),
            yaw_deg: a[5].stats(),
        };
        let ms = |a: &Acc| a.stats().map(|s| (s.mean, s.std));
        let epochs = self.whole.iter().map(|a| a.n).max().unwrap_or(0);
        let t_conv = self.conv_candidate.map(|t| t - self.t_start);
        let s = &self.slope;
        let den = s[0] * s[2] - s[1] * s[1];
        let slope = (s[0] >= 3.0 && den > 0.0).then(|| (s[0] * s[4] - s[1] * s[3]) / den);
        let frac = |(a, b): (u64, u64)| (b > 0).then(|| a as f64 / b as f64);
        let total = imu_samples + imu_rejected;
        let reason = if self.non_finite > 0 {
            "non-finite solution".to_string()
        } else if total > 0 && imu_rejected as f64 > 0.01 * total as f64 {
            // Before "no solution": it says why there is none.
            format!("{imu_rejected} of {total} IMU samples impossible")
        } else if epochs == 0 {
            "no solution".to_string()
        } else if self.max_horizontal > self.cfg.diverge_horizontal_m {
            format!(
                "horizontal error {:.0} m > {:.0} m",
                self.max_horizontal, self.cfg.diverge_horizontal_m
            )
        } else if self.false_conf as f64 > 0.01 * epochs as f64 {
            format!(
                "confidently wrong heading on {} of {epochs} epochs",
                self.false_conf
            )
        } else if let Some(y) = self.steady[5]
            .stats()
            .filter(|y| y.rms > self.cfg.diverge_yaw_deg)
        {
            format!(
                "heading lost: yaw RMS {:.0}° > {:.0}° over the steady window",
                y.rms, self.cfg.diverge_yaw_deg
            )
        } else if st.resets > MAX_RESETS {
            format!(
                "{} position/velocity resets (more than {MAX_RESETS})",
                st.resets
            )
        } else if st.divergences > MAX_DIVERGENCES {
            format!(
                "{} divergence inflations (more than {MAX_DIVERGENCES})",
                st.divergences
            )
        } else if let Some(f) = fix_rejected.filter(|f| *f > MAX_FIX_REJECTED) {
            format!(
                "{:.0} % of the GNSS updates rejected (more than {:.0} %)",
                100.0 * f,
                100.0 * MAX_FIX_REJECTED
            )
        } else {
            String::new()
        };
        RunScore {
            epochs,
            diverged: !reason.is_empty(),
            diverged_reason: reason,
            rel_position: ms(&self.rel[0]),
            rel_roll: ms(&self.rel[1]),
            rel_pitch: ms(&self.rel[2]),
            rel_heading: ms(&self.rel[3]),
            whole: stats(&self.whole),
            steady: stats(&self.steady),
            t_converged_s: t_conv,
            heading_slope_deg_per_min: slope,
            final_yaw_error_deg: self.final_yaw,
            within_3sigma_pos: frac(self.within_pos),
            within_3sigma_yaw: frac(self.within_yaw),
            nees_pos: self.nees.stats().map(|s| s.mean),
            false_confidence_epochs: self.false_conf,
            false_confidence_expected: self.false_conf_expected,
            t_nav_s: self.t_nav,
            imu_rejected,
            non_finite: self.non_finite,
            resets: st.resets,
            divergences: st.divergences,
            fix_rejected_fraction: fix_rejected,
            gyro_noise_scale_max: st.max_heading_scale.max(1.0),
            heading_bias_floors: st.heading_bias_floors,
            nees_yaw: self.nees_yaw.stats().map(|s| s.mean),
            nees_yaw_dof: dof.map(|d| d.0),
            nees_yaw_band_p: dof.map(|d| d.1),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensors::logs::NavRecord;
    use nalgebra::Vector3;

    #[test]
    fn the_yaw_nees_counts_its_independent_samples_not_its_epochs() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let n = Normal::new(0.0, 1.0).unwrap();
        // White normalized errors: every sample counts (ν = n within its noise),
        let white: Vec<f64> = (0..4000).map(|_| n.sample(&mut rng)).collect();
        let (nu, p) = effective_dof(&white).unwrap();
        assert!((3400.0..=4000.0).contains(&nu), "{nu}");
        assert!(p > 0.999, "{p}");
        // an AR(1) error with ρ = 0.9 has τ = (1 + ρ) / (2 (1 − ρ)) = 9.5 samples: ν ≈ n / 19,
        let mut x = 0.0;
        let ar: Vec<f64> = (0..20000)
            .map(|_| {
                x = 0.9 * x + (1.0f64 - 0.81).sqrt() * n.sample(&mut rng);
                x
            })
            .collect();
        let (nu, _) = effective_dof(&ar).unwrap();
        assert!(
            (20000.0 / 19.0 * 0.8..20000.0 / 19.0 * 1.25).contains(&nu),
            "{nu}"
        );
        // two uncorrelated samples count as two, and the band's probability is that of χ²ᵥ/ν —
        // for ν = 1, P(0.5 ≤ χ²₁ ≤ 2) = 0.3222.
        let two = effective_dof(&[1.0, -1.0]).unwrap();
        assert_eq!(two.0, 2.0);
        let p1 = crate::nav::stats::chi2_cdf(1, 2.0) - crate::nav::stats::chi2_cdf(1, 0.5);
        assert!((p1 - 0.3222).abs() < 1e-3, "{p1}");
        let nu1 = crate::nav::stats::gamma_p(0.5, 1.0) - crate::nav::stats::gamma_p(0.5, 0.25);
        assert!((nu1 - p1).abs() < 1e-12);
        assert!(effective_dof(&[]).is_none() && effective_dof(&[0.0, 0.0]).is_none());
    }

    const T0: f64 = 100.0;

    /// A straight truth north at 10 m/s for 300 s, heading 0, at 1 Hz.
    fn truth() -> Truth {
        let o = Geodetic::from_deg(40.0, -105.0, 1500.0);
        Truth::new(
            (0..=300)
                .map(|k| NavRecord {
                    t_s: T0 + k as f64,
                    pos: Some(o.offset_ned(&Vector3::new(10.0 * k as f64, 0.0, 0.0))),
                    v_n: Some(Vector3::new(10.0, 0.0, 0.0)),
                    euler_deg: Some(Vector3::zeros()),
                    yaw_deg: Some(0.0),
                    ..Default::default()
                })
                .collect(),
        )
    }

    /// An estimate at `k` s: `north_err` m off, yaw `yaw_err` ° off, with σ.
    fn est(k: f64, north_err: f64, yaw_err: f64, std_n: f64, std_yaw: f64) -> Estimate {
        let o = Geodetic::from_deg(40.0, -105.0, 1500.0);
        Estimate {
            t_s: T0 + k,
            pos: Some(o.offset_ned(&Vector3::new(10.0 * k + north_err, 0.0, 0.0))),
            v_n: Some(Vector3::new(10.0, 0.0, 0.0)),
            euler: Some(Vector3::new(0.0, 0.0, yaw_err.to_radians())),
            std_pos_ned_m: Some(Vector3::new(std_n, std_n, std_n)),
            std_euler: Some(Vector3::new(0.01, 0.01, std_yaw.to_radians())),
        }
    }

    fn score(f: impl Fn(f64) -> Estimate) -> RunScore {
        score_with(
            f,
            &crate::nav::engine::EngineStats {
                imu_samples: 30_000,
                ..Default::default()
            },
        )
    }

    fn score_with(f: impl Fn(f64) -> Estimate, st: &crate::nav::engine::EngineStats) -> RunScore {
        let tr = truth();
        let mut s = RunScorer::new(&tr, (T0, T0 + 300.0), ScoreConfig::default());
        for k in 0..=300 {
            s.push(&f(k as f64), Mode::Nav);
        }
        s.finish(st)
    }

    #[test]
    fn resets_divergences_and_rejected_fixes_enter_the_diverged_rule() {
        use crate::nav::engine::EngineStats;
        let good = |k| est(k, 0.1, 0.1, 1.0, 1.0);
        let st = |resets, divergences, pos_rejected| EngineStats {
            imu_samples: 30_000,
            pos_accepted: 300 - pos_rejected,
            pos_rejected,
            vel_accepted: 300,
            resets,
            divergences,
            ..Default::default()
        };
        // At the limits: fine, and the columns say so.
        let r = score_with(good, &st(2, 5, 120));
        assert!(!r.diverged, "{}", r.diverged_reason);
        assert_eq!((r.resets, r.divergences), (2, 5));
        assert!((r.fix_rejected_fraction.unwrap() - 0.2).abs() < 1e-12);
        // One more of each: diverged, with the reason.
        let r = score_with(good, &st(3, 0, 0));
        assert!(r.diverged && r.diverged_reason.contains("3 position/velocity resets"));
        let r = score_with(good, &st(0, 6, 0));
        assert!(r.diverged && r.diverged_reason.contains("6 divergence inflations"));
        let r = score_with(good, &st(0, 0, 121));
        assert!(
            r.diverged
                && r.diverged_reason
                    .contains("20 % of the GNSS updates rejected"),
            "{}",
            r.diverged_reason
        );
    }

    #[test]
    fn relative_errors_are_the_seeds_fractions() {
        // 30 m off in a run that reaches 3000 m from the start: 1 %; a 9° yaw error: 5 % of 180°.
        let r = score(|k| est(k, 30.0, 9.0, 10.0, 5.0));
        let (m, sd) = r.rel_position.unwrap();
        assert!((m - 0.01).abs() < 1e-4 && sd < 1e-4, "{m} {sd}");
        assert!((r.rel_heading.unwrap().0 - 0.05).abs() < 1e-9);
        // (the geodetic offset and difference agree to millimetres over 3 km)
        assert!((r.whole.horizontal_m.unwrap().rms - 30.0).abs() < 1e-2);
    }

    #[test]
    fn convergence_time_is_from_the_start_to_the_last_entry_below_2_degrees() {
        // 10° until 50 s, 1° until 80 s, 3° at 90 s, then 0.5°: converged at 91 s.
        let r = score(|k| {
            let y = if k < 50.0 {
                10.0
            } else if k < 90.0 {
                1.0
            } else if k < 91.0 {
                3.0
            } else {
                0.5
            };
            est(k, 0.0, y, 1.0, 5.0)
        });
        assert_eq!(r.t_converged_s, Some(91.0));
        // Never below 2°: none.
        assert_eq!(score(|k| est(k, 0.0, 4.0, 1.0, 5.0)).t_converged_s, None);
    }

    #[test]
    fn the_heading_slope_is_the_steady_windows_least_squares_slope() {
        // |yaw error| growing 1.5° per minute: slope 1.5 °/min.
        let r = score(|k| est(k, 0.0, 1.5 * k / 60.0, 1.0, 50.0));
        let s = r.heading_slope_deg_per_min.unwrap();
        assert!((s - 1.5).abs() < 1e-9, "{s}");
    }

    #[test]
    fn nees_and_3_sigma_fractions_follow_the_reported_sigma() {
        // 2 m off north with σ 1 m on each axis: NEES 4, inside 3σ; with σ 0.5 m: NEES 16, outside.
        let r = score(|k| est(k, 2.0, 0.0, 1.0, 1.0));
        assert!((r.nees_pos.unwrap() - 4.0).abs() < 1e-3, "{:?}", r.nees_pos);
        assert_eq!(r.within_3sigma_pos, Some(1.0));
        let r = score(|k| est(k, 2.0, 0.0, 0.5, 1.0));
        assert!(
            (r.nees_pos.unwrap() - 16.0).abs() < 4e-3,
            "{:?}",
            r.nees_pos
        );
        assert_eq!(r.within_3sigma_pos, Some(0.0));
        // The heading's: 3° off with σ 1.5°, NEES 4; with σ 6°, 0.25.
        let r = score(|k| est(k, 0.0, 3.0, 1.0, 1.5));
        assert!((r.nees_yaw.unwrap() - 4.0).abs() < 1e-9, "{:?}", r.nees_yaw);
        let r = score(|k| est(k, 0.0, 3.0, 1.0, 6.0));
        assert!(
            (r.nees_yaw.unwrap() - 0.25).abs() < 1e-9,
            "{:?}",
            r.nees_yaw
        );
    }

    #[test]
    fn false_confidence_counts_small_sigma_with_large_errors_and_marks_the_run() {
        // 6° wrong with σ 1.5° for 10 epochs out of 301: 3.3 % > 1 % → diverged.
        let r = score(|k| {
            if (100.0..110.0).contains(&k) {
                est(k, 0.0, 6.0, 1.0, 1.5)
            } else {
                est(k, 0.0, 0.5, 1.0, 1.5)
            }
        });
        assert_eq!(r.false_confidence_epochs, 10);
        assert!(r.diverged && r.diverged_reason.contains("confidently wrong"));
        // What a σ of 1.5° that fits would give by chance on the 301 epochs: 301 · P(|Z| > 5/1.5).
        let chance = 301.0 * 8.581_206_663_936_747e-4;
        assert!(
            (r.false_confidence_expected - chance).abs() < 1e-9 * chance,
            "{} vs {chance}",
            r.false_confidence_expected
        );
        // The same error with an honest σ (10°): no false confidence, not diverged.
        let r = score(|k| est(k, 0.0, 6.0, 1.0, 10.0));
        assert_eq!(r.false_confidence_epochs, 0);
        assert_eq!(r.false_confidence_expected, 0.0, "σ 10° is not confident");
        assert!(!r.diverged, "{}", r.diverged_reason);
    }

    #[test]
    fn a_non_finite_sigma_and_a_lost_heading_count_as_diverged() {
        let r = score(|k| est(k, 0.0, 0.0, if k == 150.0 { f64::NAN } else { 1.0 }, 1.0));
        assert!(r.diverged && r.diverged_reason.contains("non-finite"));
        let r = score(|k| est(k, 0.0, 90.0, 1.0, 60.0));
        assert!(
            r.diverged && r.diverged_reason.contains("heading lost"),
            "{}",
            r.diverged_reason
        );
    }
}
