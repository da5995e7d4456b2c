//! Loading a blob: every check of [`format`](super::format), then zero-copy access.

use super::crc::crc32;
use super::format::{
    header_crc, kind_name, rounding_from_flags, ElemType, Entry, Header, SectionKind, ENTRY_LEN,
    HEADER_LEN, MAGIC, MAX_BLOB_ALIGN, MAX_SECTIONS, MIN_BLOB_ALIGN, SECTION_CRITICAL,
    VERSION_MAJOR,
};
use super::view::{as_i8, LeElem, LeSlice};
use crate::error::{Error, Result};
use crate::fixed_point::Rounding;

/// The sections [`Blob::parse`] requires. The executor passes its own, longer list to
/// [`Blob::parse_with`] once the graph sections are defined.
pub const REQUIRED_KINDS: &[SectionKind] = &[SectionKind::MemoryPlan];

/// How [`Blob::parse_with`] loads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoadOptions<'r> {
    /// Kinds that must be present.
    pub required: &'r [SectionKind],
    /// Accept a buffer longer than the blob (a flash partition larger than the model); the
    /// bytes past `total_len` are ignored. When false the lengths must be equal.
    pub allow_trailing: bool,
}

impl Default for LoadOptions<'_> {
    fn default() -> Self {
        Self {
            required: REQUIRED_KINDS,
            allow_trailing: false,
        }
    }
}

/// A loaded, fully checked blob borrowing its bytes.
#[derive(Debug, Clone, Copy)]
pub struct Blob<'a> {
    bytes: &'a [u8],
    header: Header,
    rounding: Rounding,
}

/// One section of a loaded blob.
#[derive(Debug, Clone, Copy)]
pub struct Section<'a> {
    kind: u32,
    flags: u32,
    align: usize,
    elem: ElemType,
    bytes: &'a [u8],
}

fn to_usize(v: u32) -> Result<usize> {
    usize::try_from(v).map_err(|_| Error::SizeOverflow("blob field exceeds usize"))
}

fn all_zero(bytes: &[u8]) -> bool {
    bytes.iter().all(|&b| b == 0)
}

impl<'a> Blob<'a> {
    /// Loads `bytes` with the default options: the buffer is exactly the blob, and the kinds
    /// in [`REQUIRED_KINDS`] must be present.
    pub fn parse(bytes: &'a [u8]) -> Result<Self> {
        Self::parse_with(bytes, &LoadOptions::default())
    }

