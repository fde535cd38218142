//! Replay: merges an IMU record stream and a GNSS fix stream on one time line and runs them through the
//! engine as fast as the CPU allows, in constant memory. Pure: the caller opens the files and provides
//! the iterators; solutions go to a callback.
//!
//! Mounting and timing are applied here: IMU vectors are rotated from the sensor frame into the body
//! frame (`c_bs`), and fixed time offsets are added to the IMU and GNSS time stamps (real IMU samples
//! often arrive late: a negative IMU offset moves them back to their time of validity).

use crate::nav::engine::{Engine, EngineStats};
use crate::nav::eskf::UpdateReport;
use crate::nav::{GnssFix, Solution};
use crate::sensors::clock::{CentredSmoother, ClockFit, ClockFitConfig};
use crate::sensors::logs::{ImuRecord, IncrementBuilder};
use crate::sensors::table::RowError;
use nalgebra::Matrix3;

/// GNSS withheld on purpose, to measure dead reckoning.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct OutagePlan {
    /// Periodic windows: every `period_s`, `length_s` long, counted from the first GNSS epoch faster
    /// than `after_speed_mps` (the first window starts one period after it).
    pub periodic: Option<(f64, f64, f64)>,
    /// Explicit windows, absolute times `[start, end)`.
    pub windows: Vec<(f64, f64)>,
}

impl OutagePlan {
    /// Parses `period=60,length=15,speed=3` or `START:END[,START:END…]` (absolute seconds).
    pub fn parse(s: &str) -> Result<OutagePlan, String> {
        let mut plan = OutagePlan::default();
        if s.contains('=') {
            let (mut period, mut length, mut speed) = (None, None, 0.0);
            for part in s.split(',') {
                let (k, v) = part
                    .split_once('=')
                    .ok_or_else(|| format!("'{part}': expected key=value"))?;
                let v: f64 = v
                    .trim()
                    .parse()
                    .map_err(|_| format!("'{part}': not a number"))?;
                match k.trim() {
                    "period" => period = Some(v),
                    "length" => length = Some(v),
                    "speed" => speed = v,
                    other => {
                        return Err(format!(
                            "unknown outage key '{other}' (period, length, speed)"
                        ));
                    }
                }
            }
            let (Some(p), Some(l)) = (period, length) else {
                return Err("periodic outages need period= and length=".into());
            };
            if !(p > 0.0 && l > 0.0 && l < p) {
                return Err("outages need 0 < length < period".into());
            }
            plan.periodic = Some((p, l, speed));
        } else {
            for part in s.split(',') {
                let (a, b) = part
                    .split_once(':')
                    .ok_or_else(|| format!("'{part}': expected START:END"))?;
                let a: f64 = a
                    .trim()
                    .parse()
                    .map_err(|_| format!("'{part}': bad start"))?;
                let b: f64 = b.trim().parse().map_err(|_| format!("'{part}': bad end"))?;
                if b <= a {
                    return Err(format!("'{part}': the end must follow the start"));
                }
                plan.windows.push((a, b));
            }
        }
        Ok(plan)
    }
}

impl OutagePlan {
    /// The absolute windows of this plan, given the time of the first GNSS epoch faster than the plan's
    /// speed and the end of the data: only windows that end before `t_end_s` are kept.
    pub fn resolve(&self, t_fast_s: Option<f64>, t_end_s: f64) -> Vec<(f64, f64)> {
        let mut w = self.windows.clone();
        if let (Some((p, l, _)), Some(tf)) = (self.periodic, t_fast_s) {
            let mut k = 1.0;
            while tf + k * p + l <= t_end_s {
                w.push((tf + k * p, tf + k * p + l));
                k += 1.0;
            }
        }
        w
    }

    /// The speed threshold of a periodic plan.
    pub fn speed_mps(&self) -> Option<f64> {
        self.periodic.map(|(_, _, s)| s)
    }
}

