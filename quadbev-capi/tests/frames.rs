//! The C ABI runs the stand-in case (`FirmwareCase::stand_in`: a small graph with the tiny
//! model's interface, history and four decoded heads) frame by frame and reports, bit for
//! bit, what the host engine reports (`FirmwareCase::host_digests`, the loop the Rust
//! firmware runs); the copy-out arrays agree with the report's counts, the raw output views
//! with its digests, and a reset replays the same frames.
//!
//! Safety of the `unsafe` blocks below: each calls the C ABI with pointers to buffers this test
//! owns and keeps alive, of the lengths passed (`Buf`, vectors, locals), or with deliberately
//! bad arguments the call must reject before dereferencing anything (NULL, misaligned,
//! too short, overlapping, never-initialised or released handles over readable memory).

mod common;

use std::ptr;

use common::{host_report, Buf, Session};
use quadbev_capi::*;
use quadbev_core::decode::frame::round_robin_schedule;
use quadbev_core::digest::digest_i8;
use quadbev_host::firmware_case::FirmwareCase;

fn run_all(s: &mut Session, case: &FirmwareCase) -> Vec<QbFrameReport> {
    let mut out = Vec::new();
    for k in 0..case.frames.len() {
        s.set_frame(case, k);
        let mask = u32::from(round_robin_schedule(k as u64).bits());
        assert_eq!(unsafe { qb_engine_run(s.engine, mask) }, QbStatus::QbOk);
        let mut r = std::mem::MaybeUninit::<QbFrameReport>::uninit();
        assert_eq!(
            unsafe { qb_engine_decode(s.engine, r.as_mut_ptr()) },
            QbStatus::QbOk
        );
        let r = unsafe { r.assume_init() };
        check_frame(s, &r);
        out.push(r);
    }
    out
}

/// The copy-outs, raw views and report line of the frame just decoded agree with `r`.
fn check_frame(s: &mut Session, r: &QbFrameReport) {
    let e = s.engine;
    // Report line: the host's text of the same report.
    let mut line = vec![0u8; 1400];
    let mut n = 0usize;
    let st = unsafe { qb_engine_report_line(e, line.as_mut_ptr().cast(), line.len(), &mut n) };
    assert_eq!(st, QbStatus::QbOk);
    assert_eq!(line[n], 0, "NUL-terminated");
    assert_eq!(
        std::str::from_utf8(&line[..n]).unwrap(),
        host_report(r).line()
    );
    // Raw outputs by role: their digests are the report's.
    for role in 1..=12u32 {
        let mut v = std::mem::MaybeUninit::<QbTensorView>::uninit();
        let st = unsafe { qb_engine_output(e, role, v.as_mut_ptr()) };
        let mut info = QbTensorInfo::default();
        assert_eq!(
            unsafe { qb_model_output_info(s.model, role, &mut info) },
            QbStatus::QbOk
        );
        if st == QbStatus::QbErrHeadNotRun {
            assert_eq!(
                r.ran >> role_output(s, role) & 1,
                0,
                "role {role} reported as run"
            );
            continue;
        }
        assert_eq!(st, QbStatus::QbOk, "role {role}");
        let v = unsafe { v.assume_init() };
        assert_eq!(v.info, info);
        let bytes = unsafe { std::slice::from_raw_parts(v.data, v.info.bytes) };
        assert_eq!(
            digest_i8(bytes),
            r.digests[v.output_index as usize],
            "role {role}"
        );
    }
    // Copy-outs: their counts are the report's latest counts (a too-small array says how
    // many, and still fills what fits).
    let mut count = 0usize;
    if r.det.valid != 0 {
        let mut boxes = vec![QbBox::default(); 600];
        let st = unsafe { qb_engine_boxes(e, boxes.as_mut_ptr(), boxes.len(), &mut count) };
        assert_eq!(st, QbStatus::QbOk);
        assert_eq!(count as u64, r.det.count);
        for b in &boxes[..count] {
            assert!((0.0..=1.0).contains(&b.score) && b.size.iter().all(|v| *v > 0.0));
        }
        if count > 1 {
            let mut one = [QbBox::default(); 1];
            let mut c2 = 0usize;
            let st = unsafe { qb_engine_boxes(e, one.as_mut_ptr(), 1, &mut c2) };
            assert_eq!(st, QbStatus::QbErrBufferTooSmall);
            assert_eq!((c2, one[0]), (count, boxes[0]));
        }
    }
    if r.map.valid != 0 {
        let mut cells = vec![QbMapCell::default(); 1 << 16];
        let st = unsafe { qb_engine_map_cells(e, cells.as_mut_ptr(), cells.len(), &mut count) };
        assert_eq!(st, QbStatus::QbOk);
        // The report counts cells per class.
        let per_class: u64 = cells[..count]
            .iter()
            .map(|c| u64::from(c.classes.count_ones()))
            .sum();
        assert_eq!(per_class, r.map.count);
    }
    if r.lane.valid != 0 {
        let mut lanes = vec![QbLane::default(); 64];
        let mut pts = vec![QbLanePoint::default(); 1 << 14];
        let mut np = 0usize;
        let st = unsafe {
            qb_engine_lanes(
                e,
                lanes.as_mut_ptr(),
                64,
                pts.as_mut_ptr(),
                pts.len(),
                &mut count,
                &mut np,
            )
        };
        assert_eq!(st, QbStatus::QbOk);
        assert_eq!(count as u64, r.lane.count);
        let sum: u32 = lanes[..count].iter().map(|l| l.point_count).sum();
        assert_eq!(sum as usize, np);
        for (i, l) in lanes[..count].iter().enumerate() {
            let first = l.first_point as usize;
            assert!(pts[first..first + l.point_count as usize]
                .iter()
                .all(|p| p.lane == i as u32));
        }
    }
    if r.occ.valid != 0 {
        let mut vox = vec![QbVoxel::default(); 1 << 20];
        let st = unsafe { qb_engine_voxels(e, vox.as_mut_ptr(), vox.len(), &mut count) };
        assert_eq!(st, QbStatus::QbOk);
        assert_eq!(count as u64, r.occ.count);
        let mut g = QbHeadGrid::default();
        let st = unsafe { qb_model_head_grid(s.model, QbHead::QbHeadOcc as u32, &mut g) };
        assert_eq!(st, QbStatus::QbOk);
        assert!(vox[..count]
            .iter()
            .all(|v| v.row < g.rows && v.col < g.cols && v.z < g.nz && v.class_id != g.free_class));
    }
}

