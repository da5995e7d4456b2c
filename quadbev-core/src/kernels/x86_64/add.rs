//! Elementwise add: AVX2 build of the portable kernel, and the run-time dispatch.

use crate::error::Result;
use crate::kernels::add::AddParams;
use crate::kernels::portable;

/// The portable elementwise add compiled with AVX2.
///
/// # Safety
///
/// The CPU must support AVX2 (see [`super::avx2_available`]).
#[target_feature(enable = "avx2")]
pub unsafe fn add_avx2(a: &[i8], b: &[i8], params: &AddParams, output: &mut [i8]) -> Result<()> {
    portable::add::add(a, b, params, output)
}

/// The elementwise add: the AVX2 build when the CPU has AVX2, else the portable kernel; same results.
pub fn add(a: &[i8], b: &[i8], params: &AddParams, output: &mut [i8]) -> Result<()> {
    if super::avx2_available() {
        // Safety: AVX2 support was just detected.
        return unsafe { add_avx2(a, b, params, output) };
    }
    portable::add::add(a, b, params, output)
}

/// The portable in-place add compiled with AVX2.
///
/// # Safety
///
/// The CPU must support AVX2 (see [`super::avx2_available`]).
#[target_feature(enable = "avx2")]
pub unsafe fn add_in_place_avx2(a: &mut [i8], b: &[i8], params: &AddParams) -> Result<()> {
    portable::add::add_in_place(a, b, params)
}

/// The in-place add: the AVX2 build when the CPU has AVX2, else the portable kernel; same results.
pub fn add_in_place(a: &mut [i8], b: &[i8], params: &AddParams) -> Result<()> {
    if super::avx2_available() {
        // Safety: AVX2 support was just detected.
        return unsafe { add_in_place_avx2(a, b, params) };
    }
    portable::add::add_in_place(a, b, params)
}
