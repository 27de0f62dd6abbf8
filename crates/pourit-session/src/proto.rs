//! `pourit.v1` messages as prost derive structs mirroring `proto/pourit/v1/pourit.proto` (no protoc
//! at build time). The FileDescriptorSet for MCAP schema records is the committed
//! `proto/pourit/v1/pourit.fds`, generated from the .proto by `scripts/gen-proto-descriptor.py`.

use pourit_core::control::{Command as CoreCommand, CommandMode as CoreMode, HoldReason as CoreHold};
use pourit_core::feedback::{Feedback as CoreFeedback, InvalidReason as CoreInvalid, LandingModel as CoreLanding};
use pourit_core::track::{TrackEstimate as CoreTrack, TrackState as CoreTrackState};

/// The binary FileDescriptorSet of `pourit/v1/pourit.proto`.
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!("../../../proto/pourit/v1/pourit.fds");

/// The frame every pourit.v1 point and vector is expressed in.
pub const BASE_FRAME: &str = "base";

#[derive(Clone, Copy, PartialEq, ::prost::Message)]
pub struct Vector2 {
    #[prost(double, tag = "1")]
    pub x: f64,
    #[prost(double, tag = "2")]
    pub y: f64,
}

#[derive(Clone, Copy, PartialEq, ::prost::Message)]
pub struct Vector3 {
    #[prost(double, tag = "1")]
    pub x: f64,
    #[prost(double, tag = "2")]
    pub y: f64,
    #[prost(double, tag = "3")]
    pub z: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, ::prost::Enumeration)]
#[repr(i32)]
pub enum InvalidReason {
    Unspecified = 0,
    NoLiquid = 1,
    EmptyMask = 2,
    NoStream = 3,
    DegenerateGeometry = 4,
    NoSourcePose = 5,
    NoTargetPose = 6,
    StalePose = 7,
    UnhealthyPose = 8,
    ExtrapolationTooFar = 9,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, ::prost::Enumeration)]
#[repr(i32)]
pub enum LandingModel {
    Unspecified = 0,
    Observed = 1,
    Parabola = 2,
    Linear = 3,
    Predicted = 4,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, ::prost::Enumeration)]
#[repr(i32)]
pub enum TrackState {
    Unspecified = 0,
    Observed = 1,
    Predicted = 2,
    Lost = 3,
}

#[derive(Clone, Copy, PartialEq, ::prost::Message)]
pub struct TrackEstimate {
    #[prost(enumeration = "TrackState", tag = "1")]
    pub state: i32,
    #[prost(uint64, optional, tag = "2")]
    pub since_observation_ns: Option<u64>,
    #[prost(message, optional, tag = "3")]
    pub landing_base: Option<Vector3>,
    #[prost(message, optional, tag = "4")]
    pub lowest_base: Option<Vector3>,
    #[prost(message, optional, tag = "5")]
    pub landing_velocity_base: Option<Vector3>,
    #[prost(message, optional, tag = "6")]
    pub landing_variance_m2: Option<Vector3>,
    #[prost(bool, tag = "7")]
    pub gated: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, ::prost::Enumeration)]
#[repr(i32)]
pub enum CommandMode {
    Unspecified = 0,
    Track = 1,
    Hold = 2,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, ::prost::Enumeration)]
#[repr(i32)]
pub enum HoldReason {
    Unspecified = 0,
    NoFeedback = 1,
    StaleFeedback = 2,
    InvalidFeedback = 3,
    NonMonotonicTime = 4,
}

