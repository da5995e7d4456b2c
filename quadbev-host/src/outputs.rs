//! Decoded outputs of the four heads, for the float reference and the INT8 engine.
//!
//! [`HeadViews`] borrows the raw head outputs as [`HeadView`]s (float CHW from the f32 executor
//! through [`HeadViews::from_f32_outputs`]; the INT8 host simulation builds the same struct
//! from the engine's HWC output tensors through [`HeadViews::from_views`], in
//! [`FrameResult::head_views`](crate::int8::sim::FrameResult::head_views)), [`DecodeSpec`]
//! holds the heads' BEV grids and decoder settings taken from the [`NetConfig`] (its
//! [`heads`](crate::graph::heads) table where it sets them), and [`decode`] runs the `quadbev_core::decode` decoders on them into a
//! [`Decoded`]. Nothing here depends on the element type of the views, so both paths decode
//! with exactly the same code.
//!
//! Layouts (as `graph::build` makes them, all with row = y index and column = x index, which
//! is the decoders' convention):
//!
//! * `det.heatmap` `[1][classes][ny][nx]`, `det.reg` `[1][2]`, `det.height` `[1][1]`,
//!   `det.dim` `[1][3]`, `det.rot` `[1][2]`, `det.vel` `[1][2]`, on the BEV grid;
//! * `map.logits` `[1][classes][my][mx]` on the map grid;
//! * `lane.confidence` `[1][1]`, `lane.offset` `[1][1]`, `lane.embedding` `[1][2]`,
//!   `lane.class` `[1][K]` on the BEV grid refined by the lane upsampling factor (same origin,
//!   cell `bev.cell / upsample`);
//! * `occ.logits` `[1][z_bins][classes][oy][ox]`: read as `z_bins * classes` channels, channel
//!   `z * classes + k`, which is the channel order `decode::occ` expects. The decoded voxels are
//!   `[oy][ox][z_bins]` (see [`Decoded::voxel`]).
//!
//! Detection task groups: the graph has one set of regression maps for all classes. With the
//! 10 nuScenes classes the boxes are decoded in CenterPoint's six nuScenes NMS groups (car;
//! truck, construction vehicle; bus, trailer; barrier; motorcycle, bicycle; pedestrian, traffic
//! cone) with the radii [`det::NUSCENES_NMS_RADII`], all groups sharing the regression maps,
//! so a pedestrian next to a car is not suppressed by it. Any other class count is one group
//! with the car radius. Each group keeps at most `max_per_task` (83) boxes.
//! Each group reads its classes of the heatmap in place (`det::decode_groups`, the core's one
//! grouped decode, the firmware's too).
//!
//! The Heads section of a model blob ([`heads_section`], `quadbev_core::model::heads`) holds
//! these settings ([`DecodeSpec::head_settings`]) and each output's role by its name
//! ([`HEAD_OUTPUTS`]), so the firmware decodes from the blob alone.

use std::collections::BTreeMap;

use quadbev_core::decode::det::DetGroup;
use quadbev_core::decode::{det, lane, map, occ, BevGrid, HeadView};
use quadbev_core::exec::graph::Head;
use quadbev_core::model::heads::{
    self, DetHead, HeadGrid, HeadSettings, LaneHead, MapHead, OccHead, OutputRole, Role,
};

use crate::blob::graph_writer::GraphBuilder;
use crate::graph::config::GridSpec;
use crate::graph::NetConfig;
use crate::{Error, Result};

/// Capacity of the decoded boxes over all groups (six groups of 83 fit).
pub const MAX_BOXES: usize = 512;
/// Embedding clusters the lane decoder may form.
pub const LANE_CLUSTERS: usize = 64;
/// Lanes kept per frame.
pub const MAX_LANES: usize = 32;
/// Points per lane (one per lane-grid column; the `paper` lane grid has 256 columns).
pub const MAX_LANE_POINTS: usize = 512;

/// The detection head's outputs.
#[derive(Debug, Clone, Copy)]
pub struct DetHeads<'a> {
    /// Heatmap logits, one channel per class.
    pub heatmap: HeadView<'a>,
    /// Sub-cell offset (x, y) in cells.
    pub reg: HeadView<'a>,
    /// Box centre z in metres.
    pub height: HeadView<'a>,
    /// Log sizes (x, y, z).
    pub dim: HeadView<'a>,
    /// Yaw as (sin, cos).
    pub rot: HeadView<'a>,
    /// Velocity (vx, vy).
    pub vel: HeadView<'a>,
}

/// Views of all head outputs of one frame.
#[derive(Debug, Clone, Copy)]
pub struct HeadViews<'a> {
    /// Detection.
    pub det: DetHeads<'a>,
    /// Map logits.
    pub map: HeadView<'a>,
    /// Lane outputs.
    pub lane: lane::LaneHeads<'a>,
    /// Occupancy logits (`z_bins * classes` channels, channel `z * classes + k`), or the
    /// class indices of a model whose classifier is fused with its argmax.
    pub occ: occ::OccOutput<'a>,
}

