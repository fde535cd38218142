//! The live node: serial tasks → fuser task → Zenoh publisher task, and the recorder, joined by
//! bounded channels; clean shutdown on Ctrl-C/SIGTERM (tasks stop, the recorder flushes, the last pose
//! goes out as `degraded`, exit code 0).
//!
//! Channels: the ports → fuser channel blocks when full (the kernel buffers the serial bytes meanwhile;
//! nothing is lost); fuser → recorder blocks too (the flight log loses nothing); fuser → publisher
//! drops poses when the publisher falls behind (a gimbal wants the newest pose, not a queue) and
//! counts them.

use super::clock::{HostClock, utc_now_rfc3339};
use super::recorder::Recorder;
use super::serial::{self, PortTask};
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
pub fn recording_header(cfg: &LoadedNode) -> RecordingHeader {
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

/// Runs the node until Ctrl-C or SIGTERM.
pub async fn run(cfg: LoadedNode, opts: RunOptions) -> anyhow::Result<()> {
    let clock = HostClock::new();
    let fcfg = cfg.fuser_config()?;
    let name = cfg.node.node.name.clone();
    let session = super::zenoh_io::open(&cfg.node.zenoh, &cfg.base_dir).await?;
    let pose_pub = session
        .declare_publisher(keys::pose(&name))
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?;
    let heading_pub = session
        .declare_publisher(keys::heading(&name))
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?;
    let health_pub = session
        .declare_publisher(keys::health(&name))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?;
    let queryable = session
        .declare_queryable(keys::status(&name))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh queryable: {e}"))?;

    let cancel = CancellationToken::new();
    let tracker = TaskTracker::new();
    let (tx, mut rx) = mpsc::channel::<NodeMsg>(1024);
    let (out_tx, mut out_rx) = mpsc::channel::<proto::Pose>(64);
    let (health_tx, mut health_rx) = mpsc::channel::<proto::Health>(8);

    // Signals.
    {
        let cancel = cancel.clone();
        tracker.spawn(async move {
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                    .expect("SIGTERM handler");
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
                _ = cancel.cancelled() => {}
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
    // The 1 Hz tick.
    {
        let tx = tx.clone();
        let cancel = cancel.clone();
        tracker.spawn(async move {
            let mut iv = tokio::time::interval(Duration::from_secs(1));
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
    // Recorder.
    let record_dir = opts
        .record_dir
        .clone()
        .unwrap_or_else(|| cfg.node.record.dir.clone());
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
            recording_header(&cfg),
            (cfg.node.record.rotate_mb * 1e6) as u64,
        )?;
        tracing::info!("recording to {}", rec.files[0].display());
        let (rtx, mut rrx) = mpsc::channel::<Record>(8192);
        let handle = tokio::task::spawn_blocking(move || -> std::io::Result<Vec<PathBuf>> {
            let mut last_sync = std::time::Instant::now();
            while let Some(r) = rrx.blocking_recv() {
                rec.write(&r)?;
                if last_sync.elapsed() >= Duration::from_secs(1) {
                    rec.sync()?;
                    last_sync = std::time::Instant::now();
                }
            }
            rec.sync()?;
            Ok(rec.files)
        });
        (Some(rtx), Some(handle))
    };
    // Fuser.
    let shared = Arc::new(Mutex::new(Shared {
        last_pose: None,
        mode: proto::Mode::Align,
    }));
    let fuser_shared = shared.clone();
    let fuser_task = tokio::task::spawn_blocking(move || {
        let mut fuser = Fuser::new(fcfg);
        let mut out = Vec::new();
        let mut lat = Latency::default();
        let mut dropped: u64 = 0;
        while let Some(msg) = rx.blocking_recv() {
            if let Some(r) = &rec_tx {
                if r.blocking_send(msg.to_record()).is_err() {
                    tracing::error!("the recorder stopped");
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
    // Publisher.
    let publisher = tokio::spawn(async move {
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
            }
        }
    });
    // Status queryable.
    let started = std::time::Instant::now();
    let summary = cfg.summary();
    let status_name = name.clone();
    let status_cancel = cancel.clone();
    tracker.spawn(async move {
        loop {
            let q = tokio::select! {
                _ = status_cancel.cancelled() => return,
                q = queryable.recv_async() => q,
            };
            let Ok(q) = q else { return };
            let (last_pose, mode) = match shared.lock() {
                Ok(s) => (s.last_pose, s.mode),
                Err(_) => (None, proto::Mode::Degraded),
            };
            let st = proto::Status {
                schema: proto::SCHEMA_VERSION,
                node: status_name.clone(),
                version: env!("CARGO_PKG_VERSION").into(),
                config: summary.clone(),
                uptime_s: started.elapsed().as_secs_f64(),
                mode,
                last_pose,
            };
            let _ = q.reply(q.key_expr().clone(), st.encode()).await;
        }
    });
    tracker.close();
    tracker.wait().await;
    fuser_task
        .await
        .map_err(|e| anyhow::anyhow!("fuser task: {e}"))?;
    let _ = publisher.await;
    if let Some(h) = rec_task {
        let files = h
            .await
            .map_err(|e| anyhow::anyhow!("recorder task: {e}"))??;
        for f in files {
            tracing::info!("recorded {}", f.display());
        }
    }
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("zenoh close: {e}"))?;
    Ok(())
}
