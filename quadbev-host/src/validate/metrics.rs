//! INT8-against-float agreement metrics, as DESIGN section 6 defines them.
//!
//! Every metric accumulates counts and sums over frames (never an average of per-frame
//! averages), so adding two frames gives exactly what one frame holding both would give.
//! The float side is always the `reference`, the INT8 side the `test`.
//!
//! - [`TensorAgreement`]: SQNR in dB `10 log10(sum f^2 / sum (f - q)^2)`, cosine similarity and
//!   max abs error of one tensor.
//! - [`DetAgreement`]: detection F1 at centre-distance thresholds (nuScenes-style matching).
//! - [`MapAgreement`]: map IoU per class and mIoU.
//! - [`LaneAgreement`]: lane F-score by the BEVLaneDet rule.
//! - [`OccAgreement`]: occupancy IoU per class and mIoU over the non-free classes.
//! - [`TaskAgreement`]: the four above over pairs of [`Decoded`] frames.
//!
//! Every `to_json` gives plain finite numbers or `null` (JSON has no infinity or NaN).

use crate::error::{Error, Result};
use crate::outputs::{DecodeSpec, Decoded, LanePolyline};
use crate::quantize::lut::Quant;
use quadbev_core::decode::det::Box3d;
use serde_json::{json, Value};

/// `x` as a JSON number, or `null` when it is not finite.
pub(crate) fn num(x: f64) -> Value {
    serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)
}

/// An optional metric as a JSON number or `null`.
pub(crate) fn opt(x: Option<f64>) -> Value {
    x.map_or(Value::Null, num)
}

/// `to_json` writes an infinite SQNR as this many dB (with its sign): far above any real
/// SQNR (f32 rounding alone stays below ~150 dB), so "identical" reads as a number that
/// still sorts correctly.
pub const SQNR_JSON_CAP_DB: f64 = 300.0;

/// Agreement of one tensor over frames: `f` the float reference, `q` the dequantized test.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct TensorAgreement {
    /// `sum f^2`.
    sum_ref_sq: f64,
    /// `sum (f - q)^2`.
    sum_err_sq: f64,
    /// `sum f q`.
    dot: f64,
    /// `sum q^2`.
    sum_test_sq: f64,
    /// `max |f - q|`.
    max_abs: f64,
    /// Pairs compared (both finite).
    count: u64,
    /// Pairs with a non-finite side: not in the sums; any makes every metric NaN.
    non_finite: u64,
}

impl TensorAgreement {
    /// Nothing compared yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one frame. Errors (and adds nothing) when the lengths differ.
    pub fn add(&mut self, reference: &[f32], test: &[f32]) -> Result<()> {
        if reference.len() != test.len() {
            return Err(Error::invalid(format!(
                "tensor agreement: reference has {} values, test {}",
                reference.len(),
                test.len()
            )));
        }
        for (&f, &q) in reference.iter().zip(test) {
            if !(f.is_finite() && q.is_finite()) {
                self.non_finite += 1;
                continue;
            }
            let (f, q) = (f as f64, q as f64);
            let e = f - q;
            self.sum_ref_sq += f * f;
            self.sum_err_sq += e * e;
            self.dot += f * q;
            self.sum_test_sq += q * q;
            self.max_abs = self.max_abs.max(e.abs());
            self.count += 1;
        }
        Ok(())
    }

    /// Adds everything `other` compared (as if its pairs had been added here).
    pub fn merge(&mut self, other: &TensorAgreement) {
        self.sum_ref_sq += other.sum_ref_sq;
        self.sum_err_sq += other.sum_err_sq;
        self.dot += other.dot;
        self.sum_test_sq += other.sum_test_sq;
        self.max_abs = self.max_abs.max(other.max_abs);
        self.count += other.count;
        self.non_finite += other.non_finite;
    }

    /// Adds one frame whose test side is int8 with quantization `q` (compared as
    /// `q.dequantize(x)`, rounded to f32 like a dequantizing test would be). Errors when the
    /// lengths differ.
    pub fn add_quantized(&mut self, reference: &[f32], test: &[i8], q: Quant) -> Result<()> {
        if reference.len() != test.len() {
            return Err(Error::invalid(format!(
                "tensor agreement: reference has {} values, test {}",
                reference.len(),
                test.len()
            )));
        }
        let deq: Vec<f32> = test.iter().map(|&x| q.dequantize(x) as f32).collect();
        self.add(reference, &deq)
    }

    /// SQNR in dB, `10 log10(sum f^2 / sum (f - q)^2)`: `+inf` when the error is zero
    /// (identical, including nothing compared and an all-zero reference matched exactly),
    /// `-inf` when the reference is all zero but the test is not (no signal, only noise), NaN
    /// when a non-finite value was seen.
    pub fn sqnr_db(&self) -> f64 {
        if self.non_finite > 0 {
            f64::NAN
        } else if self.sum_err_sq == 0.0 {
            f64::INFINITY
        } else if self.sum_ref_sq == 0.0 {
            f64::NEG_INFINITY
        } else {
            10.0 * (self.sum_ref_sq / self.sum_err_sq).log10()
        }
    }

    /// Cosine similarity `f.q / (|f| |q|)` in `[-1, 1]`: 1 when both are zero vectors, 0 when
    /// exactly one is; NaN when a non-finite value was seen.
    pub fn cosine(&self) -> f64 {
        if self.non_finite > 0 {
            return f64::NAN;
        }
        match (self.sum_ref_sq == 0.0, self.sum_test_sq == 0.0) {
            (true, true) => 1.0,
            (true, false) | (false, true) => 0.0,
            _ => (self.dot / (self.sum_ref_sq * self.sum_test_sq).sqrt()).clamp(-1.0, 1.0),
        }
    }

    /// `max |f - q|` (0 before anything was compared); NaN when a non-finite value was seen.
    pub fn max_abs(&self) -> f64 {
        if self.non_finite > 0 {
            f64::NAN
        } else {
            self.max_abs
        }
    }

    /// Pairs compared (both finite).
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Pairs with a NaN or an infinity on either side.
    pub fn non_finite(&self) -> u64 {
        self.non_finite
    }

