//! The model blob's Meta section (JSON: what the model was built for and from, and the names
//! of its graph inputs and head outputs) and Rig section (the rig JSON the BEV-pool tables
//! were computed from). Firmware ignores both; the host checks them before it runs a blob.

use quadbev_core::model::{Blob, SectionKind};
use serde::{Deserialize, Serialize};

use crate::graph::NetConfig;
use crate::rig::Rig;
use crate::{Error, Result};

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
    /// Seed of the synthetic float weights (`None`: a weights file).
    pub weights_seed: Option<u64>,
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
}

impl ModelMeta {
    /// The JSON bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        serde_json::to_vec(self).map_err(|e| Error::format("model metadata", e))
    }

    /// Reads the Meta and Rig sections of `blob`.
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
        let rig = blob
            .get(SectionKind::Rig)
            .ok_or_else(|| Error::invalid("model blob has no Rig section"))?;
        let text = std::str::from_utf8(rig.bytes())
            .map_err(|e| Error::format("model blob Rig section", e))?;
        Ok((m, Rig::from_json(text)?))
    }

    /// Errors unless the model was built for `cfg` (same preset name and sizes).
    pub fn check_config(&self, cfg: &NetConfig) -> Result<()> {
        if self.config != *cfg {
            return Err(Error::invalid(format!(
                "the model blob was built for network `{}`, not `{}`{}",
                self.config.name,
                cfg.name,
                if self.config.name == cfg.name {
                    " (same preset name, different sizes)"
                } else {
                    ""
                }
            )));
        }
        Ok(())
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
