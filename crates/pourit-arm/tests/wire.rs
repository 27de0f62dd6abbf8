//! The arm's wire view against the daemon's own encoder (pourit-session's `pourit.v1.Command`).

use pourit_arm::gate::Mode;
use pourit_arm::wire::decode_command;
use pourit_core::control::{Command, CommandMode, HoldReason};
use pourit_core::feedback::InvalidReason;
use pourit_session::proto;

fn encode(c: &Command) -> Vec<u8> {
    prost::Message::encode_to_vec(&proto::Command::from_core(c))
}

#[test]
fn every_field_the_gate_reads_comes_through() {
    let track = Command { stamp_ns: 1_700_000_000_123_456_789, deadline_ns: 1_700_000_000_323_456_789, feedback_stamp_ns: Some(1), mode: CommandMode::Track, hold_reason: None, velocity_base_xy: [0.0123, -0.0456], error_base_xy: Some([0.1, 0.2]) };
    let o = decode_command(&encode(&track)).unwrap();
    assert_eq!((o.stamp_ns, o.deadline_ns, o.mode, o.hold_reason.as_str(), o.velocity), (track.stamp_ns, track.deadline_ns, Mode::Track, "", track.velocity_base_xy));
    for (reason, name) in [
        (HoldReason::NoFeedback, "NO_FEEDBACK"),
        (HoldReason::StaleFeedback, "STALE_FEEDBACK"),
        (HoldReason::InvalidFeedback(InvalidReason::NoLiquid), "INVALID_FEEDBACK"),
        (HoldReason::NonMonotonicTime, "NON_MONOTONIC_TIME"),
    ] {
        let h = Command::hold(5_000, 200_000_000, reason, None);
        let o = decode_command(&encode(&h)).unwrap();
        assert_eq!((o.stamp_ns, o.deadline_ns, o.mode, o.hold_reason.as_str(), o.velocity), (5_000, 200_005_000, Mode::Hold, name, [0.0, 0.0]));
    }
}

#[test]
fn truncated_payloads_are_errors_not_panics() {
    let c = Command { stamp_ns: 42, deadline_ns: 242, feedback_stamp_ns: Some(40), mode: CommandMode::Track, hold_reason: None, velocity_base_xy: [0.5, 0.25], error_base_xy: Some([0.0, 1.0]) };
    let bytes = encode(&c);
    let mut errors = 0;
    for n in 0..bytes.len() {
        if decode_command(&bytes[..n]).is_err() {
            errors += 1;
        }
    }
    // A cut inside a field is an error; a cut between fields is a shorter valid message.
    assert!(errors > 0);
    assert!(decode_command(&[0xff, 0xff, 0xff]).is_err());
}
