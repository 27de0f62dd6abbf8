//! A seeded mutation fuzzer over the session reader and the input decoders: sessions (plain and
//! zstd- and lz4-compressed, as other tools write them) and a rosbag2 (ROS 2 CDR through the
//! `[ros2]` decoders) with random byte changes, length-field
//! overwrites and cuts. Every case must end in messages and/or a named `read_error`, never a
//! panic, an abort or an unbounded allocation. A CRC failure is never silent: the fuzzer walks
//! the file's records itself, and for every chunk whose stored CRC does not match its records
//! (and a data section whose CRC does not match) the reader must report that chunk (section), or
//! have stopped before it with a `read_error`.
//!
//! CI runs `POURIT_FUZZ_CASES` (default 3000) cases; the documented long run is
//! `POURIT_FUZZ_CASES=1000000 cargo test --release -p pourit-session --test mutation` under
//! `ulimit -v` (`bash scripts/fuzz.sh`, docs/hardening.md).

use std::collections::BTreeMap;

use pourit_session::reader::{decode_record, read_session};
use pourit_session::topics::Topic;

#[path = "support/rng.rs"]
mod rng;
use rng::Rng;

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

/// A small rosbag2 (pourit's bag writer) with every ROS 2 input of the same frames as [`session`],
/// as CDR on `[ros2]`'s default topics.
fn ros_bag() -> Vec<u8> {
    use pourit_session::inputs::{ImageMsg, Input};
    use pourit_session::ros2::inputs::Ros2Inputs;
    let dir = std::env::temp_dir().join(format!("pourit-mutation-bag-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut w = pourit_session::ros2::bag::Rosbag2Writer::create(&dir).unwrap();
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

/// What an independent walk over the top-level records finds: the offsets of chunks whose stored
/// CRC (non-zero) mismatches their decompressed records, and whether the data section's CRC
/// (non-zero) mismatches. The walk stops at the first record that does not fit.
fn crc_truth(b: &[u8]) -> (Vec<u64>, bool) {
    fn u64_at(b: &[u8], at: usize) -> Option<u64> {
        Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
    }
    fn u32_at(b: &[u8], at: usize) -> Option<u32> {
        Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
    }
    /// The chunk's CRC mismatch: `Some(true)` bad, `Some(false)` good or CRC 0, `None` unreadable.
    fn chunk_bad(body: &[u8]) -> Option<bool> {
        let (usize_, crc) = (u64_at(body, 16)?, u32_at(body, 24)?);
        let clen = u32_at(body, 28)? as usize;
        let compression = std::str::from_utf8(body.get(32..32 + clen)?).ok()?;
        let size = u64_at(body, 32 + clen)? as usize;
        let data = body.get(40 + clen..40 + clen + size)?;
        if crc == 0 || usize_ > 64 << 20 {
            return Some(false);
        }
        let records = match compression {
            "" => data.to_vec(),
            "zstd" => zstd::bulk::decompress(data, usize_ as usize).ok()?,
            "lz4" => {
                use std::io::Read;
                let mut out = Vec::new();
                lz4::Decoder::new(data).ok()?.take(usize_ + 1).read_to_end(&mut out).ok()?;
                out
            }
            _ => return None,
        };
        (records.len() == usize_ as usize).then(|| crc32fast::hash(&records) != crc)
    }
    let (mut bad_chunks, mut data_bad) = (Vec::new(), false);
    if b.get(..8) != Some(mcap::MAGIC) {
        return (bad_chunks, data_bad);
    }
    let mut at = 8usize;
    while let (Some(&opcode), Some(len)) = (b.get(at), u64_at(b, at + 1)) {
        let Some(body) = usize::try_from(len).ok().filter(|n| *n <= 64 << 20).and_then(|n| b.get(at + 9..at + 9 + n)) else { break };
        match opcode {
            0x06 if chunk_bad(body) == Some(true) => bad_chunks.push(at as u64),
            0x0F => {
                let saved = u32_at(body, 0).unwrap_or(0);
                data_bad = saved != 0 && crc32fast::hash(&b[..at]) != saved;
                break;
            }
            _ => {}
        }
        at += 9 + body.len();
    }
    (bad_chunks, data_bad)
}

fn mutate(rng: &mut Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for _ in 0..1 + rng.below(6) {
        let at = rng.below(b.len());
        match rng.below(5) {
            0 => b[at] = rng.next() as u8,
            1 => b[at] ^= 1 << rng.below(8),
            // A length-like field: 4 or 8 little-endian bytes, small, huge or all ones.
            2 | 3 => {
                let v: u64 = match rng.below(3) {
                    0 => rng.next() % 64,
                    1 => rng.next(),
                    _ => u64::MAX,
                };
                let n = if rng.below(2) == 0 { 4 } else { 8 };
                for (j, byte) in v.to_le_bytes().iter().take(n).enumerate() {
                    if let Some(x) = b.get_mut(at + j) {
                        *x = *byte;
                    }
                }
            }
            _ => b.truncate(at),
        }
        if b.is_empty() {
            break;
        }
    }
    b
}

#[test]
fn mutated_sessions_never_panic() {
    let cases: usize = std::env::var("POURIT_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(3000);
    let originals = [session(None), session(Some(mcap::Compression::Zstd)), session(Some(mcap::Compression::Lz4)), ros_bag()];
    for (k, o) in originals.iter().enumerate() {
        let s = read_session(o);
        assert!(s.read_error.is_none() && s.finished, "original {k}: {:?}", s.read_error);
        // Every writer (the mcap crate's as pourit configures it, pourit's rosbag2 writer) writes
        // chunk, data-section and summary CRCs, and they check out.
        let i = &s.integrity;
        assert!(i.chunks >= 1 && i.chunks_ok == i.chunks && i.data_section == pourit_session::integrity::SectionCrc::Ok && i.summary_section == pourit_session::integrity::SectionCrc::Ok, "original {k}: {i:?}");
        // The own sessions hold 82 messages, the bag 62 (no oracle masks); all decode.
        assert_eq!(s.messages.len(), if k == 3 { 62 } else { 82 }, "original {k}");
        // every message decodes; the bag's hand-eye (/tf_static) comes out with the first image
        // after it, so inputs and messages are as many
        let mut cell = pourit_session::ros2::cell::Ros2Cell::default();
        let mut inputs = 0;
        for m in &s.messages {
            let r = decode_record(m, &mut cell);
            assert!(r.issues.is_empty(), "original {k}: {:?}", r.issues);
            inputs += r.inputs.len();
        }
        inputs += cell.finish().inputs.len();
        assert_eq!(inputs, s.messages.len(), "original {k}");
    }
    let (mut errors, mut decoded, mut crc_failures) = (0usize, 0usize, 0usize);
    for case in 0..cases {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ (case as u64 + 1));
        let original = &originals[case % originals.len()];
        let bytes = mutate(&mut rng, original);
        let result = std::panic::catch_unwind(|| {
            let s = read_session(&bytes);
            let mut cell = pourit_session::ros2::cell::Ros2Cell::default();
            let ok = s.messages.iter().filter(|m| decode_record(m, &mut cell).issues.is_empty()).count();
            (s.read_error.is_some() || s.integrity.is_corrupt(), ok, s)
        });
        match result {
            Ok((err, ok, s)) => {
                errors += usize::from(err);
                decoded += ok;
                let (bad_chunks, data_bad) = crc_truth(&bytes);
                crc_failures += bad_chunks.len();
                if s.read_error.is_none() {
                    for offset in &bad_chunks {
                        assert!(s.integrity.corrupt_chunks.iter().any(|c| c.offset == *offset), "case {case}: the chunk at byte {offset} fails its CRC, the reader did not say so: {:?}", s.integrity);
                    }
                    if data_bad {
                        assert!(matches!(s.integrity.data_section, pourit_session::integrity::SectionCrc::Mismatch { .. }), "case {case}: the data section fails its CRC, the reader did not say so: {:?}", s.integrity);
                    }
                }
            }
            Err(_) => panic!("case {case} panicked (reproduce with this case number)"),
        }
    }
    // The mutations do hit: most cases end in a named read error or a reported corruption, and
    // many of them damage a chunk's records.
    assert!(errors * 2 > cases, "only {errors} of {cases} cases were errors");
    assert!(crc_failures * 10 > cases, "only {crc_failures} chunk CRC failures in {cases} cases");
    assert!(decoded > 0);
}
