//! Armv8.2 dot product convolution: `s8 x s8` dot products of four channels (`sdot` on
//! `i32x4`), bit-exact with [`crate::kernels::conv::conv2d_reference`].
//!
//! The dispatch entry point [`crate::kernels::conv_dispatch::conv2d`] runs this path for
//! every non-depthwise layer when the CPU has FEAT_DotProd (the conv entries of
//! [`KernelTable::detect`](crate::kernels::table::KernelTable::detect)).
//!
//! Exactness: the input stays `x` in `[-128, 127]` (padding holds the zero point `zp`, also
//! an `i8`), weights `s8` in `[-127, 127]`. `sdot` adds the four `s8 x s8` products of each
//! lane into its `i32` without intermediate saturation or rounding (`|sum| <= 4 * 128 * 127`
//! per step), so the lane holds `sum x * w` exactly under the depth bound. The true
//! accumulator is `sum (x - zp) * w = sum x * w - zp * sum w`; the second term is one
//! constant per output channel (padding is `zp`, so padded taps contribute `zp * w - zp * w
//! = 0`), computed at packing and subtracted in the tile. Requantization: NEON
//! (`super::requant`, the scalar one where it does not apply).
//!
//! Layout: the sizes of the `u8 x s8` packing (`conv_layout::U8S8Plan`): weights
//! `[group][block of 16 oc][tap][channel quad][16 oc][4]` (`s8`, zero for padded channels
//! and output channels), scratch `[row][padded col][group][in_c rounded up to 4]` (`x` as its
//! byte, zero in the channel padding). Tile: up to 6 pixels x 16 output channels (24 `i32x4`
//! accumulators, 4 weight registers, one broadcast quad per pixel).
//!
//! `core::arch::aarch64::vdotq_s32` is unstable on the toolchain (`stdarch_neon_dotprod`):
//! `sdot` is one `asm!` instruction inside a `#[target_feature(enable = "dotprod")]`
//! function.

use super::requant::requant_neon;
use crate::error::{check_len, Error, Result};
use crate::kernels::conv::{check_bias, ConvGeometry};
use crate::kernels::conv_driver::TileChannels;
use crate::kernels::conv_layout::{
    pack_quads, u8s8_scratch_len, U8S8Plan as Plan, OC_TILE, U8S8_BLOCK,
};
use crate::kernels::{Nhwc, Requant};
use core::arch::aarch64::{
    int32x4_t, int8x16_t, vdupq_n_s32, vld1q_s32, vld1q_s8, vreinterpretq_s8_s32, vst1q_s32,
    vsubq_s32,
};
use core::arch::asm;

/// Output channels per block (four `i32x4`).
const BLOCK: usize = U8S8_BLOCK;
/// Pixels per tile.
const PIX: usize = 6;

const NO_DOTPROD: Error = Error::InvalidParameter("Armv8.2 dot product not available on this CPU");

/// Weights packed for the dot product path, in caller storage: `s8` data and one `i32`
/// correction (`zp * sum w`) per (padded) output channel.
#[derive(Debug, Clone, Copy)]
pub struct PackedConvWeightsS8<'a> {
    geom: ConvGeometry,
    data: &'a [i8],
    corr: &'a [i32],
}

impl<'a> PackedConvWeightsS8<'a> {
    /// Packs OHWI `weights` (checked: length, `[-127, 127]`) into the caller's storage
    /// (`U8S8Plan`'s lengths: `packed_len` bytes, `corr_len` corrections).
    pub fn pack(
        geom: &ConvGeometry,
        weights: &[i8],
        storage: &'a mut [i8],
        corr: &'a mut [i32],
    ) -> Result<Self> {
        // Signed x signed: the correction is the input zero point itself, in [-128, 127].
        pack_quads(geom, weights, storage, corr, geom.params.input_zero_point)?;
        Ok(Self {
            geom: *geom,
            data: storage,
            corr,
        })
    }

