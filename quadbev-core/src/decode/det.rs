//! CenterPoint box decoding (`DESIGN.md` section 2, detection head).
//!
//! Per task group the head gives a heatmap of one channel per class of the group and the
//! regression maps `reg` (2: x, y sub-cell offset), `height` (1: z of the box centre), `dim`
//! (3: log of the sizes along x, y, z), `rot` (2: sin, cos of the yaw) and `vel` (2: vx, vy),
//! all over the same BEV grid. The decode, per group, is:
//!
//! 1. **Score**: `score = sigmoid(logit)` ([`math::sigmoid`], `micromath` exp).
//! 2. **Peak test** (CenterPoint's 3x3 max-pool NMS): a cell of a class channel is a peak when
//!    its logit equals the maximum of its 3x3 neighbourhood in the same channel, cells outside
//!    the grid counting as `-inf` (max-pool padding). It is tested on the logits, which order
//!    exactly as the true sigmoid scores do (and, unlike `f32` sigmoids, do not tie where the
//!    sigmoid saturates to 1.0). **Ties**: of equal maxima the first in raster order is the
//!    peak (a neighbour before the cell, in the row above or to its left, blocks it when
//!    equal; one after it only when greater), so a plateau gives one peak where max-pool
//!    gives one per cell (and none when its first cell touches a higher one). Float logits
//!    almost never tie; quantized ones do, in steps of the output scale, and max-pool's rule
//!    made INT8 plateaus near the threshold into rows of boxes that float never had (trained
//!    `tiny`, scene 1: 332 INT8 boxes against float's 53).
//! 3. **Threshold**: peaks with `score > score_threshold` (default 0.1) are candidates.
//!    Speed-up that does not change the result: for thresholds in `(0, 0.5]` a cell whose logit
//!    is at most `ln(t) - ln(1 - t) - 1.0` is rejected before the peak test and the sigmoid.
//!    The margin 1.0 covers the error of `micromath`'s `ln` (at most 0.118 per call, measured)
//!    twice over and the logit-equivalent error of the sigmoid (below 0.01 there, from the
//!    measured 2.4e-3 relative error of `exp`) many times.
//! 4. **Top-K**: the `K` best candidates of the group (const generic `K`, [`DEFAULT_TOP_K`] =
//!    500), best first. Order: higher logit first; equal logits: lower cell index
//!    `row * w + col` first, then lower class. Thresholding before or after top-K gives the same
//!    set, as in CenterPoint, which takes top-K first.
//! 5. **Box** of a candidate at `(row, col)`: `x = (col + reg_x) * cell + x_min`,
//!    `y = (row + reg_y) * cell + y_min` (row = y index, column = x index, see
//!    [`BevGrid`]), `z = height`, `size = exp(dim)` per axis ([`math::exp`]),
//!    `yaw = atan2(sin, cos)` ([`math::atan2`]), `velocity = (vx, vy)`. A box with a non-finite
//!    field (a `NaN` regression, or an `exp` overflow) is dropped and counted in
//!    [`DetStats::non_finite`].
//! 6. **Circle NMS** (CenterPoint's `circle_nms`): in the top-K order, a box is kept unless a
//!    box of the same group kept before it has a centre within the group's radius value `r`, by
//!    CenterPoint's rule `dx^2 + dy^2 <= r` (in the BEV plane; `dist <= thresh` with `dist` the
//!    squared distance in CenterPoint's and mmdetection3d's `circle_nms`). Note that it compares
//!    the *squared* centre distance with the radius *value*: with the nuScenes radii
//!    [`NUSCENES_NMS_RADII`] = `[4, 12, 10, 1, 0.85, 0.175]` a car suppresses within 2 m, a
//!    barrier within 1 m, a bicycle within ~0.92 m, a pedestrian or cone within ~0.42 m. The
//!    rule is kept so that trained models behave as in their reference evaluation. NMS is
//!    class-agnostic within a group (two classes of one group at one cell give one box, the
//!    first in rank order) and never crosses groups. Suppression is by kept boxes only, which
//!    is the same as CenterPoint's loop (a suppressed box suppresses nothing).
//! 7. **Cap**: at most `max_per_task` boxes per group (CenterPoint's `post_max_size`, default
//!    83), the best ones.
//!
//! Boxes are appended group by group to the caller's `heapless::Vec<Box3d, N>`; boxes that do
//! not fit are counted in [`DetStats::overflow`], never a panic.
//!
//! **One heatmap, several groups** ([`decode_groups`]): a head with one heatmap of all
//! classes and one set of regression maps is decoded in NMS groups of consecutive classes
//! ([`DetGroup`], e.g. CenterPoint's six nuScenes groups). Each group's task reads its classes
//! straight from the heatmap through a channel window ([`HeadView::select_channels`]: no copy,
//! no scratch), all groups sharing the regression maps; the result is bit for bit the one of
//! [`decode_boxes`] over copies of each group's channels. A `NaN` heatmap logit is never a
//! peak and never blocks a neighbour's peak (it counts as `-inf`).
//!
//! Stack use: `K` candidates (16 bytes each on 32-bit targets) and `K` kept centres (8 bytes):
//! about 12 KiB for `K = 500`.

