//! Requantization in a few instructions (`smmulr`), bit-exact with
//! [`crate::fixed_point::requantize`] under [`Rounding::Double`] for every accumulator.
//!
//! # The accumulator the DSP kernels hand over
//!
//! The DSP packing stores every weight doubled (`2w` in `[-254, 254]`, `conv_dispatch`), so
//! the MAC loops produce `2 * sum` (`sum` = the reference's sum of products, `|sum| <= D *
//! 32385` for kernel depth `D <= MAX_KERNEL_DEPTH`, so `|2 * sum| < 2^31`: exact). They start
//! from [`ChannelQ::init`]: `2 * bias` on the fast path (then the accumulator is `2x`, `x =
//! sum + bias`, which fits when `|x| < 2^30`), 0 on the reference path (then `x = (acc >> 1)
//! + bias`, exact for every bias).
//!
//! # Why the fast path is exact
//!
//! `m` is the Q31 significand (0 or in `[2^30, 2^31)`, never negative: the contract of
//! [`QuantizedMultiplier`]), `e = -shift` in `[0, 22]` (a left shift, a larger `e`, single
//! rounding or a bound that fails take the reference path).
//!
//! * **SaturatingRoundingDoublingHighMul(x, m)**: its one saturating case is `i32::MIN *
//!   i32::MIN`, impossible with `m >= 0`. Otherwise it is `trunc((x*m + nudge) / 2^31)` with
//!   nudge `2^30` for `x*m >= 0` and `1 - 2^30` below; for a negative product `v = x*m + 1 -
//!   2^30 < 0` and `trunc(v / 2^31) = ceil(v / 2^31) = floor((v + 2^31 - 1) / 2^31)`, so both
//!   signs give `floor((x*m + 2^30) / 2^31)`, which is `smmulr(2x, m) = floor((2x*m + 2^31) /
//!   2^32)`: one instruction on the doubled accumulator. `|x| < 2^30` holds for every input
//!   when `D * 32385 + |bias| < 2^30` ([`ChannelQ::new`] checks it per channel); then `|h| <=
//!   (|x| * m + 2^30) / 2^31 < 2^30`.
//! * **RoundingDivideByPOT(h, e)**, `e >= 1`: half away from zero is `floor((h + 2^(e-1)) /
//!   2^e)` for `h >= 0` and `ceil((h - 2^(e-1)) / 2^e) = floor((h + 2^(e-1) - 1) / 2^e)` for
//!   `h < 0`: `(h + (h >> 31) + 2^(e-1)) >> e` (arithmetic shifts; `h >> 31` is `-1` for
//!   negative `h`). For `e = 0` the result is `h` (no sign term, no rounding term).
//! * **+ zero point**: `floor(a / 2^e) + zp = floor((a + zp * 2^e) / 2^e)`, so the zero point
//!   is folded into the rounding term ([`ChannelQ::add`] `= 2^(e-1) + zp * 2^e`). With `|h| <
//!   2^30`, `2^(e-1) <= 2^21` and `|zp * 2^e| <= 2^29` the sum fits `i32`; the reference's
//!   saturating add saturates nothing at these magnitudes.
//! * **Clamp** to `[lo, hi]` (`ssat #8` when the clamp is the whole int8 range).

use core::arch::asm;

use super::dsp::smmulr;
use crate::fixed_point::{requantize, QuantizedMultiplier, Rounding};

/// Largest product `|x - zp| * |w|` of one MAC: `255 * 127`.
const MAX_PRODUCT: u64 = 255 * 127;
/// Largest right shift of the fast path (the zero point folds into the rounding term).
const MAX_FAST_SHIFT: i32 = 22;

