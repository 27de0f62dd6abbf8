//! The command gate: which commands may act on the arm, and what the arm does now.
//!
//! Pure: no clock, no thread, no I/O; time comes in as nanoseconds. The rules (docs/arm.md):
//!
//! * a command acts only before its deadline (`deadline_ns`, on the stamps' clock);
//! * only if its stamp is not older than the newest one the gate accepted (equal stamps are the
//!   later decision about the same instant and are accepted);
//! * a HOLD always stops; a lost daemon (its liveliness token withdrawn) stops and refuses
//!   every command until the token is back;
//! * when the accepted command's deadline passes and no newer command may act, the arm stops.
//!
//! Clocks: [`ClockMode::Synced`] compares deadlines with the arm's own clock (chrony or PTP
//! between the camera, the daemon and the arm). [`ClockMode::Arrival`] needs no sync: the
//! gate keeps `baseline = min(arrival - stamp)` over the commands offered (the clock offset plus
//! the fastest transit seen), lets it rise by `drift_ppm` of the elapsed time so that it follows
//! a drifting clock, and moves every deadline by it. A command delayed by more than its lifetime
//! beyond the fastest transit is expired.

/// How the gate compares deadlines with the arm's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockMode {
    /// The arm's clock and the stamps' clock agree (chrony / PTP).
    Synced,
    /// No clock sync: deadlines measured from the fastest transit seen.
    Arrival,
}

impl std::str::FromStr for ClockMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "synced" => Ok(ClockMode::Synced),
            "arrival" => Ok(ClockMode::Arrival),
            other => Err(format!("clock must be \"synced\" or \"arrival\", got {other:?}")),
        }
    }
}

/// The gate's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateConfig {
    pub clock: ClockMode,
    /// A command whose deadline is more than this after its stamp is refused (ns). Default 1 s.
    pub max_lifetime_ns: u64,
    /// Arrival mode: how fast the transit baseline may rise (parts per million of the elapsed
    /// time, an integer so that every implementation gives the same nanosecond). Default 200 (a
    /// crystal's drift is tens of ppm).
    pub drift_ppm: u64,
}

impl Default for GateConfig {
    fn default() -> Self {
        Self { clock: ClockMode::Synced, max_lifetime_ns: 1_000_000_000, drift_ppm: 200 }
    }
}

/// A command's mode as the wire gives it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Track,
    Hold,
    /// A value this gate does not know (never acts).
    Other(i32),
}

/// What the gate needs of a command.
#[derive(Debug, Clone, PartialEq)]
pub struct Offered {
    pub stamp_ns: u64,
    pub deadline_ns: u64,
    pub mode: Mode,
    /// The daemon's hold reason name (e.g. `STALE_FEEDBACK`), empty when tracking.
    pub hold_reason: String,
    /// Base-frame x/y velocity of the source container (m/s).
    pub velocity: [f64; 2],
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Rejection {
    /// Unknown mode or a non-finite velocity.
    Malformed,
    /// No deadline (0) or a deadline before the stamp.
    NoDeadline,
    /// The deadline is further from the stamp than `max_lifetime_ns`.
    LifetimeTooLong,
    /// The daemon's liveliness token is withdrawn.
    DaemonLost,
    /// Its deadline has passed.
    Expired,
    /// Its stamp is older than the newest accepted one.
    Older,
}

impl Rejection {
    pub const ALL: [Rejection; 6] = [Rejection::Malformed, Rejection::NoDeadline, Rejection::LifetimeTooLong, Rejection::DaemonLost, Rejection::Expired, Rejection::Older];

    pub fn name(self) -> &'static str {
        match self {
            Rejection::Malformed => "malformed",
            Rejection::NoDeadline => "no_deadline",
            Rejection::LifetimeTooLong => "lifetime_too_long",
            Rejection::DaemonLost => "daemon_lost",
            Rejection::Expired => "expired",
            Rejection::Older => "older",
        }
    }
}

/// The gate's answer to an offered command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    Accepted,
    Rejected(Rejection),
}

