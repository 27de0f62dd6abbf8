//! The session fuzzer (pourit-session's driver) over a rosbag2 recording: a small bag written by
//! pourit's rosbag2 writer with every ROS 2 input, mutated, read, and decoded through `[ros2]`
//! and the tf cell. Never a panic, every CRC failure reported.
//!
//! CI runs `POURIT_FUZZ_CASES` (default 3000) cases; the long run is `bash scripts/fuzz.sh`.

use pourit_ros2::cell::{decode_record, Ros2Cell};
use pourit_ros2::inputs::Ros2Inputs;

#[path = "../../pourit-session/tests/support/rng.rs"]
mod rng;
#[path = "../../pourit-session/tests/support/session_fuzz.rs"]
mod session_fuzz;

/// A small rosbag2 (pourit's bag writer) with every ROS 2 input of the same frames as [`session`],
/// as CDR on `[ros2]`'s default topics.
fn ros_bag() -> Vec<u8> {
    use pourit_session::inputs::{ImageMsg, Input};
    let dir = std::env::temp_dir().join(format!("pourit-mutation-bag-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut w = pourit_session::rosbag2::Rosbag2Writer::create(&dir).unwrap();
    let r = Ros2Inputs::default();
    let k = pourit_core::camera::Intrinsics::new(100.0, 100.0, 15.5, 11.5, 32, 24).unwrap();
    let pose = pourit_core::nalgebra::Isometry3::translation(0.0, 0.0, 0.5);
    for i in 0..20u64 {
        let t = i * 33_333_333;
        let mut inputs = vec![
            Input::SourcePose { stamp_ns: t, camera_from_source: pose },
            Input::TargetPose { stamp_ns: t, camera_from_target: pose },
            Input::Image(ImageMsg { stamp_ns: t, format: "rgb8".into(), data: vec![90; 32 * 24 * 3], raw: Some(pourit_session::inputs::RawLayout { width: 32, height: 24, step: 96 }) }),
        ];
        if i == 0 {
            inputs.push(Input::Calibration(k));
            inputs.push(Input::HandEye { stamp_ns: t, base_from_camera: pose });
        }
        for input in inputs {
            let (role, cdr) = r.message_from_input(&input).unwrap();
            w.write(r.topic(role), role.type_name(), role.type_hash(), &role.definition(), role.transient_local(), t, &cdr).unwrap();
        }
    }
    let path = w.finish().unwrap();
    let bytes = std::fs::read(path).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    bytes
}

#[test]
fn mutated_bags_never_panic() {
    let original = ros_bag();
    // 62 messages (no oracle masks); every one decodes, and the bag's hand-eye (/tf_static) comes
    // out with the first image after it, so inputs and messages are as many
    let s = session_fuzz::check_original("bag", &original, 62);
    let mut cell = Ros2Cell::default();
    let mut inputs = 0;
    for m in &s.messages {
        let r = decode_record(m, &mut cell);
        assert!(r.issues.is_empty(), "{:?}", r.issues);
        inputs += r.inputs.len();
    }
    inputs += cell.finish().inputs.len();
    assert_eq!(inputs, s.messages.len());
    session_fuzz::fuzz(&[original], session_fuzz::cases(), |s| {
        let mut cell = Ros2Cell::default();
        s.messages.iter().filter(|m| decode_record(m, &mut cell).issues.is_empty()).count()
    });
}
