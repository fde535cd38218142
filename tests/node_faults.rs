//! The node-level fault suite: `navfuse bench node --faults --quick` runs the live node on
//! pseudo-terminals and Zenoh through one fault of each family (IMU gap, IMU unplugged, GNSS
//! unplugged, a future GNSS time, line noise, IMU reboot, a gap long enough to re-initialize) on a
//! simulated flight with truth, and this test holds its table to what was measured: every fault
//! shows in the published mode or health, the node is back in `nav` within 1 m of the truth, no
//! pose is published as `nav` while wrong or stale, and the recording replays to every pose received.
//! (180 s at real pace.)

use serde_json::Value;

#[test]
fn every_scripted_fault_is_shown_and_recovered_with_no_wrong_nav_pose() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("faults.json");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_navfuse"))
        .args(["bench", "node", "--faults", "--quick", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    println!("{stdout}");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(r["node_exit_ok"], true, "the node stopped cleanly");
    assert!(
        r["first_nav_s"].as_f64().is_some_and(|t| t < 15.0), // measured 8.1 s
        "navigating before the first fault: {}",
        r["first_nav_s"]
    );
    // Limits per fault: (detected within [s], recovered within [s] after its end). Measured
    // (release build, quiet machine): detection 0.20 s by mode for the IMU faults (the 10 Hz tick
    // and `imu_silent_s`), 0.1–0.9 s by the 1 Hz health for the others; recovery 0.31, 0.56, 0.61,
    // 0, 0, 0 s, and 35.6 s after the 12 s gap (re-initialized on a straight line: the heading
    // returns 2.6 s into the turn at 155 s). Limits: the health period or twice the figure, plus a
    // margin for a loaded machine.
    let limits: &[(&str, f64, f64)] = &[
        ("IMU gap 1.5 s", 0.6, 1.0),
        ("IMU port unplugged 2 s", 0.6, 2.0),
        ("GNSS port unplugged 3 s", 1.5, 1.5),
        ("GNSS fix 5000 s in the future", 1.5, 0.5),
        ("GNSS line noise 3 s", 1.5, 0.5),
        ("IMU reboot (time restarts)", 1.5, 0.5),
        ("IMU gap 12 s (re-initialize)", 0.6, 40.0),
    ];
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(rows.len(), limits.len());
    for (row, (name, detect, recover)) in rows.iter().zip(limits) {
        assert_eq!(row["fault"], *name);
        let d = row["detected_after_s"].as_f64();
        assert!(
            d.is_some_and(|d| d <= *detect),
            "{name}: detected after {d:?} s"
        );
        let rc = row["recovered_after_s"].as_f64();
        assert!(
            rc.is_some_and(|v| v <= *recover),
            "{name}: recovered after {rc:?} s"
        );
        assert_eq!(row["wrong_nav_poses"], 0, "{name}: wrong nav poses");
    }
    // Nothing already recorded is lost: every pose received is in the recording's replay.
    assert_eq!(r["received_poses_not_in_recording"], 0);
    assert!(r["recording_poses"].as_u64().unwrap() > 20_000);
}
