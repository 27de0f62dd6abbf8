//! What a deployment asks of its Zenoh configuration, checked before the session opens, so that
//! a daemon configured for security never runs without it.
//!
//! Two kinds of check run on the final configuration (the Zenoh file, then robot.toml's and the
//! command line's overrides):
//!
//! * always: a configuration that sets TLS certificates but has a non-TLS endpoint is refused
//!   (the certificates would protect nothing on that endpoint; typically a `tcp/` listen
//!   endpoint from robot.toml or `--listen` replaced the file's `tls/` one);
//! * on request (robot.toml `zenoh.require`): `mtls` (every endpoint TLS, a CA, client
//!   certificates required, this side's certificate and key present), `usrpwd` (a password
//!   dictionary to check peers against when listening, a user and password when connecting) and
//!   `access_control` (enabled, deny by default).

use std::path::Path;

use serde_json::Value;

use crate::{KeyError, Mode, Named, UnknownName};

/// A security property a deployment requires (robot.toml `zenoh.require`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Requirement {
    /// Mutual TLS: every link is TLS and both sides show a certificate from the CA.
    Mtls,
    /// Username/password authentication of every peer.
    Usrpwd,
    /// Zenoh access control, deny by default.
    AccessControl,
}

impl Named for Requirement {
    const NAMES: &'static [(&'static str, Self)] = &[("mtls", Requirement::Mtls), ("usrpwd", Requirement::Usrpwd), ("access_control", Requirement::AccessControl)];
}

impl Requirement {
    pub fn as_str(self) -> &'static str {
        self.name()
    }
}

impl std::str::FromStr for Requirement {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        Self::from_name(s)
    }
}

/// Validates robot.toml's `zenoh.require`.
pub fn check_requirements(items: &[String]) -> Result<Vec<Requirement>, KeyError> {
    items.iter().map(|s| Requirement::from_name(s).map_err(|e| KeyError::new("zenoh.require", format!("entries {e}")))).collect()
}

/// Why a configuration is refused: the Zenoh configuration key (slash-separated, as in Zenoh's
/// own paths) and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("insecure Zenoh configuration: `{key}`: {reason}")]
pub struct Insecure {
    pub key: String,
    pub reason: String,
}

fn insecure(key: &str, reason: impl Into<String>) -> Insecure {
    Insecure { key: key.to_string(), reason: reason.into() }
}

/// The parts of a Zenoh configuration the checks read, as plain values.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Settings {
    pub mode: Option<Mode>,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// `transport/link/tls/<name>` for each name that is set.
    pub tls: serde_json::Map<String, Value>,
    pub usrpwd: serde_json::Map<String, Value>,
    pub access_control: serde_json::Map<String, Value>,
}

/// A mode-dependent endpoint list (`[..]` or `{router: [..], peer: [..], client: [..]}`).
fn endpoints(v: &Value, mode: Mode) -> Vec<String> {
    let list = match v {
        Value::Object(m) => m.get(mode.as_str()).cloned().unwrap_or(Value::Null),
        other => other.clone(),
    };
    match list {
        Value::Array(items) => items.iter().filter_map(|e| e.as_str().map(str::to_string)).collect(),
        _ => Vec::new(),
    }
}

fn object(v: Value) -> serde_json::Map<String, Value> {
    match v {
        Value::Object(m) => m.into_iter().filter(|(_, v)| !v.is_null()).collect(),
        _ => serde_json::Map::new(),
    }
}

impl Settings {
    /// Reads the settings out of a Zenoh configuration.
    pub fn of(config: &zenoh::Config) -> Self {
        let get = |key: &str| config.get_json(key).ok().and_then(|s| serde_json::from_str::<Value>(&s).ok()).unwrap_or(Value::Null);
        let mode = get("mode").as_str().and_then(|m| m.parse::<Mode>().ok());
        let effective = mode.unwrap_or(Mode::Peer);
        Settings {
            mode,
            listen: endpoints(&get("listen/endpoints"), effective),
            connect: endpoints(&get("connect/endpoints"), effective),
            tls: object(get("transport/link/tls")),
            usrpwd: object(get("transport/auth/usrpwd")),
            access_control: object(get("access_control")),
        }
    }

    fn tls_file(&self, name: &str) -> Result<(), Insecure> {
        let key = format!("transport/link/tls/{name}");
        match self.tls.get(name).and_then(Value::as_str) {
            None | Some("") => Err(insecure(&key, "not set")),
            Some(p) if !Path::new(p).is_file() => Err(insecure(&key, format!("{p}: no such file"))),
            Some(_) => Ok(()),
        }
    }

    fn all_endpoints(&self) -> impl Iterator<Item = (&'static str, &String)> {
        self.listen.iter().map(|e| ("listen/endpoints", e)).chain(self.connect.iter().map(|e| ("connect/endpoints", e)))
    }
}

