//! Structure-aware mutation of model blobs: the checksums are recomputed, so a mutation
//! reaches the parser of the section it changed instead of stopping at a CRC.
//!
//! A blob is decoded leniently into its sections ([`RawBlob::decode`]); one or two actions
//! change it (a section's payload through the inner byte mutator, with its length kept or
//! not; a section removed, duplicated under another kind, moved, given another kind, element
//! type, alignment or flag; the rounding flag) and it is laid out again with
//! the host's `BlobWriter`, which writes every offset and CRC. One action in eight instead
//! writes an edge value into a header or table field of the laid-out blob and then
//! recomputes the checksums ([`fix_checksums`]), for the layout checks. Inputs that do not
//! decode as a blob get the inner mutator and fixed checksums.

use quadbev_core::fixed_point::Rounding;
use quadbev_core::model::crc::crc32;
use quadbev_core::model::format::{
    header_crc, read_u32, rounding_from_flags, write_u32, Entry, ENTRY_LEN, HEADER_LEN,
    MAX_SECTIONS,
};
use quadbev_core::model::{ElemType, SectionKind};
use quadbev_host::blob::BlobWriter;
use quadbev_rng::SplitMix64;

/// The byte-level mutator a blob mutation delegates to (libFuzzer's in the fuzz binaries,
/// [`RngMutator`] in the tests).
pub trait ByteMutator {
    /// Mutates `data` in place; its length may change, up to `max_len`.
    fn mutate(&mut self, data: &mut Vec<u8>, max_len: usize);
}

/// A seeded byte mutator: flips, edge values, inserts, deletes, copies (for tests and the
/// stable smoke run).
#[derive(Debug, Clone)]
pub struct RngMutator(pub SplitMix64);

impl RngMutator {
    fn below(&mut self, n: usize) -> usize {
        (self.0.next_u64() % n.max(1) as u64) as usize
    }
}

impl ByteMutator for RngMutator {
    fn mutate(&mut self, data: &mut Vec<u8>, max_len: usize) {
        let edits = 1 + self.below(4);
        for _ in 0..edits {
            let len = data.len();
            match self.below(7) {
                0 if len > 0 => {
                    let i = self.below(len);
                    data[i] ^= 1 << self.below(8);
                }
                1 if len > 0 => {
                    let i = self.below(len);
                    data[i] = [0, 1, 0x7f, 0x80, 0xff][self.below(5)];
                }
                2 if len >= 4 => {
                    let i = self.below(len - 3);
                    let v: u32 =
                        [0, 1, 0xffff_ffff, 0x8000_0000, 0x7fff_ffff, 0x1_0000][self.below(6)];
                    data[i..i + 4].copy_from_slice(&v.to_le_bytes());
                }
                3 if len < max_len => {
                    let i = self.below(len + 1);
                    let n = (1 + self.below(8)).min(max_len - len);
                    let b = self.0.next_u64() as u8;
                    data.splice(i..i, core::iter::repeat_n(b, n));
                }
                4 if len > 0 => {
                    let i = self.below(len);
                    let n = (1 + self.below(8)).min(len - i);
                    data.drain(i..i + n);
                }
                5 if len > 1 => {
                    let (a, b) = (self.below(len), self.below(len));
                    let n = (1 + self.below(16)).min(len - a).min(len - b);
                    data.copy_within(a..a + n, b);
                }
                _ if len > 0 => {
                    let i = self.below(len);
                    data[i] = self.0.next_u64() as u8;
                }
                _ => data.push(self.0.next_u64() as u8),
            }
        }
    }
}

/// One section of a decoded blob.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawSection {
    /// Raw kind.
    pub kind: u32,
    /// Flags.
    pub flags: u32,
    /// Element type.
    pub elem: ElemType,
    /// Payload alignment.
    pub align: usize,
    /// Payload.
    pub payload: Vec<u8>,
}

/// A blob as its sections, for mutation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawBlob {
    /// Rounding mode of the header.
    pub rounding: Rounding,
    /// Sections in table order.
    pub sections: Vec<RawSection>,
}

