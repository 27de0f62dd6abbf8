//! Bad CDR input: every cut of a valid payload (`Truncated`, or `LengthTooLarge` when the cut is
//! inside a string or sequence), lying lengths, wrong encapsulation headers and
//! empty payloads end in a typed [`CdrError`], never a panic or a huge allocation.

use pourit_ros2::msg::{pourit_msgs::Feedback, sensor_msgs as sm, std_msgs::Header, tf2_msgs::TFMessage, visualization_msgs as vm};
use pourit_ros2::{decode, encode, CdrError, RosMessage};

fn fixture(type_name: &str) -> Vec<u8> {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(format!("{}.cdr", type_name.replace('/', "__")));
    std::fs::read(path).unwrap()
}

fn every_cut<T: RosMessage + std::fmt::Debug>() {
    for bytes in [fixture(T::TYPE_NAME), {
        let mut be = fixture(T::TYPE_NAME);
        be[1] = 0;
        be
    }] {
        for n in 0..bytes.len() {
            // A big-endian header on little-endian data is garbage, not a cut: any error will do.
            let r = decode::<T>(&bytes[..n]);
            if bytes[1] == 1 {
                // A cut inside a string or sequence leaves its length larger than the bytes left.
                let e = r.unwrap_err();
                assert!(matches!(e, CdrError::Truncated | CdrError::LengthTooLarge { .. }), "{} cut at {n}: {e:?}", T::TYPE_NAME);
            } else {
                assert!(r.is_err() || n == bytes.len(), "{} cut at {n}", T::TYPE_NAME);
            }
        }
    }
    assert!(decode::<T>(&fixture(T::TYPE_NAME)).is_ok());
}

#[test]
fn every_cut_is_truncated() {
    every_cut::<sm::Image>();
    every_cut::<sm::CompressedImage>();
    every_cut::<sm::CameraInfo>();
    every_cut::<TFMessage>();
    every_cut::<vm::Marker>();
    every_cut::<vm::MarkerArray>();
    every_cut::<Feedback>();
}

#[test]
fn empty_and_short_payloads() {
    for n in 0..4 {
        assert_eq!(decode::<Header>(&[0, 1, 0, 0][..n]).unwrap_err(), CdrError::Truncated);
    }
    assert_eq!(decode::<Header>(&[0, 1, 0, 0]).unwrap_err(), CdrError::Truncated);
}

#[test]
fn wrong_encapsulation_is_named() {
    let mut b = fixture("sensor_msgs/msg/Image");
    for got in [[0, 2], [0, 3], [0, 7], [0, 0x11], [1, 1], [0xff, 0xff]] {
        b[..2].copy_from_slice(&got);
        assert_eq!(decode::<sm::Image>(&b).unwrap_err(), CdrError::Encapsulation { got });
    }
}

#[test]
fn lying_lengths_are_rejected_before_allocating() {
    // Image: header.stamp (8) then frame_id's length at offset 4 + 8.
    let good = fixture("sensor_msgs/msg/Image");
    let mut b = good.clone();
    b[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(decode::<sm::Image>(&b), Err(CdrError::LengthTooLarge { field: "frame_id", len: u32::MAX, .. })));
    // The data sequence's length: the last 4 + data.len() bytes hold it.
    let img: sm::Image = decode(&good).unwrap();
    let at = good.len() - img.data.len() - 4;
    for len in [u32::MAX, 0x8000_0000, img.data.len() as u32 + 1] {
        let mut b = good.clone();
        b[at..at + 4].copy_from_slice(&len.to_le_bytes());
        assert!(matches!(decode::<sm::Image>(&b), Err(CdrError::LengthTooLarge { field: "data", .. })), "{len}");
    }
    // A sequence of messages: TFMessage's count is the first u32.
    let mut b = fixture("tf2_msgs/msg/TFMessage");
    b[4..8].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(decode::<TFMessage>(&b), Err(CdrError::LengthTooLarge { field: "transforms", .. })));
    // CameraInfo.d (f64 elements: 8 bytes each count against the remaining bytes).
    let info = sm::CameraInfo { d: vec![0.0; 3], ..Default::default() };
    let mut b = encode(&info).unwrap();
    let at: usize = 4 + 8 + 4 + 1 + 3 + 4 + 4 + 4 + 1; // stamp, "" frame_id (+pad), height, width, "" model (len 1)
    let at = at.div_ceil(4) * 4;
    assert_eq!(&b[at..at + 4], &3u32.to_le_bytes());
    b[at..at + 4].copy_from_slice(&1_000_000u32.to_le_bytes());
    assert!(matches!(decode::<sm::CameraInfo>(&b), Err(CdrError::LengthTooLarge { field: "d", len: 1_000_000, .. })));
}

#[test]
fn invalid_values_are_named() {
    // A bool that is not 0 or 1 (RegionOfInterest.do_rectify is its last byte).
    let mut b = fixture("sensor_msgs/msg/RegionOfInterest");
    *b.last_mut().unwrap() = 2;
    assert!(matches!(decode::<sm::RegionOfInterest>(&b), Err(CdrError::Invalid(_))));
    // A string that is not UTF-8.
    let mut b = encode(&Header { frame_id: "abc".into(), ..Default::default() }).unwrap();
    b[16] = 0xff;
    assert!(matches!(decode::<Header>(&b), Err(CdrError::Invalid(_))));
}

#[test]
fn trailing_bytes_are_accepted() {
    let mut b = fixture("sensor_msgs/msg/CompressedImage");
    let want: sm::CompressedImage = decode(&b).unwrap();
    b.extend_from_slice(&[0, 0, 0]);
    assert_eq!(decode::<sm::CompressedImage>(&b).unwrap(), want);
}
