//! robot.toml at load: core parses it and checks what core reads; each adapter checks its own
//! section (`[model]`: pourit-model, `[zenoh]` and `[topics]`: pourit-transport). Every shell
//! loads its configuration through here, so a file is valid for all or for none.

use std::path::Path;

use pourit_core::config::RobotConfig;

/// Why a configuration is unusable; the message names the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: cannot read: {reason}")]
    Read { path: String, reason: String },
    #[error("{0}")]
    Core(#[from] pourit_core::Error),
    #[error("{0}")]
    Model(#[from] pourit_model::SectionError),
    #[error("{0}")]
    Transport(#[from] pourit_transport::SectionError),
}

/// Parses and validates robot.toml text: core's sections, then the adapters'.
pub fn parse(text: &str) -> Result<RobotConfig, ConfigError> {
    let cfg = RobotConfig::from_toml_str(text)?;
    validate_adapters(&cfg)?;
    Ok(cfg)
}

/// The adapters' checks of their sections.
pub fn validate_adapters(cfg: &RobotConfig) -> Result<(), ConfigError> {
    pourit_model::options_from_section(&cfg.model)?;
    pourit_transport::check_mode(&cfg.zenoh.mode)?;
    pourit_transport::keys::check_key_part("topics.prefix", &cfg.topics.prefix, false)?;
    pourit_transport::keys::check_key_part("topics.robot_id", &cfg.topics.robot_id, true)?;
    Ok(())
}

/// Reads and validates `path`; returns the configuration and its text (recorded in sessions).
pub fn read(path: &Path) -> Result<(RobotConfig, String), ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read { path: path.display().to_string(), reason: e.to_string() })?;
    Ok((parse(&text)?, text))
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = "[camera]\nfx = 600.0\nfy = 600.0\ncx = 320.0\ncy = 240.0\nwidth = 640\nheight = 480\n[hand_eye]\nbase_from_camera = [[1.0,0.0,0.0,0.0],[0.0,1.0,0.0,0.0],[0.0,0.0,1.0,0.0],[0.0,0.0,0.0,1.0]]\n";

    #[test]
    fn every_section_is_checked_by_its_owner() {
        assert!(parse(BASE).is_ok());
        for (extra, key) in [
            ("[model]\nintra_threads = 0", "model.intra_threads"),
            ("[model]\nexecution_provider = \"tpu\"", "model.execution_provider"),
            ("[zenoh]\nmode = \"server\"", "zenoh.mode"),
            ("[topics]\nrobot_id = \"a/b\"", "topics.robot_id"),
            ("[topics]\nprefix = \"pourit/*\"", "topics.prefix"),
            ("[control]\nkp = -1.0", "control.kp"),
        ] {
            let e = parse(&format!("{BASE}{extra}\n")).unwrap_err().to_string();
            assert!(e.contains(key), "{extra:?}: error {e:?} does not name {key}");
        }
        let e = read(Path::new("/nonexistent/robot.toml")).unwrap_err();
        assert!(matches!(e, ConfigError::Read { .. }) && e.to_string().starts_with("/nonexistent/robot.toml: cannot read"));
    }
}
