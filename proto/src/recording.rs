//! The raw flight recording: every byte every port delivered, with its host arrival time, and the
//! node's other inputs (port lost/restored, the 10 Hz tick), in the order the fuser consumed them — so
//! that replaying a recording through the fuser reproduces the live run bit for bit.
//!
//! File layout (little-endian):
//! ```text
//!  "NAVFUSE-REC\n" (12 bytes) │ version u16 = 1 │ header length u32 │ header (JSON, [`RecordingHeader`])
//!  then records, each:
//!  kind u8 (0 data, 1 port lost, 2 port restored, 3 tick) │ port u8 │ t_host_ns u64 │ length u32 │
//!  bytes (length) │ CRC-32 (IEEE) u32 of everything from kind to the last byte
//! ```
//! A file cut off by a power cut ends in a torn record: the reader stops there and says so; everything
//! before it is intact (the CRC of each record proves it). Files are rotated by size; each rotated
//! file has its own header, and a directory of them (`*.nfrec`) replays in name order
//! ([`recording_files`]).
//!
//! Here, beside the wire types, so that a tool reading a flight (the Foxglove export) needs this crate
//! only; the node's recorder and replay use it through `navfuse::fuse::record`.

use serde::{Deserialize, Serialize};
use std::io::Read;
use std::path::{Path, PathBuf};

