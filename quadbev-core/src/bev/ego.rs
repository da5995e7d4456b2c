//! The ego-motion warp grids of the temporal fusion (BEVDet4D), computed on the ECU from ego
//! poses: where each cell centre of the current BEV lies in a previous frame's BEV, as the
//! normalized `grid_sample` coordinates (I16F16 raw bits) of the INT8 model's `warp_grid.k`
//! inputs.
//!
//! # Definition (the host's `quadbev_host::bev::motion_sample_grid`)
//!
//! A pose is `(x, y)` in world metres and `yaw` in radians, counter-clockwise: ego point `q` is
//! at world `R(yaw) q + (x, y)`. Current cell centre `c` goes to world with `curr` and back into
//! the previous ego frame with `prev`:
//!
//! `p = R(prev.yaw)^T (R(curr.yaw) c + t_curr - t_prev) = R(d) c + R(prev.yaw)^T (t_curr - t_prev)`
//!
//! with `d = curr.yaw - prev.yaw`, and is normalized with `align_corners = true` (`-1` and `+1`
//! are the centres of the first and last cells): `gx = 2 i / (nx - 1) - 1` where
//! `i = (p.x - x_min) / cell - 0.5` is the fractional cell index, the same for y with `ny`. An
//! axis of a single cell gives `0` when `|i| < 1e-9` (the centre coincides) and `4 sign(i)`
//! (outside) otherwise. Each coordinate is rounded to the nearest I16F16 (ties away from zero).
//!
//! # Bit-identical on every target
//!
//! Everything is `f32` `+ - * /` (IEEE 754, correctly rounded, no fused multiply-add: Rust never
//! contracts), integer conversions and comparisons; no `mul_add`, no intrinsics, no `std`. The
//! sine and cosine are [`sin_cos`] below, a polynomial in those operations. So x86-64 and
//! `thumbv7em-none-eabihf` produce the same bits.
//!
//! Why not `micromath`'s `sin`/`cos` (the core's other `f32` approximations,
//! [`crate::decode::math`]): they are a parabolic approximation with a maximum error of `2e-3`
//! (their documentation; about `1.1e-3` on `[-pi, pi]`), which at a corner of the 102.4 m grid
//! (72 m from the ego) moves a point by up to 8 cm, a tenth of a 0.8 m cell: about 80 I16F16
//! steps off the f64 grid (an emulation of their formula in f64 over random headings).
//! [`sin_cos`] is within `1.2e-7` of `std` for headings within 20 rad (test
//! `sin_cos_against_std`).
//!
//! To stay exact where exactness is checkable, the point is kept as the *displacement* from the
//! cell centre: `i = ix + (p.x - c.x) / cell` with `p.x - c.x = (cos d - 1) c.x - sin d c.y +
//! t.x`. Equal poses give a zero displacement (`sin 0 = 0`, `cos 0 = 1` exactly), so the grid is
//! `(2 ix - (nx - 1)) / (nx - 1)` rounded once: the identity grid. A whole-cell translation at
//! heading 0 gives whole indices the same way.
//!
//! Against the host's f64 grid (rounded by `quadbev_host::quantize::convert::grid_to_i32`) the
//! difference is at most one I16F16 step (measured by the `quadbev-host` test `ego_grid`).

use crate::error::{check_len, checked_product};
use crate::{Error, Result};

/// A 2D ego pose in the world: position in metres, yaw in radians (counter-clockwise from world
/// x towards world y).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct EgoPose {
    /// World x, metres.
    pub x: f32,
    /// World y, metres.
    pub y: f32,
    /// Heading, radians, counter-clockwise from world x.
    pub yaw: f32,
}

