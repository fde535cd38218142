//! The live node's configuration file (`config/node.toml`): its ports, the Zenoh session, the
//! recorder and the fusion timing, plus the navigation configuration (a [`Config`] file) it runs with.

use crate::config::{Config, ConfigError};
use crate::fuse::{FuserConfig, PortKind, PortSpec};
use crate::sensors::imu_frames::{ImuProtocol, StdAngleUnit};
use crate::sensors::stream::Protocols;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NodeSection {
    /// The `<node>` of the key expressions `navfuse/<node>/…`.
    pub name: String,
    /// Navigation configuration file (relative to this file); empty: the built-in defaults.
    pub navigation: String,
    /// How far the filter runs behind the newest IMU sample, so late GNSS fixes are fused at their
    /// time of validity [s].
    pub horizon_s: f64,
    /// IMU: fixed delay from a sample's stamp to its transmission [s].
    pub imu_latency_s: f64,
    /// GNSS: the receiver's minimum delay from time of validity to output [s].
    pub gnss_latency_s: f64,
    /// Pose rate [Hz]; 0: every IMU sample.
    pub pose_rate_hz: f64,
    /// Feed receiver-blended solutions (u-blox HNR-PVT) to the filter.
    pub use_receiver_blended: bool,
    /// Horizontal velocity σ where the receiver gives none (NMEA) [m/s].
    pub default_vel_std_mps: f64,
}

