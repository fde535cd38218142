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

#[test]
fn sim_replay_compare_and_determinism() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let o = navfuse(&[
        "sim",
        "--scenario",
        "straight-steps",
        "--seed",
        "3",
        "--out",
        d.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["imu.csv", "gnss.csv", "truth.csv", "config.toml"] {
        assert!(d.join(f).exists(), "{f}");
    }
    let replay = |out: &str| {
        navfuse(&[
            "replay",
            "--imu",
            &p(d, "imu.csv"),
            "--gnss",
            &p(d, "gnss.csv"),
            "--config",
            &p(d, "config.toml"),
            "--out",
            &p(d, out),
            "--reference",
            &p(d, "truth.csv"),
            "--json",
        ])
    };
    let o = replay("sol1.csv");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["summary"]["non_finite_solutions"], 0);
    assert!(v["errors"]["horizontal_m"]["rms"].as_f64().unwrap() < 0.5);
    // `navfuse sim` starts the heading unknown: the replay aligns it in flight.
    assert!(v["modes"]["first_aligned_s"].as_f64().is_some(), "{v}");
    assert!(v["errors_aligned"]["yaw_deg"]["rms"].as_f64().unwrap() < 0.5);
    // The same inputs give bit-identical outputs.
    assert!(replay("sol2.csv").status.success());
    assert_eq!(
        std::fs::read(d.join("sol1.csv")).unwrap(),
        std::fs::read(d.join("sol2.csv")).unwrap()
    );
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
    let o = navfuse(&[
        "sim",
        "--scenario",
        "s-turns",
        "--seed",
        "2",
        "--out",
        d.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = navfuse(&[
        "replay",
        "--imu",
        &p(d, "imu.csv"),
        "--gnss",
        &p(d, "gnss.csv"),
        "--config",
        &p(d, "config.toml"),
        "--reports",
        &p(d, "reports.csv"),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(d.join("reports.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[12..], ["fading", "r_scale_pos", "r_scale_vel"]);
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
