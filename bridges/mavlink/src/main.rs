//! navfuse → MAVLink: sends a navfuse solution to a Gimbal Protocol v2 device (and any MAVLink
//! listener) as a companion computer would, over UDP and/or a serial device, at configurable rates.
//! Fed live by a node's poses over Zenoh (`--node NAME`, `--connect ENDPOINT` or `--zenoh-config`,
//! as the gimbal example subscribes), or by a solution CSV (`--from-solution`, the layout of
//! ../shared/FORMATS.md) at the logged pace (`--realtime`) or as fast as possible.
//!
//! Live, the estimated delays of AUTOPILOT_STATE_FOR_GIMBAL_DEVICE are the age of the pose when it is
//! sent: the bridge host's CLOCK_REALTIME minus the pose's `t_host_unix_ns` (its time of validity on
//! the node host's clock: exact on the same host, as good as NTP/PTP across hosts); from a file, 0.
//!
//! Conversions (MAVLink common message set):
//! - attitude: navfuse's body FRD → NED rotation as the quaternion (w, x, y, z) — MAVLink's
//!   convention (PX4's `vehicle_attitude`); from the solution's ZYX roll, pitch, yaw.
//! - body rates (ATTITUDE_QUATERNION roll/pitch/yawspeed) from consecutive attitudes [rad/s, FRD];
//!   the yaw rate (AUTOPILOT_STATE_FOR_GIMBAL_DEVICE feed-forward and angular_velocity_z) from
//!   consecutive headings [rad/s, about NED down].
//! - position: lat/lon [degE7]; `alt` [mm] is the ellipsoidal height (no geoid model here: a MSL
//!   altitude needs one), `relative_alt` against the first row; velocity NED [cm/s] (GLOBAL_POSITION_INT)
//!   or [m/s] (AUTOPILOT_STATE_FOR_GIMBAL_DEVICE); heading [cdeg, 0…35999].
//! - quality (GPS_RAW_INT, the navigation solution's, not a receiver's): fix type from the mode
//!   (nav/coast: 3D, degraded: 2D, align: none), h_acc / v_acc [mm] and vel_acc [mm/s] from the σ,
//!   hdg_acc [degE5] from σ_yaw, eph/epv unknown (UINT16_MAX), satellites unknown (255).
//! - estimator status flags: ATTITUDE only when out of `align` and σ_yaw ≤ `--max-heading-sigma-deg`
//!   (a gimbal can refuse to point while navfuse is aligning); horizontal and vertical velocity in
//!   nav and coast; absolute position in nav, predicted in coast; GPS_GLITCH while degraded.
//! - landed state: IN_AIR above 2 m/s, otherwise UNDEFINED (a hover is not "landed").

use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkVersion};
use std::io::Write;
use std::net::UdpSocket;
use std::time::{Duration, Instant};

use navfuse_proto::Mode;
use navfuse_proto::frames::{body_rate, quat_from_euler};
use navfuse_proto::solution::{PoseFilter, SolutionRow as Row, read_solution_csv};

struct Args {
    from_solution: String,
    /// Live: the node whose poses to follow, and how to reach its Zenoh network.
    node: Option<String>,
    connect: Vec<String>,
    zenoh_config: Option<String>,
    /// Live: stop after this many poses (0: until Ctrl-C / SIGTERM).
    count: u64,
    udp: Option<String>,
    serial: Option<String>,
    sysid: u8,
    compid: u8,
    target_sysid: u8,
    target_compid: u8,
    rates: Rates,
    realtime: bool,
    max_heading_sigma_deg: f64,
}

#[derive(Clone, Copy)]
struct Rates {
    heartbeat: f64,
    attitude: f64,
    gimbal: f64,
    position: f64,
    gps: f64,
}

