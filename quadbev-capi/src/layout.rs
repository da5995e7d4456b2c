//! The layouts of the two caller-provided storages, the same on every target.
//!
//! Both sizes are formulas of the model's counts with constants that hold on every target
//! this crate builds for (32- and 64-bit): each Rust object gets a reserved slot at least as
//! large as it is on any of them (checked below at compile time for the target being built).
//! So the host (`quadbev quantize --constants-c`) computes the exact byte counts an ECU build
//! needs, and C code can reserve them statically:
//!
//! * model storage: `QB_MODEL_HEADER_BYTES` + tensors x `QB_MODEL_BYTES_PER_TENSOR`
//!   (the checked tensor records for the model's life, the memory plan's load scratch);
//! * engine state: `QB_ENGINE_FIXED_BYTES` + 2 x lane cells + map cells + occupancy voxels
//!   (the engine, the frame decoder and its buffers at this library's capacities).
//!
//! Each region starts at a multiple of `QB_STATE_ALIGN` from the storage's start, which
//! must itself be aligned to it.

use core::mem::{align_of, size_of};

use heapless::Vec;
use memory_plan::{Placement, Tensor};
use quadbev_core::decode::det::Box3d;
use quadbev_core::decode::lane::Lane;
use quadbev_core::exec::TensorEntry;

use crate::engine::QbEngine;
use crate::error::{QbResult, QbStatus};
use crate::model::QbModel;

/// Alignment of the model storage and of the engine state (bytes).
pub const QB_STATE_ALIGN: usize = 16;

/// Largest top-K per detection group the decoder holds (the paper's is 500).
pub const QB_MAX_TOP_K: usize = 512;
/// Largest number of boxes a frame keeps (the host decoder's capacity).
pub const QB_MAX_BOXES: usize = 512;
/// Largest number of lane clusters the lane decoder forms (the host decoder's).
pub const QB_MAX_LANE_CLUSTERS: usize = 64;
/// Largest number of lanes a frame keeps (the host decoder's).
pub const QB_MAX_LANES: usize = 32;
/// Largest number of points of one lane (one per lane-grid column; the paper's grid has 256).
pub const QB_MAX_LANE_POINTS: usize = 256;
/// Most graph outputs (digests in a frame report).
pub const QB_MAX_OUTPUTS: usize = 64;
/// Most history slots a warp configuration may drive.
pub const QB_MAX_HISTORY: usize = 16;

/// Bytes of the model storage's header slot (the model handle).
pub const QB_MODEL_HEADER_BYTES: usize = 2048;
/// Bytes reserved per tensor record (`TensorEntry`).
const ENTRY_SLOT: usize = 96;
/// Bytes reserved per memory-plan tensor (load scratch).
const PLAN_TENSOR_SLOT: usize = 64;
/// Bytes reserved per memory-plan placement (load scratch).
const PLACEMENT_SLOT: usize = 16;
/// Bytes per tensor of sort scratch (`u16`).
const ORDER_SLOT: usize = 2;
/// Bytes of model storage per tensor of the graph (the four slots above; a literal so that
/// the generated header can state it).
pub const QB_MODEL_BYTES_PER_TENSOR: usize = 178;

/// Bytes of the engine state's header slot (the engine handle).
const ENGINE_HEADER_SLOT: usize = 8192;
/// Bytes of the box buffer's slot.
const BOXES_SLOT: usize = 32 * 1024 + 64;
/// Bytes of the lanes buffer's slot.
const LANES_SLOT: usize = QB_MAX_LANES * (QB_MAX_LANE_POINTS * 8 + 64) + 64;
/// Bytes of the engine state that do not depend on the model (the three slots above; a
/// literal so that the generated header can state it).
pub const QB_ENGINE_FIXED_BYTES: usize = 108_672;

/// The decoder's box buffer.
///
/// cbindgen:ignore
pub(crate) type Boxes = Vec<Box3d, QB_MAX_BOXES>;
/// The decoder's lane buffer.
///
/// cbindgen:ignore
pub(crate) type Lanes = Vec<Lane<QB_MAX_LANE_POINTS>, QB_MAX_LANES>;

