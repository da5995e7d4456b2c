//! The core decoders on arbitrary head outputs: the first byte picks the decoder (boxes by
//! NMS groups, lanes, map, occupancy), the next bytes the grid, layout (`i8` HWC with a
//! quantization, or `f32` CHW), channel counts (mostly the expected ones), settings and buffer
//! lengths; the rest fills the outputs. Every decoded result is checked against the rules its
//! module documents.

use heapless::Vec as HVec;
use quadbev_core::decode::det::{
    decode_groups, Box3d, DetConfig, DetGroup, DetTask, DEFAULT_TOP_K,
};
use quadbev_core::decode::lane::{decode_lanes, Lane, LaneConfig, LaneHeads};
use quadbev_core::decode::map::decode_map;
use quadbev_core::decode::occ::{decode_occ, OccConfig};
use quadbev_core::decode::{BevGrid, HeadView, Quant};

use super::Outcome;
use crate::bytes::{fill, Reader};

/// Largest grid side of a case.
const MAX_SIDE: usize = 24;

/// The storage of one head output.
enum Data {
    I8(Vec<i8>, Quant),
    F32(Vec<f32>),
}

struct Shape {
    c: usize,
    h: usize,
    w: usize,
}

impl Data {
    fn new(r: &mut Reader<'_>, f32s: bool, quant: Quant, shape: &Shape, src: &[u8]) -> Self {
        let n = shape.c * shape.h * shape.w;
        let offset = r.in_range(0, src.len());
        let src = src.get(offset..).unwrap_or(&[]);
        if f32s {
            let bytes = fill(src, n * 4);
            Data::F32(
                bytes
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect(),
            )
        } else {
            Data::I8(fill(src, n).into_iter().map(|b| b as i8).collect(), quant)
        }
    }

    fn view(&self, shape: &Shape) -> Option<HeadView<'_>> {
        match self {
            Data::I8(d, q) => HeadView::i8_hwc(d, *q, shape.c, shape.h, shape.w).ok(),
            Data::F32(d) => HeadView::f32_chw(d, shape.c, shape.h, shape.w).ok(),
        }
    }
}

/// What every decoder case shares: the layout, quantization and grid of its outputs.
struct Case {
    f32s: bool,
    quant: Quant,
    h: usize,
    w: usize,
    grid: BevGrid,
}

impl Case {
    /// A channel count: mostly `want`, sometimes anything small.
    fn channels(r: &mut Reader<'_>, want: usize) -> usize {
        if r.u8() < 224 {
            want
        } else {
            r.in_range(0, 5)
        }
    }

    /// Head outputs of (mostly) `wants` channels each, filled from the rest of the input.
    fn outputs(&self, r: &mut Reader<'_>, wants: &[usize]) -> Vec<(Data, Shape)> {
        let shapes: Vec<Shape> = wants
            .iter()
            .map(|&c| Shape {
                c: Self::channels(r, c),
                h: self.h,
                w: self.w,
            })
            .collect();
        let src = r.rest();
        shapes
            .into_iter()
            .map(|s| (Data::new(r, self.f32s, self.quant, &s, src), s))
            .collect()
    }
}

/// The views of `outputs`; `None` when one does not fit its data (an error the views report).
fn views(outputs: &[(Data, Shape)]) -> Option<Vec<HeadView<'_>>> {
    outputs.iter().map(|(d, s)| d.view(s)).collect()
}

