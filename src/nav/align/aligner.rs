//! Alignment orchestration: runs the chosen method from the end of levelling until the heading is
//! known, decides the hand-over to the main filter, and afterwards keeps the GSF bank running as an
//! independent monitor of the main filter's heading.
//!
//! **Hand-over criterion (GSF).** The composite σ of the bank must stay below `handover_std` without
//! interruption for `handover_hold_s`, and the composite yaw must not move by more than
//! `handover_max_drift` over that hold relative to the heading change the gyros measured (a vehicle
//! may turn during the hold; the estimate must not jump). A bank that converges falsely (PX4's known failure: a wrong
//! hypothesis wins within a second at an acceleration sign change) shows either a σ that rises again or
//! a yaw that jumps, and is not handed over. The main filter then starts with the bank's yaw, its tilt
//! from the winning AHRS (σ: the configured tilt σ combined with that AHRS' measured tilt
//! disagreement), and a heading σ of `handover_sigma_scale` × the composite σ.
//!
//! **Monitoring after hand-over.** The bank keeps running, with the main filter's gyro bias. While the
//! main filter is being aided (not coasting through, or recovering from, a GNSS gap) the node falls
//! back to `align` when (a) the bank is confident and disagrees with the main filter by more than
//! `disagree` (and 3σ of both) for `disagree_hold_s`; (b) the main filter's GNSS velocity updates are
//! rejected `vel_reject_streak` times in a row; or (c) its heading and the GNSS course differ by more
//! than `sideslip_max` for `sideslip_hold_s` at speed (no aircraft crabs beyond that). In (b) and (c)
//! the bank is spread again for a fresh opinion. Falling back changes what is published — mode
//! `align`, and a heading σ that is the larger of the main filter's and the bank's — not the main
//! filter. It ends when the bank has been confident for `handover_hold_s`: if the main heading then
//! lies beyond 3σ of both from the bank's it is replaced by the bank's (the only case in which the bank
//! overwrites the main filter), otherwise it is kept. The bank's simple AHRS is the weaker estimator
//! once the main filter has converged; it decides only when the two are irreconcilable.
//!
//! **Sin/cos baseline.** Hands over when it reaches its small-angle mode (see [`super::sincos`]); no
//! monitor (it is the seed's method as it was).

