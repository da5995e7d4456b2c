//! The Cortex-M DSP convolution (general layout): the shared driver (`kernels::conv_driver`:
//! checks, bands, widening) with its own output row.
//!
//! Register tile: 2 output pixels x 2 output channels, four `i32` accumulators that stay in
//! registers for the whole reduction. Per input channel pair: one `ldrd` of the two channels'
//! weight words (the packing's `[pair][8 oc][2]` puts them side by side), one `ldr` of each
//! pixel's input word, four `smlad` (two `i16 x i16` products each): 7 instructions for 8
//! MACs, unrolled by 4 pairs. When the columns of a kernel row are contiguous in the band
//! (one group, unit column dilation: the padded pixel is exactly the group's channels) the
//! pairs of a whole kernel row are one run (`kw * pairs`; a 1x1 conv is a single run), else one
//! run per tap. The accumulators start at the bias (integer addition: the reference's sum) and
//! are requantized by [`super::requant`].
//!
//! Exactness of the products as the portable path: `x - zp` in `[-255, 255]`, weights in
//! `[-127, 127]`, so each `smlad` adds at most `2 * 32385` and the sums stay within the
//! depth bound of `i32`.

use core::arch::asm;

use super::requant::{requant_column, ChannelQ, OutQ};
use crate::error::{Error, Result};
use crate::kernels::conv::ConvGeometry;
use crate::kernels::conv_driver::{
    conv2d_rows_with, conv2d_with, general_row, requant_scalar, Kernels, TileChannels,
};
use crate::kernels::conv_layout::{PackedConvWeights, Plan, OC_BLOCK, OC_TILE, PIX_TILE};
use crate::kernels::pointwise_depthwise;
use crate::kernels::portable::conv::tile_portable;
use crate::kernels::{Nhwc, Requant};

/// The DSP kernels: its general row and depthwise row; the portable tile and the generic
/// depthwise code serve the fallbacks (weights not 4-byte aligned, depthwise kernels other
/// than 3x3), with [`requant_halved`] for their doubled accumulators.
pub(crate) const DSP: Kernels = Kernels {
    tile: tile_portable,
    requant: requant_halved,
    pix: PIX_TILE,
    depthwise: super::depthwise::depthwise_row_dsp,
    general: general_row_dsp,
    widen: super::widen::widen_dsp,
};

/// [`requant_scalar`] of accumulators over doubled weights: `acc` is twice the sum of
/// products (even, and `|acc| < 2^31`), so `acc >> 1` is the sum exactly.
pub(crate) fn requant_halved(
    ch: &TileChannels,
    acc: &[i32; OC_TILE],
    requant: &Requant<'_>,
    out: &mut [i8],
) {
    let mut half = [0i32; OC_TILE];
    for (h, &a) in half.iter_mut().zip(acc) {
        *h = a >> 1;
    }
    requant_scalar(ch, &half, requant, out);
}

