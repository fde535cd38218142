//! GNSS and zero-velocity updates of the engine: fixes onto the time line (future, stale and absurd
//! ones refused), the hand-over from alignment, the adaptive fading and measurement-noise scaling, and
//! divergence (agreeing rejected fixes) told from outliers. Innovations NED.

use super::super::adapt::Adapter;
use super::super::adapt::{GnssKind, Verdict};
use super::super::align::aligner::MonitorAction;
use super::super::eskf::{InitialSigma, MeasKind, RejectReason, SensorErrors, UpdateReport, idx};
use super::super::gnss::{GnssFix, check_position, check_sigma, check_velocity};
use super::super::mech::NavState;
use super::super::rotation::{euler_from_quat, quat_from_euler, wrap_pi};
use super::{Engine, EngineStats, Filter, PENDING_MAX, Phase, T_EPS, YawInit};
use nalgebra::Vector3;

impl Engine {
    /// Queues a GNSS fix; it is applied when the IMU reaches its time of validity.
    pub fn push_gnss(&mut self, raw_fix: &GnssFix) {
        self.stats.gnss_fixes += 1;
        if !raw_fix.t_s.is_finite() {
            self.stats.gnss_invalid += 1;
            return;
        }
        // Onto the IMU's time line.
        let fix = &GnssFix {
            t_s: raw_fix.t_s + self.latency_s + self.gnss_shift_s,
            ..*raw_fix
        };
        // A fix stamped far ahead of the IMU is a bad receiver time: refusing it keeps it from
        // making every later (good) fix look out of order.
        if let Some(t) = self.t_s {
            if fix.t_s > t + self.cfg.max_gnss_lead_s {
                self.stats.gnss_future += 1;
                self.report(UpdateReport::rejected(
                    MeasKind::GnssPosition,
                    fix.t_s,
                    3,
                    RejectReason::Future,
                ));
                return;
            }
        }
        // Duplicated or out-of-order epochs never reach the filter. (A last time that is itself far
        // ahead of the IMU came before the IMU started and cannot be trusted to order anything.)
        let last_ok = match (self.last_gnss_t, self.t_s) {
            (Some(last), Some(t)) if last > t + self.cfg.max_gnss_lead_s => None,
            (last, _) => last,
        };
        if let Some(last) = last_ok {
            if fix.t_s <= last + T_EPS {
                self.stats.gnss_stale += 1;
                self.report(UpdateReport::rejected(
                    MeasKind::GnssPosition,
                    fix.t_s,
                    3,
                    RejectReason::Stale,
                ));
                return;
            }
        }
        if let Some(t) = self.t_s {
            if fix.t_s < t - self.cfg.gnss.max_lag_s {
                self.stats.gnss_stale += 1;
                self.report(UpdateReport::rejected(
                    MeasKind::GnssPosition,
                    fix.t_s,
                    3,
                    RejectReason::Stale,
                ));
                return;
            }
        }
        // Nothing invalid reaches the time line (it would split an IMU interval for nothing).
        let Some(fix) = self.sanitize(fix) else {
            return;
        };
        // The timing estimator works on the receiver's own stamps.
        self.timing.push_gnss(
            raw_fix.t_s,
            fix.pos.map(|p| (p.lat_rad, p.lon_rad, p.alt_m)),
            fix.v_n.as_ref(),
            self.cfg.gnss.velocity_time_offset_s,
        );
        self.last_gnss_t = Some(fix.t_s);
        let off = self.velocity_time_offset_s();
        if let (true, Some(p), Some(v)) = (self.cfg.gnss.consider_correlated, &fix.pos, &fix.v_n) {
            let std_v = self.gnss_sigmas(&fix).1;
            self.gnss_corr.push(raw_fix.t_s, p, v, &std_v, off);
        }
        // Position and velocity each go to the time line at their own time of validity.
        if off != 0.0 && fix.v_n.is_some() {
            let vel = GnssFix {
                t_s: fix.t_s + off,
                pos: None,
                std_pos_ned_m: None,
                ..fix
            };
            if fix.pos.is_some() {
                self.enqueue(GnssFix {
                    v_n: None,
                    std_v_n_mps: None,
                    ..fix
                });
            }
            self.enqueue(vel);
        } else {
            self.enqueue(fix);
        }
    }

