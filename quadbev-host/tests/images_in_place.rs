//! Camera images read in place (`--images-in-place`, `quadbev_host::quantize::images_in_place`,
//! the core's external graph inputs): the `tiny` model built so, batched and camera-streamed,
//! gives every head output and the BEV feature of the plain batched model byte for byte over
//! frames with the history carried (dispatch on 2 threads and reference), in a smaller arena;
//! on a hand-made graph the engine reads an external input from the caller's slice, takes
//! nothing but `Input::I8` of the right length for it, and every broken rule of the flag is a
//! load error.

mod common;
use common::graph::{blob_of, run_graph};

use quadbev_core::exec::blob::{LoadBuffers, EXEC_REQUIRED};
use quadbev_core::exec::graph::{Elem, Head};
use quadbev_core::exec::{ExecPath, HeadMask, Input};
use quadbev_core::fixed_point::QuantizedMultiplier;
use quadbev_core::kernels::conv::Conv2dParams;
use quadbev_core::kernels::{Clamp, Nhwc};
use quadbev_core::model::{Blob, LoadOptions};
use quadbev_host::blob::graph_writer::GraphBuilder;
use quadbev_host::frames::{scene_frames, FrameData};
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{BuildOptions, BuiltModel, Recipe};
use quadbev_host::int8::sim::HostModel;
use quadbev_host::outputs::HEAD_OUTPUTS;
use quadbev_host::quantize::stream::Schedule;

fn build(opts: BuildOptions) -> (BuiltModel, Vec<FrameData>) {
    let mut r = Recipe::builtin(NetConfig::tiny());
    r.calib_scenes = 2;
    r.calib_frames = 2;
    r.options = BuildOptions {
        progress: false,
        ..opts
    };
    let net = r.float_net().unwrap();
    let built = r.build(&net).unwrap();
    (built, scene_frames(3, 3, &net.rig).unwrap())
}

fn outputs(m: &BuiltModel, frames: &[FrameData], path: ExecPath, threads: usize) -> Vec<Vec<i8>> {
    let mut model = HostModel::from_bytes(&m.blob).unwrap();
    model.set_threads(threads).unwrap();
    let bev = m.graph.bev_curr;
    let mut out = Vec::new();
    model
        .run(frames, &|_| HeadMask::ALL, path, None, &mut |f| {
            for name in HEAD_OUTPUTS {
                out.push(f.output(name)?.1.to_vec());
            }
            out.push(f.tensor(bev)?.1.to_vec());
            Ok(())
        })
        .unwrap();
    out
}

#[test]
fn tiny_images_in_place_give_the_same_outputs_in_a_smaller_arena() {
    let (plain, frames) = build(BuildOptions::default());
    assert!(!HostModel::from_bytes(&plain.blob)
        .unwrap()
        .images_in_place());
    for schedule in [Schedule::Batched, Schedule::Streamed] {
        let (inplace, _) = build(BuildOptions {
            schedule,
            images_in_place: true,
            ..BuildOptions::default()
        });
        let m = HostModel::from_bytes(&inplace.blob).unwrap();
        assert!(m.images_in_place());
        for (path, threads) in [(ExecPath::Dispatch, 2), (ExecPath::Reference, 1)] {
            let a = outputs(&plain, &frames, path, 1);
            let b = outputs(&inplace, &frames, path, threads);
            assert_eq!(a.len(), b.len());
            for (k, (x, y)) in a.iter().zip(&b).enumerate() {
                assert!(x == y, "{schedule:?} {path:?}: output {k} differs");
            }
        }
        let (same, _) = build(BuildOptions {
            schedule,
            ..BuildOptions::default()
        });
        assert!(
            inplace.plan.arena_bytes <= same.plan.arena_bytes,
            "{schedule:?}: in place {} above {}",
            inplace.plan.arena_bytes,
            same.plan.arena_bytes
        );
        if schedule == Schedule::Streamed {
            // The streamed extractor's peak held the images not yet processed.
            assert!(inplace.plan.arena_bytes < same.plan.arena_bytes);
        }
        eprintln!(
            "{schedule:?}: arena {} copied, {} in place",
            same.plan.arena_bytes, inplace.plan.arena_bytes
        );
    }
}

