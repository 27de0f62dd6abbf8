//! robot.toml's `[viewer]`: typed and checked at load, turned into [`ServerOptions`].

use std::net::SocketAddr;
use std::time::Duration;

use serde::{Deserialize, Deserializer, Serialize};

use crate::{ServerOptions, STATUS_TOPIC};

/// The viewer's default address: this host only.
pub const DEFAULT_VIEWER_BIND: &str = "127.0.0.1:8765";

/// `[viewer]`: the live view, a Foxglove WebSocket server (docs/viewer.md). Off by default; it
/// has no authentication. The address is parsed while the section is read; the ranges are
/// checked by [`ViewerSection::validate`] (robot.toml's loader runs it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViewerSection {
    /// Serve the live view (`--viewer ADDR` turns it on too). Default off.
    pub enabled: bool,
    /// Address and port to listen on. Default [`DEFAULT_VIEWER_BIND`].
    #[serde(deserialize_with = "bind_at_load")]
    pub bind: SocketAddr,
    /// Allow a bind address other than loopback (anyone who reaches the port sees the camera).
    /// Default off.
    pub allow_remote: bool,
    /// Connected viewers at most (>= 1). Default 4.
    pub max_clients: usize,
    /// Messages waiting for one viewer at most (>= 1; the oldest are dropped past it). Default 256.
    pub client_queue_messages: usize,
    /// Bytes waiting for one viewer at most (>= 65536; the oldest messages are dropped past it).
    /// Default 32 MiB.
    pub client_queue_bytes: usize,
    /// Largest message a viewer may send (its subscriptions), 1024 ..= 16 MiB. Default 64 KiB.
    pub max_client_message_bytes: usize,
    /// Time a viewer has to complete the WebSocket handshake (ms, >= 1). Default 5000.
    pub handshake_timeout_ms: u64,
    /// How often the daemon's status goes to `/pourit/status` (ms, >= 10). Default 1000.
    pub status_period_ms: u64,
}

impl Default for ViewerSection {
    fn default() -> Self {
        Self {
            enabled: false,
            bind: SocketAddr::from(([127, 0, 0, 1], 8765)),
            allow_remote: false,
            max_clients: 4,
            client_queue_messages: 256,
            client_queue_bytes: 32 << 20,
            max_client_message_bytes: 64 << 10,
            handshake_timeout_ms: 5000,
            status_period_ms: 1000,
        }
    }
}

fn bind_at_load<'de, D: Deserializer<'de>>(d: D) -> Result<SocketAddr, D::Error> {
    let text = String::deserialize(d)?;
    parse_address("viewer.bind", &text).map_err(serde::de::Error::custom)
}

fn parse_address(key: &'static str, text: &str) -> Result<SocketAddr, KeyError> {
    text.trim().parse().map_err(|_| bad(key, format!("{text:?} is not an address:port such as 127.0.0.1:8765")))
}

fn loopback_unless_allowed(key: &'static str, addr: SocketAddr, allow_remote: bool) -> Result<SocketAddr, KeyError> {
    if !addr.ip().is_loopback() && !allow_remote {
        return Err(bad(key, format!("{addr} is reachable from other hosts and the viewer has no authentication; bind 127.0.0.1 (and tunnel, docs/viewer.md) or allow it explicitly (viewer.allow_remote = true, --viewer-allow-remote)")));
    }
    Ok(addr)
}

/// Topics whose last message every new subscriber gets: rare messages a late viewer needs.
pub const LATCHED_TOPICS: [&str; 3] = [pourit_session::topics::CALIBRATION, pourit_session::topics::HAND_EYE, STATUS_TOPIC];

/// A `[viewer]` value out of range (or the `--viewer` flag's): the key error every section owner
/// gives.
pub use pourit_config::KeyError;
use pourit_config::Section;

fn bad(key: &'static str, reason: impl Into<String>) -> KeyError {
    KeyError::new(key, reason)
}

/// Parses a bind address and refuses one that is not loopback unless `allow_remote`: the server
/// has no authentication.
pub fn bind_address(key: &'static str, text: &str, allow_remote: bool) -> Result<SocketAddr, KeyError> {
    loopback_unless_allowed(key, parse_address(key, text)?, allow_remote)
}

impl Section for ViewerSection {
    const NAME: &'static str = "viewer";

    /// Checks every value (also when the viewer is off, so a file is valid or not whatever the
    /// flags).
    fn validate(&self) -> Result<(), KeyError> {
        options_from_section(self).map(|_| ())
    }
}

