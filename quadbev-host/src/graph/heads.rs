//! The heads interface of a model: which of an imported ONNX model's inputs and outputs is
//! which engine tensor, and the decoder settings of its four heads. It is read from a
//! `heads.toml` (`--heads`) or from the `[heads]` table of a config file, lives in
//! [`NetConfig::heads`], and so travels with the config into the blob's Meta; the settings
//! become the blob's Heads section ([`crate::outputs::DecodeSpec::from_config`]), which the
//! host and the firmware decode from.
//!
//! ```toml
//! [outputs]                  # ONNX output name = engine output name
//! heatmap = "det.heatmap"
//! box_reg = "det.reg"
//! [inputs]                   # ONNX input name = engine input name
//! imgs = "images"
//! [det]
//! score_threshold = 0.25     # keep boxes with sigmoid score above this, in [0, 1]
//! max_per_task = 50          # boxes kept per NMS group after NMS
//! top_k = 200                # candidates per group before NMS (1..=500)
//! groups = [                 # NMS groups, in class order, covering every class
//!   { classes = 1, nms_radius = 4.0 },     # nms_radius: squared centre distance, m^2
//!   { classes = 2, nms_radius = 0.175 },
//! ]
//! [lane]
//! confidence_threshold = 0.5 # logit a lane cell needs
//! cluster_distance = 1.0     # embedding distance joining a cell to a cluster
//! min_cells = 4              # smaller clusters are dropped
//! [occ]
//! free_class = 0             # the class that is empty space
//! ```
//!
//! Every key is optional. An absent name keeps the ONNX name (which must then be the engine
//! name); an absent setting keeps the default: CenterPoint's six nuScenes groups for 10
//! detection classes, else one group with the car radius; score threshold 0.1, 83 boxes per
//! group, top-K 500; the lane decoder's defaults; the last occupancy class is free. An unknown
//! key is an error.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::NetConfig;
use crate::{Error, Result};

/// Names in an `[inputs]` or `[outputs]` table at most (the Heads section holds 64 outputs).
pub const MAX_RENAMES: usize = 64;
/// Bytes of one name at most.
pub const MAX_NAME_BYTES: usize = 256;
/// Boxes the host decoder holds over all groups (`max_per_task x groups` at most this).
pub const MAX_DECODED_BOXES: usize = crate::outputs::MAX_BOXES;

/// The heads interface: names and decoder settings (module doc).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadsSpec {
    /// ONNX input name to engine input name (`images`, `prev_bev.1`, `warp_grid.1`, ..).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub inputs: BTreeMap<String, String>,
    /// ONNX output name to engine output name (`bev_curr`, `det.heatmap`, ..).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub outputs: BTreeMap<String, String>,
    /// Detection decoder settings.
    #[serde(default, skip_serializing_if = "DetDecode::is_default")]
    pub det: DetDecode,
    /// Lane decoder settings.
    #[serde(default, skip_serializing_if = "LaneDecode::is_default")]
    pub lane: LaneDecode,
    /// Occupancy decoder settings.
    #[serde(default, skip_serializing_if = "OccDecode::is_default")]
    pub occ: OccDecode,
}

/// Detection decoder settings; `None` keeps the default.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetDecode {
    /// Boxes need a sigmoid score above this, in `[0, 1]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score_threshold: Option<f32>,
    /// Boxes kept per NMS group after NMS.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_per_task: Option<usize>,
    /// Candidates per group before NMS, `1..=500`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub top_k: Option<usize>,
    /// NMS groups in class order, covering every class.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub groups: Option<Vec<NmsGroup>>,
}

/// One NMS group of consecutive detection classes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NmsGroup {
    /// Classes in the group (the next ones after the previous group's).
    pub classes: usize,
    /// Circle-NMS threshold on the squared centre distance (m^2), CenterPoint's convention.
    pub nms_radius: f32,
}

/// Lane decoder settings; `None` keeps the default.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaneDecode {
    /// Confident cells have a confidence logit at least this.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence_threshold: Option<f32>,
    /// A cell joins a cluster whose mean embedding is closer than this; `> 0`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cluster_distance: Option<f32>,
    /// Clusters with fewer cells are dropped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_cells: Option<usize>,
}

/// Occupancy decoder settings; `None` keeps the default.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OccDecode {
    /// The class that is empty space (default: the last).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub free_class: Option<usize>,
}

