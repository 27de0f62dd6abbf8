//! pourit-transport: the Zenoh adapter, the only crate that knows Zenoh. `pourit-daemon` and the
//! `pourit-cli` network tools (publish, record, status) talk to the network through it.
//!
//! * [`keys`]: the key table: key expressions `<prefix>/<robot_id>/...`.
//! * [`section`]: robot.toml's `[zenoh]` and `[topics]`, typed and checked at load.
//! * [`Transport`]: a Zenoh session opened from a config file plus overrides, with publishers,
//!   subscribers, a liveliness token, a JSON queryable and queries.
//!
//! Every sample carries its encoding: `application/protobuf;<schema>` for the pourit.v1 and
//! Foxglove messages, `application/json` for the JSON mirror and the status.

pub mod keys;
pub mod section;
pub mod security;

use std::path::PathBuf;
use std::time::Duration;

use zenoh::bytes::Encoding;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// Errors of the adapter.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A Zenoh configuration file or value that Zenoh refuses: which one, and Zenoh's error.
    #[error("zenoh configuration {what}: {source}")]
    Config {
        what: String,
        #[source]
        source: zenoh::Error,
    },
    /// A Zenoh operation that failed: what was being done, and Zenoh's error.
    #[error("zenoh: {what}: {source}")]
    Zenoh {
        what: String,
        #[source]
        source: zenoh::Error,
    },
    /// The configuration asks for security it would not get (or sets TLS certificates next to a
    /// plain endpoint); the session is not opened.
    #[error(transparent)]
    Insecure(#[from] security::Insecure),
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> TransportError {
    let what = what.into();
    move |source| TransportError::Zenoh { what, source }
}

/// A bad value in robot.toml's `[zenoh]` or `[topics]` section: the key error every section
/// owner gives.
pub use pourit_config::{KeyError, Named, UnknownName};

/// Zenoh's session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Peer,
    Client,
    Router,
}

impl Named for Mode {
    const NAMES: &'static [(&'static str, Self)] = &[("peer", Mode::Peer), ("client", Mode::Client), ("router", Mode::Router)];
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        self.name()
    }
}

impl std::str::FromStr for Mode {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        Self::from_name(s)
    }
}

/// How to open the session: a Zenoh JSON5 config file, then these overrides.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ZenohOptions {
    pub config_file: Option<PathBuf>,
    /// "peer" (default), "client" or "router".
    pub mode: Option<Mode>,
    /// Endpoints such as `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    /// `None`: the file's (or Zenoh's default) setting.
    pub multicast_scouting: Option<bool>,
    /// What the final configuration must provide ([`security::check`]).
    pub require: Vec<security::Requirement>,
    /// Link liveness and recovery; `None`: the file's (or Zenoh's default) settings.
    pub link: Option<LinkOptions>,
}

/// How fast a dead or silent link is found and a lost endpoint reconnected, and how commands
/// queue (docs/fleet.md, "Link faults").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkOptions {
    /// `transport/link/tx/lease` (ms): the time after which peers declare this session dead.
    pub lease_ms: u64,
    /// `transport/link/tx/keep_alive`: keep-alives per lease.
    pub keep_alive: u32,
    /// `connect/retry`: first and largest wait between reconnection attempts (ms), doubling.
    pub retry_init_ms: u64,
    pub retry_max_ms: u64,
}

impl LinkOptions {
    /// The Zenoh configuration entries (key, JSON5 value). Besides the timing: every put carries
    /// its send time (`timestamping`), and one real-time batch per link, so commands are dropped
    /// rather than queued behind a stalled link.
    pub fn entries(&self) -> Vec<(&'static str, String)> {
        vec![
            ("transport/link/tx/lease", self.lease_ms.to_string()),
            ("transport/link/tx/keep_alive", self.keep_alive.to_string()),
            ("connect/retry", format!("{{ period_init_ms: {}, period_max_ms: {}, period_increase_factor: 2 }}", self.retry_init_ms, self.retry_max_ms)),
            ("transport/unicast/open_timeout", "2000".to_string()),
            ("timestamping/enabled", "true".to_string()),
            ("transport/link/tx/queue/size/real_time", "1".to_string()),
        ]
    }
}

fn json5_string_list(items: &[String]) -> Result<String, TransportError> {
    serde_json::to_string(items).map_err(|e| TransportError::Config { what: "endpoint list".into(), source: Box::new(e) })
}

