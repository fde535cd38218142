//! What keeps the filter honest when its IMU model is wrong: a vibration meter that floors the process
//! noise at what the sensor actually shows, an innovation-based adaptive scale on the process and
//! measurement noise, and a divergence detector that tells one bad fix from a filter that has lost GNSS.
//!
//! Frames: the vibration meter works per IMU (body FRD) axis; innovations are NED. Pure, no I/O.
//!
//! **Vibration meter.** Engine and rotor vibration is white noise to a 15-state filter: its angle and
//! velocity random walk is what the process noise must cover, and a datasheet's figure (taken on a quiet
//! bench) can be two orders of magnitude below it. Per axis, the meter takes the second difference of
//! the sampled rate, d = x[k+1] − 2x[k] + x[k−1]: for white noise of σ per sample E[d²] = 6σ², while a
//! motion that varies linearly over two sample intervals cancels exactly and a smooth manoeuvre adds only
//! its second derivative × dt² (a 1 rad/s² angular acceleration changing at 10 rad/s³ adds 1e−3 rad/s at
//! 100 Hz, against 0.01–0.1 rad/s of vibration). It averages d² over blocks of `block_s`, converts each to
//! a density² q = σ²·dt̄ (the variance rate of the integrated angle or velocity), and reports, per axis,
//! the largest of the last `blocks` blocks (a sliding window of `block_s × blocks`, 10 s by default):
//! quick to rise when the vibration starts, holding for the window when it stops, and on the safe side
//! by design — 15–40 % above a stationary white noise at 100 Hz (the mean of the blocks would be within
//! ±6 %, and on the real drive it left the heading noticeably worse: p95 of yaw − course 4.7° against
//! 1.6°). Repeated samples (a logger reading one sample twice) are skipped.
//!
//! **Adaptation.** Innovation-based adaptive estimation (Mehra, "Approaches to adaptive filtering",
//! IEEE TAC 17, 1972; Mohamed & Schwarz, "Adaptive Kalman filtering for INS/GPS", J. Geodesy 73, 1999):
//! the normalized innovation squared per degree of freedom, NIS/m, has expectation 1 when the model fits.
//! Its running mean over a window of `window` updates of one kind (exponentially weighted) estimates the
//! ratio of the actual to the predicted innovation covariance. When it stays above 1.5 the predicted
//! covariance H·P·Hᵀ + R is too small, and which term is wrong shows in the innovations' time
//! correlation: a filter that is too sure of its own state drifts away from GNSS, so consecutive
//! normalized innovations agree (their lag-one correlation ρ, exponentially weighted like the NIS, is
//! high), while a receiver whose σ are optimistic produces innovations that are large but independent
//! from epoch to epoch.
//! - ρ ≥ 0.3, the filter is overconfident: an adaptive fading factor (Xia, Rao, Ying & Shen, "Adaptive
//!   fading Kalman filter with an application", Automatica 30, 1994) multiplies the whole covariance
//!   before the update, λ = (tr C − tr R) / tr(H·P·Hᵀ) with C the windowed innovation covariance,
//!   bounded to 1 … `max_scale`. Inflating P — not only Q — is what an overconfident *initial*
//!   covariance needs (a turn-on bias the spec does not cover), and since λ is taken against the current
//!   P it does not compound: once H·P·Hᵀ explains the innovations it is 1 again.
//! - ρ < 0.3, the receiver is optimistic: the measurement-noise scale of that kind moves toward the
//!   ratio; when the ratio is below 1 it relaxes back toward 1 (never below).
//! - Position innovations with ρ ≥ 0.3 while the velocity's agree with their covariance (and not
//!   within a window of position updates after a gap): the receiver's position wanders (multipath,
//!   an RTK float solution, a Gauss–Markov error its σ leaves out) — a filter too sure of its own
//!   state shows it in the velocity first. The position's R is scaled as for ρ < 0.3; fading would
//!   spread the receiver's error over the whole state (in the mismatch study's correlated-error cell
//!   8 of 31 runs lost the heading that way).
//!
//! A rejected update enters with its NIS (and innovation) capped at the gate, so one outlier moves the
//! statistics by at most one gate's worth.
//!
//! **Heading audit.** On a straight at constant speed the heading is not observed, so the innovations
//! say nothing while it drifts; a gyro worse than its spec (a bias that wanders, a turn-on bias the
//! levelling missed) then leaves the filter sure of a heading that is degrees off, and the NIS only
//! shows it in the next turn. The audit watches the heading's own corrections instead — covariance
//! matching on the state corrections (Mohamed & Schwarz 1999, as above: E[Δx·Δxᵀ] = K·S·Kᵀ =
//! P⁻ − P⁺). An episode collects the heading corrections of successive fixes and the heading variance
//! they removed, until the removed variance reaches `heading_observed_share` of the variance the
//! episode began with (a turn), or restarts after `heading_window_s`. For a filter whose model fits,
//! the net correction has the variance removed, so z = net² / removed has mean 1, and the mean of z
//! over the episodes is the likelihood's estimate of the factor λ by which the heading's errors exceed
//! its σ (net ~ N(0, λ·removed)). That σ is the scaled model's: the factor the noise needs is the
//! scale in force times z, whose exponentially weighted mean over `heading_episodes` episodes
//! multiplies the gyro's process noise (white noise and bias driving noise), bounded to
//! `max_scale`, so that on the next straight the heading's σ grows as its error does — once it is
//! significantly above 1 (its 95 % quantile for a model that fits, χ²ₙ/n with n = (2 − w)/w the
//! episodes the weighting spans); below, it is chance and the scale is 1. In the mismatch study it
//! cut the confidently wrong epochs of the default cells from 23 441 to 3 943 (README, *The mismatch
//! study*); the drive never passes the test, the walk's tight turns with the default spec scale by
//! up to 5.
//!
//! **Divergence vs outlier.** A fix the gate rejects is an outlier when the next one is accepted. When
//! `diverge_epochs` consecutive fixes of one kind over at least `diverge_min_s` are rejected and their
//! innovations agree with each other (each within half its own size plus 3σ of the previous one) the
//! filter — not GNSS — is wrong: the covariance is inflated so that the fix passes, and the filter
//! re-converges with its correlations kept, instead of being snapped to the fix with the overconfident
//! attitude and bias covariance left as they were.

