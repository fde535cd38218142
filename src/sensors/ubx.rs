//! u-blox UBX binary frames (pure): framing with the Fletcher checksum, and the navigation messages.
//!
//! ```text
//!  0xB5 0x62 │ class │ id │ length (u16 LE) │ payload (length bytes) │ CK_A CK_B
//!  └─ sync ─┘ └──────────── checksummed (8-bit Fletcher) ──────────────┘
//! ```
//!
//! Decoded: NAV-PVT (0x01 0x07: time, position, NED velocity, accuracies, fix type, carrier solution),
//! HNR-PVT (0x28 0x00: a dead-reckoning receiver's high-rate blend, reported but flagged as such),
//! NAV-STATUS (0x01 0x03), NAV-TIMEGPS (0x01 0x20), NAV-TIMEUTC (0x01 0x21). Every other frame with a
//! valid checksum (RXM-RAWX, RXM-SFRBX of any constellation, ESF, MON, …) is returned as
//! [`Message::Other`] with its class and id — a frame's contents are never trusted before its
//! checksum, and a wrong length is never silently "unknown": it fails the checksum.

/// Largest payload accepted (RXM-SFRBX/RAWX of a multi-band receiver stay well below).
pub const MAX_PAYLOAD: usize = 8192;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavPvt {
    /// GPS time of week [ms].
    pub itow_ms: u32,
    pub year: u16,
    pub month: u8,
    pub day: u8,
    pub hour: u8,
    pub min: u8,
    pub sec: u8,
    /// validDate, validTime, fullyResolved, validMag bits.
    pub valid: u8,
    pub t_acc_ns: u32,
    /// Fraction of a second [ns], −1e9…1e9.
    pub nano_ns: i32,
    /// 0 no fix, 1 dead reckoning, 2 2-D, 3 3-D, 4 GNSS + DR, 5 time only.
    pub fix_type: u8,
    pub flags: u8,
    pub flags2: u8,
    pub num_sv: u8,
    pub lon_deg: f64,
    pub lat_deg: f64,
    /// Height above the ellipsoid [m].
    pub height_m: f64,
    pub h_msl_m: f64,
    pub h_acc_m: f64,
    pub v_acc_m: f64,
    pub vel_ned_mps: [f64; 3],
    pub g_speed_mps: f64,
    pub head_mot_deg: f64,
    pub s_acc_mps: f64,
    pub head_acc_deg: f64,
    pub pdop: f64,
    /// flags3 bit 0: the lat/lon/height are invalid.
    pub invalid_llh: bool,
    /// Heading of vehicle (protocol ≥ 15, with headVehValid) [deg].
    pub head_veh_deg: Option<f64>,
}

impl NavPvt {
    pub fn gnss_fix_ok(&self) -> bool {
        self.flags & 0x01 != 0
    }
    pub fn diff_soln(&self) -> bool {
        self.flags & 0x02 != 0
    }
    /// 0 none, 1 RTK float, 2 RTK fixed.
    pub fn carr_soln(&self) -> u8 {
        self.flags >> 6
    }
    pub fn valid_date(&self) -> bool {
        self.valid & 0x01 != 0
    }
    pub fn valid_time(&self) -> bool {
        self.valid & 0x02 != 0
    }
}