/// The graph output index of a role in the stand-in: its outputs are the twelve decoded
/// roles in code order (`HEAD_OUTPUTS`).
fn role_output(_: &Session, role: u32) -> u32 {
    role - 1
}

#[test]
fn stand_in_through_the_c_abi_is_bit_exact_with_the_host() {
    let case = FirmwareCase::stand_in().unwrap();
    let want = case.host_digests(round_robin_schedule).unwrap();
    let mut s = Session::new(&case);
    let got = run_all(&mut s, &case);
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(&want) {
        assert_eq!(host_report(g), *w, "frame {}", w.frame);
    }
    // Every head decoded at least once, with something found by the last frame.
    let last = got.last().unwrap();
    for l in [last.det, last.map, last.lane, last.occ] {
        assert!(l.valid != 0);
    }
    // A reset forgets history and results: the same frames give the same reports.
    assert_eq!(unsafe { qb_engine_reset(s.engine) }, QbStatus::QbOk);
    let mut v = std::mem::MaybeUninit::<QbTensorView>::uninit();
    assert_eq!(
        unsafe { qb_engine_output(s.engine, 1, v.as_mut_ptr()) },
        QbStatus::QbErrNoFrame
    );
    let mut n = 0usize;
    assert_eq!(
        unsafe { qb_engine_boxes(s.engine, ptr::null_mut(), 0, &mut n) },
        QbStatus::QbErrNoFrame
    );
    let again = run_all(&mut s, &case);
    assert_eq!(again, got);
}

#[test]
fn requirements_match_the_model_and_the_layout_formulas() {
    let case = FirmwareCase::stand_in().unwrap();
    let s = Session::new(&case);
    let r = s.req;
    assert_eq!(
        r.input_count as usize,
        case.frames[0].len() + case.warp.slots
    );
    assert_eq!(r.output_count, 12);
    assert_eq!(r.decoded_heads, QB_HEAD_ALL);
    assert_eq!(
        r.engine_state_bytes,
        QB_ENGINE_FIXED_BYTES + 2 * r.lane_cells + r.map_cells + r.occ_voxels
    );
    assert_eq!(r.state_align, QB_STATE_ALIGN);
    // Model storage: the header slot plus the per-tensor slots.
    let n = (s.storage.len() - QB_MODEL_HEADER_BYTES) / QB_MODEL_BYTES_PER_TENSOR;
    assert_eq!(
        s.storage.len(),
        QB_MODEL_HEADER_BYTES + n * QB_MODEL_BYTES_PER_TENSOR
    );
    assert!(n > 10);
    // Inputs: the embedded ones as the case has them, the warp grids i32.
    for (i, d) in case.frames[0].iter().enumerate() {
        let mut info = QbTensorInfo::default();
        assert_eq!(
            unsafe { qb_model_input_info(s.model, i as u32, &mut info) },
            QbStatus::QbOk
        );
        assert_eq!(info.bytes, d.le_bytes().len());
    }
    let mut info = QbTensorInfo::default();
    let last = r.input_count - 1;
    assert_eq!(
        unsafe { qb_model_input_info(s.model, last, &mut info) },
        QbStatus::QbOk
    );
    assert_eq!(info.elem, QbElem::QbElemI32 as u32);
}

