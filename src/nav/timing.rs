//! Online estimation of the two timing errors that no installer measures and that dominate a MEMS
//! GNSS/INS on real data: the IMU's latency against GNSS time, and the GNSS velocity's time of validity
//! relative to its stamp. Pure, streaming, bounded memory.
//!
//! **Velocity time of validity τ_v.** A receiver that derives velocity over its last epoch interval
//! reports the motion of half an interval earlier. With positions p and reported velocities v at epochs
//! i − 1, i, i + 1, the central difference d_i = (p_{i+1} − p_{i−1}) / (t_{i+1} − t_{i−1}) is the velocity
//! at t_i (to second order), and v_i = v(t_i + τ_v) ≈ d_i + τ_v·a_i with a_i the acceleration from the
//! reported velocities. Least squares over the horizontal components of all epochs: τ_v = Σ(v − d)·a /
//! Σa², with its σ from the residual. Needs accelerations (speed changes or turns).
//!
//! **IMU latency L.** The vertical angular rate from the gyros is integrated to a yaw ψ_imu(t) on the
//! IMU's time base: ω projected on the navigation frame's "down" of the levelled or running filter
//! when the engine has one (the heading bank's tilt while it aligns, exact in a banked turn), before
//! that on the accelerometer's low-passed "up" (no attitude needed, but in a coordinated turn the
//! specific force tilts with the bank: on simulated s-turns that projection made the latency 50 ms
//! short at every true latency, and 90 ms at 1 Hz GNSS). The
//! course rate of the GNSS velocity over the same epochs, r_i = Δcourse / (t_{i+1} − t_{i−1}) at t_i + τ_v,
//! is compared with the IMU's yaw change over the same interval shifted by each candidate lag
//! (−`max_lag_s` … +`max_lag_s` in 5 ms steps): the cost Σ(r − x_L − b)² with a common gyro bias b is
//! accumulated per lag, and its minimum (refined by a parabola through the neighbours) is the latency
//! (the IMU's stamps are late by L when L > 0). The box filter of the central difference is the same on
//! both sides, so the comparison is exact for any motion. Only epochs faster than `min_speed_mps` enter
//! (the course is noise when slow). The estimate is used once the turning seen is enough to fix it
//! (`min_turn_rad2_s`: the variance of the course rate integrated over the epochs' time, so that a turn
//! counts the same at any GNSS rate) and its curvature gives a σ below `max_sigma_s` — or sooner, with a σ up to
//! 50 ms, once it lies 4σ from zero: an unknown latency of 0.25 s writes rate × 0.25 s into the heading
//! in every fast turn (7° at 29 °/s on the drive's first one), so a coarse value early beats a fine one
//! late. The cost is accumulated with the course rate at the velocity's stamps (shift l + τ_v) and the
//! latency read off it against the τ_v known at the time, so epochs before τ_v is known count, and a
//! refined τ_v is not baked into them. The latency is used with τ_v to `max_sigma_s`; read against a
//! coarser τ_v (σ up to 50 ms, in the latency's σ) it is the offset between the two time bases that
//! the heading bank needs ([`TimingEstimator::relative_offset`]). This is the hand procedure of
//! config/flights/rtklibexplorer-drive-0708.toml, run continuously.
//!
//! With `course_chord_epochs` = k (`navfuse calibrate`) the course rate comes from chords of the
//! positions instead: the chords p[i−k]→p[i] and p[i]→p[i+k] point along the course at their
//! midpoints (exactly, for a constant turn rate), so r = Δ(chord direction) / (midpoint interval) and neither
//! the velocity nor its time of validity enters. A receiver's velocity may be smoothed so that its
//! course lags in a turn by more than the pure shift τ_v fitted on its accelerations; the RTK
//! positions carry no such filter.
//!
//! Valid for vehicles whose course follows their heading over a turn (cars, fixed wings, helicopters in
//! forward flight; sideslip that is constant over the half-second window cancels in the difference).

use nalgebra::Vector3;
use std::collections::VecDeque;

