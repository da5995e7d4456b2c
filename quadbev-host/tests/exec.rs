//! The INT8 executor end to end on a hand-made graph built with `GraphBuilder`: results equal
//! running the reference kernels directly step by step; dispatch equals reference; head mask;
//! temporal history; arena checks; every validated corruption is an error; a proptest that
//! mutates payload bytes never panics; determinism; the blob path.

mod common;
use common::graph::blob_of;

use proptest::prelude::*;
use quadbev_core::bev::{BevPoolParams, PoolShape};
use quadbev_core::exec::blob::LoadBuffers;
use quadbev_core::exec::graph::{Elem, Head, GRAPH_HEADER_LEN, OP_RECORD_LEN};
use quadbev_core::exec::op::{ArgmaxOp, ConvOp, OpParams, PARAMS_OFFSET};
use quadbev_core::exec::{
    Engine, ExecPath, HeadMask, Input, Model, ModelStorage, Sections, TensorEntry,
};
use quadbev_core::fixed_point::{QuantizedMultiplier, Rounding};
use quadbev_core::kernels::add::AddParams;
use quadbev_core::kernels::axis::AxisLayout;
use quadbev_core::kernels::concat::{concat_channels, ConcatInput, ConcatRequant};
use quadbev_core::kernels::conv::{conv2d_reference, Conv2dParams, Padding};
use quadbev_core::kernels::pool::{avg_pool, max_pool, PoolParams};
use quadbev_core::kernels::resample::{resample_bilinear, GridCoord, ResampleParams};
use quadbev_core::kernels::softmax::{softmax, SoftmaxParams};
use quadbev_core::kernels::transpose_conv::{transpose_conv2d_reference, TransposeConv2dParams};
use quadbev_core::kernels::upsample::upsample_bilinear;
use quadbev_core::kernels::{argmax::argmax_u8, lut::apply_lut, Clamp, Nhwc, Requant};
use quadbev_core::model::{Blob, LoadOptions};
use quadbev_core::Error;
use quadbev_host::bev::CoreTables;
use quadbev_host::blob::graph_writer::{GraphBuilder, GraphPayloads, GridSource, TensorSpec};
use quadbev_host::blob::AlignedBlob;
use quadbev_rng::XorShift64;

/// Test data: xorshift64 (13, 7, 17).
type Rng = XorShift64;

fn q(t: &TensorSpec) -> (f64, i32) {
    (t.scale as f64, t.zero_point)
}

/// Conv weights, bias and multipliers for `x -> y` with `oc` output channels and depth `d`.
fn conv_data(
    r: &mut Rng,
    xs: f64,
    ys: f64,
    oc: usize,
    d: usize,
) -> (Vec<i8>, Vec<i32>, Vec<QuantizedMultiplier>) {
    let w: Vec<i8> = (0..oc * d).map(|_| r.weight_i8()).collect();
    let b: Vec<i32> = (0..oc)
        .map(|_| (r.next_u64() % 2001) as i32 - 1000)
        .collect();
    let m = (0..oc)
        .map(|_| {
            let sw = r.range_f64(0.002, 0.01);
            QuantizedMultiplier::from_real(xs * sw / ys).unwrap()
        })
        .collect();
    (w, b, m)
}

/// Tensor ids of the hand-made graph.
#[derive(Clone, Copy, Debug)]
struct Ids {
    img: usize,
    grid: usize,
    hist: usize,
    c1: usize,
    c2: usize,
    a: usize,
    l: usize,
    p: usize,
    cat: usize,
    r: usize,
    d1: usize,
    d2: usize,
    m1: usize,
    m2: usize,
    m3: usize,
    o1: usize,
    lane1: usize,
    lane2: usize,
}

/// Weights, bias, multipliers and clamp of one convolution.
type ConvData = (Vec<i8>, Vec<i32>, Vec<QuantizedMultiplier>, Clamp);

struct Net {
    b: GraphBuilder,
    ids: Ids,
    // Op parameters the step-by-step reference needs.
    c1p: Conv2dParams,
    c2p: Conv2dParams,
    dp: Conv2dParams,
    mp: Conv2dParams,
    tp: TransposeConv2dParams,
    add: AddParams,
    lut: [i8; 256],
    maxp: PoolParams,
    avgp: PoolParams,
    cat_rq: [ConcatRequant; 2],
    warp: ResampleParams,
    mapr: ResampleParams,
    map_grid: Vec<[i32; 2]>,
    sm: SoftmaxParams,
    convs: Vec<ConvData>, // c1, c2, det, map, lane
}

const RELU: fn(i32) -> Clamp = |zp| Clamp {
    min: zp as i8,
    max: 127,
};