use nalgebra::Vector3;
use std::collections::VecDeque;

/// Vibration meter settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VibrationConfig {
    pub enabled: bool,
    /// Block length [s].
    pub block_s: f64,
    /// Blocks kept: the window is `block_s × blocks`.
    pub blocks: usize,
    /// Measured density² × this is the floor of the process noise (1: all of it).
    pub gyro_factor: f64,
    pub accel_factor: f64,
}

impl Default for VibrationConfig {
    fn default() -> Self {
        VibrationConfig {
            enabled: true,
            block_s: 1.0,
            blocks: 10,
            gyro_factor: 1.0,
            accel_factor: 1.0,
        }
    }
}

/// Measured white-noise densities² per body axis.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Vibration {
    /// Gyro [rad²/s].
    pub q_gyro: [f64; 3],
    /// Accelerometer [m²/s³].
    pub q_accel: [f64; 3],
}

#[derive(Debug, Clone)]
pub struct VibrationMeter {
    cfg: VibrationConfig,
    prev: [Option<(Vector3<f64>, Vector3<f64>)>; 2],
    sum_g: Vector3<f64>,
    sum_a: Vector3<f64>,
    n: u32,
    sum_dt: f64,
    ring: VecDeque<Vibration>,
    current: Option<Vibration>,
}

impl VibrationMeter {
    pub fn new(cfg: VibrationConfig) -> Self {
        VibrationMeter {
            cfg,
            prev: [None, None],
            sum_g: Vector3::zeros(),
            sum_a: Vector3::zeros(),
            n: 0,
            sum_dt: 0.0,
            ring: VecDeque::new(),
            current: None,
        }
    }

    /// Starts again (after an IMU gap the previous samples are not neighbours).
    pub fn restart_differences(&mut self) {
        self.prev = [None, None];
    }

    /// One IMU sample: mean rate [rad/s] and specific force [m/s²] over `dt_s`. True when a block
    /// was completed (the floor may have changed).
    pub fn push(&mut self, dt_s: f64, omega_b: &Vector3<f64>, f_b: &Vector3<f64>) -> bool {
        if !self.cfg.enabled || dt_s <= 0.0 {
            return false;
        }
        if let Some((w1, f1)) = self.prev[1] {
            if w1 == *omega_b && f1 == *f_b {
                // A repeated read of one sample: no new information.
                return false;
            }
        }
        if let (Some((w2, f2)), Some((w1, f1))) = (self.prev[0], self.prev[1]) {
            let dg = omega_b - 2.0 * w1 + w2;
            let da = f_b - 2.0 * f1 + f2;
            self.sum_g += dg.component_mul(&dg);
            self.sum_a += da.component_mul(&da);
            self.n += 1;
            self.sum_dt += dt_s;
        }
        self.prev = [self.prev[1], Some((*omega_b, *f_b))];
        if self.sum_dt >= self.cfg.block_s && self.n >= 10 {
            let n = self.n as f64;
            let dt_mean = self.sum_dt / n;
            let q = |s: &Vector3<f64>| [0, 1, 2].map(|i| s[i] / (6.0 * n) * dt_mean);
            let block = Vibration {
                q_gyro: q(&self.sum_g),
                q_accel: q(&self.sum_a),
            };
            if self.ring.len() >= self.cfg.blocks.max(1) {
                self.ring.pop_front();
            }
            self.ring.push_back(block);
            let mut m = Vibration::default();
            for b in &self.ring {
                for i in 0..3 {
                    m.q_gyro[i] = m.q_gyro[i].max(b.q_gyro[i]);
                    m.q_accel[i] = m.q_accel[i].max(b.q_accel[i]);
                }
            }
            self.current = Some(m);
            self.sum_g = Vector3::zeros();
            self.sum_a = Vector3::zeros();
            self.n = 0;
            self.sum_dt = 0.0;
            return true;
        }
        false
    }