const USAGE: &str = "usage: navfuse-mavlink (--from-solution FILE | --node NAME [--connect ENDPOINT]… \
[--zenoh-config FILE.json5] [--count N]) [--udp HOST:PORT] [--serial DEVICE] \
[--sysid 1] [--compid 191] [--target-sysid 1] [--target-compid 154] [--heartbeat-hz 1] \
[--attitude-hz 50] [--gimbal-hz 50] [--position-hz 10] [--gps-hz 5] [--realtime] \
[--max-heading-sigma-deg 2]";

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        from_solution: String::new(),
        node: None,
        connect: Vec::new(),
        zenoh_config: None,
        count: 0,
        udp: None,
        serial: None,
        sysid: 1,
        compid: 191, // MAV_COMP_ID_ONBOARD_COMPUTER
        target_sysid: 1,
        target_compid: 154, // MAV_COMP_ID_GIMBAL
        rates: Rates {
            heartbeat: 1.0,
            attitude: 50.0,
            gimbal: 50.0,
            position: 10.0,
            gps: 5.0,
        },
        realtime: false,
        max_heading_sigma_deg: 2.0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || {
            it.next()
                .ok_or_else(|| format!("{k} needs a value\n{USAGE}"))
        };
        let num = |v: String| -> Result<f64, String> {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .ok_or_else(|| format!("{k}: not a non-negative number: {v}"))
        };
        let id = |v: String| -> Result<u8, String> {
            v.parse::<u8>()
                .map_err(|_| format!("{k}: not an id 0–255: {v}"))
        };
        match k.as_str() {
            "--from-solution" => a.from_solution = val()?,
            "--node" => a.node = Some(val()?),
            "--connect" => a.connect.push(val()?),
            "--zenoh-config" => a.zenoh_config = Some(val()?),
            "--count" => {
                a.count = val()?
                    .parse()
                    .map_err(|_| format!("--count: not a count\n{USAGE}"))?
            }
            "--udp" => a.udp = Some(val()?),
            "--serial" => a.serial = Some(val()?),
            "--sysid" => a.sysid = id(val()?)?,
            "--compid" => a.compid = id(val()?)?,
            "--target-sysid" => a.target_sysid = id(val()?)?,
            "--target-compid" => a.target_compid = id(val()?)?,
            "--heartbeat-hz" => a.rates.heartbeat = num(val()?)?,
            "--attitude-hz" => a.rates.attitude = num(val()?)?,
            "--gimbal-hz" => a.rates.gimbal = num(val()?)?,
            "--position-hz" => a.rates.position = num(val()?)?,
            "--gps-hz" => a.rates.gps = num(val()?)?,
            "--max-heading-sigma-deg" => a.max_heading_sigma_deg = num(val()?)?,
            "--realtime" => a.realtime = true,
            "-h" | "--help" => return Err(USAGE.into()),
            other => return Err(format!("unknown argument {other}\n{USAGE}")),
        }
    }
    match (a.from_solution.is_empty(), a.node.is_some()) {
        (true, false) => return Err(format!("give --from-solution or --node\n{USAGE}")),
        (false, true) => {
            return Err(format!(
                "--from-solution and --node exclude each other\n{USAGE}"
            ));
        }
        _ => {}
    }
    if a.realtime && a.node.is_some() {
        return Err(format!(
            "--realtime is for --from-solution (live poses come at their own pace)\n{USAGE}"
        ));
    }
    if a.udp.is_none() && a.serial.is_none() {
        return Err(format!("give --udp and/or --serial\n{USAGE}"));
    }
    Ok(a)
}

fn wrap_pi(x: f64) -> f64 {
    let y = (x + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI);
    y - std::f64::consts::PI
}

/// Per-message schedule on the solution's time line.
struct Every {
    period: f64,
    next: f64,
}