impl ZenohOptions {
    /// The Zenoh configuration these options describe; refused when it asks for security it
    /// would not get ([`security::check`]).
    pub fn zenoh_config(&self) -> Result<zenoh::Config, TransportError> {
        let mut config = match &self.config_file {
            Some(p) => zenoh::Config::from_file(p).map_err(|source| TransportError::Config { what: p.display().to_string(), source })?,
            None => zenoh::Config::default(),
        };
        let mut set = |key: &str, value: String| {
            config.insert_json5(key, &value).map_err(|source| TransportError::Config { what: format!("{key} = {value}"), source })
        };
        let mode = self.mode.unwrap_or(Mode::Peer);
        if self.mode.is_some() || self.config_file.is_none() {
            set("mode", format!("\"{}\"", mode.as_str()))?;
        }
        if !self.connect.is_empty() {
            set("connect/endpoints", json5_string_list(&self.connect)?)?;
        }
        if !self.listen.is_empty() {
            set("listen/endpoints", json5_string_list(&self.listen)?)?;
        }
        if let Some(on) = self.multicast_scouting {
            set("scouting/multicast/enabled", on.to_string())?;
        }
        if let Some(link) = &self.link {
            for (key, value) in link.entries() {
                set(key, value)?;
            }
        }
        security::check(&config, &self.require)?;
        Ok(config)
    }
}

/// What a publisher carries: decides congestion control and priority. Every publisher is
/// express (sent at once, not held back for batching).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Traffic {
    /// Commands: only the newest may act (docs/arm.md). Dropped rather than queued when the link
    /// is congested or stalled (`CongestionControl::Drop`), so a stalled link never builds a
    /// backlog that a resumed link would deliver late; `Priority::RealTime`, ahead of everything
    /// else on the link.
    Command,
    /// Feedback: the newest value is what an observer needs. Dropped rather than queued,
    /// `Priority::InteractiveHigh`.
    Latest,
    /// Inputs a daemon takes in order (poses, calibration): blocking congestion control, never
    /// dropped by the sender, `Priority::InteractiveHigh`.
    Reliable,
    /// Images, overlays, markers: dropped under congestion, `Priority::DataHigh`.
    Bulk,
}

impl Traffic {
    /// The Zenoh congestion control and priority of this traffic.
    pub fn qos(self) -> (CongestionControl, Priority) {
        match self {
            Traffic::Command => (CongestionControl::Drop, Priority::RealTime),
            Traffic::Latest => (CongestionControl::Drop, Priority::InteractiveHigh),
            Traffic::Reliable => (CongestionControl::Block, Priority::InteractiveHigh),
            Traffic::Bulk => (CongestionControl::Drop, Priority::DataHigh),
        }
    }
}

/// A payload's encoding: `application/protobuf` with a schema name, or JSON.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Payload {
    Protobuf(&'static str),
    Json,
    /// ROS 2 CDR as rmw_zenoh sends it: Zenoh's default encoding (the type is in the key).
    Cdr,
}

impl Payload {
    fn encoding(&self) -> Encoding {
        match self {
            Payload::Protobuf(schema) => Encoding::APPLICATION_PROTOBUF.with_schema(*schema),
            Payload::Json => Encoding::APPLICATION_JSON,
            Payload::Cdr => Encoding::default(),
        }
    }
}

/// A received sample, detached from Zenoh.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Received {
    pub key: String,
    pub payload: Vec<u8>,
    /// The encoding without its schema, e.g. `application/protobuf`.
    pub encoding: String,
    /// The encoding's schema, e.g. `foxglove.CompressedImage` (empty if none).
    pub schema: String,
    /// The sample's attachment (rmw_zenoh puts its sequence number, source time and publisher
    /// gid there), if it has one.
    pub attachment: Option<Vec<u8>>,
}

impl Received {
    fn of(s: &zenoh::sample::Sample) -> Self {
        let (encoding, schema) = split_encoding(s.encoding());
        Received { key: s.key_expr().as_str().to_string(), payload: s.payload().to_bytes().into_owned(), encoding, schema, attachment: s.attachment().map(|a| a.to_bytes().into_owned()) }
    }
}

fn split_encoding(e: &Encoding) -> (String, String) {
    let text = e.to_string();
    match text.split_once(';') {
        Some((enc, schema)) => (enc.to_string(), schema.to_string()),
        None => (text, String::new()),
    }
}

/// An open Zenoh session.
#[derive(Clone)]
pub struct Transport {
    session: zenoh::Session,
}

