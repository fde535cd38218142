//! Heading against the GNSS course on straight stretches: for a vehicle without sideslip (a car, a
//! fixed-wing in calm air) the course is the heading, up to the mounting's yaw. A check that needs no
//! attitude reference and that any recording with GNSS velocity supports; meaningless for a walker or a
//! hovering helicopter.
//!
//! An epoch counts when the speed is at least `min_speed_mps` and the course changes by less than
//! `straight_deg` between the epochs `half_window_s` before and after it (a straight line, so that the
//! yaw-rate × timing error of a turn does not enter). The velocity's time of validity is its stamp plus
//! the configured offset; the solution compared is the last one at or before that instant, once out of
//! mode `align`. Streaming over the solutions, memory of the candidate epochs only.

use crate::nav::Mode;
use crate::nav::gnss::GnssFix;
use crate::nav::rotation::wrap_pi;
use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CourseCheckConfig {
    pub min_speed_mps: f64,
    pub straight_deg: f64,
    pub half_window_s: f64,
}

impl Default for CourseCheckConfig {
    fn default() -> Self {
        CourseCheckConfig {
            min_speed_mps: 5.0,
            straight_deg: 2.0,
            half_window_s: 1.0,
        }
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct CourseReport {
    pub epochs: usize,
    /// |yaw − course| [deg].
    pub median_abs_deg: f64,
    pub p95_abs_deg: f64,
    pub max_abs_deg: f64,
    /// Signed median (yaw − course) [deg]: a mounting-yaw or timing bias shows here.
    pub median_signed_deg: f64,
}

impl CourseReport {
    pub fn to_text(&self) -> String {
        format!(
            "  yaw − GNSS course on {} straight epochs above the speed limit (vehicles without sideslip): |·| median {:.2}°, p95 {:.2}°, max {:.2}°; signed median {:+.2}°\n",
            self.epochs,
            self.median_abs_deg,
            self.p95_abs_deg,
            self.max_abs_deg,
            self.median_signed_deg
        )
    }
}

#[derive(Debug, Clone)]
pub struct CourseCheck {
    /// (time of validity, course) of the candidate epochs, in time order.
    epochs: Vec<(f64, f64)>,
    next: usize,
    last: Option<(f64, Mode)>, // (yaw, mode) of the last solution
    diffs_deg: Vec<f64>,
}

impl CourseCheck {
    /// `fixes` on the filter's time base (a slice or a stream: only each fix's course is kept, 24
    /// bytes); `velocity_time_offset_s` as in `[gnss]`.
    pub fn new<F: std::borrow::Borrow<GnssFix>>(
        fixes: impl IntoIterator<Item = F>,
        velocity_time_offset_s: f64,
        cfg: CourseCheckConfig,
    ) -> Self {
        let vel: Vec<(f64, f64, f64)> = fixes
            .into_iter()
            .filter_map(|f| {
                let f = f.borrow();
                f.course().map(|(c, v)| (f.t_s, c, v))
            })
            .collect();
        let course_near = |t: f64| -> Option<f64> {
            let i = vel.partition_point(|x| x.0 < t);
            let best = [i.checked_sub(1), Some(i)]
                .into_iter()
                .flatten()
                .filter_map(|k| vel.get(k))
                .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))?;
            ((best.0 - t).abs() <= 0.3 * cfg.half_window_s).then_some(best.1)
        };
        let mut epochs = Vec::new();
        for &(t, c, v) in &vel {
            if v < cfg.min_speed_mps {
                continue;
            }
            let (Some(c0), Some(c1)) = (
                course_near(t - cfg.half_window_s),
                course_near(t + cfg.half_window_s),
            ) else {
                continue;
            };
            if wrap_pi(c1 - c0).abs() > cfg.straight_deg.to_radians() {
                continue;
            }
            epochs.push((t + velocity_time_offset_s, c));
        }
        epochs.sort_by(|a, b| a.0.total_cmp(&b.0));
        CourseCheck {
            epochs,
            next: 0,
            last: None,
            diffs_deg: Vec::new(),
        }
    }

    /// Every solution, in time order: its time, yaw [rad] and mode.
    pub fn push(&mut self, t_s: f64, yaw_rad: f64, mode: Mode) {
        while let Some(&(te, course)) = self.epochs.get(self.next) {
            if te >= t_s {
                break;
            }
            if let Some((yaw, m)) = self.last {
                if m != Mode::Align {
                    self.diffs_deg.push(wrap_pi(yaw - course).to_degrees());
                }
            }
            self.next += 1;
        }
        self.last = Some((yaw_rad, mode));
    }

    pub fn finish(self) -> CourseReport {
        let mut signed = self.diffs_deg;
        if signed.is_empty() {
            return CourseReport::default();
        }
        let mut abs: Vec<f64> = signed.iter().map(|d| d.abs()).collect();
        signed.sort_by(f64::total_cmp);
        abs.sort_by(f64::total_cmp);
        let q = |v: &[f64], p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        CourseReport {
            epochs: abs.len(),
            median_abs_deg: q(&abs, 0.5),
            p95_abs_deg: q(&abs, 0.95),
            max_abs_deg: abs[abs.len() - 1],
            median_signed_deg: q(&signed, 0.5),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn fix(t: f64, course_deg: f64, speed: f64) -> GnssFix {
        let c = course_deg.to_radians();
        GnssFix {
            t_s: t,
            pos: None,
            v_n: Some(Vector3::new(speed * c.cos(), speed * c.sin(), 0.0)),
            std_pos_ned_m: None,
            std_v_n_mps: None,
        }
    }

    #[test]
    fn only_straight_fast_epochs_count_and_the_last_solution_before_each_is_compared() {
        // 4 Hz: straight at 30° for 5 s, then a turn, then slow.
        let mut fixes = Vec::new();
        for k in 0..20 {
            fixes.push(fix(k as f64 * 0.25, 30.0, 10.0));
        }
        for k in 20..40 {
            fixes.push(fix(k as f64 * 0.25, 30.0 + 5.0 * (k - 19) as f64, 10.0));
        }
        for k in 40..60 {
            fixes.push(fix(k as f64 * 0.25, 130.0, 2.0));
        }
        let mut c = CourseCheck::new(&fixes, -0.125, CourseCheckConfig::default());
        // Straight epochs with both ±1 s neighbours (within 0.3 s): t = 0.75 … 3.75 (13 of them; 4.0
        // sees the turn 1 s later).
        assert_eq!(c.epochs.len(), 13);
        for k in 0..1600 {
            let t = k as f64 * 0.01;
            let mode = if t < 2.0 { Mode::Align } else { Mode::Nav };
            c.push(t, 31f64.to_radians(), mode);
        }
        let r = c.finish();
        // Epochs at validity ≥ 2.0 s: 2.125 … 3.625 → 7, all 1° off.
        assert_eq!(r.epochs, 7);
        assert!((r.median_abs_deg - 1.0).abs() < 1e-9 && (r.median_signed_deg - 1.0).abs() < 1e-9);
    }
}
