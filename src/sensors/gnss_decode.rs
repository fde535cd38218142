//! From a receiver's raw byte stream to GNSS fixes (pure): the frames of [`super::stream`] are decoded
//! and gathered per epoch into one fix each, with its time of validity as GPS seconds of week.
//!
//! - **UBX**: one NAV-PVT is one epoch. σ as the flight logs convert them: north = east = hAcc/√2,
//!   down = vAcc, each velocity axis sAcc/√2. Week and leap seconds from NAV-TIMEGPS.
//! - **NMEA**: the sentences of one epoch share a UTC time of day. An epoch is emitted when the
//!   sentence that ended the previous epoch arrives again (the receiver's cycle, learnt from the
//!   stream — no waiting for the next epoch), or at the latest when a new time of day begins.
//!   Position from GGA (height = MSL + geoid separation: ellipsoidal), velocity from RMC or VTG
//!   (horizontal only: NMEA has no vertical velocity, the vertical σ is set uninformative), σ from GST.
//!   The date from RMC or ZDA, or the hint the caller gives ([`GnssDecoder::set_date_hint`]: the host
//!   clock in the node); leap seconds from the table of [`super::gpstime`].
//! - **GREIS**: an epoch runs from [~~] to [::] (the receiver marks its end). Time from [GT] (week
//!   modulo 1024 resolved after a pivot week), leap seconds from [UO]; position from [PG], else [PV]
//!   (ECEF); velocity from [VG], else [PV]; σ from [SG] (RMS), else the SEP of [PV]/[PG].
//!   The text message [NP] gives a position fix of its own.
//!
//! Dual-antenna headings (NMEA HDT/THS) come out as [`GnssEvent::Heading`], an optional aid.

use super::gpstime::{Utc, gps_week_of, leap_seconds_at, resolve_week};
use super::nmea::{self, Date, Sentence};
use super::stream::{Frame, Protocols, ScanStats, Scanner};
use super::{greis, ubx};
use crate::nav::earth::{Geodetic, c_en, ecef_to_geodetic};
use crate::nav::gnss::GnssFix;
use nalgebra::Vector3;
use serde::Serialize;

const KNOT_MPS: f64 = 1852.0 / 3600.0;
/// Vertical velocity σ where a protocol has no vertical velocity [m/s]: uninformative.
pub const UNKNOWN_VERTICAL_VEL_STD: f64 = 1.0e3;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    Nmea,
    Ubx,
    Greis,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Quality {
    #[default]
    NoFix,
    Fix2d,
    Fix3d,
    Dgps,
    RtkFloat,
    RtkFixed,
    DeadReckoning,
}

impl Quality {
    pub fn has_position(&self) -> bool {
        !matches!(self, Quality::NoFix)
    }
}

/// One decoded epoch with what the receiver said about it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DecodedFix {
    pub protocol: Option<Protocol>,
    /// GPS seconds of week (the time of validity), when the time is known.
    pub t_gps_sow: Option<f64>,
    pub gps_week: Option<i64>,
    pub utc: Option<Utc>,
    pub quality: Quality,
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    pub alt_hae_m: Option<f64>,
    pub alt_msl_m: Option<f64>,
    pub speed_mps: Option<f64>,
    pub track_deg: Option<f64>,
    pub climb_mps: Option<f64>,
    pub vel_ned_mps: Option<[f64; 3]>,
    /// NED position σ [m].
    pub std_pos_ned_m: Option<[f64; 3]>,
    pub std_vel_ned_mps: Option<[f64; 3]>,
    pub num_sv: Option<u32>,
    pub hdop: Option<f64>,
    /// False where the protocol has no vertical velocity (NMEA): `vel_ned_mps[2]` is a placeholder.
    pub vertical_velocity_known: bool,
    /// The receiver blended this solution with its own IMU (u-blox HNR-PVT): feeding it to our
    /// filter would count inertial information twice, so the node does not by default.
    pub receiver_blended: bool,
}

