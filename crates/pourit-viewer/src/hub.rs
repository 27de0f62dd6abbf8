//! The server's shared state: channels, connected clients with their subscriptions and bounded
//! queues, and the counters. Every critical section is a few map operations and copies.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use bytes::Bytes;
use pourit_session::topics::SchemaDef;
use tokio::sync::Notify;

use crate::protocol::{self, Channel, Level, Subscription};
use crate::{ServerOptions, JSON_SCHEMA_ENCODING};

/// Control messages (advertise, status) waiting for one client at most; a client that lets
/// this many pile up is disconnected.
pub const CONTROL_QUEUE: usize = 64;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    match m.lock() {
        Ok(g) => g,
        Err(p) => p.into_inner(),
    }
}

/// What a client's writer does next.
pub enum Outgoing {
    Text(String),
    Binary(Bytes),
    /// Close with a code and a reason, then stop.
    Close(u16, String),
}

#[derive(Default)]
struct QueueInner {
    control: VecDeque<String>,
    data: VecDeque<Bytes>,
    data_bytes: usize,
    close: Option<(u16, String)>,
}

/// One client's outbox: control messages first, then data, bounded by count and bytes.
pub struct ClientQueue {
    inner: Mutex<QueueInner>,
    pub ready: Notify,
    max_messages: usize,
    max_bytes: usize,
}

impl ClientQueue {
    fn new(max_messages: usize, max_bytes: usize) -> Self {
        Self { inner: Mutex::new(QueueInner::default()), ready: Notify::new(), max_messages, max_bytes }
    }

    /// Queues a data frame, dropping the oldest ones past the bounds (a frame larger than the byte
    /// bound is still sent when nothing else waits). Returns how many were dropped.
    fn push_data(&self, frame: Bytes) -> u64 {
        let mut q = lock(&self.inner);
        if q.close.is_some() {
            return 0;
        }
        let mut dropped = 0;
        while !q.data.is_empty() && (q.data.len() >= self.max_messages || q.data_bytes + frame.len() > self.max_bytes) {
            if let Some(old) = q.data.pop_front() {
                q.data_bytes -= old.len();
                dropped += 1;
            }
        }
        q.data_bytes += frame.len();
        q.data.push_back(frame);
        drop(q);
        self.ready.notify_one();
        dropped
    }

    /// Queues a control message; `false` when the control queue is full (the client must go).
    fn push_control(&self, text: String) -> bool {
        let mut q = lock(&self.inner);
        if q.close.is_some() {
            return true;
        }
        if q.control.len() >= CONTROL_QUEUE {
            return false;
        }
        q.control.push_back(text);
        drop(q);
        self.ready.notify_one();
        true
    }

    /// Asks the writer to close the connection (queued data is discarded).
    pub fn close(&self, code: u16, reason: String) {
        let mut q = lock(&self.inner);
        if q.close.is_none() {
            q.close = Some((code, reason));
            q.data.clear();
            q.data_bytes = 0;
            q.control.clear();
        }
        drop(q);
        self.ready.notify_one();
    }

    /// The next thing to write, if any.
    pub fn pop(&self) -> Option<Outgoing> {
        let mut q = lock(&self.inner);
        if let Some((code, reason)) = q.close.take() {
            // Stays closed: later pushes are ignored.
            q.close = Some((code, String::new()));
            return Some(Outgoing::Close(code, reason));
        }
        if let Some(t) = q.control.pop_front() {
            return Some(Outgoing::Text(t));
        }
        let f = q.data.pop_front()?;
        q.data_bytes -= f.len();
        Some(Outgoing::Binary(f))
    }

    fn bytes(&self) -> usize {
        lock(&self.inner).data_bytes
    }
}

struct ChannelEntry {
    channel: Channel,
    latched: bool,
    /// The channel's last message (log time, payload), sent to each new subscriber: kept always
    /// for latched channels, for the others while a client is connected (so a client that
    /// subscribes on a channel's advertisement still gets the message that advertised it).
    last: Option<(u64, Bytes)>,
}

struct ClientEntry {
    addr: SocketAddr,
    queue: Arc<ClientQueue>,
    /// channel id -> subscription id.
    subs: HashMap<u32, u32>,
}

#[derive(Default)]
struct State {
    channels: Vec<ChannelEntry>,
    clients: BTreeMap<u64, ClientEntry>,
    next_client: u64,
}

/// Counters of the server (also in the daemon's status, under `viewer`).
#[derive(Debug, Clone, Default, serde::Serialize, PartialEq, Eq)]
pub struct ViewerStats {
    pub clients_connected: usize,
    pub clients_total: u64,
    /// Connections refused at the handshake or closed for misbehaving, by reason.
    pub clients_refused: BTreeMap<String, u64>,
    pub subscriptions: usize,
    pub channels: usize,
    pub messages_sent: u64,
    pub bytes_sent: u64,
    /// Messages dropped from slow clients' queues.
    pub messages_dropped: u64,
}

