//! navfuse → ROS 2: publishes a navfuse solution as `sensor_msgs/NavSatFix`, `nav_msgs/Odometry`,
//! `sensor_msgs/Imu` and `/tf` the way rmw_zenoh does — CDR payloads on its key expressions, with its
//! attachments and liveliness tokens — so that `ros2 topic list`, `ros2 topic echo` and
//! `ros2 bag record` on a machine running rmw_zenoh see navfuse as a node, with no ROS code here.
//!
//! Fed live by a node's poses over Zenoh (`--node NAME`) or by a solution CSV (`--from-solution`,
//! ../shared/FORMATS.md) at the logged pace (`--realtime`) or as fast as the subscribers take it.
//! By default it joins the ROS 2 graph as rmw_zenoh's nodes do: a peer connecting to the Zenoh
//! router on `tcp/localhost:7447` (`ros2 run rmw_zenoh_cpp rmw_zenohd`), multicast scouting off;
//! `--connect` / `--zenoh-config` replace that.
//!
//! Frames and conversions: see `msgs.rs`. Names and tokens: `graph.rs`.

use navfuse_proto::solution::{PoseFilter, SolutionRow, read_solution_csv};
use navfuse_ros2::graph::{Distro, MsgType, NodeId, Qos, attachment, gid_of, qualify, topic_key};
use navfuse_ros2::msgs::{Frames, IMU, NAV_SAT_FIX, ODOMETRY, Origin, TF_MESSAGE, cdr, messages};
use std::time::{Duration, Instant};

const USAGE: &str = "usage: navfuse-ros2 (--from-solution FILE [--realtime] [--wait-subscriber-s S] \
| --node NAME [--count N]) [--connect ENDPOINT]… [--zenoh-config FILE] [--domain N] [--namespace NS] \
[--node-name NAME] [--world-frame F] [--base-frame F] [--origin LAT,LON,H] [--distro jazzy|humble] \
[--rate HZ] [--gps-week W] [--stamp-offset-s S]";

struct Args {
    from_solution: Option<String>,
    node: Option<String>,
    connect: Vec<String>,
    zenoh_config: Option<String>,
    domain: u32,
    namespace: String,
    node_name: String,
    frames: Frames,
    origin: Option<[f64; 3]>,
    distro: Distro,
    rate_hz: f64,
    realtime: bool,
    wait_subscriber_s: f64,
    stamp_offset_s: f64,
    /// A file's `t_s` are GPS seconds of this week: stamps in UNIX time (UTC).
    gps_week: Option<u16>,
    count: u64,
}

fn parse_args() -> Result<Args, String> {
    let domain = match std::env::var("ROS_DOMAIN_ID") {
        Ok(s) if !s.is_empty() => s
            .parse()
            .map_err(|_| format!("ROS_DOMAIN_ID={s} is not a domain id"))?,
        _ => 0,
    };
    let mut a = Args {
        from_solution: None,
        node: None,
        connect: Vec::new(),
        zenoh_config: None,
        domain,
        namespace: String::new(),
        node_name: "navfuse".into(),
        frames: Frames {
            world: "map".into(),
            body: "base_link".into(),
        },
        origin: None,
        distro: Distro::Jazzy,
        rate_hz: 0.0,
        realtime: false,
        wait_subscriber_s: 2.0,
        stamp_offset_s: 0.0,
        gps_week: None,
        count: 0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        if k == "--realtime" {
            a.realtime = true;
            continue;
        }
        if k == "-h" || k == "--help" {
            println!("{USAGE}");
            std::process::exit(0);
        }
        let v = it
            .next()
            .ok_or_else(|| format!("{k} needs a value\n{USAGE}"))?;
        let num = |v: &str| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("{k} {v}: not a number"))
        };
        match k.as_str() {
            "--from-solution" => a.from_solution = Some(v),
            "--node" => a.node = Some(v),
            "--connect" => a.connect.push(v),
            "--zenoh-config" => a.zenoh_config = Some(v),
            "--domain" => {
                a.domain = v
                    .parse()
                    .map_err(|_| format!("--domain {v}: not a domain id"))?
            }
            "--namespace" => {
                if !(v.is_empty() || v.starts_with('/')) || v.contains("//") || v.ends_with('/') {
                    return Err(format!(
                        "--namespace {v}: a ROS namespace is empty or /name[/name…]"
                    ));
                }
                a.namespace = v
            }
            "--node-name" => a.node_name = v,
            "--world-frame" => a.frames.world = v,
            "--base-frame" => a.frames.body = v,
            "--origin" => {
                let p: Result<Vec<f64>, String> = v.split(',').map(num).collect();
                match p?.as_slice() {
                    [lat, lon, h] if lat.abs() <= 90.0 => a.origin = Some([*lat, *lon, *h]),
                    _ => return Err(format!("--origin {v}: give LAT_DEG,LON_DEG,H_M")),
                }
            }
            "--distro" => {
                a.distro = match v.as_str() {
                    "jazzy" | "kilted" | "rolling" => Distro::Jazzy,
                    "humble" => Distro::Humble,
                    _ => return Err(format!("--distro {v}: jazzy (and later) or humble")),
                }
            }
            "--rate" => a.rate_hz = num(&v)?.max(0.0),
            "--wait-subscriber-s" => a.wait_subscriber_s = num(&v)?.max(0.0),
            "--stamp-offset-s" => a.stamp_offset_s = num(&v)?,
            "--gps-week" => {
                a.gps_week = Some(
                    v.parse()
                        .map_err(|_| format!("--gps-week {v}: a GPS week number (0–65535)"))?,
                )
            }
            "--count" => a.count = v.parse().map_err(|_| format!("--count {v}: not a count"))?,
            _ => return Err(format!("unknown option {k}\n{USAGE}")),
        }
    }
    let valid_name = |s: &str| {
        !s.is_empty()
            && !s.starts_with(|c: char| c.is_ascii_digit())
            && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
    };
    if !valid_name(&a.node_name) {
        return Err(format!(
            "--node-name {}: letters, digits and _, not starting with a digit",
            a.node_name
        ));
    }
    match (&a.from_solution, &a.node) {
        (Some(_), None) | (None, Some(_)) => Ok(a),
        _ => Err(format!("give --from-solution FILE or --node NAME\n{USAGE}")),
    }
}

