//! The camera-streamed schedule (`quadbev_host::quantize::stream`) against the batched one:
//! the same recipe built both ways gives, frame after frame with the temporal history carried,
//! the same bytes in every head output and in the BEV feature, on the dispatch kernels (the
//! streamed model split over 2 threads) and on the reference kernels, and needs a smaller
//! arena. `tiny` here; `paper` in the `--ignored`
//! release run.

use quadbev_core::exec::{ExecPath, HeadMask};
use quadbev_host::frames::{scene_frames, FrameData};
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{BuildOptions, BuiltModel, Recipe};
use quadbev_host::int8::sim::HostModel;
use quadbev_host::outputs::HEAD_OUTPUTS;
use quadbev_host::quantize::stream::Schedule;

fn build(config: NetConfig, schedule: Schedule, calib: usize) -> (BuiltModel, Vec<FrameData>) {
    let mut r = Recipe::builtin(config);
    r.calib_scenes = calib;
    r.calib_frames = calib;
    r.options = BuildOptions {
        schedule,
        ..r.options
    };
    let net = r.float_net().unwrap();
    let built = r.build(&net).unwrap();
    let frames = scene_frames(3, 3, &net.rig).unwrap();
    (built, frames)
}

/// Per frame: every head output and `bev_curr`, by name.
fn outputs(
    m: &BuiltModel,
    frames: &[FrameData],
    path: ExecPath,
    threads: usize,
) -> Vec<Vec<(String, Vec<i8>)>> {
    let mut model = HostModel::from_bytes(&m.blob).unwrap();
    model.set_threads(threads).unwrap();
    let bev = m.graph.bev_curr;
    let mut out = Vec::new();
    model
        .run(frames, &|_| HeadMask::ALL, path, None, &mut |f| {
            let mut v = Vec::new();
            for name in HEAD_OUTPUTS {
                v.push((name.to_string(), f.output(name)?.1.to_vec()));
            }
            v.push(("bev_curr".into(), f.tensor(bev)?.1.to_vec()));
            out.push(v);
            Ok(())
        })
        .unwrap();
    out
}

fn check_identical(config: NetConfig, calib: usize) {
    let name = config.name.clone();
    let (batched, frames) = build(config.clone(), Schedule::Batched, calib);
    let (streamed, _) = build(config, Schedule::Streamed, calib);
    assert_eq!(streamed.meta.schedule, Schedule::Streamed);
    let cams = batched.meta.config.cameras;
    assert_eq!(
        streamed.meta.inputs.len(),
        batched.meta.inputs.len() + cams - 1
    );
    let paths: &[ExecPath] = if name == "tiny" {
        &[ExecPath::Dispatch, ExecPath::Reference]
    } else {
        &[ExecPath::Dispatch]
    };
    for (&path, threads) in paths.iter().zip([2, 1]) {
        let a = outputs(&batched, &frames, path, 1);
        let b = outputs(&streamed, &frames, path, threads);
        assert_eq!(a.len(), frames.len());
        for (k, (fa, fb)) in a.iter().zip(&b).enumerate() {
            for ((na, va), (nb, vb)) in fa.iter().zip(fb) {
                assert_eq!(na, nb);
                assert!(va == vb, "{name} {path:?} frame {k}: `{na}` differs");
            }
        }
    }
    // The point of the schedule: a smaller arena.
    assert!(
        streamed.plan.arena_bytes < batched.plan.arena_bytes,
        "{name}: streamed arena {} not below the batched {}",
        streamed.plan.arena_bytes,
        batched.plan.arena_bytes
    );
    eprintln!(
        "{name}: arena batched {} bytes (lower bound {}), streamed {} (lower bound {})",
        batched.plan.arena_bytes,
        batched.plan.lower_bound,
        streamed.plan.arena_bytes,
        streamed.plan.lower_bound
    );
}

#[test]
fn tiny_streamed_outputs_equal_the_batched_ones() {
    check_identical(NetConfig::tiny(), 2);
}

#[test]
#[ignore = "paper preset: minutes in release (run by .ci/run's --ignored step)"]
fn paper_streamed_outputs_equal_the_batched_ones() {
    check_identical(NetConfig::paper(), 1);
}
