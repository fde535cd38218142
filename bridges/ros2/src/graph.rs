//! rmw_zenoh's naming of a ROS 2 graph on Zenoh (its docs/design.md, "Topic and Service name mapping
//! to Zenoh key expressions" and "Graph Cache"): the data key expression of a topic, the liveliness
//! tokens that announce a node and its publishers to `ros2 node list` / `ros2 topic list`, the
//! compact QoS string inside a token, and the attachment every published sample carries.

/// A ROS 2 message type as rmw_zenoh names it on the wire.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MsgType {
    /// `pkg/msg/Name`, as ROS 2 tools print it.
    pub ros_name: &'static str,
    /// The DDS name of its CDR type support, `pkg::msg::dds_::Name_`.
    pub dds_name: &'static str,
    /// REP-2016's RIHS01 hash of its type description (Jazzy and later).
    pub rihs01: &'static str,
}

/// Which type hash a distribution puts in key expressions and tokens: Jazzy and later the RIHS01
/// hash, Humble (rmw_zenoh 0.1) a constant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Distro {
    Jazzy,
    Humble,
}

impl MsgType {
    pub fn hash(&self, d: Distro) -> &'static str {
        match d {
            Distro::Jazzy => self.rihs01,
            Distro::Humble => "TypeHashNotSupported",
        }
    }
}

/// The QoS a publisher announces; the defaults of rmw_zenoh's `qos_to_keyexpr` (reliable,
/// volatile, keep-last 42, infinite deadline and lifespan, automatic liveliness) print as empty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Qos {
    /// RMW_QOS_POLICY_RELIABILITY_*: 1 reliable, 2 best effort.
    pub reliability: u8,
    /// RMW_QOS_POLICY_DURABILITY_*: 1 transient local, 2 volatile.
    pub durability: u8,
    /// RMW_QOS_POLICY_HISTORY_*: 1 keep last, 2 keep all.
    pub history: u8,
    pub depth: u32,
}

impl Qos {
    /// rclcpp's default publisher QoS (reliable, volatile, keep last 10): what `ros2 topic echo`
    /// and `ros2 bag record` match with.
    pub const DEFAULT: Qos = Qos {
        reliability: 1,
        durability: 2,
        history: 1,
        depth: 10,
    };

    /// `<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<s>,<ns>`,
    /// each field empty when it is rmw_zenoh's default (deadline, lifespan and liveliness always are
    /// here).
    pub fn keyexpr(&self) -> String {
        let or_empty = |v: u32, default: u32| {
            if v == default {
                String::new()
            } else {
                v.to_string()
            }
        };
        format!(
            "{}:{}:{},{}:,:,:,,",
            or_empty(self.reliability.into(), 1),
            or_empty(self.durability.into(), 2),
            or_empty(self.history.into(), 1),
            or_empty(self.depth, 42),
        )
    }
}

/// A name with every `/` replaced by `%` (rmw_zenoh's `mangle_name`); an empty name is `%`.
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".into()
    } else {
        name.replace('/', "%")
    }
}

/// The fully qualified name of a topic: absolute names as given, relative ones under the namespace.
pub fn qualify(namespace: &str, topic: &str) -> String {
    if topic.starts_with('/') {
        topic.to_string()
    } else {
        format!("{}/{topic}", namespace.trim_end_matches('/'))
    }
}

/// The key expression a topic's samples are put on: `<domain>/<fully qualified name without its
/// leading slash>/<DDS type name>/<type hash>`.
pub fn topic_key(domain: u32, fq_name: &str, ty: &MsgType, d: Distro) -> String {
    format!(
        "{domain}/{}/{}/{}",
        fq_name.trim_start_matches('/'),
        ty.dds_name,
        ty.hash(d)
    )
}

/// The identity of a node in the graph.
#[derive(Debug, Clone)]
pub struct NodeId {
    pub domain: u32,
    /// The Zenoh session id as it prints (hex).
    pub zid: String,
    pub node_id: u32,
    /// SROS enclave ("" when not set).
    pub enclave: String,
    /// ROS namespace ("" or "/…").
    pub namespace: String,
    pub name: String,
}

impl NodeId {
    fn prefix(&self, entity_id: u32, kind: &str) -> String {
        format!(
            "@ros2_lv/{}/{}/{}/{entity_id}/{kind}/{}/{}/{}",
            self.domain,
            self.zid,
            self.node_id,
            mangle(&self.enclave),
            mangle(&self.namespace),
            self.name
        )
    }

    /// `@ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<name>`.
    pub fn node_token(&self) -> String {
        self.prefix(self.node_id, "NN")
    }

