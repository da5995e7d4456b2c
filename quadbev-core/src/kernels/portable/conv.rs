//! Optimized convolution, portable (what the ECU runs), plus the dispatch entry point
//! [`conv2d`], which runs the path its [`ConvWeights`] were packed for: [`ConvPath::best_for`]
//! picks AVX-512 VNNI `u8 x s8` (`x86_64::conv_u8s8`) for non-depthwise layers when the CPU
//! has it, else AVX-VNNI, AVX2 (`x86_64::conv`) or portable.
//!
//! Bit-exact with [`crate::kernels::conv::conv2d_reference`] (same checks, same errors, same
//! bytes; the shared suite holds them to it). How it is fast without `im2col`:
//!
//! * **Weights are packed once** ([`PackedConvWeights::pack`], caller storage of
//!   [`PackedConvWeights::packed_len`] `i16`s): per group, output channels in blocks of 8, per
//!   tap, input channels in pairs, `[pair][8 oc][2]`. The pair layout is what `vpmaddwd` (and the
//!   Cortex-M `SMLAD`) consume: two `i16` products summed into one `i32` lane per output channel.
//! * **The input is widened per row band** into caller scratch ([`scratch_len`]): `x - zp` as
//!   `i16` (in `[-255, 255]`), with the padding materialised as zeros and each group's channels
//!   padded to an even count. The inner loops then see no borders and no zero point; every
//!   product `(x - zp) * w` is exact in `i32` and the accumulation order does not matter
//!   (integer addition), so any blocking gives the reference's bytes.
//! * **Register tiles**: up to 6 output pixels of a row x 16 output channels per call of the
//!   tile function (portable here, AVX2 in `x86_64`), then bias and per-channel requantization.
//!   A 1x1 convolution is the same tile with one tap (a GEMM over the widened input).
//! * **Depthwise** (one input and one output channel per group) has its own layout: the scratch
//!   keeps the channels dense (`[col][c]`), the weights are `[tap][c]`, and the inner loop runs
//!   over 16 channels, which vectorizes; requantization is the path's (vector on AVX2).
//!
//! Scratch: a band of `b` output rows needs `((b - 1) * stride_h + (kh - 1) * dilation_h + 1)`
//! padded input rows; [`scratch_len`] gives the length for `b` rows and the kernel uses as many
//! rows per band as the given scratch holds (at least one output row, else an error).

use crate::error::{check_len, checked_product, Error, Result};
use crate::fixed_point::requantize;
use crate::kernels::conv::{check_bias, check_weights, ConvGeometry};
use crate::kernels::{Nhwc, Requant};

/// Output channels per packed block.
pub const OC_BLOCK: usize = 8;
/// Output pixels per register tile.
pub const PIX_TILE: usize = 6;
/// Output channels per register tile (two blocks).
pub const OC_TILE: usize = 2 * OC_BLOCK;

/// How a geometry is laid out for the optimized kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ConvLayout {
    /// Channel-pair packing (any group count with more than one channel in or out per group).
    General,
    /// One input and one output channel per group.
    Depthwise,
}

impl ConvLayout {
    /// The layout the optimized kernels use for `geom`.
    pub fn of(geom: &ConvGeometry) -> Self {
        if geom.in_per_group == 1 && geom.out_per_group == 1 {
            ConvLayout::Depthwise
        } else {
            ConvLayout::General
        }
    }
}

/// Sizes of the widened input scratch and the packed weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Plan {
    pub layout: ConvLayout,
    /// Padded input columns.
    pub padded_w: usize,
    /// `i16`s per padded pixel in the scratch (`groups * in_pad` or `c`).
    pub pixel_len: usize,
    /// Input channels per group rounded up to even (General).
    pub in_pad: usize,
    /// Channel pairs per tap (General).
    pub pairs: usize,
    /// Output-channel blocks per group (General).
    pub blocks: usize,
    /// Taps, `kh * kw`.
    pub taps: usize,
    /// Packed `i16`s per block: `taps * pairs * 16` (General).
    pub block_len: usize,
    /// Padded input rows the dilated kernel spans.
    pub span_h: usize,
    /// Total packed weight length.
    pub packed_len: usize,
}

