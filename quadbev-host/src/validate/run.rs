//! Runs the float reference and the INT8 host simulation side by side over the same frames
//! (one sequence each, history carried on both sides) and accumulates their agreement: per
//! head output and per head (SQNR, cosine, max abs error), per task on the decoded outputs
//! (detection F1 at 0.5 m and 2 m, map IoU, lane F-score, occupancy mIoU), and, for a
//! keep-all model, per tensor.

use std::time::Instant;

use quadbev_core::exec::{ExecPath, HeadMask};
use serde_json::{json, Value};

use super::metrics::{
    num, opt, DetAgreement, LaneAgreement, MapAgreement, OccAgreement, TensorAgreement,
};
use crate::float::{Executor, Sequence};
use crate::frames::FrameData;
use crate::graph::Graph;
use crate::int8::sim::HostModel;
use crate::outputs::{decode, DecodeSpec, Decoded, HeadViews, HEAD_OUTPUTS};
use crate::{Error, Result};

/// Detection centre-distance thresholds, metres (DESIGN.md section 6).
pub const DET_THRESHOLDS_M: [f32; 2] = [0.5, 2.0];

/// The heads, in report order; a head's outputs are the [`HEAD_OUTPUTS`] named `head.*`.
pub const HEADS: [&str; 4] = ["det", "map", "lane", "occ"];

/// One frame as both sides decoded it (for pictures).
pub struct FramePair<'a> {
    /// Frame index.
    pub index: usize,
    /// The input.
    pub frame: &'a FrameData,
    /// Float decoded outputs.
    pub float: &'a Decoded,
    /// INT8 decoded outputs.
    pub int8: &'a Decoded,
}

/// The agreement of an INT8 model with the float reference over frames.
#[derive(Debug, Clone)]
pub struct ValidationReport {
    /// Network.
    pub network: String,
    /// Frames compared.
    pub frames: usize,
    /// Per head output, in [`HEAD_OUTPUTS`] order.
    pub outputs: Vec<(String, TensorAgreement)>,
    /// Per head over all of its outputs, in [`HEADS`] order.
    pub heads: Vec<(String, TensorAgreement)>,
    /// Detection.
    pub det: DetAgreement,
    /// Map.
    pub map: MapAgreement,
    /// Lanes.
    pub lane: LaneAgreement,
    /// Occupancy.
    pub occ: OccAgreement,
    /// Per tensor (keep-all models only), in INT8 tensor order.
    pub tensors: Vec<(String, TensorAgreement)>,
    /// Float reference seconds per frame (mean).
    pub float_seconds: f64,
    /// INT8 engine seconds per frame (mean).
    pub int8_seconds: f64,
    /// INT8 seconds per stage per frame (mean), schedule order.
    pub int8_stage_seconds: Vec<(String, f64)>,
    /// Float seconds per stage per frame (mean), schedule order.
    pub float_stage_seconds: Vec<(String, f64)>,
}

/// Adds `add` into the per-stage sums `acc` (first-seen order).
fn add_stages(acc: &mut Vec<(String, f64)>, add: &[(String, f64)]) {
    for (s, secs) in add {
        match acc.iter_mut().find(|(n, _)| n == s) {
            Some((_, t)) => *t += secs,
            None => acc.push((s.clone(), *secs)),
        }
    }
}

