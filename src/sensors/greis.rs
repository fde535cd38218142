//! Javad GREIS messages (pure): framing, the 8-bit checksum, and the navigation messages.
//!
//! ```text
//!  I D │ L L L │ body (LLL bytes) ······························ │ cs │
//!  └┬┘   └─┬──┘                                                    └─ last body byte: checksum of
//!  id:     length, 3 upper-case hex digits                            every byte before it (id and
//!  2 chars '0'…'~'                                                    length included)
//!
//!  text message [NP]:  N P │ L L L │ fields, comma separated … @ │ C C │ (2 hex digits of checksum)
//! ```
//!
//! The checksum (GREIS Reference Guide, "Computing 8-bit checksum"): `cs = rotl2(cs) ^ byte` over the
//! bytes, then one last `rotl2`. `rotl2` is linear over GF(2) and has period 4, so the bytes fall into
//! four residue classes whose XORs are independent: the whole sum is four interleaved XOR reductions
//! — computed a word at a time here.
//!
//! Decoded (little-endian, the receiver's default [MF] format): [~~] receiver time, [::] epoch time
//! (epoch end), [GT] GPS time, [UO] GPS–UTC parameters (leap seconds), [PV] cartesian position and
//! velocity, [PG] geodetic position, [VG] geodetic velocity, [SG] position/velocity RMS errors, and
//! the text message [NP] (navigation position) that the seed study's reader decoded — with its
//! checksum verified, which that reader did not do. Replies [RE]/[ER] carry no checksum and are
//! skipped; every other checksum-valid message is [`Message::Other`].

/// Longest body accepted (the length field has 3 hex digits).
pub const MAX_BODY: usize = 0xFFF;

#[inline]
fn rotl2(x: u8) -> u8 {
    x.rotate_left(2)
}

/// The GREIS checksum of `data`.
pub fn checksum(data: &[u8]) -> u8 {
    // Byte i (0-based, n bytes) is rotated left 2·(n − i) bits in the end, i.e. by 2·((n − i) mod 4):
    // XOR the bytes per residue of (n − i) mod 4, rotate each class once.
    let n = data.len();
    let mut lanes = [0u8; 4];
    // Bytes from the end in groups of four line up with the residues 1, 2, 3, 4≡0.
    let (head, body) = data.split_at(n % 4);
    let mut acc = 0u32;
    for w in body.chunks_exact(4) {
        acc ^= u32::from_le_bytes([w[0], w[1], w[2], w[3]]);
    }
    // In each group [a, b, c, d] (d last), d is rotated by 2·1, c by 2·2, b by 2·3, a by 2·4 ≡ 0.
    let bytes = acc.to_le_bytes();
    lanes[0] ^= bytes[0];
    lanes[3] ^= bytes[1];
    lanes[2] ^= bytes[2];
    lanes[1] ^= bytes[3];
    // The head bytes (before the aligned groups) have distances n − i = n, n−1, … > the body's.
    for (i, &b) in head.iter().enumerate() {
        lanes[(n - i) % 4] ^= b;
    }
    let mut res = 0u8;
    for (r, &l) in lanes.iter().enumerate() {
        res ^= l.rotate_left(2 * r as u32);
    }
    res
}

