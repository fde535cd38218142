//! One task per serial port: read whatever the port delivers, stamp it with the host clock on
//! arrival, hand it to the fuser. A port that disappears (USB unplugged, cable cut, the writer of a
//! pseudo-terminal gone) is reported lost and reopened with backoff until it is back; the node never
//! exits for it.

use super::clock::HostClock;
use super::node::NodeMsg;
use futures_util::StreamExt;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio_util::codec::{BytesCodec, FramedRead};
use tokio_util::sync::CancellationToken;

pub struct PortTask {
    pub index: usize,
    pub name: String,
    pub path: String,
    pub baud: u32,
}

fn open(path: &str, baud: u32) -> std::io::Result<tokio_serial::SerialStream> {
    use tokio_serial::SerialPortBuilderExt;
    tokio_serial::new(path, baud)
        .timeout(Duration::from_millis(50))
        .open_native_async()
        .map_err(std::io::Error::other)
}

pub async fn run(
    p: PortTask,
    tx: mpsc::Sender<NodeMsg>,
    clock: HostClock,
    cancel: CancellationToken,
) {
    let mut backoff = Duration::from_millis(50);
    let mut was_open = false;
    let mut warned = false;
    loop {
        if cancel.is_cancelled() {
            return;
        }
        let stream = match open(&p.path, p.baud) {
            Ok(s) => s,
            Err(e) => {
                if !warned {
                    tracing::warn!(port = %p.name, path = %p.path, "cannot open: {e}; retrying");
                    warned = true;
                }
                tokio::select! {
                    _ = cancel.cancelled() => return,
                    _ = tokio::time::sleep(backoff) => {}
                }
                backoff = (backoff * 2).min(Duration::from_secs(1));
                continue;
            }
        };
        warned = false;
        backoff = Duration::from_millis(50);
        if was_open {
            tracing::info!(port = %p.name, "port is back");
            let _ = tx
                .send(NodeMsg::PortRestored {
                    port: p.index,
                    t_host_ns: clock.now_ns(),
                })
                .await;
        } else {
            tracing::info!(port = %p.name, path = %p.path, "port open");
        }
        was_open = true;
        let mut framed = FramedRead::with_capacity(stream, BytesCodec::new(), 4096);
        loop {
            let item = tokio::select! {
                _ = cancel.cancelled() => return,
                item = framed.next() => item,
            };
            match item {
                Some(Ok(bytes)) if !bytes.is_empty() => {
                    let t = clock.now_ns();
                    if tx
                        .send(NodeMsg::Data {
                            port: p.index,
                            t_host_ns: t,
                            bytes: bytes.to_vec(),
                        })
                        .await
                        .is_err()
                    {
                        return;
                    }
                }
                Some(Ok(_)) => {}
                Some(Err(e)) if e.kind() == std::io::ErrorKind::TimedOut => {}
                other => {
                    let why = match other {
                        Some(Err(e)) => e.to_string(),
                        _ => "end of stream".into(),
                    };
                    tracing::warn!(port = %p.name, "port lost: {why}");
                    let _ = tx
                        .send(NodeMsg::PortLost {
                            port: p.index,
                            t_host_ns: clock.now_ns(),
                        })
                        .await;
                    break;
                }
            }
        }
    }
}