    /// The floor of the process noise: measured densities² × the configured factors.
    pub fn floor(&self) -> Option<Vibration> {
        self.current.map(|m| Vibration {
            q_gyro: m.q_gyro.map(|v| v * self.cfg.gyro_factor),
            q_accel: m.q_accel.map(|v| v * self.cfg.accel_factor),
        })
    }

    /// The measured densities² (no factor).
    pub fn measured(&self) -> Option<Vibration> {
        self.current
    }
}

/// Lag-one correlation of the normalized innovations above which the filter, not the receiver, is
/// taken to be wrong.
const RHO_FILTER: f64 = 0.3;

/// A gap in the position updates longer than this [s] (an outage; a 1 Hz receiver that misses one
/// epoch is not one) starts their run again (see `Adapter::velocity_agrees`).
pub const POSITION_GAP_S: f64 = 2.5;

/// Removed heading variance below which an episode's normalized correction is taken against this
/// instead, (0.1°)²: no finer than a heading anyone needs, so that a filter sure to 0.01° is not
/// scaled for corrections of 0.05°.
const HEADING_VAR_MIN_RAD2: f64 = 3.046_174_197_867_086e-6;

/// Adaptive-noise and divergence settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptConfig {
    pub enabled: bool,
    /// Updates of one kind in the NIS window (the weight of the newest is 1/window).
    pub window: usize,
    /// Bounds of the scales.
    pub max_scale: f64,
    /// Per update, the scale moves this share of the way toward its target when rising …
    pub rise_gain: f64,
    /// … and this share when relaxing.
    pub relax_gain: f64,
    /// Consecutive rejected fixes of one kind that, agreeing with each other, mean divergence …
    pub diverge_epochs: u32,
    /// … spanning at least this long [s].
    pub diverge_min_s: f64,
    /// The heading audit (see the module doc) …
    pub heading_audit: bool,
    /// … the longest episode of heading corrections [s] …
    pub heading_window_s: f64,
    /// … which ends when the updates in it removed this share of the heading variance it began with;
    pub heading_observed_share: f64,
    /// and the mean of the episodes' normalized net corrections is exponentially weighted over
    /// this many; a significant drift over a straight also raises the vertical gyro bias'
    /// variance to the rate it implies (with the audit only).
    pub heading_episodes: usize,
    pub heading_bias_floor: bool,
}

impl Default for AdaptConfig {
    fn default() -> Self {
        AdaptConfig {
            enabled: true,
            window: 20,
            max_scale: 100.0,
            rise_gain: 0.2,
            relax_gain: 0.02,
            diverge_epochs: 3,
            diverge_min_s: 0.5,
            heading_audit: true,
            heading_window_s: 30.0,
            heading_observed_share: 0.5,
            heading_episodes: 5,
            heading_bias_floor: true,
        }
    }
}

/// The scales in force, as reported.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseScales {
    /// The last fading factor applied to the covariance (1: none).
    pub fading: f64,
    /// Multiplies the GNSS position / velocity variances.
    pub gnss_position: f64,
    pub gnss_velocity: f64,
    /// Multiplies the gyro's process noise (white noise and bias): the heading audit's scale.
    pub heading: f64,
}

impl Default for NoiseScales {
    fn default() -> Self {
        NoiseScales {
            fading: 1.0,
            gnss_position: 1.0,
            gnss_velocity: 1.0,
            heading: 1.0,
        }
    }
}

/// NIS statistics of one measurement kind.
#[derive(Debug, Clone, Copy, Default)]
struct NisTrack {
    /// Exponentially weighted mean of NIS/dof.
    mean: f64,
    n: u32,
    /// Exponentially weighted lag-one correlation of the normalized innovations.
    rho: f64,
    last: Option<Vector3<f64>>,
    /// Exponentially weighted |ν|² (tr of the innovation covariance).
    c: f64,
}

/// The 95 % quantile of χ²₁: one heading episode's z above it is significant on its own.
const CHI2_1_95: f64 = 3.841_458_820_694_124;

/// What the divergence detector decided about one rejected fix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Possibly an outlier: wait for the next fix.
    Wait,
    /// The filter has diverged: inflate and re-apply.
    Diverged,
}

#[derive(Debug, Clone, Default)]
struct Streak {
    first_t: f64,
    n: u32,
    last: Option<(Vector3<f64>, f64)>, // (innovation, its σ-ish size)
    consistent: u32,
}