/// Why the arm is stopped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StopReason {
    /// The daemon's liveliness token is withdrawn.
    DaemonLost,
    /// No command accepted yet (or since the daemon was lost).
    NoCommand,
    /// The accepted command's deadline passed.
    Expired,
    /// The daemon holds, for this reason.
    Hold(String),
}

impl StopReason {
    pub fn name(&self) -> &'static str {
        match self {
            StopReason::DaemonLost => "daemon_lost",
            StopReason::NoCommand => "no_command",
            StopReason::Expired => "expired",
            StopReason::Hold(_) => "hold",
        }
    }
}

/// What the arm does now.
#[derive(Debug, Clone, PartialEq)]
pub enum Order {
    /// Move at this base-frame velocity (m/s) until `until_ns` (the arm's clock) at the latest.
    Move { velocity: [f64; 2], until_ns: i128 },
    Stop(StopReason),
}

/// The accepted command.
#[derive(Debug, Clone, PartialEq)]
struct Current {
    mode: Mode,
    hold_reason: String,
    velocity: [f64; 2],
    /// The deadline on the arm's clock.
    local_deadline_ns: i128,
}

/// The daemon's liveliness as the gate knows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Liveliness {
    Unknown,
    Alive,
    Lost,
}

/// Counts of the gate's decisions.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct GateCounts {
    pub accepted: u64,
    pub rejected: std::collections::BTreeMap<&'static str, u64>,
}

/// The command gate (module docs).
#[derive(Debug, Clone)]
pub struct CommandGate {
    cfg: GateConfig,
    alive: Liveliness,
    current: Option<Current>,
    newest_stamp_ns: Option<u64>,
    /// Arrival mode: (baseline ns, arm time of its last update).
    baseline: Option<(i128, i128)>,
    /// The local deadline computed for the last command offered (None: it failed checks 1-3).
    last_local_deadline_ns: Option<i128>,
    counts: GateCounts,
}

impl CommandGate {
    pub fn new(cfg: GateConfig) -> Self {
        Self { cfg, alive: Liveliness::Unknown, current: None, newest_stamp_ns: None, baseline: None, last_local_deadline_ns: None, counts: GateCounts::default() }
    }

    pub fn config(&self) -> &GateConfig {
        &self.cfg
    }

    pub fn counts(&self) -> &GateCounts {
        &self.counts
    }

    /// The accepted command's deadline on the arm's clock (`None` when there is none).
    pub fn current_deadline_ns(&self) -> Option<i128> {
        self.current.as_ref().map(|c| c.local_deadline_ns)
    }

    /// The local deadline the gate computed for the last command offered, accepted or not
    /// (`None` when it was refused before the deadline was computed: malformed, no deadline,
    /// lifetime too long).
    pub fn last_local_deadline_ns(&self) -> Option<i128> {
        self.last_local_deadline_ns
    }

    /// The stamp of the newest command accepted.
    pub fn newest_stamp_ns(&self) -> Option<u64> {
        self.newest_stamp_ns
    }

    /// The daemon's liveliness token appeared (`true`) or was withdrawn (`false`) at `now_ns`.
    pub fn daemon(&mut self, alive: bool, _now_ns: i128) {
        self.alive = if alive { Liveliness::Alive } else { Liveliness::Lost };
        if !alive {
            self.current = None;
        }
    }

    /// The deadline of a command on the arm's clock, updating the arrival baseline.
    fn local_deadline(&mut self, c: &Offered, now_ns: i128) -> i128 {
        match self.cfg.clock {
            ClockMode::Synced => c.deadline_ns as i128,
            ClockMode::Arrival => {
                let sample = now_ns - c.stamp_ns as i128;
                let baseline = match self.baseline {
                    None => sample,
                    Some((b, at)) => {
                        // integer arithmetic, floor of a non-negative quotient (docs/arm.md)
                        let risen = b + (now_ns - at).max(0) * self.cfg.drift_ppm as i128 / 1_000_000;
                        risen.min(sample)
                    }
                };
                self.baseline = Some((baseline, now_ns));
                c.deadline_ns as i128 + baseline
            }
        }
    }

