//! The Zenoh side of the arm: one robot's `command` key and its daemon's `alive` token, fed to a
//! [`CommandGate`] with the arm's clock. Every sample is offered on Zenoh's receiving thread as
//! it arrives (no queue: the newest command is the only one that may act), and the arm asks
//! [`ArmClient::order`] what to do whenever its control cycle runs.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use pourit_transport::keys::{self, Keys};
use pourit_transport::{CallbackSubscriber, LivelinessSubscriber, ZenohOptions, Transport, TransportError};

use crate::gate::{ClockMode, CommandGate, Decision, GateConfig, GateCounts, Offered, Order};
use crate::wire::{decode_command, WireError};

/// Errors of the client.
#[derive(Debug, thiserror::Error)]
pub enum ArmError {
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// What the client saw, for an observer (logs, tests).
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A command arrived at `at_ns` (the arm's clock) and the gate decided; an accepted one acts
    /// until `local_deadline_ns` at the latest (also given for a refused one when the gate got
    /// as far as computing it).
    Command { command: Offered, decision: Decision, at_ns: i128, local_deadline_ns: Option<i128> },
    /// The daemon's liveliness token appeared or was withdrawn.
    Daemon { alive: bool, at_ns: i128 },
    /// A sample on the command key that is not a command.
    Undecodable { error: WireError, at_ns: i128 },
}

/// The arm's clock: the wall clock (ns since the Unix epoch) for synced deadlines, a monotonic
/// clock for arrival deadlines.
#[derive(Debug, Clone, Copy)]
enum ArmClock {
    Wall,
    Monotonic(Instant),
}

impl ArmClock {
    fn now_ns(&self) -> i128 {
        match self {
            ArmClock::Wall => SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i128),
            ArmClock::Monotonic(t0) => t0.elapsed().as_nanos() as i128,
        }
    }
}

pub type Observer = Box<dyn Fn(&Event) + Send + Sync>;

struct Shared {
    gate: Mutex<CommandGate>,
    clock: ArmClock,
    undecodable: AtomicU64,
    observer: Option<Observer>,
    /// The daemon's token is there.
    alive: AtomicBool,
    /// Since when the token has been missing (or the subscribers were declared last).
    missing_since: Mutex<Instant>,
}

impl Shared {
    fn gate(&self) -> MutexGuard<'_, CommandGate> {
        match self.gate.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        }
    }

    fn notify(&self, e: Event) {
        if let Some(o) = &self.observer {
            o(&e);
        }
    }

    fn on_command(&self, payload: &[u8]) {
        let at_ns = self.clock.now_ns();
        match decode_command(payload) {
            Ok(command) => {
                let (decision, local_deadline_ns) = {
                    let mut g = self.gate();
                    let d = g.offer(&command, at_ns);
                    (d, g.last_local_deadline_ns())
                };
                self.notify(Event::Command { command, decision, at_ns, local_deadline_ns });
            }
            Err(error) => {
                self.undecodable.fetch_add(1, Ordering::Relaxed);
                self.notify(Event::Undecodable { error, at_ns });
            }
        }
    }

    fn on_alive(&self, alive: bool) {
        let at_ns = self.clock.now_ns();
        if self.alive.swap(alive, Ordering::Relaxed) && !alive {
            *self.missing_since.lock().unwrap_or_else(|p| p.into_inner()) = Instant::now();
        }
        self.gate().daemon(alive, at_ns);
        self.notify(Event::Daemon { alive, at_ns });
    }
}

/// One robot's commands through a gate (module docs).
pub struct ArmClient {
    shared: Arc<Shared>,
    transport: Transport,
    keys: Keys,
    commands: CallbackSubscriber,
    alive: LivelinessSubscriber,
    resubscribed: u64,
}

async fn declare(transport: &Transport, keys: &Keys, shared: &Arc<Shared>) -> Result<(CallbackSubscriber, LivelinessSubscriber), ArmError> {
    let alive = {
        let s = shared.clone();
        transport.liveliness_subscriber(&keys.alive(), move |_, alive| s.on_alive(alive)).await?
    };
    let commands = {
        let s = shared.clone();
        transport.subscriber_callback(&keys.key(&keys::COMMAND), move |r| s.on_command(&r.payload)).await?
    };
    Ok((commands, alive))
}

impl ArmClient {
    /// Opens a Zenoh session with `opts` and follows `<prefix>/<robot_id>/command` and
    /// `<prefix>/<robot_id>/alive`; `observer` (if any) sees every event as it happens, on
    /// Zenoh's thread (keep it quick).
    pub async fn connect(opts: &ZenohOptions, prefix: &str, robot_id: &str, cfg: GateConfig, observer: Option<Observer>) -> Result<Self, ArmError> {
        let keys = Keys::new(prefix, robot_id);
        let clock = match cfg.clock {
            ClockMode::Synced => ArmClock::Wall,
            ClockMode::Arrival => ArmClock::Monotonic(Instant::now()),
        };
        let shared = Arc::new(Shared {
            gate: Mutex::new(CommandGate::new(cfg)),
            clock,
            undecodable: AtomicU64::new(0),
            observer,
            alive: AtomicBool::new(false),
            missing_since: Mutex::new(Instant::now()),
        });
        let transport = Transport::open(opts).await?;
        let (commands, alive) = declare(&transport, &keys, &shared).await?;
        Ok(Self { shared, transport, keys, commands, alive, resubscribed: 0 })
    }

    /// Declares the subscribers anew when the daemon's token has been missing for `after` (module
    /// docs); call it from the arm's cycle. Returns whether it did.
    pub async fn maintain(&mut self, after: Duration) -> Result<bool, ArmError> {
        {
            let mut since = self.shared.missing_since.lock().unwrap_or_else(|p| p.into_inner());
            if after.is_zero() || self.shared.alive.load(Ordering::Relaxed) || since.elapsed() < after {
                return Ok(false);
            }
            *since = Instant::now();
        }
        let (commands, alive) = declare(&self.transport, &self.keys, &self.shared).await?;
        // the new ones first, then the old ones go: no moment without a subscriber
        self.commands = commands;
        self.alive = alive;
        self.resubscribed += 1;
        tracing::warn!("no liveliness token on {} for {:?}: subscribed again", self.keys.alive(), after);
        Ok(true)
    }

    /// How many times [`ArmClient::maintain`] declared the subscribers anew.
    pub fn resubscribed(&self) -> u64 {
        self.resubscribed
    }

    /// What the arm does now.
    pub fn order(&self) -> Order {
        let now = self.shared.clock.now_ns();
        self.shared.gate().poll(now)
    }

    /// The arm's clock (ns): the wall clock in synced mode, monotonic since connect in arrival mode.
    pub fn now_ns(&self) -> i128 {
        self.shared.clock.now_ns()
    }

    /// The gate's decisions so far.
    pub fn counts(&self) -> GateCounts {
        self.shared.gate().counts().clone()
    }

    /// Samples on the command key that were not commands.
    pub fn undecodable(&self) -> u64 {
        self.shared.undecodable.load(Ordering::Relaxed)
    }

    pub async fn close(self) -> Result<(), ArmError> {
        drop(self.commands);
        drop(self.alive);
        Ok(self.transport.close().await?)
    }
}
