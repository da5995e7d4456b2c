//! [`verify_with_scratch`]: the check of [`verify`](fn@crate::verify) with an `O(n log n)`
//! overlap test in caller scratch, for problems with many tensors (a device checks the plan of
//! a model at load).
//!
//! # The sweep
//!
//! Two tensors conflict only when they are in one pool, both occupy bytes, are live at a common
//! step and their byte ranges intersect. In a valid plan the tensors of one pool live at any one
//! step are byte-disjoint, except a declared in-place pair at the very same offset (which, in a
//! valid problem, also has the same size: the two ranges are identical).
//!
//! Tensors of nonzero size are ranked by `(pool, offset, index)`; each enters a set at its
//! first live step and leaves it after its last (events sorted by `(step, enter before
//! leave)`, persistent tensors live from step 0 to `u32::MAX`). The set holds ranks in a
//! Fenwick tree of counts, so "the present rank just below `q`" costs `O(log n)`.
//!
//! While no overlap is found, the set's ranges are pairwise disjoint or identical, so sorted by
//! offset their ends do not decrease either. A tensor `[s, e)` entering the set then overlaps a
//! range of its pool if and only if it overlaps `C`, the present range with the highest rank
//! among those of its pool starting below `e` (`C` has the largest end of them). When `C` does
//! not start at `s` the overlap is not exempt; when it does, every range overlapping the new one
//! is identical to `C` and sits just below it in rank, and each must be a declared in-place
//! partner of the new tensor (a tensor has at most two partners, so this walk is short).
//!
//! Any two conflicting tensors are both in the set when the later one of them enters (the
//! later first step is within both lifetimes), so the sweep finds an overlap whenever the pair
//! scan would. It only decides *whether* one exists: the error then comes from the pair scan of
//! [`verify`](fn@crate::verify), which names the lowest pair, so both functions return the same
//! `Result` on every input.
//!
//! Cost: two sorts of at most `2n` words and `O(log n)` per event, `O(n log n)` for an accepted
//! plan; `O(n^2)` for one rejected for an overlap (the pair scan). The problem's rules are
//! checked in `O(n)`: the in-place rule "two outputs declare the same input" marks each claimed
//! input in the scratch instead of comparing each declaration with the tensors before it.

use crate::problem::{Error, Placement, Problem, Result};
use crate::verify::{check_count, check_each_tensor, first_overlap};

/// Words of scratch per tensor (see [`verify_scratch_len`]): the rank order, two events and a
/// Fenwick tree node.
const WORDS_PER_TENSOR: usize = 4;

/// Words of scratch ([`verify_with_scratch`]'s last argument) a problem with `tensors` tensors
/// needs.
pub const fn verify_scratch_len(tensors: usize) -> usize {
    tensors.saturating_mul(WORDS_PER_TENSOR)
}

/// Checks that `placements` is a valid plan of `problem`, exactly as
/// [`verify`](fn@crate::verify) does (same rules, same error for every input, overlaps named by
/// the lowest pair `(a, b)` in lexicographic order), in `O(n log n)` instead of `O(n^2)` for an
/// accepted plan. `scratch` must hold at least [`verify_scratch_len`]`(problem.tensors.len())`
/// words; its contents on entry do not matter.
///
/// [`Error::ScratchTooSmall`] comes first (the scratch also serves the problem's in-place
/// rules); then the errors of [`verify`](fn@crate::verify) in its order. A plan rejected for an
/// overlap costs the `O(n^2)` pair scan that names the pair.
pub fn verify_with_scratch(
    problem: &Problem<'_>,
    placements: &[Placement],
    scratch: &mut [usize],
) -> Result<()> {
    let n = problem.tensors.len();
    let needed = verify_scratch_len(n);
    if scratch.len() < needed || needed == usize::MAX {
        return Err(Error::ScratchTooSmall {
            needed,
            actual: scratch.len(),
        });
    }
    let scratch = &mut scratch[..needed];
    // `Problem::validate` with a claim marker per tensor instead of comparing each declaration
    // with the tensors before it: the rules are checked in the same order, so the error is the
    // same.
    {
        let claimed = &mut scratch[..n];
        claimed.fill(0);
        problem.validate_with(|_, input| {
            claimed
                .get_mut(input)
                .is_some_and(|c| core::mem::replace(c, 1) != 0)
        })?;
    }
    check_count(problem, placements)?;
    check_each_tensor(problem, placements)?;
    if any_overlap(problem, placements, scratch) {
        first_overlap(problem, placements)
    } else {
        Ok(())
    }
}

