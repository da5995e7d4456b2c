//! The engine handle: a model bound to the caller's arena, conv scratch and engine state;
//! inputs, ego pose, one frame with a head mask, head outputs by role.
//!
//! A `QbEngine` lives at the start of the caller's engine state (size and alignment from
//! `qb_model_requirements`); the frame decoder's buffers follow it. Arena,
//! scratch and state must stay in place until `qb_engine_release`.

use core::ffi::c_void;
use core::mem::{align_of, size_of};
use core::ptr::{addr_of, addr_of_mut};

use quadbev_core::bev::ego::{motion_grid_bytes, EgoPose, WarpGrid};
use quadbev_core::decode::frame::{DecodeBuffers, FrameDecoder, FrameReport};
use quadbev_core::exec::graph::{Elem, MAX_IO};
use quadbev_core::exec::{Engine, HeadMask, Input, Model, TensorDesc};
use quadbev_core::model::heads::Role;

use crate::error::{run_status, status, QbResult, QbStatus};
use crate::layout::{
    Boxes, Lanes, QB_MAX_BOXES, QB_MAX_HISTORY, QB_MAX_LANES, QB_MAX_LANE_CLUSTERS,
    QB_MAX_LANE_POINTS, QB_MAX_TOP_K, QB_STATE_ALIGN,
};
use crate::model::{model_mut, tensor_info, QbModel, QbTensorInfo, QB_HEAD_ALL};
use crate::ptr::{non_null, out_ptr, put, Region};
use crate::QB_ABI_VERSION;

/// Magic of a live engine handle (`"QENG"`).
const ENGINE_MAGIC: u32 = u32::from_le_bytes(*b"QENG");

/// The frame decoder at this library's capacities.
///
/// cbindgen:ignore
pub(crate) type Decoder = FrameDecoder<
    'static,
    QB_MAX_TOP_K,
    QB_MAX_LANE_CLUSTERS,
    QB_MAX_BOXES,
    QB_MAX_LANES,
    QB_MAX_LANE_POINTS,
>;

/// Where the history's warp grids go and the BEV grid they are computed on.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct QbWarpConfig {
    /// Graph input of history slot 1 (the previous frame); slot `h` is input
    /// `first_input + h - 1`.
    pub first_input: u32,
    /// History slots (graph inputs that are warp grids), at most `QB_MAX_HISTORY`.
    pub slots: u32,
    /// Lower x bound of the BEV grid (metres, ego x forward).
    pub x_min: f32,
    /// Lower y bound (metres, ego y left).
    pub y_min: f32,
    /// Cell size (metres).
    pub cell: f32,
    /// Cells along x (columns).
    pub nx: u32,
    /// Cells along y (rows).
    pub ny: u32,
}

/// An ego pose in the world frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct QbEgoPose {
    /// x, metres.
    pub x: f32,
    /// y, metres.
    pub y: f32,
    /// Heading, radians, counter-clockwise from world x.
    pub yaw: f32,
}

/// A read-only view of one graph output in the arena.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct QbTensorView {
    /// The bytes (`info.bytes` of them); valid until the next `qb_engine_run`,
    /// `qb_engine_reset` or `qb_engine_release` on the engine.
    pub data: *const i8,
    /// Graph output index.
    pub output_index: u32,
    /// Shape and quantization.
    pub info: QbTensorInfo,
}

/// The history's warp configuration, checked.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Warp {
    first: usize,
    slots: usize,
    grid: WarpGrid,
}

