//! The part of the GNSS position error that is correlated over seconds to minutes (multipath, the
//! atmosphere, an RTK float solution) and that the filter, which takes each fix's error as white, cannot
//! see: it follows such an error as if it were the vehicle's motion, so its position σ — from averaging
//! many "independent" fixes — ends up far below its error against the truth (in the mismatch study's
//! cell with a Gauss–Markov error of σ 1 m, τ 60 s, the position NEES was 150 times its expectation).
//!
//! The receiver's own velocity (Doppler, measured independently of the position) tells it. Fixes are
//! averaged over blocks of `BLOCK_S` (the white part of the error averages down, a slow one stays).
//! Between two block means L seconds apart, the difference of the positions minus the integral of the
//! velocities, r(L) = Δp − ∫v dt, holds only the two means' position errors and the integrated velocity
//! noise. Its mean square (the structure function) is D(L) = 2σ_w² + V(L) for a white position error
//! σ_w and V(L) the velocity noise integrated over L (from the fixes' velocity σ); a correlated error of
//! variance σ_c² with correlation time τ adds 2σ_c²(1 − e^{−L/τ}), which grows with the lag. So per NED
//! axis, for lags of 2 … 64 s (octaves), the meter takes the growth over the 1 s lag,
//! g(L) = [D(L) − D(1 s) − (V(L) − V(1 s))] / 2, and its standard error SE (from the fourth moment, the
//! pairs of block means being independent under white noise), and reports the larger of
//! - max over the lags of g − `K_SE`·SE, and
//! - a Gauss–Markov fit σ²·(e^{−1/τ} − e^{−L/τ}) to the growths (τ on a grid up to `GM_TAU_MAX_S`),
//!   less `K_FIT` of its standard errors: a single lag sees only 1 − e^{−64/τ} of a slow error;
//!
//! never below 0. That is a lower bound of the correlated variance the data show within 64 s (a
//! constant bias shows in no lag; nothing can reveal it), and it needs no truth, no filter state and not
//! the receiver's position σ (which may describe the total error or the white part only). In the
//! first minute of a flight no lag can show it yet.
//!
//! The velocity's time of validity matters: a velocity valid δ after its stamp integrates to
//! Δp + δ·(v_b − v_a), metres in a turn for δ = 0.125 s. The engine's offset (configured or estimated)
//! is applied and what is left is estimated here by least squares over every lag and axis.
//!
//! The engine adds σ_c² to the variance of the position it publishes — a *consider* term (Schmidt):
//! the filter's state and gate are those of "the position GNSS gives", which is right for the
//! innovations, but against the truth the unmodelled error adds its variance. Statistics are
//! exponentially weighted with a forgetting time of `FORGET_S`; a gap of more than `MAX_GAP_S` between
//! fixes with position and velocity starts the chain again (the integral cannot bridge it).
//!
//! Frames: NED at the midpoint of each pair (the first-order displacement with the midpoint's radii
//! and latitude, exact to ~10⁻⁸ of the distance). Pure, no I/O.

use super::earth::{Geodetic, Radii, lon_diff_rad};
use nalgebra::Vector3;
use std::collections::VecDeque;

/// The lags [s]: the first is the reference the growth is taken over.
pub const LAGS_S: [f64; 7] = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0];
/// Fixes are averaged over blocks of this length [s] before they are paired: the white part of the
/// error averages down (by √10 at 10 Hz) while a correlated one stays, and the pairs of block means
/// are independent samples under white noise, as the standard errors assume.
pub const BLOCK_S: f64 = 1.0;
/// Forgetting time of the statistics [s].
pub const FORGET_S: f64 = 600.0;
/// The longest interval the velocity integral bridges [s].
pub const MAX_GAP_S: f64 = 2.5;
/// Pairs a lag needs before it counts.
const MIN_PAIRS: f64 = 10.0;
/// Standard errors the growth must exceed.
const K_SE: f64 = 2.0;
/// … and the fitted Gauss–Markov variance.
const K_FIT: f64 = 1.0;
/// The longest correlation time the fit extrapolates to [s].
const GM_TAU_MAX_S: f64 = 128.0;

