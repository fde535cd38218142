//! Parser throughput (criterion), in MB/s over real receiver streams from ../shared (repeated to a few
//! megabytes), fed in 4 kB chunks as a serial port delivers them:
//! - `ubx`: the UBX frames of the walk recording (NAV-PVT, RXM-RAWX, RXM-SFRBX), full decode;
//! - `greis`: gpsd's Javad log greis-raw-2m (binary GREIS, every message checksummed), full decode;
//! - `nmea`: the NMEA sentences of the walk recording and two u-blox NMEA logs, full decode;
//! - `mixed`: the walk's raw stream as the receiver wrote it (UBX and NMEA interleaved), full decode,
//!   and the frame scanner alone.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use navfuse::sensors::gnss_decode::GnssDecoder;
use navfuse::sensors::stream::{Frame, Protocols, Scanner};
use std::hint::black_box;
use std::path::PathBuf;

fn shared(p: &str) -> Vec<u8> {
    let f = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(p);
    std::fs::read(&f)
        .unwrap_or_else(|e| panic!("{}: {e} (the benches read ../shared)", f.display()))
}

fn strip_comments(raw: Vec<u8>) -> Vec<u8> {
    let mut i = 0;
    while raw.get(i) == Some(&b'#') {
        i += raw[i..]
            .iter()
            .position(|b| *b == b'\n')
            .map_or(raw.len() - i, |k| k + 1);
    }
    raw[i..].to_vec()
}

/// The frames of one protocol of a stream, concatenated.
fn only(data: &[u8], p: Protocols) -> Vec<u8> {
    let mut out = Vec::new();
    let mut s = Scanner::new(Protocols::ALL);
    s.push(data, |f| match f {
        Frame::Nmea(b) if p.nmea => {
            out.extend_from_slice(b);
            out.extend_from_slice(b"\r\n");
        }
        Frame::Ubx { class, id, payload } if p.ubx => {
            out.extend(navfuse::sensors::ubx::encode(class, id, payload))
        }
        Frame::Greis(b) if p.greis => out.extend_from_slice(b),
        _ => {}
    });
    out
}

fn repeat(v: &[u8], bytes: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(bytes + v.len());
    while out.len() < bytes {
        out.extend_from_slice(v);
    }
    out
}

fn parsers(c: &mut Criterion) {
    let walk = shared("flights/rtklibexplorer-walk-0827/original/gnss_1730.ubx");
    let mut nmea = only(&walk, Protocols::NMEA);
    nmea.extend(strip_comments(shared("gpsd-logs/ublox-zed-f9p-nmea.log")));
    nmea.extend(strip_comments(shared("gpsd-logs/ublox-neo-m9n-nmea.log")));
    let streams = [
        (
            "ubx",
            repeat(&only(&walk, Protocols::UBX), 8 << 20),
            Protocols::UBX,
        ),
        (
            "greis",
            repeat(
                &strip_comments(shared("gpsd-logs/greis-raw-2m.log")),
                8 << 20,
            ),
            Protocols::GREIS,
        ),
        ("nmea", repeat(&nmea, 8 << 20), Protocols::NMEA),
        ("mixed", repeat(&walk, 8 << 20), Protocols::ALL),
    ];
    let mut g = c.benchmark_group("parse");
    g.sample_size(10);
    for (name, data, p) in &streams {
        g.throughput(Throughput::Bytes(data.len() as u64));
        g.bench_function(format!("{name}_decode"), |b| {
            b.iter(|| {
                let mut d = GnssDecoder::new(*p);
                let mut n = 0u64;
                for c in data.chunks(4096) {
                    d.push(c, |_| n += 1);
                }
                black_box(n)
            })
        });
    }
    let (_, mixed, _) = &streams[3];
    g.throughput(Throughput::Bytes(mixed.len() as u64));
    g.bench_function("mixed_scan_only", |b| {
        b.iter(|| {
            let mut s = Scanner::new(Protocols::ALL);
            let mut n = 0u64;
            for c in mixed.chunks(4096) {
                s.push(c, |_| n += 1);
            }
            black_box(n)
        })
    });
    g.finish();
}

criterion_group!(benches, parsers);
criterion_main!(benches);
