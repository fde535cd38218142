//! Study and run reports (pure: rows and traces in, text and SVG out). One document model renders to
//! Markdown (figures as files under `figures/`) and to a self-contained HTML page (figures inline).

use super::plot::{
    BoxSeries, PlotError, box_stats, boxplot_svg, errors_svg, heading_runs_svg, histogram_svg,
    map_svg,
};
use super::score::{RunScore, TracePoint};
use super::study::{Columns, RunRow, Study};
use std::collections::BTreeMap;

mod study;
pub use study::{ScenarioTraces, ShardTiming, study_report};

/// A block of a document.
#[derive(Debug, Clone)]
enum Block {
    H(u8, String),
    P(String),
    Table(Vec<String>, Vec<Vec<String>>),
    /// Figure file name (in `figures`), caption.
    Fig(String, String),
}

/// A rendered report: Markdown, HTML, and the figures (file name, SVG text) the Markdown refers to.
#[derive(Debug, Clone, Default)]
pub struct Report {
    pub md: String,
    pub html: String,
    pub figures: Vec<(String, String)>,
}

#[derive(Default)]
struct Doc {
    blocks: Vec<Block>,
    figures: Vec<(String, String)>,
}

impl Doc {
    fn h(&mut self, l: u8, t: impl Into<String>) {
        self.blocks.push(Block::H(l, t.into()));
    }
    fn p(&mut self, t: impl Into<String>) {
        self.blocks.push(Block::P(t.into()));
    }
    fn table(&mut self, head: &[&str], rows: Vec<Vec<String>>) {
        self.blocks.push(Block::Table(
            head.iter().map(|s| s.to_string()).collect(),
            rows,
        ));
    }
    fn fig(&mut self, name: String, svg: Result<String, PlotError>, caption: impl Into<String>) {
        match svg {
            Ok(s) => {
                self.figures.push((name.clone(), s));
                self.blocks.push(Block::Fig(name, caption.into()));
            }
            Err(e) => self.p(format!("(figure {name} could not be drawn: {e})")),
        }
    }

    fn render(self, title: &str) -> Report {
        let mut md = String::new();
        let mut html = format!(
            "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{}</title>\n<style>{}</style></head><body>\n",
            esc(title),
            CSS
        );
        let svgs: BTreeMap<&str, &str> = self
            .figures
            .iter()
            .map(|(n, s)| (n.as_str(), s.as_str()))
            .collect();
        for b in &self.blocks {
            match b {
                Block::H(l, t) => {
                    md.push_str(&format!("{} {t}\n\n", "#".repeat(*l as usize)));
                    html.push_str(&format!("<h{l}>{}</h{l}>\n", esc(t)));
                }
                Block::P(t) => {
                    md.push_str(&format!("{t}\n\n"));
                    html.push_str(&format!("<p>{}</p>\n", inline_html(t)));
                }
                Block::Table(head, rows) => {
                    md.push_str(&format!("| {} |\n", head.join(" | ")));
                    md.push_str(&format!("|{}\n", "---|".repeat(head.len())));
                    html.push_str("<table><thead><tr>");
                    for h in head {
                        html.push_str(&format!("<th>{}</th>", esc(h)));
                    }
                    html.push_str("</tr></thead><tbody>\n");
                    for r in rows {
                        md.push_str(&format!("| {} |\n", r.join(" | ")));
                        html.push_str("<tr>");
                        for c in r {
                            html.push_str(&format!("<td>{}</td>", inline_html(c)));
                        }
                        html.push_str("</tr>\n");
                    }
                    html.push_str("</tbody></table>\n");
                    md.push('\n');
                }
                Block::Fig(name, cap) => {
                    md.push_str(&format!("![{cap}](figures/{name})\n\n*{cap}*\n\n"));
                    html.push_str(&format!(
                        "<figure>{}<figcaption>{}</figcaption></figure>\n",
                        svgs.get(name.as_str()).copied().unwrap_or(""),
                        esc(cap)
                    ));
                }
            }
        }
        html.push_str("</body></html>\n");
        Report {
            md,
            html,
            figures: self.figures,
        }
    }
}