/// The Cortex-M DSP convolution, bit-exact with the reference (same checks, errors, bytes),
/// on weights packed for [`crate::kernels::conv_dispatch::ConvPath::Thumbv7emDsp`] (doubled;
/// only the dispatch packs them, hence crate-private).
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d_dsp(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: &mut [i16],
) -> Result<()> {
    if pointwise_depthwise::fits(packed.geometry()) {
        return pointwise_depthwise::conv2d_depthwise_1x1(
            input_shape,
            input,
            packed,
            bias,
            requant,
            output_shape,
            output,
            scratch,
            2,
        );
    }
    conv2d_with(
        &DSP,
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

/// [`conv2d_dsp`] for the output rows `rows` only (global rows `n * out_h + oy`), into
/// `output` holding exactly those rows: what the transposed convolution's phases run a band
/// at a time (`kernels::transpose_conv_phases`). A 1x1 depthwise layer takes the DSP
/// depthwise row here, not the whole layer's per-channel tables; the bytes are the same.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d_dsp_rows(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    rows: core::ops::Range<usize>,
    output: &mut [i8],
    scratch: &mut [i16],
) -> Result<()> {
    conv2d_rows_with(
        &DSP,
        input_shape,
        input,
        packed,
        bias,
        requant,
        output_shape,
        rows,
        output,
        scratch,
    )
}

/// Accumulates `n` channel pairs into the 2 x 2 tile `acc` (`[px0 oc0, px0 oc1, px1 oc0, px1
/// oc1]`): pixel `m`'s input words from `x[m]`, the two channels' weight words from `w`,
/// consecutive pairs 16 `i16`s apart.
///
/// # Safety
///
/// `x[0]` and `x[1]` must be readable for `2 * n` `i16`s and `w` for `16 * (n - 1) + 4`
/// `i16`s when `n > 0`; `w` must be 4-byte aligned (`ldrd`).
#[inline(always)]
unsafe fn mac_2x2(acc: &mut [i32; 4], x: [*const i16; 2], w: *const i16, n: usize) {
    let [mut a0, mut a1, mut a2, mut a3] = *acc;
    let (mut x0, mut x1, mut wp) = (x[0], x[1], w);
    let n4 = n / 4;
    if n4 > 0 {
        // Safety: the caller's bounds cover the 4 * n4 pairs read here; `w` is 4-aligned and
        // steps by 32 bytes.
        unsafe {
            asm!(
                "2:",
                "ldrd {w0}, {w1}, [{wp}], #32",
                "ldr {v0}, [{x0}], #4",
                "ldr {v1}, [{x1}], #4",
                "smlad {a0}, {v0}, {w0}, {a0}",
                "smlad {a1}, {v0}, {w1}, {a1}",
                "smlad {a2}, {v1}, {w0}, {a2}",
                "smlad {a3}, {v1}, {w1}, {a3}",
                "ldrd {w0}, {w1}, [{wp}], #32",
                "ldr {v0}, [{x0}], #4",
                "ldr {v1}, [{x1}], #4",
                "smlad {a0}, {v0}, {w0}, {a0}",
                "smlad {a1}, {v0}, {w1}, {a1}",
                "smlad {a2}, {v1}, {w0}, {a2}",
                "smlad {a3}, {v1}, {w1}, {a3}",
                "ldrd {w0}, {w1}, [{wp}], #32",
                "ldr {v0}, [{x0}], #4",
                "ldr {v1}, [{x1}], #4",
                "smlad {a0}, {v0}, {w0}, {a0}",
                "smlad {a1}, {v0}, {w1}, {a1}",
                "smlad {a2}, {v1}, {w0}, {a2}",
                "smlad {a3}, {v1}, {w1}, {a3}",
                "ldrd {w0}, {w1}, [{wp}], #32",
                "ldr {v0}, [{x0}], #4",
                "ldr {v1}, [{x1}], #4",
                "smlad {a0}, {v0}, {w0}, {a0}",
                "smlad {a1}, {v0}, {w1}, {a1}",
                "smlad {a2}, {v1}, {w0}, {a2}",
                "smlad {a3}, {v1}, {w1}, {a3}",
                "subs {n}, {n}, #1",
                "bne 2b",
                a0 = inout(reg) a0,
                a1 = inout(reg) a1,
                a2 = inout(reg) a2,
                a3 = inout(reg) a3,
                x0 = inout(reg) x0,
                x1 = inout(reg) x1,
                wp = inout(reg) wp,
                n = inout(reg) n4 => _,
                w0 = out(reg) _,
                w1 = out(reg) _,
                v0 = out(reg) _,
                v1 = out(reg) _,
                options(readonly, nostack),
            );
        }
    }
    let rest = n % 4;
    if rest > 0 {
        // Safety: as above, for the last `rest` pairs.
        unsafe {
            asm!(
                "2:",
                "ldrd {w0}, {w1}, [{wp}], #32",
                "ldr {v0}, [{x0}], #4",
                "ldr {v1}, [{x1}], #4",
                "smlad {a0}, {v0}, {w0}, {a0}",
                "smlad {a1}, {v0}, {w1}, {a1}",
                "smlad {a2}, {v1}, {w0}, {a2}",
                "smlad {a3}, {v1}, {w1}, {a3}",
                "subs {n}, {n}, #1",
                "bne 2b",
                a0 = inout(reg) a0,
                a1 = inout(reg) a1,
                a2 = inout(reg) a2,
                a3 = inout(reg) a3,
                x0 = inout(reg) x0 => _,
                x1 = inout(reg) x1 => _,
                wp = inout(reg) wp => _,
                n = inout(reg) rest => _,
                w0 = out(reg) _,
                w1 = out(reg) _,
                v0 = out(reg) _,
                v1 = out(reg) _,
                options(readonly, nostack),
            );
        }
    }
    *acc = [a0, a1, a2, a3];
}

/// Pixels accumulated before a requantization pass.
pub(crate) const ACC_PIX: usize = 32;

/// One channel pair of [`mac_2x2`], as asm text: weights, both pixels' inputs, four `smlad`.
macro_rules! pair_2x2 {
    () => {
        concat!(
            "ldrd {w0}, {w1}, [{wp}], #32\n",
            "ldr {v0}, [{x0}], #4\n",
            "ldr {v1}, [{x1}], #4\n",
            "smlad {a0}, {v0}, {w0}, {a0}\n",
            "smlad {a1}, {v0}, {w1}, {a1}\n",
            "smlad {a2}, {v1}, {w0}, {a2}\n",
            "smlad {a3}, {v1}, {w1}, {a3}\n",
        )
    };
}

/// [`mac_2x2`] over three kernel rows of 6 pairs each, fully unrolled: the inputs step by
/// `adj` bytes between rows (the row step less the 24 bytes a row reads), the weights run on.
///
/// # Safety
///
/// Row `r` (0..3) reads 6 input words at `x[m] + r * (adj + 24)` bytes for both pixels and
/// the weights continue from `w` for 18 pairs (`16 * 17 + 4` `i16`s); all must be readable
/// and `w` 4-byte aligned.
#[inline(always)]
unsafe fn mac_2x2_3x6(acc: &mut [i32; 4], x: [*const i16; 2], w: *const i16, adj: usize) {
    let [mut a0, mut a1, mut a2, mut a3] = *acc;
    // Safety: the caller's bounds; register-only otherwise, flags untouched.
    unsafe {
        asm!(
            pair_2x2!(), pair_2x2!(), pair_2x2!(), pair_2x2!(), pair_2x2!(), pair_2x2!(),
            "add {x0}, {x0}, {adj}",
            "add {x1}, {x1}, {adj}",
            pair_2x2!(), pair_2x2!(), pair_2x2!(), pair_2x2!(), pair_2x2!(), pair_2x2!(),
            "add {x0}, {x0}, {adj}",
            "add {x1}, {x1}, {adj}",
            pair_2x2!(), pair_2x2!(), pair_2x2!(), pair_2x2!(), pair_2x2!(), pair_2x2!(),
            a0 = inout(reg) a0,
            a1 = inout(reg) a1,
            a2 = inout(reg) a2,
            a3 = inout(reg) a3,
            x0 = inout(reg) x[0] => _,
            x1 = inout(reg) x[1] => _,
            wp = inout(reg) w => _,
            adj = in(reg) adj,
            w0 = out(reg) _,
            w1 = out(reg) _,
            v0 = out(reg) _,
            v1 = out(reg) _,
            options(readonly, nostack, preserves_flags),
        );
    }
    *acc = [a0, a1, a2, a3];
}

/// A general-layout output row with the 2 x 2 `smlad` tile (module doc). Falls back to the
/// portable tile ([`general_row`]) when the packed weights are not 4-byte aligned (the
/// dispatch's packing aligns them; a caller packing by hand may not).
#[allow(clippy::too_many_arguments)]
pub(crate) fn general_row_dsp(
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
    if !(w.as_ptr() as usize).is_multiple_of(4) {
        return general_row(kernels, g, plan, x, x_row, w, bias, requant, out_row);
    }
    let p = &g.params;
    let (ow, oc_n) = (g.output.w, g.output.c);
    let pairs = plan.pairs;
    let row_step = p.dilation_h * plan.padded_w * plan.pixel_len;
    let col_step = p.dilation_w * plan.pixel_len;
    let pix_step = p.stride_w * plan.pixel_len;
    // One run per kernel row when its taps are contiguous in the band, else one per tap.
    let contiguous = col_step == 2 * pairs;
    let (runs, run_len) = if contiguous {
        (1, p.kernel_w * pairs)
    } else {
        (p.kernel_w, pairs)
    };
    // Every read below is inside `x` and `w` (checked once per row; the asm relies on it).
    let last_x = (ow - 1) * pix_step
        + (p.groups - 1) * plan.in_pad
        + (p.kernel_h - 1) * row_step
        + (p.kernel_w - 1) * col_step
        + 2 * pairs;
    let w_len = p.groups * plan.blocks * plan.block_len;
    let out_len = ow * oc_n;
    if x_row + last_x > x.len() || w_len > w.len() || out_len > out_row.len() || pairs == 0 {
        return Err(Error::InvalidParameter("conv row outside its buffers"));
    }
    let o = OutQ {
        zero_point: requant.output_zero_point,
        lo: requant.clamp.min as i32,
        hi: requant.clamp.max as i32,
        rounding: requant.rounding,
    };
    // Three kernel rows of 6 contiguous pairs (3x3 over 3 or 4 input channels, the network's
    // first layer): one unrolled asm block per tile.
    let short3 = contiguous && p.kernel_h == 3 && run_len == 6 && 2 * row_step >= 24;
    let row = Row {
        g,
        plan,
        requant,
        bias,
        o,
        xp: x.as_ptr(),
        wp: w.as_ptr(),
        x_row,
        pix_step,
        row_step,
        col_step,
        runs,
        run_len,
    };
    // Two copies of the tile loop, so that the general one compiles as if the other did not
    // exist (one loop with both cases measured 8 % slower on shape a).
    if short3 {
        row_tiles::<true>(&row, out_row);
    } else {
        row_tiles::<false>(&row, out_row);
    }
    Ok(())
}

/// The operands of one general row, for [`row_tiles`].
struct Row<'r> {
    g: &'r ConvGeometry,
    plan: &'r Plan,
    requant: &'r Requant<'r>,
    bias: Option<&'r [i32]>,
    o: OutQ,
    xp: *const i16,
    wp: *const i16,
    x_row: usize,
    pix_step: usize,
    row_step: usize,
    col_step: usize,
    runs: usize,
    run_len: usize,
}

