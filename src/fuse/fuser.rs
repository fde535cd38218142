//! The fuser (pure): raw bytes from every port, stamped with the host clock on arrival → decoded
//! samples and fixes on one time line → the engine at a delayed fusion horizon → poses for the newest
//! IMU sample from the output predictor. Its only inputs are [`Input`] values and it reads no clock,
//! so the live node and the replay of a recording produce the same outputs bit for bit.
//!
//! **Time line**: the host's monotonic clock, in seconds. IMU samples carry the sensor's own time
//! stamp (or counter); [`ClockMap`] maps it onto the host clock by the lower envelope of the arrival
//! times, minus the configured IMU latency. GNSS fixes carry their time of validity as GPS time of
//! week; a second map takes GPS time onto the host clock the same way, minus the configured GNSS
//! latency (the receiver's minimum output delay). Samples that arrive out of order, duplicated, or
//! after a time jump are rejected and counted, never fed to the filter.
//!
//! **Delayed fusion horizon and output predictor** (as PX4 ekf2): the engine runs `horizon_s` behind
//! the newest IMU sample, so that a GNSS fix arriving up to that late is still fused at its time of
//! validity (the engine splits the IMU interval there). The published pose is the engine's state at
//! the horizon carried forward through the buffered, bias-corrected IMU increments with the strapdown
//! mechanization: the attitude is for the newest IMU sample, not for the horizon. Its σ are the
//! horizon's.

use super::clockmap::{ClockMap, ClockMapConfig};
use crate::nav::engine::{Engine, EngineConfig};
use crate::nav::eskf::{MeasKind, UpdateReport};
use crate::nav::mech::{ImuIncrement, NavState, mechanize};
use crate::nav::{Mode, Solution};
use crate::sensors::gnss_decode::{DecodedFix, GnssDecoder, GnssEvent, Quality};
use crate::sensors::imu_frames::{ImuData, ImuDecoder, ImuProtocol, StdAngleUnit};
use crate::sensors::nmea::Date;
use crate::sensors::stream::Protocols;
use nalgebra::{Matrix3, Vector3};
use navfuse_proto as proto;
use std::collections::VecDeque;