impl Every {
    fn new(hz: f64) -> Every {
        Every {
            period: if hz > 0.0 { 1.0 / hz } else { f64::INFINITY },
            next: f64::NEG_INFINITY,
        }
    }
    fn due(&mut self, t: f64) -> bool {
        if !self.period.is_finite() || t < self.next - 1e-9 {
            return false;
        }
        // On a fixed grid, so that the rate is the configured one whatever the solution's rate.
        self.next = if self.next.is_finite() {
            (self.next + self.period).max(t - self.period)
        } else {
            t + self.period
        };
        true
    }
}

fn estimator_flags(r: &Row, max_sigma_deg: f64) -> EstimatorStatusFlags {
    let mut f = EstimatorStatusFlags::empty();
    if r.mode != Mode::Align && r.std_rpy_deg[2] <= max_sigma_deg {
        f |= EstimatorStatusFlags::ESTIMATOR_ATTITUDE;
    }
    match r.mode {
        Mode::Nav => {
            f |= EstimatorStatusFlags::ESTIMATOR_VELOCITY_HORIZ
                | EstimatorStatusFlags::ESTIMATOR_VELOCITY_VERT
                | EstimatorStatusFlags::ESTIMATOR_POS_HORIZ_ABS
                | EstimatorStatusFlags::ESTIMATOR_POS_VERT_ABS
        }
        Mode::Coast => {
            f |= EstimatorStatusFlags::ESTIMATOR_VELOCITY_HORIZ
                | EstimatorStatusFlags::ESTIMATOR_VELOCITY_VERT
                | EstimatorStatusFlags::ESTIMATOR_PRED_POS_HORIZ_ABS
        }
        Mode::Degraded => f |= EstimatorStatusFlags::ESTIMATOR_GPS_GLITCH,
        Mode::Align => {}
    }
    f
}

struct Out {
    /// The socket and the destination, resolved once at start (a host name is not looked up per frame).
    udp: Option<(UdpSocket, std::net::SocketAddr)>,
    /// Datagrams the network refused (no route, interface down): counted, reported once per kind of
    /// error, and the bridge goes on — a network hiccup must not stop the gimbal's feed for good.
    udp_errors: u64,
    udp_last_error: Option<std::io::ErrorKind>,
    serial: Option<std::fs::File>,
    seq: u8,
    header: MavHeader,
    buf: Vec<u8>,
    sent: u64,
}

impl Out {
    fn send(&mut self, m: &MavMessage) -> Result<(), String> {
        self.buf.clear();
        let h = MavHeader {
            sequence: self.seq,
            ..self.header
        };
        self.seq = self.seq.wrapping_add(1);
        mavlink::write_versioned_msg(&mut self.buf, MavlinkVersion::V2, h, m)
            .map_err(|e| format!("encoding: {e}"))?;
        if let Some((s, to)) = &self.udp {
            if let Err(e) = s.send_to(&self.buf, to) {
                self.udp_errors += 1;
                if self.udp_last_error != Some(e.kind()) {
                    eprintln!(
                        "navfuse-mavlink: UDP to {to}: {e} (frames are dropped until it clears)"
                    );
                    self.udp_last_error = Some(e.kind());
                }
            } else {
                self.udp_last_error = None;
            }
        }
        if let Some(f) = self.serial.as_mut() {
            f.write_all(&self.buf).map_err(|e| format!("serial: {e}"))?;
        }
        self.sent += 1;
        Ok(())
    }
}

/// The message schedules and what they carry over from one pose to the next.
struct Bridge {
    out: Out,
    hb: Every,
    att: Every,
    gim: Every,
    pos: Every,
    gps: Every,
    /// Time and altitude of the first pose (time_boot and relative_alt are counted from them).
    t0: Option<f64>,
    alt0: f64,
    prev: Option<(f64, [f64; 4], f64)>,
    max_heading_sigma_deg: f64,
    target: (u8, u8),
}