    /// `{"sqnr_db", "cosine", "max_abs", "count", "non_finite"}`: an infinite SQNR as
    /// +-[`SQNR_JSON_CAP_DB`], NaN metrics (non-finite inputs) and the SQNR of nothing compared
    /// as `null`.
    pub fn to_json(&self) -> Value {
        let s = self.sqnr_db();
        let s = if self.count == 0 {
            // Nothing compared (e.g. a head of class indices only): no SQNR, not an infinite one.
            f64::NAN
        } else if s.is_nan() {
            s
        } else {
            s.clamp(-SQNR_JSON_CAP_DB, SQNR_JSON_CAP_DB)
        };
        let none = |v: f64| if self.count == 0 { f64::NAN } else { v };
        json!({
            "sqnr_db": num(s),
            "cosine": num(none(self.cosine())),
            "max_abs": num(none(self.max_abs())),
            "count": self.count,
            "non_finite": self.non_finite,
        })
    }
}

/// True positives, false positives and false negatives at one threshold.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct MatchCounts {
    /// Test items matched to a reference item.
    pub tp: u64,
    /// Test items matched to none.
    pub fp: u64,
    /// Reference items no test item matched.
    pub fn_: u64,
}

impl MatchCounts {
    /// `tp / (tp + fp)`; `None` without test items.
    pub fn precision(&self) -> Option<f64> {
        let d = self.tp + self.fp;
        (d > 0).then(|| self.tp as f64 / d as f64)
    }

    /// `tp / (tp + fn)`; `None` without reference items.
    pub fn recall(&self) -> Option<f64> {
        let d = self.tp + self.fn_;
        (d > 0).then(|| self.tp as f64 / d as f64)
    }

    /// `2 tp / (2 tp + fp + fn)` (the harmonic mean of precision and recall, 0 when either is
    /// 0 or missing); `None` when neither side had any item.
    pub fn f1(&self) -> Option<f64> {
        let d = 2 * self.tp + self.fp + self.fn_;
        (d > 0).then(|| 2.0 * self.tp as f64 / d as f64)
    }

    fn to_json(self) -> Value {
        json!({
            "tp": self.tp,
            "fp": self.fp,
            "fn": self.fn_,
            "precision": opt(self.precision()),
            "recall": opt(self.recall()),
            "f1": opt(self.f1()),
        })
    }
}

/// Detection agreement: [`MatchCounts`] at each centre-distance threshold.
///
/// Matching (nuScenes-style, per frame and per threshold): test boxes in order of score,
/// highest first (equal scores in input order, NaN scores last); each takes the nearest
/// still-unmatched reference box of the same class whose centre lies within the threshold in
/// the ground plane (`hypot(dx, dy) <= threshold`; equal distances to the earlier reference).
/// A box with a non-finite centre never matches.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DetAgreement {
    thresholds: Vec<f32>,
    counts: Vec<MatchCounts>,
    frames: u64,
    reference_boxes: u64,
    test_boxes: u64,
}

/// DESIGN section 6's detection thresholds, metres.
pub const DET_THRESHOLDS_M: [f32; 2] = [0.5, 2.0];

impl DetAgreement {
    /// Nothing compared yet; the first [`add`](Self::add) fixes the thresholds.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one frame. `max_dist_m` must be the same list on every call (finite, `>= 0`);
    /// otherwise errors and adds nothing.
    pub fn add(&mut self, reference: &[Box3d], test: &[Box3d], max_dist_m: &[f32]) -> Result<()> {
        if let Some(t) = max_dist_m.iter().find(|t| !(t.is_finite() && **t >= 0.0)) {
            return Err(Error::invalid(format!(
                "detection threshold {t} m must be finite and >= 0"
            )));
        }
        if self.frames == 0 && self.thresholds.is_empty() {
            self.thresholds = max_dist_m.to_vec();
            self.counts = vec![MatchCounts::default(); max_dist_m.len()];
        } else if self.thresholds != max_dist_m {
            return Err(Error::invalid(format!(
                "detection thresholds {max_dist_m:?} differ from the earlier frames' {:?}",
                self.thresholds
            )));
        }
        let mut order: Vec<usize> = (0..test.len()).collect();
        let key = |s: f32| if s.is_nan() { f32::NEG_INFINITY } else { s };
        order.sort_by(|&a, &b| key(test[b].score).total_cmp(&key(test[a].score)));
        let mut used = vec![false; reference.len()];
        for (k, &thr) in max_dist_m.iter().enumerate() {
            used.fill(false);
            let thr = thr as f64;
            let mut tp = 0u64;
            for &ti in &order {
                let t = &test[ti];
                let mut best: Option<(f64, usize)> = None;
                for (ri, r) in reference.iter().enumerate() {
                    if used[ri] || r.class != t.class {
                        continue;
                    }
                    let dx = t.center[0] as f64 - r.center[0] as f64;
                    let dy = t.center[1] as f64 - r.center[1] as f64;
                    let d = dx.hypot(dy);
                    if d <= thr && best.is_none_or(|(bd, _)| d < bd) {
                        best = Some((d, ri));
                    }
                }
                if let Some((_, ri)) = best {
                    used[ri] = true;
                    tp += 1;
                }
            }
            let c = &mut self.counts[k];
            c.tp += tp;
            c.fp += test.len() as u64 - tp;
            c.fn_ += reference.len() as u64 - tp;
        }
        self.frames += 1;
        self.reference_boxes += reference.len() as u64;
        self.test_boxes += test.len() as u64;
        Ok(())
    }

    /// The thresholds (metres), in the order given.
    pub fn thresholds(&self) -> &[f32] {
        &self.thresholds
    }

    /// The counts at threshold `k`; `None` past the thresholds.
    pub fn counts(&self, k: usize) -> Option<MatchCounts> {
        self.counts.get(k).copied()
    }

    /// F1 at threshold `k`; `None` when both sides had no boxes at all (or `k` is past the
    /// thresholds).
    pub fn f1(&self, k: usize) -> Option<f64> {
        self.counts(k)?.f1()
    }

    /// Precision at threshold `k`.
    pub fn precision(&self, k: usize) -> Option<f64> {
        self.counts(k)?.precision()
    }

    /// Recall at threshold `k`.
    pub fn recall(&self, k: usize) -> Option<f64> {
        self.counts(k)?.recall()
    }