/// A latency estimate with a σ up to this [s] is applied early …
const EARLY_MAX_SIGMA_S: f64 = 0.05;
/// … when it lies this many σ from zero.
const EARLY_SIGNIFICANCE: f64 = 4.0;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimingConfig {
    /// Estimate the IMU latency (and apply it).
    pub imu_latency: bool,
    /// Estimate the velocity's time of validity (and apply it in place of the configured one).
    pub velocity_offset: bool,
    /// Search range of the IMU latency [s].
    pub max_lag_s: f64,
    /// Epochs slower than this do not enter the latency estimate [m/s].
    pub min_speed_mps: f64,
    /// Turning needed before the latency is used: Σ (r − r̄)²·Δt over the epochs, Δt the epoch
    /// interval [rad²/s] (0.2: 2 s of a 18 °/s turn among straight legs).
    pub min_turn_rad2_s: f64,
    /// σ below which an estimate is used [s].
    pub max_sigma_s: f64,
    /// Take the course rate from chords of the positions spanning this many epochs instead of the
    /// velocity (`navfuse calibrate`; see the module docs); 0: from the velocity. Epochs without a
    /// position then do not enter.
    pub course_chord_epochs: usize,
    /// Freeze the "up" estimate while turning (`navfuse calibrate`). Off in the filter: switching it
    /// on there changed the in-flight estimate's convergence on the drive (the installer-only config
    /// lost its heading), which has not been studied yet.
    pub gated_up: bool,
}

impl Default for TimingConfig {
    fn default() -> Self {
        TimingConfig {
            imu_latency: true,
            velocity_offset: true,
            max_lag_s: 0.5,
            min_speed_mps: 3.0,
            min_turn_rad2_s: 0.2,
            max_sigma_s: 0.01,
            course_chord_epochs: 0,
            gated_up: false,
        }
    }
}

const LAG_STEP_S: f64 = 0.005;
/// Time constant of the low-passed specific force taken as "up" [s]. With `gated_up` it follows only
/// while the rate is below `UP_MAX_RATE_RAD_S`: the centripetal acceleration of a sustained turn
/// (3 m/s² tilts the apparent vertical by 18°) rotates it while the turn lasts, and the changing
/// projection biases the lag (by 56 ms on the simulated 30 m/s turns ungated; 5 ms gated).
const UP_TAU_S: f64 = 2.0;
const UP_MAX_RATE_RAD_S: f64 = 0.035;

/// An estimate with its σ [s].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TimeEstimate {
    pub value_s: f64,
    pub sigma_s: f64,
    /// Epochs that entered it.
    pub epochs: u64,
}

#[derive(Debug, Clone, Copy)]
struct Epoch {
    t_s: f64,
    pos_ned_m: Option<Vector3<f64>>,
    v_n: Vector3<f64>,
}

#[derive(Debug, Clone)]
pub struct TimingEstimator {
    cfg: TimingConfig,
    /// (IMU time, integrated vertical rate) over the last few seconds.
    psi: VecDeque<(f64, f64)>,
    psi_now: f64,
    up_lp: Option<Vector3<f64>>,
    /// The last three GNSS epochs.
    epochs: VecDeque<Epoch>,
    /// The last 2k + 1 positions (time, NED) for the chords of k epochs.
    chord: VecDeque<(f64, Vector3<f64>)>,
    /// Course-rate triples waiting for IMU data past them: (t_a, t_b, course rate).
    waiting: VecDeque<(f64, f64, f64)>,
    /// Per lag: n, Σe, Σe² with e = r − x_L.
    n: u64,
    sum_e: Vec<f64>,
    sum_e2: Vec<f64>,
    sum_r: f64,
    sum_r2: f64,
    sum_w: f64,
    /// Velocity offset regression.
    v_sum_ea: f64,
    v_sum_aa: f64,
    v_sum_ee: f64,
    v_n: u64,
    origin: Option<(f64, f64, f64)>, // (lat, lon, alt) of the local NED origin
    /// The latency estimate, recomputed when an epoch enters (not at every IMU sample).
    latency: Option<TimeEstimate>,
    /// … and against a coarse τ_v ([`Self::relative_offset`]).
    latency_coarse: Option<TimeEstimate>,
    /// The fitted shift l + τ_v and its σ [s] ([`Self::fit_shift`]).
    shift_fit: Option<(f64, f64)>,
    /// ψ over the lags at the latest triples' later epochs (time, series): a triple's earlier epoch
    /// is the later one of the triple two epochs before, so each series is walked once.
    series: VecDeque<(f64, Vec<f64>)>,
    /// A reused buffer for the earlier epoch's series.
    scratch: Vec<f64>,
    /// The configured velocity time of validity (of the latest fix) [s].
    configured_tv_s: f64,
}

