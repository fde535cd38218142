//! IMU binary frames (pure): three protocols, streaming, checksummed where the protocol allows.
//!
//! **navfuse IMU frame** (what `navfuse replay --to-pty` writes for any logged IMU), 46 bytes, LE:
//! ```text
//!  off size
//!   0   2  sync 0xA5 0x5A
//!   2   1  version (1)
//!   3   1  flags: bit 0 = increments (Δθ rad, Δv m/s over dt), else rates (rad/s, m/s²)
//!   4   4  sample counter (u32, wraps)
//!   8   8  sensor time [µs] (u64, the sensor's own clock)
//!  16   4  dt [µs] (u32: the increment's interval; for rates the nominal period)
//!  20  12  gyro x, y, z (3 × f32), body FRD
//!  32  12  accel x, y, z (3 × f32), body FRD
//!  44   2  CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over bytes 2…43
//! ```
//!
//! **Xsens MTData2** (MT Low-Level Communication Protocol, message 0x36), the vendor protocol many
//! survey IMUs (MTi-G, MTi-600/680 series) speak:
//! ```text
//!  0xFA │ BID 0xFF │ MID 0x36 │ LEN (1 byte; 0xFF: 2-byte big-endian length follows) │ data │ CS
//!  CS: the sum of every byte from BID to CS is 0 (mod 256)
//!  data: packets of { data id (u16 BE) │ size (u8) │ value (big-endian) }
//! ```
//! Used: PacketCounter 0x1020, SampleTimeFine 0x1060 (10 kHz ticks), DeltaV 0x4010, Acceleration 0x4020,
//! RateOfTurn 0x8020, DeltaQ 0x8030, as float32 or float64 (the id's low two bits). The Xsens sensor
//! frame is x forward, y left, z up; values are turned into FRD as (x, −y, −z).
//!
//! **The seed study's `.std` record**: 32 bytes LE without sync or checksum — f64 time [s], 3 × i32
//! angle increments (× 0.1 in the configured unit), 3 × i32 velocity increments (× 0.05 / 2¹⁵ m/s).
//! Records are accepted only while their times increase plausibly; after garbage the decoder slides
//! byte by byte until three consecutive records agree again.

use serde::Serialize;

