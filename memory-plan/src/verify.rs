//! The check a device runs on a plan when a model blob is loaded: `no_std`, no allocation, and
//! an error that names the tensors and the fault. Two entry points give the same `Result` for
//! every input:
//!
//! * [`verify`]: the plain reference, no scratch, `O(n^2)` in tensors: its overlap test looks
//!   at every pair of tensors, and [`Problem::validate`] compares each in-place declaration with
//!   the tensors before it (`O(n * d)` for `d` declarations).
//! * [`verify_with_scratch`](crate::verify_with_scratch): the same check with
//!   [`verify_scratch_len`](crate::verify_scratch_len)`(n)` words of caller scratch,
//!   `O(n log n)` for an accepted plan: the problem's rules are checked in `O(n)` (a claim
//!   marker per tensor replaces the comparisons), and whether any overlap exists is decided by a
//!   sweep over steps in `O(n log n)`. Only when one exists does it run the pair scan of
//!   [`verify`] to name the lowest pair, so a plan rejected for an overlap costs `O(n^2)`.

use crate::problem::{Error, Placement, Problem, Result};

/// Checks that `placements` is a valid plan of `problem`:
///
/// * the problem itself is valid ([`Problem::validate`]);
/// * every tensor is in an existing pool no faster than its preferred one
///   ([`Error::WrongPool`]), ends within that pool's capacity ([`Error::OutOfPool`]) and has an
///   offset that is a multiple of its alignment ([`Error::Misaligned`]);
/// * no two tensors of one pool that are live at a common step share a byte
///   ([`Error::Overlap`]), except a declared in-place pair at the very same offset.
///
/// Per-tensor faults are reported for the lowest tensor index first, then overlaps for the
/// lowest pair `(a, b)` in lexicographic order.
///
/// The overlap test compares every pair: `O(n^2)` in tensors. For large problems use
/// [`verify_with_scratch`](crate::verify_with_scratch), which returns the same `Result` in
/// `O(n log n)` for accepted plans.
pub fn verify(problem: &Problem<'_>, placements: &[Placement]) -> Result<()> {
    check_tensors(problem, placements)?;
    first_overlap(problem, placements)
}

/// The placement count check of [`verify`]: one entry per tensor.
pub(crate) fn check_count(problem: &Problem<'_>, placements: &[Placement]) -> Result<()> {
    let tensors = problem.tensors;
    if placements.len() != tensors.len() {
        return Err(Error::PlacementLength {
            expected: tensors.len(),
            actual: placements.len(),
        });
    }
    Ok(())
}

/// Per-tensor checks of [`verify`] (pool, end within capacity, alignment), lowest tensor first;
/// `problem` is valid and `placements` has one entry per tensor.
pub(crate) fn check_each_tensor(problem: &Problem<'_>, placements: &[Placement]) -> Result<()> {
    for (i, (t, p)) in problem.tensors.iter().zip(placements).enumerate() {
        let Some(pool) = problem.pools.get(p.pool).filter(|_| p.pool >= t.pool) else {
            return Err(Error::WrongPool {
                tensor: i,
                pool: p.pool,
            });
        };
        if p.offset
            .checked_add(t.size)
            .is_none_or(|end| end > pool.capacity)
        {
            return Err(Error::OutOfPool {
                tensor: i,
                pool: p.pool,
                capacity: pool.capacity,
            });
        }
        // align is a power of two (validated), so the mask test is exact.
        if p.offset & (t.align - 1) != 0 {
            return Err(Error::Misaligned {
                tensor: i,
                offset: p.offset,
                align: t.align,
            });
        }
    }
    Ok(())
}

/// [`Problem::validate`], [`check_count`] then [`check_each_tensor`].
fn check_tensors(problem: &Problem<'_>, placements: &[Placement]) -> Result<()> {
    problem.validate()?;
    check_count(problem, placements)?;
    check_each_tensor(problem, placements)
}

/// The pair scan: [`Error::Overlap`] for the lowest overlapping pair `(a, b)` in lexicographic
/// order, `O(n^2)`. Meant to run after [`check_tensors`] passed.
pub(crate) fn first_overlap(problem: &Problem<'_>, placements: &[Placement]) -> Result<()> {
    let tensors = problem.tensors;
    let n = tensors.len().min(placements.len());
    for a in 0..n {
        for b in a + 1..n {
            let (ta, tb) = (&tensors[a], &tensors[b]);
            let (pa, pb) = (&placements[a], &placements[b]);
            if pa.pool != pb.pool || !ta.conflicts_with(tb) {
                continue;
            }
            // Both ends are within capacity (checked before), so these sums do not overflow;
            // saturating keeps a misuse from panicking.
            let disjoint = pa.offset.saturating_add(ta.size) <= pb.offset
                || pb.offset.saturating_add(tb.size) <= pa.offset;
            if disjoint {
                continue;
            }
            if pa.offset == pb.offset && problem.in_place_pair(a, b) {
                continue;
            }
            return Err(Error::Overlap { a, b });
        }
    }
    Ok(())
}
