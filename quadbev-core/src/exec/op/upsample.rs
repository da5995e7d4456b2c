//! [`OpKind::Upsample`](super::OpKind::Upsample): integer-factor nearest or bilinear
//! upsampling in the shared quantization of input and output.

use super::{size_slot, slot_flag, slot_usize, slots_zero, Op, RawParams, Refs, SlotResult};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{rule, Model};
use crate::kernels::{self, upsample::upsample_shape};

/// Upsample parameters as stored (slots: factor h, factor w, mode 0 nearest / 1 bilinear,
/// align_corners).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct UpsampleOp {
    /// Row factor.
    pub factor_h: usize,
    /// Column factor.
    pub factor_w: usize,
    /// Bilinear (else nearest).
    pub bilinear: bool,
    /// Bilinear with aligned corners.
    pub align_corners: bool,
}

impl UpsampleOp {
    pub(super) fn encode(&self) -> RawParams {
        let mut p = [0; 12];
        p[0] = size_slot(self.factor_h);
        p[1] = size_slot(self.factor_w);
        p[2] = i32::from(self.bilinear);
        p[3] = i32::from(self.align_corners);
        p
    }

    pub(super) fn decode(p: &RawParams) -> SlotResult<Self> {
        slots_zero(p, 4, 12)?;
        Ok(Self {
            factor_h: slot_usize(p, 0, "negative upsample factor")?,
            factor_w: slot_usize(p, 1, "negative upsample factor")?,
            bilinear: slot_flag(p, 2, "upsample mode not 0/1")?,
            align_corners: slot_flag(p, 3, "upsample align_corners not 0/1")?,
        })
    }

    pub(super) fn check(&self, m: &Model<'_>, op: &Op) -> Result<usize> {
        op.want_inputs(1, 1).map_err(rule)?;
        op.want_refs(Refs::NONE).map_err(rule)?;
        let x = m.i8_tensor(op.inputs[0])?;
        let y = m.i8_tensor(op.output)?;
        if x.zero_point != y.zero_point || x.scale.to_bits() != y.scale.to_bits() {
            return Err(rule("upsample input and output quantization differ"));
        }
        if upsample_shape(x.shape, self.factor_h, self.factor_w)? != y.shape {
            return Err(Error::ShapeMismatch("upsample output shape"));
        }
        Ok(0)
    }

    pub(super) fn run(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let (x, xin) = r.input(op, 0)?;
        let (fh, fw, align) = (self.factor_h, self.factor_w, self.align_corners);
        match (self.bilinear, r.reference) {
            (false, _) => kernels::upsample::upsample_nearest(xin, x.shape, fh, fw, r.out),
            (true, true) => {
                kernels::upsample::upsample_bilinear(xin, x.shape, fh, fw, align, r.out)
            }
            (true, false) => r
                .kernels
                .upsample_bilinear(xin, x.shape, fh, fw, align, r.out),
        }
    }
}
