//! Depth bins and the BEV grid, and the point -> cell rule.
//!
//! # Depth: bin start, as BEVDet
//!
//! Bin `k` is lifted to depth `min + k * step` (camera z, metres): the values of BEVDet's
//! `torch.arange(min, max, step)`, i.e. the bin's start, not its centre, so that tables built
//! here agree with networks trained by BEVDet/BEVDepth. `[1, 60)` step 0.5 gives 118 bins at
//! 1.0, 1.5, ..., 59.5.
//!
//! # Cell index: floor, not truncation
//!
//! `index = floor((p - lower) / cell)`, kept when `0 <= index < n`. BEVDet converts with
//! `.long()`, which truncates toward zero, so a point up to one cell *below* the lower bound
//! (`-cell < p - lower < 0`) lands in cell 0 too; with floor it is dropped, and every cell
//! collects exactly the points in `[lower + i * cell, lower + (i + 1) * cell)`. In x and y the
//! difference only touches the first row/column; the single z bin is 8 m high, so truncation
//! also keeps every point up to 8 m below `z_min`, and those are most of the difference: on
//! the paper preset (nuScenes-like rig, 118 depth bins, 16 x 44 features, 498,432 frustum
//! points) floor keeps 301,886 points and truncation 88,412 more, 87,528 of them below
//! `z_min` (rays below the horizon, at the depth bins from 19.5 m on; the test
//! `truncation_rule_keeps_exactly_the_points_within_one_cell_below_a_bound` counts them).
//! [`CellRule::TruncateTowardZero`] reproduces BEVDet's choice for comparison.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Depth bins `[min, max)` with `step`; bin `k` is at depth `min + k * step`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthBins {
    /// First bin's depth, metres.
    pub min: f32,
    /// Exclusive end, metres.
    pub max: f32,
    /// Bin width, metres.
    pub step: f32,
}

impl DepthBins {
    /// Number of bins: the length of `arange(min, max, step)`, `ceil((max - min) / step)`
    /// (0 for an invalid range).
    pub fn count(&self) -> usize {
        let n = (self.max as f64 - self.min as f64) / self.step as f64;
        if !(n.is_finite() && n > 0.0) {
            return 0;
        }
        // A ratio within 1e-6 of an integer is that integer (0.5 steps over 59 m are 118).
        (n - 1e-6).ceil() as usize
    }

    /// Depth of bin `k` (camera z, metres).
    pub fn depth(&self, k: usize) -> f32 {
        (self.min as f64 + k as f64 * self.step as f64) as f32
    }

    /// Checks finite values, `0 < min < max`, `step > 0`, and at least one bin.
    pub fn validate(&self) -> Result<()> {
        let ok = self.min.is_finite()
            && self.max.is_finite()
            && self.step.is_finite()
            && self.min > 0.0
            && self.max > self.min
            && self.step > 0.0;
        if !ok || self.count() == 0 {
            return Err(Error::invalid(format!(
                "depth bins [{}, {}) step {}: need 0 < min < max and step > 0",
                self.min, self.max, self.step
            )));
        }
        Ok(())
    }
}

/// The BEV grid: `nx x ny` cells of `cell` metres over `[x_min, x_max) x [y_min, y_max)` and
/// a single z bin `[z_min, z_max)`. BEV tensors are `[C][ny][nx]`: row = y index, column = x
/// index, cell `(ix, iy)` has centre `(x_min + (ix + 0.5) cell, y_min + (iy + 0.5) cell)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BevGrid {
    /// Lower x bound (ego x, forward), metres.
    pub x_min: f32,
    /// Upper x bound, metres.
    pub x_max: f32,
    /// Lower y bound (ego y, left), metres.
    pub y_min: f32,
    /// Upper y bound, metres.
    pub y_max: f32,
    /// Lower z bound (ego z, up), metres.
    pub z_min: f32,
    /// Upper z bound, metres (one z bin).
    pub z_max: f32,
    /// Cell size in x and y, metres.
    pub cell: f32,
}

/// How a coordinate becomes a cell index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CellRule {
    /// `floor((p - lower) / cell)` (the default; see the module doc).
    #[default]
    Floor,
    /// BEVDet's `.long()`: truncate toward zero, so `(-1, 0)` cells below the bound map to 0.
    TruncateTowardZero,
}

impl CellRule {
    /// The index of coordinate `p` on an axis starting at `lower` with cells of `cell`, or
    /// `None` if it falls outside `[0, n)`.
    pub fn index(self, p: f32, lower: f32, cell: f32, n: usize) -> Option<usize> {
        let t = (p - lower) / cell;
        if !t.is_finite() {
            return None;
        }
        let i = match self {
            CellRule::Floor => t.floor(),
            CellRule::TruncateTowardZero => t.trunc(),
        };
        if i >= 0.0 && i < n as f32 {
            Some(i as usize)
        } else {
            None
        }
    }
}

impl BevGrid {
    /// The paper grid: 128 x 128 cells of 0.8 m over [-51.2, 51.2], z in [-5, 3].
    pub fn paper() -> BevGrid {
        BevGrid {
            x_min: -51.2,
            x_max: 51.2,
            y_min: -51.2,
            y_max: 51.2,
            z_min: -5.0,
            z_max: 3.0,
            cell: 0.8,
        }
    }

    /// Number of cells along x: `round((x_max - x_min) / cell)`.
    pub fn nx(&self) -> usize {
        cells(self.x_min, self.x_max, self.cell)
    }

    /// Number of cells along y: `round((y_max - y_min) / cell)`.
    pub fn ny(&self) -> usize {
        cells(self.y_min, self.y_max, self.cell)
    }

