//! The wire rules of ROS 2's Zenoh middleware, `rmw_zenoh_cpp` (Jazzy and later): the key
//! expression a topic's samples are put on, the attachment every sample carries and the
//! liveliness tokens that make publishers and subscriptions visible to the ROS graph
//! (`ros2 topic list`, `ros2 node list`).
//!
//! Sources (github.com/ros2/rmw_zenoh): `docs/design.md` ("Topic and Service name mapping to
//! Zenoh key expressions", "Graph Cache", "Publishers"), `rmw_zenoh_cpp/src/detail/
//! liveliness_utils.cpp` (`TopicInfo::TopicInfo`, `Entity::Entity`, `mangle_name`,
//! `qos_to_keyexpr`), `rmw_zenoh_cpp/src/detail/qos.cpp` (the QoS defaults the token is written
//! against) and `attachment_helpers.cpp` (`AttachmentData`). The tests use the design doc's own
//! example keys and tokens.

/// The Zenoh key expression of a topic (liveliness_utils.cpp `TopicInfo::TopicInfo`):
/// `<domain_id>/<topic>/<dds type name>/<type hash>`, where `<topic>` is the fully qualified
/// topic name (namespace included) with one leading and one trailing `/` removed
/// (`strip_slashes`; inner `/` stay, so `/robot1/chatter` -> `robot1/chatter`).
///
/// `type_name` may be the ROS name (`std_msgs/msg/String`, converted with
/// [`crate::dds_type_name`]) or already the DDS name (`std_msgs::msg::dds_::String_`).
pub fn topic_key(domain_id: u32, topic: &str, type_name: &str, type_hash: &str) -> String {
    format!("{domain_id}/{}/{}/{type_hash}", strip_slashes(topic), dds_name(type_name))
}

/// [`topic_key`] of a [`crate::RosMessage`] type.
pub fn topic_key_for<T: crate::RosMessage>(domain_id: u32, topic: &str) -> String {
    topic_key(domain_id, topic, T::TYPE_NAME, T::type_hash())
}

fn dds_name(type_name: &str) -> String {
    if type_name.contains("::") {
        type_name.to_string()
    } else {
        crate::dds_type_name(type_name)
    }
}

fn strip_slashes(s: &str) -> &str {
    let s = s.strip_prefix('/').unwrap_or(s);
    s.strip_suffix('/').unwrap_or(s)
}

/// rmw_zenoh's name mangling for liveliness tokens (liveliness_utils.cpp `mangle_name`): every
/// `/` becomes `%`, so a name is one key chunk. The empty name (which rcl never gives; it gives
/// `/`) is written `%` too, as Zenoh key chunks cannot be empty.
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        return "%".to_string();
    }
    name.replace('/', "%")
}

/// The inverse of [`mangle`] (`demangle_name`): every `%` becomes `/`.
pub fn demangle(name: &str) -> String {
    name.replace('%', "/")
}

/// The admin space prefix of all liveliness tokens (a Zenoh hermetic namespace: `*` and `**`
/// never match it).
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// The key expression that matches every liveliness token of a domain (what rmw_zenoh's graph
/// cache subscribes to and queries).
pub fn liveliness_subscription_key(domain_id: u32) -> String {
    format!("{ADMIN_SPACE}/{domain_id}/**")
}

/// The kind of a ROS graph entity, as its liveliness token names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    /// `NN`.
    Node,
    /// `MP`: message publisher.
    Publisher,
    /// `MS`: message subscription.
    Subscription,
    /// `SS`: service server.
    ServiceServer,
    /// `SC`: service client.
    ServiceClient,
}

impl EntityKind {
    /// The token's entity chunk.
    pub const fn as_str(self) -> &'static str {
        match self {
            EntityKind::Node => "NN",
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
            EntityKind::ServiceServer => "SS",
            EntityKind::ServiceClient => "SC",
        }
    }
}

/// A ROS node as rmw_zenoh announces it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// `ROS_DOMAIN_ID` (0 by default).
    pub domain_id: u32,
    /// The Zenoh session id as rmw_zenoh prints it: lowercase hex, e.g.
    /// `aac3178e146ba6f1fc6e6a4085e77f21` (the caller's session's `zid().to_string()`).
    pub zid: String,
    /// The node's id within the context (rmw_zenoh counts from 0).
    pub node_id: u64,
    /// The SROS enclave (`/` when not set).
    pub enclave: String,
    /// The namespace (`/` for the root namespace).
    pub namespace: String,
    /// The node name (no `/`).
    pub name: String,
}

