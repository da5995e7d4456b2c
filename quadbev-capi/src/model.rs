//! The model handle: a blob loaded and checked in place over caller storage, and what an
//! engine over it needs.
//!
//! A `QbModel` lives at the start of the caller's model storage (size from
//! `qb_model_storage_size`, alignment `QB_STATE_ALIGN`); the checked tensor records follow
//! it. The handle borrows the blob: blob and storage must stay in place, unchanged, until
//! `qb_model_release`.

use core::ffi::c_void;
use core::mem::{align_of, size_of};
use core::ptr::{addr_of, addr_of_mut};

use memory_plan::{Placement, Tensor};
use quadbev_core::decode::frame::{BufferSizes, DECODE_REQUIRED};
use quadbev_core::exec::graph::Elem;
use quadbev_core::exec::{Head, Model, ModelStorage, TensorDesc, TensorEntry};
use quadbev_core::model::heads::Role;
use quadbev_core::model::{Blob, Heads, LoadOptions, PlanSection, SectionKind};

use crate::engine::scratch_bytes;
use crate::error::{load_status, status, QbResult, QbStatus};
use crate::layout::{
    EngineLayout, ModelLayout, QB_MAX_LANE_POINTS, QB_MAX_OUTPUTS, QB_STATE_ALIGN,
};
use crate::ptr::{non_null, out_ptr, put, Region};
use crate::QB_ABI_VERSION;

/// Magic of a live model handle (`"QMDL"`).
const MODEL_MAGIC: u32 = u32::from_le_bytes(*b"QMDL");

/// A loaded model (opaque to C). Lives in the caller's model storage.
pub struct QbModel {
    magic: u32,
    version: u32,
    /// Its own address: a copied or moved handle is rejected.
    self_addr: usize,
    /// Engines bound to it.
    pub(crate) users: u32,
    /// The blob's bytes.
    pub(crate) blob: Region,
    /// The whole storage.
    pub(crate) storage: Region,
    pub(crate) model: Model<'static>,
    pub(crate) heads: Heads<'static>,
    /// Decoder buffer sizes of the Heads section.
    pub(crate) sizes: BufferSizes,
}

/// Element type of a tensor in `QbTensorInfo.elem`.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QbElem {
    /// Signed 8-bit quantized values.
    QbElemI8 = 0,
    /// Unsigned 8-bit class indices.
    QbElemU8 = 1,
    /// 32-bit little-endian values (I16F16 warp grids).
    QbElemI32 = 2,
}

/// What a graph output is for (`Role` codes of the blob's Heads section).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QbRole {
    /// Detection heatmap logits.
    QbRoleDetHeatmap = 1,
    /// Detection centre offset.
    QbRoleDetReg = 2,
    /// Detection centre height.
    QbRoleDetHeight = 3,
    /// Detection log sizes.
    QbRoleDetDim = 4,
    /// Detection yaw (sin, cos).
    QbRoleDetRot = 5,
    /// Detection velocity.
    QbRoleDetVel = 6,
    /// Map logits.
    QbRoleMapLogits = 7,
    /// Lane confidence logit.
    QbRoleLaneConfidence = 8,
    /// Lane lateral offset.
    QbRoleLaneOffset = 9,
    /// Lane embedding.
    QbRoleLaneEmbedding = 10,
    /// Lane class logits.
    QbRoleLaneClass = 11,
    /// Occupancy logits.
    QbRoleOccLogits = 12,
    /// Occupancy class indices (u8, one per voxel: a classifier fused with its argmax).
    QbRoleOccClasses = 13,
}

/// Head bits of a head mask and head numbers of `qb_model_head_grid`.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QbHead {
    /// 3D detection (mask bit 0).
    QbHeadDet = 1,
    /// Map segmentation (mask bit 1).
    QbHeadMap = 2,
    /// Lanes (mask bit 2).
    QbHeadLane = 4,
    /// Occupancy (mask bit 3).
    QbHeadOcc = 8,
}

