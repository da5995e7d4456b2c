//! AVX2 convolution: the register tile of the generic `i16` driver
//! (`kernels::conv_driver`, the one [`crate::kernels::portable::conv`] runs too) in
//! `core::arch`.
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
//! Tile: 6 pixels (AVX-VNNI: 4) x 16 output channels = 12 `ymm` accumulators, 2 weight registers, one
//! broadcast of a channel pair per pixel (`vpbroadcastd` from memory).

use crate::error::{Error, Result};
use crate::fixed_point::Rounding;
use crate::kernels::conv::ConvGeometry;
use crate::kernels::conv_driver::{
    conv2d_rows_with, conv2d_with, depthwise_chunk, depthwise_row, general_row, requant_scalar,
    widen_plain, Kernels, TileAcc, TileArgs, TileChannels,
};
use crate::kernels::conv_layout::{PackedConvWeights, Plan, OC_BLOCK, OC_TILE};
use crate::kernels::{Nhwc, Requant};
use core::arch::x86_64::{
    __m128i, _mm256_castsi256_si128, _mm256_extracti128_si256, _mm256_packs_epi32,
    _mm256_permute4x64_epi64, _mm_packs_epi16, _mm_storeu_si128,
};
use core::arch::x86_64::{
    __m256i, _mm256_add_epi32, _mm256_add_epi64, _mm256_and_si256, _mm256_blend_epi32,
    _mm256_cmpgt_epi32, _mm256_dpwssd_avx_epi32, _mm256_loadu_si256, _mm256_madd_epi16,
    _mm256_max_epi32, _mm256_min_epi32, _mm256_mul_epi32, _mm256_set1_epi32, _mm256_set1_epi64x,
    _mm256_setzero_si256, _mm256_slli_epi64, _mm256_sllv_epi32, _mm256_srai_epi32,
    _mm256_srav_epi32, _mm256_srli_epi64, _mm256_storeu_si256, _mm256_sub_epi32,
};
use core::arch::x86_64::{_mm256_permute2x128_si256, _mm256_unpackhi_epi16, _mm256_unpacklo_epi16};

/// AVX2 tile with AVX2 requantization.
const AVX2: Kernels = Kernels {
    tile: tile_avx2,
    requant: requant_avx2,
    pix: 6,
    depthwise: depthwise_row_avx2,
    general: general_row,
    widen: widen_plain,
};

/// AVX-VNNI tile with AVX2 requantization.
const AVX_VNNI: Kernels = Kernels {
    tile: tile_avx_vnni,
    requant: requant_avx2,
    // 6 pixels measured 8 % slower than 4 with vpdpwssd (AVX2 and portable gain with 6).
    pix: 4,
    depthwise: depthwise_row_avx2,
    general: general_row,
    widen: widen_plain,
};

/// Requantization of a pixel's tile, 8 channels per `ymm`, bit-exact with
/// [`crate::fixed_point::requantize`] under double rounding when no channel shifts left (the
/// usual case: multipliers below 1); otherwise, and without AVX2, the scalar path.
pub(crate) fn requant_avx2(
    ch: &TileChannels,
    acc: &[i32; OC_TILE],
    requant: &Requant<'_>,
    out: &mut [i8],
) {
    if !ch.no_left_shift || requant.rounding != Rounding::Double || !super::avx2_available() {
        return requant_scalar(ch, acc, requant, out);
    }
    let mut bytes = [0i8; OC_TILE];
    // Safety: AVX2 is available (checked above).
    unsafe { requant8x2(ch, acc, requant, &mut bytes) };
    let n = ch.n_oc.min(out.len());
    // In [clamp.min, clamp.max] by construction.
    out[..n].copy_from_slice(&bytes[..n]);
}