fn build(seed: u64) -> Net {
    let mut r = Rng::new(seed | 1);
    let mut b = GraphBuilder::new();
    let sp = |s: f64| s as f32;
    let img = b.tensor(Nhwc::new(1, 6, 6, 3), sp(0.05), -3);
    let grid = b.tensor_spec(TensorSpec {
        shape: Nhwc::new(1, 3, 3, 2),
        elem: Elem::I32,
        scale: 1.0,
        zero_point: 0,
        persistent: false,
        external: false,
    });
    let hist = b.history(Nhwc::new(1, 3, 3, 8), 1.0 / 256.0, -128);
    b.input(img).input(grid);
    let c1 = b.tensor(Nhwc::new(1, 6, 6, 8), sp(0.1), 2);
    let c2 = b.tensor(Nhwc::new(1, 6, 6, 8), sp(0.08), -1);
    let a = b.tensor(Nhwc::new(1, 6, 6, 8), sp(0.15), 0);
    let l = b.tensor(Nhwc::new(1, 6, 6, 8), 1.0 / 256.0, -128);
    let p = b.tensor(Nhwc::new(1, 3, 3, 8), 1.0 / 256.0, -128);
    let cat = b.tensor(Nhwc::new(1, 3, 3, 16), 1.0 / 200.0, -100);
    let rr = b.tensor(Nhwc::new(1, 3, 3, 16), 1.0 / 180.0, -90);
    let d1 = b.tensor(Nhwc::new(1, 3, 3, 6), sp(0.07), 5);
    let d2 = b.tensor(Nhwc::new(1, 3, 3, 6), 1.0 / 256.0, -128);
    let m1 = b.tensor(Nhwc::new(1, 5, 5, 16), 1.0 / 170.0, -80);
    let m2 = b.tensor(Nhwc::new(1, 5, 5, 4), sp(0.06), 3);
    let m3 = b.tensor(Nhwc::new(1, 10, 10, 4), sp(0.06), 3);
    let o1 = b.tensor_spec(TensorSpec {
        shape: Nhwc::new(1, 3, 3, 1),
        elem: Elem::U8,
        scale: 1.0,
        zero_point: 0,
        persistent: false,
        external: false,
    });
    let lane1 = b.tensor(Nhwc::new(1, 6, 6, 4), sp(0.09), -7);
    let lane2 = b.tensor(Nhwc::new(1, 6, 6, 4), sp(0.09), -7);
    let ids = Ids {
        img,
        grid,
        hist,
        c1,
        c2,
        a,
        l,
        p,
        cat,
        r: rr,
        d1,
        d2,
        m1,
        m2,
        m3,
        o1,
        lane1,
        lane2,
    };
    let t = b.tensors.clone();
    let mut convs = Vec::new();
    // Shared: conv 3x3 (ReLU) -> conv 1x1 -> add (skip) -> lut -> maxpool -> concat with the
    // history -> resample (warp grid input).
    let c1p = Conv2dParams {
        padding: Padding::same(1),
        input_zero_point: t[img].zero_point,
        ..Conv2dParams::square(3)
    };
    let (w, bi, m) = conv_data(&mut r, 0.05, 0.1, 8, 27);
    b.conv2d(Head::Shared, img, c1, &c1p, &w, Some(&bi), &m, RELU(2));
    convs.push((w, bi, m, RELU(2)));
    let c2p = Conv2dParams {
        input_zero_point: t[c1].zero_point,
        ..Conv2dParams::square(1)
    };
    let (w, bi, m) = conv_data(&mut r, 0.1, 0.08, 8, 8);
    b.conv2d(Head::Shared, c1, c2, &c2p, &w, Some(&bi), &m, Clamp::NONE);
    convs.push((w, bi, m, Clamp::NONE));
    let add = AddParams::from_scales(q(&t[c1]), q(&t[c2]), q(&t[a]), Clamp::NONE).unwrap();
    b.add(Head::Shared, c1, c2, a, &add);
    let mut lut = [0i8; 256];
    for (i, e) in lut.iter_mut().enumerate() {
        let x = (i as f64 - 128.0) * 0.15;
        let y = 1.0 / (1.0 + (-x).exp());
        *e = ((y * 256.0).round() - 128.0).clamp(-128.0, 127.0) as i8;
    }
    b.lut(Head::Shared, a, l, &lut);
    let maxp = PoolParams::square(2, 2, 0);
    b.pool(Head::Shared, l, p, &maxp, false);
    let cat_rq = [
        ConcatRequant::from_scales(q(&t[p]), q(&t[cat])).unwrap(),
        ConcatRequant::from_scales(q(&t[hist]), q(&t[cat])).unwrap(),
    ];
    b.concat(Head::Shared, &[p, hist], cat, &cat_rq);
    let warp = ResampleParams::from_scales(q(&t[cat]), q(&t[rr]), true).unwrap();
    b.resample(Head::Shared, cat, GridSource::Tensor(grid), rr, &warp);
    b.carry(hist, p);
    // Det: conv 3x3 -> softmax.
    let dp = Conv2dParams {
        padding: Padding::same(1),
        input_zero_point: t[rr].zero_point,
        ..Conv2dParams::square(3)
    };
    let (w, bi, m) = conv_data(&mut r, 1.0 / 180.0, 0.07, 6, 9 * 16);
    b.conv2d(Head::Det, rr, d1, &dp, &w, Some(&bi), &m, Clamp::NONE);
    convs.push((w, bi, m, Clamp::NONE));
    let sm = SoftmaxParams::from_scale(0.07, 1.0).unwrap();
    b.softmax(Head::Det, d1, d2, &sm);
    // Map: static resample to 5x5 -> conv 1x1 (no bias) -> bilinear x2.
    let mapr = ResampleParams::from_scales(q(&t[rr]), q(&t[m1]), true).unwrap();
    let map_grid: Vec<[i32; 2]> = (0..25)
        .map(|k| {
            let (y, x) = ((k / 5) as f64, (k % 5) as f64);
            let g = |v: f64| (GridCoord::from_num(v)).to_bits();
            [g(-0.9 + 0.43 * x), g(-1.1 + 0.5 * y)]
        })
        .collect();
    b.resample(Head::Map, rr, GridSource::Static(&map_grid), m1, &mapr);
    let mp = Conv2dParams {
        input_zero_point: t[m1].zero_point,
        ..Conv2dParams::square(1)
    };
    let (w, _, m) = conv_data(&mut r, 1.0 / 170.0, 0.06, 4, 16);
    b.conv2d(Head::Map, m1, m2, &mp, &w, None, &m, RELU(3));
    convs.push((w, Vec::new(), m, RELU(3)));
    b.upsample(Head::Map, m2, m3, (2, 2), true, false);
    // Occ: argmax.
    b.argmax(Head::Occ, rr, o1);
    // Lane: transpose conv x2 -> avg pool 3x3.
    let tp = TransposeConv2dParams {
        input_zero_point: t[rr].zero_point,
        ..TransposeConv2dParams::new(2, 2)
    };
    let (w, bi, m) = conv_data(&mut r, 1.0 / 180.0, 0.09, 4, 4 * 16);
    b.transpose_conv2d(Head::Lane, rr, lane1, &tp, &w, Some(&bi), &m, Clamp::NONE);
    convs.push((w, bi, m, Clamp::NONE));
    let avgp = PoolParams::square(3, 1, 1);
    b.pool(Head::Lane, lane1, lane2, &avgp, true);
    b.output(d2).output(m3).output(o1).output(lane2);
    Net {
        b,
        ids,
        c1p,
        c2p,
        dp,
        mp,
        tp,
        add,
        lut,
        maxp,
        avgp,
        cat_rq,
        warp,
        mapr,
        map_grid,
        sm,
        convs,
    }
}

/// Frame `k`'s inputs: an image and a warp grid close to the identity.
fn frame_inputs(seed: u64, k: u64) -> (Vec<i8>, Vec<i32>) {
    let mut r = Rng::new((seed ^ (k * 0x9E37_79B9)) | 1);
    let img: Vec<i8> = (0..6 * 6 * 3).map(|_| r.code_i8()).collect();
    let mut grid = Vec::new();
    for y in 0..3 {
        for x in 0..3 {
            let g = |v: f64| GridCoord::from_num(v).to_bits();
            grid.push(g(-1.0 + x as f64 + r.range_f64(-0.3, 0.3)));
            grid.push(g(-1.0 + y as f64 + r.range_f64(-0.3, 0.3)));
        }
    }
    (img, grid)
}

fn rq<'m>(m: &'m [QuantizedMultiplier], zp: i32, clamp: Clamp) -> Requant<'m> {
    Requant {
        multipliers: m,
        output_zero_point: zp,
        clamp,
        rounding: Rounding::Double,
    }
}