/// The first epoch faster than `speed_mps` and the last epoch of a GNSS stream (malformed rows are
/// skipped), for resolving a periodic [`OutagePlan`] before a replay.
pub fn scan_gnss_span<I>(fixes: I, speed_mps: f64, offset_s: f64) -> (Option<f64>, f64)
where
    I: Iterator<Item = Result<GnssFix, RowError>>,
{
    let (mut fast, mut last) = (None, f64::NEG_INFINITY);
    for f in fixes.flatten() {
        let t = f.t_s + offset_s;
        last = last.max(t);
        if fast.is_none() && f.course().is_some_and(|(_, v)| v > speed_mps) {
            fast = Some(t);
        }
    }
    (fast, last)
}

/// Tracks which fixes fall in an outage window.
#[derive(Debug, Clone)]
struct Outages {
    plan: OutagePlan,
    t_fast: Option<f64>,
}

impl Outages {
    fn withhold(&mut self, fix: &GnssFix) -> bool {
        if self
            .plan
            .windows
            .iter()
            .any(|(a, b)| fix.t_s >= *a && fix.t_s < *b)
        {
            return true;
        }
        let Some((period, length, speed)) = self.plan.periodic else {
            return false;
        };
        if self.t_fast.is_none() {
            if let Some((_, v)) = fix.course() {
                if v > speed {
                    self.t_fast = Some(fix.t_s);
                }
            }
        }
        let Some(tf) = self.t_fast else { return false };
        let rel = fix.t_s - tf;
        let k = (rel / period).floor();
        k >= 1.0 && rel - k * period < length
    }

    /// The windows that fit before `t_end` (absolute times).
    fn windows_until(&self, t_end: f64) -> Vec<(f64, f64)> {
        self.plan.resolve(self.t_fast, t_end)
    }
}

#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Sensor → body rotation of the IMU.
    pub c_bs: Matrix3<f64>,
    /// Added to IMU time stamps [s].
    pub imu_time_offset_s: f64,
    /// Added to GNSS time stamps [s].
    pub gnss_time_offset_s: f64,
    pub outages: Option<OutagePlan>,
    /// Malformed rows tolerated before the replay stops.
    pub max_bad_rows: u64,
    /// The IMU sample-clock fit (off by default).
    pub imu_clock: ClockFitConfig,
    /// Centred stamp smoothing over ± this many IMU samples (0: off).
    pub imu_stamp_smoothing: usize,
    /// How far before its stamp a GNSS record must reach the engine [s]: its velocity may be valid
    /// earlier than its position (see `GnssUse::velocity_time_offset_s`).
    pub gnss_lead_s: f64,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            c_bs: Matrix3::identity(),
            imu_time_offset_s: 0.0,
            gnss_time_offset_s: 0.0,
            outages: None,
            max_bad_rows: 1000,
            imu_clock: ClockFitConfig::default(),
            imu_stamp_smoothing: 0,
            gnss_lead_s: 0.0,
        }
    }
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ReplaySummary {
    pub imu_rows: u64,
    pub gnss_rows: u64,
    pub bad_imu_rows: u64,
    pub bad_gnss_rows: u64,
    /// The first few row errors, for the user.
    pub row_errors: Vec<String>,
    pub gnss_withheld: u64,
    pub first_t_s: Option<f64>,
    pub last_t_s: Option<f64>,
    pub solutions: u64,
    pub engine: EngineStats,
    /// The outage windows that were applied (absolute times).
    pub outage_windows: Vec<(f64, f64)>,
    /// Solutions that carried a non-finite number (must stay 0).
    pub non_finite_solutions: u64,
    /// IMU rows dropped as second reads of the same sample (clock fit on).
    pub imu_repeats_dropped: u64,
    /// Restarts of the IMU clock fit (time jumps).
    pub imu_clock_restarts: u64,
}

impl ReplaySummary {
    pub fn duration_s(&self) -> f64 {
        match (self.first_t_s, self.last_t_s) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("too many malformed rows ({0}); the first: {1}")]
    TooManyBadRows(u64, String),
}

