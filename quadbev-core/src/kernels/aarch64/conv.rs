//! Armv8.0 NEON convolution: the register tile of the generic `i16` driver
//! (`kernels::conv_driver`, the one [`crate::kernels::portable::conv`] runs too) in
//! `core::arch::aarch64`.
//!
//! Exactness: the widened input holds `x - zp` in `[-255, 255]` as `i16` and the packed
//! weights are in `[-127, 127]`, so every product fits an `i16` (`|p| <= 32,385`): `mul` of
//! 8 lanes is exact, and `sadalp` adds each adjacent pair of products (the two channels of a
//! pair, `[oc][2]` in the packing) into the `i32` lane of their output channel, exact under
//! the depth bound. The accumulation order differs from the reference's, which integer
//! addition does not see.
//!
//! Tile: up to 6 pixels x 16 output channels: 24 `i32x4` accumulators, 4 weight registers
//! (one channel pair of 16 output channels), one broadcast of the pixel's channel pair and
//! one product register: 30 of the 32 vector registers (the full 6 x 16 tile in `asm!`, where
//! the registers are pinned; the partial ones in intrinsics). Requantization: NEON
//! (`super::requant`); the depthwise row: `super::depthwise`.

use super::depthwise::depthwise_row_neon;
use super::requant::requant_neon;
use crate::error::{Error, Result};
use crate::kernels::conv_driver::{
    conv2d_rows_with, conv2d_with, general_row, widen_plain, Kernels, TileAcc, TileArgs,
};
use crate::kernels::conv_layout::{PackedConvWeights, OC_BLOCK, PIX_TILE};
use crate::kernels::{Nhwc, Requant};
use core::arch::aarch64::{
    int32x4_t, vdupq_n_s32, vld1q_s16, vmulq_s16, vpadalq_s16, vreinterpretq_s16_s32, vst1q_s32,
};
#[cfg(not(target_os = "none"))]
use core::arch::asm;

/// The NEON kernels.
const NEON: Kernels = Kernels {
    tile: tile_neon,
    requant: requant_neon,
    pix: PIX_TILE,
    depthwise: depthwise_row_neon,
    general: general_row,
    widen: widen_plain,
};

