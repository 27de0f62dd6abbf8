//! The whole robot.toml: core's sections (calibration and the pipeline's parameters) plus each
//! other owner's: `[model]` (pourit-model), `[zenoh]` and `[topics]` (pourit-transport),
//! `[viewer]` (pourit-viewer), `[frame_loop]` and `[watchdog]` (pourit-runtime), `[ros2]`
//! (pourit-ros2). Every shell
//! loads its configuration through here, so a file is valid for all or for none: each section
//! is typed and checked by its owner at load, and unknown sections or keys are errors naming
//! the key.

use std::path::{Path, PathBuf};

use pourit_config::{KeyError, Section};
use pourit_core::config::PipelineConfig;
use pourit_model::ModelSection;
use pourit_runtime::config::{FrameLoopSection, WatchdogSection};
use pourit_ros2::section::Ros2Section;
use pourit_transport::section::{TopicsSection, ZenohSection};
use pourit_transport::{Mode, ZenohOptions};
use pourit_viewer::ViewerSection;
use serde::{Deserialize, Serialize};

/// The top-level sections robot.toml has beside core's ([`PipelineConfig::SECTIONS`]): each owner's
/// [`Section::NAME`], in [`ShellSections`]' field order (a test holds them equal).
pub const SHELL_SECTIONS: [&str; 7] = [ModelSection::NAME, ZenohSection::NAME, TopicsSection::NAME, ViewerSection::NAME, FrameLoopSection::NAME, WatchdogSection::NAME, Ros2Section::NAME];

/// Why a configuration is unusable; the message names the file or the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Core's sections (or an unknown top-level key).
    #[error(transparent)]
    Core(#[from] pourit_core::Error),
    /// The adapters' and the runtime's sections as they are read (syntax, types, unknown keys,
    /// values each owner checks while reading).
    #[error(transparent)]
    Parse(#[from] toml::de::Error),
    /// A value its section's owner refused after reading ([`Section::validate`]).
    #[error(transparent)]
    Key(#[from] KeyError),
}

/// The whole robot.toml, every section typed and validated.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotConfig {
    /// Core's sections: `[camera]`, `[hand_eye]` and the pipeline's parameters.
    #[serde(flatten)]
    pub core: PipelineConfig,
    pub model: ModelSection,
    pub zenoh: ZenohSection,
    pub topics: TopicsSection,
    pub viewer: ViewerSection,
    pub frame_loop: FrameLoopSection,
    pub watchdog: WatchdogSection,
    /// `[ros2]` (pourit-ros2): ROS 2 topic and frame names, rmw_zenoh node identity and QoS.
    pub ros2: Ros2Section,
}

/// The sections beside core's, as read (core's are skipped here and read by core).
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(default)]
struct ShellSections {
    model: ModelSection,
    zenoh: ZenohSection,
    topics: TopicsSection,
    viewer: ViewerSection,
    frame_loop: FrameLoopSection,
    watchdog: WatchdogSection,
    ros2: Ros2Section,
}

/// Parses and validates robot.toml text: core's sections, then every other owner's.
pub fn parse(text: &str) -> Result<RobotConfig, ConfigError> {
    let core = PipelineConfig::from_toml_str_beside(text, &SHELL_SECTIONS)?;
    let ShellSections { model, zenoh, topics, viewer, frame_loop, watchdog, ros2 } = toml::from_str(text)?;
    // Every owner's checks, once (core's ran in `from_toml_str_beside`); the watchdog's also
    // against core's feedback timeout.
    for checked in [model.validate(), zenoh.validate(), topics.validate(), viewer.validate(), frame_loop.validate(), watchdog.validate_against(core.control.feedback_timeout_ms), ros2.validate()] {
        checked?;
    }
    Ok(RobotConfig { core, model, zenoh, topics, viewer, frame_loop, watchdog, ros2 })
}

/// Reads and validates `path`; returns the configuration and its text (recorded in sessions).
pub fn read(path: &Path) -> Result<(RobotConfig, String), ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
    Ok((parse(&text)?, text))
}

/// A path from robot.toml: absolute as is, relative against the config file's folder.
pub fn relative_to(config_path: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        config_path.parent().unwrap_or(Path::new(".")).join(p)
    }
}

/// The Zenoh flags of every shell that opens a Zenoh session (`pourit-daemon`, `pourit-cli
/// publish`, `record`, `status`): command-line overrides of robot.toml's `[zenoh]`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohOverrides {
    /// Zenoh JSON5 configuration file (default: robot.toml's zenoh.config_file, if any).
    #[arg(long = "zenoh-config")]
    pub config_file: Option<PathBuf>,
    /// Zenoh mode: peer (default), client or router.
    #[arg(long)]
    pub mode: Option<Mode>,
    /// Endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Turn multicast scouting off (the default unless robot.toml turns it on).
    #[arg(long)]
    pub no_multicast_scouting: bool,
}

