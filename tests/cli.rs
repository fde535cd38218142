//! The `navfuse` binary end to end: simulate, replay, compare; bad input; determinism.

use std::path::Path;
use std::process::Command;

fn navfuse(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_navfuse"))
        .args(args)
        .output()
        .expect("run navfuse")
}

fn p(dir: &Path, f: &str) -> String {
    dir.join(f).to_string_lossy().into_owned()
}

/// `navfuse replay` of the simulated flight in `dir` with its config file `config`, and `extra`.
fn replay_sim(dir: &Path, config: &str, extra: &[&str]) -> std::process::Output {
    let (imu, gnss, cfg) = (p(dir, "imu.csv"), p(dir, "gnss.csv"), p(dir, config));
    let mut args = vec!["replay", "--imu", &imu, "--gnss", &gnss, "--config", &cfg];
    args.extend_from_slice(extra);
    navfuse(&args)
}

/// `navfuse sim` of a built-in scenario into `dir`, which must succeed.
fn sim(dir: &Path, scenario: &str, seed: &str) {
    let o = navfuse(&[
        "sim",
        "--scenario",
        scenario,
        "--seed",
        seed,
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn sim_replay_compare_and_determinism() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    sim(d, "straight-steps", "3");
    for f in ["imu.csv", "gnss.csv", "truth.csv", "config.toml"] {
        assert!(d.join(f).exists(), "{f}");
    }
    let replay_with = |out: &str, extra: &[&str]| {
        let (imu, gnss, cfg, out, truth) = (
            p(d, "imu.csv"),
            p(d, "gnss.csv"),
            p(d, "config.toml"),
            p(d, out),
            p(d, "truth.csv"),
        );
        let mut args = vec![
            "replay",
            "--imu",
            &imu,
            "--gnss",
            &gnss,
            "--config",
            &cfg,
            "--out",
            &out,
            "--reference",
            &truth,
            "--json",
        ];
        args.extend_from_slice(extra);
        navfuse(&args)
    };
    let replay = |out: &str| replay_with(out, &[]);
    let o = replay("sol1.csv");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["summary"]["non_finite_solutions"], 0);
    assert!(v["errors"]["horizontal_m"]["rms"].as_f64().unwrap() < 0.5);
    // `navfuse sim` starts the heading unknown: the replay aligns it in flight.
    assert!(v["modes"]["first_aligned_s"].as_f64().is_some(), "{v}");
    assert!(v["errors_aligned"]["yaw_deg"]["rms"].as_f64().unwrap() < 0.5);
    // The same inputs give bit-identical outputs, with the IMU parsed and the solution written on
    // threads of their own (the default) or all on one thread.
    assert!(replay("sol2.csv").status.success());
    assert!(
        replay_with("sol3.csv", &["--single-thread"])
            .status
            .success()
    );
    let sol1 = std::fs::read(d.join("sol1.csv")).unwrap();
    assert!(sol1.len() > 100_000);
    assert_eq!(sol1, std::fs::read(d.join("sol2.csv")).unwrap());
    assert_eq!(sol1, std::fs::read(d.join("sol3.csv")).unwrap());
    // A full disk is a clear error from the writer's thread, not a panic or a silent loss.
    if Path::new("/dev/full").exists() {
        let o = replay_sim(d, "config.toml", &["--out", "/dev/full"]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success());
        assert!(err.contains("writing the solution"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let o = navfuse(&[
        "compare",
        "--solution",
        &p(d, "sol1.csv"),
        "--truth",
        &p(d, "truth.csv"),
        "--skip",
        "60",
    ]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("horizontal") && text.contains("within 3σ yaw"),
        "{text}"
    );
}

#[test]
fn malformed_rows_are_reported_with_their_line_and_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    assert!(
        navfuse(&["sim", "--scenario", "s-turns", "--out", d.to_str().unwrap()])
            .status
            .success()
    );
    // Corrupt two IMU rows and one GNSS row.
    let imu = std::fs::read_to_string(d.join("imu.csv")).unwrap();
    let mut lines: Vec<String> = imu.lines().map(String::from).collect();
    lines[100] = "this is not a number,1,2".into();
    lines[200] = lines[200].replace(',', ",x");
    std::fs::write(d.join("imu.csv"), lines.join("\n") + "\n").unwrap();
    let gnss = std::fs::read_to_string(d.join("gnss.csv")).unwrap();
    let mut g: Vec<String> = gnss.lines().map(String::from).collect();
    g[50] = "1.0,nan,2,3,,,,,,,,,".into();
    std::fs::write(d.join("gnss.csv"), g.join("\n") + "\n").unwrap();
    let o = navfuse(&[
        "replay",
        "--imu",
        &p(d, "imu.csv"),
        "--gnss",
        &p(d, "gnss.csv"),
        "--config",
        &p(d, "config.toml"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("malformed rows IMU 2 GNSS 1"), "{text}");
    assert!(
        text.contains("line 101") && text.contains("line 201"),
        "{text}"
    );
    assert!(text.contains("(0 non-finite)"), "{text}");
}

#[test]
fn missing_files_and_bad_configs_are_clear_errors() {
    let o = navfuse(&[
        "replay",
        "--imu",
        "/nonexistent/imu.csv",
        "--gnss",
        "/nonexistent/gnss.csv",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/imu.csv"));
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[filter]\nstates = 16\n").unwrap();
    let o = navfuse(&[
        "replay",
        "--imu",
        "a",
        "--gnss",
        "b",
        "--config",
        cfg.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("filter.states"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = navfuse(&[
        "sim",
        "--scenario",
        "no-such-flight",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("s-turns"));
    let o = navfuse(&[
        "sim",
        "--heading",
        "sideways",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--heading"));
}

#[test]
fn decode_turns_receiver_logs_into_the_gnss_csv() {
    let logs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/gpsd-logs");
    assert!(
        logs.exists(),
        "the gpsd logs are missing: expected {}",
        logs.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("g.csv");
    let o = navfuse(&[
        "decode",
        &p(&logs, "greis-binary.log"),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("44 fixes written"));
    // The CSV reads back as GNSS fixes on GPS time of week, with ECEF-derived velocity and SG σ.
    let fixes: Vec<_> = navfuse::sensors::logs::GnssLogReader::new(std::io::BufReader::new(
        std::fs::File::open(&out).unwrap(),
    ))
    .unwrap()
    .map(|r| r.unwrap())
    .collect();
    assert_eq!(fixes.len(), 44);
    assert!(
        fixes
            .iter()
            .all(|f| f.pos.is_some() && f.v_n.is_some() && f.std_pos_ned_m.is_some())
    );
    assert!(
        fixes
            .windows(2)
            .all(|w| (w[1].t_s - w[0].t_s - 0.25).abs() < 1e-6),
        "4 Hz epochs"
    );
    let o = navfuse(&["decode", &p(&logs, "garmin15x.log"), "--protocol", "sirf"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--protocol"));
}

#[test]
fn the_reports_csv_carries_the_adaptation_in_force() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    sim(d, "s-turns", "2");
    let o = replay_sim(
        d,
        "config.toml",
        &["--reports", &p(d, "reports.csv"), "--json"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(d.join("reports.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        &header[12..],
        ["fading", "r_scale_pos", "r_scale_vel", "q_scale_gyro"]
    );
    let mut rows = 0;
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f.len(), header.len(), "{l}");
        for v in &f[12..] {
            let x: f64 = v.parse().unwrap();
            assert!((1.0..=100.0).contains(&x), "{l}");
        }
        rows += 1;
    }
    assert!(rows > 1000, "{rows}");
    // The replay's JSON carries the same, and the timing in use (no latency in a simulated flight).
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["noise_scales"]["fading"].as_f64().is_some(), "{v}");
    let lat = v["imu_latency_s"].as_f64().unwrap();
    assert!(lat.abs() < 0.01, "{lat}");
    assert!(v["velocity_time_offset_s"].as_f64().unwrap().abs() < 0.01);
}

#[test]
fn imu_allan_finds_the_noise_of_a_static_record_and_writes_the_imu_table() {
    // GIVEN one hour of a static IMU at 100 Hz with white noise of ARW 0.3 °/√h and VRW
    // 0.1 m/s/√h (densities 8.73e-5 rad/√s and 1.67e-3 m/s/√s), Earth's gravity on z,
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (arw, vrw, dt): (f64, f64, f64) = (0.3f64.to_radians() / 60.0, 0.1 / 60.0, 0.01);
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let mut g = |s: f64| -> f64 {
        let x: f64 = StandardNormal.sample(&mut r);
        x * s / dt.sqrt()
    };
    let mut csv = String::from(
        "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,acc_x_mps2,acc_y_mps2,acc_z_mps2\n",
    );
    for k in 0..360_000 {
        let row = [g(arw), g(arw), g(arw), g(vrw), g(vrw), -9.81 + g(vrw)];
        csv.push_str(&format!(
            "{:.2},{:.9e},{:.9e},{:.9e},{:.9e},{:.9e},{:.9e}\n",
            k as f64 * dt,
            row[0],
            row[1],
            row[2],
            row[3],
            row[4],
            row[5]
        ));
    }
    std::fs::write(d.join("imu.csv"), csv).unwrap();
    // WHEN `navfuse imu allan` reads it,
    let o = navfuse(&[
        "imu",
        "allan",
        "--imu",
        &p(d, "imu.csv"),
        "--out",
        &p(d, "allan"),
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    println!("{out}");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // THEN the [imu] table it writes has the random walks back within 1.5 % (measured: 0.3000–0.3008
    // °/√h, 0.0999–0.1001 m/s/√h; 0.2988–0.3007 and 0.0996–0.1002 with the slope-region reading),
    let t: toml::Table =
        toml::from_str(&std::fs::read_to_string(d.join("allan/imu.toml")).unwrap()).unwrap();
    let imu = t["imu"].as_table().unwrap();
    for (key, want) in [
        ("gyro_arw_deg_per_sqrt_h", 0.3),
        ("accel_vrw_mps_per_sqrt_h", 0.1),
    ] {
        let v = imu[key].as_array().unwrap();
        for x in v {
            let x = x.as_float().unwrap();
            assert!((x / want - 1.0).abs() < 0.015, "{key}: {x} vs {want}");
        }
    }
    // white noise has no flat minimum nor a +½ slope: nothing is made up,
    assert!(
        !imu.contains_key("gyro_bias_instability_deg_per_h"),
        "{imu:?}"
    );
    assert!(!imu.contains_key("gyro_bias_rw_deg_per_h_per_sqrt_h"));
    // and the plot and the table are there; an empty stretch is a clear error.
    assert!(
        std::fs::read_to_string(d.join("allan/allan.svg"))
            .unwrap()
            .contains("<svg")
    );
    assert!(
        std::fs::read_to_string(d.join("allan/allan.csv"))
            .unwrap()
            .lines()
            .count()
            > 15
    );
    let o = navfuse(&["imu", "allan", "--imu", &p(d, "imu.csv"), "--from", "5000"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("needs a long static record"));
}

/// Our overlapping Allan deviation against the Python `allantools` package (`oadev`) on the same
/// log, at every τ up to the 256 samples where ours uses every sample (beyond it ours runs on
/// decimated integrals, documented in src/eval/allan.rs). Optional tool: skipped with a message
/// unless NAVFUSE_REQUIRE_OPTIONAL is set (.ci/run installs allantools).
#[test]
fn imu_allan_equals_allantools_oadev_where_both_use_every_sample() {
    let has = Command::new("python3")
        .args(["-c", "import allantools, numpy"])
        .status()
        .is_ok_and(|s| s.success());
    if !has {
        let msg = "SKIPPED imu_allan_equals_allantools_oadev_where_both_use_every_sample: python3 with \
                   allantools is not installed (pip install allantools; .ci/run installs it)";
        assert!(
            std::env::var_os("NAVFUSE_REQUIRE_OPTIONAL").is_none(),
            "{msg}, and NAVFUSE_REQUIRE_OPTIONAL is set"
        );
        eprintln!("{msg}");
        return;
    }
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 20 000 samples at 100 Hz: white noise plus a random walk on gyro x.
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let mut csv = String::from(
        "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,acc_x_mps2,acc_y_mps2,acc_z_mps2\n",
    );
    let mut rw = 0.0;
    for k in 0..20_000 {
        let w: f64 = StandardNormal.sample(&mut r);
        let v: f64 = StandardNormal.sample(&mut r);
        rw += 1e-5 * v;
        csv.push_str(&format!(
            "{:.2},{:.9e},0,0,0,0,-9.81\n",
            k as f64 * 0.01,
            1e-3 * w + rw
        ));
    }
    std::fs::write(d.join("imu.csv"), csv).unwrap();
    let o = navfuse(&[
        "imu",
        "allan",
        "--imu",
        &p(d, "imu.csv"),
        "--out",
        &p(d, "a"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Ours: τ and gyro x [°/h] → rad/s.
    let to_rad = std::f64::consts::PI / 180.0 / 3600.0;
    let ours: Vec<(f64, f64)> = std::fs::read_to_string(d.join("a/allan.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (f[0], f[1] * to_rad)
        })
        .filter(|(tau, _)| *tau <= 2.56 + 1e-9)
        .collect();
    assert_eq!(ours.len(), 9, "τ = 0.01 … 2.56 s");
    // allantools on the same rates: a rate row holds until the next one, so the last row starts
    // no interval (as the log reader builds increments).
    let taus: Vec<String> = ours.iter().map(|(t, _)| format!("{t}")).collect();
    let script = format!(
        "import allantools, numpy\n\
         d = numpy.loadtxt({:?}, delimiter=',', skiprows=1)[:-1, 1]\n\
         t, a, e, n = allantools.oadev(d, rate=100.0, data_type='freq', taus=[{}])\n\
         print(' '.join(repr(float(x)) for x in a))\n",
        p(d, "imu.csv"),
        taus.join(",")
    );
    let o = Command::new("python3")
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let theirs: Vec<f64> = String::from_utf8_lossy(&o.stdout)
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    assert_eq!(theirs.len(), ours.len());
    for ((tau, a), b) in ours.iter().zip(&theirs) {
        let rel = (a / b - 1.0).abs();
        println!("τ {tau:6.2} s: ours {a:.12e}, allantools {b:.12e}, relative {rel:.1e}");
        assert!(rel < 1e-9, "τ {tau}: {a} vs {b}");
    }
}

#[test]
fn post_smooths_a_30_s_outage_in_a_turn_to_a_fraction_of_the_forward_drift() {
    // s-turns, mid-grade MEMS, heading unknown at start, GNSS withheld 70–100 s (the first turn
    // starts at 74.6 s). Measured on seeds 1–3: forward 3.37 / 1.85 / 1.19 m, smoothed 0.112 /
    // 0.094 / 0.054 m (largest horizontal error inside the window); 100 % of smoothed epochs within
    // 3σ; smoothed yaw RMS over every solution, the alignment included (second pass from the
    // carried-back heading), 0.045 / 0.016 / 0.014° (forward 6.4 / 3.3 / 6.1°).
    for seed in ["1", "2", "3"] {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        sim(d, "s-turns", seed);
        // `navfuse post` on the simulated flight's files, with `extra` arguments.
        let post = |extra: &[&str]| {
            let (cfg, imu, gnss) = (p(d, "config.toml"), p(d, "imu.csv"), p(d, "gnss.csv"));
            let mut args = vec!["post", "--config", &cfg, "--imu", &imu, "--gnss", &gnss];
            args.extend_from_slice(extra);
            navfuse(&args)
        };
        let o = post(&[
            "--reference",
            &p(d, "truth.csv"),
            "--gnss-outages",
            "70:100",
            "--out",
            &p(d, "post"),
        ]);
        let out = String::from_utf8_lossy(&o.stdout).to_string();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let line = out
            .lines()
            .find(|l| l.trim_start().starts_with("70.000"))
            .unwrap_or_else(|| panic!("no window line in {out}"));
        let nums: Vec<f64> = line
            .split_whitespace()
            .filter_map(|w| w.trim_end_matches([':', ',']).parse::<f64>().ok())
            .collect();
        // [70, 100, forward, smoothed] (the "–" and units are not numbers)
        let (fwd, sm) = (nums[2], nums[3]);
        println!("seed {seed}: forward {fwd} m, smoothed {sm} m");
        assert!(sm < 0.15, "seed {seed}: smoothed {sm} m");
        assert!(
            sm < fwd / 3.0,
            "seed {seed}: smoothed {sm} vs forward {fwd}"
        );
        let s3 = out.lines().find(|l| l.contains("within 3σ")).unwrap();
        assert!(s3.contains("100.0 %") || s3.contains(" 99."), "{s3}");
        let e = out
            .lines()
            .find(|l| l.starts_with("errors against"))
            .unwrap();
        let sm_part = &e[e.find("smoothed").unwrap()..];
        let yaw: f64 = sm_part[sm_part.find("yaw RMS").unwrap() + 7..]
            .trim_start()
            .trim_end_matches('°')
            .parse()
            .unwrap();
        println!("seed {seed}: smoothed yaw RMS {yaw}°");
        assert!(yaw < 0.06, "seed {seed}: smoothed yaw RMS {yaw}°");
        if seed == "1" {
            // Decimated output: 2 rows per second of the 309 s the smoothed solution covers.
            let o = post(&["--rate", "2", "--out", &p(d, "post2")]);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let rows = std::fs::read_to_string(d.join("post2/smoothed.csv"))
                .unwrap()
                .lines()
                .count()
                - 1;
            println!("--rate 2: {rows} rows");
            assert!((600..=630).contains(&rows), "{rows} rows at 2 Hz");
            let sbet = std::fs::metadata(d.join("post2/trajectory.sbet"))
                .unwrap()
                .len();
            assert_eq!(sbet, rows as u64 * 136);
            // The scratch copies of the IMU log and of each pass's solutions are gone.
            for out in ["post", "post2"] {
                let left: Vec<_> = std::fs::read_dir(d.join(out))
                    .unwrap()
                    .filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.ends_with(".spill"))
                    .collect();
                assert!(left.is_empty(), "{out}: scratch files left: {left:?}");
            }
        }
    }
}

#[test]
fn the_calibration_states_add_their_columns_to_the_solution_and_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    sim(d, "s-turns", "4");
    let mut cfg: toml::Table = std::fs::read_to_string(d.join("config.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let filter = cfg
        .entry("filter")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .unwrap();
    filter.insert("time_offset_state".into(), true.into());
    filter.insert("lever_arm_state".into(), true.into());
    std::fs::write(d.join("calib.toml"), cfg.to_string()).unwrap();
    let o = replay_sim(d, "calib.toml", &["--out", &p(d, "sol.csv"), "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(d.join("sol.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let calib = navfuse::sensors::logs::SOLUTION_CALIB_COLUMNS
        .split(',')
        .collect::<Vec<_>>();
    assert_eq!(&header[header.len() - 8..], &calib[..]);
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.iter().all(|r| r.len() == header.len()));
    // Empty while aligning, numbers once the filter runs; the simulated receiver is on time and the
    // lever arm as told (0), so the estimates stay near 0 with a σ below their initial one.
    let mode = header.iter().position(|h| *h == "mode").unwrap();
    let k = header.len() - 8;
    assert!(rows.iter().any(|r| r[mode] == "align" && r[k].is_empty()));
    let last = rows.last().unwrap();
    let v = |i: usize| last[k + i].parse::<f64>().unwrap();
    assert!(
        v(0).abs() < 0.01 && v(1) < 0.1,
        "time offset {} ± {}",
        v(0),
        v(1)
    );
    assert!(
        (v(2).abs() < 0.1) && (v(3).abs() < 0.1),
        "lever {} {}",
        v(2),
        v(3)
    );
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        j["calibration"]["time_offset_s"]
            .as_f64()
            .map(|x| (x * 1e5).round()),
        Some((v(0) * 1e5).round())
    );
    // Without the states the solution keeps its columns as before.
    let o = replay_sim(d, "config.toml", &["--out", &p(d, "plain.csv")]);
    assert!(o.status.success());
    let text = std::fs::read_to_string(d.join("plain.csv")).unwrap();
    assert_eq!(
        text.lines().next().unwrap(),
        navfuse::sensors::logs::SOLUTION_HEADER
    );
}

#[test]
fn calibrate_finds_a_mismeasured_lever_arm_with_the_filter_s_states() {
    // GIVEN the lawnmower survey (banked turns) with the antenna 1.5 m ahead, 0.5 m left and 2 m
    // above the IMU, and a base config with the forward offset right (a tape along the boom) but
    // the antenna on the IMU's centre line and height,
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut sc: toml::Table = std::fs::read_to_string(root.join("config/scenarios/lawnmower.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let lever = [1.5, -0.5, -2.0];
    let mut g = toml::Table::new();
    g.insert("lever_arm_b_m".into(), lever.to_vec().into());
    sc.insert("gnss".into(), g.into());
    std::fs::write(d.join("scenario.toml"), sc.to_string()).unwrap();
    sim(d, &p(d, "scenario.toml"), "1");
    let mut base: toml::Table = std::fs::read_to_string(d.join("config.toml"))
        .unwrap()
        .parse()
        .unwrap();
    base["gnss"]
        .as_table_mut()
        .unwrap()
        .insert("lever_arm_b_m".into(), vec![1.5, 0.0, 0.0].into());
    std::fs::write(d.join("base.toml"), base.to_string()).unwrap();
    // WHEN calibrate runs from it (no truth),
    let o = navfuse(&[
        "calibrate",
        "--imu",
        &p(d, "imu.csv"),
        "--gnss",
        &p(d, "gnss.csv"),
        "--config",
        &p(d, "base.toml"),
        "--out",
        &p(d, "cal.toml"),
        "--lever-arm-sigma",
        "3",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    println!("{}", String::from_utf8_lossy(&o.stdout));
    // THEN the lateral and vertical lever arm written are the true ones to a few centimetres
    // (measured: 1.6 and 4.3 cm, σ 2.1 and 2.7 cm); the forward one, which at constant speed is a time
    // offset (l_x / v), is left as the base had it (its σ stays 0.2 m).
    let cal: toml::Table = std::fs::read_to_string(d.join("cal.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let got: Vec<f64> = cal["gnss"]["lever_arm_b_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_float().unwrap())
        .collect();
    println!("written lever arm {got:?}, true {lever:?}");
    assert_eq!(got[0], 1.5);
    assert!((got[1] - lever[1]).abs() < 0.03, "{got:?}");
    assert!((got[2] - lever[2]).abs() < 0.06, "{got:?}");
}