/// The Armv8.0 NEON convolution (`i16` packing). Errors without NEON; otherwise the checks,
/// errors and bytes of [`crate::kernels::conv::conv2d_reference`].
#[allow(clippy::too_many_arguments)]
pub fn conv2d_neon(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: &mut [i16],
) -> Result<()> {
    if !super::neon_available() {
        return Err(NO_NEON);
    }
    if crate::kernels::pointwise_depthwise::fits(packed.geometry()) {
        return crate::kernels::pointwise_depthwise::conv2d_depthwise_1x1(
            input_shape,
            input,
            packed,
            bias,
            requant,
            output_shape,
            output,
            scratch,
            1,
        );
    }
    conv2d_with(
        &NEON,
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

/// [`conv2d_neon`] for the output rows `rows` only (global rows `n * out_h + oy`), into
/// `output` holding exactly those rows (the engine's workers run one range each).
#[allow(clippy::too_many_arguments)]
pub fn conv2d_neon_rows(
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
    if !super::neon_available() {
        return Err(NO_NEON);
    }
    conv2d_rows_with(
        &NEON,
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

const NO_NEON: Error = Error::InvalidParameter("NEON not available on this CPU");

/// The tile, checked: bounds ([`TileArgs::check_bounds`]) and NEON.
fn tile_neon(t: &TileArgs<'_>, acc: &mut TileAcc) -> Result<()> {
    t.check_bounds()?;
    if !super::neon_available() {
        return Err(NO_NEON);
    }
    // Safety: NEON is available and every read is inside `t.x` and `t.w` (both checked).
    unsafe {
        match (t.n_pix, t.n_blocks) {
            // The asm tile broadcasts with unaligned `ld1r` (the band starts at any i16
            // address), which Linux's normal memory allows; bare metal may run with
            // alignment checks (strict-align targets) and takes the intrinsics tile.
            #[cfg(not(target_os = "none"))]
            (6, 2) => tile_6x2(t, acc),
            #[cfg(target_os = "none")]
            (6, 2) => tile_n::<6, 2>(t, acc),
            (5, 2) => tile_n::<5, 2>(t, acc),
            (4, 2) => tile_n::<4, 2>(t, acc),
            (3, 2) => tile_n::<3, 2>(t, acc),
            (2, 2) => tile_n::<2, 2>(t, acc),
            (1, 2) => tile_n::<1, 2>(t, acc),
            (6, _) => tile_n::<6, 1>(t, acc),
            (5, _) => tile_n::<5, 1>(t, acc),
            (4, _) => tile_n::<4, 1>(t, acc),
            (3, _) => tile_n::<3, 1>(t, acc),
            (2, _) => tile_n::<2, 1>(t, acc),
            _ => tile_n::<1, 1>(t, acc),
        }
    }
    Ok(())
}

/// `MR` pixels x `NB` blocks of 8 output channels; `acc[m][8b + j]` gets pixel `m`, channel
/// `8b + j` of the tile.
///
/// # Safety
///
/// NEON must be available and `t.check_bounds()` must have passed with `t.n_pix == MR`,
/// `t.n_blocks == NB`.
#[target_feature(enable = "neon")]
unsafe fn tile_n<const MR: usize, const NB: usize>(t: &TileArgs<'_>, acc: &mut TileAcc) {
    // [pixel][quarter of 4 output channels]; only the first 2 * NB quarters are used.
    let mut s: [[int32x4_t; 4]; MR] = [[vdupq_n_s32(0); 4]; MR];
    let x = t.x.as_ptr();
    let w = t.w.as_ptr();
    let per_pair = 2 * OC_BLOCK;
    for ky in 0..t.kh {
        for kx in 0..t.kw {
            let xo = t.pix_base + ky * t.row_step + kx * t.col_step;
            let wo = (ky * t.kw + kx) * t.pairs * per_pair;
            for q in 0..t.pairs {
                // Safety: block b's (tap, pair) weights are 16 i16s inside `t.w`
                // (check_bounds: NB blocks of block_len), 8 per quarter.
                let wq: [_; 4] = core::array::from_fn(|i| unsafe {
                    vld1q_s16(
                        w.add((i / 2).min(NB - 1) * t.block_len + wo + q * per_pair + (i % 2) * 8),
                    )
                });
                for (m, sm) in s.iter_mut().enumerate() {
                    // Safety: the pair at xo + m * pix_step + 2q is inside `t.x` (check_bounds);
                    // unaligned read (the band starts at any i16 address).
                    let pair = unsafe {
                        (x.add(xo + m * t.pix_step + 2 * q) as *const i32).read_unaligned()
                    };
                    let xv = vreinterpretq_s16_s32(vdupq_n_s32(pair));
                    for i in 0..2 * NB {
                        sm[i] = vpadalq_s16(sm[i], vmulq_s16(wq[i], xv));
                    }
                }
            }
        }
    }
    for (sm, am) in s.iter().zip(acc.iter_mut()) {
        for i in 0..2 * NB {
            // Safety: `am` has OC_TILE = 16 i32s, quarter i < 4 writes its 4 at 4i.
            unsafe { vst1q_s32(am[4 * i..].as_mut_ptr(), sm[i]) };
        }
    }
}

/// One channel pair of the 6 x 16 tile (`tile_6x2`): 2 `ldp` of weights, per pixel one
/// `ld1r` broadcast, 4 `mul`, 4 `sadalp`; then the pixel pointer back to pixel 0 of the next
/// pair.
#[cfg(not(target_os = "none"))]
macro_rules! pair_6x2 {
    () => {
        concat!(
            "ldp q24, q25, [{w0}], #32\n",
            "ldp q26, q27, [{w1}], #32\n",
            "ld1r {{v28.4s}}, [{xp}], {ps}\n",
            "mul v29.8h, v24.8h, v28.8h\n",
            "mul v30.8h, v25.8h, v28.8h\n",
            "mul v31.8h, v26.8h, v28.8h\n",
            "sadalp v0.4s, v29.8h\n",
            "mul v29.8h, v27.8h, v28.8h\n",
            "sadalp v1.4s, v30.8h\n",
            "sadalp v2.4s, v31.8h\n",
            "sadalp v3.4s, v29.8h\n",
            "ld1r {{v28.4s}}, [{xp}], {ps}\n",
            "mul v29.8h, v24.8h, v28.8h\n",
            "mul v30.8h, v25.8h, v28.8h\n",
            "mul v31.8h, v26.8h, v28.8h\n",
            "sadalp v4.4s, v29.8h\n",
            "mul v29.8h, v27.8h, v28.8h\n",
            "sadalp v5.4s, v30.8h\n",
            "sadalp v6.4s, v31.8h\n",
            "sadalp v7.4s, v29.8h\n",
            "ld1r {{v28.4s}}, [{xp}], {ps}\n",
            "mul v29.8h, v24.8h, v28.8h\n",
            "mul v30.8h, v25.8h, v28.8h\n",
            "mul v31.8h, v26.8h, v28.8h\n",
            "sadalp v8.4s, v29.8h\n",
            "mul v29.8h, v27.8h, v28.8h\n",
            "sadalp v9.4s, v30.8h\n",
            "sadalp v10.4s, v31.8h\n",
            "sadalp v11.4s, v29.8h\n",
            "ld1r {{v28.4s}}, [{xp}], {ps}\n",
            "mul v29.8h, v24.8h, v28.8h\n",
            "mul v30.8h, v25.8h, v28.8h\n",
            "mul v31.8h, v26.8h, v28.8h\n",
            "sadalp v12.4s, v29.8h\n",
            "mul v29.8h, v27.8h, v28.8h\n",
            "sadalp v13.4s, v30.8h\n",
            "sadalp v14.4s, v31.8h\n",
            "sadalp v15.4s, v29.8h\n",
            "ld1r {{v28.4s}}, [{xp}], {ps}\n",
            "mul v29.8h, v24.8h, v28.8h\n",
            "mul v30.8h, v25.8h, v28.8h\n",
            "mul v31.8h, v26.8h, v28.8h\n",
            "sadalp v16.4s, v29.8h\n",
            "mul v29.8h, v27.8h, v28.8h\n",
            "sadalp v17.4s, v30.8h\n",
            "sadalp v18.4s, v31.8h\n",
            "sadalp v19.4s, v29.8h\n",
            "ld1r {{v28.4s}}, [{xp}], {ps}\n",
            "mul v29.8h, v24.8h, v28.8h\n",
            "mul v30.8h, v25.8h, v28.8h\n",
            "mul v31.8h, v26.8h, v28.8h\n",
            "sadalp v20.4s, v29.8h\n",
            "mul v29.8h, v27.8h, v28.8h\n",
            "sadalp v21.4s, v30.8h\n",
            "sadalp v22.4s, v31.8h\n",
            "sadalp v23.4s, v29.8h\n",
            "sub {xp}, {xp}, {back}\n",
        )
    };
}

/// The 6 pixel x 16 output channel tile (the hot case) with every accumulator pinned to a
/// register: per channel pair 2 `ldp` of weights, 6 `ld1r` broadcasts, 24 `mul` + 24
/// `sadalp`, one pointer step, and the loop's 2 instructions per 2 pairs when the count is
/// even (58 instructions for 192 MACs). In intrinsics LLVM kept the 24 accumulators but
/// spilled and copied around the products (75 in the loop, measured).
///
/// # Safety
///
/// NEON must be available and `t.check_bounds()` must have passed with `t.n_pix == 6`,
/// `t.n_blocks == 2`.
#[cfg(not(target_os = "none"))]
#[target_feature(enable = "neon")]
unsafe fn tile_6x2(t: &TileArgs<'_>, acc: &mut TileAcc) {
    let mut s = [vdupq_n_s32(0); 24];
    let x = t.x.as_ptr();
    let w = t.w.as_ptr();
    let per_pair = 2 * OC_BLOCK;
    // Bytes between pixels; back: from pixel 6 of pair q to pixel 0 of pair q + 1.
    let ps = 2 * t.pix_step;
    let back = 6 * ps - 4;
    if t.pairs == 0 {
        return;
    }
    for ky in 0..t.kh {
        for kx in 0..t.kw {
            let xo = t.pix_base + ky * t.row_step + kx * t.col_step;
            let wo = (ky * t.kw + kx) * t.pairs * per_pair;
            // Safety: as in `tile_n` (check_bounds): pixel m's pair q is inside `t.x` at
            // xo + m * pix_step + 2q, block b's pair q weights inside `t.w` at b * block_len
            // + wo + 16q; the asm reads nothing else and writes no memory.
            unsafe {
                // One loop of `$n` iterations over the `$body` pairs (2 when the pair count is
                // even: half the loop instructions).
                macro_rules! run {
                    ($n:expr, $($body:expr),+) => {
                        asm!(
                            "2:",
                            $($body,)+
                            "subs {n}, {n}, #1",
                            "b.ne 2b",
                            w0 = inout(reg) w.add(wo) => _,
                            w1 = inout(reg) w.add(t.block_len + wo) => _,
                            xp = inout(reg) x.add(xo) => _,
                            ps = in(reg) ps,
                            back = in(reg) back,
                            n = inout(reg) $n => _,
                            inout("v0") s[0],
                            inout("v1") s[1],
                            inout("v2") s[2],
                            inout("v3") s[3],
                            inout("v4") s[4],
                            inout("v5") s[5],
                            inout("v6") s[6],
                            inout("v7") s[7],
                            inout("v8") s[8],
                            inout("v9") s[9],
                            inout("v10") s[10],
                            inout("v11") s[11],
                            inout("v12") s[12],
                            inout("v13") s[13],
                            inout("v14") s[14],
                            inout("v15") s[15],
                            inout("v16") s[16],
                            inout("v17") s[17],
                            inout("v18") s[18],
                            inout("v19") s[19],
                            inout("v20") s[20],
                            inout("v21") s[21],
                            inout("v22") s[22],
                            inout("v23") s[23],
                            out("v24") _,
                            out("v25") _,
                            out("v26") _,
                            out("v27") _,
                            out("v28") _,
                            out("v29") _,
                            out("v30") _,
                            out("v31") _,
                            options(nostack, readonly),
                        )
                    };
                }
                if t.pairs.is_multiple_of(2) {
                    run!(t.pairs / 2, pair_6x2!(), pair_6x2!());
                } else {
                    run!(t.pairs, pair_6x2!());
                }
            }
        }
    }
    for (m, am) in acc.iter_mut().enumerate().take(6) {
        for i in 0..4 {
            // Safety: `am` has OC_TILE = 16 i32s, quarter i < 4 writes its 4 at 4i.
            unsafe { vst1q_s32(am[4 * i..].as_mut_ptr(), s[4 * m + i]) };
        }
    }
}