/// Every tensor of one frame, computed by calling the reference kernels directly.
fn golden(net: &Net, img: &[i8], grid: &[i32], hist: &[i8]) -> Vec<Vec<i8>> {
    let t = &net.b.tensors;
    let id = net.ids;
    let mut v: Vec<Vec<i8>> = t.iter().map(|s| vec![0i8; s.bytes()]).collect();
    v[id.img] = img.to_vec();
    v[id.hist] = hist.to_vec();
    v[id.grid] = grid
        .iter()
        .flat_map(|g| g.to_le_bytes().map(|b| b as i8))
        .collect();
    let sh = |i: usize| t[i].shape;
    let zp = |i: usize| t[i].zero_point;
    let conv = |v: &mut Vec<Vec<i8>>, k: usize, p: &Conv2dParams, x: usize, y: usize| {
        let (w, b, m, c) = &net.convs[k];
        let bias = if b.is_empty() { None } else { Some(&b[..]) };
        let mut out = vec![0i8; t[y].bytes()];
        conv2d_reference(p, sh(x), &v[x], w, bias, &rq(m, zp(y), *c), sh(y), &mut out).unwrap();
        v[y] = out;
    };
    conv(&mut v, 0, &net.c1p, id.img, id.c1);
    conv(&mut v, 1, &net.c2p, id.c1, id.c2);
    let mut out = vec![0i8; t[id.a].bytes()];
    quadbev_core::kernels::add::add(&v[id.c1], &v[id.c2], &net.add, &mut out).unwrap();
    v[id.a] = out;
    let mut out = vec![0i8; t[id.l].bytes()];
    apply_lut(&v[id.a], &net.lut, &mut out).unwrap();
    v[id.l] = out;
    let mut out = vec![0i8; t[id.p].bytes()];
    max_pool(&v[id.l], sh(id.l), &net.maxp, &mut out).unwrap();
    v[id.p] = out;
    let mut out = vec![0i8; t[id.cat].bytes()];
    let parts = [
        ConcatInput {
            data: &v[id.p],
            axis_len: 8,
            requant: net.cat_rq[0],
        },
        ConcatInput {
            data: &v[id.hist],
            axis_len: 8,
            requant: net.cat_rq[1],
        },
    ];
    concat_channels(&parts, 9, zp(id.cat), Rounding::Double, &mut out).unwrap();
    v[id.cat] = out;
    let g: Vec<[GridCoord; 2]> = grid
        .chunks(2)
        .map(|c| [GridCoord::from_bits(c[0]), GridCoord::from_bits(c[1])])
        .collect();
    let mut out = vec![0i8; t[id.r].bytes()];
    resample_bilinear(&v[id.cat], sh(id.cat), &g, 3, 3, &net.warp, &mut out).unwrap();
    v[id.r] = out;
    conv(&mut v, 2, &net.dp, id.r, id.d1);
    let mut out = vec![0i8; t[id.d2].bytes()];
    softmax(
        &v[id.d1],
        AxisLayout::nhwc_channels(sh(id.d1)).unwrap(),
        &net.sm,
        &mut out,
    )
    .unwrap();
    v[id.d2] = out;
    let g: Vec<[GridCoord; 2]> = net
        .map_grid
        .iter()
        .map(|c| [GridCoord::from_bits(c[0]), GridCoord::from_bits(c[1])])
        .collect();
    let mut out = vec![0i8; t[id.m1].bytes()];
    resample_bilinear(&v[id.r], sh(id.r), &g, 5, 5, &net.mapr, &mut out).unwrap();
    v[id.m1] = out;
    conv(&mut v, 3, &net.mp, id.m1, id.m2);
    let mut out = vec![0i8; t[id.m3].bytes()];
    upsample_bilinear(&v[id.m2], sh(id.m2), 2, 2, false, &mut out).unwrap();
    v[id.m3] = out;
    let mut cls = vec![0u8; 9];
    argmax_u8(&v[id.r], AxisLayout::new(9, 16, 1), &mut cls).unwrap();
    v[id.o1] = cls.iter().map(|&c| c as i8).collect();
    let (w, b, m, c) = &net.convs[4];
    let mut out = vec![0i8; t[id.lane1].bytes()];
    transpose_conv2d_reference(
        &net.tp,
        sh(id.r),
        &v[id.r],
        w,
        Some(b),
        &rq(m, zp(id.lane1), *c),
        sh(id.lane1),
        &mut out,
    )
    .unwrap();
    v[id.lane1] = out;
    let mut out = vec![0i8; t[id.lane2].bytes()];
    avg_pool(&v[id.lane1], sh(id.lane1), &net.avgp, &mut out).unwrap();
    v[id.lane2] = out;
    v
}

/// Owned section bytes and load storage a [`Model`] borrows.
struct Owned {
    p: GraphPayloads,
    quant: Vec<u8>,
    resample: Vec<u8>,
    tensors: Vec<TensorEntry>,
    order: Vec<u16>,
}

impl Owned {
    fn new(p: GraphPayloads) -> Self {
        // Storage for up to the format's limit, so that corrupted counts reach the parser.
        let n = quadbev_core::exec::graph::MAX_TENSORS;
        Self {
            quant: p.quant_bytes(),
            resample: p.resample_bytes(),
            p,
            tensors: vec![TensorEntry::EMPTY; n],
            order: vec![0; n],
        }
    }

    /// The model of these payloads ([`Model::parse`]).
    fn model(&mut self) -> quadbev_core::Result<Model<'_>> {
        let s = Sections {
            graph: &self.p.graph,
            tensors: &self.p.tensors,
            weights: &self.p.weights,
            biases: &self.p.biases,
            quant: &self.quant,
            luts: &self.p.luts,
            resample: &self.resample,
            bev_tables: &self.p.bev_tables,
        };
        let storage = ModelStorage {
            tensors: &mut self.tensors,
            order: &mut self.order,
        };
        Model::parse(s, storage)
    }
}

/// The typed parameters of conv op `k` of `b`.
fn conv_of(b: &mut GraphBuilder, k: usize) -> &mut ConvOp {
    match &mut b.ops[k].params {
        OpParams::Conv2d(c) => c,
        other => panic!("op {k} is {other:?}, not a conv"),
    }
}

/// Rewrites parameter slot `slot` of op `op` in the encoded Graph payload (corruptions the
/// typed parameters cannot express: negative sizes, unused slots, bad flags).
fn patch_param(
    b: &GraphBuilder,
    p: &mut GraphPayloads,
    op: usize,
    slot: usize,
    f: impl Fn(i32) -> i32,
) {
    let ops = GRAPH_HEADER_LEN + 4 * (b.inputs.len() + b.outputs.len()) + 8 * b.carries.len();
    let at = ops + op * OP_RECORD_LEN + PARAMS_OFFSET + 4 * slot;
    let v = i32::from_le_bytes(p.graph[at..at + 4].try_into().unwrap());
    p.graph[at..at + 4].copy_from_slice(&f(v).to_le_bytes());
}

/// Planned payloads (memory-plan reuses buffers).
fn planned(net: &Net) -> Owned {
    Owned::new(net.b.build().unwrap().0)
}

/// Payloads with every tensor in its own bytes (no reuse: every tensor readable after a run).
fn keep_all(net: &Net) -> Owned {
    let mut offsets = Vec::new();
    let mut end = 0usize;
    for t in &net.b.tensors {
        offsets.push(end);
        end += t.bytes().div_ceil(16) * 16;
    }
    Owned::new(net.b.payloads(&offsets, end).unwrap())
}

/// An aligned arena and a scratch for `model`.
struct Buffers {
    arena: Vec<i8>,
    start: usize,
    len: usize,
    scratch: Vec<i16>,
}

impl Buffers {
    fn new(model: &Model<'_>) -> Self {
        let len = model.arena_bytes();
        let arena = vec![0x55u8 as i8; len + 64];
        let start = arena.as_ptr().align_offset(64);
        Self {
            arena,
            start,
            len,
            scratch: vec![0; model.scratch_i16()],
        }
    }
    fn engine<'m, 's>(&'s mut self, model: Model<'m>) -> Engine<'m, 's> {
        let a = &mut self.arena[self.start..self.start + self.len];
        Engine::new(model, a, &mut self.scratch).unwrap()
    }
}

fn run(e: &mut Engine<'_, '_>, seed: u64, k: u64, mask: HeadMask) {
    let (img, grid) = frame_inputs(seed, k);
    e.run_frame(&[Input::I8(&img), Input::I32(&grid)], mask)
        .unwrap();
}

