//! The live node: serial tasks → fuser task → Zenoh publisher task, and the recorder, joined by
//! bounded channels; clean shutdown on Ctrl-C/SIGTERM (tasks stop, the recorder flushes, the last pose
//! goes out as `degraded`, exit code 0). SIGHUP starts a new recording part.
//!
//! Channels: the ports → fuser channel blocks when full (the kernel buffers the serial bytes meanwhile;
//! nothing is lost); fuser → recorder never blocks (navigation never waits for a slow or full disk:
//! records that do not fit are dropped, counted and reported in health as the port "recording");
//! fuser → publisher drops poses when the publisher falls behind (a gimbal wants the newest pose, not a
//! queue) and counts them. The Zenoh session is opened by the publisher task and retried until it
//! opens (a router that is down at start-up): navigation and recording run meanwhile.
//!
//! A panic in any task cancels the node: the tasks stop, the recording is flushed, and `run` returns an
//! error, so the process exits non-zero and the supervisor (systemd `Restart=on-failure`) restarts it.

use super::clock::{HostClock, utc_now_rfc3339};
use super::recorder::Recorder;
use super::serial::{self, PortTask};
use crate::fuse::fuser::HostOrigin;
use crate::fuse::record::{PortInfo, Record, RecordingHeader};
use crate::fuse::{Fuser, Input, Output};
use crate::node_config::LoadedNode;
use navfuse_proto::{self as proto, Versioned, keys};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// What the port tasks and the tick send the fuser (and the recorder records).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NodeMsg {
    Data {
        port: usize,
        t_host_ns: u64,
        bytes: Vec<u8>,
    },
    PortLost {
        port: usize,
        t_host_ns: u64,
    },
    PortRestored {
        port: usize,
        t_host_ns: u64,
    },
    Tick {
        t_host_ns: u64,
    },
}

impl NodeMsg {
    pub fn as_input(&self) -> Input<'_> {
        match self {
            NodeMsg::Data {
                port,
                t_host_ns,
                bytes,
            } => Input::Data {
                port: *port,
                t_host_ns: *t_host_ns,
                bytes,
            },
            NodeMsg::PortLost { port, t_host_ns } => Input::PortLost {
                port: *port,
                t_host_ns: *t_host_ns,
            },
            NodeMsg::PortRestored { port, t_host_ns } => Input::PortRestored {
                port: *port,
                t_host_ns: *t_host_ns,
            },
            NodeMsg::Tick { t_host_ns } => Input::Tick {
                t_host_ns: *t_host_ns,
            },
        }
    }

    pub fn to_record(&self) -> Record {
        match self {
            NodeMsg::Data {
                port,
                t_host_ns,
                bytes,
            } => Record::Data {
                port: *port as u8,
                t_host_ns: *t_host_ns,
                bytes: bytes.clone(),
            },
            NodeMsg::PortLost { port, t_host_ns } => Record::PortLost {
                port: *port as u8,
                t_host_ns: *t_host_ns,
            },
            NodeMsg::PortRestored { port, t_host_ns } => Record::PortRestored {
                port: *port as u8,
                t_host_ns: *t_host_ns,
            },
            NodeMsg::Tick { t_host_ns } => Record::Tick {
                t_host_ns: *t_host_ns,
            },
        }
    }

    pub fn from_record(r: Record) -> NodeMsg {
        match r {
            Record::Data {
                port,
                t_host_ns,
                bytes,
            } => NodeMsg::Data {
                port: port as usize,
                t_host_ns,
                bytes,
            },
            Record::PortLost { port, t_host_ns } => NodeMsg::PortLost {
                port: port as usize,
                t_host_ns,
            },
            Record::PortRestored { port, t_host_ns } => NodeMsg::PortRestored {
                port: port as usize,
                t_host_ns,
            },
            Record::Tick { t_host_ns } => NodeMsg::Tick { t_host_ns },
        }
    }
}

/// The recording header of a node configuration.
pub fn recording_header(cfg: &LoadedNode, origin: HostOrigin) -> RecordingHeader {
    RecordingHeader {
        node: cfg.node.node.name.clone(),
        navfuse_version: env!("CARGO_PKG_VERSION").into(),
        started_utc: utc_now_rfc3339(),
        ports: cfg
            .node
            .ports
            .iter()
            .map(|p| PortInfo {
                name: p.name.clone(),
                kind: p.kind.clone(),
                protocol: p.protocol.clone(),
                path: p.path.clone(),
            })
            .collect(),
        config_toml: cfg.node_toml.clone(),
        navigation_toml: cfg.navigation_toml.clone(),
        part: 0,
        host_monotonic_origin_ns: origin.monotonic_ns,
        host_realtime_origin_ns: origin.realtime_ns,
    }
}

