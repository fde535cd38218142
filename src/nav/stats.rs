//! Small statistics helpers the filter needs (χ² gate thresholds, normal quantiles).

/// Quantile of the standard normal distribution (Acklam's rational approximation, |rel. error| < 1.2e−9).
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    if p.is_nan() || p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    let pl = 0.02425;
    if p < pl {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - pl {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        let q = (-2.0 * (1.0 - p).ln()).sqrt();
        -(((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    }
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; relative error < 1e−13).
fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    let x = x - 1.0;
    let mut a = G[0];
    let t = x + 7.5;
    for (i, g) in G.iter().enumerate().skip(1) {
        a += g / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularized lower incomplete gamma P(a, x) (series below a + 1, continued fraction above).
pub fn gamma_p(a: f64, x: f64) -> f64 {
    gamma_pq(a, x).0
}

/// Regularized upper incomplete gamma Q(a, x) = 1 − P(a, x), computed directly where it is the
/// small one (x above a + 1), so that far tails keep their relative precision.
pub fn gamma_q(a: f64, x: f64) -> f64 {
    gamma_pq(a, x).1
}

/// (P(a, x), Q(a, x)): each branch computes the smaller one directly and the other as 1 − it.
fn gamma_pq(a: f64, x: f64) -> (f64, f64) {
    if x <= 0.0 {
        return (0.0, 1.0);
    }
    let lnpre = -x + a * x.ln() - ln_gamma(a);
    if x < a + 1.0 {
        let (mut sum, mut term, mut n) = (1.0 / a, 1.0 / a, a);
        for _ in 0..500 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term.abs() < sum.abs() * 1e-15 {
                break;
            }
        }
        let p = (sum.ln() + lnpre).exp();
        (p, 1.0 - p)
    } else {
        // Lentz's continued fraction for Q(a, x).
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..500 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-15 {
                break;
            }
        }
        let q = lnpre.exp() * h;
        (1.0 - q, q)
    }
}

/// CDF of the χ² distribution.
pub fn chi2_cdf(dof: usize, x: f64) -> f64 {
    gamma_p(0.5 * dof.max(1) as f64, 0.5 * x)
}

/// Quantile of the χ² distribution with `dof` degrees of freedom: Wilson–Hilferty start, then
/// bisection on the exact CDF.
pub fn chi2_quantile(dof: usize, p: f64) -> f64 {
    if p.is_nan() || p <= 0.0 {
        return 0.0;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    let k = dof.max(1) as f64;
    let z = normal_quantile(p);
    let a = 2.0 / (9.0 * k);
    let guess = (k * (1.0 - a + z * a.sqrt()).powi(3)).max(1e-6);
    let (mut lo, mut hi) = (0.0, guess.max(1.0) * 2.0);
    while chi2_cdf(dof, hi) < p {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if chi2_cdf(dof, mid) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-10 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_tables() {
        assert!((normal_quantile(0.975) - 1.959_964).abs() < 1e-5);
        assert!((normal_quantile(0.5)).abs() < 1e-12);
        assert!((normal_quantile(1e-6) + 4.753_424).abs() < 1e-4);
        // χ² tables: (dof, p) → value.
        for &(k, p, v) in &[
            (1usize, 0.99, 6.635),
            (2, 0.99, 9.210),
            (3, 0.99, 11.345),
            (3, 0.9999, 21.108),
            (6, 0.999, 22.458),
        ] {
            let q = chi2_quantile(k, p);
            assert!((q - v).abs() / v < 2e-4, "dof {k} p {p}: {q} vs {v}");
        }
    }

    #[test]
    fn upper_gamma_keeps_far_normal_tails() {
        // P(|Z| > k) = Q(½, k²/2) = erfc(k/√2): tables of the normal distribution.
        for &(k, tail) in &[
            (1.0, 0.317_310_507_862_914_15),
            (2.5, 0.012_419_330_651_552_278),
            (5.0, 5.733_031_437_583_892e-7),
            (10.0, 1.523_970_604_832_118_6e-23),
        ] {
            let q = gamma_q(0.5, 0.5 * k * k);
            assert!((q - tail).abs() < 1e-9 * tail, "k {k}: {q:e} vs {tail:e}");
            assert!((gamma_p(0.5, 0.5 * k * k) + q - 1.0).abs() < 1e-15);
        }
    }
}