impl NodeInfo {
    /// A node in the root namespace and the default enclave.
    pub fn new(domain_id: u32, zid: impl Into<String>, node_id: u64, name: impl Into<String>) -> NodeInfo {
        NodeInfo { domain_id, zid: zid.into(), node_id, enclave: "/".into(), namespace: "/".into(), name: name.into() }
    }

    /// The fully qualified name of `topic` in this node's namespace: an absolute topic
    /// (`/x`) stays, a relative one (`x`) gets the namespace (`/ns/x`). `~` (private names)
    /// is not expanded.
    pub fn qualify(&self, topic: &str) -> String {
        if topic.starts_with('/') {
            topic.to_string()
        } else {
            let ns = self.namespace.trim_end_matches('/');
            format!("{ns}/{topic}")
        }
    }

    /// `@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<namespace>/<name>` (the common
    /// part of every token, liveliness_utils.cpp `Entity::Entity`).
    fn prefix(&self, entity_id: u64, kind: EntityKind) -> String {
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{entity_id}/{}/{}/{}/{}",
            self.domain_id,
            self.zid,
            self.node_id,
            kind.as_str(),
            mangle(&self.enclave),
            mangle(&self.namespace),
            mangle(&self.name)
        )
    }

    /// The node's own token (`NN`; its entity id is its node id):
    /// `@ros2_lv/0/<zid>/0/0/NN/%/%/listener`.
    pub fn node_token(&self) -> String {
        self.prefix(self.node_id, EntityKind::Node)
    }

    /// The token of a publisher (`MP`) of this node.
    pub fn publisher_token(&self, entity_id: u64, topic: &TopicInfo) -> String {
        self.endpoint_token(entity_id, EntityKind::Publisher, topic)
    }

    /// The token of a subscription (`MS`) of this node.
    pub fn subscription_token(&self, entity_id: u64, topic: &TopicInfo) -> String {
        self.endpoint_token(entity_id, EntityKind::Subscription, topic)
    }

    /// The token of any endpoint: the node part, then
    /// `/<mangled topic>/<dds type>/<type hash>/<qos>`.
    pub fn endpoint_token(&self, entity_id: u64, kind: EntityKind, topic: &TopicInfo) -> String {
        format!(
            "{}/{}/{}/{}/{}",
            self.prefix(entity_id, kind),
            mangle(&self.qualify(&topic.name)),
            mangle(&dds_name(&topic.type_name)),
            mangle(&topic.type_hash),
            topic.qos.to_keyexpr()
        )
    }
}

/// A topic endpoint: name, type and QoS.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    /// The topic name; a relative name is qualified with the node's namespace.
    pub name: String,
    /// ROS (`pkg/msg/Type`) or DDS (`pkg::msg::dds_::Type_`) type name.
    pub type_name: String,
    /// `RIHS01_...`.
    pub type_hash: String,
    pub qos: Qos,
}

impl TopicInfo {
    /// The endpoint of a [`crate::RosMessage`] type.
    pub fn of<T: crate::RosMessage>(name: impl Into<String>, qos: Qos) -> TopicInfo {
        TopicInfo { name: name.into(), type_name: T::TYPE_NAME.into(), type_hash: T::type_hash().into(), qos }
    }
}

/// The QoS of an endpoint with history KEEP_LAST and deadline, lifespan and liveliness at their
/// defaults (infinite, AUTOMATIC).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// RELIABLE (`true`) or BEST_EFFORT.
    pub reliable: bool,
    /// TRANSIENT_LOCAL (`true`: late joiners get the last `depth` samples) or VOLATILE.
    pub transient_local: bool,
    /// KEEP_LAST depth (0: rmw_zenoh's default depth, 42).
    pub depth: u32,
}

impl Default for Qos {
    /// ROS 2's default QoS (`rmw_qos_profile_default`): reliable, volatile, keep last 10.
    fn default() -> Qos {
        Qos { reliable: true, transient_local: false, depth: 10 }
    }
}