/// rmw_zenoh's default session (a peer of the local router, no multicast scouting) unless told
/// otherwise.
fn zenoh_config(file: Option<&str>, connect: &[String]) -> Result<zenoh::Config, String> {
    if let Some(f) = file {
        return zenoh::Config::from_file(f).map_err(|e| format!("{f}: {e}"));
    }
    let endpoints: Vec<String> = if connect.is_empty() {
        vec!["tcp/localhost:7447".into()]
    } else {
        connect.to_vec()
    };
    let list: Vec<String> = endpoints.iter().map(|e| format!("{e:?}")).collect();
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("connect/endpoints", format!("[{}]", list.join(","))),
        ("scouting/multicast/enabled", "false".into()),
    ] {
        c.insert_json5(k, &v)
            .map_err(|e| format!("zenoh config {k}: {e}"))?;
    }
    Ok(c)
}

/// One ROS 2 publisher: its Zenoh publisher, its liveliness token and its sequence.
struct Topic {
    publisher: zenoh::pubsub::Publisher<'static>,
    _token: zenoh::liveliness::LivelinessToken,
    gid: [u8; 16],
    /// The last sample's sequence number (from 1), so also the samples put: a failed put ends the
    /// bridge.
    seq: i64,
    fq_name: String,
}

impl Topic {
    async fn put(&mut self, payload: Vec<u8>) -> Result<(), String> {
        self.seq += 1;
        let att = attachment(self.seq, unix_ns() as i64, &self.gid);
        self.publisher
            .put(payload)
            .attachment(att.to_vec())
            .await
            .map_err(|e| format!("{}: {e}", self.fq_name))?;
        Ok(())
    }
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The node on the graph, its four publishers, and the state of the row stream.
struct Bridge {
    _node_token: zenoh::liveliness::LivelinessToken,
    fix: Topic,
    odom: Topic,
    imu: Topic,
    tf: Topic,
    origin: Option<Origin>,
    frames: Frames,
    prev: Option<SolutionRow>,
    period_s: f64,
    next_t: f64,
}

impl Bridge {
    async fn new(
        session: &zenoh::Session,
        a: &Args,
        congestion: zenoh::qos::CongestionControl,
    ) -> Result<Bridge, String> {
        let node = NodeId {
            domain: a.domain,
            zid: session.zid().to_string(),
            node_id: 0,
            enclave: String::new(),
            namespace: a.namespace.clone(),
            name: a.node_name.clone(),
        };
        let z = |e: zenoh::Error| format!("zenoh: {e}");
        let node_token = session
            .liveliness()
            .declare_token(node.node_token())
            .await
            .map_err(z)?;
        let mut entity = 0u32;
        let mut topic = async |name: &str, ty: &MsgType| -> Result<Topic, String> {
            entity += 1;
            let fq_name = qualify(&a.namespace, name);
            let token = node.entity_token(entity, "MP", &fq_name, ty, a.distro, &Qos::DEFAULT);
            let publisher = session
                .declare_publisher(topic_key(a.domain, &fq_name, ty, a.distro))
                .congestion_control(congestion)
                .await
                .map_err(z)?;
            let tok = session
                .liveliness()
                .declare_token(token.clone())
                .await
                .map_err(z)?;
            eprintln!("navfuse-ros2: publishing {fq_name} [{}]", ty.ros_name);
            Ok(Topic {
                publisher,
                _token: tok,
                gid: gid_of(&token),
                seq: 0,
                fq_name,
            })
        };
        let fix = topic("navfuse/fix", &NAV_SAT_FIX).await?;
        let odom = topic("navfuse/odom", &ODOMETRY).await?;
        let imu = topic("navfuse/imu", &IMU).await?;
        let tf = topic("/tf", &TF_MESSAGE).await?;
        Ok(Bridge {
            _node_token: node_token,
            fix,
            odom,
            imu,
            tf,
            origin: a.origin.map(|[la, lo, h]| Origin::new(la, lo, h)),
            frames: a.frames.clone(),
            prev: None,
            period_s: if a.rate_hz > 0.0 {
                1.0 / a.rate_hz
            } else {
                0.0
            },
            next_t: f64::NEG_INFINITY,
        })
    }

