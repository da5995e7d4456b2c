//! Decoder speed at the `paper` head sizes, INT8 HWC (the ECU path) and f32 CHW (the host
//! reference path): `cargo bench -p quadbev-suite --bench decode -- --warm-up-time 1
//! --measurement-time 3`.

use criterion::{criterion_group, criterion_main, Criterion};
use heapless::Vec as HVec;
use quadbev_core::decode::det::{decode_boxes, Box3d, DetConfig, DetTask, NUSCENES_NMS_RADII};
use quadbev_core::decode::lane::{decode_lanes, Lane, LaneConfig, LaneHeads};
use quadbev_core::decode::map::decode_map;
use quadbev_core::decode::occ::{decode_occ, OccConfig};
use quadbev_core::decode::{BevGrid, HeadView, Quant};
use std::hint::black_box;

const Q: Quant = Quant {
    scale: 0.05,
    zero_point: 0,
};

/// Deterministic pseudo-random codes in `[lo, hi]`.
fn codes(n: usize, seed: u32, lo: i8, hi: i8) -> Vec<i8> {
    let mut r = quadbev_rng::Lcg32::numerical_recipes(seed);
    let span = (i32::from(hi) - i32::from(lo) + 1) as u32;
    (0..n)
        .map(|_| (i32::from(lo) + ((r.next_u32() >> 8) % span) as i32) as i8)
        .collect()
}

/// CHW floats of the dequantized HWC codes.
fn to_chw(q: &[i8], c: usize, h: usize, w: usize) -> Vec<f32> {
    let mut f = vec![0.0; q.len()];
    for r in 0..h {
        for x in 0..w {
            for ch in 0..c {
                f[(ch * h + r) * w + x] = Q.dequantize(q[(r * w + x) * c + ch]);
            }
        }
    }
    f
}

fn iv(d: &[i8], c: usize, h: usize, w: usize) -> HeadView<'_> {
    HeadView::i8_hwc(d, Q, c, h, w).unwrap()
}

fn fv(d: &[f32], c: usize, h: usize, w: usize) -> HeadView<'_> {
    HeadView::f32_chw(d, c, h, w).unwrap()
}

fn bench_det(cr: &mut Criterion) {
    // Six CenterPoint groups (1, 2, 2, 1, 2, 2 classes) on 128 x 128 at 0.8 m; background logits
    // in [-6.4, -3.0] (scores below 0.05) with a logit-2.0 peak every 8 x 8 cells in channel 0
    // (256 per group, 1536 candidates).
    let (h, w) = (128, 128);
    let classes = [1usize, 2, 2, 1, 2, 2];
    let grid = BevGrid {
        x_min: -51.2,
        y_min: -51.2,
        cell: 0.8,
    };
    let mut tensors = Vec::new();
    for (g, &c) in classes.iter().enumerate() {
        let mut heat = codes(c * h * w, 10 + g as u32, -128, -60);
        for r in (3..h).step_by(8) {
            for x in (3..w).step_by(8) {
                heat[(r * w + x) * c] = 40;
            }
        }
        let others: Vec<Vec<i8>> = [2usize, 1, 3, 2, 2]
            .iter()
            .enumerate()
            .map(|(k, &ch)| codes(ch * h * w, 100 * g as u32 + k as u32, -20, 20))
            .collect();
        tensors.push((c, heat, others));
    }
    let cfg = DetConfig::default();
    let chans = [2usize, 1, 3, 2, 2];
    let f32s: Vec<(Vec<f32>, Vec<Vec<f32>>)> = tensors
        .iter()
        .map(|(c, heat, others)| {
            (
                to_chw(heat, *c, h, w),
                others
                    .iter()
                    .zip(chans)
                    .map(|(o, ch)| to_chw(o, ch, h, w))
                    .collect(),
            )
        })
        .collect();
    let i8_tasks: Vec<DetTask<'_>> = tensors
        .iter()
        .enumerate()
        .map(|(g, (c, heat, o))| DetTask {
            heatmap: iv(heat, *c, h, w),
            reg: iv(&o[0], 2, h, w),
            height: iv(&o[1], 1, h, w),
            dim: iv(&o[2], 3, h, w),
            rot: iv(&o[3], 2, h, w),
            vel: iv(&o[4], 2, h, w),
            first_class: g as u8,
            nms_radius: NUSCENES_NMS_RADII[g],
        })
        .collect();
    let f32_tasks: Vec<DetTask<'_>> = f32s
        .iter()
        .zip(classes)
        .enumerate()
        .map(|(g, ((heat, o), c))| DetTask {
            heatmap: fv(heat, c, h, w),
            reg: fv(&o[0], 2, h, w),
            height: fv(&o[1], 1, h, w),
            dim: fv(&o[2], 3, h, w),
            rot: fv(&o[3], 2, h, w),
            vel: fv(&o[4], 2, h, w),
            first_class: g as u8,
            nms_radius: NUSCENES_NMS_RADII[g],
        })
        .collect();
    let mut out: HVec<Box3d, 512> = HVec::new();
    for (name, tasks) in [("det/int8_hwc", &i8_tasks), ("det/f32_chw", &f32_tasks)] {
        cr.bench_function(name, |b| {
            b.iter(|| {
                decode_boxes::<500, 512>(black_box(tasks), &grid, &cfg, &mut out).unwrap();
                black_box(out.len())
            })
        });
    }
}

