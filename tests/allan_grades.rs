//! Allan-deviation identification (src/eval/allan.rs) on simulated static IMUs of three grades
//! whose noise terms are known (src/sim/static_imu.rs: white noise, flicker bias instability, rate
//! random walk): 2 h at 200 Hz, three seeds per grade, every term read back against its truth.
//!
//! `cargo test --release --test allan_grades -- --nocapture` prints the table.

use navfuse::eval::allan::{AllanStream, NoiseTerms, fractional_sigma, identify, identify_pooled};
use navfuse::sim::static_imu::{ChannelNoise, StaticImuNoise};

const D2R: f64 = std::f64::consts::PI / 180.0;

/// Gyro: ARW [°/√h], bias instability [°/h], rate random walk [°/h/√h].
fn gyro(arw: f64, bi: f64, rrw: f64) -> ChannelNoise {
    ChannelNoise {
        random_walk: arw * D2R / 60.0,
        bias_instability: bi * D2R / 3600.0,
        rate_random_walk: rrw * D2R / 3600.0 / 60.0,
    }
}

/// Accelerometer: VRW [m/s/√h], bias instability [mg], rate random walk [m/s²/√h].
fn accel(vrw: f64, bi_mg: f64, rrw: f64) -> ChannelNoise {
    ChannelNoise {
        random_walk: vrw / 60.0,
        bias_instability: bi_mg * 9.80665e-3,
        rate_random_walk: rrw / 60.0,
    }
}

struct Grade {
    name: &'static str,
    gyro: ChannelNoise,
    accel: ChannelNoise,
    /// Largest relative error allowed per term [N, B, K] on the pooled (three-axis) fit, each
    /// term required; `None` for K: its +½ region lies beyond a 2-hour record, and the
    /// identification must say so rather than invent one. Per axis [N, B]: N required, B checked
    /// where found.
    /// Over seeds 1–8 (`NAVFUSE_ALLAN_SEEDS=8`) …
    pooled: [Option<f64>; 3],
    axis: [f64; 2],
    /// … and, tighter, over the default seeds 1–3 (deterministic: measured + a small margin).
    pooled_3: [Option<f64>; 3],
    axis_3: [f64; 2],
}

/// Datasheet-like values. Consumer: a phone-class MEMS (ICM-20602-like); the rate random walk where
/// its +½ region starts near 130 s. Mid-grade: an ADIS16490-like MEMS, the +½ region from ~300 s
/// (from ~600 s, K = 5.1 °/h/√h, the pooled fit misses it in 2 of 8 two-hour records).
/// Tactical: an HG4930-like unit, whose gyro's flat minimum only begins at ~200 s and whose rate
/// random walk no 2-hour record shows.
fn grades() -> [Grade; 3] {
    [
        Grade {
            name: "consumer",
            gyro: gyro(0.25, 10.0, 60.0),
            accel: accel(0.1, 0.1, 5.9e-3),
            pooled: [Some(0.003), Some(0.04), Some(0.18)],
            axis: [0.003, 0.07],
            // Measured over seeds 1–3: N 0.1 %, B 1.9 % (per axis 4.4 %), K 10.0 %.
            pooled_3: [Some(0.002), Some(0.025), Some(0.12)],
            axis_3: [0.002, 0.05],
        },
        Grade {
            name: "mid-grade",
            gyro: gyro(0.09, 1.8, 7.2),
            accel: accel(0.02, 0.01, 3.9e-4),
            pooled: [Some(0.003), Some(0.07), Some(0.28)],
            axis: [0.003, 0.14],
            // Measured over seeds 1–3: N 0.1 %, B 4.8 % (per axis 12.6 %), K 16.8 %.
            pooled_3: [Some(0.002), Some(0.055), Some(0.19)],
            axis_3: [0.002, 0.135],
        },
        Grade {
            name: "tactical",
            gyro: gyro(0.04, 0.25, 0.05),
            accel: accel(0.03, 0.025, 1e-5),
            pooled: [Some(0.003), Some(0.12), None],
            axis: [0.003, 0.24],
            // Measured over seeds 1–3: N 0.1 %, B 10.8 % (per axis 21.9 %).
            pooled_3: [Some(0.002), Some(0.115), None],
            axis_3: [0.002, 0.23],
        },
    ]
}