#[derive(Debug, Clone)]
pub struct Adapter {
    cfg: AdaptConfig,
    scales: NoiseScales,
    pos: NisTrack,
    vel: NisTrack,
    streak_pos: Streak,
    streak_vel: Streak,
    /// Position updates since the last gap in them, and the time of the last one.
    pos_run: u32,
    last_pos_t: Option<f64>,
    pub outliers: u64,
    pub divergences: u64,
    /// The heading episode so far (see [`Adapter::on_heading_correction`]).
    heading: HeadingEpisode,
    /// Exponentially weighted mean of the episodes' normalized net corrections.
    heading_z: f64,
    /// Episodes completed.
    pub heading_audits: u64,
    /// When the last episode closed (the heading was last observed) [s].
    heading_observed_t: Option<f64>,
    /// The gyro-bias variance along the vertical [(rad/s)²] that the last episode's drift implies,
    /// until the engine takes it ([`Adapter::take_heading_bias_floor`]).
    heading_bias_floor: Option<f64>,
}

/// The heading corrections since the episode began.
#[derive(Debug, Clone, Copy, Default)]
struct HeadingEpisode {
    t0: f64,
    /// Heading variance when it began [rad²].
    var0: f64,
    /// Net correction [rad] and the variance the updates removed [rad²].
    net: f64,
    removed: f64,
    open: bool,
}

/// The measurement kinds the adapter watches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GnssKind {
    Position,
    Velocity,
}

impl Adapter {
    pub fn new(cfg: AdaptConfig) -> Self {
        Adapter {
            cfg,
            scales: NoiseScales::default(),
            pos: NisTrack::default(),
            vel: NisTrack::default(),
            streak_pos: Streak::default(),
            streak_vel: Streak::default(),
            pos_run: 0,
            last_pos_t: None,
            outliers: 0,
            divergences: 0,
            heading: HeadingEpisode::default(),
            heading_z: 1.0,
            heading_audits: 0,
            heading_observed_t: None,
            heading_bias_floor: None,
        }
    }

    /// One fix's updates changed the heading by `correction_rad` and its variance from
    /// `var_before` to `var_after` [rad²]; the scale in force is [`NoiseScales::heading`].
    pub fn on_heading_correction(
        &mut self,
        t_s: f64,
        correction_rad: f64,
        var_before: f64,
        var_after: f64,
    ) {
        let cfg = self.cfg;
        let removed = var_before - var_after;
        let usable = cfg.enabled
            && cfg.heading_audit
            && t_s.is_finite()
            && correction_rad.is_finite()
            && removed.is_finite()
            && var_before > 0.0;
        if !usable {
            return;
        }
        let e = &mut self.heading;
        if !e.open || t_s - e.t0 > cfg.heading_window_s {
            *e = HeadingEpisode {
                t0: t_s,
                var0: var_before,
                net: 0.0,
                removed: 0.0,
                open: true,
            };
        }
        e.net += correction_rad;
        // A fading factor or a heading reset raises the variance at an update: not removed.
        e.removed += removed.max(0.0);
        if e.removed < cfg.heading_observed_share * e.var0 {
            return;
        }
        // The heading was observed. For a filter whose model fits, the net correction has the
        // variance the updates removed (the corrections K·ν of white innovations are uncorrelated),
        // so z = net² / removed has mean 1.
        e.open = false;
        let z = e.net * e.net / e.removed.max(HEADING_VAR_MIN_RAD2);
        self.heading_audits += 1;
        // The mean of z is the likelihood's estimate of the factor λ by which the heading's errors
        // exceed its variance (net ~ N(0, λ·removed)); exponentially weighted, starting from 1. The
        // variance removed grew under the scale in force, so the factor the unscaled model needs is
        // that scale times z: averaging z alone settles at the square root of the factor (a gyro 9
        // times noisier than its spec scaled by 3, the heading still 1.7 times surer than its errors).
        let w = 1.0 / cfg.heading_episodes.max(1) as f64;
        let s_now = self.scales.heading;
        self.heading_z += w * ((z * s_now).min(cfg.max_scale) - self.heading_z);
        // Until the mean is significantly above 1 (its 95 % quantile for a model that fits: an
        // exponentially weighted mean of χ²₁ has the spread of χ²ₙ/n with n = (2 − w)/w) it is
        // read as chance: a heading kept stiff where its corrections agree with its σ.
        let n = ((2.0 - w) / w).round().max(1.0) as usize;
        let significant = crate::nav::stats::chi2_quantile(n, 0.95) / n as f64;
        self.scales.heading = if self.heading_z > significant {
            self.heading_z.min(cfg.max_scale)
        } else {
            1.0
        };
        // A drift that grows over a whole straight is a bias, not a random walk: the net
        // correction accumulated since the heading was last observed, over that time, is the
        // vertical gyro bias that would have caused it. The noise scale cannot let the filter learn
        // a bias far outside its spec (the bias state's σ grows only by its driving noise, which
        // even ×100 leaves far below 0.1 °/s, so each turn corrects the heading and leaves the bias
        // where it was). When this episode alone is significant and the heading went unobserved for
        // longer than the audit's window (a straight, not the next fix of the same turn), the bias
        // state's variance along the vertical is raised to at least that rate²: the heading's σ
        // then grows on the next straight as such a bias would make it, and the next turn's
        // correction goes partly into the bias.
        let since = self.heading_observed_t.unwrap_or(e.t0);
        self.heading_observed_t = Some(t_s);
        let span = t_s - since;
        if cfg.heading_bias_floor && z > CHI2_1_95 && span > cfg.heading_window_s {
            let rate = e.net / span;
            self.heading_bias_floor = Some(rate * rate);
        }
    }

