//! BEVLaneDet lane decoding with the QuadBEV change (`DESIGN.md` section 2, lane head).
//!
//! The head gives, over its BEV grid, `confidence` (1 channel, a logit), `offset` (1: the
//! lateral sub-cell offset in cells, added to the column index like CenterPoint's `reg`),
//! `embedding` (2) and `class` (K logits; the paper replaces BEVLaneDet's height branch by a
//! per-cell class). The decode:
//!
//! 1. **Confident cells**: `confidence logit >= confidence_threshold` (default -0.7; INT8 views
//!    compare raw codes, see [`HeadView::at_least`]). A `NaN` logit is not confident; a confident
//!    cell with a non-finite embedding or offset is skipped and counted in
//!    [`LaneStats::non_finite`].
//! 2. **Greedy clustering**: confident cells are visited in row-major order (row 0 first, column
//!    0 first within a row). A cell joins the *first* cluster, in creation order, whose running
//!    mean embedding is at Euclidean distance `< cluster_distance` (default 6.0; compared as
//!    squared distance `< cluster_distance^2`, the same test without a square root); the
//!    cluster's mean is then updated to the mean of all its cells. A cell that joins none starts
//!    a new cluster. At most `C` clusters (const generic) exist; a cell that would start cluster
//!    `C + 1` stays unlabelled and is counted in [`LaneStats::unclustered`].
//! 3. **Small clusters** of fewer than `min_cells` cells (default 15) are dropped.
//! 4. **Polylines**: for each remaining cluster, in creation order, one lane; for each grid
//!    column that holds cells of the lane, in increasing column order, one point
//!    `x = (col + 0.5) * cell + x_min`, `y = mean(row + offset) * cell + y_min` (the column's
//!    centre line, since no longitudinal offset is regressed; row = y index, column = x index,
//!    see [`BevGrid`]). BEVLaneDet samples a lane once per *longitudinal* slot of its BEV (its
//!    rows run forward) and regresses the *lateral* offset; on this grid the ego's forward axis
//!    is x, so the longitudinal slot is a column and the lateral offset is along the rows. (A
//!    per-row decode on this grid gave a straight lane ahead one or two points.)
//! 5. **Class** of a lane: the argmax of the class logits summed over all of its cells (sums in
//!    row-major order, before the polylines; ties go to the lower class, `NaN` sums never
//!    win). Summed logits weigh confident cells more than a vote of per-cell argmaxes would,
//!    and need no per-class counters beyond one `f32` per class.
//!
//! Capacities: at most `L` lanes (extra qualifying clusters are counted in
//! [`LaneStats::lanes_overflow`]) and `P` points per lane (extra columns set
//! [`Lane::truncated`]);
//! never a panic. The caller's scratch `labels` (one `u16` per cell, row-major) ends holding the
//! lane of each cell: `i + 1` for a cell of `out[i]`, 0 otherwise.
//!
//! Stack use: `C` clusters (20 bytes each) and `2 C` bytes of cluster-to-lane map, plus per lane
//! `8 + 4 * MAX_LANE_CLASSES` bytes of accumulators.

use heapless::Vec;

use super::{math, BevGrid, HeadView};
use crate::error::{check_len, checked_product, Error, Result};

/// BEVLaneDet's confidence logit threshold.
pub const DEFAULT_CONFIDENCE_THRESHOLD: f32 = -0.7;
/// BEVLaneDet's embedding clustering distance.
pub const DEFAULT_CLUSTER_DISTANCE: f32 = 6.0;
/// BEVLaneDet's minimum cells of a lane.
pub const DEFAULT_MIN_CELLS: usize = 15;
/// Most lane classes the class branch may have (the per-lane sums live on the stack).
pub const MAX_LANE_CLASSES: usize = 16;

/// The lane head's outputs, all over the same BEV grid.
#[derive(Debug, Clone, Copy)]
pub struct LaneHeads<'a> {
    /// Confidence logit, 1 channel.
    pub confidence: HeadView<'a>,
    /// Lateral offset in cells (added to the row index), 1 channel.
    pub offset: HeadView<'a>,
    /// Instance embedding, 2 channels.
    pub embedding: HeadView<'a>,
    /// Class logits, 1 to [`MAX_LANE_CLASSES`] channels.
    pub class: HeadView<'a>,
}

