//! Bilinear upsampling: AVX2 build of the portable kernel, and the run-time dispatch.

use crate::error::Result;
use crate::kernels::portable;
use crate::kernels::Nhwc;

/// The portable bilinear upsampling compiled with AVX2.
///
/// # Safety
///
/// The CPU must support AVX2 (see [`super::avx2_available`]).
#[target_feature(enable = "avx2")]
pub unsafe fn upsample_bilinear_avx2(
    input: &[i8],
    shape: Nhwc,
    factor_h: usize,
    factor_w: usize,
    align_corners: bool,
    output: &mut [i8],
) -> Result<()> {
    portable::upsample::upsample_bilinear(input, shape, factor_h, factor_w, align_corners, output)
}

/// The bilinear upsampling: the AVX2 build when the CPU has AVX2, else the portable kernel; same results.
pub fn upsample_bilinear(
    input: &[i8],
    shape: Nhwc,
    factor_h: usize,
    factor_w: usize,
    align_corners: bool,
    output: &mut [i8],
) -> Result<()> {
    if super::avx2_available() {
        // Safety: AVX2 support was just detected.
        return unsafe {
            upsample_bilinear_avx2(input, shape, factor_h, factor_w, align_corners, output)
        };
    }
    portable::upsample::upsample_bilinear(input, shape, factor_h, factor_w, align_corners, output)
}
