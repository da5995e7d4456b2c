//! `quadbev eval`: the float network and the INT8 engine over held-out synthetic scenes, each
//! scored against the scenes' ground truth by the same [`TaskEval`], side by side, with the
//! INT8-against-float SQNR of every head output over the same frames.

use std::ops::Range;
use std::time::Instant;

use serde_json::{json, Value};

use super::det::{DIST_THRESHOLDS_M, TP_ERRORS};
use super::{num, opt, TaskEval};
use crate::float::Executor;
use crate::frames::FrameData;
use crate::graph::Graph;
use crate::int8::sim::HostModel;
use crate::outputs::DecodeSpec;
use crate::rig::Rig;
use crate::scene::classes::{MAP_CLASSES, OBJECT_CLASSES, OCC_CLASSES};
use crate::scene::gt::GroundTruth;
use crate::scene::{Scene, SceneConfig};
use crate::validate::metrics::TensorAgreement;
use crate::validate::run::validate;
use crate::{Error, Result};

/// At most this many scenes in one evaluation (the size of the held-out split).
pub const MAX_EVAL_SCENES: u64 = 10_000;

/// Float and INT8 against ground truth over the same frames.
#[derive(Debug, Clone)]
pub struct EvalReport {
    /// Network.
    pub network: String,
    /// Scene seeds.
    pub scenes: Range<u64>,
    /// Frames per scene (one sequence each, history carried).
    pub frames_per_scene: usize,
    /// The float network against ground truth.
    pub float: TaskEval,
    /// The INT8 engine against ground truth.
    pub int8: TaskEval,
    /// INT8 against float per head output, over all frames.
    pub outputs: Vec<(String, TensorAgreement)>,
    /// INT8 against float per head, over all frames.
    pub heads: Vec<(String, TensorAgreement)>,
    /// Wall seconds of the whole evaluation.
    pub seconds: f64,
}

/// A scene's frames and their ground truth, on the network's grids: the scene of `seed` with
/// the content that seed varies ([`SceneConfig::varied`]).
pub fn scene_with_truth(
    graph: &Graph,
    rig: &Rig,
    seed: u64,
    frames: usize,
) -> Result<(Vec<FrameData>, Vec<GroundTruth>)> {
    crate::limits::check_sequence_frames("frames per scene", frames)?;
    let scene = Scene::generate(
        seed,
        &SceneConfig::varied(seed, &graph.config, frames.max(1)),
    );
    let mut data = Vec::with_capacity(frames);
    let mut truth = Vec::with_capacity(frames);
    for f in 0..frames {
        let fr = scene.frame(f, rig)?;
        let d = FrameData::from_images(&fr.images, fr.pose)?;
        d.check(&graph.config)?;
        data.push(d);
        truth.push(fr.gt);
    }
    Ok((data, truth))
}

/// The number of scenes in `scenes`, or an error when it is not 1..=[`MAX_EVAL_SCENES`].
pub fn check_scenes(scenes: &Range<u64>) -> Result<u64> {
    let total = scenes.end.saturating_sub(scenes.start);
    if total == 0 || total > MAX_EVAL_SCENES {
        return Err(Error::invalid(format!(
            "evaluation over {total} scenes: give 1..={MAX_EVAL_SCENES}"
        )));
    }
    Ok(total)
}

fn merge_into(acc: &mut Vec<(String, TensorAgreement)>, add: &[(String, TensorAgreement)]) {
    for (n, a) in add {
        match acc.iter_mut().find(|(m, _)| m == n) {
            Some((_, t)) => t.merge(a),
            None => acc.push((n.clone(), *a)),
        }
    }
}

