//! What ROS 2 inputs cost against the own format, per message of a 480x480 frame: decoding a
//! raw rgb8 image (sensor_msgs/Image CDR vs foxglove.RawImage protobuf), a JPEG
//! (sensor_msgs/CompressedImage vs foxglove.CompressedImage) and a pose (PoseStamped vs
//! foxglove.FrameTransform), and translating one frame's outputs to ROS 2 (TwistStamped,
//! PointStamped x2, pourit_msgs/Feedback; the MarkerArray separately). Run:
//! `cargo bench -p pourit-ros2 --bench ros2_inputs`.

use criterion::{criterion_group, criterion_main, Criterion};
use pourit_core::nalgebra::Isometry3;
use pourit_session::inputs::{self, ImageMsg, Input, RawLayout};
use pourit_session::outputs;
use pourit_ros2::inputs::{Ros2Inputs, RosInput};
use pourit_ros2::outputs::Ros2Outputs;
use pourit_session::topics::{self, Topic};
use pourit_session::writer::{encode, OutMessage};

fn bench(c: &mut Criterion) {
    let (w, h) = (480u32, 480u32);
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
    let jpeg = outputs::jpeg(w, h, &rgb, 90).unwrap();
    let pose = Isometry3::translation(0.05, -0.02, 0.6);
    let ros = Ros2Inputs::default();
    let mut g = c.benchmark_group("decode");

    let raw_own = encode(&outputs::raw_image(1, w, h, rgb.clone())).unwrap();
    let raw_input = Input::Image(ImageMsg { stamp_ns: 1, format: "rgb8".into(), data: rgb.clone(), raw: Some(RawLayout { width: w, height: h, step: w * 3 }) });
    let (_, raw_cdr) = ros.message_from_input(&raw_input).unwrap();
    g.bench_function("raw rgb8 own (foxglove.RawImage)", |b| b.iter(|| inputs::decode(Topic::Image, topics::RAW_IMAGE_SCHEMA, &raw_own, 0).unwrap()));
    g.bench_function("raw rgb8 ros2 (sensor_msgs/Image)", |b| b.iter(|| ros.decode(RosInput::Image, RosInput::Image.type_name(), &raw_cdr, 0).unwrap()));

    let jpeg_own = encode(&outputs::compressed_image(1, "jpeg", jpeg.clone())).unwrap();
    let (_, jpeg_cdr) = ros.message_from_input(&Input::Image(ImageMsg { stamp_ns: 1, format: "jpeg".into(), data: jpeg, raw: None })).unwrap();
    g.bench_function("jpeg own (foxglove.CompressedImage)", |b| b.iter(|| inputs::decode(Topic::Image, "foxglove.CompressedImage", &jpeg_own, 0).unwrap()));
    g.bench_function("jpeg ros2 (sensor_msgs/CompressedImage)", |b| b.iter(|| ros.decode(RosInput::CompressedImage, RosInput::CompressedImage.type_name(), &jpeg_cdr, 0).unwrap()));

    let pose_own = encode(&outputs::frame_transform(1, "camera", "source", &pose)).unwrap();
    let (_, pose_cdr) = ros.message_from_input(&Input::SourcePose { stamp_ns: 1, camera_from_source: pose }).unwrap();
    g.bench_function("pose own (foxglove.FrameTransform)", |b| b.iter(|| inputs::decode(Topic::SourcePose, "foxglove.FrameTransform", &pose_own, 0).unwrap()));
    g.bench_function("pose ros2 (geometry_msgs/PoseStamped)", |b| b.iter(|| ros.decode(RosInput::SourcePose, RosInput::SourcePose.type_name(), &pose_cdr, 0).unwrap()));
    g.finish();

    let out = Ros2Outputs::default_section();
    let fb = pourit_session::proto::Feedback {
        stamp_ns: 1,
        valid: true,
        landing_point_base: Some(pourit_session::proto::Vector3 { x: 0.3, y: 0.1, z: 0.8 }),
        lowest_point_base: Some(pourit_session::proto::Vector3 { x: 0.3, y: 0.1, z: 0.85 }),
        ..Default::default()
    };
    let cmd = pourit_session::proto::Command { stamp_ns: 1, mode: 1, velocity_base_xy: Some(pourit_session::proto::Vector2 { x: 0.01, y: 0.02 }), ..Default::default() };
    let msgs = [
        OutMessage { topic: Topic::Feedback, log_time: 1, data: prost::Message::encode_to_vec(&fb) },
        OutMessage { topic: Topic::Command, log_time: 1, data: prost::Message::encode_to_vec(&cmd) },
    ];
    c.bench_function("outputs to ros2 (feedback, points, twist)", |b| b.iter(|| msgs.iter().map(|m| out.translate(m).unwrap().len()).sum::<usize>()));
}

criterion_group!(benches, bench);
criterion_main!(benches);
