//! Bilinear grid resample: AVX2 build of the portable kernel, and the run-time dispatch.

use crate::error::Result;
use crate::kernels::portable;
use crate::kernels::resample::{GridCoord, ResampleParams};
use crate::kernels::Nhwc;

/// The portable bilinear grid resample compiled with AVX2.
///
/// # Safety
///
/// The CPU must support AVX2 (see [`super::avx2_available`]).
#[target_feature(enable = "avx2")]
pub unsafe fn resample_bilinear_avx2(
    input: &[i8],
    shape: Nhwc,
    grid: &[[GridCoord; 2]],
    out_h: usize,
    out_w: usize,
    params: &ResampleParams,
    output: &mut [i8],
) -> Result<()> {
    portable::resample::resample_bilinear(input, shape, grid, out_h, out_w, params, output)
}

/// The bilinear grid resample: the AVX2 build when the CPU has AVX2, else the portable kernel; same results.
pub fn resample_bilinear(
    input: &[i8],
    shape: Nhwc,
    grid: &[[GridCoord; 2]],
    out_h: usize,
    out_w: usize,
    params: &ResampleParams,
    output: &mut [i8],
) -> Result<()> {
    if super::avx2_available() {
        // Safety: AVX2 support was just detected.
        return unsafe { resample_bilinear_avx2(input, shape, grid, out_h, out_w, params, output) };
    }
    portable::resample::resample_bilinear(input, shape, grid, out_h, out_w, params, output)
}