/// Every head (a mask running all four).
pub const QB_HEAD_ALL: u32 = 15;

/// Shape and quantization of one tensor.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct QbTensorInfo {
    /// Bytes of the tensor.
    pub bytes: usize,
    /// Batch (cameras for image inputs).
    pub n: u32,
    /// Rows.
    pub h: u32,
    /// Columns.
    pub w: u32,
    /// Channels (innermost).
    pub c: u32,
    /// Element type (`QbElem`).
    pub elem: u32,
    /// Non-zero: kept across frames (history).
    pub persistent: u32,
    /// Real value of one quantization step.
    pub scale: f32,
    /// Quantized value of real 0.
    pub zero_point: i32,
}

/// What an engine over a model needs from the caller, and the model's counts.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct QbRequirements {
    /// Bytes of arena (activations and history).
    pub arena_bytes: usize,
    /// Alignment of the arena's start (bytes, a power of two).
    pub arena_align: usize,
    /// Bytes of conv scratch.
    pub scratch_bytes: usize,
    /// Alignment of the scratch's start (bytes).
    pub scratch_align: usize,
    /// Bytes of engine state (`QB_ENGINE_FIXED_BYTES` + 2 x lane cells +
    /// map cells + occupancy voxels).
    pub engine_state_bytes: usize,
    /// Alignment of the engine state's start (`QB_STATE_ALIGN`).
    pub state_align: usize,
    /// Graph inputs.
    pub input_count: u32,
    /// Graph outputs.
    pub output_count: u32,
    /// Heads the Heads section decodes (`QbHead` bits).
    pub decoded_heads: u32,
    /// Map cells (rows x cols of the map head; 0 without one).
    pub map_cells: usize,
    /// Lane cells (rows x cols of the lane head).
    pub lane_cells: usize,
    /// Occupancy voxels (rows x cols x height bins).
    pub occ_voxels: usize,
    /// Boxes a frame can keep at most.
    pub max_boxes: usize,
    /// Points a lane can have at most (the lane columns).
    pub max_lane_points: usize,
}

/// A head's grid and class settings (from the Heads section).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct QbHeadGrid {
    /// x of the grid's lower edge (metres, ego frame).
    pub x_min: f32,
    /// y of the grid's lower edge.
    pub y_min: f32,
    /// Cell size (metres).
    pub cell: f32,
    /// Rows (y).
    pub rows: u32,
    /// Columns (x).
    pub cols: u32,
    /// Classes (det: heatmap classes; map; lane; occupancy with the free class).
    pub classes: u32,
    /// Height bins (occupancy; 1 otherwise).
    pub nz: u32,
    /// Free class (occupancy; 0 otherwise).
    pub free_class: u32,
    /// z of the lowest bin's floor (occupancy; 0 otherwise).
    pub z_min: f32,
    /// Height of one bin (occupancy; 0 otherwise).
    pub z_step: f32,
}

/// The checked blob at `blob` of `len` bytes (loaded with the sections the decoder needs).
///
/// # Safety
///
/// `blob` is NULL or points to `len` readable bytes that stay unchanged for `'static` (the
/// caller's contract: until the model is released).
unsafe fn blob_at(blob: *const u8, len: usize) -> QbResult<(Blob<'static>, Region)> {
    let region = Region::new(blob, len, 1)?;
    if blob.is_null() {
        return Err(QbStatus::QbErrNullPointer);
    }
    // Safety: non-NULL, `len` readable bytes (the function's contract); `u8` needs no
    // alignment and every bit pattern is valid.
    let bytes: &'static [u8] = unsafe { core::slice::from_raw_parts(blob, len) };
    let opts = LoadOptions {
        required: DECODE_REQUIRED,
        allow_trailing: false,
    };
    let b = Blob::parse_with(bytes, &opts).map_err(load_status)?;
    Ok((b, region))
}