    /// The token of a publisher (`kind` "MP") or subscription ("MS"): the node's prefix, then
    /// `/<mangled topic>/<DDS type>/<hash>/<qos>`.
    pub fn entity_token(
        &self,
        entity_id: u32,
        kind: &str,
        fq_topic: &str,
        ty: &MsgType,
        d: Distro,
        qos: &Qos,
    ) -> String {
        format!(
            "{}/{}/{}/{}/{}",
            self.prefix(entity_id, kind),
            mangle(fq_topic),
            ty.dds_name,
            ty.hash(d),
            qos.keyexpr()
        )
    }
}

/// The attachment of every sample a ROS 2 publisher puts: sequence number (i64 LE), source
/// timestamp (i64 LE, ns since the UNIX epoch), the GID's length (1 byte, 16) and the GID.
pub fn attachment(seq: i64, timestamp_ns: i64, gid: &[u8; 16]) -> [u8; 33] {
    let mut a = [0u8; 33];
    a[..8].copy_from_slice(&seq.to_le_bytes());
    a[8..16].copy_from_slice(&timestamp_ns.to_le_bytes());
    a[16] = 16;
    a[17..].copy_from_slice(gid);
    a
}

/// A publisher's GID: 16 bytes derived from its liveliness token (unique per session and entity,
/// stable for the life of the publisher).
pub fn gid_of(token: &str) -> [u8; 16] {
    // FNV-1a, twice with different offsets: no dependency, stable across Rust versions.
    let fnv = |basis: u64| {
        token.bytes().fold(basis, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        })
    };
    let mut g = [0u8; 16];
    g[..8].copy_from_slice(&fnv(0xcbf2_9ce4_8422_2325).to_le_bytes());
    g[8..].copy_from_slice(&fnv(0x6c62_272e_07bb_0142).to_le_bytes());
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    const STRING: MsgType = MsgType {
        ros_name: "std_msgs/msg/String",
        dds_name: "std_msgs::msg::dds_::String_",
        rihs01: "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    };

    /// The examples of rmw_zenoh's docs/design.md, character for character.
    #[test]
    fn key_expressions_and_tokens_are_those_of_the_rmw_zenoh_design_document() {
        assert_eq!(
            topic_key(0, &qualify("", "chatter"), &STRING, Distro::Jazzy),
            "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        assert_eq!(
            topic_key(0, &qualify("/robot1", "chatter"), &STRING, Distro::Jazzy),
            "0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        let listener = NodeId {
            domain: 2,
            zid: "aac3178e146ba6f1fc6e6a4085e77f21".into(),
            node_id: 0,
            enclave: String::new(),
            namespace: String::new(),
            name: "listener".into(),
        };
        assert_eq!(
            listener.node_token(),
            "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
        );
        assert_eq!(
            listener.entity_token(10, "MS", "/chatter", &STRING, Distro::Jazzy, &Qos::DEFAULT),
            "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,"
        );
        let talker = NodeId {
            zid: "8b20917502ee955ac4476e0266340d5c".into(),
            name: "talker".into(),
            ..listener
        };
        let depth7 = Qos {
            depth: 7,
            ..Qos::DEFAULT
        };
        assert_eq!(
            talker.entity_token(10, "MP", "/chatter", &STRING, Distro::Jazzy, &depth7),
            "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
        );
    }

    #[test]
    fn namespaces_humble_and_non_default_qos() {
        let n = NodeId {
            domain: 7,
            zid: "1f".into(),
            node_id: 3,
            enclave: "/secure".into(),
            namespace: "/uav1/nav".into(),
            name: "navfuse".into(),
        };
        assert_eq!(
            n.node_token(),
            "@ros2_lv/7/1f/3/3/NN/%secure/%uav1%nav/navfuse"
        );
        let fq = qualify(&n.namespace, "navfuse/odom");
        assert_eq!(fq, "/uav1/nav/navfuse/odom");
        assert_eq!(qualify(&n.namespace, "/tf"), "/tf");
        assert_eq!(
            topic_key(7, &fq, &STRING, Distro::Humble),
            "7/uav1/nav/navfuse/odom/std_msgs::msg::dds_::String_/TypeHashNotSupported"
        );
        let q = Qos {
            reliability: 2,
            durability: 1,
            history: 2,
            depth: 42,
        };
        assert_eq!(q.keyexpr(), "2:1:2,:,:,:,,");
    }

    #[test]
    fn the_attachment_has_the_documented_layout() {
        let g = gid_of("@ros2_lv/0/1f/0/1/MP/%/%/n/%t/T/H/::,10:,:,:,,");
        assert_ne!(g, gid_of("@ros2_lv/0/1f/0/2/MP/%/%/n/%t/T/H/::,10:,:,:,,"));
        let a = attachment(5, -2, &g);
        assert_eq!(i64::from_le_bytes(a[..8].try_into().unwrap()), 5);
        assert_eq!(i64::from_le_bytes(a[8..16].try_into().unwrap()), -2);
        assert_eq!(a[16], 16);
        assert_eq!(&a[17..], &g);
    }
}