/// The graph output names the views are read from, in [`HeadViews`] order.
pub const HEAD_OUTPUTS: [&str; 12] = [
    "det.heatmap",
    "det.reg",
    "det.height",
    "det.dim",
    "det.rot",
    "det.vel",
    "map.logits",
    "lane.confidence",
    "lane.offset",
    "lane.embedding",
    "lane.class",
    "occ.logits",
];

impl<'a> HeadViews<'a> {
    /// Float CHW views of the graph outputs in `values` (the f32 executor's
    /// `RunOutput::values`). A graph output shaped `[1][d1]..[dk][h][w]` is a view of
    /// `d1 * .. * dk` channels over `h x w`; errors name a missing output or a wrong shape.
    pub fn from_f32_outputs(
        graph: &crate::graph::Graph,
        values: &'a BTreeMap<String, Vec<f32>>,
    ) -> Result<Self> {
        let view = |name: &str| -> Result<HeadView<'a>> {
            let id = graph
                .tensor_id(name)
                .ok_or_else(|| Error::invalid(format!("graph has no output `{name}`")))?;
            let shape = &graph.tensors[id].shape;
            if shape.len() < 4 || shape[0] != 1 {
                return Err(Error::invalid(format!(
                    "head output `{name}` has shape {shape:?}, want [1][channels..][h][w]"
                )));
            }
            let k = shape.len();
            let c: usize = shape[1..k - 2].iter().product();
            let data = values
                .get(name)
                .ok_or_else(|| Error::invalid(format!("run output has no `{name}`")))?;
            HeadView::f32_chw(data, c, shape[k - 2], shape[k - 1])
                .map_err(|e| Error::invalid(format!("head output `{name}` (shape {shape:?}): {e}")))
        };
        Self::from_views(view, None)
    }

    /// The views from `view(name)` for each name of [`HEAD_OUTPUTS`] (any element type or
    /// layout: the INT8 path builds its views from the engine's tensors the same way); the
    /// occupancy output is `occ` when given (class indices), else the view of `occ.logits`.
    pub fn from_views(
        view: impl Fn(&str) -> Result<HeadView<'a>>,
        occ: Option<occ::OccOutput<'a>>,
    ) -> Result<Self> {
        let occ = match occ {
            Some(o) => o,
            None => occ::OccOutput::Logits(view("occ.logits")?),
        };
        Ok(HeadViews {
            det: DetHeads {
                heatmap: view("det.heatmap")?,
                reg: view("det.reg")?,
                height: view("det.height")?,
                dim: view("det.dim")?,
                rot: view("det.rot")?,
                vel: view("det.vel")?,
            },
            map: view("map.logits")?,
            lane: lane::LaneHeads {
                confidence: view("lane.confidence")?,
                offset: view("lane.offset")?,
                embedding: view("lane.embedding")?,
                class: view("lane.class")?,
            },
            occ,
        })
    }
}

/// Where each head's grid lies and how its outputs are decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodeSpec {
    /// Detection grid (the BEV grid) and its size (rows, columns).
    pub det_grid: BevGrid,
    /// Detection grid rows and columns.
    pub det_size: (usize, usize),
    /// NMS groups over the heatmap classes, in class order, covering all of them.
    pub det_groups: Vec<DetGroup>,
    /// Detection decoder settings.
    pub det: det::DetConfig,
    /// Detection top-K candidates per group.
    pub det_top_k: usize,
    /// Map grid.
    pub map_grid: BevGrid,
    /// Map grid rows and columns.
    pub map_size: (usize, usize),
    /// Map classes (logit channels).
    pub map_classes: usize,
    /// Lane grid.
    pub lane_grid: BevGrid,
    /// Lane grid rows and columns.
    pub lane_size: (usize, usize),
    /// Lane decoder settings.
    pub lane: lane::LaneConfig,
    /// Lane classes (class-branch channels).
    pub lane_classes: usize,
    /// Occupancy grid (x, y).
    pub occ_grid: BevGrid,
    /// Occupancy grid rows and columns.
    pub occ_size: (usize, usize),
    /// Occupancy height bins, classes and free class.
    pub occ: occ::OccConfig,
    /// Lower z of the occupancy volume and the height of one bin (metres).
    pub occ_z: (f32, f32),
}

fn core_grid(g: &GridSpec) -> BevGrid {
    BevGrid {
        x_min: g.x_min,
        y_min: g.y_min,
        cell: g.cell,
    }
}

/// CenterPoint's six nuScenes NMS groups as (first class, classes).
const NUSCENES_GROUPS: [(u8, usize); 6] = [(0, 1), (1, 2), (3, 2), (5, 1), (6, 2), (8, 2)];

/// The NMS groups of `classes` detection classes when the heads interface names none:
/// CenterPoint's six nuScenes groups for 10 classes, else one group with the car radius.
pub(crate) fn default_det_groups(classes: usize) -> Result<Vec<DetGroup>> {
    if classes == 10 {
        return Ok(NUSCENES_GROUPS
            .iter()
            .zip(det::NUSCENES_NMS_RADII)
            .map(|(&(first_class, classes), nms_radius)| DetGroup {
                first_class,
                classes,
                nms_radius,
            })
            .collect());
    }
    if classes == 0 || classes > 256 {
        return Err(Error::invalid(format!(
            "detection classes {classes} not in 1..=256"
        )));
    }
    Ok(vec![DetGroup {
        first_class: 0,
        classes,
        nms_radius: det::NUSCENES_NMS_RADII[0],
    }])
}

