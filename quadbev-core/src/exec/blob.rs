//! [`Model::from_blob`]: the executor's model from a loaded [`Blob`], its placements checked
//! against the blob's verified memory plan.

use memory_plan::{Placement, Tensor};

use super::graph::{Model, ModelStorage, Sections, StorageLen};
use crate::error::{Error, Result};
use crate::model::format::align_up;
use crate::model::{Blob, ElemType, SectionKind};

/// The sections [`Model::from_blob`] requires (Weights, Biases, QuantParams, Luts and Resample
/// may be absent when no op uses them).
pub const EXEC_REQUIRED: &[SectionKind] = &[
    SectionKind::Graph,
    SectionKind::Tensors,
    SectionKind::MemoryPlan,
];

fn perr(what: &'static str) -> Error {
    Error::BlobSection {
        kind: SectionKind::MemoryPlan as u32,
        what,
    }
}

impl<'a> Model<'a> {
    /// The section payloads [`Model::parse`] reads from `blob` (absent optional sections are
    /// empty).
    #[cfg(target_endian = "little")]
    pub fn sections_of(blob: &Blob<'a>) -> Result<Sections<'a>> {
        let bytes = |k: SectionKind| -> Result<&'a [u8]> {
            let s = blob.require(k)?;
            if s.elem() != ElemType::Bytes {
                return Err(Error::BlobSection {
                    kind: k as u32,
                    what: "element type is not bytes",
                });
            }
            Ok(s.bytes())
        };
        let i32_bytes = |k: SectionKind| -> Result<&'a [u8]> {
            match blob.get(k) {
                Some(s) => Ok(s.le::<i32>()?.bytes()),
                None => Ok(&[]),
            }
        };
        let i8s = |k: SectionKind| -> Result<&'a [i8]> {
            match blob.get(k) {
                Some(s) => s.as_i8(),
                None => Ok(&[]),
            }
        };
        let biases: &'a [i32] = match blob.get(SectionKind::Biases) {
            Some(s) => s.as_i32()?,
            None => &[],
        };
        Ok(Sections {
            graph: bytes(SectionKind::Graph)?,
            tensors: bytes(SectionKind::Tensors)?,
            weights: i8s(SectionKind::Weights)?,
            biases,
            quant: i32_bytes(SectionKind::QuantParams)?,
            luts: i8s(SectionKind::Luts)?,
            resample: i32_bytes(SectionKind::Resample)?,
            bev_tables: match blob.get(SectionKind::BevPoolTables) {
                Some(s) => s.bytes(),
                None => &[],
            },
        })
    }

    /// The [`ModelStorage`] sizes `blob`'s graph needs.
    #[cfg(target_endian = "little")]
    pub fn storage_len_of(blob: &Blob<'a>) -> Result<StorageLen> {
        Model::storage_len(&Self::sections_of(blob)?)
    }

    /// The model of `blob`. Reads the Graph, Tensors, Weights (i8), Biases (i32, cast without
    /// a copy: little-endian targets), QuantParams (i32), Luts (i8) Resample (i32) and BevPoolTables (bytes)
    /// sections, validates the graph ([`Model::parse`], tensors decoded into `storage`), decodes and verifies the memory plan
    /// into `plan_tensors` / `plan_placements` (load-time scratch, one entry per tensor), and
    /// checks that every tensor sits where the plan put it: pools are laid out one after the
    /// other in the arena, each base aligned to the graph's arena alignment.
    #[cfg(target_endian = "little")]
    pub fn from_blob(
        blob: &Blob<'a>,
        storage: ModelStorage<'a>,
        plan_tensors: &mut [Tensor],
        plan_placements: &mut [Placement],
    ) -> Result<Self> {
        let model = Model::parse(Self::sections_of(blob)?, storage)?;
        if model.rounding() != blob.rounding() {
            return Err(Error::BlobSection {
                kind: SectionKind::Graph as u32,
                what: "graph rounding differs from the blob header's",
            });
        }
        let plan = blob.memory_plan(plan_tensors, plan_placements)?;
        let problem = plan.problem();
        if problem.tensors.len() != model.tensor_count() {
            return Err(perr("plan tensor count differs from the graph's"));
        }
        let mut bases = [0usize; memory_plan::MAX_POOLS];
        let mut end = 0usize;
        for (p, base) in bases.iter_mut().enumerate().take(plan.pools().len()) {
            *base = align_up(end, model.arena_align()).ok_or(Error::SizeOverflow("pool base"))?;
            end = base
                .checked_add(plan.pool_bytes(p))
                .ok_or(Error::SizeOverflow("pool end"))?;
        }
        if end > model.arena_bytes() {
            return Err(perr("plan needs more bytes than the graph's arena"));
        }
        if plan.required_arena_align() > model.arena_align() {
            return Err(perr("plan needs a larger arena alignment than the graph's"));
        }
        for (i, (t, pl)) in problem.tensors.iter().zip(plan.placements()).enumerate() {
            let d = model.tensor(i)?;
            let base = *bases.get(pl.pool).ok_or(perr("pool index"))?;
            let at = base
                .checked_add(pl.offset)
                .ok_or(Error::SizeOverflow("placement"))?;
            // An external input takes no arena bytes: its plan entry has size 0.
            let placed = d.external || at == d.offset;
            if t.size != d.arena_len() || t.persistent != d.persistent || !placed {
                return Err(perr("tensor record differs from its plan placement"));
            }
        }
        Ok(model)
    }
}

