//! Scoring dead reckoning through GNSS outages: the horizontal error of the last solution inside each
//! window (just before GNSS returns), against a reference. Streaming, constant memory.

use super::compare::{Estimate, Truth, epoch_error};
use serde::Serialize;

#[derive(Debug, Clone, Copy, Serialize)]
pub struct WindowError {
    pub start_s: f64,
    pub end_s: f64,
    /// Time of the scored solution (the last one before the window's end).
    pub t_s: f64,
    pub horizontal_m: f64,
    pub north_m: f64,
    pub east_m: f64,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct OutageReport {
    pub windows: Vec<WindowError>,
    /// Windows with no reference (or no solution) at their end.
    pub unscored: usize,
    pub mean_horizontal_m: f64,
    pub max_horizontal_m: f64,
}

impl OutageReport {
    pub fn to_text(&self) -> String {
        let mut s = String::from("horizontal error at the end of each GNSS outage:\n");
        for w in &self.windows {
            s.push_str(&format!(
                "  {:>12.3} – {:>12.3} s: {:>8.3} m  (N {:+.3}, E {:+.3})\n",
                w.start_s, w.end_s, w.horizontal_m, w.north_m, w.east_m
            ));
        }
        s.push_str(&format!(
            "  {} windows: mean {:.3} m, max {:.3} m ({} unscored)\n",
            self.windows.len(),
            self.mean_horizontal_m,
            self.max_horizontal_m,
            self.unscored
        ));
        s
    }
}

/// Feed it every solution in time order.
#[derive(Debug, Clone)]
pub struct OutageScorer<'a> {
    truth: &'a Truth,
    windows: Vec<(f64, f64)>,
    next: usize,
    last_inside: Option<Estimate>,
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
            last_inside: None,
            done: Vec::new(),
            unscored: 0,
        }
    }

    fn close(&mut self) {
        let (a, b) = self.windows[self.next];
        match self.last_inside.take().and_then(|e| {
            let tr = self.truth.at(e.t_s, 1.0)?;
            let d = epoch_error(&e, &tr).pos_ned_m?;
            Some(WindowError {
                start_s: a,
                end_s: b,
                t_s: e.t_s,
                horizontal_m: (d.x * d.x + d.y * d.y).sqrt(),
                north_m: d.x,
                east_m: d.y,
            })
        }) {
            Some(w) => self.done.push(w),
            None => self.unscored += 1,
        }
        self.next += 1;
    }

    pub fn push(&mut self, e: &Estimate) {
        while self.next < self.windows.len() && e.t_s >= self.windows[self.next].1 {
            self.close();
        }
        if let Some(&(a, b)) = self.windows.get(self.next) {
            if e.t_s >= a && e.t_s < b {
                self.last_inside = Some(*e);
            }
        }
    }

    pub fn finish(mut self) -> OutageReport {
        while self.next < self.windows.len() {
            self.close();
        }
        let n = self.done.len();
        OutageReport {
            mean_horizontal_m: if n > 0 {
                self.done.iter().map(|w| w.horizontal_m).sum::<f64>() / n as f64
            } else {
                f64::NAN
            },
            max_horizontal_m: self.done.iter().map(|w| w.horizontal_m).fold(0.0, f64::max),
            windows: self.done,
            unscored: self.unscored,
        }
    }
}