#[test]
fn every_tensor_equals_the_kernels_step_by_step_over_frames() {
    for seed in [1u64, 7, 99] {
        let net = build(seed);
        let mut owned = keep_all(&net);
        let model = owned.model().unwrap();
        for path in [ExecPath::Reference, ExecPath::Dispatch] {
            let mut buf = Buffers::new(&model);
            let mut e = buf.engine(model);
            e.set_path(path);
            let mut hist = vec![-128i8; 72]; // zero point: real 0 (first-frames rule)
            assert_eq!(e.tensor(net.ids.hist).unwrap(), &hist[..]);
            for k in 0..4 {
                let (img, grid) = frame_inputs(seed, k);
                let want = golden(&net, &img, &grid, &hist);
                run(&mut e, seed, k, HeadMask::ALL);
                for (i, w) in want.iter().enumerate() {
                    if i == net.ids.hist {
                        continue;
                    }
                    assert_eq!(
                        e.tensor(i).unwrap(),
                        &w[..],
                        "seed {seed} {path:?} frame {k} t{i}"
                    );
                }
                // The carry: the history now holds this frame's pooled map.
                hist = want[net.ids.p].clone();
                assert_eq!(e.tensor(net.ids.hist).unwrap(), &hist[..]);
            }
            assert_eq!(e.frames(), 4);
        }
    }
}

#[test]
fn planned_arena_gives_the_same_head_outputs_and_is_smaller() {
    let net = build(3);
    let (p, plan) = net.b.build().unwrap();
    let naive: usize = net.b.tensors.iter().map(|t| t.bytes()).sum();
    assert!(plan.arena_bytes < naive, "{} vs {naive}", plan.arena_bytes);
    assert!(plan.arena_bytes >= plan.lower_bound);
    let mut owned = Owned::new(p);
    let model = owned.model().unwrap();
    assert_eq!(model.arena_bytes(), plan.arena_bytes);
    let mut buf = Buffers::new(&model);
    let mut e = buf.engine(model);
    let mut hist = vec![-128i8; 72];
    for k in 0..3 {
        let (img, grid) = frame_inputs(3, k);
        let want = golden(&net, &img, &grid, &hist);
        run(&mut e, 3, k, HeadMask::ALL);
        for &o in &net.b.outputs {
            assert_eq!(e.tensor(o).unwrap(), &want[o][..], "frame {k} output t{o}");
        }
        hist = want[net.ids.p].clone();
    }
}

/// Runs 3 frames of `net` laid out at `offsets` in an arena of `end` bytes on both kernel
/// paths: every head output must be the golden one.
fn assert_golden_at(net: &Net, seed: u64, offsets: &[usize], end: usize, what: &str) {
    for path in [ExecPath::Dispatch, ExecPath::Reference] {
        let mut owned = Owned::new(net.b.payloads(offsets, end).unwrap());
        let model = owned.model().unwrap();
        let mut buf = Buffers::new(&model);
        let mut e = buf.engine(model);
        e.set_path(path);
        let mut hist = vec![-128i8; 72];
        for k in 0..3 {
            let (img, grid) = frame_inputs(seed, k);
            let want = golden(net, &img, &grid, &hist);
            run(&mut e, seed, k, HeadMask::ALL);
            for &o in &net.b.outputs {
                assert_eq!(
                    e.tensor(o).unwrap(),
                    &want[o][..],
                    "{what}: {path:?} frame {k} t{o}"
                );
            }
            hist = want[net.ids.p].clone();
        }
    }
}

/// A LUT and an add may write their output over an input's very bytes when they are its
/// last reader (`Op::may_overwrite`): the keep-all layout with the add's output moved onto
/// its input 1 (`c1`), onto its input 2 (`c2`, run as the exchanged add), and the LUT's
/// output onto its input (`a`, alone and after the add in place) loads and gives the golden
/// head outputs, frame after frame, on both kernel paths. A partial overlap, and an in-place
/// output over a tensor a later op still reads, are refused at load.
#[test]
fn in_place_luts_and_adds_give_the_same_outputs() {
    let seed = 5;
    let net = build(seed);
    let mut offsets = Vec::new();
    let mut end = 0usize;
    for t in &net.b.tensors {
        offsets.push(end);
        end += t.bytes().div_ceil(16) * 16;
    }
    let id = &net.ids;
    let refused = |o: &[usize], what: &str| {
        let e = Owned::new(net.b.payloads(o, end).unwrap()).model().err();
        assert!(
            matches!(e, Some(Error::Op { .. })),
            "{what}: loaded or wrong error: {e:?}"
        );
    };
    let mut partly = offsets.clone();
    partly[id.a] = offsets[id.c2] + 16; // the add's output half over c2
    refused(&partly, "add output partly over its input");
    let mut early = offsets.clone();
    early[id.c2] = offsets[id.c1]; // conv c1 -> c2 over c1, which the add reads later
    refused(&early, "conv output over an input read later");
    let mut lut_over_grid = offsets.clone();
    lut_over_grid[id.l] = offsets[id.grid]; // the resample reads the grid later
    refused(&lut_over_grid, "lut output over a tensor read later");

    for (what, moves) in [
        ("lut over its input", vec![(id.l, id.a)]),
        ("add over input 1", vec![(id.a, id.c1)]),
        ("add over input 2", vec![(id.a, id.c2)]),
        (
            "add over input 2, then lut",
            vec![(id.a, id.c2), (id.l, id.c2)],
        ),
    ] {
        let mut o = offsets.clone();
        for (t, onto) in moves {
            o[t] = offsets[onto];
        }
        assert_golden_at(&net, seed, &o, end, what);
    }
}

/// An add of a tensor to itself in place (`y = x + x` over `x`'s bytes: the core stages the
/// elements through the stack) gives the out-of-place add's bytes on both paths and at 1-3
/// workers with every op split; the blob writer offers such a pair to the planner.
#[test]
fn an_add_of_a_tensor_to_itself_in_place_equals_the_out_of_place_add() {
    use quadbev_core::exec::threads::Workers;
    let mut r = Rng::new(77);
    let mut b = GraphBuilder::new();
    let shape = Nhwc::new(1, 20, 31, 5); // 3,100 elements: 12 stack tiles and a partial one
    let img = b.tensor(shape, 0.05, -3);
    let x = b.tensor(shape, 1.0 / 256.0, -128);
    let y = b.tensor(shape, 1.0 / 128.0, -128);
    b.input(img);
    let mut lut = [0i8; 256];
    for e in lut.iter_mut() {
        *e = r.weight_i8();
    }
    b.lut(Head::Shared, img, x, &lut);
    let t = b.tensors.clone();
    let add = AddParams::from_scales(q(&t[x]), q(&t[x]), q(&t[y]), Clamp::NONE).unwrap();
    b.add(Head::Shared, x, x, y, &add);
    b.output(y);
    let offered = b.problem_tensors();
    assert_eq!(offered[y].in_place_of, Some(x));

    let n = shape.len().unwrap();
    let pixels: Vec<i8> = (0..n).map(|_| r.weight_i8()).collect();
    let mut xs = vec![0i8; n];
    apply_lut(&pixels, &lut, &mut xs).unwrap();
    let mut want = vec![0i8; n];
    quadbev_core::kernels::add::add(&xs, &xs, &add, &mut want).unwrap();

    let sizes: Vec<usize> = b
        .tensors
        .iter()
        .map(|t| t.bytes().div_ceil(16) * 16)
        .collect();
    let apart = vec![0, sizes[0], sizes[0] + sizes[1]];
    let over = vec![0, sizes[0], sizes[0]];
    for (offsets, end) in [(apart, sizes.iter().sum()), (over, sizes[0] + sizes[1])] {
        let mut owned = Owned::new(b.payloads(&offsets, end).unwrap());
        let model = owned.model().unwrap();
        for threads in [None, Some(1), Some(2), Some(3)] {
            for path in [ExecPath::Dispatch, ExecPath::Reference] {
                let mut buf = Buffers::new(&model);
                let n = threads.unwrap_or(1);
                let mut ws = vec![0i16; Workers::scratch_i16(&model, n).unwrap()];
                let mut workers = Workers::new(&model, n, &mut ws).unwrap();
                workers.set_min_part_work(0);
                let mut e = buf.engine(model);
                e.set_path(path);
                let inputs = [Input::I8(&pixels)];
                match threads {
                    None => e.run_frame(&inputs, HeadMask::ALL),
                    Some(_) => {
                        e.run_frame_threaded(&mut workers, &inputs, HeadMask::ALL, &mut |_| {})
                    }
                }
                .unwrap();
                assert_eq!(
                    e.tensor(y).unwrap(),
                    &want[..],
                    "offsets {offsets:?} {threads:?} {path:?}"
                );
            }
        }
    }
}