fn bench_map(cr: &mut Criterion) {
    let (c, h, w) = (6, 200, 200);
    let q = codes(c * h * w, 3, -128, 127);
    let f = to_chw(&q, c, h, w);
    let mut mask = vec![0u8; h * w];
    let vi = HeadView::i8_hwc(&q, Q, c, h, w).unwrap();
    let vf = HeadView::f32_chw(&f, c, h, w).unwrap();
    for (name, v) in [("map/int8_hwc", vi), ("map/f32_chw", vf)] {
        cr.bench_function(name, |b| {
            b.iter(|| decode_map(black_box(&v), &mut mask).unwrap().counts[0])
        });
    }
}

fn bench_occ(cr: &mut Criterion) {
    let (h, w) = (200, 200);
    let cfg = OccConfig::default();
    let c = cfg.nz * cfg.classes;
    let q = codes(c * h * w, 5, -128, 127);
    let mut vox = vec![0u8; h * w * cfg.nz];
    let vi = HeadView::i8_hwc(&q, Q, c, h, w).unwrap();
    cr.bench_function("occ/int8_hwc", |b| {
        b.iter(|| decode_occ(black_box(&vi), &cfg, &mut vox).unwrap().occupied)
    });
    let f = to_chw(&q, c, h, w);
    let vf = HeadView::f32_chw(&f, c, h, w).unwrap();
    cr.bench_function("occ/f32_chw", |b| {
        b.iter(|| decode_occ(black_box(&vf), &cfg, &mut vox).unwrap().occupied)
    });
}

fn bench_lane(cr: &mut Criterion) {
    // BEVLaneDet's 200 x 48 grid at 0.5 m, four lanes of 200 cells, noise below threshold.
    let (h, w) = (200, 48);
    let mut conf = codes(h * w, 7, -128, -15);
    let off = codes(h * w, 8, 0, 20);
    let mut emb = codes(2 * h * w, 9, -5, 5);
    let cls = codes(4 * h * w, 11, -20, 20);
    for r in 0..h {
        for (k, x) in [6usize, 18, 30, 42].iter().enumerate() {
            conf[r * w + x] = 20;
            emb[(r * w + x) * 2] = 40 * k as i8 - 60;
        }
    }
    let heads = LaneHeads {
        confidence: HeadView::i8_hwc(&conf, Q, 1, h, w).unwrap(),
        offset: HeadView::i8_hwc(&off, Q, 1, h, w).unwrap(),
        embedding: HeadView::i8_hwc(&emb, Q, 2, h, w).unwrap(),
        class: HeadView::i8_hwc(&cls, Q, 4, h, w).unwrap(),
    };
    let grid = BevGrid {
        x_min: -12.0,
        y_min: 0.0,
        cell: 0.5,
    };
    let mut labels = vec![0u16; h * w];
    let mut lanes: HVec<Lane<200>, 16> = HVec::new();
    let cfg = LaneConfig {
        cluster_distance: 1.0,
        ..LaneConfig::default()
    };
    cr.bench_function("lane/int8_hwc", |b| {
        b.iter(|| {
            decode_lanes::<64, 16, 200>(black_box(&heads), &grid, &cfg, &mut labels, &mut lanes)
                .unwrap();
            lanes.len()
        })
    });
}

criterion_group!(benches, bench_det, bench_map, bench_occ, bench_lane);
criterion_main!(benches);