/// Runs both sides over `frames` (all heads every frame). `per_tensor` needs a keep-all
/// model. `each` sees every frame's decoded pair.
pub fn validate(
    graph: &Graph,
    exec: &Executor<'_>,
    model: &HostModel,
    frames: &[FrameData],
    per_tensor: bool,
    each: &mut dyn FnMut(&FramePair<'_>) -> Result<()>,
) -> Result<ValidationReport> {
    if frames.is_empty() {
        return Err(Error::invalid("validation needs at least one frame"));
    }
    model.meta.check_config(&graph.config)?;
    if per_tensor && !model.meta.keep_all {
        return Err(Error::invalid(
            "per-tensor validation needs a keep-all model (`quadbev quantize --keep-all`): a planned arena reuses the bytes of finished tensors",
        ));
    }
    let spec = DecodeSpec::from_config(&graph.config)?;
    // The real-valued head outputs the model has (a fused occupancy classifier has class
    // indices instead of logits: its head is compared by its voxels).
    let mut outputs: Vec<(String, TensorAgreement)> = HEAD_OUTPUTS
        .iter()
        .filter(|n| model.meta.output(n).is_ok())
        .map(|n| (n.to_string(), TensorAgreement::new()))
        .collect();
    let mut heads: Vec<(String, TensorAgreement)> = HEADS
        .iter()
        .map(|n| (n.to_string(), TensorAgreement::new()))
        .collect();
    let mut tensors: Vec<(String, TensorAgreement)> = Vec::new();
    if per_tensor {
        tensors = model
            .meta
            .tensor_names
            .iter()
            .map(|n| (n.clone(), TensorAgreement::new()))
            .collect();
    }
    let mut det = DetAgreement::new();
    let mut map = MapAgreement::new();
    let mut lane = LaneAgreement::new();
    let mut occ = OccAgreement::from_config(&spec.occ)?;
    let mut seq = Sequence::new();
    let (mut float_s, mut int8_s) = (0.0, 0.0);
    let mut stages: Vec<(String, f64)> = Vec::new();
    let mut float_stages: Vec<(String, f64)> = Vec::new();
    model.run(
        frames,
        &|_| HeadMask::ALL,
        ExecPath::Dispatch,
        None,
        &mut |r| {
            let f = &frames[r.index];
            let t = Instant::now();
            let inputs = seq.inputs(graph, f.images.clone(), &f.pose);
            let out = exec.run(&inputs, per_tensor)?;
            float_s += t.elapsed().as_secs_f64();
            int8_s += r.seconds;
            add_stages(&mut stages, &r.stage_seconds);
            add_stages(&mut float_stages, &out.stage_seconds);
            let bev = out
                .values
                .get("bev_curr")
                .cloned()
                .ok_or_else(|| Error::invalid("graph has no bev_curr output"))?;
            seq.push(graph, bev, f.pose);
            for (name, agg) in outputs.iter_mut() {
                let fv = out
                    .values
                    .get(name)
                    .ok_or_else(|| Error::invalid(format!("float run has no `{name}`")))?;
                let q = r.dequantize_nchw(model.meta.output(name)?)?;
                agg.add(fv, &q)?;
                let head = name.split('.').next().unwrap_or("");
                if let Some((_, h)) = heads.iter_mut().find(|(n, _)| n == head) {
                    h.add(fv, &q)?;
                }
            }
            for (i, (name, agg)) in tensors.iter_mut().enumerate() {
                // Activations written this frame only: not the i32 warp grids, and not the
                // history, which after the frame's carries already holds the next frame's.
                let d = r.tensor(i)?.0;
                if d.elem != quadbev_core::exec::graph::Elem::I8 || d.persistent {
                    continue;
                }
                if let Some(fv) = out.values.get(name) {
                    let mut q = r.dequantize_nchw(i)?;
                    if let Some(gc) = model.meta.channel_gains.get(&i) {
                        // NCHW with N = 1 on the BEV side, N cameras before: channel of
                        // element j is (j / plane) % C.
                        let plane = q.len() / (gc.len() * d.shape.n).max(1);
                        for (j, v) in q.iter_mut().enumerate() {
                            *v /= gc[(j / plane.max(1)) % gc.len()];
                        }
                    }
                    if q.len() == fv.len() {
                        agg.add(fv, &q)?;
                    }
                }
            }
            let fd = decode(&HeadViews::from_f32_outputs(graph, &out.values)?, &spec)?;
            let qd = decode(&r.head_views()?, &spec)?;
            det.add(&fd.boxes, &qd.boxes, &DET_THRESHOLDS_M)?;
            map.add(&fd, &qd)?;
            lane.add(&fd.lanes, &qd.lanes);
            occ.add(&fd, &qd)?;
            each(&FramePair {
                index: r.index,
                frame: f,
                float: &fd,
                int8: &qd,
            })
        },
    )?;
    tensors.retain(|(_, a)| a.count() > 0);
    let n = frames.len() as f64;
    for (_, s) in stages.iter_mut().chain(float_stages.iter_mut()) {
        *s /= n;
    }
    Ok(ValidationReport {
        network: graph.config.name.clone(),
        frames: frames.len(),
        outputs,
        heads,
        det,
        map,
        lane,
        occ,
        tensors,
        float_seconds: float_s / n,
        int8_seconds: int8_s / n,
        int8_stage_seconds: stages,
        float_stage_seconds: float_stages,
    })
}

impl ValidationReport {
    /// The lowest SQNR over the head outputs, dB.
    pub fn min_output_sqnr_db(&self) -> f64 {
        self.outputs
            .iter()
            .map(|(_, a)| a.sqnr_db())
            .fold(f64::INFINITY, f64::min)
    }

    /// The JSON report: `heads.{det,map,lane,occ}` each with `sqnr_db`, `cosine`, `max_abs`
    /// and its outputs, plus `heads.det.f1_0p5m` / `f1_2m`, `heads.map.miou`,
    /// `heads.lane.f_score`, `heads.occ.miou`, and the detailed task metrics.
    pub fn to_json(&self) -> Value {
        let mut heads = serde_json::Map::new();
        for (name, agg) in &self.heads {
            let mut h = agg.to_json();
            let outs: serde_json::Map<String, Value> = self
                .outputs
                .iter()
                .filter(|(o, _)| o.split('.').next() == Some(name.as_str()))
                .map(|(o, a)| (o.clone(), a.to_json()))
                .collect();
            h["outputs"] = Value::Object(outs);
            match name.as_str() {
                "det" => {
                    h["f1_0p5m"] = opt(self.det.f1(0));
                    h["f1_2m"] = opt(self.det.f1(1));
                    h["task"] = self.det.to_json();
                }
                "map" => {
                    h["miou"] = opt(self.map.miou());
                    h["task"] = self.map.to_json();
                }
                "lane" => {
                    h["f_score"] = opt(self.lane.f_score());
                    h["task"] = self.lane.to_json();
                }
                "occ" => {
                    h["miou"] = opt(self.occ.miou());
                    h["task"] = self.occ.to_json();
                }
                _ => {}
            }
            heads.insert(name.clone(), h);
        }
        let tensors: Vec<Value> = self
            .tensors
            .iter()
            .map(|(n, a)| {
                let mut v = a.to_json();
                v["name"] = n.clone().into();
                v
            })
            .collect();
        json!({
            "network": self.network,
            "frames": self.frames,
            "heads": Value::Object(heads),
            "min_output_sqnr_db": num(self.min_output_sqnr_db()),
            "tensors": tensors,
            "float_seconds_per_frame": num(self.float_seconds),
            "int8_seconds_per_frame": num(self.int8_seconds),
            "stage_seconds_per_frame": self.latency_rows().iter()
                .map(|(s, f, q)| json!({"stage": s, "float": num(*f), "int8": num(*q)}))
                .collect::<Vec<_>>(),
        })
    }

    /// Per stage `(stage, float seconds, int8 seconds)` per frame, in the float schedule's
    /// order (the INT8 `input` normalization stage first).
    pub fn latency_rows(&self) -> Vec<(String, f64, f64)> {
        let mut rows: Vec<(String, f64, f64)> = Vec::new();
        let int8 = |s: &str| {
            self.int8_stage_seconds
                .iter()
                .find(|(n, _)| n == s)
                .map_or(0.0, |(_, t)| *t)
        };
        if self.int8_stage_seconds.iter().any(|(n, _)| n == "input") {
            rows.push(("input".into(), 0.0, int8("input")));
        }
        for (s, f) in &self.float_stage_seconds {
            rows.push((s.clone(), *f, int8(s)));
        }
        rows
    }

    /// The tables for people.
    pub fn table(&self) -> String {
        let f = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3}"));
        let mut s = format!(
            "INT8 against float, `{}`, {} frames\n  {:<18} {:>9} {:>9} {:>10}\n",
            self.network, self.frames, "output", "SQNR dB", "cosine", "max |err|"
        );
        for (name, a) in self.heads.iter().chain(&self.outputs) {
            if a.count() == 0 {
                // A head without real-valued outputs: the fused occupancy classifier.
                s += &format!(
                    "  {:<18} {:>9} {:>9} {:>10}  (class indices: compared by voxels below)\n",
                    name, "-", "-", "-"
                );
                continue;
            }
            s += &format!(
                "  {:<18} {:>9.2} {:>9.5} {:>10.4}\n",
                name,
                a.sqnr_db(),
                a.cosine(),
                a.max_abs()
            );
        }
        s += &format!(
            "  task agreement: det F1 {} (0.5 m) {} (2 m); map mIoU {}; lane F {}; occ mIoU {}\n",
            f(self.det.f1(0)),
            f(self.det.f1(1)),
            f(self.map.miou()),
            f(self.lane.f_score()),
            f(self.occ.miou())
        );
        if !self.tensors.is_empty() {
            s += &format!("  per tensor ({}):\n", self.tensors.len());
            for (n, a) in &self.tensors {
                s += &format!(
                    "    {:<40} {:>8.2} dB  cos {:.5}  max {:.4}\n",
                    n,
                    a.sqnr_db(),
                    a.cosine(),
                    a.max_abs()
                );
            }
        }
        s
    }
}
