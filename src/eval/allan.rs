//! Overlapping Allan deviation of IMU rate signals, streamed in bounded memory, and the noise
//! terms read off it (IEEE Std 952 / 1431 slopes). Body axes of the log, rates in rad/s and m/s².
//!
//! For τ = m·τ₀ the overlapping estimator is σ²(τ) = Σ (x_{k+2m} − 2x_{k+m} + x_k)² / (2τ²(N − 2m)),
//! with x the integral of the rate (the cumulative sum of increments). Up to [`FULL_M`] samples
//! it runs on every sample (a ring of 2m + 1 integrals); beyond, on the integral sampled every
//! [`FULL_M`] samples (the estimator's terms at those lags, a sub-sample of the fully overlapping
//! sum), so memory stays within a few thousand values per axis for any length.
//!
//! Identification ([`fit`], [`identify`]): the three-term model σ²(τ) = N²/τ + (2 ln 2/π)·B² +
//! K²·τ/3 (angle/velocity random walk N, bias instability B as flicker noise, rate random walk K;
//! IEEE Std 952 Annex C) fitted to every τ by weighted least squares on σ², each point weighted by
//! its estimate's variance under the model (iterated), the coefficients kept non-negative. The
//! fit uses the whole curve where reading each term off its own slope region cannot: a flat
//! region narrowed by its neighbours (the minimum of σ is then above 0.664·B: on the octave τs,
//! +18 % and +24 % for the consumer and mid-grade IMUs of tests/allan_grades.rs, from their exact
//! curves) and the few long τ that carry K. A term is
//! reported only where it is above 3 σ of its fit and dominates the model at two τs or more.
//! [`identify_pooled`] fits the three axes' mean variance, the filter's one value per sensor type.
//! tests/allan_grades.rs checks it on three simulated grades whose terms are known.

/// Lags up to this many samples use every sample; longer ones use integrals decimated by it.
pub const FULL_M: usize = 256;

/// One lag's accumulator: a ring of the last 2m + 1 integrals (at its own sample spacing).
#[derive(Debug, Clone)]
struct Lag {
    m: usize,
    ring: Vec<[f64; 6]>,
    head: usize,
    filled: usize,
    sum: [f64; 6],
    terms: u64,
}

impl Lag {
    fn new(m: usize) -> Self {
        Lag {
            m,
            ring: vec![[0.0; 6]; 2 * m + 1],
            head: 0,
            filled: 0,
            sum: [0.0; 6],
            terms: 0,
        }
    }
    fn push(&mut self, x: &[f64; 6]) {
        let n = self.ring.len();
        self.ring[self.head] = *x;
        self.head = (self.head + 1) % n;
        self.filled = (self.filled + 1).min(n);
        if self.filled == n {
            // The oldest (x_k) is at head, x_{k+m} m later, x_{k+2m} the newest.
            let a = &self.ring[self.head];
            let b = &self.ring[(self.head + self.m) % n];
            for (i, s) in self.sum.iter_mut().enumerate() {
                let d = x[i] - 2.0 * b[i] + a[i];
                *s += d * d;
            }
            self.terms += 1;
        }
    }
}

/// Streams samples (6 rate channels, constant interval) into octave-spaced Allan variances.
#[derive(Debug, Clone)]
pub struct AllanStream {
    dt_s: f64,
    x: [f64; 6],
    n: u64,
    full: Vec<Lag>,
    coarse: Vec<Lag>,
    max_samples: u64,
}

/// One τ of the result: deviation per channel and the number of terms behind it.
#[derive(Debug, Clone, PartialEq)]
pub struct AllanPoint {
    pub tau_s: f64,
    pub adev: [f64; 6],
    pub terms: u64,
    /// Independent τ-blocks in the data (N / m), for the confidence interval.
    pub blocks: f64,
}

impl AllanStream {
    /// `dt_s`: the sample interval; `max_samples`: an upper bound of the samples to come (sets the
    /// longest τ, a quarter of the record).
    pub fn new(dt_s: f64, max_samples: u64) -> Self {
        let mut full = Vec::new();
        let mut coarse = Vec::new();
        let mut m = 1usize;
        while (m as u64) * 4 <= max_samples.max(4) {
            if m <= FULL_M {
                full.push(Lag::new(m));
            } else {
                coarse.push(Lag::new(m / FULL_M));
            }
            m *= 2;
        }
        // The integral starts at zero: x₀ is a point of the phase series like any other (N rate
        // samples give N + 1 integrals and N + 1 − 2m terms, as the usual estimators count).
        for l in full.iter_mut().chain(coarse.iter_mut()) {
            l.push(&[0.0; 6]);
        }
        AllanStream {
            dt_s,
            x: [0.0; 6],
            n: 0,
            full,
            coarse,
            max_samples,
        }
    }

