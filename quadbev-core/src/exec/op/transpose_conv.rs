//! [`OpKind::TransposeConv2d`](super::OpKind::TransposeConv2d): transposed 2D convolution with
//! per-channel requantization and a fused clamp.

use super::{
    conv_operands, decode_clamp, encode_clamp, size_slot, slot_usize, slots_zero, Op, RawParams,
    SlotResult,
};
use crate::error::{checked_product, Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{Model, MAX_CHANNELS};
use crate::fixed_point::QuantizedMultiplier;
use crate::kernels::conv::{check_bias, check_weights, Padding, MAX_KERNEL_DEPTH};
use crate::kernels::transpose_conv::TransposeConv2dParams;
use crate::kernels::{self, Clamp};

/// Transposed convolution parameters as stored (slots: kh, kw, sh, sw, 0, 0, pad t, b, l, r,
/// 0, clamp).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TransposeConvOp {
    /// Kernel rows.
    pub kernel_h: usize,
    /// Kernel columns.
    pub kernel_w: usize,
    /// Vertical stride.
    pub stride_h: usize,
    /// Horizontal stride.
    pub stride_w: usize,
    /// Padding removed from the full output.
    pub padding: Padding,
    /// Fused activation.
    pub clamp: Clamp,
}

impl TransposeConvOp {
    /// The stored parameters of a kernel's [`TransposeConv2dParams`].
    pub fn new(p: &TransposeConv2dParams, clamp: Clamp) -> Self {
        Self {
            kernel_h: p.kernel_h,
            kernel_w: p.kernel_w,
            stride_h: p.stride_h,
            stride_w: p.stride_w,
            padding: p.padding,
            clamp,
        }
    }

    /// The kernel's parameters for an input with `input_zero_point`.
    pub fn kernel(&self, input_zero_point: i32) -> TransposeConv2dParams {
        TransposeConv2dParams {
            kernel_h: self.kernel_h,
            kernel_w: self.kernel_w,
            stride_h: self.stride_h,
            stride_w: self.stride_w,
            padding: self.padding,
            input_zero_point,
        }
    }

    pub(super) fn encode(&self) -> RawParams {
        let p = &self.padding;
        [
            size_slot(self.kernel_h),
            size_slot(self.kernel_w),
            size_slot(self.stride_h),
            size_slot(self.stride_w),
            0,
            0,
            size_slot(p.top),
            size_slot(p.bottom),
            size_slot(p.left),
            size_slot(p.right),
            0,
            encode_clamp(self.clamp),
        ]
    }

    pub(super) fn decode(p: &RawParams) -> SlotResult<Self> {
        slots_zero(p, 4, 6).map_err(|_| "transpose conv dilation slots not zero")?;
        slots_zero(p, 10, 11).map_err(|_| "transpose conv groups slot not zero")?;
        let u = |k| slot_usize(p, k, "negative transpose conv parameter");
        Ok(Self {
            kernel_h: u(0)?,
            kernel_w: u(1)?,
            stride_h: u(2)?,
            stride_w: u(3)?,
            padding: Padding {
                top: u(6)?,
                bottom: u(7)?,
                left: u(8)?,
                right: u(9)?,
            },
            clamp: decode_clamp(p[11])?,
        })
    }

    pub(super) fn check(&self, m: &Model<'_>, op: &Op) -> Result<usize> {
        let mut qm = [QuantizedMultiplier::ZERO; MAX_CHANNELS];
        let c = conv_operands(m, op, self.clamp, &mut qm, true)?;
        let (x, y) = (c.x.shape, c.y.shape);
        // The kernel's own `check`, minus the buffer lengths (the arena slices are cut from
        // the validated tensor records).
        if self.kernel(c.x.zero_point).output_shape(x, y.c)? != y {
            return Err(Error::ShapeMismatch("transpose conv output shape"));
        }
        let depth = checked_product(
            &[self.kernel_h, self.kernel_w, x.c],
            "transpose conv kernel depth",
        )?;
        if depth > MAX_KERNEL_DEPTH {
            return Err(Error::InvalidParameter("transpose conv kernel depth"));
        }
        let len = checked_product(&[y.c, depth], "transpose conv weights")?;
        check_weights(c.weights, len)?;
        check_bias(c.bias, y.c)?;
        c.requant.check(y.c)?;
        Ok(0)
    }

    pub(super) fn run(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let mut qm = [QuantizedMultiplier::ZERO; MAX_CHANNELS];
        let c = conv_operands(&r.model, op, self.clamp, &mut qm, false)?;
        let xin = r.input(op, 0)?.1;
        let params = self.kernel(c.x.zero_point);
        let (x, y, w, b, rq) = (c.x.shape, c.y.shape, c.weights, c.bias, &c.requant);
        if r.reference {
            kernels::transpose_conv::transpose_conv2d_reference(&params, x, xin, w, b, rq, y, r.out)
        } else {
            let k = r.kernels;
            #[cfg(feature = "threads")]
            if let Some(par) = r.par.as_mut() {
                // The plain kernel runs a few times slower per multiply-accumulate than a conv.
                let rows = y.n * y.h;
                let macs =
                    (y.len()? as u64).saturating_mul((x.c * self.kernel_h * self.kernel_w) as u64);
                let work = macs / (self.stride_h * self.stride_w).max(1) as u64 * 4;
                let parts = par.parts(rows, work);
                if parts > 1 {
                    return par.run(
                        parts,
                        rows,
                        y.w * y.c,
                        r.out,
                        (),
                        |_| Ok(()),
                        |range, out, _| {
                            k.transpose_conv2d_rows(&params, x, xin, w, b, rq, y, range, out)
                        },
                    );
                }
            }
            k.transpose_conv2d(&params, x, xin, w, b, rq, y, r.out)
        }
    }
}
