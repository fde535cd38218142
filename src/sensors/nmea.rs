//! NMEA 0183 sentences (pure): framing, checksum, and the decode of the sentences navigation uses.
//!
//! ```text
//!  $ G P G G A , 1 2 3 5 1 9 . 0 0 , 4 8 0 7 . 0 3 8 , N , … * 4 7 \r \n
//!  │ └┬┘ └─┬─┘ └────────────── fields, comma separated ─────────┘ │ └┬┘ └─┬─┘
//!  │ talker type                                                   │ XOR of every byte between
//!  start ('$'; a receiver that writes "$$" is accepted)           '*'  '$' and '*', 2 hex digits
//! ```
//!
//! Decoded: GGA, RMC, GLL, VTG, GST (position σ), GSA, ZDA, HDT and THS (a dual-antenna heading),
//! from any talker (GP, GN, GL, GA, GB, BD, QZ, …). Every other valid sentence (GSV, TXT, proprietary
//! `$P…`) is returned as [`Sentence::Other`] and counted by the caller, never an error. Empty fields
//! are `None`. Angles are degrees as written (the caller converts), speeds as written (knots, km/h).

use super::num::{parse_decimal, parse_u32};

/// Longest sentence accepted (NMEA says 82; real receivers write more, e.g. Trimble's GGA).
pub const MAX_SENTENCE: usize = 200;

/// UTC time of day.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeOfDay {
    pub hour: u8,
    pub minute: u8,
    /// Seconds with fraction.
    pub second: f64,
}

impl TimeOfDay {
    pub fn seconds_of_day(&self) -> f64 {
        self.hour as f64 * 3600.0 + self.minute as f64 * 60.0 + self.second
    }
}