impl RawBlob {
    /// Decodes the header fields and every table entry whose payload lies in `bytes`, with no
    /// checksum checked; `None` when the header or table cannot be read.
    pub fn decode(bytes: &[u8]) -> Option<Self> {
        let rounding = rounding_from_flags(read_u32(bytes, 16)?).unwrap_or(Rounding::Double);
        let count = read_u32(bytes, 28)? as usize;
        let table = read_u32(bytes, 32)? as usize;
        let entry_len = read_u32(bytes, 36)? as usize;
        if count > MAX_SECTIONS || entry_len < ENTRY_LEN {
            return None;
        }
        let mut sections = Vec::with_capacity(count);
        for i in 0..count {
            let at = i.checked_mul(entry_len)?.checked_add(table)?;
            let e = Entry::decode(bytes.get(at..)?)?;
            let start = e.offset as usize;
            let payload = bytes.get(start..start.checked_add(e.length as usize)?)?;
            sections.push(RawSection {
                kind: e.kind,
                flags: e.flags,
                elem: ElemType::from_u32(e.elem).unwrap_or(ElemType::Bytes),
                align: (e.align as usize).clamp(1, 64),
                payload: payload.to_vec(),
            });
        }
        Some(Self { rounding, sections })
    }

    /// Lays the sections out into a fresh blob (every CRC written) with the host's writer;
    /// `None` when the layout refuses them (a duplicate kind, a length that is not a multiple
    /// of the element size).
    pub fn encode(&self) -> Option<Vec<u8>> {
        let mut w = BlobWriter::new(self.rounding);
        for s in &self.sections {
            w.add_raw(s.kind, s.flags, s.elem, s.align, s.payload.clone());
        }
        w.finish().ok()
    }
}

/// Recomputes, where they lie in `bytes`, each table entry's payload CRC, the table CRC and
/// the header CRC, in that order (the header CRC covers the table CRC field).
pub fn fix_checksums(bytes: &mut [u8]) {
    let (Some(header_len), Some(count), Some(table), Some(entry_len)) = (
        read_u32(bytes, 8),
        read_u32(bytes, 28),
        read_u32(bytes, 32),
        read_u32(bytes, 36),
    ) else {
        return;
    };
    let (count, table, entry_len) = (
        (count as usize).min(MAX_SECTIONS),
        table as usize,
        entry_len as usize,
    );
    for i in 0..count {
        let Some(at) = i.checked_mul(entry_len).and_then(|o| o.checked_add(table)) else {
            break;
        };
        let (Some(off), Some(len)) = (read_u32(bytes, at + 8), read_u32(bytes, at + 12)) else {
            break;
        };
        let (off, len) = (off as usize, len as usize);
        if let Some(p) = off.checked_add(len).and_then(|end| bytes.get(off..end)) {
            let c = crc32(p);
            let _ = write_u32(bytes, at + 20, c);
        }
    }
    if let Some(t) = count
        .checked_mul(entry_len)
        .and_then(|n| n.checked_add(table))
        .and_then(|end| bytes.get(table..end))
    {
        let c = crc32(t);
        let _ = write_u32(bytes, 40, c);
    }
    let header_len = (header_len as usize).max(16);
    if let Some(h) = bytes.get(..header_len) {
        let c = header_crc(h);
        let _ = write_u32(bytes, 12, c);
    }
}

/// The kinds a mutation renames a section to: every known kind and two unknown ones.
const KINDS: [u32; 15] = [
    SectionKind::Graph as u32,
    SectionKind::Tensors as u32,
    SectionKind::MemoryPlan as u32,
    SectionKind::Weights as u32,
    SectionKind::Biases as u32,
    SectionKind::QuantParams as u32,
    SectionKind::Luts as u32,
    SectionKind::Resample as u32,
    SectionKind::BevPoolTables as u32,
    SectionKind::Meta as u32,
    SectionKind::Rig as u32,
    SectionKind::Heads as u32,
    SectionKind::Names as u32,
    14,
    0xffff_fff0,
];

const ELEMS: [ElemType; 7] = [
    ElemType::Bytes,
    ElemType::I8,
    ElemType::U8,
    ElemType::I16,
    ElemType::U16,
    ElemType::I32,
    ElemType::U32,
];

fn below(rng: &mut SplitMix64, n: usize) -> usize {
    (rng.next_u64() % n.max(1) as u64) as usize
}