    /// Loads `bytes`, checking, in this order: length of the fixed header, alignment of the
    /// start to [`MIN_BLOB_ALIGN`], magic, major version, header length, header CRC, flags and
    /// reserved bytes, the declared alignment (start address and range), the total length,
    /// the table (bounds, entry length, CRC), then each entry (kind, flags, element type,
    /// alignment, bounds with checked arithmetic, ascending order without overlap, zero
    /// padding, unknown critical kinds, duplicates, payload CRC), the trailing padding, and
    /// finally the required kinds. The first failure is returned.
    pub fn parse_with(bytes: &'a [u8], options: &LoadOptions<'_>) -> Result<Self> {
        let header = Header::decode(bytes)?;
        if !(bytes.as_ptr() as usize).is_multiple_of(MIN_BLOB_ALIGN) {
            return Err(Error::BlobMisaligned {
                required: MIN_BLOB_ALIGN,
            });
        }
        if bytes[..4] != MAGIC {
            return Err(Error::BlobBadMagic);
        }
        if header.major != VERSION_MAJOR {
            return Err(Error::BlobVersion {
                found: header.major,
                supported: VERSION_MAJOR,
            });
        }
        let header_len = to_usize(header.header_len)?;
        if header_len < HEADER_LEN || !header_len.is_multiple_of(4) {
            return Err(Error::BlobLayout(
                "header length below 64 or not a multiple of 4",
            ));
        }
        let head = bytes.get(..header_len).ok_or(Error::BlobTruncated {
            needed: header_len,
            len: bytes.len(),
        })?;
        if header_crc(head) != header.header_crc {
            return Err(Error::BlobChecksum {
                what: "header",
                section_kind: 0,
            });
        }
        let rounding = rounding_from_flags(header.flags)?;
        if !all_zero(&head[44..HEADER_LEN]) {
            return Err(Error::BlobLayout("reserved header bytes not zero"));
        }
        let blob_align = to_usize(header.blob_align)?;
        if !blob_align.is_power_of_two() || !(MIN_BLOB_ALIGN..=MAX_BLOB_ALIGN).contains(&blob_align)
        {
            return Err(Error::BlobLayout(
                "declared alignment not a power of two in [16, 64]",
            ));
        }
        if !(bytes.as_ptr() as usize).is_multiple_of(blob_align) {
            return Err(Error::BlobMisaligned {
                required: blob_align,
            });
        }
        let total_len = to_usize(header.total_len)?;
        if total_len > bytes.len() {
            return Err(Error::BlobTruncated {
                needed: total_len,
                len: bytes.len(),
            });
        }
        if total_len < bytes.len() && !options.allow_trailing {
            return Err(Error::BlobLayout("bytes past the declared blob length"));
        }
        if total_len < header_len {
            return Err(Error::BlobLayout("declared length shorter than the header"));
        }
        let blob = &bytes[..total_len];

        // The table.
        let count = to_usize(header.section_count)?;
        if count > MAX_SECTIONS {
            return Err(Error::BlobLayout("more than 256 sections"));
        }
        let entry_len = to_usize(header.entry_len)?;
        if entry_len < ENTRY_LEN || !entry_len.is_multiple_of(4) {
            return Err(Error::BlobLayout(
                "table entry length below 32 or not a multiple of 4",
            ));
        }
        let table_offset = to_usize(header.table_offset)?;
        if table_offset < header_len || !table_offset.is_multiple_of(4) {
            return Err(Error::BlobLayout(
                "section table overlaps the header or is misaligned",
            ));
        }
        let table_end = count
            .checked_mul(entry_len)
            .and_then(|n| n.checked_add(table_offset))
            .filter(|&end| end <= total_len)
            .ok_or(Error::BlobLayout("section table out of bounds"))?;
        let table = &blob[table_offset..table_end];
        if crc32(table) != header.table_crc {
            return Err(Error::BlobChecksum {
                what: "section table",
                section_kind: 0,
            });
        }
        if !all_zero(&blob[header_len..table_offset]) {
            return Err(Error::BlobLayout(
                "padding between header and table not zero",
            ));
        }

        // The entries.
        let mut prev_end = table_end;
        for i in 0..count {
            let e = entry_at(table, entry_len, i).ok_or(Error::BlobLayout("table entry"))?;
            let section = check_entry(&e, blob_align, prev_end, blob)?;
            if !all_zero(&blob[prev_end..to_usize(e.offset)?]) {
                return Err(Error::BlobLayout("padding before a section not zero"));
            }
            for j in 0..i {
                let other =
                    entry_at(table, entry_len, j).ok_or(Error::BlobLayout("table entry"))?;
                if other.kind == e.kind {
                    return Err(Error::BlobSection {
                        kind: e.kind,
                        what: "duplicate section kind",
                    });
                }
            }
            if crc32(section) != e.crc {
                return Err(Error::BlobChecksum {
                    what: "section",
                    section_kind: e.kind,
                });
            }
            prev_end = to_usize(e.offset)? + section.len();
        }
        if !all_zero(&blob[prev_end..]) {
            return Err(Error::BlobLayout("padding after the last section not zero"));
        }

        let loaded = Blob {
            bytes: blob,
            header,
            rounding,
        };
        for &kind in options.required {
            if loaded.get(kind).is_none() {
                return Err(Error::BlobMissingSection { kind: kind.value() });
            }
        }
        Ok(loaded)
    }

    /// The header fields.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The rounding mode every requantization of this model uses.
    pub fn rounding(&self) -> Rounding {
        self.rounding
    }

    /// The blob's bytes (exactly `total_len` of them).
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// Alignment the blob's first byte has (and a copy of it must have).
    pub fn align(&self) -> usize {
        self.header.blob_align as usize
    }

    /// Every section in table (= offset) order, unknown kinds included.
    pub fn sections(&self) -> impl Iterator<Item = Section<'a>> + 'a {
        let count = self.header.section_count as usize;
        let blob = *self;
        (0..count).filter_map(move |i| blob.section_at(i))
    }

    fn section_at(&self, i: usize) -> Option<Section<'a>> {
        let table_offset = usize::try_from(self.header.table_offset).ok()?;
        let entry_len = usize::try_from(self.header.entry_len).ok()?;
        let table = self.bytes.get(table_offset..)?;
        let e = entry_at(table, entry_len, i)?;
        let start = usize::try_from(e.offset).ok()?;
        let end = start.checked_add(usize::try_from(e.length).ok()?)?;
        Some(Section {
            kind: e.kind,
            flags: e.flags,
            align: usize::try_from(e.align).ok()?,
            elem: ElemType::from_u32(e.elem)?,
            bytes: self.bytes.get(start..end)?,
        })
    }

    /// The section of raw kind `kind` (known to this reader or not).
    pub fn get_raw(&self, kind: u32) -> Option<Section<'a>> {
        self.sections().find(|s| s.kind == kind)
    }

    /// The section of kind `kind`.
    pub fn get(&self, kind: SectionKind) -> Option<Section<'a>> {
        self.get_raw(kind.value())
    }

    /// The payload of the section of kind `kind`.
    pub fn section(&self, kind: SectionKind) -> Option<&'a [u8]> {
        self.get(kind).map(|s| s.bytes)
    }

    /// The section of kind `kind`, or [`Error::BlobMissingSection`].
    pub fn require(&self, kind: SectionKind) -> Result<Section<'a>> {
        self.get(kind)
            .ok_or(Error::BlobMissingSection { kind: kind.value() })
    }
}

