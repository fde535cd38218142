//! Running a study on this machine: the runs of one shard in parallel (rayon), each result appended to
//! the shard's CSV and flushed as it finishes, so an interrupted study loses at most the runs in
//! flight and `--resume` continues where it stopped.
//!
//! Output directory layout:
//! - `study.toml`: the study as given (a resume must be for the same study);
//! - `runs.csv`, or `runs-shard-K-of-N.csv` for a shard: one row per run, appended in completion
//!   order while the shard runs (a torn last line, after a power cut, is cut off on resume) and
//!   rewritten in run-index order once the shard is complete, so that the same study gives the same
//!   bytes whatever the threads' timing;
//! - `meta.json` / `meta-shard-K-of-N.json`: wall time, runs per second, threads, peak memory.

use crate::eval::study::{Plan, Study, TrajKey, csv_header, in_shard, parse_row};
use crate::sim::motion::Trajectory;
use rayon::prelude::*;
use std::collections::{BTreeSet, HashMap};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

#[derive(Debug, Clone, Default)]
pub struct StudyOptions {
    pub out: PathBuf,
    /// Worker threads (default: all cores).
    pub jobs: Option<usize>,
    /// (K, N): run only the runs with index % N == K.
    pub shard: Option<(usize, usize)>,
    /// Continue an interrupted study in `out`.
    pub resume: bool,
    /// Stop after this many new runs (a deliberate interruption; `resume` continues).
    pub limit: Option<usize>,
    /// Draw a progress bar on stderr (when it is a terminal).
    pub progress: bool,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct StudyOutcome {
    pub study: String,
    pub runs_total: usize,
    pub shard: Option<String>,
    pub runs_in_shard: usize,
    pub already_done: usize,
    pub ran: usize,
    pub remaining: usize,
    pub wall_s: f64,
    pub runs_per_s: f64,
    pub threads: usize,
    pub peak_rss_kib: Option<u64>,
    pub csv: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum StudyRunError {
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    #[error("{0}")]
    Refused(String),
    #[error(transparent)]
    Study(#[from] crate::eval::study::StudyError),
}

fn io_err(p: &Path) -> impl FnOnce(std::io::Error) -> StudyRunError + '_ {
    move |e| StudyRunError::Io(p.to_path_buf(), e)
}

/// The CSV and meta file names of a shard.
pub fn shard_files(shard: Option<(usize, usize)>) -> (String, String) {
    match shard {
        None => ("runs.csv".into(), "meta.json".into()),
        Some((k, n)) => (
            format!("runs-shard-{k}-of-{n}.csv"),
            format!("meta-shard-{k}-of-{n}.json"),
        ),
    }
}

/// Reads the complete rows of a study CSV and cuts the file after the last good one (a torn line
/// from an interruption, or anything after a corrupt line, is removed; those runs are redone).
fn load_done(csv: &Path) -> Result<BTreeSet<usize>, StudyRunError> {
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(csv)
        .map_err(io_err(csv))?;
    let mut r = std::io::BufReader::new(&file);
    let mut done = BTreeSet::new();
    let mut good_len: u64 = 0;
    let mut line = String::new();
    let mut first = true;
    loop {
        line.clear();
        let n = r.read_line(&mut line).map_err(io_err(csv))?;
        if n == 0 {
            break;
        }
        if !line.ends_with('\n') {
            break; // torn
        }
        let body = line.trim_end_matches(['\n', '\r']);
        if first {
            if body != csv_header() {
                return Err(StudyRunError::Refused(format!(
                    "{}: its header is not this version's; use another --out",
                    csv.display()
                )));
            }
            first = false;
        } else {
            match parse_row(body) {
                Some(row) if done.insert(row.index) => {}
                _ => break,
            }
        }
        good_len += n as u64;
    }
    drop(r);
    file.set_len(good_len).map_err(io_err(csv))?;
    Ok(done)
}

/// Runs (the rest of) a study's shard into `opts.out`. `study_text` is the study file as written.
pub fn run_study(
    study_text: &str,
    plan: &Plan,
    opts: &StudyOptions,
) -> Result<StudyOutcome, StudyRunError> {
    let t_start = Instant::now();
    let out = &opts.out;
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let study_path = out.join("study.toml");
    let (csv_name, meta_name) = shard_files(opts.shard);
    let csv = out.join(&csv_name);
    if study_path.exists() {
        let old = std::fs::read_to_string(&study_path).map_err(io_err(&study_path))?;
        let same = Study::from_toml(&old)
            .map(|s| s == plan.study)
            .unwrap_or(false);
        if !same {
            return Err(StudyRunError::Refused(format!(
                "{} holds a different study; use another --out",
                out.display()
            )));
        }
    } else {
        std::fs::write(&study_path, study_text).map_err(io_err(&study_path))?;
    }
    // Results of two builds must not mix silently: the build that wrote the first run is recorded and
    // a resume with another one is refused.
    let build_path = out.join("build.txt");
    let build = build_fingerprint();
    if csv.exists() && build_path.exists() {
        let old = std::fs::read_to_string(&build_path).map_err(io_err(&build_path))?;
        if old.trim() != build {
            return Err(StudyRunError::Refused(format!(
                "{} was written by another build ({}; this is {build}): its results would mix with this one's; use another --out",
                out.display(),
                old.trim()
            )));
        }
    } else if !csv.exists() || !build_path.exists() {
        std::fs::write(&build_path, format!("{build}\n")).map_err(io_err(&build_path))?;
    }
    let done = if csv.exists() {
        if !opts.resume {
            return Err(StudyRunError::Refused(format!(
                "{} exists: --resume to continue it, or use another --out",
                csv.display()
            )));
        }
        load_done(&csv)?
    } else {
        let mut f = std::fs::File::create(&csv).map_err(io_err(&csv))?;
        writeln!(f, "{}", csv_header()).map_err(io_err(&csv))?;
        f.sync_data().map_err(io_err(&csv))?;
        BTreeSet::new()
    };
    let n = plan.n_runs();
    let shard_runs: Vec<usize> = (0..n).filter(|&i| in_shard(i, opts.shard)).collect();
    let mut todo: Vec<usize> = shard_runs
        .iter()
        .copied()
        .filter(|i| !done.contains(i))
        .collect();
    let already = shard_runs.len() - todo.len();
    if let Some(l) = opts.limit {
        todo.truncate(l);
    }
    let threads = opts.jobs.unwrap_or_else(rayon::current_num_threads).max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| StudyRunError::Refused(format!("thread pool: {e}")))?;

    // One trajectory per distinct scenario/rate, generated once (they do not depend on the seed).
    let mut keys: Vec<(TrajKey, usize)> = Vec::new();
    for &i in &todo {
        let case = plan.run_id(i).expect("in range").case;
        let k = plan.cases[case].setup.traj_key();
        if !keys.iter().any(|(x, _)| *x == k) {
            keys.push((k, case));
        }
    }
    let trajs: HashMap<TrajKey, Arc<Trajectory>> = pool.install(|| {
        keys.par_iter()
            .map(|(k, case)| plan.trajectory(*case).map(|t| (k.clone(), Arc::new(t))))
            .collect::<Result<_, _>>()
    })?;

    let bar = if opts.progress {
        let b = indicatif::ProgressBar::new(todo.len() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} runs  {per_sec}  elapsed {elapsed}  left ~{eta}",
            )
            .expect("valid template"),
        );
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let file = std::fs::OpenOptions::new()
        .append(true)
        .open(&csv)
        .map_err(io_err(&csv))?;
    let (tx, rx) = std::sync::mpsc::sync_channel::<String>(256);
    let csv_for_writer = csv.clone();
    let bar_w = bar.clone();
    let writer = std::thread::spawn(move || -> Result<usize, StudyRunError> {
        let mut w = std::io::BufWriter::new(file);
        let mut count = 0;
        for line in rx {
            // One complete line per write, flushed at once: an interruption tears at most one.
            w.write_all(line.as_bytes())
                .and_then(|_| w.write_all(b"\n"))
                .and_then(|_| w.flush())
                .map_err(io_err(&csv_for_writer))?;
            count += 1;
            bar_w.inc(1);
        }
        w.get_mut().sync_data().map_err(io_err(&csv_for_writer))?;
        Ok(count)
    });
    pool.install(|| {
        todo.par_iter().for_each_with(tx, |tx, &i| {
            let id = plan.run_id(i).expect("in range");
            let key = plan.cases[id.case].setup.traj_key();
            let r = plan.run(id, &trajs[&key], 0.0);
            // The writer stops only on an I/O error, which it reports below.
            let _ = tx.send(plan.csv_row(&r));
        });
    });
    let ran = writer
        .join()
        .map_err(|_| StudyRunError::Refused("the CSV writer panicked".into()))??;
    bar.finish_and_clear();
    if already + ran == shard_runs.len() {
        sort_rows(&csv)?;
    }
    let wall = t_start.elapsed().as_secs_f64();
    let outcome = StudyOutcome {
        study: plan.study.name.clone(),
        runs_total: n,
        shard: opts.shard.map(|(k, n)| format!("{k}/{n}")),
        runs_in_shard: shard_runs.len(),
        already_done: already,
        ran,
        remaining: shard_runs.len() - already - ran,
        wall_s: wall,
        runs_per_s: ran as f64 / wall.max(1e-9),
        threads,
        peak_rss_kib: super::peak_rss_kib(),
        csv: csv.clone(),
    };
    let meta = out.join(meta_name);
    let text = serde_json::to_string_pretty(&outcome).expect("serializable");
    std::fs::write(&meta, text).map_err(io_err(&meta))?;
    Ok(outcome)
}