/// The BEV grid the warp grids are computed on: `nx x ny` cells of `cell` metres, cell
/// `(ix, iy)` centred at `(x_min + (ix + 0.5) cell, y_min + (iy + 0.5) cell)` in the ego
/// frame; BEV rows are the y index.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct WarpGrid {
    /// Lower x bound (ego x, forward), metres.
    pub x_min: f32,
    /// Lower y bound (ego y, left), metres.
    pub y_min: f32,
    /// Cell size in x and y, metres.
    pub cell: f32,
    /// Cells along x (columns).
    pub nx: usize,
    /// Cells along y (rows).
    pub ny: usize,
}

impl WarpGrid {
    /// Number of `i32` values of one warp grid: `nx * ny * 2` (checked).
    pub fn len(&self) -> Result<usize> {
        checked_product(&[self.nx, self.ny, 2], "warp grid")
    }

    /// `true` if the grid has no cells.
    pub fn is_empty(&self) -> bool {
        self.nx == 0 || self.ny == 0
    }
}

/// Largest `|yaw|` accepted, radians (the range reduction of [`sin_cos`] is exact up to there).
pub const MAX_ABS_YAW: f32 = 65536.0;

/// Largest cell count along an axis (cell indices must be exact in `f32`).
pub const MAX_CELLS: usize = 1 << 24;

/// Writes the warp grid of `curr` relative to `prev` into `out`: `nx * ny` pairs `[x, y]`,
/// row-major (row = y index), I16F16 raw bits (see the module doc for the definition).
///
/// Errors: `out.len() != nx * ny * 2` ([`Error::BufferLength`]), a zero size
/// ([`Error::ZeroDimension`]), a grid that is not finite, a non-positive cell or more than
/// [`MAX_CELLS`] cells along an axis, a pose that is not finite or `|yaw| > `[`MAX_ABS_YAW`],
/// or a coordinate outside the I16F16 range `[-32768, 32768)` ([`Error::InvalidParameter`]).
/// On an error the contents of `out` are unspecified.
pub fn motion_grid(grid: &WarpGrid, prev: &EgoPose, curr: &EgoPose, out: &mut [i32]) -> Result<()> {
    let len = check(grid, prev, curr)?;
    check_len("warp grid", len, out.len())?;
    for_each_coord(grid, prev, curr, |k, v| {
        if let Some(o) = out.get_mut(k) {
            *o = v;
        }
    })
}

/// [`motion_grid`] written as little-endian `i32` bytes, the layout of the engine's `i32`
/// input tensors: fills a warp-grid input in place through `Engine::input_mut`.
/// `out.len()` must be `nx * ny * 2 * 4`; errors as [`motion_grid`].
pub fn motion_grid_bytes(
    grid: &WarpGrid,
    prev: &EgoPose,
    curr: &EgoPose,
    out: &mut [i8],
) -> Result<()> {
    let len = check(grid, prev, curr)?;
    let bytes = len.checked_mul(4).ok_or(Error::SizeOverflow("warp grid"))?;
    check_len("warp grid bytes", bytes, out.len())?;
    let mut chunks = out.chunks_exact_mut(4);
    for_each_coord(grid, prev, curr, |_, v| {
        if let Some(c) = chunks.next() {
            for (b, x) in c.iter_mut().zip(v.to_le_bytes()) {
                *b = x as i8;
            }
        }
    })
}

/// Validates the grid and the poses; returns the grid's `i32` count.
fn check(grid: &WarpGrid, prev: &EgoPose, curr: &EgoPose) -> Result<usize> {
    if grid.nx == 0 {
        return Err(Error::ZeroDimension("warp grid nx"));
    }
    if grid.ny == 0 {
        return Err(Error::ZeroDimension("warp grid ny"));
    }
    if grid.nx > MAX_CELLS || grid.ny > MAX_CELLS {
        return Err(Error::InvalidParameter(
            "warp grid: more than 2^24 cells on an axis",
        ));
    }
    if !(grid.x_min.is_finite() && grid.y_min.is_finite()) {
        return Err(Error::InvalidParameter("warp grid bounds not finite"));
    }
    if !(grid.cell.is_finite() && grid.cell > 0.0) {
        return Err(Error::InvalidParameter(
            "warp grid cell not finite and positive",
        ));
    }
    for p in [prev, curr] {
        if !(p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite()) {
            return Err(Error::InvalidParameter("ego pose not finite"));
        }
        if p.yaw.abs() > MAX_ABS_YAW {
            return Err(Error::InvalidParameter("ego pose yaw beyond 65536 rad"));
        }
    }
    grid.len()
}