/// The Zenoh session options robot.toml at `config_path` describes, with the overrides applied:
/// the Zenoh file (`--zenoh-config`, else `zenoh.config_file` relative to robot.toml), then
/// robot.toml's endpoints, then the flags. `mode` and `multicast_scouting` come from robot.toml
/// only without a file (the file's otherwise); non-empty endpoint lists replace the file's. The
/// result carries `zenoh.require`, checked when the configuration is built.
pub fn zenoh_options(config_path: &Path, zenoh: &ZenohSection, o: &ZenohOverrides) -> ZenohOptions {
    let file = o.config_file.clone().or_else(|| (!zenoh.config_file.as_os_str().is_empty()).then(|| relative_to(config_path, &zenoh.config_file)));
    let from_toml = file.is_none();
    ZenohOptions {
        mode: o.mode.or_else(|| from_toml.then_some(zenoh.mode)),
        connect: if o.connect.is_empty() { zenoh.connect.clone() } else { o.connect.clone() },
        listen: if o.listen.is_empty() { zenoh.listen.clone() } else { o.listen.clone() },
        multicast_scouting: if o.no_multicast_scouting { Some(false) } else { from_toml.then_some(zenoh.multicast_scouting) },
        config_file: file,
        require: zenoh.require.clone(),
        link: from_toml.then(|| zenoh.link()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pourit_model::Provider;
    use pourit_transport::security::Requirement;
    use pourit_transport::Mode;

    const BASE: &str = "[camera]\nfx = 600.0\nfy = 600.0\ncx = 320.0\ncy = 240.0\nwidth = 640\nheight = 480\n[hand_eye]\nbase_from_camera = [[1.0,0.0,0.0,0.0],[0.0,1.0,0.0,0.0],[0.0,0.0,1.0,0.0],[0.0,0.0,0.0,1.0]]\n";

    /// Every section with a bad value: the error names the key in the one form
    /// (`config key `<key>`: <rule>`), whichever crate owns the section; unknown keys and
    /// sections are named too.
    #[test]
    fn every_section_is_checked_by_its_owner() {
        assert!(parse(BASE).is_ok());
        let bad_values = [
            ("[model]\nintra_threads = 0", "model.intra_threads"),
            ("[model]\nexecution_provider = \"tpu\"", "model.execution_provider"),
            ("[zenoh]\nmode = \"server\"", "zenoh.mode"),
            ("[zenoh]\nrequire = [\"tls\"]", "zenoh.require"),
            ("[zenoh]\nlease_ms = 99", "zenoh.lease_ms"),
            ("[topics]\nrobot_id = \"a/b\"", "topics.robot_id"),
            ("[topics]\nprefix = \"pourit/*\"", "topics.prefix"),
            ("[viewer]\nbind = \"0.0.0.0:8765\"", "viewer.bind"),
            ("[viewer]\nmax_clients = 0", "viewer.max_clients"),
            ("[frame_loop]\njobs = 0", "frame_loop.jobs"),
            ("[frame_loop]\njobs = 65", "frame_loop.jobs"),
            ("[frame_loop]\nintake_queue = 0", "frame_loop.intake_queue"),
            ("[watchdog]\ntick_ms = 0", "watchdog.tick_ms"),
            ("[watchdog]\nhold_period_ms = 5", "watchdog.hold_period_ms"),
            ("[watchdog]\ntick_ms = 100\nhold_period_ms = 100\n[control]\nfeedback_timeout_ms = 100", "watchdog.tick_ms"),
            ("[ros2]\ndepth = 0", "ros2.depth"),
            ("[ros2]\nnode_name = \"a/b\"", "ros2.node_name"),
            ("[camera]\nfx = -1.0", "camera"),
            ("[control]\nkp = -1.0", "control.kp"),
            ("[tracking]\nmax_coast_ms = 0", "tracking.max_coast_ms"),
            ("[onset]\nevidence_frames = 0", "onset.evidence_frames"),
            ("[feedback]\nlinear_tail_m = 0.0", "feedback.linear_tail_m"),
        ];
        for (extra, key) in bad_values {
            // `[camera]` replaces BASE's, so it is written in full.
            let text = if extra.starts_with("[camera]") { BASE.replace("fx = 600.0", "fx = -1.0") } else { format!("{BASE}{extra}\n") };
            let e = parse(&text).unwrap_err().to_string();
            assert!(e.contains(&format!("config key `{key}`: ")), "{extra:?}: error {e:?} does not name {key} in the one form");
        }
        for (extra, key) in [("[model]\npaht = \"x.onnx\"", "paht"), ("[frame_loop]\nworkers = 2", "workers"), ("[modle]\npath = \"x.onnx\"", "modle")] {
            let e = parse(&format!("{BASE}{extra}\n")).unwrap_err().to_string();
            assert!(e.contains(key), "{extra:?}: error {e:?} does not name {key}");
        }
        let e = read(Path::new("/nonexistent/robot.toml")).unwrap_err();
        assert!(matches!(e, ConfigError::Read { .. }) && e.to_string().starts_with("/nonexistent/robot.toml: cannot read"));
    }

    #[test]
    fn sections_are_typed_at_load() {
        let c = parse(&format!("{BASE}[model]\nexecution_provider = \"cuda\"\n[zenoh]\nmode = \"client\"\nrequire = [\"usrpwd\"]\n[frame_loop]\njobs = 3\n[watchdog]\ntick_ms = 5\nhold_period_ms = 20\n")).unwrap();
        assert_eq!((c.model.execution_provider, c.zenoh.mode, c.zenoh.require.as_slice()), (Provider::Cuda, Mode::Client, &[Requirement::Usrpwd][..]));
        assert_eq!((c.frame_loop.daemon_jobs(), c.frame_loop.intake_queue, c.watchdog.tick_ms, c.watchdog.hold_period_ms), (3, 1024, 5, 20));
        assert_eq!(c.core.camera.width, 640);
    }

    #[test]
    fn shell_sections_list_every_section_beside_cores() {
        let v = serde_json::to_value(ShellSections::default()).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys, SHELL_SECTIONS);
        let c = parse(BASE).unwrap();
        let all = serde_json::to_value(&c).unwrap();
        let all: Vec<&str> = all.as_object().unwrap().keys().map(String::as_str).collect();
        let expected: Vec<&str> = PipelineConfig::SECTIONS.iter().chain(SHELL_SECTIONS.iter()).copied().collect();
        assert_eq!(all, expected);
    }

    #[test]
    fn zenoh_overrides_apply_over_the_section() {
        let c = parse(&format!("{BASE}[zenoh]\nconnect = [\"tcp/10.0.0.2:7447\"]\nmode = \"client\"\n")).unwrap();
        let at = Path::new("/robots/r1/robot.toml");
        let o = zenoh_options(at, &c.zenoh, &ZenohOverrides::default());
        assert_eq!((o.mode, o.connect.as_slice(), o.listen.as_slice(), o.multicast_scouting), (Some(Mode::Client), &["tcp/10.0.0.2:7447".to_string()][..], &["tcp/127.0.0.1:7447".to_string()][..], Some(false)));
        let o = zenoh_options(at, &c.zenoh, &ZenohOverrides { config_file: Some("z.json5".into()), listen: vec!["tcp/0.0.0.0:7447".into()], ..Default::default() });
        assert_eq!((o.mode, o.config_file, o.listen, o.multicast_scouting), (None, Some(PathBuf::from("z.json5")), vec!["tcp/0.0.0.0:7447".to_string()], None));
        let c = parse(&format!("{BASE}[zenoh]\nconfig_file = \"zenoh.json5\"\n")).unwrap();
        assert_eq!(zenoh_options(at, &c.zenoh, &ZenohOverrides::default()).config_file, Some(PathBuf::from("/robots/r1/zenoh.json5")));
    }
}

#[cfg(test)]
mod example_file_tests {
    use super::*;

    /// The committed, documented config/robot.toml parses, and every value it shows equals the
    /// code's default (so the documentation of defaults cannot drift from the code), in every
    /// section beside core's (core's own test checks its sections).
    #[test]
    fn committed_example_documents_the_defaults() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/robot.toml");
        let (c, _) = read(Path::new(path)).unwrap();
        assert_eq!(c.core.stage_params(), pourit_core::config::StageParams::default());
        assert_eq!(c.model.path, PathBuf::from("../models/pourit-lite0.int8.onnx"));
        assert_eq!(ModelSection { path: ModelSection::default().path, ..c.model.clone() }, ModelSection::default());
        assert_eq!(c.zenoh, ZenohSection::default());
        assert_eq!(c.topics, TopicsSection::default());
        assert_eq!(c.viewer, ViewerSection::default());
        assert_eq!(c.frame_loop, FrameLoopSection::default());
        assert_eq!(c.watchdog, WatchdogSection::default());
        assert_eq!(c.ros2, Ros2Section::default());
        // The file shows every section (an absent one would pass the comparisons above).
        let text = std::fs::read_to_string(path).unwrap();
        for s in PipelineConfig::SECTIONS.iter().chain(SHELL_SECTIONS.iter()) {
            assert!(text.lines().any(|l| l.trim() == format!("[{s}]")), "config/robot.toml has no [{s}]");
        }
    }
}
