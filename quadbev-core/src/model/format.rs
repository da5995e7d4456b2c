//! The model blob layout, byte by byte. Every multi-byte field is little endian; offsets are
//! from the blob's first byte.
//!
//! # Blob
//!
//! ```text
//! [0, header_len)                    header (64 bytes in format 1.0)
//! [header_len, table_offset)         zero padding
//! [table_offset, table_end)          section table: section_count entries of entry_len bytes
//! then, in table order               each section's payload at an offset that is a multiple of
//!                                    its alignment, zero padding between payloads
//! up to total_len                    zero padding
//! ```
//!
//! Sections follow the table and are listed in ascending offset order; no two share a byte.
//! Every byte of a valid blob is covered by a check: the header by its CRC, the table by the
//! table CRC held in the header, each payload by its CRC in the table, every other byte by the
//! rule that padding is zero. So any single corrupted byte is an error on load.
//!
//! # Header (64 bytes, format 1.0)
//!
//! | offset | size | field | rule on load |
//! |---|---|---|---|
//! | 0  | 4 | magic `b"QBEV"` | else [`Error::BlobBadMagic`](crate::Error::BlobBadMagic) |
//! | 4  | 2 | major version, u16 = [`VERSION_MAJOR`] | else [`Error::BlobVersion`](crate::Error::BlobVersion) |
//! | 6  | 2 | minor version, u16 | any value accepted (see below) |
//! | 8  | 4 | header_len, u32 | `>= 64`, multiple of 4, within the buffer |
//! | 12 | 4 | header CRC-32 of bytes `[0, header_len)` with this field read as zero | must match |
//! | 16 | 4 | flags, u32: bits 0-1 rounding (0 = [`Rounding::Double`], 1 = [`Rounding::Single`]) | other values and other bits: error |
//! | 20 | 4 | blob_align, u32: alignment of the blob's first byte | power of two in `[16, 64]`, `>=` every section's |
//! | 24 | 4 | total_len, u32: bytes of the blob | `<=` the buffer (`==` unless trailing bytes are allowed) |
//! | 28 | 4 | section_count, u32 | `<=` [`MAX_SECTIONS`] |
//! | 32 | 4 | table_offset, u32 | `>= header_len`, multiple of 4 |
//! | 36 | 4 | entry_len, u32: bytes per table entry | `>= 32`, multiple of 4 |
//! | 40 | 4 | table CRC-32 of bytes `[table_offset, table_end)` | must match |
//! | 44 | 20 | reserved | zero |
//!
//! # Section table entry (32 bytes, format 1.0)
//!
//! | offset | size | field | rule on load |
//! |---|---|---|---|
//! | 0  | 4 | kind, u32 ([`SectionKind`]) | non-zero; unique in the blob |
//! | 4  | 4 | flags, u32: bit 0 [`SECTION_CRITICAL`] | other bits zero |
//! | 8  | 4 | offset, u32 | multiple of align, `>=` the end of the table and of the previous section |
//! | 12 | 4 | length, u32 | `offset + length <= total_len` (checked), multiple of the element size |
//! | 16 | 4 | align, u32 | power of two, `>=` the element size, `<= blob_align` |
//! | 20 | 4 | CRC-32 of the payload | must match |
//! | 24 | 4 | element type, u32 ([`ElemType`]) | known value |
//! | 28 | 4 | reserved | zero |
//!
//! # Versions and unknown kinds
//!
//! A reader accepts exactly its major version and any minor version. A minor version may only
//! add what an older reader can ignore: a longer header (`header_len > 64`) or longer entries
//! (`entry_len > 32`), whose extra bytes are covered by the CRCs and otherwise ignored, and new
//! section kinds. A section of a kind the reader does not know is skipped (still bounds-,
//! alignment- and CRC-checked, and reachable by its raw kind) unless its [`SECTION_CRITICAL`]
//! flag is set, in which case the blob is rejected: the writer decides whether an old reader
//! may run a model without that section. Every other change is a new major version.
//!
//! Blobs are at most `u32::MAX` bytes (4 GiB).

