//! Our receiver parsers against real streams.
//! - A peer: the raw streams of ../shared/data/gpsd-logs and gpsd's own decodes of them (`.chk`, one
//!   JSON report a line). Every TPV with a position must be matched by one of our fixes at the same
//!   UTC time, with lat/lon to 1e-7°, heights to 1 mm, and speed, track and climb to the precision
//!   gpsd prints. The streams are fed in random chunk sizes.
//! - The walk recording's raw u-blox stream (UBX + NMEA interleaved) against its converted gnss.csv.

use navfuse::sensors::gnss_decode::{DecodedFix, GnssDecoder, GnssEvent, Protocol};
use navfuse::sensors::stream::Protocols;
use std::path::PathBuf;

fn logs_dir() -> PathBuf {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/gpsd-logs");
    assert!(
        d.join("README.md").exists(),
        "the gpsd logs are missing: expected {} (CI has ../shared beside the repository)",
        d.display()
    );
    d
}

/// The receiver bytes of a log: its leading `#` comment lines are not (gpsfake skips them too).
fn receiver_bytes(name: &str) -> Vec<u8> {
    let raw = std::fs::read(logs_dir().join(name)).unwrap();
    let mut i = 0;
    while raw.get(i) == Some(&b'#') {
        match raw[i..].iter().position(|b| *b == b'\n') {
            Some(k) => i += k + 1,
            None => i = raw.len(),
        }
    }
    raw[i..].to_vec()
}

/// Decodes a stream fed in pseudo-random chunks of 1…97 bytes.
pub fn decode_chunked(
    data: &[u8],
    seed: u64,
) -> (Vec<DecodedFix>, navfuse::sensors::gnss_decode::DecodeStats) {
    let mut d = GnssDecoder::new(Protocols::ALL);
    let mut out = Vec::new();
    let mut x = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut i = 0;
    while i < data.len() {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let n = 1 + (x >> 33) as usize % 97;
        let j = (i + n).min(data.len());
        d.push(&data[i..j], |e| {
            if let GnssEvent::Fix(f) = e {
                out.push(f)
            }
        });
        i = j;
    }
    d.finish(|e| {
        if let GnssEvent::Fix(f) = e {
            out.push(f)
        }
    });
    (out, d.stats())
}

struct Tpv {
    time: String,
    lat: f64,
    lon: f64,
    alt_hae: Option<f64>,
    alt_msl: Option<f64>,
    speed: Option<f64>,
    track: Option<f64>,
    climb: Option<f64>,
}

fn tpvs(name: &str) -> Vec<Tpv> {
    let text = std::fs::read_to_string(logs_dir().join(format!("{name}.chk"))).unwrap();
    text.lines()
        .filter(|l| l.starts_with('{'))
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["class"] == "TPV")
        .filter_map(|v| {
            Some(Tpv {
                time: v["time"].as_str()?.to_string(),
                lat: v["lat"].as_f64()?,
                lon: v["lon"].as_f64()?,
                alt_hae: v["altHAE"].as_f64(),
                alt_msl: v["altMSL"].as_f64(),
                speed: v["speed"].as_f64(),
                track: v["track"].as_f64(),
                climb: v["climb"].as_f64(),
            })
        })
        .collect()
}

/// The mismatches of one of our fixes against one TPV.
fn mismatches(t: &Tpv, f: &DecodedFix) -> Vec<String> {
    let mut bad = Vec::new();
    let mut check =
        |what: &str, ours: Option<f64>, theirs: Option<f64>, tol: f64, wrap: bool| match (
            ours, theirs,
        ) {
            (Some(a), Some(b)) => {
                let mut d = (a - b).abs();
                if wrap {
                    d = d.min(360.0 - d);
                }
                if d > tol {
                    bad.push(format!("{} {what}: ours {a} gpsd {b}", t.time));
                }
            }
            (None, Some(_)) if what.starts_with("lat") || what.starts_with("lon") => {
                bad.push(format!("{} {what}: we have none", t.time))
            }
            _ => {}
        };
    check("lat", f.lat_deg, Some(t.lat), 1e-7 + 1e-9, false);
    check("lon", f.lon_deg, Some(t.lon), 1e-7 + 1e-9, false);
    check("altHAE", f.alt_hae_m, t.alt_hae, 1e-3 + 5e-5, false);
    check("altMSL", f.alt_msl_m, t.alt_msl, 1e-3 + 5e-5, false);
    check("speed", f.speed_mps, t.speed, 5e-4 + 1e-9, false);
    check("track", f.track_deg, t.track, 5e-5 + 1e-9, true);
    // gpsd's "climb" is the receiver's vertical velocity only for GREIS here. For NMEA (no vertical
    // velocity at all) and these u-blox logs it is a difference of successive heights (Δh/Δt), and
    // its velN/E/D come from the coarser NAV-VELECEF (cm/s) rather than NAV-PVT (mm/s): neither is
    // what the receiver measured, so they are not compared.
    if f.protocol == Some(Protocol::Greis) {
        check("climb", f.climb_mps, t.climb, 5e-4 + 1e-9, false);
    }
    bad
}

