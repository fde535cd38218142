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
                std_pos_ned_m: self.with_consider(s.std_pos_ned_m, &s.v_n),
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
            std_pos_ned_m: self.with_consider(std_pos, &nav.v_n),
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

    /// The filter's position σ with what it cannot know added (consider terms: the filter follows
    /// these errors, so against the truth they add to what it knows): the correlated GNSS error's
    /// variance, and while no time-offset state estimates it the unknown GNSS–IMU time offset, which
    /// puts every fix v·δt along the track (at 1 Hz GNSS with 0.1 s of untold latency the bank's 0.5 m
    /// σ against 3 m of error for its first 90 s). The mode's σ test keeps the filter's own σ.
    fn with_consider(&self, std_pos_ned_m: Vector3<f64>, v_n: &Vector3<f64>) -> Vector3<f64> {
        let c = self.gnss_correlated_var_ned_m2();
        let sd = self.untold_time_offset_sigma_s();
        std_pos_ned_m
            .zip_map(&c, |s, c| s * s + c)
            .zip_map(v_n, |s2, v| (s2 + (v * sd).powi(2)).sqrt())
    }

    /// The σ of the GNSS–IMU time offset that nothing in the filter carries [s]: 0 when the timing
    /// is taken as known (no time-offset state configured) or the state estimates it; else the
    /// state's prior σ, or less once the timing estimator's offset is applied (its σ plus what is
    /// not yet applied of it).
    fn untold_time_offset_sigma_s(&self) -> f64 {
        let c = &self.cfg.calib;
        if !(c.time_offset || c.time_offset_from_speed_mps.is_some()) {
            return 0.0;
        }
        if !matches!(self.phase, Phase::Aligning(_)) {
            return 0.0;
        }
        let est = self
            .timing
            .relative_offset()
            .map(|e| e.sigma_s + (e.value_s - self.latency_s - self.gnss_shift_s).abs());
        est.map_or(c.time_offset_sigma_s, |s| s.min(c.time_offset_sigma_s))
    }
}