impl DecodedFix {
    /// The fix as the filter takes it (none without a time; position only with a valid 3-D one).
    /// `default_std_vel_mps` stands in for a velocity σ the receiver does not give, where the
    /// vertical velocity is unknown (NMEA): the vertical σ is then [`UNKNOWN_VERTICAL_VEL_STD`].
    pub fn to_gnss_fix(&self, default_std_vel_mps: f64) -> Option<GnssFix> {
        let t_s = self.t_gps_sow?;
        let pos = match (
            self.quality.has_position(),
            self.lat_deg,
            self.lon_deg,
            self.alt_hae_m,
        ) {
            (true, Some(la), Some(lo), Some(h)) if self.quality != Quality::Fix2d => {
                Some(Geodetic::from_deg(la, lo, h))
            }
            _ => None,
        };
        let v_n = self
            .vel_ned_mps
            .filter(|_| self.quality.has_position())
            .map(Vector3::from);
        if pos.is_none() && v_n.is_none() {
            return None;
        }
        Some(GnssFix {
            t_s,
            pos,
            std_pos_ned_m: self
                .std_pos_ned_m
                .filter(|_| pos.is_some())
                .map(Vector3::from),
            v_n,
            std_v_n_mps: match (v_n, self.std_vel_ned_mps, self.vertical_velocity_known) {
                (None, ..) => None,
                (Some(_), Some(s), _) => Some(Vector3::from(s)),
                (Some(_), None, true) => None,
                (Some(_), None, false) => Some(Vector3::new(
                    default_std_vel_mps,
                    default_std_vel_mps,
                    UNKNOWN_VERTICAL_VEL_STD,
                )),
            },
        })
    }
}

/// A dual-antenna heading (NMEA HDT/THS).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadingAid {
    pub t_gps_sow: Option<f64>,
    pub heading_deg: f64,
    pub valid: bool,
}

// Handed to a callback at once, never stored in bulk: boxing the fix would only add an allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GnssEvent {
    Fix(DecodedFix),
    Heading(HeadingAid),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct DecodeStats {
    pub scan: ScanStats,
    /// Frames decoded into something navfuse uses.
    pub used_frames: u64,
    /// Valid frames of kinds navfuse does not use (GSV, TXT, RXM-RAWX, [SI], …).
    pub other_frames: u64,
    /// Valid frames whose contents were malformed (a field out of range, too short).
    pub malformed_frames: u64,
    pub fixes: u64,
    /// Epochs that could not be given a time (no date known for NMEA, no [GT] for GREIS).
    pub untimed_epochs: u64,
}

#[derive(Debug, Clone, Default)]
struct NmeaEpoch {
    tod_ms: Option<i64>,
    time: Option<nmea::TimeOfDay>,
    gga: Option<nmea::Gga>,
    rmc: Option<nmea::Rmc>,
    gll: Option<nmea::Gll>,
    vtg: Option<nmea::Vtg>,
    gst: Option<nmea::Gst>,
    gsa: Option<nmea::Gsa>,
    date: Option<Date>,
    emitted: bool,
    last_kind: Option<[u8; 3]>,
}

#[derive(Debug, Clone, Default)]
struct GreisEpoch {
    rt_tod: Option<u32>,
    gt: Option<(u32, u16)>,
    pv: Option<greis::Pv>,
    pg: Option<greis::Pg>,
    vg: Option<greis::Vg>,
    sg: Option<greis::Sg>,
}

/// The stateful decoder of one receiver stream.
#[derive(Debug, Clone)]
pub struct GnssDecoder {
    scanner: Scanner,
    stats: DecodeStats,
    nmea: NmeaEpoch,
    /// The sentence kind that ended the last NMEA epoch.
    nmea_end_kind: Option<[u8; 3]>,
    /// Latest date and the time of day it was seen at (to roll over midnight).
    date: Option<(Date, i64)>,
    date_hint: Option<Date>,
    /// Leap seconds the receiver announced.
    leap: Option<i8>,
    ubx_week: Option<i64>,
    greis: GreisEpoch,
    pivot_week: i64,
    /// Frames decoded in the last push, before they are handled (kept to reuse its allocation).
    pending: Vec<Decoded>,
}