/// rmw_zenoh's QoS defaults (qos.cpp): a token omits every value equal to these.
const ZENOH_DEFAULT_DEPTH: u32 = 42;
/// rmw/types.h `RMW_QOS_POLICY_RELIABILITY_BEST_EFFORT` (RELIABLE is 1, rmw_zenoh's default).
const RELIABILITY_BEST_EFFORT: u8 = 2;
/// rmw/types.h `RMW_QOS_POLICY_DURABILITY_TRANSIENT_LOCAL` (VOLATILE is 2, rmw_zenoh's default).
const DURABILITY_TRANSIENT_LOCAL: u8 = 1;

impl Qos {
    /// `rmw_qos_profile_sensor_data`: best effort, volatile, keep last 5.
    pub const SENSOR_DATA: Qos = Qos { reliable: false, transient_local: false, depth: 5 };

    /// A latched topic (`/tf_static`, calibration): reliable, transient local, keep last 1.
    pub const LATCHED: Qos = Qos { reliable: true, transient_local: true, depth: 1 };

    /// The compact QoS chunk of a liveliness token (liveliness_utils.cpp `qos_to_keyexpr`):
    /// `<reliability>:<durability>:<history>,<depth>:<deadline s>,<deadline ns>:<lifespan s>,
    /// <lifespan ns>:<liveliness>,<lease s>,<lease ns>`, each value written as its rmw enum
    /// number or integer and left empty when it equals rmw_zenoh's default (qos.cpp: RELIABLE,
    /// VOLATILE, KEEP_LAST, depth 42, infinite durations, AUTOMATIC). ROS's default QoS is
    /// `::,10:,:,:,,`.
    pub fn to_keyexpr(&self) -> String {
        let reliability = if self.reliable { String::new() } else { RELIABILITY_BEST_EFFORT.to_string() };
        let durability = if self.transient_local { DURABILITY_TRANSIENT_LOCAL.to_string() } else { String::new() };
        let depth = if self.depth == 0 || self.depth == ZENOH_DEFAULT_DEPTH { String::new() } else { self.depth.to_string() };
        format!("{reliability}:{durability}:,{depth}:,:,:,,")
    }
}

/// The attachment of every sample a ROS publisher puts (design.md "Publishers",
/// attachment_helpers.cpp `AttachmentData`): 33 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Attachment {
    /// The publisher's sequence number (from 1).
    pub sequence_number: i64,
    /// Publication time, ns since the UNIX epoch.
    pub source_timestamp_ns: i64,
    /// The publisher's GID (rmw_zenoh derives it from its liveliness token; any stable 16
    /// bytes identify a publisher).
    pub source_gid: [u8; 16],
}

/// The attachment's size: i64 + i64 + 1 length byte + 16 GID bytes.
pub const ATTACHMENT_LEN: usize = 33;

/// Why an attachment could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AttachmentError {
    #[error("attachment is {got} bytes, expected {ATTACHMENT_LEN}")]
    Length { got: usize },
    #[error("attachment GID length is {got}, expected 16")]
    GidLength { got: u8 },
}