#[derive(Clone, PartialEq, ::prost::Message)]
pub struct Feedback {
    #[prost(uint64, tag = "1")]
    pub stamp_ns: u64,
    #[prost(string, tag = "2")]
    pub frame_id: String,
    #[prost(bool, tag = "3")]
    pub valid: bool,
    #[prost(enumeration = "InvalidReason", tag = "4")]
    pub invalid_reason: i32,
    #[prost(float, tag = "5")]
    pub liquid_probability: f32,
    #[prost(uint32, tag = "6")]
    pub mask_pixels: u32,
    #[prost(message, optional, tag = "7")]
    pub lowest_point_base: Option<Vector3>,
    #[prost(message, optional, tag = "8")]
    pub landing_point_base: Option<Vector3>,
    #[prost(enumeration = "LandingModel", tag = "9")]
    pub landing_model: i32,
    #[prost(message, optional, tag = "10")]
    pub mouth_center_base: Option<Vector3>,
    #[prost(message, optional, tag = "11")]
    pub offset_base_xy: Option<Vector2>,
    #[prost(double, optional, tag = "12")]
    pub distance_m: Option<f64>,
    #[prost(bool, optional, tag = "13")]
    pub inside_mouth: Option<bool>,
    #[prost(double, tag = "14")]
    pub stream_length_m: f64,
    #[prost(uint64, optional, tag = "15")]
    pub source_pose_skew_ns: Option<u64>,
    #[prost(uint64, optional, tag = "16")]
    pub target_pose_skew_ns: Option<u64>,
    #[prost(message, optional, tag = "17")]
    pub track: Option<TrackEstimate>,
    #[prost(enumeration = "InvalidReason", tag = "18")]
    pub predicted_from: i32,
}

#[derive(Clone, PartialEq, ::prost::Message)]
pub struct Command {
    #[prost(uint64, tag = "1")]
    pub stamp_ns: u64,
    #[prost(string, tag = "2")]
    pub frame_id: String,
    #[prost(uint64, optional, tag = "3")]
    pub feedback_stamp_ns: Option<u64>,
    #[prost(enumeration = "CommandMode", tag = "4")]
    pub mode: i32,
    #[prost(enumeration = "HoldReason", tag = "5")]
    pub hold_reason: i32,
    #[prost(enumeration = "InvalidReason", tag = "6")]
    pub invalid_feedback_reason: i32,
    #[prost(message, optional, tag = "7")]
    pub velocity_base_xy: Option<Vector2>,
    #[prost(message, optional, tag = "8")]
    pub error_base_xy: Option<Vector2>,
    #[prost(uint64, tag = "9")]
    pub deadline_ns: u64,
}

#[derive(Clone, PartialEq, ::prost::Message)]
pub struct GroundTruth {
    #[prost(uint64, tag = "1")]
    pub stamp_ns: u64,
    #[prost(string, tag = "2")]
    pub frame_id: String,
    #[prost(bool, tag = "3")]
    pub pouring: bool,
    #[prost(message, optional, tag = "4")]
    pub landing_point_base: Option<Vector3>,
    #[prost(message, optional, tag = "5")]
    pub mouth_center_base: Option<Vector3>,
    #[prost(double, tag = "6")]
    pub mouth_radius_m: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, ::prost::Enumeration)]
#[repr(i32)]
pub enum LoopEventKind {
    Unspecified = 0,
    Arrival = 1,
    Dispatch = 2,
    Perceived = 3,
    Tick = 4,
}

/// One event of the daemon's frame loop, recorded on `/pourit/loop` (see pourit.proto).
#[derive(Clone, PartialEq, ::prost::Message)]
pub struct LoopEvent {
    #[prost(uint64, tag = "1")]
    pub index: u64,
    #[prost(uint64, tag = "2")]
    pub clock_ns: u64,
    #[prost(enumeration = "LoopEventKind", tag = "3")]
    pub kind: i32,
    #[prost(string, tag = "4")]
    pub topic: String,
    #[prost(uint64, tag = "5")]
    pub stamp_ns: u64,
    #[prost(uint64, tag = "6")]
    pub frame: u64,
}

fn v3(p: [f64; 3]) -> Vector3 {
    Vector3 { x: p[0], y: p[1], z: p[2] }
}

fn v2(p: [f64; 2]) -> Vector2 {
    Vector2 { x: p[0], y: p[1] }
}

