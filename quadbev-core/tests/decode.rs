//! Decoders on constructed head outputs with known answers, the f32 CHW / int8 HWC equivalence,
//! and property tests that no input makes a decoder panic.

use heapless::Vec as HVec;
use proptest::prelude::*;
use quadbev_core::decode::det::{
    decode_boxes, decode_groups, Box3d, DetConfig, DetGroup, DetStats, DetTask, NUSCENES_NMS_RADII,
};
use quadbev_core::decode::lane::{decode_lanes, Lane, LaneConfig, LaneHeads};
use quadbev_core::decode::map::decode_map;
use quadbev_core::decode::occ::{decode_occ, OccConfig};
use quadbev_core::decode::{BevGrid, HeadView, Layout, Quant, ViewData};
use quadbev_core::Error;

// ---------------------------------------------------------------------------------------------
// Fixtures: CHW float tensors, and their int8 HWC quantization.

/// A CHW float tensor under construction.
#[derive(Clone, Debug)]
struct Chw {
    c: usize,
    h: usize,
    w: usize,
    d: Vec<f32>,
}

impl Chw {
    fn filled(c: usize, h: usize, w: usize, v: f32) -> Self {
        Self {
            c,
            h,
            w,
            d: vec![v; c * h * w],
        }
    }
    fn set(&mut self, ch: usize, r: usize, x: usize, v: f32) {
        self.d[(ch * self.h + r) * self.w + x] = v;
    }
    fn view(&self) -> HeadView<'_> {
        HeadView::f32_chw(&self.d, self.c, self.h, self.w).unwrap()
    }
    /// Quantizes to int8 HWC with `quant` (round half away from zero, saturate) and returns the
    /// codes and the CHW float tensor of the dequantized codes.
    fn quantize(&self, quant: Quant) -> (Vec<i8>, Chw) {
        let mut q = vec![0i8; self.d.len()];
        let mut back = self.clone();
        for ch in 0..self.c {
            for r in 0..self.h {
                for x in 0..self.w {
                    let f = self.d[(ch * self.h + r) * self.w + x];
                    let code = ((f / quant.scale).round() as i32 + quant.zero_point)
                        .clamp(-128, 127) as i8;
                    q[(r * self.w + x) * self.c + ch] = code;
                    back.set(ch, r, x, quant.dequantize(code));
                }
            }
        }
        (q, back)
    }
}

/// The six tensors of one detection task group.
#[derive(Clone, Debug)]
struct DetFixture {
    heat: Chw,
    reg: Chw,
    height: Chw,
    dim: Chw,
    rot: Chw,
    vel: Chw,
}

impl DetFixture {
    /// All heatmap logits `-10` (score 4.5e-5), regression zero, rot (0, 1).
    fn new(classes: usize, h: usize, w: usize) -> Self {
        let mut rot = Chw::filled(2, h, w, 0.0);
        for r in 0..h {
            for x in 0..w {
                rot.set(1, r, x, 1.0);
            }
        }
        Self {
            heat: Chw::filled(classes, h, w, -10.0),
            reg: Chw::filled(2, h, w, 0.0),
            height: Chw::filled(1, h, w, 0.0),
            dim: Chw::filled(3, h, w, 0.0),
            rot,
            vel: Chw::filled(2, h, w, 0.0),
        }
    }
    fn task(&self, first_class: u8, nms_radius: f32) -> DetTask<'_> {
        DetTask {
            heatmap: self.heat.view(),
            reg: self.reg.view(),
            height: self.height.view(),
            dim: self.dim.view(),
            rot: self.rot.view(),
            vel: self.vel.view(),
            first_class,
            nms_radius,
        }
    }
    /// Plants a peak with its regression values at (row, col).
    #[allow(clippy::too_many_arguments)]
    fn plant(
        &mut self,
        class: usize,
        r: usize,
        x: usize,
        logit: f32,
        reg: [f32; 2],
        z: f32,
        log_dim: [f32; 3],
        yaw: f32,
        vel: [f32; 2],
    ) {
        self.heat.set(class, r, x, logit);
        self.reg.set(0, r, x, reg[0]);
        self.reg.set(1, r, x, reg[1]);
        self.height.set(0, r, x, z);
        for (k, v) in log_dim.iter().enumerate() {
            self.dim.set(k, r, x, *v);
        }
        self.rot.set(0, r, x, yaw.sin());
        self.rot.set(1, r, x, yaw.cos());
        self.vel.set(0, r, x, vel[0]);
        self.vel.set(1, r, x, vel[1]);
    }
    /// A peak with zero regression.
    fn peak(&mut self, class: usize, r: usize, x: usize, logit: f32) {
        self.plant(class, r, x, logit, [0.0; 2], 0.0, [0.0; 3], 0.0, [0.0; 2]);
    }
}

const GRID: BevGrid = BevGrid {
    x_min: -10.0,
    y_min: -8.0,
    cell: 0.5,
};