/// The tensor count of a checked blob: graph and memory plan must agree.
fn tensor_count(blob: &Blob<'_>) -> QbResult<usize> {
    let n = Model::storage_len_of(blob).map_err(load_status)?;
    let plan = blob.require(SectionKind::MemoryPlan).map_err(load_status)?;
    let p = PlanSection::parse(plan.bytes())
        .map_err(load_status)?
        .tensor_count();
    if n.tensors != p || n.order != n.tensors {
        return Err(QbStatus::QbErrModelInvalid);
    }
    Ok(n.tensors)
}

/// Checks the blob (header, section table, every checksum, the sections an engine needs) and
/// writes the bytes of model storage its model needs to `*out_bytes`
/// (`QB_MODEL_HEADER_BYTES + tensors * QB_MODEL_BYTES_PER_TENSOR`, the same on every target).
///
/// `blob` must be aligned as the blob requires (at least 16; `QB_ERR_BLOB_MISALIGNED`).
/// Errors: NULL `blob` or `out_bytes`, a corrupted, misaligned or unsupported blob.
///
/// Thread safety: reentrant (reads the blob only).
///
/// # Safety
///
/// `blob` points to `blob_len` readable bytes (or is NULL); `out_bytes` is NULL or points to
/// a writable `size_t`.
#[no_mangle]
pub unsafe extern "C" fn qb_model_storage_size(
    blob: *const u8,
    blob_len: usize,
    out_bytes: *mut usize,
) -> QbStatus {
    status((|| {
        let out = out_ptr(out_bytes)?;
        // Safety: the blob pointer's contract is this function's; the view lives for this
        // call only.
        let (b, _) = unsafe { blob_at(blob, blob_len)? };
        let total = ModelLayout::of(tensor_count(&b)?)?.total;
        put(out, total);
        Ok(())
    })())
}

/// Writes `v` into each of `n` slots at `base`.
///
/// # Safety
///
/// `base` is aligned for `T` and `n` slots of `T` from it are writable.
unsafe fn fill<T: Copy>(base: *mut T, n: usize, v: T) {
    for i in 0..n {
        // Safety: `i < n` slots from an aligned, writable base (the contract).
        unsafe { base.add(i).write(v) };
    }
}