/// Checks every `[viewer]` value and gives the server options.
pub fn options_from_section(cfg: &ViewerSection) -> Result<ServerOptions, KeyError> {
    let bind = loopback_unless_allowed("viewer.bind", cfg.bind, cfg.allow_remote)?;
    if cfg.max_clients == 0 {
        return Err(bad("viewer.max_clients", "must be >= 1"));
    }
    if cfg.client_queue_messages == 0 {
        return Err(bad("viewer.client_queue_messages", "must be >= 1"));
    }
    if cfg.client_queue_bytes < 65536 {
        return Err(bad("viewer.client_queue_bytes", format!("must be >= 65536, got {}", cfg.client_queue_bytes)));
    }
    if !(1024..=16 << 20).contains(&cfg.max_client_message_bytes) {
        return Err(bad("viewer.max_client_message_bytes", format!("must be in 1024 ..= 16777216, got {}", cfg.max_client_message_bytes)));
    }
    if cfg.handshake_timeout_ms == 0 {
        return Err(bad("viewer.handshake_timeout_ms", "must be >= 1"));
    }
    if cfg.status_period_ms < 10 {
        return Err(bad("viewer.status_period_ms", format!("must be >= 10, got {}", cfg.status_period_ms)));
    }
    Ok(ServerOptions {
        bind,
        max_clients: cfg.max_clients,
        client_queue_messages: cfg.client_queue_messages,
        client_queue_bytes: cfg.client_queue_bytes,
        max_client_message_bytes: cfg.max_client_message_bytes,
        handshake_timeout: Duration::from_millis(cfg.handshake_timeout_ms),
        latched_topics: LATCHED_TOPICS.iter().map(|t| t.to_string()).collect(),
        ..ServerOptions::default()
    })
}

/// The section's options with a command line's `--viewer ADDR` (when given) as the bind address;
/// `allow_remote` adds `--viewer-allow-remote` to the section's own permission.
pub fn options_with_flag(cfg: &ViewerSection, addr: Option<&str>, allow_remote: bool) -> Result<ServerOptions, KeyError> {
    let mut o = options_from_section(cfg)?;
    if let Some(a) = addr {
        o.bind = bind_address("--viewer", a, allow_remote || cfg.allow_remote)?;
    }
    Ok(o)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_loopback() {
        let o = options_from_section(&ViewerSection::default()).unwrap();
        assert_eq!(o.bind, "127.0.0.1:8765".parse().unwrap());
        assert_eq!(o.bind, DEFAULT_VIEWER_BIND.parse().unwrap());
        assert_eq!(toml::from_str::<ViewerSection>("").unwrap(), ViewerSection::default());
        assert!(bind_address("k", "[::1]:9", false).is_ok());
    }

    #[test]
    fn a_remote_bind_needs_allow_remote_and_bad_values_name_their_key() {
        let remote: SocketAddr = "0.0.0.0:8765".parse().unwrap();
        let e = options_from_section(&ViewerSection { bind: remote, ..ViewerSection::default() }).unwrap_err();
        assert_eq!(e.key, "viewer.bind");
        assert!(e.reason.contains("no authentication"), "{e}");
        assert!(options_from_section(&ViewerSection { bind: remote, allow_remote: true, ..ViewerSection::default() }).is_ok());
        let e = toml::from_str::<ViewerSection>("bind = \"localhost\"").unwrap_err().to_string();
        assert!(e.contains("viewer.bind"), "{e}");
        assert_eq!(toml::from_str::<ViewerSection>("bind = \"127.0.0.1:9000\"").unwrap().bind, SocketAddr::from(([127, 0, 0, 1], 9000)));
        assert_eq!(options_from_section(&ViewerSection { max_clients: 0, ..ViewerSection::default() }).unwrap_err().key, "viewer.max_clients");
        assert_eq!(options_from_section(&ViewerSection { client_queue_bytes: 10, ..ViewerSection::default() }).unwrap_err().key, "viewer.client_queue_bytes");
        assert_eq!(options_from_section(&ViewerSection { max_client_message_bytes: 1 << 30, ..ViewerSection::default() }).unwrap_err().key, "viewer.max_client_message_bytes");
        assert_eq!(options_from_section(&ViewerSection { status_period_ms: 1, ..ViewerSection::default() }).unwrap_err().key, "viewer.status_period_ms");
    }
}
