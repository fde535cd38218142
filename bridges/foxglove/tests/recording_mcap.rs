//! A raw flight recording (two rotated `.nfrec` files, the second cut off by a power cut) exported to
//! MCAP and read back by an independent reader (the Python `mcap` package): every port's bytes equal
//! what the recording holds, in order, the port events and the header metadata are there, and the log
//! times are the host wall clock. The GNSS bytes are a real receiver's stream (gpsd's u-blox ZED-F9P
//! log in ../shared/data/gpsd-logs). Skips (with a message) when the package is missing, unless
//! NAVFUSE_REQUIRE_OPTIONAL is set (`.ci/run` installs it).

mod common;

use navfuse_proto::recording::{PortInfo, Record, RecordingHeader, encode_header, encode_record};
use std::path::Path;
use std::process::Command;

const ORIGIN_NS: u64 = 1_781_000_000_000_000_000;

fn header(part: u32) -> RecordingHeader {
    let port = |name: &str, kind: &str, protocol: &str| PortInfo {
        name: name.into(),
        kind: kind.into(),
        protocol: protocol.into(),
        path: format!("/dev/tty-{name}"),
    };
    RecordingHeader {
        node: "heli1".into(),
        navfuse_version: "0.1.0".into(),
        started_utc: "2026-12-22T06:00:00Z".into(),
        ports: vec![port("imu", "imu", "navfuse"), port("gnss", "gnss", "ubx")],
        config_toml: "[node]\nname = \"heli1\"\n".into(),
        navigation_toml: "[imu]\nrate_hz = 200.0\n".into(),
        part,
        host_monotonic_origin_ns: 5_000_000_000,
        host_realtime_origin_ns: ORIGIN_NS,
    }
}

/// A port event: (port, "lost" | "restored", t_host_ns).
type Event = (String, String, u64);

/// Writes the recording into `dir`: (IMU bytes, GNSS bytes, events) it holds before the torn record.
fn write_recording(dir: &Path) -> (Vec<u8>, Vec<u8>, Vec<Event>) {
    let log = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/gpsd-logs/ublox-zed-f9p-hp.log");
    let gnss = std::fs::read(&log).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (the shared data must be beside the repository)",
            log.display()
        )
    });
    // Every byte value, as a binary IMU protocol's frames carry them.
    let imu: Vec<u8> = (0..20_000u32).map(|k| (k * 7 + k / 256) as u8).collect();
    let (mut imu_at, mut gnss_at, mut t) = (0usize, 0usize, 0u64);
    let mut recs = Vec::new();
    let mut k = 0usize;
    while imu_at < imu.len() || gnss_at < gnss.len() {
        t += 5_000_000;
        // Reads of 1 … 97 bytes, as a serial port delivers them.
        let n = 1 + (k * 31) % 97;
        if imu_at < imu.len() {
            let e = (imu_at + n).min(imu.len());
            recs.push(Record::Data {
                port: 0,
                t_host_ns: t,
                bytes: imu[imu_at..e].to_vec(),
            });
            imu_at = e;
        }
        if gnss_at < gnss.len() && k.is_multiple_of(3) {
            let e = (gnss_at + 3 * n).min(gnss.len());
            recs.push(Record::Data {
                port: 1,
                t_host_ns: t + 1_000,
                bytes: gnss[gnss_at..e].to_vec(),
            });
            gnss_at = e;
        }
        if k.is_multiple_of(20) {
            recs.push(Record::Tick { t_host_ns: t + 2 });
        }
        if k == 100 {
            recs.push(Record::PortLost {
                port: 1,
                t_host_ns: t + 3,
            });
        }
        if k == 130 {
            recs.push(Record::PortRestored {
                port: 1,
                t_host_ns: t + 4,
            });
        }
        k += 1;
    }
    let half = recs.len() / 2;
    for (part, rs) in [(0u32, &recs[..half]), (1, &recs[half..])] {
        let mut file = encode_header(&header(part));
        for r in rs {
            encode_record(r, &mut file);
        }
        if part == 1 {
            // A power cut inside one more record: the reader stops before it.
            let mut torn = Vec::new();
            encode_record(
                &Record::Data {
                    port: 0,
                    t_host_ns: t + 10_000_000,
                    bytes: vec![0xAA; 40],
                },
                &mut torn,
            );
            file.extend_from_slice(&torn[..20]);
        }
        std::fs::write(dir.join(format!("heli1-{part:04}.nfrec")), file).unwrap();
    }
    let events = recs
        .iter()
        .filter_map(|r| match r {
            Record::PortLost { t_host_ns, .. } => Some(("gnss", "lost", *t_host_ns)),
            Record::PortRestored { t_host_ns, .. } => Some(("gnss", "restored", *t_host_ns)),
            _ => None,
        })
        .map(|(p, e, t)| (p.to_string(), e.to_string(), t))
        .collect();
    (imu, gnss, events)
}