    fn check(&mut self, c: &Offered, now_ns: i128) -> Result<i128, Rejection> {
        if matches!(c.mode, Mode::Other(_)) || !c.velocity.iter().all(|v| v.is_finite()) {
            return Err(Rejection::Malformed);
        }
        if c.deadline_ns == 0 || c.deadline_ns < c.stamp_ns {
            return Err(Rejection::NoDeadline);
        }
        if c.deadline_ns - c.stamp_ns > self.cfg.max_lifetime_ns {
            return Err(Rejection::LifetimeTooLong);
        }
        // arrival mode: every command that passed the checks above updates the baseline
        let local_deadline = self.local_deadline(c, now_ns);
        self.last_local_deadline_ns = Some(local_deadline);
        if self.alive == Liveliness::Lost {
            return Err(Rejection::DaemonLost);
        }
        if local_deadline <= now_ns {
            return Err(Rejection::Expired);
        }
        if self.newest_stamp_ns.is_some_and(|n| c.stamp_ns < n) {
            return Err(Rejection::Older);
        }
        Ok(local_deadline)
    }

    /// A command arrived at `now_ns` (the arm's clock): accepted (it is now what the arm does)
    /// or refused, with the reason.
    pub fn offer(&mut self, c: &Offered, now_ns: i128) -> Decision {
        self.last_local_deadline_ns = None;
        match self.check(c, now_ns) {
            Ok(local_deadline_ns) => {
                self.newest_stamp_ns = Some(c.stamp_ns);
                self.current = Some(Current { mode: c.mode, hold_reason: c.hold_reason.clone(), velocity: c.velocity, local_deadline_ns });
                self.counts.accepted += 1;
                Decision::Accepted
            }
            Err(r) => {
                *self.counts.rejected.entry(r.name()).or_default() += 1;
                Decision::Rejected(r)
            }
        }
    }

