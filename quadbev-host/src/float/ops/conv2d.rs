//! f32 Conv2d: im2col straight into the packed panels of [`gemm`], one product per image and
//! group. Weights `[out][in/groups][kh][kw]`, bias `[out]`, zero padding.

use super::gemm::{gemm, gemm_single, threads_for, Packed};
use crate::graph::Conv;
use crate::{Error, Result};

/// Output size of a convolution along one axis.
pub fn out_size(len: usize, k: usize, stride: usize, pad: usize, dil: usize) -> Option<usize> {
    let span = dil.checked_mul(k.checked_sub(1)?)?.checked_add(1)?;
    let padded = len.checked_add(2 * pad)?;
    if padded < span || stride == 0 {
        return None;
    }
    Some((padded - span) / stride + 1)
}

/// Convolution of `x` (`[n][in][h][w]`).
pub fn conv2d(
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
    if g == 0 || !p.in_ch.is_multiple_of(g) || !p.out_ch.is_multiple_of(g) {
        return Err(Error::invalid(format!(
            "conv: groups {g} do not divide {} -> {}",
            p.in_ch, p.out_ch
        )));
    }
    let (cig, cog) = (p.in_ch / g, p.out_ch / g);
    let kk = cig * kh * kw;
    if x.len() != n * p.in_ch * h * w || weight.len() != p.out_ch * kk || bias.len() != p.out_ch {
        return Err(Error::invalid(
            "conv: input, weight or bias size does not match the parameters",
        ));
    }
    let (ho, wo) = match (
        out_size(h, kh, p.stride, p.padding, p.dilation),
        out_size(w, kw, p.stride, p.padding, p.dilation),
    ) {
        (Some(a), Some(b)) => (a, b),
        _ => return Err(Error::invalid("conv: kernel larger than the padded input")),
    };
    let hw = ho * wo;
    let mut out = vec![0.0f32; n * p.out_ch * hw];
    let per_image = p.out_ch * hw;
    let threads = threads_for(n * p.out_ch * kk * hw);
    // Several images: one image per worker at a time (each with its own buffers); one image:
    // the product itself is split over threads.
    let one = |b: usize, dst: &mut [f32], parallel_gemm: bool| {
        let mut packed = Packed::zeros(kk, hw);
        let pointwise = kh == 1 && kw == 1 && p.stride == 1 && p.padding == 0;
        let mut cols = if pointwise {
            Vec::new()
        } else {
            vec![0.0f32; kk * hw]
        };
        for gi in 0..g {
            let xin = &x[(b * p.in_ch + gi * cig) * h * w..(b * p.in_ch + (gi + 1) * cig) * h * w];
            if pointwise {
                packed.fill_from_rows(xin);
            } else {
                im2col(xin, cig, h, w, p, ho, wo, &mut cols);
                packed.fill_from_rows(&cols);
            }
            let wg = &weight[gi * cog * kk..(gi + 1) * cog * kk];
            let bg = Some(&bias[gi * cog..(gi + 1) * cog]);
            let dg = &mut dst[gi * cog * hw..(gi + 1) * cog * hw];
            if parallel_gemm {
                gemm(wg, cog, bg, &packed, dg);
            } else {
                gemm_single(wg, cog, bg, &packed, dg);
            }
        }
    };
    if n >= 2 && threads >= 2 {
        let per_thread = n.div_ceil(threads);
        std::thread::scope(|s| {
            for (t, chunk) in out.chunks_mut(per_thread * per_image).enumerate() {
                let one = &one;
                s.spawn(move || {
                    for (i, dst) in chunk.chunks_mut(per_image).enumerate() {
                        one(t * per_thread + i, dst, false);
                    }
                });
            }
        });
    } else {
        for (b, dst) in out.chunks_mut(per_image).enumerate() {
            one(b, dst, true);
        }
    }
    Ok((out, ho, wo))
}

