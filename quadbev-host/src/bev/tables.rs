//! The BEVPoolV2 index tables (DESIGN.md section 4), built once on the host from the rig.
//!
//! Frustum points are enumerated in the order camera `n`, depth bin `d`, feature row `h`,
//! feature column `w`. Point `(n, d, h, w)` sits at the centre of feature pixel `(h, w)` of the
//! stride-`s` feature map, i.e. at network-input pixel `((w + 0.5) s_x, (h + 0.5) s_y)` with
//! `s_x = out_w / feat_w`, `s_y = out_h / feat_h` (continuous pixel convention of
//! [`crate::rig`]; BEVDet instead spreads `linspace(0, W_in - 1, W_feat)`, which is not centred
//! and puts the last column on the image edge: [`Sampling::Linspace`], chosen with the config's
//! `pool_convention = "bevdet"` together with [`CellRule::TruncateTowardZero`]). That pixel is undone through the image transform
//! to sensor pixels, through the intrinsics to a ray, lifted to camera depth
//! [`DepthBins::depth`]`(d)` (the bin start, see [`super::grid`]), and moved to the ego frame.
//! Cells: [`BevGrid::cell_of`] with [`CellRule::Floor`] by default.
//!
//! Kept points are stably sorted by `ranks_bev` (a counting sort: within a cell the enumeration
//! order is kept), so the tables are fully deterministic, and a naive scatter in enumeration
//! order adds each cell's terms in the same order as the interval loop.
//!
//! Compact widths: each array is stored as u16 when every value its range allows fits (ranks_bev
//! and the interval cells: `nx * ny <= 65536`; ranks_feat: `N * H * W <= 65536`; ranks_depth:
//! `N * D * H * W <= 65536`; interval starts: kept points `<= 65536`; interval lengths: the
//! longest run `<= 65535`), else u32. At paper size (6 x 118 x 16 x 44, 128 x 128) that is
//! ranks_bev < 16,384 and ranks_feat < 4,224 in u16, ranks_depth < 498,432 in u32.

use serde::Serialize;

use crate::bev::grid::{BevGrid, CellRule, DepthBins};
use crate::rig::Rig;
use crate::{Error, Result};

/// A run of equal `ranks_bev`: points `start .. start + len` all pool into cell `cell`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Interval {
    /// First point of the run (index into the rank arrays).
    pub start: u32,
    /// Number of points in the run (>= 1).
    pub len: u32,
    /// BEV cell `y * nx + x`.
    pub cell: u32,
}

/// The pooling tables: for every kept frustum point its depth-probability index, its feature
/// pixel and its BEV cell, sorted by cell, and the runs of equal cells. The default is the
/// empty tables (no points), which a graph without a BEV pool runs with.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PoolTables {
    /// Number of cameras N.
    pub cameras: usize,
    /// Number of depth bins D.
    pub depth_bins: usize,
    /// Feature map height H.
    pub feat_h: usize,
    /// Feature map width W.
    pub feat_w: usize,
    /// BEV grid width (x cells).
    pub nx: usize,
    /// BEV grid height (y cells).
    pub ny: usize,
    /// Index into the depth distribution `[N][D][H][W]`.
    pub ranks_depth: Vec<u32>,
    /// Feature pixel `n * H * W + h * W + w`.
    pub ranks_feat: Vec<u32>,
    /// BEV cell `y * nx + x`, sorted ascending.
    pub ranks_bev: Vec<u32>,
    /// Runs of equal `ranks_bev`, in order, covering all kept points.
    pub intervals: Vec<Interval>,
}

/// Bytes per entry of each table array in the compact form (2 = u16, 4 = u32).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct IndexWidths {
    /// `ranks_depth` entry width.
    pub ranks_depth: usize,
    /// `ranks_feat` entry width.
    pub ranks_feat: usize,
    /// `ranks_bev` entry width.
    pub ranks_bev: usize,
    /// `Interval::start` width.
    pub interval_start: usize,
    /// `Interval::len` width.
    pub interval_len: usize,
    /// `Interval::cell` width.
    pub interval_cell: usize,
}

