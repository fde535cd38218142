//! The JSON schemas of the channels and the messages of a pose (Foxglove's well-known
//! `foxglove.LocationFix`, `foxglove.PoseInFrame`, `foxglove.FrameTransform`), shared by the export of
//! a solution file and the live recording of a node's topics.

use serde_json::{Value, json};
use std::collections::BTreeMap;

pub fn schema(props: Value) -> Vec<u8> {
    let mut s = json!({"type": "object", "properties": props});
    s["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    serde_json::to_vec(&s).unwrap_or_default()
}

pub fn time_schema() -> Value {
    json!({"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}})
}

fn vec3() -> Value {
    json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}})
}

fn quat() -> Value {
    json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}})
}

/// A schema that takes any object (rows and messages whose fields the data names).
pub fn any_object_schema() -> Vec<u8> {
    let mut s = json!({"type": "object"});
    s["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    serde_json::to_vec(&s).unwrap_or_default()
}

/// The three channels of a pose: `/navfuse/location`, `/navfuse/pose` and `/tf`.
pub struct PoseChannels {
    pub location: u16,
    pub pose: u16,
    pub tf: u16,
    /// The LocationFix schema, for other channels of fixes.
    pub loc_schema: u16,
}

/// The schema (name, JSON schema) and topic of each of a pose's three channels, in the order of
/// `pose_messages`: the same for the MCAP file and the live WebSocket.
pub fn pose_channel_specs() -> [(&'static str, Vec<u8>, &'static str); 3] {
    [
        (
            "foxglove.LocationFix",
            schema(json!({
                "timestamp": time_schema(), "frame_id": {"type": "string"},
                "latitude": {"type": "number"}, "longitude": {"type": "number"}, "altitude": {"type": "number"},
                "position_covariance": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9},
                "position_covariance_type": {"type": "integer"}
            })),
            "/navfuse/location",
        ),
        (
            "foxglove.PoseInFrame",
            schema(json!({
                "timestamp": time_schema(), "frame_id": {"type": "string"},
                "pose": {"type": "object", "properties": {"position": vec3(), "orientation": quat()}}
            })),
            "/navfuse/pose",
        ),
        (
            "foxglove.FrameTransform",
            schema(json!({
                "timestamp": time_schema(), "parent_frame_id": {"type": "string"},
                "child_frame_id": {"type": "string"}, "translation": vec3(), "rotation": quat()
            })),
            "/tf",
        ),
    ]
}

impl PoseChannels {
    pub fn add<W: std::io::Write + std::io::Seek>(
        w: &mut mcap::Writer<W>,
    ) -> Result<PoseChannels, mcap::McapError> {
        let md = BTreeMap::new();
        let mut ids = [(0u16, 0u16); 3];
        for (id, (name, data, topic)) in ids.iter_mut().zip(pose_channel_specs()) {
            let s = w.add_schema(name, "jsonschema", &data)?;
            *id = (s, w.add_channel(s, topic, "json", &md)?);
        }
        Ok(PoseChannels {
            location: ids[0].1,
            pose: ids[1].1,
            tf: ids[2].1,
            loc_schema: ids[0].0,
        })
    }
}

/// The LocationFix, PoseInFrame and FrameTransform of a pose at `[lat_deg, lon_deg, alt_m]` with the
/// body's FLU → ENU attitude `q` (w, x, y, z) and NED σ [m]; `origin` is the map frame's origin (set
/// by the first pose).
pub fn pose_messages(
    ts: &Value,
    [lat, lon, alt]: [f64; 3],
    q: [f64; 4],
    [sn, se, sd]: [f64; 3],
    origin: &mut Option<[f64; 3]>,
) -> [Value; 3] {
    let deg = std::f64::consts::PI / 180.0;
    let o = *origin.get_or_insert([lat, lon, alt]);
    // East, north, up from the first pose (a local tangent plane; 6 378 137 m sphere, enough for a
    // map view; the LocationFix carries the exact geodetic position).
    let r = 6_378_137.0;
    let east = (lon - o[1]) * deg * r * (o[0] * deg).cos();
    let north = (lat - o[0]) * deg * r;
    let up = alt - o[2];
    [
        json!({"timestamp": ts, "frame_id": "base_link", "latitude": lat, "longitude": lon, "altitude": alt,
               "position_covariance": [se * se, 0.0, 0.0, 0.0, sn * sn, 0.0, 0.0, 0.0, sd * sd],
               "position_covariance_type": 2}),
        json!({"timestamp": ts, "frame_id": "map", "pose": {
            "position": {"x": east, "y": north, "z": up},
            "orientation": {"x": q[1], "y": q[2], "z": q[3], "w": q[0]}}}),
        json!({"timestamp": ts, "parent_frame_id": "map", "child_frame_id": "base_link",
               "translation": {"x": east, "y": north, "z": up},
               "rotation": {"x": q[1], "y": q[2], "z": q[3], "w": q[0]}}),
    ]
}
