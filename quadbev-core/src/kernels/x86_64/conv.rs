//! AVX2 convolution: the register tile of [`crate::kernels::portable::conv`] in `core::arch`.
//!
//! Exactness: the widened input holds `x - zp` in `[-255, 255]` as `i16` and the packed weights
//! are in `[-127, 127]`, so `vpmaddwd` (two `i16 x i16` products summed into an `i32` lane) is
//! exact (it only wraps for `-32768 * -32768` twice) and the `i32` adds are exact under the
//! depth bound. There is no `u8 x s8` step, hence no `vpmaddubsw` saturation to work around; on
//! a CPU with one or two vector multiply pipes `vpmaddwd` on 16 MACs costs the same as
//! `vpmaddubsw + vpmaddwd` on 32.
//!
//! With AVX-VNNI (`vpdpwssd`, the fused `vpmaddwd + vpaddd`, non-saturating) the same tile
//! runs on the same packed data in half the vector instructions: [`conv2d_avx_vnni`].
//!
//! Tile: 4 pixels x 16 output channels = 8 `ymm` accumulators, 2 weight registers, one
//! broadcast of a channel pair per pixel (`vpbroadcastd` from memory).

use crate::error::{Error, Result};
use crate::kernels::portable::conv::{conv2d_with, PackedConvWeights, TileAcc, TileArgs, OC_BLOCK};
use crate::kernels::{Nhwc, Requant};
use core::arch::x86_64::{
    __m256i, _mm256_add_epi32, _mm256_dpwssd_avx_epi32, _mm256_loadu_si256, _mm256_madd_epi16,
    _mm256_set1_epi32, _mm256_setzero_si256, _mm256_storeu_si256,
};

/// The AVX2 tile; errors (never runs) without AVX2 or when a read would leave the buffers.
pub(crate) fn tile_avx2(a: &TileArgs<'_>, acc: &mut TileAcc) -> Result<()> {
    if !super::avx2_available() {
        return Err(Error::InvalidParameter("AVX2 not available on this CPU"));
    }
    a.check_bounds()?;
    // Safety: AVX2 is available (checked above), which is the only precondition of calling the
    // `#[target_feature(enable = "avx2")]` functions; their reads stay within `a.x` and `a.w`
    // by `check_bounds`.
    unsafe {
        match (a.n_pix, a.n_blocks) {
            (4, 2) => tile_n::<4, 2>(a, acc),
            (3, 2) => tile_n::<3, 2>(a, acc),
            (2, 2) => tile_n::<2, 2>(a, acc),
            (1, 2) => tile_n::<1, 2>(a, acc),
            (4, 1) => tile_n::<4, 1>(a, acc),
            (3, 1) => tile_n::<3, 1>(a, acc),
            (2, 1) => tile_n::<2, 1>(a, acc),
            (1, 1) => tile_n::<1, 1>(a, acc),
            _ => return Err(Error::InvalidParameter("conv tile size")),
        }
    }
    Ok(())
}

/// The AVX-VNNI tile; errors (never runs) without AVX2 + AVX-VNNI or when a read would leave the buffers.
pub(crate) fn tile_avx_vnni(a: &TileArgs<'_>, acc: &mut TileAcc) -> Result<()> {
    if !super::avx_vnni_available() {
        return Err(Error::InvalidParameter(
            "AVX-VNNI not available on this CPU",
        ));
    }
    a.check_bounds()?;
    // Safety: AVX2 and AVX-VNNI are available (checked above), which is the only precondition of calling the
    // `#[target_feature(enable = "avx2,avxvnni")]` functions; their reads stay within `a.x` and `a.w`
    // by `check_bounds`.
    unsafe {
        match (a.n_pix, a.n_blocks) {
            (4, 2) => tile_vnni_n::<4, 2>(a, acc),
            (3, 2) => tile_vnni_n::<3, 2>(a, acc),
            (2, 2) => tile_vnni_n::<2, 2>(a, acc),
            (1, 2) => tile_vnni_n::<1, 2>(a, acc),
            (4, 1) => tile_vnni_n::<4, 1>(a, acc),
            (3, 1) => tile_vnni_n::<3, 1>(a, acc),
            (2, 1) => tile_vnni_n::<2, 1>(a, acc),
            (1, 1) => tile_vnni_n::<1, 1>(a, acc),
            _ => return Err(Error::InvalidParameter("conv tile size")),
        }
    }
    Ok(())
}

