//! [`OpKind::Add`](super::OpKind::Add): elementwise add of two int8 tensors of one shape
//! (TFLite's int8 add: two input multipliers, a headroom shift, an output multiplier).
//!
//! It may run in place over either input ([`super::Op::may_overwrite`]; the load's sweep
//! proves the add is that input's last reader): element `i` of the output is written after
//! element `i` of both inputs is read. Over input 2 it runs as the add of the exchanged inputs
//! ([`AddParams::swapped`], the same bytes); both inputs the overwritten tensor, it stages the
//! elements through a stack tile of [`TILE`] bytes.

use super::{decode_clamp, encode_clamp, slots_zero, Op, RawParams, Refs, SlotResult};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::TensorDesc;
use crate::exec::graph::{rule, Model};
use crate::kernels::add::AddParams;
use crate::kernels::{self, Clamp};

/// Elements staged through the stack when an add overwrites a tensor that is both its inputs.
pub const TILE: usize = 256;

/// Whether input `x` is the output's very bytes (an in-place add).
fn same_bytes(x: &TensorDesc, y: &TensorDesc) -> bool {
    !x.external && x.offset == y.offset && x.len == y.len
}

/// Add parameters as stored (slots: left shift, 0 x 10, clamp; the multipliers are the
/// op's quant reference).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct AddOp {
    /// Headroom shift of the differences.
    pub left_shift: i32,
    /// Fused activation.
    pub clamp: Clamp,
}

impl AddOp {
    pub(super) fn encode(&self) -> RawParams {
        let mut p = [0; 12];
        p[0] = self.left_shift;
        p[11] = encode_clamp(self.clamp);
        p
    }

    pub(super) fn decode(p: &RawParams) -> SlotResult<Self> {
        slots_zero(p, 1, 11)?;
        Ok(Self {
            left_shift: p[0],
            clamp: decode_clamp(p[11])?,
        })
    }

    pub(super) fn check(&self, m: &Model<'_>, op: &Op) -> Result<usize> {
        op.want_inputs(2, 2).map_err(rule)?;
        op.want_refs(Refs::QUANT).map_err(rule)?;
        let a = m.i8_tensor(op.inputs[0])?;
        let b = m.i8_tensor(op.inputs[1])?;
        let y = m.i8_tensor(op.output)?;
        if a.shape != b.shape || a.shape != y.shape {
            return Err(Error::ShapeMismatch("add operands differ in shape"));
        }
        m.add_params(op, self, a.zero_point, b.zero_point, y.zero_point)?
            .check()?;
        Ok(0)
    }

    pub(super) fn run(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let y = r.output_desc(op)?;
        let a = r.model.tensor(op.inputs[0])?;
        let b = r.model.tensor(op.inputs[1])?;
        let p = r
            .model
            .add_params(op, self, a.zero_point, b.zero_point, y.zero_point)?;
        match (same_bytes(&a, &y), same_bytes(&b, &y)) {
            (true, true) => return add_onto_itself(r, &p),
            (true, false) => return add_in_place(r, op, 1, &p),
            (false, true) => return add_in_place(r, op, 0, &p.swapped()),
            (false, false) => {}
        }
        let (_, ain) = r.input(op, 0)?;
        let (_, bin) = r.input(op, 1)?;
        if r.reference {
            return kernels::add::add(ain, bin, &p, r.out);
        }
        let k = r.kernels;
        #[cfg(feature = "threads")]
        {
            crate::error::check_len("add input", r.out.len(), ain.len())?;
            crate::error::check_len("add input", r.out.len(), bin.len())?;
            let f = |e: core::ops::Range<usize>, out: &mut [i8]| {
                k.add(&ain[e.clone()], &bin[e], &p, out)
            };
            if let Some(done) = super::split_elementwise(r, f) {
                return done;
            }
        }
        k.add(ain, bin, &p, r.out)
    }
}

/// The add over the output's bytes, which hold the overwritten input; `other` is the index of
/// the input read from elsewhere and `p` the parameters with the overwritten input first.
fn add_in_place(r: &mut RunCtx<'_, '_>, op: &Op, other: usize, p: &AddParams) -> Result<()> {
    let (_, xin) = r.input(op, other)?;
    if r.reference {
        return kernels::add::add_in_place(r.out, xin, p);
    }
    let k = r.kernels;
    #[cfg(feature = "threads")]
    {
        crate::error::check_len("add input", r.out.len(), xin.len())?;
        let f = |e: core::ops::Range<usize>, out: &mut [i8]| k.add_in_place(out, &xin[e], p);
        if let Some(done) = super::split_elementwise(r, f) {
            return done;
        }
    }
    k.add_in_place(r.out, xin, p)
}

/// `x + x` over `x`'s own bytes: each tile of elements copied to the stack, then added into
/// place (on this thread: an add of a tensor to itself is no network's hot path).
fn add_onto_itself(r: &mut RunCtx<'_, '_>, p: &AddParams) -> Result<()> {
    let mut tile = [0i8; TILE];
    for out in r.out.chunks_mut(TILE) {
        let x = &mut tile[..out.len()];
        x.copy_from_slice(out);
        if r.reference {
            kernels::add::add(x, x, p, out)?;
        } else {
            r.kernels.add(x, x, p, out)?;
        }
    }
    Ok(())
}