#[derive(Debug, Clone, Copy, Default)]
struct Entry {
    t_s: f64,
    pos: Geodetic,
    v_n: Vector3<f64>,
    /// ∫ v dt since the chain started (trapezoid), NED [m].
    int_v: Vector3<f64>,
    /// The variance of that integral from the fixes' velocity σ [m²].
    var_int: Vector3<f64>,
}

/// Exponentially weighted sums of one lag, per axis.
#[derive(Debug, Clone, Copy, Default)]
struct LagSums {
    n: f64,
    r2: Vector3<f64>,
    r4: Vector3<f64>,
    /// Σ r·Δv and Σ Δv² per axis: for the residual time of validity.
    rv: Vector3<f64>,
    vv: Vector3<f64>,
    v: Vector3<f64>,
}

impl LagSums {
    fn scale(&mut self, w: f64) {
        self.n *= w;
        self.r2 *= w;
        self.r4 *= w;
        self.rv *= w;
        self.vv *= w;
        self.v *= w;
    }
    /// Mean square with the residual time of validity `dt_s` removed, its variance of the mean (from
    /// the uncorrected fourth moment: on the large side), and the mean predicted velocity term, per
    /// axis.
    fn stats(&self, dt_s: f64) -> Option<(Vector3<f64>, Vector3<f64>, Vector3<f64>)> {
        if self.n < MIN_PAIRS {
            return None;
        }
        let m = (self.r2 + self.rv * (2.0 * dt_s) + self.vv * (dt_s * dt_s)).map(|x| x.max(0.0))
            / self.n;
        let var = (self.r4 / self.n - m.component_mul(&m)).map(|x| x.max(0.0)) / self.n;
        Some((m, var, self.v / self.n))
    }
}

/// The fixes of one block, summed: their mean is one entry of the history.
#[derive(Debug, Clone, Copy, Default)]
struct Block {
    n: usize,
    first: Entry,
    t_s: f64,
    /// Offsets from the first fix: latitude, longitude [rad], height [m].
    d_geo: Vector3<f64>,
    v_n: Vector3<f64>,
    int_v: Vector3<f64>,
    var_int: Vector3<f64>,
}

impl Block {
    fn add(&mut self, e: &Entry) {
        if self.n == 0 {
            self.first = *e;
        }
        self.n += 1;
        self.t_s += e.t_s;
        let dlon = lon_diff_rad(e.pos.lon_rad, self.first.pos.lon_rad);
        self.d_geo += Vector3::new(
            e.pos.lat_rad - self.first.pos.lat_rad,
            dlon,
            e.pos.alt_m - self.first.pos.alt_m,
        );
        self.v_n += e.v_n;
        self.int_v += e.int_v;
        self.var_int += e.var_int;
    }
    fn mean(&self) -> Entry {
        let k = 1.0 / self.n as f64;
        let d = self.d_geo * k;
        let f = &self.first.pos;
        Entry {
            t_s: self.t_s * k,
            pos: Geodetic::new(f.lat_rad + d.x, f.lon_rad + d.y, f.alt_m + d.z),
            v_n: self.v_n * k,
            int_v: self.int_v * k,
            var_int: self.var_int * k,
        }
    }
}

/// The correlated GNSS position error meter.
#[derive(Debug, Clone, Default)]
pub struct GnssCorrMeter {
    /// Block means, up to the longest lag back.
    hist: VecDeque<Entry>,
    block: Block,
    /// The last fix, for the velocity integral.
    last: Option<Entry>,
    sums: [LagSums; LAGS_S.len()],
    /// [`Self::variance_ned_m2`], computed once a block (it is read at every IMU sample).
    var_ned_m2: Vector3<f64>,
}

impl GnssCorrMeter {
    pub fn new() -> Self {
        Self::default()
    }

