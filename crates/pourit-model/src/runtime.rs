//! The ONNX Runtime shared library, loaded once per process from a path.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use crate::error::{ModelError, RuntimeLibraryError};



static RUNTIME: OnceLock<Result<(PathBuf, ort::environment::Environment), RuntimeLibraryError>> = OnceLock::new();

/// Loads the ONNX Runtime library once per process. Later calls report the first outcome
/// (one process can load one runtime).
pub fn init_runtime(lib: Option<&Path>) -> Result<PathBuf, ModelError> {
    Ok(runtime(lib)?.0.clone())
}

pub(crate) fn runtime(lib: Option<&Path>) -> Result<&'static (PathBuf, ort::environment::Environment), RuntimeLibraryError> {
    RUNTIME.get_or_init(|| load_runtime(lib, std::env::var_os("ORT_DYLIB_PATH"))).as_ref().map_err(Clone::clone)
}

/// The library to load: the explicit path, else `ORT_DYLIB_PATH` (`env`); it must be a file.
pub(crate) fn library_path(lib: Option<&Path>, env: Option<OsString>) -> Result<PathBuf, RuntimeLibraryError> {
    let path = match lib {
        Some(p) => p.to_path_buf(),
        None => match env {
            Some(p) if !p.is_empty() => PathBuf::from(p),
            _ => return Err(RuntimeLibraryError::NoLibraryGiven),
        },
    };
    if !path.is_file() {
        return Err(RuntimeLibraryError::NoSuchFile { path });
    }
    Ok(path)
}

/// Loads the library and creates pourit's environment (uncached: see [`init_runtime`]).
pub(crate) fn load_runtime(lib: Option<&Path>, env: Option<OsString>) -> Result<(PathBuf, ort::environment::Environment), RuntimeLibraryError> {
    let path = library_path(lib, env)?;
    let builder = match ort::init_from(&path) {
        Ok(b) => b,
        Err(e) => return Err(RuntimeLibraryError::CannotLoad { path, source: Arc::new(e) }),
    };
    match builder.with_name("pourit").build() {
        Ok(env) => Ok((path, env)),
        Err(e) => Err(RuntimeLibraryError::Environment { path, source: Arc::new(e) }),
    }
}
