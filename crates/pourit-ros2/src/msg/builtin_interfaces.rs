//! `builtin_interfaces`: time stamps and durations.

use serde::{Deserialize, Serialize};

use crate::description::{BaseType as B, Field};

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds since the epoch (of the clock).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Duration {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// The stamp of `ns` nanoseconds since the epoch (seconds saturate at the `i32` range).
    pub fn from_nanos(ns: i64) -> Time {
        let sec = ns.div_euclid(1_000_000_000);
        let nanosec = ns.rem_euclid(1_000_000_000) as u32;
        Time { sec: sec.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32, nanosec }
    }

    /// Nanoseconds since the epoch.
    pub fn as_nanos(&self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

ros_message!(Time, TIME, "builtin_interfaces/msg/Time", include_str!("../../msg/builtin_interfaces/Time.msg"), [
    Field::one("sec", B::Int32),
    Field::one("nanosec", B::Uint32),
]);
ros_message!(Duration, DURATION, "builtin_interfaces/msg/Duration", include_str!("../../msg/builtin_interfaces/Duration.msg"), [
    Field::one("sec", B::Int32),
    Field::one("nanosec", B::Uint32),
]);