pub struct Hub {
    pub opts: ServerOptions,
    pub session_id: String,
    state: Mutex<State>,
    refused: Mutex<BTreeMap<String, u64>>,
    subscriptions: AtomicUsize,
    clients_total: AtomicU64,
    pub sent: AtomicU64,
    pub bytes_sent: AtomicU64,
    dropped: AtomicU64,
}

impl Hub {
    pub fn new(opts: ServerOptions) -> Self {
        let session_id = format!("{}", std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis()).unwrap_or(0));
        Self {
            opts,
            session_id,
            state: Mutex::new(State::default()),
            refused: Mutex::new(BTreeMap::new()),
            subscriptions: AtomicUsize::new(0),
            clients_total: AtomicU64::new(0),
            sent: AtomicU64::new(0),
            bytes_sent: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
        }
    }

    pub fn refused(&self, kind: &str) {
        *lock(&self.refused).entry(kind.to_string()).or_default() += 1;
    }

    pub fn client_count(&self) -> usize {
        lock(&self.state).clients.len()
    }

    /// Registers a client: its queue gets `serverInfo` and the advertised channels. `None` when
    /// the server is full.
    pub fn connect(&self, addr: SocketAddr) -> Option<(u64, Arc<ClientQueue>)> {
        let mut s = lock(&self.state);
        if s.clients.len() >= self.opts.max_clients {
            return None;
        }
        let queue = Arc::new(ClientQueue::new(self.opts.client_queue_messages, self.opts.client_queue_bytes));
        queue.push_control(protocol::server_info(&self.opts.name, &self.opts.metadata, &self.session_id));
        if !s.channels.is_empty() {
            queue.push_control(protocol::advertise(s.channels.iter().map(|c| &c.channel)));
        }
        s.next_client += 1;
        let id = s.next_client;
        s.clients.insert(id, ClientEntry { addr, queue: queue.clone(), subs: HashMap::new() });
        self.clients_total.fetch_add(1, Ordering::Relaxed);
        Some((id, queue))
    }

    pub fn disconnect(&self, client: u64) {
        let mut s = lock(&self.state);
        if let Some(c) = s.clients.remove(&client) {
            self.subscriptions.fetch_sub(c.subs.len(), Ordering::Relaxed);
            tracing::info!(addr = %c.addr, "viewer: client disconnected");
        }
        if s.clients.is_empty() {
            for c in s.channels.iter_mut().filter(|c| !c.latched) {
                c.last = None;
            }
        }
    }

    /// Applies a client's subscriptions; problems with single entries (an unknown channel, an id
    /// in use, a channel already subscribed) are reported to the client as status errors.
    pub fn subscribe(&self, client: u64, subs: Vec<Subscription>) {
        let mut s = lock(&self.state);
        let State { channels, clients, .. } = &mut *s;
        let Some(c) = clients.get_mut(&client) else { return };
        let mut added = 0;
        let mut latched = Vec::new();
        for sub in subs {
            let problem = if (sub.channel_id as usize).checked_sub(1).and_then(|i| channels.get(i)).is_none() {
                Some(format!("unknown channel id {}", sub.channel_id))
            } else if c.subs.values().any(|&v| v == sub.id) {
                Some(format!("subscription id {} is in use", sub.id))
            } else if c.subs.contains_key(&sub.channel_id) {
                Some(format!("channel {} is already subscribed", sub.channel_id))
            } else {
                None
            };
            if let Some(p) = problem {
                c.queue.push_control(protocol::status(Level::Error, &p));
                continue;
            }
            c.subs.insert(sub.channel_id, sub.id);
            added += 1;
            if let Some((t, data)) = &channels[sub.channel_id as usize - 1].last {
                latched.push(protocol::message_data(sub.id, *t, data));
            }
        }
        self.subscriptions.fetch_add(added, Ordering::Relaxed);
        for f in latched {
            self.dropped.fetch_add(c.queue.push_data(Bytes::from(f)), Ordering::Relaxed);
        }
    }

    pub fn unsubscribe(&self, client: u64, ids: Vec<u32>) {
        let mut s = lock(&self.state);
        let Some(c) = s.clients.get_mut(&client) else { return };
        for id in ids {
            let before = c.subs.len();
            c.subs.retain(|_, v| *v != id);
            if c.subs.len() == before {
                c.queue.push_control(protocol::status(Level::Warning, &format!("unknown subscription id {id}")));
            } else {
                self.subscriptions.fetch_sub(1, Ordering::Relaxed);
            }
        }
    }

    /// Advertises the channel of (topic, schema) now, before its first message (a no-op when it
    /// exists), so that viewers can subscribe before the first message is sent.
    pub fn advertise(&self, topic: &str, schema: &SchemaDef) {
        let mut s = lock(&self.state);
        let State { channels, clients, .. } = &mut *s;
        self.channel_index(channels, clients, topic, schema);
    }

    /// The index of the channel of (topic, schema), advertised to every client when new.
    fn channel_index(&self, channels: &mut Vec<ChannelEntry>, clients: &mut BTreeMap<u64, ClientEntry>, topic: &str, schema: &SchemaDef) -> usize {
        match channels.iter().position(|c| c.channel.topic == topic && c.channel.schema_name == schema.name) {
            Some(i) => i,
            None => {
                let channel = Channel {
                    id: channels.len() as u32 + 1,
                    topic: topic.to_string(),
                    encoding: if schema.encoding == JSON_SCHEMA_ENCODING { "json" } else { "protobuf" },
                    schema_name: schema.name.clone(),
                    schema_encoding: schema.encoding.clone(),
                    schema: schema.data.to_vec(),
                };
                let text = protocol::advertise([&channel]);
                let mut full = Vec::new();
                for (id, c) in clients.iter() {
                    if !c.queue.push_control(text.clone()) {
                        full.push(*id);
                    }
                }
                for id in full {
                    if let Some(c) = clients.get(&id) {
                        self.refused("control_queue_full");
                        tracing::warn!(addr = %c.addr, "viewer: client does not read its control messages: disconnected");
                        c.queue.close(1008, "control queue full".into());
                    }
                }
                let latched = self.opts.latched_topics.iter().any(|t| t == topic);
                channels.push(ChannelEntry { channel, latched, last: None });
                channels.len() - 1
            }
        }
    }

    pub fn send(&self, topic: &str, schema: &SchemaDef, log_time_ns: u64, data: &[u8]) {
        let mut s = lock(&self.state);
        let State { channels, clients, .. } = &mut *s;
        let idx = self.channel_index(channels, clients, topic, schema);
        let entry = &mut channels[idx];
        if entry.latched || !clients.is_empty() {
            entry.last = Some((log_time_ns, Bytes::copy_from_slice(data)));
        }
        let channel_id = entry.channel.id;
        for c in clients.values() {
            if let Some(&sub) = c.subs.get(&channel_id) {
                let dropped = c.queue.push_data(Bytes::from(protocol::message_data(sub, log_time_ns, data)));
                if dropped > 0 {
                    self.dropped.fetch_add(dropped, Ordering::Relaxed);
                }
            }
        }
    }

    pub fn subscriptions(&self) -> usize {
        self.subscriptions.load(Ordering::Relaxed)
    }

    pub fn queued_bytes(&self) -> usize {
        lock(&self.state).clients.values().map(|c| c.queue.bytes()).sum()
    }

    pub fn close_all(&self) {
        for c in lock(&self.state).clients.values() {
            c.queue.close(1001, "server stopping".into());
        }
    }

    pub fn stats(&self) -> ViewerStats {
        let (clients_connected, channels) = {
            let s = lock(&self.state);
            (s.clients.len(), s.channels.len())
        };
        ViewerStats {
            clients_connected,
            clients_total: self.clients_total.load(Ordering::Relaxed),
            clients_refused: lock(&self.refused).clone(),
            subscriptions: self.subscriptions(),
            channels,
            messages_sent: self.sent.load(Ordering::Relaxed),
            bytes_sent: self.bytes_sent.load(Ordering::Relaxed),
            messages_dropped: self.dropped.load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(n: usize) -> Bytes {
        Bytes::from(vec![0u8; n])
    }

    #[test]
    fn a_full_queue_drops_its_oldest_data_by_count_and_by_bytes() {
        let q = ClientQueue::new(3, 100);
        assert_eq!(q.push_data(frame(10)), 0);
        assert_eq!(q.push_data(frame(20)), 0);
        assert_eq!(q.push_data(frame(30)), 0);
        // Count bound: the 10-byte frame goes.
        assert_eq!(q.push_data(frame(40)), 1);
        assert_eq!(q.bytes(), 90);
        // Byte bound: 90 + 60 > 100, so 20 and 30 go (40 + 60 = 100 fits).
        assert_eq!(q.push_data(frame(60)), 2);
        assert_eq!(q.bytes(), 100);
        // A frame over the byte bound is kept when alone.
        assert_eq!(q.push_data(frame(500)), 2);
        assert_eq!(q.bytes(), 500);
        assert!(matches!(q.pop(), Some(Outgoing::Binary(b)) if b.len() == 500));
        assert!(q.pop().is_none());
    }

    #[test]
    fn control_goes_first_and_close_discards_the_rest() {
        let q = ClientQueue::new(8, 1000);
        q.push_data(frame(1));
        assert!(q.push_control("a".into()));
        assert!(matches!(q.pop(), Some(Outgoing::Text(t)) if t == "a"));
        q.close(1008, "bye".into());
        q.push_data(frame(1));
        assert!(matches!(q.pop(), Some(Outgoing::Close(1008, r)) if r == "bye"));
        assert!(matches!(q.pop(), Some(Outgoing::Close(1008, _))));
        for _ in 0..CONTROL_QUEUE {
            assert!(q.push_control("x".into()));
        }
    }

    #[test]
    fn the_control_queue_is_bounded() {
        let q = ClientQueue::new(8, 1000);
        for _ in 0..CONTROL_QUEUE {
            assert!(q.push_control("x".into()));
        }
        assert!(!q.push_control("x".into()));
    }
}