impl Bridge {
    fn new(a: &Args) -> Result<Bridge, String> {
        let udp = match &a.udp {
            Some(to) => {
                use std::net::ToSocketAddrs;
                let addr = to
                    .to_socket_addrs()
                    .map_err(|e| format!("--udp {to}: {e}"))?
                    .next()
                    .ok_or_else(|| format!("--udp {to}: no address"))?;
                let bind = if addr.is_ipv4() {
                    "0.0.0.0:0"
                } else {
                    "[::]:0"
                };
                let s = UdpSocket::bind(bind).map_err(|e| format!("UDP socket: {e}"))?;
                Some((s, addr))
            }
            None => None,
        };
        let serial = match &a.serial {
            Some(p) => Some(
                std::fs::OpenOptions::new()
                    .write(true)
                    .open(p)
                    .map_err(|e| format!("cannot open {p}: {e}"))?,
            ),
            None => None,
        };
        Ok(Bridge {
            out: Out {
                udp,
                udp_errors: 0,
                udp_last_error: None,
                serial,
                seq: 0,
                header: MavHeader {
                    system_id: a.sysid,
                    component_id: a.compid,
                    sequence: 0,
                },
                buf: Vec::with_capacity(300),
                sent: 0,
            },
            hb: Every::new(a.rates.heartbeat),
            att: Every::new(a.rates.attitude),
            gim: Every::new(a.rates.gimbal),
            pos: Every::new(a.rates.position),
            gps: Every::new(a.rates.gps),
            t0: None,
            alt0: 0.0,
            prev: None,
            max_heading_sigma_deg: a.max_heading_sigma_deg,
            target: (a.target_sysid, a.target_compid),
        })
    }