impl Plan {
    pub fn new(g: &ConvGeometry) -> Result<Self> {
        let p = &g.params;
        let layout = ConvLayout::of(g);
        // The geometry checked these sums and products when it computed the output shape.
        let padded_w = g.input.w + p.padding.left + p.padding.right;
        let span_h = (p.kernel_h - 1) * p.dilation_h + 1;
        let taps = checked_product(&[p.kernel_h, p.kernel_w], "conv taps")?;
        let in_pad = g
            .in_per_group
            .checked_add(g.in_per_group % 2)
            .ok_or(Error::SizeOverflow("conv channel pad"))?;
        let pairs = in_pad / 2;
        let blocks = g.out_per_group.div_ceil(OC_BLOCK);
        let (pixel_len, block_len, packed_len) = match layout {
            ConvLayout::General => {
                let pixel_len = checked_product(&[p.groups, in_pad], "conv scratch pixel")?;
                let block_len = checked_product(&[taps, pairs, 2 * OC_BLOCK], "conv block")?;
                let packed = checked_product(&[p.groups, blocks, block_len], "packed weights")?;
                (pixel_len, block_len, packed)
            }
            ConvLayout::Depthwise => (
                g.input.c,
                0,
                checked_product(&[taps, g.input.c], "packed weights")?,
            ),
        };
        Ok(Self {
            layout,
            padded_w,
            pixel_len,
            in_pad,
            pairs,
            blocks,
            taps,
            block_len,
            span_h,
            packed_len,
        })
    }

    /// Padded input rows a band of `rows` output rows reads.
    fn band_in_rows(&self, g: &ConvGeometry, rows: usize) -> Option<usize> {
        (rows.checked_sub(1)?)
            .checked_mul(g.params.stride_h)?
            .checked_add(self.span_h)
    }

    fn row_len(&self) -> Result<usize> {
        checked_product(&[self.padded_w, self.pixel_len], "conv scratch row")
    }
}

/// Scratch `i16`s the optimized convolution needs to process `band_rows` output rows per band
/// (`geom.output.h` processes the whole map in one band; 1 is the minimum).
pub fn scratch_len(geom: &ConvGeometry, band_rows: usize) -> Result<usize> {
    let plan = Plan::new(geom)?;
    let rows = band_rows.clamp(1, geom.output.h);
    let in_rows = plan
        .band_in_rows(geom, rows)
        .ok_or(Error::SizeOverflow("conv scratch rows"))?;
    checked_product(&[in_rows, plan.row_len()?], "conv scratch")
}

/// Output channels per block of the `u8 x s8` packing (one `zmm` of `i32`).
pub(crate) const U8S8_BLOCK: usize = 16;

/// Sizes of the `u8 x s8` layout (`x86_64::conv_u8s8`): weights
/// `[group][block of 16 oc][tap][channel quad][16 oc][4]` (`s8`), one `i32` correction per
/// padded output channel, scratch `[row][padded col][group][in_c rounded up to 4]` (`u8`).
/// Here, not in `x86_64`, so that every target computes the same sizes (the executor's
/// scratch, [`crate::exec::Model::scratch_i16`], is the maximum over every path's needs).
#[derive(Debug, Clone, Copy)]
// Off x86-64 only the sizes are read (the kernel reading the rest is not built).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) struct U8S8Plan {
    /// Padded input columns.
    pub padded_w: usize,
    /// Input channels per group rounded up to a multiple of 4.
    pub in_q: usize,
    /// Channel quads per tap.
    pub quads: usize,
    /// `u8`s per padded pixel in the scratch, `groups * in_q`.
    pub pixel_len: usize,
    /// Output-channel blocks per group.
    pub blocks: usize,
    /// Taps, `kh * kw`.
    pub taps: usize,
    /// Packed `i8`s per block: `taps * quads * 64`.
    pub block_len: usize,
    /// Padded input rows the dilated kernel spans.
    pub span_h: usize,
    /// Total packed weight length (`i8`s).
    pub packed_len: usize,
    /// Corrections (`i32`s).
    pub corr_len: usize,
}

