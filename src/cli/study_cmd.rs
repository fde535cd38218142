//! `navfuse study`, `navfuse report` and `navfuse eval run`.

use super::files::{open, read_truth};
use anyhow::{Context, bail};
use navfuse::config::Config;
use navfuse::eval::compare::Estimate;
use navfuse::eval::report::{Report, ScenarioTraces, ShardTiming, run_report, study_report};
use navfuse::eval::score::{RunScorer, ScoreConfig};
use navfuse::eval::study::{Plan, Study, parse_shard};
use navfuse::io::study::{StudyOptions, collect_rows, run_study};
use navfuse::nav::Engine;
use navfuse::replay;
use navfuse::sensors::logs::{GnssLogReader, ImuLogReader};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

pub struct StudyArgs {
    pub config: PathBuf,
    pub out: Option<PathBuf>,
    pub jobs: Option<usize>,
    pub shard: Option<String>,
    pub resume: bool,
    pub limit: Option<usize>,
    pub no_report: bool,
    pub run: Option<usize>,
    pub trace: Option<PathBuf>,
}

/// The shard from `--shard`, else from a batch engine's environment: Slurm job arrays
/// (`SLURM_ARRAY_TASK_ID` − `SLURM_ARRAY_TASK_MIN` of `SLURM_ARRAY_TASK_COUNT`) or a Kubernetes
/// Indexed Job (`JOB_COMPLETION_INDEX` of `NAVFUSE_SHARD_COUNT`, which the manifest sets to its
/// `completions`).
fn shard_from(arg: Option<&str>) -> anyhow::Result<Option<(usize, usize)>> {
    if let Some(s) = arg {
        return parse_shard(s).map(Some).map_err(anyhow::Error::msg);
    }
    let env = |k: &str| std::env::var(k).ok().filter(|v| !v.is_empty());
    let num = |k: &str, v: String| -> anyhow::Result<usize> {
        v.trim()
            .parse()
            .with_context(|| format!("{k}={v:?} is not a number"))
    };
    if let (Some(id), Some(count)) = (env("SLURM_ARRAY_TASK_ID"), env("SLURM_ARRAY_TASK_COUNT")) {
        let min = match env("SLURM_ARRAY_TASK_MIN") {
            Some(m) => num("SLURM_ARRAY_TASK_MIN", m)?,
            None => 0,
        };
        let id = num("SLURM_ARRAY_TASK_ID", id)?;
        let k = id
            .checked_sub(min)
            .context("SLURM_ARRAY_TASK_ID below SLURM_ARRAY_TASK_MIN")?;
        let s = format!("{k}/{}", num("SLURM_ARRAY_TASK_COUNT", count)?);
        return parse_shard(&s).map(Some).map_err(anyhow::Error::msg);
    }
    if let Some(idx) = env("JOB_COMPLETION_INDEX") {
        let count = env("NAVFUSE_SHARD_COUNT").context(
            "JOB_COMPLETION_INDEX is set but NAVFUSE_SHARD_COUNT is not (set it to the Job's completions)",
        )?;
        let s = format!(
            "{}/{}",
            num("JOB_COMPLETION_INDEX", idx)?,
            num("NAVFUSE_SHARD_COUNT", count)?
        );
        return parse_shard(&s).map(Some).map_err(anyhow::Error::msg);
    }
    Ok(None)
}

fn load_study(path: &Path) -> anyhow::Result<(String, Plan)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let study = Study::from_toml(&text).with_context(|| path.display().to_string())?;
    let plan = study.plan().with_context(|| path.display().to_string())?;
    Ok((text, plan))
}