fn decode<const K: usize, const N: usize>(
    tasks: &[DetTask<'_>],
    cfg: &DetConfig,
) -> (HVec<Box3d, N>, DetStats) {
    let mut out = HVec::new();
    let s = decode_boxes::<K, N>(tasks, &GRID, cfg, &mut out).unwrap();
    (out, s)
}

fn sigmoid64(x: f32) -> f64 {
    1.0 / (1.0 + (-(x as f64)).exp())
}

// ---------------------------------------------------------------------------------------------
// Detection.

#[test]
fn planted_peak_gives_that_box() {
    let mut f = DetFixture::new(2, 12, 16);
    let (r, x) = (3usize, 5usize);
    let reg = [0.25f32, 0.75];
    let log_dim = [4.6f32.ln(), 1.9f32.ln(), 1.6f32.ln()];
    let yaw = 0.6f32;
    f.plant(1, r, x, 2.0, reg, 1.25, log_dim, yaw, [3.0, -1.5]);
    let (boxes, stats) = decode::<500, 8>(&[f.task(4, 4.0)], &DetConfig::default());
    assert_eq!(boxes.len(), 1, "{boxes:?}");
    assert_eq!(stats.candidates, 1);
    let b = boxes[0];
    assert_eq!(b.class, 5);
    assert_eq!(b.cell, r * 16 + x);
    // Centre: (col + reg) * cell + min, evaluated in f32 as the decoder does, and within f32
    // rounding (two operations, |x| < 16: 4 ulp of 16 = 8e-6) of the f64 value.
    let want_x = (x as f32 + reg[0]) * GRID.cell + GRID.x_min;
    let want_y = (r as f32 + reg[1]) * GRID.cell + GRID.y_min;
    assert_eq!(b.center, [want_x, want_y, 1.25]);
    assert!(((x as f64 + 0.25) * 0.5 - 10.0 - b.center[0] as f64).abs() < 8e-6);
    assert!(((r as f64 + 0.75) * 0.5 - 8.0 - b.center[1] as f64).abs() < 8e-6);
    assert_eq!(b.center, [-7.375, -6.125, 1.25]);
    // Sizes, yaw and score within the measured micromath bounds (module decode::math).
    for (got, want) in b.size.iter().zip([4.6f64, 1.9, 1.6]) {
        assert!(
            ((*got as f64 - want) / want).abs() < 2.5e-3,
            "{got} vs {want}"
        );
    }
    assert!((b.yaw as f64 - 0.6).abs() < 2.9e-3 + 1e-6, "{}", b.yaw);
    assert!((b.score as f64 - sigmoid64(2.0)).abs() < 5.5e-4);
    assert_eq!(b.velocity, [3.0, -1.5]);
}

#[test]
fn yaw_covers_all_quadrants() {
    let mut f = DetFixture::new(1, 4, 30);
    let yaws = [-3.0f32, -2.0, -0.5, 0.0, 1.0, 2.5, 3.1];
    for (i, &yaw) in yaws.iter().enumerate() {
        f.plant(
            0,
            1,
            4 * i + 1,
            1.0 + i as f32,
            [0.0; 2],
            0.0,
            [0.0; 3],
            yaw,
            [0.0; 2],
        );
    }
    let (boxes, _) = decode::<500, 16>(&[f.task(0, 0.0)], &DetConfig::default());
    assert_eq!(boxes.len(), yaws.len());
    for b in &boxes {
        let i = (b.cell - 30 - 1) / 4;
        assert!((b.yaw - yaws[i]).abs() < 2.9e-3, "{} vs {}", b.yaw, yaws[i]);
    }
}

#[test]
fn overlapping_boxes_merge_far_ones_do_not() {
    // Two peaks two cells apart (both pass the 3x3 test): centres 1.0 m apart, d^2 = 1.
    let mut f = DetFixture::new(1, 10, 30);
    f.peak(0, 4, 4, 3.0);
    f.peak(0, 4, 6, 2.0);
    // A third far away: 20 cells = 10 m from the first.
    f.peak(0, 4, 24, 1.0);
    let cfg = DetConfig::default();
    // Radius value 4 (car): d^2 = 1 <= 4, the weaker near box goes; the far one stays.
    let (boxes, s) = decode::<500, 8>(&[f.task(0, 4.0)], &cfg);
    assert_eq!(boxes.iter().map(|b| b.cell).collect::<Vec<_>>(), [124, 144]);
    assert_eq!(s.suppressed, 1);
    // The rule is d^2 <= r: r = 1 still suppresses (equality), r = 0.85 does not.
    let (boxes, _) = decode::<500, 8>(&[f.task(0, 1.0)], &cfg);
    assert_eq!(boxes.len(), 2);
    let (boxes, s) = decode::<500, 8>(&[f.task(0, 0.85)], &cfg);
    assert_eq!(
        boxes.iter().map(|b| b.cell).collect::<Vec<_>>(),
        [124, 126, 144]
    );
    assert_eq!(s.suppressed, 0);
    // NMS is per task group: the same peaks in two groups all survive.
    let (boxes, _) = decode::<500, 8>(&[f.task(0, 4.0), f.task(1, 4.0)], &cfg);
    assert_eq!(boxes.len(), 4);
    assert_eq!(
        boxes.iter().map(|b| b.class).collect::<Vec<_>>(),
        [0, 0, 1, 1]
    );
}

#[test]
fn nms_uses_regressed_centres() {
    // Cells 4 apart (2 m) but the regression pulls the second towards the first: 0.5 m.
    let mut f = DetFixture::new(1, 10, 20);
    f.peak(0, 5, 4, 3.0);
    f.plant(0, 5, 8, 2.0, [-3.0, 0.0], 0.0, [0.0; 3], 0.0, [0.0; 2]);
    let (boxes, _) = decode::<500, 8>(&[f.task(0, 1.0)], &DetConfig::default());
    assert_eq!(boxes.len(), 1);
    assert_eq!(boxes[0].cell, 5 * 20 + 4);
}

#[test]
fn top_k_and_score_threshold() {
    let mut f = DetFixture::new(2, 6, 40);
    // Isolated peaks, logits 0.0 .. 3.5 in steps of 0.5, alternating class channel.
    for i in 0..8 {
        f.peak(i % 2, 2, 4 * i + 1, i as f32 * 0.5);
    }
    // Just below and just above score 0.1 (logit ln(1/9) = -2.197).
    f.peak(0, 5, 2, -2.3);
    f.peak(1, 5, 10, -2.1);
    let cfg = DetConfig {
        max_per_task: 1000,
        ..DetConfig::default()
    };
    let (boxes, s) = decode::<4, 16>(&[f.task(0, 0.0)], &cfg);
    assert_eq!(s.candidates, 9, "8 planted + the -2.1 one");
    assert_eq!(s.beyond_top_k, 5);
    // Best first: logits 3.5, 3.0, 2.5, 2.0 at columns 29, 25, 21, 17.
    assert_eq!(
        boxes.iter().map(|b| b.cell).collect::<Vec<_>>(),
        [2 * 40 + 29, 2 * 40 + 25, 2 * 40 + 21, 2 * 40 + 17]
    );
    assert_eq!(
        boxes.iter().map(|b| b.class).collect::<Vec<_>>(),
        [1, 0, 1, 0]
    );
    assert!(boxes.windows(2).all(|p| p[0].score >= p[1].score));
    let (boxes, _) = decode::<500, 16>(&[f.task(0, 0.0)], &cfg);
    assert_eq!(boxes.len(), 9);
    assert!(boxes.iter().any(|b| b.cell == 5 * 40 + 10));
    assert!(boxes.iter().all(|b| b.cell != 5 * 40 + 2));
    // A higher threshold: only logits > ln(0.9 / 0.1) = 2.197 remain (2.5, 3.0, 3.5).
    let high = DetConfig {
        score_threshold: 0.9,
        ..cfg
    };
    let (boxes, _) = decode::<500, 16>(&[f.task(0, 0.0)], &high);
    assert_eq!(boxes.len(), 3);
    // max_per_task keeps the best ones.
    let capped = DetConfig {
        max_per_task: 2,
        ..cfg
    };
    let (boxes, s) = decode::<500, 16>(&[f.task(0, 0.0)], &capped);
    assert_eq!(boxes.iter().map(|b| b.cell).collect::<Vec<_>>(), [109, 105]);
    assert_eq!(s.beyond_max_per_task, 7);
}

#[test]
fn equal_scores_break_ties_by_cell_then_class() {
    let mut f = DetFixture::new(2, 6, 20);
    f.peak(1, 3, 12, 1.5);
    f.peak(0, 3, 12, 1.5);
    f.peak(1, 1, 2, 1.5);
    // Both classes at cell 72 have the same centre, so circle NMS (class-agnostic within the
    // group, d^2 = 0 <= r) keeps only the first in rank order: the lower class.
    let (boxes, s) = decode::<500, 8>(&[f.task(0, 0.0)], &DetConfig::default());
    assert_eq!(
        boxes.iter().map(|b| (b.cell, b.class)).collect::<Vec<_>>(),
        [(22, 1), (72, 0)]
    );
    assert_eq!(s.suppressed, 1);
    let (boxes, _) = decode::<1, 8>(&[f.task(0, 0.0)], &DetConfig::default());
    assert_eq!(boxes.iter().map(|b| b.cell).collect::<Vec<_>>(), [22]);
}

#[test]
fn peak_test_rules() {
    let mut f = DetFixture::new(1, 5, 8);
    // A higher diagonal neighbour blocks (2,2); corners are peaks (-inf padding).
    f.peak(0, 2, 2, 1.0);
    f.peak(0, 3, 3, 1.2);
    f.peak(0, 0, 7, 0.5);
    // A plateau of equal maxima (a row and the cell below its middle): one peak, the
    // first in raster order.
    f.peak(0, 3, 5, 0.7);
    f.peak(0, 3, 6, 0.7);
    f.peak(0, 3, 7, 0.7);
    f.peak(0, 4, 6, 0.7);
    let (boxes, _) = decode::<500, 8>(&[f.task(0, 0.0)], &DetConfig::default());
    let mut cells: Vec<usize> = boxes.iter().map(|b| b.cell).collect();
    cells.sort();
    assert_eq!(cells, [7, 27, 29]);
    // The same plateau, its last cell raised: that cell alone.
    f.peak(0, 4, 6, 0.8);
    let (boxes, _) = decode::<500, 8>(&[f.task(0, 0.0)], &DetConfig::default());
    let mut cells: Vec<usize> = boxes.iter().map(|b| b.cell).collect();
    cells.sort();
    assert_eq!(cells, [7, 27, 38]);
    f.peak(0, 4, 6, 0.7);
    // A NaN neighbour does not block; a NaN cell is never a box.
    f.heat.set(0, 2, 3, f32::NAN);
    f.heat.set(0, 0, 0, f32::NAN);
    f.heat.set(0, 3, 4, f32::INFINITY);
    let (boxes, _) = decode::<500, 8>(&[f.task(0, 0.0)], &DetConfig::default());
    let mut cells: Vec<usize> = boxes.iter().map(|b| b.cell).collect();
    cells.sort();
    // (3,3) is now blocked by the +inf at (3,4), which is a peak with score 1; so is the
    // plateau's first cell (3,5), and its other cells by (3,5) before them: a plateau on the
    // shoulder of a higher cell gives no peak (max-pool would give three).
    assert_eq!(cells, [7, 28]);
    assert_eq!(boxes[0].score, 1.0);
}

#[test]
fn non_finite_boxes_are_dropped_and_counted() {
    let mut f = DetFixture::new(1, 6, 20);
    f.peak(0, 1, 1, 3.0);
    f.peak(0, 1, 5, 2.0);
    f.peak(0, 1, 9, 1.0);
    f.peak(0, 1, 13, 0.5);
    f.reg.set(0, 1, 1, f32::NAN);
    f.dim.set(2, 1, 5, 200.0); // exp overflows to inf
    f.vel.set(1, 1, 9, f32::NEG_INFINITY);
    let (boxes, s) = decode::<500, 8>(&[f.task(0, 0.0)], &DetConfig::default());
    assert_eq!(boxes.iter().map(|b| b.cell).collect::<Vec<_>>(), [33]);
    assert_eq!(s.non_finite, 3);
}

#[test]
fn output_capacity_overflow_is_counted() {
    let mut f = DetFixture::new(1, 4, 40);
    for i in 0..6 {
        f.peak(0, 1, 6 * i + 1, 1.0 + i as f32);
    }
    let (boxes, s) = decode::<500, 4>(&[f.task(0, 0.0)], &DetConfig::default());
    assert_eq!(boxes.len(), 4);
    assert_eq!(s.overflow, 2);
    // The four best are kept.
    assert_eq!(boxes[0].cell, 40 + 31);
    assert_eq!(boxes[3].cell, 40 + 13);
}

#[test]
fn det_bad_inputs_are_errors() {
    let f = DetFixture::new(2, 4, 5);
    let mut out: HVec<Box3d, 4> = HVec::new();
    let cfg = DetConfig::default();
    let mut t = f.task(0, 4.0);
    t.reg = f.dim.view();
    assert!(matches!(
        decode_boxes::<8, 4>(&[t], &GRID, &cfg, &mut out),
        Err(Error::ShapeMismatch(_))
    ));
    let small = Chw::filled(2, 4, 4, 0.0);
    let mut t = f.task(0, 4.0);
    t.vel = small.view();
    assert!(matches!(
        decode_boxes::<8, 4>(&[t], &GRID, &cfg, &mut out),
        Err(Error::ShapeMismatch(_))
    ));
    for r in [f32::NAN, -1.0, f32::INFINITY] {
        assert!(decode_boxes::<8, 4>(&[f.task(0, r)], &GRID, &cfg, &mut out).is_err());
    }
    assert!(decode_boxes::<8, 4>(&[f.task(255, 1.0)], &GRID, &cfg, &mut out).is_err());
    assert!(decode_boxes::<8, 4>(&[f.task(254, 1.0)], &GRID, &cfg, &mut out).is_ok());
    for g in [
        BevGrid { cell: 0.0, ..GRID },
        BevGrid { cell: -1.0, ..GRID },
        BevGrid {
            x_min: f32::NAN,
            ..GRID
        },
    ] {
        assert!(decode_boxes::<8, 4>(&[f.task(0, 1.0)], &g, &cfg, &mut out).is_err());
    }
    let nan = DetConfig {
        score_threshold: f32::NAN,
        ..cfg
    };
    assert!(decode_boxes::<8, 4>(&[f.task(0, 1.0)], &GRID, &nan, &mut out).is_err());
    // No tasks, K = 0: no boxes, no error.
    assert!(decode_boxes::<8, 4>(&[], &GRID, &cfg, &mut out).unwrap() == DetStats::default());
    let mut f2 = DetFixture::new(1, 3, 3);
    f2.peak(0, 1, 1, 2.0);
    let (boxes, s) = decode::<0, 4>(&[f2.task(0, 1.0)], &cfg);
    assert!(boxes.is_empty());
    assert_eq!(s.beyond_top_k, 1);
}

/// Quant parameters for the detection tensors of the equivalence tests.
const Q_HEAT: Quant = Quant {
    scale: 0.06,
    zero_point: 10,
};
const Q_REG: Quant = Quant {
    scale: 0.01,
    zero_point: -20,
};
const Q_WIDE: Quant = Quant {
    scale: 0.05,
    zero_point: 3,
};

#[test]
fn det_f32_chw_and_int8_hwc_views_agree() {
    // A busy fixture: pseudo-random logits and regressions, then quantized.
    let (c, h, w) = (3, 14, 17);
    let mut f = DetFixture::new(c, h, w);
    let mut lcg = quadbev_rng::Lcg32::ansi_c(7);
    let mut rnd = move || ((lcg.next_u32() >> 8) & 0xffff) as f32 / 65535.0;
    for t in [
        &mut f.heat,
        &mut f.reg,
        &mut f.height,
        &mut f.dim,
        &mut f.rot,
        &mut f.vel,
    ] {
        for v in t.d.iter_mut() {
            *v = rnd() * 6.0 - 3.0;
        }
    }
    for v in f.reg.d.iter_mut() {
        *v = (*v + 3.0) / 6.0;
    }
    let qs = [Q_HEAT, Q_REG, Q_WIDE, Q_WIDE, Q_WIDE, Q_WIDE];
    let tensors = [&f.heat, &f.reg, &f.height, &f.dim, &f.rot, &f.vel];
    let quantized: Vec<(Vec<i8>, Chw)> =
        tensors.iter().zip(qs).map(|(t, q)| t.quantize(q)).collect();
    let iv = |i: usize| {
        let t = tensors[i];
        HeadView::i8_hwc(&quantized[i].0, qs[i], t.c, t.h, t.w).unwrap()
    };
    let task_i8 = DetTask {
        heatmap: iv(0),
        reg: iv(1),
        height: iv(2),
        dim: iv(3),
        rot: iv(4),
        vel: iv(5),
        first_class: 2,
        nms_radius: 0.85,
    };
    let task_f32 = DetTask {
        heatmap: quantized[0].1.view(),
        reg: quantized[1].1.view(),
        height: quantized[2].1.view(),
        dim: quantized[3].1.view(),
        rot: quantized[4].1.view(),
        vel: quantized[5].1.view(),
        first_class: 2,
        nms_radius: 0.85,
    };
    let cfg = DetConfig::default();
    let (a, sa) = decode::<500, 128>(&[task_i8], &cfg);
    let (b, sb) = decode::<500, 128>(&[task_f32], &cfg);
    assert!(a.len() > 5, "the fixture should produce boxes: {}", a.len());
    assert!(sa.suppressed > 0, "and exercise NMS");
    assert_eq!(a, b);
    assert_eq!(sa, sb);
}

/// The six nuScenes NMS groups over 10 classes.
fn nuscenes_groups() -> Vec<DetGroup> {
    [(0u8, 1usize), (1, 2), (3, 2), (5, 1), (6, 2), (8, 2)]
        .iter()
        .zip(NUSCENES_NMS_RADII)
        .map(|(&(first_class, classes), nms_radius)| DetGroup {
            first_class,
            classes,
            nms_radius,
        })
        .collect()
}

/// A busy 10-class fixture (pseudo-random logits and regressions) quantized to int8 HWC:
/// the codes of each tensor and their quantization.
fn busy_int8(h: usize, w: usize, seed: u32) -> (DetFixture, Vec<(Vec<i8>, Quant)>) {
    let mut f = DetFixture::new(10, h, w);
    let mut s = seed;
    let mut rnd = move || {
        s = s.wrapping_mul(1_103_515_245).wrapping_add(12_345);
        ((s >> 8) & 0xffff) as f32 / 65535.0
    };
    for t in [
        &mut f.heat,
        &mut f.reg,
        &mut f.height,
        &mut f.dim,
        &mut f.rot,
        &mut f.vel,
    ] {
        for v in t.d.iter_mut() {
            *v = rnd() * 6.0 - 3.0;
        }
    }
    let qs = [Q_HEAT, Q_REG, Q_WIDE, Q_WIDE, Q_WIDE, Q_WIDE];
    let tensors = [&f.heat, &f.reg, &f.height, &f.dim, &f.rot, &f.vel];
    let q = tensors
        .iter()
        .zip(qs)
        .map(|(t, q)| (t.quantize(q).0, q))
        .collect();
    (f, q)
}

/// Channels `first..first + n` of an HWC tensor of `c` channels, copied (what the decode of a
/// group read before the in-place windows).
fn gather_hwc<T: Copy>(d: &[T], c: usize, first: usize, n: usize) -> Vec<T> {
    d.chunks_exact(c)
        .flat_map(|px| px[first..first + n].iter().copied())
        .collect()
}

/// The grouped decode over in-place channel windows gives exactly the boxes and counts of the
/// plain decoder over copies of each group's channels: int8 HWC (the ECU's layout, windows
/// with the full tensor's stride) and float CHW (the host's, windows of whole planes).
#[test]
fn det_groups_in_place_equal_the_decode_of_copied_channels() {
    let (h, w) = (12, 14);
    let groups = nuscenes_groups();
    let cfg = DetConfig {
        score_threshold: 0.2,
        max_per_task: 5,
    };
    let mut checked = 0;
    for seed in [3u32, 11, 29] {
        let (f, q) = busy_int8(h, w, seed);
        let chans = [10usize, 2, 1, 3, 2, 2];
        let iv = |i: usize| HeadView::i8_hwc(&q[i].0, q[i].1, chans[i], h, w).unwrap();
        let all = DetTask {
            heatmap: iv(0),
            reg: iv(1),
            height: iv(2),
            dim: iv(3),
            rot: iv(4),
            vel: iv(5),
            first_class: 0,
            nms_radius: 0.0,
        };
        let mut in_place: HVec<Box3d, 64> = HVec::new();
        let si = decode_groups::<500, 64>(&all, &groups, &GRID, &cfg, 500, &mut in_place).unwrap();
        let copies: Vec<Vec<i8>> = groups
            .iter()
            .map(|g| gather_hwc(&q[0].0, 10, usize::from(g.first_class), g.classes))
            .collect();
        let tasks: Vec<DetTask<'_>> = groups
            .iter()
            .zip(&copies)
            .map(|(g, d)| DetTask {
                heatmap: HeadView::i8_hwc(d, q[0].1, g.classes, h, w).unwrap(),
                first_class: g.first_class,
                nms_radius: g.nms_radius,
                ..all
            })
            .collect();
        let (copied, sc) = decode::<500, 64>(&tasks, &cfg);
        assert_eq!(in_place, copied, "seed {seed}");
        assert_eq!(si, sc, "seed {seed}");
        assert!(in_place.len() > 10 && si.suppressed > 0, "busy: {si:?}");
        let classes: std::collections::BTreeSet<u8> = in_place.iter().map(|b| b.class).collect();
        assert!(classes.len() >= 6, "boxes from many groups: {classes:?}");
        // Float CHW: the same over the float fixture's planes.
        let all_f = f.task(0, 0.0);
        let mut chw: HVec<Box3d, 64> = HVec::new();
        let sf = decode_groups::<500, 64>(&all_f, &groups, &GRID, &cfg, 500, &mut chw).unwrap();
        let planes = h * w;
        let tasks_f: Vec<DetTask<'_>> = groups
            .iter()
            .map(|g| {
                let a = usize::from(g.first_class) * planes;
                DetTask {
                    heatmap: HeadView::f32_chw(
                        &f.heat.d[a..a + g.classes * planes],
                        g.classes,
                        h,
                        w,
                    )
                    .unwrap(),
                    first_class: g.first_class,
                    nms_radius: g.nms_radius,
                    ..all_f
                }
            })
            .collect();
        let (copied_f, scf) = decode::<500, 64>(&tasks_f, &cfg);
        assert_eq!(chw, copied_f);
        assert_eq!(sf, scf);
        checked += in_place.len() + chw.len();
    }
    assert!(checked > 60);
}

/// A runtime top-K below the capacity `K` keeps exactly what a decoder of capacity top-K keeps.
#[test]
fn det_groups_top_k_below_the_capacity() {
    let (h, w) = (12, 14);
    let (_, q) = busy_int8(h, w, 5);
    let chans = [10usize, 2, 1, 3, 2, 2];
    let iv = |i: usize| HeadView::i8_hwc(&q[i].0, q[i].1, chans[i], h, w).unwrap();
    let all = DetTask {
        heatmap: iv(0),
        reg: iv(1),
        height: iv(2),
        dim: iv(3),
        rot: iv(4),
        vel: iv(5),
        first_class: 0,
        nms_radius: 0.0,
    };
    let groups = nuscenes_groups();
    let cfg = DetConfig {
        score_threshold: 0.05,
        max_per_task: 83,
    };
    let mut a: HVec<Box3d, 64> = HVec::new();
    let sa = decode_groups::<500, 64>(&all, &groups, &GRID, &cfg, 3, &mut a).unwrap();
    let mut b: HVec<Box3d, 64> = HVec::new();
    let sb = decode_groups::<3, 64>(&all, &groups, &GRID, &cfg, 3, &mut b).unwrap();
    assert_eq!(a, b);
    assert_eq!(sa, sb);
    assert!(sa.beyond_top_k > 0, "{sa:?}");
    // The top-K must be in 1..=K.
    for bad in [0, 4] {
        assert!(decode_groups::<3, 64>(&all, &groups, &GRID, &cfg, bad, &mut b).is_err());
    }
}

/// One group over all classes is the plain decoder; two groups differ from one only by their
/// NMS (a class-1 peak next to a class-0 one survives); groups that do not tile the classes
/// are errors.
#[test]
fn det_groups_match_the_plain_decoder_and_must_tile_the_classes() {
    let (h, w) = (6, 6);
    let mut f = DetFixture::new(2, h, w);
    f.peak(0, 2, 2, 5.0);
    f.peak(1, 2, 3, 4.0);
    let all = f.task(0, 4.0);
    let cfg = DetConfig::default();
    let g = |first_class, classes| DetGroup {
        first_class,
        classes,
        nms_radius: 4.0,
    };
    let mut one: HVec<Box3d, 16> = HVec::new();
    decode_groups::<16, 16>(&all, &[g(0, 2)], &GRID, &cfg, 16, &mut one).unwrap();
    let (plain, _) = decode::<16, 16>(&[all], &cfg);
    assert_eq!(one, plain);
    assert_eq!(one.len(), 1, "one group: the class-1 box is suppressed");
    let mut two: HVec<Box3d, 16> = HVec::new();
    decode_groups::<16, 16>(&all, &[g(0, 1), g(1, 1)], &GRID, &cfg, 16, &mut two).unwrap();
    assert_eq!(two.len(), 2);
    assert_eq!((two[0].class, two[1].class), (0, 1));
    assert_eq!(two[1].cell, 2 * w + 3);
    let nine = [g(0, 1); 9];
    for bad in [
        &[g(1, 1)][..],
        &[g(0, 1)],
        &[g(0, 3)],
        &[g(0, 1), g(1, 0), g(1, 1)],
        &[g(0, 1), g(2, 1)],
        &[],
        &nine,
    ] {
        assert!(
            decode_groups::<16, 16>(&all, bad, &GRID, &cfg, 16, &mut two).is_err(),
            "{bad:?}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Lanes.

const LANE_GRID: BevGrid = BevGrid {
    x_min: -6.0,
    y_min: 0.0,
    cell: 0.4,
};

struct LaneFixture {
    conf: Chw,
    off: Chw,
    emb: Chw,
    cls: Chw,
}

impl LaneFixture {
    fn new(h: usize, w: usize, classes: usize) -> Self {
        Self {
            conf: Chw::filled(1, h, w, -3.0),
            off: Chw::filled(1, h, w, 0.0),
            emb: Chw::filled(2, h, w, 0.0),
            cls: Chw::filled(classes, h, w, 0.0),
        }
    }
    fn cell(&mut self, r: usize, x: usize, off: f32, emb: [f32; 2], class: usize) {
        self.conf.set(0, r, x, 1.0);
        self.off.set(0, r, x, off);
        self.emb.set(0, r, x, emb[0]);
        self.emb.set(1, r, x, emb[1]);
        self.cls.set(class, r, x, 2.0);
    }
    fn heads(&self) -> LaneHeads<'_> {
        LaneHeads {
            confidence: self.conf.view(),
            offset: self.off.view(),
            embedding: self.emb.view(),
            class: self.cls.view(),
        }
    }
}

/// Two parallel lanes along x (the columns): lane A on row 3 (20 cells, two cells wide in its
/// first 5 columns), lane B on row 8 (16 cells), a 10-cell cluster on row 1 (first in
/// row-major order), and cells just below the confidence threshold on row 9. The grid is 12
/// rows (y) by 20 columns (x).
fn two_lanes() -> LaneFixture {
    let mut f = LaneFixture::new(12, 20, 3);
    for c in 0..20 {
        // Small embedding jitter, well inside the 6.0 radius.
        let j = (c % 3) as f32 * 0.3;
        f.cell(3, c, 0.1 + 0.02 * c as f32, [1.0 + j, -1.0], 1);
        if c < 5 {
            f.cell(4, c, 0.5, [1.0, -1.0 + j], 1);
        }
    }
    for c in 2..18 {
        f.cell(8, c, 0.6, [20.0, 20.0 - (c % 2) as f32], 2);
    }
    for c in 0..10 {
        f.cell(1, c, 0.0, [-20.0, 5.0], 0);
    }
    // Below the threshold: -0.71 < -0.7 (these would join lane B if they counted).
    for c in 0..20 {
        f.conf.set(0, 9, c, -0.71);
        f.emb.set(0, 9, c, 20.0);
        f.emb.set(1, 9, c, 20.0);
    }
    f
}

#[test]
fn planted_lanes_give_expected_polylines() {
    let f = two_lanes();
    let mut labels = vec![0xffffu16; 240];
    let mut lanes: HVec<Lane<32>, 4> = HVec::new();
    let s = decode_lanes::<16, 4, 32>(
        &f.heads(),
        &LANE_GRID,
        &LaneConfig::default(),
        &mut labels,
        &mut lanes,
    )
    .unwrap();
    assert_eq!(s.confident, 20 + 5 + 16 + 10);
    assert_eq!(s.clusters, 3);
    assert_eq!(s.dropped_small, 1, "the 10-cell cluster");
    assert_eq!(lanes.len(), 2);
    let (a, b) = (&lanes[0], &lanes[1]);
    assert_eq!((a.class, a.cells, a.truncated), (1, 25, false));
    assert_eq!((b.class, b.cells, b.truncated), (2, 16, false));
    assert_eq!(a.points.len(), 20);
    assert_eq!(b.points.len(), 16);
    // One point per column: x at the column's centre, y the mean of row + offset.
    for (i, p) in a.points.iter().enumerate() {
        let c = i as f32;
        let v3 = 3.0 + (0.1 + 0.02 * c);
        let v = if i < 5 { (v3 + 4.5) / 2.0 } else { v3 };
        let want = [(c + 0.5) * 0.4 - 6.0, v * 0.4];
        assert!(
            (p[0] - want[0]).abs() < 1e-5 && (p[1] - want[1]).abs() < 1e-5,
            "{p:?} vs {want:?}"
        );
    }
    for (i, p) in b.points.iter().enumerate() {
        let c = (i + 2) as f32;
        let want = [(c + 0.5) * 0.4 - 6.0, 8.6 * 0.4];
        assert!(
            (p[0] - want[0]).abs() < 1e-5 && (p[1] - want[1]).abs() < 1e-5,
            "{p:?} vs {want:?}"
        );
    }
    // Labels: lane index + 1 on lane cells, 0 elsewhere (the dropped cluster included).
    for r in 0..12 {
        for c in 0..20 {
            let want = match r {
                3 => 1,
                4 if c < 5 => 1,
                8 if (2..18).contains(&c) => 2,
                _ => 0,
            };
            assert_eq!(labels[r * 20 + c], want, "({r}, {c})");
        }
    }
}

#[test]
fn lane_threshold_is_inclusive_and_first_cluster_wins() {
    let mut f = LaneFixture::new(3, 30, 1);
    // Cluster 0 at (0, 0) on row 0, cluster 1 at (7, 0) on row 1: 7 apart, so two clusters.
    // Cells at (4, 0) on row 2, visited after both exist, are within 6 of both and nearer to
    // cluster 1: they join cluster 0, the first in creation order (a nearest-cluster rule
    // would give [15, 30]).
    for c in 0..15 {
        f.cell(0, c, 0.0, [0.0, 0.0], 0);
        f.cell(1, c, 0.0, [7.0, 0.0], 0);
    }
    for c in 15..30 {
        f.cell(2, c, 0.0, [4.0, 0.0], 0);
        f.conf.set(0, 2, c, -0.7);
    }
    let mut labels = vec![0u16; 90];
    let mut lanes: HVec<Lane<32>, 4> = HVec::new();
    let s = decode_lanes::<4, 4, 32>(
        &f.heads(),
        &LANE_GRID,
        &LaneConfig::default(),
        &mut labels,
        &mut lanes,
    )
    .unwrap();
    assert_eq!(s.confident, 45, "logit == -0.7 counts");
    assert_eq!(s.clusters, 2);
    assert_eq!(lanes.iter().map(|l| l.cells).collect::<Vec<_>>(), [30, 15]);
}

#[test]
fn lane_capacities_are_reported() {
    let f = two_lanes();
    let mut labels = vec![0u16; 240];
    let cfg = LaneConfig::default();
    // One lane slot: the second lane overflows.
    let mut one: HVec<Lane<32>, 1> = HVec::new();
    let s = decode_lanes::<16, 1, 32>(&f.heads(), &LANE_GRID, &cfg, &mut labels, &mut one).unwrap();
    assert_eq!(one.len(), 1);
    assert_eq!(s.lanes_overflow, 1);
    assert!(labels.iter().all(|&l| l <= 1));
    // Eight points per lane: truncated, first columns kept.
    let mut short: HVec<Lane<8>, 4> = HVec::new();
    decode_lanes::<16, 4, 8>(&f.heads(), &LANE_GRID, &cfg, &mut labels, &mut short).unwrap();
    assert!(short.iter().all(|l| l.truncated && l.points.len() == 8));
    assert!((short[1].points[0][0] - (2.5 * 0.4 - 6.0)).abs() < 1e-6);
    // Two clusters of capacity: in row-major order the 10-cell cluster (row 1) and lane A
    // (row 3) take them, so lane B's 16 cells (row 8) stay unclustered.
    let mut lanes: HVec<Lane<32>, 4> = HVec::new();
    let s =
        decode_lanes::<2, 4, 32>(&f.heads(), &LANE_GRID, &cfg, &mut labels, &mut lanes).unwrap();
    assert_eq!(s.unclustered, 16);
    assert_eq!(s.dropped_small, 1);
    assert_eq!(lanes.len(), 1);
    assert_eq!(lanes[0].cells, 25);
    // Zero capacities: nothing, no panic.
    let mut none: HVec<Lane<0>, 0> = HVec::new();
    let s = decode_lanes::<0, 0, 0>(&f.heads(), &LANE_GRID, &cfg, &mut labels, &mut none).unwrap();
    assert_eq!(s.unclustered, 51);
}

#[test]
fn lane_bad_inputs() {
    let f = two_lanes();
    let cfg = LaneConfig::default();
    let mut lanes: HVec<Lane<32>, 4> = HVec::new();
    // Too-small scratch.
    let mut labels = vec![0u16; 239];
    assert!(matches!(
        decode_lanes::<16, 4, 32>(&f.heads(), &LANE_GRID, &cfg, &mut labels, &mut lanes),
        Err(Error::BufferLength { .. })
    ));
    let mut labels = vec![0u16; 240];
    let mut h = f.heads();
    h.embedding = f.conf.view();
    assert!(decode_lanes::<16, 4, 32>(&h, &LANE_GRID, &cfg, &mut labels, &mut lanes).is_err());
    let many = Chw::filled(17, 12, 20, 0.0);
    let mut h = f.heads();
    h.class = many.view();
    assert!(decode_lanes::<16, 4, 32>(&h, &LANE_GRID, &cfg, &mut labels, &mut lanes).is_err());
    let other = Chw::filled(1, 12, 19, 0.0);
    let mut h = f.heads();
    h.offset = other.view();
    assert!(decode_lanes::<16, 4, 32>(&h, &LANE_GRID, &cfg, &mut labels, &mut lanes).is_err());
    for bad in [
        LaneConfig {
            cluster_distance: 0.0,
            ..cfg
        },
        LaneConfig {
            cluster_distance: f32::NAN,
            ..cfg
        },
        LaneConfig {
            confidence_threshold: f32::NAN,
            ..cfg
        },
    ] {
        assert!(
            decode_lanes::<16, 4, 32>(&f.heads(), &LANE_GRID, &bad, &mut labels, &mut lanes)
                .is_err()
        );
    }
    // NaN embeddings are skipped and counted; a NaN confidence is not confident.
    let mut g = two_lanes();
    g.emb.set(0, 3, 0, f32::NAN);
    g.off.set(0, 3, 1, f32::INFINITY);
    g.conf.set(0, 3, 2, f32::NAN);
    let s =
        decode_lanes::<16, 4, 32>(&g.heads(), &LANE_GRID, &cfg, &mut labels, &mut lanes).unwrap();
    assert_eq!(s.non_finite, 2);
    assert_eq!(s.confident, 50);
    assert_eq!(lanes[0].cells, 22);
    assert_eq!(
        lanes[0].points.len(),
        20,
        "columns 0-2 keep their row-4 cell"
    );
}

#[test]
fn lane_f32_chw_and_int8_hwc_views_agree() {
    let f = two_lanes();
    let q_conf = Quant {
        scale: 0.02,
        zero_point: 0,
    };
    let q_off = Quant {
        scale: 1.0 / 128.0,
        zero_point: -128,
    };
    let q_emb = Quant {
        scale: 0.2,
        zero_point: 0,
    };
    let (c8, cf) = f.conf.quantize(q_conf);
    let (o8, of) = f.off.quantize(q_off);
    let (e8, ef) = f.emb.quantize(q_emb);
    let (k8, kf) = f.cls.quantize(q_emb);
    fn iv(d: &[i8], q: Quant, c: usize) -> HeadView<'_> {
        HeadView::i8_hwc(d, q, c, 12, 20).unwrap()
    }
    let h8 = LaneHeads {
        confidence: iv(&c8, q_conf, 1),
        offset: iv(&o8, q_off, 1),
        embedding: iv(&e8, q_emb, 2),
        class: iv(&k8, q_emb, 3),
    };
    let hf = LaneHeads {
        confidence: cf.view(),
        offset: of.view(),
        embedding: ef.view(),
        class: kf.view(),
    };
    let cfg = LaneConfig::default();
    let (mut la, mut lb) = (vec![0u16; 240], vec![0u16; 240]);
    let (mut a, mut b): (HVec<Lane<32>, 4>, HVec<Lane<32>, 4>) = (HVec::new(), HVec::new());
    let sa = decode_lanes::<16, 4, 32>(&h8, &LANE_GRID, &cfg, &mut la, &mut a).unwrap();
    let sb = decode_lanes::<16, 4, 32>(&hf, &LANE_GRID, &cfg, &mut lb, &mut b).unwrap();
    assert_eq!(a.len(), 2);
    assert_eq!(a, b);
    assert_eq!(sa, sb);
    assert_eq!(la, lb);
}

// ---------------------------------------------------------------------------------------------
// Property tests: no input makes a decoder panic, and int8 HWC equals f32 CHW of its codes.

fn special_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => -8.0f32..8.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => any::<f32>(),
    ]
}