impl U8S8Plan {
    pub fn new(g: &ConvGeometry) -> Result<Self> {
        let p = &g.params;
        // The geometry checked these sums and products when it computed the output shape.
        let padded_w = g.input.w + p.padding.left + p.padding.right;
        let in_q = g
            .in_per_group
            .checked_next_multiple_of(4)
            .ok_or(Error::SizeOverflow("conv channel pad"))?;
        let quads = in_q / 4;
        let taps = checked_product(&[p.kernel_h, p.kernel_w], "conv taps")?;
        let blocks = g.out_per_group.div_ceil(U8S8_BLOCK);
        let block_len = checked_product(&[taps, quads, 4 * U8S8_BLOCK], "conv block")?;
        Ok(Self {
            padded_w,
            in_q,
            quads,
            pixel_len: checked_product(&[p.groups, in_q], "conv scratch pixel")?,
            blocks,
            taps,
            block_len,
            span_h: (p.kernel_h - 1) * p.dilation_h + 1,
            packed_len: checked_product(&[p.groups, blocks, block_len], "packed weights")?,
            corr_len: checked_product(&[p.groups, blocks, U8S8_BLOCK], "packed corrections")?,
        })
    }

    pub fn row_len(&self) -> Result<usize> {
        checked_product(&[self.padded_w, self.pixel_len], "conv scratch row")
    }
}

/// Scratch `u8`s of the `u8 x s8` path for `band_rows` output rows per band.
pub(crate) fn u8s8_scratch_len(geom: &ConvGeometry, band_rows: usize) -> Result<usize> {
    let plan = U8S8Plan::new(geom)?;
    let rows = band_rows.clamp(1, geom.output.h);
    let in_rows = (rows - 1)
        .checked_mul(geom.params.stride_h)
        .and_then(|v| v.checked_add(plan.span_h))
        .ok_or(Error::SizeOverflow("conv scratch rows"))?;
    checked_product(&[in_rows, plan.row_len()?], "conv scratch")
}

/// Convolution weights packed for the optimized kernels (see the module doc), borrowing the
/// caller's storage. Packing checks the OHWI weights (length, range `[-127, 127]`) once.
#[derive(Debug, Clone, Copy)]
pub struct PackedConvWeights<'a> {
    geom: ConvGeometry,
    data: &'a [i16],
}

impl<'a> PackedConvWeights<'a> {
    /// `i16`s of storage [`Self::pack`] needs for `geom`.
    pub fn packed_len(geom: &ConvGeometry) -> Result<usize> {
        Ok(Plan::new(geom)?.packed_len)
    }

    /// Packs OHWI `weights` for `geom` into `storage` (exactly [`Self::packed_len`] long).
    pub fn pack(geom: &ConvGeometry, weights: &[i8], storage: &'a mut [i16]) -> Result<Self> {
        check_weights(weights, geom.weights_len)?;
        let plan = Plan::new(geom)?;
        check_len("packed weights storage", plan.packed_len, storage.len())?;
        let p = &geom.params;
        let taps = plan.taps;
        match plan.layout {
            ConvLayout::Depthwise => {
                // [tap][c]; OHWI with one input channel per group is [c][tap].
                let c_n = geom.output.c;
                for c in 0..c_n {
                    for t in 0..taps {
                        storage[t * c_n + c] = weights[c * taps + t] as i16;
                    }
                }
            }
            ConvLayout::General => {
                storage.fill(0);
                let (cin, cout) = (geom.in_per_group, geom.out_per_group);
                for group in 0..p.groups {
                    for ocg in 0..cout {
                        let (b, j) = (ocg / OC_BLOCK, ocg % OC_BLOCK);
                        let oc = group * cout + ocg;
                        let block = (group * plan.blocks + b) * plan.block_len;
                        for t in 0..taps {
                            for ci in 0..cin {
                                let dst = block
                                    + (t * plan.pairs + ci / 2) * 2 * OC_BLOCK
                                    + j * 2
                                    + ci % 2;
                                storage[dst] = weights[(oc * taps + t) * cin + ci] as i16;
                            }
                        }
                    }
                }
            }
        }
        Ok(Self {
            geom: *geom,
            data: storage,
        })
    }

