//! Which model and ONNX Runtime library to load, from command-line overrides and robot.toml's
//! `[model]` section: the one resolution the CLI and the daemon share.

use std::path::{Path, PathBuf};

use pourit_core::config::{ModelConfig, RobotConfig};
use pourit_model::{options_from_section, CamModel, ModelError, Provider, SectionError, UnknownProvider};

/// The shipped model, relative to the repository root.
pub const SHIPPED_MODEL: &str = "models/pourit-lite0.int8.onnx";

/// Command-line overrides of `[model]` (each `None`/`false`: the config's, else the default).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ModelOverrides {
    pub model: Option<PathBuf>,
    pub onnxruntime_lib: Option<PathBuf>,
    pub threads: Option<usize>,
    pub provider: Option<String>,
    pub flip_tta: bool,
    /// Idle inference threads sleep instead of spin-waiting (overrides `model.spin_wait`).
    pub no_spin_wait: bool,
}

/// Why the model could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{0}")]
    Section(#[from] SectionError),
    #[error("--provider: {0}")]
    Provider(#[from] UnknownProvider),
    #[error("{0}")]
    Model(#[from] ModelError),
}

/// A path from robot.toml: absolute as is, relative against the config file's folder.
pub fn relative_to(config_path: &Path, p: &str) -> PathBuf {
    let p = Path::new(p);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        config_path.parent().unwrap_or(Path::new(".")).join(p)
    }
}

/// The model path: the flag, then the config's `model.path` (relative to the config file), then
/// the shipped model relative to the working directory or to the repository this was built in.
pub fn model_path(flag: Option<&Path>, config: Option<(&Path, &RobotConfig)>) -> PathBuf {
    if let Some(p) = flag {
        return p.to_path_buf();
    }
    if let Some((cfg_path, cfg)) = config {
        return relative_to(cfg_path, &cfg.model.path);
    }
    let here = PathBuf::from(SHIPPED_MODEL);
    if here.is_file() {
        return here;
    }
    let built_in = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(SHIPPED_MODEL);
    if built_in.is_file() {
        return built_in;
    }
    here
}

/// The load options: `[model]` (validated by pourit-model) with the overrides applied; the
/// library path relative to the config file.
pub fn model_options(o: &ModelOverrides, config: Option<(&Path, &RobotConfig)>) -> Result<pourit_model::ModelOptions, LoadError> {
    let default = ModelConfig::default();
    let section = config.map_or(&default, |(_, c)| &c.model);
    let mut opts = options_from_section(section)?;
    if let Some(p) = &o.provider {
        opts.provider = p.parse::<Provider>()?;
    }
    if let Some(t) = o.threads {
        pourit_model::check_threads("--threads", t)?;
        opts.intra_threads = t;
    }
    opts.flip_tta |= o.flip_tta;
    opts.spin_wait &= !o.no_spin_wait;
    opts.onnxruntime_lib = o.onnxruntime_lib.clone().or_else(|| {
        let (cfg_path, c) = config?;
        (!c.model.onnxruntime_lib.is_empty()).then(|| relative_to(cfg_path, &c.model.onnxruntime_lib))
    });
    Ok(opts)
}

/// Loads the model the overrides and config name.
pub fn load_model(o: &ModelOverrides, config: Option<(&Path, &RobotConfig)>) -> Result<CamModel, LoadError> {
    let opts = model_options(o, config)?;
    Ok(CamModel::load(&model_path(o.model.as_deref(), config), &opts)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(extra: &str) -> RobotConfig {
        let text = format!(
            "[camera]\nfx = 600.0\nfy = 600.0\ncx = 320.0\ncy = 240.0\nwidth = 640\nheight = 480\n[hand_eye]\nbase_from_camera = [[1.0,0.0,0.0,0.0],[0.0,1.0,0.0,0.0],[0.0,0.0,1.0,0.0],[0.0,0.0,0.0,1.0]]\n{extra}"
        );
        RobotConfig::from_toml_str(&text).unwrap()
    }

    #[test]
    fn flags_then_config_then_defaults() {
        let cfg = config("[model]\npath = \"m/x.onnx\"\nonnxruntime_lib = \"/opt/ort/libonnxruntime.so\"\nintra_threads = 3\n");
        let at = Path::new("/robots/r1/robot.toml");
        assert_eq!(model_path(None, Some((at, &cfg))), PathBuf::from("/robots/r1/m/x.onnx"));
        assert_eq!(model_path(Some(Path::new("y.onnx")), Some((at, &cfg))), PathBuf::from("y.onnx"));
        let o = model_options(&ModelOverrides::default(), Some((at, &cfg))).unwrap();
        assert_eq!((o.intra_threads, o.provider, o.flip_tta), (3, Provider::Cpu, false));
        assert_eq!(o.onnxruntime_lib, Some(PathBuf::from("/opt/ort/libonnxruntime.so")));
        let o = model_options(&ModelOverrides { threads: Some(1), provider: Some("cuda".into()), flip_tta: true, ..Default::default() }, Some((at, &cfg))).unwrap();
        assert_eq!((o.intra_threads, o.provider, o.flip_tta), (1, Provider::Cuda, true));
        let o = model_options(&ModelOverrides::default(), None).unwrap();
        assert_eq!((o.intra_threads, o.provider, o.onnxruntime_lib), (2, Provider::Cpu, None));
        let e = model_options(&ModelOverrides { provider: Some("tpu".into()), ..Default::default() }, None).unwrap_err();
        assert!(e.to_string().starts_with("--provider: "), "{e}");
        let bad = config("[model]\nexecution_provider = \"tpu\"\n");
        assert!(matches!(model_options(&ModelOverrides::default(), Some((at, &bad))), Err(LoadError::Section(SectionError { key: "model.execution_provider", .. }))));
    }
}