/// Table statistics, as `quadbev info` prints them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct TableStats {
    /// Frustum points `N * D * H * W`.
    pub frustum_points: usize,
    /// Points inside the grid.
    pub kept_points: usize,
    /// Intervals (= BEV cells that receive at least one point).
    pub intervals: usize,
    /// BEV cells `nx * ny`.
    pub cells: usize,
    /// Longest interval.
    pub max_interval_len: usize,
    /// Compact entry widths.
    pub widths: IndexWidths,
    /// Bytes of the compact tables (three rank arrays and the intervals).
    pub compact_bytes: usize,
    /// Bytes with every entry as u32.
    pub u32_bytes: usize,
}

/// The width (2 or 4 bytes) for values in `0 ..= max_value`.
fn width_for(max_value: u64) -> usize {
    if max_value <= u16::MAX as u64 {
        2
    } else {
        4
    }
}

fn checked_product(dims: &[usize], what: &str) -> Result<usize> {
    dims.iter()
        .try_fold(1usize, |a, &b| a.checked_mul(b))
        .filter(|&p| p <= u32::MAX as usize)
        .ok_or_else(|| Error::invalid(format!("{what} {dims:?} does not fit u32 indices")))
}

/// Where a feature pixel's frustum points sit in the network input.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Sampling {
    /// At the pixel centre, `(w + 0.5) s_x` (the module doc).
    #[default]
    Centres,
    /// BEVDet's `linspace(0, W_in - 1, W_feat)`: `w (W_in - 1) / (W_feat - 1)` (0 for one
    /// column), likewise for rows.
    Linspace,
}

/// The frustum points in the ego frame, `[N][D][H][W]` flattened in that order (see the module
/// doc for where each point lies).
pub fn frustum_points(
    rig: &Rig,
    depth: &DepthBins,
    feat_h: usize,
    feat_w: usize,
) -> Result<Vec<[f32; 3]>> {
    frustum_points_with(rig, depth, feat_h, feat_w, Sampling::Centres)
}

/// [`frustum_points`] with the points placed by `sampling`.
pub fn frustum_points_with(
    rig: &Rig,
    depth: &DepthBins,
    feat_h: usize,
    feat_w: usize,
    sampling: Sampling,
) -> Result<Vec<[f32; 3]>> {
    rig.validate()?;
    depth.validate()?;
    let t = &rig.transform;
    if feat_h == 0 || feat_w == 0 {
        return Err(Error::invalid(format!(
            "feature map {feat_h}x{feat_w} must be non-empty"
        )));
    }
    if !(t.out_w as usize).is_multiple_of(feat_w) || !(t.out_h as usize).is_multiple_of(feat_h) {
        return Err(Error::invalid(format!(
            "feature map {feat_h}x{feat_w} does not divide the input {}x{} into a whole stride",
            t.out_h, t.out_w
        )));
    }
    let d_count = depth.count();
    let total = checked_product(
        &[rig.cameras.len(), d_count, feat_h, feat_w],
        "frustum N x D x H x W",
    )?;
    let place = |k: usize, feat: usize, input: u32| -> f64 {
        match sampling {
            Sampling::Centres => (k as f64 + 0.5) * input as f64 / feat as f64,
            Sampling::Linspace if feat > 1 => k as f64 * (input as f64 - 1.0) / (feat - 1) as f64,
            Sampling::Linspace => 0.0,
        }
    };
    let mut pts = Vec::with_capacity(total);
    for cam in &rig.cameras {
        for d in 0..d_count {
            let z = depth.depth(d) as f64;
            for h in 0..feat_h {
                let v_in = place(h, feat_h, t.out_h);
                let v_s = (v_in + t.crop_y as f64) / t.resize as f64;
                let yc = (v_s - cam.cy as f64) / cam.fy as f64 * z;
                for w in 0..feat_w {
                    let u_in = place(w, feat_w, t.out_w);
                    let u_s = (u_in + t.crop_x as f64) / t.resize as f64;
                    let xc = (u_s - cam.cx as f64) / cam.fx as f64 * z;
                    let pc = [xc, yc, z];
                    let mut p = [0.0f32; 3];
                    for (i, pi) in p.iter_mut().enumerate() {
                        let r = &cam.rotation[i];
                        *pi = (r[0] as f64 * pc[0]
                            + r[1] as f64 * pc[1]
                            + r[2] as f64 * pc[2]
                            + cam.translation[i] as f64) as f32;
                    }
                    pts.push(p);
                }
            }
        }
    }
    Ok(pts)
}

