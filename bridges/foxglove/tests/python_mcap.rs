//! The MCAP read back by an independent reader (the Python `mcap` package): Foxglove's schemas, one
//! message per row on each channel (the solution's and the raw IMU and GNSS logs'), fields equal to
//! the row, the orientation converted to REP-103
//! (ENU world, FLU base_link) checked on known roll, pitch and yaw. Skips (with a message) when the
//! package is missing, unless NAVFUSE_REQUIRE_OPTIONAL is set (`.ci/run` installs it).

mod common;

use std::io::Write;
use std::process::Command;

fn solution_csv(path: &std::path::Path) {
    let mut f = std::fs::File::create(path).unwrap();
    writeln!(f, "t_s,lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,std_n_m,std_e_m,std_d_m,std_vn_mps,std_ve_mps,std_vd_mps,std_roll_deg,std_pitch_deg,std_yaw_deg,mode,gyro_bias_x_dph,gyro_bias_y_dph,gyro_bias_z_dph,acc_bias_x_mg,acc_bias_y_mg,acc_bias_z_mg").unwrap();
    for k in 0..1000 {
        let s = k as f64 * 0.01;
        let yaw = (120.0 + 20.0 * s + 180.0).rem_euclid(360.0) - 180.0;
        writeln!(
            f,
            "{:.6},{:.10},{:.10},{:.4},1.0,2.0,-0.5,{:.5},{:.5},{:.5},0.0500,0.0600,0.1000,0.0200,0.0300,0.0400,0.1,0.1,0.4,{},1,2,3,0.1,0.2,0.3",
            350_000.0 + s,
            47.3977 + s * 1e-5,
            8.5456 - s * 2e-5,
            900.0 + s,
            10.0 + 30.0 * (0.7 * s).sin(),
            -5.0 + 20.0 * (0.4 * s).cos(),
            yaw,
            if s < 2.0 { "align" } else { "nav" },
        )
        .unwrap();
    }
}

#[test]
fn python_mcap_reads_foxglove_schemas_with_the_pose_s_fields() {
    if !common::have_python("mcap.reader", "mcap") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("solution.csv");
    let out = dir.path().join("flight.mcap");
    solution_csv(&csv);
    // The raw sensor logs beside it: 100 Hz IMU rates, 5 Hz GNSS (every fifth without velocity).
    let (imu, gnss) = (dir.path().join("imu.csv"), dir.path().join("gnss.csv"));
    let mut f = std::fs::File::create(&imu).unwrap();
    writeln!(
        f,
        "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,acc_x_mps2,acc_y_mps2,acc_z_mps2"
    )
    .unwrap();
    for k in 0..1000 {
        let s = k as f64 * 0.01;
        writeln!(
            f,
            "{:.6},{:.6},-0.002,{:.6},0.1,-0.2,-9.80",
            350_000.0 + s,
            0.01 * s,
            0.35
        )
        .unwrap();
    }
    let mut f = std::fs::File::create(&gnss).unwrap();
    writeln!(f, "t_s,lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps,std_n_m,std_e_m,std_d_m,std_vn_mps,std_ve_mps,std_vd_mps").unwrap();
    for k in 0..50 {
        let s = k as f64 * 0.2;
        let v = if k % 5 == 4 {
            ",,".to_string()
        } else {
            "1.0,2.0,-0.5".to_string()
        };
        writeln!(
            f,
            "{:.6},{:.10},{:.10},{:.4},{v},0.02,0.02,0.05,0.1,0.1,0.2",
            350_000.0 + s,
            47.3977 + s * 1e-5,
            8.5456 - s * 2e-5,
            901.5 + s
        )
        .unwrap();
    }
    drop(f);
    let o = Command::new(env!("CARGO_BIN_EXE_navfuse-export"))
        .arg("--solution")
        .arg(&csv)
        .arg("--mcap")
        .arg(&out)
        .arg("--imu")
        .arg(&imu)
        .arg("--gnss")
        .arg(&gnss)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/read_with_python_mcap.py"
        ))
        .arg(&out)
        .arg(&csv)
        .arg(&imu)
        .arg(&gnss)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    println!("{v:#}");
    for (topic, schema) in [
        ("/navfuse/location", "foxglove.LocationFix"),
        ("/navfuse/pose", "foxglove.PoseInFrame"),
        ("/tf", "foxglove.FrameTransform"),
        ("/navfuse/solution", "navfuse.Solution"),
    ] {
        assert_eq!(v["counts"][topic], 1000, "{topic}");
        assert_eq!(v["schemas"][topic][0], schema);
        assert_eq!(v["schemas"][topic][1], "jsonschema");
        assert_eq!(v["schemas"][topic][2], "json");
    }
    // The raw streams, field for field (empty velocity fields as null), and the receiver's fixes.
    for (topic, schema, n) in [
        ("/navfuse/imu", "navfuse.ImuSample", 1000),
        ("/navfuse/gnss", "navfuse.GnssFix", 50),
        ("/navfuse/gnss/fix", "foxglove.LocationFix", 50),
    ] {
        assert_eq!(v["counts"][topic], n, "{topic}");
        assert_eq!(v["schemas"][topic][0], schema);
    }
    let e = &v["errors"];
    assert_eq!(e["raw_unmatched"], 0);
    assert_eq!(e["raw_fields"], 0);
    assert!(e["gnss_fix"].as_f64().unwrap() < 1e-12, "{e}");
    let f = |k: &str| e[k].as_f64().unwrap();
    assert_eq!(f("unmatched"), 0.0);
    assert_eq!(f("solution_fields"), 0.0);
    assert!(
        f("lat_deg") < 1e-12 && f("lon_deg") < 1e-12 && f("alt_m") < 1e-9,
        "{e}"
    );
    assert!(f("cov") < 1e-12, "{e}");
    assert!(f("enu_euler_deg") < 1e-9, "{e}");
    assert!(f("tf_vs_pose") == 0.0, "{e}");
    assert!(f("stamp_ns") <= 1.0, "{e}");
}