/// A calendar date.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Date {
    pub year: u16,
    pub month: u8,
    pub day: u8,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gga {
    pub time: Option<TimeOfDay>,
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    /// 0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float, 6 dead reckoning, …
    pub quality: u8,
    pub num_sv: Option<u32>,
    pub hdop: Option<f64>,
    /// Height above mean sea level [m].
    pub alt_msl_m: Option<f64>,
    /// Geoid separation (ellipsoid − MSL) [m].
    pub geoid_sep_m: Option<f64>,
    pub dgps_age_s: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rmc {
    pub time: Option<TimeOfDay>,
    /// Status `A` (valid).
    pub valid: bool,
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    pub speed_knots: Option<f64>,
    pub track_deg: Option<f64>,
    pub date: Option<Date>,
    pub magvar_deg: Option<f64>,
    /// FAA mode indicator (A, D, E, F, M, N, R, S) when present.
    pub mode: Option<u8>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gll {
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    pub time: Option<TimeOfDay>,
    pub valid: bool,
    pub mode: Option<u8>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vtg {
    pub track_true_deg: Option<f64>,
    pub track_mag_deg: Option<f64>,
    pub speed_knots: Option<f64>,
    pub speed_kmh: Option<f64>,
    pub mode: Option<u8>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gst {
    pub time: Option<TimeOfDay>,
    pub rms_m: Option<f64>,
    pub std_major_m: Option<f64>,
    pub std_minor_m: Option<f64>,
    pub orientation_deg: Option<f64>,
    pub std_lat_m: Option<f64>,
    pub std_lon_m: Option<f64>,
    pub std_alt_m: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gsa {
    /// 1 no fix, 2 2-D, 3 3-D.
    pub fix_type: Option<u32>,
    pub num_used: u32,
    pub pdop: Option<f64>,
    pub hdop: Option<f64>,
    pub vdop: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Zda {
    pub time: Option<TimeOfDay>,
    pub date: Option<Date>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heading {
    pub heading_deg: Option<f64>,
    /// THS mode (A autonomous, E estimated, M manual, S simulator, V invalid); `None` for HDT.
    pub mode: Option<u8>,
}

/// A decoded sentence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sentence {
    Gga(Gga),
    Rmc(Rmc),
    Gll(Gll),
    Vtg(Vtg),
    Gst(Gst),
    Gsa(Gsa),
    Zda(Zda),
    Hdt(Heading),
    Ths(Heading),
    /// A valid sentence navfuse does not use (its 5-byte address, e.g. `GPGSV`, `PGRME`).
    Other([u8; 5]),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum NmeaError {
    #[error("checksum mismatch")]
    Checksum,
    #[error("no checksum")]
    NoChecksum,
    #[error("malformed field {0}")]
    Field(u8),
    #[error("too few fields")]
    Short,
    #[error("bad address")]
    Address,
}

/// What the framer found at the start of a buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Framed {
    /// A complete sentence: `start..end` spans `$`…`*HH` (without the line end); `consumed` includes
    /// a following CR/LF.
    Sentence {
        start: usize,
        end: usize,
        consumed: usize,
    },
    /// The buffer ends inside what may be a sentence.
    Incomplete,
    /// Not a sentence here.
    No,
}

#[inline]
fn hex(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'A'..=b'F' => Some(b - b'A' + 10),
        b'a'..=b'f' => Some(b - b'a' + 10),
        _ => None,
    }
}

/// Frames one sentence at `buf[0]` (which must be `$`), verifying its checksum.
/// Returns `(Framed, checksum_ok)`.
pub fn frame(buf: &[u8]) -> (Framed, bool) {
    debug_assert!(buf.first() == Some(&b'$'));
    // "$$GPGGA…": the first '$' is noise.
    let start = if buf.get(1) == Some(&b'$') { 1 } else { 0 };
    let lim = buf.len().min(start + MAX_SENTENCE);
    let body_from = start + 1;
    let Some(k) = memchr::memchr(b'*', &buf[body_from.min(lim)..lim]) else {
        // No '*' yet: wait, unless the window is full or the text is already broken.
        let tail = &buf[body_from.min(lim)..lim];
        if lim - start >= MAX_SENTENCE || !printable(tail) {
            return (Framed::No, false);
        }
        return (Framed::Incomplete, false);
    };
    let star = body_from + k;
    let body = &buf[body_from..star];
    // One branch-free pass: XOR and "every byte printable, no '$'" (vectorizes).
    if !printable(body) {
        return (Framed::No, false);
    }
    let x = body.iter().fold(0u8, |x, b| x ^ b);
    if star + 2 >= buf.len() {
        return (Framed::Incomplete, false);
    }
    let (Some(h), Some(l)) = (hex(buf[star + 1]), hex(buf[star + 2])) else {
        return (Framed::No, false);
    };
    let end = star + 3;
    let mut consumed = end;
    while consumed < buf.len() && consumed < end + 2 && matches!(buf[consumed], b'\r' | b'\n') {
        consumed += 1;
    }
    (
        Framed::Sentence {
            start,
            end,
            consumed,
        },
        (h << 4 | l) == x,
    )
}

#[inline]
fn printable(s: &[u8]) -> bool {
    s.iter().fold(true, |ok, &b| {
        ok & ((0x20..0x7f).contains(&b) & (b != b'$'))
    })
}

/// Fields of a sentence body (between `$` and `*`), split at commas without allocating: the
/// byte offsets of up to 40 fields.
struct Fields<'a> {
    body: &'a [u8],
    bounds: [(u16, u16); 40],
    n: usize,
}

impl<'a> Fields<'a> {
    fn split(body: &'a [u8]) -> Self {
        let mut bounds = [(0u16, 0u16); 40];
        let mut n = 0;
        let mut from = 0usize;
        // Commas are a few bytes apart: a plain loop beats a vector search here.
        for (c, &b) in body.iter().enumerate() {
            if b == b',' {
                if n < 40 {
                    bounds[n] = (from as u16, c as u16);
                }
                n += 1;
                from = c + 1;
            }
        }
        if n < 40 {
            bounds[n] = (from as u16, body.len() as u16);
        }
        Fields {
            body,
            bounds,
            n: (n + 1).min(40),
        }
    }
    fn get(&self, i: usize) -> &'a [u8] {
        if i < self.n {
            let (a, b) = self.bounds[i];
            &self.body[a as usize..b as usize]
        } else {
            &[]
        }
    }
    fn num(&self, i: usize) -> Result<Option<f64>, NmeaError> {
        let s = self.get(i);
        if s.is_empty() {
            return Ok(None);
        }
        parse_decimal(s).map(Some).ok_or(NmeaError::Field(i as u8))
    }
    fn int(&self, i: usize) -> Result<Option<u32>, NmeaError> {
        let s = self.get(i);
        if s.is_empty() {
            return Ok(None);
        }
        parse_u32(s).map(Some).ok_or(NmeaError::Field(i as u8))
    }
    fn ch(&self, i: usize) -> Option<u8> {
        self.get(i).first().copied()
    }
    fn time(&self, i: usize) -> Result<Option<TimeOfDay>, NmeaError> {
        let s = self.get(i);
        if s.is_empty() {
            return Ok(None);
        }
        let bad = NmeaError::Field(i as u8);
        if s.len() < 6 || !s[..6].iter().all(u8::is_ascii_digit) {
            return Err(bad);
        }
        let d = |k: usize| (s[k] - b'0') * 10 + (s[k + 1] - b'0');
        let (hour, minute) = (d(0), d(2));
        let second = parse_decimal(&s[4..]).ok_or(bad)?;
        if hour > 23 || minute > 59 || !(0.0..61.0).contains(&second) {
            return Err(bad);
        }
        Ok(Some(TimeOfDay {
            hour,
            minute,
            second,
        }))
    }
    /// `ddmm.mmmm` + hemisphere → signed degrees.
    fn angle(&self, i: usize, deg_digits: usize) -> Result<Option<f64>, NmeaError> {
        let (s, h) = (self.get(i), self.get(i + 1));
        if s.is_empty() {
            return Ok(None);
        }
        let bad = NmeaError::Field(i as u8);
        let dot = s.iter().position(|b| *b == b'.').unwrap_or(s.len());
        // At least "dmm" (some receivers drop the leading zeros of the degrees).
        if dot < 3 {
            return Err(bad);
        }
        let deg_len = dot - 2;
        let deg = parse_u32(&s[..deg_len]).ok_or(bad)? as f64;
        let min = parse_decimal(&s[deg_len..]).ok_or(bad)?;
        if min >= 60.0 {
            return Err(bad);
        }
        let v = deg + min / 60.0;
        let sign = match h {
            b"N" | b"E" => 1.0,
            b"S" | b"W" => -1.0,
            _ => return Err(NmeaError::Field(i as u8 + 1)),
        };
        let lim = if deg_digits == 2 { 90.0 } else { 180.0 };
        if v > lim {
            return Err(bad);
        }
        Ok(Some(sign * v))
    }
    fn date_ddmmyy(&self, i: usize) -> Result<Option<Date>, NmeaError> {
        let s = self.get(i);
        if s.is_empty() {
            return Ok(None);
        }
        if s.len() != 6 || !s.iter().all(u8::is_ascii_digit) {
            return Err(NmeaError::Field(i as u8));
        }
        let d = |k: usize| (s[k] - b'0') * 10 + (s[k + 1] - b'0');
        let (day, month, yy) = (d(0), d(2), d(4) as u16);
        // Two-digit years: NMEA 0183 receivers are post-1980; 80–99 → 19xx.
        let year = if yy >= 80 { 1900 + yy } else { 2000 + yy };
        valid_date(year, month, day)
            .ok_or(NmeaError::Field(i as u8))
            .map(Some)
    }
}

fn valid_date(year: u16, month: u8, day: u8) -> Option<Date> {
    ((1..=12).contains(&month) && (1..=31).contains(&day)).then_some(Date { year, month, day })
}

/// Decodes a framed sentence `$…*HH` (checksum already verified by [`frame`]).
pub fn decode(sentence: &[u8]) -> Result<Sentence, NmeaError> {
    let star = sentence.len().checked_sub(3).ok_or(NmeaError::Short)?;
    if sentence.first() != Some(&b'$') || sentence.get(star) != Some(&b'*') {
        return Err(NmeaError::NoChecksum);
    }
    let body = &sentence[1..star];
    let addr_len = body.iter().position(|b| *b == b',').unwrap_or(body.len());
    let addr = &body[..addr_len];
    if addr.len() < 3 || !addr.iter().all(|b| b.is_ascii_alphanumeric()) {
        return Err(NmeaError::Address);
    }
    let mut a5 = [b' '; 5];
    for (k, b) in addr.iter().take(5).enumerate() {
        a5[k] = *b;
    }
    if addr[0] == b'P' || addr.len() != 5 {
        return Ok(Sentence::Other(a5));
    }
    let kind = &addr[2..5];
    // Split the fields only of the sentences decoded.
    if !matches!(
        kind,
        b"GGA" | b"RMC" | b"GLL" | b"VTG" | b"GST" | b"GSA" | b"ZDA" | b"HDT" | b"THS"
    ) {
        return Ok(Sentence::Other(a5));
    }
    let f = Fields::split(body);
    let mode = |i: usize| f.ch(i).filter(|c| c.is_ascii_uppercase());
    Ok(match kind {
        b"GGA" => {
            if f.n < 10 {
                return Err(NmeaError::Short);
            }
            Sentence::Gga(Gga {
                time: f.time(1)?,
                lat_deg: f.angle(2, 2)?,
                lon_deg: f.angle(4, 3)?,
                quality: f.int(6)?.unwrap_or(0).min(255) as u8,
                num_sv: f.int(7)?,
                hdop: f.num(8)?,
                alt_msl_m: f.num(9)?,
                geoid_sep_m: f.num(11)?,
                dgps_age_s: f.num(13).unwrap_or(None),
            })
        }
        b"RMC" => {
            if f.n < 10 {
                return Err(NmeaError::Short);
            }
            let magvar = f.num(10)?.map(|v| match f.get(11) {
                b"W" => -v,
                _ => v,
            });
            Sentence::Rmc(Rmc {
                time: f.time(1)?,
                valid: f.get(2) == b"A",
                lat_deg: f.angle(3, 2)?,
                lon_deg: f.angle(5, 3)?,
                speed_knots: f.num(7)?,
                track_deg: f.num(8)?,
                date: f.date_ddmmyy(9)?,
                magvar_deg: magvar,
                mode: mode(12),
            })
        }
        b"GLL" => {
            if f.n < 7 {
                return Err(NmeaError::Short);
            }
            Sentence::Gll(Gll {
                lat_deg: f.angle(1, 2)?,
                lon_deg: f.angle(3, 3)?,
                time: f.time(5)?,
                valid: f.get(6) == b"A",
                mode: mode(7),
            })
        }
        b"VTG" => {
            if f.n < 8 {
                return Err(NmeaError::Short);
            }
            // NMEA 2.3+: track,T,mag,M,knots,N,kmh,K,mode; very old receivers: track,mag,knots,kmh.
            if f.get(2) == b"T" || f.get(2).is_empty() && f.n >= 9 {
                Sentence::Vtg(Vtg {
                    track_true_deg: f.num(1)?,
                    track_mag_deg: f.num(3)?,
                    speed_knots: f.num(5)?,
                    speed_kmh: f.num(7)?,
                    mode: mode(9),
                })
            } else {
                Sentence::Vtg(Vtg {
                    track_true_deg: f.num(1)?,
                    track_mag_deg: f.num(2)?,
                    speed_knots: f.num(3)?,
                    speed_kmh: f.num(4)?,
                    mode: None,
                })
            }
        }
        b"GST" => {
            if f.n < 9 {
                return Err(NmeaError::Short);
            }
            Sentence::Gst(Gst {
                time: f.time(1)?,
                rms_m: f.num(2)?,
                std_major_m: f.num(3)?,
                std_minor_m: f.num(4)?,
                orientation_deg: f.num(5)?,
                std_lat_m: f.num(6)?,
                std_lon_m: f.num(7)?,
                std_alt_m: f.num(8)?,
            })
        }
        b"GSA" => {
            if f.n < 18 {
                return Err(NmeaError::Short);
            }
            let used = (3..15).filter(|&i| !f.get(i).is_empty()).count() as u32;
            // An empty VDOP (seen in the wild) is just absent.
            Sentence::Gsa(Gsa {
                fix_type: f.int(2)?,
                num_used: used,
                pdop: f.num(15).unwrap_or(None),
                hdop: f.num(16).unwrap_or(None),
                vdop: f.num(17).unwrap_or(None),
            })
        }
        b"ZDA" => {
            if f.n < 5 {
                return Err(NmeaError::Short);
            }
            let date = match (f.int(2)?, f.int(3)?, f.int(4)?) {
                (Some(d), Some(m), Some(y)) if y <= 9999 && m <= 255 && d <= 255 => {
                    Some(valid_date(y as u16, m as u8, d as u8).ok_or(NmeaError::Field(2))?)
                }
                _ => None,
            };
            Sentence::Zda(Zda {
                time: f.time(1)?,
                date,
            })
        }
        b"HDT" => Sentence::Hdt(Heading {
            heading_deg: f.num(1)?,
            mode: None,
        }),
        b"THS" => Sentence::Ths(Heading {
            heading_deg: f.num(1)?,
            mode: f.ch(2),
        }),
        _ => Sentence::Other(a5),
    })
}

/// The NMEA checksum of a body (the bytes between `$` and `*`), for writers.
pub fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |x, b| x ^ b)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(s: &str) -> Sentence {
        let (fr, ok) = frame(s.as_bytes());
        let Framed::Sentence { start, end, .. } = fr else {
            panic!("{s}: {fr:?}")
        };
        assert!(ok, "{s}: checksum");
        decode(&s.as_bytes()[start..end]).unwrap()
    }

    #[test]
    fn gga_rmc_and_friends() {
        let Sentence::Gga(g) =
            one("$GPGGA,113258,3238.9148,N,10822.4466,W,2,08,1.1,1577.4,M,-24.6,M,,*4D\r\n")
        else {
            panic!()
        };
        assert_eq!(g.quality, 2);
        assert!((g.lat_deg.unwrap() - 32.648580).abs() < 1e-12);
        assert!((g.lon_deg.unwrap() + 108.374110).abs() < 1e-12);
        assert_eq!(g.alt_msl_m, Some(1577.4));
        assert_eq!(g.geoid_sep_m, Some(-24.6));
        let Sentence::Rmc(r) =
            one("$GPRMC,113258,A,3238.9148,N,10822.4466,W,005.3,247.1,181022,009.3,E*6B")
        else {
            panic!()
        };
        assert!(r.valid);
        assert_eq!(
            r.date,
            Some(Date {
                year: 2022,
                month: 10,
                day: 18
            })
        );
        assert_eq!(r.speed_knots, Some(5.3));
        assert!(matches!(
            one("$GPGSV,3,1,11,02,60,319,36,05,77,132,38,11,29,052,29,12,46,186,46*74"),
            Sentence::Other(a) if &a == b"GPGSV"
        ));
        // "$$" prefix.
        assert!(matches!(
            one("$$GPGSA,A,3,02,05,11,12,18,20,25,29,,,,,1.4,1.1,0.9*3D"),
            Sentence::Gsa(Gsa {
                fix_type: Some(3),
                num_used: 8,
                ..
            })
        ));
    }

    #[test]
    fn bad_checksums_and_garbage_are_refused() {
        let (fr, ok) =
            frame(b"$GPGGA,113258,3238.9148,N,10822.4466,W,2,08,1.1,1577.4,M,-24.6,M,,*4E\r\n");
        assert!(matches!(fr, Framed::Sentence { .. }) && !ok);
        assert_eq!(frame(b"$GPGGA,1132").0, Framed::Incomplete);
        assert_eq!(frame(b"$GPGGA,11\n32*00").0, Framed::No);
        assert_eq!(frame(b"$GPGGA,11$GPGGA").0, Framed::No);
        assert!(
            decode(b"$GPGGA,99x,3238.9148,N,10822.4466,W,2,08,1.1,1577.4,M,-24.6,M,,*00").is_err()
        );
    }
}