    /// Frames added.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// `{"frames", "reference_boxes", "test_boxes", "thresholds": [{"max_dist_m", "tp", "fp",
    /// "fn", "precision", "recall", "f1"}]}`.
    pub fn to_json(&self) -> Value {
        let per: Vec<Value> = self
            .thresholds
            .iter()
            .zip(&self.counts)
            .map(|(&t, c)| {
                let mut v = c.to_json();
                v["max_dist_m"] = num(t as f64);
                v
            })
            .collect();
        json!({
            "frames": self.frames,
            "reference_boxes": self.reference_boxes,
            "test_boxes": self.test_boxes,
            "thresholds": per,
        })
    }
}

/// Intersection and union counts per class.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
struct IouCounts {
    inter: Vec<u64>,
    union: Vec<u64>,
}

impl IouCounts {
    fn iou(&self, k: usize) -> Option<f64> {
        let u = *self.union.get(k)?;
        (u > 0).then(|| self.inter[k] as f64 / u as f64)
    }

    /// Mean IoU over the classes `keep` accepts that have a non-empty union.
    fn mean(&self, keep: impl Fn(usize) -> bool) -> Option<f64> {
        let v: Vec<f64> = (0..self.union.len())
            .filter(|&k| keep(k))
            .filter_map(|k| self.iou(k))
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    }

    fn to_json(&self) -> Value {
        let per: Vec<Value> = (0..self.union.len())
            .map(|k| {
                json!({
                    "intersection": self.inter[k],
                    "union": self.union[k],
                    "iou": opt(self.iou(k)),
                })
            })
            .collect();
        Value::Array(per)
    }
}

/// Map agreement: per class, cells where both masks have the class (intersection) and cells
/// where either has it (union), summed over frames. Both masks are the decoder's (thresholded
/// at probability 0.5, bit `k` = class `k`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MapAgreement {
    classes: Option<usize>,
    counts: IouCounts,
    frames: u64,
}

impl MapAgreement {
    /// Nothing compared yet; the first frame fixes the number of classes.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one frame's map masks. Errors (adding nothing) when the grids, mask lengths or
    /// class counts differ, or differ from the earlier frames.
    pub fn add(&mut self, reference: &Decoded, test: &Decoded) -> Result<()> {
        if reference.map_size != test.map_size {
            return Err(Error::invalid(format!(
                "map agreement: reference grid {:?}, test {:?}",
                reference.map_size, test.map_size
            )));
        }
        let (r, c) = reference.map_size;
        let cells = r
            .checked_mul(c)
            .ok_or_else(|| Error::invalid("map grid size overflows"))?;
        if reference.map_mask.len() != cells {
            return Err(Error::invalid(format!(
                "map agreement: reference mask has {} cells, grid {r} x {c}",
                reference.map_mask.len()
            )));
        }
        if reference.map_stats.classes != test.map_stats.classes {
            return Err(Error::invalid(format!(
                "map agreement: reference has {} classes, test {}",
                reference.map_stats.classes, test.map_stats.classes
            )));
        }
        self.add_masks(
            &reference.map_mask,
            &test.map_mask,
            reference.map_stats.classes,
        )
    }

    /// Adds one frame given as masks (one byte per cell, bit `k` = class `k`, `classes <= 8`).
    pub fn add_masks(&mut self, reference: &[u8], test: &[u8], classes: usize) -> Result<()> {
        if reference.len() != test.len() {
            return Err(Error::invalid(format!(
                "map agreement: reference mask has {} cells, test {}",
                reference.len(),
                test.len()
            )));
        }
        if classes > 8 {
            return Err(Error::invalid(format!(
                "map agreement: {classes} classes do not fit a byte mask"
            )));
        }
        match self.classes {
            Some(k) if k != classes => {
                return Err(Error::invalid(format!(
                    "map agreement: {classes} classes, earlier frames had {k}"
                )))
            }
            Some(_) => {}
            None => {
                self.classes = Some(classes);
                self.counts = IouCounts {
                    inter: vec![0; classes],
                    union: vec![0; classes],
                };
            }
        }
        let mut inter = [0u64; 8];
        let mut union = [0u64; 8];
        for (&a, &b) in reference.iter().zip(test) {
            let (i, u) = (a & b, a | b);
            for k in 0..classes {
                inter[k] += u64::from(i >> k & 1);
                union[k] += u64::from(u >> k & 1);
            }
        }
        for k in 0..classes {
            self.counts.inter[k] += inter[k];
            self.counts.union[k] += union[k];
        }
        self.frames += 1;
        Ok(())
    }

    /// Classes (once a frame was added).
    pub fn classes(&self) -> usize {
        self.classes.unwrap_or(0)
    }

    /// IoU of class `k`; `None` when its union is empty over all frames (or no such class).
    pub fn iou(&self, k: usize) -> Option<f64> {
        self.counts.iou(k)
    }

    /// Mean IoU over the classes with a non-empty union; `None` if there is none.
    pub fn miou(&self) -> Option<f64> {
        self.counts.mean(|_| true)
    }

    /// `{"frames", "miou", "classes": [{"intersection", "union", "iou"}]}`.
    pub fn to_json(&self) -> Value {
        json!({
            "frames": self.frames,
            "miou": opt(self.miou()),
            "classes": self.counts.to_json(),
        })
    }
}

/// BEVLaneDet's match distance: a point is near a lane within this many metres.
pub const LANE_MATCH_DIST_M: f32 = 1.5;

/// BEVLaneDet's match fraction: a test lane matches when at least this share of its points
/// are near the reference lane.
pub const LANE_MATCH_FRACTION: f64 = 0.75;

/// Distance from `p` to the segment `a`-`b` (or the point `a` when `a == b`).
fn point_segment_dist(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (cx, cy) = (a[0] + t * dx, a[1] + t * dy);
    (p[0] - cx).hypot(p[1] - cy)
}

/// Distance from `p` to the polyline `line` (its segments; a single point is its own line);
/// infinite for an empty line.
pub fn point_polyline_dist(p: [f32; 2], line: &[[f32; 2]]) -> f64 {
    let f = |q: [f32; 2]| [q[0] as f64, q[1] as f64];
    let p = f(p);
    match line {
        [] => f64::INFINITY,
        [a] => point_segment_dist(p, f(*a), f(*a)),
        _ => line
            .windows(2)
            .map(|w| point_segment_dist(p, f(w[0]), f(w[1])))
            .fold(f64::INFINITY, f64::min),
    }
}

