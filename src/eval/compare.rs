//! Scoring a solution against a truth (or reference) trajectory: the truth is interpolated to each
//! solution time; position errors are NED metres, attitude errors wrapped ZYX Euler differences
//! (estimate − truth); consistency is the fraction of epochs whose error lies within 3σ of the
//! filter's own σ.

use crate::nav::Solution;
use crate::nav::earth::Geodetic;
use crate::nav::rotation::{euler_from_quat, quat_from_euler, wrap_pi};
use crate::sensors::logs::NavRecord;
use nalgebra::Vector3;
use serde::Serialize;

/// An estimate at one time, from a solution file or from the engine directly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub t_s: f64,
    pub pos: Option<Geodetic>,
    pub v_n: Option<Vector3<f64>>,
    /// (roll, pitch, yaw) [rad]
    pub euler: Option<Vector3<f64>>,
    pub std_pos_ned_m: Option<Vector3<f64>>,
    /// [rad]
    pub std_euler: Option<Vector3<f64>>,
}

impl From<&Solution> for Estimate {
    fn from(s: &Solution) -> Self {
        let (r, p, y) = s.euler();
        Estimate {
            t_s: s.t_s,
            pos: Some(s.pos),
            v_n: Some(s.v_n),
            euler: Some(Vector3::new(r, p, y)),
            std_pos_ned_m: Some(s.std_pos_ned_m),
            std_euler: Some(s.std_euler_rad),
        }
    }
}

impl Estimate {
    /// The solution moved to a point of the body, `point_b` [m, body frame from the IMU] (a
    /// reference made by a GNSS receiver describes its antenna); the IMU's own point when `None`.
    pub fn at_point(s: &Solution, point_b: Option<&Vector3<f64>>) -> Estimate {
        let mut e = Estimate::from(s);
        if let Some(l) = point_b {
            e.pos = Some(s.pos.offset_ned(&(s.q_nb * l)));
            e.v_n = Some(s.v_n + s.q_nb * s.omega_ib_b.cross(l));
        }
        e
    }
}

impl From<&NavRecord> for Estimate {
    fn from(r: &NavRecord) -> Self {
        Estimate {
            t_s: r.t_s,
            pos: r.pos,
            v_n: r.v_n,
            euler: r.euler_deg.map(|e| e.map(f64::to_radians)),
            std_pos_ned_m: r.std_pos_ned_m,
            std_euler: r.std_euler_deg.map(|e| e.map(f64::to_radians)),
        }
    }
}

/// A truth trajectory held in memory, interpolated on demand.
#[derive(Debug, Clone, Default)]
pub struct Truth {
    recs: Vec<NavRecord>,
    cursor: std::cell::Cell<usize>,
}

impl Truth {
    /// From records in time order (out-of-order rows are dropped).
    pub fn new(mut recs: Vec<NavRecord>) -> Self {
        recs.dedup_by(|b, a| b.t_s <= a.t_s);
        Truth {
            recs,
            cursor: std::cell::Cell::new(0),
        }
    }
    pub fn len(&self) -> usize {
        self.recs.len()
    }
    pub fn is_empty(&self) -> bool {
        self.recs.is_empty()
    }
    pub fn records(&self) -> &[NavRecord] {
        &self.recs
    }
    pub fn span(&self) -> Option<(f64, f64)> {
        Some((self.recs.first()?.t_s, self.recs.last()?.t_s))
    }

    /// Truth at `t_s`, interpolated between the bracketing records when they are at most `max_gap_s`
    /// apart (references with dropped epochs must not be bridged across long gaps).
    pub fn at(&self, t_s: f64, max_gap_s: f64) -> Option<NavRecord> {
        let n = self.recs.len();
        if n == 0 {
            return None;
        }
        // Queries come in increasing time: walk a cursor, fall back to bisection.
        let mut i = self.cursor.get().min(n - 1);
        if self.recs[i].t_s > t_s {
            i = self
                .recs
                .partition_point(|r| r.t_s <= t_s)
                .saturating_sub(1);
        }
        while i + 1 < n && self.recs[i + 1].t_s <= t_s {
            i += 1;
        }
        self.cursor.set(i);
        let a = &self.recs[i];
        if (a.t_s - t_s).abs() < 1e-9 {
            return Some(*a);
        }
        if a.t_s > t_s || i + 1 >= n {
            return None;
        }
        let b = &self.recs[i + 1];
        if b.t_s - a.t_s > max_gap_s {
            return None;
        }
        let u = (t_s - a.t_s) / (b.t_s - a.t_s);
        let lerp = |x: f64, y: f64| x + u * (y - x);
        let pos = match (a.pos, b.pos) {
            (Some(p), Some(q)) => Some(Geodetic::new(
                lerp(p.lat_rad, q.lat_rad),
                p.lon_rad + u * wrap_pi(q.lon_rad - p.lon_rad),
                lerp(p.alt_m, q.alt_m),
            )),
            _ => None,
        };
        let v_n = match (a.v_n, b.v_n) {
            (Some(p), Some(q)) => Some(p.lerp(&q, u)),
            _ => None,
        };
        let euler_deg = match (a.euler_deg, b.euler_deg) {
            (Some(p), Some(q)) => {
                let qa = quat_from_euler(p.x.to_radians(), p.y.to_radians(), p.z.to_radians());
                let qb = quat_from_euler(q.x.to_radians(), q.y.to_radians(), q.z.to_radians());
                let (r, pi, y) = euler_from_quat(&qa.slerp(&qb, u));
                Some(Vector3::new(r, pi, y).map(f64::to_degrees))
            }
            _ => None,
        };
        Some(NavRecord {
            t_s,
            pos,
            v_n,
            euler_deg,
            yaw_deg: euler_deg.map(|e| e.z),
            std_pos_ned_m: None,
            std_euler_deg: None,
            mode: None,
        })
    }
}