pub fn study(a: StudyArgs) -> anyhow::Result<()> {
    let (text, plan) = load_study(&a.config)?;
    if let Some(k) = a.run {
        // One run alone: the same row, bit for bit, as in the full study.
        let id = plan
            .run_id(k)
            .with_context(|| format!("--run {k}: the study has {} runs", plan.n_runs()))?;
        let traj = plan.trajectory(id.case)?;
        let r = plan.run(id, &traj, if a.trace.is_some() { 0.1 } else { 0.0 });
        println!("{}", navfuse::eval::study::csv_header());
        println!("{}", plan.csv_row(&r));
        if let Some(p) = &a.trace {
            write_trace(p, &r.trace)?;
        }
        return Ok(());
    }
    let shard = shard_from(a.shard.as_deref())?;
    let out = a
        .out
        .unwrap_or_else(|| PathBuf::from("out").join(&plan.study.name));
    eprintln!(
        "study {}: {} cases × {} method(s) × {} seeds = {} runs{} → {}",
        plan.study.name,
        plan.cases.len(),
        plan.methods.len(),
        plan.study.seeds,
        plan.n_runs(),
        shard
            .map(|(k, n)| format!(" (shard {k}/{n})"))
            .unwrap_or_default(),
        out.display()
    );
    let o = run_study(
        &text,
        &plan,
        &StudyOptions {
            out: out.clone(),
            jobs: a.jobs,
            shard,
            resume: a.resume,
            limit: a.limit,
            progress: true,
        },
    )?;
    println!(
        "{} runs in {:.1} s ({:.1} runs/s on {} threads; {} were done before, {} left); peak memory {} MiB; results: {}",
        o.ran,
        o.wall_s,
        o.runs_per_s,
        o.threads,
        o.already_done,
        o.remaining,
        o.peak_rss_kib
            .map(|k| format!("{:.0}", k as f64 / 1024.0))
            .unwrap_or_else(|| "?".into()),
        o.csv.display()
    );
    if o.remaining > 0 {
        println!("interrupted by --limit: `--resume` continues");
    } else if shard.is_some() {
        println!("shard done: merge the shards with `navfuse report DIR...`");
    } else if !a.no_report {
        report(&[out], None)?;
    }
    Ok(())
}

