//! The model blob's Meta section (JSON: what the model was built for and from, and the names
//! of its graph inputs and head outputs) and Rig section (the rig JSON the BEV-pool tables
//! were computed from). Firmware ignores both; the host checks them before it runs a blob.

use crate::quantize::stream::{camera_input_name, Schedule};
use quadbev_core::exec::graph::{Elem, Model};
use quadbev_core::kernels::Nhwc;
use quadbev_core::model::{Blob, SectionKind};
use serde::{Deserialize, Serialize};

use crate::graph::NetConfig;
use crate::outputs::HEAD_OUTPUTS;
use crate::quantize::occ_classes::OCC_CLASSES;

/// Index of the occupancy output in [`HEAD_OUTPUTS`].
const OCC_OUTPUT: usize = HEAD_OUTPUTS.len() - 1;
use crate::rig::Rig;
use crate::{Error, Result};

/// An error in the blob's Meta section.
fn meta_err(msg: String) -> Error {
    Error::format("model blob Meta section", msg)
}

fn shape(s: Nhwc) -> String {
    format!("{} x {} x {} x {}", s.n, s.h, s.w, s.c)
}

/// Value of [`ModelMeta::format`].
pub const META_FORMAT: &str = "quadbev-int8-model";

/// A named graph input or head output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NamedTensor {
    /// Name (the float graph's tensor name, or `images.u8`).
    pub name: String,
    /// INT8 tensor index.
    pub tensor: usize,
}

/// How the model was calibrated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationInfo {
    /// Range method (`minmax`, `percentile:P`, `mse`).
    pub method: String,
    /// Calibration frames.
    pub frames: usize,
    /// Where they came from (e.g. `synthetic scene seed 1000`).
    pub source: String,
}

/// The Meta section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// Always [`META_FORMAT`].
    pub format: String,
    /// The network configuration (its `name` is the preset).
    pub config: NetConfig,
    /// Where the float weights came from.
    pub weights: String,
    /// Seed of the synthetic float weights (`None`: trained weights or a weights file).
    pub weights_seed: Option<u64>,
    /// The id of the built-in trained weights the model was built from
    /// ([`crate::trained::TrainedWeights::id`]); absent: synthetic weights or a file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trained_weights: Option<String>,
    /// The ONNX file (its name) the float graph and weights were imported from; absent: the
    /// built-in network of `config`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub onnx: Option<String>,
    /// Calibration.
    pub calibration: CalibrationInfo,
    /// Graph inputs in order.
    pub inputs: Vec<NamedTensor>,
    /// Head outputs in order.
    pub outputs: Vec<NamedTensor>,
    /// The `bev_curr` tensor.
    pub bev_curr: usize,
    /// Name of every INT8 tensor.
    pub tensor_names: Vec<String>,
    /// Stage of every INT8 op (the float graph's stage names, `input` for the normalization).
    pub op_stages: Vec<String>,
    /// Equalized concatenations: INT8 tensor -> per-channel gain (real value = float value x
    /// gain; the validation divides it out).
    #[serde(default)]
    pub channel_gains: std::collections::BTreeMap<usize, Vec<f32>>,
    /// Whether the blob uses the keep-all debug plan (every tensor readable after a frame).
    pub keep_all: bool,
    /// How the extractor runs the cameras (absent in blobs written before the streamed
    /// schedule existed: batched).
    #[serde(default)]
    pub schedule: Schedule,
}

impl ModelMeta {
    /// Graph inputs that hold camera images: 1 (batched) or one per camera (streamed).
    pub fn image_inputs(&self) -> usize {
        match self.schedule {
            Schedule::Batched => 1,
            Schedule::Streamed => self.config.cameras,
        }
    }

