//! The engine's published solution: the navigation state in whichever phase the engine is (levelling,
//! heading, aligning, running) with its σ, mode and sensor errors. Position geodetic, velocity NED,
//! attitude body FRD → NED.

use super::*;

impl Engine {
    /// The current solution, once navigating.
    pub fn solution(&self) -> Option<Solution> {
        if let Phase::Aligning(a) = &self.phase {
            let s = a.snapshot()?;
            return Some(Solution {
                t_s: s.t_s - self.latency_s,
                mode: Mode::Align,
                pos: s.pos,
                v_n: s.v_n,
                q_nb: s.q_nb,
                omega_ib_b: self
                    .last_raw
                    .map(|r| r.omega_b() - s.sensor.bg_b)
                    .unwrap_or_else(Vector3::zeros),
                std_pos_ned_m: self.with_correlated(s.std_pos_ned_m),
                std_v_n_mps: s.std_v_n_mps,
                std_euler_rad: s.std_euler_rad,
                sensor: s.sensor,
                gsf: a.gsf_yaw(),
                noise: self.adapter.scales(),
                filter_step: None,
                calib: None,
            });
        }
        let Phase::Running(f) = &self.phase else {
            return None;
        };
        let nav = f.nav();
        let std = f.std();
        let std_pos = std.pos_ned_m;
        let since = self
            .last_pos_accept_s
            .map(|t| nav.t_s - t)
            .unwrap_or(f64::INFINITY);
        let horiz = (std_pos.x * std_pos.x + std_pos.y * std_pos.y).sqrt();
        let realigning = self.monitor.as_ref().is_some_and(|m| m.realigning());
        let mut std_euler = std.euler_rad;
        if realigning {
            // Distrusted: publish the larger of the two estimators' σ.
            if let Some(m) = &self.monitor {
                std_euler.z = std_euler.z.max(m.gsf_yaw().var_rad2.sqrt());
            }
        }
        let mode = if realigning {
            Mode::Align
        } else if self.degraded_until_fix
            || since > self.cfg.degraded_after_s
            || horiz > self.cfg.degraded_std_m
        {
            Mode::Degraded
        } else if since > self.cfg.coast_after_s {
            Mode::Coast
        } else {
            Mode::Nav
        };
        Some(Solution {
            t_s: nav.t_s - self.latency_s,
            mode,
            pos: nav.pos,
            v_n: nav.v_n,
            q_nb: nav.q_nb,
            omega_ib_b: f.omega_ib_b(),
            std_pos_ned_m: self.with_correlated(std_pos),
            std_v_n_mps: std.vel_ned_mps,
            std_euler_rad: std_euler,
            sensor: *f.sensor(),
            gsf: self.monitor.as_ref().map(|m| m.gsf_yaw()),
            noise: self.adapter.scales(),
            filter_step: f.smoother_step().map(|k| (self.smoothed.len() as u32, k)),
            calib: f.calibration_std().map(|(s_dt, s_l)| CalibEstimate {
                time_offset_s: f.sensor().gnss_dt_s,
                std_time_offset_s: s_dt,
                lever_arm_b: self.cfg.gnss.lever_arm_b + f.sensor().dlever_b,
                std_lever_arm_m: s_l,
            }),
        })
    }

    /// The filter's position σ with the correlated GNSS error's variance added (a consider term:
    /// the filter follows that error, so against the truth it adds to what the filter knows). The
    /// mode's σ test keeps the filter's own σ.
    fn with_correlated(&self, std_pos_ned_m: Vector3<f64>) -> Vector3<f64> {
        let c = self.gnss_correlated_var_ned_m2();
        std_pos_ned_m.zip_map(&c, |s, c| (s * s + c).sqrt())
    }
}