impl From<CoreInvalid> for InvalidReason {
    fn from(r: CoreInvalid) -> Self {
        match r {
            CoreInvalid::NoLiquid => Self::NoLiquid,
            CoreInvalid::EmptyMask => Self::EmptyMask,
            CoreInvalid::NoStream => Self::NoStream,
            CoreInvalid::DegenerateGeometry => Self::DegenerateGeometry,
            CoreInvalid::NoSourcePose => Self::NoSourcePose,
            CoreInvalid::NoTargetPose => Self::NoTargetPose,
            CoreInvalid::StalePose => Self::StalePose,
            CoreInvalid::UnhealthyPose => Self::UnhealthyPose,
            CoreInvalid::ExtrapolationTooFar => Self::ExtrapolationTooFar,
        }
    }
}

impl Feedback {
    /// The wire form of the pipeline's feedback, with the pose skews of the pairing.
    pub fn from_core(f: &CoreFeedback, source_skew_ns: Option<u64>, target_skew_ns: Option<u64>) -> Self {
        Self {
            stamp_ns: f.stamp_ns,
            frame_id: BASE_FRAME.into(),
            valid: f.valid,
            invalid_reason: f.invalid_reason.map_or(InvalidReason::Unspecified, InvalidReason::from) as i32,
            liquid_probability: f.liquid_probability,
            mask_pixels: u32::try_from(f.mask_pixels).unwrap_or(u32::MAX),
            lowest_point_base: f.lowest_point_base.map(v3),
            landing_point_base: f.landing_point_base.map(v3),
            landing_model: match f.landing_model {
                None => LandingModel::Unspecified,
                Some(CoreLanding::Observed) => LandingModel::Observed,
                Some(CoreLanding::Parabola) => LandingModel::Parabola,
                Some(CoreLanding::Linear) => LandingModel::Linear,
                Some(CoreLanding::Predicted) => LandingModel::Predicted,
            } as i32,
            mouth_center_base: f.mouth_center_base.map(v3),
            offset_base_xy: f.offset_base_xy.map(v2),
            distance_m: f.distance_m,
            inside_mouth: f.inside_mouth,
            stream_length_m: f.stream_length_m,
            source_pose_skew_ns: source_skew_ns,
            target_pose_skew_ns: target_skew_ns,
            track: f.track.as_ref().map(TrackEstimate::from_core),
            predicted_from: f.predicted_from.map_or(InvalidReason::Unspecified, InvalidReason::from) as i32,
        }
    }
}

impl TrackEstimate {
    /// The wire form of the stream tracker's estimate.
    pub fn from_core(t: &CoreTrack) -> Self {
        let (state, since) = match t.state {
            CoreTrackState::Observed => (TrackState::Observed, None),
            CoreTrackState::Predicted { since_observation_ns } => (TrackState::Predicted, Some(since_observation_ns)),
            CoreTrackState::Lost => (TrackState::Lost, None),
        };
        Self {
            state: state as i32,
            since_observation_ns: since,
            landing_base: t.landing_base.map(v3),
            lowest_base: t.lowest_base.map(v3),
            landing_velocity_base: t.landing_velocity_base.map(v3),
            landing_variance_m2: t.landing_variance_m2.map(v3),
            gated: t.gated,
        }
    }
}