use super::gsf::{GsfBank, GsfConfig, GsfYaw};
use super::sincos::{SinCosAligner, SinCosConfig, SmallAngleStart};
use crate::nav::earth::Geodetic;
use crate::nav::eskf::{InitialSigma, ProcessModel, SensorErrors, UpdateReport};
use crate::nav::gnss::GnssFix;
use crate::nav::mech::{ImuIncrement, NavState};
use crate::nav::rotation::{euler_from_quat, quat_from_euler, quat_from_rotvec, wrap_pi};
use nalgebra::{UnitQuaternion, Vector3};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlignMethod {
    /// The Gaussian-sum bank (default).
    Gsf,
    /// The seed's sin/cos large-heading filter (baseline).
    SinCos,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitorConfig {
    pub enabled: bool,
    pub disagree_rad: f64,
    pub disagree_hold_s: f64,
    pub sideslip_max_rad: f64,
    pub sideslip_min_speed_mps: f64,
    pub sideslip_hold_s: f64,
    pub vel_reject_streak: u32,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        MonitorConfig {
            enabled: true,
            disagree_rad: 10f64.to_radians(),
            disagree_hold_s: 3.0,
            sideslip_max_rad: 60f64.to_radians(),
            sideslip_min_speed_mps: 5.0,
            sideslip_hold_s: 10.0,
            vel_reject_streak: 5,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignConfig {
    pub method: AlignMethod,
    pub gsf: GsfConfig,
    pub sincos: SinCosConfig,
    /// Centre of the hypothesis spread / the sin/cos filter's first guess [rad] (any value: the
    /// heading is unknown).
    pub yaw_guess_rad: f64,
    pub handover_std_rad: f64,
    pub handover_hold_s: f64,
    pub handover_max_drift_rad: f64,
    pub handover_sigma_scale: f64,
    /// Tilt σ the main filter starts with after an AHRS hand-over [rad].
    pub tilt_sigma_rad: f64,
    pub monitor: MonitorConfig,
}

impl Default for AlignConfig {
    fn default() -> Self {
        AlignConfig {
            method: AlignMethod::Gsf,
            gsf: GsfConfig::default(),
            sincos: SinCosConfig::default(),
            yaw_guess_rad: 0.0,
            handover_std_rad: 3f64.to_radians(),
            handover_hold_s: 2.0,
            handover_max_drift_rad: 2f64.to_radians(),
            handover_sigma_scale: 1.5,
            tilt_sigma_rad: 1f64.to_radians(),
            monitor: MonitorConfig::default(),
        }
    }
}

/// What the main filter starts from.
// Made once per hand-over and consumed at once: its size does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Handover {
    /// From the GSF: a state and its initial σ.
    Sigma {
        nav: NavState,
        err: SensorErrors,
        sigma: InitialSigma,
    },
    /// From the sin/cos filter: a state and its full 15-state covariance.
    Covariance(Box<SmallAngleStart>),
}

/// The align-mode solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignSnapshot {
    pub t_s: f64,
    pub pos: Geodetic,
    pub v_n: Vector3<f64>,
    pub q_nb: UnitQuaternion<f64>,
    pub std_pos_ned_m: Vector3<f64>,
    pub std_v_n_mps: Vector3<f64>,
    pub std_euler_rad: Vector3<f64>,
    pub sensor: SensorErrors,
}

/// Context the aligner needs from the engine.
#[derive(Debug, Clone, Copy)]
pub struct AlignContext {
    pub lever_arm_b: Vector3<f64>,
    pub model: ProcessModel,
    /// Per body axis [rad/s].
    pub gyro_bias_sigma: Vector3<f64>,
    pub accel_bias_sigma: Vector3<f64>,
    pub gyro_scale_sigma: f64,
    pub accel_scale_sigma: f64,
    pub tilt_sigma_rad: f64,
    pub vel_sigma_min_mps: f64,
    pub pos_sigma_min_m: f64,
    pub cov_interval_s: f64,
    pub gate: f64,
}

#[derive(Debug, Clone)]
enum State {
    Gsf {
        bank: Box<GsfBank>,
        /// (start time, yaw at start) of the current run below the hand-over σ.
        hold: Option<(f64, f64)>,
    },
    SinCos {
        /// Gyro-propagated levelled attitude until the first GNSS position starts the filter.
        q_nb: UnitQuaternion<f64>,
        filter: Option<Box<SinCosAligner>>,
    },
}

#[derive(Debug, Clone)]
pub struct Aligner {
    cfg: AlignConfig,
    ctx: AlignContext,
    bias_b: Vector3<f64>,
    state: State,
    t_s: f64,
    last_pos: Option<(f64, Geodetic, Vector3<f64>)>,
    last_vel: Option<(f64, Vector3<f64>, Vector3<f64>)>,
}

impl Aligner {
    pub fn new(
        cfg: AlignConfig,
        ctx: AlignContext,
        q_level: &UnitQuaternion<f64>,
        gyro_bias_b: &Vector3<f64>,
        lat_rad: f64,
        t_s: f64,
    ) -> Self {
        let state = match cfg.method {
            AlignMethod::Gsf => State::Gsf {
                bank: Box::new(GsfBank::new(
                    cfg.gsf,
                    q_level,
                    gyro_bias_b,
                    cfg.yaw_guess_rad,
                    lat_rad,
                )),
                hold: None,
            },
            AlignMethod::SinCos => State::SinCos {
                q_nb: *q_level,
                filter: None,
            },
        };
        Aligner {
            cfg,
            ctx,
            bias_b: *gyro_bias_b,
            state,
            t_s,
            last_pos: None,
            last_vel: None,
        }
    }

    pub fn gsf_yaw(&self) -> Option<GsfYaw> {
        match &self.state {
            State::Gsf { bank, .. } => Some(bank.yaw()),
            State::SinCos { .. } => None,
        }
    }

    /// The attitude the aligner holds (the bank's composite, with its best hypothesis' tilt): its
    /// tilt is good before its heading is.
    pub fn attitude(&self) -> UnitQuaternion<f64> {
        match &self.state {
            State::Gsf { bank, .. } => bank.attitude().0,
            State::SinCos { q_nb, filter } => filter.as_ref().map_or(*q_nb, |f| f.nav_ned().q_nb),
        }
    }

    /// The white noise measured on the IMU stream (see [`GsfBank::set_noise_floor`]).
    pub fn set_noise_floor(&mut self, q_accel_h: f64, q_gyro: f64) {
        if let State::Gsf { bank, .. } = &mut self.state {
            bank.set_noise_floor(q_accel_h, q_gyro);
        }
    }

    pub fn predict(&mut self, raw: &ImuIncrement) {
        self.t_s = raw.t_s;
        match &mut self.state {
            State::Gsf { bank, .. } => bank.predict(raw),
            State::SinCos { q_nb, filter } => match filter {
                Some(f) => f.predict(raw),
                None => {
                    *q_nb *= quat_from_rotvec(&(raw.dtheta_b - self.bias_b * raw.dt_s));
                }
            },
        }
    }

    /// Feeds one (part of a) GNSS fix with its σ; returns the update reports and, once aligned, the
    /// main filter's start.
    pub fn on_fix(
        &mut self,
        fix: &GnssFix,
        std_pos: &Vector3<f64>,
        std_vel: &Vector3<f64>,
    ) -> (Vec<UpdateReport>, Option<Handover>) {
        if let Some(p) = fix.pos {
            self.last_pos = Some((fix.t_s, p, *std_pos));
        }
        if let Some(v) = fix.v_n {
            self.last_vel = Some((fix.t_s, v, *std_vel));
        }
        let lat = self.last_pos.map(|(_, p, _)| p.lat_rad).unwrap_or(0.0);
        let mut reports = Vec::new();
        let cfg = self.cfg;
        match &mut self.state {
            State::Gsf { bank, hold } => {
                let Some(v) = fix.v_n else {
                    return (reports, None);
                };
                let std_h = (0.5 * (std_vel.x.powi(2) + std_vel.y.powi(2))).sqrt();
                if !bank.update(fix.t_s, &v, std_h, lat) {
                    *hold = None;
                    return (reports, None);
                }
                let y = bank.yaw();
                let offset = bank.yaw_offset();
                if y.var_rad2.sqrt() < cfg.handover_std_rad {
                    match *hold {
                        None => *hold = Some((fix.t_s, offset)),
                        Some((t0, off0)) => {
                            if wrap_pi(offset - off0).abs() > cfg.handover_max_drift_rad {
                                // It moved: a convergence that is still settling (or a false one).
                                *hold = Some((fix.t_s, offset));
                            } else if fix.t_s - t0 >= cfg.handover_hold_s {
                                if let Some(h) = self.gsf_handover() {
                                    return (reports, Some(h));
                                }
                            }
                        }
                    }
                } else {
                    *hold = None;
                }
                (reports, None)
            }
            State::SinCos { q_nb, filter } => {
                if filter.is_none() {
                    let Some(p) = fix.pos else {
                        return (reports, None);
                    };
                    let v = self
                        .last_vel
                        .map(|(_, v, _)| v)
                        .unwrap_or_else(Vector3::zeros);
                    let sigma = InitialSigma {
                        pos_ned_m: std_pos.map(|s| s.max(self.ctx.pos_sigma_min_m)),
                        vel_ned_mps: if self.last_vel.is_some() {
                            std_vel.map(|s| s.max(self.ctx.vel_sigma_min_mps))
                        } else {
                            Vector3::repeat(1.0)
                        },
                        att_rad: Vector3::repeat(self.ctx.tilt_sigma_rad),
                        gyro_bias: self.ctx.gyro_bias_sigma,
                        accel_bias: self.ctx.accel_bias_sigma,
                        gyro_scale: 0.0,
                        accel_scale: 0.0,
                    };
                    let l_n = *q_nb * self.ctx.lever_arm_b;
                    *filter = Some(Box::new(SinCosAligner::new(
                        cfg.sincos,
                        fix.t_s,
                        p.offset_ned(&(-l_n)),
                        v,
                        q_nb,
                        cfg.yaw_guess_rad,
                        SensorErrors {
                            bg_b: self.bias_b,
                            ..Default::default()
                        },
                        &sigma,
                        self.ctx.model,
                        self.ctx.cov_interval_s,
                        self.ctx.gate,
                    )));
                    return (reports, None);
                }
                let f = filter.as_mut().expect("started");
                let vel = fix.v_n.as_ref().map(|v| (v, std_vel));
                reports = f.update(fix.pos.as_ref(), std_pos, vel, &self.ctx.lever_arm_b);
                let h = f
                    .small_angle_start()
                    .map(|s| Handover::Covariance(Box::new(s)));
                (reports, h)
            }
        }
    }

    fn gsf_handover(&self) -> Option<Handover> {
        let State::Gsf { bank, .. } = &self.state else {
            return None;
        };
        let (t_p, pos, std_p) = self.last_pos?;
        let (t_v, v, std_v) = self.last_vel?;
        // The bank's AHRS learned their gyro bias with a crude complementary gain (it absorbs tilt
        // errors during accelerations); the main filter starts from the levelling bias its covariance
        // describes.
        let (q, _) = bank.attitude();
        let bg = self.bias_b;
        let y = bank.yaw();
        // The position of the latest fix, carried to the current time with the latest velocity.
        let t = self.t_s;
        let ant = pos.offset_ned(&(v * (t - t_p)));
        let l_n = q * self.ctx.lever_arm_b;
        // The AHRS tilt is as good as its measured disagreement with the accelerometer says.
        let tilt = (self.ctx.tilt_sigma_rad.max(self.cfg.tilt_sigma_rad).powi(2)
            + y.tilt_rms_rad.powi(2))
        .sqrt();
        let _ = t_v;
        Some(Handover::Sigma {
            nav: NavState {
                t_s: t,
                pos: ant.offset_ned(&(-l_n)),
                v_n: v,
                q_nb: q,
            },
            err: SensorErrors {
                bg_b: bg,
                ..Default::default()
            },
            sigma: InitialSigma {
                pos_ned_m: std_p.map(|s| s.max(self.ctx.pos_sigma_min_m)),
                vel_ned_mps: std_v.map(|s| s.max(self.ctx.vel_sigma_min_mps)),
                att_rad: Vector3::new(
                    tilt,
                    tilt,
                    self.cfg.handover_sigma_scale * y.var_rad2.sqrt(),
                ),
                gyro_bias: self.ctx.gyro_bias_sigma,
                accel_bias: self.ctx.accel_bias_sigma,
                gyro_scale: self.ctx.gyro_scale_sigma,
                accel_scale: self.ctx.accel_scale_sigma,
            },
        })
    }

    /// The align-mode solution, once a GNSS position has been seen.
    pub fn snapshot(&self) -> Option<AlignSnapshot> {
        match &self.state {
            State::Gsf { bank, .. } => {
                let (t_p, pos, std_p) = self.last_pos?;
                let (v, std_v) = self
                    .last_vel
                    .map(|(_, v, s)| (v, s))
                    .unwrap_or((Vector3::zeros(), Vector3::repeat(5.0)));
                let (q, bg) = bank.attitude();
                let y = bank.yaw();
                let dt = self.t_s - t_p;
                Some(AlignSnapshot {
                    t_s: self.t_s,
                    pos: pos.offset_ned(&(v * dt - q * self.ctx.lever_arm_b)),
                    v_n: v,
                    q_nb: q,
                    std_pos_ned_m: std_p + std_v * dt.abs(),
                    std_v_n_mps: std_v,
                    // The σ the main filter will start with: the composite σ knows nothing of
                    // the simple AHRS' tilt errors or of the hypotheses' own model errors, which
                    // is why the hand-over scales it; publishing the same keeps the σ continuous
                    // across the hand-over (it jumped by 1.5× there) and honest before it.
                    std_euler_rad: Vector3::new(
                        self.cfg.tilt_sigma_rad,
                        self.cfg.tilt_sigma_rad,
                        self.cfg.handover_sigma_scale * y.var_rad2.sqrt(),
                    ),
                    sensor: SensorErrors {
                        bg_b: bg,
                        ..Default::default()
                    },
                })
            }
            State::SinCos { q_nb, filter } => match filter {
                Some(f) => {
                    let nav = f.nav_ned();
                    let tilt = self.ctx.tilt_sigma_rad;
                    Some(AlignSnapshot {
                        t_s: nav.t_s,
                        pos: nav.pos,
                        v_n: nav.v_n,
                        q_nb: nav.q_nb,
                        std_pos_ned_m: f.pos_std(),
                        std_v_n_mps: self
                            .last_vel
                            .map(|(_, _, s)| s)
                            .unwrap_or(Vector3::repeat(1.0)),
                        std_euler_rad: Vector3::new(tilt, tilt, f.yaw_std()),
                        sensor: *f.sensor(),
                    })
                }
                None => {
                    let (_, pos, std_p) = self.last_pos?;
                    let (r, p, _) = euler_from_quat(q_nb);
                    Some(AlignSnapshot {
                        t_s: self.t_s,
                        pos,
                        v_n: Vector3::zeros(),
                        q_nb: quat_from_euler(r, p, self.cfg.yaw_guess_rad),
                        std_pos_ned_m: std_p,
                        std_v_n_mps: Vector3::repeat(1.0),
                        std_euler_rad: Vector3::new(
                            self.ctx.tilt_sigma_rad,
                            self.ctx.tilt_sigma_rad,
                            std::f64::consts::PI / 3f64.sqrt(),
                        ),
                        sensor: SensorErrors {
                            bg_b: self.bias_b,
                            ..Default::default()
                        },
                    })
                }
            },
        }
    }

    /// After a GSF hand-over: the bank, as a monitor of the main filter.
    pub fn into_monitor(self) -> Option<Monitor> {
        match self.state {
            State::Gsf { bank, .. } if self.cfg.monitor.enabled => Some(Monitor {
                cfg: self.cfg,
                bank,
                disagree_since: None,
                sideslip_since: None,
                vel_rejects: 0,
                realign: None,
                stats: MonitorStats::default(),
            }),
            _ => None,
        }
    }
}

/// What the monitor asks the engine to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MonitorAction {
    None,
    /// Replace the main filter's heading (and its variance) by the bank's.
    ResetHeading {
        yaw_rad: f64,
        var_rad2: f64,
    },
    /// The heading is distrusted from now on (the published mode and σ change; the filter does not).
    Distrust,
}

