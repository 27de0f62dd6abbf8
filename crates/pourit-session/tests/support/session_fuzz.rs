//! The session fuzzer's driver, shared by the own-format sessions (pourit-session's
//! `mutation` test) and rosbag2 recordings (pourit-ros2's `bag_mutation` test): seeded MCAP
//! mutations (random bytes, flipped bits, length-like fields, cuts), an independent walk over the
//! records for CRC truth, and the checks every case must pass.

use pourit_session::reader::{read_session, SessionFile};

use super::rng::Rng;

/// What an independent walk over the top-level records finds: the offsets of chunks whose stored
/// CRC (non-zero) mismatches their decompressed records, and whether the data section's CRC
/// (non-zero) mismatches. The walk stops at the first record that does not fit.
pub fn crc_truth(b: &[u8]) -> (Vec<u64>, bool) {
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

pub fn mutate(rng: &mut Rng, bytes: &[u8]) -> Vec<u8> {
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

/// Reads an unmutated file: complete, every CRC written and right, `messages` messages.
pub fn check_original(name: &str, bytes: &[u8], messages: usize) -> SessionFile {
    let s = read_session(bytes);
    assert!(s.read_error.is_none() && s.finished, "{name}: {:?}", s.read_error);
    // Every writer (the mcap crate's as pourit configures it, pourit's rosbag2 writer) writes
    // chunk, data-section and summary CRCs, and they check out.
    let i = &s.integrity;
    assert!(i.chunks >= 1 && i.chunks_ok == i.chunks && i.data_section == pourit_session::integrity::SectionCrc::Ok && i.summary_section == pourit_session::integrity::SectionCrc::Ok, "{name}: {i:?}");
    assert_eq!(s.messages.len(), messages, "{name}");
    s
}

/// The number of fuzz cases: `POURIT_FUZZ_CASES`, default 3000 (CI).
pub fn cases() -> usize {
    std::env::var("POURIT_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(3000)
}

/// Runs `cases` mutated copies of `originals` (round robin) through the reader and `decode`
/// (which gives how many of a file's messages decode without an issue). Every case must end in
/// messages and/or a named `read_error`, never a panic; every chunk whose CRC fails must be
/// reported (or reading stopped before it); the mutations must hit (most cases end in an error,
/// many damage a chunk) and some messages still decode.
pub fn fuzz(originals: &[Vec<u8>], cases: usize, decode: impl Fn(&SessionFile) -> usize + std::panic::RefUnwindSafe) {
    let (mut errors, mut decoded, mut crc_failures) = (0usize, 0usize, 0usize);
    for case in 0..cases {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ (case as u64 + 1));
        let original = &originals[case % originals.len()];
        let bytes = mutate(&mut rng, original);
        let result = std::panic::catch_unwind(|| {
            let s = read_session(&bytes);
            let ok = decode(&s);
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
