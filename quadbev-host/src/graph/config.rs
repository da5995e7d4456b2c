//! Network sizes: the `paper`, `small` and `tiny` presets and config files (TOML or JSON) that
//! override any field of a preset.
//!
//! A config file is a partial [`NetConfig`]: an optional `preset = "paper" | "small" | "tiny"`
//! key picks the base (default `tiny`), every other key replaces that field (tables merge key by
//! key), and an unknown key is an error, so a typo is never silently ignored.

use serde::{Deserialize, Serialize};
use std::path::Path;

use super::heads::HeadsSpec;
use crate::{Error, Result};

/// A rectangular grid over the ego ground plane (x forward, y left), metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// Lower x bound.
    pub x_min: f32,
    /// Upper x bound.
    pub x_max: f32,
    /// Lower y bound.
    pub y_min: f32,
    /// Upper y bound.
    pub y_max: f32,
    /// Lower z bound.
    pub z_min: f32,
    /// Upper z bound.
    pub z_max: f32,
    /// Cell size in x and y.
    pub cell: f32,
}

impl GridSpec {
    /// As the table builder's type.
    pub fn bev_grid(&self) -> crate::bev::BevGrid {
        crate::bev::BevGrid {
            x_min: self.x_min,
            x_max: self.x_max,
            y_min: self.y_min,
            y_max: self.y_max,
            z_min: self.z_min,
            z_max: self.z_max,
            cell: self.cell,
        }
    }

    /// Number of cells along x (columns).
    pub fn nx(&self) -> usize {
        ((self.x_max - self.x_min) / self.cell).round().max(0.0) as usize
    }
    /// Number of cells along y (rows).
    pub fn ny(&self) -> usize {
        ((self.y_max - self.y_min) / self.cell).round().max(0.0) as usize
    }
    /// A square grid `[-half, half]` in x and y with cell `cell` and z range `[z_min, z_max]`.
    pub fn square(half: f32, cell: f32, z_min: f32, z_max: f32) -> Self {
        GridSpec {
            x_min: -half,
            x_max: half,
            y_min: -half,
            y_max: half,
            z_min,
            z_max,
            cell,
        }
    }
}

/// Depth bins `[min, max)` in steps of `step` metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthSpec {
    /// First bin's depth.
    pub min: f32,
    /// End of the range (exclusive).
    pub max: f32,
    /// Bin width.
    pub step: f32,
}

impl DepthSpec {
    /// Number of bins (the rule of [`crate::bev::DepthBins::count`]).
    pub fn count(&self) -> usize {
        self.bins().count()
    }

    /// As the table builder's type.
    pub fn bins(&self) -> crate::bev::DepthBins {
        crate::bev::DepthBins {
            min: self.min,
            max: self.max,
            step: self.step,
        }
    }
}

/// The activation of the backbone's convolutions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackboneAct {
    /// x * sigmoid(x), YOLOv7's default `Conv` activation (used by its ELAN backbone).
    Silu,
    /// LeakyReLU(0.1), as yolov7-tiny uses.
    LeakyRelu,
    /// ReLU.
    Relu,
}

/// How the BEV-pool tables place the frustum points and pick their cells: the convention
/// the model was trained with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoolConvention {
    /// Points at the feature pixels' centres, cells by floor (this project's).
    #[default]
    Centres,
    /// BEVDet's: points at `linspace(0, W_in - 1, W_feat)` (and rows likewise), cells by
    /// truncation toward zero (`.long()`), for a model trained with BEVDet code.
    Bevdet,
}

impl PoolConvention {
    /// The table builder's point placement and cell rule.
    pub fn rules(self) -> (crate::bev::tables::Sampling, crate::bev::CellRule) {
        use crate::bev::tables::Sampling;
        match self {
            PoolConvention::Centres => (Sampling::Centres, crate::bev::CellRule::Floor),
            PoolConvention::Bevdet => {
                (Sampling::Linspace, crate::bev::CellRule::TruncateTowardZero)
            }
        }
    }

    fn is_default(&self) -> bool {
        *self == PoolConvention::Centres
    }
}

