//! pourit-ros2 against rosbags (ROS 2 Jazzy type store), from the fixtures of
//! `scripts/gen-ros2-fixtures.py`: for every type the RIHS01 hash equals rosbags'
//! `hash_rihs01`, the ros2msg schema equals rosbags' `generate_msgdef`, encoding the fixture
//! values gives rosbags' `serialize_cdr` bytes exactly, and decoding rosbags' little- and
//! big-endian bytes gives the values back.

use std::collections::BTreeMap;
use std::path::PathBuf;

use pourit_ros2::msg::{builtin_interfaces as bi, geometry_msgs as gm, pourit_msgs, sensor_msgs as sm, std_msgs as st, tf2_msgs, visualization_msgs as vm};
use pourit_ros2::{decode, encode, RosMessage};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn json(name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixtures().join(name)).unwrap()).unwrap()
}

fn stem(type_name: &str) -> String {
    type_name.replace('/', "__")
}

/// Runs `$f::<T>()` for every message type.
macro_rules! for_all_types {
    ($f:ident) => {{
        $f::<bi::Time>();
        $f::<bi::Duration>();
        $f::<st::Header>();
        $f::<st::ColorRGBA>();
        $f::<sm::Image>();
        $f::<sm::CompressedImage>();
        $f::<sm::RegionOfInterest>();
        $f::<sm::CameraInfo>();
        $f::<gm::Vector3>();
        $f::<gm::Point>();
        $f::<gm::Quaternion>();
        $f::<gm::Pose>();
        $f::<gm::PoseStamped>();
        $f::<gm::Transform>();
        $f::<gm::TransformStamped>();
        $f::<gm::Twist>();
        $f::<gm::TwistStamped>();
        $f::<gm::PointStamped>();
        $f::<tf2_msgs::TFMessage>();
        $f::<vm::UVCoordinate>();
        $f::<vm::MeshFile>();
        $f::<vm::Marker>();
        $f::<vm::MarkerArray>();
        $f::<pourit_msgs::Feedback>();
        24
    }};
}

fn check_type<T: RosMessage + PartialEq + std::fmt::Debug>() {
    let name = T::TYPE_NAME;
    assert_eq!(T::description().type_name, name);
    assert_eq!(T::type_hash(), json("hashes.json")[name].as_str().unwrap(), "RIHS01 of {name}");
    let value: T = serde_json::from_value(json("values.json")[name].clone()).unwrap();
    let rosbags = std::fs::read(fixtures().join(format!("{}.cdr", stem(name)))).unwrap();
    assert_eq!(encode(&value).unwrap(), rosbags, "CDR bytes of {name}");
    assert_eq!(decode::<T>(&rosbags).unwrap(), value, "decoding rosbags' {name}");
    let be = std::fs::read(fixtures().join(format!("{}.be.cdr", stem(name)))).unwrap();
    assert_eq!(&be[..4], &[0, 0, 0, 0]);
    assert_eq!(decode::<T>(&be).unwrap(), value, "decoding rosbags' big-endian {name}");
}

#[test]
fn every_type_matches_rosbags() {
    let n = for_all_types!(check_type);
    assert_eq!(n, json("values.json").as_object().unwrap().len());
    assert_eq!(n, pourit_ros2::msg::all_descriptions().len());
}

#[test]
fn published_hashes() {
    assert_eq!(sm::Image::type_hash(), "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47");
    assert_eq!(gm::TwistStamped::type_hash(), "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64");
}

#[test]
fn every_description_hash_matches_rosbags() {
    let hashes = json("hashes.json");
    for d in pourit_ros2::msg::all_descriptions() {
        assert_eq!(d.type_hash(), hashes[d.type_name].as_str().unwrap(), "{}", d.type_name);
    }
}

/// rosbags writes every definition without comments, so its schema equals ours for the types
/// whose `.msg` files were taken from its store; Feedback's `.msg` keeps its comments, so its
/// schema is compared after dropping them.
#[test]
fn ros2msg_schemas_match_rosbags() {
    let msgdefs = json("msgdefs.json");
    for d in pourit_ros2::msg::all_descriptions() {
        let ours = d.ros2msg_schema();
        let theirs = msgdefs[d.type_name].as_str().unwrap();
        if d.type_name == "pourit_msgs/msg/Feedback" {
            assert_eq!(without_comments(&ours), without_comments(theirs));
            assert!(ours.starts_with(pourit_msgs::FEEDBACK_MSG));
        } else {
            assert_eq!(ours, theirs, "schema of {}", d.type_name);
        }
    }
}