/// Latencies (arrival of the last byte → pose handed to the publisher) of one health period [µs].
#[derive(Default)]
struct Latency {
    v: Vec<f32>,
}

impl Latency {
    fn take(&mut self) -> (f32, f32, f32) {
        if self.v.is_empty() {
            return (-1.0, -1.0, -1.0);
        }
        self.v.sort_by(f32::total_cmp);
        let q = |p: f64| {
            self.v[((p * (self.v.len() - 1) as f64).round() as usize).min(self.v.len() - 1)]
        };
        let r = (q(0.5), q(0.99), *self.v.last().expect("non-empty"));
        self.v.clear();
        r
    }
}

struct Shared {
    last_pose: Option<proto::Pose>,
    mode: proto::Mode,
}

/// Options of `navfuse run` beyond the config file.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Overrides `[record] dir` (empty string: no recording).
    pub record_dir: Option<String>,
}

/// What the fuser sends the recorder.
enum RecMsg {
    Record(Record),
    /// SIGHUP: start a new part.
    Rotate,
}

/// The recorder's state, for health.
#[derive(Default)]
struct RecState {
    /// Records dropped because the recorder fell behind (slow disk) or stopped (full disk).
    dropped: std::sync::atomic::AtomicU64,
    /// The recorder stopped on a write error.
    failed: std::sync::atomic::AtomicBool,
}

static PANICKED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Makes any panic cancel the node (after the default report), and remembers it.
fn cancel_on_panic(cancel: CancellationToken) {
    let prev = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        PANICKED.store(true, std::sync::atomic::Ordering::SeqCst);
        prev(info);
        cancel.cancel();
    }));
}