/// A declared publisher.
pub struct Publisher {
    inner: zenoh::pubsub::Publisher<'static>,
    /// For timestamps from the session's clock (its HLC when it has one).
    session: zenoh::Session,
}

impl Publisher {
    pub async fn put(&self, payload: Vec<u8>) -> Result<(), TransportError> {
        self.inner.put(payload).await.map_err(zerr(format!("put on {}", self.inner.key_expr())))
    }

    /// Blocking put, for threads outside the async runtime.
    pub fn put_blocking(&self, payload: Vec<u8>) -> Result<(), TransportError> {
        self.inner.put(payload).wait().map_err(zerr(format!("put on {}", self.inner.key_expr())))
    }

    /// Blocking put with an attachment (rmw_zenoh's per-sample metadata).
    pub fn put_with_attachment_blocking(&self, payload: Vec<u8>, attachment: Vec<u8>) -> Result<(), TransportError> {
        // Timestamped, as rmw_zenoh's publishers do: a ROS 2 subscriber's received_timestamp
        // is the sample's Zenoh timestamp.
        self.inner.put(payload).attachment(attachment).timestamp(self.session.new_timestamp()).wait().map_err(zerr(format!("put on {}", self.inner.key_expr())))
    }

    pub fn key(&self) -> &str {
        self.inner.key_expr().as_str()
    }
}

/// A declared subscriber (bounded FIFO of Zenoh's default size).
pub struct Subscriber {
    inner: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
}

impl Subscriber {
    /// The next sample; `None` when the session closed.
    pub async fn recv(&self) -> Option<Received> {
        let s = self.inner.recv_async().await.ok()?;
        Some(Received::of(&s))
    }
}

/// A subscriber declared with a callback.
pub struct CallbackSubscriber {
    _inner: zenoh::pubsub::Subscriber<()>,
}

/// A subscriber with history (zenoh-ext's AdvancedSubscriber), undeclared when dropped.
pub struct HistorySubscriber {
    _inner: zenoh_ext::AdvancedSubscriber<()>,
}

/// A liveliness subscriber, undeclared when dropped.
pub struct LivelinessSubscriber {
    _inner: zenoh::pubsub::Subscriber<()>,
}

/// A liveliness token, withdrawn when dropped.
pub struct Alive {
    _token: zenoh::liveliness::LivelinessToken,
}

/// A queryable answering with JSON from a callback.
pub struct Queryable {
    _inner: zenoh::query::Queryable<()>,
}

impl Transport {
    pub async fn open(opts: &ZenohOptions) -> Result<Self, TransportError> {
        let config = opts.zenoh_config()?;
        let session = zenoh::open(config).await.map_err(zerr("opening the session"))?;
        Ok(Self { session })
    }

    /// This session's Zenoh id.
    pub fn id(&self) -> String {
        self.session.zid().to_string()
    }

    pub async fn publisher(&self, key: &str, payload: Payload, traffic: Traffic) -> Result<Publisher, TransportError> {
        let (cc, prio) = traffic.qos();
        let inner = self
            .session
            .declare_publisher(key.to_string())
            .encoding(payload.encoding())
            .congestion_control(cc)
            .priority(prio)
            .express(true)
            .await
            .map_err(zerr(format!("declaring publisher {key}")))?;
        Ok(Publisher { inner, session: self.session.clone() })
    }

    pub async fn subscriber(&self, key_expr: &str) -> Result<Subscriber, TransportError> {
        let inner = self.session.declare_subscriber(key_expr.to_string()).await.map_err(zerr(format!("declaring subscriber {key_expr}")))?;
        Ok(Subscriber { inner })
    }

    /// Calls `on_sample` on Zenoh's receiving thread for every sample (no queue, no task wake-up):
    /// the callback must be quick and must not block. Undeclared when the handle is dropped.
    pub async fn subscriber_callback<F>(&self, key_expr: &str, on_sample: F) -> Result<CallbackSubscriber, TransportError>
    where
        F: Fn(Received) + Send + Sync + 'static,
    {
        let inner = self
            .session
            .declare_subscriber(key_expr.to_string())
            .callback(move |s| on_sample(Received::of(&s)))
            .await
            .map_err(zerr(format!("declaring subscriber {key_expr}")))?;
        Ok(CallbackSubscriber { _inner: inner })
    }