/// Calls `put(k, raw)` for every coordinate `k` of the grid in order (after [`check`]).
fn for_each_coord(
    grid: &WarpGrid,
    prev: &EgoPose,
    curr: &EgoPose,
    mut put: impl FnMut(usize, i32),
) -> Result<()> {
    // The relative rotation, and the translation in the previous ego frame.
    let (sd, cd) = sin_cos(curr.yaw - prev.yaw);
    let cm1 = cd - 1.0;
    let (sp, cp) = sin_cos(prev.yaw);
    let (dx, dy) = (curr.x - prev.x, curr.y - prev.y);
    let tx = cp * dx + sp * dy;
    let ty = cp * dy - sp * dx;
    let inv = |n: usize| (n - 1) as f32;
    let (mx, my) = (inv(grid.nx), inv(grid.ny));
    let mut k = 0usize;
    for iy in 0..grid.ny {
        let fy = iy as f32;
        let cy = grid.y_min + (fy + 0.5) * grid.cell;
        for ix in 0..grid.nx {
            let fx = ix as f32;
            let cx = grid.x_min + (fx + 0.5) * grid.cell;
            // Displacement of the point from the cell centre, metres.
            let ex = cm1 * cx - sd * cy + tx;
            let ey = sd * cx + cm1 * cy + ty;
            put(k, to_i16f16(normalize(fx, ex / grid.cell, mx))?);
            put(k + 1, to_i16f16(normalize(fy, ey / grid.cell, my))?);
            k += 2;
        }
    }
    Ok(())
}

/// The normalized coordinate of fractional index `i + e` on an axis of `m + 1` cells.
fn normalize(i: f32, e: f32, m: f32) -> f32 {
    if m > 0.0 {
        // (2 (i + e) - m) / m, with the exact integer part first.
        ((2.0 * i - m) + 2.0 * e) / m
    } else if e.abs() < 1e-9 {
        0.0
    } else if e > 0.0 {
        4.0
    } else {
        -4.0
    }
}

/// `v` as I16F16 raw bits, rounded to the nearest (ties away from zero); an error outside
/// `[-32768, 32768)` or for `NaN`.
fn to_i16f16(v: f32) -> Result<i32> {
    // Scaling by a power of two is exact.
    let s = v * 65536.0;
    // 2^31 is exact in f32; every f32 below it is at most 2^31 - 128, so rounding stays in range.
    if !(-2_147_483_648.0..2_147_483_648.0).contains(&s) {
        return Err(Error::InvalidParameter(
            "warp grid coordinate outside the I16F16 range",
        ));
    }
    let t = s as i32; // truncation toward zero, exact for the integer part
    let frac = s - t as f32; // exact: |s| < 2^31 and t is s's integer part
    Ok(if frac >= 0.5 {
        t.saturating_add(1)
    } else if frac <= -0.5 {
        t.saturating_sub(1)
    } else {
        t
    })
}

/// `pi / 2` in two parts: `PIO2_HI` has 8 significant bits, so `k * PIO2_HI` is exact for
/// `|k| < 2^16`; `PIO2_LO` is the rest.
const PIO2_HI: f32 = 1.570_312_5;
const PIO2_LO: f32 = 4.838_268e-4;