    /// Sends what is due at this pose; `delay_us` is its age (the estimated delay of attitude and
    /// velocity).
    fn push(&mut self, r: &Row, delay_us: u32) -> Result<(), String> {
        let t0 = *self.t0.get_or_insert(r.t_s);
        if self.prev.is_none() {
            self.alt0 = r.alt_m;
        }
        let t = r.t_s - t0;
        let deg = std::f64::consts::PI / 180.0;
        let q = quat_from_euler(r.rpy_deg[0] * deg, r.rpy_deg[1] * deg, r.rpy_deg[2] * deg);
        let yaw = r.rpy_deg[2] * deg;
        let (w_b, yaw_rate) = match self.prev {
            Some((tp, qp, yp)) if r.t_s > tp => (
                body_rate(&qp, &q, r.t_s - tp),
                wrap_pi(yaw - yp) / (r.t_s - tp),
            ),
            _ => ([0.0; 3], 0.0),
        };
        self.prev = Some((r.t_s, q, yaw));
        let time_boot_ms = (t * 1e3).round() as u32;
        let qf = q.map(|x| x as f32);
        if self.hb.due(t) {
            self.out.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: if r.mode == Mode::Align {
                    MavState::MAV_STATE_STANDBY
                } else {
                    MavState::MAV_STATE_ACTIVE
                },
                mavlink_version: 3,
            }))?;
        }
        if self.att.due(t) {
            self.out
                .send(&MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms,
                    q1: qf[0],
                    q2: qf[1],
                    q3: qf[2],
                    q4: qf[3],
                    rollspeed: w_b[0] as f32,
                    pitchspeed: w_b[1] as f32,
                    yawspeed: w_b[2] as f32,
                    repr_offset_q: [0.0; 4],
                }))?;
        }
        let speed = r.v_ned_mps[0].hypot(r.v_ned_mps[1]);
        if self.gim.due(t) {
            self.out
                .send(&MavMessage::AUTOPILOT_STATE_FOR_GIMBAL_DEVICE(
                    AUTOPILOT_STATE_FOR_GIMBAL_DEVICE_DATA {
                        time_boot_us: (t * 1e6).round() as u64,
                        q: qf,
                        q_estimated_delay_us: delay_us,
                        vx: r.v_ned_mps[0] as f32,
                        vy: r.v_ned_mps[1] as f32,
                        vz: r.v_ned_mps[2] as f32,
                        v_estimated_delay_us: delay_us,
                        feed_forward_angular_velocity_z: yaw_rate as f32,
                        estimator_status: estimator_flags(r, self.max_heading_sigma_deg),
                        target_system: self.target.0,
                        target_component: self.target.1,
                        landed_state: if speed > 2.0 {
                            MavLandedState::MAV_LANDED_STATE_IN_AIR
                        } else {
                            MavLandedState::MAV_LANDED_STATE_UNDEFINED
                        },
                        angular_velocity_z: yaw_rate as f32,
                    },
                ))?;
        }
        let hdg_cdeg = ((r.rpy_deg[2].rem_euclid(360.0) * 100.0).round() as u32 % 36000) as u16;
        let clamp16 = |x: f64| x.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16;
        if self.pos.due(t) {
            self.out
                .send(&MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat: (r.lat_deg * 1e7).round() as i32,
                    lon: (r.lon_deg * 1e7).round() as i32,
                    alt: (r.alt_m * 1e3).round() as i32,
                    relative_alt: ((r.alt_m - self.alt0) * 1e3).round() as i32,
                    vx: clamp16(r.v_ned_mps[0] * 100.0),
                    vy: clamp16(r.v_ned_mps[1] * 100.0),
                    vz: clamp16(r.v_ned_mps[2] * 100.0),
                    hdg: hdg_cdeg,
                }))?;
        }
        if self.gps.due(t) {
            let course = r.v_ned_mps[1]
                .atan2(r.v_ned_mps[0])
                .to_degrees()
                .rem_euclid(360.0);
            let mm = |x: f64| (x * 1e3).round().clamp(0.0, u32::MAX as f64) as u32;
            self.out.send(&MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                time_usec: (t * 1e6).round() as u64,
                lat: (r.lat_deg * 1e7).round() as i32,
                lon: (r.lon_deg * 1e7).round() as i32,
                alt: (r.alt_m * 1e3).round() as i32,
                eph: u16::MAX,
                epv: u16::MAX,
                vel: (speed * 100.0).round().min(65534.0) as u16,
                cog: ((course * 100.0).round() as u32 % 36000) as u16,
                fix_type: match r.mode {
                    Mode::Nav | Mode::Coast => GpsFixType::GPS_FIX_TYPE_3D_FIX,
                    Mode::Degraded => GpsFixType::GPS_FIX_TYPE_2D_FIX,
                    Mode::Align => GpsFixType::GPS_FIX_TYPE_NO_FIX,
                },
                satellites_visible: 255,
                alt_ellipsoid: (r.alt_m * 1e3).round() as i32,
                h_acc: mm(r.std_ned_m[0].hypot(r.std_ned_m[1])),
                v_acc: mm(r.std_ned_m[2]),
                vel_acc: mm(r.std_v_ned_mps[0].hypot(r.std_v_ned_mps[1])),
                hdg_acc: (r.std_rpy_deg[2] * 1e5).round().clamp(0.0, u32::MAX as f64) as u32,
                yaw: 0,
            }))?;
        }

        Ok(())
    }
}

fn run(a: Args) -> Result<(), String> {
    if let Some(node) = a.node.clone() {
        return run_live(&a, &node);
    }
    let (rows, bad) = read_solution_csv(
        &a.from_solution,
        &[
            "std_n_m",
            "std_e_m",
            "std_d_m",
            "std_vn_mps",
            "std_ve_mps",
            "std_vd_mps",
            "std_yaw_deg",
            "mode",
        ],
    )?;
    if rows.is_empty() {
        return Err(format!("{}: no usable rows", a.from_solution));
    }
    let mut bridge = Bridge::new(&a)?;
    let t0 = rows[0].t_s;
    let wall0 = Instant::now();
    for r in &rows {
        if a.realtime {
            let due = Duration::from_secs_f64((r.t_s - t0).max(0.0));
            if let Some(w) = due.checked_sub(wall0.elapsed()) {
                std::thread::sleep(w);
            }
        }
        bridge.push(r, 0)?;
    }
    eprintln!(
        "navfuse-mavlink: {} rows ({} skipped), {} messages sent ({} UDP datagrams refused)",
        rows.len(),
        bad,
        bridge.out.sent,
        bridge.out.udp_errors
    );
    Ok(())
}

