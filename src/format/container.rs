//! The container shared by `.vleaf`, `.vtex` and later formats (spec: `formats/container.md`).
//!
//! ```text
//! offset  size  field
//! 0       8     magic (per format)
//! 8       4     version            u32
//! 12      4     header_bytes       u32  everything up to the first section, header checksum included
//! 16      4     flags              u32  per format
//! 20      4     section_count      u32
//! 24      4     fixed_bytes        u32  length F of the format's fixed fields
//! 28      F     fixed fields       per format
//! 28+F    48*k  section table: id [u8;4], codec u32 (0 raw, 1 zstd), offset u64, stored_len u64,
//!               raw_len u64, checksum [u8;16] (BLAKE3 of the stored bytes, truncated)
//! ..      16    header checksum (BLAKE3 of every header byte before it, truncated)
//! ```
//! Sections follow, in table order, each at its offset. Nothing is allocated from a length in the
//! file before that length has been checked against the file size or a fixed cap.

use crate::error::{Error, Result};
use std::io::Read;
use std::path::Path;

pub const PREAMBLE_BYTES: usize = 28;
pub const SECTION_ENTRY_BYTES: usize = 48;
pub const CHECKSUM_BYTES: usize = 16;
/// zstd level for sections: a good ratio while compressing at hundreds of MB/s.
pub const ZSTD_LEVEL: i32 = 3;
/// Cap on one section's decompressed size (and on the section count): larger is refused.
pub const MAX_RAW_SECTION: u64 = 8 << 30;
pub const MAX_SECTIONS: u32 = 64;

pub const CODEC_RAW: u32 = 0;
pub const CODEC_ZSTD: u32 = 1;

fn checksum(bytes: &[u8]) -> [u8; CHECKSUM_BYTES] {
    let h = blake3::hash(bytes);
    let mut out = [0u8; CHECKSUM_BYTES];
    out.copy_from_slice(&h.as_bytes()[..CHECKSUM_BYTES]);
    out
}

/// The same container with every section stored uncompressed (checked as it is read).
pub fn uncompressed(path: &Path, bytes: &[u8]) -> Result<Vec<u8>> {
    if bytes.len() < PREAMBLE_BYTES {
        return Err(Error::input(path, None, "too short for a container"));
    }
    let mut magic = [0u8; 8];
    magic.copy_from_slice(&bytes[..8]);
    let version = u32_at(bytes, 8);
    let fixed = u32_at(bytes, 24) as usize;
    let r = Reader::open(path, bytes, &magic, "vtex", version, "", fixed)?;
    let raws = r
        .sections
        .iter()
        .map(|s| r.section(&s.id).map(|b| (s.id, b)))
        .collect::<Result<Vec<_>>>()?;
    Writer {
        magic,
        version,
        flags: r.flags,
        fixed: r.fixed.to_vec(),
        sections: raws.iter().map(|(id, b)| (*id, b.as_slice())).collect(),
    }
    .to_bytes_with(CODEC_RAW)
}

/// Recompute every checksum of a container in place (section checksums from the table, then
/// the header's), where the table lies inside `bytes`: for tests that forge or mutate files and
/// want the readers to get past the checksums.
pub fn reseal(bytes: &mut [u8]) {
    if bytes.len() < PREAMBLE_BYTES {
        return;
    }
    let header = u32_at(bytes, 12) as usize;
    let count = u32_at(bytes, 20) as usize;
    let fixed = u32_at(bytes, 24) as usize;
    let table = PREAMBLE_BYTES.saturating_add(fixed);
    if header < CHECKSUM_BYTES || header > bytes.len() || count > MAX_SECTIONS as usize {
        return;
    }
    for i in 0..count {
        let at = table + i * SECTION_ENTRY_BYTES;
        if at + SECTION_ENTRY_BYTES > header {
            return;
        }
        let (offset, len) = (u64_at(bytes, at + 8), u64_at(bytes, at + 16));
        if let Some(end) = offset.checked_add(len).filter(|&e| e <= bytes.len() as u64) {
            let sum = checksum(&bytes[offset as usize..end as usize]);
            bytes[at + 32..at + 48].copy_from_slice(&sum);
        }
    }
    let sum = checksum(&bytes[..header - CHECKSUM_BYTES]);
    bytes[header - CHECKSUM_BYTES..header].copy_from_slice(&sum);
}