    /// The vertical gyro-bias variance [(rad/s)²] the last significant heading drift implies, once
    /// (see [`Adapter::on_heading_correction`]).
    pub fn take_heading_bias_floor(&mut self) -> Option<f64> {
        self.heading_bias_floor.take()
    }

    pub fn scales(&self) -> NoiseScales {
        self.scales
    }

    /// The time of a coming update of `kind` (before [`Adapter::fading`]): a gap of more than
    /// [`POSITION_GAP_S`] in the position updates starts their run again.
    pub fn on_time(&mut self, kind: GnssKind, t_s: f64) {
        if kind != GnssKind::Position || !t_s.is_finite() {
            return;
        }
        if self.last_pos_t.is_some_and(|t| t_s - t > POSITION_GAP_S) {
            self.pos_run = 0;
        }
        self.last_pos_t = Some(t_s);
    }

    /// Feeds one update's statistics: NIS, its degrees of freedom, the gate threshold, the innovation
    /// and the innovation normalized by its σ per component.
    pub fn on_update(
        &mut self,
        kind: GnssKind,
        nis: f64,
        dof: usize,
        gate: f64,
        innovation: &Vector3<f64>,
        normalized: &Vector3<f64>,
    ) {
        if !self.cfg.enabled
            || !nis.is_finite()
            || dof == 0
            || !normalized.iter().all(|v| v.is_finite())
        {
            return;
        }
        let w = 1.0 / self.cfg.window.max(1) as f64;
        let per_dof = nis.min(gate) / dof as f64;
        let receiver_position = kind == GnssKind::Position && self.velocity_agrees();
        let (track, r_scale) = match kind {
            GnssKind::Position => (&mut self.pos, &mut self.scales.gnss_position),
            GnssKind::Velocity => (&mut self.vel, &mut self.scales.gnss_velocity),
        };
        let nu2 = innovation.norm_squared() * if nis > gate { gate / nis } else { 1.0 };
        if track.n == 0 {
            track.mean = 1.0;
            track.rho = 0.0;
            track.c = nu2;
        }
        track.mean += w * (per_dof - track.mean);
        track.c += w * (nu2 - track.c);
        // Large outliers must not dominate the correlation: each component is clipped at 5σ.
        let clipped = normalized.map(|v| v.clamp(-5.0, 5.0));
        if let Some(prev) = track.last {
            let denom = (clipped.norm_squared() * prev.norm_squared()).sqrt();
            if denom > 0.0 {
                let c = clipped.dot(&prev) / denom;
                track.rho += w * (c - track.rho);
            }
        }
        track.last = Some(clipped);
        track.n = track.n.saturating_add(1);
        if kind == GnssKind::Position {
            self.pos_run = self.pos_run.saturating_add(1);
        }
        if track.n < self.cfg.window as u32 / 2 {
            return;
        }
        let ratio = track.mean;
        let max = self.cfg.max_scale;
        let move_toward = |s: &mut f64, target: f64, gain: f64| {
            *s = (*s + gain * (target - *s)).clamp(1.0, max);
        };
        if ratio > 1.5 && (track.rho < RHO_FILTER || receiver_position) {
            // Large, independent innovations: the receiver's σ are optimistic. So are large,
            // correlated position innovations while the velocity agrees (see `velocity_agrees`).
            move_toward(r_scale, *r_scale * ratio, self.cfg.rise_gain);
        } else if ratio < 1.0 {
            move_toward(r_scale, 1.0, self.cfg.relax_gain);
        }
    }

    /// The fading factor to apply to the covariance before an update of `kind`, given that update's
    /// tr(H·P·Hᵀ) and tr(R): above 1 only while the innovations are persistently too large and
    /// correlated (the filter, not the receiver, is wrong).
    pub fn fading(&mut self, kind: GnssKind, tr_hph: f64, tr_r: f64) -> f64 {
        let receiver_position = kind == GnssKind::Position && self.velocity_agrees();
        let track = match kind {
            GnssKind::Position => &self.pos,
            GnssKind::Velocity => &self.vel,
        };
        let lambda = if !self.cfg.enabled
            || track.n < self.cfg.window as u32 / 2
            || track.mean <= 1.5
            || track.rho < RHO_FILTER
            || receiver_position
            || tr_hph.is_nan()
            || tr_hph <= 0.0
        {
            1.0
        } else {
            ((track.c - tr_r) / tr_hph).clamp(1.0, self.cfg.max_scale)
        };
        self.scales.fading = lambda;
        lambda
    }