/// Lane agreement by the BEVLaneDet rule, counts summed over frames.
///
/// A test lane matches a reference lane when at least `min_fraction` (0.75) of the test lane's
/// points lie within `dist_m` (1.5 m) of the reference polyline; lanes of any class may match
/// (the F-score is geometric; `class_agree` counts matched pairs of equal class). Matching is
/// one-to-one and greedy: candidate pairs by falling near-fraction (ties: lower test index,
/// then lower reference index). A test lane without points never matches.
#[derive(Debug, Clone, PartialEq)]
pub struct LaneAgreement {
    dist_m: f32,
    min_fraction: f64,
    matched: u64,
    class_agree: u64,
    reference_lanes: u64,
    test_lanes: u64,
    frames: u64,
}

impl Default for LaneAgreement {
    fn default() -> Self {
        Self::new()
    }
}

impl LaneAgreement {
    /// Nothing compared yet; BEVLaneDet's 1.5 m and 75 %.
    pub fn new() -> Self {
        Self {
            dist_m: LANE_MATCH_DIST_M,
            min_fraction: LANE_MATCH_FRACTION,
            matched: 0,
            class_agree: 0,
            reference_lanes: 0,
            test_lanes: 0,
            frames: 0,
        }
    }

    /// Nothing compared yet, with another distance (finite, `> 0`) and fraction (`(0, 1]`).
    pub fn with_rule(dist_m: f32, min_fraction: f64) -> Result<Self> {
        if !(dist_m.is_finite() && dist_m > 0.0) {
            return Err(Error::invalid(format!(
                "lane match distance {dist_m} must be finite and > 0"
            )));
        }
        if !(min_fraction > 0.0 && min_fraction <= 1.0) {
            return Err(Error::invalid(format!(
                "lane match fraction {min_fraction} must be in (0, 1]"
            )));
        }
        Ok(Self {
            dist_m,
            min_fraction,
            ..Self::new()
        })
    }

    /// The share of `test`'s points within the match distance of `reference` (0 for a lane
    /// without points).
    pub fn near_fraction(&self, test: &LanePolyline, reference: &LanePolyline) -> f64 {
        if test.points.is_empty() {
            return 0.0;
        }
        let d = self.dist_m as f64;
        let near = test
            .points
            .iter()
            .filter(|&&p| point_polyline_dist(p, &reference.points) <= d)
            .count();
        near as f64 / test.points.len() as f64
    }

    /// Adds one frame's lanes.
    pub fn add(&mut self, reference: &[LanePolyline], test: &[LanePolyline]) {
        let mut pairs = Vec::new();
        for (ti, t) in test.iter().enumerate() {
            for (ri, r) in reference.iter().enumerate() {
                let f = self.near_fraction(t, r);
                if f >= self.min_fraction {
                    pairs.push((f, ti, ri));
                }
            }
        }
        pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut t_used = vec![false; test.len()];
        let mut r_used = vec![false; reference.len()];
        for (_, ti, ri) in pairs {
            if t_used[ti] || r_used[ri] {
                continue;
            }
            t_used[ti] = true;
            r_used[ri] = true;
            self.matched += 1;
            if test[ti].class == reference[ri].class {
                self.class_agree += 1;
            }
        }
        self.reference_lanes += reference.len() as u64;
        self.test_lanes += test.len() as u64;
        self.frames += 1;
    }

    /// Matched pairs so far.
    pub fn matched(&self) -> u64 {
        self.matched
    }

    /// Matched pairs whose classes agree.
    pub fn class_agree(&self) -> u64 {
        self.class_agree
    }

    /// Matched / test lanes; `None` without test lanes.
    pub fn precision(&self) -> Option<f64> {
        (self.test_lanes > 0).then(|| self.matched as f64 / self.test_lanes as f64)
    }

    /// Matched / reference lanes; `None` without reference lanes.
    pub fn recall(&self) -> Option<f64> {
        (self.reference_lanes > 0).then(|| self.matched as f64 / self.reference_lanes as f64)
    }

    /// Harmonic mean of precision and recall, `2 matched / (test + reference lanes)` (0 when
    /// one side had lanes and none matched); `None` when both sides had no lanes.
    pub fn f_score(&self) -> Option<f64> {
        let d = self.test_lanes + self.reference_lanes;
        (d > 0).then(|| 2.0 * self.matched as f64 / d as f64)
    }

    /// `{"frames", "reference_lanes", "test_lanes", "matched", "class_agree", "precision",
    /// "recall", "f_score"}`.
    pub fn to_json(&self) -> Value {
        json!({
            "frames": self.frames,
            "reference_lanes": self.reference_lanes,
            "test_lanes": self.test_lanes,
            "matched": self.matched,
            "class_agree": self.class_agree,
            "precision": opt(self.precision()),
            "recall": opt(self.recall()),
            "f_score": opt(self.f_score()),
        })
    }
}

/// Occupancy agreement: per class, voxels where both sides have the class (intersection) and
/// voxels where either has it (union), summed over frames; mIoU over the non-free classes with
/// a non-empty union (17 for the 18-class presets).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OccAgreement {
    classes: usize,
    free_class: u8,
    counts: IouCounts,
    frames: u64,
}

impl OccAgreement {
    /// Nothing compared yet, for `classes` voxel classes (1..=256) of which `free_class` is
    /// free space.
    pub fn new(classes: usize, free_class: u8) -> Result<Self> {
        if classes == 0 || classes > 256 || usize::from(free_class) >= classes {
            return Err(Error::invalid(format!(
                "occupancy agreement: {classes} classes with free class {free_class}"
            )));
        }
        Ok(Self {
            classes,
            free_class,
            counts: IouCounts {
                inter: vec![0; classes],
                union: vec![0; classes],
            },
            frames: 0,
        })
    }

    /// For the decoder settings `cfg` (`DecodeSpec::occ`).
    pub fn from_config(cfg: &quadbev_core::decode::occ::OccConfig) -> Result<Self> {
        Self::new(cfg.classes, cfg.free_class)
    }

