//! Subcommands of the `navfuse` binary.

mod bench;
mod bench_faults;
mod calibrate_cmd;
mod calibrate_report;
mod decode_cmd;
mod eval_cmd;
mod files;
mod imu_cmd;
mod node_cmd;
mod pipeline;
mod post_cmd;
mod post_report;
mod replay_cmd;
mod sim_cmd;
mod spill;
mod study_cmd;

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
        /// The heading the written config.toml starts with: "unknown" (aligned in flight, the default) or
        /// "given" (the truth plus an error of σ 5°).
        #[arg(long, default_value = "unknown")]
        heading: String,
    },
    /// The live node: serial IMU and GNSS → fuser → pose and heading over Zenoh, with recording.
    Run {
        /// The node configuration (config/node.toml).
        #[arg(long)]
        config: PathBuf,
        /// Record into this directory instead of `[record] dir` ("" = no recording).
        #[arg(long)]
        record_dir: Option<String>,
    },
    /// Subscribe to a node's poses, headings and health over Zenoh and print them.
    Echo {
        /// Key expression (default navfuse/<node>/**).
        #[arg(long)]
        key: Option<String>,
        /// Node name (default: every node).
        #[arg(long)]
        node: Option<String>,
        #[arg(long)]
        json: bool,
        /// Stop after this many samples.
        #[arg(long)]
        count: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long)]
        timeout: Option<f64>,
        /// Query the node's status instead.
        #[arg(long)]
        status: bool,
        /// A Zenoh json5 configuration (client mode, TLS…).
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
        /// Endpoints to connect to (e.g. tcp/127.0.0.1:7447).
        #[arg(long)]
        connect: Vec<String>,
        #[arg(long)]
        listen: Vec<String>,
        /// Do not look for peers by multicast.
        #[arg(long)]
        no_scouting: bool,
    },
    /// Replay logs: CSV logs through the filter as fast as possible (or onto pseudo-terminals with
    /// --to-pty), or a raw recording of `navfuse run` (--recording) into the fuser, bit-exact with the
    /// live run, or onto pseudo-terminals at the recorded pace.
    Replay {
        #[arg(long, required_unless_present = "recording")]
        imu: Option<PathBuf>,
        #[arg(long, required_unless_present = "recording")]
        gnss: Option<PathBuf>,
        /// A recording file or directory of `navfuse run`.
        #[arg(long, conflicts_with_all = ["imu", "gnss"])]
        recording: Option<PathBuf>,
        /// With --recording: pace the replay at the recorded time.
        #[arg(long)]
        realtime: bool,
        /// Write the sensor bytes onto pseudo-terminals in this directory (links `<port name>`) at the
        /// logged pace, for a `navfuse run` to read like real ports.
        #[arg(long)]
        to_pty: Option<PathBuf>,
        /// With --recording: the poses as postcard frames (u32 LE length + bytes) to this file.
        #[arg(long)]
        poses: Option<PathBuf>,
        /// With --to-pty and CSV logs: GPS week of the logs' times of week.
        #[arg(long, default_value_t = 2381)]
        gps_week: i64,
        /// With --to-pty and CSV logs: receiver protocol to synthesize (ubx or nmea).
        #[arg(long, default_value = "ubx")]
        gnss_format: String,
        /// With --to-pty and CSV logs: speed-up of the pace (1 = real time).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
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
        /// The point the reference describes: the IMU's (a simulator's truth), or the GNSS antenna's
        /// (a reference made by a receiver: the solution is moved by the configured lever arm).
        #[arg(long, value_enum, default_value_t = ReferencePoint::Imu)]
        reference_point: ReferencePoint,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
        /// Write every measurement update report (innovation, σ, test ratio, verdict) to this CSV.
        #[arg(long)]
        reports: Option<PathBuf>,
        /// Parse the IMU log and write the solution on the navigation thread itself (by default
        /// each has a thread of its own; the output is the same).
        #[arg(long)]
        single_thread: bool,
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
    /// Identify the sensors from one recorded flight, with no truth: noise terms and turn-on biases at
    /// rest, white noise in motion, the IMU latency and the GNSS velocity's time of validity; writes a
    /// config whose comments say how each value was obtained.
    Calibrate {
        #[arg(long)]
        imu: PathBuf,
        #[arg(long)]
        gnss: PathBuf,
        /// The config to start from (mounting, lever arm, …); its other keys are kept.
        #[arg(long)]
        config: Option<PathBuf>,
        /// The calibrated config to write.
        #[arg(long)]
        out: PathBuf,
        /// Write an HTML report (plots, innovation statistics before and after) in this directory.
        #[arg(long)]
        report: Option<PathBuf>,
        /// How far the base's lever arm may be off, per axis [m]: the initial σ of the filter's
        /// lever-arm states in the refinement pass.
        #[arg(long, default_value_t = 1.0)]
        lever_arm_sigma: f64,
        /// A vehicle without sideslip (a car, a boat at speed; not a helicopter): also write the
        /// mounting's yaw and pitch, from the direction of the velocity in the body frame on straight
        /// stretches faster than 5 m/s.
        #[arg(long)]
        mounting_from_course: bool,
    },
    /// Post-process a flight: the forward filter, then a Rauch–Tung–Striebel backward pass; writes
    /// forward.csv, smoothed.csv, trajectory.sbet and trajectory.smrmsg into --out.
    Post {
        #[arg(long, required_unless_present = "recording")]
        imu: Option<PathBuf>,
        #[arg(long, required_unless_present = "recording")]
        gnss: Option<PathBuf>,
        /// A recording file or directory of `navfuse run` instead of --imu/--gnss (its own config).
        #[arg(long, conflicts_with_all = ["imu", "gnss", "config"])]
        recording: Option<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Withhold GNSS in windows, as `navfuse replay` (e.g. period=60,length=15,speed=3).
        #[arg(long)]
        gnss_outages: Option<String>,
        /// Score the forward and smoothed solutions against this reference.
        #[arg(long)]
        reference: Option<PathBuf>,
        /// The point the reference describes (as `navfuse replay`).
        #[arg(long, value_enum, default_value_t = ReferencePoint::Imu)]
        reference_point: ReferencePoint,
        /// Rows per second written (0: every IMU sample; default: the config's output.rate_hz).
        #[arg(long)]
        rate: Option<f64>,
    },
    /// IMU tools: `allan` (noise identification from a static record).
    Imu {
        #[command(subcommand)]
        cmd: ImuCmd,
    },
    /// Evaluations on simulated flights.
    Eval {
        #[command(subcommand)]
        what: EvalCmd,
    },
    /// Run a Monte Carlo study (scenarios × parameter sweeps × methods × seeds) and write its report.
    Study {
        /// The study file (config/studies/*.toml).
        #[arg(long)]
        config: PathBuf,
        /// Output directory (default out/<study name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Run one slice K/N (0-based) of the runs; also from SLURM_ARRAY_TASK_ID/COUNT or
        /// JOB_COMPLETION_INDEX + NAVFUSE_SHARD_COUNT.
        #[arg(long)]
        shard: Option<String>,
        /// Continue an interrupted study in --out.
        #[arg(long)]
        resume: bool,
        /// Stop after this many runs (continue with --resume).
        #[arg(long)]
        limit: Option<usize>,
        /// Do not write the report at the end.
        #[arg(long)]
        no_report: bool,
        /// Run only run number K and print its CSV row (for reproducing one run).
        #[arg(long)]
        run: Option<usize>,
        /// With --run: write that run's trace (every 0.1 s: position error and σ, yaw error and
        /// σ, mode) to this CSV.
        #[arg(long, requires = "run")]
        trace: Option<PathBuf>,
    },
    /// Turn a raw receiver or IMU log into the CSV of FORMATS.md (GNSS: time of validity as GPS
    /// seconds of week), printing what was decoded, skipped and rejected.
    Decode {
        file: PathBuf,
        /// auto (NMEA + UBX + GREIS mixed), nmea, ubx, greis; or an IMU protocol: std, xsens, navfuse.
        #[arg(long, default_value = "auto")]
        protocol: String,
        /// CSV to write (default: stdout).
        #[arg(long)]
        out: Option<PathBuf>,
        /// UTC date (YYYY-MM-DD) for NMEA streams that carry no date (no RMC/ZDA).
        #[arg(long)]
        date: Option<String>,
        /// Unit of the .std angle increments (× 0.1): arcsec, urad, mdeg.
        #[arg(long, default_value = "arcsec")]
        std_angle_unit: String,
        /// Also write receiver-blended (u-blox HNR) solutions.
        #[arg(long)]
        include_blended: bool,
        /// Horizontal velocity σ written where the receiver gives none (NMEA) [m/s].
        #[arg(long, default_value_t = 0.1)]
        vel_std: f64,
    },
    /// Merge study outputs (e.g. shards) and write report.md / report.html.
    Report {
        /// Study output directories.
        dirs: Vec<PathBuf>,
        /// Where to write the report (default: the first directory).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Measure replay throughput and memory (prints figures; see also `cargo bench`).
    Bench {
        /// `replay` (default: the filter and CSV replay throughput, memory) or `node` (the live node
        /// on pseudo-terminals: latency from the last IMU byte written to the pose received over
        /// Zenoh, CPU and memory).
        #[arg(default_value = "replay")]
        what: String,
        /// Seconds of simulated flight per run (replay; default 600) or of the node run (default 60).
        #[arg(long)]
        seconds: Option<f64>,
        /// Repetitions (the median is reported).
        #[arg(long, default_value_t = 5)]
        repeat: usize,
        /// With `node`: a 420 s flight through a scripted sequence of installation faults, and the
        /// table of detection and recovery times, poses lost and wrong `nav` poses.
        #[arg(long)]
        faults: bool,
        /// With `--faults`: a 180 s flight with one fault of each family (the test suite's).
        #[arg(long)]
        quick: bool,
        /// With `--faults`: also write the table as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

/// The point of the body a reference trajectory describes.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReferencePoint {
    Imu,
    Antenna,
}

impl ReferencePoint {
    /// The body-frame offset [m] from the IMU to score at, for a configuration.
    pub fn offset_b(self, cfg: &navfuse::config::Config) -> Option<nalgebra::Vector3<f64>> {
        match self {
            ReferencePoint::Imu => None,
            ReferencePoint::Antenna => Some(nalgebra::Vector3::from(cfg.gnss.lever_arm_b_m)),
        }
    }
}

#[derive(Subcommand, Debug)]
pub enum ImuCmd {
    /// Overlapping Allan deviation per gyro and accelerometer axis over a static stretch (octave τ,
    /// ±1σ), the noise terms read off it, and the `[imu]` table the filter reads (DIR/imu.toml).
    Allan {
        /// IMU log (the IMU CSV of FORMATS.md: rates or increments).
        #[arg(long)]
        imu: PathBuf,
        /// The static stretch: from this time [s of the log] …
        #[arg(long)]
        from: Option<f64>,
        /// … to this one.
        #[arg(long)]
        to: Option<f64>,
        /// Write allan.csv, allan.svg and imu.toml here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Subcommand, Debug)]
pub enum EvalCmd {
    /// Replay one flight's logs and score it against its truth/reference, with a report.
    Run {
        #[arg(long)]
        imu: PathBuf,
        #[arg(long)]
        gnss: PathBuf,
        /// Truth or reference in the solution/truth CSV format.
        #[arg(long)]
        truth: PathBuf,
        #[arg(long)]
        config: Option<PathBuf>,
        /// Directory for report.md, report.html and figures/.
        #[arg(long, default_value = "out/eval-run")]
        out: PathBuf,
    },
    /// Heading convergence from an unknown heading: many seeds, initial error uniform in ±180°.
    Heading {
        #[arg(long, default_value = "s-turns")]
        scenario: String,
        #[arg(long, default_value_t = 31)]
        seeds: u64,
        /// mid (gyro ARW 0.15 °/√h, 3 °/h) or consumer (0.75 °/√h, 10 °/h).
        #[arg(long, default_value = "mid")]
        imu_grade: String,
        /// gsf (default) or sincos (the seed study's filter).
        #[arg(long, default_value = "gsf")]
        method: String,
        /// Number of yaw hypotheses of the GSF bank.
        #[arg(long)]
        hypotheses: Option<usize>,
        /// A config whose [align] table is used.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Allowed latency after the first turn or acceleration [s] (10 mid, 120 consumer).
        #[arg(long)]
        within: Option<f64>,
        #[arg(long)]
        json: bool,
        /// Write an SVG of the yaw error of every seed.
        #[arg(long)]
        plot: Option<PathBuf>,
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
            heading,
        } => sim_cmd::sim(&scenario, seed, &out, imu.as_deref(), truth_rate, &heading).map(|s| {
            println!("{s}");
        }),
        Cmd::Run { config, record_dir } => node_cmd::run(&config, record_dir),
        Cmd::Echo {
            key,
            node,
            json,
            count,
            timeout,
            status,
            zenoh_config,
            connect,
            listen,
            no_scouting,
        } => node_cmd::echo(node_cmd::EchoArgs {
            key,
            node,
            json,
            count,
            status,
            zenoh_config,
            connect,
            listen,
            no_scouting,
            timeout_s: timeout,
        }),
        Cmd::Replay {
            imu,
            gnss,
            recording,
            realtime,
            to_pty,
            poses,
            gps_week,
            gnss_format,
            speed,
            config,
            out,
            gnss_outages,
            reference,
            reference_point,
            json,
            reports,
            single_thread,
        } => match (recording, imu, gnss, to_pty) {
            (Some(recording), _, _, to_pty) => {
                node_cmd::replay_recording(node_cmd::RecordingArgs {
                    recording,
                    realtime,
                    to_pty,
                    out,
                    poses,
                })
            }
            (None, Some(imu), Some(gnss), Some(to_pty)) => {
                node_cmd::replay_csv_to_pty(node_cmd::CsvPtyArgs {
                    imu,
                    gnss,
                    to_pty,
                    gps_week,
                    gnss_format,
                    speed,
                })
            }
            (None, Some(imu), Some(gnss), None) => replay_cmd::replay(replay_cmd::ReplayArgs {
                imu,
                gnss,
                config,
                out,
                gnss_outages,
                reference,
                reference_point,
                json,
                reports,
                single_thread,
            }),
            _ => Err(anyhow::anyhow!(
                "replay needs --imu and --gnss, or --recording"
            )),
        },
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
        Cmd::Bench {
            what,
            seconds,
            repeat,
            faults,
            quick,
            json,
        } => match what.as_str() {
            "node" if faults => bench_faults::bench_node_faults(quick, json.as_deref()),
            _ if faults => Err(anyhow::anyhow!("--faults goes with `bench node`")),
            "replay" => bench::bench(seconds.unwrap_or(600.0), repeat),
            "node" => bench::bench_node(seconds.unwrap_or(60.0)),
            w => Err(anyhow::anyhow!("bench {w:?}: replay or node")),
        },
        Cmd::Study {
            config,
            out,
            jobs,
            shard,
            resume,
            limit,
            no_report,
            run,
            trace,
        } => study_cmd::study(study_cmd::StudyArgs {
            config,
            out,
            jobs,
            shard,
            resume,
            limit,
            no_report,
            run,
            trace,
        }),
        Cmd::Report { dirs, out } => study_cmd::report(&dirs, out),
        Cmd::Post {
            imu,
            gnss,
            recording,
            config,
            out,
            gnss_outages,
            reference,
            reference_point,
            rate,
        } => post_cmd::run(post_cmd::PostArgs {
            imu,
            gnss,
            recording,
            config,
            out,
            gnss_outages,
            reference,
            reference_point,
            rate_hz: rate,
        }),
        Cmd::Calibrate {
            imu,
            gnss,
            config,
            out,
            report,
            lever_arm_sigma,
            mounting_from_course,
        } => calibrate_cmd::run(calibrate_cmd::CalibrateArgs {
            imu,
            gnss,
            config,
            out,
            report,
            lever_arm_sigma_m: lever_arm_sigma,
            mounting_from_course,
        }),
        Cmd::Imu {
            cmd: ImuCmd::Allan { imu, from, to, out },
        } => imu_cmd::allan(imu_cmd::AllanArgs { imu, from, to, out }),
        Cmd::Decode {
            file,
            protocol,
            out,
            date,
            std_angle_unit,
            include_blended,
            vel_std,
        } => decode_cmd::decode(decode_cmd::DecodeArgs {
            file,
            protocol,
            out,
            date,
            std_angle_unit,
            include_blended,
            default_vel_std_mps: vel_std,
        }),
        Cmd::Eval {
            what:
                EvalCmd::Run {
                    imu,
                    gnss,
                    truth,
                    config,
                    out,
                },
        } => study_cmd::eval_run(study_cmd::EvalRunArgs {
            imu,
            gnss,
            truth,
            config,
            out,
        }),
        Cmd::Eval {
            what:
                EvalCmd::Heading {
                    scenario,
                    seeds,
                    imu_grade,
                    method,
                    hypotheses,
                    config,
                    within,
                    json,
                    plot,
                },
        } => eval_cmd::heading(eval_cmd::HeadingArgs {
            scenario,
            seeds,
            imu_grade,
            method,
            hypotheses,
            config,
            within_s: within,
            json,
            plot,
        }),
    }
}
