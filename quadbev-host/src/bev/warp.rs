//! The ego-motion warp of the temporal fusion (BEVDet4D): where each cell of the current BEV
//! lies in a previous frame's BEV, as a `grid_sample` grid.
//!
//! Poses are 2D ego poses in a world frame: position `(x, y)` in metres and `yaw` in radians,
//! counter-clockwise (from world x towards world y), so an ego point `p` is at world
//! `R(yaw) p + (x, y)`. The cell centre `c` of the current BEV goes to world with `curr`, back
//! to the previous ego frame with `prev`: `p_prev = R(prev.yaw)^T (R(curr.yaw) c + t_curr -
//! t_prev)`, and is normalized with `align_corners = true` (-1 and +1 are the centres of the
//! first and last cells): `gx = 2 * ((p_prev.x - x_min) / cell - 0.5) / (nx - 1) - 1`, the
//! same for y with `ny`. Sampling the previous BEV `[C][ny][nx]` there with
//! [`crate::float::ops::grid_sample::grid_sample`] (bilinear, zero padding, `align_corners =
//! true`) gives the history in the current frame; cells that were outside the previous grid get
//! 0. The transform is computed in f64 and rounded once to f32.

use crate::bev::grid::BevGrid;
use crate::float::ops::grid_sample::grid_sample;
use crate::Result;

/// A 2D ego pose in the world: position in metres, yaw in radians (counter-clockwise).
#[derive(Clone, Copy, Debug, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct EgoPose {
    /// World x, metres.
    pub x: f32,
    /// World y, metres.
    pub y: f32,
    /// Heading, radians, counter-clockwise from world x.
    pub yaw: f32,
}

impl EgoPose {
    /// Ego-frame point -> world (f64).
    pub fn ego_to_world(&self, p: (f64, f64)) -> (f64, f64) {
        let (s, c) = (self.yaw as f64).sin_cos();
        (
            c * p.0 - s * p.1 + self.x as f64,
            s * p.0 + c * p.1 + self.y as f64,
        )
    }

    /// World point -> ego frame (f64).
    pub fn world_to_ego(&self, p: (f64, f64)) -> (f64, f64) {
        let (s, c) = (self.yaw as f64).sin_cos();
        let (dx, dy) = (p.0 - self.x as f64, p.1 - self.y as f64);
        (c * dx + s * dy, -s * dx + c * dy)
    }
}

/// The sample grid `[ny][nx][2]` of normalized `(x, y)` (align_corners = true) locating each
/// current cell centre in the previous frame's BEV (see the module doc). A grid with a single
/// cell along an axis maps that axis to 0 when the centre coincides, else far outside.
pub fn motion_sample_grid(grid: &BevGrid, prev: &EgoPose, curr: &EgoPose) -> Vec<f32> {
    let (nx, ny) = (grid.nx(), grid.ny());
    let mut out = Vec::with_capacity(nx * ny * 2);
    let cell = grid.cell as f64;
    let norm = |p: f64, lo: f32, n: usize| -> f32 {
        let idx = (p - lo as f64) / cell - 0.5;
        if n > 1 {
            (2.0 * idx / (n - 1) as f64 - 1.0) as f32
        } else if idx.abs() < 1e-9 {
            0.0
        } else {
            // One cell: grid_sample maps any finite value to index 0 with align_corners;
            // place off-centre points out of range instead.
            (idx.signum() * 4.0) as f32
        }
    };
    for iy in 0..ny {
        for ix in 0..nx {
            let c = grid.cell_centre(ix, iy);
            let p = prev.world_to_ego(curr.ego_to_world(c));
            out.push(norm(p.0, grid.x_min, nx));
            out.push(norm(p.1, grid.y_min, ny));
        }
    }
    out
}