/// `qb_engine_set_pixels` is for `int8` inputs with zero point -128 only (the quantizer's
/// camera input; its positive path runs in the C host example on `tiny`): the stand-in's
/// image input has zero point 0 and is refused, its bytes unchanged.
#[test]
fn pixels_need_an_int8_input_with_zero_point_minus_128() {
    let case = FirmwareCase::stand_in().unwrap();
    let mut s = Session::new(&case);
    let mut info = QbTensorInfo::default();
    assert_eq!(
        unsafe { qb_model_input_info(s.model, 0, &mut info) },
        QbStatus::QbOk
    );
    assert_eq!((info.elem, info.zero_point), (QbElem::QbElemI8 as u32, 0));
    let px = vec![7u8; info.bytes];
    let st = unsafe { qb_engine_set_pixels(s.engine, 0, px.as_ptr(), px.len()) };
    assert_eq!(st, QbStatus::QbErrInvalidArgument);
    // The frame set before is intact: the run reports what the host reports for frame 0.
    s.set_frame(&case, 0);
    let st = unsafe { qb_engine_set_pixels(s.engine, 0, px.as_ptr(), px.len()) };
    assert_eq!(st, QbStatus::QbErrInvalidArgument);
    let mask = u32::from(round_robin_schedule(0).bits());
    assert_eq!(unsafe { qb_engine_run(s.engine, mask) }, QbStatus::QbOk);
    let mut r = std::mem::MaybeUninit::<QbFrameReport>::uninit();
    assert_eq!(
        unsafe { qb_engine_decode(s.engine, r.as_mut_ptr()) },
        QbStatus::QbOk
    );
    let want = case.host_digests(round_robin_schedule).unwrap();
    assert_eq!(host_report(&unsafe { r.assume_init() }), want[0]);
}

/// An engine's memory, bound to a shared model (raw pointers, moved to a thread).
struct Bound {
    _mem: [Buf; 3],
    engine: *mut QbEngine,
}

// Safety: the engine and its memory move to one thread together and are used there only;
// the shared model is only read by `qb_engine_*` calls other than init and release (the
// header's thread-safety statement under test).
unsafe impl Send for Bound {}

/// Two engines over one model run the case's frames on two threads at once, each reporting
/// what the host reports (the header's thread-safety statement: engines over one model may
/// run concurrently; binding and releasing them is serialised, here on the main thread).
#[test]
fn engines_over_one_model_run_on_two_threads() {
    let case = FirmwareCase::stand_in().unwrap();
    let want = case.host_digests(round_robin_schedule).unwrap();
    let s = Session::new(&case);
    let warp = common::warp_of(&case, s.req.input_count);
    let bound: Vec<Bound> = (0..2)
        .map(|_| {
            let r = s.req;
            let mut mem = [
                Buf::new(r.arena_bytes, r.arena_align, 0),
                Buf::new(r.scratch_bytes, r.scratch_align, 0),
                Buf::new(r.engine_state_bytes, r.state_align, 0),
            ];
            let mut e = ptr::null_mut();
            let st = unsafe {
                qb_engine_init(
                    s.model,
                    &warp,
                    mem[0].ptr().cast(),
                    mem[0].len(),
                    mem[1].ptr().cast(),
                    mem[1].len(),
                    mem[2].ptr().cast(),
                    mem[2].len(),
                    &mut e,
                )
            };
            assert_eq!(st, QbStatus::QbOk);
            Bound {
                _mem: mem,
                engine: e,
            }
        })
        .collect();
    let threads: Vec<_> = bound
        .into_iter()
        .map(|b| {
            let case = case.clone();
            std::thread::spawn(move || {
                let mut got = Vec::new();
                for k in 0..case.frames.len() {
                    for (i, d) in case.frames[k].iter().enumerate() {
                        let bytes = d.le_bytes();
                        let st = unsafe {
                            qb_engine_set_input(
                                b.engine,
                                i as u32,
                                bytes.as_ptr().cast(),
                                bytes.len(),
                            )
                        };
                        assert_eq!(st, QbStatus::QbOk);
                    }
                    let p = case.warp.poses[k];
                    let pose = QbEgoPose {
                        x: p.x,
                        y: p.y,
                        yaw: p.yaw,
                    };
                    assert_eq!(
                        unsafe { qb_engine_set_ego_pose(b.engine, pose) },
                        QbStatus::QbOk
                    );
                    let mask = u32::from(round_robin_schedule(k as u64).bits());
                    assert_eq!(unsafe { qb_engine_run(b.engine, mask) }, QbStatus::QbOk);
                    let mut r = std::mem::MaybeUninit::<QbFrameReport>::uninit();
                    assert_eq!(
                        unsafe { qb_engine_decode(b.engine, r.as_mut_ptr()) },
                        QbStatus::QbOk
                    );
                    got.push(host_report(&unsafe { r.assume_init() }));
                }
                (b, got)
            })
        })
        .collect();
    for t in threads {
        let (b, got) = t.join().expect("engine thread");
        assert_eq!(got, want);
        assert_eq!(unsafe { qb_engine_release(b.engine) }, QbStatus::QbOk);
    }
}