/// Runs the float network (`graph`, `exec`) and the INT8 `model` over `frames` frames of each
/// scene in `scenes`, rendered for `rig`, and scores both against ground truth. `progress`
/// sees `(scenes done, scenes in all)` after each scene.
pub fn evaluate(
    graph: &Graph,
    exec: &Executor<'_>,
    model: &HostModel,
    rig: &Rig,
    scenes: Range<u64>,
    frames: usize,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<EvalReport> {
    let total = check_scenes(&scenes)?;
    if frames == 0 {
        return Err(Error::invalid(
            "evaluation needs at least one frame per scene",
        ));
    }
    let t0 = Instant::now();
    let spec = DecodeSpec::from_config(&graph.config)?;
    let mut float = TaskEval::new(spec.occ.classes, spec.occ.free_class)?;
    let mut int8 = float.clone();
    let (mut outputs, mut heads) = (Vec::new(), Vec::new());
    for (done, seed) in scenes.clone().enumerate() {
        let (data, truth) = scene_with_truth(graph, rig, seed, frames)?;
        let report = validate(graph, exec, model, &data, false, &mut |pair| {
            let gt = truth.get(pair.index).ok_or_else(|| {
                Error::invalid(format!("no ground truth for frame {}", pair.index))
            })?;
            float.add(pair.float, gt)?;
            int8.add(pair.int8, gt)
        })?;
        merge_into(&mut outputs, &report.outputs);
        merge_into(&mut heads, &report.heads);
        progress(done as u64 + 1, total);
    }
    Ok(EvalReport {
        network: graph.config.name.clone(),
        scenes,
        frames_per_scene: frames,
        float,
        int8,
        outputs,
        heads,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

fn diff(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    Some(b? - a?)
}

fn cell(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v:.3}"))
}

fn signed(x: Option<f64>) -> String {
    // A difference that rounds to zero prints as +0.000, whatever its sign.
    x.map_or("-".into(), |v| {
        format!("{:+.3}", if v.abs() < 5e-4 { 0.0 } else { v })
    })
}

impl EvalReport {
    /// The lowest INT8-against-float SQNR over the head outputs, dB.
    pub fn min_output_sqnr_db(&self) -> f64 {
        self.outputs
            .iter()
            .filter(|(_, a)| a.count() > 0)
            .map(|(_, a)| a.sqnr_db())
            .fold(f64::INFINITY, f64::min)
    }

    /// The largest |INT8 - float| over the headline metrics both sides have.
    pub fn max_headline_gap(&self) -> Option<f64> {
        self.float
            .headline()
            .iter()
            .zip(self.int8.headline())
            .filter_map(|((_, f), (_, q))| diff(*f, q).map(f64::abs))
            .reduce(f64::max)
    }

    /// `{"network", "scenes": {first, end, count}, "frames_per_scene", "float": {..},
    /// "int8": {..}, "difference": {<headline key>: int8 - float}, "sqnr_db": {heads, outputs,
    /// min_output}, "seconds"}`; `float` and `int8` as [`TaskEval::to_json`]
    /// (`float.det.map`, `float.det.nds`, `float.map.miou`, `float.lane.f_score`,
    /// `float.occ.miou`, and the per-class tables).
    pub fn to_json(&self) -> Value {
        let mut difference = serde_json::Map::new();
        for ((k, f), (_, q)) in self.float.headline().iter().zip(self.int8.headline()) {
            difference.insert((*k).into(), opt(diff(*f, q)));
        }
        let sq = |v: &[(String, TensorAgreement)]| -> serde_json::Map<String, Value> {
            v.iter()
                .filter(|(_, a)| a.count() > 0)
                .map(|(n, a)| (n.clone(), num(a.sqnr_db())))
                .collect()
        };
        json!({
            "network": self.network,
            "scenes": {
                "first": self.scenes.start,
                "end": self.scenes.end,
                "count": self.scenes.end - self.scenes.start,
            },
            "frames_per_scene": self.frames_per_scene,
            "float": self.float.to_json(),
            "int8": self.int8.to_json(),
            "difference": Value::Object(difference),
            "max_headline_gap": opt(self.max_headline_gap()),
            "sqnr_db": {
                "heads": Value::Object(sq(&self.heads)),
                "outputs": Value::Object(sq(&self.outputs)),
                "min_output": num(self.min_output_sqnr_db()),
            },
            "seconds": num(self.seconds),
        })
    }

    /// The tables for people: headline metrics, detection per class, map per layer,
    /// occupancy per class, and the heads' SQNR.
    pub fn table(&self) -> String {
        let (f, q) = (&self.float, &self.int8);
        let mut s = format!(
            "`{}` against ground truth: scenes {}..{} ({} x {} frames), {:.1} s\n\n  {:<26} {:>8} {:>8} {:>10}\n",
            self.network,
            self.scenes.start,
            self.scenes.end,
            self.scenes.end - self.scenes.start,
            self.frames_per_scene,
            self.seconds,
            "metric",
            "float",
            "int8",
            "int8-float"
        );
        let labels = [
            "detection mAP",
            "detection NDS (no attr.)",
            "map mIoU",
            "lane F (1.5 m)",
            "occupancy mIoU",
        ];
        for (label, ((_, a), (_, b))) in labels.iter().zip(f.headline().iter().zip(q.headline())) {
            s += &format!(
                "  {label:<26} {:>8} {:>8} {:>10}\n",
                cell(*a),
                cell(b),
                signed(diff(*a, b))
            );
        }
        for (e, name) in TP_ERRORS.iter().enumerate() {
            let (a, b) = (f.det.mean_tp_error(e), q.det.mean_tp_error(e));
            s += &format!(
                "  {:<26} {:>8} {:>8} {:>10}\n",
                format!("detection m{name}"),
                cell(a),
                cell(b),
                signed(diff(a, b))
            );
        }
        s += &format!(
            "\n  detection AP (mean over {:?} m)\n  {:<22} {:>5} {:>8} {:>8} {:>10}\n",
            DIST_THRESHOLDS_M, "class", "gt", "float", "int8", "int8-float"
        );
        for (c, cls) in OBJECT_CLASSES.iter().enumerate() {
            let (a, b) = (f.det.class_ap(c), q.det.class_ap(c));
            s += &format!(
                "  {:<22} {:>5} {:>8} {:>8} {:>10}\n",
                cls.name(),
                f.det.positives(c),
                cell(a),
                cell(b),
                signed(diff(a, b))
            );
        }
        s += &format!(
            "\n  map IoU\n  {:<22} {:>8} {:>8} {:>10}\n",
            "layer", "float", "int8", "int8-float"
        );
        for (k, name) in MAP_CLASSES.iter().enumerate() {
            let (a, b) = (f.map.iou(k), q.map.iou(k));
            s += &format!(
                "  {name:<22} {:>8} {:>8} {:>10}\n",
                cell(a),
                cell(b),
                signed(diff(a, b))
            );
        }
        let free = usize::from(self.float.occ_free_class());
        s += &format!(
            "\n  occupancy IoU (mIoU over all but `{}`)\n  {:<22} {:>8} {:>8} {:>10}\n",
            OCC_CLASSES.get(free).unwrap_or(&"free"),
            "class",
            "float",
            "int8",
            "int8-float"
        );
        for (k, name) in OCC_CLASSES.iter().enumerate() {
            let (a, b) = (f.occ.iou(k), q.occ.iou(k));
            if a.is_none() && b.is_none() {
                continue;
            }
            s += &format!(
                "  {name:<22} {:>8} {:>8} {:>10}\n",
                cell(a),
                cell(b),
                signed(diff(a, b))
            );
        }
        s += "\n  INT8 against float (same frames)\n";
        for (n, a) in &self.heads {
            if a.count() > 0 {
                s += &format!("  {n:<22} {:>8.2} dB\n", a.sqnr_db());
            }
        }
        s += &format!(
            "  {:<22} {:>8.2} dB\n",
            "lowest head output",
            self.min_output_sqnr_db()
        );
        s
    }
}