#[derive(Debug, Clone)]
struct RawView {
    f: Option<Vec<f32>>,
    q: Vec<i8>,
    quant: Quant,
    layout: Layout,
    c: usize,
    h: usize,
    w: usize,
}

impl RawView {
    fn view(&self) -> Result<HeadView<'_>, Error> {
        let data = match &self.f {
            Some(f) => ViewData::F32(f),
            None => ViewData::I8 {
                data: &self.q,
                quant: self.quant,
            },
        };
        HeadView::new(data, self.layout, self.c, self.h, self.w)
    }
}

/// A view of `c` channels on an `h x w` grid; the data length is usually right and sometimes
/// off by one; the quantization is sometimes invalid.
fn raw_view(c: usize, h: usize, w: usize) -> impl Strategy<Value = RawView> {
    let n = c * h * w;
    let len = prop_oneof![8 => Just(n), 1 => Just(n.saturating_sub(1)), 1 => Just(n + 1)];
    (len, any::<bool>(), any::<u64>())
        .prop_flat_map(move |(len, is_f, _)| {
            (
                Just(is_f),
                prop::collection::vec(special_f32(), len..=len),
                prop::collection::vec(any::<i8>(), len..=len),
                prop_oneof![9 => 0.001f32..2.0, 1 => Just(0.0f32), 1 => Just(f32::NAN)],
                prop_oneof![9 => -128i32..=127, 1 => Just(128i32), 1 => Just(-129i32)],
                any::<bool>(),
            )
        })
        .prop_map(move |(is_f, f, q, scale, zp, hwc)| RawView {
            f: is_f.then_some(f),
            q,
            quant: Quant {
                scale,
                zero_point: zp,
            },
            layout: if hwc { Layout::Hwc } else { Layout::Chw },
            c,
            h,
            w,
        })
}