use heapless::Vec;

use super::{math, BevGrid, HeadView};
use crate::error::{Error, Result};

/// CenterPoint's top-K per task group.
pub const DEFAULT_TOP_K: usize = 500;
/// CenterPoint's nuScenes circle-NMS radius values for its six task groups (car; truck,
/// construction vehicle; bus, trailer; barrier; motorcycle, bicycle; pedestrian, traffic cone).
/// Compared with the squared centre distance (see the module documentation).
pub const NUSCENES_NMS_RADII: [f32; 6] = [4.0, 12.0, 10.0, 1.0, 0.85, 0.175];
/// CenterPoint's score threshold.
pub const DEFAULT_SCORE_THRESHOLD: f32 = 0.1;
/// CenterPoint's `post_max_size`: boxes kept per task group after NMS.
pub const DEFAULT_MAX_PER_TASK: usize = 83;
/// Most NMS groups [`decode_groups`] takes.
pub const MAX_DET_GROUPS: usize = 8;

/// A detection NMS group: consecutive heatmap classes sharing one circle-NMS radius.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DetGroup {
    /// First class of the group.
    pub first_class: u8,
    /// Number of classes.
    pub classes: usize,
    /// Circle-NMS radius value (compared with the squared centre distance).
    pub nms_radius: f32,
}

/// The head outputs of one task group, all over the same BEV grid.
#[derive(Debug, Clone, Copy)]
pub struct DetTask<'a> {
    /// Heatmap logits, one channel per class of the group.
    pub heatmap: HeadView<'a>,
    /// Sub-cell centre offset, 2 channels (x, y), in cells.
    pub reg: HeadView<'a>,
    /// Centre height z in metres, 1 channel.
    pub height: HeadView<'a>,
    /// Log sizes along x, y, z, 3 channels.
    pub dim: HeadView<'a>,
    /// Yaw as (sin, cos), 2 channels (not necessarily normalised).
    pub rot: HeadView<'a>,
    /// Velocity (vx, vy) in m/s, 2 channels.
    pub vel: HeadView<'a>,
    /// Global class index of heatmap channel 0 (the group's classes are consecutive).
    pub first_class: u8,
    /// Circle-NMS radius value `r`: suppression when `dx^2 + dy^2 <= r`; finite and `>= 0`.
    pub nms_radius: f32,
}

impl DetTask<'_> {
    /// Checks the channel counts, the common grid, the class range and the radius.
    pub fn check(&self) -> Result<()> {
        let hm = &self.heatmap;
        for (v, c, what) in [
            (&self.reg, 2, "det reg must have 2 channels"),
            (&self.height, 1, "det height must have 1 channel"),
            (&self.dim, 3, "det dim must have 3 channels"),
            (&self.rot, 2, "det rot must have 2 channels"),
            (&self.vel, 2, "det vel must have 2 channels"),
        ] {
            v.expect_channels(c, what)?;
            hm.expect_same_grid(v, "det head outputs on different grids")?;
        }
        if usize::from(self.first_class) + hm.channels() > 256 {
            return Err(Error::InvalidParameter("det class index exceeds 255"));
        }
        if !(self.nms_radius.is_finite() && self.nms_radius >= 0.0) {
            return Err(Error::InvalidParameter(
                "det NMS radius must be finite and >= 0",
            ));
        }
        Ok(())
    }
}

/// Decoder settings shared by all task groups.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DetConfig {
    /// Candidates need `score > score_threshold`; not `NaN`.
    pub score_threshold: f32,
    /// Boxes kept per task group after NMS.
    pub max_per_task: usize,
}

impl Default for DetConfig {
    fn default() -> Self {
        Self {
            score_threshold: DEFAULT_SCORE_THRESHOLD,
            max_per_task: DEFAULT_MAX_PER_TASK,
        }
    }
}

/// A decoded 3D box in the ego frame.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Box3d {
    /// Global class index (`first_class` of the group + heatmap channel).
    pub class: u8,
    /// Sigmoid of the heatmap logit, in `[0, 1]`.
    pub score: f32,
    /// Centre (x, y, z) in metres.
    pub center: [f32; 3],
    /// Sizes along x, y, z in metres (`exp` of the dim head).
    pub size: [f32; 3],
    /// Yaw in radians, `[-pi, pi]`.
    pub yaw: f32,
    /// Velocity (vx, vy) in m/s.
    pub velocity: [f32; 2],
    /// Heatmap cell the box came from: `row * w + col`.
    pub cell: usize,
}

