//! `navfuse imu allan`: the overlapping Allan deviation of an IMU log over a static stretch, its
//! noise terms, and the `[imu]` table the filter reads (src/eval/allan.rs has the estimator).

use super::files::{create, open};
use navfuse::eval::allan::{
    AllanPoint, AllanStream, GM_PEAK_ADEV, NoiseTerms, fit, fractional_sigma, identify,
    identify_pooled,
};
use navfuse::sensors::logs::{ImuLogReader, IncrementBuilder};
use std::io::Write;
use std::path::{Path, PathBuf};

pub struct AllanArgs {
    pub imu: PathBuf,
    pub from: Option<f64>,
    pub to: Option<f64>,
    pub out: Option<PathBuf>,
}

/// The increments of the log inside [from, to], one at a time (the file is streamed, not held).
fn for_each_increment(
    a: &AllanArgs,
    mut on: impl FnMut(&navfuse::nav::mech::ImuIncrement),
) -> anyhow::Result<()> {
    use anyhow::Context;
    let mut b = IncrementBuilder::default();
    let mut bad = 0u64;
    for r in ImuLogReader::new(open(&a.imu)?).with_context(|| a.imu.display().to_string())? {
        match r {
            Ok(rec) => {
                if let Some(i) = b.push(rec) {
                    let inside = a.from.is_none_or(|f| i.t_s - i.dt_s >= f)
                        && a.to.is_none_or(|t| i.t_s <= t);
                    if inside {
                        on(&i);
                    }
                }
            }
            Err(e) => {
                bad += 1;
                if bad <= 5 {
                    eprintln!("{}: {e} (row skipped)", a.imu.display());
                }
            }
        }
    }
    Ok(())
}

/// The noise terms in the units of the `[imu]` table: the random walks per axis (`t`), the bias
/// terms one per sensor type (`pooled`: gyros, accelerometers), as the table has them.
fn toml_of(
    t: &[NoiseTerms; 6],
    pooled: &[NoiseTerms; 2],
    samples: u64,
    dt_s: f64,
    src: &Path,
) -> String {
    let deg = 180.0 / std::f64::consts::PI;
    let axes = |f: &dyn Fn(&NoiseTerms) -> Option<f64>, base: usize, k: f64| -> Option<[f64; 3]> {
        let v = [f(&t[base]), f(&t[base + 1]), f(&t[base + 2])];
        v.iter()
            .all(|x| x.is_some())
            .then(|| v.map(|x| x.unwrap_or(0.0) * k))
    };
    let mut s = format!(
        "# Identified by `navfuse imu allan` from {} ({samples} samples at {:.4} s, {:.0} s), overlapping\n\
         # Allan deviation, the model σ²(τ) = N²/τ + (2 ln 2/π)·B² + K²·τ/3 fitted to it by weighted\n\
         # least squares (random walk N per axis; B and K on the three axes' mean Allan variance). The\n\
         # bias instability as a Gauss–Markov process whose Allan deviation peaks at the flat minimum\n\
         # 0.664·B: σ = 0.664·B / 0.6174, τ = τ_min / 1.89. Terms whose region is not in the data are\n\
         # left out (the filter's defaults apply). Static data: vibration in flight is measured by the\n\
         # filter itself (src/nav/adapt.rs).\n[imu]\n",
        src.display(),
        dt_s,
        samples as f64 * dt_s
    );
    let line = |s: &mut String, key: &str, v: Option<[f64; 3]>| {
        if let Some(v) = v {
            s.push_str(&format!(
                "{key} = [{:.6e}, {:.6e}, {:.6e}]\n",
                v[0], v[1], v[2]
            ));
        }
    };
    line(
        &mut s,
        "gyro_arw_deg_per_sqrt_h",
        axes(&|x| x.random_walk, 0, deg * 60.0),
    );
    line(
        &mut s,
        "accel_vrw_mps_per_sqrt_h",
        axes(&|x| x.random_walk, 3, 60.0),
    );
    let gm = |p: &NoiseTerms, k: f64| {
        (
            p.bias_instability.map(|b| b * 0.664 / GM_PEAK_ADEV * k),
            p.tau_min_s.map(|x| x / 1.89),
        )
    };
    let (g_b, g_tau) = gm(&pooled[0], deg * 3600.0);
    let (a_b, a_tau) = gm(&pooled[1], 1e3 / 9.80665);
    for (k, v) in [
        ("gyro_bias_instability_deg_per_h", g_b),
        ("gyro_bias_corr_time_s", g_tau.filter(|_| g_b.is_some())),
        ("accel_bias_instability_mg", a_b),
        ("accel_bias_corr_time_s", a_tau.filter(|_| a_b.is_some())),
        (
            "gyro_bias_rw_deg_per_h_per_sqrt_h",
            pooled[0].rate_random_walk.map(|k| k * deg * 3600.0 * 60.0),
        ),
        (
            "accel_bias_rw_mps2_per_sqrt_h",
            pooled[1].rate_random_walk.map(|k| k * 60.0),
        ),
    ] {
        if let Some(v) = v {
            s.push_str(&format!("{k} = {v:.6e}\n"));
        }
    }
    s
}