/// A parameter: mostly in `[lo, hi)`, sometimes any special value.
fn param(lo: f32, hi: f32) -> impl Strategy<Value = f32> {
    prop_oneof![8 => lo..hi, 1 => special_f32()]
}

fn dims() -> impl Strategy<Value = (usize, usize)> {
    prop_oneof![9 => (1usize..7, 1usize..7), 1 => (0usize..7, 0usize..7)]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn det_never_panics(
        (h, w) in dims(),
        c in 0usize..4,
        hm in (0usize..4, dims()).prop_flat_map(|(c, (h, w))| raw_view(c, h, w)),
        seed in any::<u64>(),
        radius in param(0.0, 5.0),
        x_min in param(-50.0, 0.0),
        cell in param(0.1, 1.0),
        thr in param(0.0, 1.0),
        max_per_task in 0usize..5,
    ) {
        // The regression views: mostly on the heatmap's grid, sometimes on (h, w).
        let (gh, gw) = if seed % 8 == 0 { (h, w) } else { (hm.h, hm.w) };
        let mk = |ch: usize, k: u64| {
            let n = ch * gh * gw;
            let v: Vec<f32> = (0..n).map(|i| {
                let s = (seed ^ k).wrapping_mul(6364136223846793005).wrapping_add(i as u64);
                match s % 17 { 0 => f32::NAN, 1 => f32::INFINITY, _ => (s >> 40) as f32 / 1e5 - 80.0 }
            }).collect();
            Chw { c: ch, h: gh, w: gw, d: v }
        };
        // The velocity view sometimes has a wrong channel count.
        let (reg, height, dim, rot, vel) = (mk(2, 1), mk(1, 2), mk(3, 3), mk(2, 4), mk(if c == 1 { 1 } else { 2 }, 5));
        if let (Ok(heatmap), Ok(reg), Ok(height), Ok(dim), Ok(rot), Ok(vel)) = (
            hm.view(),
            HeadView::f32_chw(&reg.d, 2, gh, gw),
            HeadView::f32_chw(&height.d, 1, gh, gw),
            HeadView::f32_chw(&dim.d, 3, gh, gw),
            HeadView::f32_chw(&rot.d, 2, gh, gw),
            HeadView::f32_chw(&vel.d, vel.c, gh, gw),
        ) {
            let task = DetTask { heatmap, reg, height, dim, rot, vel, first_class: (seed % 256) as u8, nms_radius: radius };
            let grid = BevGrid { x_min, y_min: 0.0, cell };
            let cfg = DetConfig { score_threshold: thr, max_per_task };
            let mut out: HVec<Box3d, 3> = HVec::new();
            if let Ok(s) = decode_boxes::<4, 3>(&[task, task], &grid, &cfg, &mut out) {
                prop_assert!(out.len() <= 3);
                prop_assert!(s.candidates >= out.len());
                for b in &out {
                    prop_assert!(b.center.iter().chain(b.size.iter()).all(|v| v.is_finite()));
                    prop_assert!((0.0..=1.0).contains(&b.score));
                }
            }
        }
    }

    #[test]
    fn map_occ_lane_never_panic(
        v in (0usize..9, dims()).prop_flat_map(|(c, (h, w))| raw_view(c, h, w)),
        mask_len in 0usize..40,
        nz in 0usize..4,
        classes in 0usize..4,
        free in any::<u8>(),
        thr in param(-2.0, 2.0),
        dist in param(0.0, 10.0),
        min_cells in 0usize..4,
    ) {
        if let Ok(view) = v.view() {
            let mut mask = vec![0u8; mask_len];
            if let Ok(s) = decode_map(&view, &mut mask) {
                prop_assert_eq!(mask_len, view.rows() * view.cols());
                for k in 0..view.channels() {
                    prop_assert_eq!(s.counts[k], mask.iter().filter(|m| *m >> k & 1 == 1).count());
                }
            }
            let cfg = OccConfig { nz, classes, free_class: free % 4 };
            let mut vox = vec![0u8; mask_len * nz.max(1)];
            if let Ok(s) = decode_occ(&view, &cfg, &mut vox) {
                prop_assert!(vox.iter().all(|&k| usize::from(k) < classes));
                prop_assert_eq!(s.occupied, vox.iter().filter(|&&k| k != cfg.free_class).count());
            }
            // Lanes: the same view as every head output (channel checks reject most).
            let heads = LaneHeads { confidence: view, offset: view, embedding: view, class: view };
            let mut labels = vec![0u16; mask_len];
            let mut lanes: HVec<Lane<3>, 2> = HVec::new();
            let lcfg = LaneConfig { confidence_threshold: thr, cluster_distance: dist, min_cells };
            let _ = decode_lanes::<3, 2, 3>(&heads, &LANE_GRID, &lcfg, &mut labels, &mut lanes);
        }
    }

    #[test]
    fn lanes_never_panic_on_valid_shapes(
        h in 1usize..9, w in 1usize..9, k in 1usize..4, seed in any::<u64>(), min_cells in 0usize..4,
    ) {
        let n = h * w;
        let gen = |ch: usize, salt: u64| -> Vec<f32> {
            (0..ch * n).map(|i| {
                let s = (seed ^ salt).wrapping_mul(2862933555777941757).wrapping_add(i as u64 * 3037000493);
                match (s >> 20) % 23 { 0 => f32::NAN, 1 => f32::NEG_INFINITY, r => r as f32 - 11.0 }
            }).collect()
        };
        let (c, o, e, cl) = (gen(1, 1), gen(1, 2), gen(2, 3), gen(k, 4));
        let heads = LaneHeads {
            confidence: HeadView::f32_chw(&c, 1, h, w).unwrap(),
            offset: HeadView::f32_chw(&o, 1, h, w).unwrap(),
            embedding: HeadView::f32_chw(&e, 2, h, w).unwrap(),
            class: HeadView::f32_chw(&cl, k, h, w).unwrap(),
        };
        let cfg = LaneConfig { min_cells, ..LaneConfig::default() };
        let mut labels = vec![0u16; n];
        let mut lanes: HVec<Lane<4>, 3> = HVec::new();
        let s = decode_lanes::<4, 3, 4>(&heads, &LANE_GRID, &cfg, &mut labels, &mut lanes).unwrap();
        prop_assert!(s.clusters <= 4);
        prop_assert_eq!(lanes.iter().map(|l| l.cells).sum::<usize>(),
            labels.iter().filter(|&&l| l != 0).count());
        for l in &lanes {
            prop_assert!(usize::from(l.class) < k);
            prop_assert!(l.points.windows(2).all(|p| p[0][0] < p[1][0]), "columns increase");
        }
    }

    #[test]
    fn int8_hwc_equals_f32_chw_for_map_and_occ(
        (h, w) in (1usize..6, 1usize..6),
        codes in prop::collection::vec(any::<i8>(), 6 * 36..=6 * 36),
        scale in 0.001f32..1.0,
        zp in -128i32..=127,
    ) {
        let c = 6;
        let quant = Quant { scale, zero_point: zp };
        let q = &codes[..c * h * w];
        let mut f = vec![0.0f32; c * h * w];
        for r in 0..h { for x in 0..w { for ch in 0..c {
            f[(ch * h + r) * w + x] = quant.dequantize(q[(r * w + x) * c + ch]);
        }}}
        let vi = HeadView::i8_hwc(q, quant, c, h, w).unwrap();
        let vf = HeadView::f32_chw(&f, c, h, w).unwrap();
        let (mut mi, mut mf) = (vec![0u8; h * w], vec![0u8; h * w]);
        prop_assert_eq!(decode_map(&vi, &mut mi).unwrap(), decode_map(&vf, &mut mf).unwrap());
        prop_assert_eq!(&mi, &mf);
        let cfg = OccConfig { nz: 2, classes: 3, free_class: 2 };
        let (mut oi, mut of) = (vec![0u8; h * w * 2], vec![0u8; h * w * 2]);
        prop_assert_eq!(decode_occ(&vi, &cfg, &mut oi).unwrap(), decode_occ(&vf, &cfg, &mut of).unwrap());
        prop_assert_eq!(&oi, &of);
    }
}

