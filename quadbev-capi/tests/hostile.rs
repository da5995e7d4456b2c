//! Hostile arguments through the C ABI: each gets its own status code, never a crash, and
//! leaves no live handle behind. NULL pointers, misaligned and too-small storage, an
//! uninitialised, released, copied or wrong-kind handle, overlapping regions, corrupted,
//! truncated and misaligned blobs, out-of-range indices, roles, heads and masks, calls out of
//! order; and every status code has its own message.
//!
//! Safety of the `unsafe` blocks below: each calls the C ABI with pointers to buffers this test
//! owns and keeps alive, of the lengths passed (`Buf`, vectors, locals), or with deliberately
//! bad arguments the call must reject before dereferencing anything (NULL, misaligned,
//! too short, overlapping, never-initialised or released handles over readable memory).

mod common;

use std::ffi::CStr;
use std::ptr;

use common::{warp_of, Buf, Session};
use quadbev_capi::*;
use quadbev_host::firmware_case::FirmwareCase;

use QbStatus::*;

fn storage_size(blob: &mut Buf) -> (QbStatus, usize) {
    let mut n = 0usize;
    let s = unsafe { qb_model_storage_size(blob.ptr(), blob.len(), &mut n) };
    (s, n)
}

fn load(blob: &mut Buf, storage: &mut Buf) -> (QbStatus, *mut QbModel) {
    let mut m = ptr::null_mut();
    let s = unsafe {
        qb_model_load(
            blob.ptr(),
            blob.len(),
            storage.ptr().cast(),
            storage.len(),
            &mut m,
        )
    };
    (s, m)
}

#[test]
fn every_status_has_its_own_static_message() {
    let mut seen = std::collections::HashSet::new();
    for (i, s) in error::ALL_STATUS.iter().enumerate() {
        assert_eq!(*s as i32, i as i32, "codes are dense from 0");
        let m = unsafe { CStr::from_ptr(qb_error_message(*s as i32)) };
        let m = m.to_str().unwrap();
        assert!(!m.is_empty() && seen.insert(m.to_owned()), "{s:?}: {m}");
    }
    for bad in [-1, error::ALL_STATUS.len() as i32, i32::MAX, i32::MIN] {
        let m = unsafe { CStr::from_ptr(qb_error_message(bad)) };
        assert_eq!(m.to_str().unwrap(), "unknown status code");
    }
    assert_eq!(qb_abi_version(), QB_ABI_VERSION);
}

#[test]
fn blob_and_model_storage_are_checked() {
    let case = FirmwareCase::stand_in().unwrap();
    let mut blob = Buf::from_bytes(&case.blob, 64, 0);
    let (s, size) = storage_size(&mut blob);
    assert_eq!(s, QbOk);
    // NULL blob, NULL out-pointers.
    let mut n = 0usize;
    assert_eq!(
        unsafe { qb_model_storage_size(ptr::null(), 100, &mut n) },
        QbErrNullPointer
    );
    assert_eq!(
        unsafe { qb_model_storage_size(blob.ptr(), blob.len(), ptr::null_mut()) },
        QbErrNullPointer
    );
    let mut storage = Buf::new(size, QB_STATE_ALIGN, 0);
    let mut m = ptr::null_mut();
    assert_eq!(
        unsafe { qb_model_load(blob.ptr(), blob.len(), ptr::null_mut(), size, &mut m) },
        QbErrNullPointer
    );
    assert_eq!(
        unsafe {
            qb_model_load(
                blob.ptr(),
                blob.len(),
                storage.ptr().cast(),
                size,
                ptr::null_mut(),
            )
        },
        QbErrNullPointer
    );
    // Misaligned and too-small storage.
    let mut skewed = Buf::new(size, QB_STATE_ALIGN, 8);
    assert_eq!(load(&mut blob, &mut skewed).0, QbErrMisaligned);
    let mut small = Buf::new(size - 1, QB_STATE_ALIGN, 0);
    assert_eq!(load(&mut blob, &mut small).0, QbErrBufferTooSmall);
    // Misaligned, truncated, corrupted blobs; a blob of another major version.
    let mut skew = Buf::from_bytes(&case.blob, 64, 4);
    assert_eq!(storage_size(&mut skew).0, QbErrBlobMisaligned);
    assert_eq!(load(&mut skew, &mut storage).0, QbErrBlobMisaligned);
    let mut short = Buf::from_bytes(&case.blob[..case.blob.len() - 16], 64, 0);
    assert_eq!(load(&mut short, &mut storage).0, QbErrBlobCorrupt);
    let mut tiny = Buf::from_bytes(&case.blob[..8], 64, 0);
    assert_eq!(storage_size(&mut tiny).0, QbErrBlobCorrupt);
    for at in [0, 20, case.blob.len() / 2, case.blob.len() - 1] {
        let mut bad = case.blob.clone();
        bad[at] ^= 0x40;
        let mut bad = Buf::from_bytes(&bad, 64, 0);
        let s = load(&mut bad, &mut storage).0;
        assert!(
            matches!(s, QbErrBlobCorrupt | QbErrBlobVersion),
            "byte {at}: {s:?}"
        );
    }
    // Storage overlapping the blob.
    let mut both = Buf::new(case.blob.len() + size, 64, 0);
    both.bytes_mut()[..case.blob.len()].copy_from_slice(&case.blob);
    let p = both.ptr();
    let mut m = ptr::null_mut();
    let s = unsafe { qb_model_load(p, case.blob.len(), p.add(64).cast(), size, &mut m) };
    assert_eq!(s, QbErrOverlap);
    // Nothing above left a live model: the storage is not busy, a load works, a second load
    // into the live storage is refused, and the handle dies with release.
    let (s, model) = load(&mut blob, &mut storage);
    assert_eq!(s, QbOk);
    assert_eq!(load(&mut blob, &mut storage).0, QbErrBusy);
    let mut req = QbRequirements::default();
    assert_eq!(unsafe { qb_model_requirements(model, &mut req) }, QbOk);
    assert_eq!(unsafe { qb_model_release(model) }, QbOk);
    assert_eq!(
        unsafe { qb_model_requirements(model, &mut req) },
        QbErrBadHandle
    );
    assert_eq!(unsafe { qb_model_release(model) }, QbErrBadHandle);
}

