//! [`Model::from_blob`]: the executor's model from a loaded [`Blob`], its placements checked
//! against the blob's verified memory plan.

use memory_plan::{Placement, Tensor};

use super::graph::{Model, Sections};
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
    /// The model of `blob`. Reads the Graph, Tensors, Weights (i8), Biases (i32, cast without
    /// a copy: little-endian targets), QuantParams (i32), Luts (i8) Resample (i32) and BevPoolTables (bytes)
    /// sections, validates the graph ([`Model::parse`]), decodes and verifies the memory plan
    /// into `plan_tensors` / `plan_placements` (load-time scratch, one entry per tensor), and
    /// checks that every tensor sits where the plan put it: pools are laid out one after the
    /// other in the arena, each base aligned to the graph's arena alignment.
    #[cfg(target_endian = "little")]
    pub fn from_blob(
        blob: &Blob<'a>,
        plan_tensors: &mut [Tensor],
        plan_placements: &mut [Placement],
    ) -> Result<Self> {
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
        let model = Model::parse(Sections {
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
        })?;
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
            if t.size != d.len || t.persistent != d.persistent || at != d.offset {
                return Err(perr("tensor record differs from its plan placement"));
            }
        }
        Ok(model)
    }
}
