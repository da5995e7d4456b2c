//! The generic driver of the `i16` convolution paths (portable, AVX2, AVX-VNNI; the
//! Cortex-M DSP and NEON tiles plug in the same way): bands, input widening, register tiling,
//! depthwise rows, requantization calls. An arch supplies a [`Kernels`] (its tile, its
//! requantization of a pixel, its tile width, its depthwise row) and calls [`conv2d_with`];
//! the layout it runs on is [`super::conv_layout`]'s channel-pair packing.
//!
//! How it is fast without `im2col`:
//!
//! * **Weights are packed once** ([`PackedConvWeights::pack`]) into channel pairs, so the tile
//!   sees `[pair][8 oc][2]` per tap.
//! * **The input is widened per row band** into caller scratch ([`scratch_len`]): `x - zp` as
//!   `i16` (in `[-255, 255]`), with the padding materialised as zeros and each group's channels
//!   padded to an even count. The inner loops then see no borders and no zero point; every
//!   product `(x - zp) * w` is exact in `i32` and the accumulation order does not matter
//!   (integer addition), so any blocking gives the reference's bytes.
//! * **Register tiles**: up to [`PIX_TILE`] output pixels of a row x [`OC_TILE`] output
//!   channels per call of the tile function, then bias and per-channel requantization. A 1x1
//!   convolution is the same tile with one tap (a GEMM over the widened input).
//! * **Depthwise** (one input and one output channel per group) has its own layout: the scratch
//!   keeps the channels dense (`[col][c]`), the weights are `[tap][c]`, and the inner loop runs
//!   over 16 channels, which vectorizes; requantization is the arch's.
//!
//! [`PackedConvWeights::pack`]: super::conv_layout::PackedConvWeights::pack
//! [`scratch_len`]: super::conv_layout::scratch_len

use core::ops::Range;

use crate::error::{check_len, Error, Result};
use crate::fixed_point::requantize;
use crate::kernels::conv::{check_bias, ConvGeometry};
use crate::kernels::conv_layout::{
    scratch_len, ConvLayout, PackedConvWeights, Plan, OC_BLOCK, OC_TILE, PIX_TILE,
};
use crate::kernels::{Nhwc, Requant};

/// One register tile: up to [`PIX_TILE`] pixels of an output row x one or two blocks of
/// [`OC_BLOCK`] output channels, accumulated over every tap and channel pair.
pub(crate) struct TileArgs<'a> {
    /// The widened input band.
    pub x: &'a [i16],
    /// Offset of pixel 0's first tap in `x`.
    pub pix_base: usize,
    /// Offset between consecutive output pixels (`stride_w * pixel_len`).
    pub pix_step: usize,
    /// Pixels in this tile, `1..=PIX_TILE`.
    pub n_pix: usize,
    /// Kernel rows and columns.
    pub kh: usize,
    /// Kernel columns.
    pub kw: usize,
    /// Offset between kernel rows (`dilation_h * padded_w * pixel_len`).
    pub row_step: usize,
    /// Offset between kernel columns (`dilation_w * pixel_len`).
    pub col_step: usize,
    /// Channel pairs per tap.
    pub pairs: usize,
    /// Packed weights from the tile's first block on.
    pub w: &'a [i16],
    /// Packed length of one block.
    pub block_len: usize,
    /// Blocks in this tile, 1 or 2.
    pub n_blocks: usize,
}

impl TileArgs<'_> {
    /// Errors unless every read of the tile is inside `x` and `w`; the `core::arch` tiles rely on it.
    pub fn check_bounds(&self) -> Result<()> {
        let last_x = (self.n_pix.checked_sub(1))
            .and_then(|m| m.checked_mul(self.pix_step))
            .and_then(|v| v.checked_add(self.pix_base))
            .and_then(|v| v.checked_add((self.kh.checked_sub(1)?).checked_mul(self.row_step)?))
            .and_then(|v| v.checked_add((self.kw.checked_sub(1)?).checked_mul(self.col_step)?))
            .and_then(|v| v.checked_add(2 * self.pairs));
        let w_len = (self.n_blocks.checked_sub(1))
            .and_then(|b| b.checked_mul(self.block_len))
            .and_then(|v| v.checked_add(self.block_len));
        let ok = self.n_pix <= PIX_TILE
            && (1..=2).contains(&self.n_blocks)
            && self.block_len == self.kh * self.kw * self.pairs * 2 * OC_BLOCK
            && matches!(last_x, Some(l) if l <= self.x.len())
            && matches!(w_len, Some(l) if l <= self.w.len());
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidParameter("conv tile outside its buffers"))
        }
    }
}