    /// One sample of the six rates (gyro x, y, z [rad/s], accel x, y, z [m/s²]).
    pub fn push(&mut self, rates: &[f64; 6]) {
        for (x, r) in self.x.iter_mut().zip(rates) {
            *x += r * self.dt_s;
        }
        self.n += 1;
        for l in &mut self.full {
            l.push(&self.x);
        }
        if self.n % FULL_M as u64 == 0 {
            for l in &mut self.coarse {
                l.push(&self.x);
            }
        }
    }

    pub fn samples(&self) -> u64 {
        self.n
    }

    /// The Allan deviations at every τ with at least 2 independent blocks.
    pub fn result(&self) -> Vec<AllanPoint> {
        let n = self.n.min(self.max_samples.max(self.n)) as f64;
        let mut out = Vec::new();
        let mut emit = |m_samples: usize, l: &Lag| {
            if l.terms == 0 {
                return;
            }
            let tau = m_samples as f64 * self.dt_s;
            let blocks = n / m_samples as f64;
            if blocks < 2.0 {
                return;
            }
            let adev = l
                .sum
                .map(|s| (s / (2.0 * tau * tau * l.terms as f64)).sqrt());
            out.push(AllanPoint {
                tau_s: tau,
                adev,
                terms: l.terms,
                blocks,
            });
        };
        for l in &self.full {
            emit(l.m, l);
        }
        for l in &self.coarse {
            emit(l.m * FULL_M, l);
        }
        out
    }
}

/// The noise terms of one channel (SI units: rad/s or m/s² per √Hz … ), `None` where its region is
/// not in the data.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct NoiseTerms {
    /// Random walk coefficient N [unit·s^-½ = unit/√Hz] (ARW for gyros, VRW for accelerometers).
    pub random_walk: Option<f64>,
    /// Bias instability B [unit] and the τ of the minimum [s].
    pub bias_instability: Option<f64>,
    pub tau_min_s: Option<f64>,
    /// Rate random walk K [unit·s^-½ per s].
    pub rate_random_walk: Option<f64>,
}

/// The Allan variance of flicker noise per B²: σ² = (2 ln 2/π)·B², σ = 0.664·B.
pub const FLICKER_AVAR: f64 = 2.0 * std::f64::consts::LN_2 / std::f64::consts::PI;

/// The peak of a first-order Gauss–Markov process's Allan deviation per its steady-state σ (at
/// τ = 1.89·T): 0.6174 (IEEE Std 952 Annex C gives 0.4365·√(q_c·T), q_c = 2σ²/T: 0.4365·√2·σ).
/// A flat minimum read as such a process has σ = σ_min / 0.6174 and T = τ_min / 1.89.
pub const GM_PEAK_ADEV: f64 = 0.6174;

/// The fitted model σ²(τ) = N²/τ + (2 ln 2/π)·B² + K²·τ/3 of one channel: its coefficients
/// [N², (2 ln 2/π)·B², K²/3] and their 1-σ uncertainties.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AllanFit {
    pub coef: [f64; 3],
    pub sigma: [f64; 3],
}

impl AllanFit {
    /// The model's Allan deviation at τ.
    pub fn adev(&self, tau_s: f64) -> f64 {
        (self.coef[0] / tau_s + self.coef[1] + self.coef[2] * tau_s)
            .max(0.0)
            .sqrt()
    }
}

/// The basis of the model at τ: white, flicker, rate random walk.
fn basis(tau_s: f64) -> [f64; 3] {
    [1.0 / tau_s, 1.0, tau_s]
}