/// `(sin x, cos x)` for finite `|x| <=` [`MAX_ABS_YAW`], in plain `f32` arithmetic (identical
/// bits on every IEEE target): reduction to `r = x - k pi/2` with `|r| <= pi/4` (two-part
/// `pi/2`), then Taylor polynomials (to `r^9` for sine, `r^10` for cosine; truncation below
/// `2e-9` on `|r| <= pi/4`) and the quadrant's signs. `sin_cos(0) = (0, 1)` exactly. Within
/// `1.2e-7` of `std` for `|x| <= 20` (measured 8.2e-8), `1e-6` up to `65536` (test `sin_cos_against_std`).
pub fn sin_cos(x: f32) -> (f32, f32) {
    // Round half away from zero of x * 2/pi, without `round` (not in `core`).
    let q = x * core::f32::consts::FRAC_2_PI;
    let k = if q >= 0.0 {
        (q + 0.5) as i32
    } else {
        (q - 0.5) as i32
    };
    let kf = k as f32;
    let r = (x - kf * PIO2_HI) - kf * PIO2_LO;
    let r2 = r * r;
    let s = r + r
        * r2
        * (-1.0 / 6.0 + r2 * (1.0 / 120.0 + r2 * (-1.0 / 5040.0 + r2 * (1.0 / 362_880.0))));
    let c = 1.0
        + r2 * (-0.5
            + r2 * (1.0 / 24.0
                + r2 * (-1.0 / 720.0 + r2 * (1.0 / 40_320.0 + r2 * (-1.0 / 3_628_800.0)))));
    match k & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, cell: f32) -> WarpGrid {
        let half = n as f32 * cell / 2.0;
        WarpGrid {
            x_min: -half,
            y_min: -half,
            cell,
            nx: n,
            ny: n,
        }
    }

    /// Exact I16F16 of `(2 i - m) / m`, rounded to nearest, ties away from zero, in integers.
    fn exact(i: usize, m: usize) -> i32 {
        let num = (2 * i as i64 - m as i64) * 65536;
        let (m, a) = (m as i64, num.abs());
        let r = (2 * a + m) / (2 * m); // round half up of a / m
        (num.signum() * r) as i32
    }

    fn run(g: &WarpGrid, prev: EgoPose, curr: EgoPose) -> Vec<i32> {
        let mut out = vec![0i32; g.len().unwrap()];
        motion_grid(g, &prev, &curr, &mut out).unwrap();
        out
    }

    #[test]
    fn sin_cos_against_std() {
        let mut worst = 0.0f64;
        let mut x = -20.0f32;
        while x <= 20.0 {
            let (s, c) = sin_cos(x);
            let (ws, wc) = (x as f64).sin_cos();
            worst = worst.max((s as f64 - ws).abs()).max((c as f64 - wc).abs());
            x += 0.000_37;
        }
        for &x in &[
            1e-30f32,
            -1e-7,
            core::f32::consts::FRAC_PI_4,
            3.0 * core::f32::consts::FRAC_PI_4,
        ] {
            let (s, c) = sin_cos(x);
            let (ws, wc) = (x as f64).sin_cos();
            worst = worst.max((s as f64 - ws).abs()).max((c as f64 - wc).abs());
        }
        // Far from zero the f32 rounding of k * pi/2 adds up (k up to 41722).
        let mut far = 0.0f64;
        for &x in &[1000.0f32, -4321.5, 30000.25, 65536.0, -65536.0] {
            let (s, c) = sin_cos(x);
            let (ws, wc) = (x as f64).sin_cos();
            far = far.max((s as f64 - ws).abs()).max((c as f64 - wc).abs());
        }
        println!("sin_cos vs std: |x| <= 20: {worst:.3e}, |x| <= 65536: {far:.3e}");
        assert!(worst < 1.2e-7, "{worst}");
        assert!(far < 1e-6, "{far}");
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
    }

    #[test]
    fn rounding_table() {
        let lsb = 1.0 / 65536.0;
        for (v, want) in [
            (0.0, 0),
            (1.0, 65536),
            (-1.0, -65536),
            (0.5 * lsb, 1),
            (-0.5 * lsb, -1),
            (0.49 * lsb, 0),
            (1.5 * lsb, 2),
            (-2.5 * lsb, -3),
            (-32768.0, i32::MIN),
        ] {
            assert_eq!(to_i16f16(v).unwrap(), want, "{v}");
        }
        for v in [32768.0, -32769.0, f32::NAN, f32::INFINITY] {
            assert!(to_i16f16(v).is_err(), "{v}");
        }
    }

    #[test]
    fn identity_poses_give_the_identity_grid() {
        for (n, cell) in [(128, 0.8), (32, 3.2), (200, 0.5), (7, 1.3), (2, 10.0)] {
            let g = grid(n, cell);
            for pose in [
                EgoPose::default(),
                EgoPose {
                    x: 123.4,
                    y: -56.7,
                    yaw: 0.7,
                },
                EgoPose {
                    x: -1.0e4,
                    y: 3.0e3,
                    yaw: -31.0,
                },
            ] {
                let out = run(&g, pose, pose);
                for iy in 0..n {
                    for ix in 0..n {
                        let k = 2 * (iy * n + ix);
                        assert_eq!(out[k], exact(ix, n - 1), "n {n} ({ix}, {iy}) x");
                        assert_eq!(out[k + 1], exact(iy, n - 1), "n {n} ({ix}, {iy}) y");
                    }
                }
                assert_eq!(out[0], -65536);
                assert_eq!(out[out.len() - 1], 65536);
            }
        }
    }

    #[test]
    fn one_cell_translation_shifts_by_one_step() {
        for (n, cell) in [(128, 0.8f32), (32, 3.2), (17, 1.0)] {
            let g = grid(n, cell);
            let id = run(&g, EgoPose::default(), EgoPose::default());
            // Forward by one cell at heading 0: current cell ix shows previous cell ix + 1.
            let prev = EgoPose {
                x: 10.0,
                y: -4.0,
                yaw: 0.0,
            };
            let fwd = run(
                &g,
                prev,
                EgoPose {
                    x: 10.0 + cell,
                    ..prev
                },
            );
            let left = run(
                &g,
                prev,
                EgoPose {
                    y: -4.0 + cell,
                    ..prev
                },
            );
            let step = 2.0 * 65536.0 / (n - 1) as f64;
            for k in 0..n * n {
                let dx = (fwd[2 * k] - id[2 * k]) as f64;
                assert!((dx - step).abs() <= 1.0, "n {n} cell {k}: {dx} vs {step}");
                assert_eq!(fwd[2 * k + 1], id[2 * k + 1]);
                let dy = (left[2 * k + 1] - id[2 * k + 1]) as f64;
                assert!((dy - step).abs() <= 1.0, "n {n} cell {k}: {dy} vs {step}");
                assert_eq!(left[2 * k], id[2 * k]);
            }
        }
    }

    #[test]
    fn quarter_turn_maps_columns_to_rows() {
        // Turned left by 90 degrees on the spot: current ego point (x, y) is previous (-y, x).
        // On a centred square grid current (ix, iy) lies at previous (n - 1 - iy, ix).
        let n = 16;
        let g = grid(n, 1.0);
        let curr = EgoPose {
            yaw: core::f32::consts::FRAC_PI_2,
            ..EgoPose::default()
        };
        let out = run(&g, EgoPose::default(), curr);
        for iy in 0..n {
            for ix in 0..n {
                let k = 2 * (iy * n + ix);
                assert!(
                    (out[k] - exact(n - 1 - iy, n - 1)).abs() <= 2,
                    "({ix}, {iy})"
                );
                assert!((out[k + 1] - exact(ix, n - 1)).abs() <= 2, "({ix}, {iy})");
            }
        }
    }

    #[test]
    fn bytes_are_the_little_endian_grid() {
        let g = WarpGrid {
            x_min: -5.0,
            y_min: -3.0,
            cell: 0.5,
            nx: 20,
            ny: 12,
        };
        let (prev, curr) = (
            EgoPose {
                x: 1.0,
                y: 2.0,
                yaw: 0.3,
            },
            EgoPose {
                x: 1.7,
                y: 2.2,
                yaw: 0.35,
            },
        );
        let want = run(&g, prev, curr);
        let mut bytes = vec![0i8; want.len() * 4];
        motion_grid_bytes(&g, &prev, &curr, &mut bytes).unwrap();
        let got: Vec<i32> = bytes
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes([c[0] as u8, c[1] as u8, c[2] as u8, c[3] as u8]))
            .collect();
        assert_eq!(got, want);
        assert!(matches!(
            motion_grid_bytes(&g, &prev, &curr, &mut bytes[1..]),
            Err(Error::BufferLength { .. })
        ));
    }

    #[test]
    fn single_cell_axis() {
        let g = WarpGrid {
            x_min: 0.0,
            y_min: 0.0,
            cell: 1.0,
            nx: 1,
            ny: 3,
        };
        let p = EgoPose::default();
        let out = run(&g, p, p);
        assert_eq!(out, [0, -65536, 0, 0, 0, 65536]);
        let out = run(&g, p, EgoPose { x: 0.25, ..p });
        assert_eq!(out, [4 << 16, -65536, 4 << 16, 0, 4 << 16, 65536]);
        let out = run(&g, p, EgoPose { x: -0.25, ..p });
        assert_eq!(out[0], -4 << 16);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let g = grid(8, 1.0);
        let p = EgoPose::default();
        let mut out = vec![0i32; 128];
        assert!(matches!(
            motion_grid(&g, &p, &p, &mut out[..127]),
            Err(Error::BufferLength {
                expected: 128,
                actual: 127,
                ..
            })
        ));
        for bad in [WarpGrid { nx: 0, ..g }, WarpGrid { ny: 0, ..g }] {
            assert!(matches!(
                motion_grid(&bad, &p, &p, &mut out),
                Err(Error::ZeroDimension(_))
            ));
        }
        for bad in [
            WarpGrid { cell: 0.0, ..g },
            WarpGrid { cell: -1.0, ..g },
            WarpGrid {
                cell: f32::NAN,
                ..g
            },
            WarpGrid {
                x_min: f32::INFINITY,
                ..g
            },
            WarpGrid {
                nx: MAX_CELLS + 1,
                ..g
            },
        ] {
            assert!(motion_grid(&bad, &p, &p, &mut out).is_err(), "{bad:?}");
        }
        for bad in [
            EgoPose { x: f32::NAN, ..p },
            EgoPose {
                y: f32::NEG_INFINITY,
                ..p
            },
            EgoPose {
                yaw: f32::INFINITY,
                ..p
            },
            EgoPose { yaw: 1e6, ..p },
        ] {
            assert!(matches!(
                motion_grid(&g, &p, &bad, &mut out),
                Err(Error::InvalidParameter(_))
            ));
            assert!(motion_grid(&g, &bad, &p, &mut out).is_err());
        }
        // 100 km away on an 8 m grid: |g| ~ 2.9e4 fits; 1000 km does not.
        let far = EgoPose { x: 1.0e5, ..p };
        assert!(motion_grid(&g, &p, &far, &mut out).is_ok());
        let far = EgoPose { x: 1.0e6, ..p };
        assert!(matches!(
            motion_grid(&g, &p, &far, &mut out),
            Err(Error::InvalidParameter(_))
        ));
        let huge = EgoPose { x: 3.0e38, ..p };
        let neg = EgoPose { x: -3.0e38, ..p };
        assert!(motion_grid(&g, &neg, &huge, &mut out).is_err());
    }
}
