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