/// What happened to the peaks of one decode (summed over the task groups).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DetStats {
    /// Peaks above the score threshold.
    pub candidates: usize,
    /// Candidates beyond the top-K of their group.
    pub beyond_top_k: usize,
    /// Top-K candidates dropped for a non-finite box field.
    pub non_finite: usize,
    /// Boxes removed by circle NMS.
    pub suppressed: usize,
    /// Top-K candidates not examined because their group already had `max_per_task` boxes.
    pub beyond_max_per_task: usize,
    /// Kept boxes that did not fit the output's capacity `N`.
    pub overflow: usize,
}

#[derive(Debug, Clone, Copy)]
struct Candidate {
    logit: f32,
    score: f32,
    cell: usize,
    class: usize,
}

/// `a` ranks before `b`: higher logit, then lower cell, then lower class (never `NaN` here).
#[inline]
fn before(a: &Candidate, b: &Candidate) -> bool {
    if a.logit != b.logit {
        a.logit > b.logit
    } else {
        (a.cell, a.class) < (b.cell, b.class)
    }
}

/// The 3x3 peak test with `-inf` padding; `NaN` neighbours count as `-inf`; an equal
/// neighbour blocks when it comes first in raster order (module doc, ties).
#[inline]
fn is_peak(hm: &HeadView<'_>, ch: usize, row: usize, col: usize, v: f32) -> bool {
    let (h, w) = (hm.rows(), hm.cols());
    for rr in row.saturating_sub(1)..=(row + 1).min(h - 1) {
        for cc in col.saturating_sub(1)..=(col + 1).min(w - 1) {
            let n = hm.at(ch, rr, cc);
            // `>` and `>=` are false for NaN, so a NaN neighbour never blocks.
            let first = (rr, cc) < (row, col);
            if n > v || (first && n >= v) {
                return false;
            }
        }
    }
    true
}

