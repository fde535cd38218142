//! Receiver and IMU byte streams synthesized from logged or simulated samples (pure): what
//! `navfuse replay --to-pty` writes for a CSV log, and what the tests feed the node with.
//! GNSS fixes become u-blox NAV-PVT frames (or NMEA GGA + RMC); IMU increments become navfuse IMU
//! frames.

use super::gpstime::Utc;
use super::imu_frames::{ImuData, encode_navfuse};
use super::{nmea, ubx};
use crate::nav::GnssFix;
use crate::nav::mech::ImuIncrement;

/// One NAV-PVT frame for a fix whose `t_s` is GPS seconds of week (`week`, `leap_s` for its UTC).
pub fn nav_pvt(fix: &GnssFix, week: i64, leap_s: i8, num_sv: u8) -> Vec<u8> {
    let mut p = vec![0u8; 92];
    let itow = (fix.t_s * 1000.0).round().rem_euclid(604_800_000.0) as u32;
    let utc = Utc::from_gps(week, itow as f64 / 1000.0, leap_s);
    let sod = utc.seconds_of_day;
    let whole = sod.floor();
    let nano = ((sod - whole) * 1e9).round() as i32;
    let (h, m, s) = (
        (whole / 3600.0) as u8,
        ((whole % 3600.0) / 60.0) as u8,
        (whole % 60.0) as u8,
    );
    let put_u4 = |p: &mut Vec<u8>, o: usize, v: u32| p[o..o + 4].copy_from_slice(&v.to_le_bytes());
    let put_i4 = |p: &mut Vec<u8>, o: usize, v: i32| p[o..o + 4].copy_from_slice(&v.to_le_bytes());
    put_u4(&mut p, 0, itow);
    p[4..6].copy_from_slice(&utc.date.year.to_le_bytes());
    p[6] = utc.date.month;
    p[7] = utc.date.day;
    p[8] = h;
    p[9] = m;
    p[10] = s;
    p[11] = 0x07; // validDate, validTime, fullyResolved
    put_u4(&mut p, 12, 30);
    put_i4(&mut p, 16, nano);
    p[23] = num_sv;
    if let Some(pos) = fix.pos {
        p[20] = 3;
        p[21] = 0x01; // gnssFixOK
        put_i4(&mut p, 24, (pos.lon_rad.to_degrees() * 1e7).round() as i32);
        put_i4(&mut p, 28, (pos.lat_rad.to_degrees() * 1e7).round() as i32);
        put_i4(&mut p, 32, (pos.alt_m * 1e3).round() as i32);
        put_i4(&mut p, 36, (pos.alt_m * 1e3).round() as i32);
        let s = fix
            .std_pos_ned_m
            .map(|s| [s.x, s.y, s.z])
            .unwrap_or([0.5, 0.5, 1.5]);
        put_u4(&mut p, 40, ((s[0].hypot(s[1])) * 1e3).round() as u32);
        put_u4(&mut p, 44, (s[2] * 1e3).round() as u32);
    } else {
        p[78] = 0x01; // invalidLlh
    }
    if let Some(v) = fix.v_n {
        for k in 0..3 {
            put_i4(&mut p, 48 + 4 * k, (v[k] * 1e3).round() as i32);
        }
        put_i4(&mut p, 60, (v.x.hypot(v.y) * 1e3).round() as i32);
        let head = v.y.atan2(v.x).to_degrees().rem_euclid(360.0);
        put_i4(&mut p, 64, (head * 1e5).round() as i32);
        let sv = fix.std_v_n_mps.map(|s| s.x.hypot(s.y)).unwrap_or(0.07);
        put_u4(&mut p, 68, (sv * 1e3).round() as u32);
    }
    p[76..78].copy_from_slice(&120u16.to_le_bytes());
    ubx::encode(0x01, 0x07, &p)
}

fn nmea_line(body: &str) -> Vec<u8> {
    format!("${body}*{:02X}\r\n", nmea::checksum(body.as_bytes())).into_bytes()
}

fn ddmm(v: f64, deg_digits: usize, pos: char, neg: char) -> String {
    let a = v.abs();
    let d = a.floor();
    let m = (a - d) * 60.0;
    format!(
        "{:0w$}{:010.7},{}",
        d as u32,
        m,
        if v >= 0.0 { pos } else { neg },
        w = deg_digits
    )
}