use crate::error::{Error, Result};
use crate::fixed_point::Rounding;

/// The four magic bytes every blob starts with.
pub const MAGIC: [u8; 4] = *b"QBEV";
/// The major format version this reader reads and this writer writes.
pub const VERSION_MAJOR: u16 = 1;
/// The minor format version this writer writes.
pub const VERSION_MINOR: u16 = 0;
/// Bytes of the header in format 1.0 (the least a reader accepts).
pub const HEADER_LEN: usize = 64;
/// Bytes of a section table entry in format 1.0 (the least a reader accepts).
pub const ENTRY_LEN: usize = 32;
/// The least alignment of a blob's first byte (a blob may declare more, up to
/// [`MAX_BLOB_ALIGN`]). Declare the buffer holding a blob with `#[repr(align(16))]` or more.
pub const MIN_BLOB_ALIGN: usize = 16;
/// The largest alignment a blob or section may declare (a cache line).
pub const MAX_BLOB_ALIGN: usize = 64;
/// Most sections in one blob (keeps the duplicate check cheap on a crafted table).
pub const MAX_SECTIONS: usize = 256;
/// Section flag: a reader that does not know the section's kind must reject the blob.
pub const SECTION_CRITICAL: u32 = 1;

/// Header flag bits holding the rounding mode.
const FLAG_ROUNDING_MASK: u32 = 0b11;

/// What a section holds. Values are stable: they are the `kind` field of the table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
#[repr(u32)]
pub enum SectionKind {
    /// Model metadata: preset name, build information.
    Meta = 1,
    /// The camera rig the model (and its BEV-pool tables) was built for.
    Rig = 2,
    /// The op graph and schedule.
    Graph = 3,
    /// Tensor descriptors (shapes, quantization of activations).
    Tensors = 4,
    /// Int8 weights of every layer.
    Weights = 5,
    /// Int32 biases of every layer.
    Biases = 6,
    /// Requantization parameters (Q31 multipliers and shifts), zero points, clamps.
    QuantParams = 7,
    /// 256-entry lookup tables of unary functions.
    Luts = 8,
    /// BEVPoolV2 index tables (ranks and intervals).
    BevPoolTables = 9,
    /// The arena plan (see [`crate::model::plan`]).
    MemoryPlan = 10,
    /// Resample weights and grids (BEV resampling to the heads' grids, temporal warp).
    Resample = 11,
    /// Tensor and op names, for debugging and validation reports.
    Names = 12,
    /// The role of every graph output and each head's decoder settings (see
    /// [`crate::model::heads`]).
    Heads = 13,
}

impl SectionKind {
    /// Every kind this reader knows, in value order.
    pub const ALL: [SectionKind; 13] = [
        SectionKind::Meta,
        SectionKind::Rig,
        SectionKind::Graph,
        SectionKind::Tensors,
        SectionKind::Weights,
        SectionKind::Biases,
        SectionKind::QuantParams,
        SectionKind::Luts,
        SectionKind::BevPoolTables,
        SectionKind::MemoryPlan,
        SectionKind::Resample,
        SectionKind::Names,
        SectionKind::Heads,
    ];

    /// The stable numeric value.
    pub const fn value(self) -> u32 {
        self as u32
    }

    /// The kind with value `v`, if this reader knows it.
    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.iter().copied().find(|k| k.value() == v)
    }

    /// A short name.
    pub const fn name(self) -> &'static str {
        match self {
            SectionKind::Meta => "meta",
            SectionKind::Rig => "rig",
            SectionKind::Graph => "graph",
            SectionKind::Tensors => "tensors",
            SectionKind::Weights => "weights",
            SectionKind::Biases => "biases",
            SectionKind::QuantParams => "quant-params",
            SectionKind::Luts => "luts",
            SectionKind::BevPoolTables => "bev-pool-tables",
            SectionKind::MemoryPlan => "memory-plan",
            SectionKind::Resample => "resample",
            SectionKind::Names => "names",
            SectionKind::Heads => "heads",
        }
    }
}