/// Running RMS / max / mean of one error.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Stat {
    pub n: u64,
    pub rms: f64,
    pub max: f64,
    pub mean: f64,
    #[serde(skip)]
    sum: f64,
    #[serde(skip)]
    sum2: f64,
}

impl Stat {
    pub fn push(&mut self, x: f64) {
        self.n += 1;
        self.sum += x;
        self.sum2 += x * x;
        self.max = self.max.max(x.abs());
    }
    fn finish(&mut self) {
        if self.n > 0 {
            self.rms = (self.sum2 / self.n as f64).sqrt();
            self.mean = self.sum / self.n as f64;
        }
    }
}

/// Share of epochs within 3σ.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Within3Sigma {
    pub n: u64,
    pub within: u64,
    pub fraction: f64,
}

impl Within3Sigma {
    fn push(&mut self, err: f64, sigma: f64) {
        if sigma.is_finite() && sigma > 0.0 {
            self.n += 1;
            if err.abs() <= 3.0 * sigma {
                self.within += 1;
            }
        }
    }
    fn finish(&mut self) {
        if self.n > 0 {
            self.fraction = self.within as f64 / self.n as f64;
        }
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct ErrorReport {
    pub epochs: u64,
    /// Solution epochs with no truth at their time.
    pub unmatched: u64,
    pub horizontal_m: Stat,
    pub north_m: Stat,
    pub east_m: Stat,
    pub down_m: Stat,
    pub velocity_mps: Stat,
    pub roll_deg: Stat,
    pub pitch_deg: Stat,
    pub yaw_deg: Stat,
    pub within_3sigma_north: Within3Sigma,
    pub within_3sigma_east: Within3Sigma,
    pub within_3sigma_down: Within3Sigma,
    pub within_3sigma_roll: Within3Sigma,
    pub within_3sigma_pitch: Within3Sigma,
    pub within_3sigma_yaw: Within3Sigma,
    /// Any non-finite number in the solution.
    pub non_finite: u64,
}

/// Per-epoch errors (estimate − truth).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochError {
    pub t_s: f64,
    pub pos_ned_m: Option<Vector3<f64>>,
    pub vel_mps: Option<Vector3<f64>>,
    /// [rad], wrapped
    pub euler: Option<Vector3<f64>>,
    /// Yaw alone, when the truth has yaw but not roll/pitch.
    pub yaw: Option<f64>,
}

/// Errors of one estimate against the truth record at the same time.
pub fn epoch_error(est: &Estimate, tr: &NavRecord) -> EpochError {
    let pos = match (est.pos, tr.pos) {
        (Some(e), Some(t)) => Some(e.ned_from(&t)),
        _ => None,
    };
    let vel = match (est.v_n, tr.v_n) {
        (Some(e), Some(t)) => Some(e - t),
        _ => None,
    };
    let euler = match (est.euler, tr.euler_deg) {
        (Some(e), Some(t)) => {
            let t = t.map(f64::to_radians);
            Some(Vector3::new(
                wrap_pi(e.x - t.x),
                wrap_pi(e.y - t.y),
                wrap_pi(e.z - t.z),
            ))
        }
        _ => None,
    };
    let yaw = match (est.euler, tr.yaw_deg) {
        (Some(e), Some(y)) => Some(wrap_pi(e.z - y.to_radians())),
        _ => euler.map(|e| e.z),
    };
    EpochError {
        t_s: est.t_s,
        pos_ned_m: pos,
        vel_mps: vel,
        euler,
        yaw,
    }
}

/// Accumulates the errors of a stream of estimates.
#[derive(Debug, Clone)]
pub struct Comparer<'a> {
    truth: &'a Truth,
    /// Epochs before the truth's first time + `skip_s` are not scored.
    pub skip_s: f64,
    /// Largest truth gap bridged by interpolation [s].
    pub max_gap_s: f64,
    t_first: Option<f64>,
    rep: ErrorReport,
}