impl DecodeSpec {
    /// The grids of `cfg` and its decoder settings: those of `cfg.heads`
    /// ([`crate::graph::heads`]), the defaults where it is silent (module doc for the groups).
    pub fn from_config(cfg: &NetConfig) -> Result<Self> {
        cfg.heads.validate(cfg)?;
        let h = &cfg.heads;
        let det_groups = if let Some(groups) = &h.det.groups {
            let mut first = 0usize;
            let mut out = Vec::with_capacity(groups.len());
            for g in groups {
                out.push(DetGroup {
                    first_class: u8::try_from(first).map_err(|_| {
                        Error::invalid("heads: det.groups start a group above class 255")
                    })?,
                    classes: g.classes,
                    nms_radius: g.nms_radius,
                });
                first += g.classes;
            }
            out
        } else {
            default_det_groups(cfg.det.classes)?
        };
        let det_defaults = det::DetConfig::default();
        let det = det::DetConfig {
            score_threshold: h
                .det
                .score_threshold
                .unwrap_or(det_defaults.score_threshold),
            max_per_task: h.det.max_per_task.unwrap_or(det_defaults.max_per_task),
        };
        let lane_defaults = lane::LaneConfig::default();
        let lane = lane::LaneConfig {
            confidence_threshold: h
                .lane
                .confidence_threshold
                .unwrap_or(lane_defaults.confidence_threshold),
            cluster_distance: h
                .lane
                .cluster_distance
                .unwrap_or(lane_defaults.cluster_distance),
            min_cells: h.lane.min_cells.unwrap_or(lane_defaults.min_cells),
        };
        let s = cfg.lane.upsample.max(1);
        let occ_classes = cfg.occ.classes;
        let free_class = u8::try_from(h.occ.free_class.unwrap_or(occ_classes.saturating_sub(1)))
            .map_err(|_| Error::invalid("occupancy classes above 256"))?;
        let z_bins = cfg.occ.z_bins.max(1);
        Ok(DecodeSpec {
            det_grid: core_grid(&cfg.bev),
            det_size: (cfg.bev.ny(), cfg.bev.nx()),
            det_groups,
            det,
            det_top_k: h.det.top_k.unwrap_or(det::DEFAULT_TOP_K),
            map_grid: core_grid(&cfg.map.grid),
            map_size: (cfg.map.grid.ny(), cfg.map.grid.nx()),
            map_classes: cfg.map.classes,
            lane_grid: BevGrid {
                x_min: cfg.bev.x_min,
                y_min: cfg.bev.y_min,
                cell: cfg.bev.cell / s as f32,
            },
            lane_size: (cfg.bev.ny() * s, cfg.bev.nx() * s),
            lane,
            lane_classes: cfg.lane.classes,
            occ_grid: core_grid(&cfg.occ.grid),
            occ_size: (cfg.occ.grid.ny(), cfg.occ.grid.nx()),
            occ: occ::OccConfig {
                nz: cfg.occ.z_bins,
                classes: occ_classes,
                free_class,
            },
            occ_z: (
                cfg.occ.grid.z_min,
                (cfg.occ.grid.z_max - cfg.occ.grid.z_min) / z_bins as f32,
            ),
        })
    }
}

fn head_grid(grid: BevGrid, (rows, cols): (usize, usize)) -> HeadGrid {
    HeadGrid { grid, rows, cols }
}

impl DecodeSpec {
    /// The settings of the four heads as the Heads section holds them.
    pub fn head_settings(&self) -> Result<HeadSettings> {
        let groups = heapless::Vec::from_slice(&self.det_groups).map_err(|_| {
            Error::invalid(format!(
                "{} detection groups, the Heads section holds at most {}",
                self.det_groups.len(),
                det::MAX_DET_GROUPS
            ))
        })?;
        let (z_min, z_step) = self.occ_z;
        Ok(HeadSettings {
            det: Some(DetHead {
                grid: head_grid(self.det_grid, self.det_size),
                config: self.det,
                top_k: self.det_top_k,
                groups,
            }),
            map: Some(MapHead {
                grid: head_grid(self.map_grid, self.map_size),
                classes: self.map_classes,
            }),
            lane: Some(LaneHead {
                grid: head_grid(self.lane_grid, self.lane_size),
                config: self.lane,
                classes: self.lane_classes,
            }),
            occ: Some(OccHead {
                grid: head_grid(self.occ_grid, self.occ_size),
                config: self.occ,
                z_min,
                z_step,
            }),
        })
    }

