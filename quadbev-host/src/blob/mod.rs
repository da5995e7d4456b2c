//! Writing model blobs on the host: [`BlobWriter`] collects sections and lays them out with the
//! core's [`layout`](quadbev_core::model::layout) (the one implementation of the format),
//! [`write_blob_file`] writes a file atomically, [`AlignedBlob`] holds a loaded file at the
//! alignment [`Blob::parse`] requires, and [`firmware_constants`] generates the Rust constants
//! (arena size and alignment) that firmware declares its static buffers with.

use std::fmt::Write as _;
use std::path::Path;

use memory_plan::{Placement, Problem, Tensor};
use quadbev_core::fixed_point::Rounding;
use quadbev_core::model::format::MAX_BLOB_ALIGN;
use quadbev_core::model::{
    layout, plan, Blob, ElemType, LeElem, LoadOptions, PlanSection, SectionKind, SectionSpec,
};

use crate::error::Result;

pub mod constants_c;
pub mod graph_writer;

/// One section held by a [`BlobWriter`].
#[derive(Debug, Clone, PartialEq, Eq)]
struct OwnedSection {
    kind: u32,
    flags: u32,
    elem: ElemType,
    align: usize,
    payload: Vec<u8>,
}

/// Collects sections, then writes the blob ([`BlobWriter::finish`]). Sections are laid out in
/// the order they are added; every check of the format (kinds distinct and non-zero,
/// alignments, element sizes) is made when the blob is finished.
#[derive(Debug, Clone, Default)]
pub struct BlobWriter {
    rounding: Rounding,
    sections: Vec<OwnedSection>,
}

/// The little-endian bytes of `values`.
pub fn encode_le<T: LeElem>(values: &[T]) -> Vec<u8> {
    let mut out = vec![0u8; values.len() * T::SIZE];
    for (v, chunk) in values.iter().zip(out.chunks_exact_mut(T::SIZE)) {
        // The chunk has exactly T::SIZE bytes.
        let _ = v.write_le(chunk);
    }
    out
}

/// The memory-plan section payload of a plan (checked with `memory_plan::verify` first).
pub fn encode_plan(problem: &Problem<'_>, placements: &[Placement]) -> Result<Vec<u8>> {
    let mut out = vec![0u8; plan::encoded_len(problem.tensors.len(), problem.pools.len())?];
    let n = plan::encode(problem, placements, &mut out)?;
    out.truncate(n);
    Ok(out)
}

impl BlobWriter {
    /// An empty writer for a model whose requantization uses `rounding`.
    pub fn new(rounding: Rounding) -> Self {
        Self {
            rounding,
            sections: Vec::new(),
        }
    }

    /// Adds a structured-bytes section of a known kind.
    pub fn add(&mut self, kind: SectionKind, payload: Vec<u8>, align: usize) -> &mut Self {
        self.add_raw(kind.value(), 0, ElemType::Bytes, align, payload)
    }

    /// Adds a typed array section (element type `T`), aligned to at least `T`'s size.
    pub fn add_array<T: LeElem>(
        &mut self,
        kind: SectionKind,
        values: &[T],
        align: usize,
    ) -> &mut Self {
        self.add_raw(
            kind.value(),
            0,
            T::ELEM,
            align.max(T::SIZE),
            encode_le(values),
        )
    }

    /// Adds any section: raw kind, flags, element type, alignment, payload.
    pub fn add_raw(
        &mut self,
        kind: u32,
        flags: u32,
        elem: ElemType,
        align: usize,
        payload: Vec<u8>,
    ) -> &mut Self {
        self.sections.push(OwnedSection {
            kind,
            flags,
            elem,
            align,
            payload,
        });
        self
    }

    /// Adds the memory-plan section of a verified plan.
    pub fn add_plan(
        &mut self,
        problem: &Problem<'_>,
        placements: &[Placement],
    ) -> Result<&mut Self> {
        let payload = encode_plan(problem, placements)?;
        Ok(self.add_raw(
            SectionKind::MemoryPlan.value(),
            0,
            plan::PLAN_ELEM,
            plan::PLAN_ALIGN,
            payload,
        ))
    }

    /// Sections added so far.
    pub fn len(&self) -> usize {
        self.sections.len()
    }

    /// True when no section was added.
    pub fn is_empty(&self) -> bool {
        self.sections.is_empty()
    }

    /// Lays the sections out, computes the CRCs and returns the blob.
    pub fn finish(&self) -> Result<Vec<u8>> {
        let specs: Vec<SectionSpec<'_>> = self
            .sections
            .iter()
            .map(|s| SectionSpec {
                kind: s.kind,
                flags: s.flags,
                elem: s.elem,
                align: s.align,
                payload: &s.payload,
            })
            .collect();
        let len = layout::blob_len(&specs)?;
        let mut out = vec![0u8; len];
        let n = layout::write_blob(&specs, self.rounding, &mut out)?;
        out.truncate(n);
        Ok(out)
    }

    /// Finishes the blob, loads it back with `options` (so a file that would not load is never
    /// written), and writes it to `path` atomically ([`write_blob_file`]). Returns its length.
    pub fn write_file(&self, path: &Path, options: &LoadOptions<'_>) -> Result<usize> {
        let bytes = self.finish()?;
        let aligned = AlignedBlob::from_bytes(&bytes);
        Blob::parse_with(aligned.as_bytes(), options)?;
        write_blob_file(path, &bytes)?;
        Ok(bytes.len())
    }
}

/// Writes `bytes` to `path` atomically: the crate-wide [`crate::write_atomically`].
pub use crate::write_atomically as write_blob_file;