/// Every size of the network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetConfig {
    /// Name (the preset's name or the config's).
    pub name: String,
    /// Cameras (the batch of the camera stages).
    pub cameras: usize,
    /// Network input height (after the rig's resize and crop); a multiple of 32.
    pub image_h: usize,
    /// Network input width; a multiple of 32.
    pub image_w: usize,
    /// Backbone activation.
    pub backbone_act: BackboneAct,
    /// Channels of the four stem convolutions (3x3, strides 1, 2, 1, 2).
    pub stem: [usize; 4],
    /// Hidden channels of the ELAN block of each stage (stride 4, 8, 16, 32).
    pub elan_hidden: [usize; 4],
    /// Output channels of the ELAN block of each stage.
    pub elan_out: [usize; 4],
    /// Chained 3x3 convolutions in each ELAN block (YOLOv7: 4; every second one is concatenated).
    pub elan_depth: usize,
    /// Output channels of the image neck (LSS-FPN).
    pub neck_channels: usize,
    /// Mid channels of the depth net.
    pub depth_mid: usize,
    /// Channels of each ASPP branch in the depth net.
    pub depth_aspp: usize,
    /// Depth bins.
    pub depth: DepthSpec,
    /// Context channels C lifted to the BEV.
    pub context_channels: usize,
    /// The BEV grid (one z bin).
    pub bev: GridSpec,
    /// Frames fused (current + previous).
    pub frames: usize,
    /// Channels of the three stride-2 stages of the BEV encoder.
    pub bev_channels: [usize; 3],
    /// Basic blocks per BEV encoder stage.
    pub bev_blocks: [usize; 3],
    /// Output channels of the BEV neck (FPN_LSS); its inner width is twice this.
    pub bev_neck_channels: usize,
    /// Detection head.
    pub det: DetConfig,
    /// Map segmentation head.
    pub map: MapConfig,
    /// Lane head.
    pub lane: LaneConfig,
    /// Occupancy head.
    pub occ: OccConfig,
    /// How the BEV-pool tables are built (absent: `centres`; `bevdet` for a model trained
    /// with BEVDet's frustum).
    #[serde(default, skip_serializing_if = "PoolConvention::is_default")]
    pub pool_convention: PoolConvention,
    /// The heads interface: an imported model's input and output names and the decoder
    /// settings (absent: the built-in names and the defaults; [`super::heads`]).
    #[serde(default, skip_serializing_if = "HeadsSpec::is_default")]
    pub heads: HeadsSpec,
}

/// CenterPoint detection head (one task group over all classes, at the BEV grid).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetConfig {
    /// Task encoder channels.
    pub encoder: usize,
    /// Hidden channels of each separate head.
    pub head_conv: usize,
    /// Heatmap classes.
    pub classes: usize,
}

/// BEVFusion map segmentation head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapConfig {
    /// Task encoder channels.
    pub encoder: usize,
    /// Classifier channels.
    pub channels: usize,
    /// Classes.
    pub classes: usize,
    /// Output grid.
    pub grid: GridSpec,
}

/// BEVLaneDet lane head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaneConfig {
    /// Task encoder channels.
    pub encoder: usize,
    /// Channels after the transposed convolution.
    pub channels: usize,
    /// Upsampling factor of the transposed convolution (1, 2 or 4).
    pub upsample: usize,
    /// Lane classes K.
    pub classes: usize,
}

/// FlashOcc occupancy head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OccConfig {
    /// Task encoder channels.
    pub encoder: usize,
    /// Channels of the final 3x3 convolution (the MLP is C -> 2C -> z_bins * classes).
    pub channels: usize,
    /// Height bins.
    pub z_bins: usize,
    /// Classes (the last one is `free`).
    pub classes: usize,
    /// Output grid (x, y; z range split into `z_bins`).
    pub grid: GridSpec,
}

