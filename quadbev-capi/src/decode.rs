//! Decoding after a frame: the frame report (digests of the outputs that ran and each head's
//! latest result, the core's `FrameDecoder`, the same loop the Rust firmware and the host
//! run) and copies of the latest decoded results into caller arrays of plain C structs.
//!
//! Copy-out convention: each `qb_engine_<result>` writes at most `capacity` elements and the
//! total to `*count`; when the total exceeds the capacity the first `capacity` are written
//! and the call returns `QB_ERR_BUFFER_TOO_SMALL` (so `*count` sizes a retry).

use core::ffi::c_char;
use core::fmt::Write as _;

use quadbev_core::decode::frame::{FrameReport, Latest};
use quadbev_core::exec::Head;

use crate::engine::{engine_mut, QbEngine};
use crate::error::{run_status, status, QbResult, QbStatus};
use crate::layout::QB_MAX_OUTPUTS;
use crate::ptr::{bytes_of, out_ptr, put, Region};

/// One head's latest decoded result.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct QbLatest {
    /// Non-zero when the head has a result (it ran and was decoded since init or reset).
    pub valid: u32,
    /// Frame it was decoded in (0 is the first frame after init or reset).
    pub frame: u64,
    /// Boxes, map cells (over all classes), lanes or occupied voxels.
    pub count: u64,
    /// FNV-1a 64 digest of the decoded result (the Rust firmware's and the host's).
    pub digest: u64,
}

/// The report of one decoded frame (the Rust firmware's report line as numbers).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QbFrameReport {
    /// Frame index (0 is the first frame after init or reset).
    pub frame: u64,
    /// Heads that ran (`QbHead` bits).
    pub mask: u32,
    /// Graph outputs (entries of `digests` that may be set).
    pub output_count: u32,
    /// Bit `k` set: output `k`'s head ran and `digests[k]` is its digest.
    pub ran: u64,
    /// FNV-1a 64 digest of output `k`'s bytes (0 where its head did not run).
    pub digests: [u64; QB_MAX_OUTPUTS],
    /// Latest detection (boxes).
    pub det: QbLatest,
    /// Latest map (cells with any class).
    pub map: QbLatest,
    /// Latest lanes.
    pub lane: QbLatest,
    /// Latest occupancy (occupied voxels).
    pub occ: QbLatest,
}

/// A decoded 3D box.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct QbBox {
    /// Class index.
    pub class_id: u32,
    /// Score in `[0, 1]`.
    pub score: f32,
    /// Centre x, y, z (metres, ego frame).
    pub center: [f32; 3],
    /// Sizes along x, y, z (metres).
    pub size: [f32; 3],
    /// Yaw (radians, `[-pi, pi]`).
    pub yaw: f32,
    /// Velocity vx, vy (m/s).
    pub velocity: [f32; 2],
    /// Heatmap cell it came from (`row * cols + col`).
    pub cell: u32,
}

/// A decoded lane: its points are `points[first_point .. first_point + point_count]` of the
/// same call.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct QbLane {
    /// Lane class.
    pub class_id: u32,
    /// Cells of its cluster.
    pub cells: u32,
    /// Index of its first point.
    pub first_point: u32,
    /// Its points (one per lane-grid column it covers, x increasing).
    pub point_count: u32,
    /// Non-zero: the lane had more rows than the library keeps points for.
    pub truncated: u32,
}

/// A point of a decoded lane.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct QbLanePoint {
    /// Index of its lane.
    pub lane: u32,
    /// x (metres, ego frame).
    pub x: f32,
    /// y (metres).
    pub y: f32,
}

/// A map cell with at least one class.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct QbMapCell {
    /// Row (y index) of the map grid.
    pub row: u32,
    /// Column (x index).
    pub col: u32,
    /// Bit `k` set: class `k` (multi-label).
    pub classes: u32,
}

/// An occupied voxel (class other than the free class).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct QbVoxel {
    /// Row (y index) of the occupancy grid.
    pub row: u32,
    /// Column (x index).
    pub col: u32,
    /// Height bin.
    pub z: u32,
    /// Class.
    pub class_id: u32,
}

fn latest(l: Option<Latest>) -> QbLatest {
    l.map_or(QbLatest::default(), |l| QbLatest {
        valid: 1,
        frame: l.frame,
        count: u64::try_from(l.count).unwrap_or(u64::MAX),
        digest: l.digest,
    })
}

