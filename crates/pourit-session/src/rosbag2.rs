//! rosbag2 recordings in MCAP storage, as `ros2 bag record` writes them (rosbag2 version 9): a
//! bag folder with `metadata.yaml` and `<folder name>_0.mcap` (profile `ros2`, schemas encoded
//! `ros2msg`, messages `cdr`, each channel's `offered_qos_profiles`, the `rosbag2` metadata
//! record). Reading needs nothing of this: [`crate::reader::SessionReader`] reads any MCAP, and
//! pourit-ros2's `decode_record` maps the ROS topics through `[ros2]`.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use crate::SessionError;

/// A rosbag2 MCAP channel's message encoding.
pub const CDR_ENCODING: &str = "cdr";
/// A rosbag2 MCAP schema's encoding (the .msg text of the type and its dependencies).
pub const ROS2MSG_ENCODING: &str = "ros2msg";

/// The rosbag2 metadata version written.
pub const ROSBAG2_VERSION: u32 = 9;

/// rmw's "infinite" duration as rosbag2 writes it (sec, nsec).
const INFINITE: (u64, u64) = (9_223_372_036, 854_775_807);

/// One topic of the bag.
#[derive(Debug, Clone)]
struct BagTopic {
    channel: u16,
    type_name: String,
    type_hash: String,
    qos: String,
    count: u64,
}

/// A rosbag2 bag being written.
pub struct Rosbag2Writer {
    inner: mcap::Writer<BufWriter<File>>,
    dir: PathBuf,
    file_name: String,
    topics: BTreeMap<String, BagTopic>,
    schemas: BTreeMap<String, u16>,
    start_ns: u64,
    end_ns: u64,
}

/// The QoS profile list of a topic (KEEP_LAST `depth`) as rosbag2 version 9 writes it, indented
/// by `indent` spaces.
fn qos_yaml(reliable: bool, transient_local: bool, depth: u32, indent: usize) -> String {
    let pad = " ".repeat(indent);
    let (s, n) = INFINITE;
    format!(
        "{pad}- history: keep_last\n{pad}  depth: {depth}\n{pad}  reliability: {}\n{pad}  durability: {}\n{pad}  deadline:\n{pad}    sec: {s}\n{pad}    nsec: {n}\n{pad}  lifespan:\n{pad}    sec: {s}\n{pad}    nsec: {n}\n{pad}  liveliness: automatic\n{pad}  liveliness_lease_duration:\n{pad}    sec: {s}\n{pad}    nsec: {n}\n{pad}  avoid_ros_namespace_conventions: false\n",
        if reliable { "reliable" } else { "best_effort" },
        if transient_local { "transient_local" } else { "volatile" },
    )
}

fn file_error(path: &Path, what: &'static str, source: std::io::Error) -> SessionError {
    SessionError::Io { path: path.to_path_buf(), what, source }
}

