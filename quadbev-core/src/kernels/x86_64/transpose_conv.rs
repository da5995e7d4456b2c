//! Transposed convolution: AVX2 build of the portable kernel, and the run-time dispatch.

use crate::error::Result;
use crate::kernels::transpose_conv::{self as portable, TransposeConv2dParams};
use crate::kernels::{Nhwc, Requant};

/// The portable transposed convolution compiled with AVX2.
///
/// # Safety
///
/// The CPU must support AVX2 (see [`super::avx2_available`]).
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
pub unsafe fn transpose_conv2d_avx2(
    params: &TransposeConv2dParams,
    input_shape: Nhwc,
    input: &[i8],
    weights: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
) -> Result<()> {
    portable::transpose_conv2d(
        params,
        input_shape,
        input,
        weights,
        bias,
        requant,
        output_shape,
        output,
    )
}

/// The transposed convolution: the AVX2 build when the CPU has AVX2, else the portable kernel;
/// same checks, errors and bytes as the reference.
#[allow(clippy::too_many_arguments)]
pub fn transpose_conv2d(
    params: &TransposeConv2dParams,
    input_shape: Nhwc,
    input: &[i8],
    weights: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
) -> Result<()> {
    if super::avx2_available() {
        // Safety: AVX2 support was just detected.
        return unsafe {
            transpose_conv2d_avx2(
                params,
                input_shape,
                input,
                weights,
                bias,
                requant,
                output_shape,
                output,
            )
        };
    }
    portable::transpose_conv2d(
        params,
        input_shape,
        input,
        weights,
        bias,
        requant,
        output_shape,
        output,
    )
}

/// [`transpose_conv2d_rows`](portable::transpose_conv2d_rows) compiled with AVX2.
///
/// # Safety
///
/// The CPU must support AVX2 (see [`super::avx2_available`]).
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
unsafe fn transpose_conv2d_rows_avx2(
    params: &TransposeConv2dParams,
    input_shape: Nhwc,
    input: &[i8],
    weights: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    rows: core::ops::Range<usize>,
    output: &mut [i8],
) -> Result<()> {
    portable::transpose_conv2d_rows(
        params,
        input_shape,
        input,
        weights,
        bias,
        requant,
        output_shape,
        rows,
        output,
    )
}

/// The transposed convolution for output rows `rows` only (the engine's workers): the AVX2
/// build when the CPU has AVX2, else the portable kernel.
#[allow(clippy::too_many_arguments)]
pub(crate) fn transpose_conv2d_rows(
    params: &TransposeConv2dParams,
    input_shape: Nhwc,
    input: &[i8],
    weights: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    rows: core::ops::Range<usize>,
    output: &mut [i8],
) -> Result<()> {
    if super::avx2_available() {
        // Safety: AVX2 support was just detected.
        return unsafe {
            transpose_conv2d_rows_avx2(
                params,
                input_shape,
                input,
                weights,
                bias,
                requant,
                output_shape,
                rows,
                output,
            )
        };
    }
    portable::transpose_conv2d_rows(
        params,
        input_shape,
        input,
        weights,
        bias,
        requant,
        output_shape,
        rows,
        output,
    )
}
