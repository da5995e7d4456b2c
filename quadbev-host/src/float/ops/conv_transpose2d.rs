//! f32 ConvTranspose2d (PyTorch semantics): weights `[in][out/groups][kh][kw]`, output size
//! `(h - 1) * stride - 2 * padding + kh`. Computed as `cols = W^T x` with [`gemm`] and a col2im
//! scatter-add.

use super::gemm::{gemm, Packed};
use crate::graph::Conv;
use crate::{Error, Result};

/// Transposed convolution of `x` (`[n][in][h][w]`), dilation 1.
pub fn conv_transpose2d(
    x: &[f32],
    n: usize,
    h: usize,
    w: usize,
    p: &Conv,
    weight: &[f32],
    bias: &[f32],
) -> Result<(Vec<f32>, usize, usize)> {
    let [kh, kw] = p.kernel;
    let g = p.groups;
    if g == 0
        || !p.in_ch.is_multiple_of(g)
        || !p.out_ch.is_multiple_of(g)
        || p.dilation != 1
        || p.stride == 0
    {
        return Err(Error::invalid(
            "conv_transpose: bad groups, stride or dilation",
        ));
    }
    let (cig, cog) = (p.in_ch / g, p.out_ch / g);
    if x.len() != n * p.in_ch * h * w
        || weight.len() != p.in_ch * cog * kh * kw
        || bias.len() != p.out_ch
    {
        return Err(Error::invalid(
            "conv_transpose: input, weight or bias size does not match",
        ));
    }
    let full_h = (h.saturating_sub(1)) * p.stride + kh;
    let full_w = (w.saturating_sub(1)) * p.stride + kw;
    if full_h <= 2 * p.padding || full_w <= 2 * p.padding || h == 0 || w == 0 {
        return Err(Error::invalid("conv_transpose: padding leaves no output"));
    }
    let (ho, wo) = (full_h - 2 * p.padding, full_w - 2 * p.padding);
    let rows = cog * kh * kw;
    // A[(oc, ky, kx)][ci] = W[ci][oc][ky][kx] per group.
    let mut at = vec![0.0f32; g * rows * cig];
    for gi in 0..g {
        for ci in 0..cig {
            for r in 0..rows {
                at[(gi * rows + r) * cig + ci] = weight[(gi * cig + ci) * rows + r];
            }
        }
    }
    let mut out = vec![0.0f32; n * p.out_ch * ho * wo];
    let mut cols = vec![0.0f32; rows * h * w];
    for b in 0..n {
        for gi in 0..g {
            let xin = &x[(b * p.in_ch + gi * cig) * h * w..(b * p.in_ch + (gi + 1) * cig) * h * w];
            let packed = Packed::from_rows(xin, cig, h * w);
            gemm(
                &at[gi * rows * cig..(gi + 1) * rows * cig],
                rows,
                None,
                &packed,
                &mut cols,
            );
            for oc in 0..cog {
                let oplane = (b * p.out_ch + gi * cog + oc) * ho * wo;
                for ky in 0..kh {
                    for kx in 0..kw {
                        let crow = &cols[((oc * kh + ky) * kw + kx) * h * w..][..h * w];
                        for iy in 0..h {
                            let oy = (iy * p.stride + ky) as isize - p.padding as isize;
                            if oy < 0 || oy as usize >= ho {
                                continue;
                            }
                            for ix in 0..w {
                                let ox = (ix * p.stride + kx) as isize - p.padding as isize;
                                if ox < 0 || ox as usize >= wo {
                                    continue;
                                }
                                out[oplane + oy as usize * wo + ox as usize] += crow[iy * w + ix];
                            }
                        }
                    }
                }
            }
        }
    }
    for b in 0..n {
        for (oc, &bv) in bias.iter().enumerate() {
            for v in &mut out[(b * p.out_ch + oc) * ho * wo..][..ho * wo] {
                *v += bv;
            }
        }
    }
    Ok((out, ho, wo))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::float::ops::conv2d::tests::params;

    #[test]
    fn hand_worked_stride_2() {
        // 1 -> 1 channel, 2x2 input [1 2; 3 4], 2x2 kernel [1 10; 100 1000], stride 2, pad 0:
        // each input pixel stamps the kernel scaled by itself into its own 2x2 block.
        let p = params(1, 1, 2, 2, 0, 1, 1);
        let (y, ho, wo) = conv_transpose2d(
            &[1.0, 2.0, 3.0, 4.0],
            1,
            2,
            2,
            &p,
            &[1.0, 10.0, 100.0, 1000.0],
            &[0.5],
        )
        .unwrap();
        assert_eq!((ho, wo), (4, 4));
        let want = [
            1.0, 10.0, 2.0, 20.0, 100.0, 1000.0, 200.0, 2000.0, 3.0, 30.0, 4.0, 40.0, 300.0,
            3000.0, 400.0, 4000.0,
        ];
        let want: Vec<f32> = want.iter().map(|v| v + 0.5).collect();
        assert_eq!(y, want);
    }

    #[test]
    fn overlapping_taps_add_up_k4_s2_p1() {
        // All-ones 1-channel 3x3 input, all-ones 4x4 kernel, stride 2, padding 1 -> 6x6.
        // Output (oy, ox) sums the taps that reach it: count per axis is 1 at the border
        // positions 0 and 5, 2 inside ((oy + 1) hits two (iy, ky) pairs).
        let p = params(1, 1, 4, 2, 1, 1, 1);
        let (y, ho, wo) = conv_transpose2d(&[1.0; 9], 1, 3, 3, &p, &[1.0; 16], &[0.0]).unwrap();
        assert_eq!((ho, wo), (6, 6));
        let per_axis = [1.0, 2.0, 2.0, 2.0, 2.0, 1.0];
        for oy in 0..6 {
            for ox in 0..6 {
                assert_eq!(y[oy * 6 + ox], per_axis[oy] * per_axis[ox], "({oy},{ox})");
            }
        }
    }

    #[test]
    fn two_channels_in_and_out_use_the_pytorch_layout() {
        // in 2, out 2, k 1, stride 1: y[o] = sum_i W[i][o] x[i].
        let p = params(2, 2, 1, 1, 0, 1, 1);
        let w = [1.0, 2.0, 3.0, 4.0]; // W[0][0]=1 W[0][1]=2 W[1][0]=3 W[1][1]=4
        let (y, _, _) = conv_transpose2d(&[1.0, 10.0], 1, 1, 1, &p, &w, &[0.0, 0.0]).unwrap();
        assert_eq!(y, vec![1.0 + 30.0, 2.0 + 40.0]);
    }
}