/// Weighted least squares of the Allan variances on the terms in `on`, each point weighted by the
/// inverse variance of its estimate, var(σ̂²) ≈ (2·f·σ²)² with f the fractional σ of the
/// deviation and σ² the model's (iterated: weights from the data itself favour the points that
/// came out low). Returns the coefficients, their covariance's diagonal and the χ².
fn weighted_fit(
    points: &[AllanPoint],
    ch: usize,
    on: [bool; 3],
) -> Option<([f64; 3], [f64; 3], f64)> {
    let idx: Vec<usize> = (0..3).filter(|&i| on[i]).collect();
    let k = idx.len();
    let mut model: Vec<f64> = points.iter().map(|p| p.adev[ch] * p.adev[ch]).collect();
    let mut out = None;
    for _ in 0..4 {
        let mut ata = nalgebra::DMatrix::<f64>::zeros(k, k);
        let mut atb = nalgebra::DVector::<f64>::zeros(k);
        for (p, m) in points.iter().zip(&model) {
            let sd = 2.0 * fractional_sigma(p.blocks) * m.max(f64::MIN_POSITIVE);
            let w = 1.0 / (sd * sd);
            let b = basis(p.tau_s);
            let y = p.adev[ch] * p.adev[ch];
            for (r, &i) in idx.iter().enumerate() {
                atb[r] += w * b[i] * y;
                for (c, &j) in idx.iter().enumerate() {
                    ata[(r, c)] += w * b[i] * b[j];
                }
            }
        }
        // Columns of very different scale (1/τ against τ over six decades): equilibrate first.
        let d: Vec<f64> = (0..k)
            .map(|r| ata[(r, r)].sqrt().max(f64::MIN_POSITIVE))
            .collect();
        let scaled = nalgebra::DMatrix::from_fn(k, k, |r, c| ata[(r, c)] / (d[r] * d[c]));
        let inv = scaled.try_inverse()?;
        let mut coef = [0.0; 3];
        let mut sigma = [0.0; 3];
        for (r, &i) in idx.iter().enumerate() {
            coef[i] = (0..k).map(|c| inv[(r, c)] * atb[c] / d[c]).sum::<f64>() / d[r];
            sigma[i] = inv[(r, r)].max(0.0).sqrt() / d[r];
        }
        if !coef.iter().all(|c| c.is_finite()) {
            return None;
        }
        let fit = AllanFit { coef, sigma };
        model = points.iter().map(|p| fit.adev(p.tau_s).powi(2)).collect();
        let chi2: f64 = points
            .iter()
            .zip(&model)
            .map(|(p, m)| {
                let sd = 2.0 * fractional_sigma(p.blocks) * m.max(f64::MIN_POSITIVE);
                ((p.adev[ch] * p.adev[ch] - m) / sd).powi(2)
            })
            .sum();
        out = Some((coef, sigma, chi2));
    }
    out
}

/// The non-negative weighted least-squares fit of the three-term model to channel `ch` (every
/// subset of the terms is tried; the feasible one of least χ² is kept).
pub fn fit(points: &[AllanPoint], ch: usize) -> Option<AllanFit> {
    let mut best: Option<(AllanFit, f64)> = None;
    for mask in 1u8..8 {
        let on = [mask & 1 != 0, mask & 2 != 0, mask & 4 != 0];
        if points.len() < on.iter().filter(|&&x| x).count() + 1 {
            continue;
        }
        if let Some((coef, sigma, chi2)) = weighted_fit(points, ch, on) {
            if coef.iter().all(|&c| c >= 0.0) && best.as_ref().is_none_or(|b| chi2 < b.1) {
                best = Some((AllanFit { coef, sigma }, chi2));
            }
        }
    }
    best.map(|b| b.0)
}

/// Reads the noise terms of channel `ch` off the points (see the module docs): the model fitted
/// by [`fit`]; a term is reported where it is significant (above 3 σ of its fit: the σ assumes
/// independent points, and a flicker curve's last τs can rise like a rate random walk) and dominates the
/// model (at least half of σ²) at two τs of the data or more — otherwise its region is not in the
/// data (one τ, the last ones have a handful of blocks, would let one high point invent a term).
pub fn identify(points: &[AllanPoint], ch: usize) -> NoiseTerms {
    let mut t = NoiseTerms::default();
    if points.len() < 3 {
        return t;
    }
    let Some(f) = fit(points, ch) else {
        return t;
    };
    let shown = |i: usize| {
        f.coef[i] > 3.0 * f.sigma[i]
            && points
                .iter()
                .filter(|p| {
                    let b = basis(p.tau_s);
                    let total: f64 = (0..3).map(|j| f.coef[j] * b[j]).sum();
                    f.coef[i] * b[i] >= 0.5 * total
                })
                .count()
                >= 2
    };
    if shown(0) {
        t.random_walk = Some(f.coef[0].sqrt());
    }
    if shown(1) {
        t.bias_instability = Some((f.coef[1] / FLICKER_AVAR).sqrt());
    }
    // The τ of the data's minimum: a local minimum, not an end (a curve still falling has none);
    // it sets the Gauss–Markov correlation time written for the filter.
    if let Some((k, p)) = points
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.adev[ch].total_cmp(&b.1.adev[ch]))
    {
        if k + 1 < points.len() && k > 0 {
            t.tau_min_s = Some(p.tau_s);
        }
    }
    if shown(2) {
        t.rate_random_walk = Some((3.0 * f.coef[2]).sqrt());
    }
    t
}