#[test]
fn handles_are_checked() {
    let case = FirmwareCase::stand_in().unwrap();
    let mut s = Session::new(&case);
    let mut req = QbRequirements::default();
    // NULL, misaligned, never initialised (zeroed and random storage), another kind.
    assert_eq!(
        unsafe { qb_model_requirements(ptr::null(), &mut req) },
        QbErrNullPointer
    );
    let skew = unsafe { s.storage.ptr().add(4) }.cast::<QbModel>();
    assert_eq!(
        unsafe { qb_model_requirements(skew, &mut req) },
        QbErrMisaligned
    );
    let mut zero = Buf::new(4096, QB_STATE_ALIGN, 0);
    let zm = zero.ptr().cast::<QbModel>();
    assert_eq!(
        unsafe { qb_model_requirements(zm, &mut req) },
        QbErrBadHandle
    );
    let mut noise = Buf::new(QB_ENGINE_FIXED_BYTES, QB_STATE_ALIGN, 0);
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    for b in noise.bytes_mut() {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        *b = x as u8;
    }
    let ne = noise.ptr().cast::<QbEngine>();
    assert_eq!(unsafe { qb_engine_run(ne, 1) }, QbErrBadHandle);
    assert_eq!(
        unsafe { qb_engine_run(zero.ptr().cast(), 1) },
        QbErrBadHandle
    );
    assert_eq!(
        unsafe { qb_engine_run(s.model.cast(), 1) },
        QbErrBadHandle,
        "model as engine"
    );
    assert_eq!(
        unsafe { qb_model_requirements(s.engine.cast(), &mut req) },
        QbErrBadHandle
    );
    // A copy of a live state is not a live engine (its own address differs).
    let mut copy = Buf::from_bytes(s.state.bytes(), QB_STATE_ALIGN, 0);
    assert_eq!(
        unsafe { qb_engine_run(copy.ptr().cast(), 1) },
        QbErrBadHandle
    );
    // A model with an engine cannot be released; the engine state cannot be reused live.
    assert_eq!(unsafe { qb_model_release(s.model) }, QbErrBusy);
    let mut e2 = ptr::null_mut();
    let st = unsafe {
        qb_engine_init(
            s.model,
            ptr::null(),
            s.arena.ptr().cast(),
            s.arena.len(),
            s.scratch.ptr().cast(),
            s.scratch.len(),
            s.state.ptr().cast(),
            s.state.len(),
            &mut e2,
        )
    };
    // The state holds a live engine.
    assert_eq!(st, QbErrBusy);
    let mut arena2 = Buf::new(s.req.arena_bytes, s.req.arena_align, 0);
    let mut scratch2 = Buf::new(s.req.scratch_bytes, 2, 0);
    let st = unsafe {
        qb_engine_init(
            s.model,
            ptr::null(),
            arena2.ptr().cast(),
            arena2.len(),
            scratch2.ptr().cast(),
            scratch2.len(),
            s.state.ptr().cast(),
            s.state.len(),
            &mut e2,
        )
    };
    assert_eq!(st, QbErrBusy);
    // Released engine: dead handle, model releasable.
    let e = s.engine;
    assert_eq!(unsafe { qb_engine_release(e) }, QbOk);
    assert_eq!(unsafe { qb_engine_run(e, 1) }, QbErrBadHandle);
    assert_eq!(unsafe { qb_engine_release(e) }, QbErrBadHandle);
    assert_eq!(unsafe { qb_model_release(s.model) }, QbOk);
    // `Session::drop` releases again: both calls now fail harmlessly.
}

