//! The key table: key expressions `<prefix>/<robot_id>/<suffix>`, one per channel of the
//! interface, plus the liveliness token and the status queryable. What each key carries (its
//! schema, its session topic) is joined in `pourit_shell::channels`.

use crate::KeyError;

/// One key of the interface: its suffix under `<prefix>/<robot_id>/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeyDef {
    pub suffix: &'static str,
    /// Published by the camera / pose estimator and consumed by the daemon.
    pub input: bool,
}

pub const IMAGE: KeyDef = KeyDef { suffix: "camera/image", input: true };
/// An oracle's liquid mask (simulation): read only by a daemon started with `--oracle-mask`.
pub const ORACLE_MASK: KeyDef = KeyDef { suffix: "camera/mask", input: true };
pub const CALIBRATION: KeyDef = KeyDef { suffix: "camera/calibration", input: true };
pub const HAND_EYE: KeyDef = KeyDef { suffix: "tf/base_from_camera", input: true };
pub const SOURCE_POSE: KeyDef = KeyDef { suffix: "pose/source", input: true };
pub const TARGET_POSE: KeyDef = KeyDef { suffix: "pose/target", input: true };
pub const FEEDBACK: KeyDef = KeyDef { suffix: "feedback", input: false };
pub const FEEDBACK_JSON: KeyDef = KeyDef { suffix: "feedback/json", input: false };
pub const COMMAND: KeyDef = KeyDef { suffix: "command", input: false };
pub const OVERLAY: KeyDef = KeyDef { suffix: "overlay", input: false };

/// Every data key (not `alive` / `status`).
pub const ALL: [KeyDef; 10] = [IMAGE, ORACLE_MASK, CALIBRATION, HAND_EYE, SOURCE_POSE, TARGET_POSE, FEEDBACK, FEEDBACK_JSON, COMMAND, OVERLAY];

/// The liveliness token's suffix.
pub const ALIVE: &str = "alive";
/// The status queryable's suffix.
pub const STATUS: &str = "status";
/// The simulated clock's suffix (a simulator publishes, `pourit-daemon --clock sim` follows).
pub const CLOCK: &str = "clock";

/// Checks robot.toml's `topics.prefix` / `topics.robot_id` (`key` names the field): a non-empty
/// key expression without wildcards or edge slashes; `single_chunk` also forbids '/'.
pub fn check_key_part(key: &'static str, value: &str, single_chunk: bool) -> Result<(), KeyError> {
    if value.is_empty() || value.contains(['*', '$', '?', '#']) || value.starts_with('/') || value.ends_with('/') {
        return Err(KeyError::value(key, format!("{value:?}"), "must be a non-empty key expression chunk without wildcards or edge slashes"));
    }
    if single_chunk && value.contains('/') {
        return Err(KeyError::new(key, "must be a single key chunk (no '/')"));
    }
    Ok(())
}

/// The key space of one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    base: String,
}

impl Keys {
    pub fn new(prefix: &str, robot_id: &str) -> Self {
        Self { base: format!("{}/{}", prefix.trim_end_matches('/'), robot_id) }
    }

    /// `<prefix>/<robot_id>`.
    pub fn base(&self) -> &str {
        &self.base
    }

    pub fn key(&self, def: &KeyDef) -> String {
        format!("{}/{}", self.base, def.suffix)
    }

    pub fn alive(&self) -> String {
        format!("{}/{ALIVE}", self.base)
    }

    pub fn status(&self) -> String {
        format!("{}/{STATUS}", self.base)
    }

    /// `<prefix>/<robot_id>/**`.
    pub fn all(&self) -> String {
        format!("{}/**", self.base)
    }

    /// The interface key a received key expression is (exact match on the suffix).
    pub fn def_of(&self, key: &str) -> Option<KeyDef> {
        let suffix = key.strip_prefix(&self.base)?.strip_prefix('/')?;
        ALL.into_iter().find(|d| d.suffix == suffix)
    }

    /// `<prefix>/<robot_id>/clock`.
    pub fn clock(&self) -> String {
        format!("{}/{CLOCK}", self.base)
    }

    /// Whether a received key is this robot's liveliness token, status queryable or clock.
    pub fn is_service(&self, key: &str) -> bool {
        key.strip_prefix(&self.base).and_then(|k| k.strip_prefix('/')).is_some_and(|s| s == ALIVE || s == STATUS || s == CLOCK)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_map_both_ways() {
        let k = Keys::new("pourit/v1/", "r2");
        assert_eq!(k.key(&IMAGE), "pourit/v1/r2/camera/image");
        assert_eq!(k.key(&FEEDBACK_JSON), "pourit/v1/r2/feedback/json");
        assert_eq!(k.alive(), "pourit/v1/r2/alive");
        assert_eq!(k.status(), "pourit/v1/r2/status");
        for d in ALL {
            assert_eq!(k.def_of(&k.key(&d)), Some(d));
        }
        assert!(k.is_service("pourit/v1/r2/alive") && k.is_service("pourit/v1/r2/status") && !k.is_service("pourit/v1/r2/command"));
        assert_eq!(k.def_of("pourit/v1/r2/camera/other"), None);
        assert_eq!(k.def_of("pourit/v1/r3/camera/image"), None);
    }

    #[test]
    fn key_parts_are_checked() {
        assert!(check_key_part("topics.prefix", "pourit/v1", false).is_ok());
        assert_eq!(check_key_part("topics.prefix", "pourit/*", false).unwrap_err().key, "topics.prefix");
        assert_eq!(check_key_part("topics.robot_id", "a/b", true).unwrap_err().key, "topics.robot_id");
        assert!(check_key_part("topics.robot_id", "", true).is_err());
    }
}
