//! Integrity of a session file: the CRCs MCAP carries, checked while reading. A chunk whose
//! `uncompressed_crc` does not match its records (or that cannot be opened) is a
//! [`CorruptChunk`]: the reader skips its messages, says what they were, and reads on. A CRC of 0
//! means the writer did not compute one: the chunk (or section) is unverifiable, not bad. The
//! data-section CRC (`DataEnd`), the summary-section CRC (`Footer`) and attachment CRCs are
//! checked too; a mismatch there loses no message by itself but is reported.

use std::collections::BTreeMap;

use serde::Serialize;

/// Why a chunk's messages were not used.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, thiserror::Error)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ChunkProblem {
    /// The CRC stored in the chunk header is not the CRC of its (decompressed) records.
    #[error("CRC mismatch (stored {saved:#010x}, computed {calculated:#010x})")]
    CrcMismatch { saved: u32, calculated: u32 },
    /// The chunk record or the records in it cannot be parsed or decompressed.
    #[error("unreadable: {reason}")]
    Unreadable { reason: String },
}

/// A chunk whose messages were skipped.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CorruptChunk {
    /// Position among the file's chunk records (0: the first).
    pub index: usize,
    /// Byte offset of the chunk record in the file.
    pub offset: u64,
    /// The time range its header claims (`message_start_time`, `message_end_time`); 0 if the
    /// header itself could not be parsed.
    pub start_ns: u64,
    pub end_ns: u64,
    /// Messages found in it (as far as its records could be parsed), by topic (`channel N` when
    /// the channel is unknown).
    pub messages: usize,
    pub by_topic: BTreeMap<String, usize>,
    pub problem: ChunkProblem,
}

/// The state of a whole-section CRC (data section in `DataEnd`, summary section in `Footer`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum SectionCrc {
    /// The file ended (or reading stopped) before the record holding it.
    #[default]
    NotReached,
    /// Verification is off.
    NotChecked,
    /// Stored as 0: written without a CRC.
    Unverifiable,
    Ok,
    Mismatch { saved: u32, calculated: u32 },
}

/// What the CRC checks of one reading found.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Integrity {
    /// Whether CRCs were verified (off: every chunk is used as it is, as before verification).
    pub verified: bool,
    /// Chunk records read.
    pub chunks: usize,
    /// Chunks whose CRC matched.
    pub chunks_ok: usize,
    /// Indices of chunks written without a CRC (stored as 0): used, but unverifiable.
    pub unverifiable_chunks: Vec<usize>,
    /// Chunks whose messages were skipped.
    pub corrupt_chunks: Vec<CorruptChunk>,
    pub data_section: SectionCrc,
    pub summary_section: SectionCrc,
    /// Attachments whose CRC did not match, by name.
    pub corrupt_attachments: Vec<String>,
    /// Bytes the CRCs were computed over.
    pub verified_bytes: u64,
    /// Messages taken from a chunk cut off by the end of the file (its CRC cannot be checked:
    /// used unverified, as a truncated file's complete messages are).
    pub unverified_truncated_chunk_messages: usize,
}

impl Integrity {
    /// Whether any CRC mismatched or a chunk could not be opened (what `--strict` refuses).
    pub fn is_corrupt(&self) -> bool {
        !self.corrupt_chunks.is_empty() || matches!(self.data_section, SectionCrc::Mismatch { .. }) || matches!(self.summary_section, SectionCrc::Mismatch { .. }) || !self.corrupt_attachments.is_empty()
    }

    /// Messages in corrupt chunks (not used).
    pub fn messages_lost(&self) -> usize {
        self.corrupt_chunks.iter().map(|c| c.messages).sum()
    }

    /// Messages on topics `is_topic` accepts in corrupt chunks (e.g. the camera images: frames
    /// lost to corruption).
    pub fn lost_on(&self, is_topic: impl Fn(&str) -> bool) -> usize {
        self.corrupt_chunks.iter().flat_map(|c| c.by_topic.iter()).filter(|(t, _)| is_topic(t)).map(|(_, n)| n).sum()
    }

    /// Whether something could not be verified (chunks or sections written without CRCs).
    pub fn has_unverifiable(&self) -> bool {
        !self.unverifiable_chunks.is_empty() || self.unverified_truncated_chunk_messages > 0 || self.data_section == SectionCrc::Unverifiable || self.summary_section == SectionCrc::Unverifiable
    }

    /// One line per problem, for warnings and `info` (empty when everything checked out).
    pub fn problems(&self) -> Vec<String> {
        let mut out: Vec<String> = self.corrupt_chunks.iter().map(CorruptChunk::describe).collect();
        if let SectionCrc::Mismatch { saved, calculated } = self.data_section {
            out.push(format!("data section CRC mismatch (stored {saved:#010x}, computed {calculated:#010x}): bytes of the data section changed"));
        }
        if let SectionCrc::Mismatch { saved, calculated } = self.summary_section {
            out.push(format!("summary section CRC mismatch (stored {saved:#010x}, computed {calculated:#010x}): the index at the end is damaged (no message is lost)"));
        }
        for name in &self.corrupt_attachments {
            out.push(format!("attachment {name:?}: CRC mismatch"));
        }
        out
    }
}