/// An engine (opaque to C). Lives in the caller's engine state.
pub struct QbEngine {
    magic: u32,
    version: u32,
    /// Its own address: a copied or moved handle is rejected.
    self_addr: usize,
    /// The model handle it is bound to.
    model: *mut QbModel,
    pub(crate) engine: Engine<'static, 'static>,
    pub(crate) decoder: Decoder,
    warp: Option<Warp>,
    /// Poses of the previous frames, newest first; `seen` of them valid.
    poses: [EgoPose; QB_MAX_HISTORY],
    seen: usize,
    /// The pose of the frame being prepared (committed when the frame runs).
    pending: Option<EgoPose>,
    /// Frame index (from 0 since init or reset) and mask of the last frame run.
    pub(crate) last: Option<(u64, HeadMask)>,
    /// The report of the last decode.
    pub(crate) report: Option<FrameReport>,
    /// The graph output of each decoded role (role code - 1), from the Heads section: the
    /// engine answers role queries without reading the model handle.
    role_output: [Option<usize>; Role::DECODED.len()],
    /// The caller's buffer of each input the model reads in place (`qb_engine_set_input_in_place`;
    /// address and bytes, null until set), by input position.
    in_place: [(*const i8, usize); MAX_IO],
}

/// Bytes of conv scratch `m` needs.
pub(crate) fn scratch_bytes(m: &Model<'_>) -> QbResult<usize> {
    m.scratch_i16()
        .checked_mul(size_of::<i16>())
        .ok_or(QbStatus::QbErrSizeOverflow)
}

/// Whether `h` holds a live engine: magic, version and own address.
///
/// # Safety
///
/// `h` is non-NULL, aligned for `QbEngine` and `size_of::<QbEngine>()` bytes from it are
/// readable.
unsafe fn is_live(h: *const QbEngine) -> bool {
    // Safety: raw-pointer reads of plain integer fields (any bit pattern is a value); no
    // reference to a possibly meaningless `QbEngine` is formed.
    unsafe {
        addr_of!((*h).magic).read_volatile() == ENGINE_MAGIC
            && addr_of!((*h).version).read_volatile() == QB_ABI_VERSION
            && addr_of!((*h).self_addr).read_volatile() == h as usize
    }
}

/// The live engine behind a handle: NULL, misaligned, never initialised, released or moved
/// handles are errors.
///
/// # Safety
///
/// A non-NULL, aligned `h` points to at least `size_of::<QbEngine>()` readable bytes (the
/// caller's state); no other reference to the engine is live for `'a`.
pub(crate) unsafe fn engine_mut<'a>(h: *mut QbEngine) -> QbResult<&'a mut QbEngine> {
    let h = non_null(h)?;
    if !(h as usize).is_multiple_of(align_of::<QbEngine>()) {
        return Err(QbStatus::QbErrMisaligned);
    }
    // Safety: non-NULL, aligned, readable (the contract).
    if !unsafe { is_live(h) } {
        return Err(QbStatus::QbErrBadHandle);
    }
    // Safety: `qb_engine_init` wrote a live engine there (magic, version and own address
    // match); the caller gives exclusive access for the call.
    Ok(unsafe { &mut *h })
}

/// The checked warp configuration for `m`'s inputs.
fn check_warp(m: &Model<'_>, w: &QbWarpConfig) -> QbResult<Warp> {
    let bad = QbStatus::QbErrInvalidArgument;
    let us = |v: u32| usize::try_from(v).map_err(|_| bad);
    let (first, slots) = (us(w.first_input)?, us(w.slots)?);
    if slots == 0 || slots > QB_MAX_HISTORY {
        return Err(bad);
    }
    let end = first.checked_add(slots).ok_or(bad)?;
    if end > m.input_count() {
        return Err(bad);
    }
    let grid = WarpGrid {
        x_min: w.x_min,
        y_min: w.y_min,
        cell: w.cell,
        nx: us(w.nx)?,
        ny: us(w.ny)?,
    };
    let bytes = grid.len().ok().and_then(|n| n.checked_mul(4)).ok_or(bad)?;
    for k in first..end {
        let t = m.input(k).and_then(|t| m.tensor(t)).map_err(|_| bad)?;
        if t.elem != Elem::I32 || t.len != bytes {
            return Err(bad);
        }
    }
    Ok(Warp { first, slots, grid })
}