/// First GPS week a GREIS week number modulo 1024 is resolved after (2016-01-03) unless a date
/// hint says otherwise.
const DEFAULT_PIVOT_WEEK: i64 = 1878;

impl GnssDecoder {
    pub fn new(p: Protocols) -> Self {
        GnssDecoder {
            scanner: Scanner::new(p),
            stats: DecodeStats::default(),
            nmea: NmeaEpoch::default(),
            nmea_end_kind: None,
            date: None,
            date_hint: None,
            leap: None,
            ubx_week: None,
            greis: GreisEpoch::default(),
            pivot_week: DEFAULT_PIVOT_WEEK,
            pending: Vec::new(),
        }
    }

    /// The UTC date to assume until the stream gives one (e.g. the host clock's), and the pivot
    /// for 10-bit GPS week numbers (a year before it).
    pub fn set_date_hint(&mut self, d: Date) {
        self.date_hint = Some(d);
        self.pivot_week = gps_week_of(&d) - 52;
    }

    pub fn stats(&self) -> DecodeStats {
        DecodeStats {
            scan: *self.scanner.stats(),
            ..self.stats
        }
    }

    /// Feeds bytes; `on` sees every fix and heading in stream order.
    pub fn push<F: FnMut(GnssEvent)>(&mut self, data: &[u8], mut on: F) {
        // The scanner lends its frames; decode them into owned values before handling.
        let mut frames = std::mem::take(&mut self.pending);
        let mut malformed = 0;
        let mut other = 0;
        self.scanner.push(data, |f| match decode_frame(f) {
            Ok(Some(d)) => frames.push(d),
            Ok(None) => other += 1,
            Err(()) => malformed += 1,
        });
        self.stats.malformed_frames += malformed;
        self.stats.other_frames += other;
        for d in frames.drain(..) {
            self.stats.used_frames += 1;
            self.handle(d, &mut on);
        }
        self.pending = frames;
    }

    /// The stream ended: emits the last NMEA epoch if it is still open.
    pub fn finish<F: FnMut(GnssEvent)>(&mut self, mut on: F) {
        self.scanner.finish();
        self.close_nmea_epoch(&mut on);
    }

    fn handle<F: FnMut(GnssEvent)>(&mut self, d: Decoded, on: &mut F) {
        match d {
            Decoded::Nmea(s) => self.on_nmea(s, on),
            Decoded::Ubx(m) => self.on_ubx(m, on),
            Decoded::Greis(m) => self.on_greis(m, on),
        }
    }

    fn emit<F: FnMut(GnssEvent)>(&mut self, f: DecodedFix, on: &mut F) {
        if f.t_gps_sow.is_none() {
            self.stats.untimed_epochs += 1;
        }
        self.stats.fixes += 1;
        on(GnssEvent::Fix(f));
    }

    // ---- NMEA ----