/// The name of raw kind `v`, `"unknown"` for a kind this reader does not know.
pub fn kind_name(v: u32) -> &'static str {
    SectionKind::from_u32(v).map_or("unknown", SectionKind::name)
}

/// The element type of a section's payload; typed views check it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u32)]
pub enum ElemType {
    /// Structured bytes (the section defines its own layout).
    Bytes = 0,
    /// `i8`.
    I8 = 1,
    /// `u8`.
    U8 = 2,
    /// `i16`, little endian.
    I16 = 3,
    /// `u16`, little endian.
    U16 = 4,
    /// `i32`, little endian.
    I32 = 5,
    /// `u32`, little endian.
    U32 = 6,
}

impl ElemType {
    /// The element type with value `v`.
    pub const fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => ElemType::Bytes,
            1 => ElemType::I8,
            2 => ElemType::U8,
            3 => ElemType::I16,
            4 => ElemType::U16,
            5 => ElemType::I32,
            6 => ElemType::U32,
            _ => return None,
        })
    }

    /// Bytes per element (1 for [`ElemType::Bytes`]); always a power of two.
    pub const fn size(self) -> usize {
        match self {
            ElemType::Bytes | ElemType::I8 | ElemType::U8 => 1,
            ElemType::I16 | ElemType::U16 => 2,
            ElemType::I32 | ElemType::U32 => 4,
        }
    }
}

/// The header fields (see the module table).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Header {
    /// Major version.
    pub major: u16,
    /// Minor version.
    pub minor: u16,
    /// Header bytes.
    pub header_len: u32,
    /// Header CRC as stored.
    pub header_crc: u32,
    /// Flags (rounding in bits 0-1).
    pub flags: u32,
    /// Alignment of the blob's first byte.
    pub blob_align: u32,
    /// Blob bytes.
    pub total_len: u32,
    /// Entries in the table.
    pub section_count: u32,
    /// Offset of the table.
    pub table_offset: u32,
    /// Bytes per table entry.
    pub entry_len: u32,
    /// CRC of the table.
    pub table_crc: u32,
}

/// Reads a little-endian `u32` at `at`, `None` when out of bounds.
#[inline]
pub fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
    let end = at.checked_add(4)?;
    let b = bytes.get(at..end)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

/// Reads a little-endian `u16` at `at`, `None` when out of bounds.
#[inline]
pub fn read_u16(bytes: &[u8], at: usize) -> Option<u16> {
    let end = at.checked_add(2)?;
    let b = bytes.get(at..end)?;
    Some(u16::from_le_bytes([b[0], b[1]]))
}

/// Writes `v` little endian at `at`, `None` when out of bounds.
#[inline]
pub fn write_u32(bytes: &mut [u8], at: usize, v: u32) -> Option<()> {
    let end = at.checked_add(4)?;
    bytes.get_mut(at..end)?.copy_from_slice(&v.to_le_bytes());
    Some(())
}

fn write_u16(bytes: &mut [u8], at: usize, v: u16) -> Option<()> {
    let end = at.checked_add(2)?;
    bytes.get_mut(at..end)?.copy_from_slice(&v.to_le_bytes());
    Some(())
}

/// The rounding mode encoded in header flags.
pub fn rounding_from_flags(flags: u32) -> Result<Rounding> {
    if flags & !FLAG_ROUNDING_MASK != 0 {
        return Err(Error::BlobLayout("unknown header flag bits"));
    }
    match flags & FLAG_ROUNDING_MASK {
        0 => Ok(Rounding::Double),
        1 => Ok(Rounding::Single),
        _ => Err(Error::BlobLayout("unknown rounding mode")),
    }
}

/// Header flags for a rounding mode.
pub const fn flags_for(rounding: Rounding) -> u32 {
    match rounding {
        Rounding::Double => 0,
        Rounding::Single => 1,
    }
}

