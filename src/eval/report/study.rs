//! The study report (`navfuse study` / `navfuse report`): the cell tables, the ranking of methods,
//! the seed comparison, the per-scenario figures and the definitions, from the runs' rows and a few
//! representative runs' traces.

use super::*;

/// Representative runs of one scenario, re-run with traces for the per-scenario figures.
#[derive(Debug, Clone)]
pub struct ScenarioTraces {
    pub scenario: String,
    pub group: String,
    pub method: String,
    /// Which case they are (e.g. "central").
    pub case: String,
    /// (seed, trace) — the first is drawn on the map and the error figure.
    pub runs: Vec<(u64, Vec<TracePoint>)>,
}

/// How a shard ran (from its meta file).
#[derive(Debug, Clone)]
pub struct ShardTiming {
    pub shard: String,
    pub ran: usize,
    pub wall_s: f64,
    pub runs_per_s: f64,
    pub threads: usize,
    pub peak_rss_kib: Option<u64>,
}

/// The values of `col` of the rows (finite only).
fn col(rows: &[&RunRow], c: &Columns, name: &str) -> Vec<f64> {
    rows.iter().filter_map(|r| r.get(c, name)).collect()
}

/// Runs whose `name` lies in `lo ..= hi` (a consistency band).
fn within(rows: &[&RunRow], c: &Columns, name: &str, lo: f64, hi: f64) -> usize {
    col(rows, c, name)
        .iter()
        .filter(|v| (lo..=hi).contains(*v))
        .count()
}

const HEADING: &str = "rel_heading_mean";

/// The rows of one (group, scenario, parameter), per value in first-appearance order.
type Sweep<'a> = ((String, String, String), Vec<(String, Vec<&'a RunRow>)>);