    /// Whether the GNSS velocity's innovations are explained by their covariance (their windowed
    /// NIS/dof at most 1.5, over at least half a window). A filter too sure of its attitude, biases
    /// or velocity shows it in the velocity first — a heading error turns every acceleration into a
    /// velocity error — so large, correlated position innovations while the velocity agrees are the
    /// receiver's: a slowly wandering position error (multipath, an RTK float solution, a
    /// Gauss–Markov error its σ leaves out) that a fading factor would spread over the whole state,
    /// heading included. They scale the position's R instead.
    ///
    /// Not within a window of position updates after a gap in them (a GNSS outage): there the
    /// position error is the filter's own drift, which the velocity no longer shows once it has
    /// re-converged.
    fn velocity_agrees(&self) -> bool {
        self.pos_run >= self.cfg.window as u32
            && self.vel.n >= self.cfg.window as u32 / 2
            && self.vel.mean <= 1.5
    }

    /// An accepted fix ends a rejection streak (an outlier if the streak was short).
    pub fn on_accepted(&mut self, kind: GnssKind) {
        let s = self.streak(kind);
        let n = s.n;
        *s = Streak::default();
        if n > 0 {
            self.outliers += 1;
        }
    }

    /// A rejected fix: innovation (NED) and the size of its σ (e.g. √tr S).
    pub fn on_rejected(
        &mut self,
        kind: GnssKind,
        t_s: f64,
        innovation: &Vector3<f64>,
        sigma: f64,
    ) -> Verdict {
        let cfg = self.cfg;
        let s = self.streak(kind);
        if s.n == 0 {
            s.first_t = t_s;
        }
        s.n += 1;
        if let Some((prev, prev_sigma)) = s.last {
            let d = (innovation - prev).norm();
            if d <= 0.5 * innovation.norm().max(prev.norm()) + 3.0 * sigma.max(prev_sigma) {
                s.consistent += 1;
            } else {
                s.consistent = 0;
            }
        }
        s.last = Some((*innovation, sigma));
        if s.n >= cfg.diverge_epochs
            && s.consistent + 1 >= cfg.diverge_epochs
            && t_s - s.first_t >= cfg.diverge_min_s
        {
            *s = Streak::default();
            self.divergences += 1;
            Verdict::Diverged
        } else {
            Verdict::Wait
        }
    }

