//! Optimized convolution, portable (what the ECU runs): the generic driver
//! (`kernels::conv_driver`) with a tile of plain loops that LLVM vectorizes and the
//! scalar requantization. Safe code only; bit-exact with
//! [`crate::kernels::conv::conv2d_reference`] (same checks, same errors, same bytes; the shared
//! suite holds them to it).
//!
//! Which path a layer runs on which CPU is [`crate::kernels::table`]'s business, the packings
//! and their sizes [`crate::kernels::conv_layout`]'s.

use crate::error::{Error, Result};
use crate::kernels::conv_driver::{
    conv2d_rows_with, conv2d_with, depthwise_row, general_row, requant_scalar, widen_plain,
    Kernels, TileAcc, TileArgs,
};
use crate::kernels::conv_layout::{PackedConvWeights, OC_BLOCK, PIX_TILE};
use crate::kernels::{Nhwc, Requant};

/// The portable kernels.
pub(crate) const PORTABLE: Kernels = Kernels {
    tile: tile_portable,
    requant: requant_scalar,
    pix: PIX_TILE,
    depthwise: depthwise_row,
    general: general_row,
    widen: widen_plain,
};

/// The portable tile: plain loops over `[i32; 8]` accumulators that LLVM vectorizes; the
/// pixels of the tile share each weight load.
pub(crate) fn tile_portable(a: &TileArgs<'_>, acc: &mut TileAcc) -> Result<()> {
    a.check_bounds()?;
    match a.n_pix {
        6 => tile_portable_n::<6>(a, acc),
        5 => tile_portable_n::<5>(a, acc),
        4 => tile_portable_n::<4>(a, acc),
        3 => tile_portable_n::<3>(a, acc),
        2 => tile_portable_n::<2>(a, acc),
        1 => tile_portable_n::<1>(a, acc),
        _ => return Err(Error::InvalidParameter("conv tile size")),
    }
    Ok(())
}

/// [`tile_portable`] for `MR` pixels (bounds checked by the caller; slicing checks again).
fn tile_portable_n<const MR: usize>(a: &TileArgs<'_>, acc: &mut TileAcc) {
    let per_tap = a.pairs * 2 * OC_BLOCK;
    for b in 0..a.n_blocks {
        let wb = &a.w[b * a.block_len..][..a.block_len];
        let mut s = [[0i32; OC_BLOCK]; MR];
        let mut wi = 0;
        for ky in 0..a.kh {
            for kx in 0..a.kw {
                let xo = a.pix_base + ky * a.row_step + kx * a.col_step;
                let xs: [&[i16]; MR] =
                    core::array::from_fn(|m| &a.x[xo + m * a.pix_step..][..2 * a.pairs]);
                let ws = &wb[wi..][..per_tap];
                for (p, wp) in ws.chunks_exact(2 * OC_BLOCK).enumerate() {
                    for (sm, xm) in s.iter_mut().zip(xs.iter()) {
                        let (x0, x1) = (xm[2 * p] as i32, xm[2 * p + 1] as i32);
                        for (j, sj) in sm.iter_mut().enumerate() {
                            *sj += x0 * wp[2 * j] as i32 + x1 * wp[2 * j + 1] as i32;
                        }
                    }
                }
                wi += per_tap;
            }
        }
        for (sm, am) in s.iter().zip(acc.iter_mut()) {
            am[b * OC_BLOCK..][..OC_BLOCK].copy_from_slice(sm);
        }
    }
}

/// The portable optimized convolution (safe code only), bit-exact with the reference.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_portable(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: &mut [i16],
) -> Result<()> {
    conv2d_with(
        &PORTABLE,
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

/// [`conv2d_portable`] for output rows `rows` (global rows `n * out_h + oy`) only, into
/// `output` holding exactly those rows (the engine's workers).
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d_portable_rows(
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
    conv2d_rows_with(
        &PORTABLE,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed_point::{QuantizedMultiplier, Rounding};
    use crate::kernels::conv::{conv2d_reference, Conv2dParams, Padding};
    use crate::kernels::conv_layout::scratch_len;
    use crate::kernels::Clamp;

    #[test]
    fn small_scratch_bands_give_the_same_bytes() {
        // 3 channels in (odd: exercises the channel pad), 20 out (a 16-tile and a 4-tail),
        // 7x6 map, 3x3 stride 2 padding (1, 0, 2, 1), zero point -3.
        let p = Conv2dParams {
            stride_h: 2,
            stride_w: 2,
            padding: Padding {
                top: 1,
                bottom: 0,
                left: 2,
                right: 1,
            },
            input_zero_point: -3,
            ..Conv2dParams::square(3)
        };
        let is = Nhwc::new(2, 7, 6, 3);
        let os = p.output_shape(is, 20).unwrap();
        let g = p.geometry(is, os).unwrap();
        let x: Vec<i8> = (0..g.input_len).map(|i| (i * 37 % 255) as i8).collect();
        let w: Vec<i8> = (0..g.weights_len)
            .map(|i| ((i * 53 % 255) as i32 - 127) as i8)
            .collect();
        let bias: Vec<i32> = (0..20).map(|i| i * 100 - 1000).collect();
        let m: Vec<_> = (0..20)
            .map(|i| QuantizedMultiplier::from_real(0.001 * (i + 1) as f64).unwrap())
            .collect();
        let r = Requant {
            multipliers: &m,
            output_zero_point: 5,
            clamp: Clamp { min: -100, max: 90 },
            rounding: Rounding::Double,
        };
        let mut want = vec![0i8; g.output_len];
        conv2d_reference(&p, is, &x, &w, Some(&bias), &r, os, &mut want).unwrap();
        let mut storage = vec![0i16; PackedConvWeights::packed_len(&g).unwrap()];
        let packed = PackedConvWeights::pack(&g, &w, &mut storage).unwrap();
        for band in [1, 2, os.h] {
            let mut scratch = vec![0i16; scratch_len(&g, band).unwrap()];
            let mut got = vec![0i8; g.output_len];
            conv2d_portable(is, &x, &packed, Some(&bias), &r, os, &mut got, &mut scratch).unwrap();
            assert_eq!(got, want, "band {band}");
        }
        let mut scratch = vec![0i16; scratch_len(&g, 1).unwrap() - 1];
        let mut got = vec![0i8; g.output_len];
        assert!(
            conv2d_portable(is, &x, &packed, Some(&bias), &r, os, &mut got, &mut scratch).is_err()
        );
    }
}