    /// Puts a (part of a) fix on the time line: applied now when the filter is already at or past it
    /// (within the allowed lag), queued in time order otherwise.
    fn enqueue(&mut self, fix: GnssFix) {
        if let Some(t) = self.t_s {
            if fix.t_s <= t + T_EPS {
                if fix.t_s < t - self.cfg.gnss.max_lag_s {
                    self.stats.gnss_stale += 1;
                    self.report(UpdateReport::rejected(
                        if fix.pos.is_some() {
                            MeasKind::GnssPosition
                        } else {
                            MeasKind::GnssVelocity
                        },
                        fix.t_s,
                        3,
                        RejectReason::Stale,
                    ));
                } else {
                    self.handle_gnss(&fix);
                }
                return;
            }
        }
        if self.pending.len() >= PENDING_MAX {
            self.pending.pop_front();
            self.stats.gnss_stale += 1;
        }
        let at = self.pending.partition_point(|f| f.t_s <= fix.t_s);
        self.pending.insert(at, fix);
    }

    fn gnss_sigmas(&self, fix: &GnssFix) -> (Vector3<f64>, Vector3<f64>) {
        let g = &self.cfg.gnss;
        let sp = fix
            .std_pos_ned_m
            .filter(|s| check_sigma(s).is_ok())
            .unwrap_or(g.default_std_pos_ned_m)
            .map(|v| (v * g.std_scale).max(g.min_std_pos_m));
        let sv = fix
            .std_v_n_mps
            .filter(|s| check_sigma(s).is_ok())
            .unwrap_or(g.default_std_v_n_mps)
            .map(|v| (v * g.std_scale).max(g.min_std_vel_mps));
        (sp, sv)
    }

    /// Drops the parts of a fix that are not physical, reporting them; `None` when nothing is left.
    fn sanitize(&mut self, raw_fix: &GnssFix) -> Option<GnssFix> {
        let mut fix = *raw_fix;
        if let Some(p) = &fix.pos {
            if check_position(p).is_err() {
                fix.pos = None;
                self.stats.gnss_invalid += 1;
                self.report(UpdateReport::rejected(
                    MeasKind::GnssPosition,
                    fix.t_s,
                    3,
                    RejectReason::Absurd,
                ));
            }
        }
        if let Some(v) = &fix.v_n {
            if check_velocity(v).is_err() {
                fix.v_n = None;
                self.stats.gnss_invalid += 1;
                self.report(UpdateReport::rejected(
                    MeasKind::GnssVelocity,
                    fix.t_s,
                    3,
                    RejectReason::Absurd,
                ));
            }
        }
        (fix.pos.is_some() || fix.v_n.is_some()).then_some(fix)
    }