/// The noise terms common to channels `chs` (the three axes of one sensor type, whose terms the
/// filter takes as one value): the model fitted to their mean Allan variance, which has the
/// channels' independent blocks together.
pub fn identify_pooled(points: &[AllanPoint], chs: &[usize]) -> NoiseTerms {
    if chs.is_empty() {
        return NoiseTerms::default();
    }
    let pooled: Vec<AllanPoint> = points
        .iter()
        .map(|p| {
            let v = chs.iter().map(|&c| p.adev[c] * p.adev[c]).sum::<f64>() / chs.len() as f64;
            AllanPoint {
                tau_s: p.tau_s,
                adev: [v.sqrt(); 6],
                terms: p.terms * chs.len() as u64,
                blocks: p.blocks * chs.len() as f64,
            }
        })
        .collect();
    identify(&pooled, 0)
}

/// The 1-σ fractional uncertainty of an overlapping Allan deviation with `blocks` independent
/// τ-blocks (the usual approximation 1/√(2(N/m − 1))).
pub fn fractional_sigma(blocks: f64) -> f64 {
    1.0 / (2.0 * (blocks - 1.0).max(1.0)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    /// White rate noise of density q [unit/√Hz] plus a rate random walk K, sampled at 100 Hz for
    /// `n` samples.
    fn series(n: u64, q: f64, k: f64) -> Vec<AllanPoint> {
        let dt = 0.01;
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut s = AllanStream::new(dt, n);
        let mut rw = 0.0;
        for _ in 0..n {
            let w: f64 = StandardNormal.sample(&mut r);
            let v: f64 = StandardNormal.sample(&mut r);
            rw += k * dt.sqrt() * v;
            let x = w * q / dt.sqrt() + rw;
            s.push(&[x, x, x, x, x, x]);
        }
        s.result()
    }

    #[test]
    fn white_noise_gives_its_density_and_a_slope_of_minus_a_half() {
        // ARW 0.3 °/√h = 8.7e-5 rad/√s; 2 hours at 100 Hz.
        let q = 0.3f64.to_radians() / 60.0;
        let p = series(720_000, q, 0.0);
        // σ(τ) = q/√τ at every τ.
        for pt in &p {
            let want = q / pt.tau_s.sqrt();
            let tol = 4.0 * fractional_sigma(pt.blocks);
            assert!(
                (pt.adev[0] / want - 1.0).abs() < tol.max(0.02),
                "τ {} s: {} vs {want}",
                pt.tau_s,
                pt.adev[0]
            );
        }
        let t = identify(&p, 0);
        let n = t.random_walk.unwrap();
        assert!((n / q - 1.0).abs() < 0.02, "{n} vs {q}");
        assert!(t.rate_random_walk.is_none() && t.bias_instability.is_none());
        // Octaves from 0.01 s to a quarter of the record, the long ones on decimated integrals.
        assert_eq!(p.first().unwrap().tau_s, 0.01);
        assert!(p.last().unwrap().tau_s > 1000.0);
    }

    #[test]
    fn a_rate_random_walk_shows_as_a_plus_half_slope_and_a_minimum() {
        let q = 1e-3;
        let k = 1e-4;
        let p = series(720_000, q, k);
        let t = identify(&p, 3);
        let kk = t.rate_random_walk.expect("a +½ region");
        // One 2-hour realization, few independent blocks on the +½ slope: the fit measured K
        // 0.905e-4 (the slope-region median before it, 0.73e-4), N 1.0003e-3, minimum at 20.5 s.
        assert!((kk / k - 1.0).abs() < 0.15, "K {kk} vs {k}");
        assert!((t.random_walk.unwrap() / q - 1.0).abs() < 0.05);
        // The crossing of q/√τ and K·√(τ/3): τ = √3·q/K ≈ 17 s.
        let tm = t.tau_min_s.unwrap();
        assert!((5.0..60.0).contains(&tm), "{tm}");
    }
}
