//! The simulated clock's input (`--clock sim`, like ROS's `use_sim_time`): a simulator publishes
//! its time on `<prefix>/<robot_id>/clock` as a `google.protobuf.Timestamp` (protobuf, encoding
//! `application/protobuf;google.protobuf.Timestamp`), before the inputs of the frame it captures
//! at that time. The daemon's loop clock (arrival times, the watchdog, staleness, the controller's
//! time) then reads it; stage timings and the status's uptime stay on the wall clock.

use pourit_runtime::clock::{ClockBackwards, SimClock};

/// The schema name the clock's samples carry.
pub const SCHEMA: &str = "google.protobuf.Timestamp";

/// `google.protobuf.Timestamp`, wire-compatible.
#[derive(Clone, PartialEq, prost::Message)]
struct Timestamp {
    #[prost(int64, tag = "1")]
    seconds: i64,
    #[prost(int32, tag = "2")]
    nanos: i32,
}

/// Why a clock sample was not taken.
#[derive(Debug, thiserror::Error)]
pub enum ClockIssue {
    #[error("clock: expected application/protobuf;{SCHEMA}, got {0:?}")]
    WrongSchema(String),
    #[error("clock: not a google.protobuf.Timestamp: {0}")]
    Decode(#[from] prost::DecodeError),
    #[error("clock: {seconds} s {nanos} ns is not a time in [0, 2^64) ns with nanos in [0, 1e9)")]
    OutOfRange { seconds: i64, nanos: i32 },
    #[error("{0}")]
    Backwards(#[from] ClockBackwards),
    #[error("clock: the daemon runs on the system clock (start it with --clock sim to follow this key)")]
    Ignored,
}

impl ClockIssue {
    /// The counter name of the daemon's status.
    pub fn kind(&self) -> &'static str {
        match self {
            ClockIssue::WrongSchema(_) | ClockIssue::Decode(_) | ClockIssue::OutOfRange { .. } => "bad_clock",
            ClockIssue::Backwards(_) => "clock_backwards",
            ClockIssue::Ignored => "clock_ignored",
        }
    }
}

/// Nanoseconds of a clock sample's bytes.
pub fn decode(encoding: &str, schema: &str, payload: &[u8]) -> Result<u64, ClockIssue> {
    if encoding != "application/protobuf" || schema != SCHEMA {
        return Err(ClockIssue::WrongSchema(format!("{encoding};{schema}")));
    }
    let t = <Timestamp as prost::Message>::decode(payload)?;
    let out = || ClockIssue::OutOfRange { seconds: t.seconds, nanos: t.nanos };
    if !(0..1_000_000_000).contains(&t.nanos) {
        return Err(out());
    }
    let s = u64::try_from(t.seconds).map_err(|_| out())?;
    s.checked_mul(1_000_000_000).and_then(|ns| ns.checked_add(t.nanos as u64)).ok_or_else(out)
}

/// Takes one clock sample into `clock` (`None`: the daemon runs on the system clock).
pub fn take(clock: Option<&SimClock>, encoding: &str, schema: &str, payload: &[u8]) -> Result<u64, ClockIssue> {
    let Some(clock) = clock else { return Err(ClockIssue::Ignored) };
    let ns = decode(encoding, schema, payload)?;
    clock.advance(ns)?;
    Ok(ns)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pourit_core::pipeline::Stopwatch;

    /// Hand-made protobuf bytes: field 1 varint, field 2 varint.
    fn ts_bytes(seconds: u64, nanos: u64) -> Vec<u8> {
        fn varint(mut v: u64, out: &mut Vec<u8>) {
            while v >= 0x80 {
                out.push((v as u8) | 0x80);
                v >>= 7;
            }
            out.push(v as u8);
        }
        let mut b = vec![0x08];
        varint(seconds, &mut b);
        b.push(0x10);
        varint(nanos, &mut b);
        b
    }

    #[test]
    fn decodes_a_timestamp_and_refuses_bad_ones() {
        let pb = "application/protobuf";
        assert_eq!(decode(pb, SCHEMA, &ts_bytes(1, 33_333_333)).unwrap(), 1_033_333_333);
        assert_eq!(decode(pb, SCHEMA, &[]).unwrap(), 0);
        assert!(matches!(decode(pb, "foxglove.Time", &ts_bytes(1, 0)), Err(ClockIssue::WrongSchema(_))));
        assert!(matches!(decode("application/json", SCHEMA, b"1"), Err(ClockIssue::WrongSchema(_))));
        assert!(matches!(decode(pb, SCHEMA, &[0x08, 0xff]), Err(ClockIssue::Decode(_))));
        assert!(matches!(decode(pb, SCHEMA, &ts_bytes(1, 1_000_000_000)), Err(ClockIssue::OutOfRange { .. })));
        // -1 s as a varint (ten bytes).
        assert!(matches!(decode(pb, SCHEMA, &ts_bytes(u64::MAX, 0)), Err(ClockIssue::OutOfRange { .. })));
        assert!(matches!(decode(pb, SCHEMA, &ts_bytes(20_000_000_000, 0)), Err(ClockIssue::OutOfRange { .. })));
    }

    #[test]
    fn takes_samples_into_the_clock_and_names_what_it_refuses() {
        let c = SimClock::new();
        let pb = "application/protobuf";
        assert_eq!(take(None, pb, SCHEMA, &ts_bytes(2, 0)).unwrap_err().kind(), "clock_ignored");
        take(Some(&c), pb, SCHEMA, &ts_bytes(2, 0)).unwrap();
        assert_eq!(c.now_ns(), 2_000_000_000);
        assert_eq!(take(Some(&c), pb, SCHEMA, &ts_bytes(1, 0)).unwrap_err().kind(), "clock_backwards");
        assert_eq!(take(Some(&c), pb, SCHEMA, &[0xff]).unwrap_err().kind(), "bad_clock");
        assert_eq!(c.now_ns(), 2_000_000_000);
    }
}