impl TimingEstimator {
    pub fn new(cfg: TimingConfig) -> Self {
        let lags = (2.0 * cfg.max_lag_s / LAG_STEP_S).round() as usize + 1;
        TimingEstimator {
            cfg,
            psi: VecDeque::new(),
            psi_now: 0.0,
            up_lp: None,
            epochs: VecDeque::new(),
            chord: VecDeque::new(),
            waiting: VecDeque::new(),
            n: 0,
            sum_e: vec![0.0; lags],
            sum_e2: vec![0.0; lags],
            sum_r: 0.0,
            sum_r2: 0.0,
            sum_w: 0.0,
            v_sum_ea: 0.0,
            v_sum_aa: 0.0,
            v_sum_ee: 0.0,
            v_n: 0,
            origin: None,
            latency: None,
            latency_coarse: None,
            shift_fit: None,
            series: VecDeque::new(),
            scratch: Vec::new(),
            configured_tv_s: 0.0,
        }
    }

    pub fn config(&self) -> &TimingConfig {
        &self.cfg
    }

    fn lag(&self, k: usize) -> f64 {
        -self.cfg.max_lag_s + k as f64 * LAG_STEP_S
    }

    /// One IMU sample on the IMU's own time base (stamps as given, before any latency correction).
    pub fn push_imu(&mut self, t_s: f64, dt_s: f64, omega_b: &Vector3<f64>, f_b: &Vector3<f64>) {
        self.push_imu_with_down(t_s, dt_s, omega_b, f_b, None);
    }

    /// As [`Self::push_imu`], with the navigation frame's "down" in body axes when an attitude is
    /// known: the vertical rate is projected on it instead of on the accelerometer's "up".
    pub fn push_imu_with_down(
        &mut self,
        t_s: f64,
        dt_s: f64,
        omega_b: &Vector3<f64>,
        f_b: &Vector3<f64>,
        down_b: Option<&Vector3<f64>>,
    ) {
        if !self.cfg.imu_latency || dt_s <= 0.0 {
            return;
        }
        let n = f_b.norm();
        if n > 1.0 {
            let up = f_b / n;
            // Gated: only while not turning (a turn's centripetal acceleration tilts the apparent
            // vertical).
            let k = if !self.cfg.gated_up || omega_b.norm() < UP_MAX_RATE_RAD_S {
                (dt_s / UP_TAU_S).min(1.0)
            } else {
                0.0
            };
            let lp = match self.up_lp {
                Some(u) => (u + k * (up - u)).normalize(),
                None => up,
            };
            self.up_lp = Some(lp);
        }
        let rate_down = match (down_b, self.up_lp) {
            (Some(d), _) => omega_b.dot(d),
            (None, Some(up)) => -omega_b.dot(&up),
            (None, None) => return,
        };
        self.psi_now += rate_down * dt_s;
        self.psi.push_back((t_s, self.psi_now));
        let keep = 4.0 * self.cfg.max_lag_s + 6.0;
        while self.psi.front().is_some_and(|(t, _)| t_s - t > keep) {
            self.psi.pop_front();
        }
        self.process_waiting(t_s);
    }