fn c_report(r: &FrameReport, outputs: usize) -> QbFrameReport {
    let mut digests = [0u64; QB_MAX_OUTPUTS];
    for (d, s) in digests.iter_mut().zip(r.digests.iter()) {
        *d = *s;
    }
    QbFrameReport {
        frame: r.frame,
        mask: u32::from(r.mask.bits()),
        output_count: u32::try_from(outputs).unwrap_or(u32::MAX),
        ran: r.ran,
        digests,
        det: latest(r.det),
        map: latest(r.map),
        lane: latest(r.lane),
        occ: latest(r.occ),
    }
}

/// Decodes the heads that ran in the last frame (digests of their outputs, boxes, map,
/// lanes, voxels at the Heads section's settings), keeps each head's latest result and
/// writes the frame's report to `*out` (when `out` is not NULL). Decoding the same frame
/// again gives the same report.
///
/// Errors: a handle that is not a live engine, a misaligned `out`, no frame run since init
/// or reset (`QB_ERR_NO_FRAME`), a decoder failure (`QB_ERR_RUN`).
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// `engine` is NULL or the engine state; `out` is NULL or a writable `QbFrameReport`.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_decode(
    engine: *mut QbEngine,
    out: *mut QbFrameReport,
) -> QbStatus {
    status((|| {
        if !out.is_null() {
            out_ptr(out)?;
        }
        // Safety: the handle's contract is this function's.
        let e = unsafe { engine_mut(engine)? };
        let (frame, mask) = e.last.ok_or(QbStatus::QbErrNoFrame)?;
        let r = e
            .decoder
            .decode_frame(&e.engine, frame, mask)
            .map_err(run_status)?;
        let c = c_report(&r, e.engine.model().output_count());
        e.report = Some(r);
        put(out, c);
        Ok(())
    })())
}

/// A caller array of `cap` elements of `T` at `p` (NULL allowed when `cap` is 0).
///
/// # Safety
///
/// A non-NULL `p` points to `cap` writable elements of `T`.
unsafe fn out_array<'a, T>(p: *mut T, cap: usize) -> QbResult<&'a mut [T]> {
    Region::new(
        p.cast_const(),
        bytes_of::<T>(cap)?,
        core::mem::align_of::<T>(),
    )?;
    if p.is_null() {
        return Ok(&mut []);
    }
    // Safety: non-NULL, aligned (checked), `cap` writable elements (contract); the
    // elements are plain `repr(C)` numbers, overwritten before they are read.
    Ok(unsafe { core::slice::from_raw_parts_mut(p, cap) })
}

/// Writes `total` to `*count` and the too-small status when `total > cap`.
fn finish(count: *mut usize, total: usize, cap: usize) -> QbResult<()> {
    put(count, total);
    if total > cap {
        Err(QbStatus::QbErrBufferTooSmall)
    } else {
        Ok(())
    }
}

/// The engine whose `head` has a latest result.
///
/// # Safety
///
/// As `engine_mut`.
unsafe fn decoded<'a>(engine: *mut QbEngine, head: Head) -> QbResult<&'a mut QbEngine> {
    // Safety: the contract is the caller's.
    let e = unsafe { engine_mut(engine)? };
    if e.decoder.latest(head).is_none() {
        return Err(QbStatus::QbErrNoFrame);
    }
    Ok(e)
}

/// Copies the latest decoded boxes (copy-out convention of the module doc).
///
/// Errors: a handle that is not a live engine, NULL `count`, a NULL (with `capacity > 0`) or
/// misaligned array, no decoded detection yet (`QB_ERR_NO_FRAME`), more boxes than
/// `capacity` (`QB_ERR_BUFFER_TOO_SMALL`).
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// `engine` is NULL or the engine state; `out` is NULL or `capacity` writable `QbBox`es;
/// `count` is NULL or a writable `size_t`.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_boxes(
    engine: *mut QbEngine,
    out: *mut QbBox,
    capacity: usize,
    count: *mut usize,
) -> QbStatus {
    status((|| {
        let count = out_ptr(count)?;
        // Safety: the array's contract is this function's.
        let dst = unsafe { out_array(out, capacity)? };
        // Safety: the handle's contract is this function's.
        let e = unsafe { decoded(engine, Head::Det)? };
        let boxes = e.decoder.boxes();
        for (d, b) in dst.iter_mut().zip(boxes) {
            *d = QbBox {
                class_id: u32::from(b.class),
                score: b.score,
                center: b.center,
                size: b.size,
                yaw: b.yaw,
                velocity: b.velocity,
                cell: u32::try_from(b.cell).unwrap_or(u32::MAX),
            };
        }
        finish(count, boxes.len(), capacity)
    })())
}

