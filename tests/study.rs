//! The study runner: reproducibility of single runs, resume after an interruption, sharding, and
//! exploding parameter values.

use navfuse::eval::study::{Study, csv_header, parse_row};
use navfuse::io::study::{StudyOptions, collect_rows, run_study};
use std::path::{Path, PathBuf};

const SMALL: &str = r#"
name = "small"
seeds = 3
methods = ["gsf"]

[[group]]
name = "g"
scenarios = ["s-turns"]
imu = "seed"
filter_model = "central"

[[group.sweep]]
param = "gyro.C"
values = [1.0, 38.0]

[[group.sweep]]
param = "gnss.obs_error_scale"
values = [2.0]
"#;

fn opts(out: &Path) -> StudyOptions {
    StudyOptions {
        out: out.to_path_buf(),
        jobs: Some(2),
        ..Default::default()
    }
}

fn lines(dir: &Path) -> Vec<String> {
    let (_, _, rows, _) = collect_rows(&[dir.to_path_buf()]).unwrap();
    rows.into_iter().map(|r| r.line).collect()
}

#[test]
fn one_run_alone_reproduces_its_row_bit_for_bit() {
    let study = Study::from_toml(SMALL).unwrap();
    let plan = study.plan().unwrap();
    assert_eq!(plan.n_runs(), 4 * 3, "central + 3 sweep values, 3 seeds");
    let dir = tempfile::tempdir().unwrap();
    let o = run_study(SMALL, &plan, &opts(dir.path())).unwrap();
    assert_eq!(o.ran, 12);
    let all = lines(dir.path());
    assert_eq!(all.len(), 12);
    for k in [0, 5, 11] {
        let id = plan.run_id(k).unwrap();
        let traj = plan.trajectory(id.case).unwrap();
        let alone = plan.csv_row(&plan.run(id, &traj, 0.0));
        assert_eq!(alone, all[k], "run {k}");
    }
    // Different seeds give different rows (the test would pass trivially otherwise).
    assert_ne!(all[0], all[1]);
    // A central run is a sane flight.
    let r = parse_row(&all[0]).unwrap();
    let c = navfuse::eval::study::Columns::default();
    assert!(!r.diverged(&c));
    assert!(r.get(&c, "steady_horizontal_m_rms").unwrap() < 1.0);
}

#[test]
fn an_interrupted_study_resumes_without_repeating_or_losing_runs() {
    let study = Study::from_toml(SMALL).unwrap();
    let plan = study.plan().unwrap();
    let whole = tempfile::tempdir().unwrap();
    run_study(SMALL, &plan, &opts(whole.path())).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let mut o = opts(dir.path());
    o.limit = Some(5);
    let first = run_study(SMALL, &plan, &o).unwrap();
    assert_eq!((first.ran, first.remaining), (5, 7));
    // A power cut in the middle of a write leaves a torn line.
    let csv = dir.path().join("runs.csv");
    let mut text = std::fs::read_to_string(&csv).unwrap();
    text.push_str("7,g,s-turns,gyro.C,38.0,gsf,2,0.5,0.0,,123");
    std::fs::write(&csv, text).unwrap();
    // Without --resume the existing results are not touched.
    assert!(run_study(SMALL, &plan, &opts(dir.path())).is_err());
    let mut o = opts(dir.path());
    o.resume = true;
    let second = run_study(SMALL, &plan, &o).unwrap();
    assert_eq!(second.already_done, 5);
    assert_eq!(second.ran, 7);
    let text = std::fs::read_to_string(&csv).unwrap();
    let idx: Vec<usize> = text
        .lines()
        .skip(1)
        .map(|l| parse_row(l).expect("every line complete").index)
        .collect();
    assert_eq!(
        idx,
        (0..12).collect::<Vec<_>>(),
        "each run exactly once, in order"
    );
    assert_eq!(lines(dir.path()), lines(whole.path()));
    // Complete, the file is in run-index order: the interrupted and resumed study and the whole one
    // are the same bytes (another whole run too, whatever the threads' timing).
    let whole_csv = std::fs::read(whole.path().join("runs.csv")).unwrap();
    assert_eq!(std::fs::read(&csv).unwrap(), whole_csv);
    let again = tempfile::tempdir().unwrap();
    run_study(SMALL, &plan, &opts(again.path())).unwrap();
    assert_eq!(
        std::fs::read(again.path().join("runs.csv")).unwrap(),
        whole_csv
    );
    // A different study in the same directory is refused.
    let other = SMALL.replace("seeds = 3", "seeds = 4");
    let p2 = Study::from_toml(&other).unwrap().plan().unwrap();
    assert!(run_study(&other, &p2, &o).is_err());
}

