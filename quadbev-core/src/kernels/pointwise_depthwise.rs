//! A 1x1 depthwise layer without padding (a per-channel affine map: the network's input
//! normalisation) as a table per channel: its output is a function of the input byte alone,
//! so the 256 outputs of each channel are computed once with the reference's own arithmetic
//! and then looked up. The Cortex-M DSP and the AArch64 NEON conv paths take it for such
//! layers (their 16- or 2-channel depthwise rows waste most of their lanes on 3 channels).

use crate::error::{Error, Result};
use crate::fixed_point::requantize;
use crate::kernels::conv::ConvGeometry;
use crate::kernels::conv_driver::check_call;
use crate::kernels::conv_layout::{scratch_len, PackedConvWeights};
use crate::kernels::{Nhwc, Requant};

/// Whether `g` is a 1x1 depthwise layer without padding, which [`conv2d_depthwise_1x1`]
/// runs.
pub(crate) fn fits(g: &ConvGeometry) -> bool {
    let p = &g.params;
    g.in_per_group == 1
        && g.out_per_group == 1
        && p.kernel_h == 1
        && p.kernel_w == 1
        && p.padding == crate::kernels::conv::Padding::NONE
}

/// A 1x1 depthwise layer without padding as one 256-entry table per channel: `out[c] =
/// requantize((x - zp) * w[c] + bias[c])` for each of the 256 input bytes `x` (the
/// reference's arithmetic, so the bytes are its bytes), then one lookup per element, on
/// depthwise weights packed times `scale` (1: the `i16` paths; 2: the Cortex-M DSP one). The
/// same checks and errors as the other paths (the conv scratch too, though it is not used).
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d_depthwise_1x1(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: &[i16],
    scale: i16,
) -> Result<()> {
    let (g, _) = check_call(
        packed,
        input_shape,
        input,
        bias,
        requant,
        output_shape,
        output,
    )?;
    let min_len = scratch_len(&g, 1)?;
    if scratch.len() < min_len {
        return Err(Error::BufferLength {
            what: "conv scratch",
            expected: min_len,
            actual: scratch.len(),
        });
    }
    if !fits(&g) {
        return Err(Error::InvalidParameter("not a 1x1 depthwise layer"));
    }
    let p = &g.params;
    let (ih, iw, c_n) = (g.input.h, g.input.w, g.input.c);
    let (oh, ow) = (g.output.h, g.output.w);
    let zp = p.input_zero_point;
    // The depthwise packing holds `scale * w` per channel (`[tap][c]`, one tap).
    let w = &packed.data[..c_n];
    let scale = scale.clamp(1, 2);
    let fill = |c: usize, table: &mut [i8; 256]| {
        let wc = i32::from(w[c] / scale);
        let b = bias.map_or(0, |b| b[c]);
        for (v, t) in table.iter_mut().enumerate() {
            // |(x - zp) * w| <= 32385 and |bias| <= 2^30: no overflow.
            let acc = (v as i32 - 128 - zp) * wc + b;
            *t = requantize(
                acc,
                requant.multipliers[c],
                requant.rounding,
                requant.output_zero_point,
                requant.clamp.min,
                requant.clamp.max,
            );
        }
    };
    // Four channels at a time (the camera images' 3: all at once): their tables, then one
    // pass over the pixels.
    let geom = Rows {
        rows: g.input.n * oh,
        in_row: ih * iw * c_n,
        iw_c: iw * c_n,
        ow_c: ow * c_n,
        c_n,
        stride: p.stride_h,
        oh,
        step: p.stride_w * c_n,
    };
    let mut c0 = 0;
    while c0 < c_n {
        let m = (c_n - c0).min(4);
        match m {
            1 => channels::<1>(input, output, c0, &geom, &fill)?,
            2 => channels::<2>(input, output, c0, &geom, &fill)?,
            3 => channels::<3>(input, output, c0, &geom, &fill)?,
            _ => channels::<4>(input, output, c0, &geom, &fill)?,
        }
        c0 += m;
    }
    Ok(())
}

/// Row offsets of a 1x1 layer's input and output (checked by the caller's `check_call`).
struct Rows {
    /// Output rows of the batch.
    rows: usize,
    /// Bytes of one input image.
    in_row: usize,
    /// Bytes of one input row.
    iw_c: usize,
    /// Bytes of one output row.
    ow_c: usize,
    /// Channels (bytes of one output pixel).
    c_n: usize,
    /// Vertical stride.
    stride: usize,
    /// Output rows per image.
    oh: usize,
    /// Input bytes between output pixels.
    step: usize,
}

/// [`conv2d_depthwise_1x1`] for the `C` channels from `c0`: their tables filled by `fill`,
/// then one pass over the output rows, pixel by pixel.
fn channels<const C: usize>(
    input: &[i8],
    output: &mut [i8],
    c0: usize,
    g: &Rows,
    fill: &impl Fn(usize, &mut [i8; 256]),
) -> Result<()> {
    let mut tables = [[0i8; 256]; C];
    for (k, t) in tables.iter_mut().enumerate() {
        fill(c0 + k, t);
    }
    let ch = c0..c0 + C;
    if ch.end > g.c_n {
        return Err(Error::InvalidParameter("1x1 depthwise channels"));
    }
    for r in 0..g.rows {
        let (n, oy) = (r / g.oh, r % g.oh);
        let src = input
            .get(n * g.in_row + oy * g.stride * g.iw_c..)
            .and_then(|v| v.get(..g.iw_c))
            .ok_or(Error::InvalidParameter("1x1 depthwise input row"))?;
        let dst = output
            .get_mut(r * g.ow_c..(r + 1) * g.ow_c)
            .ok_or(Error::InvalidParameter("1x1 depthwise output row"))?;
        for (d, s) in dst.chunks_exact_mut(g.c_n).zip(src.chunks(g.step)) {
            let (Some(d), Some(s)) = (d.get_mut(ch.clone()), s.get(ch.clone())) else {
                return Err(Error::InvalidParameter("1x1 depthwise pixel"));
            };
            for k in 0..C {
                d[k] = tables[k][(s[k] as i32 + 128) as usize];
            }
        }
    }
    Ok(())
}