#[derive(Debug, Clone, PartialEq)]
pub enum PortKind {
    Imu {
        protocol: ImuProtocol,
        std_unit: StdAngleUnit,
        /// Nominal output rate [Hz], for sensors without their own time stamp.
        rate_hz: f64,
    },
    Gnss {
        protocols: Protocols,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct PortSpec {
    pub name: String,
    pub kind: PortKind,
}

#[derive(Debug, Clone)]
pub struct FuserConfig {
    pub node: String,
    pub engine: EngineConfig,
    /// Sensor → body rotation of the IMU.
    pub c_bs: Matrix3<f64>,
    pub ports: Vec<PortSpec>,
    /// Fixed delay from an IMU sample's time stamp to its transmission [s].
    pub imu_latency_s: f64,
    /// The receiver's minimum delay from time of validity to output [s].
    pub gnss_latency_s: f64,
    /// How far behind the newest IMU sample the engine runs [s].
    pub horizon_s: f64,
    /// Publish every n-th IMU sample (1: all).
    pub pose_every: u32,
    /// Feed receiver-blended solutions (u-blox HNR) to the filter.
    pub use_receiver_blended: bool,
    /// Horizontal velocity σ where the receiver gives none (NMEA) [m/s].
    pub default_vel_std_mps: f64,
    /// UTC date for NMEA streams without RMC/ZDA.
    pub date_hint: Option<Date>,
    /// An IMU silent this long makes the node publish its last pose as `degraded` [s].
    pub imu_silent_s: f64,
    pub clock: ClockMapConfig,
    /// The host clocks at the node's time origin (host time 0), for the wire's host stamps.
    pub host_origin: HostOrigin,
}

/// A pose whose newest IMU sample arrived this long after its time of validity (a backlog after a
/// port came back) is published `degraded` [s].
const STALE_POSE_S: f64 = 0.2;

/// Health is reported once per this period of host time [s].
const HEALTH_PERIOD_S: f64 = 1.0;

/// `CLOCK_MONOTONIC` and `CLOCK_REALTIME` [ns] at the node's host time 0: the fuser's host times
/// are offsets from it. Recorded in the recording header, so a replay stamps as the live run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HostOrigin {
    pub monotonic_ns: u64,
    pub realtime_ns: u64,
}

impl FuserConfig {
    pub fn new(node: &str, engine: EngineConfig, ports: Vec<PortSpec>) -> Self {
        FuserConfig {
            node: node.into(),
            engine,
            c_bs: Matrix3::identity(),
            ports,
            imu_latency_s: 0.0,
            gnss_latency_s: 0.0,
            horizon_s: 0.3,
            pose_every: 1,
            use_receiver_blended: false,
            default_vel_std_mps: 0.1,
            date_hint: None,
            imu_silent_s: 0.2,
            clock: ClockMapConfig::default(),
            host_origin: HostOrigin::default(),
        }
    }
}

/// One input of the fuser (and one record of a recording).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input<'a> {
    Data {
        port: usize,
        t_host_ns: u64,
        bytes: &'a [u8],
    },
    PortLost {
        port: usize,
        t_host_ns: u64,
    },
    PortRestored {
        port: usize,
        t_host_ns: u64,
    },
    /// The node's tick (10 Hz): the check for a silent IMU, and health once a second.
    Tick {
        t_host_ns: u64,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    Pose(proto::Pose),
    Heading(proto::Heading),
    Health(proto::Health),
}

#[derive(Debug, Clone)]
enum Decoder {
    Imu(Box<ImuDecoder>),
    Gnss(Box<GnssDecoder>),
}

#[derive(Debug, Clone)]
struct Port {
    spec: PortSpec,
    decoder: Decoder,
    connected: bool,
    lost_count: u32,
    last_seen_ns: Option<u64>,
    frames_at_last_tick: u64,
    rejected: u64,
    rate_hz: f32,
}

/// What an IMU port needs to turn samples into increments.
#[derive(Debug, Clone, Default)]
struct ImuTrack {
    last_sensor_s: Option<f64>,
    last_host_s: Option<f64>,
    counter: Option<u32>,
}

/// A sensor time this far behind the last one is a restart, not a late sample [s].
const IMU_RESTART_BACK_S: f64 = 1.0;
const GNSS_RESTART_BACK_S: f64 = 5.0;

pub struct Fuser {
    /// Every engine solution, when kept for post-processing (`keep_solutions`).
    solutions: Option<Vec<crate::nav::Solution>>,
    cfg: FuserConfig,
    engine: Engine,
    ports: Vec<Port>,
    imu_clock: ClockMap,
    gnss_clock: ClockMap,
    imu_track: ImuTrack,
    /// Increments newer than the horizon, oldest first (not yet in the engine).
    buffer: VecDeque<ImuIncrement>,
    /// The last increment given to the engine (for the predictor's coning/sculling terms).
    last_fed: Option<ImuIncrement>,
    /// GPS seconds (continuous) of the last fix, for ordering.
    last_fix_gps_s: Option<f64>,
    gps_week_rollovers: i64,
    /// A receiver has said the GPS week (else the week count is relative and not published).
    week_known: bool,
    last_tow: Option<f64>,
    latest_fix: Option<DecodedFix>,
    reports: Vec<UpdateReport>,
    pos_test_ratio: f32,
    vel_test_ratio: f32,
    gnss_late: u64,
    imu_samples: u64,
    seq: u64,
    health_seq: u64,
    /// Arrival of the newest IMU sample minus its time of validity and the fixed latency [s].
    imu_backlog_s: f64,
    last_health_ns: Option<u64>,
    first_ns: Option<u64>,
    last_pose: Option<proto::Pose>,
    /// Scratch for GNSS events of one push.
    events: Vec<GnssEvent>,
    samples: Vec<crate::sensors::imu_frames::ImuSample>,
}

fn host_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

fn quality_str(q: Quality) -> &'static str {
    match q {
        Quality::NoFix => "no_fix",
        Quality::Fix2d => "fix2d",
        Quality::Fix3d => "fix3d",
        Quality::Dgps => "dgps",
        Quality::RtkFloat => "rtk_float",
        Quality::RtkFixed => "rtk_fixed",
        Quality::DeadReckoning => "dead_reckoning",
    }
}

pub fn wire_mode(m: Mode) -> proto::Mode {
    match m {
        Mode::Align => proto::Mode::Align,
        Mode::Nav => proto::Mode::Nav,
        Mode::Coast => proto::Mode::Coast,
        Mode::Degraded => proto::Mode::Degraded,
    }
}

