//! Every frame the bridge sends, decoded by an independent implementation (Python pymavlink) over
//! UDP on 127.0.0.1 and over a pseudo-terminal: valid CRC, fields equal to the solution row they came
//! from to the message's resolution, the configured rates measured on the frames' time stamps.
//! Skips (with a message) when pymavlink is missing, unless NAVFUSE_REQUIRE_OPTIONAL is set
//! (`.ci/run` installs it).

use std::io::Write;
use std::process::Command;

/// 20 s at 100 Hz: aligning for 3 s (σ_yaw 30°), then navigating (σ_yaw 0.4°) through a banked turn
/// with a climb; roll, pitch and yaw all non-zero and yaw crossing ±180°.
fn solution_csv(path: &std::path::Path) {
    let mut f = std::fs::File::create(path).unwrap();
    writeln!(f, "t_s,lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,std_n_m,std_e_m,std_d_m,std_vn_mps,std_ve_mps,std_vd_mps,std_roll_deg,std_pitch_deg,std_yaw_deg,mode,gyro_bias_x_dph,gyro_bias_y_dph,gyro_bias_z_dph,acc_bias_x_mg,acc_bias_y_mg,acc_bias_z_mg").unwrap();
    for k in 0..2000 {
        let t = 350_000.0 + k as f64 * 0.01;
        let s = k as f64 * 0.01;
        let yaw = (170.0 + 3.0 * s + 180.0).rem_euclid(360.0) - 180.0;
        let (mode, sy) = if s < 3.0 {
            ("align", 30.0)
        } else {
            ("nav", 0.4)
        };
        writeln!(
            f,
            "{t:.6},{:.10},{:.10},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},0.0500,0.0600,0.1000,0.0200,0.0300,0.0400,0.10000,0.10000,{sy:.5},{mode},1.0,2.0,3.0,0.1,0.2,0.3",
            47.3977 + s * 1e-5,
            8.5456 - s * 2e-5,
            900.0 + 2.0 * s,
            30.0 * (yaw.to_radians()).cos(),
            30.0 * (yaw.to_radians()).sin(),
            -2.0,
            10.0 + 5.0 * (0.3 * s).sin(),
            -5.0 + 2.0 * (0.2 * s).cos(),
            yaw,
        )
        .unwrap();
    }
}

#[test]
fn pymavlink_decodes_every_frame_with_the_pose_s_fields_over_udp_and_a_pty() {
    let have = Command::new("python3")
        .args(["-c", "import pymavlink"])
        .status()
        .is_ok_and(|s| s.success());
    if !have {
        assert!(
            std::env::var_os("NAVFUSE_REQUIRE_OPTIONAL").is_none(),
            "pymavlink is required here (NAVFUSE_REQUIRE_OPTIONAL is set)"
        );
        eprintln!("SKIPPED: the Python package pymavlink is not installed (pip install pymavlink)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("solution.csv");
    solution_csv(&csv);
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/decode_with_pymavlink.py"
    );
    let o = Command::new("python3")
        .arg(script)
        .arg(env!("CARGO_BIN_EXE_navfuse-mavlink"))
        .arg(&csv)
        .args([
            "--attitude-hz",
            "50",
            "--gimbal-hz",
            "25",
            "--position-hz",
            "10",
            "--gps-hz",
            "5",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    println!("{}", serde_json::to_string_pretty(&v).unwrap());
    for link in ["udp", "pty"] {
        let s = &v[link];
        let n = |k: &str| s["counts"][k].as_u64().unwrap_or(0);
        // 20 s: 1 / 50 / 25 / 10 / 5 Hz.
        assert_eq!(s["bad_crc"], 0, "{link}");
        assert_eq!(s["seq_gaps"], 0, "{link}: frames lost");
        assert_eq!(n("HEARTBEAT"), 20, "{link}");
        assert_eq!(n("ATTITUDE_QUATERNION"), 1000, "{link}");
        assert_eq!(n("AUTOPILOT_STATE_FOR_GIMBAL_DEVICE"), 500, "{link}");
        assert_eq!(n("GLOBAL_POSITION_INT"), 200, "{link}");
        assert_eq!(n("GPS_RAW_INT"), 100, "{link}");
        let e = &s["errors"];
        let f = |k: &str| e[k].as_f64().unwrap();
        assert_eq!(f("unmatched"), 0.0, "{link}");
        // f32 quaternions: ~1e-5°; the CSV's angles have 5 decimals.
        assert!(f("att_deg") < 1e-4, "{link}: {e}");
        assert!(f("gimbal_att_deg") < 1e-4, "{link}: {e}");
        // Integer fields to half their unit (lat/lon degE7, mm, cm/s, cdeg).
        assert!(f("lat_e7") <= 0.5 && f("lon_e7") <= 0.5, "{link}: {e}");
        assert!(f("alt_mm") <= 0.501 && f("v_cms") <= 0.501, "{link}: {e}");
        assert!(f("hdg_cdeg") <= 0.5, "{link}: {e}");
        assert!(
            f("gimbal_v_mps") < 1e-5 && f("h_acc_mm") <= 0.5,
            "{link}: {e}"
        );
        // The gimbal is told "no attitude" while aligning, and only then.
        assert_eq!(f("flag_mismatch"), 0.0, "{link}");
    }
}
