//! The occupancy classifier fused with its argmax (`--occ-classes`,
//! `quadbev_host::quantize::occ_classes`) against the unfused model of the same recipe: frame
//! after frame, with the temporal history carried, the fused model's `occ.classes` output is
//! the argmax the decoder takes of the unfused model's `occ.logits` (the same voxels, byte for
//! byte), every other head output and the BEV feature are the same bytes, the core's frame
//! decoder (the firmware's loop) reports the same latest occupancy, and the arena is smaller.
//! On the dispatch kernels (the fused model split over 2 threads as well) and the reference
//! kernels, batched and streamed. `tiny` here; `paper` in the `--ignored` release run.

use quadbev_core::exec::{ExecPath, HeadMask};
use quadbev_host::frames::{scene_frames, FrameData};
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{BuildOptions, BuiltModel, Recipe};
use quadbev_host::int8::sim::HostModel;
use quadbev_host::outputs::{decode, DecodeSpec, HEAD_OUTPUTS};
use quadbev_host::quantize::occ_classes::{OCC_CLASSES, OCC_LOGITS};
use quadbev_host::quantize::stream::Schedule;

fn build(
    config: &NetConfig,
    schedule: Schedule,
    occ_classes: bool,
    calib: usize,
) -> (BuiltModel, quadbev_host::rig::Rig) {
    let mut r = Recipe::builtin(config.clone());
    r.calib_scenes = calib;
    r.calib_frames = calib;
    r.options = BuildOptions {
        schedule,
        occ_classes,
        ..r.options
    };
    let net = r.float_net().unwrap();
    (r.build(&net).unwrap(), net.rig)
}

/// Per frame: every head output but the occupancy's and `bev_curr` by name, then the decoded
/// voxels and their occupied count.
type Frame = (Vec<(String, Vec<i8>)>, Vec<u8>, usize);

fn frames_of(m: &BuiltModel, frames: &[FrameData], path: ExecPath, threads: usize) -> Vec<Frame> {
    let mut model = HostModel::from_bytes(&m.blob).unwrap();
    model.set_threads(threads).unwrap();
    let spec = DecodeSpec::from_config(&m.meta.config).unwrap();
    let bev = m.graph.bev_curr;
    let mut out = Vec::new();
    model
        .run(frames, &|_| HeadMask::ALL, path, None, &mut |f| {
            let mut v = Vec::new();
            for name in HEAD_OUTPUTS.iter().filter(|n| **n != OCC_LOGITS) {
                v.push((name.to_string(), f.output(name)?.1.to_vec()));
            }
            v.push(("bev_curr".into(), f.tensor(bev)?.1.to_vec()));
            let d = decode(&f.head_views()?, &spec)?;
            out.push((v, d.voxels, d.occ_stats.occupied));
            Ok(())
        })
        .unwrap();
    out
}

fn check_fused(config: NetConfig, calib: usize) {
    let name = config.name.clone();
    let (plain, rig) = build(&config, Schedule::Batched, false, calib);
    let frames = scene_frames(3, 3, &rig).unwrap();
    let paths: &[ExecPath] = if name == "tiny" {
        &[ExecPath::Dispatch, ExecPath::Reference]
    } else {
        &[ExecPath::Dispatch]
    };
    for schedule in [Schedule::Batched, Schedule::Streamed] {
        let fused = build(&config, schedule, true, calib).0;
        assert!(fused.meta.occ_classes() && !plain.meta.occ_classes());
        let t = fused.meta.output(OCC_CLASSES).unwrap();
        let d = fused.graph.builder.tensors[t];
        assert_eq!(
            d.shape.c, config.occ.z_bins,
            "{name}: one class per height bin"
        );
        for (&path, threads) in paths.iter().zip([2, 1]) {
            let a = frames_of(&plain, &frames, path, 1);
            let b = frames_of(&fused, &frames, path, threads);
            assert_eq!(a.len(), frames.len());
            for (k, ((oa, va, na), (ob, vb, nb))) in a.iter().zip(&b).enumerate() {
                let at = format!("{name} {schedule:?} {path:?} frame {k}");
                for ((xa, ya), (xb, yb)) in oa.iter().zip(ob) {
                    assert_eq!(xa, xb);
                    assert!(ya == yb, "{at}: `{xa}` differs");
                }
                assert!(va == vb, "{at}: voxels differ");
                assert_eq!(na, nb, "{at}: occupied voxels");
            }
        }
        // The firmware's loop (the core's frame decoder from the Heads section) reports the
        // same latest occupancy (count and digest of the voxels) and every other head's.
        let mask = |k: usize| quadbev_core::decode::frame::round_robin_schedule(k as u64);
        let ra = HostModel::from_bytes(&plain.blob)
            .unwrap()
            .frame_reports(&frames, &mask)
            .unwrap();
        let rb = HostModel::from_bytes(&fused.blob)
            .unwrap()
            .frame_reports(&frames, &mask)
            .unwrap();
        for (x, y) in ra.iter().zip(&rb) {
            assert_eq!(
                (x.det, x.map, x.lane, x.occ),
                (y.det, y.map, y.lane, y.occ),
                "{name} {schedule:?} frame {}",
                x.frame
            );
        }
        assert!(ra.iter().any(|r| r.occ.is_some()));
        // The point: a lower bound no higher than the same schedule unfused, and below it
        // where the occupancy logits were the peak (the streamed schedule; the batched one
        // peaks in the backbone). The arena is the planner's heuristic answer to that bound
        // (printed, not asserted: `tiny` streamed fused 417,792 over 405,504, unfused 410,624
        // over 409,984).
        // Batched unfused is `plain` itself (one `paper` build fewer in the release run).
        let streamed_unfused;
        let unfused = if schedule == Schedule::Batched {
            &plain
        } else {
            streamed_unfused = build(&config, schedule, false, calib).0;
            &streamed_unfused
        };
        let below =
            schedule == Schedule::Batched || fused.plan.lower_bound < unfused.plan.lower_bound;
        assert!(
            fused.plan.lower_bound <= unfused.plan.lower_bound && below,
            "{name} {schedule:?}: fused arena {} (bound {}), unfused {} (bound {})",
            fused.plan.arena_bytes,
            fused.plan.lower_bound,
            unfused.plan.arena_bytes,
            unfused.plan.lower_bound
        );
        eprintln!(
            "{name} {schedule:?}: arena unfused {} (bound {}), fused {} (bound {})",
            unfused.plan.arena_bytes,
            unfused.plan.lower_bound,
            fused.plan.arena_bytes,
            fused.plan.lower_bound
        );
    }
}

#[test]
fn tiny_fused_classes_are_the_argmax_of_the_logits() {
    check_fused(NetConfig::tiny(), 2);
}

#[test]
#[ignore = "paper preset: minutes in release (run by .ci/run's --ignored step)"]
fn paper_fused_classes_are_the_argmax_of_the_logits() {
    check_fused(NetConfig::paper(), 1);
}
