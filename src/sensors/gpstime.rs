//! GPS time ↔ UTC calendar time (pure). GPS time runs from 1980-01-06 00:00:00 UTC without leap
//! seconds; GPS − UTC = the leap seconds in force (18 s since 2017-01-01). Receivers that report UTC
//! (NMEA) are converted with the leap seconds the receiver announced, or with the table below.

use super::nmea::Date;

/// Days from 1970-01-01 to a civil date (proleptic Gregorian; H. Hinnant's algorithm).
pub fn days_from_civil(y: i64, m: u32, d: u32) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = if y >= 0 { y } else { y - 399 } / 400;
    let yoe = y - era * 400;
    let mp = (m as i64 + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d as i64 - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The civil date of a day count from 1970-01-01.
pub fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = if z >= 0 { z } else { z - 146_096 } / 146_097;
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

const GPS_EPOCH_DAYS: i64 = 3657; // 1980-01-06 from 1970-01-01

/// Leap seconds (GPS − UTC) at a UTC date, from the IERS bulletins since the GPS epoch.
pub fn leap_seconds_at(date: &Date) -> i8 {
    // (first day in force, GPS − UTC)
    const TABLE: [((u16, u8, u8), i8); 18] = [
        ((1981, 7, 1), 1),
        ((1982, 7, 1), 2),
        ((1983, 7, 1), 3),
        ((1985, 7, 1), 4),
        ((1988, 1, 1), 5),
        ((1990, 1, 1), 6),
        ((1991, 1, 1), 7),
        ((1992, 7, 1), 8),
        ((1993, 7, 1), 9),
        ((1994, 7, 1), 10),
        ((1996, 1, 1), 11),
        ((1997, 7, 1), 12),
        ((1999, 1, 1), 13),
        ((2006, 1, 1), 14),
        ((2009, 1, 1), 15),
        ((2012, 7, 1), 16),
        ((2015, 7, 1), 17),
        ((2017, 1, 1), 18),
    ];
    let key = (date.year, date.month, date.day);
    TABLE
        .iter()
        .rev()
        .find(|(d, _)| key >= *d)
        .map(|(_, l)| *l)
        .unwrap_or(0)
}

/// A UTC instant: date and seconds of the day.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Utc {
    pub date: Date,
    pub seconds_of_day: f64,
}

impl Utc {
    /// ISO 8601 with milliseconds, as gpsd prints it: `2022-10-18T11:32:58.000Z`.
    pub fn iso_ms(&self) -> String {
        let ms_total = (self.seconds_of_day * 1000.0).round() as i64;
        // A time that rounds up to midnight stays in its day (leap second 23:59:60 too).
        let (h, rem) = (ms_total / 3_600_000, ms_total % 3_600_000);
        let (m, rem) = (rem / 60_000, rem % 60_000);
        let (s, ms) = (rem / 1000, rem % 1000);
        format!(
            "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z",
            self.date.year, self.date.month, self.date.day, h, m, s, ms
        )
    }

    /// GPS (week, seconds of week) of this instant with `leap` seconds.
    pub fn to_gps(&self, leap: i8) -> (i64, f64) {
        let days = days_from_civil(
            self.date.year as i64,
            self.date.month as u32,
            self.date.day as u32,
        ) - GPS_EPOCH_DAYS;
        let mut week = days.div_euclid(7);
        let mut sow = days.rem_euclid(7) as f64 * 86_400.0 + self.seconds_of_day + leap as f64;
        if sow >= 604_800.0 {
            sow -= 604_800.0;
            week += 1;
        }
        (week, sow)
    }

    /// The UTC instant of GPS (full week, seconds of week).
    pub fn from_gps(week: i64, sow: f64, leap: i8) -> Utc {
        let t = sow - leap as f64;
        let day_in_week = t.div_euclid(86_400.0);
        let sod = t - day_in_week * 86_400.0;
        let days = GPS_EPOCH_DAYS + week * 7 + day_in_week as i64;
        let (y, m, d) = civil_from_days(days);
        Utc {
            date: Date {
                year: y as u16,
                month: m as u8,
                day: d as u8,
            },
            seconds_of_day: sod,
        }
    }
}

/// A GPS week broadcast modulo 1024, resolved to the full week nearest after `pivot_week`
/// (the first week the receiver's data can be from).
pub fn resolve_week(week_mod_1024: u16, pivot_week: i64) -> i64 {
    let w = (week_mod_1024 % 1024) as i64;
    let mut full = pivot_week - pivot_week.rem_euclid(1024) + w;
    if full < pivot_week {
        full += 1024;
    }
    full
}

/// The GPS week of a date (for pivots).
pub fn gps_week_of(date: &Date) -> i64 {
    (days_from_civil(date.year as i64, date.month as u32, date.day as u32) - GPS_EPOCH_DAYS)
        .div_euclid(7)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_known_dates() {
        // 2025-08-28 17:30:39.75 GPST is week 2381, 408 639.75 s (the walk recording's README).
        let utc = Utc {
            date: Date {
                year: 2025,
                month: 8,
                day: 28,
            },
            seconds_of_day: 17.0 * 3600.0 + 30.0 * 60.0 + 39.75 - 18.0,
        };
        let (w, s) = utc.to_gps(18);
        assert_eq!(w, 2381);
        assert!((s - 408_639.75).abs() < 1e-9);
        let back = Utc::from_gps(w, s, 18);
        assert_eq!(back.iso_ms(), utc.iso_ms());
        assert_eq!(leap_seconds_at(&utc.date), 18);
        assert_eq!(
            leap_seconds_at(&Date {
                year: 2016,
                month: 12,
                day: 31
            }),
            17
        );
        for z in [-1000, 0, 3657, 20_000, 30_000] {
            let (y, m, d) = civil_from_days(z);
            assert_eq!(days_from_civil(y, m, d), z);
        }
        assert_eq!(resolve_week(2381 % 1024, 1900), 2381);
        assert_eq!(resolve_week(10, 1900), 2058);
    }
}
