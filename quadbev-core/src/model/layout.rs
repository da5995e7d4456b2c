//! Lays sections out into a blob, without allocation: the one implementation of the layout of
//! [`format`](super::format), used by the host's `BlobWriter` and by tests.
//!
//! Layout rule: header (64 bytes), table right after it, then the payloads in the order given,
//! each at the next multiple of its alignment; `blob_align` is the largest section alignment,
//! at least [`MIN_BLOB_ALIGN`]; the total length is rounded up to a multiple of 16.

use super::crc::crc32;
use super::format::{
    align_up, flags_for, header_crc, ElemType, Entry, Header, ENTRY_LEN, HEADER_LEN,
    MAX_BLOB_ALIGN, MAX_SECTIONS, MIN_BLOB_ALIGN, SECTION_CRITICAL, VERSION_MAJOR, VERSION_MINOR,
};
use crate::error::{Error, Result};
use crate::fixed_point::Rounding;

/// One section to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SectionSpec<'a> {
    /// Raw kind (a [`SectionKind`](super::format::SectionKind) value, or another non-zero
    /// value for a kind a reader may not know).
    pub kind: u32,
    /// Flags ([`SECTION_CRITICAL`]).
    pub flags: u32,
    /// Element type of the payload.
    pub elem: ElemType,
    /// Alignment of the payload: a power of two, at least the element size, at most
    /// [`MAX_BLOB_ALIGN`].
    pub align: usize,
    /// The payload.
    pub payload: &'a [u8],
}

/// Where a layout puts things.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Total blob bytes.
    pub total_len: usize,
    /// Alignment of the blob's first byte.
    pub blob_align: usize,
    /// Offset of the table.
    pub table_offset: usize,
}

fn check_spec(spec: &SectionSpec<'_>, earlier: &[SectionSpec<'_>]) -> Result<()> {
    let bad = |what| {
        Err(Error::BlobSection {
            kind: spec.kind,
            what,
        })
    };
    if spec.kind == 0 {
        return bad("kind 0 is reserved");
    }
    if spec.flags & !SECTION_CRITICAL != 0 {
        return bad("unknown section flag bits");
    }
    if !spec.align.is_power_of_two() || spec.align > MAX_BLOB_ALIGN {
        return bad("alignment is not a power of two in [1, 64]");
    }
    if spec.align < spec.elem.size() {
        return bad("alignment below the element size");
    }
    if !spec.payload.len().is_multiple_of(spec.elem.size()) {
        return bad("length is not a multiple of the element size");
    }
    if u32::try_from(spec.payload.len()).is_err() {
        return bad("payload longer than 4 GiB");
    }
    if earlier.iter().any(|e| e.kind == spec.kind) {
        return bad("duplicate section kind");
    }
    Ok(())
}

/// Where the sections go, and each payload's offset into `offsets` (one per section).
pub fn layout(sections: &[SectionSpec<'_>], offsets: &mut [usize]) -> Result<Layout> {
    if sections.len() > MAX_SECTIONS {
        return Err(Error::BlobLayout("more than 256 sections"));
    }
    if offsets.len() < sections.len() {
        return Err(Error::BufferLength {
            what: "section offsets",
            expected: sections.len(),
            actual: offsets.len(),
        });
    }
    let overflow = Error::SizeOverflow("blob layout");
    let table_offset = HEADER_LEN;
    let mut cursor = sections
        .len()
        .checked_mul(ENTRY_LEN)
        .and_then(|t| t.checked_add(table_offset))
        .ok_or(overflow)?;
    let mut blob_align = MIN_BLOB_ALIGN;
    for (i, spec) in sections.iter().enumerate() {
        check_spec(spec, &sections[..i])?;
        blob_align = blob_align.max(spec.align);
        let at = align_up(cursor, spec.align).ok_or(overflow)?;
        offsets[i] = at;
        cursor = at.checked_add(spec.payload.len()).ok_or(overflow)?;
    }
    let total_len = align_up(cursor, 16).ok_or(overflow)?;
    if u32::try_from(total_len).is_err() {
        return Err(Error::SizeOverflow("blob longer than 4 GiB"));
    }
    Ok(Layout {
        total_len,
        blob_align,
        table_offset,
    })
}

/// Bytes the blob of `sections` takes.
pub fn blob_len(sections: &[SectionSpec<'_>]) -> Result<usize> {
    let mut offsets = [0usize; MAX_SECTIONS];
    layout(sections, &mut offsets).map(|l| l.total_len)
}

/// Writes the blob of `sections` into `out` (which must hold [`blob_len`] bytes; the rest is
/// left alone) and returns its length.
pub fn write_blob(
    sections: &[SectionSpec<'_>],
    rounding: Rounding,
    out: &mut [u8],
) -> Result<usize> {
    let mut offsets = [0usize; MAX_SECTIONS];
    let lay = layout(sections, &mut offsets)?;
    let out_len = out.len();
    let out = out.get_mut(..lay.total_len).ok_or(Error::BlobTruncated {
        needed: lay.total_len,
        len: out_len,
    })?;
    out.fill(0);
    // Every value below fits u32: layout checked total_len does.
    let to_u32 = |v: usize| u32::try_from(v).map_err(|_| Error::SizeOverflow("blob layout"));
    for (i, spec) in sections.iter().enumerate() {
        let at = offsets[i];
        let end = at + spec.payload.len();
        out[at..end].copy_from_slice(spec.payload);
        let entry = Entry {
            kind: spec.kind,
            flags: spec.flags,
            offset: to_u32(at)?,
            length: to_u32(spec.payload.len())?,
            align: to_u32(spec.align)?,
            crc: crc32(spec.payload),
            elem: spec.elem as u32,
            reserved: 0,
        };
        let e = lay.table_offset + i * ENTRY_LEN;
        entry.encode(&mut out[e..e + ENTRY_LEN])?;
    }
    let table_end = lay.table_offset + sections.len() * ENTRY_LEN;
    let mut header = Header {
        major: VERSION_MAJOR,
        minor: VERSION_MINOR,
        header_len: to_u32(HEADER_LEN)?,
        header_crc: 0,
        flags: flags_for(rounding),
        blob_align: to_u32(lay.blob_align)?,
        total_len: to_u32(lay.total_len)?,
        section_count: to_u32(sections.len())?,
        table_offset: to_u32(lay.table_offset)?,
        entry_len: to_u32(ENTRY_LEN)?,
        table_crc: crc32(&out[lay.table_offset..table_end]),
    };
    header.encode(out)?;
    header.header_crc = header_crc(&out[..HEADER_LEN]);
    header.encode(out)?;
    Ok(lay.total_len)
}
