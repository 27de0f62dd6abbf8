//! robot.toml's `[zenoh]` and `[topics]`: the transport's own sections, typed while they are
//! read (a bad value is a parse error naming its key, e.g. `zenoh.mode`, `topics.robot_id`).

use std::path::PathBuf;

use serde::{Deserialize, Deserializer, Serialize};

use crate::keys::check_key_part;
use crate::security::{check_requirements, Requirement};
use crate::{Mode, SectionError};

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
}

impl Default for ZenohSection {
    fn default() -> Self {
        // Reachable from this host only, no discovery: other hosts need an explicit listen
        // endpoint (docs/daemon.md), so the network is never open by default.
        Self { config_file: PathBuf::new(), mode: Mode::Peer, connect: Vec::new(), listen: vec![DEFAULT_LISTEN.into()], multicast_scouting: false, accept_network_calibration: false, require: Vec::new() }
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
    text.parse().map_err(|reason| serde::de::Error::custom(SectionError { key: "zenoh.mode", reason }))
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
        for (text, key) in [("mode = \"server\"", "zenoh.mode"), ("require = [\"tls\"]", "zenoh.require")] {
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