/// The plain byte-by-byte form of [`checksum`] (the specification's), for tests.
pub fn checksum_reference(data: &[u8]) -> u8 {
    let mut res = 0u8;
    for &b in data {
        res = rotl2(res) ^ b;
    }
    rotl2(res)
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pv {
    pub ecef_m: [f64; 3],
    /// Position spherical error probability [m].
    pub p_sigma_m: f32,
    pub vel_ecef_mps: [f32; 3],
    pub v_sigma_mps: f32,
    /// 0 none, 1 autonomous, 2 code differential, 3 RTK float, 4 RTK fixed, 5 external.
    pub sol_type: u8,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pg {
    pub lat_rad: f64,
    pub lon_rad: f64,
    /// Ellipsoidal height [m].
    pub alt_m: f64,
    pub p_sigma_m: f32,
    pub sol_type: u8,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vg {
    /// North, east, up [m/s].
    pub vel_neu_mps: [f32; 3],
    pub v_sigma_mps: f32,
    pub sol_type: u8,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sg {
    pub hpos_m: f32,
    pub vpos_m: f32,
    pub hvel_mps: f32,
    pub vvel_mps: f32,
    pub sol_type: u8,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Uo {
    pub tot_s: u32,
    pub wnt: u16,
    pub dtls_s: i8,
    pub dn: u8,
    pub wnlsf: u16,
    pub dtlsf_s: i8,
}

impl Uo {
    /// Leap seconds in force at GPS (week mod 256 as the receiver reports `wnt`, time of week).
    pub fn leap_seconds(&self) -> i8 {
        // ICD-GPS-200 20.3.3.5.2.4: before the effectivity time the current value, after it the future.
        let now = (self.wnt as u64 % 256) * 604_800 + self.tot_s as u64;
        let eff = self.wnlsf as u64 * 604_800 + self.dn as u64 * 86_400;
        if now < eff { self.dtls_s } else { self.dtlsf_s }
    }
}

/// The text message [NP]: validity, UTC time of day, latitude, longitude (degrees), height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Np {
    pub valid: bool,
    /// UTC seconds of day.
    pub utc_s: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// [~~] receiver time: milliseconds of the receiver's day.
    ReceiverTime(u32),
    /// [::] epoch time (the epoch is complete).
    EpochEnd(u32),
    /// [GT] GPS time of week [ms] and week (modulo 1024).
    GpsTime {
        tow_ms: u32,
        week: u16,
    },
    Uo(Uo),
    Pv(Pv),
    Pg(Pg),
    Vg(Vg),
    Sg(Sg),
    Np(Np),
    /// A checksum-valid message navfuse does not use (its id).
    Other([u8; 2]),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum GreisError {
    #[error("[{a}{b}]: body of {2} bytes is too short", a = *.0 as char, b = *.1 as char)]
    Short(u8, u8, usize),
    #[error("[NP]: malformed field {0}")]
    NpField(u8),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Framed {
    /// A message of `len` bytes (header + body); `ok`: its checksum holds; `checked`: it carries one.
    Message {
        len: usize,
        ok: bool,
        checked: bool,
    },
    Incomplete,
    No,
}

#[inline]
pub fn is_id_char(b: u8) -> bool {
    (0x30..=0x7E).contains(&b)
}

#[inline]
fn hex_upper(b: u8) -> Option<usize> {
    match b {
        b'0'..=b'9' => Some((b - b'0') as usize),
        b'A'..=b'F' => Some((b - b'A' + 10) as usize),
        _ => None,
    }
}

/// Frames a message at `buf[0]`.
pub fn frame(buf: &[u8]) -> Framed {
    let hdr = buf.len().min(5);
    if !buf[..hdr.min(2)].iter().all(|b| is_id_char(*b)) {
        return Framed::No;
    }
    let mut len = 0usize;
    for &b in &buf[2.min(hdr)..hdr] {
        match hex_upper(b) {
            Some(h) => len = len * 16 + h,
            None => return Framed::No,
        }
    }
    if buf.len() < 5 {
        return Framed::Incomplete;
    }
    if len == 0 {
        return Framed::No;
    }
    let total = 5 + len;
    if buf.len() < total {
        return Framed::Incomplete;
    }
    let id = [buf[0], buf[1]];
    match &id {
        b"RE" | b"ER" => Framed::Message {
            len: total,
            ok: true,
            checked: false,
        },
        b"NP" => {
            // "…@CC": the checksum of everything up to and including '@', in hex.
            let ok = total >= 8
                && buf[total - 3] == b'@'
                && match (hex_upper(buf[total - 2]), hex_upper(buf[total - 1])) {
                    (Some(h), Some(l)) => (h << 4 | l) as u8 == checksum(&buf[..total - 2]),
                    _ => false,
                };
            Framed::Message {
                len: total,
                ok,
                checked: true,
            }
        }
        _ => Framed::Message {
            len: total,
            ok: checksum(&buf[..total - 1]) == buf[total - 1],
            checked: true,
        },
    }
}

/// A whole binary message with its checksum (for writers and tests).
pub fn encode(id: [u8; 2], body_without_cs: &[u8]) -> Vec<u8> {
    let mut v = id.to_vec();
    v.extend_from_slice(format!("{:03X}", body_without_cs.len() + 1).as_bytes());
    v.extend_from_slice(body_without_cs);
    v.push(checksum(&v));
    v
}

/// A whole [NP] text message with its "@CC" checksum.
pub fn encode_np(fields: &str) -> Vec<u8> {
    let mut v = b"NP".to_vec();
    v.extend_from_slice(format!("{:03X}", fields.len() + 3).as_bytes());
    v.extend_from_slice(fields.as_bytes());
    v.push(b'@');
    let cs = checksum(&v);
    v.extend_from_slice(format!("{cs:02X}").as_bytes());
    v
}

fn f8(b: &[u8], o: usize) -> f64 {
    f64::from_le_bytes(b[o..o + 8].try_into().expect("8 bytes"))
}
fn f4(b: &[u8], o: usize) -> f32 {
    f32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"))
}
fn u4(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"))
}
fn u2(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}

/// Decodes a framed, checksum-valid message (`msg` = header + body).
pub fn decode(msg: &[u8]) -> Result<Message, GreisError> {
    if msg.len() < 6 {
        let (a, b) = (
            msg.first().copied().unwrap_or(b'?'),
            msg.get(1).copied().unwrap_or(b'?'),
        );
        return Err(GreisError::Short(a, b, msg.len().saturating_sub(5)));
    }
    let id = [msg[0], msg[1]];
    let b = &msg[5..];
    let need = |n: usize| {
        if b.len() < n {
            Err(GreisError::Short(id[0], id[1], b.len()))
        } else {
            Ok(())
        }
    };
    Ok(match &id {
        b"~~" => {
            need(5)?;
            Message::ReceiverTime(u4(b, 0))
        }
        b"::" => {
            need(5)?;
            Message::EpochEnd(u4(b, 0))
        }
        b"GT" => {
            need(7)?;
            Message::GpsTime {
                tow_ms: u4(b, 0),
                week: u2(b, 4),
            }
        }
        b"UO" => {
            need(24)?;
            Message::Uo(Uo {
                tot_s: u4(b, 12),
                wnt: u2(b, 16),
                dtls_s: b[18] as i8,
                dn: b[19],
                wnlsf: u2(b, 20),
                dtlsf_s: b[22] as i8,
            })
        }
        b"PV" => {
            need(46)?;
            Message::Pv(Pv {
                ecef_m: [f8(b, 0), f8(b, 8), f8(b, 16)],
                p_sigma_m: f4(b, 24),
                vel_ecef_mps: [f4(b, 28), f4(b, 32), f4(b, 36)],
                v_sigma_mps: f4(b, 40),
                sol_type: b[44],
            })
        }
        b"PG" => {
            need(30)?;
            Message::Pg(Pg {
                lat_rad: f8(b, 0),
                lon_rad: f8(b, 8),
                alt_m: f8(b, 16),
                p_sigma_m: f4(b, 24),
                sol_type: b[28],
            })
        }
        b"VG" => {
            need(18)?;
            Message::Vg(Vg {
                vel_neu_mps: [f4(b, 0), f4(b, 4), f4(b, 8)],
                v_sigma_mps: f4(b, 12),
                sol_type: b[16],
            })
        }
        b"SG" => {
            need(18)?;
            Message::Sg(Sg {
                hpos_m: f4(b, 0),
                vpos_m: f4(b, 4),
                hvel_mps: f4(b, 8),
                vvel_mps: f4(b, 12),
                sol_type: b[16],
            })
        }
        b"NP" => Message::Np(decode_np(&b[..b.len().saturating_sub(3)])?),
        _ => Message::Other(id),
    })
}

/// `V,hhmmss.ss,N dd mm ss.sssssss,W ddd mm ss.sssssss,alt…` (the first field `V`/`v`: valid or not).
fn decode_np(text: &[u8]) -> Result<Np, GreisError> {
    let s = std::str::from_utf8(text).map_err(|_| GreisError::NpField(0))?;
    let f: Vec<&str> = s.split(',').map(str::trim).collect();
    if f.len() < 5 {
        return Err(GreisError::NpField(f.len() as u8));
    }
    let valid = f[0].eq_ignore_ascii_case("V");
    let bad = |i: u8| GreisError::NpField(i);
    let t = f[1];
    if t.len() < 6 || !t.as_bytes()[..6].iter().all(u8::is_ascii_digit) {
        return Err(bad(1));
    }
    let hh: f64 = t[0..2].parse().map_err(|_| bad(1))?;
    let mm: f64 = t[2..4].parse().map_err(|_| bad(1))?;
    let ss: f64 = t[4..].parse().map_err(|_| bad(1))?;
    let dms = |i: usize, pos: char, neg: char, lim: f64| -> Result<f64, GreisError> {
        let mut it = f[i].split_whitespace();
        let h = it.next().ok_or(bad(i as u8))?;
        let sign = match h.chars().next() {
            Some(c) if c == pos => 1.0,
            Some(c) if c == neg => -1.0,
            _ => return Err(bad(i as u8)),
        };
        let d: f64 = it
            .next()
            .ok_or(bad(i as u8))?
            .parse()
            .map_err(|_| bad(i as u8))?;
        let m: f64 = it
            .next()
            .ok_or(bad(i as u8))?
            .parse()
            .map_err(|_| bad(i as u8))?;
        let s: f64 = it
            .next()
            .ok_or(bad(i as u8))?
            .parse()
            .map_err(|_| bad(i as u8))?;
        let v = d + m / 60.0 + s / 3600.0;
        if !(0.0..60.0).contains(&m) || !(0.0..60.0).contains(&s) || v > lim {
            return Err(bad(i as u8));
        }
        Ok(sign * v)
    };
    let alt: f64 = f[4].parse().map_err(|_| bad(4))?;
    if !alt.is_finite() || !(0.0..24.0).contains(&hh) || !(0.0..60.0).contains(&mm) {
        return Err(bad(4));
    }
    // Seconds up to 60.999… (a leap second), never negative or NaN.
    if !(0.0..61.0).contains(&ss) {
        return Err(bad(1));
    }
    Ok(Np {
        valid,
        utc_s: hh * 3600.0 + mm * 60.0 + ss,
        lat_deg: dms(2, 'N', 'S', 90.0)?,
        lon_deg: dms(3, 'E', 'W', 180.0)?,
        alt_m: alt,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn the_word_checksum_equals_the_specification(data in proptest::collection::vec(any::<u8>(), 0..300)) {
            prop_assert_eq!(checksum(&data), checksum_reference(&data));
        }
    }

    #[test]
    fn messages_round_trip() {
        let mut body = Vec::new();
        body.extend_from_slice(&123_456u32.to_le_bytes());
        body.extend_from_slice(&2381u16.to_le_bytes());
        let m = encode(*b"GT", &body);
        assert_eq!(&m[..5], b"GT007");
        assert_eq!(
            frame(&m),
            Framed::Message {
                len: 12,
                ok: true,
                checked: true
            }
        );
        assert_eq!(
            decode(&m).unwrap(),
            Message::GpsTime {
                tow_ms: 123_456,
                week: 2381
            }
        );
        let mut bad = m.clone();
        bad[6] ^= 1;
        assert!(matches!(frame(&bad), Framed::Message { ok: false, .. }));
        assert_eq!(frame(&m[..8]), Framed::Incomplete);
        assert_eq!(frame(b"G%007"), Framed::No);
        let np = encode_np("V,123519.50,N 40 05 48.1234567,W 105 08 52.0000000,1580.123");
        assert!(matches!(frame(&np), Framed::Message { ok: true, .. }));
        let Message::Np(p) = decode(&np).unwrap() else {
            panic!()
        };
        assert!(p.valid);
        assert!((p.lat_deg - (40.0 + 5.0 / 60.0 + 48.1234567 / 3600.0)).abs() < 1e-12);
        assert!((p.lon_deg + (105.0 + 8.0 / 60.0 + 52.0 / 3600.0)).abs() < 1e-12);
        assert_eq!(p.utc_s, 12.0 * 3600.0 + 35.0 * 60.0 + 19.5);
        let mut bad = np.clone();
        let k = bad.len() - 10;
        bad[k] = b'9';
        assert!(matches!(frame(&bad), Framed::Message { ok: false, .. }));
    }
}