#[test]
fn three_shards_merged_equal_the_unsharded_study() {
    let study = Study::from_toml(SMALL).unwrap();
    let plan = study.plan().unwrap();
    let whole = tempfile::tempdir().unwrap();
    run_study(SMALL, &plan, &opts(whole.path())).unwrap();
    let shards: Vec<tempfile::TempDir> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    let mut ran = 0;
    for (k, d) in shards.iter().enumerate() {
        let mut o = opts(d.path());
        o.shard = Some((k, 3));
        ran += run_study(SMALL, &plan, &o).unwrap().ran;
        assert!(d.path().join(format!("runs-shard-{k}-of-3.csv")).exists());
    }
    assert_eq!(ran, 12);
    let dirs: Vec<PathBuf> = shards.iter().map(|d| d.path().to_path_buf()).collect();
    let (_, _, rows, metas) = collect_rows(&dirs).unwrap();
    assert_eq!(metas.len(), 3);
    let merged: Vec<String> = rows.into_iter().map(|r| r.line).collect();
    assert_eq!(merged, lines(whole.path()));
}

#[test]
fn an_exploding_parameter_value_gives_a_flagged_run_not_a_crash() {
    // The seed's trajectory-2 gyro table: D = 1e8 rad/s of white noise per sample (every sample
    // impossible), and C = 2e4 (a gyro error of radians per second that the filter cannot follow).
    let text = r#"
name = "explode"
seeds = 2
[[group]]
name = "g"
scenarios = ["semicircle"]
imu = "seed"
filter_model = "central"
central = false
[[group.sweep]]
param = "gyro.D"
values = [1e8]
[[group.sweep]]
param = "gyro.C"
values = [2e4]
"#;
    let plan = Study::from_toml(text).unwrap().plan().unwrap();
    let dir = tempfile::tempdir().unwrap();
    run_study(text, &plan, &opts(dir.path())).unwrap();
    let (_, _, rows, _) = collect_rows(&[dir.path().to_path_buf()]).unwrap();
    let c = navfuse::eval::study::Columns::default();
    assert_eq!(rows.len(), 4);
    for r in &rows {
        assert!(r.diverged(&c), "{}", r.line);
        assert!(!r.diverged_reason.is_empty());
        assert!(
            !r.line.contains("NaN") && !r.line.contains("inf"),
            "{}",
            r.line
        );
    }
    let rep = navfuse::eval::report::study_report(&plan.study, plan.n_runs(), &rows, &[], &[]);
    assert!(!rep.md.contains("NaN") && !rep.html.contains("NaN"));
    assert!(rep.md.contains("100 % diverged"), "the ranking says so");
    // AND the summary says why, by reason (the D = 1e8 runs never navigate).
    assert!(
        rep.md.contains("Diverged runs by reason:")
            && rep
                .md
                .contains("with the IMU samples refused as impossible"),
        "{}",
        rep.md.lines().take(8).collect::<Vec<_>>().join("\n")
    );
}

#[test]
fn the_seed_grid_preset_covers_the_seed_design() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/studies/seed-grid.toml");
    let study = Study::from_toml(&std::fs::read_to_string(path).unwrap()).unwrap();
    let plan = study.plan().unwrap();
    // 3 trajectories × (10 parameters × 5 values + 4 GNSS factors) × 31 seeds = 5022, + 3 × 31 central.
    assert_eq!(plan.n_runs(), 5022 + 93);
    for sc in ["s-turns", "semicircle", "straight-steps"] {
        for p in [
            "accel.A", "accel.B", "accel.C", "accel.D", "accel.sP", "gyro.A", "gyro.B", "gyro.C",
            "gyro.D", "gyro.sP",
        ] {
            let n = plan
                .cases
                .iter()
                .filter(|c| c.scenario == sc && c.param == p)
                .count();
            assert_eq!(n, 5, "{sc} {p}");
        }
    }
    let sensor =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/studies/sensor-grades.toml");
    let s = Study::from_toml(&std::fs::read_to_string(sensor).unwrap()).unwrap();
    assert_eq!(s.plan().unwrap().cases.len(), 2 * 4 * 3 * 3);
}

