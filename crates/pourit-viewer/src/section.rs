//! robot.toml's `[viewer]`: checked at load, turned into [`ServerOptions`].

use std::net::SocketAddr;
use std::time::Duration;

use pourit_core::config::ViewerConfig;

use crate::{ServerOptions, STATUS_TOPIC};

/// Topics whose last message every new subscriber gets: rare messages a late viewer needs.
pub const LATCHED_TOPICS: [&str; 3] = [pourit_session::topics::CALIBRATION, pourit_session::topics::HAND_EYE, STATUS_TOPIC];

/// A `[viewer]` value out of range; names the key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("config key `{key}`: {reason}")]
pub struct SectionError {
    pub key: &'static str,
    pub reason: String,
}

fn bad(key: &'static str, reason: impl Into<String>) -> SectionError {
    SectionError { key, reason: reason.into() }
}

/// Parses a bind address and refuses one that is not loopback unless `allow_remote`: the server
/// has no authentication.
pub fn bind_address(key: &'static str, text: &str, allow_remote: bool) -> Result<SocketAddr, SectionError> {
    let addr: SocketAddr = text.trim().parse().map_err(|_| bad(key, format!("{text:?} is not an address:port such as 127.0.0.1:8765")))?;
    if !addr.ip().is_loopback() && !allow_remote {
        return Err(bad(key, format!("{addr} is reachable from other hosts and the viewer has no authentication; bind 127.0.0.1 (and tunnel, docs/viewer.md) or allow it explicitly (viewer.allow_remote = true, --viewer-allow-remote)")));
    }
    Ok(addr)
}

/// Checks every `[viewer]` value (also when the viewer is off, so a file is valid or not
/// whatever the flags) and gives the server options.
pub fn options_from_section(cfg: &ViewerConfig) -> Result<ServerOptions, SectionError> {
    let bind = bind_address("viewer.bind", &cfg.bind, cfg.allow_remote)?;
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
pub fn options_with_flag(cfg: &ViewerConfig, addr: Option<&str>, allow_remote: bool) -> Result<ServerOptions, SectionError> {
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
        let o = options_from_section(&ViewerConfig::default()).unwrap();
        assert_eq!(o.bind, "127.0.0.1:8765".parse().unwrap());
        assert!(bind_address("k", "[::1]:9", false).is_ok());
    }

    #[test]
    fn a_remote_bind_needs_allow_remote_and_bad_values_name_their_key() {
        let e = options_from_section(&ViewerConfig { bind: "0.0.0.0:8765".into(), ..ViewerConfig::default() }).unwrap_err();
        assert_eq!(e.key, "viewer.bind");
        assert!(e.reason.contains("no authentication"), "{e}");
        assert!(options_from_section(&ViewerConfig { bind: "0.0.0.0:8765".into(), allow_remote: true, ..ViewerConfig::default() }).is_ok());
        assert_eq!(options_from_section(&ViewerConfig { bind: "localhost".into(), ..ViewerConfig::default() }).unwrap_err().key, "viewer.bind");
        assert_eq!(options_from_section(&ViewerConfig { max_clients: 0, ..ViewerConfig::default() }).unwrap_err().key, "viewer.max_clients");
        assert_eq!(options_from_section(&ViewerConfig { client_queue_bytes: 10, ..ViewerConfig::default() }).unwrap_err().key, "viewer.client_queue_bytes");
        assert_eq!(options_from_section(&ViewerConfig { max_client_message_bytes: 1 << 30, ..ViewerConfig::default() }).unwrap_err().key, "viewer.max_client_message_bytes");
        assert_eq!(options_from_section(&ViewerConfig { status_period_ms: 1, ..ViewerConfig::default() }).unwrap_err().key, "viewer.status_period_ms");
    }
}
