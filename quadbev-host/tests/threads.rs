//! Threads (`quadbev_core::exec::threads`): a frame split over 1, 2, 3, 4 or 7 workers writes
//! the same bytes into every tensor of the arena as the single-threaded engine, frame after
//! frame with the temporal history carried. The model is the built-in `tiny` with the
//! keep-all plan (every tensor keeps its own bytes, so the whole arena after a frame is every
//! tensor of it), and the split threshold is 0, so every op the engine splits is split into
//! as many parts as it has rows (up to the worker count), small ones included. The same run
//! through `HostModel::run` at the default threshold checks the thread count the host passes.
//! Both for the plain model and for the one whose occupancy classifier is fused with its
//! argmax (`ConvArgmax`, split by tiles of rows).

use std::sync::OnceLock;

use quadbev_core::exec::blob::LoadBuffers;
use quadbev_core::exec::threads::Workers;
use quadbev_core::exec::{Engine, ExecPath, HeadMask, Input};
use quadbev_core::model::Blob;
use quadbev_host::frames::{scene_frames, FrameData};
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{BuildOptions, Recipe};
use quadbev_host::int8::sim::{core_pose, history_grids, warp_grid, HostArena, HostModel};
use quadbev_host::outputs::HEAD_OUTPUTS;

struct Fixture {
    model: HostModel,
    frames: Vec<FrameData>,
}

/// The keep-all `tiny`, its occupancy classifier fused with its argmax when `fused`.
fn fixture(fused: bool) -> &'static Fixture {
    static PLAIN: OnceLock<Fixture> = OnceLock::new();
    static FUSED: OnceLock<Fixture> = OnceLock::new();
    let cell = if fused { &FUSED } else { &PLAIN };
    cell.get_or_init(|| {
        let mut r = Recipe::builtin(NetConfig::tiny());
        r.calib_scenes = 2;
        r.calib_frames = 2;
        r.options = BuildOptions {
            keep_all: true,
            occ_classes: fused,
            ..r.options
        };
        let net = r.float_net().unwrap();
        let model = HostModel::from_bytes(&r.build(&net).unwrap().blob).unwrap();
        let frames = scene_frames(2, 2, &net.rig).unwrap();
        Fixture { model, frames }
    })
}

/// The whole arena after each frame, `threads` workers (`None`: the plain single-threaded
/// `run_frame`), every op split as far as it goes.
fn arenas(fused: bool, threads: Option<usize>) -> Vec<Vec<i8>> {
    let f = fixture(fused);
    let b = Blob::parse(f.model.bytes()).unwrap();
    let mut buffers = LoadBuffers::for_blob(&b).unwrap();
    let model = buffers.load(&b).unwrap();
    let mut arena = HostArena::new(model.arena_bytes(), model.arena_align());
    let mut scratch = vec![0i16; model.scratch_i16()];
    let n = threads.unwrap_or(1);
    let mut worker_scratch = vec![0i16; Workers::scratch_i16(&model, n).unwrap()];
    assert_eq!(worker_scratch.len(), (n - 1) * model.scratch_i16());
    let mut workers = Workers::new(&model, n, &mut worker_scratch).unwrap();
    workers.set_min_part_work(0);
    let mut engine = Engine::new(model, arena.bytes_mut(), &mut scratch).unwrap();
    let cfg = f.model.config();
    let grid = warp_grid(&cfg.bev.bev_grid());
    let slots = cfg.frames - 1;
    let mut poses = Vec::new();
    let mut out = Vec::new();
    for fr in &f.frames {
        let pose = core_pose(&fr.pose);
        let grids = history_grids(&grid, &poses, &pose, slots).unwrap();
        let mut inputs = vec![Input::Pixels(&fr.pixels_nhwc)];
        inputs.extend(grids.iter().map(|g| Input::I32(g)));
        match threads {
            None => engine.run_frame(&inputs, HeadMask::ALL).unwrap(),
            Some(_) => engine
                .run_frame_threaded(&mut workers, &inputs, HeadMask::ALL, &mut |_| {})
                .unwrap(),
        };
        poses.insert(0, pose);
        poses.truncate(slots);
        out.push(engine.arena().to_vec());
    }
    out
}

#[test]
fn every_tensor_is_the_same_for_1_2_3_4_and_7_workers_over_two_frames() {
    for fused in [false, true] {
        let want = arenas(fused, None);
        assert_eq!(want.len(), 2);
        // The history makes the second frame differ from the first.
        assert_ne!(want[0], want[1]);
        for n in [1, 2, 3, 4, 7] {
            let got = arenas(fused, Some(n));
            for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                let first = g.iter().zip(w).position(|(a, b)| a != b);
                assert_eq!(
                    first, None,
                    "fused {fused}, {n} workers, frame {k}: first differing byte"
                );
            }
        }
    }
}

#[test]
fn host_runs_at_any_thread_count_give_the_same_head_outputs() {
    let f = fixture(false);
    let heads = |threads: usize| {
        let mut m = f.model.clone();
        m.set_threads(threads).unwrap();
        assert_eq!(m.run_scratch_i16().unwrap(), threads * m.scratch_i16());
        let mut out = Vec::new();
        m.run(
            &f.frames,
            &|_| HeadMask::ALL,
            ExecPath::Dispatch,
            None,
            &mut |r| {
                for n in HEAD_OUTPUTS {
                    out.push(r.output(n)?.1.to_vec());
                }
                Ok(())
            },
        )
        .unwrap();
        out
    };
    let one = heads(1);
    assert_eq!(heads(2), one);
    assert_eq!(heads(3), one);
    assert!(f.model.clone().set_threads(0).is_err());
}
