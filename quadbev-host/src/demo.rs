//! `quadbev demo`: the main job on the built-in `tiny` preset, no files needed. The trained
//! weights (`train/weights/`, built in; or synthetic ones, or a file), synthetic calibration
//! scenes, quantization, the memory plan, then the float reference and the INT8 host
//! simulation over the frames of a held-out test scene; a summary table (per-head agreement,
//! both sides' task metrics against the scene's ground truth, arena against lower bound and
//! naive, per-stage latency), and in the output directory `report.json`, `model.qbev` and per
//! frame the camera mosaic and the BEV pictures of ground truth, float and INT8 side by side
//! (`cameras_NN.png`, `bev_NN.png`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::{json, Value};

use crate::eval::run::scene_with_truth;
use crate::eval::{gt_as_decoded, TaskEval};
use crate::float::Executor;
use crate::graph::NetConfig;
use crate::int8::build::Recipe;
use crate::int8::plan_report::{plan_report, PlanReport};
use crate::int8::sim::HostModel;
use crate::outputs::DecodeSpec;
use crate::trained::WeightSource;
use crate::validate::run::{validate, ValidationReport};
use crate::{write_atomically, Error, Result};

/// Seed of the demo's scene: the first held-out test scene
/// ([`crate::scene::splits`]), apart from the training and calibration scenes.
pub const DEMO_SCENE_SEED: u64 = 30000;

/// What the demo measured and wrote.
pub struct DemoReport {
    /// Validation of INT8 against float.
    pub validation: ValidationReport,
    /// The float network's task metrics against ground truth.
    pub float_eval: TaskEval,
    /// The INT8 engine's task metrics against ground truth.
    pub int8_eval: TaskEval,
    /// The memory plan.
    pub plan: PlanReport,
    /// Files written.
    pub files: Vec<PathBuf>,
    /// The JSON written as `report.json`.
    pub json: Value,
    /// The summary table.
    pub table: String,
}

/// Runs the demo with `weights`: `frames` held-out frames, pictures and reports into `out`,
/// progress on stderr when `progress`. The files appear in `out` only when all are written
/// (staged in a [`crate::StagedDir`]); a failure leaves `out` as it was.
pub fn run_demo(
    out: &Path,
    frames: usize,
    weights: WeightSource,
    progress: bool,
) -> Result<DemoReport> {
    let t_all = Instant::now();
    if frames == 0 {
        return Err(Error::invalid("the demo needs at least one frame"));
    }
    // Everything is written into a staging directory and moved into `out` at the end.
    let staged = crate::StagedDir::new(out)?;
    let final_out = out;
    let out = staged.path();
    let mut recipe = Recipe::builtin(NetConfig::tiny());
    recipe.weights = weights;
    recipe.options.progress = progress;
    let net = recipe.float_net()?;
    let built = recipe.build(&net)?;
    let model = HostModel::from_bytes(&built.blob)?;
    let plan = plan_report(
        &net.graph.config.name,
        built.meta.schedule,
        &built.graph,
        &built.plan,
    )?;
    let (held_out, truth) = scene_with_truth(&net.graph, &net.rig, DEMO_SCENE_SEED, frames)?;
    let exec = Executor::new(&net.graph, &net.weights, &net.tables)?;
    let spec = DecodeSpec::from_config(&net.graph.config)?;
    let cfg = &net.graph.config;
    let mut files = Vec::new();
    let mut float_eval = TaskEval::new(spec.occ.classes, spec.occ.free_class)?;
    let mut int8_eval = float_eval.clone();
    let t_val = Instant::now();
    let validation = validate(&net.graph, &exec, &model, &held_out, false, &mut |p| {
        let gt = truth
            .get(p.index)
            .ok_or_else(|| Error::invalid("demo: a frame without ground truth"))?;
        float_eval.add(p.float, gt)?;
        int8_eval.add(p.int8, gt)?;
        let reference = gt_as_decoded(gt, &spec)?;
        let written = crate::pictures::write_frame_pictures(
            out,
            p.index,
            &p.frame.pixels_nchw,
            cfg.cameras,
            cfg.image_h,
            cfg.image_w,
            &[
                ("ground truth", &reference),
                ("float", p.float),
                ("int8", p.int8),
            ],
            &spec,
        )?;
        files.extend(written);
        Ok(())
    })?;
    let validate_s = t_val.elapsed().as_secs_f64();
    let model_path = out.join("model.qbev");
    write_atomically(&model_path, &built.blob)?;
    files.push(model_path);
    let validation_json = validation.to_json();
    let json = json!({
        "network": cfg.name,
        "weights": built.meta.weights,
        "calibration": {
            "method": built.meta.calibration.method,
            "frames": built.meta.calibration.frames,
            "source": built.meta.calibration.source,
            "seconds": built.calibration_seconds,
        },
        "quantize_seconds": built.quantize_seconds,
        "blob_bytes": built.blob.len(),
        "validation_scene_seed": DEMO_SCENE_SEED,
        "heads": validation_json["heads"].clone(),
        "ground_truth": {
            "float": float_eval.to_json(),
            "int8": int8_eval.to_json(),
        },
        "validation": validation_json,
        "plan": serde_json::to_value(&plan).map_err(|e| Error::format("plan report", e))?,
        "arena_bytes": plan.arena_bytes,
        "lower_bound_bytes": plan.lower_bound_bytes,
        "naive_bytes": plan.naive_bytes,
        "persistent_bytes": plan.persistent_bytes,
        "validate_seconds": validate_s,
        "total_seconds": t_all.elapsed().as_secs_f64(),
        "files": files.iter().filter_map(|p| p.file_name()).map(|n| n.to_string_lossy().to_string()).collect::<Vec<_>>(),
    });
    let report_path = out.join("report.json");
    let text = serde_json::to_string_pretty(&json).map_err(|e| Error::format("report", e))?;
    write_atomically(&report_path, text.as_bytes())?;
    files.push(report_path);
    let table = summary_table(
        &built,
        &validation,
        [&float_eval, &int8_eval],
        &plan,
        frames,
    );
    let files = files.iter().map(|p| staged.final_path(p)).collect();
    staged.commit().map_err(|e| {
        Error::invalid(format!(
            "{}: moving the outputs in: {e}",
            final_out.display()
        ))
    })?;
    Ok(DemoReport {
        validation,
        float_eval,
        int8_eval,
        plan,
        files,
        json,
        table,
    })
}

