//! From the float network to an INT8 model blob: calibration over frames, quantization
//! ([`crate::quantize::convert`]), the memory plan, and the Meta, Rig and Heads sections (the
//! Heads section: each output's role by its name and the decoder settings of the network,
//! [`crate::outputs::heads_section`], what firmware decodes with).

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
use crate::outputs::{heads_section, DecodeSpec};
use crate::quantize::calib::{CalibMethod, Calibrator};
use crate::quantize::convert::{quantize_graph, QuantizeOptions, QuantizedGraph};
use crate::quantize::images_in_place::read_images_in_place;
use crate::quantize::occ_classes::fuse_occ_classifier;
use crate::quantize::stream::{stream_cameras, Schedule};
use crate::rig::Rig;
use crate::trained::WeightSource;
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
    /// How the extractor runs the cameras ([`crate::quantize::stream`]).
    pub schedule: Schedule,
    /// Fuse the occupancy classifier with its argmax: the occupancy output is `occ.classes`
    /// (u8 class indices), the logits never exist ([`crate::quantize::occ_classes`]).
    pub occ_classes: bool,
    /// Read the camera images in place from the caller's buffers instead of copying them
    /// into the arena ([`crate::quantize::images_in_place`]).
    pub images_in_place: bool,
}

impl Default for BuildOptions {
    fn default() -> Self {
        Self {
            method: CalibMethod::Percentile(99.99),
            quantize: QuantizeOptions::default(),
            keep_all: false,
            progress: false,
            schedule: Schedule::Batched,
            occ_classes: false,
            images_in_place: false,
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

    /// Sum of every tensor's bytes rounded up to the tensor alignment (the keep-all arena).
    pub fn naive_bytes_aligned(&self) -> usize {
        self.plan
            .tensors
            .iter()
            .map(|t| t.size.div_ceil(t.align.max(1)) * t.align.max(1))
            .sum()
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

/// Calibrates `net` on `frames`, quantizes, plans and writes the blob (with Meta, Rig and
/// Heads sections; the Meta says where the weights came from).
pub fn build_model(
    net: &FloatNet,
    frames: &[FrameData],
    frames_desc: &str,
    opts: &BuildOptions,
) -> Result<BuiltModel> {
    if frames.is_empty() {
        return Err(Error::invalid("calibration needs at least one frame"));
    }
    let exec = Executor::new(&net.graph, &net.weights, &net.tables)?;
    let t0 = Instant::now();
    let cal = calibrate(&exec, frames, opts.progress)?;
    let calibration_seconds = t0.elapsed().as_secs_f64();
    quantize_to_model(
        net,
        &cal.ranges(opts.method),
        CalibrationInfo {
            method: method_name(opts.method),
            frames: frames.len(),
            source: frames_desc.into(),
        },
        calibration_seconds,
        opts,
    )
}

/// Quantizes `src` with `ranges`, plans the arena and writes the blob with its Meta, Rig and
/// Heads sections.
fn quantize_to_model(
    src: &FloatNet,
    ranges: &BTreeMap<String, (f32, f32)>,
    calibration: CalibrationInfo,
    calibration_seconds: f64,
    opts: &BuildOptions,
) -> Result<BuiltModel> {
    let t1 = Instant::now();
    let core = src.tables.to_core_layout()?;
    let mut q = quantize_graph(&src.graph, &src.weights, &core, ranges, &opts.quantize)?;
    let spec = DecodeSpec::from_config(&src.graph.config)?;
    // Fused before streaming: the streamed split is searched against the graph's own bound.
    if opts.occ_classes {
        q = fuse_occ_classifier(&q, &spec.occ)?;
    }
    // Also before streaming: the per-camera inputs keep the flag, and the split is searched
    // with the images out of the arena.
    if opts.images_in_place {
        read_images_in_place(&mut q);
    }
    if opts.schedule == Schedule::Streamed {
        q = stream_cameras(&q, &core)?;
    }
    let plan = if opts.keep_all {
        q.builder.keep_all_plan()?
    } else {
        q.builder.plan()?
    };
    let meta = meta_of(&q, src, calibration, opts.keep_all, opts.schedule);
    let names: Vec<&str> = q.outputs.iter().map(|(n, _)| n.as_str()).collect();
    let heads = heads_section(&q.builder, &names, &spec)?;
    let blob = q.builder.to_blob_with(
        &plan,
        &[
            (SectionKind::Meta, meta.to_bytes()?, 4),
            (SectionKind::Rig, src.rig.to_json().into_bytes(), 4),
            (SectionKind::Heads, heads, 4),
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

fn meta_of(
    q: &QuantizedGraph,
    net: &FloatNet,
    calibration: CalibrationInfo,
    keep_all: bool,
    schedule: Schedule,
) -> ModelMeta {
    let named = |v: &[(String, usize)]| {
        v.iter()
            .map(|(n, t)| NamedTensor {
                name: n.clone(),
                tensor: *t,
            })
            .collect()
    };
    ModelMeta {
        format: META_FORMAT.into(),
        config: net.graph.config.clone(),
        weights: net.weights_desc.clone(),
        weights_seed: net.weights_seed,
        trained_weights: net.trained.clone(),
        onnx: net.onnx.clone(),
        calibration,
        inputs: named(&q.inputs),
        outputs: named(&q.outputs),
        bev_curr: q.bev_curr,
        tensor_names: q.names.clone(),
        op_stages: q.op_stages.clone(),
        channel_gains: q.channel_gains.clone(),
        keep_all,
        schedule,
    }
}

/// The method as the CLI spells it.
pub fn method_name(m: CalibMethod) -> String {
    match m {
        CalibMethod::MinMax => "minmax".into(),
        CalibMethod::Percentile(p) => format!("percentile:{p}"),
        CalibMethod::Mse => "mse".into(),
    }
}

/// Everything a model is built from, with the built-in defaults: the config's trained weights
/// where it has them (else synthetic ones from seed 0), synthetic calibration scenes, the
/// nuScenes-like rig at the network's input size.
#[derive(Debug, Clone, PartialEq)]
pub struct Recipe {
    /// The network.
    pub config: crate::graph::NetConfig,
    /// The float weights of the built-in network (ignored with `onnx_file`).
    pub weights: WeightSource,
    /// An ONNX model to import the graph and weights from (the config gives its sizes and
    /// must match its interface); `None`: the built-in network with `weights`.
    pub onnx_file: Option<std::path::PathBuf>,
    /// Rig; `None`: [`Rig::nuscenes_like`] at the input size.
    pub rig: Option<Rig>,
    /// Seed of the first synthetic calibration scene (validation uses other seeds).
    pub calib_seed: u64,
    /// Calibration scenes: seeds `calib_seed .. calib_seed + calib_scenes`.
    pub calib_scenes: usize,
    /// Calibration frames per scene.
    pub calib_frames: usize,
    /// Build options.
    pub options: BuildOptions,
}

/// Default seed of the first calibration scene: kept apart from the validation scenes
/// (seeds 1..).
pub const CALIB_SEED: u64 = 1000;

/// Default calibration scenes. One scene's ranges do not cover another's: with 8 frames of
/// one scene the held-out scenes clipped often (local SQNR of `det.reg` 20.8 dB with min/max
/// ranges); 6 scenes of 4 frames gave 37.5 dB, and percentile ranges became the best choice;
/// 10 scenes raised the lowest head output on held-out scene 1 from 21.0 to 21.7 dB
/// (measured on the tiny preset, scene 1 held out).
pub const CALIB_SCENES: usize = 10;

/// The float side of a recipe: graph, weights, tables and rig.
pub struct FloatNet {
    /// Graph.
    pub graph: Graph,
    /// Weights.
    pub weights: Weights,
    /// Pooling tables.
    pub tables: PoolTables,
    /// Rig.
    pub rig: Rig,
    /// Where the weights came from.
    pub weights_desc: String,
    /// Seed of synthetic weights (`None`: trained weights or a file).
    pub weights_seed: Option<u64>,
    /// The id of the built-in trained weights ([`crate::trained::TrainedWeights::id`]), if
    /// these are they.
    pub trained: Option<String>,
    /// The ONNX file (its name) the graph and weights were imported from; `None`: the
    /// built-in network of the config.
    pub onnx: Option<String>,
}

impl Recipe {
    /// The built-in recipe for `config`: its trained weights where it has them, else synthetic
    /// ones from seed 0 ([`WeightSource::default_for`]), 4 calibration frames of each of
    /// [`CALIB_SCENES`] scenes from [`CALIB_SEED`], default options.
    pub fn builtin(config: crate::graph::NetConfig) -> Self {
        Self {
            weights: WeightSource::default_for(&config),
            config,
            onnx_file: None,
            rig: None,
            calib_seed: CALIB_SEED,
            calib_scenes: CALIB_SCENES,
            calib_frames: 4,
            options: BuildOptions::default(),
        }
    }

    /// Builds the float network of the recipe.
    pub fn float_net(&self) -> Result<FloatNet> {
        let rig = match &self.rig {
            Some(r) => r.clone(),
            None => Rig::nuscenes_like(self.config.image_w as u32, self.config.image_h as u32),
        };
        let file_name = |p: &std::path::Path| -> String {
            p.file_name()
                .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into())
        };
        if let Some(p) = &self.onnx_file {
            let imp = crate::onnx::import::import_file(p, &self.config)?;
            // A rig given with the model rebuilds the tables for it (same sizes: the graph's
            // shapes do not change); otherwise the model's own tables are kept.
            let tables = match &self.rig {
                Some(r) => crate::float::exec::pool_tables(&self.config, r)?,
                None => imp.tables,
            };
            return Ok(FloatNet {
                graph: imp.graph,
                weights: imp.weights,
                tables,
                rig,
                weights_desc: file_name(p),
                weights_seed: None,
                trained: None,
                onnx: Some(file_name(p)),
            });
        }
        let graph = crate::graph::build(&self.config)?;
        let tables = crate::float::exec::pool_tables(&self.config, &rig)?;
        let weights = self.weights.load(&graph)?;
        Ok(FloatNet {
            weights_desc: self.weights.describe(&graph),
            weights_seed: self.weights.seed(),
            trained: self.weights.trained_id(&graph)?,
            graph,
            weights,
            tables,
            rig,
            onnx: None,
        })
    }

    /// Calibrates on the recipe's synthetic scene and builds the model.
    pub fn build(&self, net: &FloatNet) -> Result<BuiltModel> {
        let mut frames = Vec::new();
        for k in 0..self.calib_scenes.max(1) as u64 {
            frames.extend(crate::frames::scene_frames(
                self.calib_seed + k,
                self.calib_frames,
                &net.rig,
            )?);
        }
        let desc = format!(
            "synthetic scenes {}..{}, {} frames each",
            self.calib_seed,
            self.calib_seed + self.calib_scenes.max(1) as u64 - 1,
            self.calib_frames
        );
        self.build_with_frames(net, &frames, &desc)
    }

    /// Builds the model calibrated on `frames`.
    pub fn build_with_frames(
        &self,
        net: &FloatNet,
        frames: &[FrameData],
        desc: &str,
    ) -> Result<BuiltModel> {
        build_model(net, frames, desc, &self.options)
    }
}

/// An uncalibrated model of `net` (every activation range `[-4, 4]`): the same graph, sizes,
/// plan and speed as a calibrated one, for memory plans and speed measurements where the
/// float network is too slow to calibrate (the `paper` preset). Not for accuracy.
pub fn uncalibrated_model(net: &FloatNet, opts: &BuildOptions) -> Result<BuiltModel> {
    let g = &net.graph;
    let mut ranges = BTreeMap::new();
    for t in &g.tensors {
        ranges.insert(t.name.clone(), (-4.0f32, 4.0f32));
    }
    quantize_to_model(
        net,
        &ranges,
        CalibrationInfo {
            method: "uncalibrated".into(),
            frames: 0,
            source: "none".into(),
        },
        0.0,
        opts,
    )
}
