//! Argmax along an axis of an int8 tensor, ties to the lowest index (the occupancy head's class
//! argmax to `u8`).
//!
//! The tensor is `(outer, axis, inner)` ([`AxisLayout`]); the output holds one index per
//! `(outer, inner)` lane, at `o * inner + i`. The axis must fit the index type: at most 256
//! entries for `u8`, 65,536 for `u16`.

use super::axis::AxisLayout;
use crate::error::{check_len, Error, Result};

/// An index type argmax can write.
pub trait ArgIndex: Copy {
    /// Largest axis length whose indices fit.
    const MAX_AXIS: usize;
    /// `i` as the index type (`i < MAX_AXIS`).
    fn from_index(i: usize) -> Self;
}

impl ArgIndex for u8 {
    const MAX_AXIS: usize = 1 << 8;
    #[inline]
    fn from_index(i: usize) -> Self {
        i as u8
    }
}

impl ArgIndex for u16 {
    const MAX_AXIS: usize = 1 << 16;
    #[inline]
    fn from_index(i: usize) -> Self {
        i as u16
    }
}

/// Argmax along the axis of `layout`; `output` has `outer * inner` entries.
pub fn argmax<T: ArgIndex>(input: &[i8], layout: AxisLayout, output: &mut [T]) -> Result<()> {
    layout.check_nonzero("argmax layout")?;
    if layout.axis > T::MAX_AXIS {
        return Err(Error::InvalidParameter(
            "argmax axis too long for the index type",
        ));
    }
    check_len("argmax input", layout.len()?, input.len())?;
    check_len("argmax output", layout.lanes()?, output.len())?;
    let (axis, inner) = (layout.axis, layout.inner);
    for o in 0..layout.outer {
        let base = o * axis * inner;
        for i in 0..inner {
            let mut best = 0usize;
            let mut best_v = input[base + i];
            for a in 1..axis {
                let v = input[base + a * inner + i];
                if v > best_v {
                    best = a;
                    best_v = v;
                }
            }
            output[o * inner + i] = T::from_index(best);
        }
    }
    Ok(())
}

/// Argmax to `u8` indices (axis <= 256).
pub fn argmax_u8(input: &[i8], layout: AxisLayout, output: &mut [u8]) -> Result<()> {
    argmax(input, layout, output)
}

/// Argmax to `u16` indices (axis <= 65,536).
pub fn argmax_u16(input: &[i8], layout: AxisLayout, output: &mut [u16]) -> Result<()> {
    argmax(input, layout, output)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contiguous_axis_with_ties() {
        // Two lanes of four: [1, 7, 7, 3] -> 1 (tie 7 at 1 and 2 -> lowest), [-5, -9, -5, -6] -> 0.
        let x = [1i8, 7, 7, 3, -5, -9, -5, -6];
        let mut y = [9u8; 2];
        argmax_u8(&x, AxisLayout::new(2, 4, 1), &mut y).unwrap();
        assert_eq!(y, [1, 0]);
    }

    #[test]
    fn strided_axis() {
        // dims [1, 3, 2] along axis 1: lanes i = 0: [4, 9, 9] -> 1; i = 1: [2, -1, 8] -> 2.
        let x = [4i8, 2, 9, -1, 9, 8];
        let mut y = [0u16; 2];
        argmax_u16(&x, AxisLayout::new(1, 3, 2), &mut y).unwrap();
        assert_eq!(y, [1, 2]);
    }

    #[test]
    fn long_axis_and_errors() {
        let mut x = vec![-128i8; 300];
        x[299] = 0;
        let mut y = [0u16; 1];
        argmax_u16(&x, AxisLayout::new(1, 300, 1), &mut y).unwrap();
        assert_eq!(y, [299]);
        let mut z = [0u8; 1];
        assert!(argmax_u8(&x, AxisLayout::new(1, 300, 1), &mut z).is_err());
        assert!(argmax_u8(&x[..256], AxisLayout::new(1, 256, 1), &mut z).is_ok());
        assert!(matches!(
            argmax_u8(&x, AxisLayout::new(1, 0, 1), &mut z),
            Err(Error::ZeroDimension(_))
        ));
        assert!(matches!(
            argmax_u8(&x[..4], AxisLayout::new(2, 2, 1), &mut z),
            Err(Error::BufferLength { .. })
        ));
        assert!(matches!(
            argmax_u8(&x[..4], AxisLayout::new(usize::MAX, 2, 2), &mut z),
            Err(Error::SizeOverflow(_))
        ));
    }
}
