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
//! first live step and leaves it after its last (the ranks sorted by first step and by last
//! step, merged so that a tensor leaves before another enters only when its last step is
//! before the other's first; persistent tensors live from step 0 to `u32::MAX`). The set holds
//! ranks in a tree of bit words, so the live ranks just below and just above a rank cost
//! `O(log n)` (a few word operations).
//!
//! While no overlap is found, the set's ranges are pairwise disjoint or identical, so sorted by
//! rank (offset) their ends do not decrease either. A tensor `[s, e)` of rank `r` entering the
//! set then overlaps a range of its pool if and only if it overlaps a live neighbour in rank:
//! the one just below `r` starts at or before `s` and has the largest end of those, the one just
//! above starts at or after `s` and has the lowest start of those (ranks in between are in the
//! same pool). A neighbour overlapping not at `s` is never exempt; one at `s` must be a declared
//! in-place partner, and so must every live range identical to it, which sit next to it in rank
//! (a tensor has at most two partners, so this walk is short).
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

/// Words of scratch per tensor (see [`verify_scratch_len`]): the rank order, the ranks by
/// first and by last step, and one for the rank set (which needs fewer).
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

    // Events: the ranks by first live step (entering) and by last live step (leaving), each
    // filled in tensor order (schedules number tensors roughly by step, so both sorts start
    // nearly sorted). The tree's words hold each tensor's rank meanwhile.
    let (enter, leave) = events.split_at_mut(n);
    let (enter, leave) = (&mut enter[..m], &mut leave[..m]);
    for (r, &t) in order.iter().enumerate() {
        tree[t] = r;
    }
    let mut k = 0usize;
    for (t, tensor) in tensors.iter().enumerate() {
        if tensor.size > 0 {
            enter[k] = tree[t];
            leave[k] = tree[t];
            k += 1;
        }
    }
    enter.sort_unstable_by_key(|&r| tensors[order[r]].live_from());
    leave.sort_unstable_by_key(|&r| tensors[order[r]].live_to());
    let (enter, leave) = (&*enter, &*leave);

    let Some(mut live) = RankSet::new(tree, m) else {
        // Cannot happen (the tree needs fewer than `m` words); the pair scan decides.
        return true;
    };
    let mut left = 0usize;
    for &rank in enter {
        let t = order[rank];
        // Leave every tensor whose last step is before this one's first (a tensor whose last
        // step is this first step stays: both are live at it).
        let from = tensors[t].live_from();
        while let Some(&gone) = leave.get(left) {
            if tensors[order[gone]].live_to() >= from {
                break;
            }
            live.remove(gone);
            left += 1;
        }
        let p = placements[t];
        let start = p.offset;
        // Within capacity (checked), so no overflow; saturating keeps misuse panic-free.
        let end = start.saturating_add(tensors[t].size);
        // The live neighbours in rank: the one below starts at or before `start` and has the
        // largest end of those, the one above starts at or after `start` and has the lowest
        // start of those. An overlap not at `start` is never exempt.
        if let Some(c) = live.below(rank) {
            let pu = placements[order[c]];
            if pu.pool == p.pool && pu.offset.saturating_add(tensors[order[c]].size) > start {
                let exempt = pu.offset == start
                    && partners_at(problem, placements, order, &live, (c, t, false));
                if !exempt {
                    return true;
                }
            }
        }
        if let Some(c) = live.above(rank) {
            let pu = placements[order[c]];
            if pu.pool == p.pool && pu.offset < end {
                let exempt = pu.offset == start
                    && partners_at(problem, placements, order, &live, (c, t, true));
                if !exempt {
                    return true;
                }
            }
        }
        live.insert(rank);
    }
    false
}

/// True when the live ranks from `c` on (up or down) that sit where `order[c]` does (same pool
/// and offset) are all declared in-place partners of tensor `t`. In a valid problem the walk
/// stops at the second rank at the latest (three tensors live at one step cannot form two
/// in-place pairs), but it does not rely on that.
fn partners_at(
    problem: &Problem<'_>,
    placements: &[Placement],
    order: &[usize],
    live: &RankSet<'_>,
    (c, t, up): (usize, usize, bool),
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
        next = if up { live.above(r) } else { live.below(r) };
    }
    true
}

/// Bits per word of the [`RankSet`].
const BITS: usize = usize::BITS as usize;
/// Most levels of a [`RankSet`]: `BITS^MAX_LEVELS` exceeds any `usize` rank count.
const MAX_LEVELS: usize = 16;

