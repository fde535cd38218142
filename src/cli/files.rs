//! Opening log files with errors that name the file.

use anyhow::Context;
use navfuse::eval::compare::Truth;
use navfuse::sensors::logs::NavLogReader;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

pub fn open(path: &Path) -> anyhow::Result<BufReader<File>> {
    let f = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    Ok(BufReader::with_capacity(1 << 16, f))
}

pub fn create(path: &Path) -> anyhow::Result<std::io::BufWriter<File>> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create directory {}", dir.display()))?;
        }
    }
    let f = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    Ok(std::io::BufWriter::with_capacity(1 << 16, f))
}

/// Reads a whole truth/reference file; malformed rows are skipped and counted.
pub fn read_truth(path: &Path) -> anyhow::Result<(Truth, u64)> {
    let r =
        NavLogReader::new(open(path)?).with_context(|| format!("reading {}", path.display()))?;
    let mut recs = Vec::new();
    let mut bad = 0;
    for rec in r {
        match rec {
            Ok(x) => recs.push(x),
            Err(e) => {
                bad += 1;
                if bad <= 3 {
                    eprintln!("{}: {e} (row skipped)", path.display());
                }
            }
        }
    }
    if recs.is_empty() {
        anyhow::bail!("{}: no usable rows", path.display());
    }
    Ok((Truth::new(recs), bad))
}

pub use navfuse::io::peak_rss_kib;