/// Loop-invariant requantization of one output channel.
#[derive(Debug, Clone, Copy)]
pub struct ChannelQ {
    /// The channel's multiplier.
    pub qm: QuantizedMultiplier,
    /// The channel's bias.
    pub bias: i32,
    /// Where the channel's accumulator starts: `2 * bias` (fast) or 0.
    pub init: i32,
    /// Right shift `e` of the fast path.
    pub e: i32,
    /// `2^(e-1) + zp * 2^e` (`e >= 1`) or `zp` (`e == 0`).
    pub add: i32,
    /// Whether the fast path is exact for this channel (module doc).
    pub fast: bool,
}

/// Output zero point and clamp of a requantization.
#[derive(Debug, Clone, Copy)]
pub struct OutQ {
    /// Output zero point (`[-128, 127]`, checked by the caller).
    pub zero_point: i32,
    /// Clamp minimum.
    pub lo: i32,
    /// Clamp maximum.
    pub hi: i32,
    /// Rounding mode.
    pub rounding: Rounding,
}

impl ChannelQ {
    /// The constants of a channel with multiplier `qm` and `bias`, for a conv of kernel
    /// `depth` (`kh * kw * in_c / groups`) and output `o`.
    pub fn new(qm: QuantizedMultiplier, bias: i32, depth: usize, o: &OutQ) -> Self {
        let e = -qm.shift;
        let bound = (depth as u64)
            .saturating_mul(MAX_PRODUCT)
            .saturating_add(bias.unsigned_abs() as u64);
        let fast = o.rounding == Rounding::Double
            && (0..=MAX_FAST_SHIFT).contains(&e)
            && qm.multiplier >= 0
            && bound < (1 << 30)
            && (-128..=127).contains(&o.zero_point);
        let (e, add) = if !fast {
            (0, 0)
        } else if e == 0 {
            (0, o.zero_point)
        } else {
            (e, (1 << (e - 1)) + (o.zero_point << e))
        };
        Self {
            qm,
            bias,
            // |bias| < 2^30 on the fast path: 2 * bias fits.
            init: if fast { bias.wrapping_mul(2) } else { 0 },
            e,
            add,
            fast,
        }
    }

    /// The output of an accumulator `acc` (started at [`Self::init`], weights doubled).
    #[inline(always)]
    pub fn one(&self, acc: i32, o: &OutQ) -> i8 {
        if self.fast {
            let h = smmulr(acc, self.qm.multiplier);
            // |h| < 2^30: no overflow below (wrapping ops only to state it).
            let h = if self.e > 0 {
                h.wrapping_add(h >> 31)
            } else {
                h
            };
            (h.wrapping_add(self.add) >> self.e).clamp(o.lo, o.hi) as i8
        } else {
            self.reference(acc, o)
        }
    }

    /// The reference path: `requantize((acc >> 1) + bias)` (`acc` is twice the sum of
    /// products; `|sum| + |bias| < 2^31` by the kernel's checks, so the sum cannot overflow).
    #[inline(never)]
    pub fn reference(&self, acc: i32, o: &OutQ) -> i8 {
        let x = (acc >> 1).saturating_add(self.bias);
        requantize(x, self.qm, o.rounding, o.zero_point, o.lo as i8, o.hi as i8)
    }
}