impl Fuser {
    pub fn new(cfg: FuserConfig) -> Self {
        let ports = cfg
            .ports
            .iter()
            .map(|spec| {
                let decoder = match &spec.kind {
                    PortKind::Imu {
                        protocol, std_unit, ..
                    } => {
                        let mut d = ImuDecoder::new(*protocol);
                        d.std_unit = *std_unit;
                        Decoder::Imu(Box::new(d))
                    }
                    PortKind::Gnss { protocols } => {
                        let mut d = GnssDecoder::new(*protocols);
                        if let Some(date) = cfg.date_hint {
                            d.set_date_hint(date);
                        }
                        Decoder::Gnss(Box::new(d))
                    }
                };
                Port {
                    spec: spec.clone(),
                    decoder,
                    connected: true,
                    lost_count: 0,
                    last_seen_ns: None,
                    frames_at_last_tick: 0,
                    rejected: 0,
                    rate_hz: 0.0,
                }
            })
            .collect();
        Fuser {
            engine: Engine::new(cfg.engine),
            solutions: None,
            imu_clock: ClockMap::new(cfg.clock),
            // GNSS times are absolute times of validity, not intervals: the map may move fast.
            gnss_clock: ClockMap::new(ClockMapConfig {
                slew_ppm: 20_000.0,
                ..cfg.clock
            }),
            cfg,
            ports,
            imu_track: ImuTrack::default(),
            buffer: VecDeque::new(),
            last_fed: None,
            last_fix_gps_s: None,
            gps_week_rollovers: 0,
            week_known: false,
            last_tow: None,
            latest_fix: None,
            reports: Vec::new(),
            pos_test_ratio: -1.0,
            vel_test_ratio: -1.0,
            gnss_late: 0,
            imu_samples: 0,
            seq: 0,
            health_seq: 0,
            imu_backlog_s: 0.0,
            last_health_ns: None,
            first_ns: None,
            last_pose: None,
            events: Vec::new(),
            samples: Vec::new(),
        }
    }

    pub fn engine(&self) -> &Engine {
        &self.engine
    }

    /// The engine, for what only a post-processing caller does with it (the smoother's backward pass).
    pub fn engine_mut(&mut self) -> &mut Engine {
        &mut self.engine
    }

    /// Keep every solution the engine produces (post-processing a recording); `take_solutions` hands
    /// them over.
    pub fn keep_solutions(&mut self) {
        self.solutions = Some(Vec::new());
    }

    /// The solutions kept since the last call (keeping goes on).
    pub fn take_solutions(&mut self) -> Vec<crate::nav::Solution> {
        self.solutions
            .as_mut()
            .map(std::mem::take)
            .unwrap_or_default()
    }

    pub fn last_pose(&self) -> Option<&proto::Pose> {
        self.last_pose.as_ref()
    }

    /// Consumes one input; outputs are appended to `out`.
    pub fn push(&mut self, input: Input<'_>, out: &mut Vec<Output>) {
        let t_ns = match input {
            Input::Data { t_host_ns, .. }
            | Input::PortLost { t_host_ns, .. }
            | Input::PortRestored { t_host_ns, .. }
            | Input::Tick { t_host_ns } => t_host_ns,
        };
        self.first_ns.get_or_insert(t_ns);
        match input {
            Input::Data {
                port,
                t_host_ns,
                bytes,
            } => {
                let Some(p) = self.ports.get_mut(port) else {
                    return;
                };
                p.connected = true;
                match &mut p.decoder {
                    Decoder::Imu(d) => {
                        let mut samples = std::mem::take(&mut self.samples);
                        d.push(bytes, |s| samples.push(s));
                        if !samples.is_empty() {
                            p.last_seen_ns = Some(t_host_ns);
                        }
                        for s in samples.drain(..) {
                            self.on_imu(port, t_host_ns, &s, out);
                        }
                        self.samples = samples;
                    }
                    Decoder::Gnss(d) => {
                        let mut events = std::mem::take(&mut self.events);
                        d.push(bytes, |e| events.push(e));
                        if !events.is_empty() {
                            p.last_seen_ns = Some(t_host_ns);
                        }
                        for e in events.drain(..) {
                            if let GnssEvent::Fix(f) = e {
                                self.on_fix(port, t_host_ns, &f);
                            }
                        }
                        self.events = events;
                    }
                }
            }
            Input::PortLost { port, .. } => {
                if let Some(p) = self.ports.get_mut(port) {
                    if p.connected {
                        p.lost_count += 1;
                    }
                    p.connected = false;
                }
            }
            Input::PortRestored { port, .. } => {
                if let Some(p) = self.ports.get_mut(port) {
                    p.connected = true;
                }
            }
            Input::Tick { t_host_ns } => self.on_tick(t_host_ns, out),
        }
    }