    /// The view [`Self::pack`] returned over the same storage, without packing again (the
    /// caller checked the lengths; see `ConvWeights::packed_before`).
    pub(crate) fn packed_before(geom: &ConvGeometry, data: &'a [i8], corr: &'a [i32]) -> Self {
        Self {
            geom: *geom,
            data,
            corr,
        }
    }

    /// The geometry the weights were packed for.
    pub fn geometry(&self) -> &ConvGeometry {
        &self.geom
    }
}

struct Tile<'a> {
    x: &'a [u8],
    pix_base: usize,
    pix_step: usize,
    n_pix: usize,
    kh: usize,
    kw: usize,
    row_step: usize,
    col_step: usize,
    quads: usize,
    w: &'a [i8],
    corr: &'a [i32],
}

/// Tile accumulators: `[pixel][oc]` (the first 16 of each row).
type Acc = [[i32; OC_TILE]; PIX];

impl Tile<'_> {
    fn check_bounds(&self, block_len: usize) -> Result<()> {
        let last = (self.n_pix.checked_sub(1))
            .and_then(|m| m.checked_mul(self.pix_step))
            .and_then(|v| v.checked_add(self.pix_base))
            .and_then(|v| v.checked_add((self.kh.checked_sub(1)?).checked_mul(self.row_step)?))
            .and_then(|v| v.checked_add((self.kw.checked_sub(1)?).checked_mul(self.col_step)?))
            .and_then(|v| v.checked_add(4 * self.quads));
        let ok = (1..=PIX).contains(&self.n_pix)
            && block_len == self.kh * self.kw * self.quads * 4 * BLOCK
            && self.w.len() >= block_len
            && self.corr.len() >= BLOCK
            && matches!(last, Some(l) if l <= self.x.len());
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidParameter("conv tile outside its buffers"))
        }
    }
}

/// `acc + dot4(w, x)` per `i32` lane: one `sdot`.
///
/// # Safety
///
/// The CPU must have FEAT_DotProd.
#[target_feature(enable = "neon,dotprod")]
#[inline]
unsafe fn sdot(acc: int32x4_t, w: int8x16_t, x: int8x16_t) -> int32x4_t {
    let mut a = acc;
    // Safety: a register-only instruction (no memory, no flags, no stack); the caller
    // guarantees the feature.
    unsafe {
        asm!(
            "sdot {a:v}.4s, {w:v}.16b, {x:v}.16b",
            a = inout(vreg) a,
            w = in(vreg) w,
            x = in(vreg) x,
            options(pure, nomem, nostack, preserves_flags)
        );
    }
    a
}

/// `MR` pixels x 16 output channels.
///
/// # Safety
///
/// FEAT_DotProd must be available and `t.check_bounds(block_len)` must have passed with
/// `t.n_pix == MR`.
#[target_feature(enable = "neon,dotprod")]
unsafe fn tile_n<const MR: usize>(t: &Tile<'_>, acc: &mut Acc) {
    let mut s: [[int32x4_t; 4]; MR] = [[vdupq_n_s32(0); 4]; MR];
    let x = t.x.as_ptr();
    let mut wp = t.w.as_ptr();
    for ky in 0..t.kh {
        for kx in 0..t.kw {
            let xo = t.pix_base + ky * t.row_step + kx * t.col_step;
            for q in 0..t.quads {
                // Safety: the (tap, quad) weights are 64 bytes inside the block (check_bounds).
                let w: [int8x16_t; 4] =
                    core::array::from_fn(|i| unsafe { vld1q_s8(wp.add(16 * i)) });
                for (m, sm) in s.iter_mut().enumerate() {
                    // Safety: the quad at xo + m * pix_step + 4q is inside `t.x`; unaligned.
                    let quad = unsafe {
                        (x.add(xo + m * t.pix_step + 4 * q) as *const i32).read_unaligned()
                    };
                    let xb = vreinterpretq_s8_s32(vdupq_n_s32(quad));
                    for (si, wi) in sm.iter_mut().zip(w.iter()) {
                        // Safety: the caller guarantees FEAT_DotProd.
                        *si = unsafe { sdot(*si, *wi, xb) };
                    }
                }
                // Safety: at most one past the block's end.
                wp = unsafe { wp.add(4 * BLOCK) };
            }
        }
    }
    // Safety: `corr` has at least 16 i32s (check_bounds); each `acc[m]` has 16.
    let corr: [int32x4_t; 4] =
        core::array::from_fn(|i| unsafe { vld1q_s32(t.corr[4 * i..].as_ptr()) });
    for (sm, am) in s.iter().zip(acc.iter_mut()) {
        for i in 0..4 {
            unsafe { vst1q_s32(am[4 * i..].as_mut_ptr(), vsubq_s32(sm[i], corr[i])) };
        }
    }
}

