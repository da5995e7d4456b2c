//! A tensor seen as `(outer, axis, inner)`: the layout of every along-an-axis kernel (softmax,
//! argmax, concatenation). Element `(o, a, i)` lives at `(o * axis + a) * inner + i`. In NHWC the
//! channel axis is `(n * h * w, c, 1)` (contiguous); a general axis of a shape `d_0 .. d_k` is
//! `(prod d_<axis, d_axis, prod d_>axis)`.

use super::Nhwc;
use crate::error::{checked_product, Error, Result};

/// Shape of a tensor around one axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct AxisLayout {
    /// Product of the dimensions before the axis.
    pub outer: usize,
    /// Length of the axis.
    pub axis: usize,
    /// Product of the dimensions after the axis.
    pub inner: usize,
}

// `len` is checked arithmetic returning `Result`, not a container length.
#[allow(clippy::len_without_is_empty)]
impl AxisLayout {
    /// A layout from its three extents.
    pub const fn new(outer: usize, axis: usize, inner: usize) -> Self {
        Self { outer, axis, inner }
    }

    /// The channel axis of an NHWC tensor: `(n * h * w, c, 1)`, checked.
    pub fn nhwc_channels(shape: Nhwc) -> Result<Self> {
        let outer = checked_product(&[shape.n, shape.h, shape.w], "NHWC pixels")?;
        Ok(Self::new(outer, shape.c, 1))
    }

    /// Axis `axis` of a tensor with dimensions `dims`, checked.
    pub fn of_dims(dims: &[usize], axis: usize) -> Result<Self> {
        if axis >= dims.len() {
            return Err(Error::InvalidParameter("axis beyond the tensor's rank"));
        }
        Ok(Self::new(
            checked_product(&dims[..axis], "outer dimensions")?,
            dims[axis],
            checked_product(&dims[axis + 1..], "inner dimensions")?,
        ))
    }

    /// Number of elements, checked.
    pub fn len(&self) -> Result<usize> {
        checked_product(&[self.outer, self.axis, self.inner], "axis layout")
    }

    /// Number of reductions along the axis (`outer * inner`), checked.
    pub fn lanes(&self) -> Result<usize> {
        checked_product(&[self.outer, self.inner], "axis lanes")
    }

    /// Errors unless every extent is non-zero.
    pub fn check_nonzero(&self, what: &'static str) -> Result<()> {
        if self.outer == 0 || self.axis == 0 || self.inner == 0 {
            Err(Error::ZeroDimension(what))
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts() {
        assert_eq!(
            AxisLayout::nhwc_channels(Nhwc::new(2, 3, 4, 5)).unwrap(),
            AxisLayout::new(24, 5, 1)
        );
        assert_eq!(
            AxisLayout::of_dims(&[2, 3, 4, 5], 1).unwrap(),
            AxisLayout::new(2, 3, 20)
        );
        assert_eq!(
            AxisLayout::of_dims(&[7], 0).unwrap(),
            AxisLayout::new(1, 7, 1)
        );
        assert!(AxisLayout::of_dims(&[2, 3], 2).is_err());
        assert!(AxisLayout::new(usize::MAX, 2, 1).len().is_err());
        assert!(AxisLayout::new(1, 0, 1).check_nonzero("x").is_err());
    }
}