/// Compares every TPV with our fixes of the same time (a receiver may send two solutions for one
/// epoch, e.g. NAV-PVT and HNR-PVT: one of ours must match); returns (TPVs compared, mismatches).
fn compare(name: &str, fixes: &[DecodedFix]) -> (usize, Vec<String>) {
    let mut by_time: std::collections::HashMap<String, Vec<&DecodedFix>> = Default::default();
    for f in fixes {
        if let Some(u) = f.utc {
            by_time.entry(u.iso_ms()).or_default().push(f);
        }
    }
    let mut bad = Vec::new();
    let want = tpvs(name);
    for t in &want {
        // One TPV of gpsd's carries a wrong time: in ublox-neo-m8l.log (.chk line 1032) the HNR-PVT
        // solution of 15:32:00.500 is labelled 15:32:00.000 (the preceding NAV-PVT's time). It is
        // compared with our fix of its true time, so it is still checked.
        let time = if name == "ublox-neo-m8l.log"
            && t.time == "2024-01-30T15:32:00.000Z"
            && (t.lat - 48.7410031).abs() < 1e-9
        {
            "2024-01-30T15:32:00.500Z".to_string()
        } else {
            t.time.clone()
        };
        let Some(cands) = by_time.get(&time) else {
            bad.push(format!("{}: no fix of ours", t.time));
            continue;
        };
        let results: Vec<Vec<String>> = cands.iter().map(|f| mismatches(t, f)).collect();
        if !results.iter().any(|r| r.is_empty()) {
            bad.extend(results.into_iter().next().unwrap_or_default());
        }
    }
    (want.len(), bad)
}

fn all_logs() -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(logs_dir())
        .unwrap()
        .filter_map(|e| {
            let n = e.ok()?.file_name().into_string().ok()?;
            n.ends_with(".log").then_some(n)
        })
        .collect();
    v.sort();
    v
}