/// Warps a previous frame's BEV features `[C][ny][nx]` into the current ego frame: bilinear,
/// zero padding, align_corners = true, over [`motion_sample_grid`]. Equal poses return the
/// features unchanged.
pub fn warp_bev(
    prev_bev: &[f32],
    channels: usize,
    grid: &BevGrid,
    prev: &EgoPose,
    curr: &EgoPose,
) -> Result<Vec<f32>> {
    let (nx, ny) = (grid.nx(), grid.ny());
    let sg = motion_sample_grid(grid, prev, curr);
    grid_sample(prev_bev, channels, ny, nx, &sg, ny, nx, true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadbev_rng::SplitMix64;

    fn square(n: usize, cell: f32) -> BevGrid {
        let half = n as f32 * cell / 2.0;
        BevGrid {
            x_min: -half,
            x_max: half,
            y_min: -half,
            y_max: half,
            z_min: -5.0,
            z_max: 3.0,
            cell,
        }
    }

    fn history(c: usize, n: usize, seed: u64) -> Vec<f32> {
        let mut rng = SplitMix64::new(seed);
        (0..c * n * n).map(|_| rng.range(-1.0, 1.0)).collect()
    }

    fn warp(g: &BevGrid, prev_bev: &[f32], c: usize, prev: EgoPose, curr: EgoPose) -> Vec<f32> {
        warp_bev(prev_bev, c, g, &prev, &curr).unwrap()
    }

    #[test]
    fn identity_motion_is_exact() {
        for (n, cell) in [(128, 0.8), (32, 3.2), (200, 0.5)] {
            let g = square(n, cell);
            let h = history(3, n, 5);
            // Same pose (anywhere in the world, any heading) -> history unchanged.
            let pose = EgoPose {
                x: 123.4,
                y: -56.7,
                yaw: 0.7,
            };
            assert_eq!(warp(&g, &h, 3, pose, pose), h, "n = {n}");
        }
    }

    #[test]
    fn whole_cell_translation_shifts_exactly() {
        let (n, cell, c) = (128, 0.8f32, 2);
        let g = square(n, cell);
        let h = history(c, n, 6);
        // Heading 0: the ego drove 3 cells forward (+x) and 2 cells left (+y). A static
        // thing at previous cell (ix, iy) is now at (ix - 3, iy - 2): current (ix, iy) shows
        // previous (ix + 3, iy + 2), zeros where that is off the grid.
        let prev = EgoPose {
            x: 10.0,
            y: 20.0,
            yaw: 0.0,
        };
        let curr = EgoPose {
            x: 10.0 + 3.0 * cell,
            y: 20.0 + 2.0 * cell,
            yaw: 0.0,
        };
        let out = warp(&g, &h, c, prev, curr);
        for ch in 0..c {
            for iy in 0..n {
                for ix in 0..n {
                    let want = if ix + 3 < n && iy + 2 < n {
                        h[(ch * n + iy + 2) * n + ix + 3]
                    } else {
                        0.0
                    };
                    assert_eq!(out[(ch * n + iy) * n + ix], want, "({ix}, {iy})");
                }
            }
        }
        // The same motion expressed with a rotated world frame (both poses turned by 90
        // degrees, the step turned with them) is the same shift.
        let prev = EgoPose {
            x: 0.0,
            y: 0.0,
            yaw: std::f32::consts::FRAC_PI_2,
        };
        let curr = EgoPose {
            x: -2.0 * cell,
            y: 3.0 * cell,
            yaw: std::f32::consts::FRAC_PI_2,
        };
        assert_eq!(warp(&g, &h, c, prev, curr), out);
    }

    #[test]
    fn ninety_degree_yaw_rotates_exactly() {
        let (n, c) = (64, 2);
        let g = square(n, 0.8);
        let h = history(c, n, 7);
        // The ego turned left by 90 degrees on the spot. Current ego point (x, y) is world
        // R(90)(x, y) = (-y, x), which is the previous ego frame. For the centred square grid,
        // -y at row iy is column n - 1 - iy and x at column ix is row ix:
        // current (ix, iy) = previous (column n - 1 - iy, row ix).
        let prev = EgoPose::default();
        let curr = EgoPose {
            yaw: std::f32::consts::FRAC_PI_2,
            ..prev
        };
        let out = warp(&g, &h, c, prev, curr);
        for ch in 0..c {
            for iy in 0..n {
                for ix in 0..n {
                    let want = h[(ch * n + ix) * n + (n - 1 - iy)];
                    assert_eq!(out[(ch * n + iy) * n + ix], want, "({ix}, {iy})");
                }
            }
        }
        // Direction check with one lit cell: something straight ahead before the left turn
        // (previous +x axis) is on the right afterwards (current -y).
        let mut one = vec![0.0f32; n * n];
        let ahead = (n / 2) * n + (n - 5); // row iy = n/2 (y = +0.4), column near +x edge
        one[ahead] = 1.0;
        let out = warp(&g, &one, 1, prev, curr);
        let at = out.iter().position(|&v| v == 1.0).unwrap();
        let (ix, iy) = (at % n, at / n);
        let (x, y) = g.cell_centre(ix, iy);
        assert!(y < -20.0 && x.abs() < 1.0, "({x}, {y})");
    }

    #[test]
    fn fractional_motion_blends_neighbours() {
        // Half a cell forward: each current cell is the mean of two previous cells.
        let n = 16;
        let g = square(n, 1.0);
        let h = history(1, n, 8);
        let out = warp(
            &g,
            &h,
            1,
            EgoPose::default(),
            EgoPose {
                x: 0.5,
                ..EgoPose::default()
            },
        );
        for iy in 0..n {
            for ix in 0..n - 1 {
                let want = 0.5 * h[iy * n + ix] + 0.5 * h[iy * n + ix + 1];
                assert!(
                    (out[iy * n + ix] - want).abs() < 1e-5,
                    "{ix} {iy} {} {want}",
                    out[iy * n + ix]
                );
            }
            // The last column samples half outside: half of its own value.
            assert!((out[iy * n + n - 1] - 0.5 * h[iy * n + n - 1]).abs() < 1e-5);
        }
    }

    #[test]
    fn warp_follows_the_scene_poses() {
        // A world-fixed smooth field sampled on the BEV of frame 0, warped with the scene's
        // ego poses, matches the field sampled on the BEV of frame 1 (where it was visible in
        // frame 0), up to bilinear interpolation error; the reversed motion does not.
        use crate::scene::{Scene, SceneConfig};
        let field =
            |x: f64, y: f64| ((0.25 * x + 0.1 * y).sin() + (0.15 * y - 0.05 * x).cos()) as f32;
        let g = BevGrid::paper();
        let n = g.nx();
        for seed in [1, 2, 3] {
            let scene = Scene::generate(seed, &SceneConfig::default());
            let (p0, p1) = (scene.poses[0], scene.poses[3]);
            let sample = |pose: &EgoPose| -> Vec<f32> {
                let mut v = Vec::with_capacity(n * n);
                for iy in 0..n {
                    for ix in 0..n {
                        let w = pose.ego_to_world(g.cell_centre(ix, iy));
                        v.push(field(w.0, w.1));
                    }
                }
                v
            };
            let (h0, h1) = (sample(&p0), sample(&p1));
            let sg = motion_sample_grid(&g, &p0, &p1);
            let warped = grid_sample(&h0, 1, n, n, &sg, n, n, true).unwrap();
            let rev = warp(&g, &h0, 1, p1, p0);
            let inner = 1.0 - 2.0 / (n - 1) as f32;
            let (mut max_err, mut rev_err, mut count) = (0.0f32, 0.0f32, 0);
            for k in 0..n * n {
                if sg[2 * k].abs() < inner && sg[2 * k + 1].abs() < inner {
                    max_err = max_err.max((warped[k] - h1[k]).abs());
                    rev_err = rev_err.max((rev[k] - h1[k]).abs());
                    count += 1;
                }
            }
            assert!(count > n * n * 8 / 10, "{count}");
            assert!(max_err < 0.03, "seed {seed}: {max_err}");
            assert!(rev_err > 0.3, "seed {seed}: {rev_err}");
        }
    }
}