/// Owned load storage for a host (feature `std`): the [`ModelStorage`] and the memory-plan
/// scratch [`Model::from_blob`] needs, sized for one blob.
#[cfg(all(feature = "std", target_endian = "little"))]
#[derive(Debug, Default)]
pub struct LoadBuffers {
    tensors: std::vec::Vec<super::graph::TensorEntry>,
    order: std::vec::Vec<u16>,
    plan_tensors: std::vec::Vec<Tensor>,
    plan_placements: std::vec::Vec<Placement>,
}

#[cfg(all(feature = "std", target_endian = "little"))]
impl LoadBuffers {
    /// Buffers for the graph of `sections` (no memory plan).
    pub fn for_sections(sections: &Sections<'_>) -> Result<Self> {
        let n = Model::storage_len(sections)?;
        Ok(Self {
            tensors: std::vec![super::graph::TensorEntry::EMPTY; n.tensors],
            order: std::vec![0; n.order],
            plan_tensors: std::vec::Vec::new(),
            plan_placements: std::vec::Vec::new(),
        })
    }

    /// Buffers for `blob` (graph and memory plan).
    pub fn for_blob(blob: &Blob<'_>) -> Result<Self> {
        let mut b = Self::for_sections(&Model::sections_of(blob)?)?;
        let plan = blob.require(SectionKind::MemoryPlan)?;
        let count = crate::model::PlanSection::parse(plan.bytes())?.tensor_count();
        b.plan_tensors = std::vec![Tensor::new(0, 1, 0, 0); count];
        b.plan_placements = std::vec![Placement::default(); count];
        Ok(b)
    }

    /// The model storage.
    pub fn storage(&mut self) -> ModelStorage<'_> {
        ModelStorage {
            tensors: &mut self.tensors,
            order: &mut self.order,
        }
    }

    /// Loads `blob` ([`Model::from_blob`]) over these buffers.
    pub fn load<'a>(&'a mut self, blob: &Blob<'a>) -> Result<Model<'a>> {
        let storage = ModelStorage {
            tensors: &mut self.tensors,
            order: &mut self.order,
        };
        Model::from_blob(
            blob,
            storage,
            &mut self.plan_tensors,
            &mut self.plan_placements,
        )
    }

    /// Parses `sections` ([`Model::parse`]) over these buffers.
    pub fn parse<'a>(&'a mut self, sections: Sections<'a>) -> Result<Model<'a>> {
        Model::parse(sections, self.storage())
    }
}