pub fn allan(a: AllanArgs) -> anyhow::Result<()> {
    // Pass 1: the sample interval (median of the first thousand) and the count, for the lags.
    let (mut n, mut dts) = (0u64, Vec::new());
    for_each_increment(&a, |i| {
        n += 1;
        if dts.len() < 1000 {
            dts.push(i.dt_s);
        }
    })?;
    if n < 16 {
        anyhow::bail!(
            "{}: {n} IMU samples in the chosen stretch; the Allan deviation needs a long static record",
            a.imu.display()
        );
    }
    dts.sort_by(f64::total_cmp);
    let dt = dts[dts.len() / 2];
    // Pass 2: the deviations. A sample whose interval is not the regular one is weighted by the
    // estimator as if it were (the rate is its mean): gaps should be cut out with --from/--to.
    let mut s = AllanStream::new(dt, n);
    let mut irregular = 0u64;
    for_each_increment(&a, |i| {
        if (i.dt_s - dt).abs() > 0.25 * dt {
            irregular += 1;
        }
        let w = i.omega_b();
        let f = i.f_b();
        s.push(&[w.x, w.y, w.z, f.x, f.y, f.z]);
    })?;
    let pts = s.result();
    let terms: [NoiseTerms; 6] = std::array::from_fn(|ch| identify(&pts, ch));
    let pooled = [
        identify_pooled(&pts, &[0, 1, 2]),
        identify_pooled(&pts, &[3, 4, 5]),
    ];
    print_table(&pts, &terms, &pooled, n, dt, irregular);
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)?;
        let mut w = create(&dir.join("allan.csv"))?;
        writeln!(
            w,
            "tau_s,gyro_x_deg_h,gyro_y_deg_h,gyro_z_deg_h,acc_x_mg,acc_y_mg,acc_z_mg,terms,blocks,fractional_sigma"
        )?;
        let (g, acc) = (3600.0 * 180.0 / std::f64::consts::PI, 1e3 / 9.80665);
        for p in &pts {
            writeln!(
                w,
                "{},{},{},{},{},{},{},{},{},{}",
                p.tau_s,
                p.adev[0] * g,
                p.adev[1] * g,
                p.adev[2] * g,
                p.adev[3] * acc,
                p.adev[4] * acc,
                p.adev[5] * acc,
                p.terms,
                p.blocks,
                fractional_sigma(p.blocks)
            )?;
        }
        let fits: [Option<_>; 6] = std::array::from_fn(|ch| fit(&pts, ch));
        std::fs::write(
            dir.join("allan.svg"),
            navfuse::eval::plot::allan_svg(&pts, &fits)?,
        )?;
        std::fs::write(
            dir.join("imu.toml"),
            toml_of(&terms, &pooled, n, dt, &a.imu),
        )?;
        println!("wrote {}/allan.csv, allan.svg, imu.toml", dir.display());
    }
    Ok(())
}

fn print_table(
    pts: &[AllanPoint],
    terms: &[NoiseTerms; 6],
    pooled: &[NoiseTerms; 2],
    n: u64,
    dt: f64,
    irregular: u64,
) {
    let (g, acc) = (3600.0 * 180.0 / std::f64::consts::PI, 1e3 / 9.80665);
    println!(
        "{n} samples at {dt:.4} s ({:.0} s){}; overlapping Allan deviation:",
        n as f64 * dt,
        if irregular > 0 {
            format!(", {irregular} with an irregular interval")
        } else {
            String::new()
        }
    );
    println!(
        "{:>10}  {:>28}  {:>28}  {:>5}",
        "τ [s]", "gyro x / y / z [°/h]", "accel x / y / z [mg]", "±σ"
    );
    for p in pts {
        println!(
            "{:>10.3}  {:>8.3} {:>9.3} {:>9.3}  {:>8.4} {:>9.4} {:>9.4}  {:>4.0} %",
            p.tau_s,
            p.adev[0] * g,
            p.adev[1] * g,
            p.adev[2] * g,
            p.adev[3] * acc,
            p.adev[4] * acc,
            p.adev[5] * acc,
            100.0 * fractional_sigma(p.blocks)
        );
    }
    let deg = 180.0 / std::f64::consts::PI;
    for (ch, name) in [
        "gyro x",
        "gyro y",
        "gyro z",
        "accel x",
        "accel y",
        "accel z",
        "gyros, 3 axes pooled",
        "accels, 3 axes pooled",
    ]
    .iter()
    .enumerate()
    {
        let t = if ch < 6 { &terms[ch] } else { &pooled[ch - 6] };
        let (rw, bi, rrw) = if ch < 3 || ch == 6 {
            (
                t.random_walk
                    .map(|v| format!("ARW {:.4} °/√h", v * deg * 60.0)),
                t.bias_instability
                    .map(|v| format!("bias instability {:.3} °/h", v * deg * 3600.0)),
                t.rate_random_walk
                    .map(|v| format!("RRW {:.3} °/h/√h", v * deg * 3600.0 * 60.0)),
            )
        } else {
            (
                t.random_walk.map(|v| format!("VRW {:.4} m/s/√h", v * 60.0)),
                t.bias_instability
                    .map(|v| format!("bias instability {:.4} mg", v * acc)),
                t.rate_random_walk
                    .map(|v| format!("RRW {:.3e} m/s²/√h", v * 60.0)),
            )
        };
        let parts: Vec<String> = [rw, bi, rrw].into_iter().flatten().collect();
        println!(
            "  {name}: {}{}",
            parts.join(", "),
            t.tau_min_s
                .map(|x| format!(" (minimum at τ = {x:.1} s)"))
                .unwrap_or_default()
        );
    }
}