/// Runs the node until Ctrl-C or SIGTERM.
pub async fn run(cfg: LoadedNode, opts: RunOptions) -> anyhow::Result<()> {
    let clock = HostClock::new();
    let mut fcfg = cfg.fuser_config()?;
    fcfg.host_origin = clock.host_origin();
    let name = cfg.node.node.name.clone();

    let cancel = CancellationToken::new();
    cancel_on_panic(cancel.clone());
    let tracker = TaskTracker::new();
    let (tx, mut rx) = mpsc::channel::<NodeMsg>(1024);
    let (out_tx, mut out_rx) = mpsc::channel::<proto::Pose>(64);
    let (health_tx, mut health_rx) = mpsc::channel::<proto::Health>(8);

    // Recorder.
    let record_dir = opts
        .record_dir
        .clone()
        .unwrap_or_else(|| cfg.node.record.dir.clone());
    let rec_state = Arc::new(RecState::default());
    let (rec_tx, rec_task) = if record_dir.is_empty() {
        (None, None)
    } else {
        let stem = format!(
            "{name}-{}",
            utc_now_rfc3339()
                .replace([':', '-'], "")
                .trim_end_matches('Z')
        );
        let dir = PathBuf::from(&record_dir);
        let mut rec = Recorder::create(
            &dir,
            &stem,
            recording_header(&cfg, clock.host_origin()),
            (cfg.node.record.rotate_mb * 1e6) as u64,
        )?;
        tracing::info!("recording to {}", rec.files[0].display());
        let (rtx, mut rrx) = mpsc::channel::<RecMsg>(8192);
        let state = rec_state.clone();
        let handle = tokio::task::spawn_blocking(move || -> Vec<PathBuf> {
            let mut last_sync = std::time::Instant::now();
            let mut step = |rec: &mut Recorder, m: RecMsg| -> std::io::Result<()> {
                match m {
                    RecMsg::Record(r) => rec.write(&r)?,
                    RecMsg::Rotate => {
                        rec.rotate()?;
                        tracing::info!(
                            "SIGHUP: recording to {}",
                            rec.files
                                .last()
                                .map(|p| p.display().to_string())
                                .unwrap_or_default()
                        );
                    }
                }
                if last_sync.elapsed() >= Duration::from_secs(1) {
                    rec.sync()?;
                    last_sync = std::time::Instant::now();
                }
                Ok(())
            };
            while let Some(m) = rrx.blocking_recv() {
                if let Err(e) = step(&mut rec, m) {
                    // A full or failing disk: stop recording (once, loudly); navigation goes on.
                    tracing::error!("recording stopped: {e}");
                    state
                        .failed
                        .store(true, std::sync::atomic::Ordering::SeqCst);
                    break;
                }
            }
            drop(rrx);
            if let Err(e) = rec.sync() {
                tracing::error!("recording: final sync: {e}");
            }
            rec.files
        });
        (Some(rtx), Some(handle))
    };

    // Signals.
    {
        let cancel = cancel.clone();
        let rec_tx = rec_tx.clone();
        tracker.spawn(async move {
            use tokio::signal::unix::{SignalKind, signal};
            let mut term = signal(SignalKind::terminate()).expect("SIGTERM handler");
            let mut hup = signal(SignalKind::hangup()).expect("SIGHUP handler");
            loop {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => break,
                    _ = term.recv() => break,
                    _ = hup.recv() => {
                        if let Some(r) = &rec_tx {
                            let _ = r.try_send(RecMsg::Rotate);
                        }
                    }
                    _ = cancel.cancelled() => break,
                }
            }
            tracing::info!("shutting down");
            cancel.cancel();
        });
    }
    // Ports.
    for (i, p) in cfg.node.ports.iter().enumerate() {
        let task = PortTask {
            index: i,
            name: p.name.clone(),
            // Like the recording directory, relative to the working directory (as `replay --to-pty DIR`).
            path: p.path.clone(),
            baud: p.baud,
        };
        tracker.spawn(serial::run(task, tx.clone(), clock, cancel.clone()));
    }
    // The tick (10 Hz): a silent IMU shows within 0.1 s of `imu_silent_s`; health at 1 Hz.
    {
        let tx = tx.clone();
        let cancel = cancel.clone();
        tracker.spawn(async move {
            let mut iv = tokio::time::interval(Duration::from_millis(100));
            loop {
                tokio::select! {
                    _ = cancel.cancelled() => return,
                    _ = iv.tick() => {
                        if tx.send(NodeMsg::Tick { t_host_ns: clock.now_ns() }).await.is_err() {
                            return;
                        }
                    }
                }
            }
        });
    }
    drop(tx);
    // Fuser.
    let shared = Arc::new(Mutex::new(Shared {
        last_pose: None,
        mode: proto::Mode::Align,
    }));
    let fuser_shared = shared.clone();
    let fuser_rec = rec_state.clone();
    let fuser_task = tokio::task::spawn_blocking(move || {
        let mut fuser = Fuser::new(fcfg);
        let mut out = Vec::new();
        let mut lat = Latency::default();
        let mut dropped: u64 = 0;
        // Fault injection for the test suite: a panic in the fuser after this many messages.
        let panic_after: Option<u64> = std::env::var("NAVFUSE_INJECT_PANIC_AFTER_MSGS")
            .ok()
            .and_then(|v| v.parse().ok());
        let mut n_msgs: u64 = 0;
        while let Some(msg) = rx.blocking_recv() {
            n_msgs += 1;
            if panic_after.is_some_and(|n| n_msgs > n) {
                panic!("injected fault: the fuser panics after {n_msgs} messages");
            }
            if let Some(r) = &rec_tx {
                if r.try_send(RecMsg::Record(msg.to_record())).is_err() {
                    fuser_rec
                        .dropped
                        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            }
            fuser.push(msg.as_input(), &mut out);
            for o in out.drain(..) {
                match o {
                    Output::Pose(p) => {
                        if let NodeMsg::Data { t_host_ns, .. } = &msg {
                            lat.v
                                .push((clock.now_ns().saturating_sub(*t_host_ns)) as f32 * 1e-3);
                        }
                        if let Ok(mut s) = fuser_shared.lock() {
                            s.last_pose = Some(p);
                            s.mode = p.mode;
                        }
                        if out_tx.try_send(p).is_err() {
                            dropped += 1;
                        }
                    }
                    Output::Heading(_) => {}
                    Output::Health(mut h) => {
                        if rec_tx.is_some() {
                            h.ports.push(recording_health(&fuser_rec));
                        }
                        let (p50, p99, max) = lat.take();
                        h.latency_p50_us = p50;
                        h.latency_p99_us = p99;
                        h.latency_max_us = max;
                        if dropped > 0 {
                            tracing::warn!("{dropped} poses dropped: the publisher fell behind");
                            dropped = 0;
                        }
                        let _ = health_tx.try_send(h);
                    }
                }
            }
        }
        // Shutdown: the last pose, marked degraded.
        if let Some(p) = fuser.final_pose() {
            let _ = out_tx.blocking_send(p);
        }
    });
    // Publisher (opens the Zenoh session, retried) and the status queryable.
    let started = std::time::Instant::now();
    let summary = cfg.summary();
    let zcfg = cfg.node.zenoh.clone();
    let base_dir = cfg.base_dir.clone();
    let pub_cancel = cancel.clone();
    let publisher = tokio::spawn(async move {
        let session = loop {
            match super::zenoh_io::open(&zcfg, &base_dir).await {
                Ok(s) => break s,
                Err(e) => {
                    tracing::warn!("{e}; retrying in 2 s (navigation and recording go on)");
                    // Poses and health meanwhile are dropped: only the newest matter.
                    let wait = tokio::time::sleep(Duration::from_secs(2));
                    tokio::pin!(wait);
                    loop {
                        tokio::select! {
                            _ = pub_cancel.cancelled() => return,
                            _ = &mut wait => break,
                            p = out_rx.recv() => if p.is_none() { return },
                            _ = health_rx.recv() => {}
                        }
                    }
                }
            }
        };
        if let Err(e) = publish(
            &session,
            &name,
            started,
            summary,
            shared,
            &pub_cancel,
            &mut out_rx,
            &mut health_rx,
        )
        .await
        {
            tracing::error!("{e}");
        }
        if let Err(e) = session.close().await {
            tracing::warn!("zenoh close: {e}");
        }
    });
    tracker.close();
    tracker.wait().await;
    let fuser_result = fuser_task.await;
    let _ = publisher.await;
    if let Some(h) = rec_task {
        match h.await {
            Ok(files) => {
                for f in files {
                    tracing::info!("recorded {}", f.display());
                }
            }
            Err(e) => tracing::error!("recorder task: {e}"),
        }
    }
    fuser_result.map_err(|e| anyhow::anyhow!("fuser task: {e}"))?;
    if PANICKED.load(std::sync::atomic::Ordering::SeqCst) {
        anyhow::bail!(
            "a task panicked: the node stopped (recording flushed) so that it is restarted"
        );
    }
    Ok(())
}

