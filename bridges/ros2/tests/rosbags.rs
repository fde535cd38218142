//! What a ROS 2 machine running rmw_zenoh receives from the bridge, decoded by an independent
//! implementation (the Python rosbags package's CDR deserializer and RIHS01 type hashes) over a real
//! Zenoh session: the liveliness tokens of the node and its four publishers, the data key
//! expressions, the attachments, and every message equal to the solution row it came from, with the
//! NED/FRD → ENU/FLU conversion recomputed in Python from the formats' definitions. Skips (with a
//! message) when eclipse-zenoh or rosbags is missing, unless NAVFUSE_REQUIRE_OPTIONAL is set
//! (`.ci/run` installs both).

use std::io::Write;
use std::process::Command;

/// 10 s at 50 Hz: aligning for 2 s, degraded from 6 to 7 s, otherwise navigating, through a banked
/// climbing turn whose yaw crosses ±180°; every σ column non-zero and different.
fn solution_csv(path: &std::path::Path) {
    let mut f = std::fs::File::create(path).unwrap();
    writeln!(f, "t_s,lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,std_n_m,std_e_m,std_d_m,std_vn_mps,std_ve_mps,std_vd_mps,std_roll_deg,std_pitch_deg,std_yaw_deg,mode").unwrap();
    for k in 0..500 {
        let s = k as f64 * 0.02;
        let t = 1_700_000_000.0 + s;
        let yaw = (170.0 + 3.0 * s + 180.0).rem_euclid(360.0) - 180.0;
        let mode = match s {
            s if s < 2.0 => "align",
            s if (6.0..7.0).contains(&s) => "degraded",
            _ => "nav",
        };
        writeln!(
            f,
            "{t:.6},{:.10},{:.10},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},0.0500,0.0600,0.1000,0.0200,0.0300,0.0400,0.10000,0.20000,{:.5},{mode}",
            47.3977 + s * 1e-5,
            8.5456 - s * 2e-5,
            900.0 + 2.0 * s,
            30.0 * (yaw.to_radians()).cos(),
            30.0 * (yaw.to_radians()).sin(),
            -2.0,
            10.0 + 5.0 * (0.3 * s).sin(),
            -5.0 + 2.0 * (0.2 * s).cos(),
            yaw,
            if s < 2.0 { 30.0 } else { 0.4 },
        )
        .unwrap();
    }
}

fn have_python_packages() -> bool {
    let have = Command::new("python3")
        .args(["-c", "import zenoh, rosbags.typesys"])
        .status()
        .is_ok_and(|s| s.success());
    if !have {
        assert!(
            std::env::var_os("NAVFUSE_REQUIRE_OPTIONAL").is_none(),
            "eclipse-zenoh and rosbags are required here (NAVFUSE_REQUIRE_OPTIONAL is set)"
        );
        eprintln!(
            "SKIPPED: the Python packages eclipse-zenoh and rosbags are not installed \
             (pip install eclipse-zenoh==1.10.2 rosbags)"
        );
    }
    have
}

fn decode(
    csv: &std::path::Path,
    domain: &str,
    ns: &str,
    distro: &str,
    extra: &[&str],
) -> serde_json::Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/decode_with_rosbags.py");
    let o = Command::new("python3")
        .arg(script)
        .arg(env!("CARGO_BIN_EXE_navfuse-ros2"))
        .arg(csv)
        .args([domain, ns, distro])
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    println!("{}", serde_json::to_string_pretty(&v).unwrap());
    v
}

fn check_messages(v: &serde_json::Value, expected_per_topic: u64) {
    assert_eq!(
        v["problems"],
        serde_json::json!([]),
        "tokens, keys or attachments"
    );
    for (topic, c) in v["counts"].as_object().unwrap() {
        assert_eq!(c.as_u64().unwrap(), expected_per_topic, "{topic}");
        let a = &v["attachments"][topic];
        assert_eq!(a["seq_contiguous"], true, "{topic}: {a}");
        assert_eq!(a["one_gid"], true, "{topic}: {a}");
        assert_eq!(a["source_stamps_in_run"], true, "{topic}: {a}");
    }
    let gids: std::collections::BTreeSet<&str> = v["attachments"]
        .as_object()
        .unwrap()
        .values()
        .map(|a| a["gid"].as_str().unwrap())
        .collect();
    assert_eq!(gids.len(), 4, "one GID per publisher");
    assert_eq!(v["unmatched"], 0, "every message carries a row's stamp");
    let e = &v["errors"];
    let f = |k: &str| e[k].as_f64().unwrap();
    // Everything is f64 end to end: the CSV's values come back to rounding.
    assert!(f("fix_latlon_deg") < 1e-12 && f("fix_alt_m") < 1e-9, "{e}");
    assert!(f("stamp_ns") <= 1.0, "{e}");
    assert!(f("odom_pos_m") < 1e-6 && f("tf_pos_m") < 1e-6, "{e}");
    assert!(
        f("odom_rot") < 1e-12 && f("imu_rot") < 1e-12 && f("tf_rot") < 1e-12,
        "{e}"
    );
    assert!(f("ros_rpy_deg") < 1e-9, "{e}");
    assert!(f("odom_vel_mps") < 1e-12, "{e}");
    assert!(
        f("odom_rate_radps") < 1e-9 && f("imu_rate_radps") < 1e-9,
        "{e}"
    );
    assert!(f("fix_cov") < 1e-15 && f("odom_cov") < 1e-15, "{e}");
    assert!(f("twist_cov") < 1e-15 && f("imu_cov") < 1e-15, "{e}");
    for (k, n) in v["flags"].as_object().unwrap() {
        assert_eq!(n, 0, "{k}: {}", v["flags"]);
    }
}

#[test]
fn rosbags_decodes_every_message_equal_to_its_row_with_rmw_zenoh_s_names() {
    if !have_python_packages() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("solution.csv");
    solution_csv(&csv);
    let v = decode(&csv, "3", "/uav1", "jazzy", &[]);
    check_messages(&v, 500);
    // Known attitude: navfuse's roll, pitch, yaw (FRD → NED) read back by tf2's getRPY as roll,
    // −pitch, 90° − yaw (FLU → ENU).
    let a = &v["first_attitude"];
    let nav: Vec<f64> = serde_json::from_value(a["navfuse_rpy_deg"].clone()).unwrap();
    let ros: Vec<f64> = serde_json::from_value(a["ros_rpy_deg"].clone()).unwrap();
    assert!(
        (nav[0] - 10.0).abs() < 1e-9 && (nav[1] + 3.0).abs() < 1e-9,
        "{a}"
    );
    assert!(
        (ros[0] - 10.0).abs() < 1e-9 && (ros[1] - 3.0).abs() < 1e-9,
        "{a}"
    );
    assert!((ros[2] - (90.0 - nav[2])).abs() < 1e-9, "{a}");
}

#[test]
fn humble_names_a_decimated_stream_with_the_placeholder_hash() {
    if !have_python_packages() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("solution.csv");
    solution_csv(&csv);
    // 10 s of 50 Hz rows at 10 Hz: 100 messages per topic, each the row of its stamp.
    let v = decode(
        &csv,
        "0",
        "",
        "humble",
        &["--rate", "10", "--stamp-offset-s", "-1600000000"],
    );
    check_messages(&v, 100);
    let tokens: Vec<&str> = v["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    assert!(
        tokens
            .iter()
            .filter(|t| t.contains("/MP/"))
            .all(|t| t.contains("/TypeHashNotSupported/")),
        "{tokens:?}"
    );
}