/// The study report.
pub fn study_report(
    study: &Study,
    n_runs_total: usize,
    rows: &[RunRow],
    timing: &[ShardTiming],
    traces: &[ScenarioTraces],
) -> Report {
    let c = Columns::default();
    let mut d = Doc::default();
    d.h(1, format!("Study `{}`", study.name));
    if !study.description.is_empty() {
        d.p(study.description.clone());
    }
    let diverged = rows.iter().filter(|r| r.diverged(&c)).count();
    let fc = rows
        .iter()
        .filter(|r| r.get(&c, "false_confidence") == Some(1.0))
        .count();
    let all: Vec<&RunRow> = rows.iter().collect();
    let fc_epochs = col(&all, &c, "false_confidence_epochs").iter().sum::<f64>();
    // Beside the count, what chance alone gives: a σ that fits is sometimes 2.5σ wrong.
    let fc_expected = col(&all, &c, "false_confidence_expected");
    let fc_chance = if fc_expected.is_empty() {
        String::new()
    } else {
        format!(
            "; a filter whose heading σ fits would have about {:.0} such epochs by chance on the same epochs (`false_confidence_expected`)",
            fc_expected.iter().sum::<f64>()
        )
    };
    d.p(format!(
        "{} of {} runs in this report{}; {} seeds per case, methods {}; {} runs flagged **diverged**, {} with a confidently wrong heading (σ_yaw < 2° while the error exceeds 5°: {:.0} epochs{}). Scores: see the definitions at the end.",
        rows.len(),
        n_runs_total,
        if rows.len() < n_runs_total {
            format!(" (**{} missing**: shards not merged yet, or an interrupted study)", n_runs_total - rows.len())
        } else {
            String::new()
        },
        study.seeds,
        study.methods.join(", "),
        diverged,
        fc,
        fc_epochs,
        fc_chance
    ));
    if diverged > 0 {
        // Why: a per-row flag alone hides cases that never navigate at all.
        let mut by: std::collections::BTreeMap<&str, usize> = Default::default();
        for r in rows.iter().filter(|r| r.diverged(&c)) {
            *by.entry(divergence_category(&r.diverged_reason))
                .or_default() += 1;
        }
        let parts: Vec<String> = by.iter().map(|(k, n)| format!("{n} {k}")).collect();
        d.p(format!("Diverged runs by reason: {}.", parts.join("; ")));
    }
    // The consistency criterion, over the whole report: NEES within a factor 2 of its
    // expectation (position 1.5–6, yaw 0.5–2), and on which side the others lie.
    let side = |name: &str, lo: f64, hi: f64| {
        let v = col(&all, &c, name);
        (
            within(&all, &c, name, lo, hi),
            v.iter().filter(|x| **x < lo).count(),
            v.iter().filter(|x| **x > hi).count(),
            v.len(),
        )
    };
    let (pi, pu, po, pn) = side("nees_pos", 1.5, 6.0);
    let (yi, yu, yo, yn) = side("nees_yaw", 0.5, 2.0);
    if pn + yn > 0 {
        // What a filter whose heading σ fits would show: a run's yaw NEES has only as many
        // independent samples as its heading error has correlation times (`nees_yaw_dof`).
        let band_p = col(&all, &c, "nees_yaw_band_p");
        let expect = if band_p.is_empty() {
            String::new()
        } else {
            format!(
                "; a filter whose heading σ fits would have about {:.0} of {} within, its NEES holding a median {} independent samples per run (`nees_yaw_dof`)",
                band_p.iter().sum::<f64>(),
                band_p.len(),
                fmt(median(&col(&all, &c, "nees_yaw_dof")))
            )
        };
        d.p(format!(
            "Consistency: position NEES within a factor 2 of its expectation (1.5–6) in {pi} of {pn} runs ({pu} under-, {po} overconfident); yaw NEES (0.5–2) in {yi} of {yn} ({yu} under-, {yo} overconfident){expect}."
        ));
    }
    if !timing.is_empty() {
        d.table(
            &[
                "shard",
                "runs run",
                "wall time [s]",
                "runs/s",
                "threads",
                "peak memory [MiB]",
            ],
            timing
                .iter()
                .map(|t| {
                    vec![
                        t.shard.clone(),
                        t.ran.to_string(),
                        format!("{:.1}", t.wall_s),
                        format!("{:.1}", t.runs_per_s),
                        t.threads.to_string(),
                        t.peak_rss_kib
                            .map(|k| format!("{:.0}", k as f64 / 1024.0))
                            .unwrap_or_else(|| "–".into()),
                    ]
                })
                .collect(),
        );
    }

    // Group the rows by (group, scenario, param) and value, in first-appearance (= index) order.
    let mut sweeps: Vec<Sweep> = Vec::new();
    for r in rows {
        let k = (r.group.clone(), r.scenario.clone(), r.param.clone());
        let e = match sweeps.iter_mut().position(|(x, _)| *x == k) {
            Some(i) => &mut sweeps[i].1,
            None => {
                sweeps.push((k, Vec::new()));
                &mut sweeps.last_mut().expect("pushed").1
            }
        };
        match e.iter_mut().position(|(v, _)| *v == r.value) {
            Some(i) => e[i].1.push(r),
            None => e.push((r.value.clone(), vec![r])),
        }
    }
    let central_of = |g: &str, s: &str| -> Vec<&RunRow> {
        rows.iter()
            .filter(|r| r.group == g && r.scenario == s && r.param == "central")
            .collect()
    };

    seed_comparison(&mut d, &c, rows, &sweeps, &central_of);

    d.h(2, "Which parameters matter most for heading");
    d.p("For every swept parameter: the median over the seeds of a heading score at each value, and the spread between its best and worst value. Parameters with values at which most runs diverge come first (by that share), then the rest by spread. Grid parameters are ranked by their marginal medians (pooled over the rest of the grid). Two scores: the seed's mean relative heading error (|yaw error| / 180° over the whole run, which the initial transient dominates), and the yaw RMS over the steady window (what a gimbal sees once aligned).".to_string());
    let share = |rs: &[&RunRow]| {
        rs.iter().filter(|r| r.diverged(&c)).count() as f64 / rs.len().max(1) as f64
    };
    let ndiv = |rs: &[&RunRow]| rs.iter().filter(|r| r.diverged(&c)).count();
    for (metric, title, as_pct) in [
        (HEADING, "mean relative heading error", true),
        ("steady_yaw_deg_rms", "steady yaw RMS [°]", false),
    ] {
        let show = |v: Option<f64>| if as_pct { pct(v) } else { fmt(v) };
        let mut rank: Vec<((f64, f64), Vec<String>)> = Vec::new();
        for ((g, s, p), vals) in &sweeps {
            if p == "central" || p == "grid" {
                continue;
            }
            let meds: Vec<(String, Option<f64>, f64)> = vals
                .iter()
                .map(|(v, rs)| (v.clone(), median(&col(rs, &c, metric)), share(rs)))
                .collect();
            let div = vals.iter().map(|(_, rs)| ndiv(rs)).sum();
            push_rank(&mut rank, g, s, p, &meds, div, &show);
        }
        for ((g, s, p), vals) in &sweeps {
            if p != "grid" {
                continue;
            }
            let div: usize = vals.iter().map(|(_, rs)| ndiv(rs)).sum();
            for (k, vs) in grid_marginals(vals) {
                let meds: Vec<(String, Option<f64>, f64)> = vs
                    .iter()
                    .map(|(v, rs)| (v.clone(), median(&col(rs, &c, metric)), share(rs)))
                    .collect();
                push_rank(&mut rank, g, s, &k, &meds, div, &show);
            }
        }
        rank.sort_by(|a, b| b.0.0.total_cmp(&a.0.0).then(b.0.1.total_cmp(&a.0.1)));
        d.p(format!("**Ranked by {title}**"));
        d.table(
            &[
                "group",
                "scenario",
                "parameter",
                "best value (median)",
                "worst value",
                "spread of medians",
                "diverged runs",
            ],
            rank.into_iter().map(|r| r.1).collect(),
        );
    }

    method_table(&mut d, &c, rows);

    d.h(2, "Per parameter");
    d.p("Boxplots over the seeds of the mean relative heading error against the parameter's value, per method when there are several (log scale; red: diverged runs at that value, which are part of the box when they produced a finite score). For a grid, one boxplot per grid parameter over all combinations of the others. The tables give medians over the seeds.".to_string());
    let methods: Vec<String> = {
        let mut m: Vec<String> = Vec::new();
        for r in rows {
            if !m.contains(&r.method) {
                m.push(r.method.clone());
            }
        }
        m
    };
    let multi = methods.len() > 1;
    let boxes_of = |vals: &[(String, Vec<&RunRow>)]| -> Vec<BoxSeries> {
        let mut out = Vec::new();
        for (v, rs) in vals {
            for m in &methods {
                let rs = by_method(rs, m);
                if rs.is_empty() {
                    continue;
                }
                let nd = rs.iter().filter(|r| r.diverged(&c)).count();
                out.push(BoxSeries {
                    label: if multi {
                        format!("{}·{m}", short(v))
                    } else {
                        short(v)
                    },
                    values: col(&rs, &c, HEADING),
                    note: if nd > 0 {
                        format!("{nd} div.")
                    } else {
                        String::new()
                    },
                });
            }
        }
        out
    };
    let mut last_group = String::new();
    for ((g, s, p), vals) in &sweeps {
        if *g != last_group {
            d.h(3, format!("Group `{g}`"));
            last_group = g.clone();
        }
        if p == "central" {
            continue;
        }
        if p != "grid" {
            d.fig(
                format!("box_{}_{}_{}.svg", slug(g), slug(s), slug(p)),
                boxplot_svg(
                    &format!("{s}: {p}"),
                    p,
                    "heading error / 180°",
                    &boxes_of(vals),
                    true,
                    1e-5,
                ),
                format!("{s}, group {g}: mean relative heading error vs {p}"),
            );
        } else {
            for (k, vs) in &grid_marginals(vals) {
                d.fig(
                    format!("box_{}_{}_{}.svg", slug(g), slug(s), slug(k)),
                    boxplot_svg(
                        &format!("{s}: {k} (all other grid values)"),
                        k,
                        "heading error / 180°",
                        &boxes_of(vs),
                        true,
                        1e-5,
                    ),
                    format!("{s}, group {g}: mean relative heading error vs {k}, pooled over the rest of the grid"),
                );
            }
        }
        let mut table_rows = Vec::new();
        for (v, rs) in vals {
            for m in &methods {
                let rs = by_method(rs, m);
                if rs.is_empty() {
                    continue;
                }
                table_rows.push(vec![
                    if v.is_empty() {
                        "central".into()
                    } else {
                        v.replace(';', "; ")
                    },
                    m.clone(),
                    rs.len().to_string(),
                    fmt(median(&col(&rs, &c, HEADING))),
                    fmt(median(&col(&rs, &c, "steady_yaw_deg_rms"))),
                    fmt(median(&col(&rs, &c, "steady_horizontal_m_rms"))),
                    fmt(median(&col(&rs, &c, "t_converged_s"))),
                    format!(
                        "{} / {}",
                        rs.iter()
                            .filter(|r| r.get(&c, "t_converged_s").is_some())
                            .count(),
                        rs.len()
                    ),
                    rs.iter().filter(|r| r.diverged(&c)).count().to_string(),
                    rs.iter()
                        .filter(|r| r.get(&c, "false_confidence") == Some(1.0))
                        .count()
                        .to_string(),
                    fmt(median(&col(&rs, &c, "nees_pos"))),
                    fmt(median(&col(&rs, &c, "nees_yaw"))),
                    format!(
                        "{} / {}",
                        within(&rs, &c, "nees_pos", 1.5, 6.0),
                        within(&rs, &c, "nees_yaw", 0.5, 2.0)
                    ),
                ]);
            }
        }
        d.p(format!("**{s} · {p}**"));
        d.table(
            &[
                "value",
                "method",
                "runs",
                "heading rel. error",
                "steady yaw RMS [°]",
                "steady horiz. RMS [m]",
                "convergence [s]",
                "converged",
                "diverged",
                "false conf.",
                "position NEES",
                "yaw NEES",
                "NEES within ×2 (position / yaw)",
            ],
            table_rows,
        );
    }

    d.h(2, "Heading slope");
    let slopes: Vec<f64> = rows
        .iter()
        .filter(|r| !r.diverged(&c))
        .filter_map(|r| r.get(&c, "heading_slope_deg_per_min"))
        .collect();
    d.p(format!(
        "The seed's convergence indicator: the least-squares slope of |yaw error| over the last two thirds of each run ({} runs that did not diverge; median {} °/min, 5–95 % {} … {} °/min). Near zero: converged; positive: the heading error grows.",
        slopes.len(),
        fmt(median(&slopes)),
        fmt(quantile(&slopes, 0.05)),
        fmt(quantile(&slopes, 0.95))
    ));
    let lo = quantile(&slopes, 0.01).unwrap_or(-1.0);
    let hi = quantile(&slopes, 0.99).unwrap_or(1.0);
    let clipped: Vec<f64> = slopes
        .iter()
        .copied()
        .filter(|x| *x >= lo && *x <= hi)
        .collect();
    d.fig(
        "heading_slope_hist.svg".into(),
        histogram_svg(
            "heading-error slope over the last two thirds (1–99 % of runs)",
            "slope of |yaw error| [deg/min]",
            &clipped,
            40,
        ),
        "Histogram of the heading-error slope",
    );

    d.h(2, "Per scenario");
    for t in traces {
        scenario_figures(&mut d, &c, rows, t);
    }

    definitions(&mut d);
    d.render(&format!("navfuse study {}", study.name))
}

