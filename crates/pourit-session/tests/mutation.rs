//! A seeded mutation fuzzer over the session reader and the own format's input decoders: sessions
//! (plain and zstd- and lz4-compressed, as other tools write them) with random byte changes,
//! length-field overwrites and cuts (a rosbag2 through the `[ros2]` decoders is pourit-ros2's
//! `bag_mutation`, with the same driver). Every case must end in messages and/or a named `read_error`, never a
//! panic, an abort or an unbounded allocation. A CRC failure is never silent: the fuzzer walks
//! the file's records itself, and for every chunk whose stored CRC does not match its records
//! (and a data section whose CRC does not match) the reader must report that chunk (section), or
//! have stopped before it with a `read_error`.
//!
//! CI runs `POURIT_FUZZ_CASES` (default 3000) cases; the documented long run is
//! `POURIT_FUZZ_CASES=1000000 cargo test --release -p pourit-session --test mutation` under
//! `ulimit -v` (`bash scripts/fuzz.sh`, docs/hardening.md).

use std::collections::BTreeMap;

use pourit_session::reader::decode_own_record;
use pourit_session::topics::Topic;

#[path = "support/rng.rs"]
mod rng;
#[path = "support/session_fuzz.rs"]
mod session_fuzz;

/// A small session with every input topic, written with `compression`.
fn session(compression: Option<mcap::Compression>) -> Vec<u8> {
    use foxglove::Encode;
    let mut w = mcap::WriteOptions::new().compression(compression).chunk_size(Some(4096)).create(std::io::Cursor::new(Vec::new())).unwrap();
    w.write_metadata(&mcap::records::Metadata { name: "pourit".into(), metadata: BTreeMap::from([("session_format".to_string(), "1".to_string())]) }).unwrap();
    let mut ids = BTreeMap::new();
    for t in [Topic::Image, Topic::Calibration, Topic::SourcePose, Topic::TargetPose, Topic::HandEye, Topic::OracleMask] {
        let s = t.schema();
        let sid = w.add_schema(&s.name, &s.encoding, &s.data).unwrap();
        ids.insert(t, w.add_channel(sid, t.name(), "protobuf", &BTreeMap::new()).unwrap());
    }
    let k = pourit_core::camera::Intrinsics::new(100.0, 100.0, 15.5, 11.5, 32, 24).unwrap();
    let pose = pourit_core::nalgebra::Isometry3::translation(0.0, 0.0, 0.5);
    let png = pourit_session::outputs::png(32, 24, &[90u8; 32 * 24 * 3], image::ExtendedColorType::Rgb8).unwrap();
    for i in 0..20u64 {
        let t = i * 33_333_333;
        let mut msgs: Vec<(Topic, Vec<u8>)> = vec![
            (Topic::SourcePose, pourit_session::writer::encode(&pourit_session::outputs::frame_transform(t, "camera", "source", &pose)).unwrap()),
            (Topic::TargetPose, pourit_session::writer::encode(&pourit_session::outputs::frame_transform(t, "camera", "target", &pose)).unwrap()),
            (Topic::Image, pourit_session::writer::encode(&pourit_session::outputs::compressed_image(t, "png", png.clone())).unwrap()),
            (Topic::OracleMask, pourit_session::writer::encode(&pourit_session::outputs::compressed_image(t, "png", png.clone())).unwrap()),
        ];
        if i == 0 {
            let mut c = Vec::new();
            pourit_session::outputs::calibration(t, &k).encode(&mut c).unwrap();
            msgs.push((Topic::Calibration, c));
            msgs.push((Topic::HandEye, pourit_session::writer::encode(&pourit_session::outputs::frame_transform(t, "base", "camera", &pose)).unwrap()));
        }
        for (topic, data) in msgs {
            let header = mcap::records::MessageHeader { channel_id: ids[&topic], sequence: i as u32, log_time: t, publish_time: t };
            w.write_to_known_channel(&header, &data).unwrap();
        }
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

#[test]
fn mutated_sessions_never_panic() {
    let originals = [session(None), session(Some(mcap::Compression::Zstd)), session(Some(mcap::Compression::Lz4))];
    for (k, o) in originals.iter().enumerate() {
        // 82 messages, and every one decodes
        let s = session_fuzz::check_original(&format!("original {k}"), o, 82);
        for m in &s.messages {
            assert!(matches!(decode_own_record(m), Ok(Some(_))), "original {k}: {m:?}");
        }
    }
    session_fuzz::fuzz(&originals, session_fuzz::cases(), |s| s.messages.iter().filter(|m| decode_own_record(m).is_ok()).count());
}
