//! [`OpKind::TransposeConv2d`](super::OpKind::TransposeConv2d): transposed 2D convolution with
//! per-channel requantization and a fused clamp.
//!
//! On the dispatch path a layer that decomposes into phase convolutions
//! ([`crate::kernels::transpose_conv_phases`]) runs them on the conv path the kernel table
//! picks for them (every path of every target, the Cortex-M DSP one included); the other
//! layers run the table's plain transposed kernel. The phases' packings and
//! one band sit in the conv scratch, sized at load for every conv path of the target.

use super::{
    conv_operands, decode_clamp, encode_clamp, size_slot, slot_usize, slots_zero, Op, RawParams,
    SlotResult,
};
use crate::error::{checked_product, Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{Model, MAX_CHANNELS};
use crate::fixed_point::QuantizedMultiplier;
use crate::kernels::conv::{check_bias, check_weights, Padding, MAX_KERNEL_DEPTH};
use crate::kernels::conv_dispatch::ConvPath;
use crate::kernels::table::Target;
use crate::kernels::transpose_conv::TransposeConv2dParams;
use crate::kernels::transpose_conv_phases::{PackedPhases, Phases};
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
        self.scratch_for(m, op, Target::current())
    }

    /// `i16`s of conv scratch the op needs on `target`: the most any of its conv paths that
    /// runs phases needs for them (0 without a decomposition).
    pub(crate) fn scratch_for(&self, m: &Model<'_>, op: &Op, target: Target) -> Result<usize> {
        let x = m.i8_tensor(op.inputs[0])?;
        let y = m.i8_tensor(op.output)?;
        let Some(phases) = Phases::of(&self.kernel(x.zero_point), x.shape, y.shape)? else {
            return Ok(0);
        };
        // Every phase has the layer's channels and one group, so the same conv layout and
        // candidates; `scratch_i16s` covers all phases.
        let Some(first) = phases.iter().next() else {
            return Ok(0);
        };
        let mut need = 0usize;
        for path in target.conv_candidates(&first.geom) {
            need = need.max(phases.scratch_i16s(path, m.conv_band_rows())?);
        }
        Ok(need)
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
            if let Some(phases) = Phases::of(&params, x, y)? {
                let path = phases
                    .iter()
                    .next()
                    .map(|ph| r.kernels.conv_path(&ph.geom))
                    .unwrap_or(ConvPath::Portable);
                return run_phases(r, &phases, path, (x, xin, y), w, b, rq);
            }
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

/// The phase convolutions of a transposed convolution on `path` (see the module doc),
/// split by output rows over the workers of a threaded run, every worker reading the one
/// packing.
fn run_phases(
    r: &mut RunCtx<'_, '_>,
    phases: &Phases,
    path: ConvPath,
    (x, xin, y): (kernels::Nhwc, &[i8], kernels::Nhwc),
    w: &[i8],
    b: Option<&[i32]>,
    rq: &kernels::Requant<'_>,
) -> Result<()> {
    // The packing overwrites the conv scratch: no convolution may take it as its own.
    *r.packed = None;
    let band_rows = r.model.conv_band_rows();
    let (packed, band) = PackedPhases::pack(phases, path, w, band_rows, &mut *r.scratch)?;
    let rows = y.n * y.h;
    #[cfg(feature = "threads")]
    if let Some(par) = r.par.as_mut() {
        let macs = phases
            .iter()
            .map(|ph| (ph.geom.output_len as u64).saturating_mul(ph.geom.depth as u64))
            .fold(0u64, u64::saturating_add);
        let parts = par.parts(rows, macs);
        if parts > 1 {
            return par.run(
                parts,
                rows,
                y.w * y.c,
                r.out,
                band,
                Ok,
                |range, out, band: &mut &mut [i16]| {
                    packed.run_rows(x, xin, b, rq, range, out, band)
                },
            );
        }
    }
    packed.run_rows(x, xin, b, rq, 0..rows, r.out, band)
}