#[test]
fn dispatch_equals_reference_bit_for_bit() {
    for seed in 10..16u64 {
        let net = build(seed);
        let mut owned = keep_all(&net);
        let model = owned.model().unwrap();
        let (mut b1, mut b2) = (Buffers::new(&model), Buffers::new(&model));
        let mut r = b1.engine(model);
        r.set_path(ExecPath::Reference);
        let mut d = b2.engine(model);
        for k in 0..3 {
            run(&mut r, seed, k, HeadMask::ALL);
            run(&mut d, seed, k, HeadMask::ALL);
            assert_eq!(r.arena(), d.arena(), "seed {seed} frame {k}");
        }
    }
}

#[test]
fn head_mask_skips_exactly_the_masked_heads() {
    let net = build(5);
    let mut owned = keep_all(&net);
    let model = owned.model().unwrap();
    let heads = [
        (HeadMask::DET, Head::Det),
        (HeadMask::MAP, Head::Map),
        (HeadMask::LANE, Head::Lane),
        (HeadMask::OCC, Head::Occ),
    ];
    for mask_bits in 0u8..16 {
        let mask = HeadMask::from_bits(mask_bits);
        let mut buf = Buffers::new(&model);
        let mut e = buf.engine(model);
        run(&mut e, 5, 0, HeadMask::ALL);
        let before = e.arena().to_vec();
        let (img, grid) = frame_inputs(5, 1);
        let stats = e
            .run_frame(&[Input::I8(&img), Input::I32(&grid)], mask)
            .unwrap();
        let after = e.arena().to_vec();
        let skipped: Vec<_> = net
            .b
            .ops
            .iter()
            .filter(|op| {
                heads
                    .iter()
                    .any(|&(m, h)| op.head == h && !mask.runs(h) && m.bits() != 0)
            })
            .collect();
        assert_eq!(stats.ops_skipped, skipped.len(), "mask {mask_bits}");
        assert_eq!(stats.ops_run + stats.ops_skipped, net.b.ops.len());
        // Every changed byte is in an input, the history, or the output of an op that ran;
        // every skipped op's output is untouched; every run op's output equals the golden.
        let hist = before[model.tensor(net.ids.hist).unwrap().range()].to_vec();
        let want = golden(&net, &img, &grid, &hist);
        let mut writable = vec![false; after.len()];
        for op in &net.b.ops {
            if mask.runs(op.head) {
                let t = model.tensor(op.output).unwrap();
                writable[t.range()].iter_mut().for_each(|w| *w = true);
                assert_eq!(&after[t.range()], &want[op.output][..]);
            }
        }
        for i in [net.ids.img, net.ids.grid, net.ids.hist] {
            let t = model.tensor(i).unwrap();
            writable[t.range()].iter_mut().for_each(|w| *w = true);
        }
        for (k, (b, a)) in before.iter().zip(&after).enumerate() {
            assert!(b == a || writable[k], "mask {mask_bits}: byte {k} changed");
        }
        for op in &skipped {
            let t = model.tensor(op.output).unwrap();
            assert_eq!(&after[t.range()], &before[t.range()], "mask {mask_bits}");
        }
    }
}

#[test]
fn round_robin_runs_each_head_in_turn() {
    let all: Vec<u8> = (0..8)
        .map(|k| HeadMask::round_robin(HeadMask::ALL, k).bits())
        .collect();
    assert_eq!(all, vec![1, 2, 4, 8, 1, 2, 4, 8]);
    let two = HeadMask::DET.union(HeadMask::OCC);
    let v: Vec<u8> = (0..4)
        .map(|k| HeadMask::round_robin(two, k).bits())
        .collect();
    assert_eq!(v, vec![1, 8, 1, 8]);
    assert_eq!(HeadMask::round_robin(HeadMask::NONE, 3), HeadMask::NONE);
    assert!(HeadMask::NONE.runs(Head::Shared));
    assert!(!HeadMask::NONE.runs(Head::Det));
}

#[test]
fn history_resets_to_the_zero_point_and_is_deterministic() {
    let net = build(8);
    let mut owned = planned(&net);
    let model = owned.model().unwrap();
    let outputs = |e: &Engine<'_, '_>| -> Vec<Vec<i8>> {
        net.b
            .outputs
            .iter()
            .map(|&o| e.tensor(o).unwrap().to_vec())
            .collect()
    };
    let mut b1 = Buffers::new(&model);
    let mut e = b1.engine(model);
    let mut first = Vec::new();
    for k in 0..3 {
        run(&mut e, 8, k, HeadMask::ALL);
        first.push(outputs(&e));
    }
    // Frame 1 differs from the same inputs on a fresh history (the history matters).
    e.reset().unwrap();
    assert_eq!(e.frames(), 0);
    assert!(e.tensor(net.ids.hist).unwrap().iter().all(|&v| v == -128));
    run(&mut e, 8, 1, HeadMask::ALL);
    let fresh1 = outputs(&e);
    assert_ne!(fresh1, first[1], "history has no effect on the outputs");
    // Same sequence again after reset and on a second engine: identical.
    for engine_no in 0..2 {
        let mut b2 = Buffers::new(&model);
        let mut e2 = b2.engine(model);
        if engine_no == 1 {
            run(&mut e2, 8, 9, HeadMask::ALL);
            e2.reset().unwrap();
        }
        for (k, want) in first.iter().enumerate() {
            run(&mut e2, 8, k as u64, HeadMask::ALL);
            assert_eq!(&outputs(&e2), want, "engine {engine_no} frame {k}");
        }
    }
}