/// The sweep: true when some pair of tensors may overlap (never false when the pair scan would
/// reject). `scratch` has [`WORDS_PER_TENSOR`] words per tensor; the per-tensor checks passed.
fn any_overlap(problem: &Problem<'_>, placements: &[Placement], scratch: &mut [usize]) -> bool {
    let tensors = problem.tensors;
    let n = tensors.len();
    let (order, rest) = scratch.split_at_mut(n);
    let (events, rest) = rest.split_at_mut(n.saturating_mul(2).min(rest.len()));
    let tree = rest;

    // Ranks: the tensors of nonzero size by (pool, offset, index).
    let mut m = 0usize;
    for (t, tensor) in tensors.iter().enumerate() {
        if tensor.size > 0 {
            order[m] = t;
            m += 1;
        }
    }
    let order = &mut order[..m];
    order.sort_unstable_by_key(|&t| {
        let p = &placements[t];
        (p.pool, p.offset, t)
    });
    let order = &*order;

    // Events: 2 * rank enters, 2 * rank + 1 leaves; by step, entering before leaving.
    let events = &mut events[..2 * m];
    for (k, e) in events.iter_mut().enumerate() {
        *e = k;
    }
    events.sort_unstable_by_key(|&e| {
        let t = &tensors[order[e / 2]];
        if e % 2 == 0 {
            (t.live_from(), 0u8)
        } else {
            (t.live_to(), 1u8)
        }
    });

    let mut live = Fenwick::new(&mut tree[..m]);
    for &e in events.iter() {
        let rank = e / 2;
        if e % 2 == 1 {
            live.remove(rank);
            continue;
        }
        let t = order[rank];
        let p = placements[t];
        let start = p.offset;
        // Within capacity (checked), so no overflow; saturating keeps misuse panic-free.
        let end = start.saturating_add(tensors[t].size);
        // Ranks of this pool starting below `end`, and of lower pools, are below `q`.
        let q = order.partition_point(|&u| {
            let pu = &placements[u];
            (pu.pool, pu.offset) < (p.pool, end)
        });
        if let Some(c) = live.below(q) {
            let u = order[c];
            let pu = placements[u];
            if pu.pool == p.pool && pu.offset.saturating_add(tensors[u].size) > start {
                // `C` overlaps: exempt only if it and every range identical to it is a
                // declared in-place partner at the same offset.
                if pu.offset != start || !partners_at(problem, placements, order, &live, c, t) {
                    return true;
                }
            }
        }
        live.insert(rank);
    }
    false
}

/// True when the present ranks from `c` down that start where `order[c]` does (same pool and
/// offset) are all declared in-place partners of tensor `t`. In a valid problem the walk stops
/// at the second rank at the latest (three tensors live at one step cannot form two in-place
/// pairs), but it does not rely on that.
fn partners_at(
    problem: &Problem<'_>,
    placements: &[Placement],
    order: &[usize],
    live: &Fenwick<'_>,
    c: usize,
    t: usize,
) -> bool {
    let at = placements[order[c]];
    let mut next = Some(c);
    while let Some(r) = next {
        let u = order[r];
        if placements[u] != at {
            return true;
        }
        if !problem.in_place_pair(t, u) {
            return false;
        }
        next = live.below(r);
    }
    true
}

/// A set of ranks `0..len` as a Fenwick tree of counts (node `k` at index `k - 1`).
struct Fenwick<'s> {
    tree: &'s mut [usize],
}

