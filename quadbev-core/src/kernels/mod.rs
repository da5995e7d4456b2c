//! INT8 kernels.
//!
//! Layout: activations are NHWC (channels innermost, so a convolution's inner loop is a
//! contiguous dot product over input channels); convolution weights are OHWI
//! (`[out_c][kh][kw][in_c / groups]`). Quantization follows `DESIGN.md` section 3: weights
//! symmetric per output channel (zero point 0), activations asymmetric per tensor, bias `i32`
//! at scale `s_in * s_w[c]`, requantization by [`QuantizedMultiplier`].
//!
//! Every kernel validates its parameters and buffer lengths and returns [`crate::Error`]
//! instead of panicking; once validated, its inner loops index within the checked bounds.
//!
//! The references are the files of this module; the optimized kernels live per arch
//! ([`portable`] on every target, `x86_64` on the host, `thumbv7em` on Cortex-M4/M7,
//! `aarch64` on Cortex-A) and [`table`] says which one each
//! family runs on this CPU (the layout of the folders is described there).

use crate::error::{checked_product, Error, Result};
use crate::fixed_point::{QuantizedMultiplier, Rounding};

/// Shape of an NHWC tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Nhwc {
    /// Batch (for the camera stages: the camera index).
    pub n: usize,
    /// Rows.
    pub h: usize,
    /// Columns.
    pub w: usize,
    /// Channels (innermost).
    pub c: usize,
}

impl Nhwc {
    /// A shape from its four dimensions.
    pub const fn new(n: usize, h: usize, w: usize, c: usize) -> Self {
        Self { n, h, w, c }
    }

    /// Number of elements, checked for overflow.
    pub fn len(&self) -> Result<usize> {
        checked_product(&[self.n, self.h, self.w, self.c], "NHWC tensor")
    }

    /// Whether any dimension is zero (the tensor holds no element).
    pub fn is_empty(&self) -> bool {
        self.n == 0 || self.h == 0 || self.w == 0 || self.c == 0
    }

    /// Errors unless every dimension is non-zero.
    pub fn check_nonzero(&self, what: &'static str) -> Result<()> {
        if self.is_empty() {
            Err(Error::ZeroDimension(what))
        } else {
            Ok(())
        }
    }
}

/// A fused activation as a clamp in the output's quantized domain (ReLU is
/// `[zero_point, 127]`, ReLU6 `[zero_point, min(127, zero_point + round(6 / scale))]`, none
/// `[-128, 127]`); the host computes the bounds from the output quantization.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Clamp {
    /// Lowest output value.
    pub min: i8,
    /// Highest output value.
    pub max: i8,
}

impl Clamp {
    /// No activation: the whole int8 range.
    pub const NONE: Self = Self {
        min: i8::MIN,
        max: i8::MAX,
    };

    /// Errors when `min > max`.
    pub fn check(&self) -> Result<()> {
        if self.min > self.max {
            Err(Error::InvalidParameter("clamp min > max"))
        } else {
            Ok(())
        }
    }
}

/// Per-output-channel requantization of an `i32` accumulator to the output tensor.
#[derive(Debug, Clone, Copy)]
pub struct Requant<'a> {
    /// One multiplier per output channel (`s_in * s_w[c] / s_out`).
    pub multipliers: &'a [QuantizedMultiplier],
    /// Output zero point, in `[-128, 127]`.
    pub output_zero_point: i32,
    /// Fused activation.
    pub clamp: Clamp,
    /// Rounding mode of the model.
    pub rounding: Rounding,
}

impl Requant<'_> {
    /// Checks the multiplier count against the output channels, the zero point and the clamp.
    pub fn check(&self, out_channels: usize) -> Result<()> {
        crate::error::check_len("requant multipliers", out_channels, self.multipliers.len())?;
        if !(-128..=127).contains(&self.output_zero_point) {
            return Err(Error::InvalidParameter(
                "output zero point outside [-128, 127]",
            ));
        }
        self.clamp.check()
    }
}

#[cfg(target_arch = "aarch64")]
#[allow(unsafe_code)] // NEON intrinsics and `sdot` through `asm!` (`kernels::aarch64`)
pub mod aarch64;
pub mod add;
pub mod argmax;
pub mod axis;
pub mod concat;
pub mod conv;
pub mod conv_dispatch;
pub(crate) mod conv_driver;
pub mod conv_layout;
pub mod fully_connected;
pub mod lut;
#[cfg(any(target_arch = "arm", target_arch = "aarch64"))]
pub(crate) mod pointwise_depthwise;
pub mod pool;
pub mod portable;
pub mod resample;
pub mod softmax;
pub mod table;
#[cfg(quadbev_thumbv7em)]
#[allow(unsafe_code)]
// with x86_64 and aarch64, the only `unsafe` of the crate: DSP instructions (`asm!`)
pub mod thumbv7em;
pub mod transpose_conv;
pub mod transpose_conv_phases;
pub mod upsample;
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
// with thumbv7em and aarch64, the only `unsafe` of the crate: `core::arch` intrinsics
pub mod x86_64;
