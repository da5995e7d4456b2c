//! f32 Linear over the channel axis of `[n][in][h][w]` (a per-pixel `nn.Linear`): weight
//! `[out][in]`, bias `[out]`.

use super::gemm::{gemm, Packed};
use crate::{Error, Result};

/// `y[b][o][p] = bias[o] + sum_i w[o][i] x[b][i][p]` over `pixels` pixels per batch item.
pub fn linear(
    x: &[f32],
    n: usize,
    in_f: usize,
    pixels: usize,
    out_f: usize,
    w: &[f32],
    bias: &[f32],
) -> Result<Vec<f32>> {
    if x.len() != n * in_f * pixels || w.len() != out_f * in_f || bias.len() != out_f {
        return Err(Error::invalid(
            "linear: input, weight or bias size does not match",
        ));
    }
    let mut out = vec![0.0; n * out_f * pixels];
    for b in 0..n {
        let packed =
            Packed::from_rows(&x[b * in_f * pixels..(b + 1) * in_f * pixels], in_f, pixels);
        gemm(
            w,
            out_f,
            Some(bias),
            &packed,
            &mut out[b * out_f * pixels..(b + 1) * out_f * pixels],
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_worked() {
        // 2 features, 2 pixels: x = [[1, 2], [3, 4]] (feature-major), W = [[1, 1], [2, -1], [0, 5]].
        let y = linear(
            &[1.0, 2.0, 3.0, 4.0],
            1,
            2,
            2,
            3,
            &[1.0, 1.0, 2.0, -1.0, 0.0, 5.0],
            &[0.0, 1.0, -1.0],
        )
        .unwrap();
        assert_eq!(y, vec![4.0, 6.0, 0.0, 1.0, 14.0, 19.0]);
        assert!(linear(&[1.0], 1, 2, 1, 1, &[1.0, 1.0], &[0.0]).is_err());
    }
}