    /// The geometry the weights were packed for.
    pub fn geometry(&self) -> &ConvGeometry {
        &self.geom
    }
}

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
    /// Errors unless every read of the tile is inside `x` and `w`; the AVX2 tile relies on it.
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

/// A tile implementation (portable or AVX2).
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
pub(crate) fn requant_portable(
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
}

/// A depthwise row implementation (portable or AVX2), arguments as [`depthwise_row`].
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

/// The portable kernels.
pub(crate) const PORTABLE: Kernels = Kernels {
    tile: tile_portable,
    requant: requant_portable,
    pix: PIX_TILE,
    depthwise: depthwise_row,
};

/// The portable tile: plain loops over `[i32; 8]` accumulators that LLVM vectorizes; the
/// pixels of the tile share each weight load.
pub(crate) fn tile_portable(a: &TileArgs<'_>, acc: &mut TileAcc) -> Result<()> {
    a.check_bounds()?;
    match a.n_pix {
        6 => tile_portable_n::<6>(a, acc),
        5 => tile_portable_n::<5>(a, acc),
        4 => tile_portable_n::<4>(a, acc),
        3 => tile_portable_n::<3>(a, acc),
        2 => tile_portable_n::<2>(a, acc),
        1 => tile_portable_n::<1>(a, acc),
        _ => return Err(Error::InvalidParameter("conv tile size")),
    }
    Ok(())
}

/// [`tile_portable`] for `MR` pixels (bounds checked by the caller; slicing checks again).
fn tile_portable_n<const MR: usize>(a: &TileArgs<'_>, acc: &mut TileAcc) {
    let per_tap = a.pairs * 2 * OC_BLOCK;
    for b in 0..a.n_blocks {
        let wb = &a.w[b * a.block_len..][..a.block_len];
        let mut s = [[0i32; OC_BLOCK]; MR];
        let mut wi = 0;
        for ky in 0..a.kh {
            for kx in 0..a.kw {
                let xo = a.pix_base + ky * a.row_step + kx * a.col_step;
                let xs: [&[i16]; MR] =
                    core::array::from_fn(|m| &a.x[xo + m * a.pix_step..][..2 * a.pairs]);
                let ws = &wb[wi..][..per_tap];
                for (p, wp) in ws.chunks_exact(2 * OC_BLOCK).enumerate() {
                    for (sm, xm) in s.iter_mut().zip(xs.iter()) {
                        let (x0, x1) = (xm[2 * p] as i32, xm[2 * p + 1] as i32);
                        for (j, sj) in sm.iter_mut().enumerate() {
                            *sj += x0 * wp[2 * j] as i32 + x1 * wp[2 * j + 1] as i32;
                        }
                    }
                }
                wi += per_tap;
            }
        }
        for (sm, am) in s.iter().zip(acc.iter_mut()) {
            am[b * OC_BLOCK..][..OC_BLOCK].copy_from_slice(sm);
        }
    }
}