/// A container to be written.
pub struct Writer<'a> {
    pub magic: [u8; 8],
    pub version: u32,
    pub flags: u32,
    pub fixed: Vec<u8>,
    pub sections: Vec<([u8; 4], &'a [u8])>,
}

impl Writer<'_> {
    /// The file's bytes. Sections are compressed in parallel; the output does not depend on it.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        self.to_bytes_with(CODEC_ZSTD)
    }

    /// The file's bytes with every section stored by `codec` (`CODEC_RAW`: uncompressed, as
    /// fuzzing seeds are, so that mutations reach the decoders rather than zstd's C code).
    pub fn to_bytes_with(&self, codec: u32) -> Result<Vec<u8>> {
        use rayon::prelude::*;
        let stored: Vec<Result<Vec<u8>>> = self
            .sections
            .par_iter()
            .map(|(_, raw)| {
                if codec == CODEC_RAW {
                    return Ok(raw.to_vec());
                }
                zstd::bulk::compress(raw, ZSTD_LEVEL)
                    .map_err(|e| Error::failure(format!("zstd compression failed: {e}")))
            })
            .collect();
        let stored: Vec<Vec<u8>> = stored.into_iter().collect::<Result<_>>()?;
        let header_bytes = PREAMBLE_BYTES
            + self.fixed.len()
            + SECTION_ENTRY_BYTES * self.sections.len()
            + CHECKSUM_BYTES;
        let mut out =
            Vec::with_capacity(header_bytes + stored.iter().map(|s| s.len()).sum::<usize>());
        out.extend_from_slice(&self.magic);
        out.extend_from_slice(&self.version.to_le_bytes());
        out.extend_from_slice(&(header_bytes as u32).to_le_bytes());
        out.extend_from_slice(&self.flags.to_le_bytes());
        out.extend_from_slice(&(self.sections.len() as u32).to_le_bytes());
        out.extend_from_slice(&(self.fixed.len() as u32).to_le_bytes());
        out.extend_from_slice(&self.fixed);
        let mut offset = header_bytes as u64;
        for ((id, raw), s) in self.sections.iter().zip(&stored) {
            out.extend_from_slice(id);
            out.extend_from_slice(&codec.to_le_bytes());
            out.extend_from_slice(&offset.to_le_bytes());
            out.extend_from_slice(&(s.len() as u64).to_le_bytes());
            out.extend_from_slice(&(raw.len() as u64).to_le_bytes());
            out.extend_from_slice(&checksum(s));
            offset += s.len() as u64;
        }
        let sum = checksum(&out);
        out.extend_from_slice(&sum);
        for s in &stored {
            out.extend_from_slice(s);
        }
        Ok(out)
    }
}

/// One section's table entry.
#[derive(Debug, Clone, Copy)]
pub struct Section {
    pub id: [u8; 4],
    pub codec: u32,
    pub offset: u64,
    pub stored_len: u64,
    pub raw_len: u64,
    pub checksum: [u8; CHECKSUM_BYTES],
    /// Where this entry sits in the file (for messages).
    pub entry_offset: usize,
}

