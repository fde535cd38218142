//! SVG plots (plotters' SVG backend: text as SVG, no system fonts needed).

use super::heading::HeadingTable;
use plotters::prelude::*;

/// Any plotting failure, as text.
#[derive(Debug, thiserror::Error)]
#[error("plot: {0}")]
pub struct PlotError(pub String);

fn err<E: std::fmt::Display>(e: E) -> PlotError {
    PlotError(e.to_string())
}

/// Yaw error against time (from the first turn or acceleration) for every seed: the full ±180° range
/// on top, and a zoom on ±10° with the reported ±3σ of one typical run below. Returns the SVG text.
pub fn heading_svg(t: &HeadingTable) -> Result<String, PlotError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 700)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (top, bottom) = root.split_vertically(330);
        let t_end = t
            .runs
            .iter()
            .filter_map(|r| r.trace.last().map(|x| x.0 - r.t_event_s))
            .fold(10.0, f64::max);
        let t_start = -t
            .runs
            .iter()
            .map(|r| r.t_event_s)
            .fold(0.0, f64::max)
            .min(30.0);
        let palette = |i: usize| Palette99::pick(i).mix(0.8);
        for (area, yr, x_end, title) in [
            (&top, 180.0, 60f64.min(t_end), "the first minute, ±180°"),
            (
                &bottom,
                10.0,
                t_end,
                "the whole flight, ±10° (dashed: ±3σ reported by the first seed)",
            ),
        ] {
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!(
                        "{} · {} · {}-grade IMU · {} seeds — {}",
                        t.scenario, t.method, t.imu_grade, t.seeds, title
                    ),
                    ("sans-serif", 16),
                )
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(50)
                .build_cartesian_2d(t_start..x_end, -yr..yr)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("time from the first turn or acceleration [s]")
                .y_desc("deg")
                .draw()
                .map_err(err)?;
            for (i, r) in t.runs.iter().enumerate() {
                let pts = r
                    .trace
                    .iter()
                    .filter(|(tt, ..)| tt - r.t_event_s <= x_end)
                    .map(|(tt, e, _, _)| (tt - r.t_event_s, e.clamp(-yr, yr)));
                chart
                    .draw_series(LineSeries::new(pts, palette(i).stroke_width(1)))
                    .map_err(err)?;
            }
            if yr < 100.0 {
                if let Some(r) = t.runs.first() {
                    for sign in [-3.0, 3.0] {
                        let pts: Vec<(f64, f64)> = r
                            .trace
                            .iter()
                            .map(|(tt, _, s, _)| (tt - r.t_event_s, (sign * s).clamp(-yr, yr)))
                            .collect();
                        chart
                            .draw_series(DashedLineSeries::new(pts, 4, 4, BLACK.stroke_width(1)))
                            .map_err(err)?;
                    }
                }
            }
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// Quartiles and whiskers (Tukey: 1.5 IQR) of a sample; none when empty.
pub fn box_stats(v: &[f64]) -> Option<BoxStats> {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return None;
    }
    s.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let x = p * (s.len() - 1) as f64;
        let (i, f) = (x.floor() as usize, x - x.floor());
        if i + 1 < s.len() {
            s[i] + f * (s[i + 1] - s[i])
        } else {
            s[i]
        }
    };
    let (q1, med, q3) = (q(0.25), q(0.5), q(0.75));
    let iqr = q3 - q1;
    let lo = s
        .iter()
        .copied()
        .find(|x| *x >= q1 - 1.5 * iqr)
        .unwrap_or(q1);
    let hi = s
        .iter()
        .rev()
        .copied()
        .find(|x| *x <= q3 + 1.5 * iqr)
        .unwrap_or(q3);
    let outliers = s.iter().copied().filter(|x| *x < lo || *x > hi).collect();
    Some(BoxStats {
        q1,
        median: med,
        q3,
        lo,
        hi,
        outliers,
        n: s.len(),
    })
}

#[derive(Debug, Clone, PartialEq)]
pub struct BoxStats {
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    pub lo: f64,
    pub hi: f64,
    pub outliers: Vec<f64>,
    pub n: usize,
}