fn solution_is_finite(s: &Solution) -> bool {
    s.pos.is_finite()
        && s.v_n.iter().all(|v| v.is_finite())
        && s.q_nb.coords.iter().all(|v| v.is_finite())
        && s.std_pos_ned_m.iter().all(|v| v.is_finite())
        && s.std_euler_rad.iter().all(|v| v.is_finite())
}

/// Runs the replay. `on_solution` is called for every IMU epoch once the engine navigates, with the
/// update reports of the measurements applied since the previous call.
pub fn run<I, G, F>(
    engine: &mut Engine,
    imu: I,
    gnss: G,
    opts: &ReplayOptions,
    mut on_solution: F,
) -> Result<ReplaySummary, ReplayError>
where
    I: Iterator<Item = Result<ImuRecord, RowError>>,
    G: Iterator<Item = Result<GnssFix, RowError>>,
    F: FnMut(&Solution, &[UpdateReport]),
{
    let mut sum = ReplaySummary::default();
    let mut outages = opts
        .outages
        .clone()
        .map(|plan| Outages { plan, t_fast: None });
    let mut builder = IncrementBuilder::default();
    let mut clock = ClockFit::new(opts.imu_clock);
    let mut smoother: CentredSmoother<ImuRecord> = CentredSmoother::new(opts.imu_stamp_smoothing);
    let mut smoothed: Vec<(f64, ImuRecord)> = Vec::new();
    let drop_repeats = clock.enabled() || opts.imu_stamp_smoothing > 0;
    let mut last_rec: Option<ImuRecord> = None;
    // Feeds one conditioned IMU record to the engine.
    let mut feed = |rec: ImuRecord,
                    engine: &mut Engine,
                    sum: &mut ReplaySummary,
                    on_solution: &mut F,
                    reports: &mut Vec<UpdateReport>| {
        let rec = rec.transformed(opts.imu_time_offset_s, &opts.c_bs);
        sum.first_t_s.get_or_insert(rec.t_s());
        sum.last_t_s = Some(rec.t_s());
        if let Some(inc) = builder.push(rec) {
            if let Some(s) = engine.push_imu(&inc) {
                sum.solutions += 1;
                if !solution_is_finite(&s) {
                    sum.non_finite_solutions += 1;
                }
                engine.drain_reports_into(reports);
                on_solution(&s, reports);
                reports.clear();
            }
        }
    };
    let mut reports: Vec<UpdateReport> = Vec::new();
    let mut imu = imu.peekable();
    let mut gnss = LookAhead2::new(gnss);
    let note = |sum: &mut ReplaySummary, what: &str, e: &RowError| {
        if sum.row_errors.len() < 5 {
            sum.row_errors.push(format!("{what} {e}"));
        }
    };
    loop {
        // Skip malformed rows of either stream, counting them.
        while let Some(Err(_)) = imu.peek() {
            if let Some(Err(e)) = imu.next() {
                sum.bad_imu_rows += 1;
                note(&mut sum, "imu", &e);
            }
        }
        while let Some(Err(_)) = gnss.peek() {
            if let Some(Err(e)) = gnss.next() {
                sum.bad_gnss_rows += 1;
                note(&mut sum, "gnss", &e);
            }
        }
        let bad = sum.bad_imu_rows + sum.bad_gnss_rows;
        if bad > opts.max_bad_rows {
            return Err(ReplayError::TooManyBadRows(
                bad,
                sum.row_errors.first().cloned().unwrap_or_default(),
            ));
        }
        let t_imu = match imu.peek() {
            Some(Ok(r)) => Some(r.t_s() + opts.imu_time_offset_s),
            _ => None,
        };
        let t_gnss = match gnss.peek() {
            Some(Ok(f)) => Some(f.t_s + opts.gnss_time_offset_s - opts.gnss_lead_s),
            _ => None,
        };
        let gnss_next_t = match gnss.peek2() {
            Some(Ok(f)) => Some(f.t_s + opts.gnss_time_offset_s - opts.gnss_lead_s),
            _ => None,
        };
        // A fix stamped far ahead of the fix after it (a bad receiver time) must not hold the GNSS
        // stream back until the IMU catches up: it goes to the engine now, which refuses it.
        let out_of_line = match (&t_gnss, gnss_next_t) {
            (Some(b), Some(n)) => *b > n + 1.0,
            _ => false,
        };
        let take_gnss = match (t_imu, t_gnss) {
            (None, None) => break,
            (Some(_), None) => false,
            (None, Some(_)) => true,
            (Some(a), Some(b)) => b <= a || out_of_line,
        };
        if take_gnss {
            let Some(Ok(mut fix)) = gnss.next() else {
                continue;
            };
            sum.gnss_rows += 1;
            fix.t_s += opts.gnss_time_offset_s;
            if let Some(o) = outages.as_mut() {
                if o.withhold(&fix) {
                    sum.gnss_withheld += 1;
                    continue;
                }
            }
            engine.push_gnss(&fix);
        } else {
            let Some(Ok(rec)) = imu.next() else {
                continue;
            };
            sum.imu_rows += 1;
            // With held rates a second read of the same sample carries nothing: drop it when the
            // stamps are being conditioned (it would count as a sample).
            let repeat = drop_repeats && last_rec.is_some_and(|p| p.same_values(&rec));
            last_rec = Some(rec);
            if repeat && opts.imu_stamp_smoothing > 0 {
                sum.imu_repeats_dropped += 1;
                continue;
            }
            let Some(t_fit) = clock.stamp(rec.t_s(), repeat) else {
                sum.imu_repeats_dropped += 1;
                continue;
            };
            smoother.push(t_fit, rec, &mut smoothed);
            for (t, r) in smoothed.drain(..) {
                feed(
                    r.with_time(t),
                    engine,
                    &mut sum,
                    &mut on_solution,
                    &mut reports,
                );
            }
        }
    }
    smoother.flush(&mut smoothed);
    for (t, r) in smoothed.drain(..) {
        feed(
            r.with_time(t),
            engine,
            &mut sum,
            &mut on_solution,
            &mut reports,
        );
    }
    sum.engine = *engine.stats();
    sum.imu_clock_restarts = clock.restarts;
    if let (Some(o), Some(t_end)) = (&outages, sum.last_t_s) {
        sum.outage_windows = o.windows_until(t_end);
    }
    Ok(sum)
}

