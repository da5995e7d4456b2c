//! A cheap check of a plan, meant to run on the device when a model blob is loaded: `no_std`,
//! no allocation, `O(n^2)` in tensors, and an error that names the tensors and the fault.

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
pub fn verify(problem: &Problem<'_>, placements: &[Placement]) -> Result<()> {
    problem.validate()?;
    let tensors = problem.tensors;
    if placements.len() != tensors.len() {
        return Err(Error::PlacementLength {
            expected: tensors.len(),
            actual: placements.len(),
        });
    }
    for (i, (t, p)) in tensors.iter().zip(placements).enumerate() {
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
    for a in 0..tensors.len() {
        for b in a + 1..tensors.len() {
            let (ta, tb) = (&tensors[a], &tensors[b]);
            let (pa, pb) = (&placements[a], &placements[b]);
            if pa.pool != pb.pool || !ta.conflicts_with(tb) {
                continue;
            }
            // Both ends are within capacity (checked above), so these sums do not overflow.
            let disjoint = pa.offset + ta.size <= pb.offset || pb.offset + tb.size <= pa.offset;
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
