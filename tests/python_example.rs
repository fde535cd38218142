//! The Python subscriber (examples/python/navfuse_subscriber.py) decodes the postcard bytes of every
//! navfuse-proto message exactly as the Rust decoder does: messages with edge values (multi-byte
//! varints, u64::MAX, negative and tiny floats, empty and non-ASCII strings, Option None/Some) are
//! encoded here, decoded by the script, and compared field by field. Needs `python3` (CI has it);
//! the live half of the example is tested in node_e2e.rs.

use navfuse_proto::{
    Heading, Health, Mode, PortHealth, Pose, SCHEMA_MINOR, SCHEMA_VERSION, Status, Versioned,
};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/python/navfuse_subscriber.py")
}

fn python() -> &'static str {
    let ok = std::process::Command::new("python3")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "python3 is needed for the Python example's tests (CI installs it)"
    );
    "python3"
}

fn frames(msgs: &[Vec<u8>]) -> Vec<u8> {
    let mut out = Vec::new();
    for m in msgs {
        out.extend_from_slice(&(m.len() as u32).to_le_bytes());
        out.extend_from_slice(m);
    }
    out
}

/// Runs the script on a file of frames; its JSON lines.
fn decode(kind: &str, bytes: &[u8]) -> Result<Vec<Value>, String> {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("frames.bin");
    std::fs::write(&f, bytes).unwrap();
    let o = std::process::Command::new(python())
        .arg(script())
        .args(["--type", kind, "--json", "--file"])
        .arg(&f)
        .output()
        .unwrap();
    if !o.status.success() {
        return Err(String::from_utf8_lossy(&o.stderr).into_owned());
    }
    Ok(String::from_utf8(o.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap()["msg"].clone())
        .collect())
}

/// Field-by-field equality of the script's decode with the Rust value: integers exactly, floats
/// exactly as f64 or (for the f32 fields, which serde_json prints shortest) as the same f32, modes
/// by name.
fn same(path: &str, py: &Value, rs: &Value) {
    match (py, rs) {
        (Value::Object(a), Value::Object(b)) => {
            assert_eq!(
                a.len(),
                b.len(),
                "{path}: fields {:?} vs {:?}",
                a.keys().collect::<Vec<_>>(),
                b.keys().collect::<Vec<_>>()
            );
            for (k, v) in b {
                let pv = a.get(k).unwrap_or_else(|| panic!("{path}.{k} missing"));
                same(&format!("{path}.{k}"), pv, v);
            }
        }
        (Value::Array(a), Value::Array(b)) => {
            assert_eq!(a.len(), b.len(), "{path}: length");
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                same(&format!("{path}[{i}]"), x, y);
            }
        }
        (Value::Number(a), Value::Number(b)) => {
            if let (Some(x), Some(y)) = (a.as_u64(), b.as_u64()) {
                assert_eq!(x, y, "{path}");
            } else {
                let (x, y) = (a.as_f64().unwrap(), b.as_f64().unwrap());
                assert!(x == y || x as f32 == y as f32, "{path}: {x} vs {y}");
            }
        }
        (Value::String(a), Value::String(b)) if path.ends_with(".mode") => {
            assert_eq!(a, &b.to_lowercase(), "{path}")
        }
        _ => assert_eq!(py, rs, "{path}"),
    }
}

fn pose(seq: u64, mode: Mode) -> Pose {
    Pose {
        schema: SCHEMA_VERSION,
        minor: SCHEMA_MINOR,
        seq,
        gps_week: u16::MAX,
        t_gps_s: 604_799.995,
        t_tai_ns: navfuse_proto::tai_ns_of_gps(2400, 604_799.995),
        t_host_ns: u64::MAX,
        t_host_unix_ns: 1_781_000_000_123_456_789,
        lat_deg: -33.856_789_012_345,
        lon_deg: 151.215_296_789_01,
        alt_m: -12.345_678,
        vel_ned_mps: [-0.1, 1e-30, 299.9],
        q_nb: [0.5, -0.5, 0.5, -0.5],
        euler_rad: [-std::f32::consts::PI, std::f32::consts::FRAC_PI_2, 0.1],
        omega_b_radps: [0.0, -0.0, 1e-7],
        std_pos_ned_m: [0.01, 0.02, 1e6],
        std_vel_ned_mps: [0.001, 0.002, 0.003],
        std_euler_rad: [0.0001, 0.0002, 3.0],
        mode,
    }
}

