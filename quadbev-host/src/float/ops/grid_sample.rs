//! f32 bilinear grid sampling with PyTorch `grid_sample` / ONNX `GridSample` semantics
//! (`mode = bilinear`, `padding_mode = zeros`), batch 1.
//!
//! Grid entry `(x, y)` is a normalized position: `x = -1` is the left edge of the input, `+1`
//! the right. With `align_corners = true`, -1 and +1 are the *centres* of the first and last
//! pixels: `ix = (x + 1) / 2 * (W - 1)`. With `align_corners = false`, they are the outer
//! *edges*: `ix = ((x + 1) * W - 1) / 2`. The output is the bilinear blend of the four pixels
//! around `(ix, iy)`; corners outside the input contribute 0 (zero padding). Non-finite grid
//! coordinates give 0.
//!
//! Snapping: an unnormalized coordinate within [`SNAP`] pixels of an integer is taken as that
//! integer. Normalized f32 coordinates cannot represent most pixel centres exactly, so without
//! this a grid meant to land on pixel centres (identity motion, whole-cell shifts, 90-degree
//! turns of the BEV history) would blend in a ~1e-6 share of the neighbours. The snap changes a
//! result by at most `SNAP` times the difference of neighbouring pixels, far below the 1e-4
//! relative tolerance against onnxruntime.

use crate::{Error, Result};

/// Distance (pixels) within which an unnormalized coordinate is snapped to the integer.
pub const SNAP: f32 = 1e-4;

fn unnormalize(g: f32, size: usize, align_corners: bool) -> f32 {
    let s = size as f32;
    let v = if align_corners {
        (g + 1.0) / 2.0 * (s - 1.0)
    } else {
        ((g + 1.0) * s - 1.0) / 2.0
    };
    let r = v.round();
    if (v - r).abs() <= SNAP {
        r
    } else {
        v
    }
}

