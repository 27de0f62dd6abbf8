//! robot.toml's `[zenoh]` and `[topics]`: the transport's own sections, typed while they are
//! read (a bad value is a parse error naming its key, e.g. `zenoh.mode`, `topics.robot_id`).

use std::path::PathBuf;

use serde::{Deserialize, Deserializer, Serialize};

use crate::keys::check_key_part;
use crate::security::{check_requirements, Requirement};
use crate::{KeyError, Mode};

/// The daemon's default listen endpoint (and the CLI network tools' default connect endpoint).
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// `[zenoh]`: transport settings for the daemon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSection {
    /// A Zenoh JSON5 configuration file (relative to robot.toml); empty (the default) = built-in
    /// defaults plus the fields below.
    pub config_file: PathBuf,
    /// "peer" (default), "client" or "router".
    #[serde(deserialize_with = "mode_at_load")]
    pub mode: Mode,
    /// Endpoints to connect to. Default none.
    pub connect: Vec<String>,
    /// Endpoints to listen on. Default [`DEFAULT_LISTEN`] (this host only).
    pub listen: Vec<String>,
    /// Multicast scouting (off by default: peers are configured, not discovered).
    pub multicast_scouting: bool,
    /// Use camera calibration and hand-eye messages that arrive over the network (they then win
    /// over `[camera]` / `[hand_eye]`). Off (the default): any peer could move the robot by
    /// publishing a wrong hand-eye; the messages are recorded and counted, not used.
    pub accept_network_calibration: bool,
    /// Security the final Zenoh configuration must provide, else the daemon refuses to start:
    /// any of "mtls", "usrpwd", "access_control" ([`crate::security::check`]). Default none.
    #[serde(deserialize_with = "require_at_load")]
    pub require: Vec<Requirement>,
    /// A peer that hears nothing from this session for this long declares it dead (ms,
    /// 100..=600000): its liveliness tokens are withdrawn and its links closed. Zenoh's own
    /// default is 10 s; 1000 (the default) lets an arm learn within about a second that the daemon
    /// (or the router it listens through) is gone or stalled. Ignored when a configuration file
    /// is given (its `transport/link/tx/lease`).
    #[serde(deserialize_with = "lease_at_load")]
    pub lease_ms: u64,
    /// Keep-alives per lease while nothing else is sent (1..=64). Default 4 (every 250 ms).
    /// Ignored with a configuration file (`transport/link/tx/keep_alive`).
    #[serde(deserialize_with = "keep_alive_at_load")]
    pub keep_alive: u32,
    /// Reconnection to a lost `connect` endpoint: at once, then after this many ms, growing
    /// twofold up to `retry_max_ms` (1..=60000). Defaults 100 and 200 (Zenoh's own: 1000, up
    /// to 4000). Ignored with a configuration file (`connect/retry`).
    #[serde(deserialize_with = "retry_init_at_load")]
    pub retry_init_ms: u64,
    #[serde(deserialize_with = "retry_max_at_load")]
    pub retry_max_ms: u64,
}

impl Default for ZenohSection {
    fn default() -> Self {
        // Reachable from this host only, no discovery: other hosts need an explicit listen
        // endpoint (docs/daemon.md), so the network is never open by default.
        Self {
            config_file: PathBuf::new(),
            mode: Mode::Peer,
            connect: Vec::new(),
            listen: vec![DEFAULT_LISTEN.into()],
            multicast_scouting: false,
            accept_network_calibration: false,
            require: Vec::new(),
            lease_ms: 1000,
            keep_alive: 4,
            retry_init_ms: 100,
            retry_max_ms: 200,
        }
    }
}

/// Every `[zenoh]` value is checked while it is read (the `*_at_load` functions below).
impl pourit_config::Section for ZenohSection {
    const NAME: &'static str = "zenoh";
}

/// Every `[topics]` value is checked while it is read (`prefix_at_load`, `robot_id_at_load`).
impl pourit_config::Section for TopicsSection {
    const NAME: &'static str = "topics";
}

impl ZenohSection {
    /// The link timing these keys give ([`crate::LinkOptions`]).
    pub fn link(&self) -> crate::LinkOptions {
        crate::LinkOptions { lease_ms: self.lease_ms, keep_alive: self.keep_alive, retry_init_ms: self.retry_init_ms, retry_max_ms: self.retry_max_ms.max(self.retry_init_ms) }
    }
}