    fn on_imu(
        &mut self,
        port: usize,
        t_host_ns: u64,
        s: &crate::sensors::imu_frames::ImuSample,
        out: &mut Vec<Output>,
    ) {
        let PortKind::Imu { rate_hz, .. } = self.ports[port].spec.kind else {
            return;
        };
        let arrival = host_s(t_host_ns);
        // The sensor's own time: its stamp, else its counter at the nominal rate, else the arrival.
        let sensor_s = match (s.sensor_time_s, s.counter) {
            (Some(t), _) => t,
            (None, Some(c)) if rate_hz > 0.0 => {
                let tr = &mut self.imu_track;
                let prev = tr.counter.replace(c);
                let base = tr.last_sensor_s.unwrap_or(0.0);
                match prev {
                    Some(p) => base + c.wrapping_sub(p) as f64 / rate_hz,
                    None => 0.0,
                }
            }
            _ => arrival,
        };
        let tr = &mut self.imu_track;
        if let Some(prev) = tr.last_sensor_s {
            // A step back of more than a second is not a late sample: the sensor rebooted, its counter
            // restarted or wrapped. The clock map restarts on it (below) and the time line goes on.
            if sensor_s <= prev && prev - sensor_s <= IMU_RESTART_BACK_S {
                // Duplicated or out of order.
                self.ports[port].rejected += 1;
                return;
            }
        }
        let restarts = self.imu_clock.restarts;
        let t = self.imu_clock.observe(sensor_s, arrival) - self.cfg.imu_latency_s;
        if self.imu_clock.restarts != restarts {
            // The sensor's clock jumped: start the increments afresh.
            tr.last_sensor_s = None;
            tr.last_host_s = None;
            self.ports[port].rejected += 1;
        }
        let prev_sensor = tr.last_sensor_s.replace(sensor_s);
        let prev_host = tr.last_host_s.replace(t);
        let (dth, dv, dt) = match (s.data, prev_sensor) {
            (
                ImuData::Rates {
                    gyro_radps,
                    accel_mps2,
                },
                Some(ps),
            ) => {
                let dt = sensor_s - ps;
                (
                    Vector3::from(gyro_radps) * dt,
                    Vector3::from(accel_mps2) * dt,
                    dt,
                )
            }
            (
                ImuData::Increments {
                    dtheta_rad,
                    dvel_mps,
                    dt_s,
                },
                _,
            ) if dt_s > 0.0 => (Vector3::from(dtheta_rad), Vector3::from(dvel_mps), dt_s),
            _ => return, // the first rate sample only starts the interval
        };
        if prev_host.is_some_and(|ph| t <= ph) {
            self.ports[port].rejected += 1;
            return;
        }
        let inc = ImuIncrement {
            t_s: t,
            dt_s: dt,
            dtheta_b: self.cfg.c_bs * dth,
            dvel_b: self.cfg.c_bs * dv,
        };
        // A corrupt sample is refused here, before the output predictor could integrate it (the
        // engine would refuse it only after the horizon's delay).
        if !inc.is_plausible() {
            self.ports[port].rejected += 1;
            return;
        }
        self.imu_samples += 1;
        // How long after its time of validity this sample reached us (beyond the fixed latency): a
        // backlog read after a port came back is old news, however well stamped.
        self.imu_backlog_s = arrival - self.cfg.imu_latency_s - t;
        self.buffer.push_back(inc);
        // Feed the engine up to the horizon.
        let horizon = t - self.cfg.horizon_s;
        while let Some(front) = self.buffer.front() {
            if front.t_s > horizon {
                break;
            }
            let inc = self.buffer.pop_front().expect("non-empty");
            let sol = self.engine.push_imu(&inc);
            if let (Some(v), Some(s)) = (self.solutions.as_mut(), sol) {
                v.push(s);
            }
            self.last_fed = Some(inc);
        }
        self.engine.drain_reports_into(&mut self.reports);
        for r in self.reports.drain(..) {
            let ratio = r.test_ratio as f32;
            match r.kind {
                MeasKind::GnssPosition => self.pos_test_ratio = ratio,
                MeasKind::GnssVelocity => self.vel_test_ratio = ratio,
                _ => {}
            }
        }
        if self.imu_samples % self.cfg.pose_every.max(1) as u64 == 0 {
            if let Some(sol) = self.engine.solution() {
                self.publish(&sol, out);
            }
        }
    }

