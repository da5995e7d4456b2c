//! Task metrics against ground truth, one definition for the float network and the INT8
//! engine: detection mAP / NDS the nuScenes way ([`det`]), map IoU per layer and mIoU, lane
//! F-score, occupancy mIoU over the non-free classes (Occ3D), on the synthetic scenes'
//! ground truth (`scene::gt`) on the network's own grids (`SceneConfig::for_network`).
//!
//! - **Map**: per layer, cells where the decoded mask (probability >= 0.5) and the ground-truth
//!   layer are both set over cells where either is, summed over frames; mIoU over the layers
//!   with a non-empty union.
//! - **Lanes**: BEVLaneDet's rule with the ground-truth polyline as the reference: a predicted
//!   lane matches when at least 75 % of its points lie within [`LANE_DIST_M`] of a
//!   ground-truth line (one to one, greedy); F = 2 matched / (predicted + ground-truth lanes).
//! - **Occupancy**: per class, voxels both call it over voxels either calls it, summed over
//!   frames; mIoU over the non-free classes with a non-empty union. Every voxel of the grid
//!   counts: the synthetic scenes have no camera-visibility mask (Occ3D evaluates only the
//!   voxels a camera sees), so hidden voxels count against the model.
//!
//! [`run::evaluate`] runs both sides over held-out scenes and gives an [`EvalReport`].

pub mod det;
pub mod run;

use serde_json::{json, Value};

use crate::outputs::{DecodeSpec, Decoded, LanePolyline};
use crate::scene::classes::{MAP_CLASSES, OCC_CLASSES};
use crate::scene::gt::GroundTruth;
pub(crate) use crate::validate::metrics::{num, opt};
use crate::validate::metrics::{LaneAgreement, MapAgreement, OccAgreement};
use crate::{Error, Result};
use det::DetEval;
use quadbev_core::decode::det::Box3d;
use quadbev_core::decode::map::MapStats;
use quadbev_core::decode::occ::OccStats;

pub use run::{evaluate, EvalReport};

/// The lane match distance, metres (BEVLaneDet's 1.5 m).
pub const LANE_DIST_M: f32 = 1.5;

/// The ground-truth map layers as decoder masks: one byte per cell `[row * cols + col]`
/// (row = y index, column = x index), bit `k` = layer `k`. Errors when the raster is not
/// `rows x cols` cells of `classes` layers.
pub fn gt_map_mask(
    gt: &GroundTruth,
    (rows, cols): (usize, usize),
    classes: usize,
) -> Result<Vec<u8>> {
    let g = &gt.map.grid;
    let (ny, nx) = (g.ny(), g.nx());
    if (ny, nx) != (rows, cols) || classes > 8 || gt.map.data.len() != classes * ny * nx {
        return Err(Error::invalid(format!(
            "ground-truth map is {} values on {ny} x {nx} cells, the map head has {classes} classes on {rows} x {cols}",
            gt.map.data.len()
        )));
    }
    let mut mask = vec![0u8; ny * nx];
    for (k, layer) in gt.map.data.chunks_exact(ny * nx).enumerate() {
        for (m, &v) in mask.iter_mut().zip(layer) {
            *m |= u8::from(v != 0) << k;
        }
    }
    Ok(mask)
}

/// The ground-truth voxels in the decoder's order `(row * cols + col) * nz + z`. Errors when
/// the volume is not `rows x cols x nz`.
pub fn gt_voxels(gt: &GroundTruth, (rows, cols, nz): (usize, usize, usize)) -> Result<Vec<u8>> {
    let g = &gt.occupancy.grid;
    if (g.ny, g.nx, g.nz) != (rows, cols, nz) || gt.occupancy.data.len() != rows * cols * nz {
        return Err(Error::invalid(format!(
            "ground-truth occupancy is {} x {} x {}, the occupancy head {rows} x {cols} x {nz}",
            g.ny, g.nx, g.nz
        )));
    }
    let mut v = vec![0u8; rows * cols * nz];
    for z in 0..nz {
        for r in 0..rows {
            for c in 0..cols {
                v[(r * cols + c) * nz + z] = gt.occupancy.data[(z * rows + r) * cols + c];
            }
        }
    }
    Ok(v)
}

/// The ground-truth lane lines as polylines (class = the lane kind's index).
pub fn gt_lanes(gt: &GroundTruth) -> Vec<LanePolyline> {
    gt.lanes
        .iter()
        .map(|l| LanePolyline {
            class: l.kind.index() as u8,
            cells: l.points.len(),
            points: l.points.clone(),
            truncated: false,
        })
        .collect()
}