/// One box of a boxplot: its label, its sample, and a note drawn above it (e.g. "3 div.").
pub struct BoxSeries {
    pub label: String,
    pub values: Vec<f64>,
    pub note: String,
}

/// Boxplots of one score against the values of a parameter. With `log_y` the axis is logarithmic
/// (values are floored at `floor`).
pub fn boxplot_svg(
    title: &str,
    x_desc: &str,
    y_desc: &str,
    boxes: &[BoxSeries],
    log_y: bool,
    floor: f64,
) -> Result<String, PlotError> {
    let stats: Vec<Option<BoxStats>> = boxes
        .iter()
        .map(|b| {
            let v: Vec<f64> = b
                .values
                .iter()
                .map(|x| if log_y { x.max(floor) } else { *x })
                .collect();
            box_stats(&v)
        })
        .collect();
    let all: Vec<f64> = stats
        .iter()
        .flatten()
        .flat_map(|s| [s.lo, s.hi].into_iter().chain(s.outliers.iter().copied()))
        .collect();
    let (mut y0, mut y1) = all
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    if !y0.is_finite() {
        (y0, y1) = if log_y { (floor, 1.0) } else { (0.0, 1.0) };
    }
    if log_y {
        y0 = y0.max(floor) / 1.5;
        y1 = (y1 * 1.5).max(y0 * 10.0);
    } else {
        let pad = ((y1 - y0) * 0.08).max(1e-9);
        y0 -= pad;
        y1 += pad;
    }
    let n = boxes.len().max(1) as f64;
    let labels: Vec<String> = boxes.iter().map(|b| b.label.clone()).collect();
    let mut svg = String::new();
    {
        let longest = labels.iter().map(|l| l.chars().count()).max().unwrap_or(1) as u32;
        let width = (90 + boxes.len() as u32 * (6 * longest + 14).max(40)).clamp(460, 1400);
        let root = SVGBackend::with_string(&mut svg, (width, 300)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut cb = ChartBuilder::on(&root);
        cb.caption(title, ("sans-serif", 14))
            .margin(8)
            .x_label_area_size(38)
            .y_label_area_size(62);
        let xfmt = |x: &f64| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
                labels[i as usize].clone()
            } else {
                String::new()
            }
        };
        macro_rules! draw {
            ($chart:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_labels(boxes.len() + 1)
                    .x_label_formatter(&xfmt)
                    .y_label_formatter(&|y| format!("{y:.2e}"))
                    .x_desc(x_desc)
                    .y_desc(y_desc)
                    .disable_x_mesh()
                    .label_style(("sans-serif", 10))
                    .draw()
                    .map_err(err)?;
                for (i, s) in stats.iter().enumerate() {
                    let x = i as f64;
                    if let Some(s) = s {
                        let c = Palette99::pick(i);
                        chart
                            .draw_series(std::iter::once(Rectangle::new(
                                [(x - 0.3, s.q1), (x + 0.3, s.q3)],
                                c.mix(0.35).filled(),
                            )))
                            .map_err(err)?;
                        chart
                            .draw_series(std::iter::once(Rectangle::new(
                                [(x - 0.3, s.q1), (x + 0.3, s.q3)],
                                c.stroke_width(1),
                            )))
                            .map_err(err)?;
                        for seg in [
                            vec![(x - 0.3, s.median), (x + 0.3, s.median)],
                            vec![(x, s.q3), (x, s.hi)],
                            vec![(x, s.q1), (x, s.lo)],
                            vec![(x - 0.15, s.hi), (x + 0.15, s.hi)],
                            vec![(x - 0.15, s.lo), (x + 0.15, s.lo)],
                        ] {
                            chart
                                .draw_series(std::iter::once(PathElement::new(
                                    seg,
                                    BLACK.stroke_width(1),
                                )))
                                .map_err(err)?;
                        }
                        chart
                            .draw_series(
                                s.outliers
                                    .iter()
                                    .map(|&y| Circle::new((x, y), 2, c.stroke_width(1))),
                            )
                            .map_err(err)?;
                    }
                    let note = &boxes[i].note;
                    if !note.is_empty() {
                        chart
                            .draw_series(std::iter::once(Text::new(
                                note.clone(),
                                (x - 0.3, y1),
                                ("sans-serif", 10).into_font().color(&RED),
                            )))
                            .map_err(err)?;
                    }
                }
            }};
        }
        if log_y {
            draw!(
                cb.build_cartesian_2d(-0.5..n - 0.5, (y0..y1).log_scale())
                    .map_err(err)?
            );
        } else {
            draw!(cb.build_cartesian_2d(-0.5..n - 0.5, y0..y1).map_err(err)?);
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// A histogram of `values` in `bins` equal bins.
pub fn histogram_svg(
    title: &str,
    x_desc: &str,
    values: &[f64],
    bins: usize,
) -> Result<String, PlotError> {
    let v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    let (mut lo, mut hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        lo -= 0.5;
        hi += 0.5;
    }
    let bins = bins.max(1);
    let w = (hi - lo) / bins as f64;
    let mut counts = vec![0u32; bins];
    for x in &v {
        let i = (((x - lo) / w) as usize).min(bins - 1);
        counts[i] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (600, 300)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 14))
            .margin(8)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(lo..hi, 0u32..top + top / 10 + 1)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc("runs")
            .label_style(("sans-serif", 10))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(counts.iter().enumerate().map(|(i, &c)| {
                let x0 = lo + i as f64 * w;
                Rectangle::new([(x0, 0), (x0 + w, c)], BLUE.mix(0.5).filled())
            }))
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// A map (north up) of the truth and the estimate, NE metres from the start.
pub fn map_svg(title: &str, truth: &[[f64; 2]], est: &[[f64; 2]]) -> Result<String, PlotError> {
    let pts = truth
        .iter()
        .chain(est)
        .filter(|p| p[0].is_finite() && p[1].is_finite());
    let (mut n0, mut n1, mut e0, mut e1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for p in pts {
        n0 = n0.min(p[0]);
        n1 = n1.max(p[0]);
        e0 = e0.min(p[1]);
        e1 = e1.max(p[1]);
    }
    if !n0.is_finite() {
        (n0, n1, e0, e1) = (-1.0, 1.0, -1.0, 1.0);
    }
    // Equal scales on both axes.
    let span = (n1 - n0).max(e1 - e0).max(1.0) * 1.08;
    let (nc, ec) = ((n0 + n1) / 2.0, (e0 + e1) / 2.0);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (520, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 14))
            .margin(8)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(
                ec - span / 2.0..ec + span / 2.0,
                nc - span / 2.0..nc + span / 2.0,
            )
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("east [m]")
            .y_desc("north [m]")
            .label_style(("sans-serif", 10))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(
                truth.iter().map(|p| (p[1], p[0])),
                BLACK.stroke_width(3),
            ))
            .map_err(err)?
            .label("truth")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(3)));
        chart
            .draw_series(LineSeries::new(
                est.iter()
                    .filter(|p| p[0].is_finite())
                    .map(|p| (p[1], p[0])),
                RED.stroke_width(1),
            ))
            .map_err(err)?
            .label("estimate")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(1)));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// Errors against time with the filter's ±3σ envelope: north, east, down [m] and yaw [deg].
