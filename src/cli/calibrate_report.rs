//! The HTML report of `navfuse calibrate`: one page, the plots inline (SVG), that justifies each value
//! written (latency cost curve, Allan deviation at rest, moving noise over time) and shows the
//! filter's innovation statistics with the base and the calibrated config.

use super::calibrate_cmd::RunStats;
use navfuse::eval::calibrate::Calibration;
use navfuse::eval::plot;
use std::fmt::Write as _;
use std::path::Path;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn stats_rows(name: &str, s: &RunStats) -> String {
    let pct = |a: u64, b: u64| 100.0 * b as f64 / (a + b).max(1) as f64;
    format!(
        "<tr><td>{name}</td><td>{}</td><td>{:.1} %</td><td>{:.1} %</td><td>{}</td><td>{}</td><td>{:.1} % of {}</td><td>{}</td></tr>",
        s.pos_accepted + s.vel_accepted,
        pct(s.pos_accepted, s.pos_rejected),
        pct(s.vel_accepted, s.vel_rejected),
        s.resets,
        s.divergences,
        100.0 * s.nis_inside_fraction(),
        s.nis_updates,
        s.course
            .as_ref()
            .map(|c| format!("{:.2}° / {:.2}°", c.median_abs_deg, c.p95_abs_deg))
            .unwrap_or_else(|| "–".into())
    )
}

pub fn write(
    dir: &Path,
    cal: &Calibration,
    before: &RunStats,
    after: &RunStats,
    doc: &str,
    header: &str,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut h = String::new();
    h.push_str(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>navfuse calibrate</title>",
    );
    h.push_str("<style>body{font-family:sans-serif;max-width:960px;margin:auto}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 6px}pre{background:#f4f4f4;padding:8px;overflow:auto}</style></head><body>");
    let _ = write!(h, "<h1>navfuse calibrate</h1><pre>{}</pre>", esc(header));

    h.push_str("<h2>The filter before and after</h2><p>Replayed without outages. NIS: the normalized innovation squared of each GNSS position and velocity update against the two-sided 95 % interval of χ² with its dimension (95 % of updates inside when the model fits).</p>");
    h.push_str("<table><tr><th>config</th><th>GNSS updates accepted</th><th>position rejected</th><th>velocity rejected</th><th>resets</th><th>divergences</th><th>NIS inside 95 %</th><th>yaw − course median / p95</th></tr>");
    h.push_str(&stats_rows("base", before));
    h.push_str(&stats_rows("calibrated", after));
    h.push_str("</table>");
    for (name, s) in [("base", before), ("calibrated", after)] {
        let clipped: Vec<f64> = s.nis_per_dof.iter().map(|v| v.min(10.0)).collect();
        if let Ok(svg) = plot::histogram_svg(
            &format!("NIS per degree of freedom, {name} config (clipped at 10)"),
            "NIS / dim",
            &clipped,
            50,
        ) {
            h.push_str(&svg);
        }
    }

    h.push_str("<h2>Timing</h2>");
    match &cal.imu_latency {
        Some(l) => {
            let _ = write!(
                h,
                "<p>IMU latency {:+.4} ± {:.4} s over {} epochs: the lag at which the gyro's vertical rate best matches the GNSS course rate (minimum of the residual; parabola through its neighbours).</p>",
                l.value_s, l.sigma_s, l.epochs
            );
        }
        None => h.push_str("<p>IMU latency not determined (not enough turning above 3 m/s).</p>"),
    }
    if !cal.latency_cost.is_empty() {
        if let Ok(svg) = plot::xy_svg(
            "latency: residual of course rate − gyro rate per lag",
            "lag [s] (IMU stamps late by)",
            "Σ residual² [rad²/s²]",
            &[("residual", &cal.latency_cost)],
            cal.imu_latency.map(|l| l.value_s),
        ) {
            h.push_str(&svg);
        }
    }
    match &cal.velocity_offset {
        Some(v) => {
            let _ = write!(
                h,
                "<p>GNSS velocity time of validity {:+.4} ± {:.4} s over {} epochs: least squares of (velocity − central difference of positions) on acceleration.</p>",
                v.value_s, v.sigma_s, v.epochs
            );
        }
        None => h.push_str("<p>Velocity time of validity not determined.</p>"),
    }

    h.push_str("<h2>At rest</h2>");
    if cal.statics.is_empty() {
        h.push_str("<p>No stationary stretch of 5 s or more: no turn-on biases, no Allan deviation; the base's bias terms are kept.</p>");
    } else {
        h.push_str("<table><tr><th>from [s]</th><th>to [s]</th><th>gyro mean x / y / z [°/h]</th><th>|f| − γ [mg]</th></tr>");
        let k = 180.0 / std::f64::consts::PI * 3600.0;
        for s in &cal.statics {
            let _ = write!(
                h,
                "<tr><td>{:.1}</td><td>{:.1}</td><td>{:+.1} / {:+.1} / {:+.1}</td><td>{:+.2}</td></tr>",
                s.t0_s,
                s.t1_s,
                s.gyro_mean_b[0] * k,
                s.gyro_mean_b[1] * k,
                s.gyro_mean_b[2] * k,
                s.force_excess_mps2 / (1e-3 * navfuse::nav::imu_spec::G0)
            );
        }
        h.push_str("</table>");
    }
    if let Some((_, pts, _)) = &cal.allan {
        let fits: [Option<_>; 6] = std::array::from_fn(|ch| navfuse::eval::allan::fit(pts, ch));
        if let Ok(svg) = plot::allan_svg(pts, &fits) {
            h.push_str("<p>Overlapping Allan deviation of the longest stretch, with the noise model fitted to it (dashed).</p>");
            h.push_str(&svg);
        }
    }

    h.push_str("<h2>In motion</h2>");
    if let Some(m) = &cal.moving {
        let t0 = m.series.first().map(|s| s.0).unwrap_or(0.0);
        let g: Vec<Vec<(f64, f64)>> = (0..3)
            .map(|ax| {
                m.series
                    .iter()
                    .map(|s| (s.0 - t0, s.1[ax].sqrt().to_degrees() * 60.0))
                    .collect()
            })
            .collect();
        let a: Vec<Vec<(f64, f64)>> = (0..3)
            .map(|ax| {
                m.series
                    .iter()
                    .map(|s| (s.0 - t0, s.2[ax].sqrt() * 60.0))
                    .collect()
            })
            .collect();
        let _ = write!(
            h,
            "<p>White-noise density per 1 s moving block (second differences; {} blocks). The median of each axis is written.</p>",
            m.blocks
        );
        for (title, y, s) in [
            ("gyro white noise while moving", "°/√h", &g),
            ("accelerometer white noise while moving", "m/s/√h", &a),
        ] {
            if let Ok(svg) = plot::xy_svg(
                title,
                "time from the first moving block [s]",
                y,
                &[("x", &s[0]), ("y", &s[1]), ("z", &s[2])],
                None,
            ) {
                h.push_str(&svg);
            }
        }
    } else {
        h.push_str("<p>No moving block (faster than 3 m/s): the base's white noise is kept.</p>");
    }
    let _ = write!(
        h,
        "<h2>The config written</h2><pre>{}</pre></body></html>",
        esc(doc)
    );
    std::fs::write(dir.join("index.html"), h)?;
    Ok(())
}