/// Binds `model` to the caller's memory and writes the engine handle to `*out_engine`; the
/// history starts empty (real zero).
///
/// * `warp`: NULL when the caller writes the history's warp-grid inputs itself (or the model
///   has none), else where they are and their BEV grid; then `qb_engine_set_ego_pose`
///   computes them from the ego poses (the firmware's rule: slot `h` warps from the pose `h`
///   frames back, the current pose while there is none).
/// * `arena`: `arena_bytes` of `QbRequirements` at `arena_align`;
/// * `scratch`: `scratch_bytes` at `scratch_align` (NULL when 0 bytes are needed);
/// * `state`: `engine_state_bytes` at `state_align`; may hold any bytes but a live engine
///   (`QB_ERR_BUSY`; as for `qb_model_load`'s storage, fresh heap memory must be written
///   first, e.g. zeroed). The handle points into it.
///
/// The regions must not overlap each other, the blob or the model storage
/// (`QB_ERR_OVERLAP`). Larger regions are fine (only the prefix is used).
///
/// Errors: NULL, misaligned or too-small regions, overlap, a handle that is not a live
/// model, a bad warp configuration (`QB_ERR_INVALID_ARGUMENT`), a model needing more
/// than the library's decoder capacities (`QB_ERR_CAPACITY`). On an error
/// `*out_engine` is not written.
///
/// Thread safety: not thread-safe with any other call on the same model or state.
///
/// # Safety
///
/// `model` is NULL or a readable, writable model storage; `warp` is NULL or a readable
/// `QbWarpConfig`; `arena`, `scratch` and `state` point to that many writable bytes (or
/// are NULL) and stay valid and in place, used by nothing else, until
/// `qb_engine_release`; `out_engine` is NULL or a writable pointer.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn qb_engine_init(
    model: *mut QbModel,
    warp: *const QbWarpConfig,
    arena: *mut c_void,
    arena_bytes: usize,
    scratch: *mut c_void,
    scratch_bytes: usize,
    state: *mut c_void,
    state_bytes: usize,
    out_engine: *mut *mut QbEngine,
) -> QbStatus {
    status((|| {
        let out = out_ptr(out_engine)?;
        // Safety: the model handle's contract is this function's.
        let mh = unsafe { model_mut(model)? };
        let req = mh.requirements()?;
        let st = Region::new(non_null(state)?, state_bytes, QB_STATE_ALIGN)?;
        let ar = Region::new(non_null(arena)?, arena_bytes, req.arena_align)?;
        let sc = Region::new(scratch.cast_const(), scratch_bytes, req.scratch_align)?;
        Region::disjoint(&[st, ar, sc, mh.blob, mh.storage])?;
        let h = state.cast::<QbEngine>();
        // Safety: `h` is aligned (QB_STATE_ALIGN) and readable for `state_bytes`; the
        // magic fields are read only when a whole `QbEngine` fits.
        if state_bytes >= size_of::<QbEngine>() && unsafe { is_live(h) } {
            return Err(QbStatus::QbErrBusy);
        }
        let layout = mh.engine_layout()?;
        if state_bytes < layout.total
            || arena_bytes < req.arena_bytes
            || scratch_bytes < req.scratch_bytes
        {
            return Err(QbStatus::QbErrBufferTooSmall);
        }
        if mh.sizes.lane_points > QB_MAX_LANE_POINTS || mh.sizes.top_k > QB_MAX_TOP_K {
            return Err(QbStatus::QbErrCapacity);
        }
        let warp = if warp.is_null() {
            None
        } else {
            if !(warp as usize).is_multiple_of(align_of::<QbWarpConfig>()) {
                return Err(QbStatus::QbErrMisaligned);
            }
            // Safety: non-NULL, aligned, readable (the contract); all fields are plain
            // numbers (any bit pattern is a value).
            let w = unsafe { warp.read() };
            Some(check_warp(&mh.model, &w)?)
        };
        let base = state.cast::<u8>();
        let s = mh.sizes;
        // Safety: every region is within `state` (`layout.total <= state_bytes`), aligned
        // for its type (16-aligned offsets from a 16-aligned base; `u16` labels at a
        // 16-aligned offset), disjoint from the header slot and from each other, and
        // initialised before a reference to it is made (`Vec::new()` for the vectors, zero
        // bytes for the plain buffers). Arena and scratch were checked above (aligned, long
        // enough, disjoint); `i8`/`i16` accept any bit pattern. The caller gives these
        // regions to the engine alone until release (contract), so the `'static` mutable
        // views alias nothing.
        let (boxes, lanes, labels, map, voxels, arena_s, scratch_s) = unsafe {
            let b = base.add(layout.boxes).cast::<Boxes>();
            b.write(Boxes::new());
            let l = base.add(layout.lanes).cast::<Lanes>();
            l.write(Lanes::new());
            let lab = base.add(layout.labels).cast::<u16>();
            core::ptr::write_bytes(lab, 0, s.lane_cells);
            let mp = base.add(layout.map);
            core::ptr::write_bytes(mp, 0, s.map_cells);
            let vx = base.add(layout.voxels);
            core::ptr::write_bytes(vx, 0, s.occ_voxels);
            let scratch_s: &'static mut [i16] = if scratch.is_null() {
                &mut []
            } else {
                core::slice::from_raw_parts_mut(
                    scratch.cast::<i16>(),
                    scratch_bytes.checked_div(size_of::<i16>()).unwrap_or(0),
                )
            };
            (
                &mut *b,
                &mut *l,
                core::slice::from_raw_parts_mut(lab, s.lane_cells),
                core::slice::from_raw_parts_mut(mp, s.map_cells),
                core::slice::from_raw_parts_mut(vx, s.occ_voxels),
                core::slice::from_raw_parts_mut(arena.cast::<i8>(), arena_bytes),
                scratch_s,
            )
        };
        let decoder = Decoder::new(
            &mh.heads,
            &mh.model,
            DecodeBuffers {
                boxes,
                map_mask: map,
                lane_labels: labels,
                lanes,
                voxels,
            },
        )
        .map_err(|e| match e {
            quadbev_core::Error::InvalidParameter(_) => QbStatus::QbErrCapacity,
            e => crate::error::load_status(e),
        })?;
        let engine = Engine::new(mh.model, arena_s, scratch_s).map_err(run_status)?;
        let mut role_output = [None; Role::DECODED.len()];
        for (code, slot) in (1u32..).zip(role_output.iter_mut()) {
            *slot = mh.output_of_role(code).ok();
        }
        let users = mh.users.checked_add(1).ok_or(QbStatus::QbErrBusy)?;
        let e = QbEngine {
            magic: ENGINE_MAGIC,
            version: QB_ABI_VERSION,
            self_addr: h as usize,
            model,
            engine,
            decoder,
            warp,
            poses: [EgoPose::default(); QB_MAX_HISTORY],
            seen: 0,
            pending: None,
            last: None,
            report: None,
            role_output,
            in_place: [(core::ptr::null(), 0); MAX_IO],
        };
        // Safety: `h` is aligned and its header slot (>= size_of QbEngine, checked in
        // layout) is within the state and disjoint from the buffers above.
        unsafe { h.write(e) };
        mh.users = users;
        put(out, h);
        Ok(())
    })())
}