impl Default for NodeSection {
    fn default() -> Self {
        NodeSection {
            name: "navfuse".into(),
            navigation: String::new(),
            horizon_s: 0.3,
            imu_latency_s: 0.0,
            gnss_latency_s: 0.05,
            pose_rate_hz: 0.0,
            use_receiver_blended: false,
            default_vel_std_mps: 0.1,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PortSection {
    pub name: String,
    /// Device path (a udev symlink such as /dev/serial/by-id/… survives re-plugging).
    pub path: String,
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// `imu` or `gnss`.
    pub kind: String,
    /// IMU: `navfuse`, `xsens`, `std`; GNSS: `auto`, `nmea`, `ubx`, `greis`.
    #[serde(default = "default_protocol")]
    pub protocol: String,
    /// IMU output rate [Hz] (for sensors without a time stamp).
    #[serde(default)]
    pub rate_hz: f64,
    /// `.std` angle unit: arcsec, urad, mdeg.
    #[serde(default = "default_std_unit")]
    pub std_angle_unit: String,
}

fn default_baud() -> u32 {
    460_800
}
fn default_protocol() -> String {
    "auto".into()
}
fn default_std_unit() -> String {
    "arcsec".into()
}

/// Where the embedded default peer listens: loopback only.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSection {
    /// A Zenoh configuration file (json5, see config/zenoh-*.json5); when set, the keys below are
    /// ignored.
    pub config: String,
    /// `peer` (the embedded default: no router needed) or `client` (through a zenohd router).
    pub mode: String,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. a router `tcp/10.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Multicast scouting (finding peers on the LAN).
    pub scouting: bool,
}

impl Default for ZenohSection {
    fn default() -> Self {
        ZenohSection {
            config: String::new(),
            mode: "peer".into(),
            // Secure by default: reachable from this computer only, and not announcing itself. One
            // line opens it to the aircraft network (listen = ["tcp/0.0.0.0:7447"], README).
            listen: vec![DEFAULT_LISTEN.into()],
            connect: Vec::new(),
            scouting: false,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordSection {
    /// Directory of the raw recordings (relative to the working directory); empty: no recording.
    pub dir: String,
    /// Start a new file beyond this size [MB].
    pub rotate_mb: f64,
}

impl Default for RecordSection {
    fn default() -> Self {
        RecordSection {
            dir: "recordings".into(),
            rotate_mb: 256.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct NodeConfig {
    #[serde(default)]
    pub node: NodeSection,
    #[serde(default, rename = "port")]
    pub ports: Vec<PortSection>,
    #[serde(default)]
    pub zenoh: ZenohSection,
    #[serde(default)]
    pub record: RecordSection,
}

/// A loaded node configuration with its navigation configuration.
#[derive(Debug, Clone)]
pub struct LoadedNode {
    pub node: NodeConfig,
    pub navigation: Config,
    /// The texts as read (they go into the recording's header).
    pub node_toml: String,
    pub navigation_toml: String,
    pub base_dir: PathBuf,
}

fn bad(msg: String) -> ConfigError {
    ConfigError::Invalid(msg)
}

impl NodeConfig {
    pub fn from_toml(text: &str) -> Result<NodeConfig, ConfigError> {
        let c: NodeConfig = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let n = &self.node;
        if n.name.is_empty() || n.name.contains(['/', '*', '?', '#', '$']) {
            return Err(bad(format!(
                "node.name {:?}: a non-empty key-expression chunk (no / * ? # $)",
                n.name
            )));
        }
        for (k, v) in [
            ("node.horizon_s", n.horizon_s),
            ("node.imu_latency_s", n.imu_latency_s),
            ("node.gnss_latency_s", n.gnss_latency_s),
            ("node.pose_rate_hz", n.pose_rate_hz),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(bad(format!("{k} must be ≥ 0")));
            }
        }
        if !(0.02..=5.0).contains(&n.horizon_s) {
            return Err(bad("node.horizon_s must be within 0.02 … 5 s".into()));
        }
        if self.ports.iter().filter(|p| p.kind == "imu").count() != 1 {
            return Err(bad(
                "exactly one [[port]] with kind = \"imu\" is needed".into()
            ));
        }
        for p in &self.ports {
            if !crate::fuse::record::valid_port_name(&p.name) {
                return Err(bad(format!(
                    "port name {:?}: letters, digits, '_', '-', '.' (1–64, not starting with '.')",
                    p.name
                )));
            }
            self.port_kind(p)?;
            if p.path.is_empty() {
                return Err(bad(format!("port {}: empty path", p.name)));
            }
        }
        if !matches!(self.zenoh.mode.as_str(), "peer" | "client") {
            return Err(bad(format!(
                "zenoh.mode {:?}: peer or client",
                self.zenoh.mode
            )));
        }
        if self.record.rotate_mb.is_nan() || self.record.rotate_mb <= 0.0 {
            return Err(bad("record.rotate_mb must be > 0".into()));
        }
        Ok(())
    }

    fn port_kind(&self, p: &PortSection) -> Result<PortKind, ConfigError> {
        match (p.kind.as_str(), p.protocol.as_str()) {
            ("imu", proto) => {
                let protocol = match proto {
                    "navfuse" | "auto" => ImuProtocol::Navfuse,
                    "xsens" => ImuProtocol::Xsens,
                    "std" => ImuProtocol::Std,
                    o => {
                        return Err(bad(format!(
                            "port {}: IMU protocol {o:?} (navfuse, xsens, std)",
                            p.name
                        )));
                    }
                };
                let std_unit = match p.std_angle_unit.as_str() {
                    "arcsec" => StdAngleUnit::ArcSec,
                    "urad" => StdAngleUnit::MicroRad,
                    "mdeg" => StdAngleUnit::MilliDeg,
                    o => return Err(bad(format!("port {}: std_angle_unit {o:?}", p.name))),
                };
                Ok(PortKind::Imu {
                    protocol,
                    std_unit,
                    rate_hz: p.rate_hz,
                })
            }
            ("gnss", proto) => Ok(PortKind::Gnss {
                protocols: match proto {
                    "auto" => Protocols::ALL,
                    "nmea" => Protocols::NMEA,
                    "ubx" => Protocols::UBX,
                    "greis" => Protocols::GREIS,
                    o => {
                        return Err(bad(format!(
                            "port {}: GNSS protocol {o:?} (auto, nmea, ubx, greis)",
                            p.name
                        )));
                    }
                },
            }),
            (k, _) => Err(bad(format!("port {}: kind {k:?} (imu or gnss)", p.name))),
        }
    }

    /// Loads a node file and the navigation file it names.
    pub fn load(path: &Path) -> Result<LoadedNode, ConfigError> {
        let node_toml =
            std::fs::read_to_string(path).map_err(|e| bad(format!("{}: {e}", path.display())))?;
        let node = NodeConfig::from_toml(&node_toml)
            .map_err(|e| bad(format!("{}: {e}", path.display())))?;
        let base_dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        let (navigation, navigation_toml) = if node.node.navigation.is_empty() {
            (Config::default(), String::new())
        } else {
            let p = base_dir.join(&node.node.navigation);
            let t = std::fs::read_to_string(&p)
                .map_err(|e| bad(format!("node.navigation {}: {e}", p.display())))?;
            (Config::from_toml(&t)?, t)
        };
        Ok(LoadedNode {
            node,
            navigation,
            node_toml,
            navigation_toml,
            base_dir,
        })
    }
}

impl LoadedNode {
    /// From the texts of a recording's header (replay uses the flight's own configuration).
    pub fn from_texts(node_toml: &str, navigation_toml: &str) -> Result<LoadedNode, ConfigError> {
        Ok(LoadedNode {
            node: NodeConfig::from_toml(node_toml)?,
            navigation: if navigation_toml.is_empty() {
                Config::default()
            } else {
                Config::from_toml(navigation_toml)?
            },
            node_toml: node_toml.into(),
            navigation_toml: navigation_toml.into(),
            base_dir: PathBuf::from("."),
        })
    }

    /// The fuser's configuration.
    pub fn fuser_config(&self) -> Result<FuserConfig, ConfigError> {
        let engine = self.navigation.to_engine()?;
        let opts = self.navigation.replay_options()?;
        let ports = self
            .node
            .ports
            .iter()
            .map(|p| {
                Ok(PortSpec {
                    name: p.name.clone(),
                    kind: self.node.port_kind(p)?,
                })
            })
            .collect::<Result<Vec<_>, ConfigError>>()?;
        let n = &self.node.node;
        let mut c = FuserConfig::new(&n.name, engine, ports);
        c.c_bs = opts.c_bs;
        c.imu_latency_s = n.imu_latency_s - opts.imu_time_offset_s;
        c.gnss_latency_s = n.gnss_latency_s - opts.gnss_time_offset_s;
        c.horizon_s = n.horizon_s;
        let imu_rate = self
            .node
            .ports
            .iter()
            .find(|p| p.kind == "imu")
            .map(|p| p.rate_hz)
            .unwrap_or(0.0);
        c.pose_every = if n.pose_rate_hz > 0.0 && imu_rate > 0.0 {
            ((imu_rate / n.pose_rate_hz).round() as u32).max(1)
        } else {
            1
        };
        c.use_receiver_blended = n.use_receiver_blended;
        c.default_vel_std_mps = n.default_vel_std_mps;
        Ok(c)
    }

    /// A one-line summary for the status queryable.
    pub fn summary(&self) -> String {
        let ports: Vec<String> = self
            .node
            .ports
            .iter()
            .map(|p| format!("{}={}:{}", p.name, p.kind, p.protocol))
            .collect();
        // No device paths or file names: the status queryable answers anyone allowed on the network.
        format!(
            "ports [{}]; horizon {} s; navigation {}; zenoh {}",
            ports.join(", "),
            self.node.node.horizon_s,
            if self.node.node.navigation.is_empty() {
                "defaults"
            } else {
                "from file"
            },
            if self.node.zenoh.config.is_empty() {
                self.node.zenoh.mode.as_str()
            } else {
                "from file"
            }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_example_node_config_loads_and_bad_ones_are_named() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/node.toml");
        let n = NodeConfig::load(&p).unwrap();
        assert_eq!(n.node.ports.len(), 2);
        let f = n.fuser_config().unwrap();
        assert_eq!(f.horizon_s, 0.3);
        assert_eq!(
            n.node,
            NodeConfig {
                node: NodeSection {
                    navigation: "default.toml".into(),
                    ..Default::default()
                },
                ports: n.node.ports.clone(),
                zenoh: ZenohSection::default(),
                record: RecordSection::default(),
            },
            "config/node.toml lists the defaults"
        );
        let base = "[[port]]\nname = \"imu\"\npath = \"/dev/x\"\nkind = \"imu\"\n";
        assert!(NodeConfig::from_toml(base).is_ok());
        for (extra, needle) in [
            ("[node]\nname = \"a/b\"\n", "node.name"),
            ("[node]\nhorizon_s = 9\n", "horizon_s"),
            (
                "[[port]]\nname = \"g\"\npath = \"/dev/y\"\nkind = \"radar\"\n",
                "kind",
            ),
            (
                "[[port]]\nname = \"g\"\npath = \"/dev/y\"\nkind = \"gnss\"\nprotocol = \"sirf\"\n",
                "sirf",
            ),
            ("[zenoh]\nmode = \"router\"\n", "zenoh.mode"),
        ] {
            let e = NodeConfig::from_toml(&format!("{base}{extra}"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle), "{e}");
        }
        let e = NodeConfig::from_toml("").unwrap_err().to_string();
        assert!(e.contains("imu"), "{e}");
    }
}
