//! The mechanization's NED velocity over the last [`VelocityHistory::SPAN_S`] seconds, for the
//! time-offset state's measurement model: a GNSS fix applied at filter time t describes the antenna
//! at t − δt, so the model needs the velocity at t − δt and the displacement since.
//!
//! Why not the first-order model `v − a·δt`: in a hard turn (17 m/s², 33 °/s) the acceleration
//! turns by 6.6° over 0.2 s and the low-passed `a` lags it, so the predicted velocity is off by about
//! 0.5 m/s — more than the receiver's σ, which the gate and the adaptation read as the filter's own
//! error. The history is the mechanization itself, interpolated linearly between covariance epochs
//! (every `cov_interval_s`: at 0.05 s the interpolation error is jerk·dt²/8, a few mm/s).
//!
//! The error state is taken as constant over the history (the same approximation as the Jacobians'
//! `−I·δt`): a velocity correction shifts every stored velocity with it ([`VelocityHistory::shift`]),
//! so the next fix inside the window sees what the filter has learned.

use nalgebra::Vector3;
use std::collections::VecDeque;

/// Velocity nodes `(t [s], v^n [m/s])`, oldest first, strictly increasing in time.
#[derive(Debug, Clone, Default)]
pub struct VelocityHistory {
    nodes: VecDeque<(f64, Vector3<f64>)>,
}

impl VelocityHistory {
    /// How far back the history reaches [s]: beyond the time-offset state's 1 s ceiling.
    pub const SPAN_S: f64 = 2.0;
    /// A bound on memory whatever the update pattern (covariance epochs come at least every 0.05 s
    /// and before each update: a 20 Hz GNSS fills about 120 nodes in 2 s).
    const MAX_NODES: usize = 512;

    /// Appends the velocity at `t_s`. A time at or before the newest node replaces it or, if earlier,
    /// starts the history again (a clock that went back: the old nodes describe another time line).
    pub fn push(&mut self, t_s: f64, v_n: Vector3<f64>) {
        if !(t_s.is_finite() && v_n.iter().all(|x| x.is_finite())) {
            self.nodes.clear();
            return;
        }
        match self.nodes.back_mut() {
            Some(last) if t_s == last.0 => last.1 = v_n,
            Some(last) if t_s < last.0 => {
                self.nodes.clear();
                self.nodes.push_back((t_s, v_n));
            }
            _ => self.nodes.push_back((t_s, v_n)),
        }
        // Keep one node at or before the span's start, so that the whole span interpolates.
        while self.nodes.len() > Self::MAX_NODES
            || (self.nodes.len() > 2 && self.nodes[1].0 <= t_s - Self::SPAN_S)
        {
            self.nodes.pop_front();
        }
    }

    /// Forgets everything (after a reset of the velocity, or the state moved along its own motion).
    pub fn clear(&mut self) {
        self.nodes.clear();
    }

    /// Moves every node `dt_s` later (the state moved `dt_s` back along its own motion: what it held
    /// at t it now holds at t + dt_s), dropping those that would be at or after `now_s`.
    pub fn retime(&mut self, dt_s: f64, now_s: f64) {
        for n in self.nodes.iter_mut() {
            n.0 += dt_s;
        }
        while self.nodes.back().is_some_and(|n| n.0 >= now_s) {
            self.nodes.pop_back();
        }
    }

    /// Adds a velocity correction to every node.
    pub fn shift(&mut self, dv_n: &Vector3<f64>) {
        for n in self.nodes.iter_mut() {
            n.1 += dv_n;
        }
    }

    /// The nodes and, after them, `now` (the current state, newer than the last covariance epoch).
    fn with_now(
        &self,
        now: (f64, Vector3<f64>),
    ) -> impl DoubleEndedIterator<Item = (f64, Vector3<f64>)> + '_ {
        let newer = self.nodes.back().is_none_or(|l| now.0 > l.0);
        self.nodes
            .iter()
            .copied()
            .chain(std::iter::once(now).filter(move |_| newer))
    }

    /// Consecutive node pairs `(older, newer)`, newest first.
    fn segments_back(
        &self,
        now: (f64, Vector3<f64>),
    ) -> impl Iterator<Item = ((f64, Vector3<f64>), (f64, Vector3<f64>))> + '_ {
        self.with_now(now)
            .rev()
            .skip(1)
            .zip(self.with_now(now).rev())
    }

    /// The velocity at `t_s` ≤ `now.0`, interpolated; `None` before the oldest node.
    pub fn velocity_at(&self, t_s: f64, now: (f64, Vector3<f64>)) -> Option<Vector3<f64>> {
        if t_s >= now.0 {
            return Some(now.1);
        }
        self.segments_back(now)
            .find(|(a, _)| a.0 <= t_s)
            .map(|(a, b)| lerp(a, b, t_s))
    }

    /// `∫ v dt` from `t_s` to `now.0` (trapezoids between nodes); `None` before the oldest node.
    pub fn displacement_since(&self, t_s: f64, now: (f64, Vector3<f64>)) -> Option<Vector3<f64>> {
        if t_s >= now.0 {
            return Some(Vector3::zeros());
        }
        let mut d = Vector3::zeros();
        for (a, b) in self.segments_back(now) {
            if a.0 <= t_s {
                return Some(d + (b.1 + lerp(a, b, t_s)) * (0.5 * (b.0 - t_s)));
            }
            d += (a.1 + b.1) * (0.5 * (b.0 - a.0));
        }
        None
    }
}

