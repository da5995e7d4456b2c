//! f32 upsampling of `[n][c][h][w]` by an integer factor: nearest (source floor(o / s)),
//! bilinear with align_corners=True (source o * (h - 1) / (ho - 1)) or False (source
//! max(0, (o + 0.5) / s - 0.5), the neighbour clamped to the last pixel).

use crate::graph::UpsampleMode;
use crate::{Error, Result};

/// Upsamples `nc` planes of `h` x `w` by `s`.
pub fn upsample(
    x: &[f32],
    nc: usize,
    h: usize,
    w: usize,
    s: usize,
    mode: UpsampleMode,
) -> Result<Vec<f32>> {
    if x.len() != nc * h * w || s == 0 || h == 0 || w == 0 {
        return Err(Error::invalid("upsample: bad input size or factor"));
    }
    let (ho, wo) = (h * s, w * s);
    let mut out = Vec::with_capacity(nc * ho * wo);
    // Source coordinate: (index0, index1, weight of index1).
    let taps = |o: usize, n: usize, no: usize| -> (usize, usize, f32) {
        match mode {
            UpsampleMode::Nearest => (o / s, o / s, 0.0),
            UpsampleMode::BilinearAlignCorners => {
                if no == 1 || n == 1 {
                    return (0, 0, 0.0);
                }
                let src = o as f64 * (n - 1) as f64 / (no - 1) as f64;
                let i0 = (src.floor() as usize).min(n - 1);
                let i1 = (i0 + 1).min(n - 1);
                (i0, i1, (src - i0 as f64) as f32)
            }
            UpsampleMode::Bilinear => {
                let src = ((o as f64 + 0.5) / s as f64 - 0.5).max(0.0);
                let i0 = (src.floor() as usize).min(n - 1);
                let i1 = (i0 + 1).min(n - 1);
                (i0, i1, (src - i0 as f64) as f32)
            }
        }
    };
    let ytaps: Vec<_> = (0..ho).map(|o| taps(o, h, ho)).collect();
    let xtaps: Vec<_> = (0..wo).map(|o| taps(o, w, wo)).collect();
    for plane in x.chunks_exact(h * w) {
        for &(y0, y1, fy) in &ytaps {
            for &(x0, x1, fx) in &xtaps {
                let top = plane[y0 * w + x0] * (1.0 - fx) + plane[y0 * w + x1] * fx;
                let bot = plane[y1 * w + x0] * (1.0 - fx) + plane[y1 * w + x1] * fx;
                out.push(top * (1.0 - fy) + bot * fy);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_worked() {
        let y = upsample(&[1.0, 2.0], 1, 1, 2, 2, UpsampleMode::Nearest).unwrap();
        assert_eq!(y, vec![1.0, 1.0, 2.0, 2.0, 1.0, 1.0, 2.0, 2.0]);
        // Align corners, 1 x 2 -> 2 x 4 along x: positions 0, 1/3, 2/3, 1 between 0 and 3.
        let y = upsample(&[0.0, 3.0], 1, 1, 2, 2, UpsampleMode::BilinearAlignCorners).unwrap();
        for (a, e) in y.iter().zip([0.0, 1.0, 2.0, 3.0, 0.0, 1.0, 2.0, 3.0]) {
            assert!((a - e).abs() < 1e-6, "{y:?}");
        }
        // 2 x 2 -> 4 x 4: corners kept exactly.
        let y = upsample(
            &[1.0, 2.0, 3.0, 4.0],
            1,
            2,
            2,
            2,
            UpsampleMode::BilinearAlignCorners,
        )
        .unwrap();
        assert_eq!((y[0], y[3], y[12], y[15]), (1.0, 2.0, 3.0, 4.0));
        assert!((y[5] - (1.0 + 1.0 / 3.0 + 2.0 / 3.0)).abs() < 1e-6);
        // Half-pixel, 1 x 2 -> 2 x 4 along x: sources max(0, -0.25), 0.25, 0.75, 1.25 -> 0,
        // 0.25, 0.75 and the last pixel repeated: 0, 1, 3, 4 (PyTorch's
        // interpolate(scale_factor=2, mode="bilinear") of [0, 4]).
        let y = upsample(&[0.0, 4.0], 1, 1, 2, 2, UpsampleMode::Bilinear).unwrap();
        assert_eq!(y, vec![0.0, 1.0, 3.0, 4.0, 0.0, 1.0, 3.0, 4.0]);
    }
}