/// Age of a pose stamped `t_host_unix_ns` now, clamped to the field's range [µs].
fn age_us(t_host_unix_ns: u64) -> u32 {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    (now.saturating_sub(t_host_unix_ns) / 1000).min(u64::from(u32::MAX)) as u32
}

fn zenoh_config(file: Option<&str>, connect: &[String]) -> Result<zenoh::Config, String> {
    if let Some(f) = file {
        return zenoh::Config::from_file(f).map_err(|e| format!("{f}: {e}"));
    }
    let mut c = zenoh::Config::default();
    if !connect.is_empty() {
        let list = format!(
            "[{}]",
            connect
                .iter()
                .map(|e| format!("{e:?}"))
                .collect::<Vec<_>>()
                .join(",")
        );
        c.insert_json5("connect/endpoints", &list)
            .map_err(|e| e.to_string())?;
        c.insert_json5("scouting/multicast/enabled", "false")
            .map_err(|e| e.to_string())?;
    }
    Ok(c)
}

/// Follows `navfuse/<node>/pose` until `--count` poses or Ctrl-C / SIGTERM. A pose that does not
/// decode is reported (once per kind of error) and skipped; so is one with a non-finite value or not
/// newer than the last.
fn run_live(a: &Args, node: &str) -> Result<(), String> {
    use navfuse_proto::keys;
    let cfg = zenoh_config(a.zenoh_config.as_deref(), &a.connect)?;
    let mut bridge = Bridge::new(a)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|e| format!("runtime: {e}"))?;
    let count = a.count;
    rt.block_on(async move {
        let session = zenoh::open(cfg).await.map_err(|e| format!("zenoh: {e}"))?;
        let sub = session
            .declare_subscriber(keys::pose(node))
            .await
            .map_err(|e| format!("zenoh: {e}"))?;
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .map_err(|e| format!("signal: {e}"))?;
        eprintln!("navfuse-mavlink: following {}", keys::pose(node));
        let (mut n, mut filter) = (0u64, PoseFilter::default());
        loop {
            let sample = tokio::select! {
                s = sub.recv_async() => match s {
                    Ok(s) => s,
                    Err(_) => break,
                },
                _ = tokio::signal::ctrl_c() => break,
                _ = term.recv() => break,
            };
            let (pose, r) = match filter.accept(&sample.payload().to_bytes()) {
                Ok(x) => x,
                Err(reason) => {
                    if let Some(msg) = reason {
                        eprintln!("navfuse-mavlink: {}: {msg} (skipped)", sample.key_expr());
                    }
                    continue;
                }
            };
            bridge.push(&r, age_us(pose.t_host_unix_ns))?;
            n += 1;
            if count > 0 && n >= count {
                break;
            }
        }
        eprintln!(
            "navfuse-mavlink: {n} poses ({} skipped), {} messages sent ({} UDP datagrams refused)",
            filter.skipped, bridge.out.sent, bridge.out.udp_errors
        );
        Ok::<(), String>(())
    })
}

fn main() {
    match parse_args().and_then(run) {
        Ok(()) => {}
        Err(e) => {
            eprintln!("navfuse-mavlink: {e}");
            std::process::exit(2);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedules_hold_their_rate_on_any_solution_rate() {
        let mut e = Every::new(50.0);
        let n = (0..20_000).filter(|k| e.due(*k as f64 / 200.0)).count();
        assert_eq!(n, 5000);
        let mut e = Every::new(10.0);
        let n = (0..1000).filter(|k| e.due(*k as f64 / 100.0)).count();
        assert_eq!(n, 100);
    }
}
