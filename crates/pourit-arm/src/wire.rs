//! The arm's view of `pourit.v1.Command` (proto/pourit/v1/pourit.proto): only the fields the
//! gate needs, decoded with prost (other fields are skipped, so a newer daemon's additions do not
//! break an older arm).

use crate::gate::{Mode, Offered};

#[derive(Clone, PartialEq, prost::Message)]
struct Vector2 {
    #[prost(double, tag = "1")]
    x: f64,
    #[prost(double, tag = "2")]
    y: f64,
}

#[derive(Clone, PartialEq, prost::Message)]
struct CommandView {
    #[prost(uint64, tag = "1")]
    stamp_ns: u64,
    #[prost(int32, tag = "4")]
    mode: i32,
    #[prost(int32, tag = "5")]
    hold_reason: i32,
    #[prost(message, optional, tag = "7")]
    velocity_base_xy: Option<Vector2>,
    #[prost(uint64, tag = "9")]
    deadline_ns: u64,
}

/// A payload that is not a `pourit.v1.Command`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("not a pourit.v1.Command: {0}")]
pub struct WireError(pub String);

/// The names of `pourit.v1.HoldReason` without their prefix.
pub fn hold_reason_name(value: i32) -> String {
    match value {
        0 => String::new(),
        1 => "NO_FEEDBACK".into(),
        2 => "STALE_FEEDBACK".into(),
        3 => "INVALID_FEEDBACK".into(),
        4 => "NON_MONOTONIC_TIME".into(),
        other => format!("UNKNOWN_{other}"),
    }
}

/// Decodes a command's protobuf bytes into what the gate needs.
pub fn decode_command(payload: &[u8]) -> Result<Offered, WireError> {
    let c = <CommandView as prost::Message>::decode(payload).map_err(|e| WireError(e.to_string()))?;
    let mode = match c.mode {
        1 => Mode::Track,
        2 => Mode::Hold,
        other => Mode::Other(other),
    };
    let v = c.velocity_base_xy.unwrap_or_default();
    Ok(Offered { stamp_ns: c.stamp_ns, deadline_ns: c.deadline_ns, mode, hold_reason: hold_reason_name(c.hold_reason), velocity: [v.x, v.y] })
}