const CSS: &str = "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}\
table{border-collapse:collapse;margin:1em 0;font-size:13px}td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}\
th{background:#eee}td:first-child,th:first-child{text-align:left}figure{display:inline-block;margin:.5em;vertical-align:top}\
figcaption{font-size:12px;color:#555;max-width:460px}code{background:#f4f4f4;padding:0 3px}";

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// `code` spans and **bold** of the Markdown text, for the HTML.
fn inline_html(s: &str) -> String {
    let e = esc(s);
    let mut out = String::new();
    for (i, part) in e.split('`').enumerate() {
        if i % 2 == 1 {
            out.push_str(&format!("<code>{part}</code>"));
        } else {
            for (j, p) in part.split("**").enumerate() {
                if j % 2 == 1 {
                    out.push_str(&format!("<b>{p}</b>"));
                } else {
                    out.push_str(p);
                }
            }
        }
    }
    out
}

fn fmt(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() => {
            let a = x.abs();
            if a == 0.0 {
                "0".into()
            } else if !(1e-3..1e5).contains(&a) {
                format!("{x:.2e}")
            } else if a < 1.0 {
                format!("{x:.4}")
            } else if a < 100.0 {
                format!("{x:.2}")
            } else {
                format!("{x:.0}")
            }
        }
        _ => "–".into(),
    }
}

fn pct(v: Option<f64>) -> String {
    v.filter(|x| x.is_finite())
        .map(|x| format!("{:.2} %", 100.0 * x))
        .unwrap_or_else(|| "–".into())
}

fn median(v: &[f64]) -> Option<f64> {
    box_stats(v).map(|s| s.median)
}

fn quantile(v: &[f64], p: f64) -> Option<f64> {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return None;
    }
    s.sort_by(f64::total_cmp);
    Some(s[((p * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)])
}

fn slug(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect()
}

/// (t, [err N, E, D, yaw], [σ N, E, D, yaw]) of a trace, NaN where absent.
fn error_series(trace: &[TracePoint]) -> Vec<(f64, [f64; 4], [f64; 4])> {
    let nan = f64::NAN;
    trace
        .iter()
        .map(|p| {
            (
                p.t_s,
                [
                    p.err_ned_m[0],
                    p.err_ned_m[1],
                    p.err_ned_m[2],
                    p.yaw_err_deg.unwrap_or(nan),
                ],
                [
                    p.std_ned_m[0],
                    p.std_ned_m[1],
                    p.std_ned_m[2],
                    p.yaw_std_deg.unwrap_or(nan),
                ],
            )
        })
        .collect()
}

fn definitions(d: &mut Doc) {
    d.h(2, "Definitions");
    d.p("Errors are estimate − truth at every IMU epoch. **Relative errors** (the seed's): |3-D position error| / the largest distance from the start, |roll| and |pitch| / 90°, |heading| / 180°; mean and σ over the run. **Absolute errors**: horizontal and vertical position, velocity, |roll|, |pitch|, |yaw|: mean, σ, RMS and max over the run (`whole_*`) and over its last two thirds (`steady_*`). **Convergence time**: from the start until |yaw error| stays below the study's threshold to the end. **Heading slope**: least-squares slope of |yaw error| over the last two thirds [°/min]. **Consistency**: share of epochs with N, E, D all within 3σ; the same for yaw; mean position NEES (3 when consistent) and yaw NEES (1); a run is \"within a factor 2\" with a position NEES in 1.5–6 and a yaw NEES in 0.5–2. **False confidence**: σ_yaw < 2° while the yaw error exceeds 5°; beside it, the epochs a filter whose σ fits would have by chance on the same epochs (Σ P(|N(0, σ_yaw²)| > 5°) over those with σ_yaw < 2°: an exact σ just under 2° is 5° wrong on 1.2 % of them). **Diverged**: a non-finite solution, no solution, over 1 % of the IMU samples impossible (the engine rejects them), or a horizontal error beyond max(1 km, 50 × GNSS σ). The per-run CSV holds every score (`runs*.csv`); the code is `src/eval/score.rs`.".to_string());
}