impl<'a> Comparer<'a> {
    pub fn new(truth: &'a Truth, skip_s: f64) -> Self {
        Comparer {
            truth,
            skip_s,
            max_gap_s: 1.0,
            t_first: None,
            rep: ErrorReport::default(),
        }
    }

    /// Scores one estimate; returns its errors when it was scored.
    pub fn push(&mut self, est: &Estimate) -> Option<EpochError> {
        let t0 = *self
            .t_first
            .get_or_insert(self.truth.span().map(|s| s.0).unwrap_or(est.t_s));
        if est.t_s < t0 + self.skip_s {
            return None;
        }
        let finite = est.pos.is_none_or(|p| p.is_finite())
            && est.v_n.is_none_or(|v| v.iter().all(|x| x.is_finite()))
            && est.euler.is_none_or(|v| v.iter().all(|x| x.is_finite()));
        if !finite {
            self.rep.non_finite += 1;
        }
        let Some(tr) = self.truth.at(est.t_s, self.max_gap_s) else {
            self.rep.unmatched += 1;
            return None;
        };
        let e = epoch_error(est, &tr);
        let r = &mut self.rep;
        r.epochs += 1;
        if let Some(d) = e.pos_ned_m {
            r.horizontal_m.push((d.x * d.x + d.y * d.y).sqrt());
            r.north_m.push(d.x);
            r.east_m.push(d.y);
            r.down_m.push(d.z);
            if let Some(s) = est.std_pos_ned_m {
                r.within_3sigma_north.push(d.x, s.x);
                r.within_3sigma_east.push(d.y, s.y);
                r.within_3sigma_down.push(d.z, s.z);
            }
        }
        if let Some(v) = e.vel_mps {
            r.velocity_mps.push(v.norm());
        }
        if let Some(a) = e.euler {
            r.roll_deg.push(a.x.to_degrees());
            r.pitch_deg.push(a.y.to_degrees());
            if let Some(s) = est.std_euler {
                r.within_3sigma_roll.push(a.x, s.x);
                r.within_3sigma_pitch.push(a.y, s.y);
            }
        }
        if let Some(y) = e.yaw {
            r.yaw_deg.push(y.to_degrees());
            if let Some(s) = est.std_euler {
                r.within_3sigma_yaw.push(y, s.z);
            }
        }
        Some(e)
    }

    pub fn finish(mut self) -> ErrorReport {
        let r = &mut self.rep;
        for s in [
            &mut r.horizontal_m,
            &mut r.north_m,
            &mut r.east_m,
            &mut r.down_m,
            &mut r.velocity_mps,
            &mut r.roll_deg,
            &mut r.pitch_deg,
            &mut r.yaw_deg,
        ] {
            s.finish();
        }
        for w in [
            &mut r.within_3sigma_north,
            &mut r.within_3sigma_east,
            &mut r.within_3sigma_down,
            &mut r.within_3sigma_roll,
            &mut r.within_3sigma_pitch,
            &mut r.within_3sigma_yaw,
        ] {
            w.finish();
        }
        self.rep
    }
}

impl ErrorReport {
    /// A human-readable table.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let line = |s: &mut String, name: &str, st: &Stat, unit: &str| {
            if st.n > 0 {
                s.push_str(&format!(
                    "  {name:<14} RMS {:>10.4} {unit:<4} max {:>10.4} {unit:<4} mean {:>9.4}\n",
                    st.rms, st.max, st.mean
                ));
            }
        };
        s.push_str(&format!(
            "epochs scored {}  (no truth at {}; non-finite {})\n",
            self.epochs, self.unmatched, self.non_finite
        ));
        line(&mut s, "horizontal", &self.horizontal_m, "m");
        line(&mut s, "north", &self.north_m, "m");
        line(&mut s, "east", &self.east_m, "m");
        line(&mut s, "down", &self.down_m, "m");
        line(&mut s, "velocity", &self.velocity_mps, "m/s");
        line(&mut s, "roll", &self.roll_deg, "deg");
        line(&mut s, "pitch", &self.pitch_deg, "deg");
        line(&mut s, "yaw", &self.yaw_deg, "deg");
        let w = |s: &mut String, name: &str, w: &Within3Sigma| {
            if w.n > 0 {
                s.push_str(&format!(
                    "  within 3σ {name:<6} {:>6.2} %  ({} of {})\n",
                    100.0 * w.fraction,
                    w.within,
                    w.n
                ));
            }
        };
        w(&mut s, "north", &self.within_3sigma_north);
        w(&mut s, "east", &self.within_3sigma_east);
        w(&mut s, "down", &self.within_3sigma_down);
        w(&mut s, "roll", &self.within_3sigma_roll);
        w(&mut s, "pitch", &self.within_3sigma_pitch);
        w(&mut s, "yaw", &self.within_3sigma_yaw);
        s
    }
}