#[test]
fn every_gpsd_log_decodes_to_gpsd_s_positions() {
    let mut summary = Vec::new();
    let mut failures = Vec::new();
    for name in all_logs() {
        let data = receiver_bytes(&name);
        let (fixes, st) = decode_chunked(&data, 7);
        let (n, bad) = compare(&name, &fixes);
        summary.push(format!(
            "{name:<28} {:>6} bytes: {:>4} frames ({} bad checksum, {} bytes skipped), {:>4} fixes; {:>4} gpsd TPVs compared, {} mismatches",
            st.scan.bytes,
            st.scan.frames(),
            st.scan.bad_checksums(),
            st.scan.skipped_bytes,
            fixes.len(),
            n,
            bad.len()
        ));
        if !bad.is_empty() {
            failures.push(format!(
                "{name}: {} mismatches, e.g.\n    {}",
                bad.len(),
                bad[..bad.len().min(40)].join("\n    ")
            ));
        }
        // Whatever the chunking, the same fixes.
        let (again, _) = decode_chunked(&data, 99);
        assert_eq!(fixes, again, "{name}: chunking changed the result");
    }
    println!("{}", summary.join("\n"));
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn every_gpsd_log_parses_with_a_plausible_skip_count() {
    for name in all_logs() {
        let data = receiver_bytes(&name);
        let (_, st) = decode_chunked(&data, 3);
        assert!(st.scan.frames() > 20, "{name}: {} frames", st.scan.frames());
        // Skipped: the bytes of protocols we do not parse (SkyTraq binary, a torn first line).
        assert!(
            st.scan.skipped_bytes * 10 < st.scan.bytes,
            "{name}: {} of {} bytes skipped",
            st.scan.skipped_bytes,
            st.scan.bytes
        );
    }
}

fn walk_dir() -> PathBuf {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/flights/rtklibexplorer-walk-0827");
    assert!(
        d.join("original/gnss_1730.ubx").exists(),
        "the walk recording is missing: expected {} (CI has ../shared beside the repository)",
        d.display()
    );
    d
}

#[test]
fn the_walk_s_raw_ubx_stream_decodes_to_exactly_its_gnss_csv() {
    let d = walk_dir();
    let data = std::fs::read(d.join("original/gnss_1730.ubx")).unwrap();
    let (fixes, st) = decode_chunked(&data, 11);
    let ubx: Vec<_> = fixes
        .iter()
        .filter(|f| f.protocol == Some(Protocol::Ubx))
        .filter_map(|f| f.to_gnss_fix(0.1))
        .collect();
    let csv: Vec<_> = navfuse::sensors::logs::GnssLogReader::new(std::io::BufReader::new(
        std::fs::File::open(d.join("gnss.csv")).unwrap(),
    ))
    .unwrap()
    .map(|r| r.unwrap())
    .collect();
    assert_eq!(ubx.len(), 536, "NAV-PVT epochs");
    assert_eq!(ubx.len(), csv.len());
    // gnss.csv prints lat/lon with 9 decimals, heights, velocities and σ with 4.
    let close =
        |a: f64, b: f64, decimals: i32| (a - b).abs() <= 0.5 * 10f64.powi(-decimals) + 1e-12;
    for (o, c) in ubx.iter().zip(&csv) {
        assert!(close(o.t_s, c.t_s, 3), "{} vs {}", o.t_s, c.t_s);
        let (p, q) = (o.pos.unwrap(), c.pos.unwrap());
        assert!(
            close(p.lat_rad.to_degrees(), q.lat_rad.to_degrees(), 9),
            "t {}",
            o.t_s
        );
        assert!(
            close(p.lon_rad.to_degrees(), q.lon_rad.to_degrees(), 9),
            "t {}",
            o.t_s
        );
        assert!(close(p.alt_m, q.alt_m, 4), "t {}", o.t_s);
        for k in 0..3 {
            assert!(
                close(o.v_n.unwrap()[k], c.v_n.unwrap()[k], 4),
                "t {} v{k}",
                o.t_s
            );
            assert!(
                close(o.std_pos_ned_m.unwrap()[k], c.std_pos_ned_m.unwrap()[k], 4),
                "t {} σp{k}",
                o.t_s
            );
            assert!(
                close(o.std_v_n_mps.unwrap()[k], c.std_v_n_mps.unwrap()[k], 4),
                "t {} σv{k}",
                o.t_s
            );
        }
    }
    // The same stream's NMEA (GNGGA/GNRMC) give the same positions at NMEA's precision.
    let nmea: Vec<_> = fixes
        .iter()
        .filter(|f| f.protocol == Some(Protocol::Nmea) && f.lat_deg.is_some())
        .collect();
    assert!(nmea.len() >= 530, "{} NMEA epochs", nmea.len());
    let mut matched = 0;
    for f in &nmea {
        let t = f.t_gps_sow.unwrap();
        if let Some(u) = ubx.iter().find(|u| (u.t_s - t).abs() < 0.002) {
            let p = u.pos.unwrap();
            assert!(
                (f.lat_deg.unwrap() - p.lat_rad.to_degrees()).abs() < 1e-7,
                "t {t}"
            );
            assert!(
                (f.lon_deg.unwrap() - p.lon_rad.to_degrees()).abs() < 1e-7,
                "t {t}"
            );
            matched += 1;
        }
    }
    assert!(matched >= 530, "{matched}");
    // RXM-SFRBX of every constellation and RXM-RAWX pass as checksum-valid frames we do not use.
    assert_eq!(st.scan.bad_checksums(), 0);
    assert!(st.other_frames > 3000, "{}", st.other_frames);
}

mod properties {
    use navfuse::sensors::imu_frames::{ImuDecoder, ImuProtocol};
    use navfuse::sensors::stream::{Frame, Protocols, Scanner};
    use navfuse::sensors::{greis, ubx};
    use proptest::prelude::*;

    /// Every frame the scanner emits, re-verified from scratch (and, for UBX, found in the input).
    fn scan_verified(data: &[u8], chunks: &[usize]) -> Vec<Vec<u8>> {
        let mut s = Scanner::new(Protocols::ALL);
        let mut out = Vec::new();
        let mut i = 0;
        let mut k = 0;
        while i < data.len() {
            let n = chunks.get(k).copied().unwrap_or(64).max(1);
            k += 1;
            let j = (i + n).min(data.len());
            s.push(&data[i..j], |f| match f {
                Frame::Nmea(b) => {
                    let n = b.len();
                    let x = b[1..n - 3].iter().fold(0u8, |x, c| x ^ c);
                    let want =
                        u8::from_str_radix(std::str::from_utf8(&b[n - 2..]).unwrap(), 16).unwrap();
                    assert_eq!(x, want, "NMEA frame with a bad checksum emitted");
                    out.push(b.to_vec());
                }
                Frame::Ubx { class, id, payload } => {
                    let whole = ubx::encode(class, id, payload);
                    assert!(
                        data.windows(whole.len()).any(|w| w == whole.as_slice()),
                        "UBX frame not in the input with a valid checksum"
                    );
                    out.push(whole);
                }
                Frame::Greis(b) => {
                    let n = b.len();
                    if &b[..2] == b"NP" {
                        let cs = greis::checksum_reference(&b[..n - 2]);
                        assert_eq!(format!("{cs:02X}").as_bytes(), &b[n - 2..]);
                    } else {
                        assert_eq!(
                            greis::checksum_reference(&b[..n - 1]),
                            b[n - 1],
                            "GREIS bad checksum"
                        );
                    }
                    out.push(b.to_vec());
                }
            });
            i = j;
        }
        s.finish();
        out
    }

    fn sample_stream() -> Vec<u8> {
        // 40 kB of the walk's raw receiver stream (UBX and NMEA interleaved) and a GREIS log.
        let mut v = super::receiver_bytes("greis-binary.log");
        let ubx = std::fs::read(super::walk_dir().join("original/gnss_1730.ubx")).unwrap();
        v.extend_from_slice(&ubx[..40_000]);
        v.extend(super::receiver_bytes("nmea-rtk.log"));
        v
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn random_bytes_never_panic_and_never_pass_a_bad_frame(data in proptest::collection::vec(any::<u8>(), 0..4000), chunks in proptest::collection::vec(1usize..300, 0..40)) {
            scan_verified(&data, &chunks);
            for p in [ImuProtocol::Navfuse, ImuProtocol::Xsens, ImuProtocol::Std] {
                let mut d = ImuDecoder::new(p);
                for c in data.chunks(chunks.first().copied().unwrap_or(7)) {
                    d.push(c, |s| assert!(matches!(s.sensor_time_s, Some(t) if t.is_finite()) || s.sensor_time_s.is_none()));
                }
            }
        }

        #[test]
        fn any_chunking_gives_the_same_frames(chunks in proptest::collection::vec(1usize..2000, 1..200)) {
            let data = sample_stream();
            let whole = scan_verified(&data, &[data.len()]);
            prop_assert_eq!(scan_verified(&data, &chunks), whole);
        }

        #[test]
        fn flipped_and_truncated_streams_never_panic(flips in proptest::collection::vec((0usize..100_000, 0u8..8), 0..200), cut in 0usize..100_000) {
            let mut data = sample_stream();
            for (at, bit) in flips {
                let n = data.len();
                data[at % n] ^= 1 << bit;
            }
            let n = data.len();
            data.truncate(cut % n);
            scan_verified(&data, &[97, 13, 4096]);
        }
    }
}

#[test]
fn under_one_percent_bit_flips_99_percent_of_the_intact_frames_are_recovered() {
    use navfuse::sensors::stream::{Frame, Protocols, Scanner};
    let data = std::fs::read(walk_dir().join("original/gnss_1730.ubx")).unwrap();
    // The frames of the clean stream, with their spans.
    let mut spans: Vec<(usize, Vec<u8>)> = Vec::new();
    {
        let mut s = Scanner::new(Protocols::ALL);
        let base = data.as_ptr() as usize;
        s.push(&data, |f| {
            let b: &[u8] = match f {
                Frame::Nmea(b) | Frame::Greis(b) => b,
                Frame::Ubx { payload, .. } => {
                    // The whole frame: 6 header bytes before the payload, 2 checksum bytes after.
                    let start = payload.as_ptr() as usize - base - 6;
                    let whole = &data[start..start + payload.len() + 8];
                    spans.push((start, whole.to_vec()));
                    return;
                }
            };
            spans.push((b.as_ptr() as usize - base, b.to_vec()));
        });
    }
    // Flip one random bit in 1 % of the bytes.
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut bad = data.clone();
    let mut hit = vec![false; data.len()];
    for (i, b) in bad.iter_mut().enumerate() {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        if x % 100 == 0 {
            *b ^= 1 << ((x >> 8) % 8);
            hit[i] = true;
        }
    }
    let intact: Vec<&(usize, Vec<u8>)> = spans
        .iter()
        .filter(|(s, f)| !hit[*s..*s + f.len()].iter().any(|h| *h))
        .collect();
    let mut got: std::collections::HashMap<Vec<u8>, usize> = Default::default();
    let mut s = Scanner::new(Protocols::ALL);
    for c in bad.chunks(1500) {
        s.push(c, |f| {
            let v = match f {
                Frame::Nmea(b) | Frame::Greis(b) => b.to_vec(),
                Frame::Ubx { class, id, payload } => {
                    navfuse::sensors::ubx::encode(class, id, payload)
                }
            };
            *got.entry(v).or_default() += 1;
        });
    }
    let mut recovered = 0;
    for (_, f) in &intact {
        if let Some(n) = got.get_mut(f) {
            if *n > 0 {
                *n -= 1;
                recovered += 1;
            }
        }
    }
    let share = recovered as f64 / intact.len() as f64;
    println!(
        "{} frames, {} intact after the flips, {} recovered ({:.2} %); {} bad checksums seen",
        spans.len(),
        intact.len(),
        recovered,
        100.0 * share,
        s.stats().bad_checksums()
    );
    assert!(intact.len() > 1000);
    assert!(share >= 0.99, "{share}");
}