    pub(super) fn handle_gnss(&mut self, fix: &GnssFix) {
        let fix = *fix;
        let (std_p, std_v) = self.gnss_sigmas(&fix);
        if let Some(v) = fix.v_n {
            self.last_vel = Some((fix.t_s, v, std_v));
        }
        // A velocity from at most half a second ago completes a position-only part of a fix.
        let recent_vel = self
            .last_vel
            .filter(|(t, _, _)| (fix.t_s - t).abs() <= 0.5)
            .map(|(_, v, s)| (v, s));
        let lever = self.cfg.gnss.lever_arm_b;
        let level_yaw = self.level_yaw();
        let tilt_sigma = self.start_tilt_sigma();
        let accel_sigma = self.accel_bias_sigma();
        let mut done: Vec<UpdateReport> = Vec::new();
        self.maybe_start_time_offset();
        if let Phase::Aligning(a) = &mut self.phase {
            if let Some(log) = self.bank_log.as_mut() {
                log.push_fix(&fix, &std_p, &std_v, self.gnss_shift_s);
            }
            let (reps, handover) = a.on_fix(&fix, &std_p, &std_v);
            done.extend(reps);
            if let Some(h) = handover {
                self.bank_log = None;
                let filter = self.start_from(h);
                let old = std::mem::replace(&mut self.phase, Phase::Running(filter));
                if let Phase::Aligning(a) = old {
                    self.monitor = a.into_monitor();
                }
                self.last_pos_accept_s = Some(fix.t_s);
            }
            for r in done {
                self.report(r);
            }
            self.last_fix = Some(fix);
            return;
        }
        match &mut self.phase {
            Phase::Levelling(_) | Phase::Aligning(_) => {}
            Phase::Heading { q_nb, bg_b } => {
                let Some(pos) = fix.pos else {
                    self.last_fix = Some(fix);
                    return;
                };
                let yaw = match level_yaw {
                    YawInit::Given { yaw_rad, sigma_rad } => Some((yaw_rad, sigma_rad)),
                    YawInit::GnssCourse {
                        min_speed_mps,
                        sigma_rad,
                    } => recent_vel
                        .map(|(v, _)| (v.y.atan2(v.x), (v.x * v.x + v.y * v.y).sqrt()))
                        .filter(|(_, speed)| *speed >= min_speed_mps)
                        .map(|(c, _)| (c, sigma_rad)),
                    YawInit::Unknown(_) => None,
                };
                if let Some((yaw, yaw_sigma)) = yaw {
                    let (roll, pitch, _) = euler_from_quat(q_nb);
                    let q = quat_from_euler(roll, pitch, yaw);
                    let l_n = q * lever;
                    let v_n = recent_vel.map(|(v, _)| v).unwrap_or_else(Vector3::zeros);
                    let nav = NavState {
                        t_s: fix.t_s,
                        pos: pos.offset_ned(&(-l_n)),
                        v_n,
                        q_nb: q,
                    };
                    let spec = &self.cfg.imu;
                    let tilt = tilt_sigma;
                    let pos_sigma = std_p.map(|s| s.max(self.cfg.init.pos_sigma_min_m));
                    let vel_sigma = if let Some((_, sv)) = recent_vel {
                        sv.map(|s| s.max(self.cfg.init.vel_sigma_mps))
                    } else {
                        Vector3::repeat(self.cfg.init.vel_sigma_mps.max(1.0))
                    };
                    let gb_sigma = self
                        .levelled_bias_sigma
                        .unwrap_or_else(|| Vector3::from(spec.initial_bias_sigma_axes().0));
                    // A given heading is no better than the spec's initial yaw misalignment.
                    let yaw_sigma = spec
                        .initial_axes
                        .map_or(yaw_sigma, |a| yaw_sigma.max(a.attitude_rad[2]));
                    let sigma = InitialSigma {
                        pos_ned_m: pos_sigma,
                        vel_ned_mps: vel_sigma,
                        att_rad: Vector3::new(tilt, tilt, yaw_sigma),
                        gyro_bias: gb_sigma,
                        accel_bias: accel_sigma,
                        gyro_scale: spec.gyro_scale_sigma,
                        accel_scale: spec.accel_scale_sigma,
                    };
                    let err = SensorErrors {
                        bg_b: *bg_b,
                        ..Default::default()
                    };
                    let filter = self.make_filter(nav, err, &sigma);
                    self.phase = Phase::Running(filter);
                    self.last_pos_accept_s = Some(fix.t_s);
                }
            }
            Phase::Running(filter) => {
                filter.flush_covariance();
                let yaw_before = euler_from_quat(&filter.nav().q_nb).2;
                let var_before = filter.heading_variance();
                let scales = self.adapter.scales();
                let std_p = std_p * scales.gnss_position.sqrt();
                let std_v = std_v * scales.gnss_velocity.sqrt();
                if self.cfg.gnss.use_position {
                    if let Some(pos) = &fix.pos {
                        let r = adaptive_update(
                            filter,
                            &mut self.adapter,
                            &mut self.stats,
                            &mut done,
                            GnssKind::Position,
                            fix.t_s,
                            (&lever, std_p.norm_squared()),
                            |f| f.update_position(pos, &std_p, &lever),
                        );
                        if r.accepted {
                            self.adapter.on_accepted(GnssKind::Position);
                            self.stats.pos_accepted += 1;
                            self.last_pos_accept_s = Some(fix.t_s);
                            self.first_pos_reject_s = None;
                            self.degraded_until_fix = false;
                        } else {
                            self.stats.pos_rejected += 1;
                            let first = *self.first_pos_reject_s.get_or_insert(fix.t_s);
                            if fix.t_s - first >= self.cfg.reset_after_s {
                                // Inflation did not bring the filter back: trust GNSS, and admit that
                                // attitude and biases are uncertain too.
                                filter.inflate_covariance(100.0);
                                let v = fix.v_n.as_ref().map(|v| (v, &std_v));
                                filter.reset_pos_vel(pos, &std_p, v, &lever);
                                self.stats.resets += 1;
                                self.first_pos_reject_s = None;
                                self.last_pos_accept_s = Some(fix.t_s);
                            }
                        }
                        done.push(r);
                    }
                }
                if self.cfg.gnss.use_velocity {
                    if let Some(v) = &fix.v_n {
                        let r = adaptive_update(
                            filter,
                            &mut self.adapter,
                            &mut self.stats,
                            &mut done,
                            GnssKind::Velocity,
                            fix.t_s,
                            (&lever, std_v.norm_squared()),
                            |f| f.update_velocity(v, &std_v, &lever),
                        );
                        if r.accepted {
                            self.adapter.on_accepted(GnssKind::Velocity);
                            self.stats.vel_accepted += 1;
                            if !self.cfg.gnss.use_position {
                                self.last_pos_accept_s = Some(fix.t_s);
                                self.degraded_until_fix = false;
                            }
                        } else {
                            self.stats.vel_rejected += 1;
                        }
                        if let Some(m) = self.monitor.as_mut() {
                            let lat = filter.nav().pos.lat_rad;
                            let (_, _, yaw) = euler_from_quat(&filter.nav().q_nb);
                            // Aided: this epoch's (or a very recent) position fix was accepted.
                            let aided = self
                                .last_pos_accept_s
                                .is_some_and(|t| fix.t_s - t <= self.cfg.coast_after_s);
                            match m.on_velocity(
                                fix.t_s,
                                v,
                                &std_v,
                                lat,
                                yaw,
                                filter.heading_variance(),
                                r.accepted,
                                aided,
                            ) {
                                MonitorAction::None | MonitorAction::Distrust => {}
                                MonitorAction::ResetHeading { yaw_rad, var_rad2 } => {
                                    filter.reset_heading(yaw_rad, var_rad2)
                                }
                            }
                        }
                        done.push(r);
                    }
                }
                // The heading audit: a net correction the heading's σ did not allow means the
                // gyro (whose errors a straight flight leaves unobserved) is worse than the
                // filter's model; the model is rebuilt with the new scale below.
                let yaw_after = euler_from_quat(&filter.nav().q_nb).2;
                self.adapter.on_heading_correction(
                    fix.t_s,
                    wrap_pi(yaw_after - yaw_before),
                    var_before,
                    filter.heading_variance(),
                );
                if let Some(var) = self.adapter.take_heading_bias_floor() {
                    // The vertical in the body frame: the gyro axis whose bias drifts the heading.
                    let up_b = filter.nav().q_nb.inverse() * Vector3::z();
                    filter.floor_block_variance_along(idx::BG, &up_b, var);
                    self.stats.heading_bias_floors += 1;
                }
                let heading_scale = self.adapter.scales().heading;
                self.stats.max_heading_scale = self.stats.max_heading_scale.max(heading_scale);
                self.stats.heading_audits = self.adapter.heading_audits;
            }
        }
        self.model_dirty = true;
        self.stats.outliers = self.adapter.outliers;
        let sc = self.adapter.scales();
        self.stats.max_gnss_pos_scale = self.stats.max_gnss_pos_scale.max(sc.gnss_position);
        self.stats.max_gnss_vel_scale = self.stats.max_gnss_vel_scale.max(sc.gnss_velocity);
        for r in done {
            self.report(r);
        }
        self.last_fix = Some(fix);
    }