/// Both halves of a tile's channels (lanes past `n_oc` compute garbage that is not stored).
///
/// `SaturatingRoundingDoublingHighMul(x, m)` for `m >= 0` is `floor((x * m + 2^30) / 2^31)`
/// for either sign of the product (the negative nudge `1 - 2^30` followed by truncation toward
/// zero is the same floor), whose low 32 bits are bits 31..62 of the 64-bit sum: a logical
/// 64-bit shift suffices. `RoundingDivideByPOT` is the scalar formula with per-lane shifts.
/// The sum with the zero point is done after clamping to `[-1024, 1024]`, which gives the
/// same final clamp as the scalar saturating add.
///
/// # Safety
///
/// The CPU must support AVX2.
#[target_feature(enable = "avx2")]
unsafe fn requant8x2(
    ch: &TileChannels,
    acc: &[i32; OC_TILE],
    requant: &Requant<'_>,
    bytes: &mut [i8; OC_TILE],
) {
    let ones = _mm256_set1_epi32(1);
    let nudge = _mm256_set1_epi64x(1 << 30);
    let zero = _mm256_setzero_si256();
    let lo = _mm256_set1_epi32(-1024);
    let hi = _mm256_set1_epi32(1024);
    let zp = _mm256_set1_epi32(requant.output_zero_point);
    let cmin = _mm256_set1_epi32(requant.clamp.min as i32);
    let cmax = _mm256_set1_epi32(requant.clamp.max as i32);
    let mut halves = [zero; 2];
    for h in 0..2 {
        // Safety: each array has 16 i32s; half h reads/writes its 8 at 8 * h.
        let (a, b, m, e) = unsafe {
            (
                _mm256_loadu_si256(acc[8 * h..].as_ptr() as *const __m256i),
                _mm256_loadu_si256(ch.bias[8 * h..].as_ptr() as *const __m256i),
                _mm256_loadu_si256(ch.mult[8 * h..].as_ptr() as *const __m256i),
                _mm256_loadu_si256(ch.right[8 * h..].as_ptr() as *const __m256i),
            )
        };
        // acc + bias: exact in i32 under the depth and bias bounds.
        let x = _mm256_add_epi32(a, b);
        let even = _mm256_srli_epi64(_mm256_add_epi64(_mm256_mul_epi32(x, m), nudge), 31);
        let odd = _mm256_srli_epi64(
            _mm256_add_epi64(
                _mm256_mul_epi32(_mm256_srli_epi64(x, 32), _mm256_srli_epi64(m, 32)),
                nudge,
            ),
            31,
        );
        let hm = _mm256_blend_epi32(even, _mm256_slli_epi64(odd, 32), 0b1010_1010);
        let mask = _mm256_sub_epi32(_mm256_sllv_epi32(ones, e), ones);
        let rem = _mm256_and_si256(hm, mask);
        let thr = _mm256_sub_epi32(_mm256_srai_epi32(mask, 1), _mm256_cmpgt_epi32(zero, hm));
        let q = _mm256_sub_epi32(_mm256_srav_epi32(hm, e), _mm256_cmpgt_epi32(rem, thr));
        let q = _mm256_min_epi32(_mm256_max_epi32(q, lo), hi);
        let q = _mm256_add_epi32(q, zp);
        halves[h] = _mm256_min_epi32(_mm256_max_epi32(q, cmin), cmax);
    }
    // 16 x i32 (each in [-128, 127]) -> 16 x i8 in order: the saturating packs are exact here;
    // packs works per 128-bit lane, the 64-bit permute restores the order.
    let w16 = _mm256_permute4x64_epi64(_mm256_packs_epi32(halves[0], halves[1]), 0b11_01_10_00);
    let b8 = _mm_packs_epi16(
        _mm256_castsi256_si128(w16),
        _mm256_extracti128_si256(w16, 1),
    );
    // Safety: `bytes` has 16 i8s.
    unsafe { _mm_storeu_si128(bytes.as_mut_ptr() as *mut __m128i, b8) };
}