/// The mismatch preset's plan.
fn mismatch_plan() -> navfuse::eval::study::Plan {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/studies/mismatch.toml");
    let study = Study::from_toml(&std::fs::read_to_string(path).unwrap()).unwrap();
    study.plan().unwrap()
}

/// The scores of seeds `seeds` of the mismatch plan's cell `(group, value)`.
fn cell_scores(
    plan: &navfuse::eval::study::Plan,
    group: &str,
    value: &str,
    seeds: &[u64],
) -> Vec<(u64, navfuse::eval::score::RunScore)> {
    let k = plan
        .cases
        .iter()
        .position(|c| c.group == group && c.value == value)
        .unwrap_or_else(|| panic!("{group} {value}"));
    let traj = plan.cases[k].setup.scenario.trajectory().unwrap();
    seeds
        .iter()
        .map(|&seed| {
            let id = navfuse::eval::study::RunId {
                index: 0,
                case: k,
                method: 0,
                seed,
            };
            (seed, plan.run(id, &traj, 0.0).score)
        })
        .collect()
}

#[test]
fn the_mismatch_preset_sets_the_sensor_apart_from_the_filter_and_its_clean_cells_stay_clean() {
    use navfuse::sim::errors::ImuErrorModel;
    let plan = mismatch_plan();
    assert_eq!(plan.cases.len(), 41);
    assert_eq!(plan.n_runs(), 41 * 31);
    let case = |g: &str, v: &str| {
        plan.cases
            .iter()
            .position(|c| c.group == g && c.value == v)
            .unwrap_or_else(|| panic!("{g} {v}"))
    };
    // ×10 white noise: the sensor's ARW is ten times the filter's, its biases the same.
    let c = &plan.cases[case("white-noise", "10.0")].setup;
    let ImuErrorModel::Physical(sim) = c.sim_imu else {
        panic!()
    };
    assert!((sim.gyro_arw[0] / c.filter_imu.gyro_arw[0] - 10.0).abs() < 1e-9);
    assert_eq!(sim.gyro_bias, c.filter_imu.gyro_bias);
    // No IMU spec: the filter gets navfuse's default; vibration: 3 m/s² and 3 °/s.
    let c = &plan.cases[case("no-imu-spec", "")].setup;
    assert_eq!(
        c.filter_imu,
        navfuse::nav::imu_spec::ImuSpec::mems_default()
    );
    let c = &plan.cases[case("vibration", "3.0")].setup;
    assert_eq!(c.vibration.accel_rms_mps2, 3.0);
    assert!((c.vibration.gyro_rms_radps.to_degrees() - 3.0).abs() < 1e-12);
    // Cells the whole study measured clean (31 seeds: no diverged run, no confidently wrong
    // epoch), on 4 seeds each here: ×0.1 and ×10 mismatches, 400 Hz, 5 Hz GNSS (on time, and 0.1 s
    // late with the time-offset state), the lever arm, no IMU spec at all.
    for (g, v) in [
        ("white-noise", "10.0"),
        ("bias-instability", "10.0"),
        ("turn-on-bias", "10.0"),
        ("all-together", "0.1"),
        ("imu-rate", "400.0"),
        ("gnss-rate-latency", "gnss.latency_s=0.0;gnss.rate_hz=5.0"),
        // 0.1 s of untold latency at 5 Hz: every run diverges without the time-offset state (the
        // group gnss-latency-no-time-offset-state); with it, the default, none, converged within
        // 15 s (31 seeds).
        ("gnss-rate-latency", "gnss.latency_s=0.1;gnss.rate_hz=5.0"),
        ("lever-arm-1.5m", ""),
        ("no-imu-spec", ""),
    ] {
        for (seed, s) in cell_scores(&plan, g, v, &[1, 2, 3, 4]) {
            assert!(!s.diverged, "{g} {v} seed {seed}: {}", s.diverged_reason);
            assert_eq!(s.false_confidence_epochs, 0, "{g} {v} seed {seed}");
            assert!(
                s.t_converged_s.is_some_and(|t| t < 80.0),
                "{g} {v} seed {seed}: {:?}",
                s.t_converged_s
            );
        }
    }
}