impl NetConfig {
    /// The paper's network: 6 x 3 x 256 x 704, 118 depth bins, 80 context channels,
    /// 128 x 128 BEV at 0.8 m, 4 frames, heads at their own grids.
    pub fn paper() -> Self {
        NetConfig {
            name: "paper".into(),
            cameras: 6,
            image_h: 256,
            image_w: 704,
            backbone_act: BackboneAct::Silu,
            stem: [32, 64, 64, 128],
            elan_hidden: [64, 128, 256, 256],
            elan_out: [256, 512, 1024, 1024],
            elan_depth: 4,
            neck_channels: 256,
            depth_mid: 256,
            depth_aspp: 96,
            depth: DepthSpec {
                min: 1.0,
                max: 60.0,
                step: 0.5,
            },
            context_channels: 80,
            bev: GridSpec::square(51.2, 0.8, -5.0, 3.0),
            frames: 4,
            bev_channels: [160, 320, 640],
            bev_blocks: [2, 2, 2],
            bev_neck_channels: 256,
            det: DetConfig {
                encoder: 128,
                head_conv: 64,
                classes: 10,
            },
            map: MapConfig {
                encoder: 128,
                channels: 128,
                classes: 6,
                grid: GridSpec::square(50.0, 0.5, -5.0, 3.0),
            },
            lane: LaneConfig {
                encoder: 128,
                channels: 64,
                upsample: 2,
                classes: 4,
            },
            occ: OccConfig {
                encoder: 128,
                channels: 128,
                z_bins: 16,
                classes: 18,
                grid: GridSpec::square(40.0, 0.4, -1.0, 5.4),
            },
            pool_convention: PoolConvention::Centres,
            heads: HeadsSpec::default(),
        }
    }

    /// The same structure, small enough to run in milliseconds and fit a Cortex-M7 demo.
    pub fn tiny() -> Self {
        NetConfig {
            name: "tiny".into(),
            cameras: 6,
            image_h: 64,
            image_w: 192,
            backbone_act: BackboneAct::Silu,
            stem: [8, 16, 16, 16],
            elan_hidden: [8, 16, 16, 24],
            elan_out: [16, 32, 48, 64],
            elan_depth: 4,
            neck_channels: 32,
            depth_mid: 32,
            depth_aspp: 8,
            depth: DepthSpec {
                min: 2.0,
                max: 50.0,
                step: 3.0,
            },
            context_channels: 16,
            bev: GridSpec::square(51.2, 3.2, -5.0, 3.0),
            frames: 4,
            bev_channels: [32, 48, 64],
            bev_blocks: [1, 1, 1],
            bev_neck_channels: 32,
            det: DetConfig {
                encoder: 32,
                head_conv: 16,
                classes: 10,
            },
            map: MapConfig {
                encoder: 16,
                channels: 16,
                classes: 6,
                grid: GridSpec::square(50.0, 2.5, -5.0, 3.0),
            },
            lane: LaneConfig {
                encoder: 16,
                channels: 16,
                upsample: 2,
                classes: 4,
            },
            occ: OccConfig {
                encoder: 16,
                channels: 16,
                z_bins: 8,
                classes: 18,
                grid: GridSpec::square(40.0, 2.0, -1.0, 5.4),
            },
            pool_convention: PoolConvention::Centres,
            heads: HeadsSpec::default(),
        }
    }

    /// Between `tiny` and `paper`, for the trained model: `tiny`'s layer widths at half the
    /// paper's image size (128 x 352), with finer geometry where `tiny` was too coarse to
    /// detect objects (issue 11's finding): 1.6 m BEV cells (64 x 64, lanes at 0.8 m), depth
    /// 1-60 m in 1.5 m bins (40), 24 context channels and a 1.25 m map grid (80 x 80).
    /// Occupancy keeps `tiny`'s 2 m voxels. 1.29 GMAC a frame (`quadbev info --preset small`).
    pub fn small() -> Self {
        let mut c = Self::tiny();
        c.name = "small".into();
        c.image_h = 128;
        c.image_w = 352;
        c.depth = DepthSpec {
            min: 1.0,
            max: 60.0,
            step: 1.5,
        };
        c.context_channels = 24;
        c.bev = GridSpec::square(51.2, 1.6, -5.0, 3.0);
        c.map.grid = GridSpec::square(50.0, 1.25, -5.0, 3.0);
        c
    }