/// The target body.
pub fn run(data: &[u8]) -> Outcome {
    let mut r = Reader::new(data);
    let which = r.u8() % 4;
    let f32s = r.u8() & 1 != 0;
    let h = r.in_range(0, MAX_SIDE);
    let w = r.in_range(0, MAX_SIDE);
    let grid = BevGrid {
        x_min: r.f32_mostly(-60.0, 0.0),
        y_min: r.f32_mostly(-60.0, 0.0),
        cell: r.f32_mostly(0.05, 4.0),
    };
    let quant = Quant {
        scale: r.f32_mostly(0.001, 1.0),
        zero_point: r.in_range(0, 300) as i32 - 150,
    };
    let case = Case {
        f32s,
        quant,
        h,
        w,
        grid,
    };
    match which {
        0 => det(&mut r, &case),
        1 => lanes(&mut r, &case),
        2 => {
            let c = r.in_range(0, 10);
            let out = case.outputs(&mut r, &[c]);
            let Some(v) = views(&out) else {
                return Outcome::Rejected;
            };
            let v = v[0];
            let len = if r.u8() < 240 {
                h * w
            } else {
                r.in_range(0, 700)
            };
            let mut mask = vec![0u8; len];
            match decode_map(&v, &mut mask) {
                Ok(s) => {
                    let cells: usize = s.counts.iter().sum();
                    assert!(
                        cells <= s.classes * h * w,
                        "map counts above the cells: {s:?}"
                    );
                    Outcome::Accepted
                }
                Err(_) => Outcome::Rejected,
            }
        }
        _ => {
            let cfg = OccConfig {
                nz: r.in_range(0, 6),
                classes: r.in_range(0, 20),
                free_class: r.u8() % 24,
            };
            let out = case.outputs(&mut r, &[cfg.nz * cfg.classes]);
            let Some(v) = views(&out) else {
                return Outcome::Rejected;
            };
            let v = v[0];
            let len = if r.u8() < 240 {
                h * w * cfg.nz
            } else {
                r.in_range(0, 3000)
            };
            let mut voxels = vec![0u8; len];
            match decode_occ(&v, &cfg, &mut voxels) {
                Ok(_) => {
                    assert!(
                        voxels.iter().all(|&k| usize::from(k) < cfg.classes),
                        "a voxel class outside the config's classes"
                    );
                    Outcome::Accepted
                }
                Err(_) => Outcome::Rejected,
            }
        }
    }
}

fn det(r: &mut Reader<'_>, case: &Case) -> Outcome {
    let classes = r.in_range(0, 12);
    let out = case.outputs(r, &[classes, 2, 1, 3, 2, 2]);
    let Some(v) = views(&out) else {
        return Outcome::Rejected;
    };
    let all = DetTask {
        heatmap: v[0],
        reg: v[1],
        height: v[2],
        dim: v[3],
        rot: v[4],
        vel: v[5],
        first_class: 0,
        nms_radius: 0.0,
    };
    let groups: Vec<DetGroup> = (0..r.in_range(0, 9))
        .map(|_| DetGroup {
            first_class: r.u8() % 16,
            classes: r.in_range(0, classes + 1),
            nms_radius: r.f32_mostly(0.0, 4.0),
        })
        .collect();
    let cfg = DetConfig {
        score_threshold: r.f32_mostly(0.0, 1.0),
        max_per_task: r.in_range(0, 600),
    };
    let top_k = r.in_range(0, DEFAULT_TOP_K + 20);
    let heat_classes = all.heatmap.channels();
    let mut boxes: HVec<Box3d, 512> = HVec::new();
    match decode_groups::<DEFAULT_TOP_K, 512>(&all, &groups, &case.grid, &cfg, top_k, &mut boxes) {
        Ok(_) => {
            for b in &boxes {
                assert!(
                    (0.0..=1.0).contains(&b.score) && b.score > cfg.score_threshold,
                    "box score {} outside (threshold {}, 1]",
                    b.score,
                    cfg.score_threshold
                );
                // The heatmap's own channel count (the case may give it another than
                // `classes`: `Case::channels`), which the groups must cover.
                assert!(
                    usize::from(b.class) < heat_classes,
                    "box class {} of {heat_classes}",
                    b.class
                );
            }
            Outcome::Accepted
        }
        Err(_) => Outcome::Rejected,
    }
}

fn lanes(r: &mut Reader<'_>, case: &Case) -> Outcome {
    let classes = r.in_range(0, 18);
    let out = case.outputs(r, &[1, 1, 2, classes]);
    let Some(v) = views(&out) else {
        return Outcome::Rejected;
    };
    let heads = LaneHeads {
        confidence: v[0],
        offset: v[1],
        embedding: v[2],
        class: v[3],
    };
    let cfg = LaneConfig {
        confidence_threshold: r.f32_mostly(-4.0, 4.0),
        cluster_distance: r.f32_mostly(0.0, 3.0),
        min_cells: r.in_range(0, 40),
    };
    let len = if r.u8() < 240 {
        case.h * case.w
    } else {
        r.in_range(0, 700)
    };
    let mut labels = vec![0u16; len];
    let mut lanes: HVec<Lane<32>, 32> = HVec::new();
    match decode_lanes::<64, 32, 32>(&heads, &case.grid, &cfg, &mut labels, &mut lanes) {
        Ok(_) => Outcome::Accepted,
        Err(_) => Outcome::Rejected,
    }
}