/// Requantizes block `block` of the first `n_pix` pixels of a tile's accumulators,
/// `acc[m][block]` -> `out[first + m * stride..][..ch.n_oc]`, with the channel parameters and
/// constants loaded once for all pixels. Same bytes as [`requant_avx2`] per pixel (which it
/// falls back to for left shifts, single rounding, or no AVX2).
#[allow(clippy::too_many_arguments)]
pub(crate) fn requant_block_avx2<const P: usize, const B: usize>(
    ch: &TileChannels,
    acc: &[[[i32; OC_TILE]; B]; P],
    block: usize,
    n_pix: usize,
    requant: &Requant<'_>,
    out: &mut [i8],
    first: usize,
    stride: usize,
) {
    let in_bounds = block < B
        && (1..=P).contains(&n_pix)
        && (1..=OC_TILE).contains(&ch.n_oc)
        && (n_pix - 1)
            .checked_mul(stride)
            .and_then(|v| v.checked_add(first))
            .and_then(|v| v.checked_add(OC_TILE.max(ch.n_oc)))
            .is_some_and(|end| end <= out.len());
    if !in_bounds
        || !ch.no_left_shift
        || requant.rounding != Rounding::Double
        || !super::avx2_available()
    {
        for (m, am) in acc.iter().enumerate().take(n_pix) {
            if let Some(a) = am.get(block) {
                let start = first + m * stride;
                if let Some(o) = out.get_mut(start..start + ch.n_oc) {
                    requant_scalar(ch, a, requant, o);
                }
            }
        }
        return;
    }
    // Safety: AVX2 is available; every 16-byte store at first + m * stride is inside `out`
    // (checked above: the last one ends at most at out.len()).
    unsafe { requant_block_inner(ch, acc, block, n_pix, requant, out, first, stride) };
}

/// # Safety
///
/// AVX2 must be available and the bounds of [`requant_block_avx2`] must hold.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
unsafe fn requant_block_inner<const P: usize, const B: usize>(
    ch: &TileChannels,
    acc: &[[[i32; OC_TILE]; B]; P],
    block: usize,
    n_pix: usize,
    requant: &Requant<'_>,
    out: &mut [i8],
    first: usize,
    stride: usize,
) {
    let ones = _mm256_set1_epi32(1);
    let nudge = _mm256_set1_epi64x(1 << 30);
    let zero = _mm256_setzero_si256();
    let lo = _mm256_set1_epi32(-1024);
    let hi = _mm256_set1_epi32(1024);
    let zp = _mm256_set1_epi32(requant.output_zero_point);
    let cmin = _mm256_set1_epi32(requant.clamp.min as i32);
    let cmax = _mm256_set1_epi32(requant.clamp.max as i32);
    // Safety: the TileChannels arrays have 16 i32s; half h reads its 8 at 8 * h.
    let load = |v: &[i32; OC_TILE], h: usize| unsafe {
        _mm256_loadu_si256(v[8 * h..].as_ptr() as *const __m256i)
    };
    let (b, m, e) = (
        [load(&ch.bias, 0), load(&ch.bias, 1)],
        [load(&ch.mult, 0), load(&ch.mult, 1)],
        [load(&ch.right, 0), load(&ch.right, 1)],
    );
    let m_odd = [_mm256_srli_epi64(m[0], 32), _mm256_srli_epi64(m[1], 32)];
    for (px, am) in acc.iter().enumerate().take(n_pix) {
        let a = &am[block];
        let mut halves = [zero; 2];
        for h in 0..2 {
            let x = _mm256_add_epi32(load(a, h), b[h]);
            let even = _mm256_srli_epi64(_mm256_add_epi64(_mm256_mul_epi32(x, m[h]), nudge), 31);
            let odd = _mm256_srli_epi64(
                _mm256_add_epi64(_mm256_mul_epi32(_mm256_srli_epi64(x, 32), m_odd[h]), nudge),
                31,
            );
            let hm = _mm256_blend_epi32(even, _mm256_slli_epi64(odd, 32), 0b1010_1010);
            let mask = _mm256_sub_epi32(_mm256_sllv_epi32(ones, e[h]), ones);
            let rem = _mm256_and_si256(hm, mask);
            let thr = _mm256_sub_epi32(_mm256_srai_epi32(mask, 1), _mm256_cmpgt_epi32(zero, hm));
            let q = _mm256_sub_epi32(_mm256_srav_epi32(hm, e[h]), _mm256_cmpgt_epi32(rem, thr));
            let q = _mm256_add_epi32(_mm256_min_epi32(_mm256_max_epi32(q, lo), hi), zp);
            halves[h] = _mm256_min_epi32(_mm256_max_epi32(q, cmin), cmax);
        }
        let w16 = _mm256_permute4x64_epi64(_mm256_packs_epi32(halves[0], halves[1]), 0b11_01_10_00);
        let b8 = _mm_packs_epi16(
            _mm256_castsi256_si128(w16),
            _mm256_extracti128_si256(w16, 1),
        );
        let start = first + px * stride;
        if ch.n_oc == OC_TILE {
            // Safety: out[start..start + 16] is inside `out` (caller's bounds).
            unsafe { _mm_storeu_si128(out.as_mut_ptr().add(start) as *mut __m128i, b8) };
        } else {
            let mut bytes = [0i8; OC_TILE];
            // Safety: `bytes` has 16 i8s.
            unsafe { _mm_storeu_si128(bytes.as_mut_ptr() as *mut __m128i, b8) };
            out[start..start + ch.n_oc].copy_from_slice(&bytes[..ch.n_oc]);
        }
    }
}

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
            (6, 2) => tile_n::<6, 2>(a, acc),
            (5, 2) => tile_n::<5, 2>(a, acc),
            (4, 2) => tile_n::<4, 2>(a, acc),
            (3, 2) => tile_n::<3, 2>(a, acc),
            (2, 2) => tile_n::<2, 2>(a, acc),
            (1, 2) => tile_n::<1, 2>(a, acc),
            (6, 1) => tile_n::<6, 1>(a, acc),
            (5, 1) => tile_n::<5, 1>(a, acc),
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
            (6, 2) => tile_vnni_n::<6, 2>(a, acc),
            (5, 2) => tile_vnni_n::<5, 2>(a, acc),
            (4, 2) => tile_vnni_n::<4, 2>(a, acc),
            (3, 2) => tile_vnni_n::<3, 2>(a, acc),
            (2, 2) => tile_vnni_n::<2, 2>(a, acc),
            (1, 2) => tile_vnni_n::<1, 2>(a, acc),
            (6, 1) => tile_vnni_n::<6, 1>(a, acc),
            (5, 1) => tile_vnni_n::<5, 1>(a, acc),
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

