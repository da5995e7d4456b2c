//! NEON depthwise convolution row on the driver's depthwise layout (band `[col][c]` of
//! `x - zp` as `i16`, weights `[tap][c]`): 16 channels per step, `smlal` / `smlal2` (`i16 x
//! i16 -> i32`, exact: `|x - zp| <= 255`, `|w| <= 127`) into four `i32x4` accumulators per
//! pixel, then the arch's requantization of the 16 channels. For 3x3 kernels the 18 weight
//! vectors of the chunk are loaded once per row and stay in registers. A chunk of fewer than
//! 16 channels (the last one when the count is not a multiple of 16) runs the driver's
//! generic `depthwise_chunk`.

use crate::kernels::conv::ConvGeometry;
use crate::kernels::conv_driver::{depthwise_chunk, Kernels, TileChannels};
use crate::kernels::conv_layout::{Plan, OC_TILE};
use crate::kernels::Requant;
use core::arch::aarch64::{
    int16x8_t, int32x4_t, vdupq_n_s32, vget_low_s16, vld1q_s16, vmlal_s16, vst1q_s32,
};
use core::arch::asm;

/// Offsets of one row's reads for a chunk starting at channel `c0`.
struct Row {
    /// Band offset of pixel 0's first tap, channel `c0`.
    base: usize,
    /// Band offset between output pixels.
    pix_step: usize,
    row_step: usize,
    col_step: usize,
    kh: usize,
    kw: usize,
    /// Weight offset of tap 0, channel `c0`; taps `c_n` apart.
    w0: usize,
    c_n: usize,
    ow: usize,
}

impl Row {
    /// Whether every 16-lane read of the chunk is inside `x` and `w`, and every 16-byte output
    /// inside `out` (checked arithmetic; the unsafe loads rely on it).
    fn in_bounds(&self, x: &[i16], w: &[i16], out: &[i8], c0: usize) -> bool {
        let last_x = (self.ow.checked_sub(1))
            .and_then(|m| m.checked_mul(self.pix_step))
            .and_then(|v| v.checked_add(self.base))
            .and_then(|v| v.checked_add((self.kh.checked_sub(1)?).checked_mul(self.row_step)?))
            .and_then(|v| v.checked_add((self.kw.checked_sub(1)?).checked_mul(self.col_step)?))
            .and_then(|v| v.checked_add(OC_TILE));
        let last_w = (self.kh.checked_mul(self.kw))
            .and_then(|t| t.checked_sub(1))
            .and_then(|t| t.checked_mul(self.c_n))
            .and_then(|v| v.checked_add(self.w0))
            .and_then(|v| v.checked_add(OC_TILE));
        let last_out = (self.ow.checked_sub(1))
            .and_then(|m| m.checked_mul(self.c_n))
            .and_then(|v| v.checked_add(c0))
            .and_then(|v| v.checked_add(OC_TILE));
        matches!(last_x, Some(l) if l <= x.len())
            && matches!(last_w, Some(l) if l <= w.len())
            && matches!(last_out, Some(l) if l <= out.len())
    }
}

/// The depthwise row (`Kernels::depthwise`), arguments as `conv_driver::depthwise_row`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn depthwise_row_neon(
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
    let mut c0 = 0;
    while c0 < c_n {
        let len = (c_n - c0).min(OC_TILE);
        let channels = TileChannels::new(c0, len, bias, requant);
        let row = Row {
            base: x_row + c0,
            pix_step: p.stride_w * c_n,
            row_step: p.dilation_h * plan.padded_w * c_n,
            col_step: p.dilation_w * c_n,
            kh: p.kernel_h,
            kw: p.kernel_w,
            w0: c0,
            c_n,
            ow: g.output.w,
        };
        if len == OC_TILE && super::neon_available() && row.in_bounds(x, w, out_row, c0) {
            // Safety: NEON is available and every read and write is in bounds (checked).
            unsafe {
                if p.kernel_h == 3 && p.kernel_w == 3 {
                    chunk16::<true>(kernels, &row, x, w, &channels, requant, out_row)
                } else {
                    chunk16::<false>(kernels, &row, x, w, &channels, requant, out_row)
                }
            }
        } else {
            depthwise_chunk(kernels, g, plan, x, x_row, w, &channels, requant, out_row);
        }
        c0 += len;
    }
}

/// `acc += x * w` over 16 lanes (four `i32x4`).
///
/// # Safety
///
/// NEON must be available.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn mac16(a: &mut [int32x4_t; 4], x: [int16x8_t; 2], w: [int16x8_t; 2]) {
    a[0] = vmlal_s16(a[0], vget_low_s16(x[0]), vget_low_s16(w[0]));
    a[2] = vmlal_s16(a[2], vget_low_s16(x[1]), vget_low_s16(w[1]));
    // Safety: NEON (the caller).
    unsafe {
        a[1] = smlal2(a[1], x[0], w[0]);
        a[3] = smlal2(a[3], x[1], w[1]);
    }
}