#[test]
fn arena_and_scratch_are_checked() {
    let net = build(2);
    let mut owned = planned(&net);
    let model = owned.model().unwrap();
    let need = model.arena_bytes();
    let mut arena = vec![0i8; need + 64];
    let start = arena.as_ptr().align_offset(64);
    let mut scratch = vec![0i16; model.scratch_i16()];
    assert!(model.scratch_i16() > 0);
    let short = &mut arena[start..start + need - 1];
    assert_eq!(
        Engine::new(model, short, &mut scratch).err(),
        Some(Error::BufferLength {
            what: "arena bytes",
            expected: need,
            actual: need - 1
        })
    );
    let mis = &mut arena[start + 1..start + 1 + need];
    assert_eq!(
        Engine::new(model, mis, &mut scratch).err(),
        Some(Error::Misaligned {
            what: "arena",
            required: 16
        })
    );
    let n = scratch.len();
    assert!(matches!(
        Engine::new(model, &mut arena[start..start + need], &mut scratch[..n - 1]).err(),
        Some(Error::BufferLength { expected, .. }) if expected == n
    ));
    let mut e = Engine::new(model, &mut arena[start..start + need], &mut scratch).unwrap();
    // Wrong inputs are errors.
    let (img, grid) = frame_inputs(2, 0);
    assert!(e.run_frame(&[Input::I8(&img)], HeadMask::ALL).is_err());
    assert!(e
        .run_frame(&[Input::I8(&img[1..]), Input::I32(&grid)], HeadMask::ALL)
        .is_err());
    assert!(e
        .run_frame(&[Input::I32(&grid), Input::I8(&img)], HeadMask::ALL)
        .is_err());
    // In-place input writing gives the same result as a copy.
    e.input_mut(0).unwrap().copy_from_slice(&img);
    e.run_frame(&[Input::InPlace, Input::I32(&grid)], HeadMask::ALL)
        .unwrap();
}

#[test]
fn blob_path_loads_checks_the_plan_and_runs() {
    let net = build(4);
    let bytes = net.b.to_blob().unwrap();
    let aligned = AlignedBlob::from_bytes(&bytes);
    let opts = LoadOptions {
        required: quadbev_core::exec::blob::EXEC_REQUIRED,
        allow_trailing: false,
    };
    let blob = Blob::parse_with(aligned.as_bytes(), &opts).unwrap();
    let mut lb = LoadBuffers::for_blob(&blob).unwrap();
    let model = lb.load(&blob).unwrap();
    let mut owned = planned(&net);
    let model2 = owned.model().unwrap();
    let (mut b1, mut b2) = (Buffers::new(&model), Buffers::new(&model2));
    let (mut e1, mut e2) = (b1.engine(model), b2.engine(model2));
    for k in 0..2 {
        run(&mut e1, 4, k, HeadMask::ALL);
        run(&mut e2, 4, k, HeadMask::ALL);
        assert_eq!(e1.arena(), e2.arena());
    }
    // Tensor records that disagree with the blob's plan are rejected.
    let ka = keep_all(&net).p;
    let (_, plan) = net.b.build().unwrap();
    let bad = blob_of(&ka, &plan);
    let blob = Blob::parse_with(bad.as_bytes(), &opts).unwrap();
    let mut lb = LoadBuffers::for_blob(&blob).unwrap();
    assert!(matches!(lb.load(&blob), Err(Error::BlobSection { .. })));
}

/// A corrupted op parameter in a blob whose checksums are valid: the load error names the
/// op (schedule index and kind) and the rule.
#[test]
fn a_corrupted_op_parameter_names_the_op() {
    let net = build(4);
    let (mut p, plan) = net.b.build().unwrap();
    let conv = net
        .b
        .ops
        .iter()
        .rposition(|o| o.kind() == quadbev_core::exec::OpKind::Conv2d)
        .unwrap();
    patch_param(&net.b, &mut p, conv, 7, |_| -3); // bottom padding
    let bytes = blob_of(&p, &plan);
    let opts = LoadOptions {
        required: quadbev_core::exec::blob::EXEC_REQUIRED,
        allow_trailing: false,
    };
    let blob = Blob::parse_with(bytes.as_bytes(), &opts).unwrap();
    let mut lb = LoadBuffers::for_blob(&blob).unwrap();
    let e = lb.load(&blob).unwrap_err();
    assert_eq!(
        e,
        Error::Op {
            index: conv,
            kind: quadbev_core::exec::OpKind::Conv2d,
            cause: quadbev_core::error::Cause::Rule("negative conv parameter"),
        }
    );
    assert_eq!(
        e.to_string(),
        format!("op {conv} (conv2d): negative conv parameter")
    );
}

