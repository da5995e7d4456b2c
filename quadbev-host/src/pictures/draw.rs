//! Drawing primitives on an [`RgbImage`].
//!
//! Pixel `(i, j)` covers the continuous canvas square `[i, i + 1) x [j, j + 1)`; vector
//! shapes take continuous canvas coordinates and colour the pixels their samples fall in.
//! Everything is clipped to the canvas first, so any input (far outside, negative, NaN or
//! infinite) draws what is visible and never indexes out of bounds or loops for long.

use image::{Rgb, RgbImage};

/// Sets pixel `(x, y)` to `c` if it is on the canvas.
pub fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && x < i64::from(img.width()) && y < i64::from(img.height()) {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

/// `under` blended towards `over` by `alpha` in `[0, 1]`: `round(under + alpha (over - under))`
/// per channel.
pub fn mix(under: [u8; 3], over: [u8; 3], alpha: f32) -> [u8; 3] {
    let a = alpha.clamp(0.0, 1.0);
    let mut out = [0u8; 3];
    for i in 0..3 {
        let (u, o) = (f32::from(under[i]), f32::from(over[i]));
        out[i] = (u + a * (o - u)).round().clamp(0.0, 255.0) as u8;
    }
    out
}

/// Scales a colour by `f` (`f < 1` darkens), saturating.
pub fn scale(c: [u8; 3], f: f32) -> [u8; 3] {
    c.map(|v| (f32::from(v) * f).round().clamp(0.0, 255.0) as u8)
}

/// Fills the pixel rectangle `[x0, x1) x [y0, y1)`, clipped to the canvas.
pub fn fill_rect(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
    let (w, h) = (i64::from(img.width()), i64::from(img.height()));
    let (x0, x1) = (x0.clamp(0, w), x1.clamp(0, w));
    let (y0, y1) = (y0.clamp(0, h), y1.clamp(0, h));
    for y in y0..y1 {
        for x in x0..x1 {
            img.put_pixel(x as u32, y as u32, Rgb(c));
        }
    }
}

/// Outlines the pixel rectangle `[x0, x1) x [y0, y1)` one pixel wide, clipped.
pub fn rect_outline(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
    if x1 <= x0 || y1 <= y0 {
        return;
    }
    fill_rect(img, x0, y0, x1, y0 + 1, c);
    fill_rect(img, x0, y1 - 1, x1, y1, c);
    fill_rect(img, x0, y0, x0 + 1, y1, c);
    fill_rect(img, x1 - 1, y0, x1, y1, c);
}

/// The part of segment `a b` inside `[0, w] x [0, h]` (Liang-Barsky), `None` if nothing is
/// inside or a coordinate is not finite.
pub fn clip_segment(a: [f32; 2], b: [f32; 2], w: f32, h: f32) -> Option<([f32; 2], [f32; 2])> {
    if !(a.iter().chain(&b).all(|v| v.is_finite()) && w > 0.0 && h > 0.0) {
        return None;
    }
    // Work in f64: the far end of a clipped segment may be 1e30 away.
    let (ax, ay) = (f64::from(a[0]), f64::from(a[1]));
    let (dx, dy) = (f64::from(b[0]) - ax, f64::from(b[1]) - ay);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    // Which boundary (0 left, 1 right, 2 top, 3 bottom) moved each end, if any.
    let (mut s0, mut s1) = (None, None);
    for (side, (p, q)) in [
        (-dx, ax),
        (dx, f64::from(w) - ax),
        (-dy, ay),
        (dy, f64::from(h) - ay),
    ]
    .into_iter()
    .enumerate()
    {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                if r > t0 {
                    (t0, s0) = (r, Some(side));
                }
            } else if r < t1 {
                (t1, s1) = (r, Some(side));
            }
            if t0 > t1 {
                return None;
            }
        }
    }
    // The clipped ends, snapped exactly onto the boundary that cut them (`a + t d` loses the
    // coordinate to cancellation when the far end is huge) and clamped onto the canvas.
    let at = |t: f64, side: Option<usize>| {
        let (mut x, mut y) = (ax + t * dx, ay + t * dy);
        match side {
            Some(0) => x = 0.0,
            Some(1) => x = f64::from(w),
            Some(2) => y = 0.0,
            Some(3) => y = f64::from(h),
            _ => {}
        }
        [
            x.clamp(0.0, f64::from(w)) as f32,
            y.clamp(0.0, f64::from(h)) as f32,
        ]
    };
    Some((at(t0, s0), at(t1, s1)))
}