/// One IMU sample as the sensor gave it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    pub counter: Option<u32>,
    /// The sensor's own time stamp [s] (its clock, not the host's).
    pub sensor_time_s: Option<f64>,
    pub data: ImuData,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ImuData {
    Rates {
        gyro_radps: [f64; 3],
        accel_mps2: [f64; 3],
    },
    Increments {
        dtheta_rad: [f64; 3],
        dvel_mps: [f64; 3],
        dt_s: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ImuProtocol {
    Navfuse,
    Xsens,
    Std,
}

/// Angle unit of the `.std` record's increments (before the × 0.1 scale).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StdAngleUnit {
    ArcSec,
    MicroRad,
    MilliDeg,
}

impl StdAngleUnit {
    pub fn rad(&self) -> f64 {
        match self {
            StdAngleUnit::ArcSec => std::f64::consts::PI / (180.0 * 3600.0),
            StdAngleUnit::MicroRad => 1e-6,
            StdAngleUnit::MilliDeg => std::f64::consts::PI / 180_000.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct ImuStats {
    pub bytes: u64,
    pub frames: u64,
    pub bad_checksum: u64,
    pub skipped_bytes: u64,
    /// Frames with a valid checksum but unusable contents (no inertial data, NaN).
    pub malformed: u64,
}

pub const NAVFUSE_FRAME_LEN: usize = 46;
const NAVFUSE_SYNC: [u8; 2] = [0xA5, 0x5A];

/// CRC-16/CCITT-FALSE.
pub fn crc16(data: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in data {
        crc ^= (b as u16) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// Encodes one navfuse IMU frame.
pub fn encode_navfuse(
    counter: u32,
    sensor_time_us: u64,
    data: &ImuData,
) -> [u8; NAVFUSE_FRAME_LEN] {
    let mut f = [0u8; NAVFUSE_FRAME_LEN];
    f[0..2].copy_from_slice(&NAVFUSE_SYNC);
    f[2] = 1;
    let (flags, dt_s, g, a) = match *data {
        ImuData::Rates {
            gyro_radps,
            accel_mps2,
        } => (0u8, 0.0, gyro_radps, accel_mps2),
        ImuData::Increments {
            dtheta_rad,
            dvel_mps,
            dt_s,
        } => (1u8, dt_s, dtheta_rad, dvel_mps),
    };
    f[3] = flags;
    f[4..8].copy_from_slice(&counter.to_le_bytes());
    f[8..16].copy_from_slice(&sensor_time_us.to_le_bytes());
    f[16..20]
        .copy_from_slice(&((dt_s * 1e6).round().clamp(0.0, u32::MAX as f64) as u32).to_le_bytes());
    for k in 0..3 {
        f[20 + 4 * k..24 + 4 * k].copy_from_slice(&(g[k] as f32).to_le_bytes());
        f[32 + 4 * k..36 + 4 * k].copy_from_slice(&(a[k] as f32).to_le_bytes());
    }
    let crc = crc16(&f[2..44]);
    f[44..46].copy_from_slice(&crc.to_le_bytes());
    f
}

fn f32le(b: &[u8], o: usize) -> f64 {
    f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]) as f64
}

fn decode_navfuse(f: &[u8]) -> Option<ImuSample> {
    if f[2] != 1 {
        return None;
    }
    let counter = u32::from_le_bytes(f[4..8].try_into().ok()?);
    let t_us = u64::from_le_bytes(f[8..16].try_into().ok()?);
    let dt_us = u32::from_le_bytes(f[16..20].try_into().ok()?);
    let g = [f32le(f, 20), f32le(f, 24), f32le(f, 28)];
    let a = [f32le(f, 32), f32le(f, 36), f32le(f, 40)];
    if !g.iter().chain(&a).all(|x| x.is_finite()) {
        return None;
    }
    let data = if f[3] & 1 != 0 {
        if dt_us == 0 {
            return None;
        }
        ImuData::Increments {
            dtheta_rad: g,
            dvel_mps: a,
            dt_s: dt_us as f64 * 1e-6,
        }
    } else {
        ImuData::Rates {
            gyro_radps: g,
            accel_mps2: a,
        }
    };
    Some(ImuSample {
        counter: Some(counter),
        sensor_time_s: Some(t_us as f64 * 1e-6),
        data,
    })
}

/// Encodes one Xsens MTData2 message (float32) with counter, fine time, rate of turn and
/// acceleration given in FRD (turned into the Xsens sensor frame).
pub fn encode_xsens(
    counter: u16,
    time_fine: u32,
    gyro_frd: [f64; 3],
    accel_frd: [f64; 3],
) -> Vec<u8> {
    let mut data = Vec::new();
    let mut item = |id: u16, bytes: &[u8]| {
        data.extend_from_slice(&id.to_be_bytes());
        data.push(bytes.len() as u8);
        data.extend_from_slice(bytes);
    };
    item(0x1020, &counter.to_be_bytes());
    item(0x1060, &time_fine.to_be_bytes());
    let flu = |v: [f64; 3]| [v[0], -v[1], -v[2]];
    let vec = |v: [f64; 3]| {
        let mut b = Vec::new();
        for x in flu(v) {
            b.extend_from_slice(&(x as f32).to_be_bytes());
        }
        b
    };
    item(0x8020, &vec(gyro_frd));
    item(0x4020, &vec(accel_frd));
    let mut m = vec![0xFA, 0xFF, 0x36];
    if data.len() < 0xFF {
        m.push(data.len() as u8);
    } else {
        m.push(0xFF);
        m.extend_from_slice(&(data.len() as u16).to_be_bytes());
    }
    m.extend_from_slice(&data);
    let sum: u8 = m[1..].iter().fold(0u8, |s, b| s.wrapping_add(*b));
    m.push(0u8.wrapping_sub(sum));
    m
}

fn decode_xsens(data: &[u8]) -> Option<ImuSample> {
    let mut i = 0;
    let (mut counter, mut tfine) = (None, None);
    let (mut gyro, mut acc, mut dv, mut dq) = (None, None, None, None);
    while i + 3 <= data.len() {
        let id = u16::from_be_bytes([data[i], data[i + 1]]);
        let n = data[i + 2] as usize;
        let v = data.get(i + 3..i + 3 + n)?;
        i += 3 + n;
        let floats = |count: usize| -> Option<Vec<f64>> {
            match (id & 0x3, n) {
                (0, l) if l == 4 * count => Some(
                    v.chunks_exact(4)
                        .map(|c| f32::from_be_bytes([c[0], c[1], c[2], c[3]]) as f64)
                        .collect(),
                ),
                (3, l) if l == 8 * count => Some(
                    v.chunks_exact(8)
                        .map(|c| f64::from_be_bytes(c.try_into().expect("8 bytes")))
                        .collect(),
                ),
                _ => None,
            }
        };
        match id & 0xFFF0 {
            0x1020 if n == 2 => counter = Some(u16::from_be_bytes([v[0], v[1]]) as u32),
            0x1060 if n == 4 => tfine = Some(u32::from_be_bytes([v[0], v[1], v[2], v[3]])),
            0x8020 => gyro = floats(3),
            0x4020 => acc = floats(3),
            0x4010 => dv = floats(3),
            0x8030 => dq = floats(4),
            _ => {}
        }
    }
    let frd = |v: &[f64]| [v[0], -v[1], -v[2]];
    let data = match (gyro, acc, dq, dv) {
        (Some(g), Some(a), _, _) => ImuData::Rates {
            gyro_radps: frd(&g),
            accel_mps2: frd(&a),
        },
        (_, _, Some(q), Some(v)) => {
            // ΔQ = (cos(|θ|/2), sin(|θ|/2)·θ/|θ|) → rotation vector θ. The interval is the
            // output period, which MTData2 does not carry: derived from SampleTimeFine upstream.
            let s = (q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
            let ang = 2.0 * s.atan2(q[0]);
            let k = if s > 1e-15 { ang / s } else { 2.0 };
            ImuData::Increments {
                dtheta_rad: frd(&[q[1] * k, q[2] * k, q[3] * k]),
                dvel_mps: frd(&v),
                dt_s: 0.0,
            }
        }
        _ => return None,
    };
    let ok = match &data {
        ImuData::Rates {
            gyro_radps,
            accel_mps2,
        } => gyro_radps.iter().chain(accel_mps2).all(|x| x.is_finite()),
        ImuData::Increments {
            dtheta_rad,
            dvel_mps,
            ..
        } => dtheta_rad.iter().chain(dvel_mps).all(|x| x.is_finite()),
    };
    ok.then_some(ImuSample {
        counter,
        sensor_time_s: tfine.map(|t| t as f64 * 1e-4),
        data,
    })
}

pub const STD_RECORD_LEN: usize = 32;

/// Encodes one `.std` record.
pub fn encode_std(
    t_s: f64,
    dtheta_rad: [f64; 3],
    dvel_mps: [f64; 3],
    unit: StdAngleUnit,
) -> [u8; 32] {
    let mut r = [0u8; 32];
    r[0..8].copy_from_slice(&t_s.to_le_bytes());
    for k in 0..3 {
        let a = (dtheta_rad[k] / (0.1 * unit.rad())).round() as i32;
        let v = (dvel_mps[k] / (0.05 / 32768.0)).round() as i32;
        r[8 + 4 * k..12 + 4 * k].copy_from_slice(&a.to_le_bytes());
        r[20 + 4 * k..24 + 4 * k].copy_from_slice(&v.to_le_bytes());
    }
    r
}

fn std_fields(r: &[u8], unit: StdAngleUnit) -> (f64, [f64; 3], [f64; 3]) {
    let t = f64::from_le_bytes(r[0..8].try_into().expect("8 bytes"));
    let i = |o: usize| i32::from_le_bytes(r[o..o + 4].try_into().expect("4 bytes")) as f64;
    let s = 0.1 * unit.rad();
    let v = 0.05 / 32768.0;
    (
        t,
        [i(8) * s, i(12) * s, i(16) * s],
        [i(20) * v, i(24) * v, i(28) * v],
    )
}

/// A plausible record time (finite, a GPS-week-like or a run time, not absurd).
fn std_time_ok(t: f64) -> bool {
    t.is_finite() && (0.0..1.0e9).contains(&t)
}

/// The streaming decoder of one IMU port.
#[derive(Debug, Clone)]
pub struct ImuDecoder {
    pub protocol: ImuProtocol,
    pub std_unit: StdAngleUnit,
    buf: Vec<u8>,
    stats: ImuStats,
    std_last_t: Option<f64>,
    /// Last Xsens fine time, to give ΔQ/ΔV their interval.
    xsens_last_tfine: Option<f64>,
}

impl ImuDecoder {
    pub fn new(protocol: ImuProtocol) -> Self {
        ImuDecoder {
            protocol,
            std_unit: StdAngleUnit::ArcSec,
            buf: Vec::with_capacity(1024),
            stats: ImuStats::default(),
            std_last_t: None,
            xsens_last_tfine: None,
        }
    }

    pub fn stats(&self) -> &ImuStats {
        &self.stats
    }

    pub fn push<F: FnMut(ImuSample)>(&mut self, data: &[u8], mut on: F) {
        self.stats.bytes += data.len() as u64;
        self.buf.extend_from_slice(data);
        let used = match self.protocol {
            ImuProtocol::Navfuse => self.scan_navfuse(&mut on),
            ImuProtocol::Xsens => self.scan_xsens(&mut on),
            ImuProtocol::Std => self.scan_std(&mut on),
        };
        self.buf.drain(..used);
        if self.buf.len() > 4096 {
            let drop = self.buf.len() - 4096;
            self.stats.skipped_bytes += drop as u64;
            self.buf.drain(..drop);
        }
    }

    fn scan_navfuse<F: FnMut(ImuSample)>(&mut self, on: &mut F) -> usize {
        let b = &self.buf;
        let mut i = 0;
        while i < b.len() {
            if b[i] != NAVFUSE_SYNC[0] {
                self.stats.skipped_bytes += 1;
                i += 1;
                continue;
            }
            if i + 1 >= b.len() {
                return i;
            }
            if b[i + 1] != NAVFUSE_SYNC[1] {
                self.stats.skipped_bytes += 1;
                i += 1;
                continue;
            }
            if i + NAVFUSE_FRAME_LEN > b.len() {
                return i;
            }
            let f = &b[i..i + NAVFUSE_FRAME_LEN];
            if crc16(&f[2..44]) != u16::from_le_bytes([f[44], f[45]]) {
                self.stats.bad_checksum += 1;
                self.stats.skipped_bytes += 1;
                i += 1;
                continue;
            }
            match decode_navfuse(f) {
                Some(s) => {
                    self.stats.frames += 1;
                    on(s);
                }
                None => self.stats.malformed += 1,
            }
            i += NAVFUSE_FRAME_LEN;
        }
        i
    }

    fn scan_xsens<F: FnMut(ImuSample)>(&mut self, on: &mut F) -> usize {
        let mut i = 0;
        let n = self.buf.len();
        while i < n {
            let b = &self.buf;
            if b[i] != 0xFA {
                self.stats.skipped_bytes += 1;
                i += 1;
                continue;
            }
            if i + 4 > n {
                return i;
            }
            let (hdr, len) = if b[i + 3] == 0xFF {
                if i + 6 > n {
                    return i;
                }
                (6, u16::from_be_bytes([b[i + 4], b[i + 5]]) as usize)
            } else {
                (4, b[i + 3] as usize)
            };
            if b[i + 1] != 0xFF || len > 2048 {
                self.stats.skipped_bytes += 1;
                i += 1;
                continue;
            }
            let total = hdr + len + 1;
            if i + total > n {
                return i;
            }
            let sum = b[i + 1..i + total]
                .iter()
                .fold(0u8, |s, x| s.wrapping_add(*x));
            if sum != 0 {
                self.stats.bad_checksum += 1;
                self.stats.skipped_bytes += 1;
                i += 1;
                continue;
            }
            if b[i + 2] == 0x36 {
                match decode_xsens(&b[i + hdr..i + hdr + len]) {
                    Some(mut s) => {
                        if let ImuData::Increments { dt_s, .. } = &mut s.data {
                            *dt_s = match (s.sensor_time_s, self.xsens_last_tfine) {
                                (Some(t), Some(t0)) if t > t0 && t - t0 < 1.0 => t - t0,
                                _ => 0.0,
                            };
                        }
                        self.xsens_last_tfine = s.sensor_time_s;
                        let usable =
                            !matches!(s.data, ImuData::Increments { dt_s, .. } if dt_s <= 0.0);
                        if usable {
                            self.stats.frames += 1;
                            on(s);
                        } else {
                            self.stats.malformed += 1;
                        }
                    }
                    None => self.stats.malformed += 1,
                }
            }
            i += total;
        }
        i
    }

    fn scan_std<F: FnMut(ImuSample)>(&mut self, on: &mut F) -> usize {
        let mut i = 0;
        let n = self.buf.len();
        let unit = self.std_unit;
        while i + STD_RECORD_LEN <= n {
            let (t, dth, dv) = std_fields(&self.buf[i..i + STD_RECORD_LEN], unit);
            let plausible = |t: f64, last: Option<f64>| {
                std_time_ok(t) && last.is_none_or(|l| t > l && t - l < 1.0)
            };
            if plausible(t, self.std_last_t) {
                // A record after a gap in sync must be confirmed by the next two.
                if self.std_last_t.is_none() {
                    if i + 3 * STD_RECORD_LEN > n {
                        return i;
                    }
                    let t1 = std_fields(&self.buf[i + 32..i + 64], unit).0;
                    let t2 = std_fields(&self.buf[i + 64..i + 96], unit).0;
                    if !(plausible(t1, Some(t)) && plausible(t2, Some(t1))) {
                        self.stats.skipped_bytes += 1;
                        i += 1;
                        continue;
                    }
                }
                let dt = self.std_last_t.map(|l| t - l).unwrap_or(0.0);
                self.std_last_t = Some(t);
                self.stats.frames += 1;
                if dt > 0.0 {
                    on(ImuSample {
                        counter: None,
                        sensor_time_s: Some(t),
                        data: ImuData::Increments {
                            dtheta_rad: dth,
                            dvel_mps: dv,
                            dt_s: dt,
                        },
                    });
                }
                i += STD_RECORD_LEN;
            } else {
                // Out of step: resynchronize byte by byte.
                self.std_last_t = None;
                self.stats.skipped_bytes += 1;
                i += 1;
            }
        }
        i
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_three_frame_kinds_round_trip_in_any_chunking_and_resync() {
        let d = ImuData::Rates {
            gyro_radps: [0.01, -0.02, 0.5],
            accel_mps2: [0.1, 0.2, -9.8],
        };
        let mut nav = Vec::new();
        for k in 0..20u32 {
            nav.extend_from_slice(&encode_navfuse(k, 1_000_000 + 5000 * k as u64, &d));
            if k == 7 {
                nav.extend_from_slice(&[0xA5, 0x5A, 1, 2, 3]); // garbage with a sync
            }
        }
        let mut xs = Vec::new();
        for k in 0..20u16 {
            xs.extend(encode_xsens(
                k,
                10_000 + 50 * k as u32,
                [0.01, -0.02, 0.5],
                [0.1, 0.2, -9.8],
            ));
        }
        xs[30] ^= 0x10; // one corrupt message
        let mut st = Vec::new();
        for k in 0..20 {
            st.extend_from_slice(&encode_std(
                100.0 + 0.01 * k as f64,
                [1e-4, 2e-4, -3e-4],
                [1e-3, 0.0, -0.098],
                StdAngleUnit::ArcSec,
            ));
        }
        let mut st_garbage = vec![0x13, 0x37, 0x42];
        st_garbage.extend_from_slice(&st);
        for (proto, bytes, want) in [
            (ImuProtocol::Navfuse, &nav, 20usize),
            (ImuProtocol::Xsens, &xs, 19),
            (ImuProtocol::Std, &st, 19),
            (ImuProtocol::Std, &st_garbage, 19),
        ] {
            for chunk in [1, 3, 17, 1000] {
                let mut dec = ImuDecoder::new(proto);
                let mut got = Vec::new();
                for c in bytes.chunks(chunk) {
                    dec.push(c, |s| got.push(s));
                }
                assert_eq!(got.len(), want, "{proto:?} chunk {chunk}");
            }
        }
        let mut dec = ImuDecoder::new(ImuProtocol::Navfuse);
        let mut got = Vec::new();
        dec.push(&nav, |s| got.push(s));
        let ImuData::Rates { gyro_radps, .. } = got[3].data else {
            panic!()
        };
        assert_eq!(gyro_radps[2], 0.5f32 as f64);
        assert_eq!(got[3].counter, Some(3));
        let mut dec = ImuDecoder::new(ImuProtocol::Xsens);
        let mut got = Vec::new();
        dec.push(&xs, |s| got.push(s));
        let ImuData::Rates {
            gyro_radps,
            accel_mps2,
        } = got[0].data
        else {
            panic!()
        };
        assert!(
            (gyro_radps[1] + 0.02).abs() < 1e-7 && (accel_mps2[2] + 9.8).abs() < 1e-6,
            "FRD back"
        );
    }
}
