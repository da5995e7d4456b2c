//! The Cortex-M DSP depthwise 3x3 row: two channels per 32-bit word of the band (`[col][c]`,
//! `i16`), two accumulators in registers, `smlabb` / `smlatt` (one product each) over the 9
//! taps of one output pixel, the pair's 9 (doubled) weight words gathered once per row; up to
//! `ACC_PIX` pixels are accumulated, then requantized one channel at a time
//! ([`super::requant::requant_column`]). Other kernel sizes, and an odd last channel, run one
//! channel at a time in plain Rust with the same requantization.
//!
//! A 1x1 depthwise layer without padding (a per-channel affine map, e.g. the network's input
//! normalisation) is a table per channel instead
//! ([`crate::kernels::pointwise_depthwise`], shared with the NEON path).

use core::arch::asm;

use super::conv::ACC_PIX;
use super::requant::{requant_column, ChannelQ, OutQ};
use crate::kernels::conv::ConvGeometry;
use crate::kernels::conv_driver::{depthwise_row, Kernels};
use crate::kernels::conv_layout::Plan;
use crate::kernels::Requant;

/// Accumulates the 3x3 taps of one output pixel for a channel pair: input words at `x +
/// ky * rs + kx * cs` bytes, weight words `w[ky * 3 + kx]`.
///
/// # Safety
///
/// Every input word read (`x + 2 * rs + 2 * cs + 4` bytes at most) must be readable; `rs`
/// and `cs` are byte offsets.
#[inline(always)]
unsafe fn taps3x3(acc: &mut [i32; 2], x: *const i16, rs: usize, cs: usize, w: &[u32; 9]) {
    let [mut a0, mut a1] = *acc;
    let cs2 = 2 * cs;
    // Safety: the caller's bounds cover the nine words; `w` is a local array of 9 words;
    // unaligned `ldr` is allowed on Armv7-M (the band is 2-byte aligned).
    unsafe {
        asm!(
            "ldr {v}, [{p}]",
            "ldr {k}, [{w}, #0]",
            "smlabb {a0}, {v}, {k}, {a0}",
            "smlatt {a1}, {v}, {k}, {a1}",
            "ldr {v}, [{p}, {cs}]",
            "ldr {k}, [{w}, #4]",
            "smlabb {a0}, {v}, {k}, {a0}",
            "smlatt {a1}, {v}, {k}, {a1}",
            "ldr {v}, [{p}, {cs2}]",
            "ldr {k}, [{w}, #8]",
            "smlabb {a0}, {v}, {k}, {a0}",
            "smlatt {a1}, {v}, {k}, {a1}",
            "add {p}, {p}, {rs}",
            "ldr {v}, [{p}]",
            "ldr {k}, [{w}, #12]",
            "smlabb {a0}, {v}, {k}, {a0}",
            "smlatt {a1}, {v}, {k}, {a1}",
            "ldr {v}, [{p}, {cs}]",
            "ldr {k}, [{w}, #16]",
            "smlabb {a0}, {v}, {k}, {a0}",
            "smlatt {a1}, {v}, {k}, {a1}",
            "ldr {v}, [{p}, {cs2}]",
            "ldr {k}, [{w}, #20]",
            "smlabb {a0}, {v}, {k}, {a0}",
            "smlatt {a1}, {v}, {k}, {a1}",
            "add {p}, {p}, {rs}",
            "ldr {v}, [{p}]",
            "ldr {k}, [{w}, #24]",
            "smlabb {a0}, {v}, {k}, {a0}",
            "smlatt {a1}, {v}, {k}, {a1}",
            "ldr {v}, [{p}, {cs}]",
            "ldr {k}, [{w}, #28]",
            "smlabb {a0}, {v}, {k}, {a0}",
            "smlatt {a1}, {v}, {k}, {a1}",
            "ldr {v}, [{p}, {cs2}]",
            "ldr {k}, [{w}, #32]",
            "smlabb {a0}, {v}, {k}, {a0}",
            "smlatt {a1}, {v}, {k}, {a1}",
            a0 = inout(reg) a0,
            a1 = inout(reg) a1,
            p = inout(reg) x => _,
            rs = in(reg) rs,
            cs = in(reg) cs,
            cs2 = in(reg) cs2,
            w = in(reg) w.as_ptr(),
            v = out(reg) _,
            k = out(reg) _,
            options(pure, readonly, nostack, preserves_flags),
        );
    }
    *acc = [a0, a1];
}