fn run_tile(t: &Tile<'_>, block_len: usize, acc: &mut Acc) -> Result<()> {
    if !super::dotprod_available() {
        return Err(NO_DOTPROD);
    }
    t.check_bounds(block_len)?;
    // Safety: the feature is available and the reads are in bounds (checked above).
    unsafe {
        match t.n_pix {
            6 => tile_n::<6>(t, acc),
            5 => tile_n::<5>(t, acc),
            4 => tile_n::<4>(t, acc),
            3 => tile_n::<3>(t, acc),
            2 => tile_n::<2>(t, acc),
            _ => tile_n::<1>(t, acc),
        }
    }
    Ok(())
}

/// The `s8 x s8` dot product convolution (any geometry; depthwise runs, but wastes 3/4 of
/// each quad). Errors without FEAT_DotProd; otherwise the checks, errors and bytes of the
/// reference. `scratch` holds the band as bytes (`conv_layout::u8s8_scratch_len`).
#[allow(clippy::too_many_arguments)]
pub fn conv2d_dotprod(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeightsS8<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    if !super::dotprod_available() {
        return Err(NO_DOTPROD);
    }
    check_len("conv output", packed.geom.output_len, output.len())?;
    let all = 0..packed.geom.input.n * packed.geom.output.h;
    conv2d_dotprod_rows(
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

/// [`conv2d_dotprod`] for the output rows `rows` only (global rows `n * out_h + oy`, so a
/// range may span images of a batch), into `output` holding exactly those rows: those rows'
/// bytes of the whole convolution (the engine's workers run one range each).
#[allow(clippy::too_many_arguments)]
pub fn conv2d_dotprod_rows(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeightsS8<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    rows: core::ops::Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    if !super::dotprod_available() {
        return Err(NO_DOTPROD);
    }
    let g = packed.geom;
    if g.input != input_shape || g.output != output_shape {
        return Err(Error::ShapeMismatch(
            "conv shapes differ from the packed weights' geometry",
        ));
    }
    check_len("conv input", g.input_len, input.len())?;
    let out_len = crate::kernels::conv_driver::rows_len(&g, &rows)?;
    check_len("conv output rows", out_len, output.len())?;
    check_bias(bias, g.output.c)?;
    requant.check(g.output.c)?;
    let plan = Plan::new(&g)?;
    check_len("packed weights", plan.packed_len, packed.data.len())?;
    check_len("packed corrections", plan.corr_len, packed.corr.len())?;
    let min_len = u8s8_scratch_len(&g, 1)?;
    if scratch.len() < min_len {
        return Err(Error::BufferLength {
            what: "conv scratch",
            expected: min_len,
            actual: scratch.len(),
        });
    }
    let p = g.params;
    let row_len = plan.row_len()?;
    let (oh, ow, oc_n) = (g.output.h, g.output.w, g.output.c);
    let band = ((scratch.len() / row_len - plan.span_h) / p.stride_h + 1).min(oh);
    let cout = g.out_per_group;
    let mut acc: Acc = [[0i32; OC_TILE]; PIX];
    let mut gr = rows.start;
    while gr < rows.end {
        let (n, oy0) = (gr / oh, gr % oh);
        let rows_here = band.min(oh - oy0).min(rows.end - gr);
        let in_rows = (rows_here - 1) * p.stride_h + plan.span_h;
        let x = &mut scratch[..in_rows * row_len];
        widen_band(&g, &plan, input, n, oy0 * p.stride_h, in_rows, x);
        let x = &*x;
        for r in 0..rows_here {
            let out_row = &mut output[(gr - rows.start + r) * ow * oc_n..][..ow * oc_n];
            let x_row = r * p.stride_h * row_len;
            for group in 0..p.groups {
                for b in 0..plan.blocks {
                    let blk = group * plan.blocks + b;
                    let oc0 = b * BLOCK;
                    let n_oc = (cout - oc0).min(BLOCK);
                    let ch = TileChannels::new(group * cout + oc0, n_oc, bias, requant);
                    let mut ox = 0;
                    while ox < ow {
                        let n_pix = (ow - ox).min(PIX);
                        let t = Tile {
                            x,
                            pix_base: x_row + ox * p.stride_w * plan.pixel_len + group * plan.in_q,
                            pix_step: p.stride_w * plan.pixel_len,
                            n_pix,
                            kh: p.kernel_h,
                            kw: p.kernel_w,
                            row_step: p.dilation_h * plan.padded_w * plan.pixel_len,
                            col_step: p.dilation_w * plan.pixel_len,
                            quads: plan.quads,
                            w: &packed.data[blk * plan.block_len..],
                            corr: &packed.corr[blk * BLOCK..],
                        };
                        run_tile(&t, plan.block_len, &mut acc)?;
                        for (m, am) in acc.iter().enumerate().take(n_pix) {
                            let base = (ox + m) * oc_n + ch.oc0;
                            requant_neon(&ch, am, requant, &mut out_row[base..][..n_oc]);
                        }
                        ox += n_pix;
                    }
                }
            }
        }
        gr += rows_here;
    }
    Ok(())
}

/// Widens padded rows `[row0, row0 + rows)` of batch `n`: `x` as its byte, the zero point in
/// the padding, 0 in the channel padding (whose weights are 0).
fn widen_band(
    g: &ConvGeometry,
    plan: &Plan,
    input: &[i8],
    n: usize,
    row0: usize,
    rows: usize,
    dst: &mut [u8],
) {
    let p = &g.params;
    let (ih, iw, ic) = (g.input.h, g.input.w, g.input.c);
    let pad = p.input_zero_point as i8 as u8;
    let cin = g.in_per_group;
    let row_len = plan.padded_w * plan.pixel_len;
    for r in 0..rows {
        let drow = &mut dst[r * row_len..][..row_len];
        let py = row0 + r;
        let real_row = py >= p.padding.top && py - p.padding.top < ih;
        for (pc, dpix) in drow.chunks_exact_mut(plan.pixel_len).enumerate() {
            let real = real_row && pc >= p.padding.left && pc - p.padding.left < iw;
            if !real {
                for dg in dpix.chunks_exact_mut(plan.in_q) {
                    dg[..cin].fill(pad);
                    dg[cin..].fill(0);
                }
                continue;
            }
            let (iy, ix) = (py - p.padding.top, pc - p.padding.left);
            let src = &input[((n * ih + iy) * iw + ix) * ic..][..ic];
            if plan.in_q == cin {
                // The padded pixel is exactly the input pixel: one straight copy.
                for (d, &s) in dpix.iter_mut().zip(src) {
                    *d = s as u8;
                }
                continue;
            }
            for (dg, sg) in dpix.chunks_exact_mut(plan.in_q).zip(src.chunks_exact(cin)) {
                for (d, &s) in dg.iter_mut().zip(sg) {
                    *d = s as u8;
                }
                dg[cin..].fill(0);
            }
        }
    }
}