impl DetDecode {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

impl LaneDecode {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

impl OccDecode {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

impl HeadsSpec {
    /// Whether nothing is set (the built-in names and the default settings).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Reads a `heads.toml` (TOML for `.toml`, else JSON), checked against nothing yet
    /// (the config checks it, [`NetConfig::validate`]).
    pub fn from_file(path: &std::path::Path) -> Result<Self> {
        let text = crate::limits::read_text_file(path)?;
        let what = path.display().to_string();
        if path.extension().is_some_and(|e| e == "toml") {
            toml::from_str(&text).map_err(|e| Error::format(&what, e))
        } else {
            serde_json::from_str(&text).map_err(|e| Error::format(&what, e))
        }
    }

    /// The engine name of the ONNX input `name`.
    pub fn input_name<'a>(&'a self, name: &'a str) -> &'a str {
        self.inputs.get(name).map_or(name, String::as_str)
    }

    /// The engine name of the ONNX output `name`.
    pub fn output_name<'a>(&'a self, name: &'a str) -> &'a str {
        self.outputs.get(name).map_or(name, String::as_str)
    }

    /// The ONNX name of each engine name the interface renames (inputs and outputs): the
    /// inverse of the `[inputs]` and `[outputs]` tables.
    pub fn onnx_names(&self) -> BTreeMap<String, String> {
        self.inputs
            .iter()
            .chain(&self.outputs)
            .map(|(onnx, engine)| (engine.clone(), onnx.clone()))
            .collect()
    }