/// The bytes of graph input `index` in the arena (the index checked).
fn input_slot(e: &mut QbEngine, index: u32) -> QbResult<&mut [i8]> {
    let k = usize::try_from(index).map_err(|_| QbStatus::QbErrInvalidArgument)?;
    if k >= e.engine.model().input_count() {
        return Err(QbStatus::QbErrInvalidArgument);
    }
    e.engine
        .input_mut(k)
        .map_err(|_| QbStatus::QbErrInvalidArgument)
}

/// The record of graph input `index` for a caller buffer of `len` bytes at `data`: non-NULL,
/// disjoint from the arena, the index in range.
fn caller_input(e: &QbEngine, index: u32, data: *const u8, len: usize) -> QbResult<TensorDesc> {
    let src = Region::new(non_null(data.cast_mut())?, len, 1)?;
    let arena = e.engine.arena();
    let ar = Region::new(arena.as_ptr(), arena.len(), 1)?;
    Region::disjoint(&[src, ar])?;
    let m = e.engine.model();
    let k = usize::try_from(index).map_err(|_| QbStatus::QbErrInvalidArgument)?;
    m.input(k)
        .and_then(|t| m.tensor(t))
        .map_err(|_| QbStatus::QbErrInvalidArgument)
}

/// A caller's `len` against the `want` bytes of an input: short is `QB_ERR_BUFFER_TOO_SMALL`,
/// long `QB_ERR_INVALID_ARGUMENT`.
fn input_len(len: usize, want: usize) -> QbResult<()> {
    if len < want {
        return Err(QbStatus::QbErrBufferTooSmall);
    }
    if len > want {
        return Err(QbStatus::QbErrInvalidArgument);
    }
    Ok(())
}