    fn on_nmea<F: FnMut(GnssEvent)>(&mut self, s: Sentence, on: &mut F) {
        let (kind, time): ([u8; 3], Option<nmea::TimeOfDay>) = match &s {
            Sentence::Gga(g) => (*b"GGA", g.time),
            Sentence::Rmc(r) => (*b"RMC", r.time),
            Sentence::Gll(g) => (*b"GLL", g.time),
            Sentence::Gst(g) => (*b"GST", g.time),
            Sentence::Zda(z) => (*b"ZDA", z.time),
            Sentence::Vtg(_) => (*b"VTG", None),
            Sentence::Gsa(_) => (*b"GSA", None),
            Sentence::Hdt(_) | Sentence::Ths(_) => (*b"HDT", None),
            Sentence::Other(_) => return,
        };
        if let Some(t) = time {
            let ms = (t.seconds_of_day() * 1000.0).round() as i64;
            if self.nmea.tod_ms.is_some_and(|x| x != ms) {
                self.nmea_end_kind = self.nmea.last_kind;
                self.close_nmea_epoch(on);
            }
            if self.nmea.tod_ms.is_none() {
                self.nmea.tod_ms = Some(ms);
                self.nmea.time = Some(t);
            }
        }
        let e = &mut self.nmea;
        match s {
            Sentence::Gga(g) => e.gga = Some(g),
            Sentence::Rmc(r) => {
                if let Some(d) = r.date {
                    e.date = Some(d);
                }
                e.rmc = Some(r)
            }
            Sentence::Gll(g) => e.gll = Some(g),
            Sentence::Gst(g) => e.gst = Some(g),
            Sentence::Zda(z) => {
                if let Some(d) = z.date {
                    e.date = Some(d);
                }
            }
            Sentence::Vtg(v) => e.vtg = Some(v),
            Sentence::Gsa(g) => e.gsa = Some(g),
            Sentence::Hdt(h) | Sentence::Ths(h) => {
                let t = self.nmea_time().map(|(_, sow)| sow);
                if let Some(deg) = h.heading_deg {
                    on(GnssEvent::Heading(HeadingAid {
                        t_gps_sow: t,
                        heading_deg: deg,
                        valid: !matches!(h.mode, Some(b'V')),
                    }));
                }
            }
            Sentence::Other(_) => {}
        }
        self.nmea.last_kind = Some(kind);
        if let Some(d) = self.nmea.date {
            self.date = Some((d, self.nmea.tod_ms.unwrap_or(0)));
        }
        if Some(kind) == self.nmea_end_kind && !self.nmea.emitted {
            let f = self.nmea_fix();
            self.nmea.emitted = true;
            if let Some(f) = f {
                self.emit(f, on);
            }
        }
    }

    /// (UTC, GPS seconds of week) of the open NMEA epoch.
    fn nmea_time(&self) -> Option<(Utc, f64)> {
        let t = self.nmea.time?;
        let tod_ms = self.nmea.tod_ms?;
        let date = match (self.nmea.date, self.date, self.date_hint) {
            (Some(d), _, _) => d,
            (None, Some((d, seen_ms)), _) => {
                if tod_ms + 43_200_000 < seen_ms {
                    // The day rolled over since the date was given.
                    next_day(d)
                } else {
                    d
                }
            }
            (None, None, Some(h)) => h,
            _ => return None,
        };
        let utc = Utc {
            date,
            seconds_of_day: t.seconds_of_day(),
        };
        let leap = self.leap.unwrap_or_else(|| leap_seconds_at(&date));
        Some((utc, utc.to_gps(leap).1))
    }