    /// Checks the names (bounded, no two ONNX names on one engine name) and the settings
    /// against `cfg`'s heads (every error names the key). Whether the engine names are the
    /// config's inputs and outputs is checked by the import, which knows the model's.
    pub fn validate(&self, cfg: &NetConfig) -> Result<()> {
        let bad = |m: String| Err(Error::invalid(format!("heads: {m}")));
        for (table, map) in [("inputs", &self.inputs), ("outputs", &self.outputs)] {
            if map.len() > MAX_RENAMES {
                return bad(format!(
                    "[{table}] has {} names, at most {MAX_RENAMES}",
                    map.len()
                ));
            }
            let mut seen: BTreeMap<&str, &str> = BTreeMap::new();
            for (from, to) in map {
                for n in [from, to] {
                    if n.is_empty() || n.len() > MAX_NAME_BYTES {
                        return bad(format!(
                            "[{table}] name `{}` is not 1..={MAX_NAME_BYTES} bytes",
                            n.chars().take(64).collect::<String>()
                        ));
                    }
                }
                if let Some(first) = seen.insert(to, from) {
                    return bad(format!(
                        "[{table}] gives `{first}` and `{from}` the same name `{to}`"
                    ));
                }
            }
        }
        let d = &self.det;
        if let Some(t) = d.score_threshold {
            if !(0.0..=1.0).contains(&t) {
                return bad(format!("det.score_threshold {t} is not in [0, 1]"));
            }
        }
        if let Some(k) = d.top_k {
            let cap = quadbev_core::decode::det::DEFAULT_TOP_K;
            if k == 0 || k > cap {
                return bad(format!(
                    "det.top_k {k} is not in 1..={cap} (the decoder's capacity)"
                ));
            }
        }
        let groups = match &d.groups {
            Some(gs) => {
                let max = quadbev_core::decode::det::MAX_DET_GROUPS;
                if gs.is_empty() || gs.len() > max {
                    return bad(format!(
                        "det.groups has {} groups, want 1..={max}",
                        gs.len()
                    ));
                }
                let mut total = 0usize;
                for (i, g) in gs.iter().enumerate() {
                    if g.classes == 0 {
                        return bad(format!("det.groups[{i}] has no classes"));
                    }
                    if !(g.nms_radius.is_finite() && g.nms_radius >= 0.0) {
                        return bad(format!(
                            "det.groups[{i}].nms_radius {} is not finite and >= 0",
                            g.nms_radius
                        ));
                    }
                    total = total.saturating_add(g.classes);
                }
                if total != cfg.det.classes {
                    return bad(format!(
                        "det.groups cover {total} classes, the detection head has {}",
                        cfg.det.classes
                    ));
                }
                gs.len()
            }
            // A class count without defaults is the decoder's error (DecodeSpec::from_config).
            None => crate::outputs::default_det_groups(cfg.det.classes).map_or(1, |g| g.len()),
        };
        if let Some(m) = d.max_per_task {
            if m == 0 || m.saturating_mul(groups) > MAX_DECODED_BOXES {
                return bad(format!(
                    "det.max_per_task {m} x {groups} groups is not in 1..={MAX_DECODED_BOXES} boxes"
                ));
            }
        }
        let l = &self.lane;
        if let Some(t) = l.confidence_threshold {
            if !t.is_finite() {
                return bad(format!("lane.confidence_threshold {t} is not finite"));
            }
        }
        if let Some(c) = l.cluster_distance {
            if !(c.is_finite() && c > 0.0) {
                return bad(format!("lane.cluster_distance {c} is not finite and > 0"));
            }
        }
        if let Some(m) = l.min_cells {
            if u32::try_from(m).is_err() {
                return bad(format!("lane.min_cells {m} is above {}", u32::MAX));
            }
        }
        if let Some(f) = self.occ.free_class {
            if f >= cfg.occ.classes {
                return bad(format!(
                    "occ.free_class {f} is not below the {} occupancy classes",
                    cfg.occ.classes
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::outputs::DecodeSpec;

    fn tiny_with(heads: &str) -> Result<NetConfig> {
        let mut cfg = NetConfig::tiny();
        cfg.heads = toml::from_str(heads).map_err(|e| Error::invalid(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    #[test]
    fn a_heads_table_sets_the_decoders_and_keeps_the_rest_default() {
        let cfg = tiny_with(
            "[det]\nscore_threshold = 0.3\ntop_k = 64\ngroups = [{ classes = 4, nms_radius = 2.0 }, { classes = 6, nms_radius = 0.5 }]\n\
             [lane]\nmin_cells = 2\n[occ]\nfree_class = 0\n",
        )
        .unwrap();
        let spec = DecodeSpec::from_config(&cfg).unwrap();
        let default = DecodeSpec::from_config(&NetConfig::tiny()).unwrap();
        assert_eq!(spec.det.score_threshold, 0.3);
        assert_eq!(spec.det.max_per_task, default.det.max_per_task);
        assert_eq!(spec.det_top_k, 64);
        let groups: Vec<(u8, usize, f32)> = spec
            .det_groups
            .iter()
            .map(|g| (g.first_class, g.classes, g.nms_radius))
            .collect();
        assert_eq!(groups, [(0, 4, 2.0), (4, 6, 0.5)]);
        assert_eq!(spec.lane.min_cells, 2);
        assert_eq!(spec.lane.cluster_distance, default.lane.cluster_distance);
        assert_eq!(spec.occ.free_class, 0);
        assert_eq!(default.occ.free_class as usize, cfg.occ.classes - 1);
        // Everything else, grids included, is the config's.
        let same = DecodeSpec {
            det: default.det,
            det_top_k: default.det_top_k,
            det_groups: default.det_groups.clone(),
            lane: default.lane,
            occ: default.occ,
            ..spec.clone()
        };
        assert_eq!(same, default);
        // The settings survive the config's JSON (the blob's Meta) unchanged.
        let back: NetConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back, cfg);
        assert!(!serde_json::to_string(&NetConfig::tiny())
            .unwrap()
            .contains("heads"));
    }

    #[test]
    fn bad_heads_tables_are_refused_naming_the_key() {
        for (toml, want) in [
            ("[det]\nscore_threshold = 1.5\n", "det.score_threshold"),
            ("[det]\nscore_threshold = nan\n", "det.score_threshold"),
            ("[det]\ntop_k = 0\n", "det.top_k"),
            ("[det]\ntop_k = 501\n", "det.top_k"),
            ("[det]\nmax_per_task = 100\n", "det.max_per_task 100 x 6 groups"),
            ("[det]\ngroups = []\n", "det.groups has 0 groups"),
            (
                "[det]\ngroups = [{ classes = 4, nms_radius = 1.0 }]\n",
                "cover 4 classes, the detection head has 10",
            ),
            (
                "[det]\ngroups = [{ classes = 0, nms_radius = 1.0 }, { classes = 10, nms_radius = 1.0 }]\n",
                "det.groups[0] has no classes",
            ),
            (
                "[det]\ngroups = [{ classes = 10, nms_radius = -1.0 }]\n",
                "det.groups[0].nms_radius",
            ),
            ("[lane]\ncluster_distance = 0.0\n", "lane.cluster_distance"),
            ("[lane]\nconfidence_threshold = inf\n", "lane.confidence_threshold"),
            ("[lane]\nmin_cells = 99999999999\n", "lane.min_cells"),
            ("[occ]\nfree_class = 18\n", "occ.free_class 18"),
            (
                "[outputs]\na = \"det.reg\"\nb = \"det.reg\"\n",
                "gives `a` and `b` the same name `det.reg`",
            ),
            ("[outputs]\n\"\" = \"det.reg\"\n", "is not 1..=256 bytes"),
        ] {
            let e = tiny_with(toml).unwrap_err().to_string();
            assert!(e.contains(want), "{toml}: {e}");
        }
        let e = tiny_with("[det]\nscore = 0.3\n").unwrap_err().to_string();
        assert!(e.contains("unknown field `score`"), "{e}");
        let e = tiny_with("[dett]\n").unwrap_err().to_string();
        assert!(e.contains("unknown field `dett`"), "{e}");
    }
}