    /// Adds one frame's voxels. Errors (adding nothing) when the volumes differ in size or a
    /// voxel class is `>= classes`.
    pub fn add(&mut self, reference: &Decoded, test: &Decoded) -> Result<()> {
        if reference.occ_size != test.occ_size {
            return Err(Error::invalid(format!(
                "occupancy agreement: reference volume {:?}, test {:?}",
                reference.occ_size, test.occ_size
            )));
        }
        self.add_voxels(&reference.voxels, &test.voxels)
    }

    /// Adds one frame given as voxel classes.
    pub fn add_voxels(&mut self, reference: &[u8], test: &[u8]) -> Result<()> {
        if reference.len() != test.len() {
            return Err(Error::invalid(format!(
                "occupancy agreement: reference has {} voxels, test {}",
                reference.len(),
                test.len()
            )));
        }
        let bad = reference
            .iter()
            .chain(test)
            .find(|&&v| usize::from(v) >= self.classes);
        if let Some(v) = bad {
            return Err(Error::invalid(format!(
                "occupancy agreement: voxel class {v} not below {}",
                self.classes
            )));
        }
        for (&a, &b) in reference.iter().zip(test) {
            let (a, b) = (usize::from(a), usize::from(b));
            self.counts.union[a] += 1;
            if a == b {
                self.counts.inter[a] += 1;
            } else {
                self.counts.union[b] += 1;
            }
        }
        self.frames += 1;
        Ok(())
    }

    /// IoU of class `k`; `None` when its union is empty over all frames (or no such class).
    pub fn iou(&self, k: usize) -> Option<f64> {
        self.counts.iou(k)
    }

    /// Mean IoU over the non-free classes with a non-empty union; `None` if there is none.
    pub fn miou(&self) -> Option<f64> {
        let free = usize::from(self.free_class);
        self.counts.mean(|k| k != free)
    }

    /// `{"frames", "free_class", "miou", "classes": [{"intersection", "union", "iou"}]}`.
    pub fn to_json(&self) -> Value {
        json!({
            "frames": self.frames,
            "free_class": self.free_class,
            "miou": opt(self.miou()),
            "classes": self.counts.to_json(),
        })
    }
}

/// The four task metrics over pairs of decoded frames (float reference, INT8 test), detection
/// at [`DET_THRESHOLDS_M`].
#[derive(Debug, Clone, PartialEq)]
pub struct TaskAgreement {
    /// Detection F1.
    pub det: DetAgreement,
    /// Map IoU.
    pub map: MapAgreement,
    /// Lane F-score.
    pub lane: LaneAgreement,
    /// Occupancy mIoU.
    pub occ: OccAgreement,
}

impl TaskAgreement {
    /// Nothing compared yet, for the heads `spec` describes.
    pub fn new(spec: &DecodeSpec) -> Result<Self> {
        Ok(Self {
            det: DetAgreement::new(),
            map: MapAgreement::new(),
            lane: LaneAgreement::new(),
            occ: OccAgreement::from_config(&spec.occ)?,
        })
    }

    /// Adds one frame to all four; on any error nothing is added.
    pub fn add(&mut self, reference: &Decoded, test: &Decoded) -> Result<()> {
        let mut next = self.clone();
        next.det
            .add(&reference.boxes, &test.boxes, &DET_THRESHOLDS_M)?;
        next.map.add(reference, test)?;
        next.lane.add(&reference.lanes, &test.lanes);
        next.occ.add(reference, test)?;
        *self = next;
        Ok(())
    }