    fn nmea_fix(&self) -> Option<DecodedFix> {
        let e = &self.nmea;
        let mut f = DecodedFix {
            protocol: Some(Protocol::Nmea),
            ..Default::default()
        };
        if let Some((utc, sow)) = self.nmea_time() {
            f.utc = Some(utc);
            f.t_gps_sow = Some(sow);
            f.gps_week = Some(
                utc.to_gps(self.leap.unwrap_or_else(|| leap_seconds_at(&utc.date)))
                    .0,
            );
        }
        let rmc_ok = e.rmc.filter(|r| r.valid);
        let gll_ok = e.gll.filter(|g| g.valid);
        if let Some(g) = e.gga.filter(|g| g.quality > 0) {
            f.lat_deg = g.lat_deg;
            f.lon_deg = g.lon_deg;
            f.alt_msl_m = g.alt_msl_m;
            f.alt_hae_m = g.alt_msl_m.map(|a| a + g.geoid_sep_m.unwrap_or(0.0));
            f.num_sv = g.num_sv;
            f.hdop = g.hdop;
            f.quality = match g.quality {
                2 | 3 | 9 => Quality::Dgps,
                4 => Quality::RtkFixed,
                5 => Quality::RtkFloat,
                6 => Quality::DeadReckoning,
                _ => Quality::Fix3d,
            };
        } else if let Some(r) = rmc_ok {
            f.lat_deg = r.lat_deg;
            f.lon_deg = r.lon_deg;
            f.quality = Quality::Fix2d;
        } else if let Some(g) = gll_ok {
            f.lat_deg = g.lat_deg;
            f.lon_deg = g.lon_deg;
            f.quality = Quality::Fix2d;
        }
        if let Some(g) = e.gsa {
            if g.fix_type == Some(2) && f.quality != Quality::NoFix {
                f.quality = Quality::Fix2d;
            }
            if f.hdop.is_none() {
                f.hdop = g.hdop;
            }
        }
        if f.lat_deg.is_none() || f.lon_deg.is_none() {
            f.quality = Quality::NoFix;
        }
        let (speed, track) = match (rmc_ok, e.vtg) {
            (Some(r), _) if r.speed_knots.is_some() => {
                (r.speed_knots.map(|k| k * KNOT_MPS), r.track_deg)
            }
            (_, Some(v)) => (
                v.speed_knots
                    .map(|k| k * KNOT_MPS)
                    .or(v.speed_kmh.map(|k| k / 3.6)),
                v.track_true_deg,
            ),
            _ => (None, None),
        };
        f.speed_mps = speed;
        f.track_deg = track;
        f.vel_ned_mps = match (speed, track) {
            (Some(s), Some(t)) => {
                let (st, ct) = t.to_radians().sin_cos();
                Some([s * ct, s * st, 0.0])
            }
            // A receiver at rest may leave the track empty.
            (Some(s), None) if s < 0.05 => Some([0.0, 0.0, 0.0]),
            _ => None,
        };
        // No vertical velocity in NMEA; the horizontal σ comes from the filter's default.
        f.vertical_velocity_known = false;
        if let Some(g) = e.gst {
            if let (Some(a), Some(b), Some(c)) = (g.std_lat_m, g.std_lon_m, g.std_alt_m) {
                if a > 0.0 && b > 0.0 && c > 0.0 {
                    f.std_pos_ned_m = Some([a, b, c]);
                }
            }
        }
        (f.quality.has_position() || f.vel_ned_mps.is_some() || f.utc.is_some()).then_some(f)
    }

    fn close_nmea_epoch<F: FnMut(GnssEvent)>(&mut self, on: &mut F) {
        if self.nmea.tod_ms.is_some() && !self.nmea.emitted {
            if let Some(f) = self.nmea_fix() {
                self.emit(f, on);
            }
        }
        self.nmea = NmeaEpoch::default();
    }

    // ---- UBX ----

    fn on_ubx<F: FnMut(GnssEvent)>(&mut self, m: ubx::Message, on: &mut F) {
        match m {
            ubx::Message::NavTimeGps(t) => {
                if t.valid & 0x02 != 0 {
                    self.ubx_week = Some(t.week as i64);
                }
                if t.leap_valid() {
                    self.leap = Some(t.leap_s);
                }
            }
            ubx::Message::NavPvt(p) => {
                let f = ubx_fix(&p, self.ubx_week);
                self.emit(f, on);
            }
            ubx::Message::HnrPvt(p) => {
                let f = hnr_fix(&p, self.ubx_week);
                self.emit(f, on);
            }
            _ => {}
        }
    }

    // ---- GREIS ----

    fn on_greis<F: FnMut(GnssEvent)>(&mut self, m: greis::Message, on: &mut F) {
        use greis::Message as M;
        match m {
            M::ReceiverTime(tod) => {
                self.greis = GreisEpoch {
                    rt_tod: Some(tod),
                    ..Default::default()
                }
            }
            M::GpsTime { tow_ms, week } => self.greis.gt = Some((tow_ms, week)),
            M::Uo(u) => self.leap = Some(u.leap_seconds()),
            M::Pv(p) => self.greis.pv = Some(p),
            M::Pg(p) => self.greis.pg = Some(p),
            M::Vg(v) => self.greis.vg = Some(v),
            M::Sg(s) => self.greis.sg = Some(s),
            M::EpochEnd(tod) => {
                if self.greis.rt_tod == Some(tod) {
                    let f = self.greis_fix();
                    self.greis = GreisEpoch::default();
                    if let Some(f) = f {
                        self.emit(f, on);
                    }
                }
            }
            M::Np(np) => {
                let f = self.np_fix(&np);
                self.emit(f, on);
            }
            M::Other(_) => {}
        }
    }