/// `[topics]`: key expressions are `<prefix>/<robot_id>/...`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TopicsSection {
    /// Key prefix: key expression chunks without wildcards. Default "pourit/v1".
    #[serde(deserialize_with = "prefix_at_load")]
    pub prefix: String,
    /// This robot's id: one key chunk (no '/'). Default "robot1".
    #[serde(deserialize_with = "robot_id_at_load")]
    pub robot_id: String,
    /// Also publish feedback as JSON on `.../feedback/json`. Default on.
    pub json_mirror: bool,
}

impl Default for TopicsSection {
    fn default() -> Self {
        Self { prefix: "pourit/v1".into(), robot_id: "robot1".into(), json_mirror: true }
    }
}

fn mode_at_load<'de, D: Deserializer<'de>>(d: D) -> Result<Mode, D::Error> {
    let text = String::deserialize(d)?;
    text.parse().map_err(|e: crate::UnknownName| serde::de::Error::custom(KeyError::new("zenoh.mode", e.to_string())))
}

fn ranged_at_load<'de, D: Deserializer<'de>>(d: D, key: &'static str, range: std::ops::RangeInclusive<u64>) -> Result<u64, D::Error> {
    let v = u64::deserialize(d)?;
    if range.contains(&v) {
        Ok(v)
    } else {
        Err(serde::de::Error::custom(KeyError::value(key, v, format!("must be in {}..={}", range.start(), range.end()))))
    }
}

fn lease_at_load<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
    ranged_at_load(d, "zenoh.lease_ms", 100..=600_000)
}

fn keep_alive_at_load<'de, D: Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    ranged_at_load(d, "zenoh.keep_alive", 1..=64).map(|v| v as u32)
}

fn retry_init_at_load<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
    ranged_at_load(d, "zenoh.retry_init_ms", 1..=60_000)
}

fn retry_max_at_load<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
    ranged_at_load(d, "zenoh.retry_max_ms", 1..=60_000)
}

fn require_at_load<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Requirement>, D::Error> {
    check_requirements(&Vec::<String>::deserialize(d)?).map_err(serde::de::Error::custom)
}

fn key_part_at_load<'de, D: Deserializer<'de>>(d: D, key: &'static str, single_chunk: bool) -> Result<String, D::Error> {
    let value = String::deserialize(d)?;
    check_key_part(key, &value, single_chunk).map_err(serde::de::Error::custom)?;
    Ok(value)
}

fn prefix_at_load<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    key_part_at_load(d, "topics.prefix", false)
}

fn robot_id_at_load<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    key_part_at_load(d, "topics.robot_id", true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sections_are_typed_at_load_and_bad_values_name_their_key() {
        let z: ZenohSection = toml::from_str("mode = \"client\"\nrequire = [\"mtls\", \"access_control\"]").unwrap();
        assert_eq!((z.mode, z.require), (Mode::Client, vec![Requirement::Mtls, Requirement::AccessControl]));
        assert_eq!(toml::from_str::<ZenohSection>("").unwrap(), ZenohSection::default());
        assert_eq!(ZenohSection::default().listen, vec!["tcp/127.0.0.1:7447".to_string()]);
        for (text, key) in [
            ("mode = \"server\"", "zenoh.mode"),
            ("require = [\"tls\"]", "zenoh.require"),
            ("lease_ms = 99", "zenoh.lease_ms"),
            ("keep_alive = 0", "zenoh.keep_alive"),
            ("retry_init_ms = 0", "zenoh.retry_init_ms"),
            ("retry_max_ms = 60001", "zenoh.retry_max_ms"),
        ] {
            let e = toml::from_str::<ZenohSection>(text).unwrap_err().to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
        let t: TopicsSection = toml::from_str("prefix = \"a/b\"\nrobot_id = \"r7\"").unwrap();
        assert_eq!((t.prefix.as_str(), t.robot_id.as_str(), t.json_mirror), ("a/b", "r7", true));
        for (text, key) in [("robot_id = \"a/b\"", "topics.robot_id"), ("prefix = \"pourit/*\"", "topics.prefix"), ("robot_id = \"\"", "topics.robot_id")] {
            let e = toml::from_str::<TopicsSection>(text).unwrap_err().to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
        assert!(toml::from_str::<TopicsSection>("robot = \"x\"").unwrap_err().to_string().contains("robot"));
    }
}