/// An iterator that can look two items ahead.
struct LookAhead2<I: Iterator> {
    it: I,
    buf: std::collections::VecDeque<I::Item>,
}

impl<I: Iterator> LookAhead2<I> {
    fn new(it: I) -> Self {
        LookAhead2 {
            it,
            buf: std::collections::VecDeque::with_capacity(2),
        }
    }
    fn fill(&mut self) {
        while self.buf.len() < 2 {
            match self.it.next() {
                Some(x) => self.buf.push_back(x),
                None => break,
            }
        }
    }
    fn peek(&mut self) -> Option<&I::Item> {
        self.fill();
        self.buf.front()
    }
    fn peek2(&mut self) -> Option<&I::Item> {
        self.fill();
        self.buf.get(1)
    }
    fn next(&mut self) -> Option<I::Item> {
        self.fill();
        self.buf.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outage_plans_parse() {
        let p = OutagePlan::parse("period=60,length=15,speed=3").unwrap();
        assert_eq!(p.periodic, Some((60.0, 15.0, 3.0)));
        let w = OutagePlan::parse("10:20, 30:45.5").unwrap();
        assert_eq!(w.windows, vec![(10.0, 20.0), (30.0, 45.5)]);
        assert!(OutagePlan::parse("period=10,length=20").is_err());
        assert!(OutagePlan::parse("20:10").is_err());
        assert!(OutagePlan::parse("bogus=1,period=2,length=1").is_err());
    }
}