    fn greis_time(&self, tow_ms: u32, week: u16) -> (f64, i64, Option<Utc>) {
        let w = resolve_week(week, self.pivot_week);
        let sow = tow_ms as f64 / 1000.0;
        let utc = self.leap.map(|l| Utc::from_gps(w, sow, l));
        (sow, w, utc)
    }

    fn greis_fix(&self) -> Option<DecodedFix> {
        let e = &self.greis;
        let mut f = DecodedFix {
            protocol: Some(Protocol::Greis),
            ..Default::default()
        };
        if let Some((tow, week)) = e.gt {
            let (sow, w, utc) = self.greis_time(tow, week);
            f.t_gps_sow = Some(sow);
            f.gps_week = Some(w);
            f.utc = utc;
        }
        let sol = |s: u8| match s {
            1 => Quality::Fix3d,
            2 | 5 => Quality::Dgps,
            3 => Quality::RtkFloat,
            4 => Quality::RtkFixed,
            _ => Quality::NoFix,
        };
        let mut pos: Option<Geodetic> = None;
        if let Some(p) = e.pg.filter(|p| p.sol_type > 0 && p.lat_rad.is_finite()) {
            pos = Some(Geodetic::new(p.lat_rad, p.lon_rad, p.alt_m));
            f.quality = sol(p.sol_type);
            let s = p.p_sigma_m as f64 / 3f64.sqrt();
            f.std_pos_ned_m = Some([s, s, s]);
        } else if let Some(p) = e.pv.filter(|p| p.sol_type > 0) {
            let r = Vector3::from(p.ecef_m);
            if r.iter().all(|x| x.is_finite()) && r.norm() > 1e6 {
                pos = Some(ecef_to_geodetic(&r));
                f.quality = sol(p.sol_type);
                let s = p.p_sigma_m as f64 / 3f64.sqrt();
                f.std_pos_ned_m = Some([s, s, s]);
            }
        }
        if let Some(p) = pos {
            f.lat_deg = Some(p.lat_rad.to_degrees());
            f.lon_deg = Some(p.lon_rad.to_degrees());
            f.alt_hae_m = Some(p.alt_m);
            let vel = if let Some(v) = e.vg.filter(|v| v.sol_type > 0) {
                let s = v.v_sigma_mps as f64 / 3f64.sqrt();
                f.std_vel_ned_mps = Some([s; 3]);
                Some([
                    v.vel_neu_mps[0] as f64,
                    v.vel_neu_mps[1] as f64,
                    -(v.vel_neu_mps[2] as f64),
                ])
            } else if let Some(pv) = e.pv.filter(|p| p.sol_type > 0) {
                let v_e = Vector3::new(
                    pv.vel_ecef_mps[0] as f64,
                    pv.vel_ecef_mps[1] as f64,
                    pv.vel_ecef_mps[2] as f64,
                );
                let s = pv.v_sigma_mps as f64 / 3f64.sqrt();
                f.std_vel_ned_mps = Some([s; 3]);
                let v_n = c_en(&p).transpose() * v_e;
                Some([v_n.x, v_n.y, v_n.z])
            } else {
                None
            };
            if let Some(v) = vel.filter(|v| v.iter().all(|x| x.is_finite())) {
                f.vel_ned_mps = Some(v);
                f.vertical_velocity_known = true;
                f.speed_mps = Some(v[0].hypot(v[1]));
                f.track_deg = Some(v[1].atan2(v[0]).to_degrees().rem_euclid(360.0));
                f.climb_mps = Some(-v[2]);
            }
            if let Some(sg) = e.sg {
                let (h, v) = (sg.hpos_m as f64, sg.vpos_m as f64);
                if h > 0.0 && v > 0.0 {
                    f.std_pos_ned_m = Some([h / 2f64.sqrt(), h / 2f64.sqrt(), v]);
                }
                let (hv, vv) = (sg.hvel_mps as f64, sg.vvel_mps as f64);
                if hv > 0.0 && vv > 0.0 && f.vel_ned_mps.is_some() {
                    f.std_vel_ned_mps = Some([hv / 2f64.sqrt(), hv / 2f64.sqrt(), vv]);
                }
            }
        }
        (e.gt.is_some() || pos.is_some()).then_some(f)
    }