    /// One fix with position and velocity at the receiver's stamp `t_s`, its velocity σ (the filter's,
    /// NED), and the velocity's time of validity relative to the stamp `vel_offset_s`.
    pub fn push(
        &mut self,
        t_s: f64,
        pos: &Geodetic,
        v_n: &Vector3<f64>,
        std_v_n_mps: &Vector3<f64>,
        vel_offset_s: f64,
    ) {
        if !(t_s.is_finite() && pos.is_finite() && v_n.iter().all(|x| x.is_finite())) {
            return;
        }
        let var_v = std_v_n_mps.map(|s| if s.is_finite() { s * s } else { 0.0 });
        let (int_v, var_int) = match &self.last {
            Some(l) if t_s <= l.t_s => return,
            Some(l) if t_s - l.t_s <= MAX_GAP_S => {
                let dt = t_s - l.t_s;
                // Each velocity enters two trapezoids with half its weight: its noise, dt²·σ².
                (
                    l.int_v + (l.v_n + v_n) * (0.5 * dt),
                    l.var_int + var_v * (dt * dt),
                )
            }
            _ => {
                // The chain starts again: nothing before the gap pairs with what follows.
                self.hist.clear();
                self.block = Block::default();
                (Vector3::zeros(), Vector3::zeros())
            }
        };
        if let Some(l) = &self.last {
            let w = (-(t_s - l.t_s) / FORGET_S).exp();
            for s in &mut self.sums {
                s.scale(w);
            }
        }
        let e = Entry {
            t_s,
            pos: *pos,
            v_n: *v_n,
            int_v,
            var_int,
        };
        self.last = Some(e);
        if self.block.n > 0 && t_s - self.block.first.t_s >= BLOCK_S - 1e-6 {
            let m = self.block.mean();
            self.block = Block::default();
            self.pair(&m, vel_offset_s);
        }
        self.block.add(&e);
    }

    /// A block mean against the block means one to 64 s before it.
    fn pair(&mut self, e: &Entry, vel_offset_s: f64) {
        for (k, lag) in LAGS_S.iter().enumerate() {
            // The entry nearest to t − L, within a tenth of the lag.
            let want = e.t_s - lag;
            let i = self.hist.partition_point(|h| h.t_s < want);
            let best = [i.checked_sub(1), Some(i)]
                .into_iter()
                .flatten()
                .filter_map(|j| self.hist.get(j))
                .min_by(|a, b| (a.t_s - want).abs().total_cmp(&(b.t_s - want).abs()));
            let Some(a) = best else { continue };
            if (a.t_s - want).abs() > 0.1 * lag {
                continue;
            }
            let dp = displacement_mid(&a.pos, &e.pos);
            let dv = e.v_n - a.v_n;
            let r = dp - (e.int_v - a.int_v) + dv * vel_offset_s;
            let r2 = r.component_mul(&r);
            let s = &mut self.sums[k];
            s.n += 1.0;
            s.r2 += r2;
            s.r4 += r2.component_mul(&r2);
            s.rv += r.component_mul(&dv);
            s.vv += dv.component_mul(&dv);
            s.v += e.var_int - a.var_int;
        }
        self.hist.push_back(*e);
        let keep = LAGS_S[LAGS_S.len() - 1] * 1.1 + 1.0;
        while self.hist.front().is_some_and(|h| e.t_s - h.t_s > keep) {
            self.hist.pop_front();
        }
        self.var_ned_m2 = self.estimate();
    }

    /// The correlated position error's variance the data show, per NED axis [m²] (a lower bound; 0
    /// until there is evidence).
    pub fn variance_ned_m2(&self) -> Vector3<f64> {
        self.var_ned_m2
    }