/// Sets the buffer graph input `index` is read from, for a model that reads that input in
/// place (a camera image where the camera left it, `quadbev quantize --images-in-place`;
/// `qb_model_input_in_place`): `len` bytes of `int8` codes (pixels as `pixel - 128`), read by
/// every later `qb_engine_run` until set again, `qb_engine_reset` or release. No copy: the
/// bytes must stay valid, and unchanged while a run is in progress. Length rules as
/// `qb_engine_set_input`; an input the model copies is `QB_ERR_INVALID_ARGUMENT`.
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// `engine` is NULL or the engine state; `data` is NULL or points to `len` readable bytes
/// not inside the engine's arena that stay valid until the last `qb_engine_run` that reads
/// them returns.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_set_input_in_place(
    engine: *mut QbEngine,
    index: u32,
    data: *const c_void,
    len: usize,
) -> QbStatus {
    status((|| {
        // Safety: the handle's contract is this function's.
        let e = unsafe { engine_mut(engine)? };
        let t = caller_input(e, index, data.cast(), len)?;
        if !t.external {
            return Err(QbStatus::QbErrInvalidArgument);
        }
        input_len(len, t.len)?;
        let slot = usize::try_from(index)
            .ok()
            .and_then(|k| e.in_place.get_mut(k))
            .ok_or(QbStatus::QbErrInvalidArgument)?;
        *slot = (data.cast::<i8>(), len);
        Ok(())
    })())
}

/// Copies `len` bytes into graph input `index`, as the tensor holds them (`int8` values;
/// `int32` inputs little endian). `len` must be the input's byte count
/// (`qb_model_input_info`): shorter is `QB_ERR_BUFFER_TOO_SMALL`,
/// longer `QB_ERR_INVALID_ARGUMENT`.
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// `engine` is NULL or the engine state; `data` is NULL or points to `len` readable bytes
/// not inside the engine's arena.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_set_input(
    engine: *mut QbEngine,
    index: u32,
    data: *const c_void,
    len: usize,
) -> QbStatus {
    status((|| {
        // Safety: the handle's contract is this function's.
        let e = unsafe { engine_mut(engine)? };
        caller_input(e, index, data.cast(), len)?;
        let dst = input_slot(e, index)?;
        input_len(len, dst.len())?;
        // Safety: non-NULL, `len` readable bytes (contract), disjoint from the arena
        // (checked); `i8` accepts any bit pattern and needs no alignment.
        let s = unsafe { core::slice::from_raw_parts(data.cast::<i8>(), len) };
        dst.copy_from_slice(s);
        Ok(())
    })())
}

/// Writes camera pixels (`uint8_t`, interleaved channels in the input's NHWC order: camera,
/// row, column, channel) into graph input `index`, which must be an `int8` input with zero
/// point -128 (`QB_ERR_INVALID_ARGUMENT` otherwise): stored as `pixel - 128`.
/// Length rules as `qb_engine_set_input`.
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// As `qb_engine_set_input`.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_set_pixels(
    engine: *mut QbEngine,
    index: u32,
    pixels: *const u8,
    len: usize,
) -> QbStatus {
    status((|| {
        // Safety: the handle's contract is this function's.
        let e = unsafe { engine_mut(engine)? };
        let t = caller_input(e, index, pixels, len)?;
        if t.elem != Elem::I8 || t.zero_point != -128 {
            return Err(QbStatus::QbErrInvalidArgument);
        }
        let dst = input_slot(e, index)?;
        input_len(len, dst.len())?;
        // Safety: non-NULL, `len` readable bytes (contract), disjoint from the arena.
        let s = unsafe { core::slice::from_raw_parts(pixels, len) };
        for (d, &p) in dst.iter_mut().zip(s) {
            *d = (p ^ 0x80) as i8;
        }
        Ok(())
    })())
}