    fn streak(&mut self, kind: GnssKind) -> &mut Streak {
        match kind {
            GnssKind::Position => &mut self.streak_pos,
            GnssKind::Velocity => &mut self.streak_vel,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn the_vibration_meter_measures_white_noise_and_ignores_smooth_motion() {
        let mut m = VibrationMeter::new(VibrationConfig::default());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let dt = 0.005;
        let (sg, sa) = (0.03, 0.4);
        let ng = Normal::new(0.0, sg).unwrap();
        let na = Normal::new(0.0, sa).unwrap();
        for k in 0..4000 {
            let t = k as f64 * dt;
            // A manoeuvre: 1 rad/s sinusoidal turn at 0.2 Hz, 3 m/s² swings.
            let w = Vector3::new(
                ng.sample(&mut rng),
                0.0,
                (0.4 * t).sin() + ng.sample(&mut rng),
            );
            let f = Vector3::new(3.0 * (0.5 * t).sin() + na.sample(&mut rng), 0.0, -9.8);
            m.push(dt, &w, &f);
        }
        let v = m.measured().unwrap();
        let want_g = sg * sg * dt;
        let want_a = sa * sa * dt;
        for (got, want) in [
            (v.q_gyro[0], want_g),
            (v.q_gyro[2], want_g),
            (v.q_accel[0], want_a),
        ] {
            // The largest of 10 blocks of 200 correlated second differences: 10–40 % above the truth
            // (measured 1.15, 1.38, 1.23), by design on the safe side.
            assert!(
                got > 0.95 * want && got < 1.5 * want,
                "{got} vs {want} ({v:?})"
            );
        }
        assert!(v.q_gyro[1] < 1e-20 && v.q_accel[1] < 1e-20);
    }

    #[test]
    fn a_drifting_filter_gets_a_fading_factor_and_an_optimistic_receiver_a_larger_r() {
        let mut a = Adapter::new(AdaptConfig::default());
        // A drifting filter: innovations of 3.4 m that agree from epoch to epoch, NIS 20 (just inside
        // the gate), while its H·P·Hᵀ is 0.3 m² and R 0.09 m²: λ = (11.5 − 0.09) / 0.3 ≈ 38.
        let drift = Vector3::new(3.0, 1.5, 0.5);
        let normalized = drift / 0.76;
        for _ in 0..100 {
            a.on_update(GnssKind::Position, 20.0, 3, 21.1, &drift, &normalized);
        }
        let lambda = a.fading(GnssKind::Position, 0.3, 0.09);
        assert!(
            (lambda - (drift.norm_squared() - 0.09) / 0.3).abs() < 0.5,
            "{lambda}"
        );
        assert_eq!(a.scales().gnss_position, 1.0);
        // Once the filter's covariance explains them, none.
        assert_eq!(a.fading(GnssKind::Position, 12.0, 0.09), 1.0);
        for k in 0..1000 {
            let s = if k % 2 == 0 { 1.0 } else { -1.0 };
            let v = Vector3::new(s * 0.6, 0.5, -0.6 * s);
            a.on_update(GnssKind::Position, 1.0, 3, 21.1, &v, &v);
        }
        assert_eq!(a.fading(GnssKind::Position, 0.3, 0.09), 1.0);
        // Large but independent innovations (an optimistic receiver) raise the measurement scale.
        let mut b = Adapter::new(AdaptConfig::default());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = Normal::new(0.0, 2.0).unwrap();
        for _ in 0..100 {
            let v = Vector3::new(n.sample(&mut rng), n.sample(&mut rng), n.sample(&mut rng));
            b.on_update(GnssKind::Velocity, v.norm_squared(), 3, 21.1, &v, &v);
        }
        assert!(b.scales().gnss_velocity > 2.0);
        assert_eq!(b.fading(GnssKind::Velocity, 1.0, 1.0), 1.0);
    }

    #[test]
    fn correlated_position_innovations_with_an_agreeing_velocity_are_the_receiver_s() {
        // Position innovations large and correlated (a slowly wandering receiver error) while the
        // velocity's NIS is 1 per degree of freedom: R is scaled, the covariance is not faded.
        let wander = Vector3::new(1.2, -0.8, 0.3);
        let feed = |a: &mut Adapter, t0: f64, n: usize| {
            for k in 0..n {
                let t = t0 + 0.1 * k as f64;
                let s = if k % 2 == 0 { 1.0 } else { -1.0 };
                let v = Vector3::new(s, -s, s);
                a.on_update(GnssKind::Velocity, 3.0, 3, 21.1, &(v * 0.05), &v);
                a.on_time(GnssKind::Position, t);
                a.on_update(GnssKind::Position, 12.0, 3, 21.1, &wander, &(wander / 0.6));
            }
        };
        let mut a = Adapter::new(AdaptConfig::default());
        feed(&mut a, 0.0, 100);
        assert_eq!(a.fading(GnssKind::Position, 0.3, 0.25), 1.0);
        assert!(a.scales().gnss_position > 3.0, "{:?}", a.scales());
        // The same right after an outage is the filter's drift: faded as before.
        let mut b = Adapter::new(AdaptConfig::default());
        feed(&mut b, 0.0, 100);
        b.on_time(GnssKind::Position, 30.0);
        assert!(b.fading(GnssKind::Position, 0.3, 0.25) > 2.0);
        // And so is it when the velocity disagrees too.
        let mut c = Adapter::new(AdaptConfig::default());
        for k in 0..100 {
            let v = Vector3::new(0.3, 0.2, 0.0);
            c.on_update(GnssKind::Velocity, 20.0, 3, 21.1, &v, &(v / 0.07));
            c.on_time(GnssKind::Position, 0.1 * k as f64);
            c.on_update(GnssKind::Position, 12.0, 3, 21.1, &wander, &(wander / 0.6));
        }
        assert!(c.fading(GnssKind::Position, 0.3, 0.25) > 2.0);
        assert_eq!(c.scales().gnss_position, 1.0);
    }

    #[test]
    fn an_isolated_outlier_is_not_divergence_but_agreeing_rejections_are() {
        let mut a = Adapter::new(AdaptConfig::default());
        let v = |x: f64| Vector3::new(x, 0.0, 0.0);
        assert_eq!(
            a.on_rejected(GnssKind::Position, 0.0, &v(5.0), 0.1),
            Verdict::Wait
        );
        a.on_accepted(GnssKind::Position);
        assert_eq!(a.outliers, 1);
        // Scattered rejections (multipath) never agree.
        for (k, x) in [4.0, -6.0, 5.0, -4.0, 6.0].iter().enumerate() {
            assert_eq!(
                a.on_rejected(GnssKind::Position, k as f64 * 0.25, &v(*x), 0.1),
                Verdict::Wait
            );
        }
        a.on_accepted(GnssKind::Position);
        // A filter drifting away: innovations grow together.
        let mut verdicts = Vec::new();
        for k in 0..4 {
            verdicts.push(a.on_rejected(
                GnssKind::Position,
                10.0 + k as f64 * 0.25,
                &v(2.0 + 0.2 * k as f64),
                0.1,
            ));
        }
        assert_eq!(
            verdicts,
            [
                Verdict::Wait,
                Verdict::Wait,
                Verdict::Diverged,
                Verdict::Wait
            ]
        );
        assert_eq!(a.divergences, 1);
    }

    /// Feeds `turns` heading episodes, each one fix that removes 3/4 of a (2°)² variance and
    /// corrects the heading by a draw of `lambda` times the variance removed; returns the scale
    /// after each.
    fn audit(lambda: f64, turns: usize, seed: u64) -> Vec<f64> {
        let mut a = Adapter::new(AdaptConfig::default());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let var = 2f64.to_radians().powi(2);
        let n = Normal::new(0.0, (lambda * 0.75 * var).sqrt()).unwrap();
        (0..turns)
            .map(|k| {
                // The heading's variance before the turn is what the gyro's noise, scaled by the
                // audit, accumulated over the straight; the corrections keep the truth's.
                let v = var * a.scales().heading;
                // Straights between the turns: corrections that remove almost nothing.
                for j in 1..20 {
                    let t = 60.0 * k as f64 + j as f64;
                    a.on_heading_correction(t, 0.0, v, v * 0.999);
                }
                a.on_heading_correction(60.0 * k as f64 + 30.0, n.sample(&mut rng), v, v / 4.0);
                a.scales().heading
            })
            .collect()
    }

    #[test]
    fn the_heading_audit_scales_the_gyro_noise_by_how_much_the_corrections_exceed_their_sigma() {
        // A heading whose corrections agree with its σ: the scale stays 1 nearly always (the mean
        // of z is read as chance below its 95 % quantile),
        let fits = audit(1.0, 400, 3);
        let scaled = fits.iter().filter(|s| **s > 1.0).count();
        println!("model fits: scaled after {scaled} of 400 episodes");
        // (measured 19: the 5 % a 95 % quantile lets through; 28 is that 5 % plus 2σ of a count of 20)
        assert!(scaled < 28, "{scaled} of 400");
        // corrections 9 times their variance: the scale follows to about 9,
        let wrong = audit(9.0, 400, 4);
        let m = wrong[50..].iter().sum::<f64>() / 350.0;
        println!(
            "corrections 9 × their variance: mean scale {m:.2}, first five {:?}",
            &wrong[..5]
        );
        // (measured 7.89, the first episode already 2.8; each z is taken against the variance
        // the straight's fixes removed too, 0.769 of it against the turn's 0.75. Averaging z
        // without the scale in force settles at 3.06, the square root: the loop closes through
        // the variance the scaled noise gives the next straight)
        assert!((6.5..9.5).contains(&m), "{m}");
        assert!(wrong[..5].iter().any(|s| *s > 1.0), "{:?}", &wrong[..5]);
        // and an episode that has not removed half the variance is not judged.
        let mut a = Adapter::new(AdaptConfig::default());
        for k in 0..50 {
            a.on_heading_correction(k as f64, 0.2, 1e-3, 0.99e-3);
            // The window (30 s) restarts the episode before the removals add up to half.
        }
        assert_eq!(a.heading_audits, 0);
        assert_eq!(a.scales().heading, 1.0);
    }

    #[test]
    fn a_significant_drift_over_a_straight_asks_for_the_bias_variance_it_implies() {
        let v = 2f64.to_radians().powi(2);
        let straight = |a: &mut Adapter, from: f64, to: f64| {
            let mut t = from;
            while t < to {
                a.on_heading_correction(t, 0.0, v, v * 0.999);
                t += 1.0;
            }
        };
        let mut a = Adapter::new(AdaptConfig::default());
        // A turn observes the heading at 1 s; a 60 s straight; the next turn corrects 6°.
        a.on_heading_correction(1.0, 0.0, v, v / 4.0);
        assert_eq!(a.take_heading_bias_floor(), None, "no straight before it");
        straight(&mut a, 2.0, 61.0);
        a.on_heading_correction(61.0, 6f64.to_radians(), v, v / 4.0);
        let floor = a
            .take_heading_bias_floor()
            .expect("z ≈ 11.6, 60 s unobserved");
        let rate = 6f64.to_radians() / 60.0;
        assert!(
            (floor - rate * rate).abs() < 1e-12 * rate * rate,
            "{floor:e}"
        );
        assert_eq!(a.take_heading_bias_floor(), None, "taken once");
        // The next fix of the same turn, however large its correction: not a straight's drift.
        a.on_heading_correction(62.0, 6f64.to_radians(), v, v / 4.0);
        assert_eq!(a.take_heading_bias_floor(), None);
        // After another straight, a correction its σ explains (z ≈ 0.3): chance, no floor.
        straight(&mut a, 63.0, 122.0);
        a.on_heading_correction(122.0, 1f64.to_radians(), v, v / 4.0);
        assert_eq!(a.take_heading_bias_floor(), None);
    }
}