/// Copies the latest decoded lanes and their points: lane `i` is `lanes[i]`, its points
/// `points[lanes[i].first_point ..][.. lanes[i].point_count]`. Writes the totals to
/// `*lane_count` and `*point_count`; `QB_ERR_BUFFER_TOO_SMALL` when either array is
/// too small (the lanes and points that fit are written; a lane's `first_point` may then
/// point past the written points).
///
/// Errors: as `qb_engine_boxes` (no decoded lanes yet: `QB_ERR_NO_FRAME`).
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// `engine` is NULL or the engine state; `lanes` / `points` are NULL or that many writable
/// elements; `lane_count` / `point_count` are NULL or writable `size_t`s.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_lanes(
    engine: *mut QbEngine,
    lanes: *mut QbLane,
    lane_capacity: usize,
    points: *mut QbLanePoint,
    point_capacity: usize,
    lane_count: *mut usize,
    point_count: *mut usize,
) -> QbStatus {
    status((|| {
        let lane_count = out_ptr(lane_count)?;
        let point_count = out_ptr(point_count)?;
        // Safety: the arrays' contract is this function's.
        let (ld, pd) = unsafe {
            (
                out_array(lanes, lane_capacity)?,
                out_array(points, point_capacity)?,
            )
        };
        // Safety: the handle's contract is this function's.
        let e = unsafe { decoded(engine, Head::Lane)? };
        let mut next = 0usize;
        let mut pts = pd.iter_mut();
        for (i, lane) in e.decoder.lanes().iter().enumerate() {
            let n = lane.points.len();
            if let Some(d) = ld.get_mut(i) {
                *d = QbLane {
                    class_id: u32::from(lane.class),
                    cells: u32::try_from(lane.cells).unwrap_or(u32::MAX),
                    first_point: u32::try_from(next).unwrap_or(u32::MAX),
                    point_count: u32::try_from(n).unwrap_or(u32::MAX),
                    truncated: u32::from(lane.truncated),
                };
            }
            let li = u32::try_from(i).unwrap_or(u32::MAX);
            for p in lane.points.iter() {
                if let Some(d) = pts.next() {
                    *d = QbLanePoint {
                        lane: li,
                        x: p[0],
                        y: p[1],
                    };
                }
            }
            next = next.saturating_add(n);
        }
        let nl = e.decoder.lanes().len();
        put(point_count, next);
        put(lane_count, nl);
        if nl > lane_capacity || next > point_capacity {
            return Err(QbStatus::QbErrBufferTooSmall);
        }
        Ok(())
    })())
}

/// Copies the cells of the latest decoded map that have at least one class, in row-major
/// order (copy-out convention of the module doc).
///
/// Errors: as `qb_engine_boxes` (no decoded map yet: `QB_ERR_NO_FRAME`).
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// `engine` is NULL or the engine state; `out` is NULL or `capacity` writable
/// `QbMapCell`s; `count` is NULL or a writable `size_t`.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_map_cells(
    engine: *mut QbEngine,
    out: *mut QbMapCell,
    capacity: usize,
    count: *mut usize,
) -> QbStatus {
    status((|| {
        let count = out_ptr(count)?;
        // Safety: the array's contract is this function's.
        let dst = unsafe { out_array(out, capacity)? };
        // Safety: the handle's contract is this function's.
        let e = unsafe { decoded(engine, Head::Map)? };
        let cols = e
            .decoder
            .settings()
            .map
            .as_ref()
            .map(|m| m.grid.cols)
            .filter(|&c| c > 0)
            .ok_or(QbStatus::QbErrRun)?;
        let mut total = 0usize;
        let mut slots = dst.iter_mut();
        for (k, &bits) in e.decoder.map_mask().iter().enumerate() {
            if bits == 0 {
                continue;
            }
            total = total.saturating_add(1);
            if let Some(d) = slots.next() {
                *d = QbMapCell {
                    row: u32::try_from(k.checked_div(cols).unwrap_or(0)).unwrap_or(u32::MAX),
                    col: u32::try_from(k.checked_rem(cols).unwrap_or(0)).unwrap_or(u32::MAX),
                    classes: u32::from(bits),
                };
            }
        }
        finish(count, total, capacity)
    })())
}