    /// The spec of a Heads section's settings (every head must be decoded).
    pub fn from_head_settings(s: &HeadSettings) -> Result<Self> {
        let missing = |h: &str| Error::invalid(format!("the Heads section has no {h} record"));
        let d = s.det.as_ref().ok_or_else(|| missing("det"))?;
        let m = s.map.as_ref().ok_or_else(|| missing("map"))?;
        let l = s.lane.as_ref().ok_or_else(|| missing("lane"))?;
        let o = s.occ.as_ref().ok_or_else(|| missing("occ"))?;
        let size = |g: &HeadGrid| (g.rows, g.cols);
        Ok(DecodeSpec {
            det_grid: d.grid.grid,
            det_size: size(&d.grid),
            det_groups: d.groups.to_vec(),
            det: d.config,
            det_top_k: d.top_k,
            map_grid: m.grid.grid,
            map_size: size(&m.grid),
            map_classes: m.classes,
            lane_grid: l.grid.grid,
            lane_size: size(&l.grid),
            lane: l.config,
            lane_classes: l.classes,
            occ_grid: o.grid.grid,
            occ_size: size(&o.grid),
            occ: o.config,
            occ_z: (o.z_min, o.z_step),
        })
    }
}

/// The Heads section payload of the graph `b`: output `k` has the role named `names[k]`
/// ([`Role::from_name`]: the names of [`HEAD_OUTPUTS`] are decoded, any other name is not)
/// and the head of the op writing it (shared for a graph input), the heads the settings of
/// `spec`.
pub fn heads_section(b: &GraphBuilder, names: &[&str], spec: &DecodeSpec) -> Result<Vec<u8>> {
    if names.len() != b.outputs.len() {
        return Err(Error::invalid(format!(
            "{} output names for {} graph outputs",
            names.len(),
            b.outputs.len()
        )));
    }
    let roles: Vec<OutputRole> = (b.outputs.iter().zip(names))
        .map(|(&t, name)| OutputRole {
            role: Role::from_name(name),
            head: b
                .ops
                .iter()
                .find(|o| o.output == t)
                .map_or(Head::Shared, |o| o.head),
        })
        .collect();
    let settings = spec.head_settings()?;
    let mut out = vec![0u8; heads::encoded_len(roles.len(), &settings)?];
    let n = heads::encode(&roles, &settings, &mut out)?;
    out.truncate(n);
    Ok(out)
}

/// One decoded lane: a polyline in the ego frame (metres), one point per lane-grid column.
#[derive(Debug, Clone, PartialEq)]
pub struct LanePolyline {
    /// Lane class.
    pub class: u8,
    /// Cells of the lane's cluster.
    pub cells: usize,
    /// Points `[x, y]`, columns (x) increasing.
    pub points: Vec<[f32; 2]>,
    /// More columns than [`MAX_LANE_POINTS`]: only the first ones are kept.
    pub truncated: bool,
}

/// The decoded outputs of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    /// Boxes, group by group, best first within a group.
    pub boxes: Vec<det::Box3d>,
    /// Detection counts (summed over the groups).
    pub det_stats: det::DetStats,
    /// Number of heatmap classes.
    pub det_classes: usize,
    /// Lanes.
    pub lanes: Vec<LanePolyline>,
    /// Lane counts.
    pub lane_stats: lane::LaneStats,
    /// Map masks, one byte per cell `[row * cols + col]`, bit `k` = class `k`.
    pub map_mask: Vec<u8>,
    /// Map grid rows and columns.
    pub map_size: (usize, usize),
    /// Map cells per class.
    pub map_stats: map::MapStats,
    /// Voxel classes, index `(row * cols + col) * nz + z`.
    pub voxels: Vec<u8>,
    /// Occupancy rows, columns and height bins.
    pub occ_size: (usize, usize, usize),
    /// Occupied (non-free) voxels.
    pub occ_stats: occ::OccStats,
}

impl Decoded {
    /// The same sizes with no result of any head: no boxes or lanes, empty map masks, every
    /// voxel `free_class`.
    pub fn blank(&self, free_class: u8) -> Decoded {
        Decoded {
            boxes: Vec::new(),
            det_stats: det::DetStats::default(),
            det_classes: self.det_classes,
            lanes: Vec::new(),
            lane_stats: lane::LaneStats::default(),
            map_mask: vec![0; self.map_mask.len()],
            map_size: self.map_size,
            map_stats: map::MapStats::default(),
            voxels: vec![free_class; self.voxels.len()],
            occ_size: self.occ_size,
            occ_stats: occ::OccStats::default(),
        }
    }

    /// Takes `new`'s results of the heads that ran (`[det, map, lane, occ]`) and keeps this
    /// one's for the others: the latest result of each head under a round-robin schedule
    /// (a head's raw outputs do not survive the frames it skips: the arena reuses them).
    pub fn update(&mut self, new: &Decoded, ran: [bool; 4]) {
        if ran[0] {
            self.boxes.clone_from(&new.boxes);
            self.det_stats = new.det_stats;
        }
        if ran[1] {
            self.map_mask.clone_from(&new.map_mask);
            self.map_stats = new.map_stats;
        }
        if ran[2] {
            self.lanes.clone_from(&new.lanes);
            self.lane_stats = new.lane_stats;
        }
        if ran[3] {
            self.voxels.clone_from(&new.voxels);
            self.occ_stats = new.occ_stats;
        }
    }

    /// Boxes per class (`det_classes` entries).
    pub fn boxes_per_class(&self) -> Vec<usize> {
        let mut n = vec![0; self.det_classes];
        for b in &self.boxes {
            if let Some(c) = n.get_mut(usize::from(b.class)) {
                *c += 1;
            }
        }
        n
    }

