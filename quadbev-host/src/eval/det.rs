//! Detection against ground truth, the nuScenes way (the devkit's `detection/algo.py`):
//! average precision over the centre-distance thresholds {0.5, 1, 2, 4} m per class, the
//! true-positive errors at 2 m, mAP and NDS.
//!
//! - **Filtering.** Boxes (ground truth and predicted) count when their centre's distance
//!   from the ego in x-y is below the class range of nuScenes' detection config (50 m for
//!   vehicles, 40 m for pedestrians and two-wheelers, 30 m for cones and barriers).
//! - **Matching**, per frame, class and threshold: predictions in falling score order (ties:
//!   the earlier box first), each to the nearest unmatched ground-truth box of its class,
//!   a true positive when that centre distance is below the threshold. Frames are independent,
//!   so this is the devkit's global-order matching.
//! - **AP**: precision at the 101 recall points `0, 0.01, .., 1` (linear interpolation of the
//!   precision-recall points, 0 beyond the highest recall), then the mean of
//!   `max(p - 0.1, 0) / 0.9` over the recall points above 0.1.
//! - **True-positive errors** at 2 m: translation (x-y centre distance, m), scale (1 - the IoU
//!   of the two boxes aligned at one centre and yaw), orientation (smallest yaw difference,
//!   rad; period pi for barriers), velocity (L2 of the x-y velocity difference, m/s): their
//!   cumulative means in score order, resampled at the recall points' confidences, averaged
//!   over the recall points above 0.1 up to the highest recall reached (1.0 when it stays at
//!   or below 0.1). Cones have no orientation or velocity error, barriers no velocity error.
//! - **mAP**: the mean over classes of the mean AP over the four thresholds; **mTP** the mean of
//!   each error over classes.
//! - **NDS** = `(5 mAP + sum over the four errors of (1 - min(1, mTP))) / 9`.
//!
//! Two choices where nuScenes does not carry over, both reported by name in the JSON:
//! the synthetic ground truth has no attributes, so there is no attribute error and NDS has
//! weight 9 instead of 10 (the same score the devkit gives when the attribute error is 0 is
//! not claimed); and a class without any ground-truth box in the evaluated frames has no AP
//! (`null`) and is left out of mAP and mTP, where the devkit scores it 0 (a few held-out
//! scenes need not hold every class).

use serde_json::{json, Value};

use crate::eval::opt;
use crate::scene::classes::OBJECT_CLASSES;
use crate::scene::gt::GtBox;
use crate::{Error, Result};
use quadbev_core::decode::det::Box3d;

/// The centre-distance thresholds of AP, metres.
pub const DIST_THRESHOLDS_M: [f32; 4] = [0.5, 1.0, 2.0, 4.0];

/// The threshold the true-positive errors are measured at (an index into
/// [`DIST_THRESHOLDS_M`]: 2 m).
pub const TP_THRESHOLD: usize = 2;

/// Recall and precision below this are clipped (AP) and errors below this recall ignored.
pub const MIN_RECALL: f64 = 0.1;

/// See [`MIN_RECALL`].
pub const MIN_PRECISION: f64 = 0.1;

/// The true-positive error names, in order.
pub const TP_ERRORS: [&str; 4] = ["trans_err", "scale_err", "orient_err", "vel_err"];

/// nuScenes' class ranges (detection config `detection_cvpr_2019`), metres, in
/// [`OBJECT_CLASSES`] order.
pub const CLASS_RANGE_M: [f32; 10] = [50.0, 50.0, 50.0, 50.0, 50.0, 30.0, 40.0, 40.0, 40.0, 30.0];

/// Recall points of the resampled curves.
const RECALL_POINTS: usize = 101;

/// Index of the barrier and the traffic cone in [`OBJECT_CLASSES`].
const BARRIER: usize = 5;
const TRAFFIC_CONE: usize = 9;

/// One prediction of a class: its score, whether it matched at each threshold, and its
/// errors against the box it matched at [`TP_THRESHOLD`].
#[derive(Debug, Clone, Copy)]
struct Scored {
    score: f32,
    matched: [bool; 4],
    errors: [f64; 4],
}