/// Accumulators of a tile: `[pixel][oc in tile]`.
pub(crate) type TileAcc = [[i32; OC_TILE]; PIX_TILE];

/// A tile implementation (one per arch: portable, AVX2, AVX-VNNI, ...).
pub(crate) type TileFn = fn(&TileArgs<'_>, &mut TileAcc) -> Result<()>;

/// Per-channel requantization inputs of one tile's output channels, gathered once per
/// `(group, block)` and reused for every pixel of the row.
pub(crate) struct TileChannels {
    /// First (global) output channel of the tile.
    pub oc0: usize,
    /// Output channels in the tile, `1..=OC_TILE`.
    pub n_oc: usize,
    /// Q31 significands.
    pub mult: [i32; OC_TILE],
    /// Right shifts, `max(-shift, 0)`.
    pub right: [i32; OC_TILE],
    /// Whether no channel has a left shift (`shift <= 0` for all).
    pub no_left_shift: bool,
    /// Bias (0 without one: `acc + 0` is the reference's `acc`).
    pub bias: [i32; OC_TILE],
}

impl TileChannels {
    pub(crate) fn new(
        oc0: usize,
        n_oc: usize,
        bias: Option<&[i32]>,
        requant: &Requant<'_>,
    ) -> Self {
        let mut t = Self {
            oc0,
            n_oc,
            mult: [0; OC_TILE],
            right: [0; OC_TILE],
            no_left_shift: true,
            bias: [0; OC_TILE],
        };
        for j in 0..n_oc {
            let q = requant.multipliers[oc0 + j];
            t.mult[j] = q.multiplier;
            t.right[j] = (-q.shift).clamp(0, 31);
            t.no_left_shift &= q.shift <= 0;
            if let Some(b) = bias {
                t.bias[j] = b[oc0 + j];
            }
        }
        t
    }
}

/// Requantizes one pixel's tile accumulators into `out` (`n_oc` bytes).
pub(crate) type RequantFn = fn(&TileChannels, &[i32; OC_TILE], &Requant<'_>, &mut [i8]);

/// Scalar requantization, [`requantize`] per channel.
pub(crate) fn requant_scalar(
    ch: &TileChannels,
    acc: &[i32; OC_TILE],
    requant: &Requant<'_>,
    out: &mut [i8],
) {
    for (j, o) in out.iter_mut().enumerate().take(ch.n_oc) {
        *o = requantize(
            acc[j] + ch.bias[j],
            requant.multipliers[ch.oc0 + j],
            requant.rounding,
            requant.output_zero_point,
            requant.clamp.min,
            requant.clamp.max,
        );
    }
}

/// A tile and the requantization that goes with it.
pub(crate) struct Kernels {
    /// Accumulates a register tile.
    pub tile: TileFn,
    /// Requantizes a pixel of it.
    pub requant: RequantFn,
    /// Pixels per tile, `1..=PIX_TILE` (the best width differs per tile: measured).
    pub pix: usize,
    /// Runs a depthwise output row.
    pub depthwise: DepthwiseFn,
    /// Runs an output row of a general (channel-pair) layer: [`general_row`] (the tile and
    /// requantization above), or an arch's own row (the Cortex-M DSP one).
    pub general: GeneralRowFn,
    /// Widens a run of input bytes to `x - zp` (`dst[i] = src[i] - zp` for `i <
    /// min(len)`): [`widen_plain`] or an arch's. Used for the rows whose padded pixels hold
    /// exactly the input's channels (depthwise, and general layers with an even channel count
    /// per group).
    pub widen: WidenFn,
}

/// A widening implementation ([`Kernels::widen`]).
pub(crate) type WidenFn = fn(&[i8], i16, &mut [i16]);

/// `dst[i] = src[i] - zp` in plain Rust.
pub(crate) fn widen_plain(src: &[i8], zp: i16, dst: &mut [i16]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = s as i16 - zp;
    }
}

/// A general-layout row implementation, arguments as [`general_row`].
pub(crate) type GeneralRowFn = fn(
    &Kernels,
    &ConvGeometry,
    &Plan,
    &[i16],
    usize,
    &[i16],
    Option<&[i32]>,
    &Requant<'_>,
    &mut [i8],
) -> Result<()>;

/// A depthwise row implementation (the generic [`depthwise_row`] or an arch's), arguments as
/// [`depthwise_row`].
pub(crate) type DepthwiseFn = fn(
    &Kernels,
    &ConvGeometry,
    &Plan,
    &[i16],
    usize,
    &[i16],
    Option<&[i32]>,
    &Requant<'_>,
    &mut [i8],
);

/// Widens padded input rows `[row0, row0 + rows)` (padded coordinates) of batch `n` into
/// `dst`: `x - zp` as `i16`, zeros for padding and for channel padding.
#[allow(clippy::too_many_arguments)]
#[inline(never)] // its own function: its loops compile the same whatever the driver around it
fn widen_band(
    kernels: &Kernels,
    g: &ConvGeometry,
    plan: &Plan,
    input: &[i8],
    n: usize,
    row0: usize,
    rows: usize,
    dst: &mut [i16],
) {
    let p = &g.params;
    let (ih, iw, ic) = (g.input.h, g.input.w, g.input.c);
    let zp = p.input_zero_point as i16;
    let row_len = plan.padded_w * plan.pixel_len;
    for r in 0..rows {
        let drow = &mut dst[r * row_len..][..row_len];
        let py = row0 + r;
        if py < p.padding.top || py - p.padding.top >= ih {
            drow.fill(0);
            continue;
        }
        let iy = py - p.padding.top;
        let src_row = &input[(n * ih + iy) * iw * ic..][..iw * ic];
        let left = p.padding.left * plan.pixel_len;
        drow[..left].fill(0);
        drow[left + iw * plan.pixel_len..].fill(0);
        let body = &mut drow[left..][..iw * plan.pixel_len];
        match plan.layout {
            // The padded pixel is exactly the input pixel: one straight run.
            ConvLayout::Depthwise => (kernels.widen)(src_row, zp, body),
            ConvLayout::General if plan.in_pad == g.in_per_group => {
                (kernels.widen)(src_row, zp, body)
            }
            ConvLayout::General => {
                let cin = g.in_per_group;
                for (dpix, spix) in body
                    .chunks_exact_mut(plan.pixel_len)
                    .zip(src_row.chunks_exact(ic))
                {
                    for (dg, sg) in dpix
                        .chunks_exact_mut(plan.in_pad)
                        .zip(spix.chunks_exact(cin))
                    {
                        for (d, &s) in dg.iter_mut().zip(sg) {
                            *d = s as i16 - zp;
                        }
                        if plan.in_pad > cin {
                            dg[cin] = 0;
                        }
                    }
                }
            }
        }
    }
}

/// Checks every operand of an optimized call against the packed weights' geometry.
#[allow(clippy::too_many_arguments)]
pub(crate) fn check_call(
    packed: &PackedConvWeights<'_>,
    input_shape: Nhwc,
    input: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &[i8],
) -> Result<(ConvGeometry, Plan)> {
    let (g, plan) = check_operands(packed, input_shape, input, bias, requant, output_shape)?;
    check_len("conv output", g.output_len, output.len())?;
    Ok((g, plan))
}

/// [`check_call`] without the output buffer (a row range's output is checked by its caller).
fn check_operands(
    packed: &PackedConvWeights<'_>,
    input_shape: Nhwc,
    input: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
) -> Result<(ConvGeometry, Plan)> {
    let g = packed.geom;
    if g.input != input_shape || g.output != output_shape {
        return Err(Error::ShapeMismatch(
            "conv shapes differ from the packed weights' geometry",
        ));
    }
    check_len("conv input", g.input_len, input.len())?;
    check_bias(bias, g.output.c)?;
    requant.check(g.output.c)?;
    let plan = Plan::new(&g)?;
    check_len("packed weights", plan.packed_len, packed.data.len())?;
    Ok((g, plan))
}

/// Bytes of output rows `rows` (global rows `n * out_h + oy`) of a layer of `g`: an error
/// unless the range lies within the `n * out_h` rows of the output.
pub(crate) fn rows_len(g: &ConvGeometry, rows: &Range<usize>) -> Result<usize> {
    let total = g.input.n.checked_mul(g.output.h);
    if rows.start > rows.end || !matches!(total, Some(t) if rows.end <= t) {
        return Err(Error::InvalidParameter(
            "conv output rows outside the output",
        ));
    }
    // The row range is inside the output, whose length was checked at its geometry.
    Ok((rows.end - rows.start) * g.output.w * g.output.c)
}

/// The optimized convolution with an arch's [`Kernels`]: the checks, errors and bytes of
/// [`crate::kernels::conv::conv2d_reference`].
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d_with(
    kernels: &Kernels,
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: &mut [i16],
) -> Result<()> {
    let (g, _) = check_call(
        packed,
        input_shape,
        input,
        bias,
        requant,
        output_shape,
        output,
    )?;
    let all = 0..g.input.n * g.output.h;
    conv2d_rows_with(
        kernels,
        input_shape,
        input,
        packed,
        bias,
        requant,
        output_shape,
        all,
        output,
        scratch,
    )
}

/// [`conv2d_with`] for the output rows `rows` only (global rows: `n * out_h + oy`, so a range
/// may span cameras of a batch), written to `output`, which holds exactly those rows. The
/// bytes are those rows of the whole convolution (any split of the rows gives the same
/// output: what the engine's workers rely on).
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d_rows_with(
    kernels: &Kernels,
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    rows: Range<usize>,
    output: &mut [i8],
    scratch: &mut [i16],
) -> Result<()> {
    let (g, plan) = check_operands(packed, input_shape, input, bias, requant, output_shape)?;
    check_len("conv output rows", rows_len(&g, &rows)?, output.len())?;
    let p = g.params;
    let row_len = plan.row_len()?;
    let (oh, ow, oc_n) = (g.output.h, g.output.w, g.output.c);
    // Output rows per band: as many as the scratch holds.
    let min_len = scratch_len(&g, 1)?;
    if scratch.len() < min_len {
        return Err(Error::BufferLength {
            what: "conv scratch",
            expected: min_len,
            actual: scratch.len(),
        });
    }
    let fit_rows = (scratch.len() / row_len - plan.span_h) / p.stride_h + 1;
    let band = fit_rows.min(oh);
    let mut gr = rows.start;
    while gr < rows.end {
        let (n, oy0) = (gr / oh, gr % oh);
        let rows_here = band.min(oh - oy0).min(rows.end - gr);
        let in_rows = (rows_here - 1) * p.stride_h + plan.span_h;
        let x = &mut scratch[..in_rows * row_len];
        widen_band(kernels, &g, &plan, input, n, oy0 * p.stride_h, in_rows, x);
        let x = &*x;
        for r in 0..rows_here {
            let out_row = &mut output[(gr - rows.start + r) * ow * oc_n..][..ow * oc_n];
            let x_row = r * p.stride_h * row_len;
            match plan.layout {
                ConvLayout::General => (kernels.general)(
                    kernels,
                    &g,
                    &plan,
                    x,
                    x_row,
                    packed.data,
                    bias,
                    requant,
                    out_row,
                )?,
                ConvLayout::Depthwise => (kernels.depthwise)(
                    kernels,
                    &g,
                    &plan,
                    x,
                    x_row,
                    packed.data,
                    bias,
                    requant,
                    out_row,
                ),
            }
        }
        gr += rows_here;
    }
    Ok(())
}

/// A general-layout output row: per group and pair of [`OC_BLOCK`] blocks, tiles of
/// `kernels.pix` pixels accumulated by `kernels.tile`, requantized by `kernels.requant`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn general_row(
    kernels: &Kernels,
    g: &ConvGeometry,
    plan: &Plan,
    x: &[i16],
    x_row: usize,
    w: &[i16],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    out_row: &mut [i8],
) -> Result<()> {
    let p = &g.params;
    let (ow, oc_n) = (g.output.w, g.output.c);
    let cout = g.out_per_group;
    let mut acc: TileAcc = [[0; OC_TILE]; PIX_TILE];
    for group in 0..p.groups {
        let mut b = 0;
        while b < plan.blocks {
            let n_blocks = (plan.blocks - b).min(2);
            let w_tile = &w[(group * plan.blocks + b) * plan.block_len..];
            let oc0 = b * OC_BLOCK;
            let n_oc = (cout - oc0).min(n_blocks * OC_BLOCK);
            let channels = TileChannels::new(group * cout + oc0, n_oc, bias, requant);
            let mut ox = 0;
            while ox < ow {
                let n_pix = (ow - ox).min(kernels.pix.clamp(1, PIX_TILE));
                let args = TileArgs {
                    x,
                    pix_base: x_row + ox * p.stride_w * plan.pixel_len + group * plan.in_pad,
                    pix_step: p.stride_w * plan.pixel_len,
                    n_pix,
                    kh: p.kernel_h,
                    kw: p.kernel_w,
                    row_step: p.dilation_h * plan.padded_w * plan.pixel_len,
                    col_step: p.dilation_w * plan.pixel_len,
                    pairs: plan.pairs,
                    w: w_tile,
                    block_len: plan.block_len,
                    n_blocks,
                };
                (kernels.tile)(&args, &mut acc)?;
                for (m, acc_m) in acc.iter().enumerate().take(n_pix) {
                    let base = (ox + m) * oc_n + group * cout + oc0;
                    (kernels.requant)(&channels, acc_m, requant, &mut out_row[base..][..n_oc]);
                }
                ox += n_pix;
            }
            b += n_blocks;
        }
    }
    Ok(())
}

