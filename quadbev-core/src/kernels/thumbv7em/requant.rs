//! Requantization of an accumulator in a few instructions (`smmulr`), bit-exact with
//! [`crate::fixed_point::requantize`] under [`Rounding::Double`], for every `i32` accumulator.
//!
//! # Why it is exact
//!
//! `x` is the accumulator plus bias, `m` the Q31 significand (0 or in `[2^30, 2^31)`, never
//! negative: the contract of [`QuantizedMultiplier`]), `e = -shift` in `[0, 31]` (a left shift
//! takes the reference path, below).
//!
//! * **SaturatingRoundingDoublingHighMul(x, m)**: its one saturating case is `i32::MIN *
//!   i32::MIN`, impossible with `m >= 0`. Otherwise it is `trunc((x*m + nudge) / 2^31)` with
//!   nudge `2^30` for `x*m >= 0` and `1 - 2^30` below; for a negative product `v = x*m + 1 -
//!   2^30 < 0` and `trunc(v / 2^31) = ceil(v / 2^31) = floor((v + 2^31 - 1) / 2^31)`, so both
//!   signs give `floor((x*m + 2^30) / 2^31)`. When `|x| < 2^30`, `2x` is exact and
//!   `smmulr(2x, m) = floor((2x*m + 2^31) / 2^32)` is that same value: one shift and one
//!   `smmulr`. `|x| < 2^30` is known per output channel before the loop: the accumulator of a
//!   conv of depth `D` is at most `D * 255 * 127` in magnitude, so the fast form is used when
//!   `D * 32385 + |bias| < 2^30` ([`ChannelQ::new`]); otherwise the reference functions run.
//!   Then `|h| <= (|x| * m + 2^30) / 2^31 < 2^30`.
//! * **RoundingDivideByPOT(h, e)**, `e >= 1`: half away from zero is `floor((h + 2^(e-1)) /
//!   2^e)` for `h >= 0` and `ceil((h - 2^(e-1)) / 2^e) = floor((h + 2^(e-1) - 1) / 2^e)` for
//!   `h < 0`: `(h + 2^(e-1) + (h >> 31)) >> e` (arithmetic shifts; `h >> 31` is `-1` for
//!   negative `h`). With `|h| < 2^30` and `2^(e-1) <= 2^30` the sum fits `i32`. For `e = 0`
//!   the rounding term and the sign term are masked to zero (`round = 0`, `neg_mask = 0`), so
//!   the result is `h`.
//! * Then `+ zero_point` (no overflow: `|r| < 2^30`, where the reference's saturating add
//!   saturates nothing) and the clamp, as the reference.
//!
//! Single rounding, left shifts (`shift > 0`) and channels whose bound fails take
//! [`crate::fixed_point::requantize`] itself.

use super::dsp::smmulr;
use crate::fixed_point::{requantize, QuantizedMultiplier, Rounding};

/// Largest product `|x - zp| * |w|` of one MAC: `255 * 127`.
const MAX_PRODUCT: u64 = 255 * 127;

/// Loop-invariant requantization of one output channel.
#[derive(Debug, Clone, Copy)]
pub struct ChannelQ {
    /// The channel's multiplier (for the reference path).
    pub qm: QuantizedMultiplier,
    /// Right shift `e`, `-shift`, in `[0, 31]` on the fast path.
    pub e: i32,
    /// `2^(e-1)`, or 0 when `e == 0`.
    pub round: i32,
    /// `-1`, or 0 when `e == 0`.
    pub neg_mask: i32,
    /// Whether the fast form is exact for this channel (see the module doc).
    pub fast: bool,
}

impl ChannelQ {
    /// The channel's constants for accumulators of a conv of kernel `depth` (`kh * kw *
    /// in_c / groups`) plus `bias`.
    pub fn new(qm: QuantizedMultiplier, rounding: Rounding, depth: usize, bias: i32) -> Self {
        let e = (-qm.shift).clamp(0, 31);
        let bound = (depth as u64)
            .saturating_mul(MAX_PRODUCT)
            .saturating_add(bias.unsigned_abs() as u64);
        let fast = rounding == Rounding::Double
            && qm.shift <= 0
            && qm.multiplier >= 0
            && bound < (1 << 30);
        Self {
            qm,
            e,
            round: if e > 0 { 1 << (e - 1) } else { 0 },
            neg_mask: if e > 0 { -1 } else { 0 },
            fast,
        }
    }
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
    /// Rounding mode (for the reference path).
    pub rounding: Rounding,
}

/// The fast form (the caller checked [`ChannelQ::fast`]); exact for `|x| < 2^30`.
#[inline(always)]
pub fn requant_fast(x: i32, q: &ChannelQ, o: &OutQ) -> i8 {
    // |x| < 2^30 (the channel's bound): the doubling is exact and |h| < 2^30.
    let h = smmulr(x.wrapping_shl(1), q.qm.multiplier);
    // |h| < 2^30, round <= 2^30: no overflow (wrapping ops only to state it).
    let t = h.wrapping_add(q.round).wrapping_add((h >> 31) & q.neg_mask);
    let r = (t >> q.e).wrapping_add(o.zero_point);
    r.clamp(o.lo, o.hi) as i8
}

/// One output: the fast form when the channel allows it, else the reference.
#[inline(always)]
pub fn requant_one(x: i32, q: &ChannelQ, o: &OutQ) -> i8 {
    if q.fast {
        requant_fast(x, q, o)
    } else {
        requant_ref(x, q, o)
    }
}

/// The reference requantization ([`crate::fixed_point::requantize`]).
#[inline(never)]
pub fn requant_ref(x: i32, q: &ChannelQ, o: &OutQ) -> i8 {
    requantize(x, q.qm, o.rounding, o.zero_point, o.lo as i8, o.hi as i8)
}