    /// Map cells of class `k`, one entry per map class.
    pub fn map_cells(&self) -> &[usize] {
        let k = self.map_stats.classes.min(self.map_stats.counts.len());
        &self.map_stats.counts[..k]
    }

    /// Whether map cell (column `ix`, row `iy`) is in class `k`; `None` out of range.
    pub fn map_has(&self, k: usize, ix: usize, iy: usize) -> Option<bool> {
        let (rows, cols) = self.map_size;
        if k >= self.map_stats.classes || ix >= cols || iy >= rows {
            return None;
        }
        Some(self.map_mask[iy * cols + ix] >> k & 1 == 1)
    }

    /// The class of voxel (column `ix`, row `iy`, height bin `iz`); `None` out of range.
    pub fn voxel(&self, ix: usize, iy: usize, iz: usize) -> Option<u8> {
        let (rows, cols, nz) = self.occ_size;
        if ix >= cols || iy >= rows || iz >= nz {
            return None;
        }
        self.voxels.get((iy * cols + ix) * nz + iz).copied()
    }
}

fn class_name(names: &[&str], n: usize, k: usize) -> String {
    match names.get(k) {
        Some(s) if names.len() == n => (*s).to_string(),
        _ => format!("class{k}"),
    }
}

impl Decoded {
    /// Boxes per class as (name, count), in class order (nuScenes names for 10 classes).
    pub fn named_box_counts(&self) -> Vec<(String, usize)> {
        use crate::scene::classes::OBJECT_CLASSES;
        let names: Vec<&str> = OBJECT_CLASSES.iter().map(|c| c.name()).collect();
        let n = self.det_classes;
        (self.boxes_per_class().into_iter().enumerate())
            .map(|(k, c)| (class_name(&names, n, k), c))
            .collect()
    }

    /// Map cells per class as (name, cells), in class order (BEVFusion names for 6 classes).
    pub fn named_map_cells(&self) -> Vec<(String, usize)> {
        use crate::scene::classes::MAP_CLASSES;
        let cells = self.map_cells();
        (cells.iter().enumerate())
            .map(|(k, &c)| (class_name(&MAP_CLASSES, cells.len(), k), c))
            .collect()
    }

    /// Per-frame summary as JSON: `boxes`, `boxes_by_class` (name -> count), `lanes`,
    /// `lane_points`, `map_cells` (name -> cells), `occupied_voxels`, `voxels`.
    pub fn summary(&self) -> serde_json::Value {
        let obj = |v: Vec<(String, usize)>| {
            serde_json::Value::Object(v.into_iter().map(|(k, n)| (k, n.into())).collect())
        };
        let (r, c, z) = self.occ_size;
        serde_json::json!({
            "boxes": self.boxes.len(),
            "boxes_by_class": obj(self.named_box_counts()),
            "lanes": self.lanes.len(),
            "lane_points": self.lanes.iter().map(|l| l.points.len()).sum::<usize>(),
            "map_cells": obj(self.named_map_cells()),
            "occupied_voxels": self.occ_stats.occupied,
            "voxels": r * c * z,
        })
    }