/// The runs of a grid per value of each grid parameter (pooled over the others).
fn grid_marginals<'a>(
    vals: &[(String, Vec<&'a RunRow>)],
) -> BTreeMap<String, Vec<(String, Vec<&'a RunRow>)>> {
    let mut marg: BTreeMap<String, Vec<(String, Vec<&RunRow>)>> = BTreeMap::new();
    for (label, rs) in vals {
        for kv in label.split(';') {
            if let Some((k, v)) = kv.split_once('=') {
                let e = marg.entry(k.to_string()).or_default();
                match e.iter_mut().position(|(x, _)| x == v) {
                    Some(i) => e[i].1.extend(rs.iter().copied()),
                    None => e.push((v.to_string(), rs.clone())),
                }
            }
        }
    }
    marg
}

fn by_method<'a>(rs: &[&'a RunRow], m: &str) -> Vec<&'a RunRow> {
    rs.iter().copied().filter(|r| r.method == m).collect()
}

fn short(v: &str) -> String {
    if v.is_empty() {
        return "central".into();
    }
    match v.parse::<f64>() {
        Ok(x) => {
            let a = x.abs();
            if a != 0.0 && !(1e-2..1e4).contains(&a) {
                format!("{x:.2e}")
            } else {
                format!("{x}").chars().take(8).collect()
            }
        }
        Err(_) => v.chars().take(12).collect(),
    }
}

