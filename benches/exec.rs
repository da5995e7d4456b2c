//! The executor's overheads on a residual chain (conv 1x1 16 -> 16 on 32 x 32, then an add of
//! the skip), built with `GraphBuilder` and planned with `memory-plan`:
//!
//! * `exec_load/<ops>`: `Model::parse`, the full load-time validation (`O(n log n)` in ops
//!   and tensors: one pass to find producers and last readers, the kinds' checks, one sweep
//!   over the schedule for the no-overwrite rule), up to the format's 4,096 ops.
//! * `frame/<path>`: one `run_frame` of the 200-op chain; `kernels_direct` calls the same
//!   dispatch kernels on the same buffers without the executor, for the executor's overhead.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use quadbev_core::exec::blob::LoadBuffers;
use quadbev_core::exec::{Engine, ExecPath, HeadMask, Input, Sections};
use quadbev_core::fixed_point::{QuantizedMultiplier, Rounding};
use quadbev_core::kernels::add::AddParams;
use quadbev_core::kernels::conv::Conv2dParams;
use quadbev_core::kernels::conv_dispatch::{
    conv2d, conv_scratch_len, ConvScratch, ConvStorage, ConvWeights,
};
use quadbev_core::kernels::table::KernelTable;
use quadbev_core::kernels::{Clamp, Nhwc, Requant};
use quadbev_host::blob::graph_writer::{GraphBuilder, GraphPayloads};
use std::hint::black_box;

const C: usize = 16;
const HW: usize = 32;

struct Chain {
    b: GraphBuilder,
    w: Vec<i8>,
    m: Vec<QuantizedMultiplier>,
    add: AddParams,
}

fn chain(blocks: usize) -> Chain {
    let mut b = GraphBuilder::new();
    let shape = Nhwc::new(1, HW, HW, C);
    let w: Vec<i8> = (0..C * C)
        .map(|i| ((i * 37) % 255) as i8)
        .map(|v| v.max(-127))
        .collect();
    let m = vec![QuantizedMultiplier::from_real(0.01).unwrap(); C];
    let add = AddParams::from_scales((0.1, 0), (0.1, 0), (0.1, 0), Clamp::NONE).unwrap();
    let mut x = b.tensor(shape, 0.1, 0);
    b.input(x);
    for _ in 0..blocks {
        let y = b.tensor(shape, 0.1, 0);
        b.conv2d(
            quadbev_core::exec::Head::Shared,
            x,
            y,
            &Conv2dParams::square(1),
            &w,
            None,
            &m,
            Clamp::NONE,
        );
        let z = b.tensor(shape, 0.1, 0);
        b.add(quadbev_core::exec::Head::Shared, x, y, z, &add);
        x = z;
    }
    b.output(x);
    Chain { b, w, m, add }
}

struct Owned(GraphPayloads, Vec<u8>, Vec<u8>);

impl Owned {
    fn sections(&self) -> Sections<'_> {
        Sections {
            graph: &self.0.graph,
            tensors: &self.0.tensors,
            weights: &self.0.weights,
            biases: &self.0.biases,
            quant: &self.1,
            luts: &self.0.luts,
            resample: &self.2,
            bev_tables: &self.0.bev_tables,
        }
    }
}

fn owned(c: &Chain) -> Owned {
    let p = c.b.build().unwrap().0;
    let (q, r) = (p.quant_bytes(), p.resample_bytes());
    Owned(p, q, r)
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("exec_load");
    // 2,047 blocks: 4,094 ops and 4,095 tensors, the format's limits (4,096 each).
    for blocks in [25usize, 100, 200, 2047] {
        let ch = chain(blocks);
        let o = owned(&ch);
        let mut lb = LoadBuffers::for_sections(&o.sections()).unwrap();
        g.bench_with_input(BenchmarkId::from_parameter(2 * blocks), &o, |bch, o| {
            bch.iter(|| {
                lb.parse(black_box(o.sections()))
                    .map(|m| m.op_count())
                    .unwrap()
            })
        });
    }
    g.finish();

    let ch = chain(100);
    let o = owned(&ch);
    let mut lb = LoadBuffers::for_sections(&o.sections()).unwrap();
    let model = lb.parse(o.sections()).unwrap();
    let mut arena = vec![0i8; model.arena_bytes() + 64];
    let start = arena.as_ptr().align_offset(64);
    let len = model.arena_bytes();
    let mut scratch = vec![0i16; model.scratch_i16()];
    let img: Vec<i8> = (0..HW * HW * C).map(|i| (i * 13) as i8).collect();
    let mut g = c.benchmark_group("exec_frame_200_ops");
    for path in [ExecPath::Dispatch, ExecPath::Reference] {
        let mut e = Engine::new(model, &mut arena[start..start + len], &mut scratch).unwrap();
        e.set_path(path);
        g.bench_function(format!("{path:?}"), |bch| {
            bch.iter(|| {
                e.run_frame(&[Input::I8(black_box(&img))], HeadMask::ALL)
                    .unwrap()
            })
        });
    }
    // The same kernels called directly on two ping-pong buffers (packing included).
    let shape = Nhwc::new(1, HW, HW, C);
    let geom = Conv2dParams::square(1).geometry(shape, shape).unwrap();
    // The engine's kernel table and the conv path it gives this layer.
    let table = KernelTable::detect();
    let path = table.conv_path(&geom);
    let len = ConvWeights::packed_len(&geom, path).unwrap();
    let (mut s16, mut s8, mut s32) = (
        vec![0i16; len.i16s],
        vec![0i8; len.i8s],
        vec![0i32; len.i32s],
    );
    let sl = conv_scratch_len(&geom, path, 4).unwrap();
    let (mut b16, mut b8) = (vec![0i16; sl.i16s], vec![0u8; sl.u8s]);
    let rq = Requant {
        multipliers: &ch.m,
        output_zero_point: 0,
        clamp: Clamp::NONE,
        rounding: Rounding::Double,
    };
    let (mut x, mut y, mut z) = (img.clone(), img.clone(), img.clone());
    g.bench_function("kernels_direct", |bch| {
        bch.iter(|| {
            x.copy_from_slice(&img);
            for _ in 0..100 {
                // The path the engine's table runs, packed per call as there.
                let storage = ConvStorage {
                    i16s: &mut s16,
                    i8s: &mut s8,
                    i32s: &mut s32,
                };
                let packed = ConvWeights::pack(&geom, path, &ch.w, storage).unwrap();
                let scratch = ConvScratch {
                    i16s: &mut b16,
                    u8s: &mut b8,
                };
                conv2d(shape, &x, &packed, None, &rq, shape, &mut y, scratch).unwrap();
                table.add(&x, &y, &ch.add, &mut z).unwrap();
                std::mem::swap(&mut x, &mut z);
            }
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