    /// Carries the horizon solution through the buffered increments and publishes it.
    fn publish(&mut self, sol: &Solution, out: &mut Vec<Output>) {
        let mut nav = NavState {
            t_s: sol.t_s,
            pos: sol.pos,
            v_n: sol.v_n,
            q_nb: sol.q_nb,
        };
        let zero = ImuIncrement {
            t_s: sol.t_s,
            dt_s: 0.0,
            dtheta_b: Vector3::zeros(),
            dvel_b: Vector3::zeros(),
        };
        let mut prev = self
            .last_fed
            .map(|i| sol.sensor.correct(&i))
            .unwrap_or(zero);
        let mut omega = sol.omega_ib_b;
        // A gap in the IMU stream ahead of the horizon: coasted over as the engine will (on the
        // next sample's mean rates), and one the engine will call long makes the pose `degraded`
        // now rather than after the horizon's delay.
        let mut long_gap = false;
        let max_gap = self.engine.config().max_imu_gap_s;
        for raw in &self.buffer {
            if raw.t_s <= nav.t_s {
                continue;
            }
            let mut cur = sol.sensor.correct(raw);
            let gap = cur.t_s - nav.t_s;
            if gap > cur.dt_s + 1e-6 {
                long_gap |= gap > max_gap;
                let k = gap / cur.dt_s;
                cur.dtheta_b *= k;
                cur.dvel_b *= k;
                cur.dt_s = gap;
            }
            nav = mechanize(&nav, &prev, &cur);
            omega = cur.omega_b();
            prev = cur;
        }
        let (roll, pitch, yaw) = crate::nav::rotation::euler_from_quat(&nav.q_nb);
        // Continuous GPS seconds of the time of validity (weeks since the GPS epoch when known).
        let gps = self
            .gnss_clock
            .offset()
            .map(|o| nav.t_s + self.cfg.gnss_latency_s - o);
        let (week, t_gps) = match gps {
            Some(g) if g.is_finite() => {
                let w = (g / 604_800.0).floor();
                let known = self.week_known && (0.0..=u16::MAX as f64).contains(&w);
                (if known { w as u16 } else { 0 }, g - w * 604_800.0)
            }
            _ => (0, f64::NAN),
        };
        let t_tai = if week > 0 {
            proto::tai_ns_of_gps(week, t_gps)
        } else {
            0
        };
        let t_ns = (nav.t_s * 1e9).round().max(0.0) as u64;
        let q = nav.q_nb.coords; // (i, j, k, w)
        self.seq += 1;
        let pose = proto::Pose {
            schema: proto::SCHEMA_VERSION,
            minor: proto::SCHEMA_MINOR,
            seq: self.seq,
            gps_week: week,
            t_gps_s: t_gps,
            t_tai_ns: t_tai,
            t_host_ns: self.cfg.host_origin.monotonic_ns.saturating_add(t_ns),
            t_host_unix_ns: self.cfg.host_origin.realtime_ns.saturating_add(t_ns),
            lat_deg: nav.pos.lat_rad.to_degrees(),
            lon_deg: nav.pos.lon_rad.to_degrees(),
            alt_m: nav.pos.alt_m,
            vel_ned_mps: [nav.v_n.x as f32, nav.v_n.y as f32, nav.v_n.z as f32],
            q_nb: [q.w as f32, q.x as f32, q.y as f32, q.z as f32],
            euler_rad: [roll as f32, pitch as f32, yaw as f32],
            omega_b_radps: [omega.x as f32, omega.y as f32, omega.z as f32],
            std_pos_ned_m: sol.std_pos_ned_m.map(|v| v as f32).into(),
            std_vel_ned_mps: sol.std_v_n_mps.map(|v| v as f32).into(),
            std_euler_rad: sol.std_euler_rad.map(|v| v as f32).into(),
            mode: if long_gap || self.imu_backlog_s > STALE_POSE_S {
                proto::Mode::Degraded
            } else {
                wire_mode(sol.mode)
            },
        };
        out.push(Output::Pose(pose));
        out.push(Output::Heading(heading_of(&pose)));
        self.last_pose = Some(pose);
    }