/// `qb_engine_init` with every region given by the caller.
struct Init {
    arena: Buf,
    scratch: Buf,
    state: Buf,
}

impl Init {
    fn new(req: &QbRequirements) -> Self {
        Self {
            arena: Buf::new(req.arena_bytes, req.arena_align, 0),
            scratch: Buf::new(req.scratch_bytes, req.scratch_align, 0),
            state: Buf::new(req.engine_state_bytes, req.state_align, 0),
        }
    }

    fn run(&mut self, model: *mut QbModel, warp: *const QbWarpConfig) -> (QbStatus, *mut QbEngine) {
        let mut e = ptr::null_mut();
        let s = unsafe {
            qb_engine_init(
                model,
                warp,
                self.arena.ptr().cast(),
                self.arena.len(),
                self.scratch.ptr().cast(),
                self.scratch.len(),
                self.state.ptr().cast(),
                self.state.len(),
                &mut e,
            )
        };
        (s, e)
    }
}

#[test]
fn engine_regions_and_warp_are_checked() {
    let case = FirmwareCase::stand_in().unwrap();
    let mut blob = Buf::from_bytes(&case.blob, 64, 0);
    let (_, size) = storage_size(&mut blob);
    let mut storage = Buf::new(size, QB_STATE_ALIGN, 0);
    let (_, model) = load(&mut blob, &mut storage);
    let mut req = QbRequirements::default();
    assert_eq!(unsafe { qb_model_requirements(model, &mut req) }, QbOk);
    let warp = warp_of(&case, req.input_count);
    let r = req;
    for (what, want, edit) in [
        (
            "arena short",
            QbErrBufferTooSmall,
            Box::new(|i: &mut Init| i.arena = Buf::new(r.arena_bytes - 1, r.arena_align, 0))
                as Box<dyn Fn(&mut Init)>,
        ),
        (
            "arena misaligned",
            QbErrMisaligned,
            Box::new(|i: &mut Init| {
                i.arena = Buf::new(r.arena_bytes, r.arena_align, r.arena_align / 2)
            }),
        ),
        (
            "scratch short",
            QbErrBufferTooSmall,
            Box::new(|i: &mut Init| i.scratch = Buf::new(r.scratch_bytes - 2, 2, 0)),
        ),
        (
            "scratch odd",
            QbErrMisaligned,
            Box::new(|i: &mut Init| i.scratch = Buf::new(r.scratch_bytes, 2, 1)),
        ),
        (
            "state short",
            QbErrBufferTooSmall,
            Box::new(|i: &mut Init| i.state = Buf::new(r.engine_state_bytes - 1, 16, 0)),
        ),
        (
            "state misaligned",
            QbErrMisaligned,
            Box::new(|i: &mut Init| i.state = Buf::new(r.engine_state_bytes, 16, 8)),
        ),
    ] {
        let mut i = Init::new(&req);
        edit(&mut i);
        assert_eq!(i.run(model, &warp).0, want, "{what}");
    }
    // NULL regions and out-pointer; the model storage or the blob as the arena.
    let mut i = Init::new(&req);
    let mut e = ptr::null_mut();
    let st = unsafe {
        qb_engine_init(
            model,
            &warp,
            ptr::null_mut(),
            r.arena_bytes,
            i.scratch.ptr().cast(),
            i.scratch.len(),
            i.state.ptr().cast(),
            i.state.len(),
            &mut e,
        )
    };
    assert_eq!(st, QbErrNullPointer);
    let st = unsafe {
        qb_engine_init(
            model,
            &warp,
            i.arena.ptr().cast(),
            i.arena.len(),
            i.scratch.ptr().cast(),
            i.scratch.len(),
            i.state.ptr().cast(),
            i.state.len(),
            ptr::null_mut(),
        )
    };
    assert_eq!(st, QbErrNullPointer);
    let st = unsafe {
        qb_engine_init(
            model,
            &warp,
            i.arena.ptr().cast(),
            i.arena.len(),
            i.scratch.ptr().cast(),
            i.scratch.len(),
            i.arena.ptr().cast(),
            i.state.len(),
            &mut e,
        )
    };
    assert!(
        matches!(st, QbErrOverlap | QbErrMisaligned),
        "state inside the arena: {st:?}"
    );
    let st = unsafe {
        qb_engine_init(
            model,
            &warp,
            storage.ptr().cast(),
            i.arena.len(),
            i.scratch.ptr().cast(),
            i.scratch.len(),
            i.state.ptr().cast(),
            i.state.len(),
            &mut e,
        )
    };
    assert!(
        matches!(st, QbErrOverlap | QbErrMisaligned),
        "model storage as arena: {st:?}"
    );
    // Bad warp configurations.
    for (what, w) in [
        ("no slots", QbWarpConfig { slots: 0, ..warp }),
        ("too many slots", QbWarpConfig { slots: 17, ..warp }),
        (
            "past the inputs",
            QbWarpConfig {
                first_input: warp.first_input + 1,
                ..warp
            },
        ),
        (
            "not the grid's size",
            QbWarpConfig {
                nx: warp.nx + 1,
                ..warp
            },
        ),
        (
            "an image input",
            QbWarpConfig {
                first_input: 0,
                slots: 1,
                ..warp
            },
        ),
    ] {
        assert_eq!(
            Init::new(&req).run(model, &w).0,
            QbErrInvalidArgument,
            "{what}"
        );
    }
    // None of the failures bound an engine: the model is releasable.
    assert_eq!(unsafe { qb_model_release(model) }, QbOk);
}

