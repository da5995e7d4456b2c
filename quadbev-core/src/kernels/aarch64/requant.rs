//! NEON requantization of a pixel's tile (16 output channels, four `i32x4`), bit-exact with
//! [`crate::fixed_point::requantize`] under double rounding when no channel shifts left (the
//! usual case: multipliers below 1); otherwise the scalar path
//! (`conv_driver::requant_scalar`).
//!
//! Why each step is the model's, lane by lane (`x = acc + bias`, `m` the Q31 significand,
//! `e = max(-shift, 0)` in `[0, 31]`):
//!
//! * `sqrdmulh(x, m)` is `sat((2 x m + 2^31) >> 32) = sat(floor((x m + 2^30) / 2^31))`, and
//!   `fixed_point::saturating_rounding_doubling_high_mul` is the same floor for either sign
//!   of `x m` (its negative nudge `1 - 2^30` followed by truncation toward zero equals
//!   `floor((x m + 2^30) / 2^31)`), saturating the same single case `i32::MIN * i32::MIN`.
//! * `RoundingDivideByPOT(h, e)` rounds to nearest with ties away from zero. `srshl` by `-e`
//!   computes `floor((h + 2^(e-1)) / 2^e)` without intermediate overflow (ties up), `h` for
//!   `e = 0`. For `h < 0` and `e > 0` the model rounds up exactly when the remainder `r = h
//!   mod 2^e` exceeds `2^(e-1)`, which is `floor((h - 1 + 2^(e-1)) / 2^e)`; the fixup adds
//!   `-1` to negative `h` when `e > 0` (`(h & -e) >> 31`: the sign bit of `-e` is set exactly
//!   when `e > 0`), saturating: `h = i32::MIN` stays `i32::MIN`, and both give `-2^(31 - e)`.
//!   For `h >= 0` the model rounds up when `r >= 2^(e-1)`: `srshl` itself.
//! * `sqadd` of the zero point is the scalar `saturating_add`; `smax` / `smin` the clamp; the
//!   clamped lanes are in `[-128, 127]` and narrow exactly (`xtn`).
//!
//! Lanes past `n_oc` compute from zeroed channel inputs and are not stored.

use crate::fixed_point::Rounding;
use crate::kernels::conv_driver::{requant_scalar, TileChannels};
use crate::kernels::conv_layout::OC_TILE;
use crate::kernels::Requant;
use core::arch::aarch64::{
    vaddq_s32, vandq_s32, vcombine_s16, vcombine_s8, vdupq_n_s32, vld1q_s32, vmaxq_s32, vminq_s32,
    vmovn_s16, vmovn_s32, vnegq_s32, vqaddq_s32, vqrdmulhq_s32, vrshlq_s32, vshrq_n_s32, vst1q_s8,
};

/// Requantizes one pixel's tile accumulators into `out` (`ch.n_oc` bytes): NEON when no
/// channel shifts left and the rounding is double (and NEON is there), else the scalar path.
pub(crate) fn requant_neon(
    ch: &TileChannels,
    acc: &[i32; OC_TILE],
    requant: &Requant<'_>,
    out: &mut [i8],
) {
    if !ch.no_left_shift || requant.rounding != Rounding::Double || !super::neon_available() {
        return requant_scalar(ch, acc, requant, out);
    }
    // In [clamp.min, clamp.max] by construction. A full tile stores its 16 bytes directly
    // (the copy of a variable length was a `memcpy` call per pixel).
    if let (OC_TILE, Some(dst)) = (ch.n_oc, out.first_chunk_mut::<OC_TILE>()) {
        // Safety: NEON is available (checked above).
        unsafe { requant16(ch, acc, requant, dst) };
        return;
    }
    let mut bytes = [0i8; OC_TILE];
    // Safety: NEON is available (checked above).
    unsafe { requant16(ch, acc, requant, &mut bytes) };
    let n = ch.n_oc.min(out.len());
    out[..n].copy_from_slice(&bytes[..n]);
}

/// The 16 lanes (see the module doc).
///
/// # Safety
///
/// The CPU must have NEON.
#[target_feature(enable = "neon")]
unsafe fn requant16(
    ch: &TileChannels,
    acc: &[i32; OC_TILE],
    requant: &Requant<'_>,
    bytes: &mut [i8; OC_TILE],
) {
    let zp = vdupq_n_s32(requant.output_zero_point);
    let lo = vdupq_n_s32(requant.clamp.min as i32);
    let hi = vdupq_n_s32(requant.clamp.max as i32);
    let lane = |i: usize| {
        // Safety: each array has 16 i32s; quarter i < 4 reads its 4 at 4i.
        let (a, b, m, e) = unsafe {
            (
                vld1q_s32(acc[4 * i..].as_ptr()),
                vld1q_s32(ch.bias[4 * i..].as_ptr()),
                vld1q_s32(ch.mult[4 * i..].as_ptr()),
                vld1q_s32(ch.right[4 * i..].as_ptr()),
            )
        };
        // acc + bias: exact in i32 under the depth and bias bounds (the scalar path's `+`).
        let x = vaddq_s32(a, b);
        let h = vqrdmulhq_s32(x, m);
        let neg_e = vnegq_s32(e);
        let fixup = vshrq_n_s32::<31>(vandq_s32(h, neg_e));
        let r = vrshlq_s32(vqaddq_s32(h, fixup), neg_e);
        vminq_s32(vmaxq_s32(vqaddq_s32(r, zp), lo), hi)
    };
    let (q0, q1, q2, q3) = (lane(0), lane(1), lane(2), lane(3));
    let h01 = vcombine_s16(vmovn_s32(q0), vmovn_s32(q1));
    let h23 = vcombine_s16(vmovn_s32(q2), vmovn_s32(q3));
    let b = vcombine_s8(vmovn_s16(h01), vmovn_s16(h23));
    // Safety: `bytes` has 16 i8s.
    unsafe { vst1q_s8(bytes.as_mut_ptr(), b) };
}
