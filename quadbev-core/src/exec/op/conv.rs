//! [`OpKind::Conv2d`](super::OpKind::Conv2d): 2D convolution (1x1 over `n = rows` is the fully
//! connected layer) with per-channel requantization and a fused clamp.

use super::{
    conv_operands, decode_clamp, encode_clamp, size_slot, slot_usize, Op, RawParams, SlotResult,
};
use crate::error::Result;
use crate::exec::engine::RunCtx;
use crate::exec::graph::{Model, MAX_CHANNELS};
use crate::fixed_point::QuantizedMultiplier;
use crate::kernels::conv::{check_bias, check_weights, Conv2dParams, Padding};
use crate::kernels::conv_dispatch::{carve, conv2d, ConvWeights};
#[cfg(feature = "threads")]
use crate::kernels::conv_dispatch::{conv2d_rows, ConvPath, ConvScratch};
use crate::kernels::{self, Clamp};

/// Convolution parameters as stored (slots: kh, kw, sh, sw, dh, dw, pad t, b, l, r, groups,
/// clamp).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConvOp {
    /// Kernel rows.
    pub kernel_h: usize,
    /// Kernel columns.
    pub kernel_w: usize,
    /// Vertical stride.
    pub stride_h: usize,
    /// Horizontal stride.
    pub stride_w: usize,
    /// Vertical dilation.
    pub dilation_h: usize,
    /// Horizontal dilation.
    pub dilation_w: usize,
    /// Explicit padding.
    pub padding: Padding,
    /// Channel groups.
    pub groups: usize,
    /// Fused activation.
    pub clamp: Clamp,
}

impl ConvOp {
    /// The stored parameters of a kernel's [`Conv2dParams`] (its zero point is the tensor's).
    pub fn new(p: &Conv2dParams, clamp: Clamp) -> Self {
        Self {
            kernel_h: p.kernel_h,
            kernel_w: p.kernel_w,
            stride_h: p.stride_h,
            stride_w: p.stride_w,
            dilation_h: p.dilation_h,
            dilation_w: p.dilation_w,
            padding: p.padding,
            groups: p.groups,
            clamp,
        }
    }

    /// The kernel's parameters for an input with `input_zero_point`.
    pub fn kernel(&self, input_zero_point: i32) -> Conv2dParams {
        Conv2dParams {
            kernel_h: self.kernel_h,
            kernel_w: self.kernel_w,
            stride_h: self.stride_h,
            stride_w: self.stride_w,
            dilation_h: self.dilation_h,
            dilation_w: self.dilation_w,
            padding: self.padding,
            groups: self.groups,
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
            size_slot(self.dilation_h),
            size_slot(self.dilation_w),
            size_slot(p.top),
            size_slot(p.bottom),
            size_slot(p.left),
            size_slot(p.right),
            size_slot(self.groups),
            encode_clamp(self.clamp),
        ]
    }

    pub(super) fn decode(p: &RawParams) -> SlotResult<Self> {
        let u = |k| slot_usize(p, k, "negative conv parameter");
        Ok(Self {
            kernel_h: u(0)?,
            kernel_w: u(1)?,
            stride_h: u(2)?,
            stride_w: u(3)?,
            dilation_h: u(4)?,
            dilation_w: u(5)?,
            padding: Padding {
                top: u(6)?,
                bottom: u(7)?,
                left: u(8)?,
                right: u(9)?,
            },
            groups: u(10)?,
            clamp: decode_clamp(p[11])?,
        })
    }

    pub(super) fn check(&self, m: &Model<'_>, op: &Op) -> Result<usize> {
        let mut qm = [QuantizedMultiplier::ZERO; MAX_CHANNELS];
        let c = conv_operands(m, op, self.clamp, &mut qm, true)?;
        let geom = self.kernel(c.x.zero_point).geometry(c.x.shape, c.y.shape)?;
        check_weights(c.weights, geom.weights_len)?;
        check_bias(c.bias, c.y.shape.c)?;
        c.requant.check(c.y.shape.c)?;
        // The most any conv path of the compile target may need on some CPU.
        crate::kernels::table::conv_scratch_i16(&geom, m.conv_band_rows())
    }

    pub(super) fn run(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let mut qm = [QuantizedMultiplier::ZERO; MAX_CHANNELS];
        let c = conv_operands(&r.model, op, self.clamp, &mut qm, false)?;
        let xin = r.input(op, 0)?.1;
        let params = self.kernel(c.x.zero_point);
        let (x, y, w, b, rq) = (c.x.shape, c.y.shape, c.weights, c.bias, &c.requant);
        if r.reference {
            kernels::conv::conv2d_reference(&params, x, xin, w, b, rq, y, r.out)
        } else {
            let geom = params.geometry(x, y)?;
            // The table's path for this layer (KernelTable::detect: the fastest exact one of
            // this CPU).
            let path = r.kernels.conv_path(&geom);
            let need = ConvWeights::packed_len(&geom, path)?;
            let (storage, scratch) = carve(r.scratch, path, need)?;
            // The previous convolution packed these very weights for this geometry and path
            // (the streamed schedule's per-camera copies of a layer run back to back): only
            // convolutions write the scratch, so its packing is still there.
            let key = PackKey {
                weights: op.weights,
                path,
                geom,
            };
            let packed = if *r.packed == Some(key) {
                ConvWeights::packed_before(&geom, path, storage)?
            } else {
                *r.packed = None;
                let p = ConvWeights::pack(&geom, path, w, storage)?;
                *r.packed = Some(key);
                p
            };
            #[cfg(feature = "threads")]
            if let Some(par) = r.par.as_mut() {
                // Rows of every image; work in multiply-accumulates.
                let rows = y.n * y.h;
                let work = (geom.output_len as u64).saturating_mul(geom.depth as u64);
                let parts = par.parts(rows, work);
                if parts > 1 {
                    // Worker 0 runs on what the packing left of the engine's scratch, the
                    // others on their own; all read the one packing.
                    return par.run(
                        parts,
                        rows,
                        y.w * y.c,
                        r.out,
                        scratch,
                        |s| worker_scratch(path, s),
                        |range, out, sc: &mut ConvScratch<'_>| {
                            let sc = ConvScratch {
                                i16s: &mut *sc.i16s,
                                u8s: &mut *sc.u8s,
                            };
                            conv2d_rows(x, xin, &packed, b, rq, y, range, out, sc)
                        },
                    );
                }
            }
            conv2d(x, xin, &packed, b, rq, y, r.out, scratch)
        }
    }
}

/// What the engine's conv scratch holds packed: the weights of the last convolution that
/// packed, for its geometry and path (see [`ConvWeights::packed_before`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct PackKey {
    /// The op's weights reference.
    weights: super::DataRef,
    /// The path packed for.
    path: crate::kernels::conv_dispatch::ConvPath,
    /// The geometry packed for.
    geom: crate::kernels::conv::ConvGeometry,
}

/// A worker's own scratch as the band scratch of `path` (`i16`s, or the same memory as bytes
/// on `u8 x s8`).
#[cfg(feature = "threads")]
pub(super) fn worker_scratch(path: ConvPath, s: &mut [i16]) -> Result<ConvScratch<'_>> {
    if path.packs_i16() {
        return Ok(ConvScratch {
            i16s: s,
            u8s: &mut [],
        });
    }
    let u8s = bytemuck::try_cast_slice_mut(s)
        .map_err(|_| crate::error::Error::InvalidParameter("worker scratch byte view"))?;
    Ok(ConvScratch { i16s: &mut [], u8s })
}