const DT_S: f64 = 0.005;
const SAMPLES: u64 = 2 * 3600 * 200;
/// Seeds per grade: 3, or `NAVFUSE_ALLAN_SEEDS` for a longer study (then the limits set over seeds
/// 1–8 apply: largest pooled errors N 0.1 %, B 3.0 / 5.7 / 10.8 %, K 16 / 25 % for consumer /
/// mid-grade / tactical).
fn seeds() -> u64 {
    std::env::var("NAVFUSE_ALLAN_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3)
}

fn rel(got: Option<f64>, truth: f64) -> Option<f64> {
    got.map(|g| g / truth - 1.0)
}

fn pct(e: Option<f64>) -> String {
    e.map(|e| format!("{:+6.1} %", 100.0 * e))
        .unwrap_or_else(|| "   none".into())
}

#[test]
fn three_grades_of_static_imu_give_back_their_noise_terms() {
    println!(
        "{:<10} {:>4} {:<22} {:>9} {:>9} {:>9}",
        "grade", "seed", "channel", "N", "B", "K"
    );
    let mut failures = Vec::new();
    // Largest |error| and misses per (grade, per axis or pooled, term), for the summary.
    let mut worst: std::collections::BTreeMap<(usize, &str, usize), (f64, u32, u32)> =
        Default::default();
    let default_seeds = seeds() <= 3;
    for (gi, g) in grades().iter().enumerate() {
        let (pooled_lim, axis_lim) = if default_seeds {
            (g.pooled_3, g.axis_3)
        } else {
            (g.pooled, g.axis)
        };
        let truth = [g.gyro, g.gyro, g.gyro, g.accel, g.accel, g.accel];
        for seed in 1..=seeds() {
            let mut imu = StaticImuNoise::new(truth, DT_S, SAMPLES as f64 * DT_S, seed);
            let mut s = AllanStream::new(DT_S, SAMPLES);
            for _ in 0..SAMPLES {
                s.push(&imu.next_rates());
            }
            let pts = s.result();
            // The generator first: its realization follows its exact Allan curve within the
            // estimate's confidence (4σ), so the errors below are the identification's. Where a
            // τ has fewer than 10 blocks the estimate's distribution is too skewed for that bound
            // (flicker's long τs: one seed's 1 310 s point at 2.35× its curve, 5.5 blocks).
            for p in pts.iter().filter(|p| p.blocks >= 10.0) {
                for ch in 0..6 {
                    let want = imu.allan_variance(ch, p.tau_s).sqrt();
                    let tol = 4.0 * fractional_sigma(p.blocks);
                    assert!(
                        (p.adev[ch] / want - 1.0).abs() < tol.max(0.01),
                        "{} seed {seed} ch {ch} τ {} s: {} vs {want}",
                        g.name,
                        p.tau_s,
                        p.adev[ch]
                    );
                }
            }
            let mut check = |label: &str,
                             kind: &'static str,
                             t: &NoiseTerms,
                             c: &ChannelNoise,
                             lim: [Option<(f64, bool)>; 3]| {
                let e = [
                    rel(t.random_walk, c.random_walk),
                    rel(t.bias_instability, c.bias_instability),
                    rel(t.rate_random_walk, c.rate_random_walk),
                ];
                println!(
                    "{:<10} {:>4} {:<22} {:>9} {:>9} {:>9}",
                    g.name,
                    seed,
                    label,
                    pct(e[0]),
                    pct(e[1]),
                    pct(e[2])
                );
                for (k, (e, l)) in e.iter().zip(lim).enumerate() {
                    let w = worst.entry((gi, kind, k)).or_insert((0.0, 0, 0));
                    w.2 += 1;
                    match (e, l) {
                        (Some(e), Some((l, _))) => {
                            w.0 = w.0.max(e.abs());
                            if e.abs() >= l {
                                failures.push(format!(
                                    "{} seed {seed} {label} term {k}: {e:+.3} (limit {l})",
                                    g.name
                                ));
                            }
                        }
                        (Some(e), None) => {
                            failures.push(format!(
                                "{} seed {seed} {label}: term {k} invented ({e:+.3})",
                                g.name
                            ));
                        }
                        (None, Some((_, true))) => {
                            w.1 += 1;
                            failures.push(format!(
                                "{} seed {seed} {label}: term {k} not found",
                                g.name
                            ));
                        }
                        (None, _) => w.1 += 1,
                    }
                }
            };
            let k_lim = |l: Option<f64>| l.map(|_| (f64::INFINITY, false));
            for ch in 0..6 {
                let t = identify(&pts, ch);
                let label = [
                    "gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z",
                ][ch];
                // Per axis: the random walk must be found, B is checked where its flat region is
                // significant, K only reported (one axis's +½ region has few blocks) — but where
                // the record cannot show K, finding one is a failure.
                check(
                    label,
                    "axis",
                    &t,
                    &truth[ch],
                    [
                        Some((axis_lim[0], true)),
                        Some((axis_lim[1], false)),
                        k_lim(pooled_lim[2]),
                    ],
                );
            }
            for (k, chs) in [[0, 1, 2], [3, 4, 5]].iter().enumerate() {
                let t = identify_pooled(&pts, chs);
                let label = ["gyros pooled", "accels pooled"][k];
                check(
                    label,
                    "pooled",
                    &t,
                    &truth[3 * k],
                    pooled_lim.map(|l| l.map(|l| (l, true))),
                );
            }
        }
    }
    println!("largest |error| (not found / of):");
    for ((gi, kind, k), (e, miss, of)) in &worst {
        println!(
            "  {:<10} {:<7} {}: {:5.1} % ({miss} / {of})",
            grades()[*gi].name,
            kind,
            ["N", "B", "K"][*k],
            100.0 * e
        );
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