/// `acc + high(x) * high(w)` (`smlal2`) as `asm!`: with `vmlal_high_s16` LLVM hoisted the
/// high halves of the loop-invariant 3x3 weights into 18 more registers (`ext`), spilled them
/// and ran `ext` + `smlal` on every input vector (measured: shape c 1.55 instructions per MAC).
///
/// # Safety
///
/// NEON must be available.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn smlal2(acc: int32x4_t, x: int16x8_t, w: int16x8_t) -> int32x4_t {
    let mut a = acc;
    // Safety: a register-only instruction (no memory, no flags, no stack).
    unsafe {
        asm!(
            "smlal2 {a:v}.4s, {x:v}.8h, {w:v}.8h",
            a = inout(vreg) a,
            x = in(vreg) x,
            w = in(vreg) w,
            options(pure, nomem, nostack, preserves_flags)
        );
    }
    a
}

/// Pixels accumulated before their requantization calls: a call clobbers the upper halves
/// of every vector register, so the 3x3 weights are reloaded once per batch, not per pixel.
const BATCH: usize = 8;

/// One chunk of 16 channels over the row; `K3`: the kernel is 3x3 (weights in registers).
///
/// # Safety
///
/// NEON must be available and `row.in_bounds(x, w, out, channels.oc0)` must hold.
#[target_feature(enable = "neon")]
unsafe fn chunk16<const K3: bool>(
    kernels: &Kernels,
    row: &Row,
    x: &[i16],
    w: &[i16],
    channels: &TileChannels,
    requant: &Requant<'_>,
    out: &mut [i8],
) {
    let (xp, wp) = (x.as_ptr(), w.as_ptr());
    // Safety (every load below): inside `x` / `w` by `row.in_bounds`.
    let load = |p: *const i16| unsafe { [vld1q_s16(p), vld1q_s16(p.add(8))] };
    let w3: [[int16x8_t; 2]; 9] = if K3 {
        core::array::from_fn(|t| load(unsafe { wp.add(row.w0 + t * row.c_n) }))
    } else {
        [[unsafe { core::mem::zeroed() }; 2]; 9]
    };
    let mut acc = [[0i32; OC_TILE]; BATCH];
    let mut ox0 = 0;
    while ox0 < row.ow {
        let n = (row.ow - ox0).min(BATCH);
        for (k, acc_k) in acc.iter_mut().enumerate().take(n) {
            let base = row.base + (ox0 + k) * row.pix_step;
            let mut a = [vdupq_n_s32(0); 4];
            if K3 {
                // Safety: NEON (the caller); the three rows' three taps (16 lanes each,
                // `col_step` apart) are inside `x` (`row.in_bounds`); reads only.
                unsafe {
                    asm!(
                        "ld1 {{v4.8h, v5.8h}}, [{p0}], {cs}",
                        "smlal {a0:v}.4s, v4.4h, {w0:v}.4h",
                        "smlal2 {a1:v}.4s, v4.8h, {w0:v}.8h",
                        "smlal {a2:v}.4s, v5.4h, {w1:v}.4h",
                        "smlal2 {a3:v}.4s, v5.8h, {w1:v}.8h",
                        "ld1 {{v4.8h, v5.8h}}, [{p0}], {cs}",
                        "smlal {a0:v}.4s, v4.4h, {w2:v}.4h",
                        "smlal2 {a1:v}.4s, v4.8h, {w2:v}.8h",
                        "smlal {a2:v}.4s, v5.4h, {w3:v}.4h",
                        "smlal2 {a3:v}.4s, v5.8h, {w3:v}.8h",
                        "ld1 {{v4.8h, v5.8h}}, [{p0}], {cs}",
                        "smlal {a0:v}.4s, v4.4h, {w4:v}.4h",
                        "smlal2 {a1:v}.4s, v4.8h, {w4:v}.8h",
                        "smlal {a2:v}.4s, v5.4h, {w5:v}.4h",
                        "smlal2 {a3:v}.4s, v5.8h, {w5:v}.8h",
                        "ld1 {{v4.8h, v5.8h}}, [{p1}], {cs}",
                        "smlal {a0:v}.4s, v4.4h, {w6:v}.4h",
                        "smlal2 {a1:v}.4s, v4.8h, {w6:v}.8h",
                        "smlal {a2:v}.4s, v5.4h, {w7:v}.4h",
                        "smlal2 {a3:v}.4s, v5.8h, {w7:v}.8h",
                        "ld1 {{v4.8h, v5.8h}}, [{p1}], {cs}",
                        "smlal {a0:v}.4s, v4.4h, {w8:v}.4h",
                        "smlal2 {a1:v}.4s, v4.8h, {w8:v}.8h",
                        "smlal {a2:v}.4s, v5.4h, {w9:v}.4h",
                        "smlal2 {a3:v}.4s, v5.8h, {w9:v}.8h",
                        "ld1 {{v4.8h, v5.8h}}, [{p1}], {cs}",
                        "smlal {a0:v}.4s, v4.4h, {w10:v}.4h",
                        "smlal2 {a1:v}.4s, v4.8h, {w10:v}.8h",
                        "smlal {a2:v}.4s, v5.4h, {w11:v}.4h",
                        "smlal2 {a3:v}.4s, v5.8h, {w11:v}.8h",
                        "ld1 {{v4.8h, v5.8h}}, [{p2}], {cs}",
                        "smlal {a0:v}.4s, v4.4h, {w12:v}.4h",
                        "smlal2 {a1:v}.4s, v4.8h, {w12:v}.8h",
                        "smlal {a2:v}.4s, v5.4h, {w13:v}.4h",
                        "smlal2 {a3:v}.4s, v5.8h, {w13:v}.8h",
                        "ld1 {{v4.8h, v5.8h}}, [{p2}], {cs}",
                        "smlal {a0:v}.4s, v4.4h, {w14:v}.4h",
                        "smlal2 {a1:v}.4s, v4.8h, {w14:v}.8h",
                        "smlal {a2:v}.4s, v5.4h, {w15:v}.4h",
                        "smlal2 {a3:v}.4s, v5.8h, {w15:v}.8h",
                        "ld1 {{v4.8h, v5.8h}}, [{p2}], {cs}",
                        "smlal {a0:v}.4s, v4.4h, {w16:v}.4h",
                        "smlal2 {a1:v}.4s, v4.8h, {w16:v}.8h",
                        "smlal {a2:v}.4s, v5.4h, {w17:v}.4h",
                        "smlal2 {a3:v}.4s, v5.8h, {w17:v}.8h",
                        p0 = inout(reg) xp.add(base) => _,
                        p1 = inout(reg) xp.add(base + row.row_step) => _,
                        p2 = inout(reg) xp.add(base + 2 * row.row_step) => _,
                        cs = in(reg) 2 * row.col_step,
                        a0 = inout(vreg) a[0],
                        a1 = inout(vreg) a[1],
                        a2 = inout(vreg) a[2],
                        a3 = inout(vreg) a[3],
                        w0 = in(vreg) w3[0][0],
                        w1 = in(vreg) w3[0][1],
                        w2 = in(vreg) w3[1][0],
                        w3 = in(vreg) w3[1][1],
                        w4 = in(vreg) w3[2][0],
                        w5 = in(vreg) w3[2][1],
                        w6 = in(vreg) w3[3][0],
                        w7 = in(vreg) w3[3][1],
                        w8 = in(vreg) w3[4][0],
                        w9 = in(vreg) w3[4][1],
                        w10 = in(vreg) w3[5][0],
                        w11 = in(vreg) w3[5][1],
                        w12 = in(vreg) w3[6][0],
                        w13 = in(vreg) w3[6][1],
                        w14 = in(vreg) w3[7][0],
                        w15 = in(vreg) w3[7][1],
                        w16 = in(vreg) w3[8][0],
                        w17 = in(vreg) w3[8][1],
                        out("v4") _,
                        out("v5") _,
                        options(nostack, readonly, preserves_flags),
                    );
                }
            } else {
                for ky in 0..row.kh {
                    for kx in 0..row.kw {
                        let off = base + ky * row.row_step + kx * row.col_step;
                        let wo = row.w0 + (ky * row.kw + kx) * row.c_n;
                        // Safety: NEON (the caller), both loads inside `x` / `w`.
                        unsafe { mac16(&mut a, load(xp.add(off)), load(wp.add(wo))) };
                    }
                }
            }
            for (i, ai) in a.iter().enumerate() {
                // Safety: `acc_k` has 16 i32s; quarter i < 4 writes its 4 at 4i.
                unsafe { vst1q_s32(acc_k[4 * i..].as_mut_ptr(), *ai) };
            }
        }
        for (k, acc_k) in acc.iter().enumerate().take(n) {
            let o = (ox0 + k) * row.c_n + channels.oc0;
            (kernels.requant)(channels, acc_k, requant, &mut out[o..][..OC_TILE]);
        }
        ox0 += n;
    }
}