/// Each corruption of a validated rule, applied to the builder, must fail to load.
#[test]
fn every_validated_corruption_is_an_error() {
    let net = build(6);
    let id = net.ids;
    type Edit = Box<dyn Fn(&mut GraphBuilder)>;
    const CONV0: usize = 0; // op 0: conv img -> c1
    const ADD_OP: usize = 2;
    let cases: Vec<(&str, Edit)> = vec![
        (
            "input index out of range",
            Box::new(|b| b.ops[CONV0].inputs[0] = 999),
        ),
        (
            "output index out of range",
            Box::new(|b| b.ops[CONV0].output = 999),
        ),
        (
            "conv output rows differ",
            Box::new(move |b| b.tensors[id.c1].shape.h = 5),
        ),
        (
            "conv stride zero",
            Box::new(|b| conv_of(b, CONV0).stride_h = 0),
        ),
        (
            "conv negative pad",
            Box::new(|b| conv_of(b, CONV0).padding.top = usize::MAX),
        ),
        (
            "weights out of bounds",
            Box::new(|b| b.ops[CONV0].weights.0 = 1 << 20),
        ),
        ("weights short", Box::new(|b| b.ops[CONV0].weights.1 -= 1)),
        ("weight -128", Box::new(|b| b.weights[5] = -128)),
        ("bias length", Box::new(|b| b.ops[CONV0].bias.1 = 7)),
        ("bias too large", Box::new(|b| b.biases[0] = i32::MAX)),
        ("multiplier count", Box::new(|b| b.ops[CONV0].quant.1 = 14)),
        ("multiplier shift", Box::new(|b| b.quant[1] = 31)),
        ("multiplier significand", Box::new(|b| b.quant[0] = 5)),
        (
            "quant out of bounds",
            Box::new(|b| b.ops[ADD_OP].quant.0 = 1 << 24),
        ),
        (
            "add shapes differ",
            Box::new(|b| b.ops[ADD_OP].inputs[1] = 0),
        ),
        (
            "clamp min > max",
            Box::new(|b| conv_of(b, CONV0).clamp = Clamp { min: 16, max: 0 }),
        ),
        (
            "zero point out of range",
            Box::new(move |b| b.tensors[id.c2].zero_point = 200),
        ),
        (
            "scale not positive",
            Box::new(move |b| b.tensors[id.c2].scale = -1.0),
        ),
        (
            "schedule order",
            Box::new(move |b| b.ops[CONV0].inputs[0] = id.a),
        ),
        (
            "input never written",
            Box::new(move |b| b.inputs.retain(|&i| i != id.img)),
        ),
        (
            "head reads another head",
            Box::new(move |b| {
                let k = b.ops.iter().position(|o| o.output == id.m2).unwrap();
                b.ops[k].head = Head::Lane;
            }),
        ),
        (
            "shared reads a head tensor",
            Box::new(move |b| {
                let k = b.ops.iter().position(|o| o.output == id.c2).unwrap();
                b.ops[k].head = Head::Det;
            }),
        ),
        (
            "op writes a graph input",
            Box::new(move |b| b.ops[CONV0].output = id.img),
        ),
        (
            "op writes history",
            Box::new(move |b| {
                b.tensors[id.c1].persistent = true;
            }),
        ),
        ("two writers", Box::new(move |b| b.ops[1].output = id.c1)),
        (
            "lut length",
            Box::new(|b| {
                let k = b
                    .ops
                    .iter()
                    .position(|o| o.kind() == quadbev_core::exec::OpKind::Lut)
                    .unwrap();
                b.ops[k].aux.1 = 255;
            }),
        ),
        (
            "unused reference set",
            Box::new(|b| {
                let k = b
                    .ops
                    .iter()
                    .position(|o| o.kind() == quadbev_core::exec::OpKind::Argmax)
                    .unwrap();
                b.ops[k].weights = (0, 4);
            }),
        ),
        (
            "softmax zero point",
            Box::new(move |b| b.tensors[id.d2].zero_point = 0),
        ),
        (
            "argmax output not u8",
            Box::new(move |b| b.tensors[id.o1].elem = Elem::I8),
        ),
        (
            "resample grid shape",
            Box::new(move |b| b.tensors[id.grid].shape.c = 3),
        ),
        (
            "static grid length",
            Box::new(move |b| {
                let k = b.ops.iter().position(|o| o.output == id.m1).unwrap();
                b.ops[k].aux.1 -= 2;
            }),
        ),
        (
            "pool quant differs",
            Box::new(move |b| b.tensors[id.p].zero_point = 0),
        ),
        (
            "concat channels",
            Box::new(move |b| b.tensors[id.cat].shape.c = 17),
        ),
        (
            "carry not persistent",
            Box::new(move |b| b.carries[0] = (id.c2, id.p)),
        ),
        (
            "carry source from a head",
            Box::new(move |b| {
                let x = b.tensor(Nhwc::new(1, 3, 3, 8), 1.0 / 256.0, -128);
                b.lut(Head::Det, id.p, x, &[0; 256]);
                b.carries[0] = (id.hist, x);
            }),
        ),
        (
            "output never written",
            Box::new(move |b| b.outputs.push(id.hist)),
        ),
    ];
    let mut good = keep_all(&net);
    assert!(good.model().is_ok());
    for (what, edit) in &cases {
        let mut b = net.b.clone();
        edit(&mut b);
        let mut offsets = Vec::new();
        let mut end = 0usize;
        for t in &b.tensors {
            offsets.push(end);
            end += t.bytes().div_ceil(16) * 16;
        }
        let Ok(p) = b.payloads(&offsets, end) else {
            continue; // the builder itself refused it
        };
        let mut o = Owned::new(p);
        assert!(o.model().is_err(), "{what} was accepted");
    }
    // Placement corruptions on the planned layout: outside the arena, overlapping live
    // tensors, an output sharing bytes with its input.
    let (p, _) = net.b.build().unwrap();
    let offs = |b: &GraphBuilder, p: &GraphPayloads| -> Vec<usize> {
        (0..b.tensors.len())
            .map(|i| {
                let r = &p.tensors[4 + 40 * i + 28..4 + 40 * i + 32];
                u32::from_le_bytes(r.try_into().unwrap()) as usize
            })
            .collect()
    };
    let base = offs(&net.b, &p);
    let arena = Owned::new(p.clone()).model().unwrap().arena_bytes();
    let mut o = base.clone();
    o[id.c2] = arena; // past the end
    assert!(Owned::new(net.b.payloads(&o, arena).unwrap())
        .model()
        .is_err());
    let mut o = base.clone();
    o[id.c2] = o[id.c1]; // c1 is read by the add after c2 is written
    assert!(Owned::new(net.b.payloads(&o, arena).unwrap())
        .model()
        .is_err());
    let mut o = base.clone();
    // The lut in place over its input: allowed by itself
    // (`in_place_luts_and_adds_give_the_same_outputs`), but not with the pool's output, written
    // while the lut's output is still to be read, over the same bytes.
    o[id.l] = o[id.a];
    o[id.p] = o[id.a];
    assert!(Owned::new(net.b.payloads(&o, arena).unwrap())
        .model()
        .is_err());
    let mut o = base.clone();
    o[id.l] = o[id.a] + 16; // partly over its input: never allowed
    assert!(Owned::new(net.b.payloads(&o, arena).unwrap())
        .model()
        .is_err());
    let mut o = base.clone();
    o[id.d2] = o[id.m3]; // two head outputs share bytes
    assert!(Owned::new(net.b.payloads(&o, arena).unwrap())
        .model()
        .is_err());
    let mut o = base;
    o[id.grid] += 1; // i32 tensor not aligned to 4
    assert!(Owned::new(net.b.payloads(&o, arena).unwrap())
        .model()
        .is_err());
}

#[test]
fn truncated_or_extended_payloads_are_errors() {
    let net = build(6);
    let good = keep_all(&net);
    for cut in [
        0usize,
        3,
        47,
        48,
        good.p.graph.len() - OP_RECORD_LEN,
        good.p.graph.len() - 1,
    ] {
        let mut o = keep_all(&net);
        o.p.graph.truncate(cut);
        assert!(o.model().is_err(), "graph cut at {cut}");
    }
    let mut o = keep_all(&net);
    o.p.graph.push(0);
    assert!(o.model().is_err());
    let mut o = keep_all(&net);
    o.p.tensors.truncate(o.p.tensors.len() - 1);
    assert!(o.model().is_err());
    let mut o = keep_all(&net);
    o.p.weights.pop();
    assert!(o.model().is_err());
    let mut o = keep_all(&net);
    o.quant.truncate(o.quant.len() - 4);
    assert!(o.model().is_err());
}

/// Hand-made pooling tables: 2 cameras, 4 depth bins, 2 x 3 features, a 4 x 3 grid whose
/// last two cells no point reaches.
fn bev_tables(seed: u64) -> CoreTables {
    let mut r = Rng::new(seed | 1);
    let mut pts: Vec<(u16, u32, u16)> = Vec::new(); // (cell, ranks_depth, ranks_feat)
    for pix in 0..12u32 {
        for d in 0..4u32 {
            if !r.next_u64().is_multiple_of(4) {
                pts.push(((r.next_u64() % 10) as u16, pix * 4 + d, pix as u16));
            }
        }
    }
    pts.sort();
    let mut t = CoreTables {
        shape: PoolShape {
            cameras: 2,
            depth_bins: 4,
            feat_h: 2,
            feat_w: 3,
            nx: 4,
            ny: 3,
        },
        ranks_depth: pts.iter().map(|p| p.1).collect(),
        ranks_feat: pts.iter().map(|p| p.2).collect(),
        interval_starts: Vec::new(),
        interval_lens: Vec::new(),
        interval_cells: Vec::new(),
    };
    for (k, p) in pts.iter().enumerate() {
        if t.interval_cells.last() == Some(&p.0) {
            *t.interval_lens.last_mut().unwrap() += 1;
        } else {
            t.interval_starts.push(k as u32);
            t.interval_lens.push(1);
            t.interval_cells.push(p.0);
        }
    }
    t.validate().unwrap();
    t
}