    /// The JSON bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        serde_json::to_vec(self).map_err(|e| Error::format("model metadata", e))
    }

    /// Reads the Meta and Rig sections of `blob` and checks them on their own: the config
    /// within [`NetConfig::validate`]'s bounds, the rig valid and feeding that config. Errors
    /// say which section they come from; [`ModelMeta::check_graph`] checks both against the
    /// blob's graph.
    pub fn from_blob(blob: &Blob<'_>) -> Result<(Self, Rig)> {
        let meta = blob.get(SectionKind::Meta).ok_or_else(|| {
            Error::invalid("model blob has no Meta section (not made by `quadbev quantize`?)")
        })?;
        let m: ModelMeta = serde_json::from_slice(meta.bytes())
            .map_err(|e| Error::format("model blob Meta section", e))?;
        if m.format != META_FORMAT {
            return Err(Error::invalid(format!(
                "model blob Meta format `{}`, want `{META_FORMAT}`",
                m.format
            )));
        }
        m.config
            .validate()
            .map_err(|e| meta_err(format!("config: {e}")))?;
        let rig = blob
            .get(SectionKind::Rig)
            .ok_or_else(|| Error::invalid("model blob has no Rig section"))?;
        let text = std::str::from_utf8(rig.bytes())
            .map_err(|e| Error::format("model blob Rig section", e))?;
        let rig = Rig::from_json(text).map_err(|e| Error::format("model blob Rig section", e))?;
        rig.check_for(&m.config).map_err(|e| {
            Error::format(
                "model blob Rig section",
                format!("disagrees with the Meta section's config: {e}"),
            )
        })?;
        Ok((m, rig))
    }

    /// Checks the Meta section against the blob's loaded graph `g`, field by field, before
    /// anything is sized from it: the named inputs and outputs are the graph's, in order; the
    /// image input is `cameras x image_h x image_w x 3`; there is one warp-grid input and one
    /// carry per history frame (`frames - 1`), each `1 x ny x nx x 2` i32 on the `bev` grid;
    /// `bev_curr` is `1 x ny x nx x context_channels`; the head outputs have the config's
    /// grids and class counts; one tensor name per tensor, one stage per op; every channel
    /// gain vector as long as its tensor's channels, finite and non-zero.
    pub fn check_graph(&self, g: &Model<'_>) -> Result<()> {
        let cfg = &self.config;
        let desc = |t: usize, what: &str| {
            if t >= g.tensor_count() {
                return Err(meta_err(format!(
                    "`{what}` names tensor {t}, the graph has {} tensors",
                    g.tensor_count()
                )));
            }
            g.tensor(t).map_err(Error::blob)
        };
        let want = |field: &str, got: Nhwc, want: Nhwc, tensor: &str| -> Result<()> {
            if got == want {
                return Ok(());
            }
            Err(meta_err(format!(
                "`{field}` disagrees with the graph: tensor `{tensor}` is {}, the config makes it {}",
                shape(got),
                shape(want)
            )))
        };
        // Inputs: the images (one batched input, or one per camera when streamed), then the
        // warp grids.
        let history = cfg.frames - 1; // frames >= 1 (validated)
        let images = self.image_inputs();
        if g.input_count() != images + history || g.carry_count() != history {
            return Err(meta_err(format!(
                "`config.frames` = {} needs {history} warp-grid inputs and history carries after {images} image input(s) ({} schedule); the graph has {} inputs and {} carries",
                cfg.frames,
                self.schedule.name(),
                g.input_count(),
                g.carry_count()
            )));
        }
        if self.inputs.len() != g.input_count() {
            return Err(meta_err(format!(
                "`inputs` lists {} tensors, the graph has {} inputs",
                self.inputs.len(),
                g.input_count()
            )));
        }
        for (k, named) in self.inputs.iter().enumerate() {
            let t = g.input(k).map_err(Error::blob)?;
            let expect = match self.schedule {
                Schedule::Batched if k == 0 => "images.u8".to_string(),
                Schedule::Streamed if k < images => camera_input_name(k),
                _ => format!("warp_grid.{}", k + 1 - images),
            };
            if named.tensor != t || named.name != expect {
                return Err(meta_err(format!(
                    "`inputs[{k}]` is `{}` (tensor {}), the graph's input {k} is tensor {t} (`{expect}`)",
                    named.name, named.tensor
                )));
            }
            let d = desc(t, &format!("inputs[{k}]"))?;
            if k < images {
                let n = if images == 1 { cfg.cameras } else { 1 };
                let w = Nhwc::new(n, cfg.image_h, cfg.image_w, 3);
                for (field, ok) in [
                    ("config.cameras", d.shape.n == w.n),
                    ("config.image_h", d.shape.h == w.h),
                    ("config.image_w", d.shape.w == w.w),
                ] {
                    if !ok {
                        want(field, d.shape, w, &expect)?;
                    }
                }
                want("config (images)", d.shape, w, &expect)?;
            } else {
                let w = Nhwc::new(1, cfg.bev.ny(), cfg.bev.nx(), 2);
                want("config.bev", d.shape, w, &expect)?;
                if d.elem != Elem::I32 {
                    return Err(meta_err(format!("`{expect}` is not an i32 tensor")));
                }
            }
        }
        // The BEV feature the history keeps.
        let d = desc(self.bev_curr, "bev_curr")?;
        let w = Nhwc::new(1, cfg.bev.ny(), cfg.bev.nx(), cfg.context_channels);
        if d.shape.c != w.c {
            want("config.context_channels", d.shape, w, "bev_curr")?;
        }
        want("config.bev", d.shape, w, "bev_curr")?;
        // Head outputs, in order, with the config's grids and classes.
        if self.outputs.len() != g.output_count() || g.output_count() != HEAD_OUTPUTS.len() {
            return Err(meta_err(format!(
                "`outputs` lists {} tensors, the graph has {} head outputs, the decoders read {}",
                self.outputs.len(),
                g.output_count(),
                HEAD_OUTPUTS.len()
            )));
        }
        let (nx, ny) = (cfg.bev.nx(), cfg.bev.ny());
        let up = cfg.lane.upsample;
        for (k, named) in self.outputs.iter().enumerate() {
            let t = g.output(k).map_err(Error::blob)?;
            let fused = k == OCC_OUTPUT && named.name == OCC_CLASSES;
            if named.tensor != t || (named.name != HEAD_OUTPUTS[k] && !fused) {
                return Err(meta_err(format!(
                    "`outputs[{k}]` is `{}` (tensor {}), the graph's head output {k} is tensor {t} (`{}`)",
                    named.name, named.tensor, HEAD_OUTPUTS[k]
                )));
            }
            let d = desc(t, &format!("outputs[{k}]"))?;
            let (field, w) = match named.name.as_str() {
                "det.heatmap" => ("config.det.classes", Nhwc::new(1, ny, nx, cfg.det.classes)),
                "det.reg" | "det.rot" | "det.vel" => ("config.bev", Nhwc::new(1, ny, nx, 2)),
                "det.height" => ("config.bev", Nhwc::new(1, ny, nx, 1)),
                "det.dim" => ("config.bev", Nhwc::new(1, ny, nx, 3)),
                "map.logits" => (
                    "config.map",
                    Nhwc::new(1, cfg.map.grid.ny(), cfg.map.grid.nx(), cfg.map.classes),
                ),
                "lane.confidence" | "lane.offset" => {
                    ("config.lane.upsample", Nhwc::new(1, ny * up, nx * up, 1))
                }
                "lane.embedding" => ("config.lane.upsample", Nhwc::new(1, ny * up, nx * up, 2)),
                "lane.class" => (
                    "config.lane",
                    Nhwc::new(1, ny * up, nx * up, cfg.lane.classes),
                ),
                "occ.logits" => (
                    "config.occ",
                    Nhwc::new(
                        1,
                        cfg.occ.grid.ny(),
                        cfg.occ.grid.nx(),
                        cfg.occ.z_bins * cfg.occ.classes,
                    ),
                ),
                OCC_CLASSES => (
                    "config.occ",
                    Nhwc::new(1, cfg.occ.grid.ny(), cfg.occ.grid.nx(), cfg.occ.z_bins),
                ),
                other => return Err(meta_err(format!("unknown head output `{other}`"))),
            };
            want(field, d.shape, w, &named.name)?;
            let elem = if fused { Elem::U8 } else { Elem::I8 };
            if d.elem != elem {
                return Err(meta_err(format!(
                    "`outputs[{k}]` (`{}`) is a {} tensor, not {}",
                    named.name,
                    d.elem.name(),
                    elem.name()
                )));
            }
        }
        if self.tensor_names.len() != g.tensor_count() || self.op_stages.len() != g.op_count() {
            return Err(meta_err(format!(
                "`tensor_names` has {} names and `op_stages` {} stages; the graph has {} tensors and {} ops",
                self.tensor_names.len(),
                self.op_stages.len(),
                g.tensor_count(),
                g.op_count()
            )));
        }
        for (&t, gains) in &self.channel_gains {
            let d = desc(t, "channel_gains")?;
            if gains.len() != d.shape.c || gains.iter().any(|v| !v.is_finite() || *v == 0.0) {
                return Err(meta_err(format!(
                    "`channel_gains` of tensor {t}: {} gains for {} channels, each must be finite and non-zero",
                    gains.len(),
                    d.shape.c
                )));
            }
        }
        Ok(())
    }

    /// Errors unless the model was built for `cfg` (same preset name and sizes).
    pub fn check_config(&self, cfg: &NetConfig) -> Result<()> {
        if self.config != *cfg {
            return Err(Error::invalid(format!(
                "the model blob was built for network `{}`, not `{}`{}",
                self.config.name,
                cfg.name,
                if self.config.name == cfg.name
                    && (NetConfig {
                        heads: cfg.heads.clone(),
                        ..self.config.clone()
                    }) == *cfg
                {
                    " (same sizes, a different heads interface: give the same --heads)"
                } else if self.config.name == cfg.name {
                    " (same preset name, different sizes)"
                } else {
                    ""
                }
            )));
        }
        Ok(())
    }

    /// Whether the occupancy classifier is fused with its argmax (the output `occ.classes`
    /// instead of `occ.logits`).
    pub fn occ_classes(&self) -> bool {
        self.outputs.iter().any(|o| o.name == OCC_CLASSES)
    }

    /// INT8 tensor of the head output `name`.
    pub fn output(&self, name: &str) -> Result<usize> {
        self.outputs
            .iter()
            .find(|o| o.name == name)
            .map(|o| o.tensor)
            .ok_or_else(|| Error::invalid(format!("model has no head output `{name}`")))
    }
}