/// `series`: (t, [err N, E, D, yaw], [σ N, E, D, yaw]); NaN where absent.
pub fn errors_svg(title: &str, series: &[(f64, [f64; 4], [f64; 4])]) -> Result<String, PlotError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 760)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (head, body) = root.split_vertically(24);
        head.draw(&Text::new(title.to_string(), (10, 4), ("sans-serif", 15)))
            .map_err(err)?;
        let panels = body.split_evenly((4, 1));
        let names = ["north [m]", "east [m]", "down [m]", "yaw [deg]"];
        let t0 = series.first().map(|s| s.0).unwrap_or(0.0);
        let t1 = series.last().map(|s| s.0).unwrap_or(1.0).max(t0 + 1e-3);
        for (k, area) in panels.iter().enumerate() {
            // Scale to the error and to the σ once it has settled (the first σ may be huge).
            let mut lim: f64 = 1e-3;
            let skip = series.len() / 10;
            for (i, (_, e, s)) in series.iter().enumerate() {
                if e[k].is_finite() {
                    lim = lim.max(e[k].abs());
                }
                if i >= skip && s[k].is_finite() {
                    lim = lim.max(3.0 * s[k]);
                }
            }
            let lim = if k == 3 { lim.min(180.0) } else { lim } * 1.1;
            let mut chart = ChartBuilder::on(area)
                .margin(4)
                .x_label_area_size(if k == 3 { 30 } else { 14 })
                .y_label_area_size(60)
                .build_cartesian_2d(t0..t1, -lim..lim)
                .map_err(err)?;
            chart
                .configure_mesh()
                .y_desc(names[k])
                .x_desc(if k == 3 {
                    "time from the start [s]"
                } else {
                    ""
                })
                .label_style(("sans-serif", 10))
                .draw()
                .map_err(err)?;
            for sign in [-3.0, 3.0] {
                chart
                    .draw_series(LineSeries::new(
                        series
                            .iter()
                            .filter(|s| s.2[k].is_finite())
                            .map(|s| (s.0, (sign * s.2[k]).clamp(-lim, lim))),
                        BLUE.mix(0.6).stroke_width(1),
                    ))
                    .map_err(err)?;
            }
            chart
                .draw_series(LineSeries::new(
                    series
                        .iter()
                        .filter(|s| s.1[k].is_finite())
                        .map(|s| (s.0, s.1[k].clamp(-lim, lim))),
                    RED.stroke_width(1),
                ))
                .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// Yaw error against time for many runs (the convergence picture): full range and a ±10° zoom.
pub fn heading_runs_svg(title: &str, runs: &[Vec<(f64, f64)>]) -> Result<String, PlotError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 600)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (top, bottom) = root.split_vertically(300);
        let t1 = runs
            .iter()
            .filter_map(|r| r.last().map(|p| p.0))
            .fold(1.0, f64::max);
        for (area, yr, x1, sub) in [
            (&top, 180.0, t1.min(120.0), "first two minutes, ±180°"),
            (&bottom, 10.0, t1, "whole run, ±10°"),
        ] {
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{title} — {sub}"), ("sans-serif", 14))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(50)
                .build_cartesian_2d(0.0..x1, -yr..yr)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("time from the start [s]")
                .y_desc("yaw error [deg]")
                .label_style(("sans-serif", 10))
                .draw()
                .map_err(err)?;
            for (i, r) in runs.iter().enumerate() {
                chart
                    .draw_series(LineSeries::new(
                        r.iter()
                            .filter(|p| p.0 <= x1 && p.1.is_finite())
                            .map(|p| (p.0, p.1.clamp(-yr, yr))),
                        Palette99::pick(i).mix(0.8).stroke_width(1),
                    ))
                    .map_err(err)?;
            }
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// Allan deviations against τ on log–log axes: one panel for the gyros [°/h], one for the
/// accelerometers [mg], each axis a line with its ±1σ band; the fitted noise model
/// (src/eval/allan.rs, [`super::allan::fit`]) dashed over each.
pub fn allan_svg(
    points: &[super::allan::AllanPoint],
    fits: &[Option<super::allan::AllanFit>; 6],
) -> Result<String, PlotError> {
    let mut svg = String::new();
    if points.is_empty() {
        return Err(PlotError("no Allan deviation to plot".into()));
    }
    {
        let root = SVGBackend::with_string(&mut svg, (900, 700)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (top, bottom) = root.split_vertically(350);
        let t0 = points.first().map(|p| p.tau_s).unwrap_or(1.0);
        let t1 = points.last().map(|p| p.tau_s).unwrap_or(10.0).max(t0 * 2.0);
        let to_unit = [3600f64.to_degrees(), 1e3 / 9.80665];
        for (panel, area, unit, name) in [
            (0usize, &top, "°/h", "gyro"),
            (1usize, &bottom, "mg", "accelerometer"),
        ] {
            let k = to_unit[panel];
            let vals: Vec<f64> = points
                .iter()
                .flat_map(|p| p.adev[3 * panel..3 * panel + 3].iter().map(|v| v * k))
                .filter(|v| *v > 0.0 && v.is_finite())
                .collect();
            let lo = vals.iter().copied().fold(f64::INFINITY, f64::min) / 2.0;
            let hi = vals.iter().copied().fold(0.0, f64::max) * 2.0;
            if !(lo.is_finite() && hi > lo) {
                continue;
            }
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("Allan deviation, {name} [{unit}]"),
                    ("sans-serif", 14),
                )
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d((t0..t1).log_scale(), (lo..hi).log_scale())
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("τ [s]")
                .y_desc(format!("σ(τ) [{unit}]"))
                .label_style(("sans-serif", 10))
                .draw()
                .map_err(err)?;
            for (a, axis) in ["x", "y", "z"].iter().enumerate() {
                let ch = 3 * panel + a;
                let color = Palette99::pick(a).to_rgba();
                chart
                    .draw_series(LineSeries::new(
                        points.iter().map(|p| (p.tau_s, p.adev[ch] * k)),
                        color.stroke_width(2),
                    ))
                    .map_err(err)?
                    .label(format!("{name} {axis}"))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
                // The ±1σ band of the estimate, as two thin lines.
                for sign in [-1.0, 1.0] {
                    chart
                        .draw_series(LineSeries::new(
                            points.iter().map(|p| {
                                let s = super::allan::fractional_sigma(p.blocks);
                                (p.tau_s, (p.adev[ch] * k * (1.0 + sign * s)).max(lo))
                            }),
                            color.mix(0.3).stroke_width(1),
                        ))
                        .map_err(err)?;
                }
                // The fitted model N²/τ + (2 ln 2/π)B² + K²τ/3 over the data.
                if let Some(f) = &fits[ch] {
                    let n = 64;
                    let curve = (0..=n).map(|i| {
                        let t = t0 * (t1 / t0).powf(i as f64 / n as f64);
                        (t, (f.adev(t) * k).max(lo))
                    });
                    chart
                        .draw_series(DashedLineSeries::new(
                            curve,
                            4,
                            4,
                            color.mix(0.6).stroke_width(1),
                        ))
                        .map_err(err)?;
                }
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 10))
                .draw()
                .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// Lines y(x) with a legend, and optionally a vertical marker at `mark_x`.
pub fn xy_svg(
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[(&str, &[(f64, f64)])],
    mark_x: Option<f64>,
) -> Result<String, PlotError> {
    let pts = || {
        series
            .iter()
            .flat_map(|s| s.1.iter())
            .filter(|p| p.0.is_finite() && p.1.is_finite())
    };
    let (x0, x1, y0, y1) = pts().fold(
        (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ),
        |(a, b, c, d), p| (a.min(p.0), b.max(p.0), c.min(p.1), d.max(p.1)),
    );
    if !(x0.is_finite() && y0.is_finite()) {
        return Err(PlotError("nothing to plot".into()));
    }
    let (x1, y1) = (x1.max(x0 + 1e-9), y1.max(y0 + 1e-12));
    let pad = 0.05 * (y1 - y0);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (800, 320)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 14))
            .margin(8)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style(("sans-serif", 10))
            .draw()
            .map_err(err)?;
        for (i, (name, s)) in series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    s.iter()
                        .copied()
                        .filter(|p| p.0.is_finite() && p.1.is_finite()),
                    color.stroke_width(1),
                ))
                .map_err(err)?
                .label(*name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], color));
        }
        if let Some(m) = mark_x.filter(|m| m.is_finite()) {
            chart
                .draw_series(LineSeries::new(
                    [(m, y0 - pad), (m, y1 + pad)],
                    RED.stroke_width(1),
                ))
                .map_err(err)?;
        }
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .label_font(("sans-serif", 10))
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(svg)
}