/// Samples `input` (`[C][H][W]`) at the `ho x wo` normalized positions of `grid`
/// (`[Ho][Wo][2]`, `(x, y)` pairs), bilinear with zero padding; returns `[C][Ho][Wo]`.
#[allow(clippy::too_many_arguments)]
pub fn grid_sample(
    input: &[f32],
    c: usize,
    h: usize,
    w: usize,
    grid: &[f32],
    ho: usize,
    wo: usize,
    align_corners: bool,
) -> Result<Vec<f32>> {
    let in_len = c
        .checked_mul(h)
        .and_then(|v| v.checked_mul(w))
        .ok_or_else(|| Error::invalid("grid_sample: input size overflows"))?;
    if input.len() != in_len {
        return Err(Error::invalid(format!(
            "grid_sample: input has {} values, want C x H x W = {c} x {h} x {w}",
            input.len()
        )));
    }
    let pts = ho
        .checked_mul(wo)
        .ok_or_else(|| Error::invalid("grid_sample: grid size overflows"))?;
    if grid.len() != pts * 2 {
        return Err(Error::invalid(format!(
            "grid_sample: grid has {} values, want Ho x Wo x 2 = {ho} x {wo} x 2",
            grid.len()
        )));
    }
    let out_len = c
        .checked_mul(pts)
        .ok_or_else(|| Error::invalid("grid_sample: output size overflows"))?;
    let mut out = vec![0.0f32; out_len];
    if h == 0 || w == 0 {
        return Ok(out);
    }
    let hw = h * w;
    for p in 0..pts {
        let ix = unnormalize(grid[2 * p], w, align_corners);
        let iy = unnormalize(grid[2 * p + 1], h, align_corners);
        // Entirely outside (or NaN): all four corners are padding.
        if !(ix > -1.0 && ix < w as f32 && iy > -1.0 && iy < h as f32) {
            continue;
        }
        let x0f = ix.floor();
        let y0f = iy.floor();
        let (tx, ty) = (ix - x0f, iy - y0f);
        let (x0, y0) = (x0f as i64, y0f as i64);
        let corners = [
            (x0, y0, (1.0 - tx) * (1.0 - ty)),
            (x0 + 1, y0, tx * (1.0 - ty)),
            (x0, y0 + 1, (1.0 - tx) * ty),
            (x0 + 1, y0 + 1, tx * ty),
        ];
        for (cx, cy, wt) in corners {
            if cx < 0 || cy < 0 || cx >= w as i64 || cy >= h as i64 || wt == 0.0 {
                continue;
            }
            let off = cy as usize * w + cx as usize;
            for ch in 0..c {
                out[ch * pts + p] += wt * input[ch * hw + off];
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 1 channel, 2 x 3 input:
    /// ```text
    /// 1 2 3
    /// 4 5 6
    /// ```
    const IN: [f32; 6] = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];

    fn sample(x: f32, y: f32, ac: bool) -> f32 {
        grid_sample(&IN, 1, 2, 3, &[x, y], 1, 1, ac).unwrap()[0]
    }

    #[test]
    fn align_corners_true_hand_worked() {
        // Corners are pixel centres.
        assert_eq!(sample(-1.0, -1.0, true), 1.0);
        assert_eq!(sample(1.0, -1.0, true), 3.0);
        assert_eq!(sample(1.0, 1.0, true), 6.0);
        // x = 0 -> ix = 1; y = 0 -> iy = 0.5: mean of 2 and 5.
        assert_eq!(sample(0.0, 0.0, true), 3.5);
        // x = 0.5 -> ix = 1.5; y = -1 -> row 0: mean of 2 and 3.
        assert_eq!(sample(0.5, -1.0, true), 2.5);
        // x = -0.5 -> ix = 0.5, y = 0.5 -> iy = 0.75:
        // 0.25 * (1.5) + 0.75 * (4.5) = 3.75.
        assert_eq!(sample(-0.5, 0.5, true), 3.75);
    }

    #[test]
    fn align_corners_false_hand_worked() {
        // x = -1 -> ix = -0.5: half of pixel 0, half padding. y = -1 -> iy = -0.5 likewise.
        // Only corner (0, 0) is inside, weight 0.25.
        assert_eq!(sample(-1.0, -1.0, false), 0.25);
        // Pixel centres: ix = ((x + 1) * 3 - 1) / 2 = 1 at x = 0; iy = ((y+1)*2-1)/2 = 0 at
        // y = -0.5.
        assert_eq!(sample(0.0, -0.5, false), 2.0);
        // x = 0, y = 0: ix = 1, iy = 0.5: mean of 2 and 5.
        assert_eq!(sample(0.0, 0.0, false), 3.5);
        // x = 1 -> ix = 2.5: half of pixel 2 (the rest padding); y = 0.5 -> iy = 1.
        assert_eq!(sample(1.0, 0.5, false), 3.0);
    }

    #[test]
    fn outside_and_non_finite_are_zero() {
        for ac in [true, false] {
            assert_eq!(sample(3.0, 0.0, ac), 0.0);
            assert_eq!(sample(0.0, -5.0, ac), 0.0);
            assert_eq!(sample(f32::NAN, 0.0, ac), 0.0);
            assert_eq!(sample(f32::INFINITY, 0.0, ac), 0.0);
            assert_eq!(sample(1e30, -1e30, ac), 0.0);
        }
        // Half a pixel beyond the last centre with align_corners: half weight.
        // x = 1 + 1/2 * 2/(3-1) = 1.5 -> ix = 2.5.
        assert_eq!(sample(1.5, -1.0, true), 1.5);
    }

    #[test]
    fn multi_channel_and_output_layout() {
        // 2 channels, 1 x 2 input; a 1 x 3 grid.
        let input = [10.0, 20.0, -1.0, -2.0];
        let grid = [-1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let out = grid_sample(&input, 2, 1, 2, &grid, 1, 3, true).unwrap();
        assert_eq!(out, vec![10.0, 15.0, 20.0, -1.0, -1.5, -2.0]);
    }

    #[test]
    fn identity_grid_is_exact_for_both_conventions() {
        let (h, w) = (7, 13);
        let input: Vec<f32> = (0..h * w).map(|i| (i as f32 * 0.37).sin()).collect();
        for ac in [true, false] {
            let mut grid = Vec::new();
            for y in 0..h {
                for x in 0..w {
                    let (gx, gy) = if ac {
                        (
                            2.0 * x as f32 / (w - 1) as f32 - 1.0,
                            2.0 * y as f32 / (h - 1) as f32 - 1.0,
                        )
                    } else {
                        (
                            (2.0 * x as f32 + 1.0) / w as f32 - 1.0,
                            (2.0 * y as f32 + 1.0) / h as f32 - 1.0,
                        )
                    };
                    grid.push(gx);
                    grid.push(gy);
                }
            }
            let out = grid_sample(&input, 1, h, w, &grid, h, w, ac).unwrap();
            assert_eq!(out, input);
        }
    }

    #[test]
    fn size_mismatches_are_errors() {
        assert!(grid_sample(&IN, 1, 2, 2, &[0.0, 0.0], 1, 1, true).is_err());
        assert!(grid_sample(&IN, 1, 2, 3, &[0.0], 1, 1, true).is_err());
        assert!(grid_sample(&IN, 1, 2, 3, &[0.0, 0.0], usize::MAX, 2, true).is_err());
    }

    proptest::proptest! {
        /// Bilinear interpolation reproduces affine images: sampling f(x, y) = a + b x + c y at
        /// a normalized point inside the pixel-centre hull gives f at the unnormalized
        /// coordinate of that convention, and the two conventions agree after converting the
        /// coordinates. Outside the input by more than a pixel everything is zero.
        #[test]
        fn affine_images_are_reproduced(
            h in 2usize..9, w in 2usize..9,
            a in -3.0f32..3.0, b in -2.0f32..2.0, c in -2.0f32..2.0,
            fx in 0.0f32..1.0, fy in 0.0f32..1.0,
        ) {
            let img: Vec<f32> = (0..h * w)
                .map(|k| a + b * (k % w) as f32 + c * (k / w) as f32)
                .collect();
            // A point inside the centre hull, in pixel coordinates.
            let (ix, iy) = (fx * (w - 1) as f32, fy * (h - 1) as f32);
            let want = a + b * ix + c * iy;
            // align_corners = true: ix = (g + 1) / 2 * (W - 1).
            let gt = [2.0 * ix / (w - 1) as f32 - 1.0, 2.0 * iy / (h - 1) as f32 - 1.0];
            // align_corners = false: ix = ((g + 1) W - 1) / 2.
            let gf = [(2.0 * ix + 1.0) / w as f32 - 1.0, (2.0 * iy + 1.0) / h as f32 - 1.0];
            let vt = grid_sample(&img, 1, h, w, &gt, 1, 1, true).unwrap()[0];
            let vf = grid_sample(&img, 1, h, w, &gf, 1, 1, false).unwrap()[0];
            let tol = 1e-4 * (1.0 + want.abs()) + 1e-3 * (b.abs() + c.abs());
            proptest::prop_assert!((vt - want).abs() <= tol, "{} vs {}", vt, want);
            proptest::prop_assert!((vf - want).abs() <= tol, "{} vs {}", vf, want);
            // More than one pixel beyond the edge (in both conventions): zero.
            let far = [1.0 + 2.5 / (w - 1) as f32 + 2.5 / w as f32, 0.0];
            proptest::prop_assert_eq!(grid_sample(&img, 1, h, w, &far, 1, 1, true).unwrap()[0], 0.0);
            proptest::prop_assert_eq!(grid_sample(&img, 1, h, w, &far, 1, 1, false).unwrap()[0], 0.0);
        }
    }
}