/// One run's trace as CSV (`navfuse study --run K --trace FILE`).
fn write_trace(path: &Path, trace: &[navfuse::eval::score::TracePoint]) -> anyhow::Result<()> {
    use std::io::Write;
    let f =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    let opt = |v: Option<f64>| v.map(|x| format!("{x:.4}")).unwrap_or_default();
    writeln!(
        w,
        "t_s,err_n_m,err_e_m,err_d_m,std_n_m,std_e_m,std_d_m,yaw_err_deg,yaw_std_deg,mode"
    )?;
    for p in trace {
        writeln!(
            w,
            "{:.3},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{},{},{:?}",
            p.t_s,
            p.err_ned_m[0],
            p.err_ned_m[1],
            p.err_ned_m[2],
            p.std_ned_m[0],
            p.std_ned_m[1],
            p.std_ned_m[2],
            opt(p.yaw_err_deg),
            opt(p.yaw_std_deg),
            p.mode
        )?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Re-runs the representative runs of every scenario with traces: the central case (or the first case)
/// of the first group that flies it, first method, every seed.
fn scenario_traces(plan: &Plan) -> anyhow::Result<Vec<ScenarioTraces>> {
    let mut picks: Vec<usize> = Vec::new();
    for (i, c) in plan.cases.iter().enumerate() {
        let same =
            |j: &usize| plan.cases[*j].group == c.group && plan.cases[*j].scenario == c.scenario;
        match picks.iter().position(same) {
            None => picks.push(i),
            Some(p) if c.param == "central" && plan.cases[picks[p]].param != "central" => {
                picks[p] = i
            }
            _ => {}
        }
    }
    picks
        .par_iter()
        .map(|&case| {
            let traj = plan.trajectory(case)?;
            let runs: Vec<(u64, Vec<_>)> = (1..=plan.study.seeds.min(31))
                .into_par_iter()
                .map(|seed| {
                    let id = plan.run_id(plan.index_of(case, 0, seed)).expect("in range");
                    (seed, plan.run(id, &traj, 0.5).trace)
                })
                .collect();
            let c = &plan.cases[case];
            Ok(ScenarioTraces {
                scenario: c.scenario.clone(),
                group: c.group.clone(),
                method: plan.method_name(0).into(),
                case: if c.param == "central" {
                    "central".into()
                } else {
                    format!("{} = {}", c.param, c.value)
                },
                runs,
            })
        })
        .collect()
}

fn write_report(dir: &Path, r: &Report) -> anyhow::Result<()> {
    let figs = dir.join("figures");
    std::fs::create_dir_all(&figs).with_context(|| format!("cannot create {}", figs.display()))?;
    for (name, svg) in &r.figures {
        let p = figs.join(name);
        std::fs::write(&p, svg).with_context(|| format!("writing {}", p.display()))?;
    }
    for (name, text) in [("report.md", &r.md), ("report.html", &r.html)] {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// `navfuse report DIR...`: merges the shards' rows and writes report.md / report.html.
pub fn report(dirs: &[PathBuf], out: Option<PathBuf>) -> anyhow::Result<()> {
    if dirs.is_empty() {
        bail!("give at least one study output directory");
    }
    let (study, _text, rows, metas) = collect_rows(dirs)?;
    let plan = study.plan()?;
    let t = std::time::Instant::now();
    let traces = scenario_traces(&plan)?;
    let timing: Vec<ShardTiming> = metas
        .iter()
        .map(|m| ShardTiming {
            shard: m.shard.clone().unwrap_or_else(|| "whole study".into()),
            ran: m.ran,
            wall_s: m.wall_s,
            runs_per_s: m.runs_per_s,
            threads: m.threads,
            peak_rss_kib: m.peak_rss_kib,
        })
        .collect();
    let r = study_report(&study, plan.n_runs(), &rows, &timing, &traces);
    let dir = out.unwrap_or_else(|| dirs[0].clone());
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    // The merged rows, in run order, next to the report.
    if dirs.len() > 1 || dir != dirs[0] {
        let mut text = navfuse::eval::study::csv_header();
        text.push('\n');
        for r in &rows {
            text.push_str(&r.line);
            text.push('\n');
        }
        let p = dir.join("merged.csv");
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
    }
    write_report(&dir, &r)?;
    println!(
        "report of {} / {} runs ({} figures, {:.1} s): {}",
        rows.len(),
        plan.n_runs(),
        r.figures.len(),
        t.elapsed().as_secs_f64(),
        dir.join("report.html").display()
    );
    Ok(())
}

pub struct EvalRunArgs {
    pub imu: PathBuf,
    pub gnss: PathBuf,
    pub truth: PathBuf,
    pub config: Option<PathBuf>,
    pub out: PathBuf,
}

/// `navfuse eval run`: one flight (real or simulated) replayed and scored as a study run is.
pub fn eval_run(a: EvalRunArgs) -> anyhow::Result<()> {
    let cfg = match &a.config {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    };
    let opts = cfg.replay_options()?;
    let (truth, bad) = read_truth(&a.truth)?;
    let span = truth.span().context("the truth file is empty")?;
    let mut scorer = RunScorer::new(
        &truth,
        span,
        ScoreConfig {
            trace_interval_s: 0.5,
            ..ScoreConfig::default()
        },
    );
    let mut engine = Engine::new(cfg.to_engine()?);
    let imu = ImuLogReader::new(open(&a.imu)?).with_context(|| a.imu.display().to_string())?;
    let gnss = GnssLogReader::new(open(&a.gnss)?).with_context(|| a.gnss.display().to_string())?;
    let sum = replay::run(&mut engine, imu, gnss, &opts, |s, _| {
        scorer.push(&Estimate::from(s), s.mode)
    })?;
    let trace = std::mem::take(&mut scorer.trace);
    let score = scorer.finish(&sum.engine);
    let title = format!(
        "navfuse eval run: {}",
        a.imu.parent().unwrap_or(Path::new(".")).display()
    );
    let r = run_report(&title, &score, &trace);
    write_report(&a.out, &r)?;
    println!("{}", serde_json::to_string_pretty(&score)?);
    println!(
        "{} IMU samples, {} GNSS fixes; {} malformed truth rows; report: {}",
        sum.engine.imu_samples,
        sum.gnss_rows,
        bad,
        a.out.join("report.html").display()
    );
    Ok(())
}