    fn np_fix(&self, np: &greis::Np) -> DecodedFix {
        let mut f = DecodedFix {
            protocol: Some(Protocol::Greis),
            ..Default::default()
        };
        // The date: from the receiver's own GPS time of this epoch, else the hint.
        let date = self
            .greis
            .gt
            .and_then(|(tow, week)| self.greis_time(tow, week).2.map(|u| u.date))
            .or(self.date_hint);
        if let Some(date) = date {
            let utc = Utc {
                date,
                seconds_of_day: np.utc_s,
            };
            let leap = self.leap.unwrap_or_else(|| leap_seconds_at(&date));
            let (w, sow) = utc.to_gps(leap);
            f.utc = Some(utc);
            f.t_gps_sow = Some(sow);
            f.gps_week = Some(w);
        }
        if np.valid {
            f.quality = Quality::Fix3d;
            f.lat_deg = Some(np.lat_deg);
            f.lon_deg = Some(np.lon_deg);
            f.alt_hae_m = Some(np.alt_m);
        }
        f
    }
}

fn next_day(d: Date) -> Date {
    let z = super::gpstime::days_from_civil(d.year as i64, d.month as u32, d.day as u32) + 1;
    let (y, m, dd) = super::gpstime::civil_from_days(z);
    Date {
        year: y as u16,
        month: m as u8,
        day: dd as u8,
    }
}

fn ubx_fix(p: &ubx::NavPvt, week: Option<i64>) -> DecodedFix {
    let fix_ok = p.gnss_fix_ok() && !p.invalid_llh && matches!(p.fix_type, 2..=4);
    let mut f = DecodedFix {
        protocol: Some(Protocol::Ubx),
        // A receiver without a fix and without validTime has no GPS time yet: its iTOW would move the
        // clock map and the order check.
        t_gps_sow: (fix_ok || p.valid_time()).then_some(p.itow_ms as f64 / 1000.0),
        gps_week: week,
        num_sv: Some(p.num_sv as u32),
        ..Default::default()
    };
    if p.valid_date() && p.valid_time() {
        let utc = ubx_utc(p.year, p.month, p.day, p.hour, p.min, p.sec, p.nano_ns);
        f.utc = Some(utc);
        if f.gps_week.is_none() {
            // NAV-PVT has no week but a valid UTC date: the week of that date, on the side of a
            // rollover that the iTOW is on.
            let (w, sow) = utc.to_gps(leap_seconds_at(&utc.date));
            let itow = p.itow_ms as f64 / 1000.0;
            f.gps_week = Some(if sow - itow > 302_400.0 {
                w + 1
            } else if itow - sow > 302_400.0 {
                w - 1
            } else {
                w
            });
        }
    }
    f.quality = if !fix_ok {
        Quality::NoFix
    } else if p.fix_type == 2 {
        Quality::Fix2d
    } else if p.carr_soln() == 2 {
        Quality::RtkFixed
    } else if p.carr_soln() == 1 {
        Quality::RtkFloat
    } else if p.diff_soln() {
        Quality::Dgps
    } else if p.fix_type == 4 {
        Quality::DeadReckoning
    } else {
        Quality::Fix3d
    };
    if fix_ok {
        f.lat_deg = Some(p.lat_deg);
        f.lon_deg = Some(p.lon_deg);
        f.alt_hae_m = Some(p.height_m);
        f.alt_msl_m = Some(p.h_msl_m);
        let h = p.h_acc_m / 2f64.sqrt();
        f.std_pos_ned_m = Some([h, h, p.v_acc_m]);
        f.vel_ned_mps = Some(p.vel_ned_mps);
        f.vertical_velocity_known = true;
        let s = p.s_acc_mps / 2f64.sqrt();
        f.std_vel_ned_mps = Some([s; 3]);
        f.speed_mps = Some(p.g_speed_mps);
        f.track_deg = Some(p.head_mot_deg);
        f.climb_mps = Some(-p.vel_ned_mps[2]);
    }
    f
}