/// The checks on a configuration's settings.
pub fn check_settings(s: &Settings, require: &[Requirement]) -> Result<(), Insecure> {
    // Certificate files only (the `*_base64` forms are secrets Zenoh does not report back).
    const TLS_FILES: [&str; 5] = ["root_ca_certificate", "listen_certificate", "listen_private_key", "connect_certificate", "connect_private_key"];
    let tls_configured = TLS_FILES.iter().any(|k| s.tls.contains_key(*k));
    if tls_configured || require.contains(&Requirement::Mtls) {
        if let Some((key, e)) = s.all_endpoints().find(|(_, e)| !e.starts_with("tls/")) {
            return Err(insecure(key, format!("endpoint {e} is not TLS, but the configuration {} (use tls/ endpoints only)", if require.contains(&Requirement::Mtls) { "requires mutual TLS" } else { "sets TLS certificates" })));
        }
    }
    if require.contains(&Requirement::Mtls) {
        if s.listen.is_empty() && s.connect.is_empty() {
            return Err(insecure("listen/endpoints", "no endpoint: mutual TLS needs at least one tls/ endpoint"));
        }
        s.tls_file("root_ca_certificate")?;
        if s.tls.get("enable_mtls").and_then(Value::as_bool) != Some(true) {
            return Err(insecure("transport/link/tls/enable_mtls", "must be true (peers must show a certificate from the CA)"));
        }
        if !s.listen.is_empty() {
            s.tls_file("listen_certificate")?;
            s.tls_file("listen_private_key")?;
        }
        if !s.connect.is_empty() {
            s.tls_file("connect_certificate")?;
            s.tls_file("connect_private_key")?;
        }
    }
    if require.contains(&Requirement::Usrpwd) {
        if s.listen.is_empty() && s.connect.is_empty() {
            return Err(insecure("listen/endpoints", "no endpoint to authenticate on"));
        }
        if !s.listen.is_empty() {
            match s.usrpwd.get("dictionary_file").and_then(Value::as_str) {
                None | Some("") => return Err(insecure("transport/auth/usrpwd/dictionary_file", "not set: a listener needs the user:password dictionary to check peers against")),
                Some(p) if !Path::new(p).is_file() => return Err(insecure("transport/auth/usrpwd/dictionary_file", format!("{p}: no such file"))),
                Some(_) => {}
            }
        }
        if !s.connect.is_empty() {
            for k in ["user", "password"] {
                if s.usrpwd.get(k).and_then(Value::as_str).is_none_or(str::is_empty) {
                    return Err(insecure(&format!("transport/auth/usrpwd/{k}"), "not set: connecting needs a user and a password"));
                }
            }
        }
    }
    if require.contains(&Requirement::AccessControl) {
        if s.access_control.get("enabled").and_then(Value::as_bool) != Some(true) {
            return Err(insecure("access_control/enabled", "must be true"));
        }
        if s.access_control.get("default_permission").and_then(Value::as_str) != Some("deny") {
            return Err(insecure("access_control/default_permission", "must be \"deny\" (only what a rule allows passes)"));
        }
    }
    Ok(())
}