    pub(super) fn maybe_zupt(&mut self, t_s: f64) {
        let z = self.cfg.zupt;
        if !z.enabled || t_s - self.last_zupt_s < z.period_s || !self.still.full() {
            return;
        }
        let Phase::Running(filter) = &mut self.phase else {
            return;
        };
        let (fstd, w) = self.still.stats();
        let w = w - filter.sensor().bg_b;
        if fstd < z.max_accel_std_mps2 && w.norm() < z.max_gyro_radps {
            let r = filter.update_zero_velocity(z.std_mps);
            if r.accepted {
                self.stats.zupt_accepted += 1;
            } else {
                self.stats.zupt_rejected += 1;
            }
            self.report(r);
            self.last_zupt_s = t_s;
        }
    }

    /// The non-holonomic constraint, once the heading is known and the vehicle moves: its σ grows with
    /// the body rate, for the constrained point's uncertain place.
    pub(super) fn maybe_nhc(&mut self, t_s: f64) {
        let c = self.cfg.nhc;
        if !c.enabled || t_s - self.last_nhc_s < c.period_s {
            return;
        }
        let Phase::Running(filter) = &mut self.phase else {
            return;
        };
        if filter.nav().v_n.norm() < c.min_speed_mps {
            return;
        }
        let turn = filter.omega_ib_b().norm() * c.point_uncertainty_m;
        let std = nalgebra::Vector2::new(c.std_mps[0].hypot(turn), c.std_mps[1].hypot(turn));
        let r = filter.update_nonholonomic(&c.point_b_m, &std);
        if r.accepted {
            self.stats.nhc_accepted += 1;
        } else {
            self.stats.nhc_rejected += 1;
        }
        self.report(r);
        self.last_nhc_s = t_s;
    }
}