/// Loads and checks the blob (every rule of the graph, its ops, tensors, memory plan and
/// Heads section, in release builds too) into `storage`, and writes the model handle to
/// `*out_model`. Nothing is copied: the weights stay in the blob, read in place.
///
/// `storage`: at least `qb_model_storage_size` bytes aligned to `QB_STATE_ALIGN`, not
/// overlapping the blob; it may hold any bytes before the call (a zeroed static, a released
/// model) but not a live model (`QB_ERR_BUSY`): the call reads the handle fields to find out,
/// so fresh heap memory must be written first (e.g. `memset` to 0; a never-written byte is
/// indeterminate in C, and memory checkers flag the read). The handle points into it.
///
/// Errors: NULL pointers, a misaligned or too-small storage, overlap, a corrupted,
/// misaligned or unsupported blob, a model breaking a rule (`QB_ERR_MODEL_INVALID`).
/// On an error `*out_model` is not written and the storage holds no live model.
///
/// Thread safety: not thread-safe for the same storage; distinct storages may be loaded
/// concurrently (the blob is only read).
///
/// # Safety
///
/// `blob` points to `blob_len` readable bytes and `storage` to `storage_len` writable bytes
/// (or they are NULL); both stay valid, in place and (the blob) unchanged until
/// `qb_model_release`. `out_model` is NULL or points to a writable pointer.
#[no_mangle]
pub unsafe extern "C" fn qb_model_load(
    blob: *const u8,
    blob_len: usize,
    storage: *mut c_void,
    storage_len: usize,
    out_model: *mut *mut QbModel,
) -> QbStatus {
    status((|| {
        let out = out_ptr(out_model)?;
        let st = Region::new(non_null(storage)?, storage_len, QB_STATE_ALIGN)?;
        // Safety: the blob's contract is this function's: readable and unchanged until the
        // model is released, so the `'static` view is sound for the handle's life.
        let (b, blob_region) = unsafe { blob_at(blob, blob_len)? };
        Region::disjoint(&[blob_region, st])?;
        let base = storage.cast::<u8>();
        let h = base.cast::<QbModel>();
        // Safety: `h` is aligned (QB_STATE_ALIGN >= align_of QbModel, checked in layout) and
        // the storage is readable for `storage_len` bytes; the handle check reads the magic
        // fields only when at least a `QbModel` fits.
        if storage_len >= size_of::<QbModel>() && unsafe { is_live(h) } {
            return Err(QbStatus::QbErrBusy);
        }
        let n = tensor_count(&b)?;
        let layout = ModelLayout::of(n)?;
        if storage_len < layout.total {
            return Err(QbStatus::QbErrBufferTooSmall);
        }
        // Safety: each region lies within the storage (`layout.total <= storage_len`), is
        // aligned for its type (16-aligned offsets from a 16-aligned base, checked in
        // layout), and is initialised here before a slice of it is made; the storage is the
        // caller's, exclusive to this model until release (contract), so the `'static`
        // mutable views do not alias anything else.
        let (entries, order, plan_tensors, placements) = unsafe {
            let e = base.add(layout.entries).cast::<TensorEntry>();
            fill(e, n, TensorEntry::EMPTY);
            let o = base.add(layout.order).cast::<u16>();
            fill(o, n, 0u16);
            let t = base.add(layout.plan_tensors).cast::<Tensor>();
            fill(t, n, Tensor::new(0, 1, 0, 0));
            let p = base.add(layout.placements).cast::<Placement>();
            fill(p, n, Placement::default());
            (
                core::slice::from_raw_parts_mut(e, n),
                core::slice::from_raw_parts_mut(o, n),
                core::slice::from_raw_parts_mut(t, n),
                core::slice::from_raw_parts_mut(p, n),
            )
        };
        let storage_views = ModelStorage {
            tensors: entries,
            order,
        };
        let model =
            Model::from_blob(&b, storage_views, plan_tensors, placements).map_err(load_status)?;
        let heads = Heads::from_blob(&b).map_err(load_status)?;
        heads.check_model(&model).map_err(load_status)?;
        if heads.output_count() > QB_MAX_OUTPUTS {
            return Err(QbStatus::QbErrCapacity);
        }
        let sizes = BufferSizes::of(heads.settings()).map_err(load_status)?;
        let state = QbModel {
            magic: MODEL_MAGIC,
            version: QB_ABI_VERSION,
            self_addr: h as usize,
            users: 0,
            blob: blob_region,
            storage: Region {
                start: st.start,
                len: layout.total,
            },
            model,
            heads,
            sizes,
        };
        // Safety: `h` is aligned and the header slot (QB_MODEL_HEADER_BYTES >= size_of
        // QbModel) is within the storage and disjoint from the arrays above.
        unsafe { h.write(state) };
        put(out, h);
        Ok(())
    })())
}

/// Whether `h` holds a live model: its magic, version and own address.
///
/// # Safety
///
/// `h` is non-NULL, aligned for `QbModel` and `size_of::<QbModel>()` bytes from it are
/// readable.
unsafe fn is_live(h: *const QbModel) -> bool {
    // Safety: the fields are read through raw pointers (no reference to a possibly
    // meaningless `QbModel` is formed); plain integers accept any bit pattern.
    unsafe {
        addr_of!((*h).magic).read_volatile() == MODEL_MAGIC
            && addr_of!((*h).version).read_volatile() == QB_ABI_VERSION
            && addr_of!((*h).self_addr).read_volatile() == h as usize
    }
}