/// Widens padded input rows `[row0, row0 + rows)` (padded coordinates) of batch `n` into
/// `dst`: `x - zp` as `i16`, zeros for padding and for channel padding.
fn widen_band(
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
            ConvLayout::Depthwise => {
                for (d, &s) in body.iter_mut().zip(src_row) {
                    *d = s as i16 - zp;
                }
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
    let g = packed.geom;
    if g.input != input_shape || g.output != output_shape {
        return Err(Error::ShapeMismatch(
            "conv shapes differ from the packed weights' geometry",
        ));
    }
    check_len("conv input", g.input_len, input.len())?;
    check_len("conv output", g.output_len, output.len())?;
    check_bias(bias, g.output.c)?;
    requant.check(g.output.c)?;
    let plan = Plan::new(&g)?;
    check_len("packed weights", plan.packed_len, packed.data.len())?;
    Ok((g, plan))
}

/// The optimized convolution with a given tile function (portable or AVX2).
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
    let (g, plan) = check_call(
        packed,
        input_shape,
        input,
        bias,
        requant,
        output_shape,
        output,
    )?;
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
    for n in 0..g.input.n {
        let mut oy0 = 0;
        while oy0 < oh {
            let rows = band.min(oh - oy0);
            let in_rows = (rows - 1) * p.stride_h + plan.span_h;
            let x = &mut scratch[..in_rows * row_len];
            widen_band(&g, &plan, input, n, oy0 * p.stride_h, in_rows, x);
            let x = &*x;
            for r in 0..rows {
                let oy = oy0 + r;
                let out_row = &mut output[(n * oh + oy) * ow * oc_n..][..ow * oc_n];
                let x_row = r * p.stride_h * row_len;
                match plan.layout {
                    ConvLayout::General => general_row(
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
            oy0 += rows;
        }
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn general_row(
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

/// The portable optimized convolution (safe code only), bit-exact with the reference.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_portable(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: &mut [i16],
) -> Result<()> {
    conv2d_with(
        &PORTABLE,
        input_shape,
        input,
        packed,
        bias,
        requant,
        output_shape,
        output,
        scratch,
    )
}

/// An implementation of the optimized convolution. Every path gives the reference's bytes;
/// they differ in the packing they run on ([`ConvWeights::pack`] lays the weights out for one)
/// and in the CPU features they need ([`ConvPath::available`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ConvPath {
    /// [`conv2d_portable`] (`i16` packing; any CPU, the ECU's path).
    Portable,
    /// The AVX2 tile of `kernels::x86_64::conv` (`i16` packing, `vpmaddwd`).
    Avx2,
    /// The AVX-VNNI tile of `kernels::x86_64::conv` (`i16` packing, `vpdpwssd`).
    AvxVnni,
    /// `kernels::x86_64::conv_u8s8` (`u8 x s8` packing, AVX-512 VNNI `vpdpbusd`).
    Avx512VnniU8S8,
}

impl ConvPath {
    /// Every path, slowest first.
    pub const ALL: [ConvPath; 4] = [
        ConvPath::Portable,
        ConvPath::Avx2,
        ConvPath::AvxVnni,
        ConvPath::Avx512VnniU8S8,
    ];

    /// Whether this CPU can run the path (detected at run time with `std`, known at compile
    /// time from `target_feature` without; the x86 paths are never available elsewhere).
    pub fn available(self) -> bool {
        match self {
            ConvPath::Portable => true,
            #[cfg(target_arch = "x86_64")]
            ConvPath::Avx2 => crate::kernels::x86_64::avx2_available(),
            #[cfg(target_arch = "x86_64")]
            ConvPath::AvxVnni => crate::kernels::x86_64::avx_vnni_available(),
            #[cfg(target_arch = "x86_64")]
            ConvPath::Avx512VnniU8S8 => crate::kernels::x86_64::conv_u8s8::available(),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// Whether the path uses the `i16` packing ([`PackedConvWeights`]).
    pub fn packs_i16(self) -> bool {
        self != ConvPath::Avx512VnniU8S8
    }

    /// The dispatch rule, the path [`conv2d`] runs when the weights are packed with it:
    /// AVX-512 VNNI `u8 x s8` for every non-depthwise layer (standard, grouped, 1x1, strided,
    /// dilated) when the CPU has it; depthwise layers (one channel in and out per group), for
    /// which the quad layout would waste 3/4 of each dot product, and CPUs without it take the
    /// best `i16` path: AVX-VNNI, else AVX2, else portable.
    pub fn best_for(geom: &ConvGeometry) -> Self {
        if ConvLayout::of(geom) == ConvLayout::General && ConvPath::Avx512VnniU8S8.available() {
            return ConvPath::Avx512VnniU8S8;
        }
        best_i16_path()
    }
}

/// The fastest available path on the `i16` packing: AVX-VNNI, else AVX2, else portable.
pub fn best_i16_path() -> ConvPath {
    if ConvPath::AvxVnni.available() {
        ConvPath::AvxVnni
    } else if ConvPath::Avx2.available() {
        ConvPath::Avx2
    } else {
        ConvPath::Portable
    }
}

/// The fastest available path for a standard (non-depthwise) layer; see
/// [`ConvPath::best_for`], which also takes the layer into account.
pub fn best_path() -> ConvPath {
    if ConvPath::Avx512VnniU8S8.available() {
        ConvPath::Avx512VnniU8S8
    } else {
        best_i16_path()
    }
}

/// Elements of each type a packing needs ([`ConvWeights::packed_len`]); the path's unused
/// types are 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConvPackedLen {
    /// `i16` weights (the `i16` paths).
    pub i16s: usize,
    /// `i8` weights (`u8 x s8`).
    pub i8s: usize,
    /// `i32` per-channel zero-point corrections (`u8 x s8`).
    pub i32s: usize,
}

/// Caller storage for [`ConvWeights::pack`]: each slice exactly as long as
/// [`ConvWeights::packed_len`] says (a slice the path does not use may have any length,
/// empty included, and is left alone).
#[derive(Debug)]
pub struct ConvStorage<'a> {
    /// `i16` weights.
    pub i16s: &'a mut [i16],
    /// `i8` weights.
    pub i8s: &'a mut [i8],
    /// `i32` corrections.
    pub i32s: &'a mut [i32],
}

/// Elements of each type of scratch [`conv2d`] needs ([`conv_scratch_len`]); the path's
/// unused type is 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConvScratchLen {
    /// `i16` widened input (`x - zp`, the `i16` paths).
    pub i16s: usize,
    /// `u8` widened input (`x + 128`, `u8 x s8`).
    pub u8s: usize,
}

/// Caller scratch for [`conv2d`]: the slice of the path's type must hold at least
/// [`conv_scratch_len`] for one output row (more rows per band when it is longer); the other
/// may be empty.
#[derive(Debug)]
pub struct ConvScratch<'a> {
    /// `i16` scratch.
    pub i16s: &'a mut [i16],
    /// `u8` scratch.
    pub u8s: &'a mut [u8],
}

#[derive(Debug, Clone, Copy)]
enum Packed<'a> {
    I16(PackedConvWeights<'a>),
    #[cfg(target_arch = "x86_64")]
    U8S8(crate::kernels::x86_64::conv_u8s8::PackedConvWeightsU8S8<'a>),
}

/// Weights packed for one [`ConvPath`], the operand of the dispatch entry point [`conv2d`].
/// Pack with [`ConvPath::best_for`] to run the fastest exact path of this CPU, or with any
/// path to force it.
#[derive(Debug, Clone, Copy)]
pub struct ConvWeights<'a> {
    path: ConvPath,
    packed: Packed<'a>,
}

/// The error for the x86 paths on other targets.
#[cfg(not(target_arch = "x86_64"))]
const NOT_BUILT: Error = Error::InvalidParameter("conv path not built for this target");

impl<'a> ConvWeights<'a> {
    /// Storage [`Self::pack`] needs for `geom` on `path` (the same on every target, whether
    /// or not the path is built there).
    pub fn packed_len(geom: &ConvGeometry, path: ConvPath) -> Result<ConvPackedLen> {
        if path.packs_i16() {
            return Ok(ConvPackedLen {
                i16s: PackedConvWeights::packed_len(geom)?,
                ..ConvPackedLen::default()
            });
        }
        let plan = U8S8Plan::new(geom)?;
        Ok(ConvPackedLen {
            i16s: 0,
            i8s: plan.packed_len,
            i32s: plan.corr_len,
        })
    }

    /// Packs OHWI `weights` (checked: length, `[-127, 127]`) for `geom` on `path` into
    /// `storage`. Packing does not need the path's CPU features; running does.
    pub fn pack(
        geom: &ConvGeometry,
        path: ConvPath,
        weights: &[i8],
        storage: ConvStorage<'a>,
    ) -> Result<Self> {
        let packed = if path.packs_i16() {
            Packed::I16(PackedConvWeights::pack(geom, weights, storage.i16s)?)
        } else {
            #[cfg(target_arch = "x86_64")]
            {
                Packed::U8S8(
                    crate::kernels::x86_64::conv_u8s8::PackedConvWeightsU8S8::pack(
                        geom,
                        weights,
                        storage.i8s,
                        storage.i32s,
                    )?,
                )
            }
            #[cfg(not(target_arch = "x86_64"))]
            return Err(NOT_BUILT);
        };
        Ok(Self { path, packed })
    }

    /// The path the weights were packed for, which [`conv2d`] runs.
    pub fn path(&self) -> ConvPath {
        self.path
    }

    /// The geometry the weights were packed for.
    pub fn geometry(&self) -> &ConvGeometry {
        match &self.packed {
            Packed::I16(p) => p.geometry(),
            #[cfg(target_arch = "x86_64")]
            Packed::U8S8(p) => p.geometry(),
        }
    }
}

/// Scratch [`conv2d`] needs for `geom` on `path` with `band_rows` output rows per band
/// (`geom.output.h`: the whole map in one band; 1 is the minimum); the same on every target.
pub fn conv_scratch_len(
    geom: &ConvGeometry,
    path: ConvPath,
    band_rows: usize,
) -> Result<ConvScratchLen> {
    if path.packs_i16() {
        return Ok(ConvScratchLen {
            i16s: scratch_len(geom, band_rows)?,
            u8s: 0,
        });
    }
    Ok(ConvScratchLen {
        i16s: 0,
        u8s: u8s8_scratch_len(geom, band_rows)?,
    })
}

/// The dispatch entry point (what the executor calls): runs the path `weights` were packed
/// for ([`ConvWeights::path`]; [`ConvPath::best_for`] gives the fastest). Same checks, errors
/// and output bytes as [`crate::kernels::conv::conv2d_reference`]; an error when the CPU
/// lacks the path's features.
#[allow(clippy::too_many_arguments)]
pub fn conv2d(
    input_shape: Nhwc,
    input: &[i8],
    weights: &ConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: ConvScratch<'_>,
) -> Result<()> {
    match (&weights.packed, weights.path) {
        (Packed::I16(p), ConvPath::Portable) => conv2d_portable(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            output,
            scratch.i16s,
        ),
        #[cfg(target_arch = "x86_64")]
        (Packed::I16(p), ConvPath::Avx2) => crate::kernels::x86_64::conv::conv2d_avx2(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            output,
            scratch.i16s,
        ),
        #[cfg(target_arch = "x86_64")]
        (Packed::I16(p), ConvPath::AvxVnni) => crate::kernels::x86_64::conv::conv2d_avx_vnni(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            output,
            scratch.i16s,
        ),
        #[cfg(target_arch = "x86_64")]
        (Packed::U8S8(p), _) => crate::kernels::x86_64::conv_u8s8::conv2d_avx512_vnni(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            output,
            scratch.u8s,
        ),
        #[cfg(not(target_arch = "x86_64"))]
        _ => Err(NOT_BUILT),
        #[cfg(target_arch = "x86_64")]
        (Packed::I16(_), ConvPath::Avx512VnniU8S8) => Err(Error::InvalidParameter(
            "conv weights packed for another path",
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed_point::{QuantizedMultiplier, Rounding};
    use crate::kernels::conv::{conv2d_reference, Conv2dParams, Padding};
    use crate::kernels::Clamp;

    #[test]
    fn small_scratch_bands_give_the_same_bytes() {
        // 3 channels in (odd: exercises the channel pad), 20 out (a 16-tile and a 4-tail),
        // 7x6 map, 3x3 stride 2 padding (1, 0, 2, 1), zero point -3.
        let p = Conv2dParams {
            stride_h: 2,
            stride_w: 2,
            padding: Padding {
                top: 1,
                bottom: 0,
                left: 2,
                right: 1,
            },
            input_zero_point: -3,
            ..Conv2dParams::square(3)
        };
        let is = Nhwc::new(2, 7, 6, 3);
        let os = p.output_shape(is, 20).unwrap();
        let g = p.geometry(is, os).unwrap();
        let x: Vec<i8> = (0..g.input_len).map(|i| (i * 37 % 255) as i8).collect();
        let w: Vec<i8> = (0..g.weights_len)
            .map(|i| ((i * 53 % 255) as i32 - 127) as i8)
            .collect();
        let bias: Vec<i32> = (0..20).map(|i| i * 100 - 1000).collect();
        let m: Vec<_> = (0..20)
            .map(|i| QuantizedMultiplier::from_real(0.001 * (i + 1) as f64).unwrap())
            .collect();
        let r = Requant {
            multipliers: &m,
            output_zero_point: 5,
            clamp: Clamp { min: -100, max: 90 },
            rounding: Rounding::Double,
        };
        let mut want = vec![0i8; g.output_len];
        conv2d_reference(&p, is, &x, &w, Some(&bias), &r, os, &mut want).unwrap();
        let mut storage = vec![0i16; PackedConvWeights::packed_len(&g).unwrap()];
        let packed = PackedConvWeights::pack(&g, &w, &mut storage).unwrap();
        for band in [1, 2, os.h] {
            let mut scratch = vec![0i16; scratch_len(&g, band).unwrap()];
            let mut got = vec![0i8; g.output_len];
            conv2d_portable(is, &x, &packed, Some(&bias), &r, os, &mut got, &mut scratch).unwrap();
            assert_eq!(got, want, "band {band}");
        }
        for path in ConvPath::ALL.into_iter().filter(|p| p.available()) {
            let len = ConvWeights::packed_len(&g, path).unwrap();
            let (mut s16, mut s8, mut s32) = (
                vec![0i16; len.i16s],
                vec![0i8; len.i8s],
                vec![0i32; len.i32s],
            );
            let storage = ConvStorage {
                i16s: &mut s16,
                i8s: &mut s8,
                i32s: &mut s32,
            };
            let wts = ConvWeights::pack(&g, path, &w, storage).unwrap();
            assert_eq!(wts.path(), path);
            for band in [1, 2, os.h] {
                let sl = conv_scratch_len(&g, path, band).unwrap();
                let (mut a, mut b) = (vec![0i16; sl.i16s], vec![0u8; sl.u8s]);
                let mut got = vec![0i8; g.output_len];
                let scratch = ConvScratch {
                    i16s: &mut a,
                    u8s: &mut b,
                };
                conv2d(is, &x, &wts, Some(&bias), &r, os, &mut got, scratch).unwrap();
                assert_eq!(got, want, "dispatch {path:?} band {band}");
            }
        }
        let mut scratch = vec![0i16; scratch_len(&g, 1).unwrap() - 1];
        let mut got = vec![0i8; g.output_len];
        assert!(
            conv2d_portable(is, &x, &packed, Some(&bias), &r, os, &mut got, &mut scratch).is_err()
        );
    }
}