    /// [`Transport::subscriber_callback`] that also gets, first, the last `max_samples` samples
    /// of every cache-enabled AdvancedPublisher on `key_expr`, including publishers that appear
    /// later (how ROS 2's released rmw_zenoh serves transient-local topics such as `/tf_static`
    /// to late joiners: its publishers cache under `<key>/@adv/...`), and whatever a queryable on
    /// the topic key itself answers (how earlier rmw_zenoh builds cached them, a publication cache
    /// on the topic key). A sample that comes both ways is delivered twice.
    pub async fn subscriber_callback_with_history<F>(&self, key_expr: &str, max_samples: usize, on_sample: F) -> Result<HistorySubscriber, TransportError>
    where
        F: Fn(Received) + Send + Sync + 'static,
    {
        use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig};
        let on_sample = std::sync::Arc::new(on_sample);
        let live = on_sample.clone();
        let inner = self
            .session
            .declare_subscriber(key_expr.to_string())
            .history(HistoryConfig::default().detect_late_publishers().max_samples(max_samples.max(1)))
            .callback(move |s| live(Received::of(&s)))
            .await
            .map_err(zerr(format!("declaring subscriber with history {key_expr}")))?;
        let cached = on_sample.clone();
        self.session
            .get(key_expr.to_string())
            .timeout(Duration::from_secs(5))
            .callback(move |reply| {
                if let Ok(s) = reply.result() {
                    cached(Received::of(s));
                }
            })
            .await
            .map_err(zerr(format!("querying the cache of {key_expr}")))?;
        Ok(HistorySubscriber { _inner: inner })
    }

    pub async fn liveliness(&self, key: &str) -> Result<Alive, TransportError> {
        let token = self.session.liveliness().declare_token(key.to_string()).await.map_err(zerr(format!("declaring liveliness token {key}")))?;
        Ok(Alive { _token: token })
    }

    /// Calls `on_change(key, alive)` on Zenoh's receiving thread whenever a liveliness token under
    /// `key_expr` appears (`true`) or is withdrawn (`false`), the tokens alive now included (the
    /// subscriber's history). A token is withdrawn when its owner undeclares it, when its
    /// session closes, and when the link to it dies (lease expiry): the arm's signal that its
    /// daemon is gone.
    pub async fn liveliness_subscriber<F>(&self, key_expr: &str, on_change: F) -> Result<LivelinessSubscriber, TransportError>
    where
        F: Fn(String, bool) + Send + Sync + 'static,
    {
        let inner = self
            .session
            .liveliness()
            .declare_subscriber(key_expr.to_string())
            .history(true)
            .callback(move |s| on_change(s.key_expr().as_str().to_string(), s.kind() == zenoh::sample::SampleKind::Put))
            .await
            .map_err(zerr(format!("declaring liveliness subscriber {key_expr}")))?;
        Ok(LivelinessSubscriber { _inner: inner })
    }

    /// Keys of the liveliness tokens alive under `key_expr`.
    pub async fn alive(&self, key_expr: &str, timeout: Duration) -> Result<Vec<String>, TransportError> {
        let replies = self.session.liveliness().get(key_expr.to_string()).timeout(timeout).await.map_err(zerr(format!("liveliness query {key_expr}")))?;
        let mut keys = Vec::new();
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                keys.push(s.key_expr().as_str().to_string());
            }
        }
        keys.sort();
        Ok(keys)
    }

    /// Answers queries on `key` with the JSON `answer()` returns.
    pub async fn json_queryable<F>(&self, key: &str, answer: F) -> Result<Queryable, TransportError>
    where
        F: Fn() -> String + Send + Sync + 'static,
    {
        let reply_key = key.to_string();
        let inner = self
            .session
            .declare_queryable(key.to_string())
            .callback(move |query| {
                let body = answer();
                if let Err(e) = query.reply(reply_key.clone(), body).encoding(Encoding::APPLICATION_JSON).wait() {
                    tracing::warn!("replying to a status query: {e}");
                }
            })
            .await
            .map_err(zerr(format!("declaring queryable {key}")))?;
        Ok(Queryable { _inner: inner })
    }

    /// Queries `selector`; every reply as (key, payload text).
    pub async fn query(&self, selector: &str, timeout: Duration) -> Result<Vec<(String, String)>, TransportError> {
        let replies = self.session.get(selector.to_string()).timeout(timeout).await.map_err(zerr(format!("query {selector}")))?;
        let mut out = Vec::new();
        while let Ok(r) = replies.recv_async().await {
            match r.result() {
                Ok(s) => out.push((s.key_expr().as_str().to_string(), String::from_utf8_lossy(&s.payload().to_bytes()).into_owned())),
                Err(e) => tracing::warn!("query {selector}: error reply: {}", String::from_utf8_lossy(&e.payload().to_bytes())),
            }
        }
        out.sort();
        Ok(out)
    }

    pub async fn close(self) -> Result<(), TransportError> {
        self.session.close().await.map_err(zerr("closing the session"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_build_a_config() {
        let o = ZenohOptions { mode: Some(Mode::Client), connect: vec!["tcp/127.0.0.1:7447".into()], multicast_scouting: Some(false), ..Default::default() };
        let c = o.zenoh_config().unwrap();
        let text = format!("{c}");
        assert!(text.contains("client"), "{text}");
        assert!(text.contains("tcp/127.0.0.1:7447"), "{text}");
        let missing = ZenohOptions { config_file: Some("/nonexistent/zenoh.json5".into()), ..Default::default() };
        assert!(matches!(missing.zenoh_config(), Err(TransportError::Config { .. })));
    }

    #[test]
    fn encodings_carry_the_schema() {
        let (enc, schema) = split_encoding(&Payload::Protobuf("pourit.v1.Feedback").encoding());
        assert_eq!((enc.as_str(), schema.as_str()), ("application/protobuf", "pourit.v1.Feedback"));
        let (enc, schema) = split_encoding(&Payload::Json.encoding());
        assert_eq!((enc.as_str(), schema.as_str()), ("application/json", ""));
    }

    /// Two loopback sessions: a put arrives with its encoding; the queryable answers; the
    /// liveliness token is seen and withdrawn.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn loopback_pub_sub_query_liveliness() {
        let port = 47_391;
        let a = Transport::open(&ZenohOptions { listen: vec![format!("tcp/127.0.0.1:{port}")], multicast_scouting: Some(false), ..Default::default() }).await.unwrap();
        let b = Transport::open(&ZenohOptions { connect: vec![format!("tcp/127.0.0.1:{port}")], multicast_scouting: Some(false), ..Default::default() }).await.unwrap();
        let sub = b.subscriber("test/**").await.unwrap();
        let publ = a.publisher("test/x", Payload::Protobuf("pourit.v1.Command"), Traffic::Command).await.unwrap();
        let _q = a.json_queryable("test/status", || "{\"state\":\"ok\"}".to_string()).await.unwrap();
        let token = a.liveliness("test/alive").await.unwrap();
        let mut got = None;
        for _ in 0..100 {
            publ.put(vec![1, 2, 3]).await.unwrap();
            if let Ok(Some(r)) = tokio::time::timeout(Duration::from_millis(50), sub.recv()).await {
                got = Some(r);
                break;
            }
        }
        let r = got.expect("no sample within 100 tries");
        assert_eq!(r, Received { key: "test/x".into(), payload: vec![1, 2, 3], encoding: "application/protobuf".into(), schema: "pourit.v1.Command".into(), attachment: None });
        let replies = b.query("test/status", Duration::from_secs(2)).await.unwrap();
        assert_eq!(replies, vec![("test/status".to_string(), "{\"state\":\"ok\"}".to_string())]);
        assert_eq!(b.alive("test/*", Duration::from_secs(2)).await.unwrap(), vec!["test/alive".to_string()]);
        drop(token);
        let mut gone = false;
        for _ in 0..50 {
            if b.alive("test/*", Duration::from_millis(500)).await.unwrap().is_empty() {
                gone = true;
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        assert!(gone, "liveliness token still visible after drop");
        // a latched sample cached on the topic key (a publication cache) reaches a late joiner
        let _cache = a.json_queryable("latched/tf_static", || "{\"latched\":1}".to_string()).await.unwrap();
        // (the cache is declared long before the late joiner in a cell: here, until b sees it)
        for _ in 0..100 {
            if !b.query("latched/tf_static", Duration::from_millis(200)).await.unwrap().is_empty() {
                break;
            }
        }
        let (tx, rx) = std::sync::mpsc::channel();
        let tx = std::sync::Mutex::new(tx);
        let _h = b.subscriber_callback_with_history("latched/*", 1, move |r| {
            let _ = tx.lock().map(|t| t.send(r));
        }).await.unwrap();
        let r = tokio::task::spawn_blocking(move || rx.recv_timeout(Duration::from_secs(5))).await.unwrap().expect("the cached sample");
        assert_eq!((r.key.as_str(), r.payload.as_slice()), ("latched/tf_static", b"{\"latched\":1}".as_slice()));
    }
}