    /// ψ at `t0 + k·step` for k = 0..n into `out` (linearly between the samples around each, walking
    /// the samples once instead of searching for each); false where one falls outside.
    fn psi_series(&self, t0: f64, step: f64, n: usize, out: &mut Vec<f64>) -> bool {
        out.clear();
        let mut i = self.psi.partition_point(|(ti, _)| *ti < t0);
        for k in 0..n {
            let t = t0 + k as f64 * step;
            while i < self.psi.len() && self.psi[i].0 < t {
                i += 1;
            }
            if i == 0 || i >= self.psi.len() {
                return false;
            }
            let (ta, pa) = self.psi[i - 1];
            let (tb, pb) = self.psi[i];
            if tb - ta > 0.2 {
                return false;
            }
            out.push(pa + (pb - pa) * (t - ta) / (tb - ta));
        }
        true
    }

    fn process_waiting(&mut self, t_imu: f64) {
        let lags = self.sum_e.len();
        let mut xa = std::mem::take(&mut self.scratch);
        while let Some(&(ta, tb, r)) = self.waiting.front() {
            if t_imu < tb + self.cfg.max_lag_s + 0.02 {
                break;
            }
            self.waiting.pop_front();
            let dt = tb - ta;
            let l0 = self.lag(0);
            let have_a = match self.series.iter().find(|(t, _)| *t == ta) {
                Some((_, x)) => {
                    xa.clear();
                    xa.extend_from_slice(x);
                    true
                }
                None => self.psi_series(ta + l0, LAG_STEP_S, lags, &mut xa),
            };
            if !have_a {
                continue;
            }
            let mut xb = if self.series.len() >= 3 {
                self.series.pop_front().map(|(_, x)| x).unwrap_or_default()
            } else {
                Vec::with_capacity(lags)
            };
            if !self.psi_series(tb + l0, LAG_STEP_S, lags, &mut xb) {
                continue;
            }
            for k in 0..lags {
                let e = r - (xb[k] - xa[k]) / dt;
                self.sum_e[k] += e;
                self.sum_e2[k] += e * e;
            }
            self.n += 1;
            // Weighted by the epoch interval (the triple spans two).
            let w = 0.5 * dt;
            self.sum_w += w;
            self.sum_r += w * r;
            self.sum_r2 += w * r * r;
            self.series.push_back((tb, xb));
            self.shift_fit = self.fit_shift();
            self.update_latency();
        }
        self.scratch = xa;
    }