#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct MonitorStats {
    pub heading_resets: u64,
    pub distrust_events: u64,
    pub realigned: u64,
}

#[derive(Debug, Clone, Copy)]
struct Realign {
    /// The main filter's own updates failed (b, c), rather than only the bank disagreeing (a).
    main_failing: bool,
    hold: Option<(f64, f64)>,
}

/// The GSF bank watching the main filter's heading after hand-over.
#[derive(Debug, Clone)]
pub struct Monitor {
    cfg: AlignConfig,
    bank: Box<GsfBank>,
    disagree_since: Option<f64>,
    sideslip_since: Option<f64>,
    vel_rejects: u32,
    /// Since when the heading is distrusted, whether the main filter itself gave the evidence, and
    /// the start of the bank's current confident hold.
    realign: Option<Realign>,
    pub stats: MonitorStats,
}

impl Monitor {
    /// The white noise measured on the IMU stream (see [`GsfBank::set_noise_floor`]).
    pub fn set_noise_floor(&mut self, q_accel_h: f64, q_gyro: f64) {
        self.bank.set_noise_floor(q_accel_h, q_gyro);
    }

    /// Propagates the bank, with the main filter's current gyro bias.
    pub fn predict(&mut self, raw: &ImuIncrement, main_gyro_bias_b: &Vector3<f64>) {
        self.bank.set_gyro_bias(main_gyro_bias_b);
        self.bank.predict(raw);
    }