#[test]
fn the_yaw_bank_floored_at_the_measured_vibration_is_not_confidently_wrong_on_a_shaking_airframe() {
    // The seeds of the mismatch study's vibration cells whose yaw bank, believing the quiet MEMS's
    // noise, converged within a second of the first turn to a heading 6–8° off with a σ under 2°
    // (3 m/s² + 3 °/s seed 10: 160 such epochs; 5 m/s² + 5 °/s seeds 4, 10, 11: 36, 130, 32). With the
    // bank's prediction noise floored at the white noise measured on the stream, and the σ it
    // publishes scaled as at the hand-over, none (all 93 runs of the two cells: 0).
    let plan = mismatch_plan();
    for (v, seeds) in [("3.0", &[10u64][..]), ("5.0", &[4, 10, 11][..])] {
        for (seed, s) in cell_scores(&plan, "vibration", v, seeds) {
            assert!(
                !s.diverged,
                "vibration {v} seed {seed}: {}",
                s.diverged_reason
            );
            assert_eq!(s.false_confidence_epochs, 0, "vibration {v} seed {seed}");
        }
    }
}

#[test]
fn a_slowly_wandering_gnss_position_error_scales_the_position_noise_instead_of_fading_the_heading()
{
    // The mismatch study's correlated GNSS error (Gauss–Markov σ 1 m, τ 60 s on the position, not in
    // its σ): position innovations large and correlated, which the adapter took for an overconfident
    // filter and answered with fading — spreading the receiver's error over the heading. Seeds 2, 3,
    // 4, 10, 12, 18 and 25 lost the heading (yaw RMS 47–97°), 29 was confidently wrong. Now, while
    // the velocity's innovations agree, the position's R is scaled instead: measured, all 31 seeds
    // converged within 10.1 s, steady yaw RMS ≤ 0.114° (these seeds ≤ 0.070°). The position NEES
    // stays far too large (median 452): no R scale makes a filter that averages fixes as independent
    // honest about a correlated error — that needs the error as a state.
    let plan = mismatch_plan();
    for (seed, s) in cell_scores(
        &plan,
        "gnss-correlated-error",
        "",
        &[2, 3, 4, 10, 12, 18, 25, 29],
    ) {
        assert!(!s.diverged, "seed {seed}: {}", s.diverged_reason);
        assert_eq!(s.false_confidence_epochs, 0, "seed {seed}");
        let yaw = s.steady.yaw_deg.map(|e| e.rms).unwrap_or(f64::INFINITY);
        assert!(yaw < 0.09, "seed {seed}: steady yaw RMS {yaw}°");
    }
}

#[test]
fn with_fixes_0_2_s_late_at_10_hz_the_time_offset_state_models_the_turns_from_the_velocity_it_had()
{
    // The mismatch study's 10 Hz cell with 0.2 s of untold latency. While the time-offset state
    // predicted the delayed velocity as v − a·δt with a low-passed over 0.2 s, a hard turn's onset
    // (17 m/s², 33 °/s) was 0.5 m/s off; seeds 1, 4 and 10 converged only after 195 / 135 / 195 s
    // (steady yaw RMS 1.62 / 2.39 / 3.24°, 2–3 divergence inflations each), 12 of 31 runs of the
    // cell within the flight. With the velocity history: 14.4 / 9.6 / 14.2 s, 0.061 / 0.043 /
    // 0.028°, no inflation; all 31 converge. Since the time-offset state starts correlated with the
    // position the fixes set: 0.050 / 0.072 / 0.027° (seed 4 worse, the cell's median steady yaw
    // RMS 0.055 → 0.037°, its mean 0.078 → 0.066°). Limits a little above the measured.
    let plan = mismatch_plan();
    let cell = "gnss.latency_s=0.2;gnss.rate_hz=10.0";
    let limits = [(16.0, 0.06), (12.0, 0.08), (16.0, 0.04)];
    for ((seed, s), (max_t, max_yaw)) in cell_scores(&plan, "gnss-rate-latency", cell, &[1, 4, 10])
        .into_iter()
        .zip(limits)
    {
        assert!(!s.diverged, "seed {seed}: {}", s.diverged_reason);
        assert_eq!(s.divergences, 0, "seed {seed}");
        let t = s.t_converged_s.expect("converges");
        assert!(t < max_t, "seed {seed}: converged at {t} s");
        let yaw = s.steady.yaw_deg.map(|y| y.rms).expect("a steady window");
        assert!(yaw < max_yaw, "seed {seed}: steady yaw RMS {yaw}°");
    }
}

