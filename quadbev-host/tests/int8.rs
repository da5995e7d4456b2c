//! The tiny INT8 model end to end on the host: built by the quantizer, loaded and run by the
//! core engine exactly as firmware does. Properties: determinism, the dispatch kernels equal
//! the reference kernels bit for bit over a whole model, the keep-all debug plan gives the
//! same head outputs as the planned arena, the history makes frames depend on the past, bad
//! blobs are errors, the blob carries its Heads section, and the host simulation's digest path
//! is the firmware case's.

use std::sync::OnceLock;

use quadbev_core::exec::{ExecPath, HeadMask};
use quadbev_host::firmware_case::{round_robin_schedule, FirmwareCase, FrameReport};
use quadbev_host::frames::{scene_frames, FrameData};
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{BuildOptions, BuiltModel, Recipe};
use quadbev_host::int8::sim::HostModel;
use quadbev_host::outputs::{decode, DecodeSpec, HEAD_OUTPUTS};

struct Fixture {
    planned: BuiltModel,
    keep_all: BuiltModel,
    frames: Vec<FrameData>,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let mut r = Recipe::builtin(NetConfig::tiny());
        r.calib_frames = 4;
        let net = r.float_net().unwrap();
        let planned = r.build(&net).unwrap();
        r.options = BuildOptions {
            keep_all: true,
            ..r.options
        };
        let keep_all = r.build(&net).unwrap();
        let frames = scene_frames(3, 3, &net.rig).unwrap();
        Fixture {
            planned,
            keep_all,
            frames,
        }
    })
}

/// Every head output's bytes, per frame.
fn head_bytes(blob: &[u8], frames: &[FrameData], path: ExecPath) -> Vec<Vec<Vec<i8>>> {
    let m = HostModel::from_bytes(blob).unwrap();
    let mut out = Vec::new();
    m.run(frames, &|_| HeadMask::ALL, path, None, &mut |r| {
        out.push(
            HEAD_OUTPUTS
                .iter()
                .map(|n| r.output(n).unwrap().1.to_vec())
                .collect(),
        );
        Ok(())
    })
    .unwrap();
    out
}

#[test]
fn same_blob_and_inputs_give_identical_bytes() {
    let f = fixture();
    let a = head_bytes(&f.planned.blob, &f.frames, ExecPath::Dispatch);
    let b = head_bytes(&f.planned.blob, &f.frames, ExecPath::Dispatch);
    assert_eq!(a, b);
    // The frames differ (the scene moves): not a constant output.
    assert_ne!(a[0], a[2]);
}

#[test]
fn dispatch_kernels_equal_reference_kernels_over_the_whole_model() {
    let f = fixture();
    let frames = &f.frames[..2];
    assert_eq!(
        head_bytes(&f.planned.blob, frames, ExecPath::Dispatch),
        head_bytes(&f.planned.blob, frames, ExecPath::Reference)
    );
}

#[test]
fn keep_all_plan_gives_the_planned_outputs_in_a_larger_arena() {
    let f = fixture();
    assert_eq!(
        head_bytes(&f.planned.blob, &f.frames, ExecPath::Dispatch),
        head_bytes(&f.keep_all.blob, &f.frames, ExecPath::Dispatch)
    );
    assert!(f.keep_all.plan.arena_bytes > 2 * f.planned.plan.arena_bytes);
    assert_eq!(
        f.keep_all.plan.arena_bytes,
        f.keep_all.naive_bytes_aligned()
    );
}

#[test]
fn history_makes_a_frame_depend_on_the_frames_before_it() {
    let f = fixture();
    // Frame 2 after frames 0 and 1, versus frame 2 as the first frame of a sequence.
    let seq = head_bytes(&f.planned.blob, &f.frames, ExecPath::Dispatch);
    let alone = head_bytes(&f.planned.blob, &f.frames[2..], ExecPath::Dispatch);
    assert_ne!(seq[2], alone[0]);
}

#[test]
fn masked_frames_skip_head_ops_and_keep_the_extractor() {
    let f = fixture();
    let m = HostModel::from_bytes(&f.planned.blob).unwrap();
    let mut seen = Vec::new();
    m.run(
        &f.frames,
        &|k| [HeadMask::ALL, HeadMask::NONE, HeadMask::DET][k],
        ExecPath::Dispatch,
        None,
        &mut |r| {
            seen.push((r.stats.ops_run, r.stats.ops_skipped));
            // Stage timings cover exactly the stages that ran.
            let heads: Vec<&str> = r
                .stage_seconds
                .iter()
                .map(|(s, _)| s.as_str())
                .filter(|s| ["det", "map", "lane", "occ"].contains(s))
                .collect();
            let want: Vec<&str> = match r.index {
                0 => vec!["det", "map", "lane", "occ"],
                1 => vec![],
                _ => vec!["det"],
            };
            assert_eq!(heads, want);
            Ok(())
        },
    )
    .unwrap();
    let total = seen[0].0;
    assert_eq!(seen[0].1, 0);
    assert!(seen[1].0 < seen[2].0 && seen[2].0 < total);
    assert_eq!(seen[1].0 + seen[1].1, total);
}

#[test]
fn a_too_small_arena_is_an_error_naming_the_size() {
    let f = fixture();
    let m = HostModel::from_bytes(&f.planned.blob).unwrap();
    let need = m.arena_bytes();
    let e = m
        .run(
            &f.frames[..1],
            &|_| HeadMask::ALL,
            ExecPath::Dispatch,
            Some(need - 1),
            &mut |_| Ok(()),
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains(&need.to_string()), "{e}");
}

