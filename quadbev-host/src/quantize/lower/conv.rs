//! Conv2d, ConvTranspose2d and Linear: per-output-channel symmetric int8 weights in OHWI, int32
//! biases at `s_in * s_w[c]`, one Q31 multiplier per channel, a fused ReLU as the clamp.

use quadbev_core::fixed_point::QuantizedMultiplier;
use quadbev_core::kernels::conv::{Conv2dParams, Padding, MAX_ABS_BIAS};
use quadbev_core::kernels::transpose_conv::TransposeConv2dParams;

use super::{Lowering, Target};
use crate::graph::{Conv, Node};
use crate::{Error, Result};

/// Conv2d: OIHW -> OHWI, the input channels divided by an equalized input's gains.
pub(super) fn conv2d(cx: &mut Lowering<'_>, n: &Node, c: &Conv, to: Target) -> Result<()> {
    let x = cx.input(n.inputs[0])?;
    let ip = c.in_ch / c.groups;
    let (kh, kw) = (c.kernel[0], c.kernel[1]);
    let w = cx.ungain(
        n.inputs[0],
        cx.weights.get(&c.weight, &[c.out_ch, ip, kh, kw])?,
        c.out_ch,
    );
    let bias = cx.weights.get(&c.bias, &[c.out_ch])?;
    let s_in = cx.quant(n.inputs[0])?.scale;
    let qc = quantize_conv(
        &oihw_to_ohwi(&w, c.out_ch, ip, kh, kw),
        bias,
        c.out_ch,
        s_in,
        cx.quant(to.tensor)?.scale,
    )?;
    let y = cx.new_tensor(to.tensor)?;
    let p = Conv2dParams {
        kernel_h: kh,
        kernel_w: kw,
        stride_h: c.stride,
        stride_w: c.stride,
        dilation_h: c.dilation,
        dilation_w: c.dilation,
        padding: Padding::same(c.padding),
        groups: c.groups,
        input_zero_point: 0,
    };
    cx.b.conv2d(
        to.head,
        x,
        y,
        &p,
        &qc.weights,
        Some(&qc.bias),
        &qc.multipliers,
        to.clamp,
    );
    Ok(())
}

/// ConvTranspose2d: PyTorch `[in][out][kh][kw]` -> OHWI (no groups, no dilation).
pub(super) fn conv_transpose2d(
    cx: &mut Lowering<'_>,
    n: &Node,
    c: &Conv,
    to: Target,
) -> Result<()> {
    if c.groups != 1 || c.dilation != 1 {
        return Err(Error::invalid(format!(
            "{}: grouped or dilated transposed conv is not supported",
            n.name
        )));
    }
    let x = cx.input(n.inputs[0])?;
    let (kh, kw) = (c.kernel[0], c.kernel[1]);
    let w = cx.weights.get(&c.weight, &[c.in_ch, c.out_ch, kh, kw])?;
    let bias = cx.weights.get(&c.bias, &[c.out_ch])?;
    let s_in = cx.quant(n.inputs[0])?.scale;
    let qc = quantize_conv(
        &iohw_to_ohwi(w, c.in_ch, c.out_ch, kh, kw),
        bias,
        c.out_ch,
        s_in,
        cx.quant(to.tensor)?.scale,
    )?;
    let y = cx.new_tensor(to.tensor)?;
    let p = TransposeConv2dParams {
        kernel_h: kh,
        kernel_w: kw,
        stride_h: c.stride,
        stride_w: c.stride,
        padding: Padding::same(c.padding),
        input_zero_point: 0,
    };
    cx.b.transpose_conv2d(
        to.head,
        x,
        y,
        &p,
        &qc.weights,
        Some(&qc.bias),
        &qc.multipliers,
        to.clamp,
    );
    Ok(())
}

/// Linear (`[out][in]`, per pixel over the channels): a 1x1 Conv2d.
pub(super) fn linear(
    cx: &mut Lowering<'_>,
    n: &Node,
    in_f: usize,
    out_f: usize,
    weight: &str,
    bias: &str,
    to: Target,
) -> Result<()> {
    let x = cx.input(n.inputs[0])?;
    let w = cx.ungain(n.inputs[0], cx.weights.get(weight, &[out_f, in_f])?, out_f);
    let bb = cx.weights.get(bias, &[out_f])?;
    let s_in = cx.quant(n.inputs[0])?.scale;
    let qc = quantize_conv(&w, bb, out_f, s_in, cx.quant(to.tensor)?.scale)?;
    let y = cx.new_tensor(to.tensor)?;
    cx.b.conv2d(
        to.head,
        x,
        y,
        &Conv2dParams::square(1),
        &qc.weights,
        Some(&qc.bias),
        &qc.multipliers,
        to.clamp,
    );
    Ok(())
}

/// Per-output-channel symmetric int8 weights (OHWI, already permuted) with their int32 bias
/// and requantization multipliers.
pub(crate) struct QuantConv {
    /// Weights, OHWI.
    pub weights: Vec<i8>,
    /// Biases at `s_in * s_w[c]`.
    pub bias: Vec<i32>,
    /// `s_in * s_w[c] / s_out` per channel.
    pub multipliers: Vec<QuantizedMultiplier>,
}