    fn estimate(&self) -> Vector3<f64> {
        let dt = self.residual_velocity_offset_s();
        let Some((m0, var0, v0)) = self.sums[0].stats(dt) else {
            return Vector3::zeros();
        };
        let mut out = Vector3::zeros();
        // Per axis: the growth over the reference lag and its standard error at each lag.
        let mut g = [[f64::NAN; LAGS_S.len()]; 3];
        let mut se = [[f64::NAN; LAGS_S.len()]; 3];
        for (k, s) in self.sums.iter().enumerate().skip(1) {
            let Some((m, var, v)) = s.stats(dt) else {
                continue;
            };
            for i in 0..3 {
                g[i][k] = 0.5 * (m[i] - m0[i] - (v[i] - v0[i]));
                se[i][k] = 0.5 * (var[i] + var0[i]).sqrt();
                out[i] = f64::max(out[i], g[i][k] - K_SE * se[i][k]);
            }
        }
        for i in 0..3 {
            out[i] = out[i].max(gm_fit_lower(&g[i], &se[i]));
        }
        out
    }
}

/// The Gauss–Markov variance that fits the growths `g` (σ² · (e^{−L₀/τ} − e^{−L/τ}) at the lags
/// [`LAGS_S`]), at the τ of the best weighted fit on a grid of 2 … `GM_TAU_MAX_S` s, less `K_FIT`
/// standard errors: the lags see only 1 − e^{−64/τ} of a slow error, and the fit extrapolates to the
/// whole of it. τ is capped because past it every growth is a straight line and the extrapolation
/// unbounded; the lags' errors are taken as fully correlated (the standard error × √lags) — they share
/// the reference lag and their data.
fn gm_fit_lower(g: &[f64; LAGS_S.len()], se: &[f64; LAGS_S.len()]) -> f64 {
    let used: Vec<usize> = (1..LAGS_S.len())
        .filter(|&k| g[k].is_finite() && se[k] > 0.0)
        .collect();
    if used.len() < 2 {
        return 0.0;
    }
    let mut best: Option<(f64, f64, f64)> = None; // (χ², σ², SE)
    let mut tau = 2.0;
    while tau <= GM_TAU_MAX_S * 1.0001 {
        let f = |k: usize| (-LAGS_S[0] / tau).exp() - (-LAGS_S[k] / tau).exp();
        let (mut sff, mut sfy) = (0.0, 0.0);
        for &k in &used {
            let w = 1.0 / (se[k] * se[k]);
            sff += w * f(k) * f(k);
            sfy += w * f(k) * g[k];
        }
        let s2 = sfy / sff;
        let chi2: f64 = used
            .iter()
            .map(|&k| ((g[k] - s2 * f(k)) / se[k]).powi(2))
            .sum();
        if best.is_none_or(|b| chi2 < b.0) {
            best = Some((chi2, s2, (used.len() as f64 / sff).sqrt()));
        }
        tau *= std::f64::consts::SQRT_2;
    }
    best.map(|(_, s2, se)| (s2 - K_FIT * se).max(0.0))
        .unwrap_or(0.0)
}

