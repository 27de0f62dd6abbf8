//! Writes, for the reverse check against rosbags, every fixture message as encoded by this
//! crate: `cargo run -p pourit-ros2 --example ros2_encode -- OUT_DIR` reads
//! `tests/fixtures/values.json`, builds each message as its Rust struct, and writes
//! `OUT_DIR/<pkg>__msg__<Type>.cdr` (this crate's CDR) and `OUT_DIR/values.json` (the structs
//! as JSON). `scripts/gen-ros2-fixtures.py --check OUT_DIR` then decodes the bytes with rosbags
//! (tests/test_ros2_cdr.py runs both).

use std::path::PathBuf;

use pourit_ros2::msg::{builtin_interfaces as bi, geometry_msgs as gm, pourit_msgs, sensor_msgs as sm, std_msgs as st, tf2_msgs, visualization_msgs as vm};
use pourit_ros2::{encode, RosMessage};

type Out = serde_json::Map<String, serde_json::Value>;

fn write<T: RosMessage>(values: &serde_json::Value, dir: &std::path::Path, out: &mut Out) -> Result<(), String> {
    let v = values.get(T::TYPE_NAME).ok_or(format!("{} is not in values.json", T::TYPE_NAME))?;
    let msg: T = serde_json::from_value(v.clone()).map_err(|e| format!("{}: {e}", T::TYPE_NAME))?;
    let bytes = encode(&msg).map_err(|e| e.to_string())?;
    std::fs::write(dir.join(format!("{}.cdr", T::TYPE_NAME.replace('/', "__"))), bytes).map_err(|e| e.to_string())?;
    out.insert(T::TYPE_NAME.to_string(), serde_json::to_value(&msg).map_err(|e| e.to_string())?);
    Ok(())
}

fn main() -> Result<(), String> {
    let dir = PathBuf::from(std::env::args().nth(1).ok_or("usage: ros2_encode OUT_DIR")?);
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/values.json");
    let text = std::fs::read_to_string(&fixtures).map_err(|e| format!("{}: {e}", fixtures.display()))?;
    let values: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
    let mut out = Out::new();
    let o = &mut out;
    let d = dir.as_path();
    let v = &values;
    write::<bi::Time>(v, d, o)?;
    write::<bi::Duration>(v, d, o)?;
    write::<st::Header>(v, d, o)?;
    write::<st::ColorRGBA>(v, d, o)?;
    write::<sm::Image>(v, d, o)?;
    write::<sm::CompressedImage>(v, d, o)?;
    write::<sm::RegionOfInterest>(v, d, o)?;
    write::<sm::CameraInfo>(v, d, o)?;
    write::<gm::Vector3>(v, d, o)?;
    write::<gm::Point>(v, d, o)?;
    write::<gm::Quaternion>(v, d, o)?;
    write::<gm::Pose>(v, d, o)?;
    write::<gm::PoseStamped>(v, d, o)?;
    write::<gm::Transform>(v, d, o)?;
    write::<gm::TransformStamped>(v, d, o)?;
    write::<gm::Twist>(v, d, o)?;
    write::<gm::TwistStamped>(v, d, o)?;
    write::<gm::PointStamped>(v, d, o)?;
    write::<tf2_msgs::TFMessage>(v, d, o)?;
    write::<vm::UVCoordinate>(v, d, o)?;
    write::<vm::MeshFile>(v, d, o)?;
    write::<vm::Marker>(v, d, o)?;
    write::<vm::MarkerArray>(v, d, o)?;
    write::<pourit_msgs::Feedback>(v, d, o)?;
    let json = serde_json::to_string_pretty(&serde_json::Value::Object(out)).map_err(|e| e.to_string())?;
    std::fs::write(dir.join("values.json"), json).map_err(|e| e.to_string())?;
    Ok(())
}
