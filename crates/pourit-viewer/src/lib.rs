//! The live view: a server of the Foxglove WebSocket protocol (`foxglove.websocket.v1`), which
//! the Foxglove app and Lichtblick connect to. The daemon and `pourit-cli replay --viewer` hand it
//! the messages they publish or record, with the session format's topics and schemas, so a live
//! view and an opened recording look the same.
//!
//! The producer never waits for a viewer: [`Viewer::send`] copies a message into the bounded
//! queue of each client subscribed to its channel and returns; a client that falls behind loses
//! its oldest messages (counted in [`ViewerStats::messages_dropped`]). Clients are not trusted:
//! the handshake must name the protocol, a client may subscribe and unsubscribe and nothing else
//! (the server advertises no capabilities), and anything else (a malformed or oversized message,
//! an unknown operation, binary data) closes its connection with a policy-violation close frame,
//! logged and counted by reason. There is no authentication: the server binds to loopback unless
//! its owner configures otherwise.
//!
//! Wire format (server to client): `serverInfo`, `advertise` and `status` as JSON text, message
//! data as binary `0x01 | subscription id (u32 LE) | log time ns (u64 LE) | payload`.

mod client;
mod hub;
mod protocol;
pub mod section;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use pourit_session::topics::SchemaDef;
use tokio::net::TcpListener;
use tokio::sync::watch;

pub use hub::ViewerStats;
pub use section::{options_from_section, KeyError, ViewerSection, DEFAULT_VIEWER_BIND};
use hub::Hub;

/// The WebSocket subprotocol a client must ask for.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// Schema encoding of JSON channels (their messages are JSON text).
pub const JSON_SCHEMA_ENCODING: &str = "jsonschema";

/// The status channel of the daemon and replay: their status document as JSON.
pub const STATUS_TOPIC: &str = "/pourit/status";

/// The schema of [`STATUS_TOPIC`] (JSON; the document is described in docs/daemon.md).
pub fn status_schema() -> SchemaDef {
    SchemaDef { name: "pourit.v1.Status".into(), encoding: JSON_SCHEMA_ENCODING.into(), data: std::borrow::Cow::Borrowed(br#"{"type":"object","title":"pourit.v1.Status"}"#) }
}

/// How the server runs (every field documented with its default in docs/viewer.md).
#[derive(Debug, Clone)]
pub struct ServerOptions {
    /// Where to listen.
    pub bind: SocketAddr,
    /// Name sent to clients in `serverInfo`.
    pub name: String,
    /// `serverInfo` metadata (robot id, model file, ...).
    pub metadata: BTreeMap<String, String>,
    /// Connected clients at most; more are refused during the handshake (HTTP 503).
    pub max_clients: usize,
    /// Messages waiting for one client at most; past it the oldest are dropped.
    pub client_queue_messages: usize,
    /// Bytes waiting for one client at most; past it the oldest messages are dropped.
    pub client_queue_bytes: usize,
    /// Largest message a client may send (its subscriptions); larger ones close the connection.
    pub max_client_message_bytes: usize,
    /// Time a client has to complete the WebSocket handshake.
    pub handshake_timeout: Duration,
    /// Topics whose last message is kept and sent to each new subscriber (calibration, hand-eye,
    /// status: messages that come rarely).
    pub latched_topics: Vec<String>,
}

impl Default for ServerOptions {
    fn default() -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 8765)),
            name: "pourit".into(),
            metadata: BTreeMap::new(),
            max_clients: 4,
            client_queue_messages: 256,
            client_queue_bytes: 32 << 20,
            max_client_message_bytes: 64 << 10,
            handshake_timeout: Duration::from_secs(5),
            latched_topics: Vec::new(),
        }
    }
}

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    #[error("viewer: cannot listen on {addr}: {source}")]
    Bind { addr: SocketAddr, source: std::io::Error },
    #[error("viewer: {field} must be at least 1")]
    Zero { field: &'static str },
}

/// A running server. Dropping it stops accepting clients and closes the connected ones.
pub struct Viewer {
    hub: Arc<Hub>,
    local_addr: SocketAddr,
    stop: watch::Sender<bool>,
}

impl Viewer {
    /// Binds `opts.bind` and serves on `runtime` until dropped or [`Viewer::shutdown`].
    pub fn start(opts: ServerOptions, runtime: &tokio::runtime::Handle) -> Result<Self, ViewerError> {
        for (field, v) in [("max_clients", opts.max_clients), ("client_queue_messages", opts.client_queue_messages), ("client_queue_bytes", opts.client_queue_bytes), ("max_client_message_bytes", opts.max_client_message_bytes)] {
            if v == 0 {
                return Err(ViewerError::Zero { field });
            }
        }
        let bind = opts.bind;
        let std_listener = std::net::TcpListener::bind(bind).map_err(|source| ViewerError::Bind { addr: bind, source })?;
        std_listener.set_nonblocking(true).map_err(|source| ViewerError::Bind { addr: bind, source })?;
        let local_addr = std_listener.local_addr().map_err(|source| ViewerError::Bind { addr: bind, source })?;
        let listener = {
            let _entered = runtime.enter();
            TcpListener::from_std(std_listener).map_err(|source| ViewerError::Bind { addr: bind, source })?
        };
        let hub = Arc::new(Hub::new(opts));
        let (stop, stop_rx) = watch::channel(false);
        runtime.spawn(client::accept_loop(listener, hub.clone(), stop_rx));
        tracing::info!(addr = %local_addr, "viewer: serving the Foxglove WebSocket protocol (no authentication)");
        Ok(Self { hub, local_addr, stop })
    }

    /// The address it listens on (the port chosen when `bind` had port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Hands a message to every client subscribed to its channel (topic and schema), without
    /// waiting: the channel is advertised on first use. Protobuf schemas carry protobuf messages,
    /// [`JSON_SCHEMA_ENCODING`] schemas JSON text.
    pub fn send(&self, topic: &str, schema: &SchemaDef, log_time_ns: u64, data: &[u8]) {
        self.hub.send(topic, schema, log_time_ns, data);
    }

    /// Advertises the channel of (topic, schema) before its first message (see
    /// [`Viewer::send`]): a viewer can then subscribe before anything is sent.
    pub fn advertise(&self, topic: &str, schema: &SchemaDef) {
        self.hub.advertise(topic, schema);
    }

    /// Counters: clients, messages sent and dropped, clients refused or disconnected by reason.
    pub fn stats(&self) -> ViewerStats {
        self.hub.stats()
    }

    /// Subscriptions over all connected clients.
    pub fn subscriptions(&self) -> usize {
        self.hub.subscriptions()
    }

    /// Bytes waiting in the clients' queues.
    pub fn queued_bytes(&self) -> usize {
        self.hub.queued_bytes()
    }

    /// Stops accepting and closes every client (close code 1001, going away).
    pub fn shutdown(&self) {
        let _ = self.stop.send(true);
        self.hub.close_all();
    }
}

impl std::fmt::Debug for Viewer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Viewer").field("local_addr", &self.local_addr).finish_non_exhaustive()
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

#[cfg(test)]
mod tests;
