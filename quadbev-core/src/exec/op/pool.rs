//! [`OpKind::MaxPool`](super::OpKind::MaxPool) and [`OpKind::AvgPool`](super::OpKind::AvgPool):
//! window pooling in the shared quantization of input and output.

use super::{decode_clamp, encode_clamp, size_slot, slot_usize, slots_zero, Op, RawParams};
use super::{Refs, SlotResult};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{rule, Model};
use crate::kernels::{self, pool::PoolParams};

/// Pool parameters as stored (slots: kh, kw, sh, sw, pad t, b, l, r, 0 x 3, clamp).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PoolOp(pub PoolParams);

impl PoolOp {
    pub(super) fn encode(&self) -> RawParams {
        let p = &self.0;
        let mut r = [0; 12];
        for (slot, v) in r.iter_mut().zip([
            p.kernel_h,
            p.kernel_w,
            p.stride_h,
            p.stride_w,
            p.pad_top,
            p.pad_bottom,
            p.pad_left,
            p.pad_right,
        ]) {
            *slot = size_slot(v);
        }
        r[11] = encode_clamp(p.clamp);
        r
    }

    pub(super) fn decode(p: &RawParams) -> SlotResult<Self> {
        slots_zero(p, 8, 11)?;
        let u = |k| slot_usize(p, k, "negative pool parameter");
        Ok(Self(PoolParams {
            kernel_h: u(0)?,
            kernel_w: u(1)?,
            stride_h: u(2)?,
            stride_w: u(3)?,
            pad_top: u(4)?,
            pad_bottom: u(5)?,
            pad_left: u(6)?,
            pad_right: u(7)?,
            clamp: decode_clamp(p[11])?,
        }))
    }

    pub(super) fn check(&self, m: &Model<'_>, op: &Op) -> Result<usize> {
        op.want_inputs(1, 1).map_err(rule)?;
        op.want_refs(Refs::NONE).map_err(rule)?;
        let x = m.i8_tensor(op.inputs[0])?;
        let y = m.i8_tensor(op.output)?;
        if x.zero_point != y.zero_point || x.scale.to_bits() != y.scale.to_bits() {
            return Err(rule("pool input and output quantization differ"));
        }
        if self.0.output_shape(x.shape)? != y.shape {
            return Err(Error::ShapeMismatch("pool output shape"));
        }
        Ok(0)
    }

    pub(super) fn run_max(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let (x, xin) = r.input(op, 0)?;
        if r.reference {
            kernels::pool::max_pool(xin, x.shape, &self.0, r.out)
        } else {
            r.kernels.max_pool(xin, x.shape, &self.0, r.out)
        }
    }

    pub(super) fn run_avg(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let (x, xin) = r.input(op, 0)?;
        kernels::pool::avg_pool(xin, x.shape, &self.0, r.out)
    }
}
