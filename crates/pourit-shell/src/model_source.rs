//! Which model and ONNX Runtime library to load, from command-line overrides and robot.toml's
//! `[model]` section: the one resolution (and the one set of model flags, [`ModelArgs`]) the CLI
//! and the daemon share.

use std::path::{Path, PathBuf};

use pourit_model::{CamModel, KeyError, ModelError, ModelSection, Provider};

use crate::config::relative_to;

pub use pourit_model::SHIPPED_MODEL;

/// Command-line overrides of `[model]` (each `None`/`false`: the config's, else the default).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ModelOverrides {
    pub model: Option<PathBuf>,
    pub onnxruntime_lib: Option<PathBuf>,
    pub threads: Option<usize>,
    pub provider: Option<Provider>,
    pub flip_tta: bool,
    /// Idle inference threads sleep instead of spin-waiting (overrides `model.spin_wait`).
    pub no_spin_wait: bool,
}

/// The model flags of every shell that loads the model (`pourit-daemon`, `pourit-cli infer`,
/// `replay`, `bench`, `check-config`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ModelArgs {
    /// ONNX model (default: robot.toml's model.path, relative to the file, else the shipped
    /// models/pourit-lite0.int8.onnx).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// ONNX Runtime shared library (default: robot.toml's model.onnxruntime_lib, else ORT_DYLIB_PATH).
    #[arg(long)]
    pub onnxruntime_lib: Option<PathBuf>,
    /// Intra-op threads (default: robot.toml's model.intra_threads, else 2).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Execution provider: cpu or cuda (falls back to CPU with a warning).
    #[arg(long, value_parser = <Provider as pourit_config::Named>::from_name)]
    pub provider: Option<Provider>,
    /// Horizontal-flip test-time augmentation.
    #[arg(long)]
    pub flip_tta: bool,
    /// Idle inference threads sleep instead of spin-waiting (robot.toml's model.spin_wait = false).
    #[arg(long)]
    pub no_spin_wait: bool,
}

impl ModelArgs {
    /// The overrides these flags give.
    pub fn overrides(&self) -> ModelOverrides {
        ModelOverrides { model: self.model.clone(), onnxruntime_lib: self.onnxruntime_lib.clone(), threads: self.threads, provider: self.provider, flip_tta: self.flip_tta, no_spin_wait: self.no_spin_wait }
    }

    /// Loads the model from these flags and `[model]` of the config at the given path.
    pub fn load(&self, config: Option<(&Path, &ModelSection)>) -> Result<CamModel, LoadError> {
        load_model(&self.overrides(), config)
    }
}

/// Why the model could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// `--threads` out of range.
    #[error(transparent)]
    Threads(#[from] KeyError),
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// The model path: the flag, then the config's `model.path` (relative to the config file), then
/// the shipped model relative to the working directory or to the repository this was built in.
pub fn model_path(flag: Option<&Path>, config: Option<(&Path, &ModelSection)>) -> PathBuf {
    if let Some(p) = flag {
        return p.to_path_buf();
    }
    if let Some((cfg_path, section)) = config {
        return relative_to(cfg_path, &section.path);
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

/// The load options: `[model]` (typed and checked at load) with the overrides applied; the
/// library path relative to the config file.
pub fn model_options(o: &ModelOverrides, config: Option<(&Path, &ModelSection)>) -> Result<pourit_model::ModelOptions, LoadError> {
    let default = ModelSection::default();
    let section = config.map_or(&default, |(_, s)| s);
    let mut opts = section.options();
    if let Some(p) = o.provider {
        opts.provider = p;
    }
    if let Some(t) = o.threads {
        pourit_model::check_threads("--threads", t)?;
        opts.intra_threads = t;
    }
    opts.flip_tta |= o.flip_tta;
    opts.spin_wait &= !o.no_spin_wait;
    opts.onnxruntime_lib = o.onnxruntime_lib.clone().or_else(|| {
        let (cfg_path, s) = config?;
        (!s.onnxruntime_lib.as_os_str().is_empty()).then(|| relative_to(cfg_path, &s.onnxruntime_lib))
    });
    Ok(opts)
}

/// Loads the model the overrides and config name.
pub fn load_model(o: &ModelOverrides, config: Option<(&Path, &ModelSection)>) -> Result<CamModel, LoadError> {
    let opts = model_options(o, config)?;
    Ok(CamModel::load(&model_path(o.model.as_deref(), config), &opts)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn section(text: &str) -> ModelSection {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn flags_then_config_then_defaults() {
        let cfg = section("path = \"m/x.onnx\"\nonnxruntime_lib = \"/opt/ort/libonnxruntime.so\"\nintra_threads = 3\n");
        let at = Path::new("/robots/r1/robot.toml");
        assert_eq!(model_path(None, Some((at, &cfg))), PathBuf::from("/robots/r1/m/x.onnx"));
        assert_eq!(model_path(Some(Path::new("y.onnx")), Some((at, &cfg))), PathBuf::from("y.onnx"));
        let o = model_options(&ModelOverrides::default(), Some((at, &cfg))).unwrap();
        assert_eq!((o.intra_threads, o.provider, o.flip_tta), (3, Provider::Cpu, false));
        assert_eq!(o.onnxruntime_lib, Some(PathBuf::from("/opt/ort/libonnxruntime.so")));
        let o = model_options(&ModelOverrides { threads: Some(1), provider: Some(Provider::Cuda), flip_tta: true, ..Default::default() }, Some((at, &cfg))).unwrap();
        assert_eq!((o.intra_threads, o.provider, o.flip_tta), (1, Provider::Cuda, true));
        let o = model_options(&ModelOverrides::default(), None).unwrap();
        assert_eq!((o.intra_threads, o.provider, o.onnxruntime_lib), (2, Provider::Cpu, None));
        // --provider is typed by clap: an unknown word is refused with the words it knows.
        let err = <ModelArgs as clap::Args>::augment_args(clap::Command::new("t")).try_get_matches_from(["t", "--provider", "tpu"]).unwrap_err().to_string();
        assert!(err.contains("--provider") && err.contains(r#"must be one of "cpu", "cuda", got "tpu""#), "{err}");
        let e = model_options(&ModelOverrides { threads: Some(0), ..Default::default() }, None).unwrap_err();
        assert!(matches!(&e, LoadError::Threads(KeyError { key, .. }) if key == "--threads"), "{e}");
        let relative = section("onnxruntime_lib = \"lib/libonnxruntime.so\"\n");
        assert_eq!(model_options(&ModelOverrides::default(), Some((at, &relative))).unwrap().onnxruntime_lib, Some(PathBuf::from("/robots/r1/lib/libonnxruntime.so")));
    }
}