impl GnssCorrMeter {
    /// What the velocity's time of validity is off by after the offset the meter was given [s]: the
    /// least-squares δ of r + δ·Δv over every lag and axis, bounded to ±0.5 s (a wrong or not yet
    /// estimated offset makes the changes of velocity in turns look like a correlated error).
    pub fn residual_velocity_offset_s(&self) -> f64 {
        let (rv, vv) = self
            .sums
            .iter()
            .fold((0.0, 0.0), |(a, b), s| (a + s.rv.sum(), b + s.vv.sum()));
        if vv > 1e-9 {
            (-rv / vv).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    }
}

/// NED displacement from `a` to `b` with the radii and latitude of their midpoint.
fn displacement_mid(a: &Geodetic, b: &Geodetic) -> Vector3<f64> {
    let lat_m = 0.5 * (a.lat_rad + b.lat_rad);
    let h_m = 0.5 * (a.alt_m + b.alt_m);
    let r = Radii::at(lat_m);
    let dlon = lon_diff_rad(b.lon_rad, a.lon_rad);
    Vector3::new(
        (b.lat_rad - a.lat_rad) * (r.meridian_m + h_m),
        dlon * (r.normal_m + h_m) * lat_m.cos(),
        -(b.alt_m - a.alt_m),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// A straight, accelerating and turning track at 10 Hz with white position noise σ 0.5 m,
    /// velocity noise 0.05 m/s, and optionally a Gauss–Markov position error; the velocity stamped
    /// `vel_offset_s` away from its validity and the meter told `told_s`.
    fn run(
        gm_sigma_m: f64,
        tau_s: f64,
        vel_offset_s: f64,
        told_s: f64,
        seed: u64,
    ) -> GnssCorrMeter {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n = Normal::new(0.0, 1.0).unwrap();
        let origin = Geodetic::from_deg(47.0, 8.0, 500.0);
        let dt = 0.1;
        let a = (-dt / tau_s).exp();
        let mut gm = Vector3::from_fn(|_, _| n.sample(&mut rng) * gm_sigma_m);
        let mut m = GnssCorrMeter::new();
        // Truth: 30 m/s with a 6 °/s turn every other minute, integrated on the ellipsoid in small
        // steps.
        let (mut p, mut yaw, speed) = (origin, 0.3f64, 30.0);
        let rate = |t: f64| if (t / 60.0) as u64 % 2 == 1 { 0.1 } else { 0.0 };
        let vel = |yaw: f64| Vector3::new(yaw.cos(), yaw.sin(), 0.0) * speed;
        let sub = 100;
        for k in 0..6000 {
            let t = k as f64 * dt;
            for j in 0..sub {
                let h = dt / sub as f64;
                let tj = t + j as f64 * h;
                p = p.offset_ned(&(vel(yaw + rate(tj) * 0.5 * h) * h));
                yaw += rate(tj) * h;
            }
            let yaw_v = yaw + rate(t + dt) * vel_offset_s;
            let noise_p = Vector3::from_fn(|_, _| n.sample(&mut rng) * 0.5) + gm;
            gm = gm * a
                + Vector3::from_fn(|_, _| n.sample(&mut rng)) * gm_sigma_m * (1.0 - a * a).sqrt();
            let v = vel(yaw_v) + Vector3::from_fn(|_, _| n.sample(&mut rng) * 0.05);
            m.push(
                t + dt,
                &p.offset_ned(&noise_p),
                &v,
                &Vector3::repeat(0.05),
                told_s,
            );
        }
        m
    }

    #[test]
    fn white_position_noise_shows_no_correlated_error() {
        for seed in 1..6 {
            let v = run(0.0, 60.0, 0.0, 0.0, seed).variance_ned_m2();
            assert!(v.max() < 0.02, "seed {seed}: {v}");
        }
    }

    #[test]
    fn a_gauss_markov_error_shows() {
        // σ_c² = 1, τ 60 s, 600 s (ten correlation times: the realized error's variance itself
        // varies by tens of per cent from run to run).
        let mut all: Vec<f64> = (1..8)
            .flat_map(|seed| {
                let v = run(1.0, 60.0, 0.0, 0.0, seed).variance_ned_m2();
                eprintln!("seed {seed}: {v:?}");
                [v.x, v.y, v.z]
            })
            .collect();
        all.sort_by(f64::total_cmp);
        let median = all[all.len() / 2];
        eprintln!("σ_c² estimates {all:?}");
        assert!(all[0] > 0.2 && all[all.len() - 1] < 3.0, "{all:?}");
        // (measured: 0.26 … 2.76, median 0.53 — a lower bound, 1 SE below the fit)
        assert!(median > 0.4 && median < 0.7, "{median}");
    }

    #[test]
    fn the_velocity_time_of_validity_is_corrected() {
        let v = run(0.0, 60.0, -0.125, -0.125, 3).variance_ned_m2();
        assert!(v.max() < 0.02, "{v:?}");
        // Not told, the meter finds it.
        let m = run(0.0, 60.0, -0.125, 0.0, 3);
        let dt = m.residual_velocity_offset_s();
        assert!((dt + 0.125).abs() < 0.002, "{dt}");
        assert!(
            m.variance_ned_m2().max() < 0.02,
            "{:?}",
            m.variance_ned_m2()
        );
    }
}
