//! From the float network to an INT8 model blob: calibration over frames, quantization
//! ([`crate::quantize::convert`]), the memory plan, and the Meta and Rig sections.

use std::collections::BTreeMap;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use quadbev_core::model::SectionKind;

use super::meta::{CalibrationInfo, ModelMeta, NamedTensor, META_FORMAT};
use crate::bev::PoolTables;
use crate::blob::graph_writer::GraphPlan;
use crate::float::{Executor, Sequence};
use crate::frames::FrameData;
use crate::graph::Graph;
use crate::quantize::calib::{CalibMethod, Calibrator};
use crate::quantize::convert::{quantize_graph, QuantizeOptions, QuantizedGraph};
use crate::rig::Rig;
use crate::weights::Weights;
use crate::{Error, Result};

/// Choices of [`build_model`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BuildOptions {
    /// Range method.
    pub method: CalibMethod,
    /// Quantizer options.
    pub quantize: QuantizeOptions,
    /// The keep-all debug plan instead of the planned arena.
    pub keep_all: bool,
    /// Show a progress bar over the calibration frames (stderr).
    pub progress: bool,
}

impl Default for BuildOptions {
    fn default() -> Self {
        Self {
            method: CalibMethod::Percentile(99.99),
            quantize: QuantizeOptions::default(),
            keep_all: false,
            progress: false,
        }
    }
}

/// A built model and what it took.
#[derive(Debug, Clone)]
pub struct BuiltModel {
    /// The blob.
    pub blob: Vec<u8>,
    /// Its memory plan.
    pub plan: GraphPlan,
    /// The INT8 graph.
    pub graph: QuantizedGraph,
    /// Its Meta section.
    pub meta: ModelMeta,
    /// Calibration time, seconds.
    pub calibration_seconds: f64,
    /// Quantization + planning + blob writing time, seconds.
    pub quantize_seconds: f64,
}

impl BuiltModel {
    /// Sum of every tensor's bytes (no reuse at all).
    pub fn naive_bytes(&self) -> usize {
        self.plan.tensors.iter().map(|t| t.size).sum()
    }

    /// Bytes of the persistent tensors (the temporal history).
    pub fn persistent_bytes(&self) -> usize {
        self.plan
            .tensors
            .iter()
            .filter(|t| t.persistent)
            .map(|t| t.size)
            .sum()
    }
}

fn bar(frames: usize, show: bool, what: &str) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(frames as u64);
    if let Ok(s) =
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} frames, {elapsed} (eta {eta})")
    {
        b.set_style(s.progress_chars("=> "));
    }
    b.set_message(what.to_string());
    b
}

/// Runs the float network over `frames` (one sequence, history carried) and observes every
/// tensor's values.
pub fn calibrate(exec: &Executor<'_>, frames: &[FrameData], progress: bool) -> Result<Calibrator> {
    let g = exec.graph();
    let mut cal = Calibrator::new();
    let mut seq = Sequence::new();
    let pb = bar(frames.len(), progress, "calibrating");
    for f in frames {
        f.check(&g.config)?;
        let inputs = seq.inputs(g, f.images.clone(), &f.pose);
        let out = exec.run(&inputs, true)?;
        let mut seen = BTreeMap::new();
        seen.insert("images".to_string(), f.images.clone());
        cal.observe_all(&seen);
        cal.observe_all(&out.values);
        let bev = out
            .values
            .get("bev_curr")
            .cloned()
            .ok_or_else(|| Error::invalid("graph has no bev_curr output"))?;
        seq.push(g, bev, f.pose);
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(cal)
}

/// Calibrates on `frames`, quantizes, plans and writes the blob (with Meta and Rig sections).
/// `weights_desc` says where the weights came from (stored in the Meta section).
#[allow(clippy::too_many_arguments)]
pub fn build_model(
    graph: &Graph,
    weights: &Weights,
    tables: &PoolTables,
    rig: &Rig,
    weights_desc: &str,
    frames: &[FrameData],
    frames_desc: &str,
    opts: &BuildOptions,
) -> Result<BuiltModel> {
    if frames.is_empty() {
        return Err(Error::invalid("calibration needs at least one frame"));
    }
    let exec = Executor::new(graph, weights, tables)?;
    let t0 = Instant::now();
    let cal = calibrate(&exec, frames, opts.progress)?;
    let calibration_seconds = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let ranges = cal.ranges(opts.method);
    let core = tables.to_core_layout()?;
    let q = quantize_graph(graph, weights, &core, &ranges, &opts.quantize)?;
    let plan = if opts.keep_all {
        q.builder.keep_all_plan()?
    } else {
        q.builder.plan()?
    };
    let meta = ModelMeta {
        format: META_FORMAT.into(),
        config: graph.config.clone(),
        weights: weights_desc.into(),
        calibration: CalibrationInfo {
            method: method_name(opts.method),
            frames: frames.len(),
            source: frames_desc.into(),
        },
        inputs: q
            .inputs
            .iter()
            .map(|(n, t)| NamedTensor {
                name: n.clone(),
                tensor: *t,
            })
            .collect(),
        outputs: q
            .outputs
            .iter()
            .map(|(n, t)| NamedTensor {
                name: n.clone(),
                tensor: *t,
            })
            .collect(),
        bev_curr: q.bev_curr,
        tensor_names: q.names.clone(),
        op_stages: q.op_stages.clone(),
        keep_all: opts.keep_all,
    };
    let blob = q.builder.to_blob_with(
        &plan,
        &[
            (SectionKind::Meta, meta.to_bytes()?, 4),
            (SectionKind::Rig, rig.to_json().into_bytes(), 4),
        ],
    )?;
    Ok(BuiltModel {
        blob,
        plan,
        graph: q,
        meta,
        calibration_seconds,
        quantize_seconds: t1.elapsed().as_secs_f64(),
    })
}

/// The method as the CLI spells it.
pub fn method_name(m: CalibMethod) -> String {
    match m {
        CalibMethod::MinMax => "minmax".into(),
        CalibMethod::Percentile(p) => format!("percentile:{p}"),
        CalibMethod::Mse => "mse".into(),
    }
}