/// Most taps [`depthwise_row_avx2`] handles (8x8); larger kernels take the portable row.
const DW_MAX_TAPS: usize = 64;
/// Pixels of a depthwise row requantized together.
const DW_PIX: usize = 8;

/// Depthwise row on AVX2: full chunks of 16 channels accumulate two taps per `vpmaddwd`
/// (the two taps' inputs and weights interleaved per channel with `vpunpck{l,h}wd`: each
/// `i32` lane gets `x_t * w_t + x_u * w_u`, exact in `i32`), the weight pairs interleaved once
/// per chunk; a tail chunk and kernels above [`DW_MAX_TAPS`] taps take [`depthwise_chunk`].
/// Without AVX2, the portable row.
#[allow(clippy::too_many_arguments)]
fn depthwise_row_avx2(
    kernels: &Kernels,
    g: &ConvGeometry,
    plan: &Plan,
    x: &[i16],
    x_row: usize,
    w: &[i16],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    out_row: &mut [i8],
) {
    if !super::avx2_available() || plan.taps > DW_MAX_TAPS {
        return depthwise_row(kernels, g, plan, x, x_row, w, bias, requant, out_row);
    }
    // Safety: AVX2 is available (checked above); every vector load in the function is of a
    // slice of 16 `i16`s taken with bounds-checked indexing.
    unsafe { depthwise_row_avx2_inner(kernels, g, plan, x, x_row, w, bias, requant, out_row) }
}

