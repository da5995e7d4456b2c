//! Shared by the API tests: aligned caller memory and a loaded model with a bound engine,
//! all through the C ABI. The `unsafe` calls pass pointers to the buffers a `Session` owns,
//! with their lengths; the buffers outlive the handles (released on drop, before the fields).
#![allow(dead_code)]

use std::ptr;

use quadbev_capi::*;
use quadbev_host::firmware_case::FirmwareCase;

/// Caller memory at an alignment (a `Vec<u8>` only guarantees 1).
pub struct Buf {
    storage: Vec<u8>,
    start: usize,
    len: usize,
}

impl Buf {
    /// `len` zero bytes at an address that is a multiple of `align` (and, with `skew`, that
    /// many bytes past it: a misaligned buffer).
    pub fn new(len: usize, align: usize, skew: usize) -> Self {
        let storage = vec![0u8; len + align + skew];
        let start = storage.as_ptr().align_offset(align) + skew;
        Self {
            storage,
            start,
            len,
        }
    }

    /// A copy of `bytes` at an alignment.
    pub fn from_bytes(bytes: &[u8], align: usize, skew: usize) -> Self {
        let mut b = Self::new(bytes.len(), align, skew);
        b.bytes_mut().copy_from_slice(bytes);
        b
    }

    pub fn ptr(&mut self) -> *mut u8 {
        self.storage[self.start..].as_mut_ptr()
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn bytes(&self) -> &[u8] {
        &self.storage[self.start..self.start + self.len]
    }

    pub fn bytes_mut(&mut self) -> &mut [u8] {
        &mut self.storage[self.start..self.start + self.len]
    }
}

/// A model loaded and an engine bound through the C ABI; the memory is owned here and
/// outlives both handles (they are released on drop).
pub struct Session {
    pub blob: Buf,
    pub storage: Buf,
    pub arena: Buf,
    pub scratch: Buf,
    pub state: Buf,
    pub model: *mut QbModel,
    pub engine: *mut QbEngine,
    pub req: QbRequirements,
}

/// The warp configuration of a case: its last `slots` inputs are the warp grids.
pub fn warp_of(case: &FirmwareCase, inputs: u32) -> QbWarpConfig {
    let g = case.warp.grid;
    QbWarpConfig {
        first_input: inputs - case.warp.slots as u32,
        slots: case.warp.slots as u32,
        x_min: g.x_min,
        y_min: g.y_min,
        cell: g.cell,
        nx: g.nx as u32,
        ny: g.ny as u32,
    }
}

impl Session {
    /// Loads `blob` and binds an engine with the case's warp configuration.
    pub fn new(case: &FirmwareCase) -> Self {
        let mut blob = Buf::from_bytes(&case.blob, 64, 0);
        let mut size = 0usize;
        let s = unsafe { qb_model_storage_size(blob.ptr(), blob.len(), &mut size) };
        assert_eq!(s, QbStatus::QbOk);
        let mut storage = Buf::new(size, QB_STATE_ALIGN, 0);
        let mut model = ptr::null_mut();
        let s = unsafe {
            qb_model_load(
                blob.ptr(),
                blob.len(),
                storage.ptr().cast(),
                size,
                &mut model,
            )
        };
        assert_eq!(s, QbStatus::QbOk);
        let mut req = QbRequirements::default();
        assert_eq!(
            unsafe { qb_model_requirements(model, &mut req) },
            QbStatus::QbOk
        );
        let mut arena = Buf::new(req.arena_bytes, req.arena_align, 0);
        let mut scratch = Buf::new(req.scratch_bytes, req.scratch_align, 0);
        let mut state = Buf::new(req.engine_state_bytes, req.state_align, 0);
        let warp = warp_of(case, req.input_count);
        let mut engine = ptr::null_mut();
        let s = unsafe {
            qb_engine_init(
                model,
                &warp,
                arena.ptr().cast(),
                arena.len(),
                scratch.ptr().cast(),
                scratch.len(),
                state.ptr().cast(),
                state.len(),
                &mut engine,
            )
        };
        assert_eq!(s, QbStatus::QbOk);
        Self {
            blob,
            storage,
            arena,
            scratch,
            state,
            model,
            engine,
            req,
        }
    }

    /// Writes frame `k`'s embedded inputs and pose.
    pub fn set_frame(&mut self, case: &FirmwareCase, k: usize) {
        for (i, d) in case.frames[k].iter().enumerate() {
            let b = d.le_bytes();
            let s =
                unsafe { qb_engine_set_input(self.engine, i as u32, b.as_ptr().cast(), b.len()) };
            assert_eq!(s, QbStatus::QbOk, "input {i} of frame {k}");
        }
        let p = case.warp.poses[k];
        let pose = QbEgoPose {
            x: p.x,
            y: p.y,
            yaw: p.yaw,
        };
        assert_eq!(
            unsafe { qb_engine_set_ego_pose(self.engine, pose) },
            QbStatus::QbOk
        );
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        unsafe {
            qb_engine_release(self.engine);
            qb_model_release(self.model);
        }
    }
}

/// The host crate's report of a C report (for comparison with `FirmwareCase::host_digests`).
pub fn host_report(r: &QbFrameReport) -> quadbev_host::firmware_case::FrameReport {
    let latest = |l: &QbLatest| {
        (l.valid != 0).then_some(quadbev_host::firmware_case::Latest {
            frame: l.frame,
            count: l.count as usize,
            digest: l.digest,
        })
    };
    quadbev_host::firmware_case::FrameReport {
        frame: r.frame,
        mask: r.mask as u8,
        outputs: (0..r.output_count as usize)
            .filter(|&k| r.ran >> k & 1 == 1)
            .map(|k| (k, r.digests[k]))
            .collect(),
        det: latest(&r.det),
        map: latest(&r.map),
        lane: latest(&r.lane),
        occ: latest(&r.occ),
    }
}