/// `MR` pixels x `NB` blocks of 8 output channels.
///
/// # Safety
///
/// The CPU must support AVX2 and `a.check_bounds()` must have returned `Ok` with
/// `a.n_pix == MR`, `a.n_blocks == NB`.
#[target_feature(enable = "avx2")]
unsafe fn tile_n<const MR: usize, const NB: usize>(a: &TileArgs<'_>, acc: &mut TileAcc) {
    debug_assert!(a.check_bounds().is_ok() && a.n_pix == MR && a.n_blocks == NB);
    let mut s = [[_mm256_setzero_si256(); NB]; MR];
    let x = a.x.as_ptr();
    let mut wp = a.w.as_ptr();
    for ky in 0..a.kh {
        for kx in 0..a.kw {
            let xo = a.pix_base + ky * a.row_step + kx * a.col_step;
            for p in 0..a.pairs {
                // Safety: block b's weights for (tap, pair) are at b * block_len +
                // (tap * pairs + p) * 16, 16 i16s, inside `a.w` (check_bounds: NB blocks).
                let w = unsafe {
                    let w0 = _mm256_loadu_si256(wp as *const __m256i);
                    let w1 = if NB == 2 {
                        _mm256_loadu_si256(wp.add(a.block_len) as *const __m256i)
                    } else {
                        w0
                    };
                    [w0, w1]
                };
                for (m, sm) in s.iter_mut().enumerate() {
                    // Safety: the pair at xo + m * pix_step + 2p is inside `a.x`
                    // (check_bounds covers the last pixel's last tap's last pair).
                    let pair = unsafe {
                        (x.add(xo + m * a.pix_step + 2 * p) as *const i32).read_unaligned()
                    };
                    let xb = _mm256_set1_epi32(pair);
                    for (b, sb) in sm.iter_mut().enumerate() {
                        *sb = _mm256_add_epi32(*sb, _mm256_madd_epi16(xb, w[b]));
                    }
                }
                // Safety: stays within block 0 (at most one past its last pair).
                wp = unsafe { wp.add(2 * OC_BLOCK) };
            }
        }
    }
    for (sm, am) in s.iter().zip(acc.iter_mut()) {
        for (b, sb) in sm.iter().enumerate() {
            // Safety: `am` has 16 i32s; block b writes its 8 at b * 8.
            unsafe { _mm256_storeu_si256(am[b * OC_BLOCK..].as_mut_ptr() as *mut __m256i, *sb) };
        }
    }
}

/// [`tile_n`] with `vpdpwssd`.
///
/// # Safety
///
/// The CPU must support AVX2 and AVX-VNNI, and `a.check_bounds()` must have returned `Ok` with
/// `a.n_pix == MR`, `a.n_blocks == NB`.
#[target_feature(enable = "avx2,avxvnni")]
unsafe fn tile_vnni_n<const MR: usize, const NB: usize>(a: &TileArgs<'_>, acc: &mut TileAcc) {
    debug_assert!(a.check_bounds().is_ok() && a.n_pix == MR && a.n_blocks == NB);
    let mut s = [[_mm256_setzero_si256(); NB]; MR];
    let x = a.x.as_ptr();
    let mut wp = a.w.as_ptr();
    for ky in 0..a.kh {
        for kx in 0..a.kw {
            let xo = a.pix_base + ky * a.row_step + kx * a.col_step;
            for p in 0..a.pairs {
                // Safety: block b's weights for (tap, pair) are at b * block_len +
                // (tap * pairs + p) * 16, 16 i16s, inside `a.w` (check_bounds: NB blocks).
                let w = unsafe {
                    let w0 = _mm256_loadu_si256(wp as *const __m256i);
                    let w1 = if NB == 2 {
                        _mm256_loadu_si256(wp.add(a.block_len) as *const __m256i)
                    } else {
                        w0
                    };
                    [w0, w1]
                };
                for (m, sm) in s.iter_mut().enumerate() {
                    // Safety: the pair at xo + m * pix_step + 2p is inside `a.x`
                    // (check_bounds covers the last pixel's last tap's last pair).
                    let pair = unsafe {
                        (x.add(xo + m * a.pix_step + 2 * p) as *const i32).read_unaligned()
                    };
                    let xb = _mm256_set1_epi32(pair);
                    for (b, sb) in sm.iter_mut().enumerate() {
                        *sb = _mm256_dpwssd_avx_epi32(*sb, xb, w[b]);
                    }
                }
                // Safety: stays within block 0 (at most one past its last pair).
                wp = unsafe { wp.add(2 * OC_BLOCK) };
            }
        }
    }
    for (sm, am) in s.iter().zip(acc.iter_mut()) {
        for (b, sb) in sm.iter().enumerate() {
            // Safety: `am` has 16 i32s; block b writes its 8 at b * 8.
            unsafe { _mm256_storeu_si256(am[b * OC_BLOCK..].as_mut_ptr() as *mut __m256i, *sb) };
        }
    }
}

/// The convolution with the AVX2 tile (depthwise layers use the portable channel loop).
/// Errors when the CPU lacks AVX2; otherwise the checks, errors and bytes of
/// [`crate::kernels::conv::conv2d_reference`].
#[allow(clippy::too_many_arguments)]
pub fn conv2d_avx2(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: &mut [i16],
) -> Result<()> {
    if !super::avx2_available() {
        return Err(Error::InvalidParameter("AVX2 not available on this CPU"));
    }
    conv2d_with(
        tile_avx2,
        input_shape,
        input,
        packed,
        bias,
        requant,
        output_shape,
        output,
        scratch,
    )
}

/// The convolution with the AVX-VNNI tile (`vpdpwssd`); errors when the CPU lacks it.
/// Otherwise the checks, errors and bytes of [`crate::kernels::conv::conv2d_reference`].
#[allow(clippy::too_many_arguments)]
pub fn conv2d_avx_vnni(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: &mut [i16],
) -> Result<()> {
    if !super::avx_vnni_available() {
        return Err(Error::InvalidParameter(
            "AVX-VNNI not available on this CPU",
        ));
    }
    conv2d_with(
        tile_avx_vnni,
        input_shape,
        input,
        packed,
        bias,
        requant,
        output_shape,
        output,
        scratch,
    )
}