/// Rewrites a complete shard's CSV with its rows in run-index order (through a temporary file and a
/// rename: an interruption leaves the old file or the new one, each complete).
fn sort_rows(csv: &Path) -> Result<(), StudyRunError> {
    let text = std::fs::read_to_string(csv).map_err(io_err(csv))?;
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    let mut rows: Vec<(usize, &str)> = Vec::new();
    for l in lines {
        let row = parse_row(l).ok_or_else(|| {
            StudyRunError::Refused(format!(
                "{}: an incomplete row after the run",
                csv.display()
            ))
        })?;
        rows.push((row.index, l));
    }
    rows.sort_by_key(|r| r.0);
    let mut out = String::with_capacity(text.len());
    out.push_str(header);
    out.push('\n');
    for (_, l) in rows {
        out.push_str(l);
        out.push('\n');
    }
    let tmp = csv.with_extension("csv.sorting");
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(out.as_bytes())?;
        f.sync_data()?;
        std::fs::rename(&tmp, csv)
    };
    write().map_err(io_err(csv))
}

/// Every complete row of every `runs*.csv` in `dirs`, deduplicated by run index (two different rows
/// for one index are an error: the shards were not of the same study). Returns the rows in index
/// order and the study of the first directory.
pub fn collect_rows(
    dirs: &[PathBuf],
) -> Result<
    (
        Study,
        String,
        Vec<crate::eval::study::RunRow>,
        Vec<StudyOutcome>,
    ),
    StudyRunError,