/// Depthwise row: for each chunk of [`OC_TILE`] channels (requantization inputs gathered once
/// per chunk), [`depthwise_chunk`].
#[allow(clippy::too_many_arguments)]
pub(crate) fn depthwise_row(
    kernels: &Kernels,
    g: &ConvGeometry,
    plan: &Plan,
    x: &[i16],
    x_row: usize,
    w: &[i16],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    out_row: &mut [i8],
) {
    let c_n = g.output.c;
    let mut c0 = 0;
    while c0 < c_n {
        let len = (c_n - c0).min(OC_TILE);
        let channels = TileChannels::new(c0, len, bias, requant);
        depthwise_chunk(kernels, g, plan, x, x_row, w, &channels, requant, out_row);
        c0 += len;
    }
}

/// One chunk of `channels.n_oc` channels from `channels.oc0` of a depthwise row: for each
/// pixel, the channel lanes accumulate over the taps (a loop over channels, which
/// vectorizes), then one requantization call.
#[allow(clippy::too_many_arguments)]
pub(crate) fn depthwise_chunk(
    kernels: &Kernels,
    g: &ConvGeometry,
    plan: &Plan,
    x: &[i16],
    x_row: usize,
    w: &[i16],
    channels: &TileChannels,
    requant: &Requant<'_>,
    out_row: &mut [i8],
) {
    let p = &g.params;
    let c_n = g.output.c;
    let row_step = p.dilation_h * plan.padded_w * c_n;
    let col_step = p.dilation_w * c_n;
    let (c0, len) = (channels.oc0, channels.n_oc);
    for (ox, out_px) in out_row.chunks_exact_mut(c_n).enumerate() {
        let base = x_row + ox * p.stride_w * c_n + c0;
        let mut acc = [0i32; OC_TILE];
        for ky in 0..p.kernel_h {
            for kx in 0..p.kernel_w {
                let xs = &x[base + ky * row_step + kx * col_step..][..len];
                let ws = &w[(ky * p.kernel_w + kx) * c_n + c0..][..len];
                for ((a, &xv), &wv) in acc.iter_mut().zip(xs).zip(ws) {
                    *a += xv as i32 * wv as i32;
                }
            }
        }
        (kernels.requant)(channels, &acc, requant, &mut out_px[c0..][..len]);
    }
}
