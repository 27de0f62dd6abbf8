//! pourit-arm: the robot arm's side of pourit.
//!
//! * [`gate`]: the pure command gate: which commands may act (before their deadline, not older
//!   than the newest acted on, never while the daemon is lost) and what the arm does now.
//! * [`wire`]: the arm's view of `pourit.v1.Command`.
//! * [`client`]: a Zenoh client that subscribes to one robot's commands and its daemon's
//!   liveliness and feeds them to a gate, with the arm's clock.
//!
//! The same rules are implemented in Python (`python/arm`, package `pourit_arm`); both are
//! tested on the shared vectors in `tests/fixtures/arm_gate_vectors.json` (docs/arm.md).

pub mod client;
pub mod gate;
pub mod wire;

pub use client::{ArmClient, ArmError};
pub use gate::{ClockMode, CommandGate, Decision, GateConfig, Order, Rejection, StopReason};