#[test]
fn calls_out_of_range_or_out_of_order_are_errors() {
    let case = FirmwareCase::stand_in().unwrap();
    let mut s = Session::new(&case);
    let e = s.engine;
    let mut v = std::mem::MaybeUninit::<QbTensorView>::uninit();
    let mut n = 0usize;
    // Before any frame.
    assert_eq!(
        unsafe { qb_engine_output(e, 1, v.as_mut_ptr()) },
        QbErrNoFrame
    );
    assert_eq!(
        unsafe { qb_engine_decode(e, ptr::null_mut()) },
        QbErrNoFrame
    );
    let mut line = [0 as std::ffi::c_char; 64];
    assert_eq!(
        unsafe { qb_engine_report_line(e, line.as_mut_ptr(), 64, &mut n) },
        QbErrNoFrame
    );
    assert_eq!(
        unsafe { qb_engine_voxels(e, ptr::null_mut(), 0, &mut n) },
        QbErrNoFrame
    );
    // Inputs: index, length, kind, NULL, a source inside the arena.
    let img = case.frames[0][0].le_bytes();
    assert_eq!(
        unsafe { qb_engine_set_input(e, 99, img.as_ptr().cast(), img.len()) },
        QbErrInvalidArgument
    );
    assert_eq!(
        unsafe { qb_engine_set_input(e, 0, img.as_ptr().cast(), img.len() - 1) },
        QbErrBufferTooSmall
    );
    assert_eq!(
        unsafe { qb_engine_set_input(e, 0, img.as_ptr().cast(), img.len() + 1) },
        QbErrInvalidArgument
    );
    assert_eq!(
        unsafe { qb_engine_set_input(e, 0, ptr::null(), img.len()) },
        QbErrNullPointer
    );
    let inside = s.arena.ptr();
    assert_eq!(
        unsafe { qb_engine_set_input(e, 0, inside.cast(), img.len()) },
        QbErrOverlap
    );
    let last = s.req.input_count - 1;
    assert_eq!(
        unsafe { qb_engine_set_pixels(e, last, img.as_ptr(), img.len()) },
        QbErrInvalidArgument,
        "pixels into a warp grid"
    );
    // Poses: not finite, beyond the yaw limit.
    for p in [
        QbEgoPose {
            x: f32::NAN,
            y: 0.0,
            yaw: 0.0,
        },
        QbEgoPose {
            x: 0.0,
            y: f32::INFINITY,
            yaw: 0.0,
        },
        QbEgoPose {
            x: 0.0,
            y: 0.0,
            yaw: 1.0e6,
        },
    ] {
        assert_eq!(
            unsafe { qb_engine_set_ego_pose(e, p) },
            QbErrInvalidArgument,
            "{p:?}"
        );
    }
    // Masks with bits beyond the four heads.
    for m in [16, 0x100, u32::MAX] {
        assert_eq!(
            unsafe { qb_engine_run(e, m) },
            QbErrInvalidArgument,
            "mask {m:#x}"
        );
    }
    // A frame with the map head only: detection outputs are not valid, the map's are.
    s.set_frame(&case, 0);
    assert_eq!(unsafe { qb_engine_run(e, QbHead::QbHeadMap as u32) }, QbOk);
    assert_eq!(
        unsafe { qb_engine_output(e, QbRole::QbRoleDetHeatmap as u32, v.as_mut_ptr()) },
        QbErrHeadNotRun
    );
    assert_eq!(
        unsafe { qb_engine_output(e, QbRole::QbRoleMapLogits as u32, v.as_mut_ptr()) },
        QbOk
    );
    for role in [0, 13, 255, u32::MAX] {
        assert_eq!(
            unsafe { qb_engine_output(e, role, v.as_mut_ptr()) },
            QbErrInvalidArgument,
            "role {role}"
        );
    }
    assert_eq!(
        unsafe { qb_engine_output(e, 7, ptr::null_mut()) },
        QbErrNullPointer
    );
    let skew = unsafe { v.as_mut_ptr().cast::<u8>().add(1) }.cast::<QbTensorView>();
    assert_eq!(unsafe { qb_engine_output(e, 7, skew) }, QbErrMisaligned);
    // Decoded: map cells exist, detection has no result yet.
    assert_eq!(unsafe { qb_engine_decode(e, ptr::null_mut()) }, QbOk);
    assert_eq!(
        unsafe { qb_engine_boxes(e, ptr::null_mut(), 0, &mut n) },
        QbErrNoFrame
    );
    let st = unsafe { qb_engine_map_cells(e, ptr::null_mut(), 0, &mut n) };
    assert!(
        st == QbOk && n == 0 || st == QbErrBufferTooSmall && n > 0,
        "{st:?} {n}"
    );
    assert_eq!(
        unsafe { qb_engine_map_cells(e, ptr::null_mut(), 5, &mut n) },
        QbErrNullPointer
    );
    assert_eq!(
        unsafe { qb_engine_map_cells(e, ptr::null_mut(), 0, ptr::null_mut()) },
        QbErrNullPointer
    );
    // The report line needs room for the line and its NUL.
    assert_eq!(
        unsafe { qb_engine_report_line(e, line.as_mut_ptr(), 8, &mut n) },
        QbErrBufferTooSmall
    );
    assert_eq!(line[0], 0, "an empty string after a too-small buffer");
    assert_eq!(
        unsafe { qb_engine_report_line(e, ptr::null_mut(), 64, &mut n) },
        QbErrNullPointer
    );
    // Head grids: one head value at a time, decoded heads only.
    let mut g = QbHeadGrid::default();
    for h in [0, 3, 16, u32::MAX] {
        assert_eq!(
            unsafe { qb_model_head_grid(s.model, h, &mut g) },
            QbErrInvalidArgument,
            "head {h}"
        );
    }
    assert_eq!(unsafe { qb_model_head_grid(s.model, 2, &mut g) }, QbOk);
    assert!(g.rows > 0 && g.cols > 0 && g.cell > 0.0);
}

#[test]
fn engine_without_warp_refuses_poses() {
    let case = FirmwareCase::stand_in().unwrap();
    let mut blob = Buf::from_bytes(&case.blob, 64, 0);
    let (_, size) = storage_size(&mut blob);
    let mut storage = Buf::new(size, QB_STATE_ALIGN, 0);
    let (_, model) = load(&mut blob, &mut storage);
    let mut req = QbRequirements::default();
    assert_eq!(unsafe { qb_model_requirements(model, &mut req) }, QbOk);
    let mut i = Init::new(&req);
    let (st, e) = i.run(model, ptr::null());
    assert_eq!(st, QbOk);
    let p = QbEgoPose::default();
    assert_eq!(unsafe { qb_engine_set_ego_pose(e, p) }, QbErrNoWarp);
    assert_eq!(unsafe { qb_engine_release(e) }, QbOk);
    assert_eq!(unsafe { qb_model_release(model) }, QbOk);
}
