//! `navfuse eval heading`: heading convergence from an unknown heading over many seeds.

use anyhow::{Context, bail};
use navfuse::config::Config;
use navfuse::eval::heading::{
    HeadingTable, HeadingThresholds, SuccessRule, first_event_s, run_heading,
};
use navfuse::eval::plot::heading_svg;
use navfuse::nav::align::aligner::AlignMethod;
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::sim::Scenario;
use navfuse::sim::errors::ImuErrorModel;
use rayon::prelude::*;
use std::path::PathBuf;

pub struct HeadingArgs {
    pub scenario: String,
    pub seeds: u64,
    pub imu_grade: String,
    pub method: String,
    pub hypotheses: Option<usize>,
    pub config: Option<PathBuf>,
    pub within_s: Option<f64>,
    pub json: bool,
    pub plot: Option<PathBuf>,
}

pub fn heading(a: HeadingArgs) -> anyhow::Result<()> {
    if a.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let sc = Scenario::load(&a.scenario)?;
    let traj = sc.trajectory()?;
    let (spec, rule, default_within) = match a.imu_grade.as_str() {
        "mid" => (ImuSpec::mems_mid_grade(), SuccessRule::Stayed, 10.0),
        "consumer" => (ImuSpec::mems_consumer_grade(), SuccessRule::Reached, 120.0),
        g => bail!("--imu-grade must be mid or consumer, got {g}"),
    };
    let cfg = match &a.config {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    };
    let mut align = cfg.align.to_align()?;
    align.method = match a.method.as_str() {
        "gsf" => AlignMethod::Gsf,
        "sincos" => AlignMethod::SinCos,
        m => bail!("--method must be gsf or sincos, got {m}"),
    };
    if let Some(n) = a.hypotheses {
        if !(2..=64).contains(&n) {
            bail!("--hypotheses must be 2…64");
        }
        align.gsf.n_models = n;
    }
    let model = ImuErrorModel::Physical(spec);
    let thr = HeadingThresholds::default();
    let ev = first_event_s(&traj);
    let runs: Vec<_> = (1..=a.seeds)
        .into_par_iter()
        .map(|s| run_heading(&sc, &traj, &model, &spec, &align, s, &thr, ev))
        .collect();
    let table = HeadingTable::new(
        &sc.name,
        align.method,
        &a.imu_grade,
        rule,
        a.within_s.unwrap_or(default_within),
        runs,
    );
    if let Some(p) = &a.plot {
        let svg = heading_svg(&table)?;
        std::fs::write(p, svg).with_context(|| format!("writing {}", p.display()))?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&table)?);
    } else {
        print!("{}", table.to_text());
        if let Some(p) = &a.plot {
            println!("  plot: {}", p.display());
        }
    }
    Ok(())
}