/// The recorder as a pseudo-port of the health message: `connected` while it writes, `rejected` the
/// records it dropped (a slow or full disk), `parse_errors` 1 once it stopped on a write error.
fn recording_health(st: &RecState) -> proto::PortHealth {
    let failed = st.failed.load(std::sync::atomic::Ordering::SeqCst);
    proto::PortHealth {
        name: "recording".into(),
        kind: "recorder".into(),
        connected: !failed,
        lost_count: failed as u32,
        rate_hz: 0.0,
        last_seen_age_s: -1.0,
        bytes: 0,
        frames: 0,
        parse_errors: failed as u64,
        skipped_bytes: 0,
        rejected: st.dropped.load(std::sync::atomic::Ordering::Relaxed),
    }
}

/// Declares the publishers and the status queryable on an open session and forwards poses and health
/// until the channels close or the node is cancelled.
#[allow(clippy::too_many_arguments)]
async fn publish(
    session: &zenoh::Session,
    name: &str,
    started: std::time::Instant,
    summary: String,
    shared: Arc<Mutex<Shared>>,
    cancel: &CancellationToken,
    out_rx: &mut mpsc::Receiver<proto::Pose>,
    health_rx: &mut mpsc::Receiver<proto::Health>,
) -> anyhow::Result<()> {
    let zerr = |what: &'static str| move |e: zenoh::Error| anyhow::anyhow!("zenoh {what}: {e}");
    let enc = |m: &str| {
        zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(proto::encoding_schema(m))
    };
    let pose_pub = session
        .declare_publisher(keys::pose(name))
        .encoding(enc("Pose"))
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .await
        .map_err(zerr("publisher"))?;
    let heading_pub = session
        .declare_publisher(keys::heading(name))
        .encoding(enc("Heading"))
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .await
        .map_err(zerr("publisher"))?;
    let health_pub = session
        .declare_publisher(keys::health(name))
        .encoding(enc("Health"))
        .await
        .map_err(zerr("publisher"))?;
    let queryable = session
        .declare_queryable(keys::status(name))
        .await
        .map_err(zerr("queryable"))?;
    // Present while this session lives: subscribers see the node appear and vanish.
    let _alive = session
        .liveliness()
        .declare_token(keys::alive(name))
        .await
        .map_err(zerr("liveliness"))?;
    tracing::info!("publishing on navfuse/{name}/*");
    loop {
        tokio::select! {
            p = out_rx.recv() => {
                let Some(p) = p else { break };
                let _ = pose_pub.put(p.encode()).await;
                let _ = heading_pub.put(crate::fuse::fuser::heading_of(&p).encode()).await;
            }
            h = health_rx.recv() => {
                if let Some(h) = h {
                    let _ = health_pub.put(h.encode()).await;
                }
            }
            q = queryable.recv_async() => {
                let Ok(q) = q else { break };
                let (last_pose, mode) = match shared.lock() {
                    Ok(s) => (s.last_pose, s.mode),
                    Err(_) => (None, proto::Mode::Degraded),
                };
                let st = proto::Status {
                    schema: proto::SCHEMA_VERSION,
                    minor: proto::SCHEMA_MINOR,
                    node: name.to_string(),
                    version: env!("CARGO_PKG_VERSION").into(),
                    config: summary.clone(),
                    uptime_s: started.elapsed().as_secs_f64(),
                    mode,
                    last_pose,
                };
                let _ = q
                    .reply(q.key_expr().clone(), st.encode())
                    .encoding(enc("Status"))
                    .await;
            }
            _ = cancel.cancelled(), if out_rx.is_closed() => break,
        }
    }
    Ok(())
}