> {
    let mut study: Option<(Study, String)> = None;
    let mut rows: std::collections::BTreeMap<usize, crate::eval::study::RunRow> =
        Default::default();
    let mut metas = Vec::new();
    for d in dirs {
        let sp = d.join("study.toml");
        let text = std::fs::read_to_string(&sp).map_err(io_err(&sp))?;
        let s = Study::from_toml(&text)?;
        match &study {
            None => study = Some((s, text)),
            Some((s0, _)) if *s0 != s => {
                return Err(StudyRunError::Refused(format!(
                    "{} holds a different study than {}",
                    d.display(),
                    dirs[0].display()
                )));
            }
            _ => {}
        }
        let mut names: Vec<PathBuf> = std::fs::read_dir(d)
            .map_err(io_err(d))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        names.sort();
        for p in names {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if name.starts_with("runs") && name.ends_with(".csv") {
                let f = std::fs::File::open(&p).map_err(io_err(&p))?;
                let r = std::io::BufReader::new(f);
                for (k, line) in r.lines().enumerate() {
                    let line = line.map_err(io_err(&p))?;
                    if k == 0 {
                        continue;
                    }
                    let Some(row) = parse_row(&line) else {
                        continue;
                    };
                    match rows.get(&row.index) {
                        Some(old) if old.line != row.line => {
                            return Err(StudyRunError::Refused(format!(
                                "run {} differs between shards ({})",
                                row.index,
                                p.display()
                            )));
                        }
                        Some(_) => {}
                        None => {
                            rows.insert(row.index, row);
                        }
                    }
                }
            } else if name.starts_with("meta") && name.ends_with(".json") {
                if let Ok(t) = std::fs::read_to_string(&p) {
                    if let Ok(m) = serde_json::from_str::<StudyOutcome>(&t) {
                        metas.push(m);
                    }
                }
            }
        }
    }
    let (s, text) = study.ok_or_else(|| StudyRunError::Refused("no directory given".into()))?;
    Ok((s, text, rows.into_values().collect(), metas))
}

/// The navfuse version and a CRC-32 of the running executable: two builds of one version differ.
pub fn build_fingerprint() -> String {
    let exe = std::env::current_exe()
        .ok()
        .and_then(|p| std::fs::read(p).ok())
        .map(|b| format!("{:08x}", crc32fast::hash(&b)))
        .unwrap_or_else(|| "unknown-executable".into());
    format!("navfuse {} exe {exe}", env!("CARGO_PKG_VERSION"))
}