/// One GNSS position or velocity update with the adaptation around it: the fading factor before it
/// (an overconfident, drifting filter), the NIS statistics after it, and — when consecutive rejected
/// fixes agree with each other and not with the filter — the covariance inflated so that the fix
/// passes, and the update done again. `lever_r` is the lever arm and tr R. The final report is returned;
/// a report superseded by the retry goes to `done`.
#[allow(clippy::too_many_arguments)]
fn adaptive_update(
    filter: &mut Filter,
    adapter: &mut Adapter,
    stats: &mut EngineStats,
    done: &mut Vec<UpdateReport>,
    kind: GnssKind,
    t_s: f64,
    lever_r: (&Vector3<f64>, f64),
    update: impl Fn(&mut Filter) -> UpdateReport,
) -> UpdateReport {
    let (lever, tr_r) = lever_r;
    let velocity = kind == GnssKind::Velocity;
    adapter.on_time(kind, t_s);
    let lambda = adapter.fading(kind, filter.gnss_hph_trace(lever, velocity), tr_r);
    if lambda > 1.0 {
        filter.inflate_covariance(lambda);
        stats.fadings += 1;
        stats.max_fading = stats.max_fading.max(lambda);
    }
    let mut r = update(filter);
    adapter.on_update(
        kind,
        r.nis,
        r.dim,
        filter.gate_threshold(3),
        &Vector3::from(r.innovation),
        &normalized_innovation(&r),
    );
    if !r.accepted && r.reason == Some(RejectReason::Gate) {
        let innov = Vector3::from(r.innovation);
        let sigma = Vector3::from(r.innovation_std).norm();
        if adapter.on_rejected(kind, t_s, &innov, sigma) == Verdict::Diverged {
            filter.inflate_covariance(divergence_inflation(&r));
            stats.divergences += 1;
            done.push(r);
            r = update(filter);
        }
    }
    r
}

/// The innovation divided by its σ, per component.
fn normalized_innovation(r: &UpdateReport) -> Vector3<f64> {
    Vector3::from_fn(|i, _| {
        if i < r.dim && r.innovation_std[i] > 0.0 {
            r.innovation[i] / r.innovation_std[i]
        } else {
            0.0
        }
    })
}

/// How much to inflate the covariance on divergence: enough that the rejected innovation would have
/// been at a quarter of the gate (bounded).
fn divergence_inflation(r: &UpdateReport) -> f64 {
    (4.0 * r.test_ratio).clamp(2.0, 1e6)
}
