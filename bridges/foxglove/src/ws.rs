//! The live Foxglove WebSocket server of `navfuse-export --ws`: the server side of Foxglove's
//! WebSocket protocol v1 (foxglove/ws-protocol, docs/spec.md) that a viewer of a fixed set of JSON
//! channels needs — Server Info, one Advertise of every channel, the client's Subscribe and
//! Unsubscribe, Message Data frames, Status on a client's mistake — over `tokio-tungstenite`.
//! Subprotocols: `foxglove.sdk.v1` (the Foxglove app's, the Foxglove SDK's name) and
//! `foxglove.websocket.v1` (the protocol's original name, as Lichtblick and older clients offer it).
//!
//! Why not the Foxglove SDK's server (crate `foxglove` 0.30, used here before): it leaves Nagle's
//! algorithm on its client sockets and has no hook to turn it off, so a client subscribed to one
//! 100 Hz channel got the poses in bursts every ~40 ms (its delayed ACK releasing the held frames):
//! age at the client p99 34 ms measured, against 1.2 ms with `TCP_NODELAY` (tests/live_ws.rs).
//!
//! Each client has a task of its own fed by one broadcast queue (`QUEUE` messages): a client that
//! cannot keep up loses its oldest messages (counted and told in a Status), and never holds back the
//! bridge or the other clients. On stop, each client is sent what is already queued for it, then
//! closed (at most `STOP_WAIT` for all).

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::net::TcpListener;
use tokio::sync::{broadcast, watch};
use tokio::task::JoinHandle;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{StatusCode, header::SEC_WEBSOCKET_PROTOCOL};

/// The subprotocols accepted, in the order preferred when a client offers several.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];
/// Messages queued per client (about two seconds of every channel of a 100 Hz node).
const QUEUE: usize = 1024;
/// How long a stop waits for the clients to receive what is queued for them.
const STOP_WAIT: Duration = Duration::from_secs(2);
/// How long a closing client has to answer the server's Close.
const CLOSE_WAIT: Duration = Duration::from_secs(1);
/// How long a connection has to complete its WebSocket handshake.
const HANDSHAKE_WAIT: Duration = Duration::from_secs(10);

/// A channel to advertise: JSON messages with a JSON schema.
pub struct ChannelSpec {
    pub topic: String,
    pub schema_name: String,
    /// The JSON schema's text.
    pub schema: String,
}

/// One message for the clients subscribed to its channel.
#[derive(Debug)]
struct Outgoing {
    channel: u32,
    log_ns: u64,
    data: Arc<[u8]>,
}

/// What every client is told on connecting.
struct Greeting {
    server_info: String,
    advertise: String,
    channels: u32,
}

pub struct Server {
    tx: broadcast::Sender<Arc<Outgoing>>,
    stop: watch::Sender<bool>,
    accept: JoinHandle<()>,
    pub addr: SocketAddr,
}

impl Server {
    /// Binds `host:port` (port 0: any free one) and serves `channels`, ids 1, 2, … in that order.
    pub async fn start(
        host: &str,
        port: u16,
        name: &str,
        channels: &[ChannelSpec],
    ) -> std::io::Result<Server> {
        let listener = TcpListener::bind((host, port)).await?;
        let addr = listener.local_addr()?;
        let session = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis())
            .unwrap_or(0);
        let greeting = Arc::new(Greeting {
            server_info: json!({
                "op": "serverInfo",
                "name": name,
                "capabilities": [],
                "supportedEncodings": [],
                "metadata": {},
                "sessionId": session.to_string(),
            })
            .to_string(),
            advertise: json!({
                "op": "advertise",
                "channels": channels.iter().enumerate().map(|(i, c)| json!({
                    "id": i + 1,
                    "topic": c.topic,
                    "encoding": "json",
                    "schemaName": c.schema_name,
                    "schema": c.schema,
                    "schemaEncoding": "jsonschema",
                })).collect::<Vec<_>>(),
            })
            .to_string(),
            channels: channels.len() as u32,
        });
        let (tx, _) = broadcast::channel(QUEUE);
        let (stop, stop_rx) = watch::channel(false);
        let accept = tokio::spawn(accept_loop(listener, tx.clone(), stop_rx, greeting));
        Ok(Server {
            tx,
            stop,
            accept,
            addr,
        })
    }

    /// `data` (a JSON message) on channel `channel` (1-based, as advertised), stamped `log_ns`.
    pub fn send(&self, channel: u32, log_ns: u64, data: &[u8]) {
        // No receiver (no client connected) is not an error: the message has no one to go to.
        let _ = self.tx.send(Arc::new(Outgoing {
            channel,
            log_ns,
            data: data.into(),
        }));
    }

    /// Sends every client what is queued for it, closes the connections and the listener.
    pub async fn stop(self) {
        let _ = self.stop.send(true);
        let _ = self.accept.await;
    }
}