/// The tiles of one general row ([`general_row_dsp`] checked every bound the asm relies on);
/// `SHORT3`: three kernel rows of 6 pairs, unrolled ([`mac_2x2_3x6`]).
#[inline(always)]
fn row_tiles<const SHORT3: bool>(t: &Row<'_>, out_row: &mut [i8]) {
    let (g, plan, requant, bias, o) = (t.g, t.plan, t.requant, t.bias, &t.o);
    let (xp, wp, x_row, pix_step, row_step, col_step, runs, run_len) = (
        t.xp, t.wp, t.x_row, t.pix_step, t.row_step, t.col_step, t.runs, t.run_len,
    );
    let p = &g.params;
    let (ow, oc_n) = (g.output.w, g.output.c);
    let cout = g.out_per_group;
    let pairs = plan.pairs;
    // Phase 1 accumulates up to ACC_PIX pixels x 2 channels into `accs`; phase 2 requantizes
    // them one channel at a time (its constants then stay in registers).
    let mut accs = [[0i32; 2]; ACC_PIX];
    for group in 0..p.groups {
        let mut ocg = 0;
        while ocg < cout {
            let two_oc = ocg + 1 < cout;
            let (b, j) = (ocg / OC_BLOCK, ocg % OC_BLOCK);
            let w_tile = (group * plan.blocks + b) * plan.block_len + 2 * j;
            let oc = group * cout + ocg;
            let oc1 = if two_oc { oc + 1 } else { oc };
            let q0 = ChannelQ::new(
                requant.multipliers[oc],
                bias.map_or(0, |v| v[oc]),
                g.depth,
                o,
            );
            let q1 = ChannelQ::new(
                requant.multipliers[oc1],
                bias.map_or(0, |v| v[oc1]),
                g.depth,
                o,
            );
            let mut ox0 = 0;
            while ox0 < ow {
                let n_px = (ow - ox0).min(ACC_PIX);
                let mut m = 0;
                while m < n_px {
                    let two_px = m + 1 < n_px;
                    let x0 = x_row + (ox0 + m) * pix_step + group * plan.in_pad;
                    let x1 = if two_px { x0 + pix_step } else { x0 };
                    let mut acc = [q0.init, q1.init, q0.init, q1.init];
                    if SHORT3 {
                        // Safety: as the general case below, for the three kernel rows of 6
                        // pairs each (contiguous runs: the weights of row ky + 1 follow row
                        // ky's), the pointers stepped by `row_step` between rows.
                        unsafe {
                            mac_2x2_3x6(
                                &mut acc,
                                [xp.add(x0), xp.add(x1)],
                                wp.add(w_tile),
                                2 * row_step - 24,
                            );
                        }
                    }
                    for ky in 0..if SHORT3 { 0 } else { p.kernel_h } {
                        for r in 0..runs {
                            let xo = ky * row_step + r * col_step;
                            let wo = w_tile + (ky * p.kernel_w + r) * pairs * 2 * OC_BLOCK;
                            // Safety: x0 + xo + 2 * run_len <= x_row + last_x <= x.len() (and
                            // x1 likewise: x1 <= x0 + pix_step, the last pixel's base at most);
                            // the weight run ends inside the tile's block (wo + 16 * (run_len
                            // - 1) + 4 <= w_tile - 2j + block_len <= w_len); `w` is 4-aligned
                            // and every offset is a multiple of 2 i16s.
                            unsafe {
                                mac_2x2(
                                    &mut acc,
                                    [xp.add(x0 + xo), xp.add(x1 + xo)],
                                    wp.add(wo),
                                    run_len,
                                );
                            }
                        }
                    }
                    accs[m] = [acc[0], acc[1]];
                    if two_px {
                        accs[m + 1] = [acc[2], acc[3]];
                    }
                    m += 2;
                }
                let accs = &accs[..n_px];
                requant_column(accs, 0, &q0, o, out_row, ox0 * oc_n + oc, oc_n);
                if two_oc {
                    requant_column(accs, 1, &q1, o, out_row, ox0 * oc_n + oc1, oc_n);
                }
                ox0 += n_px;
            }
            ocg += 2;
        }
    }
}
