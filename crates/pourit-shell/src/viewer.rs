//! Starting the live view the way every shell does: robot.toml's `[viewer]` with a command
//! line's `--viewer ADDR` and `--viewer-allow-remote`, the server named for the shell.

use std::collections::BTreeMap;

use pourit_viewer::section::options_with_flag;
use pourit_viewer::{KeyError, ServerOptions, Viewer, ViewerError, ViewerSection};

/// The live view's options, `None` when it is off (no `--viewer` and `viewer.enabled = false`).
/// `addr` (a `--viewer` flag) replaces `viewer.bind`; `allow_remote` adds to
/// `viewer.allow_remote`.
pub fn viewer_options(section: &ViewerSection, addr: Option<&str>, allow_remote: bool) -> Result<Option<ServerOptions>, KeyError> {
    if addr.is_none() && !section.enabled {
        return Ok(None);
    }
    options_with_flag(section, addr, allow_remote).map(Some)
}

/// Starts the server on `runtime`, named `name` in its `serverInfo` with `metadata`.
pub fn start_viewer(mut opts: ServerOptions, name: &str, metadata: BTreeMap<String, String>, runtime: &tokio::runtime::Handle) -> Result<Viewer, ViewerError> {
    opts.name = name.to_string();
    opts.metadata = metadata;
    Viewer::start(opts, runtime)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_unless_enabled_or_flagged() {
        let off = ViewerSection::default();
        assert!(viewer_options(&off, None, false).unwrap().is_none());
        let o = viewer_options(&off, Some("127.0.0.1:9001"), false).unwrap().unwrap();
        assert_eq!(o.bind, "127.0.0.1:9001".parse().unwrap());
        let on = ViewerSection { enabled: true, ..ViewerSection::default() };
        assert_eq!(viewer_options(&on, None, false).unwrap().unwrap().bind, "127.0.0.1:8765".parse().unwrap());
        assert_eq!(viewer_options(&off, Some("0.0.0.0:9001"), false).unwrap_err().key, "--viewer");
        assert!(viewer_options(&off, Some("0.0.0.0:9001"), true).is_ok());
    }

    #[test]
    fn started_server_listens_under_its_name() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let o = viewer_options(&ViewerSection::default(), Some("127.0.0.1:0"), false).unwrap().unwrap();
        let v = start_viewer(o, "test", BTreeMap::new(), rt.handle()).unwrap();
        assert!(v.local_addr().ip().is_loopback() && v.local_addr().port() != 0);
        v.shutdown();
    }
}
