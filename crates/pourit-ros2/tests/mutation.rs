//! A seeded mutation fuzzer over the CDR decoder of every message type: rosbags' fixtures (both
//! byte orders) with random byte changes, flipped bits, overwritten length fields (`u32` at an
//! aligned offset set to a huge, random or off-by-one value), inserted or removed bytes and cuts.
//! Every case must end in a message or a typed `CdrError`, never a panic, an abort or an
//! unbounded allocation; a decoded message must encode again.
//!
//! CI runs `POURIT_FUZZ_CASES` (default 3000) cases per type; the long run is
//! `POURIT_FUZZ_CASES=1000000 cargo test --release -p pourit-ros2 --test mutation` under
//! `ulimit -v` (`bash scripts/fuzz.sh`).

use pourit_ros2::msg::{builtin_interfaces as bi, geometry_msgs as gm, pourit_msgs, sensor_msgs as sm, std_msgs as st, tf2_msgs, visualization_msgs as vm};
use pourit_ros2::{decode, encode, RosMessage};

// The workspace's seeded generator (xorshift64*: every failing case is reproducible from its seed).
#[path = "../../pourit-session/tests/support/rng.rs"]
mod rng;
use rng::Rng;

fn mutate(rng: &mut Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for _ in 0..1 + rng.below(4) {
        if b.is_empty() {
            break;
        }
        let at = rng.below(b.len());
        match rng.below(6) {
            0 => b[at] = rng.next() as u8,
            1 => b[at] ^= 1 << rng.below(8),
            2 => {
                // A length field: an aligned u32 after the header.
                let at = 4 + (at.saturating_sub(4) & !3);
                if at + 4 <= b.len() {
                    let old = u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]);
                    let v = match rng.below(4) {
                        0 => u32::MAX,
                        1 => rng.next() as u32,
                        2 => old.wrapping_add(1),
                        _ => old.wrapping_sub(1),
                    };
                    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
                }
            }
            3 => b.insert(at, rng.next() as u8),
            4 => {
                b.remove(at);
            }
            _ => b.truncate(at),
        }
    }
    b
}

fn fuzz<T: RosMessage>() {
    let cases: u64 = std::env::var("POURIT_FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(3000);
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let stem = T::TYPE_NAME.replace('/', "__");
    let seeds = [std::fs::read(dir.join(format!("{stem}.cdr"))).unwrap(), std::fs::read(dir.join(format!("{stem}.be.cdr"))).unwrap()];
    let (mut ok, mut err) = (0u64, 0u64);
    for case in 0..cases {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ case.wrapping_mul(0x1000_0000_01b3) ^ T::TYPE_NAME.len() as u64);
        let bytes = mutate(&mut rng, &seeds[(case % 2) as usize]);
        match decode::<T>(&bytes) {
            Ok(msg) => {
                ok += 1;
                assert!(encode(&msg).is_ok(), "{} case {case}: decoded but does not encode", T::TYPE_NAME);
            }
            Err(e) => {
                err += 1;
                assert!(!e.to_string().is_empty());
            }
        }
    }
    assert_eq!(ok + err, cases);
}

#[test]
fn every_decoder_survives_mutations() {
    fuzz::<bi::Time>();
    fuzz::<bi::Duration>();
    fuzz::<st::Header>();
    fuzz::<st::ColorRGBA>();
    fuzz::<sm::Image>();
    fuzz::<sm::CompressedImage>();
    fuzz::<sm::RegionOfInterest>();
    fuzz::<sm::CameraInfo>();
    fuzz::<gm::Vector3>();
    fuzz::<gm::Point>();
    fuzz::<gm::Quaternion>();
    fuzz::<gm::Pose>();
    fuzz::<gm::PoseStamped>();
    fuzz::<gm::Transform>();
    fuzz::<gm::TransformStamped>();
    fuzz::<gm::Twist>();
    fuzz::<gm::TwistStamped>();
    fuzz::<gm::PointStamped>();
    fuzz::<tf2_msgs::TFMessage>();
    fuzz::<vm::UVCoordinate>();
    fuzz::<vm::MeshFile>();
    fuzz::<vm::Marker>();
    fuzz::<vm::MarkerArray>();
    fuzz::<pourit_msgs::Feedback>();
}
