//! Subcommands of the `navfuse` binary.

mod bench;
mod files;
mod replay_cmd;
mod sim_cmd;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(
    name = "navfuse",
    version,
    about = "GNSS/INS navigation: filter, simulator, replay and evaluation"
)]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Cmd,
}

#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Simulate a flight: writes imu.csv, gnss.csv, truth.csv and a matching config.toml.
    Sim {
        /// A built-in scenario name or a scenario TOML file.
        #[arg(long, default_value = "s-turns")]
        scenario: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// IMU errors: mems-mid, mems-consumer, perfect, or a TOML file with an [imu] table.
        #[arg(long)]
        imu: Option<String>,
        /// Truth rows per second (0: every IMU sample).
        #[arg(long, default_value_t = 0.0)]
        truth_rate: f64,
    },
    /// Stream IMU and GNSS logs through the filter as fast as possible.
    Replay {
        #[arg(long)]
        imu: PathBuf,
        #[arg(long)]
        gnss: PathBuf,
        #[arg(long)]
        config: Option<PathBuf>,
        /// Solution CSV to write.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Withhold GNSS: "period=60,length=15,speed=3" or "START:END,…" (absolute seconds).
        #[arg(long)]
        gnss_outages: Option<String>,
        /// A reference/truth file: score the solution against it (and the outage ends).
        #[arg(long)]
        reference: Option<PathBuf>,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
        /// Write every measurement update report (innovation, σ, test ratio, verdict) to this CSV.
        #[arg(long)]
        reports: Option<PathBuf>,
    },
    /// Score a solution against a truth or reference file.
    Compare {
        #[arg(long)]
        solution: PathBuf,
        #[arg(long)]
        truth: PathBuf,
        /// Seconds at the start of the truth not scored.
        #[arg(long, default_value_t = 0.0)]
        skip: f64,
        #[arg(long)]
        json: bool,
    },
    /// The main job on the bundled sample: simulate the sample flight, replay it, print the errors.
    Demo {
        #[arg(long, default_value = "s-turns")]
        scenario: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Where to keep the files (default: a temporary directory).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Measure replay throughput and memory (prints figures; see also `cargo bench`).
    Bench {
        /// Seconds of simulated flight per run.
        #[arg(long, default_value_t = 600.0)]
        seconds: f64,
        /// Repetitions (the median is reported).
        #[arg(long, default_value_t = 5)]
        repeat: usize,
    },
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Sim {
            scenario,
            seed,
            out,
            imu,
            truth_rate,
        } => sim_cmd::sim(&scenario, seed, &out, imu.as_deref(), truth_rate).map(|s| {
            println!("{s}");
        }),
        Cmd::Replay {
            imu,
            gnss,
            config,
            out,
            gnss_outages,
            reference,
            json,
            reports,
        } => replay_cmd::replay(replay_cmd::ReplayArgs {
            imu,
            gnss,
            config,
            out,
            gnss_outages,
            reference,
            json,
            reports,
        }),
        Cmd::Compare {
            solution,
            truth,
            skip,
            json,
        } => replay_cmd::compare(&solution, &truth, skip, json),
        Cmd::Demo {
            scenario,
            seed,
            out,
        } => sim_cmd::demo(&scenario, seed, out),
        Cmd::Bench { seconds, repeat } => bench::bench(seconds, repeat),
    }
}