    /// The summary as one line of text, classes in class order.
    pub fn summary_line(&self) -> String {
        let list = |v: Vec<(String, usize)>| {
            v.iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let (r, c, z) = self.occ_size;
        format!(
            "boxes {} ({}); lanes {} ({} points); map cells ({}); occupied voxels {} of {}",
            self.boxes.len(),
            list(self.named_box_counts()),
            self.lanes.len(),
            self.lanes.iter().map(|l| l.points.len()).sum::<usize>(),
            list(self.named_map_cells()),
            self.occ_stats.occupied,
            r * c * z
        )
    }
}

/// Checks that a view covers the expected grid.
fn expect_grid(v: &HeadView<'_>, size: (usize, usize), what: &str) -> Result<()> {
    if (v.rows(), v.cols()) != size {
        return Err(Error::invalid(format!(
            "{what} is {}x{} cells, its grid is {}x{}",
            v.rows(),
            v.cols(),
            size.0,
            size.1
        )));
    }
    Ok(())
}

/// Decodes all four heads of one frame.
pub fn decode(heads: &HeadViews<'_>, spec: &DecodeSpec) -> Result<Decoded> {
    // Detection.
    let d = &heads.det;
    for (v, what) in [
        (&d.heatmap, "det.heatmap"),
        (&d.reg, "det.reg"),
        (&d.height, "det.height"),
        (&d.dim, "det.dim"),
        (&d.rot, "det.rot"),
        (&d.vel, "det.vel"),
    ] {
        expect_grid(v, spec.det_size, what)?;
    }
    let classes = d.heatmap.channels();
    let covered: usize = spec.det_groups.iter().map(|g| g.classes).sum();
    if covered != classes {
        return Err(Error::invalid(format!(
            "detection groups cover {covered} classes, the heatmap has {classes}"
        )));
    }
    let all = det::DetTask {
        heatmap: d.heatmap,
        reg: d.reg,
        height: d.height,
        dim: d.dim,
        rot: d.rot,
        vel: d.vel,
        first_class: 0,
        nms_radius: 0.0,
    };
    let mut boxes: Box<heapless::Vec<det::Box3d, MAX_BOXES>> = Box::default();
    let det_stats = det::decode_groups::<{ det::DEFAULT_TOP_K }, MAX_BOXES>(
        &all,
        &spec.det_groups,
        &spec.det_grid,
        &spec.det,
        spec.det_top_k,
        &mut boxes,
    )?;

    // Map.
    expect_grid(&heads.map, spec.map_size, "map.logits")?;
    let mut map_mask = vec![0u8; spec.map_size.0 * spec.map_size.1];
    let map_stats = map::decode_map(&heads.map, &mut map_mask)?;

    // Lanes.
    let l = &heads.lane;
    for (v, what) in [
        (&l.confidence, "lane.confidence"),
        (&l.offset, "lane.offset"),
        (&l.embedding, "lane.embedding"),
        (&l.class, "lane.class"),
    ] {
        expect_grid(v, spec.lane_size, what)?;
    }
    let mut labels = vec![0u16; spec.lane_size.0 * spec.lane_size.1];
    let mut lanes: Box<heapless::Vec<lane::Lane<MAX_LANE_POINTS>, MAX_LANES>> = Box::default();
    let lane_stats = lane::decode_lanes::<LANE_CLUSTERS, MAX_LANES, MAX_LANE_POINTS>(
        l,
        &spec.lane_grid,
        &spec.lane,
        &mut labels,
        &mut lanes,
    )?;

    // Occupancy.
    let (rows, cols) = heads.occ.grid();
    if (rows, cols) != spec.occ_size {
        let what = match heads.occ {
            occ::OccOutput::Logits(_) => "occ.logits",
            occ::OccOutput::Classes { .. } => "occ.classes",
        };
        return Err(Error::invalid(format!(
            "{what} is {rows}x{cols} cells, its grid is {}x{}",
            spec.occ_size.0, spec.occ_size.1
        )));
    }
    let nz = spec.occ.nz;
    let mut voxels = vec![0u8; spec.occ_size.0 * spec.occ_size.1 * nz];
    let occ_stats = heads.occ.decode(&spec.occ, &mut voxels)?;

    Ok(Decoded {
        boxes: boxes.iter().copied().collect(),
        det_stats,
        det_classes: classes,
        lanes: lanes
            .iter()
            .map(|ln| LanePolyline {
                class: ln.class,
                cells: ln.cells,
                points: ln.points.iter().copied().collect(),
                truncated: ln.truncated,
            })
            .collect(),
        lane_stats,
        map_mask,
        map_size: spec.map_size,
        map_stats,
        voxels,
        occ_size: (spec.occ_size.0, spec.occ_size.1, nz),
        occ_stats,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{build, Graph};
    use quadbev_core::decode::Quant;

    /// Every head output of `g`, filled with a "nothing here" background: heatmap, map and
    /// lane confidence logits -8, occupancy free logit 1 (others 0), regressions 0.
    fn background(g: &Graph) -> BTreeMap<String, Vec<f32>> {
        let mut m = BTreeMap::new();
        for name in HEAD_OUTPUTS {
            let t = &g.tensors[g.tensor_id(name).unwrap()];
            let fill = match name {
                "det.heatmap" | "map.logits" | "lane.confidence" => -8.0,
                _ => 0.0,
            };
            let mut v = vec![fill; t.numel()];
            if name == "occ.logits" {
                // [1][nz][classes][oy][ox]: the free class of every (z, cell).
                let s = &t.shape;
                let (nz, k, plane) = (s[1], s[2], s[3] * s[4]);
                for z in 0..nz {
                    let base = (z * k + (k - 1)) * plane;
                    v[base..base + plane].fill(1.0);
                }
            }
            m.insert(name.to_string(), v);
        }
        m
    }

    /// Index of `[1][c][h][w]` element (ch, row, col) of graph output `name`.
    fn at(g: &Graph, name: &str, ch: usize, row: usize, col: usize) -> usize {
        let s = &g.tensors[g.tensor_id(name).unwrap()].shape;
        let (h, w) = (s[s.len() - 2], s[s.len() - 1]);
        (ch * h + row) * w + col
    }

    fn set(m: &mut BTreeMap<String, Vec<f32>>, g: &Graph, name: &str, chw: [usize; 3], v: f32) {
        let i = at(g, name, chw[0], chw[1], chw[2]);
        m.get_mut(name).unwrap()[i] = v;
    }

    /// The planted scene of the tests on the tiny graph; returns the expected pedestrian box
    /// (x, y, z, size, yaw, velocity).
    fn plant(g: &Graph, m: &mut BTreeMap<String, Vec<f32>>) -> ([f32; 3], [f32; 3], f32, [f32; 2]) {
        let cfg = &g.config;
        // Pedestrian (class 8) and car (class 0) peaks at one cell (row 20, col 7).
        let (r, c) = (20, 7);
        set(m, g, "det.heatmap", [8, r, c], 3.0);
        set(m, g, "det.heatmap", [0, r, c], 2.0);
        for (name, vals) in [
            ("det.reg", vec![0.25, 0.75]),
            ("det.height", vec![0.9]),
            ("det.dim", vec![0.6f32.ln(), 0.7f32.ln(), 1.8f32.ln()]),
            ("det.rot", vec![1.0, 0.0]),
            ("det.vel", vec![1.5, -0.5]),
        ] {
            for (ch, v) in vals.into_iter().enumerate() {
                set(m, g, name, [ch, r, c], v);
            }
        }
        let x = (c as f32 + 0.25) * cfg.bev.cell + cfg.bev.x_min;
        let y = (r as f32 + 0.75) * cfg.bev.cell + cfg.bev.y_min;
        // Map: class 2 (walkway) at column 5, row 3.
        set(m, g, "map.logits", [2, 3, 5], 1.0);
        // Lane: row 10, columns 4..24 of the lane grid (a lane along x), offset 0.5, class 2.
        for row in 4..24 {
            set(m, g, "lane.confidence", [0, 10, row], 2.0);
            set(m, g, "lane.offset", [0, 10, row], 0.5);
            set(m, g, "lane.embedding", [0, 10, row], 1.0);
            set(m, g, "lane.embedding", [1, 10, row], -1.0);
            set(m, g, "lane.class", [2, 10, row], 4.0);
        }
        // Occupancy: voxel (col 12, row 30, z 5) is class 4, planted through the graph's
        // [1][nz][classes][oy][ox] layout.
        let s = g.tensors[g.tensor_id("occ.logits").unwrap()].shape.clone();
        let (k, oy, ox) = (s[2], s[3], s[4]);
        let i = (((5 * k) + 4) * oy + 30) * ox + 12;
        m.get_mut("occ.logits").unwrap()[i] = 3.0;
        (
            [x, y, 0.9],
            [0.6, 0.7, 1.8],
            std::f32::consts::FRAC_PI_2,
            [1.5, -0.5],
        )
    }

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    #[test]
    fn planted_outputs_come_back_through_the_glue() {
        let g = build(&NetConfig::tiny()).unwrap();
        let cfg = g.config.clone();
        let mut m = background(&g);
        let (centre, size, yaw, vel) = plant(&g, &mut m);
        let heads = HeadViews::from_f32_outputs(&g, &m).unwrap();
        let spec = DecodeSpec::from_config(&cfg).unwrap();
        let d = decode(&heads, &spec).unwrap();

        // Car and pedestrian are in different NMS groups: both come back, car group first.
        assert_eq!(d.boxes.len(), 2, "{:?}", d.boxes);
        assert_eq!(d.boxes[0].class, 0);
        let b = d.boxes[1];
        assert_eq!(b.class, 8);
        assert_eq!(b.cell, 20 * cfg.bev.nx() + 7);
        for i in 0..3 {
            assert!(
                close(b.center[i], centre[i], 1e-6),
                "{:?} {centre:?}",
                b.center
            );
            assert!(close(b.size[i], size[i], 5e-3), "{:?} {size:?}", b.size);
        }
        assert!(close(b.yaw, yaw, 1e-2), "{}", b.yaw);
        assert_eq!(b.velocity, vel);
        assert!(close(b.score, 1.0 / (1.0 + (-3.0f32).exp()), 5e-3));
        let mut want = vec![0; 10];
        want[0] = 1;
        want[8] = 1;
        assert_eq!(d.boxes_per_class(), want);

        // One group over all classes: class-agnostic NMS keeps only the pedestrian.
        let one = DecodeSpec {
            det_groups: vec![DetGroup {
                first_class: 0,
                classes: 10,
                nms_radius: 4.0,
            }],
            ..spec.clone()
        };
        let d1 = decode(&heads, &one).unwrap();
        assert_eq!(d1.boxes.len(), 1);
        assert_eq!(d1.boxes[0].class, 8);

        // Map: exactly one walkway cell.
        let mut cells = [0; 6];
        cells[2] = 1;
        assert_eq!(d.map_cells(), &cells[..]);
        assert_eq!(d.map_has(2, 5, 3), Some(true));
        assert_eq!(d.map_has(2, 3, 5), Some(false));

        // Lane: one polyline, a point per column 4..24 (at the column's centre) at row
        // 10 + 0.5 on the lane grid (BEV origin, cell / upsample).
        assert_eq!(d.lanes.len(), 1);
        let lane = &d.lanes[0];
        assert_eq!((lane.class, lane.cells, lane.truncated), (2, 20, false));
        let lc = cfg.bev.cell / cfg.lane.upsample as f32;
        let pts: Vec<[f32; 2]> = (4..24)
            .map(|r| {
                [
                    (r as f32 + 0.5) * lc + cfg.bev.x_min,
                    10.5 * lc + cfg.bev.y_min,
                ]
            })
            .collect();
        assert_eq!(lane.points.len(), pts.len());
        for (p, q) in lane.points.iter().zip(&pts) {
            assert!(
                close(p[0], q[0], 1e-6) && close(p[1], q[1], 1e-6),
                "{p:?} {q:?}"
            );
        }

        // Occupancy: the planted voxel, everything else free.
        assert_eq!(d.occ_stats.occupied, 1);
        assert_eq!(d.voxel(12, 30, 5), Some(4));
        assert_eq!(d.voxel(30, 12, 5), Some(17));
        assert_eq!(d.voxel(12, 30, 4), Some(17));
        let (oy, ox, nz) = d.occ_size;
        assert_eq!(
            (oy, ox, nz),
            (cfg.occ.grid.ny(), cfg.occ.grid.nx(), cfg.occ.z_bins)
        );
        assert_eq!(d.voxels.iter().filter(|&&v| v != 17).count(), 1);

        let s = d.summary();
        assert_eq!(s["boxes_by_class"]["pedestrian"], 1);
        assert_eq!(s["boxes_by_class"]["car"], 1);
        assert_eq!(s["map_cells"]["walkway"], 1);
        assert_eq!(s["occupied_voxels"], 1);
        assert_eq!(s["lane_points"], 20);
        assert!(d.summary_line().starts_with("boxes 2 (car 1, truck 0,"));
    }

    /// `[c][h][w]` f32 -> `[h][w][c]` codes `round(v / scale)` clamped to i8.
    fn to_i8_hwc(v: &[f32], c: usize, h: usize, w: usize, scale: f32) -> Vec<i8> {
        let mut out = vec![0i8; v.len()];
        for ch in 0..c {
            for p in 0..h * w {
                out[p * c + ch] = (v[ch * h * w + p] / scale).round().clamp(-128.0, 127.0) as i8;
            }
        }
        out
    }

    #[test]
    fn int8_hwc_views_decode_the_same() {
        // The INT8 path fills HeadViews with HWC views: same boxes (cells, classes), map,
        // lanes and voxels as the float views of the same (exactly representable) values.
        let g = build(&NetConfig::tiny()).unwrap();
        let mut m = background(&g);
        plant(&g, &mut m);
        let f = HeadViews::from_f32_outputs(&g, &m).unwrap();
        let occ::OccOutput::Logits(f_occ) = f.occ else {
            panic!("float occupancy output is logits")
        };
        let scale = 0.125;
        let quant = Quant {
            scale,
            zero_point: 0,
        };
        let codes: Vec<Vec<i8>> = [
            &f.det.heatmap,
            &f.det.reg,
            &f.det.height,
            &f.det.dim,
            &f.det.rot,
            &f.det.vel,
            &f.map,
            &f.lane.confidence,
            &f.lane.offset,
            &f.lane.embedding,
            &f.lane.class,
            &f_occ,
        ]
        .iter()
        .zip(HEAD_OUTPUTS)
        .map(|(v, name)| to_i8_hwc(&m[name], v.channels(), v.rows(), v.cols(), scale))
        .collect();
        let q = |i: usize, v: &HeadView<'_>| {
            HeadView::i8_hwc(&codes[i], quant, v.channels(), v.rows(), v.cols()).unwrap()
        };
        let qv = HeadViews {
            det: DetHeads {
                heatmap: q(0, &f.det.heatmap),
                reg: q(1, &f.det.reg),
                height: q(2, &f.det.height),
                dim: q(3, &f.det.dim),
                rot: q(4, &f.det.rot),
                vel: q(5, &f.det.vel),
            },
            map: q(6, &f.map),
            lane: lane::LaneHeads {
                confidence: q(7, &f.lane.confidence),
                offset: q(8, &f.lane.offset),
                embedding: q(9, &f.lane.embedding),
                class: q(10, &f.lane.class),
            },
            occ: occ::OccOutput::Logits(q(11, &f_occ)),
        };
        let spec = DecodeSpec::from_config(&g.config).unwrap();
        let a = decode(&f, &spec).unwrap();
        let b = decode(&qv, &spec).unwrap();
        let key = |d: &Decoded| {
            d.boxes
                .iter()
                .map(|b| (b.class, b.cell))
                .collect::<Vec<_>>()
        };
        assert_eq!(key(&a), key(&b));
        assert_eq!(key(&b).len(), 2);
        assert_eq!(a.map_mask, b.map_mask);
        assert_eq!(a.lanes, b.lanes);
        assert_eq!(a.voxels, b.voxels);
        assert_eq!(b.voxel(12, 30, 5), Some(4));
    }

    #[test]
    fn wrong_grids_and_missing_outputs_are_errors_naming_them() {
        let g = build(&NetConfig::tiny()).unwrap();
        let mut m = background(&g);
        m.remove("lane.offset");
        let e = HeadViews::from_f32_outputs(&g, &m).unwrap_err().to_string();
        assert!(e.contains("lane.offset"), "{e}");
        let m = background(&g);
        let heads = HeadViews::from_f32_outputs(&g, &m).unwrap();
        let mut spec = DecodeSpec::from_config(&g.config).unwrap();
        spec.occ_size = (spec.occ_size.1 + 1, spec.occ_size.0);
        let e = decode(&heads, &spec).unwrap_err().to_string();
        assert!(e.contains("occ.logits"), "{e}");
        let mut spec = DecodeSpec::from_config(&g.config).unwrap();
        spec.det_groups.pop();
        assert!(decode(&heads, &spec).is_err());
    }
}
