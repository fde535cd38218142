//! Overlapping Allan deviation of IMU rate signals, streamed in bounded memory, and the noise
//! terms read off it (IEEE Std 952 / 1431 slopes). Body axes of the log, rates in rad/s and m/s².
//!
//! For τ = m·τ₀ the overlapping estimator is σ²(τ) = Σ (x_{k+2m} − 2x_{k+m} + x_k)² / (2τ²(N − 2m)),
//! with x the integral of the rate (the cumulative sum of increments). Up to [`FULL_M`] samples
//! it runs on every sample (a ring of 2m + 1 integrals); beyond, on the integral sampled every
//! [`FULL_M`] samples (the estimator's terms at those lags, a sub-sample of the fully overlapping
//! sum), so memory stays within a few thousand values per axis for any length.
//!
//! Identification: angle/velocity random walk N from the −½-slope region, N = σ(τ)·√τ (the value
//! at τ = 1 s of the fitted line); bias instability B = min σ / 0.664 (the flat minimum); rate
//! random walk K from the +½-slope region, K = σ(τ)·√(3/τ). A region is the τs whose local log–log
//! slope lies within ±0.15 of the expected one.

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

/// Reads the noise terms of channel `ch` off the points (see the module docs).
pub fn identify(points: &[AllanPoint], ch: usize) -> NoiseTerms {
    let mut t = NoiseTerms::default();
    if points.len() < 3 {
        return t;
    }
    let slope = |k: usize| {
        let (a, b) = (&points[k], &points[k + 1]);
        (b.adev[ch] / a.adev[ch]).ln() / (b.tau_s / a.tau_s).ln()
    };
    let slopes: Vec<f64> = (0..points.len() - 1).map(slope).collect();
    let in_region = |k: usize, s0: f64| {
        // Both neighbouring segments (where they exist) within ±0.15 of the slope.
        let left = k == 0 || (slopes[k - 1] - s0).abs() < 0.15;
        let right = k >= slopes.len() || (slopes[k] - s0).abs() < 0.15;
        left && right && !(k == 0 && k >= slopes.len())
    };
    let median = |mut v: Vec<f64>| -> Option<f64> {
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        Some(v[v.len() / 2])
    };
    t.random_walk = median(
        (0..points.len())
            .filter(|&k| in_region(k, -0.5))
            .map(|k| points[k].adev[ch] * points[k].tau_s.sqrt())
            .collect(),
    );
    t.rate_random_walk = median(
        (0..points.len())
            .filter(|&k| in_region(k, 0.5))
            .map(|k| points[k].adev[ch] * (3.0 / points[k].tau_s).sqrt())
            .collect(),
    );
    // The flat minimum: a local minimum, not the last point (a curve still falling has none).
    if let Some((k, p)) = points
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.adev[ch].total_cmp(&b.1.adev[ch]))
    {
        if k + 1 < points.len() && k > 0 {
            t.bias_instability = Some(p.adev[ch] / 0.664);
            t.tau_min_s = Some(p.tau_s);
        }
    }
    t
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
        // One 2-hour realization: only a few independent blocks on the +½ slope (measured K 0.73e-4,
        // N 0.9995e-3, minimum at 20.5 s).
        assert!((kk / k - 1.0).abs() < 0.35, "K {kk} vs {k}");
        assert!((t.random_walk.unwrap() / q - 1.0).abs() < 0.05);
        // The crossing of q/√τ and K·√(τ/3): τ = √3·q/K ≈ 17 s.
        let tm = t.tau_min_s.unwrap();
        assert!((5.0..60.0).contains(&tm), "{tm}");
    }
}