/// One ranked parameter: its values' (label, median, share of diverged runs).
fn push_rank(
    rank: &mut Vec<((f64, f64), Vec<String>)>,
    g: &str,
    s: &str,
    p: &str,
    meds: &[(String, Option<f64>, f64)],
    diverged: usize,
    show: &dyn Fn(Option<f64>) -> String,
) {
    let ok: Vec<&(String, Option<f64>, f64)> = meds.iter().filter(|m| m.1.is_some()).collect();
    let best = ok
        .iter()
        .min_by(|a, b| a.1.unwrap().total_cmp(&b.1.unwrap()));
    let by_median = ok
        .iter()
        .max_by(|a, b| a.1.unwrap().total_cmp(&b.1.unwrap()));
    // A value at which most runs diverge is worse than any finite error.
    let by_divergence = meds
        .iter()
        .filter(|m| m.2 >= 0.5)
        .max_by(|a, b| a.2.total_cmp(&b.2));
    let (worst, key) = match (by_divergence, by_median) {
        (Some(w), _) => (
            format!("{} ({:.0} % diverged)", w.0, 100.0 * w.2),
            (1.0 + w.2, 0.0),
        ),
        (None, Some(w)) => (
            format!("{} ({})", w.0, show(w.1)),
            (0.0, w.1.unwrap() - best.and_then(|b| b.1).unwrap_or(0.0)),
        ),
        (None, None) => return,
    };
    let spread = by_median
        .zip(best)
        .map(|(w, b)| w.1.unwrap() - b.1.unwrap());
    rank.push((
        key,
        vec![
            g.into(),
            s.into(),
            format!("`{p}`"),
            best.map(|b| format!("{} ({})", b.0, show(b.1)))
                .unwrap_or_else(|| "– (no value converged)".into()),
            worst,
            show(spread),
            diverged.to_string(),
        ],
    ));
}