/// A container read and checked: header fields, fixed fields, section table.
pub struct Reader<'a> {
    pub path: &'a Path,
    pub bytes: &'a [u8],
    pub version: u32,
    pub flags: u32,
    pub fixed: &'a [u8],
    pub sections: Vec<Section>,
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// The section table of a header of `header_bytes` whose `count` entries start at `table`:
/// every entry's section inside the file, of a plausible size, with a known codec.
fn section_table(
    path: &Path,
    bytes: &[u8],
    table: usize,
    count: u32,
    header_bytes: usize,
) -> Result<Vec<Section>> {
    let mut sections = Vec::with_capacity(count as usize);
    for i in 0..count as usize {
        let at = table + i * SECTION_ENTRY_BYTES;
        let mut id = [0u8; 4];
        id.copy_from_slice(&bytes[at..at + 4]);
        let mut sum = [0u8; CHECKSUM_BYTES];
        sum.copy_from_slice(&bytes[at + 32..at + 48]);
        let s = Section {
            id,
            codec: u32_at(bytes, at + 4),
            offset: u64_at(bytes, at + 8),
            stored_len: u64_at(bytes, at + 16),
            raw_len: u64_at(bytes, at + 24),
            checksum: sum,
            entry_offset: at,
        };
        let end = s.offset.checked_add(s.stored_len);
        if s.offset < header_bytes as u64 || end.is_none_or(|e| e > bytes.len() as u64) {
            return Err(Error::input(
                path,
                Some(&format!("section {}, offset {:#x}", id_name(&id), s.offset)),
                format!(
                    "section of {} bytes lies outside the file ({} bytes): truncated?",
                    s.stored_len,
                    bytes.len()
                ),
            ));
        }
        if s.raw_len > MAX_RAW_SECTION || (s.codec == CODEC_RAW && s.raw_len != s.stored_len) {
            return Err(Error::input(
                path,
                Some(&format!(
                    "section {}, entry at offset {at:#x}",
                    id_name(&id)
                )),
                format!("implausible section size {} bytes", s.raw_len),
            ));
        }
        if s.codec != CODEC_RAW && s.codec != CODEC_ZSTD {
            return Err(Error::input(
                path,
                Some(&format!(
                    "section {}, entry at offset {at:#x}",
                    id_name(&id)
                )),
                format!("unknown codec {}", s.codec),
            ));
        }
        sections.push(s);
    }
    Ok(sections)
}