/// A set of ranks `0..len` as a tree of bit words: level 0 has one bit per rank, each level
/// above one bit per nonzero word of the level below, up to a level of one word. Insert,
/// remove and the nearest present rank below or above cost `O(log_BITS n)` word operations.
struct RankSet<'s> {
    words: &'s mut [usize],
    /// Each level's first word in `words` (`base[l]..base[l + 1]`).
    base: [usize; MAX_LEVELS + 1],
    levels: usize,
}

impl<'s> RankSet<'s> {
    /// The empty set over `len` ranks in (a prefix of) `words`; `None` when `words` is too
    /// short, which it never is with `len` words or more.
    fn new(words: &'s mut [usize], len: usize) -> Option<Self> {
        let mut base = [0usize; MAX_LEVELS + 1];
        let (mut levels, mut count) = (0usize, len);
        while count > 1 || levels == 0 {
            count = count.div_ceil(BITS);
            let next = base[levels].checked_add(count)?;
            levels += 1;
            *base.get_mut(levels)? = next;
        }
        let words = words.get_mut(..base[levels])?;
        words.fill(0);
        Some(Self {
            words,
            base,
            levels,
        })
    }

    /// Word `w` of level `l` (zero past the end).
    fn word(&self, l: usize, w: usize) -> usize {
        self.words.get(self.base[l] + w).copied().unwrap_or(0)
    }

    /// Adds rank `r`.
    fn insert(&mut self, r: usize) {
        let mut pos = r;
        for l in 0..self.levels {
            let Some(word) = self.words.get_mut(self.base[l] + pos / BITS) else {
                return;
            };
            let was = *word;
            *word |= 1 << (pos % BITS);
            if was != 0 {
                return;
            }
            pos /= BITS;
        }
    }

    /// Removes rank `r`.
    fn remove(&mut self, r: usize) {
        let mut pos = r;
        for l in 0..self.levels {
            let Some(word) = self.words.get_mut(self.base[l] + pos / BITS) else {
                return;
            };
            *word &= !(1 << (pos % BITS));
            if *word != 0 {
                return;
            }
            pos /= BITS;
        }
    }

    /// The highest present rank below `r`.
    fn below(&self, r: usize) -> Option<usize> {
        let mut pos = r;
        for l in 0..self.levels {
            let (w, b) = (pos / BITS, pos % BITS);
            let x = self.word(l, w) & ((1 << b) - 1);
            if let Some(bit) = x.checked_ilog2() {
                // Down to level 0, taking the highest bit of each word.
                let mut pos = w * BITS + bit as usize;
                for k in (0..l).rev() {
                    pos = pos * BITS + self.word(k, pos).checked_ilog2()? as usize;
                }
                return Some(pos);
            }
            pos = w;
        }
        None
    }

    /// The lowest present rank above `r`.
    fn above(&self, r: usize) -> Option<usize> {
        let mut pos = r;
        for l in 0..self.levels {
            let (w, b) = (pos / BITS, pos % BITS);
            let x = self.word(l, w) & (!1usize).wrapping_shl(b as u32);
            if x != 0 {
                // Down to level 0, taking the lowest bit of each word.
                let mut pos = w * BITS + x.trailing_zeros() as usize;
                for k in (0..l).rev() {
                    let word = self.word(k, pos);
                    if word == 0 {
                        return None;
                    }
                    pos = pos * BITS + word.trailing_zeros() as usize;
                }
                return Some(pos);
            }
            pos = w;
        }
        None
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

    /// The rank set against a plain list, over sizes that need one, two and three levels.
    #[test]
    fn rank_set_neighbours() {
        for len in [1usize, 5, BITS, BITS + 1, BITS * BITS + 3] {
            let mut words = vec![7usize; len];
            let mut set = RankSet::new(&mut words, len).unwrap();
            let mut present = vec![false; len];
            let mut x = 0x9E37_79B9_7F4A_7C15u64;
            for _ in 0..4 * len {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let r = (x % len as u64) as usize;
                if present[r] {
                    set.remove(r);
                } else {
                    set.insert(r);
                }
                present[r] = !present[r];
                let q = ((x >> 32) % len as u64) as usize;
                let below = (0..q).rev().find(|&k| present[k]);
                let above = (q + 1..len).find(|&k| present[k]);
                assert_eq!(set.below(q), below, "len {len} q {q}");
                assert_eq!(set.above(q), above, "len {len} q {q}");
            }
        }
    }
}
