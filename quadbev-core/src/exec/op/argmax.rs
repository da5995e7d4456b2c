//! [`OpKind::Argmax`](super::OpKind::Argmax): argmax over each group of `k` consecutive
//! channels into a u8 tensor of class indices.

use super::{size_slot, slot_usize, slots_zero, Op, RawParams, Refs, SlotResult};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{rule, Elem, Model};
use crate::kernels::{self, axis::AxisLayout, Nhwc};

/// Argmax parameters as stored (slot: classes per group, 0 = all channels).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ArgmaxOp {
    /// Classes per group (0 = all `c` channels); must divide `c` and be at most 256.
    pub classes: usize,
}

impl ArgmaxOp {
    pub(super) fn encode(&self) -> RawParams {
        let mut p = [0; 12];
        p[0] = size_slot(self.classes);
        p
    }

    pub(super) fn decode(p: &RawParams) -> SlotResult<Self> {
        slots_zero(p, 1, 12)?;
        Ok(Self {
            classes: slot_usize(p, 0, "negative argmax classes")?,
        })
    }

    /// Classes per group for an input of `c` channels.
    pub fn group(&self, c: usize) -> Result<usize> {
        let k = if self.classes == 0 { c } else { self.classes };
        if k == 0 || k > 256 || !c.is_multiple_of(k) {
            return Err(rule(
                "argmax classes not dividing the channels or above 256",
            ));
        }
        Ok(k)
    }

    pub(super) fn check(&self, m: &Model<'_>, op: &Op) -> Result<usize> {
        op.want_inputs(1, 1).map_err(rule)?;
        op.want_refs(Refs::NONE).map_err(rule)?;
        let x = m.i8_tensor(op.inputs[0])?;
        let y = m.tensor(op.output)?;
        let k = self.group(x.shape.c)?;
        let groups = x.shape.c / k;
        if y.elem != Elem::U8 || y.shape != Nhwc::new(x.shape.n, x.shape.h, x.shape.w, groups) {
            return Err(Error::ShapeMismatch("argmax output"));
        }
        Ok(0)
    }

    pub(super) fn run(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        const CHUNK: usize = 256;
        let (x, xin) = r.input(op, 0)?;
        let k = self.group(x.shape.c)?;
        let mut buf = [0u8; CHUNK];
        for (xs, os) in xin.chunks(CHUNK * k).zip(r.out.chunks_mut(CHUNK)) {
            let groups = os.len();
            let b = &mut buf[..groups];
            kernels::argmax::argmax_u8(xs, AxisLayout::new(groups, k, 1), b)?;
            for (o, &v) in os.iter_mut().zip(b.iter()) {
                *o = v as i8;
            }
        }
        Ok(())
    }
}