impl LaneHeads<'_> {
    /// Checks the channel counts and the common grid.
    pub fn check(&self) -> Result<()> {
        let c = &self.confidence;
        c.expect_channels(1, "lane confidence must have 1 channel")?;
        self.offset
            .expect_channels(1, "lane offset must have 1 channel")?;
        self.embedding
            .expect_channels(2, "lane embedding must have 2 channels")?;
        if self.class.channels() > MAX_LANE_CLASSES {
            return Err(Error::InvalidParameter(
                "lane head has more than 16 classes",
            ));
        }
        for v in [&self.offset, &self.embedding, &self.class] {
            c.expect_same_grid(v, "lane head outputs on different grids")?;
        }
        Ok(())
    }
}

/// Lane decoder settings.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LaneConfig {
    /// Confident cells have `logit >= confidence_threshold`; not `NaN`.
    pub confidence_threshold: f32,
    /// A cell joins a cluster whose mean embedding is closer than this; finite and `> 0`.
    pub cluster_distance: f32,
    /// Clusters with fewer cells are dropped.
    pub min_cells: usize,
}

impl Default for LaneConfig {
    fn default() -> Self {
        Self {
            confidence_threshold: DEFAULT_CONFIDENCE_THRESHOLD,
            cluster_distance: DEFAULT_CLUSTER_DISTANCE,
            min_cells: DEFAULT_MIN_CELLS,
        }
    }
}

/// One decoded lane: a polyline in the ego frame, one point per grid column, columns (x)
/// increasing.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Lane<const P: usize> {
    /// Lane class (argmax of the summed class logits).
    pub class: u8,
    /// Cells of the cluster.
    pub cells: usize,
    /// Points `[x, y]` in metres, ordered by column (x increasing).
    pub points: Vec<[f32; 2], P>,
    /// The lane spans more than `P` columns; the points of the first `P` columns are kept.
    pub truncated: bool,
}

/// Counts of one lane decode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LaneStats {
    /// Cells passing the confidence threshold.
    pub confident: usize,
    /// Confident cells skipped for a non-finite embedding or offset.
    pub non_finite: usize,
    /// Clusters formed.
    pub clusters: usize,
    /// Confident cells left out because all `C` clusters were taken.
    pub unclustered: usize,
    /// Clusters dropped for having fewer than `min_cells` cells.
    pub dropped_small: usize,
    /// Clusters big enough to be lanes that did not fit the `L` lanes of the output.
    pub lanes_overflow: usize,
}

#[derive(Debug, Clone, Copy)]
struct Cluster {
    sum: [f32; 2],
    mean: [f32; 2],
    count: usize,
}