/// The live model behind a handle: NULL, misaligned, never initialised, released or moved
/// handles are errors.
///
/// # Safety
///
/// A non-NULL, aligned `h` points to at least `size_of::<QbModel>()` readable bytes (the
/// caller's storage); no other reference to the model is live for `'a`.
pub(crate) unsafe fn model_mut<'a>(h: *mut QbModel) -> QbResult<&'a mut QbModel> {
    let h = non_null(h)?;
    if !(h as usize).is_multiple_of(align_of::<QbModel>()) {
        return Err(QbStatus::QbErrMisaligned);
    }
    // Safety: non-NULL, aligned, readable (the contract).
    if !unsafe { is_live(h) } {
        return Err(QbStatus::QbErrBadHandle);
    }
    // Safety: a live model was written there by `qb_model_load` (magic, version and own
    // address match) and the caller gives exclusive access for the call.
    Ok(unsafe { &mut *h })
}

/// `model_mut` for read-only calls.
///
/// # Safety
///
/// As `model_mut`.
pub(crate) unsafe fn model_ref<'a>(h: *const QbModel) -> QbResult<&'a QbModel> {
    // Safety: as `model_mut`; the reference is shared.
    unsafe { model_mut(h.cast_mut()).map(|m| &*m) }
}

impl QbModel {
    /// The bytes of engine state an engine over this model needs.
    pub(crate) fn engine_layout(&self) -> QbResult<EngineLayout> {
        let s = &self.sizes;
        EngineLayout::of(s.map_cells, s.lane_cells, s.occ_voxels)
    }

    /// The requirements of an engine over this model.
    pub(crate) fn requirements(&self) -> QbResult<QbRequirements> {
        let m = &self.model;
        let settings = self.heads.settings();
        let mut heads = 0u32;
        for (on, bit) in [
            (settings.det.is_some(), QbHead::QbHeadDet),
            (settings.map.is_some(), QbHead::QbHeadMap),
            (settings.lane.is_some(), QbHead::QbHeadLane),
            (settings.occ.is_some(), QbHead::QbHeadOcc),
        ] {
            if on {
                heads |= bit as u32;
            }
        }
        let count = |n: usize| u32::try_from(n).map_err(|_| QbStatus::QbErrSizeOverflow);
        Ok(QbRequirements {
            arena_bytes: m.arena_bytes(),
            arena_align: m.arena_align(),
            scratch_bytes: scratch_bytes(m)?,
            scratch_align: align_of::<i16>(),
            engine_state_bytes: self.engine_layout()?.total,
            state_align: QB_STATE_ALIGN,
            input_count: count(m.input_count())?,
            output_count: count(m.output_count())?,
            decoded_heads: heads,
            map_cells: self.sizes.map_cells,
            lane_cells: self.sizes.lane_cells,
            occ_voxels: self.sizes.occ_voxels,
            max_boxes: self.sizes.boxes.min(crate::layout::QB_MAX_BOXES),
            max_lane_points: self.sizes.lane_points.min(QB_MAX_LANE_POINTS),
        })
    }

    /// The graph output index of `role` (a `QbRole` code).
    pub(crate) fn output_of_role(&self, role: u32) -> QbResult<usize> {
        let code = u8::try_from(role).map_err(|_| QbStatus::QbErrInvalidArgument)?;
        let r = match Role::from_code(code) {
            Some(Role::Other) | None => return Err(QbStatus::QbErrInvalidArgument),
            Some(r) => r,
        };
        self.heads
            .output_of(r)
            .map_err(load_status)?
            .ok_or(QbStatus::QbErrInvalidArgument)
    }
}

/// The record of graph input `index` (`QB_ERR_INVALID_ARGUMENT` out of range).
fn input_desc(m: &QbModel, index: u32) -> QbResult<TensorDesc> {
    let k = usize::try_from(index).map_err(|_| QbStatus::QbErrInvalidArgument)?;
    m.model
        .input(k)
        .and_then(|t| m.model.tensor(t))
        .map_err(|_| QbStatus::QbErrInvalidArgument)
}