#[test]
fn the_python_decoder_reads_every_message_as_rust_does() {
    let poses: Vec<Pose> = [0u64, 1, 127, 128, 300, 16_383, 16_384, u64::MAX]
        .iter()
        .zip(
            [Mode::Align, Mode::Nav, Mode::Coast, Mode::Degraded]
                .iter()
                .cycle(),
        )
        .map(|(s, m)| pose(*s, *m))
        .collect();
    let got = decode(
        "pose",
        &frames(&poses.iter().map(|p| p.encode()).collect::<Vec<_>>()),
    )
    .unwrap();
    assert_eq!(got.len(), poses.len());
    for (g, p) in got.iter().zip(&poses) {
        same("pose", g, &serde_json::to_value(p).unwrap());
    }

    let headings: Vec<Heading> = (0..4)
        .map(|k| Heading {
            schema: SCHEMA_VERSION,
            minor: SCHEMA_MINOR,
            seq: 1 << (k * 20),
            gps_week: 127 + k as u16,
            t_gps_s: 0.005 * k as f64,
            t_tai_ns: k,
            t_host_ns: 1_700_000_000_000_000_000 + k,
            t_host_unix_ns: 1 << (k * 16),
            yaw_rad: -3.0 + k as f32,
            std_yaw_rad: 0.017,
            mode: [Mode::Align, Mode::Nav, Mode::Coast, Mode::Degraded][k as usize],
        })
        .collect();
    let got = decode(
        "heading",
        &frames(&headings.iter().map(|h| h.encode()).collect::<Vec<_>>()),
    )
    .unwrap();
    assert_eq!(got.len(), headings.len());
    for (g, h) in got.iter().zip(&headings) {
        same("heading", g, &serde_json::to_value(h).unwrap());
    }

    let port = |name: &str, connected| PortHealth {
        name: name.into(),
        kind: "gnss".into(),
        connected,
        lost_count: 70_000,
        rate_hz: 10.0,
        last_seen_age_s: -1.0,
        bytes: 1 << 40,
        frames: 123_456_789,
        parse_errors: 0,
        skipped_bytes: 17,
        rejected: 3,
    };
    let health = [
        Health {
            schema: SCHEMA_VERSION,
            minor: SCHEMA_MINOR,
            seq: 5,
            t_host_ns: 9,
            t_host_unix_ns: u64::MAX,
            uptime_s: 3600.25,
            mode: Mode::Coast,
            // A long name: its length is a two-byte varint.
            ports: vec![port("imu", true), port(&"récepteur-".repeat(20), false)],
            gnss_quality: "rtk_fixed".into(),
            gnss_std_h_m: 0.014,
            gnss_num_sv: 31,
            pos_test_ratio: -1.0,
            vel_test_ratio: 0.25,
            updates_accepted: 1_000_000,
            updates_rejected: 2,
            imu_dropped: 0,
            gnss_late: 4,
            latency_p50_us: 57.5,
            latency_p99_us: 196.0,
            latency_max_us: 1234.5,
            fading: 3.5,
            gnss_pos_noise_scale: 2.25,
            gnss_vel_noise_scale: 0.5,
            outliers: 128,
            divergences: 1,
            resets: 0,
            reinits: 300,
            imu_gaps: u64::MAX,
            gyro_noise_scale: 3.25,
        },
        Health {
            schema: SCHEMA_VERSION,
            minor: SCHEMA_MINOR,
            seq: 6,
            t_host_ns: 10,
            t_host_unix_ns: 0,
            uptime_s: 0.0,
            mode: Mode::Align,
            ports: vec![],
            gnss_quality: String::new(),
            gnss_std_h_m: -1.0,
            gnss_num_sv: 0,
            pos_test_ratio: -1.0,
            vel_test_ratio: -1.0,
            updates_accepted: 0,
            updates_rejected: 0,
            imu_dropped: 0,
            gnss_late: 0,
            latency_p50_us: -1.0,
            latency_p99_us: -1.0,
            latency_max_us: -1.0,
            fading: 1.0,
            gnss_pos_noise_scale: 1.0,
            gnss_vel_noise_scale: 1.0,
            outliers: 0,
            divergences: 0,
            resets: 0,
            reinits: 0,
            imu_gaps: 0,
            gyro_noise_scale: 1.0,
        },
    ];
    let got = decode(
        "health",
        &frames(&health.iter().map(|h| h.encode()).collect::<Vec<_>>()),
    )
    .unwrap();
    assert_eq!(got.len(), health.len());
    for (g, h) in got.iter().zip(&health) {
        same("health", g, &serde_json::to_value(h).unwrap());
    }

    let status = [Some(pose(42, Mode::Nav)), None].map(|last_pose| Status {
        schema: SCHEMA_VERSION,
        minor: SCHEMA_MINOR,
        node: "heli-1".into(),
        version: "0.1.0".into(),
        config: "ports [imu, gnss]".into(),
        uptime_s: 12.5,
        mode: Mode::Nav,
        last_pose,
    });
    let got = decode(
        "status",
        &frames(&status.iter().map(|s| s.encode()).collect::<Vec<_>>()),
    )
    .unwrap();
    assert_eq!(got.len(), 2);
    for (g, s) in got.iter().zip(&status) {
        same("status", g, &serde_json::to_value(s).unwrap());
    }
}

