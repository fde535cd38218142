//! A static IMU whose noise terms are known exactly, for testing the Allan-deviation
//! identification (src/eval/allan.rs): per channel white rate noise (ARW / VRW), bias
//! instability as flicker (1/f) noise, and a rate random walk. Body axes, rates in rad/s and m/s²,
//! the Earth's rate and gravity left out (constants do not change an Allan deviation).
//!
//! The noise terms follow IEEE Std 952's definitions, whose two-sided rate PSDs give the Allan
//! variances σ²(τ) = N²/τ (white, S = N²), (2 ln 2/π)·B² (flicker, S = B²/(2π f)) and K²τ/3 (random
//! walk, S = K²/(2π f)²). Flicker noise has no finite-state generator; it is made as a sum of
//! first-order Gauss–Markov processes one octave apart (correlation times T_j = T₀·2^j), each with
//! variance B²·ln 2/π. That sum's PSD approximates B²/(2π f) between 1/(2π T_max) and 1/(2π T₀)
//! (Σ_j 4σ²T_j/(1 + (2π f T_j)²) ≈ (4σ²/ln 2)∫dT/(1 + (2π f T)²) = σ²/(f ln 2), the one-sided
//! form); [`StaticImuNoise::allan_variance`] gives the exact Allan variance of what is generated,
//! octave ripple and band edges included, so a test can tell the identification's error from the
//! generator's.

use crate::sim::errors::gauss;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The noise of one channel [SI: rad/s or m/s² based].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelNoise {
    /// White-noise density N [unit/√Hz = unit·√s] (angle / velocity random walk).
    pub random_walk: f64,
    /// Bias instability B [unit] (the flat Allan minimum is 0.664·B).
    pub bias_instability: f64,
    /// Rate random walk K [unit/√s].
    pub rate_random_walk: f64,
}

/// Six channels (gyro x, y, z; accel x, y, z) sampled every `dt_s`.
#[derive(Debug, Clone)]
pub struct StaticImuNoise {
    dt_s: f64,
    noise: [ChannelNoise; 6],
    /// Correlation times of the flicker components [s].
    taus_s: Vec<f64>,
    /// Per component: φ = e^{−Δt/T} and the driving σ·√(1 − φ²) per unit B.
    phi: Vec<f64>,
    drive: Vec<f64>,
    gm: Vec<[f64; 6]>,
    rw: [f64; 6],
    rng: ChaCha8Rng,
}

impl StaticImuNoise {
    /// `record_s`: the length to be generated; the flicker band reaches from 2·Δt to 8× the record,
    /// so the Allan curve is flat (within 1 %) from ~128·Δt to a quarter of the record.
    pub fn new(noise: [ChannelNoise; 6], dt_s: f64, record_s: f64, seed: u64) -> Self {
        let mut taus_s = Vec::new();
        let mut t = 2.0 * dt_s;
        while t < 8.0 * record_s {
            taus_s.push(t);
            t *= 2.0;
        }
        let sigma = (std::f64::consts::LN_2 / std::f64::consts::PI).sqrt();
        let phi: Vec<f64> = taus_s.iter().map(|t| (-dt_s / t).exp()).collect();
        let drive = phi.iter().map(|p| sigma * (1.0 - p * p).sqrt()).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Each component starts in its stationary distribution: the record is a stretch of a
        // process that has been running, as a sensor's is.
        let gm = taus_s
            .iter()
            .map(|_| std::array::from_fn(|_| sigma * gauss(&mut rng)))
            .collect();
        StaticImuNoise {
            dt_s,
            noise,
            taus_s,
            phi,
            drive,
            gm,
            rw: [0.0; 6],
            rng,
        }
    }