fn summary_table(
    built: &crate::int8::build::BuiltModel,
    v: &ValidationReport,
    [fe, qe]: [&TaskEval; 2],
    plan: &PlanReport,
    frames: usize,
) -> String {
    let f = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3}"));
    let mut s = format!(
        "QuadBEV demo: `{}` preset, weights {}, calibration {} on {} ({:.2} s), blob {} bytes\n",
        v.network,
        built.meta.weights,
        built.meta.calibration.method,
        built.meta.calibration.source,
        built.calibration_seconds,
        built.blob.len()
    );
    s += &format!(
        "\nINT8 against float on {frames} frames of the held-out synthetic scene {DEMO_SCENE_SEED}:\n"
    );
    s += &format!(
        "  {:<5} {:>8} {:>9} {:>8}  task agreement\n",
        "head", "SQNR dB", "cosine", "min dB"
    );
    for (name, a) in &v.heads {
        let min = v
            .outputs
            .iter()
            .filter(|(o, _)| o.split('.').next() == Some(name.as_str()))
            .map(|(_, a)| a.sqnr_db())
            .fold(f64::INFINITY, f64::min);
        let task = match name.as_str() {
            "det" => format!("F1 {} at 0.5 m, {} at 2 m", f(v.det.f1(0)), f(v.det.f1(1))),
            "map" => format!("mIoU {}", f(v.map.miou())),
            "lane" => format!("F-score {}", f(v.lane.f_score())),
            "occ" => format!("mIoU {} (non-free classes)", f(v.occ.miou())),
            _ => String::new(),
        };
        if a.count() == 0 {
            // The fused occupancy classifier: class indices only, compared by voxels.
            s += &format!("  {:<5} {:>8} {:>9} {:>8}  {}\n", name, "-", "-", "-", task);
            continue;
        }
        s += &format!(
            "  {:<5} {:>8.2} {:>9.5} {:>8.2}  {}\n",
            name,
            a.sqnr_db(),
            a.cosine(),
            min,
            task
        );
    }
    s += "\nAgainst the scene's ground truth (the `eval` metrics; more scenes: quadbev eval):\n";
    s += &format!(
        "  {:<13} {:>7} {:>7} {:>7}\n",
        "metric", "float", "int8", "diff"
    );
    for ((name, a), (_, b)) in fe.headline().iter().zip(qe.headline().iter()) {
        let d = a.zip(*b).map(|(a, b)| b - a);
        s += &format!("  {:<13} {:>7} {:>7} {:>7}\n", name, f(*a), f(*b), f(d));
    }
    s += &format!(
        "\nMemory: arena {} bytes = {:.3}x the lower bound {}; naive {} ({:.1}x); separate arenas per part {}; persistent {}\n",
        plan.arena_bytes,
        plan.ratio_to_lower_bound,
        plan.lower_bound_bytes,
        plan.naive_bytes,
        plan.naive_bytes as f64 / plan.arena_bytes.max(1) as f64,
        plan.separate_arenas_bytes,
        plan.persistent_bytes
    );
    s += "\nLatency per frame (ms, this host):\n";
    s += &format!("  {:<12} {:>9} {:>9}\n", "stage", "float", "int8");
    let rows = v.latency_rows();
    for (stage, fl, q) in &rows {
        s += &format!("  {:<12} {:>9.2} {:>9.2}\n", stage, fl * 1e3, q * 1e3);
    }
    s += &format!(
        "  {:<12} {:>9.2} {:>9.2}\n",
        "total",
        v.float_seconds * 1e3,
        v.int8_seconds * 1e3
    );
    s
}