fn method_table(d: &mut Doc, c: &Columns, rows: &[RunRow]) {
    d.h(2, "Which method converges best");
    d.p("Per scenario and alignment method, over all its runs: the share whose |yaw error| fell below the threshold and stayed there, the convergence time, runs with a confidently wrong heading, and diverged runs.".to_string());
    let mut keys: Vec<(String, String)> = Vec::new();
    for r in rows {
        let k = (r.scenario.clone(), r.method.clone());
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    let mut t = Vec::new();
    let mut best: BTreeMap<String, (f64, String)> = BTreeMap::new();
    for (s, m) in &keys {
        let rs: Vec<&RunRow> = rows
            .iter()
            .filter(|r| &r.scenario == s && &r.method == m)
            .collect();
        let conv = col(&rs, c, "t_converged_s");
        let rate = conv.len() as f64 / rs.len().max(1) as f64;
        let e = best.entry(s.clone()).or_insert((-1.0, String::new()));
        if rate > e.0 {
            *e = (rate, m.clone());
        }
        t.push(vec![
            s.clone(),
            m.clone(),
            rs.len().to_string(),
            pct(Some(rate)),
            fmt(median(&conv)),
            fmt(quantile(&conv, 0.95)),
            rs.iter()
                .filter(|r| r.get(c, "false_confidence") == Some(1.0))
                .count()
                .to_string(),
            rs.iter().filter(|r| r.diverged(c)).count().to_string(),
            fmt(median(&col(&rs, c, "steady_yaw_deg_rms"))),
        ]);
    }
    d.table(
        &[
            "scenario",
            "method",
            "runs",
            "converged",
            "median time [s]",
            "95 % time [s]",
            "false conf. runs",
            "diverged",
            "steady yaw RMS [°] (median)",
        ],
        t,
    );
    let methods: Vec<&String> = keys.iter().map(|k| &k.1).collect();
    if methods.iter().any(|m| *m != methods[0]) {
        d.p(format!(
            "Best converging method per scenario: {}.",
            best.iter()
                .map(|(s, (r, m))| format!("{s}: {m} ({})", pct(Some(*r))))
                .collect::<Vec<_>>()
                .join("; ")
        ));
    }
}

/// The three findings of the seed study, checked against this study's rows where it has them.
fn seed_comparison<'a>(
    d: &mut Doc,
    c: &Columns,
    rows: &'a [RunRow],
    sweeps: &[Sweep<'a>],
    central_of: &dyn Fn(&str, &str) -> Vec<&'a RunRow>,
) {
    let mut items = Vec::new();
    // (1) Central values, trajectories 1 and 3: heading errors of a few percent or less.
    let mut seen = Vec::new();
    for r in rows.iter().filter(|r| r.param == "central") {
        if (r.scenario == "s-turns" || r.scenario == "straight-steps")
            && !seen.contains(&(r.group.clone(), r.scenario.clone()))
        {
            seen.push((r.group.clone(), r.scenario.clone()));
            let rs = central_of(&r.group, &r.scenario);
            let m = median(&col(&rs, c, HEADING));
            let q = quantile(&col(&rs, c, HEADING), 0.95);
            let agree = m.is_some_and(|m| m < 0.05);
            items.push(format!(
                "**Central values, {} (group {})**: median relative heading error {} (95 %: {}). The seed: a few percent or less — {}.",
                r.scenario,
                r.group,
                pct(m),
                pct(q),
                if agree { "**agrees**" } else { "**differs**" }
            ));
        }
    }
    // (2) ×200 GNSS error degrades heading badly.
    for ((g, s, p), vals) in sweeps {
        if p != "gnss.obs_error_scale" {
            continue;
        }
        let at = |v: &str| {
            vals.iter()
                .find(|(x, _)| x.parse::<f64>().ok() == v.parse::<f64>().ok())
                .and_then(|(_, rs)| median(&col(rs, c, HEADING)))
        };
        if let (Some(a), Some(b)) = (at("1"), at("200")) {
            let ratio = b / a.max(1e-12);
            items.push(format!(
                "**GNSS error ×200, {s} (group {g})**: median relative heading error {} against {} at ×1 (×{:.1}). The seed: ×200 hurts badly — {}.",
                pct(Some(b)),
                pct(Some(a)),
                ratio,
                if ratio > 2.0 { "**agrees**" } else { "**differs**" }
            ));
        }
    }
    // (3) Trajectory 2: the central values are not the best.
    let mut better = Vec::new();
    let mut checked = false;
    for ((g, s, p), vals) in sweeps {
        if s != "semicircle" || p == "central" || p == "grid" {
            continue;
        }
        let cen = median(&col(&central_of(g, s), c, HEADING));
        let Some(cen) = cen else { continue };
        checked = true;
        for (v, rs) in vals {
            if let Some(m) = median(&col(rs, c, HEADING)) {
                if m < 0.9 * cen {
                    better.push(format!(
                        "`{p}` = {v} ({} vs {})",
                        pct(Some(m)),
                        pct(Some(cen))
                    ));
                }
            }
        }
    }
    if checked {
        items.push(format!(
            "**Semicircle (trajectory 2)**: values with a median heading error more than 10 % below the central case's: {}. The seed: the central values are not the best there — {}.",
            if better.is_empty() { "none".to_string() } else { better.join(", ") },
            if better.is_empty() { "**differs**" } else { "**agrees**" }
        ));
    }
    if !items.is_empty() {
        d.h(2, "Against the seed study's findings");
        d.p("Where we differ, the main reason is the filter: ours is a GNSS position + velocity error-state filter with a GSF heading bank (or the sin/cos baseline), not the seed's position-only LargeHeading filter; the seed's GNSS ×k applies here to the velocity σ as well. See the closing notes.".to_string());
        for i in items {
            d.p(format!("- {i}"));
        }
    }
}

fn scenario_figures(d: &mut Doc, c: &Columns, rows: &[RunRow], t: &ScenarioTraces) {
    d.h(
        3,
        format!(
            "{} ({}, {}, group {})",
            t.scenario, t.case, t.method, t.group
        ),
    );
    if let Some((seed, tr)) = t.runs.first() {
        let truth: Vec<[f64; 2]> = tr.iter().map(|p| p.truth_ne_m).collect();
        let est: Vec<[f64; 2]> = tr.iter().map(|p| p.est_ne_m).collect();
        let base = slug(&format!("{}_{}", t.group, t.scenario));
        d.fig(
            format!("map_{base}.svg"),
            map_svg(&format!("{} — seed {seed}", t.scenario), &truth, &est),
            format!(
                "{}: trajectory, truth (black) and estimate (red), seed {seed}",
                t.scenario
            ),
        );
        let series = error_series(tr);
        d.fig(
            format!("errors_{base}.svg"),
            errors_svg(
                &format!("{} — errors (red) and ±3σ (blue), seed {seed}", t.scenario),
                &series,
            ),
            format!("{}: errors against time with the filter's ±3σ", t.scenario),
        );
        let runs: Vec<Vec<(f64, f64)>> = t
            .runs
            .iter()
            .map(|(_, tr)| {
                tr.iter()
                    .map(|p| (p.t_s, p.yaw_err_deg.unwrap_or(f64::NAN)))
                    .collect()
            })
            .collect();
        d.fig(
            format!("heading_{base}.svg"),
            heading_runs_svg(
                &format!("{}: {} seeds", t.scenario, t.runs.len()),
                &runs,
            ),
            format!(
                "{}: heading error against time for all {} seeds of the {} case (initial error uniform in ±180° unless set)",
                t.scenario,
                t.runs.len(),
                t.case
            ),
        );
        let mut methods: Vec<String> = Vec::new();
        for r in rows.iter().filter(|r| r.scenario == t.scenario) {
            if !methods.contains(&r.method) {
                methods.push(r.method.clone());
            }
        }
        let boxes: Vec<BoxSeries> = methods
            .iter()
            .map(|m| {
                let rs: Vec<&RunRow> = rows
                    .iter()
                    .filter(|r| r.scenario == t.scenario && &r.method == m)
                    .collect();
                let v = col(&rs, c, "t_converged_s");
                BoxSeries {
                    label: m.clone(),
                    note: format!("{} never", rs.len() - v.len()),
                    values: v,
                }
            })
            .collect();
        d.fig(
            format!("convergence_{base}.svg"),
            boxplot_svg(
                &format!("{}: convergence time per method", t.scenario),
                "method",
                "time to |yaw error| < threshold for good [s]",
                &boxes,
                false,
                0.0,
            ),
            format!(
                "{}: convergence-time distribution per method, all runs of the scenario",
                t.scenario
            ),
        );
    }
}