/// HNR-PVT (0x28 0x00): the high-rate solution of a u-blox dead-reckoning receiver — already blended
/// with the receiver's own IMU. It carries ground speed and course, no NED velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HnrPvt {
    pub itow_ms: u32,
    pub year: u16,
    pub month: u8,
    pub day: u8,
    pub hour: u8,
    pub min: u8,
    pub sec: u8,
    pub valid: u8,
    pub nano_ns: i32,
    pub gps_fix: u8,
    pub flags: u8,
    pub lon_deg: f64,
    pub lat_deg: f64,
    pub height_m: f64,
    pub h_msl_m: f64,
    pub g_speed_mps: f64,
    pub speed_mps: f64,
    pub head_mot_deg: f64,
    pub h_acc_m: f64,
    pub v_acc_m: f64,
    pub s_acc_mps: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavStatus {
    pub itow_ms: u32,
    pub gps_fix: u8,
    pub flags: u8,
    pub fix_stat: u8,
    pub flags2: u8,
    pub ttff_ms: u32,
    pub msss_ms: u32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavTimeGps {
    pub itow_ms: u32,
    pub ftow_ns: i32,
    pub week: i16,
    pub leap_s: i8,
    /// towValid, weekValid, leapSValid bits.
    pub valid: u8,
    pub t_acc_ns: u32,
}

impl NavTimeGps {
    pub fn leap_valid(&self) -> bool {
        self.valid & 0x04 != 0
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavTimeUtc {
    pub itow_ms: u32,
    pub t_acc_ns: u32,
    pub nano_ns: i32,
    pub year: u16,
    pub month: u8,
    pub day: u8,
    pub hour: u8,
    pub min: u8,
    pub sec: u8,
    pub valid: u8,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    NavPvt(NavPvt),
    HnrPvt(HnrPvt),
    NavStatus(NavStatus),
    NavTimeGps(NavTimeGps),
    NavTimeUtc(NavTimeUtc),
    /// A checksum-valid frame navfuse does not decode (class, id, payload length).
    Other(u8, u8, u16),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum UbxError {
    #[error("UBX {0:#04x}/{1:#04x}: payload of {2} bytes is too short")]
    Short(u8, u8, usize),
}

/// What the framer found at the start of a buffer (which begins with 0xB5 0x62).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Framed {
    /// A frame of `len` bytes; `ok`: its checksum holds.
    Frame {
        len: usize,
        ok: bool,
    },
    Incomplete,
    /// A length beyond [`MAX_PAYLOAD`].
    No,
}

/// The 8-bit Fletcher checksum over class, id, length and payload.
#[inline]
pub fn fletcher(data: &[u8]) -> (u8, u8) {
    // Sums in u32 over blocks, reduced mod 256 at the end (mod 256 is what wrapping u8 does).
    let (mut a, mut b) = (0u32, 0u32);
    for chunk in data.chunks(4096) {
        for &x in chunk {
            a += x as u32;
            b += a;
        }
        a &= 0xff;
        b &= 0xff;
    }
    (a as u8, b as u8)
}

pub fn frame(buf: &[u8]) -> Framed {
    debug_assert!(buf.starts_with(&[0xB5, 0x62]));
    if buf.len() < 6 {
        return Framed::Incomplete;
    }
    let n = u16::from_le_bytes([buf[4], buf[5]]) as usize;
    if n > MAX_PAYLOAD {
        return Framed::No;
    }
    let len = 8 + n;
    if buf.len() < len {
        return Framed::Incomplete;
    }
    let (a, b) = fletcher(&buf[2..6 + n]);
    Framed::Frame {
        len,
        ok: a == buf[6 + n] && b == buf[7 + n],
    }
}

/// A whole frame with its checksum (for writers and tests).
pub fn encode(class: u8, id: u8, payload: &[u8]) -> Vec<u8> {
    let mut v = vec![0xB5, 0x62, class, id];
    v.extend_from_slice(&(payload.len() as u16).to_le_bytes());
    v.extend_from_slice(payload);
    let (a, b) = fletcher(&v[2..]);
    v.push(a);
    v.push(b);
    v
}

struct R<'a>(&'a [u8]);
impl R<'_> {
    fn u1(&self, o: usize) -> u8 {
        self.0[o]
    }
    fn i1(&self, o: usize) -> i8 {
        self.0[o] as i8
    }
    fn u2(&self, o: usize) -> u16 {
        u16::from_le_bytes([self.0[o], self.0[o + 1]])
    }
    fn i2(&self, o: usize) -> i16 {
        self.u2(o) as i16
    }
    fn u4(&self, o: usize) -> u32 {
        u32::from_le_bytes([self.0[o], self.0[o + 1], self.0[o + 2], self.0[o + 3]])
    }
    fn i4(&self, o: usize) -> i32 {
        self.u4(o) as i32
    }
}

/// Decodes the payload of a checksum-valid frame.
pub fn decode(class: u8, id: u8, p: &[u8]) -> Result<Message, UbxError> {
    let r = R(p);
    let need = |n: usize| {
        if p.len() < n {
            Err(UbxError::Short(class, id, p.len()))
        } else {
            Ok(())
        }
    };
    Ok(match (class, id) {
        (0x01, 0x07) => {
            // 84 bytes in protocol 14 (u-blox 7), 92 from protocol 15 on.
            need(84)?;
            let flags = r.u1(21);
            let head_veh = (p.len() >= 92 && flags & 0x20 != 0).then(|| r.i4(84) as f64 * 1e-5);
            Message::NavPvt(NavPvt {
                itow_ms: r.u4(0),
                year: r.u2(4),
                month: r.u1(6),
                day: r.u1(7),
                hour: r.u1(8),
                min: r.u1(9),
                sec: r.u1(10),
                valid: r.u1(11),
                t_acc_ns: r.u4(12),
                nano_ns: r.i4(16),
                fix_type: r.u1(20),
                flags,
                flags2: r.u1(22),
                num_sv: r.u1(23),
                lon_deg: r.i4(24) as f64 * 1e-7,
                lat_deg: r.i4(28) as f64 * 1e-7,
                height_m: r.i4(32) as f64 * 1e-3,
                h_msl_m: r.i4(36) as f64 * 1e-3,
                h_acc_m: r.u4(40) as f64 * 1e-3,
                v_acc_m: r.u4(44) as f64 * 1e-3,
                vel_ned_mps: [
                    r.i4(48) as f64 * 1e-3,
                    r.i4(52) as f64 * 1e-3,
                    r.i4(56) as f64 * 1e-3,
                ],
                g_speed_mps: r.i4(60) as f64 * 1e-3,
                head_mot_deg: r.i4(64) as f64 * 1e-5,
                s_acc_mps: r.u4(68) as f64 * 1e-3,
                head_acc_deg: r.u4(72) as f64 * 1e-5,
                pdop: r.u2(76) as f64 * 0.01,
                invalid_llh: p.len() >= 79 && r.u1(78) & 0x01 != 0,
                head_veh_deg: head_veh,
            })
        }
        (0x28, 0x00) => {
            need(72)?;
            Message::HnrPvt(HnrPvt {
                itow_ms: r.u4(0),
                year: r.u2(4),
                month: r.u1(6),
                day: r.u1(7),
                hour: r.u1(8),
                min: r.u1(9),
                sec: r.u1(10),
                valid: r.u1(11),
                nano_ns: r.i4(12),
                gps_fix: r.u1(16),
                flags: r.u1(17),
                lon_deg: r.i4(20) as f64 * 1e-7,
                lat_deg: r.i4(24) as f64 * 1e-7,
                height_m: r.i4(28) as f64 * 1e-3,
                h_msl_m: r.i4(32) as f64 * 1e-3,
                g_speed_mps: r.i4(36) as f64 * 1e-3,
                speed_mps: r.i4(40) as f64 * 1e-3,
                head_mot_deg: r.i4(44) as f64 * 1e-5,
                h_acc_m: r.u4(52) as f64 * 1e-3,
                v_acc_m: r.u4(56) as f64 * 1e-3,
                s_acc_mps: r.u4(60) as f64 * 1e-3,
            })
        }
        (0x01, 0x03) => {
            need(16)?;
            Message::NavStatus(NavStatus {
                itow_ms: r.u4(0),
                gps_fix: r.u1(4),
                flags: r.u1(5),
                fix_stat: r.u1(6),
                flags2: r.u1(7),
                ttff_ms: r.u4(8),
                msss_ms: r.u4(12),
            })
        }
        (0x01, 0x20) => {
            need(16)?;
            Message::NavTimeGps(NavTimeGps {
                itow_ms: r.u4(0),
                ftow_ns: r.i4(4),
                week: r.i2(8),
                leap_s: r.i1(10),
                valid: r.u1(11),
                t_acc_ns: r.u4(12),
            })
        }
        (0x01, 0x21) => {
            need(20)?;
            Message::NavTimeUtc(NavTimeUtc {
                itow_ms: r.u4(0),
                t_acc_ns: r.u4(4),
                nano_ns: r.i4(8),
                year: r.u2(12),
                month: r.u1(14),
                day: r.u1(15),
                hour: r.u1(16),
                min: r.u1(17),
                sec: r.u1(18),
                valid: r.u1(19),
            })
        }
        _ => Message::Other(class, id, p.len() as u16),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_and_bad_checksums_are_seen() {
        let mut p = vec![0u8; 16];
        p[8..10].copy_from_slice(&2381i16.to_le_bytes());
        p[10] = 18;
        p[11] = 0x07;
        let f = encode(0x01, 0x20, &p);
        assert_eq!(frame(&f), Framed::Frame { len: 24, ok: true });
        assert_eq!(frame(&f[..10]), Framed::Incomplete);
        let mut bad = f.clone();
        bad[12] ^= 0x40;
        assert_eq!(frame(&bad), Framed::Frame { len: 24, ok: false });
        let Message::NavTimeGps(t) = decode(0x01, 0x20, &p).unwrap() else {
            panic!()
        };
        assert_eq!((t.week, t.leap_s), (2381, 18));
        assert!(t.leap_valid());
        assert!(decode(0x01, 0x07, &p).is_err());
        assert_eq!(decode(0x02, 0x15, &p).unwrap(), Message::Other(2, 0x15, 16));
    }
}