/// A graph `x (input) -> 1x1 conv -> y (output)`, `x` external when `external`.
fn graph(external: bool) -> GraphBuilder {
    let mut b = GraphBuilder::new();
    let x = b.tensor(Nhwc::new(1, 3, 4, 5), 0.05, -128);
    b.tensors[x].external = external;
    b.input(x);
    let y = b.tensor(Nhwc::new(1, 3, 4, 2), 0.1, 3);
    let p = Conv2dParams::square(1);
    let w: Vec<i8> = (0..10).map(|i| (i * 13 % 23) as i8 - 11).collect();
    let m = [QuantizedMultiplier::from_real(0.01).unwrap(); 2];
    b.conv2d(Head::Shared, x, y, &p, &w, Some(&[5, -7]), &m, Clamp::NONE);
    b.output(y);
    b
}

/// Runs `b` on `input` (and `prefill` written with `input_mut` first), the output or the
/// first error.
fn run(b: &GraphBuilder, input: Input<'_>, prefill: Option<&[i8]>) -> Result<Vec<i8>, String> {
    run_graph(b, &[input], ExecPath::Dispatch, prefill)
}

#[test]
fn an_external_input_is_read_from_the_callers_slice_and_nothing_else() {
    let x: Vec<i8> = (0..60).map(|i| (i * 37 % 251) as i8).collect();
    let want = run(&graph(false), Input::I8(&x), None).unwrap();
    let ext = graph(true);
    assert_eq!(run(&ext, Input::I8(&x), None).unwrap(), want);
    let bytes: Vec<u8> = x.iter().map(|&v| v as u8).collect();
    assert_eq!(run(&ext, Input::codes(&bytes), None).unwrap(), want);
    // The external input takes no arena byte: the arena is the output's alone.
    let plain_arena = graph(false).plan().unwrap().arena_bytes;
    assert!(ext.plan().unwrap().arena_bytes < plain_arena);
    // Only i8 data of the tensor's length.
    let pixels = vec![0u8; 60];
    for (what, r) in [
        ("pixels", run(&ext, Input::Pixels(&pixels), None)),
        ("in place", run(&ext, Input::InPlace, None)),
        ("short", run(&ext, Input::I8(&x[1..]), None)),
        ("input_mut", run(&ext, Input::I8(&x), Some(&x))),
    ] {
        let e = r.unwrap_err();
        assert!(
            e.contains("in place") || e.contains("read in place") || e.contains("length"),
            "{what}: {e}"
        );
    }
}

#[test]
fn broken_external_rules_are_load_errors() {
    type Break = fn(&mut GraphBuilder);
    let breaks: [(&str, Break); 3] = [
        ("external tensor not a graph input", |b| {
            b.tensors[1].external = true
        }),
        ("external tensor persistent or i32", |b| {
            b.tensors[0].persistent = true
        }),
        ("external tensor persistent or i32", |b| {
            b.tensors[0].elem = Elem::I32
        }),
    ];
    for (want, f) in breaks {
        let mut b = graph(true);
        f(&mut b);
        let x = vec![0i8; 60];
        let e = run(&b, Input::I8(&x), None).unwrap_err();
        assert!(e.contains(want), "{want}: {e}");
    }
    // An arena offset on an external tensor: patched into the Tensors payload.
    let b = graph(true);
    let (mut p, plan) = b.build().unwrap();
    // Tensor 0's record starts after the 4-byte count; its offset is at 28.
    p.tensors[4 + 28] = 16;
    let aligned = blob_of(&p, &plan);
    let opts = LoadOptions {
        required: EXEC_REQUIRED,
        allow_trailing: false,
    };
    let blob = Blob::parse_with(aligned.as_bytes(), &opts).unwrap();
    let mut lb = LoadBuffers::for_blob(&blob).unwrap();
    let e = lb.load(&blob).unwrap_err().to_string();
    assert!(e.contains("external tensor with an arena offset"), "{e}");
}