/// The checks on a Zenoh configuration.
pub fn check(config: &zenoh::Config, require: &[Requirement]) -> Result<(), Insecure> {
    check_settings(&Settings::of(config), require)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(json5: &str) -> zenoh::Config {
        zenoh::Config::from_json5(json5).unwrap()
    }

    fn files() -> (tempfile_dir::Dir, String, String, String) {
        let d = tempfile_dir::Dir::new();
        let (ca, cert, key) = (d.file("ca.pem"), d.file("me.pem"), d.file("me.key"));
        (d, ca, cert, key)
    }

    /// A scratch directory removed on drop (std only).
    mod tempfile_dir {
        pub struct Dir(std::path::PathBuf);
        impl Dir {
            pub fn new() -> Self {
                static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
                let p = std::env::temp_dir().join(format!("pourit-security-{}-{}", std::process::id(), N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)));
                std::fs::create_dir_all(&p).unwrap();
                Dir(p)
            }
            pub fn file(&self, name: &str) -> String {
                let p = self.0.join(name);
                std::fs::write(&p, "x").unwrap();
                p.display().to_string()
            }
        }
        impl Drop for Dir {
            fn drop(&mut self) {
                let _ = std::fs::remove_dir_all(&self.0);
            }
        }
    }

    #[test]
    fn requirements_parse_and_name_the_key() {
        assert_eq!(check_requirements(&["mtls".into(), "access_control".into()]).unwrap(), vec![Requirement::Mtls, Requirement::AccessControl]);
        assert_eq!(check_requirements(&["tls".into()]).unwrap_err().key, "zenoh.require");
        assert!(check_requirements(&[]).unwrap().is_empty());
    }

    #[test]
    fn plain_tcp_passes_when_nothing_is_asked() {
        let c = config(r#"{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7447"] } }"#);
        assert_eq!(check(&c, &[]), Ok(()));
    }

    #[test]
    fn tls_certificates_with_a_tcp_endpoint_are_refused_even_unasked() {
        let (_d, ca, cert, key) = files();
        let c = config(&format!(
            r#"{{ mode: "router", listen: {{ endpoints: ["tls/127.0.0.1:7447", "tcp/127.0.0.1:7448"] }},
               transport: {{ link: {{ tls: {{ root_ca_certificate: "{ca}", listen_certificate: "{cert}", listen_private_key: "{key}", enable_mtls: true }} }} }} }}"#
        ));
        let e = check(&c, &[]).unwrap_err();
        assert_eq!(e.key, "listen/endpoints");
        assert!(e.reason.contains("tcp/127.0.0.1:7448"), "{e}");
    }

    #[test]
    fn mtls_needs_every_piece() {
        let (_d, ca, cert, key) = files();
        let good = format!(
            r#"{{ mode: "router", listen: {{ endpoints: ["tls/127.0.0.1:7447"] }},
               transport: {{ link: {{ tls: {{ root_ca_certificate: "{ca}", listen_certificate: "{cert}", listen_private_key: "{key}", enable_mtls: true }} }} }} }}"#
        );
        assert_eq!(check(&config(&good), &[Requirement::Mtls]), Ok(()));
        // Without mTLS switched on, clients without certificates would connect.
        let no_mtls = good.replace("enable_mtls: true", "enable_mtls: false");
        assert_eq!(check(&config(&no_mtls), &[Requirement::Mtls]).unwrap_err().key, "transport/link/tls/enable_mtls");
        // A key file that is not there.
        let missing = good.replace(&key, "/nonexistent/me.key");
        let e = check(&config(&missing), &[Requirement::Mtls]).unwrap_err();
        assert_eq!(e.key, "transport/link/tls/listen_private_key");
        // A plain file with no TLS at all.
        let plain = config(r#"{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7447"] } }"#);
        assert_eq!(check(&plain, &[Requirement::Mtls]).unwrap_err().key, "listen/endpoints");
        // A client needs its own certificate for connecting.
        let client = format!(
            r#"{{ mode: "client", connect: {{ endpoints: ["tls/localhost:7447"] }},
               transport: {{ link: {{ tls: {{ root_ca_certificate: "{ca}", enable_mtls: true }} }} }} }}"#
        );
        assert_eq!(check(&config(&client), &[Requirement::Mtls]).unwrap_err().key, "transport/link/tls/connect_certificate");
    }

    #[test]
    fn mode_dependent_endpoints_use_the_mode() {
        let c = config(r#"{ mode: "client", connect: { endpoints: { client: ["tcp/127.0.0.1:7447"], peer: [] } } }"#);
        assert_eq!(Settings::of(&c).connect, vec!["tcp/127.0.0.1:7447".to_string()]);
        assert_eq!(check(&c, &[Requirement::Mtls]).unwrap_err().key, "connect/endpoints");
    }

    #[test]
    fn usrpwd_needs_a_dictionary_to_listen_and_credentials_to_connect() {
        let d = tempfile_dir::Dir::new();
        let dict = d.file("users.txt");
        let listen = format!(r#"{{ mode: "router", listen: {{ endpoints: ["tcp/127.0.0.1:7447"] }}, transport: {{ auth: {{ usrpwd: {{ dictionary_file: "{dict}" }} }} }} }}"#);
        assert_eq!(check(&config(&listen), &[Requirement::Usrpwd]), Ok(()));
        let bare = config(r#"{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:7447"] } }"#);
        assert_eq!(check(&bare, &[Requirement::Usrpwd]).unwrap_err().key, "transport/auth/usrpwd/dictionary_file");
        let connect = config(r#"{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7447"] }, transport: { auth: { usrpwd: { user: "camera", password: "pw" } } } }"#);
        assert_eq!(check(&connect, &[Requirement::Usrpwd]), Ok(()));
        let nouser = config(r#"{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7447"] } }"#);
        assert_eq!(check(&nouser, &[Requirement::Usrpwd]).unwrap_err().key, "transport/auth/usrpwd/user");
    }

    #[test]
    fn access_control_must_deny_by_default() {
        let on = config(r#"{ access_control: { enabled: true, default_permission: "deny" } }"#);
        assert_eq!(check(&on, &[Requirement::AccessControl]), Ok(()));
        let allow = config(r#"{ access_control: { enabled: true, default_permission: "allow" } }"#);
        assert_eq!(check(&allow, &[Requirement::AccessControl]).unwrap_err().key, "access_control/default_permission");
        let off = config("{}");
        assert_eq!(check(&off, &[Requirement::AccessControl]).unwrap_err().key, "access_control/enabled");
    }

    /// The shipped secure example passes its own requirements once its files exist.
    #[test]
    fn the_shipped_secure_examples_are_complete() {
        for (file, require) in [
            ("zenoh-secure.json5", vec![Requirement::Mtls, Requirement::AccessControl]),
            ("zenoh-usrpwd.json5", vec![Requirement::Usrpwd, Requirement::AccessControl]),
        ] {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config").join(file);
            let c = zenoh::Config::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let s = Settings::of(&c);
            assert_eq!(s.mode, Some(Mode::Router), "{file}");
            // Every check but the files' existence (the credentials are made by a script).
            match check_settings(&s, &require) {
                Ok(()) => {}
                Err(e) => assert!(e.reason.contains("no such file"), "{file}: {e}"),
            }
            assert_eq!(s.access_control.get("default_permission").and_then(Value::as_str), Some("deny"), "{file}");
        }
    }
}
