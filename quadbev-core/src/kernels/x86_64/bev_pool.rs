//! BEV pooling: AVX2 build of the portable kernel, and the run-time dispatch.

use crate::bev::pool::{BevPoolParams, ValidPoolTables};
use crate::error::Result;
use crate::kernels::portable;

/// The portable BEV pooling compiled with AVX2.
///
/// # Safety
///
/// The CPU must support AVX2 (see [`super::avx2_available`]).
#[target_feature(enable = "avx2")]
pub unsafe fn bev_pool_avx2(
    tables: &ValidPoolTables<'_>,
    depth: &[i8],
    feat: &[i8],
    channels: usize,
    params: &BevPoolParams,
    output: &mut [i8],
) -> Result<()> {
    portable::bev_pool::bev_pool(tables, depth, feat, channels, params, output)
}

/// BEV pooling: the AVX2 build when the CPU has AVX2, else the portable kernel; same results.
pub fn bev_pool(
    tables: &ValidPoolTables<'_>,
    depth: &[i8],
    feat: &[i8],
    channels: usize,
    params: &BevPoolParams,
    output: &mut [i8],
) -> Result<()> {
    if super::avx2_available() {
        // Safety: AVX2 support was just detected.
        return unsafe { bev_pool_avx2(tables, depth, feat, channels, params, output) };
    }
    portable::bev_pool::bev_pool(tables, depth, feat, channels, params, output)
}

/// The portable accumulating BEV pooling compiled with AVX2.
///
/// # Safety
///
/// The CPU must support AVX2 (see [`super::avx2_available`]).
#[target_feature(enable = "avx2")]
pub unsafe fn bev_pool_accumulate_avx2(
    tables: &ValidPoolTables<'_>,
    depth: &[i8],
    feat: &[i8],
    channels: usize,
    zero_points: (i32, i32),
    acc: &mut [i32],
) -> Result<()> {
    portable::bev_pool::bev_pool_accumulate(tables, depth, feat, channels, zero_points, acc)
}

/// Accumulating BEV pooling: the AVX2 build when the CPU has AVX2, else the portable kernel;
/// same results.
pub fn bev_pool_accumulate(
    tables: &ValidPoolTables<'_>,
    depth: &[i8],
    feat: &[i8],
    channels: usize,
    zero_points: (i32, i32),
    acc: &mut [i32],
) -> Result<()> {
    if super::avx2_available() {
        // Safety: AVX2 support was just detected.
        return unsafe {
            bev_pool_accumulate_avx2(tables, depth, feat, channels, zero_points, acc)
        };
    }
    portable::bev_pool::bev_pool_accumulate(tables, depth, feat, channels, zero_points, acc)
}