async fn accept_loop(
    listener: TcpListener,
    tx: broadcast::Sender<Arc<Outgoing>>,
    mut stop: watch::Receiver<bool>,
    greeting: Arc<Greeting>,
) {
    let mut clients = tokio::task::JoinSet::new();
    loop {
        tokio::select! {
            a = listener.accept() => match a {
                Ok((stream, peer)) => {
                    // Small frames at 100 Hz: without this, the kernel holds each until the
                    // previous one is acknowledged, and the peer delays its ACK up to 40 ms.
                    if let Err(e) = stream.set_nodelay(true) {
                        eprintln!("navfuse-export: WebSocket client {peer}: TCP_NODELAY: {e}");
                    }
                    clients.spawn(client(stream, peer.to_string(), tx.subscribe(), stop.clone(), greeting.clone()));
                }
                Err(e) => {
                    // Out of descriptors and the like: keep serving those connected, retry later.
                    eprintln!("navfuse-export: WebSocket accept: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
            Some(_) = clients.join_next(), if !clients.is_empty() => {}
            _ = stop.changed() => break,
        }
    }
    drop(listener);
    let all_done = async { while clients.join_next().await.is_some() {} };
    if tokio::time::timeout(STOP_WAIT, all_done).await.is_err() {
        eprintln!(
            "navfuse-export: {} WebSocket client(s) still receiving after {STOP_WAIT:?}: closed",
            clients.len()
        );
    }
}

/// The subprotocol to answer with: the first of ours that the request offers.
fn choose_subprotocol(req: &Request) -> Option<&'static str> {
    let offered: Vec<&str> = req
        .headers()
        .get_all(SEC_WEBSOCKET_PROTOCOL)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(str::trim)
        .collect();
    SUBPROTOCOLS.into_iter().find(|p| offered.contains(p))
}

fn status(level: u8, message: &str) -> Message {
    Message::text(json!({"op": "status", "level": level, "message": message}).to_string())
}

/// Message Data: opcode 1, subscription id (u32 LE), log time (u64 LE, ns), payload.
fn message_data(sub: u32, m: &Outgoing) -> Message {
    let mut b = Vec::with_capacity(13 + m.data.len());
    b.push(1u8);
    b.extend_from_slice(&sub.to_le_bytes());
    b.extend_from_slice(&m.log_ns.to_le_bytes());
    b.extend_from_slice(&m.data);
    Message::binary(b)
}

/// Applies a client's text message to its subscriptions ((subscription id, channel id) pairs);
/// what the client should be told, if anything.
fn on_client_text(text: &str, subs: &mut Vec<(u32, u32)>, channels: u32) -> Option<Message> {
    let Ok(v) = serde_json::from_str::<Value>(text) else {
        return Some(status(2, "not a JSON message"));
    };
    let ids =
        |key: &str| -> Option<Vec<&Value>> { v.get(key)?.as_array().map(|a| a.iter().collect()) };
    match v.get("op").and_then(Value::as_str) {
        Some("subscribe") => {
            let Some(list) = ids("subscriptions") else {
                return Some(status(2, "subscribe: no subscriptions array"));
            };
            let mut refused = Vec::new();
            for s in list {
                let id = s
                    .get("id")
                    .and_then(Value::as_u64)
                    .and_then(|x| u32::try_from(x).ok());
                let ch = s
                    .get("channelId")
                    .and_then(Value::as_u64)
                    .and_then(|x| u32::try_from(x).ok());
                match (id, ch) {
                    (Some(id), Some(ch))
                        if (1..=channels).contains(&ch) && subs.iter().all(|(i, _)| *i != id) =>
                    {
                        subs.push((id, ch))
                    }
                    _ => refused.push(s.to_string()),
                }
            }
            (!refused.is_empty()).then(|| {
                status(
                    2,
                    &format!(
                        "subscribe: refused {} (unknown channel, or subscription id in use)",
                        refused.join(", ")
                    ),
                )
            })
        }
        Some("unsubscribe") => {
            let Some(list) = ids("subscriptionIds") else {
                return Some(status(2, "unsubscribe: no subscriptionIds array"));
            };
            let gone: Vec<u64> = list.iter().filter_map(|x| x.as_u64()).collect();
            subs.retain(|(i, _)| !gone.contains(&u64::from(*i)));
            None
        }
        Some(op) => Some(status(1, &format!("{op}: not supported by this server"))),
        None => Some(status(2, "no op")),
    }
}

/// `m` to each of the client's subscriptions to its channel; an error once the connection is gone.
async fn forward<K>(sink: &mut K, subs: &[(u32, u32)], m: &Outgoing) -> Result<(), K::Error>
where
    K: futures_util::Sink<Message> + Unpin,
{
    for (sub, _) in subs.iter().filter(|(_, ch)| *ch == m.channel) {
        sink.send(message_data(*sub, m)).await?;
    }
    Ok(())
}

/// One client's connection, from its handshake to its close. Any byte stream (a TCP socket here,
/// an in-memory pipe in the tests).
async fn client<S: AsyncRead + AsyncWrite + Unpin>(
    stream: S,
    peer: String,
    mut rx: broadcast::Receiver<Arc<Outgoing>>,
    mut stop: watch::Receiver<bool>,
    greeting: Arc<Greeting>,
) {
    let answer = |req: &Request, mut resp: Response| -> Result<Response, ErrorResponse> {
        match choose_subprotocol(req) {
            Some(p) => {
                resp.headers_mut().insert(
                    SEC_WEBSOCKET_PROTOCOL,
                    p.parse().expect("a valid header value"),
                );
                Ok(resp)
            }
            None => {
                let mut e = ErrorResponse::new(Some(format!(
                    "offer the subprotocol {} or {}",
                    SUBPROTOCOLS[0], SUBPROTOCOLS[1]
                )));
                *e.status_mut() = StatusCode::BAD_REQUEST;
                Err(e)
            }
        }
    };
    let ws = match tokio::time::timeout(
        HANDSHAKE_WAIT,
        tokio_tungstenite::accept_hdr_async(stream, answer),
    )
    .await
    {
        Ok(Ok(ws)) => ws,
        Ok(Err(e)) => return eprintln!("navfuse-export: WebSocket client {peer}: handshake: {e}"),
        Err(_) => {
            return eprintln!(
                "navfuse-export: WebSocket client {peer}: no handshake within {HANDSHAKE_WAIT:?}"
            );
        }
    };
    let (mut sink, mut source) = ws.split();
    for m in [&greeting.server_info, &greeting.advertise] {
        if sink.send(Message::text(m.as_str())).await.is_err() {
            return;
        }
    }
    let mut subs: Vec<(u32, u32)> = Vec::new();
    let mut lost = 0u64;
    loop {
        // Queued messages first: a stop is seen once the queue is empty.
        let m = tokio::select! {
            biased;
            m = rx.recv() => m,
            f = source.next() => {
                match f {
                    Some(Ok(Message::Text(t))) => {
                        if let Some(reply) = on_client_text(&t, &mut subs, greeting.channels)
                            && sink.send(reply).await.is_err()
                        {
                            return;
                        }
                    }
                    Some(Ok(Message::Close(_))) | Some(Err(_)) | None => return,
                    // Pings are answered by tungstenite; binary client messages are for
                    // capabilities this server does not advertise.
                    Some(Ok(_)) => {}
                }
                continue;
            }
            _ = stop.changed() => break,
        };
        match m {
            Ok(m) => {
                if forward(&mut sink, &subs, &m).await.is_err() {
                    return;
                }
            }
            Err(broadcast::error::RecvError::Lagged(n)) => {
                lost += n;
                let text = format!("this client is too slow: {n} messages dropped ({lost} in all)");
                if sink.send(status(1, &text)).await.is_err() {
                    return;
                }
            }
            Err(broadcast::error::RecvError::Closed) => break,
        }
    }
    // Stopping: what is already queued, then a close.
    while let Ok(m) = rx.try_recv() {
        if forward(&mut sink, &subs, &m).await.is_err() {
            return;
        }
    }
    let _ = sink.send(Message::Close(None)).await;
    // The closing handshake: the client's Close back (answered by tungstenite), so the client sees
    // a normal closure, not a dropped connection.
    let _ = tokio::time::timeout(CLOSE_WAIT, async {
        while let Some(Ok(_)) = source.next().await {}
    })
    .await;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subscriptions_follow_the_client_and_mistakes_are_told_not_fatal() {
        let mut subs = Vec::new();
        let r = on_client_text(
            r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":2},{"id":8,"channelId":9}]}"#,
            &mut subs,
            6,
        );
        assert_eq!(subs, vec![(7, 2)]);
        let r: Value = serde_json::from_str(r.unwrap().to_text().unwrap()).unwrap();
        assert_eq!(r["level"], 2);
        assert!(
            r["message"].as_str().unwrap().contains(r#""channelId":9"#),
            "{r}"
        );
        // A subscription id already in use is refused.
        assert!(
            on_client_text(
                r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":3}]}"#,
                &mut subs,
                6
            )
            .is_some()
        );
        assert_eq!(subs, vec![(7, 2)]);
        assert!(
            on_client_text(
                r#"{"op":"unsubscribe","subscriptionIds":[7]}"#,
                &mut subs,
                6
            )
            .is_none()
        );
        assert!(subs.is_empty());
        for bad in [
            "not json",
            r#"{"op":"advertise"}"#,
            r#"{"op":"subscribe"}"#,
            "{}",
        ] {
            assert!(on_client_text(bad, &mut subs, 6).is_some(), "{bad}");
        }
    }

    /// A client that stops reading: the publisher is never held back (every send returns at
    /// once), the client loses its oldest messages and is told how many, what it does get is the
    /// newest in order, and received + dropped accounts for every message; on stop it gets what is
    /// queued, then a close. An in-memory pipe of 4 KiB stands in for the socket, so the backlog
    /// builds at once (loopback TCP buffers hold megabytes).
    #[tokio::test]
    async fn a_client_too_slow_loses_its_oldest_messages_is_told_and_holds_nothing_back() {
        use tokio_tungstenite::tungstenite::client::IntoClientRequest;
        let (tx, _) = broadcast::channel(QUEUE);
        let (stop_tx, stop_rx) = watch::channel(false);
        let greeting = Arc::new(Greeting {
            server_info: r#"{"op":"serverInfo","name":"t"}"#.into(),
            advertise: r#"{"op":"advertise","channels":[{"id":1}]}"#.into(),
            channels: 1,
        });
        let (ours, theirs) = tokio::io::duplex(4096);
        let task = tokio::spawn(client(
            theirs,
            "pipe".into(),
            tx.subscribe(),
            stop_rx,
            greeting,
        ));
        let mut req = "ws://pipe/".into_client_request().unwrap();
        req.headers_mut().insert(
            SEC_WEBSOCKET_PROTOCOL,
            "foxglove.websocket.v1".parse().unwrap(),
        );
        let (mut ws, resp) = tokio_tungstenite::client_async(req, ours).await.unwrap();
        assert_eq!(
            resp.headers()[SEC_WEBSOCKET_PROTOCOL],
            "foxglove.websocket.v1"
        );
        for op in ["serverInfo", "advertise"] {
            let m = ws.next().await.unwrap().unwrap();
            assert!(m.to_text().unwrap().contains(op), "{m:?}");
        }
        let sub = r#"{"op":"subscribe","subscriptions":[{"id":5,"channelId":1}]}"#;
        ws.send(Message::text(sub)).await.unwrap();
        let msg = |i: u64| {
            Arc::new(Outgoing {
                channel: 1,
                log_ns: i,
                data: Arc::from(&[b'x'; 100][..]),
            })
        };
        // A probe (stamp 0) until the subscription is in place.
        loop {
            tx.send(msg(0)).unwrap();
            let next = tokio::time::timeout(Duration::from_millis(50), ws.next()).await;
            if let Ok(Some(Ok(Message::Binary(_)))) = next {
                break;
            }
        }
        while let Ok(Some(_)) = tokio::time::timeout(Duration::from_millis(50), ws.next()).await {}
        // Not reading: five queues' worth, published without waiting.
        let total = 5 * QUEUE as u64;
        for i in 1..=total {
            tx.send(msg(i)).unwrap();
            if i % 256 == 0 {
                // The client's task runs: it fills the pipe and then waits on it.
                tokio::task::yield_now().await;
            }
        }
        stop_tx.send(true).unwrap();
        let (mut got, mut dropped, mut closed) = (Vec::new(), 0u64, false);
        while let Some(m) = ws.next().await {
            match m.unwrap() {
                Message::Binary(b) => {
                    assert_eq!(&b[..5], &[1, 5, 0, 0, 0], "Message Data for subscription 5");
                    got.push(u64::from_le_bytes(b[5..13].try_into().unwrap()));
                }
                Message::Text(t) => {
                    let v: Value = serde_json::from_str(&t).unwrap();
                    assert_eq!(v["op"], "status");
                    let text = v["message"].as_str().unwrap();
                    let n = text
                        .split("slow: ")
                        .nth(1)
                        .and_then(|r| r.split(' ').next());
                    dropped += n.and_then(|n| n.parse::<u64>().ok()).expect(text);
                }
                Message::Close(_) => closed = true,
                _ => {}
            }
        }
        task.await.unwrap();
        got.retain(|t| *t > 0);
        println!(
            "slow client: {} of {total} received, {dropped} dropped and told",
            got.len()
        );
        assert!(closed, "closed by the server");
        assert!(dropped > 0, "the backlog overflowed");
        assert_eq!(
            got.len() as u64 + dropped,
            total,
            "{} received, {dropped} dropped",
            got.len()
        );
        assert!(got.windows(2).all(|w| w[0] < w[1]), "in order");
        assert_eq!(got.last(), Some(&total), "the newest kept");
    }

    #[test]
    fn message_data_is_opcode_subscription_time_payload() {
        let m = Outgoing {
            channel: 1,
            log_ns: 0x0102_0304_0506_0708,
            data: Arc::from(&b"{}"[..]),
        };
        let Message::Binary(b) = message_data(0xAABB_CCDD, &m) else {
            panic!("a binary frame")
        };
        assert_eq!(
            &b[..],
            &[
                1, 0xDD, 0xCC, 0xBB, 0xAA, 8, 7, 6, 5, 4, 3, 2, 1, b'{', b'}'
            ]
        );
    }
}