/// Builds the tables with the default [`CellRule::Floor`].
pub fn build_pool_tables(
    rig: &Rig,
    depth: &DepthBins,
    grid: &BevGrid,
    feat_h: usize,
    feat_w: usize,
) -> Result<PoolTables> {
    build_pool_tables_with(rig, depth, grid, feat_h, feat_w, CellRule::Floor)
}

/// Builds the tables with an explicit cell rule (BEVDet's truncation is available for
/// comparison).
pub fn build_pool_tables_with(
    rig: &Rig,
    depth: &DepthBins,
    grid: &BevGrid,
    feat_h: usize,
    feat_w: usize,
    rule: CellRule,
) -> Result<PoolTables> {
    build_pool_tables_sampled(rig, depth, grid, [feat_h, feat_w], Sampling::Centres, rule)
}

/// Builds the tables with the points placed by `sampling` and the cells picked by `rule`.
pub fn build_pool_tables_sampled(
    rig: &Rig,
    depth: &DepthBins,
    grid: &BevGrid,
    [feat_h, feat_w]: [usize; 2],
    sampling: Sampling,
    rule: CellRule,
) -> Result<PoolTables> {
    grid.validate()?;
    let pts = frustum_points_with(rig, depth, feat_h, feat_w, sampling)?;
    let (nx, ny) = (grid.nx(), grid.ny());
    let cells = checked_product(&[nx, ny], "BEV grid nx x ny")?;
    let n_cams = rig.cameras.len();
    let d_count = depth.count();
    let hw = feat_h * feat_w;
    let dhw = d_count * hw;
    checked_product(&[n_cams, hw], "feature pixels N x H x W")?;

    // Pass 1: the cell of each point (u32::MAX = dropped) and the count per cell.
    let mut cell_of = vec![u32::MAX; pts.len()];
    let mut counts = vec![0u32; cells];
    for (i, p) in pts.iter().enumerate() {
        if let Some((ix, iy)) = grid.cell_of(*p, rule) {
            let c = iy * nx + ix;
            cell_of[i] = c as u32;
            counts[c] += 1;
        }
    }
    // Pass 2: counting sort (stable: points keep their enumeration order within a cell).
    let mut offsets = vec![0u32; cells];
    let mut kept = 0u32;
    for (c, &n) in counts.iter().enumerate() {
        offsets[c] = kept;
        kept += n;
    }
    let kept = kept as usize;
    let mut ranks_depth = vec![0u32; kept];
    let mut ranks_feat = vec![0u32; kept];
    let mut ranks_bev = vec![0u32; kept];
    for (i, &c) in cell_of.iter().enumerate() {
        if c == u32::MAX {
            continue;
        }
        let slot = &mut offsets[c as usize];
        let k = *slot as usize;
        *slot += 1;
        let n = i / dhw;
        let pix = i % hw;
        ranks_depth[k] = i as u32;
        ranks_feat[k] = (n * hw + pix) as u32;
        ranks_bev[k] = c;
    }
    PoolTables::from_ranks(
        [n_cams, d_count, feat_h, feat_w],
        [nx, ny],
        ranks_depth,
        ranks_feat,
        ranks_bev,
    )
}

impl PoolTables {
    /// The tables of the rank arrays for a depth of `[cameras, depth_bins, feat_h, feat_w]`
    /// and a BEV grid of `[nx, ny]`: the intervals are the runs of equal `ranks_bev`, and
    /// every invariant is checked ([`PoolTables::validate`]).
    pub fn from_ranks(
        [cameras, depth_bins, feat_h, feat_w]: [usize; 4],
        [nx, ny]: [usize; 2],
        ranks_depth: Vec<u32>,
        ranks_feat: Vec<u32>,
        ranks_bev: Vec<u32>,
    ) -> Result<Self> {
        let mut intervals: Vec<Interval> = Vec::new();
        for (k, &cell) in ranks_bev.iter().enumerate() {
            match intervals.last_mut() {
                Some(iv) if iv.cell == cell => iv.len += 1,
                _ => intervals.push(Interval {
                    start: k as u32,
                    len: 1,
                    cell,
                }),
            }
        }
        let tables = PoolTables {
            cameras,
            depth_bins,
            feat_h,
            feat_w,
            nx,
            ny,
            ranks_depth,
            ranks_feat,
            ranks_bev,
            intervals,
        };
        tables.validate()?;
        Ok(tables)
    }