    /// One GNSS fix: stamp (on the GNSS time base), position (lat, lon [rad], height [m]), velocity.
    /// `vel_offset_s` is the configured velocity time of validity (used when it is not estimated).
    pub fn push_gnss(
        &mut self,
        t_s: f64,
        pos: Option<(f64, f64, f64)>,
        v_n: Option<&Vector3<f64>>,
        vel_offset_s: f64,
    ) {
        let Some(v) = v_n else { return };
        let pos_ned = pos.map(|(lat, lon, alt)| {
            let o = *self.origin.get_or_insert((lat, lon, alt));
            let r = 6_371_000.0;
            Vector3::new((lat - o.0) * r, (lon - o.1) * r * o.0.cos(), -(alt - o.2))
        });
        if let Some(last) = self.epochs.back() {
            if t_s <= last.t_s || t_s - last.t_s > 2.5 {
                // Out of order or a long gap: start the triple again.
                self.epochs.clear();
            }
        }
        self.epochs.push_back(Epoch {
            t_s,
            pos_ned_m: pos_ned,
            v_n: *v,
        });
        if self.epochs.len() > 3 {
            self.epochs.pop_front();
        }
        if self.epochs.len() < 3 {
            return;
        }
        let (a, m, b) = (self.epochs[0], self.epochs[1], self.epochs[2]);
        let dt = b.t_s - a.t_s;
        if dt <= 1e-3 {
            return;
        }
        // Velocity time of validity.
        if self.cfg.velocity_offset {
            if let (Some(pa), Some(pb)) = (a.pos_ned_m, b.pos_ned_m) {
                let d = (pb - pa) / dt;
                let acc = (b.v_n - a.v_n) / dt;
                for i in 0..2 {
                    let e = m.v_n[i] - d[i];
                    self.v_sum_ea += e * acc[i];
                    self.v_sum_aa += acc[i] * acc[i];
                    self.v_sum_ee += e * e;
                }
                self.v_n += 1;
            }
        }
        self.configured_tv_s = vel_offset_s;
        if self.cfg.imu_latency && self.cfg.course_chord_epochs > 0 {
            self.push_chord_epoch(t_s, pos_ned);
            return;
        }
        // The course rate enters at the velocity's stamps: the cost at lag l with the course rate
        // placed at its time of validity t + τ_v is the cost at the shift l + τ_v with it placed at
        // t, so the latency is that shift less the τ_v known when it is read ([`Self::latency_against`]),
        // and a τ_v that is refined later is not baked into the epochs that came before.
        if self.cfg.imu_latency {
            // τ_v may have moved (its sums changed above).
            self.update_latency();
            let speed = |v: &Vector3<f64>| v.x.hypot(v.y);
            if speed(&a.v_n) >= self.cfg.min_speed_mps
                && speed(&m.v_n) >= self.cfg.min_speed_mps
                && speed(&b.v_n) >= self.cfg.min_speed_mps
            {
                let ca = a.v_n.y.atan2(a.v_n.x);
                let cb = b.v_n.y.atan2(b.v_n.x);
                let r = super::rotation::wrap_pi(cb - ca) / dt;
                self.waiting.push_back((a.t_s, b.t_s, r));
                if self.waiting.len() > 64 {
                    self.waiting.pop_front();
                }
            }
        }
    }

    /// The course rate from two chords of k epochs each, p[0]→p[k] and p[k]→p[2k]: each points
    /// along the course at its midpoint, so the rate holds between the two midpoints.
    fn push_chord_epoch(&mut self, t_s: f64, pos_ned: Option<Vector3<f64>>) {
        let k = self.cfg.course_chord_epochs;
        let Some(p) = pos_ned else {
            self.chord.clear();
            return;
        };
        if self
            .chord
            .back()
            .is_some_and(|&(t, _)| t_s <= t || t_s - t > 2.5)
        {
            self.chord.clear();
        }
        self.chord.push_back((t_s, p));
        if self.chord.len() > 2 * k + 1 {
            self.chord.pop_front();
        }
        if self.chord.len() < 2 * k + 1 {
            return;
        }
        let ((t0, p0), (t1, p1), (t2, p2)) = (self.chord[0], self.chord[k], self.chord[2 * k]);
        let (c1, c2) = (p1 - p0, p2 - p1);
        let (d1, d2) = (t1 - t0, t2 - t1);
        let min = self.cfg.min_speed_mps;
        if d1 <= 1e-3 || d2 <= 1e-3 || c1.xy().norm() < min * d1 || c2.xy().norm() < min * d2 {
            return;
        }
        let (ta, tb) = (0.5 * (t0 + t1), 0.5 * (t1 + t2));
        let r = super::rotation::wrap_pi(c2.y.atan2(c2.x) - c1.y.atan2(c1.x)) / (tb - ta);
        self.waiting.push_back((ta, tb, r));
        if self.waiting.len() > 64 {
            self.waiting.pop_front();
        }
    }

    /// The velocity's time of validity relative to its stamp, once determined.
    pub fn velocity_offset(&self) -> Option<TimeEstimate> {
        self.velocity_offset_within(self.cfg.max_sigma_s)
    }

    /// The velocity's time of validity if its σ is at most `max_sigma_s`.
    fn velocity_offset_within(&self, max_sigma_s: f64) -> Option<TimeEstimate> {
        if self.v_n < 20 || self.v_sum_aa <= 0.0 {
            return None;
        }
        let tau = self.v_sum_ea / self.v_sum_aa;
        let dof = (2 * self.v_n) as f64 - 1.0;
        let resid = (self.v_sum_ee - tau * tau * self.v_sum_aa).max(0.0) / dof;
        let sigma = (resid / self.v_sum_aa).sqrt();
        (sigma <= max_sigma_s && tau.abs() <= 1.0).then_some(TimeEstimate {
            value_s: tau,
            sigma_s: sigma,
            epochs: self.v_n,
        })
    }