/// GGA + RMC (+ GST when the fix has σ) for a fix whose `t_s` is GPS seconds of week.
pub fn nmea_epoch(fix: &GnssFix, week: i64, leap_s: i8) -> Vec<u8> {
    let utc = Utc::from_gps(week, fix.t_s, leap_s);
    let sod = utc.seconds_of_day;
    let (h, m) = ((sod / 3600.0).floor(), ((sod % 3600.0) / 60.0).floor());
    let sec = sod - h * 3600.0 - m * 60.0;
    let time = format!("{:02}{:02}{:05.2}", h as u32, m as u32, sec);
    let date = format!(
        "{:02}{:02}{:02}",
        utc.date.day,
        utc.date.month,
        utc.date.year % 100
    );
    let mut out = Vec::new();
    let (lat, lon, alt) = match fix.pos {
        Some(p) => (
            ddmm(p.lat_rad.to_degrees(), 2, 'N', 'S'),
            ddmm(p.lon_rad.to_degrees(), 3, 'E', 'W'),
            format!("{:.3}", p.alt_m),
        ),
        None => (",".into(), ",".into(), String::new()),
    };
    let q = if fix.pos.is_some() { 1 } else { 0 };
    out.extend(nmea_line(&format!(
        "GPGGA,{time},{lat},{lon},{q},12,0.8,{alt},M,0.0,M,,"
    )));
    let (spd, trk) = match fix.v_n {
        Some(v) => (
            format!("{:.3}", v.x.hypot(v.y) * 3600.0 / 1852.0),
            format!("{:.2}", v.y.atan2(v.x).to_degrees().rem_euclid(360.0)),
        ),
        None => (String::new(), String::new()),
    };
    let status = if fix.pos.is_some() { 'A' } else { 'V' };
    out.extend(nmea_line(&format!(
        "GPRMC,{time},{status},{lat},{lon},{spd},{trk},{date},,,A"
    )));
    if let (Some(s), Some(_)) = (fix.std_pos_ned_m, fix.pos) {
        out.extend(nmea_line(&format!(
            "GPGST,{time},{:.3},{:.3},{:.3},0.0,{:.3},{:.3},{:.3}",
            s.x.hypot(s.y),
            s.x.max(s.y),
            s.x.min(s.y),
            s.x,
            s.y,
            s.z
        )));
    }
    out
}

/// One navfuse IMU frame (increments) for an increment whose `t_s` is its end on the sensor clock.
pub fn imu_frame(counter: u32, inc: &ImuIncrement) -> Vec<u8> {
    let t_us = (inc.t_s * 1e6).round().max(0.0) as u64;
    encode_navfuse(
        counter,
        t_us,
        &ImuData::Increments {
            dtheta_rad: [inc.dtheta_b.x, inc.dtheta_b.y, inc.dtheta_b.z],
            dvel_mps: [inc.dvel_b.x, inc.dvel_b.y, inc.dvel_b.z],
            dt_s: inc.dt_s,
        },
    )
    .to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::earth::Geodetic;
    use crate::sensors::gnss_decode::{GnssDecoder, GnssEvent};
    use crate::sensors::stream::Protocols;
    use nalgebra::Vector3;

    #[test]
    fn synthesized_fixes_decode_back() {
        let fix = GnssFix {
            t_s: 408_640.25,
            pos: Some(Geodetic::from_deg(40.0966916, -105.1471665, 1580.048)),
            std_pos_ned_m: Some(Vector3::new(0.3, 0.3, 0.9)),
            v_n: Some(Vector3::new(3.0, -4.0, 0.5)),
            std_v_n_mps: Some(Vector3::new(0.05, 0.05, 0.05)),
        };
        for bytes in [nav_pvt(&fix, 2381, 18, 12), nmea_epoch(&fix, 2381, 18)] {
            let mut d = GnssDecoder::new(Protocols::ALL);
            let mut got = Vec::new();
            d.push(&bytes, |e| {
                if let GnssEvent::Fix(f) = e {
                    got.push(f)
                }
            });
            d.finish(|e| {
                if let GnssEvent::Fix(f) = e {
                    got.push(f)
                }
            });
            assert_eq!(got.len(), 1);
            let f = got[0];
            assert!((f.t_gps_sow.unwrap() - fix.t_s).abs() < 1e-6);
            assert!((f.lat_deg.unwrap() - 40.0966916).abs() < 1e-7);
            assert!((f.lon_deg.unwrap() + 105.1471665).abs() < 1e-7);
            assert!((f.alt_hae_m.unwrap() - 1580.048).abs() < 2e-3);
            assert!((f.speed_mps.unwrap() - 5.0).abs() < 2e-3);
        }
    }
}