#[test]
fn every_single_flipped_byte_of_the_header_and_a_sample_of_the_rest_is_an_error() {
    let f = fixture();
    let blob = &f.planned.blob;
    let mut positions: Vec<usize> = (0..256.min(blob.len())).collect();
    let mut r = quadbev_rng::XorShift64::new(quadbev_rng::GOLDEN_GAMMA);
    for _ in 0..300 {
        positions.push(r.below(blob.len()));
    }
    for p in positions {
        let mut b = blob.clone();
        b[p] ^= 0x5a;
        assert!(HostModel::from_bytes(&b).is_err(), "flip at {p} loaded");
    }
    for len in [0, 10, 63, blob.len() / 2, blob.len() - 1] {
        assert!(
            HostModel::from_bytes(&blob[..len]).is_err(),
            "truncated to {len}"
        );
    }
}

#[test]
fn the_blob_knows_its_network() {
    let f = fixture();
    let m = HostModel::from_bytes(&f.planned.blob).unwrap();
    m.meta.check_config(&NetConfig::tiny()).unwrap();
    let e = m.meta.check_config(&NetConfig::paper()).unwrap_err();
    assert!(e.to_string().contains("tiny"), "{e}");
    assert_eq!(m.meta.outputs.len(), HEAD_OUTPUTS.len());
    assert_eq!(m.meta.inputs[0].name, "images.u8");
    assert_eq!(m.meta.op_stages.len(), f.planned.graph.builder.ops.len());
}

#[test]
fn wrong_sized_images_are_an_error() {
    let f = fixture();
    let m = HostModel::from_bytes(&f.planned.blob).unwrap();
    let mut fr = f.frames[0].clone();
    fr.pixels_nhwc.pop();
    let e = m
        .run(
            &[fr],
            &|_| HeadMask::ALL,
            ExecPath::Dispatch,
            None,
            &mut |_| Ok(()),
        )
        .unwrap_err();
    assert!(e.to_string().contains("cameras"), "{e}");
}

/// The quantizer writes the Heads section: each output's role is its name's, its head the
/// head of the op writing it, the settings those of the network (`DecodeSpec::from_config`);
/// the keep-all build has the same.
#[test]
fn the_blob_has_the_heads_section_of_its_network() {
    let f = fixture();
    for built in [&f.planned, &f.keep_all] {
        let aligned = quadbev_host::blob::AlignedBlob::from_bytes(&built.blob);
        let blob = quadbev_core::model::Blob::parse(aligned.as_bytes()).unwrap();
        let heads = quadbev_core::model::Heads::from_blob(&blob).unwrap();
        assert_eq!(heads.output_count(), HEAD_OUTPUTS.len());
        for (k, name) in HEAD_OUTPUTS.iter().enumerate() {
            let o = heads.output(k).unwrap();
            assert_eq!(o.role.name(), *name);
            assert_eq!(Some(o.head), o.role.head());
        }
        assert_eq!(
            DecodeSpec::from_head_settings(heads.settings()).unwrap(),
            DecodeSpec::from_config(&NetConfig::tiny()).unwrap()
        );
    }
}

/// The host simulation's digest path (`HostModel::frame_reports`) and the firmware case's
/// (`FirmwareCase::host_digests`, what the QEMU run is compared with) are the same core frame
/// decoder over the same engine bytes: the same reports, frame by frame, under the firmware's
/// schedule; and the decoded results are those of the host's own decode of the same frames.
#[test]
fn host_simulation_and_firmware_case_report_the_same() {
    let f = fixture();
    let m = HostModel::from_bytes(&f.planned.blob).unwrap();
    let schedule = |k: usize| round_robin_schedule(k as u64);
    let sim: Vec<FrameReport> = (m.frame_reports(&f.frames, &schedule).unwrap().iter())
        .map(FrameReport::from)
        .collect();
    let case = FirmwareCase::tiny(f.planned.blob.clone(), f.frames.len()).unwrap();
    let fw = case.host_digests(round_robin_schedule).unwrap();
    assert_eq!(sim, fw);
    assert_eq!(sim.len(), 3);
    // Frame 2 ran detection and occupancy: their results are the host decode's.
    let spec = DecodeSpec::from_config(&NetConfig::tiny()).unwrap();
    let mut decoded = Vec::new();
    m.run(&f.frames, &schedule, ExecPath::Dispatch, None, &mut |r| {
        decoded.push(decode(&r.head_views()?, &spec)?);
        Ok(())
    })
    .unwrap();
    let d = &decoded[2];
    let det = sim[2].det.unwrap();
    assert_eq!((det.frame, det.count), (2, d.boxes.len()));
    assert_eq!(det.digest, quadbev_core::digest::digest_boxes(&d.boxes));
    let occ = sim[2].occ.unwrap();
    assert_eq!((occ.frame, occ.count), (2, d.occ_stats.occupied));
    assert_eq!(occ.digest, quadbev_core::digest::fnv1a64(&d.voxels));
    let map = sim[2].map.unwrap();
    assert_eq!(map.frame, 0);
    assert_eq!(
        map.digest,
        quadbev_core::digest::fnv1a64(&decoded[0].map_mask)
    );
}