/// Sets the ego pose of the frame about to run: writes the warp grid of every history slot
/// into its input (slot `h` from the pose `h` frames back; the current pose while the
/// engine has seen fewer than `h` frames since init or reset). The pose joins the history
/// when the frame runs (`qb_engine_run`); calling again before that replaces it.
///
/// Errors: a handle that is not a live engine, an engine without warp configuration
/// (`QB_ERR_NO_WARP`), a pose that is not finite or `|yaw| > 65536`, or grid
/// coordinates outside the I16F16 range (`QB_ERR_INVALID_ARGUMENT`; the grid inputs
/// are then unspecified and the pose is not kept).
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// `engine` is NULL or the engine state.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_set_ego_pose(
    engine: *mut QbEngine,
    pose: QbEgoPose,
) -> QbStatus {
    status((|| {
        // Safety: the handle's contract is this function's.
        let e = unsafe { engine_mut(engine)? };
        let w = e.warp.ok_or(QbStatus::QbErrNoWarp)?;
        let p = EgoPose {
            x: pose.x,
            y: pose.y,
            yaw: pose.yaw,
        };
        e.pending = None;
        for h in 0..w.slots {
            let prev = if h < e.seen {
                *e.poses.get(h).ok_or(QbStatus::QbErrInvalidArgument)?
            } else {
                p
            };
            let k = w
                .first
                .checked_add(h)
                .ok_or(QbStatus::QbErrInvalidArgument)?;
            let dst = e
                .engine
                .input_mut(k)
                .map_err(|_| QbStatus::QbErrInvalidArgument)?;
            motion_grid_bytes(&w.grid, &prev, &p, dst)
                .map_err(|_| QbStatus::QbErrInvalidArgument)?;
        }
        e.pending = Some(p);
        Ok(())
    })())
}

/// Runs one frame over the inputs as they are now: every op of the shared extractor and of
/// the heads in `head_mask` (`QbHead` bits; 0 runs the extractor only), then
/// the history update. The outputs of the heads that ran are valid until the next run or
/// reset; decode them with `qb_engine_decode`.
///
/// Errors: a handle that is not a live engine, mask bits above `QB_HEAD_ALL`
/// (`QB_ERR_INVALID_ARGUMENT`), a kernel failure (`QB_ERR_RUN`; the engine
/// stays usable, the frame's outputs and the history are unspecified: reset to restart).
///
/// Thread safety: not thread-safe with any other call on the same engine; engines over the
/// same model may run concurrently on different threads (the model is only read).
///
/// # Safety
///
/// `engine` is NULL or the engine state.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_run(engine: *mut QbEngine, head_mask: u32) -> QbStatus {
    status((|| {
        // Safety: the handle's contract is this function's.
        let e = unsafe { engine_mut(engine)? };
        if head_mask & !QB_HEAD_ALL != 0 {
            return Err(QbStatus::QbErrInvalidArgument);
        }
        let mask = HeadMask::from_bits(u8::try_from(head_mask).unwrap_or(0));
        let mut inputs = [Input::InPlace; MAX_IO];
        let n = e.engine.model().input_count();
        for (slot, &(ptr, len)) in inputs.iter_mut().zip(&e.in_place).take(n) {
            if ptr.is_null() {
                continue;
            }
            // Safety: `qb_engine_set_input_in_place`'s contract: `ptr` points to `len`
            // readable bytes, disjoint from the arena (checked there), valid and unchanged
            // until this call returns; `i8` accepts any bit pattern and needs no alignment.
            *slot = Input::I8(unsafe { core::slice::from_raw_parts(ptr, len) });
        }
        let inputs = inputs.get(..n).ok_or(QbStatus::QbErrRun)?;
        e.last = None;
        e.report = None;
        let stats = e.engine.run_frame(inputs, mask).map_err(run_status)?;
        if let Some(p) = e.pending.take() {
            let slots = e.warp.map_or(0, |w| w.slots);
            e.poses.copy_within(..QB_MAX_HISTORY.saturating_sub(1), 1);
            if let Some(first) = e.poses.first_mut() {
                *first = p;
            }
            e.seen = e.seen.saturating_add(1).min(slots);
        }
        e.last = Some((stats.frame.saturating_sub(1), mask));
        Ok(())
    })())
}