impl<'s> Fenwick<'s> {
    /// The empty set over `tree.len()` ranks.
    fn new(tree: &'s mut [usize]) -> Self {
        tree.fill(0);
        Self { tree }
    }

    /// Adds rank `r` (not present).
    fn insert(&mut self, r: usize) {
        let mut k = r + 1;
        while let Some(node) = k.checked_sub(1).and_then(|i| self.tree.get_mut(i)) {
            *node = node.wrapping_add(1);
            k += k & k.wrapping_neg();
        }
    }

    /// Removes rank `r` (present).
    fn remove(&mut self, r: usize) {
        let mut k = r + 1;
        while let Some(node) = k.checked_sub(1).and_then(|i| self.tree.get_mut(i)) {
            *node = node.wrapping_sub(1);
            k += k & k.wrapping_neg();
        }
    }

    /// How many present ranks are below `q`.
    fn count_below(&self, q: usize) -> usize {
        let mut k = q.min(self.tree.len());
        let mut sum = 0usize;
        while k > 0 {
            sum = sum.wrapping_add(self.tree[k - 1]);
            k &= k - 1;
        }
        sum
    }

    /// The highest present rank below `q`, if any.
    fn below(&self, q: usize) -> Option<usize> {
        let c = self.count_below(q);
        if c == 0 {
            return None;
        }
        // Descend to the largest `pos` with fewer than `c` present ranks below it: the `c`-th
        // present rank (from 1) is then `pos`.
        let len = self.tree.len();
        let mut step = if len == 0 {
            0
        } else {
            1usize << (usize::BITS - 1 - len.leading_zeros())
        };
        let (mut pos, mut rest) = (0usize, c);
        while step > 0 {
            let k = pos + step;
            if k <= len && self.tree[k - 1] < rest {
                pos = k;
                rest -= self.tree[k - 1];
            }
            step >>= 1;
        }
        // `pos < len` whenever the counts are consistent; never hand out a rank past the end.
        Some(pos).filter(|&p| p < len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Pool, Tensor};

    /// The walk over identical ranges: `validate` forbids three mutually live identical
    /// tensors of which two pairs are in place (`ChainAtOneStep`), so only a problem that
    /// skips validation reaches it. b overwrites a and c overwrites b, all at step 1 and
    /// offset 0: (a, c) is not a pair.
    #[test]
    fn walk_finds_a_non_partner_below_a_partner() {
        let ts = [
            Tensor::new(8, 1, 0, 1),
            Tensor::new(8, 1, 1, 1).overwriting(0),
            Tensor::new(8, 1, 1, 2).overwriting(1),
        ];
        let pools = [Pool { capacity: 64 }];
        let problem = Problem {
            tensors: &ts,
            pools: &pools,
        };
        let out = [Placement { offset: 0, pool: 0 }; 3];
        let mut scratch = [0usize; verify_scratch_len(3)];
        assert!(any_overlap(&problem, &out, &mut scratch));
        assert_eq!(
            first_overlap(&problem, &out),
            Err(Error::Overlap { a: 0, b: 2 })
        );
        // Without c the pair alone is exempt.
        let problem = Problem {
            tensors: &ts[..2],
            pools: &pools,
        };
        assert!(!any_overlap(&problem, &out[..2], &mut scratch[..8]));
    }

    #[test]
    fn fenwick_below() {
        let mut tree = [0usize; 13];
        let mut f = Fenwick::new(&mut tree);
        assert_eq!(f.below(13), None);
        for r in [0, 5, 6, 12] {
            f.insert(r);
        }
        let below: Vec<_> = (0..=14).map(|q| f.below(q)).collect();
        let want: Vec<_> = (0..=14usize)
            .map(|q| [0, 5, 6, 12].into_iter().filter(|&r| r < q).max())
            .collect();
        assert_eq!(below, want);
        f.remove(6);
        assert_eq!(f.below(12), Some(5));
        assert_eq!(f.below(13), Some(12));
    }
}