impl<'a> Reader<'a> {
    /// Check the header in numbered steps: 1 magic, 2 version, 3 sizes, 4 header checksum,
    /// 5 section table bounds. Section payloads are checked when read.
    pub fn open(
        path: &'a Path,
        bytes: &'a [u8],
        magic: &[u8; 8],
        format_name: &str,
        version: u32,
        history: &str,
        fixed_bytes: usize,
    ) -> Result<Reader<'a>> {
        let err = |at: usize, why: String| {
            Error::input(path, Some(&format!("header, offset {at:#x}")), why)
        };
        // 1. Magic.
        if bytes.len() < 8 || &bytes[..8] != magic {
            let got: Vec<u8> = bytes.iter().take(8).copied().collect();
            return Err(err(
                0,
                format!(
                    "not a {format_name} file: expected magic {:?}, got {:?}",
                    String::from_utf8_lossy(magic),
                    String::from_utf8_lossy(&got)
                ),
            ));
        }
        if bytes.len() < PREAMBLE_BYTES {
            return Err(err(
                8,
                format!(
                    "truncated header: {} bytes, expected at least {PREAMBLE_BYTES}",
                    bytes.len()
                ),
            ));
        }
        // 2. Version.
        let found = u32_at(bytes, 8);
        if found != version {
            return Err(err(
                8,
                format!(
                    "{format_name} version {found} is not supported: this vtex reads version {version} ({history})"
                ),
            ));
        }
        // 3. Sizes.
        let header_bytes = u32_at(bytes, 12) as usize;
        let flags = u32_at(bytes, 16);
        let count = u32_at(bytes, 20);
        let fixed_len = u32_at(bytes, 24) as usize;
        if fixed_len != fixed_bytes {
            return Err(err(
                24,
                format!("fixed header is {fixed_len} bytes; expected {fixed_bytes}"),
            ));
        }
        if count > MAX_SECTIONS {
            return Err(err(
                20,
                format!("{count} sections; at most {MAX_SECTIONS} are allowed"),
            ));
        }
        let want =
            PREAMBLE_BYTES + fixed_len + SECTION_ENTRY_BYTES * count as usize + CHECKSUM_BYTES;
        if header_bytes != want {
            return Err(err(
                12,
                format!(
                    "header size {header_bytes} does not match {count} sections: expected {want}"
                ),
            ));
        }
        if bytes.len() < header_bytes {
            return Err(err(
                bytes.len(),
                format!(
                    "truncated header: the file has {} bytes, the header needs {header_bytes}",
                    bytes.len()
                ),
            ));
        }
        // 4. Header checksum.
        let sum_at = header_bytes - CHECKSUM_BYTES;
        // (Fuzz builds skip the checksums, so that mutations reach the fields behind them.)
        if !cfg!(fuzzing) && checksum(&bytes[..sum_at]) != bytes[sum_at..header_bytes] {
            return Err(err(
                sum_at,
                "header checksum mismatch: the header is corrupt".into(),
            ));
        }
        // 5. Section table.
        let sections = section_table(path, bytes, PREAMBLE_BYTES + fixed_len, count, header_bytes)?;
        Ok(Reader {
            path,
            bytes,
            version: found,
            flags,
            fixed: &bytes[PREAMBLE_BYTES..PREAMBLE_BYTES + fixed_len],
            sections,
        })
    }

    /// An error at a place inside the named section.
    pub fn section_error(&self, id: &[u8; 4], why: impl std::fmt::Display) -> Error {
        let off = self
            .sections
            .iter()
            .find(|s| &s.id == id)
            .map(|s| s.offset)
            .unwrap_or(0);
        Error::input(
            self.path,
            Some(&format!("section {}, offset {off:#x}", id_name(id))),
            why,
        )
    }

    /// The decompressed bytes of section `id`, checksum verified; an error if it is absent.
    pub fn section(&self, id: &[u8; 4]) -> Result<Vec<u8>> {
        self.section_within(id, MAX_RAW_SECTION)
    }

    /// `section`, refused before anything is decompressed when the table declares more than
    /// `max_raw` bytes: the size the file's own header implies for it. Decompression never
    /// goes past the declared size.
    pub fn section_within(&self, id: &[u8; 4], max_raw: u64) -> Result<Vec<u8>> {
        if let Some(s) = self.sections.iter().find(|s| &s.id == id)
            && s.raw_len > max_raw
        {
            return Err(self.section_error(
                id,
                format!(
                    "declares {} bytes; the header allows at most {max_raw}",
                    s.raw_len
                ),
            ));
        }
        let s = *self.sections.iter().find(|s| &s.id == id).ok_or_else(|| {
            Error::input(
                self.path,
                None,
                format!("section {} is missing", id_name(id)),
            )
        })?;
        let stored = &self.bytes[s.offset as usize..(s.offset + s.stored_len) as usize];
        if !cfg!(fuzzing) && checksum(stored) != s.checksum {
            return Err(self.section_error(id, "checksum mismatch: the section is corrupt"));
        }
        if s.codec == CODEC_RAW {
            return Ok(stored.to_vec());
        }
        // Stream-decode so memory follows the real data, never the declared size.
        let mut out = Vec::new();
        let decoder = zstd::stream::read::Decoder::new(stored)
            .map_err(|e| self.section_error(id, format!("zstd: {e}")))?;
        decoder
            .take(s.raw_len + 1)
            .read_to_end(&mut out)
            .map_err(|e| self.section_error(id, format!("zstd: {e}")))?;
        if out.len() as u64 != s.raw_len {
            return Err(self.section_error(
                id,
                format!(
                    "decompressed to {} bytes; the table says {}",
                    out.len(),
                    s.raw_len
                ),
            ));
        }
        Ok(out)
    }

    /// An f32 column section (`columns::put_f32`) of exactly `count x width` finite values;
    /// `what` names the records in messages ("leaves", "patches").
    pub fn f32_column(
        &self,
        id: &[u8; 4],
        count: usize,
        width: usize,
        what: &str,
    ) -> Result<Vec<f32>> {
        let raw = self.section_within(id, (count * width * 4) as u64)?;
        let v = super::columns::get_f32(&raw)
            .ok_or_else(|| self.section_error(id, "length is not a multiple of 4"))?;
        if v.len() != count * width {
            return Err(self.section_error(
                id,
                format!(
                    "{} values; expected {count} {what} x {width} = {}",
                    v.len(),
                    count * width
                ),
            ));
        }
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(self.section_error(id, format!("value {i} is not finite")));
        }
        Ok(v)
    }
}

pub fn id_name(id: &[u8; 4]) -> String {
    String::from_utf8_lossy(id).trim_end().to_string()
}
