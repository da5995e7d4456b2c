//! f32 MaxPool (padding is -inf) and AvgPool (padding not counted, ONNX count_include_pad = 0)
//! over `[n][c][h][w]`.

use super::conv2d::out_size;
use crate::{Error, Result};

#[allow(clippy::too_many_arguments)]
fn pool(
    x: &[f32],
    nc: usize,
    h: usize,
    w: usize,
    k: usize,
    s: usize,
    pad: usize,
    max: bool,
) -> Result<(Vec<f32>, usize, usize)> {
    if x.len() != nc * h * w || k == 0 || pad >= k {
        return Err(Error::invalid("pool: bad input size, window or padding"));
    }
    let (Some(ho), Some(wo)) = (out_size(h, k, s, pad, 1), out_size(w, k, s, pad, 1)) else {
        return Err(Error::invalid("pool: window larger than the padded input"));
    };
    let mut out = Vec::with_capacity(nc * ho * wo);
    for plane in x.chunks_exact(h * w) {
        for oy in 0..ho {
            let y0 = (oy * s).saturating_sub(pad);
            let y1 = (oy * s + k - pad).min(h);
            for ox in 0..wo {
                let x0 = (ox * s).saturating_sub(pad);
                let x1 = (ox * s + k - pad).min(w);
                let mut acc = if max { f32::NEG_INFINITY } else { 0.0 };
                for yy in y0..y1 {
                    for &v in &plane[yy * w + x0..yy * w + x1] {
                        acc = if max { acc.max(v) } else { acc + v };
                    }
                }
                if !max {
                    acc /= ((y1 - y0) * (x1 - x0)) as f32;
                }
                out.push(acc);
            }
        }
    }
    Ok((out, ho, wo))
}

/// Max pooling; `nc` = batch x channels planes.
pub fn max_pool(
    x: &[f32],
    nc: usize,
    h: usize,
    w: usize,
    k: usize,
    s: usize,
    pad: usize,
) -> Result<(Vec<f32>, usize, usize)> {
    pool(x, nc, h, w, k, s, pad, true)
}

/// Average pooling; `nc` = batch x channels planes.
pub fn avg_pool(
    x: &[f32],
    nc: usize,
    h: usize,
    w: usize,
    k: usize,
    s: usize,
    pad: usize,
) -> Result<(Vec<f32>, usize, usize)> {
    pool(x, nc, h, w, k, s, pad, false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_worked() {
        let x: Vec<f32> = (1..=16).map(|v| v as f32).collect(); // 4x4, row-major 1..16
        let (y, ho, wo) = max_pool(&x, 1, 4, 4, 2, 2, 0).unwrap();
        assert_eq!((ho, wo, y), (2, 2, vec![6.0, 8.0, 14.0, 16.0]));
        let (y, _, _) = avg_pool(&x, 1, 4, 4, 2, 2, 0).unwrap();
        assert_eq!(y, vec![3.5, 5.5, 11.5, 13.5]);
        // 3x3 stride 1 pad 1 average at the corner counts only the 4 real pixels.
        let (y, _, _) = avg_pool(&x, 1, 4, 4, 3, 1, 1).unwrap();
        assert_eq!(y[0], (1.0 + 2.0 + 5.0 + 6.0) / 4.0);
        let (y, _, _) = max_pool(&[-5.0; 4], 1, 2, 2, 3, 1, 1).unwrap();
        assert_eq!(y, vec![-5.0; 4], "padding never wins a max");
    }
}