/// Requantizes channel `k` (0 or 1) of `accs` into `out[first + m * stride]` for every `m`:
/// the fast loop in `asm!` when the channel allows it, else [`ChannelQ::reference`]. Writes
/// nothing when an index would fall outside `out`.
pub fn requant_column(
    accs: &[[i32; 2]],
    k: usize,
    q: &ChannelQ,
    o: &OutQ,
    out: &mut [i8],
    first: usize,
    stride: usize,
) {
    let n = accs.len();
    let fits = k < 2
        && stride > 0
        && n.checked_sub(1)
            .and_then(|m| m.checked_mul(stride))
            .and_then(|v| v.checked_add(first))
            .is_some_and(|last| last < out.len());
    if !fits {
        return;
    }
    if !q.fast {
        for (m, a) in accs.iter().enumerate() {
            out[first + m * stride] = q.reference(a[k], o);
        }
        return;
    }
    let full_range = o.lo == -128 && o.hi == 127;
    let a = accs.as_ptr().cast::<i32>().wrapping_add(k);
    let y = out.as_mut_ptr().wrapping_add(first);
    let (m, add, e, lo, hi) = (q.qm.multiplier, q.add, q.e, o.lo, o.hi);
    // Safety (all four): `n >= 1` words are read at `a + 8 * i` bytes, inside `accs` (column
    // k of `[[i32; 2]; n]`); `n` bytes are written at `y + stride * i`, the last at `first +
    // (n - 1) * stride < out.len()` (checked above). Register-only otherwise; the loop sets
    // the flags (no `preserves_flags`). The `@` lines are assembler comments that name the
    // operands a variant does not use.
    unsafe {
        match (e > 0, full_range) {
            (true, true) => asm!(
                "@ {lo} {hi}",
                "2:",
                "ldr {t}, [{a}], #8",
                "smmulr {t}, {t}, {m}",
                "add {t}, {t}, {t}, asr #31",
                "add {t}, {t}, {add}",
                "asr {t}, {t}, {e}",
                "ssat {t}, #8, {t}",
                "strb {t}, [{y}]",
                "add {y}, {y}, {s}",
                "subs {n}, {n}, #1",
                "bne 2b",
                a = inout(reg) a => _, y = inout(reg) y => _, n = inout(reg) n => _,
                s = in(reg) stride, m = in(reg) m, add = in(reg) add, e = in(reg) e,
                lo = in(reg) lo, hi = in(reg) hi, t = out(reg) _, options(nostack),
            ),
            (true, false) => asm!(
                "2:",
                "ldr {t}, [{a}], #8",
                "smmulr {t}, {t}, {m}",
                "add {t}, {t}, {t}, asr #31",
                "add {t}, {t}, {add}",
                "asr {t}, {t}, {e}",
                "cmp {t}, {lo}",
                "it lt",
                "movlt {t}, {lo}",
                "cmp {t}, {hi}",
                "it gt",
                "movgt {t}, {hi}",
                "strb {t}, [{y}]",
                "add {y}, {y}, {s}",
                "subs {n}, {n}, #1",
                "bne 2b",
                a = inout(reg) a => _, y = inout(reg) y => _, n = inout(reg) n => _,
                s = in(reg) stride, m = in(reg) m, add = in(reg) add, e = in(reg) e,
                lo = in(reg) lo, hi = in(reg) hi, t = out(reg) _, options(nostack),
            ),
            (false, true) => asm!(
                "@ {lo} {hi} {e}",
                "2:",
                "ldr {t}, [{a}], #8",
                "smmulr {t}, {t}, {m}",
                "add {t}, {t}, {add}",
                "ssat {t}, #8, {t}",
                "strb {t}, [{y}]",
                "add {y}, {y}, {s}",
                "subs {n}, {n}, #1",
                "bne 2b",
                a = inout(reg) a => _, y = inout(reg) y => _, n = inout(reg) n => _,
                s = in(reg) stride, m = in(reg) m, add = in(reg) add, e = in(reg) e,
                lo = in(reg) lo, hi = in(reg) hi, t = out(reg) _, options(nostack),
            ),
            (false, false) => asm!(
                "@ {e}",
                "2:",
                "ldr {t}, [{a}], #8",
                "smmulr {t}, {t}, {m}",
                "add {t}, {t}, {add}",
                "cmp {t}, {lo}",
                "it lt",
                "movlt {t}, {lo}",
                "cmp {t}, {hi}",
                "it gt",
                "movgt {t}, {hi}",
                "strb {t}, [{y}]",
                "add {y}, {y}, {s}",
                "subs {n}, {n}, #1",
                "bne 2b",
                a = inout(reg) a => _, y = inout(reg) y => _, n = inout(reg) n => _,
                s = in(reg) stride, m = in(reg) m, add = in(reg) add, e = in(reg) e,
                lo = in(reg) lo, hi = in(reg) hi, t = out(reg) _, options(nostack),
            ),
        }
    }
}