impl Attachment {
    /// The attachment bytes: sequence number (i64 little-endian), source timestamp (i64
    /// little-endian), the GID length 16 as one byte (zenoh's serializer writes a buffer's
    /// length as a LEB128 varint, one byte for 16), then the 16 GID bytes.
    pub fn encode(&self) -> [u8; ATTACHMENT_LEN] {
        let mut out = [0u8; ATTACHMENT_LEN];
        out[..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        out[8..16].copy_from_slice(&self.source_timestamp_ns.to_le_bytes());
        out[16] = 16;
        out[17..].copy_from_slice(&self.source_gid);
        out
    }

    /// Reads attachment bytes (exactly [`ATTACHMENT_LEN`] long, GID length 16).
    pub fn decode(bytes: &[u8]) -> Result<Attachment, AttachmentError> {
        let b: &[u8; ATTACHMENT_LEN] = bytes.try_into().map_err(|_| AttachmentError::Length { got: bytes.len() })?;
        if b[16] != 16 {
            return Err(AttachmentError::GidLength { got: b[16] });
        }
        let mut seq = [0u8; 8];
        seq.copy_from_slice(&b[..8]);
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&b[8..16]);
        let mut source_gid = [0u8; 16];
        source_gid.copy_from_slice(&b[17..]);
        Ok(Attachment { sequence_number: i64::from_le_bytes(seq), source_timestamp_ns: i64::from_le_bytes(ts), source_gid })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// std_msgs/msg/String's hash, as in design.md's examples.
    const STRING_HASH: &str = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18";

    #[test]
    fn topic_keys_are_the_design_docs() {
        assert_eq!(
            topic_key(0, "/chatter", "std_msgs/msg/String", STRING_HASH),
            format!("0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
        );
        assert_eq!(
            topic_key(0, "/robot1/chatter", "std_msgs::msg::dds_::String_", STRING_HASH),
            format!("0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
        );
        assert_eq!(
            topic_key(2, "/add_two_ints", "example_interfaces::srv::dds_::AddTwoInts_", "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"),
            "2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"
        );
    }

    #[test]
    fn topic_key_of_a_message_type() {
        assert_eq!(
            topic_key_for::<crate::msg::sensor_msgs::Image>(0, "/camera/image_raw"),
            "0/camera/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
        );
    }

    #[test]
    fn liveliness_tokens_are_the_design_docs() {
        let listener = NodeInfo::new(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener");
        assert_eq!(listener.node_token(), "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener");
        let chatter = |depth| TopicInfo { name: "/chatter".into(), type_name: "std_msgs/msg/String".into(), type_hash: STRING_HASH.into(), qos: Qos { depth, ..Qos::default() } };
        assert_eq!(
            listener.subscription_token(10, &chatter(10)),
            format!("@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,")
        );
        let talker = NodeInfo::new(2, "8b20917502ee955ac4476e0266340d5c", 0, "talker");
        assert_eq!(
            talker.publisher_token(10, &chatter(7)),
            format!("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,")
        );
    }

    #[test]
    fn namespaces_are_mangled_and_relative_topics_qualified() {
        let mut node = NodeInfo::new(0, "1234", 3, "pourit");
        node.namespace = "/robot1/arm".into();
        assert_eq!(node.node_token(), "@ros2_lv/0/1234/3/3/NN/%/%robot1%arm/pourit");
        let t = TopicInfo { name: "feedback".into(), type_name: "pourit_msgs/msg/Feedback".into(), type_hash: "RIHS01_x".into(), qos: Qos::SENSOR_DATA };
        assert_eq!(
            node.publisher_token(4, &t),
            "@ros2_lv/0/1234/3/4/MP/%/%robot1%arm/pourit/%robot1%arm%feedback/pourit_msgs::msg::dds_::Feedback_/RIHS01_x/2::,5:,:,:,,"
        );
        assert_eq!(mangle(""), "%");
        assert_eq!(demangle("%robot1%arm"), "/robot1/arm");
        assert_eq!(liveliness_subscription_key(7), "@ros2_lv/7/**");
    }

    #[test]
    fn qos_chunks() {
        assert_eq!(Qos::default().to_keyexpr(), "::,10:,:,:,,");
        assert_eq!(Qos::SENSOR_DATA.to_keyexpr(), "2::,5:,:,:,,");
        assert_eq!(Qos::LATCHED.to_keyexpr(), ":1:,1:,:,:,,");
        assert_eq!(Qos { depth: 42, ..Qos::default() }.to_keyexpr(), "::,:,:,:,,");
        assert_eq!(Qos { depth: 0, ..Qos::default() }.to_keyexpr(), "::,:,:,:,,");
    }

    #[test]
    fn attachment_layout() {
        let a = Attachment { sequence_number: 1, source_timestamp_ns: 0x0102_0304_0506_0708, source_gid: [0xab; 16] };
        let b = a.encode();
        assert_eq!(&b[..8], &[1, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&b[8..16], &[8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(b[16], 0x10);
        assert_eq!(&b[17..], &[0xab; 16]);
        assert_eq!(Attachment::decode(&b), Ok(a));
        assert_eq!(Attachment::decode(&b[..32]), Err(AttachmentError::Length { got: 32 }));
        assert_eq!(Attachment::decode(&[]), Err(AttachmentError::Length { got: 0 }));
        let mut bad = b;
        bad[16] = 15;
        assert_eq!(Attachment::decode(&bad), Err(AttachmentError::GidLength { got: 15 }));
    }
}