    fn on_fix(&mut self, port: usize, t_host_ns: u64, f: &DecodedFix) {
        if f.receiver_blended && !self.cfg.use_receiver_blended {
            return;
        }
        let Some(tow) = f.t_gps_sow else {
            self.ports[port].rejected += 1;
            return;
        };
        // Continuous GPS seconds: the week when the receiver says it, else the last week it said (a
        // port mixing UBX, which has the week, with NMEA, which has not), counting rollovers.
        if let Some(lt) = self.last_tow {
            if tow + 302_400.0 < lt {
                self.gps_week_rollovers += 1;
            }
        }
        let gps_s = match f.gps_week {
            Some(w) => {
                self.gps_week_rollovers = w;
                self.week_known = true;
                w as f64 * 604_800.0 + tow
            }
            None => self.gps_week_rollovers as f64 * 604_800.0 + tow,
        };
        self.last_tow = Some(tow);
        if let Some(l) = self.last_fix_gps_s {
            // A step back of more than a few seconds is a new time line (the last time was wrong, or
            // the receiver reset): the clock map restarts on it. A small one is a duplicate or late.
            if gps_s <= l && l - gps_s <= GNSS_RESTART_BACK_S {
                self.ports[port].rejected += 1;
                return;
            }
        }
        self.last_fix_gps_s = Some(gps_s);
        self.latest_fix = Some(*f);
        let restarts = self.gnss_clock.restarts;
        let t = self.gnss_clock.observe(gps_s, host_s(t_host_ns)) - self.cfg.gnss_latency_s;
        if self.gnss_clock.restarts != restarts {
            self.ports[port].rejected += 1;
        }
        let Some(mut fix) = f.to_gnss_fix(self.cfg.default_vel_std_mps) else {
            return;
        };
        fix.t_s = t;
        if self.engine.time_s().is_some_and(|te| t < te) {
            // Later than the horizon: it can no longer be fused at its time of validity.
            self.gnss_late += 1;
        }
        self.engine.push_gnss(&fix);
    }

    fn on_tick(&mut self, t_host_ns: u64, out: &mut Vec<Output>) {
        // A silent IMU: republish the last pose as degraded, so subscribers know.
        let imu_silent = self
            .ports
            .iter()
            .filter(|p| matches!(p.spec.kind, PortKind::Imu { .. }))
            .all(|p| {
                p.last_seen_ns
                    .is_none_or(|s| host_s(t_host_ns.saturating_sub(s)) > self.cfg.imu_silent_s)
            });
        if imu_silent {
            if let Some(mut p) = self.last_pose {
                self.seq += 1;
                p.seq = self.seq;
                p.mode = proto::Mode::Degraded;
                out.push(Output::Pose(p));
                out.push(Output::Heading(heading_of(&p)));
                self.last_pose = Some(p);
            }
        }
        // Health once a period: the node ticks faster (10 Hz) so that a silent IMU shows within
        // `imu_silent_s` + 0.1 s; recordings of 1 Hz ticks give health at every tick as before.
        let elapsed = self
            .last_health_ns
            .map(|l| host_s(t_host_ns.saturating_sub(l)));
        if elapsed.is_some_and(|e| e < 0.9 * HEALTH_PERIOD_S) {
            return;
        }
        self.last_health_ns = Some(t_host_ns);
        out.push(Output::Health(self.health(t_host_ns)));
        let per_s = elapsed.filter(|e| *e > 0.0).unwrap_or(1.0);
        for p in &mut self.ports {
            let frames = port_frames(&p.decoder);
            p.rate_hz = (frames.saturating_sub(p.frames_at_last_tick) as f64 / per_s) as f32;
            p.frames_at_last_tick = frames;
        }
    }