    /// The next sample's six rates.
    pub fn next_rates(&mut self) -> [f64; 6] {
        let mut out = [0.0; 6];
        let sq = self.dt_s.sqrt();
        for (ch, o) in out.iter_mut().enumerate() {
            let n = self.noise[ch];
            let mut flicker = 0.0;
            for j in 0..self.gm.len() {
                let x = &mut self.gm[j][ch];
                *x = self.phi[j] * *x + self.drive[j] * gauss(&mut self.rng);
                flicker += *x;
            }
            self.rw[ch] += n.rate_random_walk * sq * gauss(&mut self.rng);
            *o = n.random_walk / sq * gauss(&mut self.rng)
                + n.bias_instability * flicker
                + self.rw[ch];
        }
        out
    }

    /// The exact Allan variance of channel `ch` at τ (a multiple of Δt) of the generated process:
    /// white N²/τ, the random walk K²τ/3, and per Gauss–Markov component of variance s² and
    /// correlation time T the first-order Gauss–Markov Allan variance
    /// (s²T²/τ²)·(2τ/T − 3 + 4e^{−τ/T} − e^{−2τ/T}) (IEEE Std 952, Annex C, with q_c = 2s²/T).
    pub fn allan_variance(&self, ch: usize, tau_s: f64) -> f64 {
        let n = self.noise[ch];
        let s2 = n.bias_instability.powi(2) * std::f64::consts::LN_2 / std::f64::consts::PI;
        let gm: f64 = self
            .taus_s
            .iter()
            .map(|&t| {
                let r = tau_s / t;
                s2 / (r * r) * (2.0 * r - 3.0 + 4.0 * (-r).exp() - (-2.0 * r).exp())
            })
            .sum();
        n.random_walk.powi(2) / tau_s + gm + n.rate_random_walk.powi(2) * tau_s / 3.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::allan::{FLICKER_AVAR, GM_PEAK_ADEV};

    fn flicker_only(b: f64) -> StaticImuNoise {
        let c = ChannelNoise {
            random_walk: 0.0,
            bias_instability: b,
            rate_random_walk: 0.0,
        };
        StaticImuNoise::new([c; 6], 0.005, 7200.0, 1)
    }

    #[test]
    fn the_octave_sum_is_flat_at_0_664_b_across_the_record() {
        // The generated process's exact Allan deviation from 0.64 s to a quarter of the record:
        // within 1 % of the flicker level √(2 ln 2/π)·B (octave ripple and the band's edges;
        // measured 0.8 % at 0.64 s, 0.5 % at 1 310 s). Below, the band's lower edge (2·Δt) shows:
        // 0.94 at 0.08 s, 0.66 at 0.01 s, where white noise dominates any real sensor's curve.
        let g = flicker_only(1.0);
        let mut tau = 0.64;
        while tau <= 1800.0 {
            let r = (g.allan_variance(0, tau) / FLICKER_AVAR).sqrt();
            assert!((r - 1.0).abs() < 0.01, "τ {tau} s: {r}");
            tau *= 2.0;
        }
    }

    #[test]
    fn one_gauss_markov_component_peaks_at_0_6174_sigma_at_1_89_t() {
        // The formula of allan_variance for a single component (variance s², time T), checked
        // against the constant the [imu] table's conversion uses.
        let (s2, t) = (1.0f64, 10.0f64);
        let avar = |tau: f64| {
            let r = tau / t;
            s2 / (r * r) * (2.0 * r - 3.0 + 4.0 * (-r).exp() - (-2.0 * r).exp())
        };
        let (peak, at) = (1..5000)
            .map(|i| (avar(i as f64 * 0.01).sqrt(), i as f64 * 0.01))
            .fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
        assert!((peak - GM_PEAK_ADEV).abs() < 5e-4, "{peak}");
        assert!((at / t - 1.89).abs() < 0.01, "{at}");
        // Small τ: the slope +½ of a random walk, σ² → (2/3)·s²·τ/T.
        let tau = 1e-3;
        assert!((avar(tau) / (2.0 / 3.0 * s2 * tau / t) - 1.0).abs() < 1e-3);
    }
}