impl CorruptChunk {
    /// `CORRUPT chunk 3 (byte 123): 0.400-0.533 s, 12 messages (/camera/image 4, ...): CRC mismatch ...`
    pub fn describe(&self) -> String {
        let topics = self.by_topic.iter().map(|(t, n)| format!("{t} {n}")).collect::<Vec<_>>().join(", ");
        format!(
            "CORRUPT chunk {} (byte {}): {:.3}-{:.3} s, {} messages{}: {}; its messages were skipped",
            self.index,
            self.offset,
            self.start_ns as f64 / 1e9,
            self.end_ns as f64 / 1e9,
            self.messages,
            if topics.is_empty() { String::new() } else { format!(" ({topics})") },
            self.problem
        )
    }
}

/// Decompresses a chunk's records (`compression` as in its header) to exactly
/// `uncompressed_size` bytes, at most `limit`.
pub(crate) fn decompress(compression: &str, data: &[u8], uncompressed_size: u64, limit: usize) -> Result<Vec<u8>, String> {
    let size = usize::try_from(uncompressed_size).ok().filter(|n| *n <= limit).ok_or_else(|| format!("uncompressed size {uncompressed_size} exceeds the limit of {limit} bytes"))?;
    let out = match compression {
        "" => data.to_vec(),
        "zstd" => zstd::bulk::decompress(data, size).map_err(|e| format!("zstd: {e}"))?,
        "lz4" => {
            use std::io::Read;
            let mut out = Vec::with_capacity(size);
            let decoder = lz4::Decoder::new(data).map_err(|e| format!("lz4: {e}"))?;
            decoder.take(size as u64 + 1).read_to_end(&mut out).map_err(|e| format!("lz4: {e}"))?;
            out
        }
        other => return Err(format!("unsupported compression {other:?}")),
    };
    if out.len() != size {
        return Err(format!("records are {} bytes, the header says {size}", out.len()));
    }
    Ok(out)
}

/// The complete records at the start of a cut-off chunk record's `body` (uncompressed chunks
/// only: a cut compressed stream is not decoded), for a file truncated inside its last chunk.
pub(crate) fn truncated_chunk_records(body: &[u8]) -> Vec<(u8, &[u8])> {
    let Some(clen) = body.get(28..32).and_then(|b| b.try_into().ok()).map(u32::from_le_bytes) else { return Vec::new() };
    let start = 32 + clen as usize + 8;
    if clen != 0 || body.len() < start {
        return Vec::new();
    }
    let mut out = Vec::new();
    let mut rest = &body[start..];
    while let Some((head, after)) = rest.split_first_chunk::<9>() {
        let len = u64::from_le_bytes([head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8]]);
        let Some(data) = usize::try_from(len).ok().and_then(|n| after.get(..n)) else { break };
        out.push((head[0], data));
        rest = &after[data.len()..];
    }
    out
}

/// Splits a chunk's records into (opcode, body); an error names the first record that does not
/// fit.
pub(crate) fn split_records(mut records: &[u8]) -> Result<Vec<(u8, &[u8])>, String> {
    let mut out = Vec::new();
    let mut at = 0usize;
    while !records.is_empty() {
        let Some((&[opcode], rest)) = records.split_first_chunk::<1>() else { break };
        let Some((len, rest)) = rest.split_first_chunk::<8>() else { return Err(format!("record at chunk byte {at}: cut in its length field")) };
        let len = u64::from_le_bytes(*len);
        let Some(body) = usize::try_from(len).ok().and_then(|n| rest.get(..n)) else { return Err(format!("record at chunk byte {at}: length {len} exceeds the chunk")) };
        out.push((opcode, body));
        at += 9 + body.len();
        records = &rest[body.len()..];
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_split_and_bad_lengths_are_named() {
        let mut b = vec![5u8];
        b.extend(3u64.to_le_bytes());
        b.extend([1, 2, 3]);
        b.push(5);
        b.extend(0u64.to_le_bytes());
        assert_eq!(split_records(&b).unwrap(), vec![(5, &[1u8, 2, 3][..]), (5, &[][..])]);
        b[1] = 200;
        assert!(split_records(&b).unwrap_err().contains("exceeds the chunk"));
        assert!(split_records(&[5, 1, 0]).unwrap_err().contains("cut"));
    }

    #[test]
    fn decompression_checks_the_size() {
        let z = zstd::bulk::compress(b"hello hello hello", 3).unwrap();
        assert_eq!(decompress("zstd", &z, 17, 1 << 20).unwrap(), b"hello hello hello");
        assert!(decompress("zstd", &z, 16, 1 << 20).is_err());
        assert!(decompress("zstd", &z, 17, 10).unwrap_err().contains("limit"));
        assert!(decompress("brotli", &z, 17, 1 << 20).unwrap_err().contains("unsupported"));
        assert!(decompress("", b"abc", 4, 1 << 20).is_err());
    }
}
