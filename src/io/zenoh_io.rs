//! The Zenoh session of the node and of its tools: the embedded default is a peer that needs no
//! router; a json5 file (config/zenoh-*.json5) switches to client mode with a zenohd router, or to
//! TLS. Poses and headings go out at real-time priority, express (no batching), and are dropped
//! rather than queued when a subscriber is slow.

use crate::node_config::ZenohSection;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
#[error("zenoh: {0}")]
pub struct ZenohError(pub String);

fn zerr<E: std::fmt::Display>(e: E) -> ZenohError {
    ZenohError(e.to_string())
}

/// The Zenoh configuration of a `[zenoh]` section (`base` resolves a relative config file).
pub fn zenoh_config(z: &ZenohSection, base: &Path) -> Result<zenoh::Config, ZenohError> {
    if !z.config.is_empty() {
        let p = base.join(&z.config);
        return zenoh::Config::from_file(&p)
            .map_err(|e| ZenohError(format!("{}: {e}", p.display())));
    }
    let mut c = zenoh::Config::default();
    let list = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
    c.insert_json5("mode", &format!("\"{}\"", z.mode))
        .map_err(zerr)?;
    // A client does not listen (it connects to a router or peer); only peers take `listen`.
    if !z.listen.is_empty() && z.mode != "client" {
        c.insert_json5("listen/endpoints", &list(&z.listen))
            .map_err(zerr)?;
    }
    if !z.connect.is_empty() {
        c.insert_json5("connect/endpoints", &list(&z.connect))
            .map_err(zerr)?;
    }
    c.insert_json5(
        "scouting/multicast/enabled",
        if z.scouting { "true" } else { "false" },
    )
    .map_err(zerr)?;
    Ok(c)
}

pub async fn open(z: &ZenohSection, base: &Path) -> Result<zenoh::Session, ZenohError> {
    zenoh::open(zenoh_config(z, base)?).await.map_err(zerr)
}

/// A peer session with scouting off that connects to `endpoint` (e.g. `tcp/127.0.0.1:7447`), retried
/// every `retry` until it opens: for tools and tests started before the node listens.
pub async fn connect_peer(endpoint: &str, retry: std::time::Duration) -> zenoh::Session {
    let z = ZenohSection {
        config: String::new(),
        mode: "peer".into(),
        listen: vec![],
        connect: vec![endpoint.to_string()],
        scouting: false,
    };
    loop {
        match open(&z, Path::new(".")).await {
            Ok(s) => return s,
            Err(_) => tokio::time::sleep(retry).await,
        }
    }
}