/// One action on the sections; `false` when it did not apply.
fn act(b: &mut RawBlob, rng: &mut SplitMix64, inner: &mut dyn ByteMutator, max: usize) -> bool {
    let n = b.sections.len();
    if n == 0 {
        return false;
    }
    let i = below(rng, n);
    match below(rng, 16) {
        0..=8 => {
            let s = &mut b.sections[i];
            let keep = below(rng, 2) == 0;
            let before = s.payload.len();
            let room = max.saturating_sub(before).saturating_add(before);
            inner.mutate(&mut s.payload, if keep { before } else { room });
            if keep {
                s.payload.resize(before, 0);
            }
            let unit = s.elem.size();
            let whole = s.payload.len() / unit * unit;
            s.payload.truncate(whole);
        }
        9 => {
            b.sections.remove(i);
        }
        10 => {
            let mut s = b.sections[i].clone();
            s.kind = KINDS[below(rng, KINDS.len())];
            b.sections.insert(below(rng, n + 1), s);
        }
        11 => {
            let j = below(rng, n);
            b.sections.swap(i, j);
        }
        12 => b.sections[i].kind = KINDS[below(rng, KINDS.len())],
        13 => {
            let s = &mut b.sections[i];
            s.elem = ELEMS[below(rng, ELEMS.len())];
            s.align = (1usize << below(rng, 7)).max(s.elem.size());
            let unit = s.elem.size();
            let whole = s.payload.len() / unit * unit;
            s.payload.truncate(whole);
        }
        14 => b.sections[i].flags ^= 1,
        _ => {
            b.rounding = match b.rounding {
                Rounding::Double => Rounding::Single,
                Rounding::Single => Rounding::Double,
            }
        }
    }
    true
}

/// Writes an edge value into one header or table field of `bytes`, then fixes the checksums.
fn poke_field(bytes: &mut [u8], rng: &mut SplitMix64) {
    let count = read_u32(bytes, 28).unwrap_or(0) as usize;
    let table_words = count.min(MAX_SECTIONS) * ENTRY_LEN / 4;
    let header_words = HEADER_LEN / 4;
    let w = below(rng, header_words + table_words);
    let at = if w < header_words {
        w * 4
    } else {
        read_u32(bytes, 32).unwrap_or(64) as usize + (w - header_words) * 4
    };
    let old = read_u32(bytes, at).unwrap_or(0);
    let v = match below(rng, 8) {
        0 => 0,
        1 => 1,
        2 => u32::MAX,
        3 => old.wrapping_add(1),
        4 => old.wrapping_sub(1),
        5 => old.wrapping_add(16),
        6 => 1 << below(rng, 32),
        _ => rng.next_u64() as u32,
    };
    let _ = write_u32(bytes, at, v);
    fix_checksums(bytes);
}

/// Mutates blob `data` (module doc) into a new input of at most `max_len` bytes; `seed`
/// chooses the actions.
pub fn mutate(data: &[u8], max_len: usize, seed: u64, inner: &mut dyn ByteMutator) -> Vec<u8> {
    let mut rng = SplitMix64::new(seed);
    let raw_fallback = |inner: &mut dyn ByteMutator| {
        let mut v = data.to_vec();
        inner.mutate(&mut v, max_len);
        fix_checksums(&mut v);
        v
    };
    let Some(mut b) = RawBlob::decode(data) else {
        return raw_fallback(inner);
    };
    let poke = below(&mut rng, 8) == 0;
    if !poke {
        let actions = 1 + below(&mut rng, 2);
        for _ in 0..actions {
            act(&mut b, &mut rng, inner, max_len);
        }
    }
    match b.encode() {
        Some(mut out) if out.len() <= max_len => {
            if poke {
                poke_field(&mut out, &mut rng);
            }
            out
        }
        _ => raw_fallback(inner),
    }
}

/// libFuzzer's own byte mutator (feature `libfuzzer`), for the payloads.
#[cfg(feature = "libfuzzer")]
#[derive(Debug, Clone, Copy, Default)]
pub struct LibFuzzer;

#[cfg(feature = "libfuzzer")]
impl ByteMutator for LibFuzzer {
    fn mutate(&mut self, data: &mut Vec<u8>, max_len: usize) {
        // libFuzzer's mutator needs room for at least one byte.
        let cap = max_len.max(data.len());
        if cap == 0 {
            return;
        }
        let size = data.len();
        data.resize(cap, 0);
        let n = libfuzzer_sys::fuzzer_mutate(data, size, cap);
        data.truncate(n);
    }
}

/// The body of a blob target's `fuzz_mutator!` (feature `libfuzzer`): [`mutate`] of
/// `data[..size]` with libFuzzer's byte mutator, written back into `data`; the new size.
#[cfg(feature = "libfuzzer")]
pub fn libfuzzer_mutate(data: &mut [u8], size: usize, max_size: usize, seed: u32) -> usize {
    let input = data.get(..size).unwrap_or(data).to_vec();
    let out = mutate(&input, max_size, u64::from(seed), &mut LibFuzzer);
    let n = out.len().min(max_size).min(data.len());
    data[..n].copy_from_slice(&out[..n]);
    n
}