/// Decodes the boxes of every task group into `out` (cleared first), following the module
/// rules; `K` is the top-K per group (use [`DEFAULT_TOP_K`]). Errors, before anything is
/// written, for a bad grid, a `NaN` threshold or a task whose views do not fit together.
pub fn decode_boxes<const K: usize, const N: usize>(
    tasks: &[DetTask<'_>],
    grid: &BevGrid,
    cfg: &DetConfig,
    out: &mut Vec<Box3d, N>,
) -> Result<DetStats> {
    decode_top::<K, N>(tasks, grid, cfg, K, out)
}

/// Decodes the boxes of `all` (the heatmap of every class and the shared regression maps; its
/// `first_class` and `nms_radius` are ignored) in `groups`, which must tile the heatmap's
/// classes in order (group `g` starts where group `g - 1` ends, the first at class 0, none
/// empty; at most [`MAX_DET_GROUPS`]), with the top-K `top_k` per group (`1..=K`; `K` is the
/// capacity, on the stack). Each group reads its channels of the heatmap in place (module
/// doc); then the rules of [`decode_boxes`] apply, groups in order, into `out`.
pub fn decode_groups<const K: usize, const N: usize>(
    all: &DetTask<'_>,
    groups: &[DetGroup],
    grid: &BevGrid,
    cfg: &DetConfig,
    top_k: usize,
    out: &mut Vec<Box3d, N>,
) -> Result<DetStats> {
    if groups.is_empty() || groups.len() > MAX_DET_GROUPS {
        return Err(Error::InvalidParameter("det group count not in 1..=8"));
    }
    if top_k == 0 || top_k > K {
        return Err(Error::InvalidParameter(
            "det top-K not in 1..=K (the decoder's capacity)",
        ));
    }
    let mut next = 0usize;
    let mut tasks: Vec<DetTask<'_>, MAX_DET_GROUPS> = Vec::new();
    for g in groups {
        if usize::from(g.first_class) != next || g.classes == 0 {
            return Err(Error::InvalidParameter(
                "det groups must cover the classes in order",
            ));
        }
        next = next
            .checked_add(g.classes)
            .ok_or(Error::SizeOverflow("det groups"))?;
        if next > all.heatmap.channels() {
            return Err(Error::InvalidParameter(
                "det groups cover more classes than the heatmap has",
            ));
        }
        let task = DetTask {
            heatmap: all
                .heatmap
                .select_channels(usize::from(g.first_class), g.classes)?,
            first_class: g.first_class,
            nms_radius: g.nms_radius,
            ..*all
        };
        tasks
            .push(task)
            .map_err(|_| Error::InvalidParameter("det group count not in 1..=8"))?;
    }
    if next != all.heatmap.channels() {
        return Err(Error::InvalidParameter(
            "det groups do not cover the heatmap's classes",
        ));
    }
    decode_top::<K, N>(&tasks, grid, cfg, top_k, out)
}

/// [`decode_boxes`] keeping the `top_k <= K` best candidates per group.
fn decode_top<const K: usize, const N: usize>(
    tasks: &[DetTask<'_>],
    grid: &BevGrid,
    cfg: &DetConfig,
    top_k: usize,
    out: &mut Vec<Box3d, N>,
) -> Result<DetStats> {
    let limit = top_k.min(K);
    out.clear();
    grid.check()?;
    if cfg.score_threshold.is_nan() {
        return Err(Error::InvalidParameter("det score threshold is NaN"));
    }
    for t in tasks {
        t.check()?;
    }
    let floor = logit_floor(cfg.score_threshold);
    let mut stats = DetStats::default();
    let mut top: Vec<Candidate, K> = Vec::new();
    let mut kept: Vec<[f32; 2], K> = Vec::new();
    for task in tasks {
        top.clear();
        kept.clear();
        let hm = &task.heatmap;
        let (h, w) = (hm.rows(), hm.cols());
        // Steps 1-4: peaks, threshold, top-K (sorted insertion, best first).
        for ch in 0..hm.channels() {
            for row in 0..h {
                for col in 0..w {
                    let logit = hm.at(ch, row, col);
                    // `<=` is false for NaN: the NaN test follows.
                    if logit <= floor || logit.is_nan() || !is_peak(hm, ch, row, col, logit) {
                        continue;
                    }
                    let score = math::sigmoid(logit);
                    // Written so that a NaN score (impossible here) would fail the test too.
                    if score.partial_cmp(&cfg.score_threshold) != Some(core::cmp::Ordering::Greater)
                    {
                        continue;
                    }
                    stats.candidates += 1;
                    let cand = Candidate {
                        logit,
                        score,
                        cell: row * w + col,
                        class: ch,
                    };
                    let pos = top.partition_point(|e| before(e, &cand));
                    if pos >= limit {
                        stats.beyond_top_k += 1;
                        continue;
                    }
                    if top.len() >= limit {
                        top.pop();
                        stats.beyond_top_k += 1;
                    }
                    if top.insert(pos, cand).is_err() {
                        stats.beyond_top_k += 1;
                    }
                }
            }
        }
        // Steps 5-7: boxes, circle NMS in rank order, cap.
        for (i, cand) in top.iter().enumerate() {
            if kept.len() >= cfg.max_per_task {
                stats.beyond_max_per_task += top.len() - i;
                break;
            }
            let Some(b) = make_box(task, grid, cand, w) else {
                stats.non_finite += 1;
                continue;
            };
            let [x, y, _] = b.center;
            let near = kept.iter().any(|&[kx, ky]| {
                let (dx, dy) = (x - kx, y - ky);
                dx * dx + dy * dy <= task.nms_radius
            });
            if near {
                stats.suppressed += 1;
                continue;
            }
            // `kept` holds at most `top.len() <= K` centres, so this push cannot fail.
            if kept.push([x, y]).is_err() || out.push(b).is_err() {
                stats.overflow += 1;
            }
        }
    }
    Ok(stats)
}

/// The pre-filter bound of step 3: `ln(t) - ln(1 - t) - 1.0` for `t` in `(0, 0.5]`, else `-inf`
/// (no pre-filter).
fn logit_floor(t: f32) -> f32 {
    if t > 0.0 && t <= 0.5 {
        let l = math::ln(t) - math::ln(1.0 - t) - 1.0;
        if l.is_finite() {
            return l;
        }
    }
    f32::NEG_INFINITY
}

/// Step 5 for one candidate; `None` when a field is not finite.
fn make_box(task: &DetTask<'_>, grid: &BevGrid, cand: &Candidate, w: usize) -> Option<Box3d> {
    let (row, col) = (cand.cell / w, cand.cell % w);
    let x = grid.x(col as f32 + task.reg.at(0, row, col));
    let y = grid.y(row as f32 + task.reg.at(1, row, col));
    let z = task.height.at(0, row, col);
    let size = [
        math::exp(task.dim.at(0, row, col)),
        math::exp(task.dim.at(1, row, col)),
        math::exp(task.dim.at(2, row, col)),
    ];
    let yaw = math::atan2(task.rot.at(0, row, col), task.rot.at(1, row, col));
    let velocity = [task.vel.at(0, row, col), task.vel.at(1, row, col)];
    let finite = [x, y, z, yaw, velocity[0], velocity[1]]
        .iter()
        .chain(size.iter())
        .all(|v| v.is_finite());
    if !finite {
        return None;
    }
    Some(Box3d {
        // `check` guarantees first_class + channel <= 255.
        class: u8::try_from(usize::from(task.first_class) + cand.class).ok()?,
        score: cand.score,
        center: [x, y, z],
        size,
        yaw,
        velocity,
        cell: cand.cell,
    })
}
