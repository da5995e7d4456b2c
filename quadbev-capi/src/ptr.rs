//! Checks of the raw pointers C hands in, before any of them becomes a Rust reference: NULL,
//! alignment, lengths, address-range arithmetic and overlap. Only `Region`'s constructors
//! look at addresses; the `unsafe` conversions to slices are in the callers, each after these
//! checks.

use crate::error::{QbResult, QbStatus};

/// A caller memory region `[start, start + len)`, its end computed without overflow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Region {
    /// First address.
    pub start: usize,
    /// Bytes.
    pub len: usize,
}

impl Region {
    /// The region of `len` bytes at `p`: NULL is an error unless `len` is 0 (then the region
    /// is empty at a dangling address `align`), a start not a multiple of `align` (a power of
    /// two) is `QB_ERR_MISALIGNED`, an end beyond the address space
    /// `QB_ERR_SIZE_OVERFLOW`.
    pub fn new<T>(p: *const T, len: usize, align: usize) -> QbResult<Self> {
        let start = p as usize;
        if start == 0 {
            if len == 0 {
                return Ok(Self {
                    start: align.max(1),
                    len: 0,
                });
            }
            return Err(QbStatus::QbErrNullPointer);
        }
        if align == 0 || !start.is_multiple_of(align) {
            return Err(QbStatus::QbErrMisaligned);
        }
        start.checked_add(len).ok_or(QbStatus::QbErrSizeOverflow)?;
        Ok(Self { start, len })
    }

    /// One past the last address (checked at construction).
    pub fn end(&self) -> usize {
        self.start.saturating_add(self.len)
    }

    /// Whether the two regions share a byte (empty regions share none).
    pub fn overlaps(&self, other: &Region) -> bool {
        self.len != 0 && other.len != 0 && self.start < other.end() && other.start < self.end()
    }

    /// The regions, pairwise: `QB_ERR_OVERLAP` when any two share a byte.
    pub fn disjoint(regions: &[Region]) -> QbResult<()> {
        for (i, a) in regions.iter().enumerate() {
            for b in regions.iter().skip(i.saturating_add(1)) {
                if a.overlaps(b) {
                    return Err(QbStatus::QbErrOverlap);
                }
            }
        }
        Ok(())
    }
}

/// `Ok(p)` for a non-NULL `p`, else `QB_ERR_NULL_POINTER`.
pub(crate) fn non_null<T>(p: *mut T) -> QbResult<*mut T> {
    if p.is_null() {
        Err(QbStatus::QbErrNullPointer)
    } else {
        Ok(p)
    }
}

/// Writes `v` through an out-pointer that may be NULL (then nothing is written).
pub(crate) fn put<T>(out: *mut T, v: T) {
    if !out.is_null() && (out as usize).is_multiple_of(core::mem::align_of::<T>()) {
        // Safety: `out` is non-NULL and aligned; the caller's contract (each function's doc)
        // is that a non-NULL out-pointer points to writable storage of a `T`.
        unsafe { out.write(v) };
    }
}

/// Checks an out-pointer: non-NULL and aligned for `T`.
pub(crate) fn out_ptr<T>(out: *mut T) -> QbResult<*mut T> {
    let p = non_null(out)?;
    if !(p as usize).is_multiple_of(core::mem::align_of::<T>()) {
        return Err(QbStatus::QbErrMisaligned);
    }
    Ok(p)
}

/// `size_of::<T>() * n`, checked.
pub(crate) fn bytes_of<T>(n: usize) -> QbResult<usize> {
    core::mem::size_of::<T>()
        .checked_mul(n)
        .ok_or(QbStatus::QbErrSizeOverflow)
}