/// A model that reads its image input in place (the stand-in with the image tensor external):
/// through the C ABI, `qb_engine_set_input_in_place` with the caller's buffer gives the
/// host's reports frame by frame; the input is refused by `qb_engine_set_input`, a buffer of
/// the wrong length or an input the model copies is refused, and a run with no buffer set
/// (after a reset) fails.
#[test]
fn an_image_read_in_place_through_the_c_abi_is_bit_exact_with_the_host() {
    use quadbev_host::firmware_case::stand_in::StandIn;
    let mut si = StandIn::with_outputs(&quadbev_host::outputs::HEAD_OUTPUTS).unwrap();
    let img = si.builder.inputs[0];
    si.builder.tensors[img].external = true;
    let case = si.case().unwrap();
    let want = case.host_digests(round_robin_schedule).unwrap();
    let s = Session::new(&case);
    let (m, e) = (s.model, s.engine);
    let (mut a, mut b) = (7u32, 7u32);
    assert_eq!(
        unsafe { qb_model_input_in_place(m, 0, &mut a) },
        QbStatus::QbOk
    );
    assert_eq!(
        unsafe { qb_model_input_in_place(m, 1, &mut b) },
        QbStatus::QbOk
    );
    assert_eq!((a, b), (1, 0));
    assert_eq!(
        unsafe { qb_model_input_in_place(m, 9, &mut a) },
        QbStatus::QbErrInvalidArgument
    );
    // Camera buffers that stay where they are for the whole run.
    let images: Vec<Vec<u8>> = (0..case.frames.len())
        .map(|k| case.frames[k][0].le_bytes())
        .collect();
    let grid = case.frames[0].get(1).map(|d| d.le_bytes());
    assert!(grid.is_none(), "the stand-in embeds only its image");
    let n = images[0].len();
    let set = |k: usize, len: usize| unsafe {
        qb_engine_set_input_in_place(e, 0, images[k].as_ptr().cast(), len)
    };
    assert_eq!(
        unsafe { qb_engine_set_input(e, 0, images[0].as_ptr().cast(), n) },
        QbStatus::QbErrInvalidArgument
    );
    assert_eq!(set(0, n - 1), QbStatus::QbErrBufferTooSmall);
    assert_eq!(set(0, n + 1), QbStatus::QbErrInvalidArgument);
    let grid_bytes = vec![0u8; 8 * 8 * 2 * 4];
    assert_eq!(
        unsafe { qb_engine_set_input_in_place(e, 1, grid_bytes.as_ptr().cast(), grid_bytes.len()) },
        QbStatus::QbErrInvalidArgument
    );
    let mut got = Vec::new();
    for k in 0..case.frames.len() {
        assert_eq!(set(k, n), QbStatus::QbOk);
        let p = case.warp.poses[k];
        let pose = QbEgoPose {
            x: p.x,
            y: p.y,
            yaw: p.yaw,
        };
        assert_eq!(unsafe { qb_engine_set_ego_pose(e, pose) }, QbStatus::QbOk);
        let mask = u32::from(round_robin_schedule(k as u64).bits());
        assert_eq!(unsafe { qb_engine_run(e, mask) }, QbStatus::QbOk);
        let mut r = std::mem::MaybeUninit::<QbFrameReport>::uninit();
        assert_eq!(
            unsafe { qb_engine_decode(e, r.as_mut_ptr()) },
            QbStatus::QbOk
        );
        got.push(host_report(&unsafe { r.assume_init() }));
    }
    assert_eq!(got, want);
    // A reset forgets the buffer: a run without one set fails.
    assert_eq!(unsafe { qb_engine_reset(e) }, QbStatus::QbOk);
    assert_ne!(unsafe { qb_engine_run(e, 1) }, QbStatus::QbOk);
}