fn lerp(a: (f64, Vector3<f64>), b: (f64, Vector3<f64>), t_s: f64) -> Vector3<f64> {
    let w = (t_s - a.0) / (b.0 - a.0);
    a.1 + (b.1 - a.1) * w
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Circular motion at 17 m/s² and 0.576 rad/s (the s-turns flight's hardest turn).
    fn circle(t: f64) -> Vector3<f64> {
        let (w, r) = (0.576, 17.0 / (0.576f64 * 0.576));
        Vector3::new(-r * w * (w * t).sin(), r * w * (w * t).cos(), 0.0)
    }
    fn circle_pos(t: f64) -> Vector3<f64> {
        let (w, r) = (0.576, 17.0 / (0.576f64 * 0.576));
        Vector3::new(r * (w * t).cos(), r * (w * t).sin(), 0.0)
    }

    fn filled(t_end: f64) -> VelocityHistory {
        let mut h = VelocityHistory::default();
        let mut t = 0.0;
        while t <= t_end + 1e-9 {
            h.push(t, circle(t));
            t += 0.05;
        }
        h
    }

    #[test]
    fn the_history_reproduces_a_turn_s_delayed_velocity_and_displacement() {
        let h = filled(10.0);
        let now = (10.02, circle(10.02));
        for dt in [0.0, 0.03, 0.1, 0.2, 0.33, 1.0, 1.9] {
            let t = now.0 - dt;
            let v = h.velocity_at(t, now).unwrap();
            assert!(
                (v - circle(t)).norm() < 0.01,
                "δt {dt}: {}",
                (v - circle(t)).norm()
            );
            let d = h.displacement_since(t, now).unwrap();
            let d_true = circle_pos(now.0) - circle_pos(t);
            // Trapezoids: dt²/12 · |jerk| ≈ 2 mm per second of history.
            assert!(
                (d - d_true).norm() < 3e-3 * (0.1 + dt),
                "δt {dt}: {d} vs {d_true}"
            );
        }
        // The first-order model this replaces is 0.4 m/s off at 0.2 s.
        let a_now = (circle(10.02) - circle(9.82)) / 0.2;
        assert!((circle(10.02) - a_now * 0.2 - circle(9.82)).norm() < 1e-9);
        // Beyond the span nothing is invented.
        assert!(h.velocity_at(now.0 - 2.2, now).is_none());
        assert!(h.displacement_since(now.0 - 2.2, now).is_none());
    }

    #[test]
    fn a_correction_shifts_the_history_and_a_clock_that_goes_back_restarts_it() {
        let mut h = filled(3.0);
        let now = (3.0, circle(3.0));
        let before = h.velocity_at(2.8, now).unwrap();
        let dv = Vector3::new(0.3, -0.1, 0.05);
        h.shift(&dv);
        let now = (3.0, circle(3.0) + dv);
        assert!((h.velocity_at(2.8, now).unwrap() - before - dv).norm() < 1e-12);
        let d0 = h.displacement_since(2.8, now).unwrap();
        assert!((d0 - (circle_pos(3.0) - circle_pos(2.8)) - dv * 0.2).norm() < 1e-3);
        // Moved 0.1 s later along its own motion: the velocity once at 2.7 s is now at 2.8 s.
        let mut r = h.clone();
        r.retime(0.1, 3.0);
        let at = r.velocity_at(2.8, (3.0, circle(2.9) + dv)).unwrap();
        assert!((at - circle(2.7) - dv).norm() < 0.01);
        assert!(r.nodes.back().unwrap().0 < 3.0);
        h.push(1.0, Vector3::zeros());
        assert_eq!(h.nodes.len(), 1);
        assert!(h.velocity_at(0.5, (1.1, Vector3::zeros())).is_none());
        h.push(f64::NAN, Vector3::zeros());
        assert!(h.nodes.is_empty());
        // The span bounds what is kept.
        let h = filled(30.0);
        let newest = h.nodes.back().unwrap().0;
        let span = VelocityHistory::SPAN_S;
        assert!(h.nodes.len() <= 42, "{}", h.nodes.len());
        assert!(h.nodes[0].0 <= newest - span && h.nodes[1].0 > newest - span);
    }
}