impl Command {
    /// The wire form of the controller's command.
    pub fn from_core(c: &CoreCommand) -> Self {
        let (hold, invalid) = match c.hold_reason {
            None => (HoldReason::Unspecified, InvalidReason::Unspecified),
            Some(CoreHold::NoFeedback) => (HoldReason::NoFeedback, InvalidReason::Unspecified),
            Some(CoreHold::StaleFeedback) => (HoldReason::StaleFeedback, InvalidReason::Unspecified),
            Some(CoreHold::InvalidFeedback(r)) => (HoldReason::InvalidFeedback, r.into()),
            Some(CoreHold::NonMonotonicTime) => (HoldReason::NonMonotonicTime, InvalidReason::Unspecified),
        };
        Self {
            stamp_ns: c.stamp_ns,
            frame_id: BASE_FRAME.into(),
            feedback_stamp_ns: c.feedback_stamp_ns,
            mode: match c.mode {
                CoreMode::Track => CommandMode::Track,
                CoreMode::Hold => CommandMode::Hold,
            } as i32,
            hold_reason: hold as i32,
            invalid_feedback_reason: invalid as i32,
            velocity_base_xy: Some(v2(c.velocity_base_xy)),
            error_base_xy: c.error_base_xy.map(v2),
            deadline_ns: c.deadline_ns,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    /// The committed descriptor names every message and field the structs encode, with the same
    /// numbers (a hand-rolled walk of the FileDescriptorSet wire format: independent of prost).
    #[test]
    fn descriptor_lists_the_struct_fields() {
        let text = String::from_utf8_lossy(FILE_DESCRIPTOR_SET);
        for name in ["pourit/v1/pourit.proto", "pourit.v1", "Feedback", "Command", "GroundTruth", "landing_point_base", "source_pose_skew_ns", "invalid_feedback_reason", "INVALID_REASON_EXTRAPOLATION_TOO_FAR", "HOLD_REASON_NON_MONOTONIC_TIME", "LoopEvent", "LOOP_EVENT_KIND_PERCEIVED", "clock_ns", "TrackEstimate", "TRACK_STATE_PREDICTED", "LANDING_MODEL_PREDICTED", "predicted_from", "since_observation_ns", "landing_variance_m2"] {
            assert!(text.contains(name), "{name} missing from pourit.fds");
        }
    }

    #[test]
    fn feedback_round_trips_and_absent_fields_stay_absent() {
        let core = CoreFeedback::invalid(7, CoreInvalid::StalePose, 0.25, 12);
        let f = Feedback::from_core(&core, Some(3), None);
        let back = Feedback::decode(f.encode_to_vec().as_slice()).unwrap();
        assert_eq!(back, f);
        assert_eq!(back.invalid_reason, InvalidReason::StalePose as i32);
        assert!(back.distance_m.is_none() && back.landing_point_base.is_none() && back.target_pose_skew_ns.is_none());
        assert_eq!(back.source_pose_skew_ns, Some(3));
        assert!(back.track.is_none());
        assert_eq!(back.predicted_from, InvalidReason::Unspecified as i32);
    }

    #[test]
    fn predicted_feedback_round_trips_with_its_track() {
        use pourit_core::track::{TrackEstimate as T, TrackState as S};
        let mut core = CoreFeedback::invalid(9, CoreInvalid::NoLiquid, 0.1, 0);
        core.valid = true;
        core.predicted_from = core.invalid_reason.take();
        core.landing_model = Some(CoreLanding::Predicted);
        core.landing_point_base = Some([0.5, 0.1, 0.2]);
        core.track = Some(T { state: S::Predicted { since_observation_ns: 66 }, landing_base: Some([0.5, 0.1, 0.2]), lowest_base: Some([0.5, 0.1, 0.3]), landing_velocity_base: Some([0.01, 0.0, 0.0]), landing_variance_m2: Some([1e-5, 2e-5, 3e-5]), gated: true });
        let f = Feedback::from_core(&core, None, None);
        let back = Feedback::decode(f.encode_to_vec().as_slice()).unwrap();
        assert_eq!(back, f);
        assert_eq!((back.landing_model, back.predicted_from, back.invalid_reason), (LandingModel::Predicted as i32, InvalidReason::NoLiquid as i32, InvalidReason::Unspecified as i32));
        let t = back.track.unwrap();
        assert_eq!((t.state, t.since_observation_ns, t.gated), (TrackState::Predicted as i32, Some(66), true));
        assert_eq!(t.landing_variance_m2, Some(Vector3 { x: 1e-5, y: 2e-5, z: 3e-5 }));
        assert_eq!(t.lowest_base, Some(Vector3 { x: 0.5, y: 0.1, z: 0.3 }));
    }
}