/// Copies the occupied voxels (class other than the free class) of the latest decoded
/// occupancy, in index order (row, column, height bin; copy-out convention of the module
/// doc).
///
/// Errors: as `qb_engine_boxes` (no decoded occupancy yet: `QB_ERR_NO_FRAME`).
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// `engine` is NULL or the engine state; `out` is NULL or `capacity` writable
/// `QbVoxel`s; `count` is NULL or a writable `size_t`.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_voxels(
    engine: *mut QbEngine,
    out: *mut QbVoxel,
    capacity: usize,
    count: *mut usize,
) -> QbStatus {
    status((|| {
        let count = out_ptr(count)?;
        // Safety: the array's contract is this function's.
        let dst = unsafe { out_array(out, capacity)? };
        // Safety: the handle's contract is this function's.
        let e = unsafe { decoded(engine, Head::Occ)? };
        let o = e
            .decoder
            .settings()
            .occ
            .as_ref()
            .ok_or(QbStatus::QbErrRun)?;
        let (cols, nz, free) = (o.grid.cols, o.config.nz, o.config.free_class);
        let per_row = cols
            .checked_mul(nz)
            .filter(|&v| v > 0)
            .ok_or(QbStatus::QbErrRun)?;
        let mut total = 0usize;
        let mut slots = dst.iter_mut();
        for (k, &class) in e.decoder.voxels().iter().enumerate() {
            if class == free {
                continue;
            }
            total = total.saturating_add(1);
            if let Some(d) = slots.next() {
                let row = k.checked_div(per_row).unwrap_or(0);
                let rest = k.checked_rem(per_row).unwrap_or(0);
                let u = |v: usize| u32::try_from(v).unwrap_or(u32::MAX);
                *d = QbVoxel {
                    row: u(row),
                    col: u(rest.checked_div(nz).unwrap_or(0)),
                    z: u(rest.checked_rem(nz).unwrap_or(0)),
                    class_id: u32::from(class),
                };
            }
        }
        finish(count, total, capacity)
    })())
}

/// A `fmt::Write` into a byte buffer that keeps one byte for the NUL.
struct Cursor<'b> {
    buf: &'b mut [u8],
    at: usize,
}

impl core::fmt::Write for Cursor<'_> {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let end = self.at.checked_add(s.len()).ok_or(core::fmt::Error)?;
        // Keep room for the terminating NUL.
        if end >= self.buf.len() {
            return Err(core::fmt::Error);
        }
        self.buf
            .get_mut(self.at..end)
            .ok_or(core::fmt::Error)?
            .copy_from_slice(s.as_bytes());
        self.at = end;
        Ok(())
    }
}

/// Writes the last decoded frame's report line (the Rust firmware's line:
/// `frame=<k> mask=<bits> out=<i>:<digest>,... det=<l> map=<l> lane=<l> occ=<l>`), NUL
/// terminated, into `buf` and its length without the NUL to `*written` (when not NULL).
/// 1,400 bytes hold any line (64 outputs).
///
/// Errors: a handle that is not a live engine, a NULL `buf`, no decoded frame
/// (`QB_ERR_NO_FRAME`), a buffer too small for the line and its NUL
/// (`QB_ERR_BUFFER_TOO_SMALL`; `buf` then holds an empty string when `len > 0`).
///
/// Thread safety: not thread-safe with any other call on the same engine.
///
/// # Safety
///
/// `engine` is NULL or the engine state; `buf` is NULL or `len` writable bytes; `written`
/// is NULL or a writable `size_t`.
#[no_mangle]
pub unsafe extern "C" fn qb_engine_report_line(
    engine: *mut QbEngine,
    buf: *mut c_char,
    len: usize,
    written: *mut usize,
) -> QbStatus {
    status((|| {
        let region = Region::new(crate::ptr::non_null(buf)?.cast_const(), len, 1)?;
        // Safety: the handle's contract is this function's.
        let e = unsafe { engine_mut(engine)? };
        let r = e.report.as_ref().ok_or(QbStatus::QbErrNoFrame)?;
        // Safety: non-NULL, `len` writable bytes (contract); bytes accept any value.
        let bytes = unsafe { core::slice::from_raw_parts_mut(buf.cast::<u8>(), region.len) };
        let mut c = Cursor { buf: bytes, at: 0 };
        let ok = write!(c, "{r}").is_ok();
        let end = if ok { c.at } else { 0 };
        if let Some(z) = c.buf.get_mut(end) {
            *z = 0;
        }
        if !ok {
            return Err(QbStatus::QbErrBufferTooSmall);
        }
        put(written, end);
        Ok(())
    })())
}