    /// The τ_v the latency is read against: the estimate once its σ is at most `max_sigma_s` (its σ
    /// then enters the latency's), or the configured value when τ_v is not estimated.
    fn velocity_offset_for_latency(&self, max_sigma_s: f64) -> Option<TimeEstimate> {
        let known = |value_s| TimeEstimate {
            value_s,
            sigma_s: 0.0,
            epochs: 0,
        };
        if self.cfg.course_chord_epochs > 0 {
            // The chords are positions: no velocity enters.
            Some(known(0.0))
        } else if self.cfg.velocity_offset {
            self.velocity_offset_within(max_sigma_s)
        } else {
            Some(known(self.configured_tv_s))
        }
    }

    /// The IMU's latency (its stamps are late by this much), once determined.
    pub fn imu_latency(&self) -> Option<TimeEstimate> {
        self.latency
    }

    /// The same offset between the two time bases, read sooner: against a τ_v whose σ is up to
    /// 50 ms (its σ in the estimate's) instead of `max_sigma_s`, and used under the early rule only.
    /// At 1 Hz GNSS the central difference spans 2 s, and τ_v reached 12 ms after 240 s of the
    /// s-turns flight while the offset itself was clear (0.19 ± 0.02 s) after its first turn. For
    /// the heading bank, which needs the two sensors on one time line but not which one is late.
    pub fn relative_offset(&self) -> Option<TimeEstimate> {
        self.latency.or(self.latency_coarse)
    }

    fn update_latency(&mut self) {
        let read = |max_sigma_s| {
            self.velocity_offset_for_latency(max_sigma_s)
                .and_then(|tv| self.latency_against(&tv))
        };
        (self.latency, self.latency_coarse) = (read(self.cfg.max_sigma_s), read(EARLY_MAX_SIGMA_S));
    }

    /// The latency cost curve: (lag [s], Σ(r − x_L − b)² over the epochs), empty before any epoch.
    pub fn latency_cost(&self) -> Vec<(f64, f64)> {
        if self.n == 0 {
            return Vec::new();
        }
        let n = self.n as f64;
        self.sum_e
            .iter()
            .zip(&self.sum_e2)
            .enumerate()
            .map(|(k, (s, s2))| (self.lag(k), s2 - s * s / n))
            .collect()
    }

    /// The shift l + τ_v that best aligns the course rate at its stamps with the IMU's yaw rate, and
    /// its σ, once enough turning has been seen (recomputed when an epoch enters).
    fn fit_shift(&self) -> Option<(f64, f64)> {
        if self.n < 30 {
            return None;
        }
        let n = self.n as f64;
        let turn = self.sum_r2 - self.sum_r * self.sum_r / self.sum_w;
        if turn < self.cfg.min_turn_rad2_s {
            return None;
        }
        let cost = |k: usize| self.sum_e2[k] - self.sum_e[k] * self.sum_e[k] / n;
        let k = (0..self.sum_e.len()).min_by(|&a, &b| cost(a).total_cmp(&cost(b)))?;
        if k == 0 || k + 1 >= self.sum_e.len() {
            return None; // at the edge of the search: not found
        }
        let (cm, c0, cp) = (cost(k - 1), cost(k), cost(k + 1));
        let curv = (cm - 2.0 * c0 + cp) / (LAG_STEP_S * LAG_STEP_S);
        if curv <= 0.0 {
            return None;
        }
        let off = 0.5 * (cm - cp) / (cm - 2.0 * c0 + cp) * LAG_STEP_S;
        // σ² of the minimum of a least-squares cost: 2·σ²_e / curvature, σ²_e = cost / (n − 2).
        let s2 = (c0 / (n - 2.0).max(1.0)).max(0.0);
        Some((self.lag(k) + off, (2.0 * s2 / curv).sqrt()))
    }

