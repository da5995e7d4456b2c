//! Decoders from head outputs to boxes, lanes, masks and voxels; fixed-capacity outputs
//! (`heapless`), f32 math without std (`micromath`).
//!
//! * [`view`]: [`HeadView`], a read-only view of one head output (float CHW on the host, INT8
//!   HWC with on-the-fly dequantization on the ECU) that every decoder reads, so both paths run
//!   the same decoder without copying.
//! * [`det`]: CenterPoint boxes (peak test, top-K, score threshold, circle NMS) into a
//!   `heapless::Vec<Box3d, N>`.
//! * [`map`]: BEVFusion map segmentation masks (one bit per class per cell).
//! * [`lane`]: BEVLaneDet lanes (confidence, embedding clustering, per-row polylines, class).
//! * [`occ`]: FlashOcc voxels (channel-to-height, argmax to `u8`).
//! * [`frame`]: the frame decoder the firmware and the host share: digests of the outputs of
//!   the heads that ran, their decode as the model's Heads section says, each head's latest
//!   result and the per-frame report.
//! * [`math`]: the `micromath` functions used (`exp`, `sigmoid`, `atan2`) and their measured
//!   error against `std`.
//!
//! Nothing here allocates: outputs are `heapless` collections or caller slices, scratch is a
//! caller slice or a fixed-size stack array whose size is a const generic. `heapless::Vec` is
//! used for the boxes (`det`: output `Vec<Box3d, N>`, the top-K list and the kept NMS centres)
//! and the lanes (`lane`: clusters, output `Vec<Lane<P>, L>` and each lane's points); `micromath`
//! only in [`math`]. No input (shapes,
//! lengths, `NaN`, infinities) makes a decoder panic; each documents what `NaN` does.

pub mod det;
pub mod frame;
pub mod lane;
pub mod map;
pub mod math;
pub mod occ;
pub mod view;

pub use view::{Cut, HeadView, Layout, Quant, ViewData};

use crate::error::{Error, Result};

/// Where a head's BEV grid lies in the ego frame (metres).
///
/// Axis convention of every decoder: row `r` is the y index, column `col` the x index. The
/// continuous grid coordinate `(u, v)` (columns, rows; cell `(r, col)` spans `[col, col + 1)`
/// by `[r, r + 1)`) maps to `x = u * cell + x_min`, `y = v * cell + y_min`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BevGrid {
    /// x of the grid's lower edge (the left edge of column 0).
    pub x_min: f32,
    /// y of the grid's lower edge (the lower edge of row 0).
    pub y_min: f32,
    /// Cell size (for CenterPoint: voxel size times the output stride).
    pub cell: f32,
}

impl BevGrid {
    /// Errors unless `x_min`, `y_min` are finite and `cell` is finite and `> 0`.
    pub fn check(&self) -> Result<()> {
        if !(self.x_min.is_finite() && self.y_min.is_finite()) {
            return Err(Error::InvalidParameter("BEV grid origin must be finite"));
        }
        if !(self.cell.is_finite() && self.cell > 0.0) {
            return Err(Error::InvalidParameter(
                "BEV grid cell size must be finite and > 0",
            ));
        }
        Ok(())
    }

    /// Metres of a continuous column coordinate: `u * cell + x_min`.
    #[inline]
    pub fn x(&self, u: f32) -> f32 {
        u * self.cell + self.x_min
    }

    /// Metres of a continuous row coordinate: `v * cell + y_min`.
    #[inline]
    pub fn y(&self, v: f32) -> f32 {
        v * self.cell + self.y_min
    }
}
