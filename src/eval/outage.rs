//! Scoring dead reckoning through GNSS outages against a reference, streaming, constant memory.
//!
//! Each window is scored on the solutions computed *before any information from the epoch that ends it*:
//! the returning epoch's velocity may carry a time of validity before its stamp (and so before the
//! window's end), and through the position–velocity covariance its update corrects the position too. The
//! scorer therefore stops looking at a window as soon as the solution stream brings a GNSS update report
//! (accepted or not) made inside the window — only the returning epoch can produce one, since every fix
//! inside is withheld. Two figures per window: the error of that last uninformed solution, and the
//! largest error of any solution inside the window before it.

use super::compare::{Estimate, Truth, epoch_error};
use crate::nav::eskf::{MeasKind, UpdateReport};
use serde::Serialize;

#[derive(Debug, Clone, Copy, Serialize)]
pub struct WindowError {
    pub start_s: f64,
    pub end_s: f64,
    /// Time of the scored solution (the last one before GNSS information returns).
    pub t_s: f64,
    /// Horizontal error of that solution [m].
    pub horizontal_m: f64,
    pub north_m: f64,
    pub east_m: f64,
    /// Largest horizontal error of any solution inside the window before GNSS returns [m].
    pub max_inside_m: f64,
    /// Time of that largest error.
    pub max_inside_t_s: f64,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct OutageReport {
    pub windows: Vec<WindowError>,
    /// Windows with no reference (or no solution) inside.
    pub unscored: usize,
    /// Mean / max over the windows of the error of the last uninformed solution [m].
    pub mean_horizontal_m: f64,
    pub max_horizontal_m: f64,
    /// Mean / max over the windows of the largest error inside each window [m].
    pub mean_max_inside_m: f64,
    pub max_max_inside_m: f64,
}

impl OutageReport {
    pub fn to_text(&self) -> String {
        let mut s = String::from(
            "horizontal error in each GNSS outage, before any information from the returning epoch:\n",
        );
        s.push_str("        window [s]                   at its end        largest inside\n");
        for w in &self.windows {
            s.push_str(&format!(
                "  {:>12.3} – {:>12.3}: {:>8.3} m (N {:+.3}, E {:+.3})  {:>8.3} m at +{:.2} s\n",
                w.start_s,
                w.end_s,
                w.horizontal_m,
                w.north_m,
                w.east_m,
                w.max_inside_m,
                w.max_inside_t_s - w.start_s
            ));
        }
        s.push_str(&format!(
            "  {} windows: at the end mean {:.3} m, max {:.3} m; largest inside mean {:.3} m, max {:.3} m ({} unscored)\n",
            self.windows.len(),
            self.mean_horizontal_m,
            self.max_horizontal_m,
            self.mean_max_inside_m,
            self.max_max_inside_m,
            self.unscored
        ));
        s
    }
}

/// The window being scored.
#[derive(Debug, Clone, Copy)]
struct Open {
    last: Option<(Estimate, f64, f64, f64)>, // (estimate, horizontal, north, east)
    max: Option<(f64, f64)>,                 // (horizontal, t)
    /// GNSS information from the returning epoch has reached the solution.
    informed: bool,
}

impl Open {
    const EMPTY: Open = Open {
        last: None,
        max: None,
        informed: false,
    };
}

/// Feed it every solution in time order, with the update reports that came with it.
#[derive(Debug, Clone)]
pub struct OutageScorer<'a> {
    truth: &'a Truth,
    windows: Vec<(f64, f64)>,
    next: usize,
    open: Open,
    done: Vec<WindowError>,
    unscored: usize,
}

impl<'a> OutageScorer<'a> {
    pub fn new(truth: &'a Truth, windows: &[(f64, f64)]) -> Self {
        let mut w = windows.to_vec();
        w.sort_by(|a, b| a.0.total_cmp(&b.0));
        OutageScorer {
            truth,
            windows: w,
            next: 0,
            open: Open::EMPTY,
            done: Vec::new(),
            unscored: 0,
        }
    }

    fn close(&mut self) {
        let (a, b) = self.windows[self.next];
        let o = std::mem::replace(&mut self.open, Open::EMPTY);
        match (o.last, o.max) {
            (Some((e, h, n, east)), Some((mh, mt))) => self.done.push(WindowError {
                start_s: a,
                end_s: b,
                t_s: e.t_s,
                horizontal_m: h,
                north_m: n,
                east_m: east,
                max_inside_m: mh,
                max_inside_t_s: mt,
            }),
            _ => self.unscored += 1,
        }
        self.next += 1;
    }