    /// The health report (latency figures are the node's to fill in).
    pub fn health(&mut self, t_host_ns: u64) -> proto::Health {
        self.health_seq += 1;
        let st = self.engine.stats();
        let ports = self
            .ports
            .iter()
            .map(|p| {
                let (bytes, frames, errors, skipped) = port_counts(&p.decoder);
                proto::PortHealth {
                    name: p.spec.name.clone(),
                    kind: match p.spec.kind {
                        PortKind::Imu { .. } => "imu".into(),
                        PortKind::Gnss { .. } => "gnss".into(),
                    },
                    connected: p.connected,
                    lost_count: p.lost_count,
                    rate_hz: p.rate_hz,
                    last_seen_age_s: p
                        .last_seen_ns
                        .map(|s| host_s(t_host_ns.saturating_sub(s)) as f32)
                        .unwrap_or(-1.0),
                    bytes,
                    frames,
                    parse_errors: errors,
                    skipped_bytes: skipped,
                    rejected: p.rejected,
                }
            })
            .collect();
        let (q, std_h, nsv) = match &self.latest_fix {
            Some(f) => (
                quality_str(f.quality).to_string(),
                f.std_pos_ned_m
                    .map(|s| (s[0] * s[0] + s[1] * s[1]).sqrt() as f32)
                    .unwrap_or(-1.0),
                f.num_sv.unwrap_or(0),
            ),
            None => ("none".into(), -1.0, 0),
        };
        let noise = self.engine.noise_scales();
        proto::Health {
            schema: proto::SCHEMA_VERSION,
            minor: proto::SCHEMA_MINOR,
            seq: self.health_seq,
            t_host_ns: self.cfg.host_origin.monotonic_ns.saturating_add(t_host_ns),
            t_host_unix_ns: self.cfg.host_origin.realtime_ns.saturating_add(t_host_ns),
            uptime_s: host_s(t_host_ns.saturating_sub(self.first_ns.unwrap_or(t_host_ns))),
            mode: self.last_pose.map(|p| p.mode).unwrap_or(proto::Mode::Align),
            ports,
            gnss_quality: q,
            gnss_std_h_m: std_h,
            gnss_num_sv: nsv,
            pos_test_ratio: self.pos_test_ratio,
            vel_test_ratio: self.vel_test_ratio,
            updates_accepted: st.pos_accepted
                + st.vel_accepted
                + st.zupt_accepted
                + st.nhc_accepted,
            updates_rejected: st.pos_rejected
                + st.vel_rejected
                + st.zupt_rejected
                + st.nhc_rejected,
            imu_dropped: st.imu_rejected
                + self
                    .ports
                    .iter()
                    .filter(|p| matches!(p.spec.kind, PortKind::Imu { .. }))
                    .map(|p| p.rejected)
                    .sum::<u64>(),
            gnss_late: self.gnss_late + st.gnss_stale,
            latency_p50_us: -1.0,
            latency_p99_us: -1.0,
            latency_max_us: -1.0,
            fading: noise.fading as f32,
            gnss_pos_noise_scale: noise.gnss_position as f32,
            gnss_vel_noise_scale: noise.gnss_velocity as f32,
            outliers: st.outliers,
            divergences: st.divergences,
            resets: st.resets,
            reinits: st.reinits,
            imu_gaps: st.imu_gaps,
            gyro_noise_scale: noise.heading as f32,
        }
    }

    /// The pose to publish at shutdown: the last one, marked degraded.
    pub fn final_pose(&mut self) -> Option<proto::Pose> {
        let mut p = self.last_pose?;
        self.seq += 1;
        p.seq = self.seq;
        p.mode = proto::Mode::Degraded;
        self.last_pose = Some(p);
        Some(p)
    }
}

pub fn heading_of(p: &proto::Pose) -> proto::Heading {
    proto::Heading {
        schema: proto::SCHEMA_VERSION,
        minor: proto::SCHEMA_MINOR,
        seq: p.seq,
        gps_week: p.gps_week,
        t_gps_s: p.t_gps_s,
        t_tai_ns: p.t_tai_ns,
        t_host_ns: p.t_host_ns,
        t_host_unix_ns: p.t_host_unix_ns,
        yaw_rad: p.euler_rad[2],
        std_yaw_rad: p.std_euler_rad[2],
        mode: p.mode,
    }
}

fn port_frames(d: &Decoder) -> u64 {
    port_counts(d).1
}

fn port_counts(d: &Decoder) -> (u64, u64, u64, u64) {
    match d {
        Decoder::Imu(d) => {
            let s = d.stats();
            (
                s.bytes,
                s.frames,
                s.bad_checksum + s.malformed,
                s.skipped_bytes,
            )
        }
        Decoder::Gnss(d) => {
            let s = d.stats();
            (
                s.scan.bytes,
                s.scan.frames(),
                s.scan.bad_checksums() + s.malformed_frames,
                s.scan.skipped_bytes,
            )
        }
    }
}