/// Runs `navfuse-export --recording REC --mcap OUT`: its output and its stderr.
fn export(rec: &Path, out: &Path) -> (std::process::Output, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_navfuse-export"))
        .arg("--recording")
        .arg(rec)
        .arg("--mcap")
        .arg(out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    (o, stderr)
}

#[test]
fn python_mcap_reads_a_recording_s_raw_bytes_back_exactly() {
    if !common::have_python("mcap.reader", "mcap") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir(&rec).unwrap();
    let (imu, gnss, events) = write_recording(&rec);
    let out = dir.path().join("raw.mcap");
    let (o, stderr) = export(&rec, &out);
    eprintln!("{stderr}");
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("heli1-0001.nfrec: ends in a torn record"),
        "the torn record is reported: {stderr}"
    );
    assert!(stderr.contains("2 file(s)"), "{stderr}");

    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_recording_with_python_mcap.py");
    let back = dir.path().join("back");
    std::fs::create_dir(&back).unwrap();
    let o = Command::new("python3")
        .arg(&script)
        .arg(&out)
        .arg(&back)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    eprintln!("{v}");
    // Every byte, in order, on its port's channel (the torn record's 40 bytes are not there).
    assert_eq!(std::fs::read(back.join("imu.bin")).unwrap(), imu);
    assert_eq!(std::fs::read(back.join("gnss.bin")).unwrap(), gnss);
    assert_eq!(v["port_mismatch"], 0);
    for topic in ["/navfuse/raw/imu", "/navfuse/raw/gnss"] {
        assert_eq!(
            v["schemas"][topic],
            serde_json::json!(["navfuse.RawBytes", "jsonschema", "json", "base64"]),
            "{topic}"
        );
    }
    assert_eq!(
        v["channel_metadata"]["/navfuse/raw/gnss"]["protocol"],
        "ubx"
    );
    assert_eq!(
        v["channel_metadata"]["/navfuse/raw/imu"]["path"],
        "/dev/tty-imu"
    );
    // The log time is the host wall clock: the header's origin plus the record's time.
    assert_eq!(v["offsets"], serde_json::json!([ORIGIN_NS]));
    let got: Vec<Event> = v["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e[0].as_str().unwrap().to_string(),
                e[1].as_str().unwrap().to_string(),
                e[2].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(got, events);
    let md = &v["metadata"]["navfuse.recording"];
    assert_eq!(md["node"], "heli1");
    assert_eq!(md["config_toml"], header(0).config_toml);
    assert_eq!(md["navigation_toml"], header(0).navigation_toml);
    let ports: serde_json::Value = serde_json::from_str(md["ports"].as_str().unwrap()).unwrap();
    assert_eq!(ports[1]["protocol"], "ubx");
    // Ticks are not exported: one message per read and per event.
    let reads = v["counts"]["/navfuse/raw/imu"].as_u64().unwrap()
        + v["counts"]["/navfuse/raw/gnss"].as_u64().unwrap();
    assert!(reads > 200, "{reads} reads");
    assert_eq!(v["counts"]["/navfuse/raw/events"], 2);
}

#[test]
fn a_file_that_is_not_a_recording_is_refused_and_nothing_is_claimed() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("x.nfrec");
    std::fs::write(&bad, b"hello, not a recording").unwrap();
    let out = dir.path().join("x.mcap");
    let (o, stderr) = export(&bad, &out);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("not a navfuse recording"), "{stderr}");
    assert!(!out.exists(), "no output file is made for a refused input");
    // An empty directory says so.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let (o, stderr) = export(&empty, &out);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("no .nfrec files"), "{stderr}");
}