/// Decodes lanes into `out` (cleared first) by the module rules; `C` is the cluster capacity,
/// `L` the lane capacity, `P` the points per lane. `labels` is scratch of `rows * cols` `u16`
/// and ends as the lane map. Errors, before anything is written, for a bad grid or config,
/// mismatched head outputs, a `labels` slice of the wrong length, or `C > 65535`.
pub fn decode_lanes<const C: usize, const L: usize, const P: usize>(
    heads: &LaneHeads<'_>,
    grid: &BevGrid,
    cfg: &LaneConfig,
    labels: &mut [u16],
    out: &mut Vec<Lane<P>, L>,
) -> Result<LaneStats> {
    out.clear();
    grid.check()?;
    heads.check()?;
    if cfg.confidence_threshold.is_nan() {
        return Err(Error::InvalidParameter("lane confidence threshold is NaN"));
    }
    if !(cfg.cluster_distance.is_finite() && cfg.cluster_distance > 0.0) {
        return Err(Error::InvalidParameter(
            "lane cluster distance must be finite and > 0",
        ));
    }
    if C > usize::from(u16::MAX) {
        return Err(Error::InvalidParameter("lane cluster capacity above 65535"));
    }
    let (h, w) = (heads.confidence.rows(), heads.confidence.cols());
    check_len(
        "lane labels",
        checked_product(&[h, w], "lane labels")?,
        labels.len(),
    )?;
    let mut stats = LaneStats::default();
    let d2 = cfg.cluster_distance * cfg.cluster_distance;
    let cut = heads.confidence.at_least(cfg.confidence_threshold);

    // Steps 1-2: label each cell with its cluster + 1 (0 = none).
    let mut clusters: Vec<Cluster, C> = Vec::new();
    for (cell, label) in labels.iter_mut().enumerate() {
        *label = 0;
        let (row, col) = (cell / w, cell % w);
        if !heads.confidence.passes(cut, 0, row, col) {
            continue;
        }
        stats.confident += 1;
        let e = [
            heads.embedding.at(0, row, col),
            heads.embedding.at(1, row, col),
        ];
        if !(e[0].is_finite() && e[1].is_finite() && heads.offset.at(0, row, col).is_finite()) {
            stats.non_finite += 1;
            continue;
        }
        let near = clusters.iter().position(|k| {
            let (dx, dy) = (e[0] - k.mean[0], e[1] - k.mean[1]);
            dx * dx + dy * dy < d2
        });
        let index = match near {
            Some(i) => {
                if let Some(k) = clusters.get_mut(i) {
                    k.count += 1;
                    k.sum = [k.sum[0] + e[0], k.sum[1] + e[1]];
                    let n = k.count as f32;
                    k.mean = [k.sum[0] / n, k.sum[1] / n];
                }
                i
            }
            None => {
                let k = Cluster {
                    sum: e,
                    mean: e,
                    count: 1,
                };
                if clusters.push(k).is_err() {
                    stats.unclustered += 1;
                    continue;
                }
                clusters.len() - 1
            }
        };
        // index < C <= 65535.
        *label = u16::try_from(index + 1).unwrap_or(0);
    }
    stats.clusters = clusters.len();

    // Step 3: clusters to lanes (lane_of[cluster] = lane + 1, 0 = dropped).
    let mut lane_of = [0u16; C];
    for (k, slot) in clusters.iter().zip(lane_of.iter_mut()) {
        if k.count < cfg.min_cells {
            stats.dropped_small += 1;
            continue;
        }
        let lane = Lane {
            class: 0,
            cells: k.count,
            points: Vec::new(),
            truncated: false,
        };
        if out.push(lane).is_err() {
            stats.lanes_overflow += 1;
            continue;
        }
        // out.len() <= L; lanes are numbered like clusters, below 65536.
        *slot = u16::try_from(out.len()).unwrap_or(0);
    }

    // Step 5 (first, row-major): cluster labels become lane labels; class sums per lane.
    let classes = heads.class.channels();
    let mut class_sum = [[0.0f32; MAX_LANE_CLASSES]; L];
    for (cell, label) in labels.iter_mut().enumerate() {
        let lane = match usize::from(*label).checked_sub(1) {
            Some(k) => usize::from(lane_of.get(k).copied().unwrap_or(0)),
            None => 0,
        };
        *label = u16::try_from(lane).unwrap_or(0);
        let Some(l) = lane.checked_sub(1) else {
            continue;
        };
        if let Some(sums) = class_sum.get_mut(l) {
            for (k, s) in sums.iter_mut().enumerate().take(classes) {
                *s += heads.class.at(k, cell / w, cell % w);
            }
        }
    }

    // Step 4: per column, the mean continuous row of each lane.
    for col in 0..w {
        let mut sum_v = [0.0f32; L];
        let mut n = [0usize; L];
        for row in 0..h {
            let lane = labels.get(row * w + col).copied().unwrap_or(0);
            let Some(l) = usize::from(lane).checked_sub(1) else {
                continue;
            };
            if let (Some(s), Some(c)) = (sum_v.get_mut(l), n.get_mut(l)) {
                *s += row as f32 + heads.offset.at(0, row, col);
                *c += 1;
            }
        }
        let x = grid.x(col as f32 + 0.5);
        for ((lane, &s), &c) in out.iter_mut().zip(sum_v.iter()).zip(n.iter()) {
            if c == 0 {
                continue;
            }
            let y = grid.y(s / c as f32);
            if lane.points.push([x, y]).is_err() {
                lane.truncated = true;
            }
        }
    }
    for (lane, sums) in out.iter_mut().zip(class_sum.iter()) {
        let mut best = 0usize;
        let mut best_v = f32::NEG_INFINITY;
        for (k, &s) in sums.iter().enumerate().take(classes) {
            let v = math::nan_lowest(s);
            if k == 0 || v > best_v {
                best = k;
                best_v = v;
            }
        }
        // best < classes <= 16.
        lane.class = u8::try_from(best).unwrap_or(0);
    }
    Ok(stats)
}