    /// `reports`: the update reports made since the previous solution (the engine's drained reports).
    pub fn push(&mut self, e: &Estimate, reports: &[UpdateReport]) {
        // A window is over once the returning epoch's information has reached the solution; a
        // solution past the end with no GNSS update yet still dead-reckons and is scored (up to 5 s).
        while let Some(&(a, b)) = self.windows.get(self.next) {
            let gnss_inside = reports.iter().any(|r| {
                matches!(r.kind, MeasKind::GnssPosition | MeasKind::GnssVelocity) && r.t_s >= a
            });
            if e.t_s >= a && gnss_inside {
                self.open.informed = true;
            }
            if self.open.informed || e.t_s >= b + 5.0 {
                self.close();
                continue;
            }
            break;
        }
        let Some(&(a, _)) = self.windows.get(self.next) else {
            return;
        };
        if e.t_s < a {
            return;
        }
        let Some(tr) = self.truth.at(e.t_s, 1.0) else {
            return;
        };
        let Some(d) = epoch_error(e, &tr).pos_ned_m else {
            return;
        };
        // A non-finite solution is a broken run, never a small error: it scores as infinite.
        let h = (d.x * d.x + d.y * d.y).sqrt();
        let h = if h.is_finite() { h } else { f64::INFINITY };
        self.open.last = Some((*e, h, d.x, d.y));
        if self.open.max.is_none_or(|(m, _)| h > m || m.is_nan()) {
            self.open.max = Some((h, e.t_s));
        }
    }

    pub fn finish(mut self) -> OutageReport {
        while self.next < self.windows.len() {
            self.close();
        }
        let n = self.done.len();
        let mean = |f: fn(&WindowError) -> f64| {
            if n > 0 {
                self.done.iter().map(f).sum::<f64>() / n as f64
            } else {
                f64::NAN
            }
        };
        OutageReport {
            mean_horizontal_m: mean(|w| w.horizontal_m),
            max_horizontal_m: self.done.iter().map(|w| w.horizontal_m).fold(0.0, f64::max),
            mean_max_inside_m: mean(|w| w.max_inside_m),
            max_max_inside_m: self.done.iter().map(|w| w.max_inside_m).fold(0.0, f64::max),
            windows: self.done,
            unscored: self.unscored,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::earth::Geodetic;
    use crate::sensors::logs::NavRecord;

    fn truth() -> Truth {
        Truth::new(
            (0..400)
                .map(|k| NavRecord {
                    t_s: k as f64 * 0.25,
                    pos: Some(Geodetic::from_deg(40.0, -105.0, 1500.0)),
                    ..Default::default()
                })
                .collect(),
        )
    }

    fn est(t: f64, north_m: f64) -> Estimate {
        let p = Geodetic::from_deg(40.0, -105.0, 1500.0)
            .offset_ned(&nalgebra::Vector3::new(north_m, 0.0, 0.0));
        Estimate {
            t_s: t,
            pos: Some(p),
            v_n: None,
            euler: None,
            std_pos_ned_m: None,
            std_euler: None,
        }
    }

    fn report(kind: MeasKind, t: f64) -> UpdateReport {
        UpdateReport {
            accepted: true,
            reason: None,
            ..UpdateReport::rejected(kind, t, 3, crate::nav::eskf::RejectReason::Gate)
        }
    }

    #[test]
    fn a_window_is_scored_before_the_returning_epochs_velocity_corrects_it() {
        // Window 10–25 s; the error grows 1 m/s; the returning epoch (stamp 25.0) has a velocity valid
        // at 24.875 that pulls the error back to 0.5 m — inside the window.
        let tr = truth();
        let mut s = OutageScorer::new(&tr, &[(10.0, 25.0)]);
        for k in 0..3000 {
            let t = k as f64 * 0.01;
            let informed = t >= 24.875;
            let err = if t < 10.0 {
                0.0
            } else if informed {
                0.5
            } else {
                t - 10.0
            };
            let reps: Vec<UpdateReport> = if (t - 24.88).abs() < 0.005 {
                vec![report(MeasKind::GnssVelocity, 24.875)]
            } else {
                vec![]
            };
            s.push(&est(t, err), &reps);
        }
        let r = s.finish();
        assert_eq!(r.windows.len(), 1);
        let w = r.windows[0];
        // The last uninformed solution is at 24.87 s: 14.87 m, also the largest.
        assert!((w.horizontal_m - 14.87).abs() < 0.02, "{w:?}");
        assert!((w.max_inside_m - 14.87).abs() < 0.02);
        assert!((w.t_s - 24.87).abs() < 1e-6);
    }

    #[test]
    fn the_largest_error_inside_is_kept_and_a_nan_counts_as_infinite() {
        let tr = truth();
        let mut s = OutageScorer::new(&tr, &[(10.0, 20.0), (40.0, 50.0)]);
        for k in 0..6000 {
            let t = k as f64 * 0.01;
            // Window 1: the error peaks at 3 m at 15 s and falls to 1 m. Window 2: NaN.
            let err = if (10.0..20.0).contains(&t) {
                3.0 - (t - 15.0).abs() * 0.4
            } else if (40.0..50.0).contains(&t) {
                f64::NAN
            } else {
                0.0
            };
            let reps = if (t - 20.0).abs() < 0.005 || (t - 50.0).abs() < 0.005 {
                vec![report(MeasKind::GnssPosition, t)]
            } else {
                vec![]
            };
            s.push(&est(t, err), &reps);
        }
        let r = s.finish();
        assert_eq!(r.windows.len(), 2);
        assert!((r.windows[0].max_inside_m - 3.0).abs() < 1e-3);
        assert!((r.windows[0].horizontal_m - 1.0).abs() < 0.01);
        assert!(r.windows[1].horizontal_m.is_infinite());
        assert!(r.max_max_inside_m.is_infinite());
    }
}