// Every object fits its slot and every slot keeps the next region aligned.
const _: () = {
    assert!(
        QB_MODEL_BYTES_PER_TENSOR == ENTRY_SLOT + PLAN_TENSOR_SLOT + PLACEMENT_SLOT + ORDER_SLOT
    );
    assert!(QB_ENGINE_FIXED_BYTES == ENGINE_HEADER_SLOT + BOXES_SLOT + LANES_SLOT);
    assert!(size_of::<QbModel>() <= QB_MODEL_HEADER_BYTES);
    assert!(align_of::<QbModel>() <= QB_STATE_ALIGN);
    assert!(size_of::<TensorEntry>() <= ENTRY_SLOT && align_of::<TensorEntry>() <= 16);
    assert!(size_of::<Tensor>() <= PLAN_TENSOR_SLOT && align_of::<Tensor>() <= 16);
    assert!(size_of::<Placement>() <= PLACEMENT_SLOT && align_of::<Placement>() <= 16);
    assert!(size_of::<u16>() == ORDER_SLOT);
    assert!(size_of::<QbEngine>() <= ENGINE_HEADER_SLOT);
    assert!(align_of::<QbEngine>() <= QB_STATE_ALIGN);
    assert!(size_of::<Boxes>() <= BOXES_SLOT && align_of::<Boxes>() <= QB_STATE_ALIGN);
    assert!(size_of::<Lanes>() <= LANES_SLOT && align_of::<Lanes>() <= QB_STATE_ALIGN);
    assert!(QB_MODEL_HEADER_BYTES.is_multiple_of(QB_STATE_ALIGN));
    assert!(
        ENTRY_SLOT.is_multiple_of(16)
            && PLAN_TENSOR_SLOT.is_multiple_of(16)
            && PLACEMENT_SLOT.is_multiple_of(16)
    );
    assert!(ENGINE_HEADER_SLOT.is_multiple_of(QB_STATE_ALIGN));
    assert!(BOXES_SLOT.is_multiple_of(QB_STATE_ALIGN) && LANES_SLOT.is_multiple_of(QB_STATE_ALIGN));
};

/// Byte offsets of the model storage's regions for `tensors` tensors.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ModelLayout {
    /// `TensorEntry` array.
    pub entries: usize,
    /// Plan `Tensor` array.
    pub plan_tensors: usize,
    /// Plan `Placement` array.
    pub placements: usize,
    /// `u16` sort scratch.
    pub order: usize,
    /// Total bytes.
    pub total: usize,
}

fn mul(a: usize, b: usize) -> QbResult<usize> {
    a.checked_mul(b).ok_or(QbStatus::QbErrSizeOverflow)
}

fn add(a: usize, b: usize) -> QbResult<usize> {
    a.checked_add(b).ok_or(QbStatus::QbErrSizeOverflow)
}

impl ModelLayout {
    /// The layout for `tensors` tensors (checked arithmetic).
    pub fn of(tensors: usize) -> QbResult<Self> {
        let entries = QB_MODEL_HEADER_BYTES;
        let plan_tensors = add(entries, mul(tensors, ENTRY_SLOT)?)?;
        let placements = add(plan_tensors, mul(tensors, PLAN_TENSOR_SLOT)?)?;
        let order = add(placements, mul(tensors, PLACEMENT_SLOT)?)?;
        let total = add(order, mul(tensors, ORDER_SLOT)?)?;
        Ok(Self {
            entries,
            plan_tensors,
            placements,
            order,
            total,
        })
    }
}

/// Byte offsets of the engine state's regions.
#[derive(Debug, Clone, Copy)]
pub(crate) struct EngineLayout {
    /// `Boxes`.
    pub boxes: usize,
    /// `Lanes`.
    pub lanes: usize,
    /// Lane labels (`u16` per lane cell).
    pub labels: usize,
    /// Map mask (a byte per map cell).
    pub map: usize,
    /// Voxels (a byte per voxel).
    pub voxels: usize,
    /// Total bytes.
    pub total: usize,
}

impl EngineLayout {
    /// The layout for the decoder buffer sizes (checked arithmetic).
    pub fn of(map_cells: usize, lane_cells: usize, occ_voxels: usize) -> QbResult<Self> {
        let boxes = ENGINE_HEADER_SLOT;
        let lanes = add(boxes, BOXES_SLOT)?;
        let labels = add(lanes, LANES_SLOT)?;
        let map = add(labels, mul(lane_cells, 2)?)?;
        let voxels = add(map, map_cells)?;
        let total = add(voxels, occ_voxels)?;
        Ok(Self {
            boxes,
            lanes,
            labels,
            map,
            voxels,
            total,
        })
    }
}