#[test]
fn score_threshold_is_exactly_score_greater_than_t() {
    // Isolated peaks (even columns; odd ones -inf) with logits sweeping the region of several
    // thresholds: the candidates are exactly those whose decoder score passes, so the logit
    // pre-filter never changes the result.
    let n = 2400usize;
    for t in [0.1f32, 0.01, 0.3, 0.5, 0.7, 0.0] {
        let centre = if t > 0.0 { (t / (1.0 - t)).ln() } else { -6.0 };
        let mut f = DetFixture::new(1, 1, 2 * n);
        let logits: Vec<f32> = (0..n).map(|i| centre - 1.5 + i as f32 * 1e-3).collect();
        for (i, &l) in logits.iter().enumerate() {
            f.heat.set(0, 0, 2 * i, l);
            f.heat.set(0, 0, 2 * i + 1, f32::NEG_INFINITY);
        }
        let want = logits
            .iter()
            .filter(|&&l| quadbev_core::decode::math::sigmoid(l) > t)
            .count();
        let cfg = DetConfig {
            score_threshold: t,
            max_per_task: usize::MAX,
        };
        let mut out: HVec<Box3d, 1> = HVec::new();
        let s = decode_boxes::<1, 1>(&[f.task(0, 0.0)], &GRID, &cfg, &mut out).unwrap();
        assert_eq!(s.candidates, want, "threshold {t}");
        if t > 0.0 {
            assert!(want > 100 && want < n, "the sweep straddles {t}: {want}");
        } else {
            assert_eq!(want, n);
        }
    }
}
