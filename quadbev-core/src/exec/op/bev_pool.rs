//! [`OpKind::BevPool`](super::OpKind::BevPool): BEVPoolV2 of the depth softmax and the
//! context features into the BEV grid over precomputed tables (the BevPoolTables section).
//!
//! Two modes (slot 2):
//!
//! * **whole** (`accumulate = 0`, the batched schedule): inputs depth `N x H x W x D` and
//!   features `N x H x W x C`, output the int8 BEV `1 x ny x nx x C`, quant `(m, shift)`.
//! * **accumulate** (`accumulate = 1`, the camera-streamed schedule): one camera's depth and
//!   features (`1 x H x W x .`, its own tables), output an `i32` accumulator `1 x ny x nx x C`
//!   (zero point 0) that gets the camera's exact sums added; no quant reference. With two
//!   inputs the accumulator starts at 0; a third input is the previous camera's accumulator
//!   (same shape), either the output's very bytes (in place: the only input an op may
//!   overwrite, allowed when this op is its last reader) or disjoint from it (copied first).
//!   [`OpKind::Requantize`](super::OpKind::Requantize) turns the last accumulator into the
//!   int8 BEV, so the result equals the whole mode's over the batched tables bit for bit
//!   (`crate::bev::pool::bev_pool_accumulate`).

use super::{size_slot, slot_flag, slot_usize, slots_zero, Op, RawParams, Refs, SlotResult};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{rule, Elem, Model, TensorDesc};
use crate::kernels::Nhwc;

/// BEV pool parameters as stored (slots: kept points, intervals, accumulate; the tables are
/// the op's aux reference, the multiplier its quant reference in the whole mode).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BevPoolOp {
    /// Kept points (entries of `ranks_depth` and `ranks_feat`).
    pub kept: usize,
    /// Intervals (output cells with at least one point).
    pub intervals: usize,
    /// Accumulate into an `i32` BEV (module doc) instead of writing the int8 BEV.
    pub accumulate: bool,
}

/// Whether `a` is exactly `b`'s bytes.
fn same_bytes(a: &TensorDesc, b: &TensorDesc) -> bool {
    a.offset == b.offset && a.len == b.len
}

/// An arena slice as `i32`s (tensor offsets are aligned to the model's alignment, at least
/// 4 for a model with `i32` tensors; anything else is an error, not a panic).
fn as_i32(b: &[i8]) -> Result<&[i32]> {
    bytemuck::try_cast_slice(b).map_err(|_| Error::Misaligned {
        what: "i32 tensor",
        required: 4,
    })
}

fn as_i32_mut(b: &mut [i8]) -> Result<&mut [i32]> {
    bytemuck::try_cast_slice_mut(b).map_err(|_| Error::Misaligned {
        what: "i32 tensor",
        required: 4,
    })
}

impl BevPoolOp {
    pub(super) fn encode(&self) -> RawParams {
        let mut p = [0; 12];
        p[0] = size_slot(self.kept);
        p[1] = size_slot(self.intervals);
        p[2] = i32::from(self.accumulate);
        p
    }

    pub(super) fn decode(p: &RawParams) -> SlotResult<Self> {
        slots_zero(p, 3, 12)?;
        Ok(Self {
            kept: slot_usize(p, 0, "negative BEV pool kept points")?,
            intervals: slot_usize(p, 1, "negative BEV pool intervals")?,
            accumulate: slot_flag(p, 2, "BEV pool accumulate flag not 0/1")?,
        })
    }

    /// The input an accumulating pool overwrites (its previous accumulator), if any.
    pub(super) fn in_place_input(&self, op: &Op) -> Option<usize> {
        (self.accumulate && op.n_inputs == 3).then_some(op.inputs[2])
    }