/// # Safety
///
/// AVX2 must be available and `plan.taps <= DW_MAX_TAPS`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
unsafe fn depthwise_row_avx2_inner(
    kernels: &Kernels,
    g: &ConvGeometry,
    plan: &Plan,
    x: &[i16],
    x_row: usize,
    w: &[i16],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    out_row: &mut [i8],
) {
    let p = &g.params;
    let c_n = g.output.c;
    let taps = plan.taps;
    let row_step = p.dilation_h * plan.padded_w * c_n;
    let col_step = p.dilation_w * c_n;
    // Input offset of each tap from the pixel's base.
    let mut off = [0usize; DW_MAX_TAPS];
    for (t, o) in off.iter_mut().enumerate().take(taps) {
        *o = (t / p.kernel_w) * row_step + (t % p.kernel_w) * col_step;
    }
    let pairs = taps.div_ceil(2);
    let load = |s: &[i16]| -> __m256i {
        let s = &s[..OC_TILE];
        // Safety: `s` has 16 i16s (the slice above is bounds checked).
        unsafe { _mm256_loadu_si256(s.as_ptr() as *const __m256i) }
    };
    let zero = _mm256_setzero_si256();
    let mut c0 = 0;
    while c0 < c_n {
        let len = (c_n - c0).min(OC_TILE);
        let channels = TileChannels::new(c0, len, bias, requant);
        if len < OC_TILE {
            depthwise_chunk(kernels, g, plan, x, x_row, w, &channels, requant, out_row);
            c0 += len;
            continue;
        }
        // Weight pairs (taps 2i, 2i + 1; a zero weight past the last tap), interleaved.
        let mut wp = [[zero; 2]; DW_MAX_TAPS / 2];
        for (i, wpi) in wp.iter_mut().enumerate().take(pairs) {
            let w0 = load(&w[2 * i * c_n + c0..]);
            let w1 = if 2 * i + 1 < taps {
                load(&w[(2 * i + 1) * c_n + c0..])
            } else {
                zero
            };
            *wpi = [_mm256_unpacklo_epi16(w0, w1), _mm256_unpackhi_epi16(w0, w1)];
        }
        // Accumulators of up to DW_PIX pixels, requantized together.
        let mut acc = [[[0i32; OC_TILE]; 1]; DW_PIX];
        let ow = g.output.w;
        let mut ox0 = 0;
        while ox0 < ow {
            let n_pix = (ow - ox0).min(DW_PIX);
            for (m, am) in acc.iter_mut().enumerate().take(n_pix) {
                let xb = &x[x_row + (ox0 + m) * p.stride_w * c_n + c0..];
                let (mut lo, mut hi) = (zero, zero);
                for (i, wpi) in wp.iter().enumerate().take(pairs) {
                    let x0 = load(&xb[off[2 * i]..]);
                    // Past the last tap the weight is 0: any input gives the same sum.
                    let x1 = if 2 * i + 1 < taps {
                        load(&xb[off[2 * i + 1]..])
                    } else {
                        x0
                    };
                    lo = _mm256_add_epi32(
                        lo,
                        _mm256_madd_epi16(_mm256_unpacklo_epi16(x0, x1), wpi[0]),
                    );
                    hi = _mm256_add_epi32(
                        hi,
                        _mm256_madd_epi16(_mm256_unpackhi_epi16(x0, x1), wpi[1]),
                    );
                }
                // lo holds channels 0-3 | 8-11, hi 4-7 | 12-15 (unpack works per 128-bit
                // lane). Safety: `am[0]` has 16 i32s.
                unsafe {
                    _mm256_storeu_si256(
                        am[0].as_mut_ptr() as *mut __m256i,
                        _mm256_permute2x128_si256::<0x20>(lo, hi),
                    );
                    _mm256_storeu_si256(
                        am[0][OC_BLOCK..].as_mut_ptr() as *mut __m256i,
                        _mm256_permute2x128_si256::<0x31>(lo, hi),
                    );
                }
            }
            requant_block_avx2(
                &channels,
                &acc,
                0,
                n_pix,
                requant,
                out_row,
                ox0 * c_n + c0,
                c_n,
            );
            ox0 += n_pix;
        }
        c0 += len;
    }
}

/// The convolution with the AVX2 tile and AVX2 requantization (depthwise layers: the AVX2
/// depthwise row).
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
        &AVX2,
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
        &AVX_VNNI,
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

/// [`conv2d_avx2`] (`vnni = false`) or [`conv2d_avx_vnni`] for output rows `rows` (global
/// rows `n * out_h + oy`) only, into `output` holding exactly those rows (the engine's
/// workers); errors when the CPU lacks the tile's features.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d_rows(
    vnni: bool,
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    rows: core::ops::Range<usize>,
    output: &mut [i8],
    scratch: &mut [i16],
) -> Result<()> {
    let kernels = if vnni {
        if !super::avx_vnni_available() {
            return Err(Error::InvalidParameter(
                "AVX-VNNI not available on this CPU",
            ));
        }
        &AVX_VNNI
    } else {
        if !super::avx2_available() {
            return Err(Error::InvalidParameter("AVX2 not available on this CPU"));
        }
        &AVX2
    };
    conv2d_rows_with(
        kernels,
        input_shape,
        input,
        packed,
        bias,
        requant,
        output_shape,
        rows,
        output,
        scratch,
    )
}