    /// Centre of cell `(ix, iy)` in the ego frame (x, y), computed in f64.
    pub fn cell_centre(&self, ix: usize, iy: usize) -> (f64, f64) {
        (
            self.x_min as f64 + (ix as f64 + 0.5) * self.cell as f64,
            self.y_min as f64 + (iy as f64 + 0.5) * self.cell as f64,
        )
    }

    /// The cell `(ix, iy)` holding ego point `p` under `rule`, or `None` outside the grid
    /// (x, y, and the single z bin `[z_min, z_max)`).
    pub fn cell_of(&self, p: [f32; 3], rule: CellRule) -> Option<(usize, usize)> {
        let ix = rule.index(p[0], self.x_min, self.cell, self.nx())?;
        let iy = rule.index(p[1], self.y_min, self.cell, self.ny())?;
        rule.index(p[2], self.z_min, self.z_max - self.z_min, 1)?;
        Some((ix, iy))
    }

    /// Checks finite bounds, positive cell, `x_min < x_max` etc., at least one cell per axis,
    /// and that the extents are whole multiples of `cell` (to 1e-3 of a cell).
    pub fn validate(&self) -> Result<()> {
        let vals = [
            self.x_min, self.x_max, self.y_min, self.y_max, self.z_min, self.z_max, self.cell,
        ];
        if vals.iter().any(|v| !v.is_finite())
            || self.cell <= 0.0
            || self.x_max <= self.x_min
            || self.y_max <= self.y_min
            || self.z_max <= self.z_min
        {
            return Err(Error::invalid(format!(
                "BEV grid {self:?}: bad bounds or cell"
            )));
        }
        for (lo, hi, axis) in [(self.x_min, self.x_max, "x"), (self.y_min, self.y_max, "y")] {
            let n = (hi as f64 - lo as f64) / self.cell as f64;
            if (n - n.round()).abs() > 1e-3 || n.round() < 1.0 {
                return Err(Error::invalid(format!(
                    "BEV grid: {axis} extent [{lo}, {hi}) is not a whole number of {} m cells",
                    self.cell
                )));
            }
        }
        Ok(())
    }
}

fn cells(lo: f32, hi: f32, cell: f32) -> usize {
    let n = (hi as f64 - lo as f64) / cell as f64;
    if n.is_finite() && n > 0.0 {
        n.round() as usize
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bin_counts() {
        let d = DepthBins {
            min: 1.0,
            max: 60.0,
            step: 0.5,
        };
        assert_eq!(d.count(), 118);
        assert_eq!(d.depth(0), 1.0);
        assert_eq!(d.depth(117), 59.5);
        let tiny = DepthBins {
            min: 1.0,
            max: 60.0,
            step: 3.7,
        };
        // arange(1, 60, 3.7) = 1.0, 4.7, ..., 56.5: 16 values.
        assert_eq!(tiny.count(), 16);
        assert!(tiny.depth(15) < 60.0 && tiny.depth(15) + 3.7 >= 60.0);
        assert_eq!(
            DepthBins {
                min: 1.0,
                max: 1.0,
                step: 1.0
            }
            .count(),
            0
        );
    }

    #[test]
    fn grid_sizes() {
        let g = BevGrid::paper();
        g.validate().unwrap();
        assert_eq!((g.nx(), g.ny()), (128, 128));
        let (cx, cy) = g.cell_centre(0, 127);
        assert!((cx + 50.8).abs() < 1e-5 && (cy - 50.8).abs() < 1e-5);
        let mut bad = g;
        bad.cell = 0.7;
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("whole number"));
    }

    #[test]
    fn floor_drops_points_just_below_the_lower_bound_truncation_keeps_them() {
        let g = BevGrid::paper();
        let just_below = [-51.2 - 0.4, 0.0, 0.0];
        assert_eq!(g.cell_of(just_below, CellRule::Floor), None);
        assert_eq!(
            g.cell_of(just_below, CellRule::TruncateTowardZero),
            Some((0, 64))
        );
        // Exactly at the lower bound: cell 0 under both rules.
        assert_eq!(
            g.cell_of([-51.2, -51.2, -5.0], CellRule::Floor),
            Some((0, 0))
        );
        // Upper bounds are exclusive.
        assert_eq!(g.cell_of([51.2, 0.0, 0.0], CellRule::Floor), None);
        assert_eq!(g.cell_of([0.0, 0.0, 3.0], CellRule::Floor), None);
        assert_eq!(
            g.cell_of([51.19, 51.19, 2.99], CellRule::Floor),
            Some((127, 127))
        );
        // Below z_min by less than the 8 m z bin: truncation keeps it, floor drops it.
        assert_eq!(g.cell_of([0.0, 0.0, -6.0], CellRule::Floor), None);
        assert_eq!(
            g.cell_of([0.0, 0.0, -6.0], CellRule::TruncateTowardZero),
            Some((64, 64))
        );
        // Interior points: the two rules agree.
        assert_eq!(g.cell_of([0.1, -0.1, 0.0], CellRule::Floor), Some((64, 63)));
        assert_eq!(g.cell_of([f32::NAN, 0.0, 0.0], CellRule::Floor), None);
    }

    #[test]
    fn config_serde() {
        let g: BevGrid = serde_json::from_str(
            r#"{"x_min":-51.2,"x_max":51.2,"y_min":-51.2,"y_max":51.2,"z_min":-5,"z_max":3,"cell":0.8}"#,
        )
        .unwrap();
        assert_eq!(g, BevGrid::paper());
        let d: DepthBins = serde_json::from_str(r#"{"min":1,"max":60,"step":0.5}"#).unwrap();
        assert_eq!(d.count(), 118);
        assert!(serde_json::from_str::<DepthBins>(r#"{"min":1,"max":60,"stp":0.5}"#).is_err());
    }
}