/// Fills `cols` (row-major, K = c * kh * kw rows of N = ho * wo columns) with the receptive
/// fields; each output row's in-range run is one slice copy when the stride is 1.
#[allow(clippy::too_many_arguments)]
fn im2col(
    x: &[f32],
    c: usize,
    h: usize,
    w: usize,
    p: &Conv,
    ho: usize,
    wo: usize,
    cols: &mut [f32],
) {
    let [kh, kw] = p.kernel;
    let (s, pad, d) = (p.stride, p.padding as isize, p.dilation as isize);
    for ci in 0..c {
        let plane = &x[ci * h * w..(ci + 1) * h * w];
        for ky in 0..kh {
            for kx in 0..kw {
                let krow = (ci * kh + ky) * kw + kx;
                let dst_row = &mut cols[krow * ho * wo..(krow + 1) * ho * wo];
                // Output columns whose input column ox * s - pad + kx * d is in [0, w).
                let off = kx as isize * d - pad;
                let lo = if off >= 0 {
                    0
                } else {
                    ((-off) as usize).div_ceil(s)
                };
                let hi = if (w as isize) <= off {
                    0
                } else {
                    ((w as isize - off - 1) as usize / s + 1).min(wo)
                };
                for oy in 0..ho {
                    let dst = &mut dst_row[oy * wo..(oy + 1) * wo];
                    let iy = (oy * s) as isize - pad + ky as isize * d;
                    if iy < 0 || iy as usize >= h || lo >= hi {
                        dst.fill(0.0);
                        continue;
                    }
                    let src = &plane[iy as usize * w..(iy as usize + 1) * w];
                    dst[..lo].fill(0.0);
                    dst[hi..].fill(0.0);
                    let start = (lo * s) as isize + off;
                    if s == 1 {
                        dst[lo..hi]
                            .copy_from_slice(&src[start as usize..start as usize + (hi - lo)]);
                    } else {
                        for (j, v) in dst[lo..hi].iter_mut().enumerate() {
                            *v = src[start as usize + j * s];
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::graph::BiasInit;

    pub(crate) fn params(
        in_ch: usize,
        out_ch: usize,
        k: usize,
        stride: usize,
        padding: usize,
        dilation: usize,
        groups: usize,
    ) -> Conv {
        Conv {
            in_ch,
            out_ch,
            kernel: [k, k],
            stride,
            padding,
            dilation,
            groups,
            weight: "w".into(),
            bias: "b".into(),
            bias_init: BiasInit::Plain,
        }
    }

    /// Direct definition of the convolution.
    fn naive(x: &[f32], n: usize, h: usize, w: usize, p: &Conv, wt: &[f32], b: &[f32]) -> Vec<f32> {
        let k = p.kernel[0];
        let ho = out_size(h, k, p.stride, p.padding, p.dilation).unwrap();
        let wo = out_size(w, k, p.stride, p.padding, p.dilation).unwrap();
        let (cig, cog) = (p.in_ch / p.groups, p.out_ch / p.groups);
        let mut out = vec![0.0; n * p.out_ch * ho * wo];
        for bi in 0..n {
            for oc in 0..p.out_ch {
                let g = oc / cog;
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut acc = b[oc];
                        for ci in 0..cig {
                            for ky in 0..k {
                                for kx in 0..k {
                                    let iy = (oy * p.stride + ky * p.dilation) as isize
                                        - p.padding as isize;
                                    let ix = (ox * p.stride + kx * p.dilation) as isize
                                        - p.padding as isize;
                                    if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                                        continue;
                                    }
                                    let xi = ((bi * p.in_ch + g * cig + ci) * h + iy as usize) * w
                                        + ix as usize;
                                    acc += x[xi] * wt[((oc * cig + ci) * k + ky) * k + kx];
                                }
                            }
                        }
                        out[((bi * p.out_ch + oc) * ho + oy) * wo + ox] = acc;
                    }
                }
            }
        }
        out
    }

    #[test]
    fn hand_worked_3x3() {
        // 1 channel 3x3 input 1..9, all-ones 3x3 kernel, padding 1: corner = 1+2+4+5 = 12,
        // centre = 45; bias 0.5 added.
        let x: Vec<f32> = (1..=9).map(|v| v as f32).collect();
        let (y, ho, wo) =
            conv2d(&x, 1, 3, 3, &params(1, 1, 3, 1, 1, 1, 1), &[1.0; 9], &[0.5]).unwrap();
        assert_eq!((ho, wo), (3, 3));
        assert_eq!(
            y,
            vec![12.5, 21.5, 16.5, 27.5, 45.5, 33.5, 24.5, 39.5, 28.5]
        );
        // Stride 2 without padding on 3x3: one output, the full sum.
        let (y, _, _) =
            conv2d(&x, 1, 3, 3, &params(1, 1, 3, 2, 0, 1, 1), &[1.0; 9], &[0.0]).unwrap();
        assert_eq!(y, vec![45.0]);
    }

    #[test]
    fn matches_the_definition_for_strides_dilations_groups() {
        for &(n, ci, co, h, w, k, s, pad, d, g) in &[
            (2, 3, 5, 7, 9, 3, 1, 1, 1, 1),
            (1, 4, 6, 8, 8, 3, 2, 1, 1, 2),
            (1, 3, 4, 9, 11, 3, 1, 6, 6, 1),
            (2, 8, 8, 5, 6, 1, 1, 0, 1, 8),
            (1, 5, 17, 20, 20, 3, 1, 1, 1, 1),
            // Large enough for the threaded paths (images over workers, rows over workers).
            (3, 16, 32, 24, 24, 3, 1, 1, 1, 1),
            (1, 16, 64, 24, 24, 3, 1, 1, 1, 1),
        ] {
            let p = params(ci, co, k, s, pad, d, g);
            let x: Vec<f32> = (0..n * ci * h * w)
                .map(|i| ((i * 37 % 17) as f32 - 8.0) / 8.0)
                .collect();
            let wt: Vec<f32> = (0..co * ci / g * k * k)
                .map(|i| ((i * 11 % 7) as f32 - 3.0) / 4.0)
                .collect();
            let b: Vec<f32> = (0..co).map(|i| i as f32 / 2.0).collect();
            let (y, _, _) = conv2d(&x, n, h, w, &p, &wt, &b).unwrap();
            let want = naive(&x, n, h, w, &p, &wt, &b);
            assert_eq!(y.len(), want.len());
            for (a, e) in y.iter().zip(&want) {
                assert!((a - e).abs() <= 1e-5 * (1.0 + e.abs()), "{a} vs {e}");
            }
        }
    }

    #[test]
    fn rejects_mismatched_sizes() {
        assert!(conv2d(
            &[0.0; 8],
            1,
            3,
            3,
            &params(1, 1, 3, 1, 1, 1, 1),
            &[1.0; 9],
            &[0.0]
        )
        .is_err());
        assert!(conv2d(
            &[0.0; 4],
            1,
            2,
            2,
            &params(1, 1, 3, 1, 0, 1, 1),
            &[1.0; 9],
            &[0.0]
        )
        .is_err());
    }
}
