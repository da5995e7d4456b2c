//! f32 BEV pooling over the index tables (BEVPoolV2): no frustum tensor, each cell written once.

use crate::bev::tables::PoolTables;
use crate::{Error, Result};

/// Pools context features into the BEV grid.
///
/// `depth` is the depth distribution `[N][D][H][W]`, `feat` the context features
/// `[N][C][H][W]` with `C = channels`; the result is `[C][ny][nx]`. For every interval and
/// channel `c` it sums `depth[ranks_depth[k]] * feat[n][c][pixel]` over the run in table order
/// (starting from 0.0, one f32 multiply and one f32 add per term), and writes the cell once.
/// Cells that no interval covers are 0. The tables are validated first
/// ([`PoolTables::validate`]), so inconsistent tables are an error, never an out-of-range read.
pub fn bev_pool(
    tables: &PoolTables,
    depth: &[f32],
    feat: &[f32],
    channels: usize,
) -> Result<Vec<f32>> {
    tables.validate()?;
    let hw = tables.feat_h * tables.feat_w;
    let n = tables.cameras;
    let want_depth = n * tables.depth_bins * hw;
    let want_feat = n
        .checked_mul(channels)
        .and_then(|v| v.checked_mul(hw))
        .ok_or_else(|| Error::invalid("bev_pool: feature size overflows"))?;
    if depth.len() != want_depth {
        return Err(Error::invalid(format!(
            "bev_pool: depth has {} values, want N x D x H x W = {want_depth}",
            depth.len()
        )));
    }
    if feat.len() != want_feat {
        return Err(Error::invalid(format!(
            "bev_pool: features have {} values, want N x C x H x W = {want_feat}",
            feat.len()
        )));
    }
    let cells = tables.nx * tables.ny;
    let out_len = channels
        .checked_mul(cells)
        .ok_or_else(|| Error::invalid("bev_pool: output size overflows"))?;
    let mut out = vec![0.0f32; out_len];
    let mut acc = vec![0.0f32; channels];
    let chw = channels * hw;
    for iv in &tables.intervals {
        acc.iter_mut().for_each(|a| *a = 0.0);
        let (s, e) = (iv.start as usize, iv.start as usize + iv.len as usize);
        // validate() guarantees s..e is in range and every index is below its bound.
        for k in s..e {
            let dv = depth[tables.ranks_depth[k] as usize];
            let rf = tables.ranks_feat[k] as usize;
            let base = (rf / hw) * chw + rf % hw;
            for (c, a) in acc.iter_mut().enumerate() {
                *a += dv * feat[base + c * hw];
            }
        }
        let cell = iv.cell as usize;
        for (c, a) in acc.iter().enumerate() {
            out[c * cells + cell] = *a;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bev::grid::{BevGrid, DepthBins};
    use crate::bev::tables::{build_pool_tables, frustum_points};
    use crate::bev::test_util::random_rig;
    use crate::rig::Rig;
    use quadbev_rng::SplitMix64;

    /// The naive Lift-Splat: materialize every frustum point, find its cell with its own
    /// floor arithmetic, scatter-add `depth * feat` into the cell.
    #[allow(clippy::too_many_arguments)]
    fn naive_scatter(
        rig: &Rig,
        bins: &DepthBins,
        g: &BevGrid,
        fh: usize,
        fw: usize,
        depth: &[f32],
        feat: &[f32],
        c: usize,
    ) -> (Vec<f32>, Vec<bool>) {
        let pts = frustum_points(rig, bins, fh, fw).unwrap();
        let (nx, ny) = (g.nx(), g.ny());
        let d = bins.count();
        let mut out = vec![0.0f32; c * nx * ny];
        let mut hit = vec![false; nx * ny];
        for (i, p) in pts.iter().enumerate() {
            let tx = ((p[0] - g.x_min) / g.cell).floor();
            let ty = ((p[1] - g.y_min) / g.cell).floor();
            let tz = ((p[2] - g.z_min) / (g.z_max - g.z_min)).floor();
            if tx < 0.0 || ty < 0.0 || tz != 0.0 || tx >= nx as f32 || ty >= ny as f32 {
                continue;
            }
            let cell = ty as usize * nx + tx as usize;
            hit[cell] = true;
            let n = i / (d * fh * fw);
            let pix = i % (fh * fw);
            for ch in 0..c {
                out[ch * nx * ny + cell] += depth[i] * feat[(n * c + ch) * fh * fw + pix];
            }
        }
        (out, hit)
    }

    fn check_against_naive(rig: &Rig, bins: &DepthBins, g: &BevGrid, seed: u64) {
        let (fh, fw) = (
            rig.transform.out_h as usize / 16,
            rig.transform.out_w as usize / 16,
        );
        let c = 5;
        let n = rig.cameras.len();
        let d = bins.count();
        let mut rng = SplitMix64::new(seed);
        let depth: Vec<f32> = (0..n * d * fh * fw).map(|_| rng.next_f32()).collect();
        let feat: Vec<f32> = (0..n * c * fh * fw).map(|_| rng.range(-1.0, 1.0)).collect();
        let t = build_pool_tables(rig, bins, g, fh, fw).unwrap();
        let got = bev_pool(&t, &depth, &feat, c).unwrap();
        let (want, hit) = naive_scatter(rig, bins, g, fh, fw, &depth, &feat, c);
        // Same cells: the intervals are exactly the cells the scatter touches.
        let covered: Vec<usize> = t.intervals.iter().map(|i| i.cell as usize).collect();
        let touched: Vec<usize> = (0..hit.len()).filter(|&i| hit[i]).collect();
        assert_eq!(covered, touched);
        assert!(!covered.is_empty());
        // Equal sums to f32 rounding. (The stable sort keeps each cell's terms in the
        // scatter's order, so in practice they are bit-identical.)
        let mut max_rel = 0.0f32;
        for (a, b) in got.iter().zip(&want) {
            let tol = 1e-5 * b.abs().max(1.0);
            assert!((a - b).abs() <= tol, "{a} vs {b}");
            max_rel = max_rel.max((a - b).abs() / b.abs().max(1.0));
        }
        assert_eq!(got.len(), want.len());
        assert_eq!(max_rel, 0.0, "expected identical summation order");
    }

    #[test]
    fn pooling_equals_naive_scatter_default_rig() {
        let bins = DepthBins {
            min: 1.0,
            max: 60.0,
            step: 0.5,
        };
        check_against_naive(&Rig::nuscenes_like(704, 256), &bins, &BevGrid::paper(), 1);
        let tiny_bins = DepthBins {
            min: 1.0,
            max: 60.0,
            step: 3.7,
        };
        let tiny_grid = BevGrid {
            cell: 3.2,
            ..BevGrid::paper()
        };
        check_against_naive(&Rig::nuscenes_like(176, 64), &tiny_bins, &tiny_grid, 2);
    }

    #[test]
    fn pooling_equals_naive_scatter_random_rigs() {
        let mut rng = SplitMix64::new(99);
        for seed in 0..3 {
            let rig = random_rig(&mut rng);
            let bins = DepthBins {
                min: rng.range(0.5, 2.0),
                max: rng.range(30.0, 60.0),
                step: rng.range(0.5, 2.0),
            };
            let cell = rng.range(0.5, 1.5);
            let nx = rng.range_usize(40, 90) as f32;
            let ny = rng.range_usize(40, 90) as f32;
            let x_min = rng.range(-40.0, -20.0);
            let y_min = rng.range(-40.0, -20.0);
            let g = BevGrid {
                x_min,
                x_max: x_min + nx * cell,
                y_min,
                y_max: y_min + ny * cell,
                z_min: rng.range(-4.0, -1.0),
                z_max: rng.range(1.0, 4.0),
                cell,
            };
            check_against_naive(&rig, &bins, &g, seed);
        }
    }

    #[test]
    fn wrong_sizes_are_errors() {
        let rig = Rig::nuscenes_like(176, 64);
        let bins = DepthBins {
            min: 1.0,
            max: 60.0,
            step: 3.7,
        };
        let t = build_pool_tables(&rig, &bins, &BevGrid::paper(), 4, 11).unwrap();
        let depth = vec![0.0; 6 * 16 * 44];
        let feat = vec![0.0; 6 * 3 * 44];
        assert!(bev_pool(&t, &depth, &feat, 3).is_ok());
        assert!(bev_pool(&t, &depth[1..], &feat, 3).is_err());
        assert!(bev_pool(&t, &depth, &feat, 4).is_err());
        let mut bad = t.clone();
        bad.ranks_feat[0] = 6 * 44;
        assert!(bev_pool(&bad, &depth, &feat, 3).is_err());
    }

    #[test]
    fn uncovered_cells_are_zero_and_one_hot_depth_selects_a_bin() {
        // With all features 1 and a one-hot depth on bin d, a cell's value is the number of
        // points of bin d in it.
        let rig = Rig::nuscenes_like(176, 64);
        let bins = DepthBins {
            min: 1.0,
            max: 60.0,
            step: 3.7,
        };
        let g = BevGrid::paper();
        let t = build_pool_tables(&rig, &bins, &g, 4, 11).unwrap();
        let (d, hw) = (bins.count(), 44);
        let bin = 3;
        let mut depth = vec![0.0f32; 6 * d * hw];
        for n in 0..6 {
            for p in 0..hw {
                depth[(n * d + bin) * hw + p] = 1.0;
            }
        }
        let feat = vec![1.0f32; 6 * hw];
        let out = bev_pool(&t, &depth, &feat, 1).unwrap();
        let mut want = vec![0.0f32; 128 * 128];
        for k in 0..t.kept_points() {
            if (t.ranks_depth[k] as usize / hw) % d == bin {
                want[t.ranks_bev[k] as usize] += 1.0;
            }
        }
        assert_eq!(out, want);
        assert!(out.iter().filter(|&&v| v == 0.0).count() > 128 * 128 / 2);
        assert_eq!(
            out.iter().sum::<f32>(),
            6.0 * 44.0 - dropped_of_bin(&t, bin, d, hw)
        );
    }

    fn dropped_of_bin(t: &PoolTables, bin: usize, d: usize, hw: usize) -> f32 {
        let kept = (0..t.kept_points())
            .filter(|&k| (t.ranks_depth[k] as usize / hw) % d == bin)
            .count();
        (6 * hw - kept) as f32
    }
}