#[test]
fn bev_pool_op_equals_the_kernel_on_both_paths_and_checks_its_tables() {
    for seed in [3u64, 4, 5] {
        let tables = bev_tables(seed);
        let mut b = GraphBuilder::new();
        let logits = b.tensor(Nhwc::new(2, 2, 3, 4), 0.1, 0);
        let feat = b.tensor(Nhwc::new(2, 2, 3, 5), 0.05, 3);
        let depth = b.tensor(Nhwc::new(2, 2, 3, 4), 1.0 / 256.0, -128);
        let bev = b.tensor(Nhwc::new(1, 3, 4, 5), 0.02, -2);
        b.input(logits).input(feat).output(bev);
        let sm = SoftmaxParams::from_scale(0.1, 1.0).unwrap();
        b.softmax(Head::Shared, logits, depth, &sm);
        let bp = BevPoolParams::from_scales((1.0 / 256.0, -128), (0.05, 3), (0.02, -2)).unwrap();
        b.bev_pool(Head::Shared, depth, feat, bev, &tables, &bp);
        let mut o = Owned::new(b.build().unwrap().0);
        let model = o.model().unwrap();
        let mut r = Rng::new(seed * 31 + 1);
        let x: Vec<i8> = (0..48).map(|_| r.code_i8()).collect();
        let f: Vec<i8> = (0..60).map(|_| r.code_i8()).collect();
        let mut d = vec![0i8; 48];
        softmax(&x, AxisLayout::new(12, 4, 1), &sm, &mut d).unwrap();
        let mut want = vec![0i8; 60];
        let valid = tables.validate().unwrap();
        quadbev_core::bev::pool::bev_pool(&valid, &d, &f, 5, &bp, &mut want).unwrap();
        // Cells 10 and 11 are not covered: the output zero point.
        assert!(want[50..].iter().all(|&v| v == -2));
        for path in [ExecPath::Reference, ExecPath::Dispatch] {
            let mut buf = Buffers::new(&model);
            let mut e = buf.engine(model);
            e.set_path(path);
            e.run_frame(&[Input::I8(&x), Input::I8(&f)], HeadMask::NONE)
                .unwrap();
            assert_eq!(e.tensor(bev).unwrap(), &want[..], "seed {seed} {path:?}");
        }
        // Table corruptions: a cell past the grid, a wrong length, a misaligned start.
        let mut bad = Owned::new(b.build().unwrap().0);
        let n = bad.p.bev_tables.len();
        bad.p.bev_tables[n - 2..].copy_from_slice(&12u16.to_le_bytes());
        assert!(bad.model().is_err());
        let mut b2 = b.clone();
        b2.ops[1].aux.1 -= 2;
        assert!(Owned::new(b2.build().unwrap().0).model().is_err());
        let mut b3 = b.clone();
        b3.bev_tables.insert(0, 0);
        b3.ops[1].aux.0 += 1;
        assert!(Owned::new(b3.build().unwrap().0).model().is_err());
    }
}

#[test]
fn grouped_argmax_gives_one_class_per_height() {
    // 2 x 3 cells, 4 heights x 5 classes = 20 channels -> 4 u8 class indices per cell.
    let mut b = GraphBuilder::new();
    let x = b.tensor(Nhwc::new(1, 2, 3, 20), 0.1, 0);
    let y = b.tensor_spec(TensorSpec {
        shape: Nhwc::new(1, 2, 3, 4),
        elem: Elem::U8,
        scale: 1.0,
        zero_point: 0,
        persistent: false,
        external: false,
    });
    b.input(x).output(y);
    b.argmax_groups(Head::Occ, x, y, 5);
    let mut o = Owned::new(b.build().unwrap().0);
    let model = o.model().unwrap();
    let mut r = Rng::new(77);
    let data: Vec<i8> = (0..120).map(|_| r.code_i8()).collect();
    // First maximum of each group of 5, computed here.
    let want: Vec<i8> = data
        .chunks(5)
        .map(|g| {
            let m = *g.iter().max().unwrap();
            g.iter().position(|&v| v == m).unwrap() as i8
        })
        .collect();
    let mut buf = Buffers::new(&model);
    let mut e = buf.engine(model);
    e.run_frame(&[Input::I8(&data)], HeadMask::OCC).unwrap();
    assert_eq!(e.tensor(y).unwrap(), &want[..]);
    for bad in [3usize, 300] {
        let mut b2 = b.clone();
        b2.ops[0].params = OpParams::Argmax(ArgmaxOp { classes: bad });
        assert!(Owned::new(b2.build().unwrap().0).model().is_err());
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    /// Small changes to op parameters and references (most of which still load): never a
    /// panic, and a loaded model runs on both paths with identical results.
    #[test]
    fn mutated_op_fields_never_panic(
        edits in proptest::collection::vec((any::<usize>(), 0usize..20, -3i32..4), 1..3),
    ) {
        let net = build(12);
        let mut b = net.b.clone();
        let mut param_edits = Vec::new();
        for &(op, field, delta) in &edits {
            let n = b.ops.len();
            let o = &mut b.ops[op % n];
            match field {
                0..=11 => param_edits.push((op % n, field, delta)),
                12 => o.weights.0 = o.weights.0.saturating_add_signed(delta as isize),
                13 => o.weights.1 = o.weights.1.saturating_add_signed(delta as isize),
                14 => o.bias.0 = o.bias.0.saturating_add_signed(delta as isize),
                15 => o.bias.1 = o.bias.1.saturating_add_signed(delta as isize),
                16 => o.quant.0 = o.quant.0.saturating_add_signed(delta as isize),
                17 => o.quant.1 = o.quant.1.saturating_add_signed(delta as isize),
                18 => o.aux.0 = o.aux.0.saturating_add_signed(delta as isize),
                _ => o.output = o.output.saturating_add_signed(delta as isize),
            }
        }
        let Ok((mut p, _)) = b.build() else { return Ok(()); };
        for &(op, slot, delta) in &param_edits {
            patch_param(&b, &mut p, op, slot, |v| v.wrapping_add(delta));
        }
        let mut o = Owned::new(p);
        if let Ok(model) = o.model() {
            let (mut b1, mut b2) = (Buffers::new(&model), Buffers::new(&model));
            let mut e1 = b1.engine(model);
            let mut e2 = b2.engine(model);
            e2.set_path(ExecPath::Reference);
            let (img, grid) = frame_inputs(12, 0);
            let r1 = e1.run_frame(&[Input::I8(&img), Input::I32(&grid)], HeadMask::ALL);
            let r2 = e2.run_frame(&[Input::I8(&img), Input::I32(&grid)], HeadMask::ALL);
            prop_assert_eq!(r1.is_ok(), r2.is_ok());
            if r1.is_ok() {
                prop_assert_eq!(e1.arena(), e2.arena());
            }
        }
    }

    /// Any byte of the Graph or Tensors payload changed: loading fails or succeeds, never
    /// panics, and a model that loads runs a frame (Ok or Err) without panicking.
    #[test]
    fn mutated_payload_bytes_never_panic(
        which in 0usize..2,
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..4),
    ) {
        let net = build(11);
        let mut o = planned(&net);
        for &(at, v) in &edits {
            let buf = if which == 0 { &mut o.p.graph } else { &mut o.p.tensors };
            let n = buf.len();
            buf[at % n] = v;
        }
        if let Ok(model) = o.model() {
            if model.arena_bytes() < (1 << 22) && model.scratch_i16() < (1 << 22) {
                let mut buf = Buffers::new(&model);
                if let Ok(mut e) = Engine::new(model, &mut buf.arena[buf.start..buf.start + buf.len], &mut buf.scratch) {
                    let (img, grid) = frame_inputs(11, 0);
                    let _ = e.run_frame(&[Input::I8(&img), Input::I32(&grid)], HeadMask::ALL);
                    e.set_path(ExecPath::Reference);
                    let _ = e.run_frame(&[Input::I8(&img), Input::I32(&grid)], HeadMask::ALL);
                }
            }
        }
    }
}