/// Bytes of the fields 2.1 and 2.2 appended to `Health` when they are small: 3 f32 + 5 one-byte
/// varints, and one f32.
const HEALTH_2_1_TAIL: usize = 3 * 4 + 5 + 4;

fn health_message() -> Vec<u8> {
    Health {
        schema: SCHEMA_VERSION,
        minor: SCHEMA_MINOR,
        seq: 1,
        t_host_ns: 2,
        t_host_unix_ns: 3,
        uptime_s: 4.0,
        mode: Mode::Nav,
        ports: vec![],
        gnss_quality: "fix3d".into(),
        gnss_std_h_m: 1.0,
        gnss_num_sv: 8,
        pos_test_ratio: 0.5,
        vel_test_ratio: 0.5,
        updates_accepted: 5,
        updates_rejected: 6,
        imu_dropped: 0,
        gnss_late: 0,
        latency_p50_us: 5.0,
        latency_p99_us: 6.0,
        latency_max_us: 7.0,
        fading: 1.0,
        gnss_pos_noise_scale: 1.0,
        gnss_vel_noise_scale: 1.0,
        outliers: 1,
        divergences: 2,
        resets: 3,
        reinits: 4,
        imu_gaps: 5,
        gyro_noise_scale: 1.5,
    }
    .encode()
}

#[test]
fn the_python_decoder_refuses_bad_bytes_with_a_message() {
    let good = pose(1, Mode::Nav).encode();
    // Another schema version.
    let mut v2 = pose(1, Mode::Nav);
    v2.schema = SCHEMA_VERSION + 1;
    let e = decode("pose", &frames(&[v2.encode()])).unwrap_err();
    assert!(e.contains("schema version 3"), "{e}");
    // Truncated message, trailing bytes, a bad mode index, a truncated frame length.
    let e = decode("pose", &frames(&[good[..good.len() - 3].to_vec()])).unwrap_err();
    assert!(e.contains("truncated"), "{e}");
    let mut long = good.clone();
    long.push(0);
    let e = decode("pose", &frames(&[long])).unwrap_err();
    assert!(e.contains("trailing"), "{e}");
    // A newer minor version: the bytes appended after the fields it knows are ignored (the
    // evolution rule); an older one reads its missing fields as zero.
    let mut newer = pose(1, Mode::Nav);
    newer.minor = SCHEMA_MINOR + 1;
    let mut newer = newer.encode();
    newer.extend_from_slice(&[7, 7, 7]);
    let got = decode("pose", &frames(&[newer])).unwrap();
    assert_eq!(got[0]["minor"], SCHEMA_MINOR + 1);
    assert_eq!(got[0]["seq"], 1);
    let mut h = Health::decode(&health_message()).unwrap();
    h.minor = 0;
    let mut b = h.encode();
    b.truncate(b.len() - HEALTH_2_1_TAIL);
    let got = decode("health", &frames(&[b])).unwrap();
    assert_eq!(got[0]["minor"], 0);
    assert_eq!(got[0]["fading"], 0.0);
    assert_eq!(got[0]["imu_gaps"], 0);
    assert_eq!(got[0]["gyro_noise_scale"], 0.0);
    assert_eq!(got[0]["latency_max_us"], 7.0);
    let mut bad_mode = good.clone();
    *bad_mode.last_mut().unwrap() = 9;
    let e = decode("pose", &frames(&[bad_mode])).unwrap_err();
    assert!(e.contains("bad mode"), "{e}");
    let mut f = frames(std::slice::from_ref(&good));
    f.extend_from_slice(&[1, 0]);
    let e = decode("pose", &f).unwrap_err();
    assert!(e.contains("truncated length"), "{e}");
    // The good message still decodes.
    assert_eq!(decode("pose", &frames(&[good])).unwrap().len(), 1);
}