    /// The latency from the fitted shift against `tv` (whose σ adds to the fit's), if usable.
    fn latency_against(&self, tv: &TimeEstimate) -> Option<TimeEstimate> {
        let (shift, sigma_fit) = self.shift_fit?;
        let lag = shift - tv.value_s;
        let sigma = sigma_fit.hypot(tv.sigma_s);
        // Precise enough; or, sooner, clearly not zero: a latency of 0.25 ± 0.03 s applied is far
        // better than 0.25 s not applied, whose error a fast turn writes into the heading (rate × the
        // latency) and the straight after it cannot take out.
        let usable = sigma <= self.cfg.max_sigma_s
            || (sigma <= EARLY_MAX_SIGMA_S && lag.abs() >= EARLY_SIGNIFICANCE * sigma);
        usable.then_some(TimeEstimate {
            value_s: lag,
            sigma_s: sigma,
            epochs: self.n,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A car on a sinuous road: heading ψ(t) = 0.6·sin(0.3 t) + 0.3·sin(0.71 t), speed 10 m/s, GNSS at
    /// `rate` Hz whose velocity is that of `tau_v` after the stamp, an IMU at 100 Hz stamped `lat` late.
    fn drive(rate: f64, tau_v: f64, lat: f64) -> TimingEstimator {
        drive_with(TimingConfig::default(), rate, tau_v, lat)
    }

    fn drive_with(cfg: TimingConfig, rate: f64, tau_v: f64, lat: f64) -> TimingEstimator {
        drive_noisy(cfg, rate, tau_v, lat, 0.0)
    }

    /// As [`drive_with`], the positions with white noise of `pos_sigma_m` per horizontal axis.
    fn drive_noisy(
        cfg: TimingConfig,
        rate: f64,
        tau_v: f64,
        lat: f64,
        pos_sigma_m: f64,
    ) -> TimingEstimator {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let noise = Normal::new(0.0, 1.0).unwrap();
        let mut e = TimingEstimator::new(cfg);
        let psi = |t: f64| 0.6 * (0.3 * t).sin() + 0.3 * (0.71 * t).sin();
        let rate_of = |t: f64| 0.18 * (0.3 * t).cos() + 0.213 * (0.71 * t).cos();
        let speed = 10.0;
        // Position by fine integration.
        let dt_imu = 0.01;
        let mut p = Vector3::zeros();
        let mut t = 0.0;
        let mut next_gnss = 0.0;
        let r_e = 6_371_000.0;
        while t < 300.0 {
            let v = |t: f64| Vector3::new(speed * psi(t).cos(), speed * psi(t).sin(), 0.0);
            // The increment over [t, t + dt] (stamped at its end, as the engine's are) arrives `lat`
            // late.
            let w = Vector3::new(0.0, 0.0, rate_of(t + 0.5 * dt_imu));
            e.push_imu(t + dt_imu + lat, dt_imu, &w, &Vector3::new(0.0, 0.0, -9.81));
            if t >= next_gnss - 1e-9 {
                let lat_rad = (p.x + pos_sigma_m * noise.sample(&mut rng)) / r_e;
                let lon_rad = (p.y + pos_sigma_m * noise.sample(&mut rng)) / r_e;
                e.push_gnss(t, Some((lat_rad, lon_rad, 0.0)), Some(&v(t + tau_v)), 0.0);
                next_gnss += 1.0 / rate;
            }
            p += v(t + 0.5 * dt_imu) * dt_imu;
            t += dt_imu;
        }
        e
    }

    #[test]
    fn latency_and_velocity_offset_are_found_at_any_gnss_rate() {
        // At 1 Hz the central differences span 2 s of a manoeuvre: their second-order error leaves
        // ~10 ms in τ_v, and the latency inherits it (measured: latency / τ_v errors 4 Hz −0.5 / +0.3
        // ms, 10 Hz −0.04 / +0.01 ms, 1 Hz −10 / +10 ms).
        for (rate, tau_v, lat, tol) in [
            (4.0, -0.125, 0.225, 0.003),
            (1.0, -0.5, 0.05, 0.015),
            (10.0, 0.0, -0.1, 0.003),
        ] {
            let e = drive(rate, tau_v, lat);
            let l = e.imu_latency().expect("latency found");
            let v = e.velocity_offset().expect("velocity offset found");
            println!("{rate} Hz: latency {l:?} (true {lat}), velocity offset {v:?} (true {tau_v})");
            assert!((l.value_s - lat).abs() < tol, "{rate} Hz: {l:?} vs {lat}");
            assert!(
                (v.value_s - tau_v).abs() < tol,
                "{rate} Hz: {v:?} vs {tau_v}"
            );
        }
    }

    #[test]
    fn the_course_of_position_chords_gives_the_latency_whatever_the_velocity_says() {
        // The velocity 0.3 s off its stamp and told nothing of it: from the chords of the positions
        // the latency comes out better than from a right velocity (measured errors, chords of one
        // and two epochs: 4 Hz −0.002 / −0.005 ms, 10 Hz +0.0002 / +0.0007 ms, 1 Hz −0.15 / −0.46
        // ms; from the velocity −0.5, −0.04 and −10 ms).
        for k in [1, 2] {
            let cfg = TimingConfig {
                course_chord_epochs: k,
                velocity_offset: false,
                ..TimingConfig::default()
            };
            for (rate, lat, tol) in [(4.0, 0.225, 1e-4), (10.0, -0.1, 1e-4), (1.0, 0.05, 5e-4)] {
                let l = drive_with(cfg, rate, -0.3, lat)
                    .imu_latency()
                    .expect("latency found");
                println!("chords of {k}, {rate} Hz: latency {l:?} (true {lat})");
                assert!((l.value_s - lat).abs() < tol, "{rate} Hz: {l:?} vs {lat}");
            }
        }
    }

    #[test]
    fn the_offset_between_the_time_bases_is_read_before_the_velocity_offset_is_precise() {
        // 1 Hz GNSS with 0.5 m of position noise: τ_v, from central differences over 2 s, stays
        // above the 10 ms the latency waits for, but the offset between the two time bases (the
        // heading bank's need) is clear against the coarse τ_v, whose σ it carries (measured after
        // 300 s: τ_v +12.5 ± 11.9 ms; offset −0.2125 ± 0.0119 s, its error τ_v's). The old rule —
        // waiting for τ_v — gave none.
        let e = drive_noisy(TimingConfig::default(), 1.0, 0.0, -0.2, 0.5);
        let tv = e.velocity_offset_within(1.0).expect("τ_v fitted");
        println!(
            "τ_v {tv:?}; latency {:?}; offset {:?}",
            e.imu_latency(),
            e.relative_offset()
        );
        assert!(tv.sigma_s > e.cfg.max_sigma_s, "{tv:?}");
        assert!(e.imu_latency().is_none());
        let o = e.relative_offset().expect("offset found");
        assert!((o.value_s + 0.2).abs() < 2.0 * o.sigma_s, "{o:?}");
        assert!(o.sigma_s >= tv.sigma_s && o.sigma_s < 0.015, "{o:?}");
    }

    #[test]
    fn a_straight_drive_determines_no_latency() {
        let mut e = TimingEstimator::new(TimingConfig::default());
        for k in 0..3000 {
            let t = k as f64 * 0.01;
            e.push_imu(t, 0.01, &Vector3::zeros(), &Vector3::new(0.0, 0.0, -9.81));
            if k % 25 == 0 {
                e.push_gnss(
                    t,
                    Some((t * 10.0 / 6.371e6, 0.0, 0.0)),
                    Some(&Vector3::new(10.0, 0.0, 0.0)),
                    0.0,
                );
            }
        }
        assert!(e.imu_latency().is_none());
        assert!(e.velocity_offset().is_none());
    }
}