/// The report of one flight (`navfuse eval run`).
pub fn run_report(title: &str, score: &RunScore, trace: &[TracePoint]) -> Report {
    let mut d = Doc::default();
    d.h(1, title.to_string());
    let o = |x: Option<super::score::ErrStats>| x;
    let mut t = Vec::new();
    for (name, w, s) in [
        (
            "horizontal [m]",
            o(score.whole.horizontal_m),
            o(score.steady.horizontal_m),
        ),
        (
            "vertical [m]",
            score.whole.vertical_m,
            score.steady.vertical_m,
        ),
        (
            "velocity [m/s]",
            score.whole.velocity_mps,
            score.steady.velocity_mps,
        ),
        ("roll [°]", score.whole.roll_deg, score.steady.roll_deg),
        ("pitch [°]", score.whole.pitch_deg, score.steady.pitch_deg),
        ("yaw [°]", score.whole.yaw_deg, score.steady.yaw_deg),
    ] {
        t.push(vec![
            name.to_string(),
            fmt(w.map(|x| x.mean)),
            fmt(w.map(|x| x.std)),
            fmt(w.map(|x| x.rms)),
            fmt(w.map(|x| x.max)),
            fmt(s.map(|x| x.rms)),
            fmt(s.map(|x| x.max)),
        ]);
    }
    d.table(
        &[
            "error",
            "mean",
            "σ",
            "RMS",
            "max",
            "steady RMS",
            "steady max",
        ],
        t,
    );
    d.table(
        &["score", "value"],
        vec![
            vec!["epochs".into(), score.epochs.to_string()],
            vec![
                "diverged".into(),
                if score.diverged {
                    format!("yes: {}", score.diverged_reason)
                } else {
                    "no".into()
                },
            ],
            vec![
                "relative position error (mean)".into(),
                pct(score.rel_position.map(|x| x.0)),
            ],
            vec![
                "relative heading error (mean)".into(),
                pct(score.rel_heading.map(|x| x.0)),
            ],
            vec!["convergence time [s]".into(), fmt(score.t_converged_s)],
            vec!["first out of align [s]".into(), fmt(score.t_nav_s)],
            vec![
                "heading slope [°/min]".into(),
                fmt(score.heading_slope_deg_per_min),
            ],
            vec!["final yaw error [°]".into(), fmt(score.final_yaw_error_deg)],
            vec!["within 3σ (N, E, D)".into(), pct(score.within_3sigma_pos)],
            vec!["within 3σ (yaw)".into(), pct(score.within_3sigma_yaw)],
            vec!["position NEES (mean)".into(), fmt(score.nees_pos)],
            vec!["yaw NEES (mean)".into(), fmt(score.nees_yaw)],
            vec![
                "yaw NEES: independent samples (P within 0.5–2 if σ fits)".into(),
                format!(
                    "{} ({})",
                    fmt(score.nees_yaw_dof),
                    fmt(score.nees_yaw_band_p)
                ),
            ],
            vec![
                "false-confidence epochs (a filter whose σ fits: about)".into(),
                format!(
                    "{} ({:.1})",
                    score.false_confidence_epochs, score.false_confidence_expected
                ),
            ],
        ],
    );
    let truth: Vec<[f64; 2]> = trace.iter().map(|p| p.truth_ne_m).collect();
    let est: Vec<[f64; 2]> = trace.iter().map(|p| p.est_ne_m).collect();
    d.fig(
        "map.svg".into(),
        map_svg(title, &truth, &est),
        "Trajectory: truth/reference (black) and estimate (red)",
    );
    let series = error_series(trace);
    d.fig(
        "errors.svg".into(),
        errors_svg(&format!("{title}: errors (red) and ±3σ (blue)"), &series),
        "Errors against time with the filter's ±3σ",
    );
    if trace.iter().any(|p| p.yaw_err_deg.is_some()) {
        let run: Vec<(f64, f64)> = trace
            .iter()
            .map(|p| (p.t_s, p.yaw_err_deg.unwrap_or(f64::NAN)))
            .collect();
        d.fig(
            "heading.svg".into(),
            heading_runs_svg(title, &[run]),
            "Heading error against time",
        );
    }
    definitions(&mut d);
    d.render(title)
}

/// The category of a run's divergence reason, for the report's summary.
fn divergence_category(reason: &str) -> &'static str {
    if reason.contains("IMU samples impossible") {
        "with the IMU samples refused as impossible (the run never navigates)"
    } else if reason.contains("non-finite") {
        "with a non-finite solution or σ"
    } else if reason.contains("no solution") {
        "without any solution"
    } else if reason.contains("horizontal error") {
        "with a horizontal error beyond the limit"
    } else if reason.contains("confidently wrong") {
        "with a confidently wrong heading on more than 1 % of the epochs"
    } else if reason.contains("heading lost") {
        "with the heading lost (yaw RMS above 45° over the steady window)"
    } else if reason.contains("resets") {
        "with more than 2 position/velocity resets"
    } else if reason.contains("divergence inflations") {
        "with more than 5 divergence inflations"
    } else if reason.contains("GNSS updates rejected") {
        "with more than 20 % of the GNSS updates rejected"
    } else {
        "for another reason"
    }
}