    pub(super) fn check(&self, m: &Model<'_>, op: &Op) -> Result<usize> {
        let d = m.i8_tensor(op.inputs[0])?;
        let f = m.i8_tensor(op.inputs[1])?;
        let y = m.tensor(op.output)?;
        if self.accumulate {
            op.want_inputs(2, 3).map_err(rule)?;
            op.want_refs(Refs::AUX).map_err(rule)?;
            if y.elem != Elem::I32 || y.zero_point != 0 {
                return Err(rule("BEV pool accumulator is not i32 with zero point 0"));
            }
            if op.n_inputs == 3 {
                let prev = m.tensor(op.inputs[2])?;
                if prev.elem != Elem::I32 || prev.zero_point != 0 || prev.shape != y.shape {
                    return Err(Error::ShapeMismatch(
                        "BEV pool previous accumulator differs from the output",
                    ));
                }
                if prev.overlaps(&y) && !same_bytes(&prev, &y) {
                    return Err(rule(
                        "BEV pool previous accumulator partly overlaps the output",
                    ));
                }
            }
        } else {
            op.want_inputs(2, 2).map_err(rule)?;
            op.want_refs(Refs::QUANT_AUX).map_err(rule)?;
            if y.elem != Elem::I8 {
                return Err(rule("op operand is not an i8 tensor"));
            }
            m.bev_params(op, d.zero_point, f.zero_point, y.zero_point)?
                .check()?;
        }
        let (shape, _) = m.bev_tables(op, self, true)?;
        let want = Nhwc::new(1, shape.ny, shape.nx, f.shape.c);
        if (f.shape.n, f.shape.h, f.shape.w) != (d.shape.n, d.shape.h, d.shape.w) || y.shape != want
        {
            return Err(Error::ShapeMismatch("BEV pool operands"));
        }
        Ok(0)
    }

    pub(super) fn run(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let m = r.model;
        let (d, din) = r.input(op, 0)?;
        let (f, fin) = r.input(op, 1)?;
        let y = r.output_desc(op)?;
        // Validated at load: not validated again.
        let (_, tables) = m.bev_tables(op, self, false)?;
        let c = f.shape.c;
        if self.accumulate {
            let prev = match self.in_place_input(op) {
                Some(p) => Some(m.tensor(p)?),
                None => None,
            };
            match prev {
                // In place: the accumulator already holds the previous cameras' sums.
                Some(p) if same_bytes(&p, &y) => {}
                Some(_) => {
                    let (_, pin) = r.input(op, 2)?;
                    r.out.copy_from_slice(pin);
                }
                None => r.out.fill(0),
            }
            let acc = as_i32_mut(r.out)?;
            let zps = (d.zero_point, f.zero_point);
            return if r.reference {
                crate::bev::pool::bev_pool_accumulate(&tables, din, fin, c, zps, acc)
            } else {
                r.kernels
                    .bev_pool_accumulate(&tables, din, fin, c, zps, acc)
            };
        }
        let p = m.bev_params(op, d.zero_point, f.zero_point, y.zero_point)?;
        if r.reference {
            crate::bev::pool::bev_pool(&tables, din, fin, c, &p, r.out)
        } else {
            r.kernels.bev_pool(&tables, din, fin, c, &p, r.out)
        }
    }
}

/// [`OpKind::Requantize`](super::OpKind::Requantize): an `i32` tensor (zero point 0, e.g. the
/// streamed schedule's BEV accumulator) requantized into an int8 tensor of the same shape by
/// one per-tensor multiplier, `y = clamp(zp_y + M * x, -128, 127)`.
pub(super) mod requantize {
    use super::{as_i32, rule, Elem, Error, Model, Op, Refs, Result, RunCtx};

    pub(in crate::exec::op) fn check(m: &Model<'_>, op: &Op) -> Result<usize> {
        op.want_inputs(1, 1).map_err(rule)?;
        op.want_refs(Refs::QUANT).map_err(rule)?;
        let x = m.tensor(op.inputs[0])?;
        let y = m.i8_tensor(op.output)?;
        if x.elem != Elem::I32 || x.zero_point != 0 {
            return Err(rule("requantize input is not i32 with zero point 0"));
        }
        if x.shape != y.shape {
            return Err(Error::ShapeMismatch("requantize input and output differ"));
        }
        m.bev_params(op, 0, 0, y.zero_point)?.check()?;
        Ok(0)
    }

    pub(in crate::exec::op) fn run(r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let (_, xin) = r.input(op, 0)?;
        let y = r.output_desc(op)?;
        let p = r.model.bev_params(op, 0, 0, y.zero_point)?;
        crate::bev::pool::requantize_accumulator(
            as_i32(xin)?,
            p.multiplier,
            p.rounding,
            p.output_zero_point,
            r.out,
        )
    }
}
