//! [`OpKind::BevPool`](super::OpKind::BevPool): BEVPoolV2 of the depth softmax and the
//! context features into the BEV grid over precomputed tables (the BevPoolTables section).

use super::{size_slot, slot_usize, slots_zero, Op, RawParams, Refs, SlotResult};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{rule, Model};
use crate::kernels::Nhwc;

/// BEV pool parameters as stored (slots: kept points, intervals; the tables are the op's aux
/// reference, the multiplier its quant reference).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BevPoolOp {
    /// Kept points (entries of `ranks_depth` and `ranks_feat`).
    pub kept: usize,
    /// Intervals (output cells with at least one point).
    pub intervals: usize,
}

impl BevPoolOp {
    pub(super) fn encode(&self) -> RawParams {
        let mut p = [0; 12];
        p[0] = size_slot(self.kept);
        p[1] = size_slot(self.intervals);
        p
    }

    pub(super) fn decode(p: &RawParams) -> SlotResult<Self> {
        slots_zero(p, 2, 12)?;
        Ok(Self {
            kept: slot_usize(p, 0, "negative BEV pool kept points")?,
            intervals: slot_usize(p, 1, "negative BEV pool intervals")?,
        })
    }

    pub(super) fn check(&self, m: &Model<'_>, op: &Op) -> Result<usize> {
        op.want_inputs(2, 2).map_err(rule)?;
        op.want_refs(Refs::QUANT_AUX).map_err(rule)?;
        let d = m.i8_tensor(op.inputs[0])?;
        let f = m.i8_tensor(op.inputs[1])?;
        let y = m.i8_tensor(op.output)?;
        let (shape, _) = m.bev_tables(op, self, true)?;
        let want = Nhwc::new(1, shape.ny, shape.nx, f.shape.c);
        if (f.shape.n, f.shape.h, f.shape.w) != (d.shape.n, d.shape.h, d.shape.w) || y.shape != want
        {
            return Err(Error::ShapeMismatch("BEV pool operands"));
        }
        m.bev_params(op, d.zero_point, f.zero_point, y.zero_point)?
            .check()?;
        Ok(0)
    }

    pub(super) fn run(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let m = r.model;
        let (d, din) = r.input(op, 0)?;
        let (f, fin) = r.input(op, 1)?;
        let y = r.output_desc(op)?;
        // Validated at load: not validated again.
        let (_, tables) = m.bev_tables(op, self, false)?;
        let p = m.bev_params(op, d.zero_point, f.zero_point, y.zero_point)?;
        let c = f.shape.c;
        if r.reference {
            crate::bev::pool::bev_pool(&tables, din, fin, c, &p, r.out)
        } else {
            r.kernels.bev_pool(&tables, din, fin, c, &p, r.out)
        }
    }
}