fn without_comments(text: &str) -> String {
    text.lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty())
        .map(|l| l.split_whitespace().collect::<Vec<_>>().join(" ").replace(" = ", "=").replace("= ", "=").replace(" =", "="))
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn schema_format() {
    let s = gm::PoseStamped::ros2msg_schema();
    let sections: Vec<&str> = s.split(&format!("\n{}\n", "=".repeat(80))).collect();
    let names: Vec<&str> = sections[1..].iter().map(|s| s.lines().next().unwrap()).collect();
    assert_eq!(names, ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time", "MSG: geometry_msgs/Pose", "MSG: geometry_msgs/Point", "MSG: geometry_msgs/Quaternion"]);
    assert_eq!(sections[0], "std_msgs/Header header\ngeometry_msgs/Pose pose");
}

#[test]
fn dds_names_and_constants() {
    assert_eq!(sm::Image::dds_type_name(), "sensor_msgs::msg::dds_::Image_");
    assert_eq!(pourit_msgs::Feedback::dds_type_name(), "pourit_msgs::msg::dds_::Feedback_");
    assert_eq!(vm::Marker::DELETEALL, 3);
    assert_eq!(pourit_msgs::Feedback::REASON_EXTRAPOLATION_TOO_FAR, 9);
    // Every constant of Feedback.msg is a Rust const with the same value.
    let consts: BTreeMap<&str, u8> = pourit_msgs::FEEDBACK_MSG
        .lines()
        .filter_map(|l| l.strip_prefix("uint8 "))
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.trim(), v.trim().parse().unwrap()))
        .collect();
    let ours: BTreeMap<&str, u8> = BTreeMap::from([
        ("REASON_NONE", pourit_msgs::Feedback::REASON_NONE),
        ("REASON_NO_LIQUID", pourit_msgs::Feedback::REASON_NO_LIQUID),
        ("REASON_EMPTY_MASK", pourit_msgs::Feedback::REASON_EMPTY_MASK),
        ("REASON_NO_STREAM", pourit_msgs::Feedback::REASON_NO_STREAM),
        ("REASON_DEGENERATE_GEOMETRY", pourit_msgs::Feedback::REASON_DEGENERATE_GEOMETRY),
        ("REASON_NO_SOURCE_POSE", pourit_msgs::Feedback::REASON_NO_SOURCE_POSE),
        ("REASON_NO_TARGET_POSE", pourit_msgs::Feedback::REASON_NO_TARGET_POSE),
        ("REASON_STALE_POSE", pourit_msgs::Feedback::REASON_STALE_POSE),
        ("REASON_UNHEALTHY_POSE", pourit_msgs::Feedback::REASON_UNHEALTHY_POSE),
        ("REASON_EXTRAPOLATION_TOO_FAR", pourit_msgs::Feedback::REASON_EXTRAPOLATION_TOO_FAR),
        ("LANDING_NONE", pourit_msgs::Feedback::LANDING_NONE),
        ("LANDING_OBSERVED", pourit_msgs::Feedback::LANDING_OBSERVED),
        ("LANDING_PARABOLA", pourit_msgs::Feedback::LANDING_PARABOLA),
        ("LANDING_LINEAR", pourit_msgs::Feedback::LANDING_LINEAR),
        ("LANDING_PREDICTED", pourit_msgs::Feedback::LANDING_PREDICTED),
        ("TRACK_NONE", pourit_msgs::Feedback::TRACK_NONE),
        ("TRACK_OBSERVED", pourit_msgs::Feedback::TRACK_OBSERVED),
        ("TRACK_PREDICTED", pourit_msgs::Feedback::TRACK_PREDICTED),
        ("TRACK_LOST", pourit_msgs::Feedback::TRACK_LOST),
    ]);
    assert_eq!(consts, ours);
}