    /// The names [`NetConfig::preset`] knows.
    pub const PRESETS: [&'static str; 3] = ["paper", "small", "tiny"];

    /// A preset by name.
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "paper" => Ok(Self::paper()),
            "small" => Ok(Self::small()),
            "tiny" => Ok(Self::tiny()),
            other => Err(Error::invalid(format!(
                "unknown preset `{other}` (known: {})",
                Self::PRESETS.join(", ")
            ))),
        }
    }

    /// `preset` (default `tiny`) overridden by a TOML (`.toml`) or JSON (anything else) file.
    pub fn from_file(path: &Path, preset: Option<&str>) -> Result<Self> {
        let text = crate::limits::read_text_file(path)?;
        let what = path.display().to_string();
        let value: serde_json::Value = if path.extension().is_some_and(|e| e == "toml") {
            toml::from_str(&text).map_err(|e| Error::format(&what, e))?
        } else {
            serde_json::from_str(&text).map_err(|e| Error::format(&what, e))?
        };
        Self::from_overrides(value, preset).map_err(|e| Error::format(what, e))
    }

    /// `preset` (or the `preset` key of `overrides`, default `tiny`) with `overrides` merged in.
    pub fn from_overrides(mut overrides: serde_json::Value, preset: Option<&str>) -> Result<Self> {
        let obj = overrides
            .as_object_mut()
            .ok_or_else(|| Error::invalid("config must be a table of fields"))?;
        let from_file = match obj.remove("preset") {
            Some(serde_json::Value::String(s)) => Some(s),
            Some(_) => return Err(Error::invalid("`preset` must be a string")),
            None => None,
        };
        let base_name = from_file.as_deref().or(preset).unwrap_or("tiny");
        let base = Self::preset(base_name)?;
        let mut merged = serde_json::to_value(&base).map_err(|e| Error::invalid(e.to_string()))?;
        if !obj.contains_key("name") {
            obj.insert("name".into(), serde_json::Value::String(base_name.into()));
        }
        merge(&mut merged, overrides);
        let cfg: NetConfig =
            serde_json::from_value(merged).map_err(|e| Error::invalid(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// This config with the heads interface of the `heads.toml` at `path`
    /// ([`super::heads`]); an error names the file, and says so if the config already has a
    /// `[heads]` table (the heads are given in one place).
    pub fn with_heads_file(mut self, path: &Path) -> Result<Self> {
        let at = |e: Error| Error::invalid(format!("{}: {e}", path.display()));
        if !self.heads.is_default() {
            return Err(at(Error::invalid(
                "the config already has a [heads] table; give the heads in one place",
            )));
        }
        self.heads = HeadsSpec::from_file(path)?;
        self.validate().map_err(at)?;
        Ok(self)
    }

    /// Checks the sizes the graph builder relies on and the per-field bounds of
    /// [`crate::limits`] (every error names the field); the structural limits that need the
    /// built graph are [`crate::limits::check_graph`].
    pub fn validate(&self) -> Result<()> {
        use crate::limits::{self as l, check_range};
        let bad = |m: String| Err(Error::invalid(m));
        check_range(
            "cameras",
            self.cameras,
            1,
            l::MAX_CAMERAS,
            "cameras of a rig",
        )?;
        for (field, v) in [("image_h", self.image_h), ("image_w", self.image_w)] {
            check_range(
                field,
                v,
                32,
                l::MAX_IMAGE_SIDE,
                "network input side, pixels",
            )?;
        }
        if !self.image_h.is_multiple_of(32) || !self.image_w.is_multiple_of(32) {
            return bad(format!(
                "image {}x{} must be a multiple of 32 in both dimensions",
                self.image_h, self.image_w
            ));
        }
        let mut widths: Vec<(String, usize)> = Vec::new();
        for (name, arr) in [
            ("stem", &self.stem[..]),
            ("elan_hidden", &self.elan_hidden[..]),
            ("elan_out", &self.elan_out[..]),
            ("bev_channels", &self.bev_channels[..]),
        ] {
            widths.extend(
                arr.iter()
                    .enumerate()
                    .map(|(i, &w)| (format!("{name}[{i}]"), w)),
            );
        }
        for (name, w) in [
            ("neck_channels", self.neck_channels),
            ("depth_mid", self.depth_mid),
            ("depth_aspp", self.depth_aspp),
            ("context_channels", self.context_channels),
            ("bev_neck_channels", self.bev_neck_channels),
            ("det.encoder", self.det.encoder),
            ("det.head_conv", self.det.head_conv),
            ("det.classes", self.det.classes),
            ("map.encoder", self.map.encoder),
            ("map.channels", self.map.channels),
            ("map.classes", self.map.classes),
            ("lane.encoder", self.lane.encoder),
            ("lane.channels", self.lane.channels),
            ("lane.classes", self.lane.classes),
            ("occ.encoder", self.occ.encoder),
            ("occ.channels", self.occ.channels),
            ("occ.z_bins", self.occ.z_bins),
            ("occ.classes", self.occ.classes),
        ] {
            widths.push((name.to_string(), w));
        }
        for (name, w) in &widths {
            check_range(
                name,
                *w,
                1,
                l::MAX_CHANNELS,
                "channels: the engine's conv output limit",
            )?;
        }
        // Widths the builder derives from two fields.
        for (name, w) in [
            (
                "2 x bev_neck_channels (the BEV neck's inner width)",
                2 * self.bev_neck_channels,
            ),
            (
                "2 x occ.channels (the occupancy MLP's hidden width)",
                2 * self.occ.channels,
            ),
            (
                "occ.z_bins x occ.classes (the occupancy MLP's output)",
                self.occ.z_bins * self.occ.classes,
            ),
        ] {
            if w > l::MAX_CHANNELS {
                return bad(format!(
                    "{name} = {w} is above the engine's {} output channels",
                    l::MAX_CHANNELS
                ));
            }
        }
        if self.stem.iter().chain(&self.elan_out).any(|c| c % 2 != 0) {
            return bad("stem and ELAN output channels must be even".into());
        }
        check_range(
            "elan_depth",
            self.elan_depth,
            2,
            l::MAX_ELAN_DEPTH,
            "chained convs per ELAN block",
        )?;
        if !self.elan_depth.is_multiple_of(2) {
            return bad("elan_depth must be a positive even number".into());
        }
        if self.frames == 0 || self.frames > l::MAX_FRAMES_FUSED {
            return bad(format!("frames must be in 1..={}", l::MAX_FRAMES_FUSED));
        }
        self.depth
            .bins()
            .validate()
            .map_err(|e| Error::invalid(format!("depth: {e}")))?;
        check_range(
            "depth (bin count)",
            self.depth.count(),
            1,
            l::MAX_DEPTH_BINS,
            "depth bins",
        )?;
        for (what, g) in [
            ("bev", &self.bev),
            ("map.grid", &self.map.grid),
            ("occ.grid", &self.occ.grid),
        ] {
            g.bev_grid()
                .validate()
                .map_err(|e| Error::invalid(format!("{what}: {e}")))?;
            if g.nx() < 2 || g.ny() < 2 || g.nx() > l::MAX_GRID_SIDE || g.ny() > l::MAX_GRID_SIDE {
                return bad(format!(
                    "{what}: {} x {} cells; need cell > 0 and 2..={} cells per side (the engine resamples a row of at most {} cells)",
                    g.nx(),
                    g.ny(),
                    l::MAX_GRID_SIDE,
                    l::MAX_GRID_SIDE
                ));
            }
        }
        if !self.bev.nx().is_multiple_of(8) || !self.bev.ny().is_multiple_of(8) {
            return bad(format!(
                "bev grid {}x{} must be a multiple of 8 (three stride-2 stages)",
                self.bev.nx(),
                self.bev.ny()
            ));
        }
        if ![1, 2, 4].contains(&self.lane.upsample) {
            return bad("lane.upsample must be 1, 2 or 4".into());
        }
        for (i, &b) in self.bev_blocks.iter().enumerate() {
            check_range(
                &format!("bev_blocks[{i}]"),
                b,
                1,
                l::MAX_BEV_BLOCKS,
                "basic blocks per BEV encoder stage",
            )?;
        }
        self.heads.validate(self)
    }
}

/// Recursively overlays `over` onto `base` (objects merge key by key, anything else replaces).
fn merge(base: &mut serde_json::Value, over: serde_json::Value) {
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_have_the_paper_sizes() {
        let p = NetConfig::paper();
        p.validate().unwrap();
        NetConfig::tiny().validate().unwrap();
        let s = NetConfig::small();
        s.validate().unwrap();
        assert_eq!((s.image_h, s.image_w), (p.image_h / 2, p.image_w / 2));
        assert_eq!((s.bev.nx(), s.map.grid.nx(), s.depth.count()), (64, 80, 40));
        for name in NetConfig::PRESETS {
            assert_eq!(NetConfig::preset(name).unwrap().name, name);
        }
        assert_eq!(p.depth.count(), 118);
        assert_eq!((p.bev.nx(), p.bev.ny()), (128, 128));
        assert_eq!((p.map.grid.nx(), p.occ.grid.nx()), (200, 200));
    }

    #[test]
    fn toml_overrides_replace_only_named_fields() {
        let dir = std::env::temp_dir().join(format!("qb-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("c.toml");
        std::fs::write(
            &f,
            "preset = \"paper\"\ncontext_channels = 64\n[det]\nclasses = 3\n[bev]\ncell = 1.6\n",
        )
        .unwrap();
        let c = NetConfig::from_file(&f, None).unwrap();
        assert_eq!(c.context_channels, 64);
        assert_eq!(c.det.classes, 3);
        assert_eq!(
            c.det.head_conv, 64,
            "untouched field of a merged table keeps the preset"
        );
        assert_eq!(c.bev.nx(), 64);
        assert_eq!(c.image_w, 704);
        assert_eq!(c.name, "paper");
        std::fs::write(&f, "contxt_channels = 64\n").unwrap();
        let e = NetConfig::from_file(&f, None).unwrap_err().to_string();
        assert!(e.contains("contxt_channels"), "{e}");
        std::fs::write(&f, "image_w = 100\n").unwrap();
        let e = NetConfig::from_file(&f, None).unwrap_err().to_string();
        assert!(e.contains("multiple of 32"), "{e}");
        let j = dir.join("c.json");
        std::fs::write(&j, r#"{"frames": 2}"#).unwrap();
        let c = NetConfig::from_file(&j, Some("tiny")).unwrap();
        assert_eq!((c.frames, c.image_w), (2, 192));
        std::fs::remove_dir_all(&dir).ok();
    }

    fn err_of(overrides: serde_json::Value) -> String {
        match NetConfig::from_overrides(overrides, Some("tiny")) {
            Ok(cfg) => match crate::graph::build(&cfg) {
                Ok(_) => panic!("accepted"),
                Err(e) => e.to_string(),
            },
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn every_size_has_an_upper_bound_naming_the_field() {
        use serde_json::json;
        for (over, field) in [
            (json!({"context_channels": 65536}), "context_channels"),
            (json!({"elan_hidden": [8, 16, 65536, 24]}), "elan_hidden[2]"),
            (json!({"occ": {"classes": 2000}}), "occ.classes"),
            (json!({"elan_depth": 1000}), "elan_depth"),
            (json!({"bev_blocks": [1, 100000, 1]}), "bev_blocks[1]"),
            (json!({"cameras": 1000}), "cameras"),
            (json!({"image_w": 1 << 20}), "image_w"),
            (json!({"image_h": 4096}), "image_h"),
            (
                json!({"depth": {"min": 1.0, "max": 60.0, "step": 1e-6}}),
                "depth",
            ),
            (json!({"frames": 1000000}), "frames"),
            (json!({"bev": {"cell": 0.001}}), "bev"),
            (json!({"map": {"grid": {"cell": 0.01}}}), "map.grid"),
            (
                json!({"occ": {"z_bins": 64, "classes": 18}}),
                "occ.z_bins x occ.classes",
            ),
            (json!({"bev_neck_channels": 1024}), "2 x bev_neck_channels"),
        ] {
            let e = err_of(over.clone());
            assert!(e.contains(field), "{over}: `{e}` does not name `{field}`");
        }
    }

    #[test]
    fn structural_limits_are_checked_when_the_graph_is_built() {
        use serde_json::json;
        // Each field in range, but the temporal concat (context x frames) is too deep a kernel.
        let e = err_of(json!({"context_channels": 1024, "frames": 16}));
        assert!(
            e.contains("kernel depth") && e.contains("bev_encoder"),
            "{e}"
        );
        // A tensor larger than a u32 arena offset can address.
        let e = err_of(
            json!({"preset": "paper", "cameras": 16, "image_w": 2048, "image_h": 2048,
            "stem": [1024, 64, 64, 128]}),
        );
        assert!(e.contains("backbone.stem.0") && e.contains("u32"), "{e}");
        // Within every tensor limit, but hours of compute a frame.
        let e = err_of(json!({"preset": "paper", "cameras": 16, "image_w": 2048, "image_h": 1024}));
        assert!(e.contains("GMAC"), "{e}");
    }

    #[test]
    fn a_65536_channel_config_never_reaches_the_weights() {
        // `Weights::synthetic` takes a built graph; the config that asked it for 154 GB is
        // refused before any graph (or weight) exists.
        let mut c = NetConfig::paper();
        c.elan_out[3] = 65536;
        let e = crate::graph::build(&c).unwrap_err().to_string();
        assert!(e.contains("elan_out[3]") && e.contains("1024"), "{e}");
    }
}