/// A depthwise output row (module doc).
#[allow(clippy::too_many_arguments)]
pub(crate) fn depthwise_row_dsp(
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
    let p = &g.params;
    let c_n = g.output.c;
    let ow = g.output.w;
    let taps = p.kernel_h * p.kernel_w;
    let row_step = p.dilation_h * plan.padded_w * c_n;
    let col_step = p.dilation_w * c_n;
    let pix_step = p.stride_w * c_n;
    // Every element read is inside `x` and `w`, every write inside `out_row` (checked once
    // per row; the asm relies on it).
    let last = x_row
        + (ow - 1) * pix_step
        + (p.kernel_h - 1) * row_step
        + (p.kernel_w - 1) * col_step
        + c_n;
    if last > x.len() || w.len() < taps * c_n || out_row.len() < ow * c_n {
        return depthwise_row(kernels, g, plan, x, x_row, w, bias, requant, out_row);
    }
    let o = OutQ {
        zero_point: requant.output_zero_point,
        lo: requant.clamp.min as i32,
        hi: requant.clamp.max as i32,
        rounding: requant.rounding,
    };
    let (rs, cs) = (2 * row_step, 2 * col_step);
    let xp = x.as_ptr();
    let mut accs = [[0i32; 2]; ACC_PIX];
    let mut c = 0;
    let three = p.kernel_h == 3 && p.kernel_w == 3;
    while three && c + 1 < c_n {
        let mut wk = [0u32; 9];
        for (t, k) in wk.iter_mut().enumerate() {
            let lo = w[t * c_n + c] as u16 as u32;
            let hi = w[t * c_n + c + 1] as u16 as u32;
            *k = lo | (hi << 16);
        }
        let (b0, b1) = bias.map_or((0, 0), |b| (b[c], b[c + 1]));
        let q0 = ChannelQ::new(requant.multipliers[c], b0, g.depth, &o);
        let q1 = ChannelQ::new(requant.multipliers[c + 1], b1, g.depth, &o);
        let mut ox0 = 0;
        while ox0 < ow {
            let n_px = (ow - ox0).min(ACC_PIX);
            for (m, a) in accs[..n_px].iter_mut().enumerate() {
                let base = x_row + (ox0 + m) * pix_step + c;
                let mut acc = [q0.init, q1.init];
                // Safety: base + 2 * row_step + 2 * col_step + 2 <= last <= x.len() (c + 1 <
                // c_n, ox0 + m < ow).
                unsafe { taps3x3(&mut acc, xp.add(base), rs, cs, &wk) };
                *a = acc;
            }
            let accs = &accs[..n_px];
            requant_column(accs, 0, &q0, &o, out_row, ox0 * c_n + c, c_n);
            requant_column(accs, 1, &q1, &o, out_row, ox0 * c_n + c + 1, c_n);
            ox0 += n_px;
        }
        c += 2;
    }
    // Any other kernel, and an odd last channel of a 3x3: one channel at a time in plain
    // Rust (products of the doubled weights, as above), the same requantization.
    while c < c_n {
        let b = bias.map_or(0, |b| b[c]);
        let q = ChannelQ::new(requant.multipliers[c], b, g.depth, &o);
        let mut ox0 = 0;
        while ox0 < ow {
            let n_px = (ow - ox0).min(ACC_PIX);
            for (m, a) in accs[..n_px].iter_mut().enumerate() {
                let base = x_row + (ox0 + m) * pix_step + c;
                // |q.init + 2 * partial sum| < 2^31 (requant module doc): no overflow.
                let mut acc = q.init;
                for ky in 0..p.kernel_h {
                    let xs = &x[base + ky * row_step..];
                    let ws = &w[ky * p.kernel_w * c_n + c..];
                    for kx in 0..p.kernel_w {
                        acc += xs[kx * col_step] as i32 * ws[kx * c_n] as i32;
                    }
                }
                a[0] = acc;
            }
            requant_column(&accs[..n_px], 0, &q, &o, out_row, ox0 * c_n + c, c_n);
            ox0 += n_px;
        }
        c += 1;
    }
}
