//! robot.toml at load: core parses it and checks what core reads; each adapter checks its own
//! section (`[model]`: pourit-model, `[zenoh]` and `[topics]`: pourit-transport, `[viewer]`:
//! pourit-viewer). Every shell loads its configuration through here, so a file is valid for all
//! or for none.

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
    #[error("{0}")]
    Viewer(#[from] pourit_viewer::SectionError),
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
    pourit_transport::security::check_requirements(&cfg.zenoh.require)?;
    pourit_transport::keys::check_key_part("topics.prefix", &cfg.topics.prefix, false)?;
    pourit_transport::keys::check_key_part("topics.robot_id", &cfg.topics.robot_id, true)?;
    pourit_viewer::options_from_section(&cfg.viewer)?;
    Ok(())
}

/// Command-line overrides of robot.toml's `[zenoh]` (the daemon's flags).
#[derive(Debug, Clone, Default)]
pub struct ZenohOverrides {
    pub config_file: Option<std::path::PathBuf>,
    pub mode: Option<String>,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    pub no_multicast_scouting: bool,
}

/// The Zenoh session options robot.toml at `config_path` describes, with the overrides applied:
/// the Zenoh file (`--zenoh-config`, else `zenoh.config_file` relative to robot.toml), then
/// robot.toml's endpoints, then the flags. `mode` and `multicast_scouting` come from robot.toml
/// only without a file (the file's otherwise); non-empty endpoint lists replace the file's. The
/// result carries `zenoh.require`, checked when the configuration is built.
pub fn session_options(config_path: &Path, cfg: &RobotConfig, o: &ZenohOverrides) -> Result<pourit_transport::SessionOptions, ConfigError> {
    let require = pourit_transport::security::check_requirements(&cfg.zenoh.require)?;
    let file = o.config_file.clone().or_else(|| (!cfg.zenoh.config_file.is_empty()).then(|| crate::model_source::relative_to(config_path, &cfg.zenoh.config_file)));
    let from_toml = file.is_none();
    Ok(pourit_transport::SessionOptions {
        mode: o.mode.clone().or_else(|| from_toml.then(|| cfg.zenoh.mode.clone())),
        connect: if o.connect.is_empty() { cfg.zenoh.connect.clone() } else { o.connect.clone() },
        listen: if o.listen.is_empty() { cfg.zenoh.listen.clone() } else { o.listen.clone() },
        multicast_scouting: if o.no_multicast_scouting { Some(false) } else { from_toml.then_some(cfg.zenoh.multicast_scouting) },
        config_file: file,
        require,
    })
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
            ("[zenoh]\nrequire = [\"tls\"]", "zenoh.require"),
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