/// Starts a new sequence: the history (persistent tensors) back to real zero, no ego pose
/// seen, no frame run, no decoded result, no input buffer set for an input read in place.
///
/// Errors: a handle that is not a live engine.
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// `engine` is NULL or the engine state.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_reset(engine: *mut QbEngine) -> QbStatus {
    status((|| {
        // Safety: the handle's contract is this function's.
        let e = unsafe { engine_mut(engine)? };
        e.engine.reset().map_err(run_status)?;
        e.seen = 0;
        e.pending = None;
        e.last = None;
        e.report = None;
        e.decoder.clear_latest();
        e.in_place = [(core::ptr::null(), 0); MAX_IO];
        Ok(())
    })())
}

/// Writes a view of the graph output with `role` (a `QbRole`) to `*out`.
///
/// Errors: a handle that is not a live engine, NULL or misaligned `out`, a role the model
/// has no output for (`QB_ERR_INVALID_ARGUMENT`), no frame run yet
/// (`QB_ERR_NO_FRAME`), the role's head not in the last frame's mask
/// (`QB_ERR_HEAD_NOT_RUN`).
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// `engine` is NULL or the engine state; `out` is NULL or a writable `QbTensorView`.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_output(
    engine: *mut QbEngine,
    role: u32,
    out: *mut QbTensorView,
) -> QbStatus {
    status((|| {
        let out = out_ptr(out)?;
        // Safety: the handle's contract is this function's.
        let e = unsafe { engine_mut(engine)? };
        let k = usize::try_from(role)
            .ok()
            .and_then(|r| r.checked_sub(1))
            .and_then(|i| e.role_output.get(i).copied().flatten())
            .ok_or(QbStatus::QbErrInvalidArgument)?;
        let (_, mask) = e.last.ok_or(QbStatus::QbErrNoFrame)?;
        let model = e.engine.model();
        let t = model
            .output(k)
            .map_err(|_| QbStatus::QbErrInvalidArgument)?;
        let head = model
            .head_of(t)
            .map_err(|_| QbStatus::QbErrInvalidArgument)?;
        if !mask.runs(head) {
            return Err(QbStatus::QbErrHeadNotRun);
        }
        let d = model
            .tensor(t)
            .map_err(|_| QbStatus::QbErrInvalidArgument)?;
        let bytes = e
            .engine
            .tensor(t)
            .map_err(|_| QbStatus::QbErrInvalidArgument)?;
        put(
            out,
            QbTensorView {
                data: bytes.as_ptr(),
                output_index: u32::try_from(k).map_err(|_| QbStatus::QbErrSizeOverflow)?,
                info: tensor_info(&d)?,
            },
        );
        Ok(())
    })())
}

/// Releases the engine: its state holds no live engine afterwards (a later call with the
/// handle is `QB_ERR_BAD_HANDLE`); arena, scratch and state may be reused, and the
/// model released once no engine is bound to it.
///
/// Errors: a handle that is not a live engine.
///
/// Thread safety: not thread-safe with any other call on the same engine or its model.
///
/// # Safety
///
/// `engine` is NULL or the engine state.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_release(engine: *mut QbEngine) -> QbStatus {
    status((|| {
        // Safety: the handle's contract is this function's.
        let e = unsafe { engine_mut(engine)? };
        // Safety: the bound model is live while the engine is (it has a user).
        let m = unsafe { model_mut(e.model)? };
        m.users = m.users.saturating_sub(1);
        let h = addr_of_mut!(e.magic);
        // Safety: `h` is the live engine's magic field (exclusive access for the call).
        unsafe { h.write_volatile(0) };
        Ok(())
    })())
}