/// A line from `a` to `b` (continuous canvas coordinates), `width` pixels wide (a square
/// brush of `width x width` pixels starting `(width - 1) / 2` up and left of each sample).
pub fn line(img: &mut RgbImage, a: [f32; 2], b: [f32; 2], c: [u8; 3], width: u32) {
    let Some((a, b)) = clip_segment(a, b, img.width() as f32, img.height() as f32) else {
        return;
    };
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    // Half-pixel steps at most; bounded by the canvas size after clipping.
    let n = (2.0 * dx.abs().max(dy.abs())).ceil().max(1.0) as u32;
    let width = i64::from(width.max(1));
    let lo = (width - 1) / 2;
    let mut last = None;
    for i in 0..=n {
        let t = i as f32 / n as f32;
        let (x, y) = (
            (a[0] + t * dx).floor() as i64,
            (a[1] + t * dy).floor() as i64,
        );
        if last == Some((x, y)) {
            continue;
        }
        last = Some((x, y));
        for oy in 0..width {
            for ox in 0..width {
                put(img, x - lo + ox, y - lo + oy, c);
            }
        }
    }
}

/// Consecutive points joined by [`line()`]s; a single point is drawn as one brush dot.
pub fn polyline(img: &mut RgbImage, points: &[[f32; 2]], c: [u8; 3], width: u32) {
    match points {
        [] => {}
        [p] => line(img, *p, *p, c, width),
        _ => {
            for w in points.windows(2) {
                line(img, w[0], w[1], c, width);
            }
        }
    }
}

/// The closed polygon through `points` (last joined to first).
pub fn polygon(img: &mut RgbImage, points: &[[f32; 2]], c: [u8; 3], width: u32) {
    polyline(img, points, c, width);
    if let (Some(&f), Some(&l)) = (points.first(), points.last()) {
        if points.len() > 2 {
            line(img, l, f, c, width);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(img: &RgbImage, c: [u8; 3]) -> usize {
        img.pixels().filter(|p| p.0 == c).count()
    }

    #[test]
    fn lines_are_clipped_and_cover_their_pixels() {
        let mut img = RgbImage::new(20, 10);
        let c = [255, 0, 0];
        // Horizontal line through row 3, from far left to far right: exactly the 20 pixels.
        line(&mut img, [-1e30, 3.5], [1e30, 3.5], c, 1);
        assert_eq!(count(&img, c), 20);
        assert!((0..20).all(|x| img.get_pixel(x, 3).0 == c));
        // Diagonal from (0,0) to (10,10) covers the diagonal pixels (i, i) for i < 10.
        let mut img = RgbImage::new(20, 10);
        line(&mut img, [0.5, 0.5], [9.5, 9.5], c, 1);
        assert!((0..10).all(|i| img.get_pixel(i, i).0 == c));
        assert_eq!(count(&img, c), 10);
        // Entirely outside, NaN and infinite endpoints draw nothing and do not panic.
        let mut img = RgbImage::new(20, 10);
        line(&mut img, [-5.0, -5.0], [-1.0, 30.0], c, 3);
        line(&mut img, [f32::NAN, 1.0], [5.0, 5.0], c, 1);
        line(&mut img, [f32::INFINITY, 1.0], [5.0, 5.0], c, 1);
        assert_eq!(count(&img, c), 0);
        // A width-2 brush covers the sample pixel and the one right and below.
        line(&mut img, [5.5, 5.5], [5.5, 5.5], c, 2);
        assert_eq!(count(&img, c), 4);
        assert_eq!(img.get_pixel(6, 6).0, c);
    }

    #[test]
    fn rects_and_blend() {
        let mut img = RgbImage::new(8, 8);
        fill_rect(&mut img, -3, 6, 100, 100, [1, 2, 3]);
        assert_eq!(count(&img, [1, 2, 3]), 16);
        rect_outline(&mut img, 1, 1, 5, 4, [9, 9, 9]);
        // Top and bottom rows of 4, one pixel of each side column between them.
        assert_eq!(count(&img, [9, 9, 9]), 2 * 4 + 2);
        assert_eq!(mix([0, 100, 255], [200, 0, 255], 0.25), [50, 75, 255]);
        assert_eq!(mix([10, 10, 10], [20, 20, 20], 7.0), [20, 20, 20]);
        assert_eq!(scale([100, 200, 255], 0.5), [50, 100, 128]);
    }
}