/// Quantizes OHWI float weights `w` (`out` rows of `w.len() / out`) and bias `b` for an input
/// scale `s_in` and output scale `s_out`. The weight scale of a channel is `max|w| / 127`,
/// raised where needed so that the bias fits the core's bound `|bias| <= 2^30`.
pub(crate) fn quantize_conv(
    w: &[f32],
    b: &[f32],
    out: usize,
    s_in: f64,
    s_out: f64,
) -> Result<QuantConv> {
    if out == 0 || !w.len().is_multiple_of(out) || b.len() != out {
        return Err(Error::invalid(
            "conv weights do not match the output channels",
        ));
    }
    let per = w.len() / out;
    let mut weights = Vec::with_capacity(w.len());
    let mut bias = Vec::with_capacity(out);
    let mut multipliers = Vec::with_capacity(out);
    for oc in 0..out {
        let row = &w[oc * per..(oc + 1) * per];
        let max_abs = row.iter().fold(0.0f64, |m, &v| m.max((v as f64).abs()));
        let mut s_w = if max_abs > 0.0 { max_abs / 127.0 } else { 1.0 };
        let bias_floor = (b[oc] as f64).abs() / (s_in * (MAX_ABS_BIAS as f64 - 1.0));
        if s_w < bias_floor {
            s_w = bias_floor;
        }
        for &v in row {
            weights.push((v as f64 / s_w).round().clamp(-127.0, 127.0) as i8);
        }
        let q = (b[oc] as f64 / (s_in * s_w)).round();
        if !q.is_finite() || q.abs() > MAX_ABS_BIAS as f64 {
            return Err(Error::invalid(format!("bias {} does not fit", b[oc])));
        }
        bias.push(q as i32);
        multipliers.push(
            QuantizedMultiplier::from_real(s_in * s_w / s_out)
                .map_err(|e| Error::invalid(format!("conv multiplier: {e}")))?,
        );
    }
    Ok(QuantConv {
        weights,
        bias,
        multipliers,
    })
}

/// OIHW `[out][in][kh][kw]` -> OHWI.
fn oihw_to_ohwi(w: &[f32], out: usize, inp: usize, kh: usize, kw: usize) -> Vec<f32> {
    let mut o = vec![0.0; w.len()];
    for a in 0..out {
        for i in 0..inp {
            for y in 0..kh {
                for x in 0..kw {
                    o[((a * kh + y) * kw + x) * inp + i] = w[((a * inp + i) * kh + y) * kw + x];
                }
            }
        }
    }
    o
}

/// PyTorch ConvTranspose2d `[in][out][kh][kw]` -> OHWI.
fn iohw_to_ohwi(w: &[f32], inp: usize, out: usize, kh: usize, kw: usize) -> Vec<f32> {
    let mut o = vec![0.0; w.len()];
    for i in 0..inp {
        for a in 0..out {
            for y in 0..kh {
                for x in 0..kw {
                    o[((a * kh + y) * kw + x) * inp + i] = w[((i * out + a) * kh + y) * kw + x];
                }
            }
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conv_weights_per_channel_by_hand() {
        // Channel 0: max |w| = 1 -> s_w = 1/127; -0.5 * 127 = -63.5 rounds away from zero.
        // Channel 1: all zero -> s_w = 1, weights 0, bias at s_in.
        let w = [1.0, -0.5, 0.0, 0.0];
        let b = [0.25, 0.5];
        let (s_in, s_out) = (0.02, 0.1);
        let q = quantize_conv(&w, &b, 2, s_in, s_out).unwrap();
        assert_eq!(q.weights, vec![127, -64, 0, 0]);
        // 0.25 / (0.02 / 127) = 1587.5 -> 1588; 0.5 / 0.02 = 25.
        assert_eq!(q.bias, vec![1588, 25]);
        let m0 = QuantizedMultiplier::from_real(0.02 / 127.0 / 0.1).unwrap();
        assert_eq!(q.multipliers[0], m0);
        assert_eq!(
            q.multipliers[1],
            QuantizedMultiplier::from_real(0.2).unwrap()
        );
    }

    #[test]
    fn a_bias_too_large_for_the_weight_scale_raises_the_scale() {
        // 1e6 / (1e-3 * 1/127) is far above 2^30: the channel scale grows until it fits.
        let q = quantize_conv(&[1.0], &[1e6], 1, 1e-3, 1.0).unwrap();
        assert!(q.bias[0].abs() <= MAX_ABS_BIAS);
        assert!(q.weights[0] < 127 && q.weights[0] >= 0);
        assert!(quantize_conv(&[1.0, 2.0, 3.0], &[0.0], 2, 1.0, 1.0).is_err());
    }

    #[test]
    fn weight_layouts_move_each_element_where_the_core_reads_it() {
        // OIHW [2][3][2][2] value = 1000 o + 100 i + 10 y + x.
        let (o, i, kh, kw) = (2, 3, 2, 2);
        let mut w = Vec::new();
        for a in 0..o {
            for b in 0..i {
                for y in 0..kh {
                    for x in 0..kw {
                        w.push((1000 * a + 100 * b + 10 * y + x) as f32);
                    }
                }
            }
        }
        let ohwi = oihw_to_ohwi(&w, o, i, kh, kw);
        // OHWI index ((o * kh + y) * kw + x) * i + in.
        assert_eq!(ohwi[((kh + 1) * kw) * i + 2], 1210.0);
        assert_eq!(ohwi[1], 100.0);
        // PyTorch transposed weights [in][out][kh][kw] with the same values (in, out swapped).
        let mut t = Vec::new();
        for b in 0..i {
            for a in 0..o {
                for y in 0..kh {
                    for x in 0..kw {
                        t.push((1000 * a + 100 * b + 10 * y + x) as f32);
                    }
                }
            }
        }
        assert_eq!(iohw_to_ohwi(&t, i, o, kh, kw), ohwi);
    }
}