/// The ground truth as a decoder that got everything right would give it on the heads of
/// `spec` (boxes with score 1): the reference side of pictures, and the perfect model of the
/// tests.
pub fn gt_as_decoded(gt: &GroundTruth, spec: &DecodeSpec) -> Result<Decoded> {
    let occ_size = (spec.occ_size.0, spec.occ_size.1, spec.occ.nz);
    let map_mask = gt_map_mask(gt, spec.map_size, spec.map_classes)?;
    let voxels = gt_voxels(gt, occ_size)?;
    let mut map_stats = MapStats {
        classes: spec.map_classes,
        ..Default::default()
    };
    for (k, n) in map_stats
        .counts
        .iter_mut()
        .enumerate()
        .take(spec.map_classes)
    {
        *n = map_mask.iter().filter(|&&m| m >> k & 1 == 1).count();
    }
    let occupied = voxels.iter().filter(|&&v| v != spec.occ.free_class).count();
    Ok(Decoded {
        boxes: gt
            .boxes
            .iter()
            .map(|b| Box3d {
                class: b.class.index() as u8,
                score: 1.0,
                center: b.centre,
                size: b.size,
                yaw: b.yaw,
                velocity: b.velocity,
                cell: 0,
            })
            .collect(),
        det_stats: Default::default(),
        det_classes: spec.det_groups.iter().map(|g| g.classes).sum(),
        lanes: gt_lanes(gt),
        lane_stats: Default::default(),
        map_mask,
        map_size: spec.map_size,
        map_stats,
        voxels,
        occ_size,
        occ_stats: OccStats { occupied },
    })
}

/// The four task metrics of one side (float or INT8) against ground truth, over frames.
#[derive(Debug, Clone)]
pub struct TaskEval {
    /// Detection.
    pub det: DetEval,
    /// Map: ground truth as the reference.
    pub map: MapAgreement,
    /// Lanes: ground truth as the reference.
    pub lane: LaneAgreement,
    /// Occupancy: ground truth as the reference.
    pub occ: OccAgreement,
    free_class: u8,
}

impl TaskEval {
    /// Nothing evaluated yet, for `occ_classes` occupancy classes of which `free_class` is free.
    pub fn new(occ_classes: usize, free_class: u8) -> Result<Self> {
        Ok(TaskEval {
            det: DetEval::new(),
            map: MapAgreement::new(),
            lane: LaneAgreement::with_rule(LANE_DIST_M, 0.75)?,
            occ: OccAgreement::new(occ_classes, free_class)?,
            free_class,
        })
    }

    /// Adds one frame: what the model decoded and the frame's ground truth.
    pub fn add(&mut self, decoded: &Decoded, gt: &GroundTruth) -> Result<()> {
        self.det.add(&decoded.boxes, &gt.boxes)?;
        let mask = gt_map_mask(gt, decoded.map_size, decoded.map_stats.classes)?;
        self.map
            .add_masks(&mask, &decoded.map_mask, decoded.map_stats.classes)?;
        self.lane.add(&gt_lanes(gt), &decoded.lanes);
        self.occ
            .add_voxels(&gt_voxels(gt, decoded.occ_size)?, &decoded.voxels)?;
        Ok(())
    }

    /// The occupancy class that is free space.
    pub fn occ_free_class(&self) -> u8 {
        self.free_class
    }