impl Header {
    /// Decodes the fixed 64 bytes of a header (no field is checked here but the length).
    pub fn decode(bytes: &[u8]) -> Result<Self> {
        if bytes.len() < HEADER_LEN {
            return Err(Error::BlobTruncated {
                needed: HEADER_LEN,
                len: bytes.len(),
            });
        }
        let u = |at| read_u32(bytes, at).unwrap_or(0);
        Ok(Self {
            major: read_u16(bytes, 4).unwrap_or(0),
            minor: read_u16(bytes, 6).unwrap_or(0),
            header_len: u(8),
            header_crc: u(12),
            flags: u(16),
            blob_align: u(20),
            total_len: u(24),
            section_count: u(28),
            table_offset: u(32),
            entry_len: u(36),
            table_crc: u(40),
        })
    }

    /// Encodes the header into `out[..64]` (magic included, reserved bytes zeroed, the header
    /// CRC field as stored in `self`).
    pub fn encode(&self, out: &mut [u8]) -> Result<()> {
        let len = out.len();
        let out = out.get_mut(..HEADER_LEN).ok_or(Error::BlobTruncated {
            needed: HEADER_LEN,
            len,
        })?;
        out.fill(0);
        out[..4].copy_from_slice(&MAGIC);
        let fields = [
            (8, self.header_len),
            (12, self.header_crc),
            (16, self.flags),
            (20, self.blob_align),
            (24, self.total_len),
            (28, self.section_count),
            (32, self.table_offset),
            (36, self.entry_len),
            (40, self.table_crc),
        ];
        let ok = write_u16(out, 4, self.major).is_some()
            && write_u16(out, 6, self.minor).is_some()
            && fields
                .iter()
                .all(|&(at, v)| write_u32(out, at, v).is_some());
        if ok {
            Ok(())
        } else {
            Err(Error::SizeOverflow("blob header"))
        }
    }
}

/// CRC-32 of a header: bytes `[0, header_len)` with the CRC field (bytes 12..16) read as zero.
/// `header` must hold at least 16 bytes.
pub fn header_crc(header: &[u8]) -> u32 {
    let mut c = super::crc::Crc32::new();
    c.update(header.get(..12).unwrap_or(&[]));
    c.update_zeros(4);
    c.update(header.get(16..).unwrap_or(&[]));
    c.finish()
}

/// One section table entry (see the module table).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Entry {
    /// Raw kind.
    pub kind: u32,
    /// Flags ([`SECTION_CRITICAL`]).
    pub flags: u32,
    /// Offset of the payload.
    pub offset: u32,
    /// Bytes of the payload.
    pub length: u32,
    /// Alignment of the payload's offset.
    pub align: u32,
    /// CRC-32 of the payload.
    pub crc: u32,
    /// Raw element type.
    pub elem: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl Entry {
    /// Decodes an entry from its first 32 bytes, `None` when fewer are given.
    pub fn decode(bytes: &[u8]) -> Option<Self> {
        Some(Self {
            kind: read_u32(bytes, 0)?,
            flags: read_u32(bytes, 4)?,
            offset: read_u32(bytes, 8)?,
            length: read_u32(bytes, 12)?,
            align: read_u32(bytes, 16)?,
            crc: read_u32(bytes, 20)?,
            elem: read_u32(bytes, 24)?,
            reserved: read_u32(bytes, 28)?,
        })
    }

    /// Encodes the entry into `out[..32]`.
    pub fn encode(&self, out: &mut [u8]) -> Result<()> {
        let fields = [
            self.kind,
            self.flags,
            self.offset,
            self.length,
            self.align,
            self.crc,
            self.elem,
            self.reserved,
        ];
        for (i, v) in fields.iter().enumerate() {
            write_u32(out, i * 4, *v).ok_or(Error::SizeOverflow("blob table entry"))?;
        }
        Ok(())
    }
}

/// `v` rounded up to a multiple of `align` (a power of two), checked.
pub fn align_up(v: usize, align: usize) -> Option<usize> {
    let mask = align.checked_sub(1)?;
    v.checked_add(mask).map(|x| x & !mask)
}