/// Detection metrics accumulated over frames.
#[derive(Debug, Clone)]
pub struct DetEval {
    /// Per class: the ground-truth boxes counted.
    positives: Vec<u64>,
    /// Per class: every counted prediction.
    scored: Vec<Vec<Scored>>,
    frames: u64,
}

impl Default for DetEval {
    fn default() -> Self {
        Self::new()
    }
}

fn in_range(class: usize, x: f32, y: f32) -> bool {
    CLASS_RANGE_M
        .get(class)
        .is_some_and(|&r| (x * x + y * y).sqrt() < r)
}

fn centre_dist(p: &Box3d, g: &GtBox) -> f64 {
    let (dx, dy) = (
        f64::from(p.center[0] - g.centre[0]),
        f64::from(p.center[1] - g.centre[1]),
    );
    (dx * dx + dy * dy).sqrt()
}

/// The IoU of two boxes placed at one centre with one yaw: the devkit's `scale_iou`.
pub fn aligned_iou(a: [f32; 3], b: [f32; 3]) -> f64 {
    let vol = |s: [f32; 3]| s.iter().map(|&v| f64::from(v.max(0.0))).product::<f64>();
    let inter: f64 = (0..3).map(|k| f64::from(a[k].min(b[k]).max(0.0))).product();
    let union = vol(a) + vol(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// The smallest difference of two yaws for a heading defined up to `period` (2 pi, or pi
/// for a symmetric object): the devkit's `yaw_diff`.
pub fn yaw_diff(a: f32, b: f32, period: f64) -> f64 {
    let d = (f64::from(a) - f64::from(b)).rem_euclid(period);
    d.min(period - d).abs()
}

/// `np.interp(x, xp, fp, left = fp[0], right)` for non-decreasing `xp` (on a run of equal
/// `xp`, the last one's value).
fn interp(x: f64, xp: &[f64], fp: &[f64], right: f64) -> f64 {
    let n = xp.len();
    if n == 0 {
        return right;
    }
    if x < xp[0] {
        return fp[0];
    }
    if x > xp[n - 1] {
        return right;
    }
    // The last j with xp[j] <= x.
    let j = xp.partition_point(|&v| v <= x) - 1;
    if j + 1 >= n || xp[j] == x {
        return fp[j];
    }
    let (x0, x1) = (xp[j], xp[j + 1]);
    fp[j] + (fp[j + 1] - fp[j]) * (x - x0) / (x1 - x0)
}

/// The resampled curves of one class at one threshold.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassCurve {
    /// Precision at the 101 recall points.
    pub precision: Vec<f64>,
    /// Confidence at the recall points (0 beyond the highest recall).
    pub confidence: Vec<f64>,
    /// Each error of [`TP_ERRORS`] at the recall points.
    pub errors: [Vec<f64>; 4],
}

impl ClassCurve {
    fn no_predictions() -> Self {
        ClassCurve {
            precision: vec![0.0; RECALL_POINTS],
            confidence: vec![0.0; RECALL_POINTS],
            errors: std::array::from_fn(|_| vec![1.0; RECALL_POINTS]),
        }
    }

    /// The AP of the curve (the devkit's `calc_ap`).
    pub fn ap(&self) -> f64 {
        let first = (100.0 * MIN_RECALL).round() as usize + 1;
        let p = &self.precision[first.min(self.precision.len())..];
        if p.is_empty() {
            return 0.0;
        }
        p.iter().map(|&v| (v - MIN_PRECISION).max(0.0)).sum::<f64>()
            / p.len() as f64
            / (1.0 - MIN_PRECISION)
    }

    /// Error `k` of [`TP_ERRORS`] (the devkit's `calc_tp`).
    pub fn tp_error(&self, k: usize) -> f64 {
        let first = (100.0 * MIN_RECALL).round() as usize + 1;
        let last = self.confidence.iter().rposition(|&c| c != 0.0).unwrap_or(0);
        if last < first {
            return 1.0;
        }
        let e = &self.errors[k][first..=last];
        e.iter().sum::<f64>() / e.len() as f64
    }
}

impl DetEval {
    /// Nothing evaluated yet.
    pub fn new() -> Self {
        DetEval {
            positives: vec![0; OBJECT_CLASSES.len()],
            scored: vec![Vec::new(); OBJECT_CLASSES.len()],
            frames: 0,
        }
    }

    /// Adds one frame: its predicted boxes and its ground truth. Errors (adding nothing) for a
    /// predicted class outside the 10 nuScenes classes or a non-finite box.
    pub fn add(&mut self, predicted: &[Box3d], truth: &[GtBox]) -> Result<()> {
        let classes = OBJECT_CLASSES.len();
        for p in predicted {
            if usize::from(p.class) >= classes {
                return Err(Error::invalid(format!(
                    "detection eval: predicted class {} beyond the {classes} nuScenes classes",
                    p.class
                )));
            }
            let finite = p.score.is_finite()
                && p.center
                    .iter()
                    .chain(&p.size)
                    .chain(&p.velocity)
                    .all(|v| v.is_finite())
                && p.yaw.is_finite();
            if !finite {
                return Err(Error::invalid(format!(
                    "detection eval: a class-{} box has a non-finite field",
                    p.class
                )));
            }
        }
        for (c, cls) in OBJECT_CLASSES.iter().enumerate() {
            let gts: Vec<&GtBox> = truth
                .iter()
                .filter(|g| g.class == *cls && in_range(c, g.centre[0], g.centre[1]))
                .collect();
            let mut preds: Vec<&Box3d> = predicted
                .iter()
                .filter(|p| usize::from(p.class) == c && in_range(c, p.center[0], p.center[1]))
                .collect();
            // Falling score; the sort is stable, so ties keep the decoder's order.
            preds.sort_by(|a, b| b.score.total_cmp(&a.score));
            let mut scored: Vec<Scored> = preds
                .iter()
                .map(|p| Scored {
                    score: p.score,
                    matched: [false; 4],
                    errors: [0.0; 4],
                })
                .collect();
            for (k, &th) in DIST_THRESHOLDS_M.iter().enumerate() {
                let mut taken = vec![false; gts.len()];
                for (pi, p) in preds.iter().enumerate() {
                    let best = gts
                        .iter()
                        .enumerate()
                        .filter(|(gi, _)| !taken[*gi])
                        .map(|(gi, g)| (gi, centre_dist(p, g)))
                        .min_by(|a, b| a.1.total_cmp(&b.1));
                    let Some((gi, d)) = best else { continue };
                    if d < f64::from(th) {
                        taken[gi] = true;
                        scored[pi].matched[k] = true;
                        if k == TP_THRESHOLD {
                            let g = gts[gi];
                            let period = if c == BARRIER {
                                std::f64::consts::PI
                            } else {
                                2.0 * std::f64::consts::PI
                            };
                            let (vx, vy) = (
                                f64::from(p.velocity[0] - g.velocity[0]),
                                f64::from(p.velocity[1] - g.velocity[1]),
                            );
                            scored[pi].errors = [
                                d,
                                1.0 - aligned_iou(p.size, g.size),
                                yaw_diff(p.yaw, g.yaw, period),
                                (vx * vx + vy * vy).sqrt(),
                            ];
                        }
                    }
                }
            }
            self.positives[c] += gts.len() as u64;
            self.scored[c].extend(scored);
        }
        self.frames += 1;
        Ok(())
    }

    /// Frames added.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Ground-truth boxes of class `c` counted so far.
    pub fn positives(&self, c: usize) -> u64 {
        self.positives.get(c).copied().unwrap_or(0)
    }

    /// Predictions of class `c` counted so far.
    pub fn predictions(&self, c: usize) -> usize {
        self.scored.get(c).map_or(0, Vec::len)
    }

    /// The resampled curves of class `c` at threshold `k` (the devkit's `accumulate`).
    pub fn curve(&self, c: usize, k: usize) -> ClassCurve {
        let npos = self.positives(c);
        let Some(list) = self.scored.get(c) else {
            return ClassCurve::no_predictions();
        };
        if npos == 0 || k >= DIST_THRESHOLDS_M.len() || !list.iter().any(|s| s.matched[k]) {
            return ClassCurve::no_predictions();
        }
        let mut order: Vec<&Scored> = list.iter().collect();
        order.sort_by(|a, b| b.score.total_cmp(&a.score));
        let (mut tp, mut fp) = (0.0f64, 0.0f64);
        let mut rec = Vec::with_capacity(order.len());
        let mut prec = Vec::with_capacity(order.len());
        let mut conf = Vec::with_capacity(order.len());
        // Matches only: their confidences and the cumulative means of their errors.
        let mut m_conf = Vec::new();
        let mut m_err: [Vec<f64>; 4] = Default::default();
        let mut sums = [0.0f64; 4];
        for s in &order {
            if s.matched[k] {
                tp += 1.0;
                m_conf.push(f64::from(s.score));
                for e in 0..4 {
                    sums[e] += s.errors[e];
                    m_err[e].push(sums[e] / m_conf.len() as f64);
                }
            } else {
                fp += 1.0;
            }
            prec.push(tp / (tp + fp));
            rec.push(tp / npos as f64);
            conf.push(f64::from(s.score));
        }
        let points: Vec<f64> = (0..RECALL_POINTS)
            .map(|i| i as f64 / (RECALL_POINTS - 1) as f64)
            .collect();
        let precision: Vec<f64> = points
            .iter()
            .map(|&r| interp(r, &rec, &prec, 0.0))
            .collect();
        let confidence: Vec<f64> = points
            .iter()
            .map(|&r| interp(r, &rec, &conf, 0.0))
            .collect();
        // Errors resampled at the confidences: both axes reversed so the confidences rise.
        let m_conf_rev: Vec<f64> = m_conf.iter().rev().copied().collect();
        let errors = std::array::from_fn(|e| {
            let fp_rev: Vec<f64> = m_err[e].iter().rev().copied().collect();
            let right = fp_rev.last().copied().unwrap_or(1.0);
            confidence
                .iter()
                .map(|&cf| interp(cf, &m_conf_rev, &fp_rev, right))
                .collect()
        });
        ClassCurve {
            precision,
            confidence,
            errors,
        }
    }

    /// AP of class `c` at threshold `k`; `None` without ground truth of the class.
    pub fn ap(&self, c: usize, k: usize) -> Option<f64> {
        (self.positives(c) > 0).then(|| self.curve(c, k).ap())
    }

    /// Mean AP of class `c` over the thresholds; `None` without ground truth of the class.
    pub fn class_ap(&self, c: usize) -> Option<f64> {
        (self.positives(c) > 0).then(|| {
            (0..DIST_THRESHOLDS_M.len())
                .map(|k| self.curve(c, k).ap())
                .sum::<f64>()
                / DIST_THRESHOLDS_M.len() as f64
        })
    }

    /// Error `e` of [`TP_ERRORS`] of class `c`; `None` without ground truth of the class or
    /// for an error the class does not have (cones: orientation and velocity; barriers:
    /// velocity).
    pub fn class_tp_error(&self, c: usize, e: usize) -> Option<f64> {
        let undefined = (c == TRAFFIC_CONE && (e == 2 || e == 3)) || (c == BARRIER && e == 3);
        if self.positives(c) == 0 || undefined || e >= TP_ERRORS.len() {
            return None;
        }
        Some(self.curve(c, TP_THRESHOLD).tp_error(e))
    }

    /// The mean of class APs over the classes with ground truth; `None` if there is none.
    pub fn map(&self) -> Option<f64> {
        mean((0..OBJECT_CLASSES.len()).filter_map(|c| self.class_ap(c)))
    }

    /// The mean of error `e` over the classes that have it.
    pub fn mean_tp_error(&self, e: usize) -> Option<f64> {
        mean((0..OBJECT_CLASSES.len()).filter_map(|c| self.class_tp_error(c, e)))
    }

    /// NDS (module doc); `None` without any ground truth.
    pub fn nds(&self) -> Option<f64> {
        let map = self.map()?;
        let tp: f64 = (0..TP_ERRORS.len())
            .map(|e| 1.0 - self.mean_tp_error(e).unwrap_or(1.0).min(1.0))
            .sum();
        Some((5.0 * map + tp) / (5.0 + TP_ERRORS.len() as f64))
    }

    /// `{"frames", "map", "nds", "nds_rule", "thresholds_m", "mean_tp_errors": {..}, "classes":
    /// [{"class", "gt", "predictions", "ap", "ap_by_threshold", <errors>}]}`.
    pub fn to_json(&self) -> Value {
        let classes: Vec<Value> = OBJECT_CLASSES
            .iter()
            .enumerate()
            .map(|(c, cls)| {
                let mut v = json!({
                    "class": cls.name(),
                    "gt": self.positives(c),
                    "predictions": self.predictions(c),
                    "ap": opt(self.class_ap(c)),
                    "ap_by_threshold": (0..DIST_THRESHOLDS_M.len())
                        .map(|k| opt(self.ap(c, k)))
                        .collect::<Vec<_>>(),
                });
                for (e, name) in TP_ERRORS.iter().enumerate() {
                    v[*name] = opt(self.class_tp_error(c, e));
                }
                v
            })
            .collect();
        let mut mtp = serde_json::Map::new();
        for (e, name) in TP_ERRORS.iter().enumerate() {
            mtp.insert((*name).into(), opt(self.mean_tp_error(e)));
        }
        json!({
            "frames": self.frames,
            "map": opt(self.map()),
            "nds": opt(self.nds()),
            "nds_rule": "(5 mAP + sum of (1 - min(1, mTP)) over trans, scale, orient, vel) / 9: no attributes",
            "thresholds_m": DIST_THRESHOLDS_M,
            "mean_tp_errors": Value::Object(mtp),
            "classes": classes,
        })
    }
}

fn mean(it: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = it.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| s / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::classes::ObjectClass;

    #[track_caller]
    fn near(x: Option<f64>, want: f64) {
        let v = x.expect("a value");
        assert!((v - want).abs() < 1e-12, "{v} is not {want}");
    }

    fn gt(class: ObjectClass, x: f32, y: f32) -> GtBox {
        GtBox {
            class,
            centre: [x, y, 0.8],
            size: [4.0, 2.0, 1.6],
            yaw: 0.3,
            velocity: [1.0, 0.0],
        }
    }

    fn pred(g: &GtBox, score: f32, dx: f32) -> Box3d {
        Box3d {
            class: g.class.index() as u8,
            score,
            center: [g.centre[0] + dx, g.centre[1], g.centre[2]],
            size: g.size,
            yaw: g.yaw,
            velocity: g.velocity,
            cell: 0,
        }
    }

    #[test]
    fn perfect_detections_score_one() {
        let truth = vec![
            gt(ObjectClass::Car, 10.0, 2.0),
            gt(ObjectClass::Car, -20.0, 5.0),
            gt(ObjectClass::Pedestrian, 5.0, -3.0),
        ];
        let preds: Vec<Box3d> = truth.iter().map(|g| pred(g, 0.9, 0.0)).collect();
        let mut e = DetEval::new();
        e.add(&preds, &truth).unwrap();
        e.add(&preds, &truth).unwrap();
        assert_eq!(e.positives(0), 4);
        near(e.class_ap(0), 1.0);
        near(e.class_ap(8), 1.0);
        assert_eq!(e.class_ap(1), None, "no trucks: no AP");
        near(e.map(), 1.0);
        for k in 0..TP_ERRORS.len() {
            near(e.mean_tp_error(k), 0.0);
        }
        near(e.nds(), 1.0);
        assert!(DetEval::new().map().is_none() && DetEval::new().nds().is_none());
    }

    #[test]
    fn a_false_positive_above_the_true_one_gives_the_hand_worked_ap() {
        // One car; a false positive (score 0.9, far) above the true one (0.5). Points
        // (recall, precision): (0, 0), (1, 0.5), so p(r) = r / 2 and
        // AP = sum_{i=11..100} max(i / 200 - 0.1, 0) / 90 / 0.9 = (4840 / 200 - 8) / 81 = 0.2.
        let g = gt(ObjectClass::Car, 10.0, 0.0);
        let preds = vec![pred(&g, 0.9, 30.0), pred(&g, 0.5, 0.0)];
        let mut e = DetEval::new();
        e.add(&preds, std::slice::from_ref(&g)).unwrap();
        for k in 0..4 {
            let ap = e.ap(0, k).unwrap();
            assert!((ap - 0.2).abs() < 1e-12, "threshold {k}: AP {ap}");
        }
        let c = e.curve(0, TP_THRESHOLD);
        assert!((c.precision[50] - 0.25).abs() < 1e-12);
        assert_eq!(c.precision[0], 0.0);
    }

    #[test]
    fn a_centre_off_by_1_5_m_matches_at_2_and_4_m_only() {
        let g = gt(ObjectClass::Truck, 0.0, 20.0);
        let mut e = DetEval::new();
        e.add(&[pred(&g, 0.7, 1.5)], std::slice::from_ref(&g))
            .unwrap();
        near(e.ap(1, 0), 0.0);
        near(e.ap(1, 1), 0.0);
        near(e.ap(1, 2), 1.0);
        near(e.ap(1, 3), 1.0);
        near(e.class_ap(1), 0.5);
        let t = e.class_tp_error(1, 0).unwrap();
        assert!((t - 1.5).abs() < 1e-6, "translation error {t}");
        near(e.class_tp_error(1, 1), 0.0);
        // NDS = (5 * 0.5 + (1 - 1) + 1 + 1 + 1) / 9.
        assert!((e.nds().unwrap() - 5.5 / 9.0).abs() < 1e-12);
    }

    #[test]
    fn class_ranges_filter_both_sides() {
        // A pedestrian at 45 m is beyond its 40 m range; a car there is not beyond 50 m.
        let p = gt(ObjectClass::Pedestrian, 45.0, 0.0);
        let c = gt(ObjectClass::Car, 45.0, 0.0);
        let mut e = DetEval::new();
        e.add(
            &[pred(&p, 0.9, 0.0), pred(&c, 0.9, 0.0)],
            &[p.clone(), c.clone()],
        )
        .unwrap();
        assert_eq!(e.positives(8), 0);
        assert_eq!(e.predictions(8), 0);
        assert_eq!(e.positives(0), 1);
        near(e.class_ap(0), 1.0);
    }

    #[test]
    fn errors_are_the_devkits() {
        assert!((aligned_iou([2.0, 2.0, 2.0], [1.0, 2.0, 2.0]) - 0.5).abs() < 1e-12);
        assert_eq!(aligned_iou([0.0; 3], [0.0; 3]), 0.0);
        let pi = std::f64::consts::PI;
        assert!((yaw_diff(3.0, -3.0, 2.0 * pi) - (2.0 * pi - 6.0)).abs() < 1e-6);
        assert!(
            yaw_diff(0.0, std::f32::consts::PI, pi) < 1e-6,
            "barriers: period pi"
        );
        assert!((yaw_diff(0.0, std::f32::consts::PI, 2.0 * pi) - pi).abs() < 1e-6);
        // A cone has no orientation or velocity error; a barrier no velocity error.
        let cone = gt(ObjectClass::TrafficCone, 3.0, 3.0);
        let bar = gt(ObjectClass::Barrier, -3.0, 3.0);
        let mut e = DetEval::new();
        e.add(&[pred(&cone, 0.5, 0.0), pred(&bar, 0.5, 0.0)], &[cone, bar])
            .unwrap();
        assert_eq!(e.class_tp_error(9, 2), None);
        assert_eq!(e.class_tp_error(9, 3), None);
        assert_eq!(e.class_tp_error(5, 3), None);
        near(e.class_tp_error(5, 2), 0.0);
    }

    #[test]
    fn interpolation_follows_numpy() {
        let xp = [0.0, 0.5, 0.5, 1.0];
        let fp = [1.0, 0.8, 0.6, 0.2];
        assert_eq!(interp(-1.0, &xp, &fp, 0.0), 1.0);
        assert_eq!(
            interp(0.5, &xp, &fp, 0.0),
            0.6,
            "a run of equal xp: the last"
        );
        assert!((interp(0.25, &xp, &fp, 0.0) - 0.9).abs() < 1e-12);
        assert!((interp(0.75, &xp, &fp, 0.0) - 0.4).abs() < 1e-12);
        assert_eq!(interp(1.0, &xp, &fp, 0.0), 0.2);
        assert_eq!(interp(1.5, &xp, &fp, 7.0), 7.0);
    }

    #[test]
    fn bad_predictions_are_errors() {
        let g = gt(ObjectClass::Car, 1.0, 1.0);
        let mut p = pred(&g, 0.5, 0.0);
        p.class = 10;
        assert!(DetEval::new().add(&[p], &[]).is_err());
        let mut p = pred(&g, 0.5, 0.0);
        p.yaw = f32::NAN;
        let mut e = DetEval::new();
        assert!(e.add(&[p], &[]).is_err());
        assert_eq!(e.frames(), 0);
    }
}