    /// What the arm does at `now_ns` (the arm's clock).
    pub fn poll(&self, now_ns: i128) -> Order {
        if self.alive == Liveliness::Lost {
            return Order::Stop(StopReason::DaemonLost);
        }
        let Some(c) = &self.current else { return Order::Stop(StopReason::NoCommand) };
        if now_ns >= c.local_deadline_ns {
            return Order::Stop(StopReason::Expired);
        }
        match c.mode {
            Mode::Track => Order::Move { velocity: c.velocity, until_ns: c.local_deadline_ns },
            _ => Order::Stop(StopReason::Hold(c.hold_reason.clone())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn track(stamp_ms: u64, lifetime_ms: u64, v: f64) -> Offered {
        Offered { stamp_ns: stamp_ms * MS, deadline_ns: (stamp_ms + lifetime_ms) * MS, mode: Mode::Track, hold_reason: String::new(), velocity: [v, 0.0] }
    }

    fn hold(stamp_ms: u64, lifetime_ms: u64) -> Offered {
        Offered { mode: Mode::Hold, hold_reason: "STALE_FEEDBACK".into(), velocity: [0.0, 0.0], ..track(stamp_ms, lifetime_ms, 0.0) }
    }

    fn ms(t: u64) -> i128 {
        (t * MS) as i128
    }

    #[test]
    fn a_stall_flush_never_moves_the_arm_on_old_commands() {
        let mut g = CommandGate::new(GateConfig::default());
        assert_eq!(g.poll(0), Order::Stop(StopReason::NoCommand));
        assert_eq!(g.offer(&track(1000, 200, 0.1), ms(1030)), Decision::Accepted);
        assert!(matches!(g.poll(ms(1100)), Order::Move { .. }));
        // Silence: stopped at the deadline.
        assert_eq!(g.poll(ms(1200)), Order::Stop(StopReason::Expired));
        // The stall ends at 4 s: HOLDs and TRACKs from 1.0-1.5 s arrive together, then a fresh TRACK.
        for k in 1..15 {
            assert_eq!(g.offer(&track(1000 + 33 * k, 200, 0.1), ms(4000)), Decision::Rejected(Rejection::Expired));
        }
        assert_eq!(g.offer(&hold(3990, 200), ms(4001)), Decision::Accepted);
        assert_eq!(g.offer(&track(3900, 200, 0.1), ms(4002)), Decision::Rejected(Rejection::Older));
        assert_eq!(g.poll(ms(4003)), Order::Stop(StopReason::Hold("STALE_FEEDBACK".into())));
        assert_eq!(g.offer(&track(3990, 200, 0.05), ms(4004)), Decision::Accepted, "an equal stamp is accepted");
        assert_eq!(g.poll(ms(4005)), Order::Move { velocity: [0.05, 0.0], until_ns: ms(4190) });
        assert_eq!(g.counts().rejected.get("expired"), Some(&14));
        assert_eq!(g.counts().rejected.get("older"), Some(&1));
    }

    #[test]
    fn a_lost_daemon_stops_and_refuses_until_it_is_back() {
        let mut g = CommandGate::new(GateConfig::default());
        g.offer(&track(0, 200, 0.1), ms(10));
        g.daemon(false, ms(20));
        assert_eq!(g.poll(ms(21)), Order::Stop(StopReason::DaemonLost));
        assert_eq!(g.offer(&track(30, 200, 0.1), ms(40)), Decision::Rejected(Rejection::DaemonLost));
        g.daemon(true, ms(50));
        assert_eq!(g.poll(ms(51)), Order::Stop(StopReason::NoCommand));
        assert_eq!(g.offer(&track(60, 200, 0.1), ms(70)), Decision::Accepted);
    }

    #[test]
    fn malformed_and_deadline_less_commands_never_act() {
        let mut g = CommandGate::new(GateConfig::default());
        let mut nan = track(0, 200, f64::NAN);
        assert_eq!(g.offer(&nan, 0), Decision::Rejected(Rejection::Malformed));
        nan.velocity = [0.0, 0.0];
        nan.mode = Mode::Other(7);
        assert_eq!(g.offer(&nan, 0), Decision::Rejected(Rejection::Malformed));
        let none = Offered { deadline_ns: 0, ..track(5, 1, 0.1) };
        assert_eq!(g.offer(&none, 0), Decision::Rejected(Rejection::NoDeadline));
        let backwards = Offered { deadline_ns: 4 * MS, ..track(5, 1, 0.1) };
        assert_eq!(g.offer(&backwards, 0), Decision::Rejected(Rejection::NoDeadline));
        assert_eq!(g.offer(&track(0, 1001, 0.1), 0), Decision::Rejected(Rejection::LifetimeTooLong));
        assert_eq!(g.poll(0), Order::Stop(StopReason::NoCommand));
    }

    /// Arrival mode: the arm's clock is 5 h behind the camera's; the fastest transit is 30 ms.
    /// A command 250 ms later than the fastest is expired (lifetime 200 ms); one 150 ms later acts.
    #[test]
    fn arrival_mode_measures_lateness_from_the_fastest_transit() {
        let offset: i128 = -5 * 3600 * 1_000_000_000;
        let mut g = CommandGate::new(GateConfig { clock: ClockMode::Arrival, ..GateConfig::default() });
        let at = |stamp_ms: u64, transit_ms: u64| ms(stamp_ms + transit_ms) + offset;
        assert_eq!(g.offer(&track(1000, 200, 0.1), at(1000, 40)), Decision::Accepted);
        assert_eq!(g.offer(&track(1033, 200, 0.1), at(1033, 30)), Decision::Accepted);
        assert_eq!(g.poll(at(1033, 30 + 199)), Order::Move { velocity: [0.1, 0.0], until_ns: at(1233, 30) });
        assert_eq!(g.offer(&track(1066, 200, 0.1), at(1066, 30 + 150)), Decision::Accepted);
        assert_eq!(g.offer(&track(1099, 200, 0.1), at(1099, 30 + 250)), Decision::Rejected(Rejection::Expired));
    }
}