pub const MAGIC: &[u8; 12] = b"NAVFUSE-REC\n";
pub const VERSION: u16 = 1;
/// Longest record accepted by the reader (a serial read never delivers this much at once).
pub const MAX_RECORD: usize = 1 << 20;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PortInfo {
    pub name: String,
    /// `imu` or `gnss`.
    pub kind: String,
    pub protocol: String,
    pub path: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingHeader {
    pub node: String,
    pub navfuse_version: String,
    /// Host wall clock at the start (for people; the records use the monotonic clock).
    pub started_utc: String,
    /// Index in this list = the `port` byte of the records.
    pub ports: Vec<PortInfo>,
    /// The node configuration the flight ran with (TOML text), so a replay can use the same.
    pub config_toml: String,
    /// The navigation configuration the flight ran with (TOML text).
    pub navigation_toml: String,
    /// Sequence number of this file in a rotated recording.
    pub part: u32,
    /// The host's `CLOCK_MONOTONIC` and `CLOCK_REALTIME` [ns] at the records' time 0 (absent from
    /// recordings made before navfuse 0.2: 0), so that a replay stamps its poses as the live run.
    #[serde(default)]
    pub host_monotonic_origin_ns: u64,
    #[serde(default)]
    pub host_realtime_origin_ns: u64,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Record {
    Data {
        port: u8,
        t_host_ns: u64,
        bytes: Vec<u8>,
    },
    PortLost {
        port: u8,
        t_host_ns: u64,
    },
    PortRestored {
        port: u8,
        t_host_ns: u64,
    },
    Tick {
        t_host_ns: u64,
    },
}

impl Record {
    pub fn t_host_ns(&self) -> u64 {
        match self {
            Record::Data { t_host_ns, .. }
            | Record::PortLost { t_host_ns, .. }
            | Record::PortRestored { t_host_ns, .. }
            | Record::Tick { t_host_ns } => *t_host_ns,
        }
    }
}

/// A port name that is safe as a file name: 1–64 of `[A-Za-z0-9_.-]`, not starting with '.' (so never
/// "." or ".." and never a path).
pub fn valid_port_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && !name.starts_with('.')
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}

pub fn encode_header(h: &RecordingHeader) -> Vec<u8> {
    let json = serde_json::to_vec(h).expect("header serializes");
    let mut v = MAGIC.to_vec();
    v.extend_from_slice(&VERSION.to_le_bytes());
    v.extend_from_slice(&(json.len() as u32).to_le_bytes());
    v.extend_from_slice(&json);
    v
}

/// Appends one record to `out`.
pub fn encode_record(r: &Record, out: &mut Vec<u8>) {
    let start = out.len();
    let (kind, port, t, bytes): (u8, u8, u64, &[u8]) = match r {
        Record::Data {
            port,
            t_host_ns,
            bytes,
        } => (0, *port, *t_host_ns, bytes),
        Record::PortLost { port, t_host_ns } => (1, *port, *t_host_ns, &[]),
        Record::PortRestored { port, t_host_ns } => (2, *port, *t_host_ns, &[]),
        Record::Tick { t_host_ns } => (3, 0, *t_host_ns, &[]),
    };
    out.push(kind);
    out.push(port);
    out.extend_from_slice(&t.to_le_bytes());
    out.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(bytes);
    let crc = crc32fast::hash(&out[start..]);
    out.extend_from_slice(&crc.to_le_bytes());
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("not a navfuse recording (no NAVFUSE-REC header)")]
    NotARecording,
    #[error("recording version {0}; this reader reads version {VERSION}")]
    Version(u16),
    #[error("recording header: {0}")]
    Header(String),
    #[error("record {index}: CRC mismatch (the file is corrupt from here on)")]
    Crc { index: u64 },
    #[error("record {index}: unknown kind {kind}")]
    Kind { index: u64, kind: u8 },
    #[error("record {index}: length {len} is implausible")]
    Length { index: u64, len: usize },
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// Reads a recording from any byte source.
pub struct RecordingReader<R: Read> {
    r: R,
    pub header: RecordingHeader,
    index: u64,
    /// The file ended inside a record (a power cut): everything before it was read.
    pub torn_tail: bool,
}

fn read_full<R: Read>(r: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

impl<R: Read> RecordingReader<R> {
    pub fn new(mut r: R) -> Result<Self, RecordError> {
        let mut m = [0u8; 18];
        if read_full(&mut r, &mut m)? < 18 || &m[..12] != MAGIC {
            return Err(RecordError::NotARecording);
        }
        let v = u16::from_le_bytes([m[12], m[13]]);
        if v != VERSION {
            return Err(RecordError::Version(v));
        }
        let len = u32::from_le_bytes([m[14], m[15], m[16], m[17]]) as usize;
        if len > MAX_RECORD {
            return Err(RecordError::Header(format!("length {len}")));
        }
        let mut j = vec![0u8; len];
        if read_full(&mut r, &mut j)? < len {
            return Err(RecordError::Header("truncated".into()));
        }
        let header: RecordingHeader =
            serde_json::from_slice(&j).map_err(|e| RecordError::Header(e.to_string()))?;
        // Port names become file names on replay (`--to-pty DIR/<name>`): a crafted header must not
        // reach outside DIR.
        if let Some(p) = header.ports.iter().find(|p| !valid_port_name(&p.name)) {
            return Err(RecordError::Header(format!(
                "port name {:?} is not a plain name (letters, digits, '_', '-', '.'; 1–64 characters, not starting with '.')",
                p.name
            )));
        }
        Ok(RecordingReader {
            r,
            header,
            index: 0,
            torn_tail: false,
        })
    }

    /// The next record; `Ok(None)` at the end (check [`Self::torn_tail`]).
    pub fn next_record(&mut self) -> Result<Option<Record>, RecordError> {
        let mut h = [0u8; 14];
        let n = read_full(&mut self.r, &mut h)?;
        if n == 0 {
            return Ok(None);
        }
        if n < 14 {
            self.torn_tail = true;
            return Ok(None);
        }
        let len = u32::from_le_bytes([h[10], h[11], h[12], h[13]]) as usize;
        if len > MAX_RECORD {
            return Err(RecordError::Length {
                index: self.index,
                len,
            });
        }
        let mut body = vec![0u8; len + 4];
        if read_full(&mut self.r, &mut body)? < len + 4 {
            self.torn_tail = true;
            return Ok(None);
        }
        let mut hasher = crc32fast::Hasher::new();
        hasher.update(&h);
        hasher.update(&body[..len]);
        let crc = u32::from_le_bytes(body[len..].try_into().expect("4 bytes"));
        if hasher.finalize() != crc {
            return Err(RecordError::Crc { index: self.index });
        }
        let (kind, port) = (h[0], h[1]);
        let t_host_ns = u64::from_le_bytes(h[2..10].try_into().expect("8 bytes"));
        body.truncate(len);
        let rec = match kind {
            0 => Record::Data {
                port,
                t_host_ns,
                bytes: body,
            },
            1 => Record::PortLost { port, t_host_ns },
            2 => Record::PortRestored { port, t_host_ns },
            3 => Record::Tick { t_host_ns },
            k => {
                return Err(RecordError::Kind {
                    index: self.index,
                    kind: k,
                });
            }
        };
        self.index += 1;
        Ok(Some(rec))
    }
}

/// The files of a recording: `p` itself, or a directory's `*.nfrec` files in name order (the order
/// they were rotated in). The errors name the path.
pub fn recording_files(p: &Path) -> std::io::Result<Vec<PathBuf>> {
    if !p.is_dir() {
        return Ok(vec![p.to_path_buf()]);
    }
    let mut v: Vec<PathBuf> = std::fs::read_dir(p)
        .map_err(|e| std::io::Error::new(e.kind(), format!("cannot read {}: {e}", p.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "nfrec"))
        .collect();
    v.sort();
    if v.is_empty() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::NotFound,
            format!("{}: no .nfrec files", p.display()),
        ));
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    #[test]
    fn port_names_that_are_paths_are_refused() {
        for ok in ["imu", "gnss-2", "ubx_1.port"] {
            assert!(super::valid_port_name(ok), "{ok}");
        }
        for bad in [
            "",
            ".",
            "..",
            "../x",
            "/etc/passwd",
            "a/b",
            ".hidden",
            "x\0",
            &"a".repeat(65),
        ] {
            assert!(!super::valid_port_name(bad), "{bad:?}");
        }
    }

    use super::*;

    fn header() -> RecordingHeader {
        RecordingHeader {
            node: "heli1".into(),
            navfuse_version: "0.1.0".into(),
            started_utc: "2026-12-14T06:00:00Z".into(),
            ports: vec![PortInfo {
                name: "imu".into(),
                kind: "imu".into(),
                protocol: "navfuse".into(),
                path: "/dev/ttyUSB0".into(),
            }],
            config_toml: String::new(),
            navigation_toml: String::new(),
            part: 0,
            host_monotonic_origin_ns: 12_345_678_900,
            host_realtime_origin_ns: 1_781_000_000_000_000_000,
        }
    }

    #[test]
    fn records_round_trip_and_a_torn_tail_loses_only_itself() {
        let recs = vec![
            Record::Data {
                port: 0,
                t_host_ns: 5,
                bytes: vec![1, 2, 3],
            },
            Record::PortLost {
                port: 1,
                t_host_ns: 6,
            },
            Record::Tick { t_host_ns: 7 },
            Record::PortRestored {
                port: 1,
                t_host_ns: 8,
            },
        ];
        let mut file = encode_header(&header());
        for r in &recs {
            encode_record(r, &mut file);
        }
        let mut rd = RecordingReader::new(&file[..]).unwrap();
        assert_eq!(rd.header, header());
        let mut got = Vec::new();
        while let Some(r) = rd.next_record().unwrap() {
            got.push(r);
        }
        assert_eq!(got, recs);
        assert!(!rd.torn_tail);
        // Cut in the last record.
        let cut = &file[..file.len() - 3];
        let mut rd = RecordingReader::new(cut).unwrap();
        let mut n = 0;
        while rd.next_record().unwrap().is_some() {
            n += 1;
        }
        assert_eq!(n, 3);
        assert!(rd.torn_tail);
        // A flipped bit is caught.
        let mut bad = file.clone();
        let k = bad.len() - 10;
        bad[k] ^= 4;
        let mut rd = RecordingReader::new(&bad[..]).unwrap();
        let mut err = None;
        loop {
            match rd.next_record() {
                Ok(Some(_)) => {}
                Ok(None) => break,
                Err(e) => {
                    err = Some(e);
                    break;
                }
            }
        }
        assert!(matches!(err, Some(RecordError::Crc { .. })));
        assert!(matches!(
            RecordingReader::new(&b"hello"[..]),
            Err(RecordError::NotARecording)
        ));
    }
}