    /// `{"detection", "map", "lane", "occupancy"}`, each its metric's `to_json`.
    pub fn to_json(&self) -> Value {
        json!({
            "detection": self.det.to_json(),
            "map": self.map.to_json(),
            "lane": self.lane.to_json(),
            "occupancy": self.occ.to_json(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn sqnr_of_known_noise() {
        // err = 0.1 f: sum e^2 = 0.01 sum f^2, 10 log10(100) = 20 dB.
        let f: Vec<f32> = (0..1000).map(|i| ((i as f32) * 0.37).sin() * 3.0).collect();
        let q: Vec<f32> = f.iter().map(|&v| v - 0.1 * v).collect();
        let mut a = TensorAgreement::new();
        a.add(&f, &q).unwrap();
        assert!((a.sqnr_db() - 20.0).abs() < 1e-4, "{}", a.sqnr_db());
        assert_eq!(a.count(), 1000);
        let max = f.iter().map(|v| (0.1 * v).abs() as f64).fold(0.0, f64::max);
        assert!((a.max_abs() - max).abs() < 1e-6);
        // Same direction: cosine 1.
        assert!(close(a.cosine(), 1.0));
    }

    #[test]
    fn quantized_test_side() {
        // Scale 0.5, zero point 10: x = 14 is 2.0, x = 9 is -0.5.
        let q = Quant::new(0.5, 10).unwrap();
        let mut a = TensorAgreement::new();
        a.add_quantized(&[2.0, -0.25], &[14, 9], q).unwrap();
        assert_eq!(a.max_abs(), 0.25);
        // sum f^2 = 4.0625, sum e^2 = 0.0625 -> 10 log10(65).
        assert!(close(a.sqnr_db(), 10.0 * 65f64.log10()));
        assert!(a.add_quantized(&[1.0], &[], q).is_err());
    }

    #[test]
    fn cosine_cases() {
        let cos = |f: &[f32], q: &[f32]| {
            let mut a = TensorAgreement::new();
            a.add(f, q).unwrap();
            a.cosine()
        };
        assert!(close(cos(&[1.0, 0.0], &[0.0, 2.0]), 0.0));
        assert!(close(cos(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]), 1.0));
        assert!(close(cos(&[1.0, 2.0, 3.0], &[-2.0, -4.0, -6.0]), -1.0));
        // 45 degrees.
        assert!(close(cos(&[1.0, 0.0], &[1.0, 1.0]), 0.5f64.sqrt()));
        assert_eq!(cos(&[0.0, 0.0], &[0.0, 0.0]), 1.0);
        assert_eq!(cos(&[0.0, 0.0], &[1.0, 0.0]), 0.0);
        assert_eq!(cos(&[1.0, 0.0], &[0.0, 0.0]), 0.0);
    }

    #[test]
    fn tensor_edge_cases_and_json() {
        let mut a = TensorAgreement::new();
        assert!(a.add(&[1.0], &[1.0, 2.0]).is_err());
        assert_eq!(a.count(), 0);
        a.add(&[1.0, -2.0], &[1.0, -2.0]).unwrap();
        assert_eq!(a.sqnr_db(), f64::INFINITY);
        let j = a.to_json();
        assert_eq!(j["sqnr_db"], SQNR_JSON_CAP_DB);
        assert_eq!(j["cosine"], 1.0);
        assert_eq!(j["max_abs"], 0.0);
        assert_eq!(j["count"], 2);
        // All-zero reference, non-zero test: -inf dB.
        let mut z = TensorAgreement::new();
        z.add(&[0.0, 0.0], &[0.5, 0.0]).unwrap();
        assert_eq!(z.sqnr_db(), f64::NEG_INFINITY);
        assert_eq!(z.to_json()["sqnr_db"], -SQNR_JSON_CAP_DB);
        // Non-finite values: counted, metrics NaN, JSON null.
        let mut n = TensorAgreement::new();
        n.add(&[1.0, f32::NAN], &[1.0, 1.0]).unwrap();
        assert_eq!((n.count(), n.non_finite()), (1, 1));
        assert!(n.sqnr_db().is_nan());
        let j = n.to_json();
        assert!(j["sqnr_db"].is_null() && j["cosine"].is_null() && j["max_abs"].is_null());
        assert_eq!(j["non_finite"], 1);
    }

    #[test]
    fn tensor_two_frames_equal_concatenation() {
        let f1 = [1.0f32, -2.0, 3.5, 0.25];
        let q1 = [1.1f32, -1.9, 3.0, 0.0];
        let f2 = [7.0f32, -0.5];
        let q2 = [6.5f32, -0.5];
        let mut two = TensorAgreement::new();
        two.add(&f1, &q1).unwrap();
        two.add(&f2, &q2).unwrap();
        let mut one = TensorAgreement::new();
        let f: Vec<f32> = f1.iter().chain(&f2).copied().collect();
        let q: Vec<f32> = q1.iter().chain(&q2).copied().collect();
        one.add(&f, &q).unwrap();
        assert_eq!(two, one);
        assert_eq!(two.max_abs(), 0.5);
        // A per-frame average of SQNRs would differ from the pooled value: 17.2 and 22.9 dB
        // average 20.06, the pooled 66.5625 / 0.5825 is 20.6 dB.
        let mut a1 = TensorAgreement::new();
        a1.add(&f1, &q1).unwrap();
        let mut a2 = TensorAgreement::new();
        a2.add(&f2, &q2).unwrap();
        assert!((0.5 * (a1.sqnr_db() + a2.sqnr_db()) - one.sqnr_db()).abs() > 0.3);
    }

    fn bx(class: u8, score: f32, x: f32, y: f32) -> Box3d {
        Box3d {
            class,
            score,
            center: [x, y, 1.0],
            size: [4.0, 2.0, 1.5],
            yaw: 0.0,
            velocity: [0.0, 0.0],
            cell: 0,
        }
    }

    #[test]
    fn detection_counts_at_two_thresholds() {
        // Reference: car at (0, 0), car at (10, 0), pedestrian (class 8) at (20, 0).
        let reference = [
            bx(0, 0.9, 0.0, 0.0),
            bx(0, 0.8, 10.0, 0.0),
            bx(8, 0.7, 20.0, 0.0),
        ];
        // Test: a car 0.4 m off the first (3-4-5 triangle scaled: 0.24, 0.32), a car 1.0 m off
        // the second, a truck (class 1) on the pedestrian: a wrong class never matches.
        let test = [
            bx(0, 0.9, 0.24, 0.32),
            bx(0, 0.6, 10.0, 1.0),
            bx(1, 0.5, 20.0, 0.0),
        ];
        let mut d = DetAgreement::new();
        d.add(&reference, &test, &DET_THRESHOLDS_M).unwrap();
        // 0.5 m: tp 1, fp 2, fn 2 -> F1 = 2 / (2 + 4) = 1/3.
        assert_eq!(
            d.counts(0),
            Some(MatchCounts {
                tp: 1,
                fp: 2,
                fn_: 2
            })
        );
        assert!(close(d.f1(0).unwrap(), 1.0 / 3.0));
        // 2 m: tp 2, fp 1, fn 1 -> F1 = 4 / 6.
        assert_eq!(
            d.counts(1),
            Some(MatchCounts {
                tp: 2,
                fp: 1,
                fn_: 1
            })
        );
        assert!(close(d.f1(1).unwrap(), 2.0 / 3.0));
        assert!(close(d.precision(1).unwrap(), 2.0 / 3.0));
        assert_eq!(d.f1(2), None);
        // A second frame with nothing on either side changes nothing; other thresholds error.
        d.add(&[], &[], &DET_THRESHOLDS_M).unwrap();
        assert!(close(d.f1(1).unwrap(), 2.0 / 3.0));
        assert!(d.add(&[], &[], &[1.0]).is_err());
        assert!(d.add(&[], &[], &[f32::NAN, 2.0]).is_err());
        assert_eq!(d.frames(), 2);
        let j = d.to_json();
        assert_eq!(j["thresholds"][0]["tp"], 1);
        assert_eq!(j["thresholds"][1]["max_dist_m"], 2.0);
        assert_eq!(j["thresholds"][1]["fn"], 1);
    }

    #[test]
    fn detection_greedy_by_score_and_empty() {
        // One reference car at (0, 0); two test cars at 0.3 m (score 0.4) and 0.1 m (0.9). The
        // higher score takes the reference although the first in input order is also in reach.
        let reference = [bx(0, 0.9, 0.0, 0.0)];
        let test = [bx(0, 0.4, 0.3, 0.0), bx(0, 0.9, 0.1, 0.0)];
        let mut d = DetAgreement::new();
        d.add(&reference, &test, &[0.5]).unwrap();
        assert_eq!(
            d.counts(0),
            Some(MatchCounts {
                tp: 1,
                fp: 1,
                fn_: 0
            })
        );
        // Greedy by score, not globally optimal: references at x = 0 and 1, the best-scored
        // test box at x = 0.5 is 0.5 m (exactly, binary fractions) from both and takes the
        // earlier; the box at x = -0.25 then has nothing left within 0.5 m (the other
        // reference is 1.25 m away), although the other assignment would match both.
        let reference = [bx(0, 0.9, 0.0, 0.0), bx(0, 0.9, 1.0, 0.0)];
        let test = [bx(0, 0.9, 0.5, 0.0), bx(0, 0.5, -0.25, 0.0)];
        let mut g = DetAgreement::new();
        g.add(&reference, &test, &[0.5]).unwrap();
        assert_eq!(
            g.counts(0),
            Some(MatchCounts {
                tp: 1,
                fp: 1,
                fn_: 1
            })
        );
        let mut e = DetAgreement::new();
        e.add(&[], &[], &DET_THRESHOLDS_M).unwrap();
        assert_eq!(e.f1(0), None);
        // Only test boxes: F1 0, precision 0, recall undefined.
        e.add(&[], &[bx(0, 0.5, 0.0, 0.0)], &DET_THRESHOLDS_M)
            .unwrap();
        assert_eq!(e.f1(0), Some(0.0));
        assert_eq!(e.recall(0), None);
        assert!(e.to_json()["thresholds"][0]["recall"].is_null());
    }

    #[test]
    fn map_iou_per_class() {
        // 4 cells, 2 classes. Class 0: reference {0, 1}, test {1, 2} -> I 1, U 3.
        // Class 1: reference {3}, test {3} -> I 1, U 1. Class 2: empty -> None.
        let reference = [0b01, 0b01, 0b00, 0b10];
        let test = [0b00, 0b01, 0b01, 0b10];
        let mut m = MapAgreement::new();
        m.add_masks(&reference, &test, 3).unwrap();
        assert!(close(m.iou(0).unwrap(), 1.0 / 3.0));
        assert_eq!(m.iou(1), Some(1.0));
        assert_eq!(m.iou(2), None);
        assert!(close(m.miou().unwrap(), (1.0 / 3.0 + 1.0) / 2.0));
        // A second frame: class 0 I 0 U 1 -> totals I 1 U 4 (not the mean of 1/3 and 0).
        m.add_masks(&[0b01], &[0b00], 3).unwrap();
        assert!(close(m.iou(0).unwrap(), 0.25));
        assert!(m.add_masks(&[0], &[0], 2).is_err());
        assert!(m.add_masks(&[0, 0], &[0], 3).is_err());
        let j = m.to_json();
        assert_eq!(j["classes"][0]["union"], 4);
        assert!(j["classes"][2]["iou"].is_null());
        assert_eq!(MapAgreement::new().miou(), None);
    }

    fn decoded(map: (usize, usize), mask: Vec<u8>, classes: usize, voxels: Vec<u8>) -> Decoded {
        Decoded {
            boxes: Vec::new(),
            det_stats: Default::default(),
            det_classes: 0,
            lanes: Vec::new(),
            lane_stats: Default::default(),
            map_mask: mask,
            map_size: map,
            map_stats: quadbev_core::decode::map::MapStats {
                classes,
                ..Default::default()
            },
            occ_size: (1, 1, voxels.len()),
            voxels,
            occ_stats: Default::default(),
        }
    }

    #[test]
    fn map_and_occ_from_decoded() {
        let a = decoded((1, 2), vec![0b11, 0b01], 2, vec![0, 1, 17, 17]);
        let b = decoded((1, 2), vec![0b01, 0b01], 2, vec![0, 2, 17, 1]);
        let mut m = MapAgreement::new();
        m.add(&a, &b).unwrap();
        // Class 0 in both cells of both; class 1 only in the reference's first cell.
        assert_eq!(m.iou(0), Some(1.0));
        assert_eq!(m.iou(1), Some(0.0));
        let c = decoded((2, 1), vec![0, 0], 2, vec![0, 1, 17, 17]);
        assert!(m.add(&a, &c).is_err());
        let mut o = OccAgreement::new(18, 17).unwrap();
        o.add(&a, &b).unwrap();
        // Class 0: I 1 U 1; class 1: reference voxel 1, test voxel 3 -> I 0 U 2; class 2: I 0
        // U 1; free (17): I 1 U 2, left out of the mIoU.
        assert_eq!(o.iou(0), Some(1.0));
        assert_eq!(o.iou(1), Some(0.0));
        assert_eq!(o.iou(2), Some(0.0));
        assert_eq!(o.iou(17), Some(0.5));
        assert!(close(o.miou().unwrap(), 1.0 / 3.0));
        assert_eq!(o.iou(5), None);
    }

    #[test]
    fn occupancy_accumulates_and_checks() {
        let mut o = OccAgreement::new(4, 3).unwrap();
        assert_eq!(o.miou(), None);
        // Only free space: no non-free class has a union.
        o.add_voxels(&[3, 3], &[3, 3]).unwrap();
        assert_eq!(o.miou(), None);
        assert_eq!(o.iou(3), Some(1.0));
        o.add_voxels(&[0, 1, 3], &[0, 0, 3]).unwrap();
        // Class 0: I 1 U 2; class 1: I 0 U 1 -> mIoU (0.5 + 0) / 2.
        assert!(close(o.miou().unwrap(), 0.25));
        assert!(o.add_voxels(&[4], &[0]).is_err());
        assert!(o.add_voxels(&[0], &[0, 0]).is_err());
        assert!(close(o.miou().unwrap(), 0.25));
        assert!(OccAgreement::new(4, 4).is_err());
        assert!(OccAgreement::new(0, 0).is_err());
        let j = o.to_json();
        assert_eq!(j["frames"], 2);
        assert!(j["classes"][2]["iou"].is_null());
        // The same frames as one frame.
        let mut one = OccAgreement::new(4, 3).unwrap();
        one.add_voxels(&[3, 3, 0, 1, 3], &[3, 3, 0, 0, 3]).unwrap();
        assert_eq!(one.counts, o.counts);
    }

    fn lane(points: Vec<[f32; 2]>) -> LanePolyline {
        LanePolyline {
            class: 0,
            cells: points.len(),
            points,
            truncated: false,
        }
    }

    /// A straight lane along x from 0 to 20 m at lateral offset `y`, one point per metre.
    fn straight(y: f32) -> LanePolyline {
        lane((0..=20).map(|x| [x as f32, y]).collect())
    }

    #[test]
    fn polyline_distance() {
        let l = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]];
        assert!(close(point_polyline_dist([5.0, 2.0], &l), 2.0));
        assert!(close(point_polyline_dist([12.0, 5.0], &l), 2.0));
        // Beyond the end: distance to the end point.
        assert!(close(point_polyline_dist([-3.0, 4.0], &l), 5.0));
        assert!(close(point_polyline_dist([3.0, 4.0], &[[0.0, 0.0]]), 5.0));
        assert_eq!(point_polyline_dist([0.0, 0.0], &[]), f64::INFINITY);
    }

    #[test]
    fn lane_match_rule() {
        let reference = straight(0.0);
        let mut a = LaneAgreement::new();
        // 1.0 m off: every point within 1.5 m -> match.
        a.add(std::slice::from_ref(&reference), &[straight(1.0)]);
        assert_eq!(a.matched(), 1);
        assert_eq!(a.f_score(), Some(1.0));
        // 2.0 m off: no point within 1.5 m -> no match.
        let mut b = LaneAgreement::new();
        b.add(std::slice::from_ref(&reference), &[straight(2.0)]);
        assert_eq!(b.matched(), 0);
        assert_eq!(b.f_score(), Some(0.0));
        // 20 points, 14 at 1.0 m (70 %) and 6 at 3.0 m: below 75 % -> no match; 15 near
        // (75 %) -> match.
        let mixed = |near: usize| {
            lane(
                (0..20)
                    .map(|i| [i as f32, if i < near { 1.0 } else { 3.0 }])
                    .collect(),
            )
        };
        let mut c = LaneAgreement::new();
        assert!(close(c.near_fraction(&mixed(14), &reference), 0.7));
        c.add(std::slice::from_ref(&reference), &[mixed(14)]);
        assert_eq!(c.matched(), 0);
        c.add(std::slice::from_ref(&reference), &[mixed(15)]);
        assert_eq!(c.matched(), 1);
        // Two frames: 1 matched of 2 test and 2 reference lanes -> P = R = F = 0.5.
        assert_eq!(c.precision(), Some(0.5));
        assert_eq!(c.recall(), Some(0.5));
        assert_eq!(c.f_score(), Some(0.5));
        // The rule is on the test lane's points: a short test lane on a long reference
        // matches, the long reference does not match the short one when roles swap.
        let short = lane(vec![[0.0, 0.5], [1.0, 0.5], [2.0, 0.5]]);
        let mut d = LaneAgreement::new();
        d.add(
            std::slice::from_ref(&reference),
            std::slice::from_ref(&short),
        );
        assert_eq!(d.matched(), 1);
        let mut e = LaneAgreement::new();
        e.add(
            std::slice::from_ref(&short),
            std::slice::from_ref(&reference),
        );
        assert_eq!(e.matched(), 0);
    }

    #[test]
    fn lanes_one_to_one_and_empty() {
        // Two test lanes both near one reference: one match, the closer (by fraction) first;
        // a second reference at 10 m matches nothing.
        let reference = [straight(0.0), straight(10.0)];
        let test = [straight(1.0), straight(0.5), straight(-20.0)];
        let mut a = LaneAgreement::new();
        a.add(&reference, &test);
        assert_eq!(a.matched(), 1);
        // P = 1/3, R = 1/2, F = 2 * 1 / (3 + 2) = 0.4 = 2PR / (P + R).
        let (p, r) = (1.0 / 3.0, 0.5);
        assert!(close(a.f_score().unwrap(), 2.0 * p * r / (p + r)));
        assert!(close(a.f_score().unwrap(), 0.4));
        let mut e = LaneAgreement::new();
        assert_eq!(e.f_score(), None);
        e.add(&[], &[]);
        assert_eq!(e.f_score(), None);
        assert!(e.to_json()["f_score"].is_null());
        // A lane without points never matches.
        e.add(&[straight(0.0)], &[lane(vec![])]);
        assert_eq!(e.f_score(), Some(0.0));
        assert!(LaneAgreement::with_rule(0.0, 0.75).is_err());
        assert!(LaneAgreement::with_rule(1.5, 1.5).is_err());
        // A stricter rule rejects the 1.0 m lane.
        let mut s = LaneAgreement::with_rule(0.5, 0.75).unwrap();
        s.add(&[straight(0.0)], &[straight(1.0)]);
        assert_eq!(s.matched(), 0);
    }

    #[test]
    fn task_agreement_over_decoded_frames() {
        let cfg = crate::graph::NetConfig::tiny();
        let spec = DecodeSpec::from_config(&cfg).unwrap();
        let free = spec.occ.free_class;
        let mut r = decoded((1, 2), vec![0b01, 0b00], 1, vec![0, free, free]);
        r.boxes = vec![bx(0, 0.9, 0.0, 0.0)];
        r.lanes = vec![straight(0.0)];
        let mut t = r.clone();
        t.boxes = vec![bx(0, 0.8, 1.0, 0.0)];
        t.voxels = vec![0, 0, free];
        let mut a = TaskAgreement::new(&spec).unwrap();
        a.add(&r, &t).unwrap();
        // The box is 1 m off: F1 0 at 0.5 m, 1 at 2 m.
        assert_eq!(a.det.f1(0), Some(0.0));
        assert_eq!(a.det.f1(1), Some(1.0));
        assert_eq!(a.map.miou(), Some(1.0));
        assert_eq!(a.lane.f_score(), Some(1.0));
        // Class 0: I 1, U 2.
        assert_eq!(a.occ.miou(), Some(0.5));
        // A bad frame (other map grid) adds nothing, to any metric.
        let mut bad = t.clone();
        bad.map_size = (2, 1);
        let before = a.clone();
        assert!(a.add(&r, &bad).is_err());
        assert_eq!(a, before);
        let j = a.to_json();
        assert_eq!(j["detection"]["thresholds"][1]["f1"], 1.0);
        assert_eq!(j["occupancy"]["miou"], 0.5);
        assert_eq!(j["lane"]["f_score"], 1.0);
    }
}