fn entry_at(table: &[u8], entry_len: usize, i: usize) -> Option<Entry> {
    let start = i.checked_mul(entry_len)?;
    let end = start.checked_add(entry_len)?;
    Entry::decode(table.get(start..end)?)
}

/// Checks one entry's fields and bounds; returns its payload.
fn check_entry<'b>(
    e: &Entry,
    blob_align: usize,
    prev_end: usize,
    blob: &'b [u8],
) -> Result<&'b [u8]> {
    let bad = |what| Error::BlobSection { kind: e.kind, what };
    if e.kind == 0 {
        return Err(bad("kind 0 is reserved"));
    }
    if e.flags & !SECTION_CRITICAL != 0 {
        return Err(bad("unknown section flag bits"));
    }
    if e.reserved != 0 {
        return Err(bad("reserved entry field not zero"));
    }
    if SectionKind::from_u32(e.kind).is_none() && e.flags & SECTION_CRITICAL != 0 {
        return Err(bad("critical section of a kind this reader does not know"));
    }
    let elem = ElemType::from_u32(e.elem).ok_or(bad("unknown element type"))?;
    let align = to_usize(e.align)?;
    if !align.is_power_of_two() || align > blob_align {
        return Err(bad("alignment not a power of two up to the blob's"));
    }
    if align < elem.size() {
        return Err(bad("alignment below the element size"));
    }
    let offset = to_usize(e.offset)?;
    let length = to_usize(e.length)?;
    if !length.is_multiple_of(elem.size()) {
        return Err(bad("length not a multiple of the element size"));
    }
    if !offset.is_multiple_of(align) {
        return Err(bad("offset not a multiple of its alignment"));
    }
    let end = offset
        .checked_add(length)
        .filter(|&end| end <= blob.len())
        .ok_or(bad("extends past the end of the blob"))?;
    if offset < prev_end {
        return Err(bad(
            "overlaps the section table or the previous section (or out of offset order)",
        ));
    }
    Ok(&blob[offset..end])
}

impl<'a> Section<'a> {
    /// Raw kind.
    pub fn kind_raw(&self) -> u32 {
        self.kind
    }

    /// Kind, `None` for a kind this reader does not know.
    pub fn kind(&self) -> Option<SectionKind> {
        SectionKind::from_u32(self.kind)
    }

    /// Short name of the kind.
    pub fn name(&self) -> &'static str {
        kind_name(self.kind)
    }

    /// Flags ([`SECTION_CRITICAL`]).
    pub fn flags(&self) -> u32 {
        self.flags
    }

    /// Alignment of the payload's offset (and so of its address).
    pub fn align(&self) -> usize {
        self.align
    }

    /// Element type.
    pub fn elem(&self) -> ElemType {
        self.elem
    }

    /// The payload.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    fn check_elem(&self, elem: ElemType) -> Result<()> {
        if self.elem == elem {
            Ok(())
        } else {
            Err(Error::BlobSection {
                kind: self.kind,
                what: "element type differs from the one asked for",
            })
        }
    }

    /// A safe little-endian view as `T` (any target); the section's element type must be
    /// `T`'s.
    pub fn le<T: LeElem>(&self) -> Result<LeSlice<'a, T>> {
        self.check_elem(T::ELEM)?;
        LeSlice::new(self.bytes).ok_or(Error::BlobSection {
            kind: self.kind,
            what: "length not a multiple of the element size",
        })
    }

    /// The payload as `&[i8]` (element type [`ElemType::I8`]; any target).
    pub fn as_i8(&self) -> Result<&'a [i8]> {
        self.check_elem(ElemType::I8)?;
        Ok(as_i8(self.bytes))
    }

    /// The payload as `&[u8]` (element type [`ElemType::U8`]).
    pub fn as_u8(&self) -> Result<&'a [u8]> {
        self.check_elem(ElemType::U8)?;
        Ok(self.bytes)
    }

    /// On little-endian targets, the payload as `&[T]` without copying (element type must be
    /// `T`'s; alignment and length are checked again here).
    #[cfg(target_endian = "little")]
    pub fn as_slice<T: LeElem>(&self) -> Result<&'a [T]> {
        self.check_elem(T::ELEM)?;
        super::view::cast_slice(self.bytes).ok_or(Error::BlobSection {
            kind: self.kind,
            what: "payload misaligned or of ragged length for its element type",
        })
    }

    /// `as_slice::<i32>` (biases, multipliers).
    #[cfg(target_endian = "little")]
    pub fn as_i32(&self) -> Result<&'a [i32]> {
        self.as_slice()
    }

    /// `as_slice::<u16>` (BEV-pool ranks).
    #[cfg(target_endian = "little")]
    pub fn as_u16(&self) -> Result<&'a [u16]> {
        self.as_slice()
    }

    /// `as_slice::<u32>`.
    #[cfg(target_endian = "little")]
    pub fn as_u32(&self) -> Result<&'a [u32]> {
        self.as_slice()
    }
}