/// A blob's bytes in memory at an address aligned to [`MAX_BLOB_ALIGN`] (64), as
/// [`Blob::parse`] needs (a `Vec<u8>` only guarantees alignment 1).
#[derive(Debug, Clone)]
pub struct AlignedBlob {
    storage: Vec<u8>,
    start: usize,
    len: usize,
}

impl AlignedBlob {
    /// A copy of `bytes` at an aligned address.
    pub fn from_bytes(bytes: &[u8]) -> Self {
        let mut storage = vec![0u8; bytes.len() + MAX_BLOB_ALIGN];
        // The heap buffer never moves: `storage` is not resized after this.
        let start = storage
            .as_ptr()
            .align_offset(MAX_BLOB_ALIGN)
            .min(MAX_BLOB_ALIGN);
        storage[start..start + bytes.len()].copy_from_slice(bytes);
        Self {
            storage,
            start,
            len: bytes.len(),
        }
    }

    /// Reads a blob file (the bytes only; parse them with [`Blob::parse`]).
    pub fn read_file(path: &Path) -> Result<Self> {
        let bytes = crate::limits::read_bounded(path, crate::limits::MAX_BLOB_FILE_BYTES)?;
        Ok(Self::from_bytes(&bytes))
    }

    /// The bytes, starting at an address aligned to 64.
    pub fn as_bytes(&self) -> &[u8] {
        &self.storage[self.start..self.start + self.len]
    }
}

/// What a blob's verified memory plan says about the arena.
pub(crate) struct PlanFigures {
    /// Tensor records.
    pub tensors: usize,
    /// Arena bytes (every pool).
    pub arena: usize,
    /// Arena alignment.
    pub align: usize,
    /// Persistent bytes.
    pub persistent: usize,
    /// Bytes of each pool.
    pub pools: Vec<usize>,
}

/// The plan of `blob`, decoded and verified.
pub(crate) fn plan_figures(blob: &Blob<'_>) -> Result<PlanFigures> {
    let section = blob.require(SectionKind::MemoryPlan)?;
    let n = PlanSection::parse(section.bytes())?.tensor_count();
    let mut tensors = vec![Tensor::new(0, 1, 0, 0); n];
    let mut placements = vec![Placement::default(); n];
    let loaded = blob.memory_plan(&mut tensors, &mut placements)?;
    Ok(PlanFigures {
        tensors: n,
        arena: loaded.required_arena_bytes()?,
        align: loaded.required_arena_align(),
        persistent: loaded.persistent_bytes()?,
        pools: (0..loaded.pools().len())
            .map(|p| loaded.pool_bytes(p))
            .collect(),
    })
}

/// Rust source for firmware with the arena's size and alignment, from a parsed blob (whose
/// memory plan is decoded and verified here): `QUADBEV_ARENA_BYTES`, `QUADBEV_ARENA_ALIGN`,
/// `QUADBEV_PERSISTENT_BYTES`, one `QUADBEV_POOL_<i>_BYTES` per pool, `QUADBEV_BLOB_BYTES`,
/// `QUADBEV_BLOB_ALIGN`, and a `QuadbevArena` type of that size and alignment that firmware
/// declares its static arena with.
pub fn firmware_constants(blob: &Blob<'_>) -> Result<String> {
    let p = plan_figures(blob)?;
    let (n, arena, align, persistent) = (p.tensors, p.arena, p.align, p.persistent);
    let h = blob.header();
    let mut s = String::new();
    let w = |s: &mut String, line: String| {
        s.push_str(&line);
        s.push('\n');
    };
    w(
        &mut s,
        "// Generated by quadbev-host from a model blob; do not edit.".into(),
    );
    w(
        &mut s,
        format!(
            "// Blob format {}.{}, {} bytes, header CRC-32 {:#010x}, {} tensors in {} pool(s).",
            h.major,
            h.minor,
            h.total_len,
            h.header_crc,
            n,
            p.pools.len()
        ),
    );
    let konst = |s: &mut String, doc: &str, name: String, v: usize| {
        let _ = writeln!(s, "/// {doc}\npub const {name}: usize = {v};");
    };
    konst(
        &mut s,
        "Bytes of arena the model needs (every pool).",
        "QUADBEV_ARENA_BYTES".into(),
        arena,
    );
    konst(
        &mut s,
        "Alignment the arena's (each pool's) base address needs.",
        "QUADBEV_ARENA_ALIGN".into(),
        align,
    );
    konst(
        &mut s,
        "Bytes of the persistent part (temporal history kept across frames).",
        "QUADBEV_PERSISTENT_BYTES".into(),
        persistent,
    );
    for (i, &b) in p.pools.iter().enumerate() {
        konst(
            &mut s,
            &format!("Bytes pool {i} needs."),
            format!("QUADBEV_POOL_{i}_BYTES"),
            b,
        );
    }
    konst(
        &mut s,
        "Bytes of the model blob.",
        "QUADBEV_BLOB_BYTES".into(),
        h.total_len as usize,
    );
    konst(
        &mut s,
        "Alignment the model blob's first byte needs.",
        "QUADBEV_BLOB_ALIGN".into(),
        blob.align(),
    );
    let _ = writeln!(
        s,
        "/// A buffer of the arena's size and alignment, for a `static` arena (a model with several\n\
         /// pools may instead declare one buffer per pool, sized by `QUADBEV_POOL_<i>_BYTES`).\n\
         #[repr(C, align({align}))]\n\
         pub struct QuadbevArena(pub [u8; QUADBEV_ARENA_BYTES]);"
    );
    Ok(s)
}