    fn topics(&self) -> [&Topic; 4] {
        [&self.fix, &self.odom, &self.imu, &self.tf]
    }

    /// Waits up to `s` seconds for any subscriber to match one of the topics.
    async fn wait_for_subscriber(&self, s: f64) -> bool {
        let until = Instant::now() + Duration::from_secs_f64(s);
        loop {
            for t in self.topics() {
                if t.publisher
                    .matching_status()
                    .await
                    .is_ok_and(|m| m.matching())
                {
                    return true;
                }
            }
            if Instant::now() >= until {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Publishes row `r` stamped `stamp_ns` (unless the rate says it is not due).
    async fn push(&mut self, r: &SolutionRow, stamp_ns: i64) -> Result<bool, String> {
        if self.period_s > 0.0 {
            if r.t_s < self.next_t - 1e-9 {
                return Ok(false);
            }
            // On a fixed grid, so that the rate is the configured one whatever the input's rate.
            self.next_t = if self.next_t.is_finite() {
                (self.next_t + self.period_s).max(r.t_s - self.period_s)
            } else {
                r.t_s + self.period_s
            };
        }
        let origin = *self.origin.get_or_insert_with(|| {
            eprintln!(
                "navfuse-ros2: world frame origin {:.9}, {:.9}, {:.3} m (the first row)",
                r.lat_deg, r.lon_deg, r.alt_m
            );
            Origin::new(r.lat_deg, r.lon_deg, r.alt_m)
        });
        let m = messages(r, self.prev.as_ref(), &origin, stamp_ns, &self.frames);
        self.prev = Some(*r);
        self.fix.put(cdr(&m.fix)).await?;
        self.odom.put(cdr(&m.odom)).await?;
        self.imu.put(cdr(&m.imu)).await?;
        self.tf.put(cdr(&m.tf)).await?;
        Ok(true)
    }

    fn summary(&self) -> String {
        self.topics()
            .iter()
            .map(|t| format!("{} {}", t.fq_name, t.seq))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

async fn run(a: Args) -> Result<(), String> {
    let rows = match &a.from_solution {
        Some(f) => {
            let (rows, bad) = read_solution_csv(f, &[])?;
            if rows.is_empty() {
                return Err(format!("{f}: no usable rows ({bad} skipped)"));
            }
            Some((rows, bad))
        }
        None => None,
    };
    let cfg = zenoh_config(a.zenoh_config.as_deref(), &a.connect)?;
    let session = zenoh::open(cfg).await.map_err(|e| format!("zenoh: {e}"))?;
    let result = match rows {
        Some((rows, bad)) => run_file(&session, &a, &rows, bad).await,
        None => run_live(&session, &a).await,
    };
    session.close().await.map_err(|e| format!("zenoh: {e}"))?;
    result
}

/// The ROS time of a file's row: its `t_s` (plus the offset) as seconds, or, given the GPS week, the
/// UTC instant of GPS time (week, `t_s`): TAI − 37 s (the TAI − UTC of every date since 2017).
fn file_stamp_ns(t_s: f64, gps_week: Option<u16>, offset_s: f64) -> i64 {
    match gps_week {
        Some(w) => {
            navfuse_proto::tai_ns_of_gps(w, t_s) as i64 - 37_000_000_000
                + (offset_s * 1e9).round() as i64
        }
        None => ((t_s + offset_s) * 1e9).round() as i64,
    }
}

/// Re-sends a solution file. Nothing is dropped: a slow subscriber slows the replay down.
async fn run_file(
    session: &zenoh::Session,
    a: &Args,
    rows: &[SolutionRow],
    bad: u64,
) -> Result<(), String> {
    let mut bridge = Bridge::new(session, a, zenoh::qos::CongestionControl::Block).await?;
    if a.wait_subscriber_s > 0.0 && !bridge.wait_for_subscriber(a.wait_subscriber_s).await {
        eprintln!(
            "navfuse-ros2: no subscriber after {} s; publishing anyway",
            a.wait_subscriber_s
        );
    }
    let t0 = rows[0].t_s;
    let wall0 = Instant::now();
    let mut published = 0u64;
    for r in rows {
        if a.realtime {
            let due = Duration::from_secs_f64((r.t_s - t0).max(0.0));
            if let Some(w) = due.checked_sub(wall0.elapsed()) {
                tokio::time::sleep(w).await;
            }
        }
        let stamp = file_stamp_ns(r.t_s, a.gps_week, a.stamp_offset_s);
        published += u64::from(bridge.push(r, stamp).await?);
    }
    // Let the last samples leave before the tokens go (a subscriber sees the node vanish).
    tokio::time::sleep(Duration::from_millis(300)).await;
    eprintln!(
        "navfuse-ros2: {} rows ({bad} skipped), {published} published: {}",
        rows.len(),
        bridge.summary()
    );
    Ok(())
}

/// Follows `navfuse/<node>/pose` until `--count` poses or Ctrl-C / SIGTERM. Live, a slow subscriber
/// loses samples rather than delaying the others. A pose that does not decode is reported (once per
/// kind of error) and skipped; so is one with a non-finite value or not newer than the last.
async fn run_live(session: &zenoh::Session, a: &Args) -> Result<(), String> {
    use navfuse_proto::keys;
    let node = a.node.as_deref().unwrap_or_default();
    let mut bridge = Bridge::new(session, a, zenoh::qos::CongestionControl::Drop).await?;
    let sub = session
        .declare_subscriber(keys::pose(node))
        .await
        .map_err(|e| format!("zenoh: {e}"))?;
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .map_err(|e| format!("signal: {e}"))?;
    eprintln!("navfuse-ros2: following {}", keys::pose(node));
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
                    eprintln!("navfuse-ros2: {}: {msg} (skipped)", sample.key_expr());
                }
                continue;
            }
        };
        let stamp = pose.t_host_unix_ns as i64 + (a.stamp_offset_s * 1e9).round() as i64;
        bridge.push(&r, stamp).await?;
        n += 1;
        if a.count > 0 && n >= a.count {
            break;
        }
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    eprintln!(
        "navfuse-ros2: {n} poses ({} skipped): {}",
        filter.skipped,
        bridge.summary()
    );
    Ok(())
}

fn main() {
    let r = parse_args().and_then(|a| {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(|e| format!("runtime: {e}"))?
            .block_on(run(a))
    });
    if let Err(e) = r {
        eprintln!("navfuse-ros2: {e}");
        std::process::exit(2);
    }
}

#[cfg(test)]
mod tests {
    use super::file_stamp_ns;

    #[test]
    fn gps_week_seconds_become_utc() {
        // GPS week 2400 starts 2026-01-04 00:00:00 GPS = 2026-01-03 23:59:42 UTC (18 leap seconds):
        // 315 964 800 + 2400 · 604 800 − 18 s after the UNIX epoch.
        let want = (315_964_800i64 + 2400 * 604_800 - 18) * 1_000_000_000;
        assert_eq!(file_stamp_ns(0.0, Some(2400), 0.0), want);
        assert_eq!(file_stamp_ns(1.5, Some(2400), 0.0), want + 1_500_000_000);
        assert_eq!(file_stamp_ns(2.25, None, -1.0), 1_250_000_000);
    }
}