/// The C view of a tensor record.
pub(crate) fn tensor_info(d: &TensorDesc) -> QbResult<QbTensorInfo> {
    let u = |v: usize| u32::try_from(v).map_err(|_| QbStatus::QbErrSizeOverflow);
    Ok(QbTensorInfo {
        bytes: d.len,
        n: u(d.shape.n)?,
        h: u(d.shape.h)?,
        w: u(d.shape.w)?,
        c: u(d.shape.c)?,
        elem: match d.elem {
            Elem::I8 => QbElem::QbElemI8,
            Elem::U8 => QbElem::QbElemU8,
            Elem::I32 => QbElem::QbElemI32,
        } as u32,
        persistent: u32::from(d.persistent),
        scale: d.scale,
        zero_point: d.zero_point,
    })
}

/// Writes what an engine over `model` needs (arena, scratch, engine state, their
/// alignments) and the model's counts to `*out`.
///
/// Errors: NULL or misaligned pointers, a handle that is not a live model.
///
/// Thread safety: may run concurrently with other read-only calls on the same model
/// (`qb_model_requirements`, `qb_model_input_info`, `qb_model_output_info`,
/// `qb_model_head_grid`), not with `qb_model_load`, `qb_model_release`, `qb_engine_init` or
/// `qb_engine_release` on it.
///
/// # Safety
///
/// `model` is NULL or points to readable storage of at least a model handle's size;
/// `out` is NULL or points to a writable `QbRequirements`.
#[no_mangle]
pub unsafe extern "C" fn qb_model_requirements(
    model: *const QbModel,
    out: *mut QbRequirements,
) -> QbStatus {
    status((|| {
        let out = out_ptr(out)?;
        // Safety: the handle's contract is this function's.
        let m = unsafe { model_ref(model)? };
        put(out, m.requirements()?);
        Ok(())
    })())
}

/// Writes the shape and quantization of graph input `index` to `*out`.
///
/// Errors: NULL or misaligned pointers, a handle that is not a live model, an index out of
/// range (`QB_ERR_INVALID_ARGUMENT`).
///
/// Thread safety: as `qb_model_requirements`.
///
/// # Safety
///
/// As `qb_model_requirements`, `out` a writable `QbTensorInfo`.
#[no_mangle]
pub unsafe extern "C" fn qb_model_input_info(
    model: *const QbModel,
    index: u32,
    out: *mut QbTensorInfo,
) -> QbStatus {
    status((|| {
        let out = out_ptr(out)?;
        // Safety: the handle's contract is this function's.
        let m = unsafe { model_ref(model)? };
        put(out, tensor_info(&input_desc(m, index)?)?);
        Ok(())
    })())
}

/// Writes 1 to `*out` when the model reads graph input `index` in place from the caller's
/// buffer (`qb_engine_set_input_in_place`; no arena bytes), 0 when the input is copied
/// (`qb_engine_set_input`, `qb_engine_set_pixels`).
///
/// Errors: as `qb_model_input_info`.
///
/// Thread safety: as `qb_model_requirements`.
///
/// # Safety
///
/// As `qb_model_requirements`, `out` a writable `uint32_t`.
#[no_mangle]
pub unsafe extern "C" fn qb_model_input_in_place(
    model: *const QbModel,
    index: u32,
    out: *mut u32,
) -> QbStatus {
    status((|| {
        let out = out_ptr(out)?;
        // Safety: the handle's contract is this function's.
        let m = unsafe { model_ref(model)? };
        put(out, u32::from(input_desc(m, index)?.external));
        Ok(())
    })())
}