    /// The headline numbers: `det.map`, `det.nds`, `map.miou`, `lane.f_score`, `occ.miou`.
    pub fn headline(&self) -> [(&'static str, Option<f64>); 5] {
        [
            ("det.map", self.det.map()),
            ("det.nds", self.det.nds()),
            ("map.miou", self.map.miou()),
            ("lane.f_score", self.lane.f_score()),
            ("occ.miou", self.occ.miou()),
        ]
    }

    /// `{"det": {map, nds, ..}, "map": {miou, layers}, "lane": {f_score, ..}, "occ": {miou,
    /// classes}}`, every class named.
    pub fn to_json(&self) -> Value {
        let named = |names: &[&str], iou: &dyn Fn(usize) -> Option<f64>| -> Vec<Value> {
            names
                .iter()
                .enumerate()
                .map(|(k, n)| json!({"class": n, "iou": opt(iou(k))}))
                .collect()
        };
        let mut lane = self.lane.to_json();
        lane["distance_m"] = num(f64::from(LANE_DIST_M));
        let occ_names: Vec<&str> = OCC_CLASSES.to_vec();
        json!({
            "det": self.det.to_json(),
            "map": {"miou": opt(self.map.miou()), "layers": named(&MAP_CLASSES, &|k| self.map.iou(k))},
            "lane": lane,
            "occ": {"miou": opt(self.occ.miou()), "classes": named(&occ_names, &|k| self.occ.iou(k))},
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::NetConfig;
    use crate::scene::{gt::ground_truth, Scene, SceneConfig};

    /// The ground truth of a tiny-network frame of a test scene, and what a decoder that
    /// reproduced it exactly would give.
    fn truth_and_perfect() -> (GroundTruth, Decoded) {
        let cfg = NetConfig::tiny();
        let spec = DecodeSpec::from_config(&cfg).unwrap();
        let scene = Scene::generate(30_000, &SceneConfig::for_network(&cfg, 2));
        let gt = ground_truth(&scene, 1).unwrap();
        assert!(
            gt.boxes.len() > 5 && !gt.lanes.is_empty(),
            "a scene with content"
        );
        let d = gt_as_decoded(&gt, &spec).unwrap();
        (gt, d)
    }

    #[track_caller]
    fn near(x: Option<f64>, want: f64) {
        let v = x.expect("a value");
        assert!((v - want).abs() < 1e-9, "{v} is not {want}");
    }

    #[test]
    fn the_ground_truth_itself_scores_one_everywhere() {
        let (gt, d) = truth_and_perfect();
        let spec = DecodeSpec::from_config(&NetConfig::tiny()).unwrap();
        let mut e = TaskEval::new(spec.occ.classes, spec.occ.free_class).unwrap();
        e.add(&d, &gt).unwrap();
        for (k, v) in e.headline() {
            near(v, 1.0);
            assert!(v.is_some(), "{k}");
        }
    }

    #[test]
    fn what_a_model_gets_wrong_lowers_each_metric_by_what_it_got_wrong() {
        let (gt, mut d) = truth_and_perfect();
        let spec = DecodeSpec::from_config(&NetConfig::tiny()).unwrap();
        // No boxes of the odd classes (their AP 0, the others' 1); no map; every voxel free;
        // lanes off the grid (1 m sideways still matches, 1.5 m being the rule).
        d.boxes.retain(|b| b.class % 2 == 0);
        let mut near_lanes = gt_lanes(&gt);
        for l in &mut near_lanes {
            l.points.iter_mut().for_each(|p| p[1] += 1.0);
        }
        let mut lane = LaneAgreement::with_rule(LANE_DIST_M, 0.75).unwrap();
        lane.add(&gt_lanes(&gt), &near_lanes);
        near(lane.f_score(), 1.0);
        d.map_mask.iter_mut().for_each(|m| *m = 0);
        d.voxels.iter_mut().for_each(|v| *v = spec.occ.free_class);
        for l in &mut d.lanes {
            l.points.iter_mut().for_each(|p| p[1] += 500.0);
        }
        let mut e = TaskEval::new(spec.occ.classes, spec.occ.free_class).unwrap();
        e.add(&d, &gt).unwrap();
        let with_gt: Vec<usize> = (0..10).filter(|&c| e.det.positives(c) > 0).collect();
        let even = with_gt.iter().filter(|&&c| c % 2 == 0).count();
        assert!(
            even > 0 && even < with_gt.len(),
            "both kinds of class present"
        );
        near(e.det.map(), even as f64 / with_gt.len() as f64);
        near(e.map.miou(), 0.0);
        near(e.lane.f_score(), 0.0);
        near(e.occ.miou(), 0.0);
        // The free class is not in the mIoU but is scored: most voxels are free.
        assert!(e.occ.iou(usize::from(spec.occ.free_class)).unwrap() > 0.5);
    }

    #[test]
    fn the_layouts_are_the_decoders() {
        let (gt, d) = truth_and_perfect();
        let (rows, cols, nz) = d.occ_size;
        let og = &gt.occupancy.grid;
        let mg = &gt.map.grid;
        let mut checked = 0;
        for iz in 0..nz {
            for iy in (0..rows).step_by(3) {
                for ix in (0..cols).step_by(5) {
                    let want = gt.occupancy.get(ix, iy, iz).unwrap();
                    assert_eq!(d.voxels[(iy * cols + ix) * nz + iz], want);
                    checked += usize::from(want != 17);
                }
            }
        }
        assert!(checked > 0, "some occupied voxels checked");
        assert_eq!((og.ny, og.nx), (rows, cols));
        for k in 0..6 {
            for iy in 0..mg.ny() {
                for ix in 0..mg.nx() {
                    let bit = d.map_mask[iy * mg.nx() + ix] >> k & 1;
                    assert_eq!(bit, gt.map.get(k, ix, iy).unwrap());
                }
            }
        }
        // Another grid is an error, not a silent misreading.
        assert!(gt_map_mask(&gt, (rows + 1, cols), 6).is_err());
        assert!(gt_voxels(&gt, (rows, cols, nz + 1)).is_err());
    }
}