    /// Number of kept points.
    pub fn kept_points(&self) -> usize {
        self.ranks_bev.len()
    }

    /// Checks every invariant: equal array lengths; each index below its range (so it fits its
    /// compact width); `ranks_feat` is the pixel of `ranks_depth`; `ranks_bev` sorted; the
    /// intervals cover the points `0 .. kept` in order without gaps or overlaps, each non-empty,
    /// with strictly increasing cells equal to the `ranks_bev` of their run.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::invalid(format!("pool tables: {m}")));
        let kept = self.ranks_bev.len();
        if self.ranks_depth.len() != kept || self.ranks_feat.len() != kept {
            return bad(format!(
                "rank arrays differ in length ({}, {}, {})",
                self.ranks_depth.len(),
                self.ranks_feat.len(),
                kept
            ));
        }
        let hw = checked_product(&[self.feat_h, self.feat_w], "feature map")?;
        let depth_range = checked_product(
            &[self.cameras, self.depth_bins, self.feat_h, self.feat_w],
            "depth",
        )?;
        let cells = checked_product(&[self.nx, self.ny], "grid")?;
        let dhw = self.depth_bins * hw;
        for k in 0..kept {
            let (rd, rf, rb) = (
                self.ranks_depth[k] as usize,
                self.ranks_feat[k] as usize,
                self.ranks_bev[k] as usize,
            );
            if rd >= depth_range || rb >= cells {
                return bad(format!("point {k}: index out of range"));
            }
            if rf != (rd / dhw) * hw + rd % hw {
                return bad(format!(
                    "point {k}: ranks_feat {rf} is not the pixel of {rd}"
                ));
            }
            if k > 0 && self.ranks_bev[k - 1] > self.ranks_bev[k] {
                return bad(format!("ranks_bev not sorted at {k}"));
            }
        }
        let mut next = 0usize;
        let mut prev_cell: Option<u32> = None;
        for (j, iv) in self.intervals.iter().enumerate() {
            let (s, l) = (iv.start as usize, iv.len as usize);
            if s != next || l == 0 || s + l > kept {
                return bad(format!("interval {j} ({s}, {l}) leaves a gap or overlaps"));
            }
            if prev_cell.is_some_and(|p| p >= iv.cell) {
                return bad(format!("interval {j}: cells not strictly increasing"));
            }
            if self.ranks_bev[s..s + l].iter().any(|&b| b != iv.cell) {
                return bad(format!("interval {j}: run is not all cell {}", iv.cell));
            }
            prev_cell = Some(iv.cell);
            next = s + l;
        }
        if next != kept {
            return bad(format!("intervals cover {next} of {kept} points"));
        }
        Ok(())
    }

    /// The compact entry width of each array (see the module doc).
    pub fn widths(&self) -> IndexWidths {
        let depth_range = (self.cameras * self.depth_bins * self.feat_h * self.feat_w) as u64;
        let feat_range = (self.cameras * self.feat_h * self.feat_w) as u64;
        let cells = (self.nx * self.ny) as u64;
        let max_len = self.intervals.iter().map(|i| i.len).max().unwrap_or(0) as u64;
        IndexWidths {
            ranks_depth: width_for(depth_range.saturating_sub(1)),
            ranks_feat: width_for(feat_range.saturating_sub(1)),
            ranks_bev: width_for(cells.saturating_sub(1)),
            interval_start: width_for((self.kept_points() as u64).saturating_sub(1)),
            interval_len: width_for(max_len),
            interval_cell: width_for(cells.saturating_sub(1)),
        }
    }

    /// Bytes of the compact tables.
    pub fn compact_bytes(&self) -> usize {
        let w = self.widths();
        self.kept_points() * (w.ranks_depth + w.ranks_feat + w.ranks_bev)
            + self.intervals.len() * (w.interval_start + w.interval_len + w.interval_cell)
    }

    /// Statistics for reports.
    pub fn stats(&self) -> TableStats {
        TableStats {
            frustum_points: self.cameras * self.depth_bins * self.feat_h * self.feat_w,
            kept_points: self.kept_points(),
            intervals: self.intervals.len(),
            cells: self.nx * self.ny,
            max_interval_len: self.intervals.iter().map(|i| i.len).max().unwrap_or(0) as usize,
            widths: self.widths(),
            compact_bytes: self.compact_bytes(),
            u32_bytes: 4 * (3 * self.kept_points() + 3 * self.intervals.len()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bev::test_util::random_rig;
    use crate::rig::Camera;
    use quadbev_rng::SplitMix64 as SplitMix;

    fn paper_depth() -> DepthBins {
        DepthBins {
            min: 1.0,
            max: 60.0,
            step: 0.5,
        }
    }

    /// One level camera at (0, 0, 1.5) looking along +x, 48x48 sensor = input, f = 10 px,
    /// a 3x3 feature map (stride 16), depths 2, 4, 6, 8, grid x [0, 16) y [-8, 8) at 1 m,
    /// z [1, 2) so only the middle feature row (at the camera's height) is kept.
    fn hand_case() -> (Rig, DepthBins, BevGrid) {
        let rig = Rig {
            cameras: vec![Camera::level(
                "F",
                10.0,
                10.0,
                24.0,
                24.0,
                0.0,
                [0.0, 0.0, 1.5],
            )],
            transform: crate::rig::ImageTransform {
                sensor_w: 48,
                sensor_h: 48,
                resize: 1.0,
                crop_x: 0,
                crop_y: 0,
                out_w: 48,
                out_h: 48,
            },
        };
        let depth = DepthBins {
            min: 2.0,
            max: 10.0,
            step: 2.0,
        };
        let grid = BevGrid {
            x_min: 0.0,
            x_max: 16.0,
            y_min: -8.0,
            y_max: 8.0,
            z_min: 1.0,
            z_max: 2.0,
            cell: 1.0,
        };
        (rig, depth, grid)
    }

    #[test]
    fn bevdet_linspace_puts_the_outer_columns_on_the_image_edges() {
        // The hand case's 48 x 48 input at 3 x 3 features: BEVDet's columns are at u = 0, 23.5
        // and 47 (linspace(0, 47, 3)), the centres' at 8, 24 and 40; fx = 10, cx = 24.
        let (rig, depth, _) = hand_case();
        let lin = frustum_points_with(&rig, &depth, 3, 3, Sampling::Linspace).unwrap();
        let cen = frustum_points_with(&rig, &depth, 3, 3, Sampling::Centres).unwrap();
        assert_eq!(cen, frustum_points(&rig, &depth, 3, 3).unwrap());
        // d = 2 m, row 1 (v = 23.5 for linspace, 24 for centres), columns 0 and 2: ego y is
        // -(u - cx) / fx * d.
        for (w, u) in [(0usize, 0.0f32), (2, 47.0)] {
            let p = lin[3 + w];
            assert!(
                (p[1] - (-(u - 24.0) / 10.0 * 2.0)).abs() < 1e-5,
                "{w}: {p:?}"
            );
        }
        assert!((cen[3][1] - 3.2).abs() < 1e-6);
        // One column: at u = 0.
        let one = frustum_points_with(&rig, &depth, 1, 1, Sampling::Linspace).unwrap();
        assert!((one[0][1] - 4.8).abs() < 1e-5, "{:?}", one[0]);
    }

    #[test]
    fn hand_checked_single_forward_camera() {
        let (rig, depth, grid) = hand_case();
        let pts = frustum_points(&rig, &depth, 3, 3).unwrap();
        // The centre feature pixel (h 1, w 1) is at input (24, 24) = the principal point: it
        // lies on the ego x axis at the bin's depth, at the camera's height.
        for k in 0..4 {
            assert_eq!(pts[k * 9 + 4], [2.0 * (k + 1) as f32, 0.0, 1.5]);
        }
        // Column 0 (u = 8) is 1.6 d to the left (ego +y); row 0 is 1.6 d higher.
        let p = pts[3]; // d 2, h 1, w 0
        assert!((p[1] - 3.2).abs() < 1e-6 && p[0] == 2.0);
        let t = build_pool_tables(&rig, &depth, &grid, 3, 3).unwrap();
        // Worked by hand: (cell = iy * 16 + ix, ranks_depth = k * 9 + h * 3 + w, ranks_feat).
        // d=2: w0 -> (11, 2) = 178, w1 -> (8, 2) = 130, w2 -> (4, 2) = 66;
        // d=4: w0 -> (14, 4) = 228, w1 -> 132, w2 -> (1, 4) = 20; d=6, 8: only w1 (134, 136),
        // the side points at |y| = 9.6, 12.8 are outside.
        let want = [
            (20, 14, 5),
            (66, 5, 5),
            (130, 4, 4),
            (132, 13, 4),
            (134, 22, 4),
            (136, 31, 4),
            (178, 3, 3),
            (228, 12, 3),
        ];
        assert_eq!(t.kept_points(), want.len());
        for (k, &(b, d, f)) in want.iter().enumerate() {
            assert_eq!(
                (t.ranks_bev[k], t.ranks_depth[k], t.ranks_feat[k]),
                (b, d, f),
                "{k}"
            );
        }
        assert_eq!(t.intervals.len(), 8);
        assert!(t.intervals.iter().all(|i| i.len == 1));
    }

    #[test]
    fn frustum_points_project_back_to_their_pixels_and_depths() {
        let mut rng = SplitMix::new(7);
        for rig in [Rig::nuscenes_like(704, 256), random_rig(&mut rng)] {
            let (fh, fw) = (
                rig.transform.out_h as usize / 16,
                rig.transform.out_w as usize / 16,
            );
            let depth = paper_depth();
            let pts = frustum_points(&rig, &depth, fh, fw).unwrap();
            let dn = depth.count();
            for (i, p) in pts.iter().enumerate().step_by(37) {
                let (n, d, h, w) = (i / (dn * fh * fw), i / (fh * fw) % dn, i / fw % fh, i % fw);
                let (u, v, z) = rig.cameras[n].project(*p).unwrap();
                let (ui, vi) = rig.transform.sensor_to_input(u, v);
                assert!((ui - (w as f32 + 0.5) * 16.0).abs() < 2e-2, "{ui} {w}");
                assert!((vi - (h as f32 + 0.5) * 16.0).abs() < 2e-2, "{vi} {h}");
                assert!((z - depth.depth(d)).abs() < 1e-3 * z);
            }
        }
    }

    #[test]
    fn invariants_hold_and_are_checked() {
        let mut rng = SplitMix::new(11);
        let grid = BevGrid::paper();
        for rig in [Rig::nuscenes_like(704, 256), random_rig(&mut rng)] {
            let (fh, fw) = (
                rig.transform.out_h as usize / 16,
                rig.transform.out_w as usize / 16,
            );
            let t = build_pool_tables(&rig, &paper_depth(), &grid, fh, fw).unwrap();
            t.validate().unwrap();
            assert!(t.kept_points() > 0);
            // Spot-check the documented invariants directly too.
            assert!(t.ranks_bev.windows(2).all(|w| w[0] <= w[1]));
            let covered: u32 = t.intervals.iter().map(|i| i.len).sum();
            assert_eq!(covered as usize, t.kept_points());
            // Corruptions are caught.
            let mut c = t.clone();
            let last = c.kept_points() - 1;
            c.ranks_bev.swap(0, last);
            assert!(c.validate().is_err());
            let mut c = t.clone();
            c.intervals[0].len += 1;
            assert!(c.validate().is_err());
            let mut c = t.clone();
            c.ranks_depth[3] = (6 * 118 * fh * fw) as u32;
            assert!(c.validate().is_err());
            let mut c = t.clone();
            c.intervals.pop();
            assert!(c.validate().is_err());
        }
    }

    #[test]
    fn paper_size_fits_documented_widths() {
        let rig = Rig::nuscenes_like(704, 256);
        let start = std::time::Instant::now();
        let t = build_pool_tables(&rig, &paper_depth(), &BevGrid::paper(), 16, 44).unwrap();
        let took = start.elapsed();
        let s = t.stats();
        eprintln!("paper tables: {s:?}, built in {took:?}");
        assert_eq!(s.frustum_points, 498_432);
        assert!(s.kept_points <= 498_432);
        assert!(t.ranks_bev.iter().all(|&b| b < 16_384));
        assert!(t.ranks_feat.iter().all(|&f| f < 4_224));
        assert_eq!(
            s.widths,
            IndexWidths {
                ranks_depth: 4,
                ranks_feat: 2,
                ranks_bev: 2,
                interval_start: 4,
                interval_len: 2,
                interval_cell: 2,
            }
        );
        assert_eq!(s.compact_bytes, s.kept_points * 8 + s.intervals * 8);
        assert!(s.intervals <= 16_384);
    }

    #[test]
    fn tiny_size_statistics() {
        let rig = Rig::nuscenes_like(176, 64);
        let depth = DepthBins {
            min: 1.0,
            max: 60.0,
            step: 3.7,
        };
        let grid = BevGrid {
            x_min: -51.2,
            x_max: 51.2,
            y_min: -51.2,
            y_max: 51.2,
            z_min: -5.0,
            z_max: 3.0,
            cell: 3.2,
        };
        let start = std::time::Instant::now();
        let t = build_pool_tables(&rig, &depth, &grid, 4, 11).unwrap();
        let took = start.elapsed();
        let s = t.stats();
        eprintln!("tiny tables: {s:?}, built in {took:?}");
        assert_eq!(s.frustum_points, 6 * 16 * 4 * 11);
        assert_eq!((t.nx, t.ny), (32, 32));
        // Everything fits u16 at this size.
        assert_eq!(s.compact_bytes, 6 * s.kept_points + 6 * s.intervals);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let rig = Rig::nuscenes_like(704, 256);
        let g = BevGrid::paper();
        let d = paper_depth();
        assert!(build_pool_tables(&rig, &d, &g, 0, 44).is_err());
        let e = build_pool_tables(&rig, &d, &g, 16, 45)
            .unwrap_err()
            .to_string();
        assert!(e.contains("stride"), "{e}");
        let bad_d = DepthBins {
            min: 5.0,
            max: 1.0,
            step: 0.5,
        };
        assert!(build_pool_tables(&rig, &bad_d, &g, 16, 44).is_err());
        let mut bad_rig = rig.clone();
        bad_rig.cameras[0].fx = 0.0;
        assert!(build_pool_tables(&bad_rig, &d, &g, 16, 44).is_err());
    }

    #[test]
    fn truncation_rule_keeps_exactly_the_points_within_one_cell_below_a_bound() {
        let rig = Rig::nuscenes_like(704, 256);
        let g = BevGrid::paper();
        let d = paper_depth();
        let floor = build_pool_tables(&rig, &d, &g, 16, 44).unwrap();
        let trunc =
            build_pool_tables_with(&rig, &d, &g, 16, 44, CellRule::TruncateTowardZero).unwrap();
        // Count, over the frustum, the points that truncation keeps and floor drops; each must
        // lie less than one cell (or one z bin) below a lower bound.
        let (mut extra, mut below_z) = (0, 0);
        for p in frustum_points(&rig, &d, 16, 44).unwrap() {
            let f = g.cell_of(p, CellRule::Floor);
            let t = g.cell_of(p, CellRule::TruncateTowardZero);
            if let Some(tc) = t {
                match f {
                    Some(fc) => assert_eq!(fc, tc),
                    None => {
                        extra += 1;
                        below_z += usize::from(p[2] < g.z_min);
                        let tx = (p[0] - g.x_min) / g.cell;
                        let ty = (p[1] - g.y_min) / g.cell;
                        let tz = (p[2] - g.z_min) / (g.z_max - g.z_min);
                        assert!([tx, ty, tz].iter().any(|&v| v > -1.0 && v < 0.0));
                    }
                }
            } else {
                assert_eq!(f, None);
            }
        }
        // The figures of the `grid` module doc: nearly all of the difference is the z bin (the
        // ground rays below z_min from 19.5 m on), not the first row or column.
        assert_eq!((extra, below_z), (88_412, 87_528));
        assert_eq!(trunc.kept_points(), floor.kept_points() + extra);
    }

    #[test]
    fn deterministic() {
        let rig = Rig::nuscenes_like(176, 64);
        let d = DepthBins {
            min: 1.0,
            max: 60.0,
            step: 3.7,
        };
        let g = BevGrid::paper();
        let a = build_pool_tables(&rig, &d, &g, 4, 11).unwrap();
        let b = build_pool_tables(&rig, &d, &g, 4, 11).unwrap();
        assert_eq!(a, b);
    }
}