/// Writes the shape and quantization of the graph output with `role` (a `QbRole`) to
/// `*out`.
///
/// Errors: as `qb_model_input_info`; a role the model has no output for is
/// `QB_ERR_INVALID_ARGUMENT`.
///
/// Thread safety: as `qb_model_requirements`.
///
/// # Safety
///
/// As `qb_model_input_info`.
#[no_mangle]
pub unsafe extern "C" fn qb_model_output_info(
    model: *const QbModel,
    role: u32,
    out: *mut QbTensorInfo,
) -> QbStatus {
    status((|| {
        let out = out_ptr(out)?;
        // Safety: the handle's contract is this function's.
        let m = unsafe { model_ref(model)? };
        let k = m.output_of_role(role)?;
        let t = m
            .model
            .output(k)
            .and_then(|t| m.model.tensor(t))
            .map_err(|_| QbStatus::QbErrInvalidArgument)?;
        put(out, tensor_info(&t)?);
        Ok(())
    })())
}

/// Writes the grid and classes of `head` (one `QbHead` value) to `*out`.
///
/// Errors: as `qb_model_input_info`; a head value that is not one head, or a head the
/// model does not decode, is `QB_ERR_INVALID_ARGUMENT`.
///
/// Thread safety: as `qb_model_requirements`.
///
/// # Safety
///
/// As `qb_model_requirements`, `out` a writable `QbHeadGrid`.
#[no_mangle]
pub unsafe extern "C" fn qb_model_head_grid(
    model: *const QbModel,
    head: u32,
    out: *mut QbHeadGrid,
) -> QbStatus {
    status((|| {
        let out = out_ptr(out)?;
        // Safety: the handle's contract is this function's.
        let m = unsafe { model_ref(model)? };
        let s = m.heads.settings();
        let u = |v: usize| u32::try_from(v).map_err(|_| QbStatus::QbErrSizeOverflow);
        let bad = QbStatus::QbErrInvalidArgument;
        let hd = match head {
            1 => Head::Det,
            2 => Head::Map,
            4 => Head::Lane,
            8 => Head::Occ,
            _ => return Err(bad),
        };
        let g = s.grid(hd).ok_or(bad)?;
        let mut r = QbHeadGrid {
            x_min: g.grid.x_min,
            y_min: g.grid.y_min,
            cell: g.grid.cell,
            rows: u(g.rows)?,
            cols: u(g.cols)?,
            nz: 1,
            ..QbHeadGrid::default()
        };
        match hd {
            Head::Det => r.classes = u(s.det.as_ref().ok_or(bad)?.classes())?,
            Head::Map => r.classes = u(s.map.as_ref().ok_or(bad)?.classes)?,
            Head::Lane => r.classes = u(s.lane.as_ref().ok_or(bad)?.classes)?,
            Head::Occ => {
                let o = s.occ.as_ref().ok_or(bad)?;
                r.classes = u(o.config.classes)?;
                r.nz = u(o.config.nz)?;
                r.free_class = u32::from(o.config.free_class);
                r.z_min = o.z_min;
                r.z_step = o.z_step;
            }
            Head::Shared => return Err(bad),
        }
        put(out, r);
        Ok(())
    })())
}

/// Releases the model: its storage holds no live model afterwards (a later call with the
/// handle is `QB_ERR_BAD_HANDLE`) and may be reused; the blob is no longer read.
///
/// Errors: NULL, misaligned or not-live handles; `QB_ERR_BUSY` while engines are
/// bound to it (release them first).
///
/// Thread safety: not thread-safe with any other call on the same model.
///
/// # Safety
///
/// `model` is NULL or points to readable, writable storage of at least a model handle's
/// size.
#[no_mangle]
pub unsafe extern "C" fn qb_model_release(model: *mut QbModel) -> QbStatus {
    status((|| {
        // Safety: the handle's contract is this function's.
        let m = unsafe { model_mut(model)? };
        if m.users != 0 {
            return Err(QbStatus::QbErrBusy);
        }
        let h = addr_of_mut!(m.magic);
        // Safety: `h` is the live model's magic field (exclusive access for the call).
        unsafe { h.write_volatile(0) };
        Ok(())
    })())
}