#[test]
fn bad_study_files_are_clear_errors() {
    for (text, needle) in [
        (
            "name = \"x\"\nseeds = 0\n[[group]]\nname=\"g\"\nscenarios=[\"s-turns\"]\n",
            "seeds",
        ),
        (
            "name = \"x\"\nseeds = 1\n[[group]]\nname=\"g\"\nscenarios=[\"nowhere\"]\n",
            "nowhere",
        ),
        (
            "name = \"x\"\nseeds = 1\n[[group]]\nname=\"g\"\nscenarios=[\"s-turns\"]\n[[group.sweep]]\nparam=\"accel.A\"\nvalues=[0.5]\n",
            "state-space",
        ),
        (
            "name = \"x\"\nseeds = 1\n[[group]]\nname=\"g\"\nscenarios=[\"s-turns\"]\n[[group.sweep]]\nparam=\"imu.colour\"\nvalues=[1]\n",
            "imu.colour",
        ),
        (
            "name = \"x\"\nseeds = 1\nmethods=[\"magic\"]\n[[group]]\nname=\"g\"\nscenarios=[\"s-turns\"]\n",
            "magic",
        ),
    ] {
        let e = Study::from_toml(text).and_then(|s| s.plan().map(|_| ()));
        let msg = e.expect_err(text).to_string();
        assert!(msg.contains(needle), "{msg}");
    }
    assert!(csv_header().starts_with("run,group,scenario,param,value,method,seed,"));
}

fn navfuse(args: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_navfuse"));
    c.args(args);
    for k in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_COUNT",
        "SLURM_ARRAY_TASK_MIN",
        "JOB_COMPLETION_INDEX",
        "NAVFUSE_SHARD_COUNT",
    ] {
        c.env_remove(k);
    }
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