/// UTC of a u-blox PVT message (NAV-PVT, HNR-PVT): date, time and the signed nanosecond fraction.
fn ubx_utc(year: u16, month: u8, day: u8, hour: u8, min: u8, sec: u8, nano_ns: i32) -> Utc {
    Utc {
        date: Date { year, month, day },
        seconds_of_day: hour as f64 * 3600.0
            + min as f64 * 60.0
            + sec as f64
            + nano_ns as f64 * 1e-9,
    }
}

fn hnr_fix(p: &ubx::HnrPvt, week: Option<i64>) -> DecodedFix {
    let mut f = DecodedFix {
        protocol: Some(Protocol::Ubx),
        t_gps_sow: Some(p.itow_ms as f64 / 1000.0),
        gps_week: week,
        receiver_blended: true,
        ..Default::default()
    };
    if p.valid & 0x03 == 0x03 {
        f.utc = Some(ubx_utc(
            p.year, p.month, p.day, p.hour, p.min, p.sec, p.nano_ns,
        ));
    }
    let fix_ok = p.flags & 0x01 != 0 && matches!(p.gps_fix, 2..=4);
    f.quality = match (fix_ok, p.gps_fix) {
        (false, _) => Quality::NoFix,
        (true, 2) => Quality::Fix2d,
        (true, 4) => Quality::DeadReckoning,
        _ => Quality::Fix3d,
    };
    if fix_ok {
        f.lat_deg = Some(p.lat_deg);
        f.lon_deg = Some(p.lon_deg);
        f.alt_hae_m = Some(p.height_m);
        f.alt_msl_m = Some(p.h_msl_m);
        let h = p.h_acc_m / 2f64.sqrt();
        f.std_pos_ned_m = Some([h, h, p.v_acc_m]);
        let (st, ct) = p.head_mot_deg.to_radians().sin_cos();
        f.vel_ned_mps = Some([p.g_speed_mps * ct, p.g_speed_mps * st, 0.0]);
        let s = p.s_acc_mps / 2f64.sqrt();
        f.std_vel_ned_mps = Some([s, s, UNKNOWN_VERTICAL_VEL_STD]);
        f.speed_mps = Some(p.g_speed_mps);
        f.track_deg = Some(p.head_mot_deg);
    }
    f
}

/// A frame decoded into an owned value.
#[derive(Debug, Clone)]
enum Decoded {
    Nmea(Sentence),
    Ubx(ubx::Message),
    Greis(greis::Message),
}

/// `Ok(None)`: a valid frame of a kind not used.
fn decode_frame(f: Frame<'_>) -> Result<Option<Decoded>, ()> {
    match f {
        Frame::Nmea(s) => match nmea::decode(s) {
            Ok(Sentence::Other(_)) => Ok(None),
            Ok(x) => Ok(Some(Decoded::Nmea(x))),
            Err(_) => Err(()),
        },
        Frame::Ubx { class, id, payload } => match ubx::decode(class, id, payload) {
            Ok(ubx::Message::Other(..)) => Ok(None),
            Ok(m) => Ok(Some(Decoded::Ubx(m))),
            Err(_) => Err(()),
        },
        Frame::Greis(m) => match greis::decode(m) {
            Ok(greis::Message::Other(_)) => Ok(None),
            Ok(x) => Ok(Some(Decoded::Greis(x))),
            Err(_) => Err(()),
        },
    }
}
