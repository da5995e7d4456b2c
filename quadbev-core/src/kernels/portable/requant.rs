//! Requantization of a block of `i32` accumulators with everything loop-invariant hoisted: the
//! rounding mode and the shift are decided once per block, and for multipliers below one
//! (shift `<= 0`, every add, resample and concat output of a sane model) the inner loop is
//! branch-free integer arithmetic. Bit-exact with
//! [`QuantizedMultiplier::apply`](crate::fixed_point::QuantizedMultiplier::apply) followed by
//! the zero point and the clamp (the suite checks it through every kernel using it, and a unit
//! test checks it directly).

use crate::fixed_point::{QuantizedMultiplier, Rounding};

/// Loop-invariant state of one requantization.
#[derive(Debug, Clone, Copy)]
pub(crate) struct BlockRequant {
    qm: QuantizedMultiplier,
    rounding: Rounding,
    zero_point: i32,
    lo: i32,
    hi: i32,
}

impl BlockRequant {
    /// `clamp(zero_point + qm.apply(x, rounding), lo, hi)`.
    pub(crate) fn new(
        qm: QuantizedMultiplier,
        rounding: Rounding,
        zero_point: i32,
        lo: i8,
        hi: i8,
    ) -> Self {
        Self {
            qm,
            rounding,
            zero_point,
            lo: lo as i32,
            hi: hi as i32,
        }
    }

    /// One value, the generic path.
    #[inline(always)]
    pub(crate) fn one(&self, x: i32) -> i8 {
        let y = self
            .qm
            .apply(x, self.rounding)
            .saturating_add(self.zero_point);
        y.clamp(self.lo, self.hi) as i8
    }

    /// `out[i] = requant(acc[i])` for `i < min(len)`.
    #[inline(always)]
    pub(crate) fn run(&self, acc: &[i32], out: &mut [i8]) {
        let n = acc.len().min(out.len());
        let (acc, out) = (&acc[..n], &mut out[..n]);
        let m = self.qm.multiplier as i64;
        let (zp, lo, hi) = (self.zero_point, self.lo, self.hi);
        if self.qm.shift > 0 {
            for (o, &x) in out.iter_mut().zip(acc) {
                *o = self.one(x);
            }
            return;
        }
        let right = (-self.qm.shift) as u32; // in [0, 31]
        match self.rounding {
            Rounding::Double => {
                // SaturatingRoundingDoublingHighMul without its saturation case (m >= 0, so
                // never i32::MIN * i32::MIN), then RoundingDivideByPOT(right).
                let mask = ((1i64 << right) - 1) as i32;
                for (o, &x) in out.iter_mut().zip(acc) {
                    let ab = x as i64 * m;
                    let nudge = if ab >= 0 {
                        1i64 << 30
                    } else {
                        1 - (1i64 << 30)
                    };
                    let h = ((ab + nudge) / (1i64 << 31)) as i32;
                    let rem = h & mask;
                    let threshold = (mask >> 1) + i32::from(h < 0);
                    let r = (h >> right) + i32::from(rem > threshold);
                    // |r| < 2^31 / 2^right and |zp| <= 128: no overflow unless right == 0 and
                    // r is near i32::MAX, which saturating_add covers.
                    *o = r.saturating_add(zp).clamp(lo, hi) as i8;
                }
            }
            Rounding::Single => {
                let total = 31 + right; // in [31, 62]
                let round = 1i64 << (total - 1);
                for (o, &x) in out.iter_mut().zip(acc) {
                    // |x * m| < 2^62: the sum cannot overflow, the result fits i32.
                    let r = ((x as i64 * m + round) >> total) as i32;
                    *o = r.saturating_add(zp).clamp(lo, hi) as i8;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn block_path_equals_generic_path() {
        let xs: Vec<i32> = [
            i32::MIN,
            i32::MIN + 1,
            -(1 << 30),
            -12345678,
            -3,
            -1,
            0,
            1,
            2,
            3,
            1 << 20,
            987654321,
            i32::MAX - 1,
            i32::MAX,
        ]
        .into_iter()
        .chain((0..2000).map(|i: i32| i.wrapping_mul(2_654_435_761u32 as i32)))
        .collect();
        for real in [1e-9, 2.3e-7, 0.0031, 0.25, 0.5, 0.7, 0.999, 1.0, 3.7] {
            let qm = QuantizedMultiplier::from_real(real).unwrap();
            for rounding in [Rounding::Double, Rounding::Single] {
                for (zp, lo, hi) in [(0, -128, 127), (-7, -20, 90), (127, 0, 127)] {
                    let r = BlockRequant::new(qm, rounding, zp, lo, hi);
                    let mut out = vec![0i8; xs.len()];
                    r.run(&xs, &mut out);
                    for (x, o) in xs.iter().zip(&out) {
                        assert_eq!(*o, r.one(*x), "{real} {rounding:?} {x}");
                    }
                }
            }
        }
    }
}