    pub fn gsf_yaw(&self) -> GsfYaw {
        self.bank.yaw()
    }

    /// Whether the heading is currently distrusted (the node reports `align`).
    pub fn realigning(&self) -> bool {
        self.realign.is_some()
    }

    /// One GNSS velocity: updates the bank and checks the main filter's heading.
    #[allow(clippy::too_many_arguments)]
    pub fn on_velocity(
        &mut self,
        t_s: f64,
        v_n: &Vector3<f64>,
        std_vel: &Vector3<f64>,
        lat_rad: f64,
        main_yaw: f64,
        main_yaw_var: f64,
        main_vel_accepted: bool,
        aided: bool,
    ) -> MonitorAction {
        let std_h = (0.5 * (std_vel.x.powi(2) + std_vel.y.powi(2))).sqrt();
        if !self.bank.update(t_s, v_n, std_h, lat_rad) {
            return MonitorAction::None;
        }
        let y = self.bank.yaw();
        let offset = self.bank.yaw_offset();
        let m = self.cfg.monitor;
        let confident = y.var_rad2.sqrt() < self.cfg.handover_std_rad;
        let diff = wrap_pi(main_yaw - y.yaw_rad);
        let combined = (main_yaw_var + y.var_rad2).sqrt();

        if let Some(ra) = &mut self.realign {
            // Distrusted: wait for the bank's sustained convergence, then take or keep the heading.
            if confident {
                match ra.hold {
                    None => ra.hold = Some((t_s, offset)),
                    Some((t0, off0)) => {
                        if wrap_pi(offset - off0).abs() > self.cfg.handover_max_drift_rad {
                            ra.hold = Some((t_s, offset));
                        } else if t_s - t0 >= self.cfg.handover_hold_s {
                            let main_failing = ra.main_failing;
                            self.realign = None;
                            self.vel_rejects = 0;
                            self.disagree_since = None;
                            self.sideslip_since = None;
                            self.stats.realigned += 1;
                            if !main_failing {
                                // Only the bank disagreed while the main filter's updates passed:
                                // keep the main heading, and ask the bank again from scratch.
                                self.bank.respread(main_yaw);
                            } else if diff.abs() > 3.0 * combined {
                                self.stats.heading_resets += 1;
                                return MonitorAction::ResetHeading {
                                    yaw_rad: y.yaw_rad,
                                    var_rad2: self.cfg.handover_sigma_scale.powi(2) * y.var_rad2,
                                };
                            }
                        }
                    }
                }
            } else {
                ra.hold = None;
            }
            return MonitorAction::None;
        }

        if !aided {
            // Coasting or recovering from a GNSS gap: rejections and disagreements there say nothing
            // about the heading.
            self.vel_rejects = 0;
            self.disagree_since = None;
            self.sideslip_since = None;
            return MonitorAction::None;
        }
        // (a) a confident bank that disagrees: distrust, let the evidence decide.
        if confident && diff.abs() > m.disagree_rad.max(3.0 * combined) {
            let since = *self.disagree_since.get_or_insert(t_s);
            if t_s - since >= m.disagree_hold_s {
                self.disagree_since = None;
                self.stats.distrust_events += 1;
                self.realign = Some(Realign {
                    main_failing: false,
                    hold: None,
                });
                return MonitorAction::Distrust;
            }
        } else {
            self.disagree_since = None;
        }
        // (b) velocity updates failing in a row.
        self.vel_rejects = if main_vel_accepted {
            0
        } else {
            self.vel_rejects + 1
        };
        // (c) heading against course, at speed.
        let speed = (v_n.x * v_n.x + v_n.y * v_n.y).sqrt();
        let slip = wrap_pi(main_yaw - v_n.y.atan2(v_n.x)).abs();
        if speed > m.sideslip_min_speed_mps && slip > m.sideslip_max_rad {
            self.sideslip_since.get_or_insert(t_s);
        } else {
            self.sideslip_since = None;
        }
        let slipping = self
            .sideslip_since
            .is_some_and(|s| t_s - s >= m.sideslip_hold_s);
        if self.vel_rejects >= m.vel_reject_streak || slipping {
            self.vel_rejects = 0;
            self.sideslip_since = None;
            self.stats.distrust_events += 1;
            self.bank.respread(main_yaw);
            self.realign = Some(Realign {
                main_failing: true,
                hold: None,
            });
            return MonitorAction::Distrust;
        }
        MonitorAction::None
    }
}