impl Rosbag2Writer {
    /// Creates the bag folder `dir` (which must not exist, as with `ros2 bag record -o`).
    pub fn create(dir: &Path) -> Result<Self, SessionError> {
        if dir.exists() {
            return Err(SessionError::File { path: dir.to_path_buf(), reason: "exists: a rosbag2 output is a new folder".into() });
        }
        std::fs::create_dir_all(dir).map_err(|e| file_error(dir, "cannot create folder", e))?;
        let stem = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "bag".into());
        let file_name = format!("{stem}_0.mcap");
        let path = dir.join(&file_name);
        let f = File::create(&path).map_err(|e| file_error(&path, "cannot create", e))?;
        let opts = mcap::WriteOptions::new().compression(None).profile("ros2").library(format!("pourit {}", crate::POURIT_VERSION));
        Ok(Self { inner: opts.create(BufWriter::with_capacity(1 << 20, f))?, dir: dir.to_path_buf(), file_name, topics: BTreeMap::new(), schemas: BTreeMap::new(), start_ns: u64::MAX, end_ns: 0 })
    }

    /// The bag's MCAP file.
    pub fn mcap_path(&self) -> PathBuf {
        self.dir.join(&self.file_name)
    }

    /// Writes one CDR message on `topic` (its channel made on first use from the type's name,
    /// RIHS01 hash, ros2msg definition and QoS).
    #[allow(clippy::too_many_arguments)]
    pub fn write(&mut self, topic: &str, type_name: &str, type_hash: &str, definition: &str, transient_local: bool, log_time: u64, data: &[u8]) -> Result<(), SessionError> {
        let channel = match self.topics.get_mut(topic) {
            Some(t) => {
                t.count += 1;
                t.channel
            }
            None => {
                let schema = match self.schemas.get(type_name) {
                    Some(id) => *id,
                    None => {
                        let id = self.inner.add_schema(type_name, ROS2MSG_ENCODING, definition.as_bytes())?;
                        self.schemas.insert(type_name.to_string(), id);
                        id
                    }
                };
                let qos = qos_yaml(true, transient_local, if transient_local { 1 } else { 10 }, 0);
                let channel = self.inner.add_channel(schema, topic, CDR_ENCODING, &[("offered_qos_profiles".to_string(), qos.clone())].into())?;
                self.topics.insert(topic.to_string(), BagTopic { channel, type_name: type_name.to_string(), type_hash: type_hash.to_string(), qos, count: 1 });
                channel
            }
        };
        let sequence = self.topics.get(topic).map_or(0, |t| (t.count - 1) as u32);
        self.start_ns = self.start_ns.min(log_time);
        self.end_ns = self.end_ns.max(log_time);
        let header = mcap::records::MessageHeader { channel_id: channel, sequence, log_time, publish_time: log_time };
        self.inner.write_to_known_channel(&header, data)?;
        Ok(())
    }

    /// The bag's `rosbag2_bagfile_information` (metadata.yaml's body), indented by `indent`.
    fn information(&self, indent: usize) -> String {
        let pad = " ".repeat(indent);
        let start = if self.start_ns == u64::MAX { 0 } else { self.start_ns };
        let duration = self.end_ns.saturating_sub(start);
        let count: u64 = self.topics.values().map(|t| t.count).sum();
        let mut y = String::new();
        y += &format!("{pad}version: {ROSBAG2_VERSION}\n{pad}storage_identifier: mcap\n{pad}duration:\n{pad}  nanoseconds: {duration}\n{pad}starting_time:\n{pad}  nanoseconds_since_epoch: {start}\n{pad}message_count: {count}\n");
        y += &format!("{pad}topics_with_message_count:\n");
        for (name, t) in &self.topics {
            y += &format!("{pad}  - topic_metadata:\n{pad}      name: {name}\n{pad}      type: {}\n{pad}      serialization_format: cdr\n{pad}      offered_qos_profiles:\n", t.type_name);
            y += &qos_yaml_indented(&t.qos, indent + 8);
            y += &format!("{pad}      type_description_hash: {}\n{pad}    message_count: {}\n", t.type_hash, t.count);
        }
        y += &format!("{pad}compression_format: \"\"\n{pad}compression_mode: \"\"\n{pad}relative_file_paths:\n{pad}  - {}\n", self.file_name);
        y += &format!("{pad}files:\n{pad}  - path: {}\n{pad}    starting_time:\n{pad}      nanoseconds_since_epoch: {start}\n{pad}    duration:\n{pad}      nanoseconds: {duration}\n{pad}    message_count: {count}\n", self.file_name);
        y += &format!("{pad}custom_data: ~\n{pad}ros_distro: pourit\n");
        y
    }

    /// Finishes the MCAP (the `rosbag2` metadata record, summary, footer) and writes
    /// `metadata.yaml`; returns the MCAP file's path.
    pub fn finish(mut self) -> Result<PathBuf, SessionError> {
        let info = self.information(0);
        self.inner.write_metadata(&mcap::records::Metadata { name: "rosbag2".into(), metadata: [("serialized_metadata".to_string(), info.trim_end().to_string())].into() })?;
        let yaml = format!("rosbag2_bagfile_information:\n{}", self.information(2));
        let mcap_path = self.mcap_path();
        self.inner.finish()?;
        let meta = self.dir.join("metadata.yaml");
        std::fs::write(&meta, yaml).map_err(|e| file_error(&meta, "cannot write", e))?;
        Ok(mcap_path)
    }
}

/// An already rendered QoS list re-indented by `indent` spaces.
fn qos_yaml_indented(qos: &str, indent: usize) -> String {
    let pad = " ".repeat(indent);
    qos.lines().map(|l| format!("{pad}{l}\n")).collect()
}