fn ok(o: &std::process::Output) {
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn the_command_line_runs_shards_from_batch_engines_and_merges_them_into_a_report() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let f = t.join("small.toml");
    std::fs::write(&f, SMALL).unwrap();
    let f = f.to_str().unwrap();
    let whole = t.join("whole");
    ok(&navfuse(
        &["study", "--config", f, "--out", whole.to_str().unwrap()],
        &[],
    ));
    let md = std::fs::read_to_string(whole.join("report.md")).unwrap();
    assert!(md.contains("Which parameters matter most for heading"));
    assert!(md.contains("figures/box_g_s_turns_gyro_C.svg"));
    assert!(whole.join("figures/box_g_s_turns_gyro_C.svg").exists());
    let html = std::fs::read_to_string(whole.join("report.html")).unwrap();
    assert!(
        html.contains("<svg") && !html.contains("src=\"figures"),
        "self-contained"
    );

    // One run alone, from the command line.
    let o = navfuse(&["study", "--config", f, "--run", "4"], &[]);
    ok(&o);
    let alone = String::from_utf8_lossy(&o.stdout)
        .lines()
        .nth(1)
        .unwrap()
        .to_string();
    assert_eq!(alone, lines(&whole)[4]);
    // … and its trace: a row every 0.1 s with the errors, their σ and the mode.
    let tr = t.join("trace.csv");
    let o = navfuse(
        &[
            "study",
            "--config",
            f,
            "--run",
            "4",
            "--trace",
            tr.to_str().unwrap(),
        ],
        &[],
    );
    ok(&o);
    let text = std::fs::read_to_string(&tr).unwrap();
    let mut rows = text.lines();
    assert_eq!(
        rows.next().unwrap(),
        "t_s,err_n_m,err_e_m,err_d_m,std_n_m,std_e_m,std_d_m,yaw_err_deg,yaw_std_deg,mode"
    );
    let rows: Vec<Vec<&str>> = rows.map(|l| l.split(',').collect()).collect();
    assert!(rows.len() > 100, "{} rows", rows.len());
    let t_of = |r: &Vec<&str>| r[0].parse::<f64>().unwrap();
    for w in rows.windows(2) {
        assert_eq!(w[1].len(), 10);
        let dt = t_of(&w[1]) - t_of(&w[0]);
        assert!((dt - 0.1).abs() < 0.011, "trace step {dt}");
    }
    assert!(rows.iter().any(|r| r[9] == "Nav"), "the run reaches nav");
    // --trace without --run is refused.
    let o = navfuse(
        &["study", "--config", f, "--trace", tr.to_str().unwrap()],
        &[],
    );
    assert!(!o.status.success());

    // Shard 0 by flag, 1 as a Slurm array task (ids 1..3), 2 as a Kubernetes Indexed Job.
    let d: Vec<PathBuf> = (0..3).map(|k| t.join(format!("s{k}"))).collect();
    let ds: Vec<&str> = d.iter().map(|p| p.to_str().unwrap()).collect();
    ok(&navfuse(
        &["study", "--config", f, "--out", ds[0], "--shard", "0/3"],
        &[],
    ));
    ok(&navfuse(
        &["study", "--config", f, "--out", ds[1]],
        &[
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ],
    ));
    ok(&navfuse(
        &["study", "--config", f, "--out", ds[2]],
        &[("JOB_COMPLETION_INDEX", "2"), ("NAVFUSE_SHARD_COUNT", "3")],
    ));
    for (k, p) in d.iter().enumerate() {
        assert!(
            p.join(format!("runs-shard-{k}-of-3.csv")).exists(),
            "shard {k}"
        );
    }
    let merged = t.join("merged");
    ok(&navfuse(
        &[
            "report",
            ds[0],
            ds[1],
            ds[2],
            "--out",
            merged.to_str().unwrap(),
        ],
        &[],
    ));
    let text = std::fs::read_to_string(merged.join("merged.csv")).unwrap();
    let got: Vec<&str> = text.lines().skip(1).collect();
    assert_eq!(got, lines(&whole));
    assert!(merged.join("report.html").exists());
    let o = navfuse(
        &["study", "--config", f, "--out", ds[2]],
        &[("JOB_COMPLETION_INDEX", "2")],
    );
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("NAVFUSE_SHARD_COUNT"));
}

#[test]
fn eval_run_scores_a_real_recording_against_its_reference() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let d = root.join("../shared/data/flights/rtklibexplorer-drive-0708");
    assert!(
        d.join("imu.csv").exists(),
        "the real recordings are missing: expected {} (CI has ../shared beside the repository)",
        d.display()
    );
    let out = tempfile::tempdir().unwrap();
    let s = |p: PathBuf| p.to_str().unwrap().to_string();
    let o = navfuse(
        &[
            "eval",
            "run",
            "--imu",
            &s(d.join("imu.csv")),
            "--gnss",
            &s(d.join("gnss.csv")),
            "--truth",
            &s(d.join("reference.csv")),
            "--config",
            &s(root.join("config/flights/rtklibexplorer-drive-0708.toml")),
            "--out",
            out.path().to_str().unwrap(),
        ],
        &[],
    );
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    let json: String = stdout
        .lines()
        .take_while(|l| !l.starts_with("IMU") && !l.contains("IMU samples"))
        .collect::<Vec<_>>()
        .join("\n");
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["diverged"], false);
    // The reference is the receiver's own RTK track: the aided solution stays within decimetres.
    assert!(
        v["steady"]["horizontal_m"]["rms"].as_f64().unwrap() < 0.3,
        "{v}"
    );
    // It has no attitude: no yaw score, rather than a made-up one.
    assert!(v["steady"]["yaw_deg"].is_null());
    assert!(out.path().join("report.html").exists());
    assert!(out.path().join("figures/map.svg").exists());
}
