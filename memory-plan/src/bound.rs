//! The lower bound of a schedule: the peak over steps of the bytes live at that step.
//!
//! At a step `s`, let `L` be the tensors of one pool live at `s`, with in-place outputs written
//! at `s` over an input whose last use is `s` counted once (the pair may share its bytes), and
//! let `A` be the smallest alignment in `L`. Every offset is a multiple of `A`. Sorting the
//! byte ranges by offset, each range but the topmost is followed by one that starts at a
//! multiple of `A` at or past its end, so it spans at least `round_up(size, A)` bytes; the
//! topmost spans `size`. Hence any plan needs at least
//! `sum(round_up(size, A)) - max(round_up(size, A) - size)` bytes at `s`, and the bound is the
//! largest of these over all steps. The live set only grows at a step where some tensor is
//! written, so it suffices to evaluate the steps `first` of the tensors (and step 0 for the
//! persistent ones): `O(n^2)`, no storage.

use crate::problem::{round_up, Error, Problem, Result};

/// Lower bound of the arena when all tensors share one pool (pools are ignored).
pub fn lower_bound(problem: &Problem<'_>) -> Result<usize> {
    problem.validate()?;
    bound_where(problem, |_| true)
}

/// Lower bound for the tensors `t` with `member(t)`; an in-place pair is counted once only
/// when both are members.
pub(crate) fn bound_where(problem: &Problem<'_>, member: impl Fn(usize) -> bool) -> Result<usize> {
    let tensors = problem.tensors;
    let mut peak = 0usize;
    let steps = tensors
        .iter()
        .enumerate()
        .filter(|&(i, t)| member(i) && !t.persistent)
        .map(|(_, t)| t.first)
        .chain(core::iter::once(0));
    for s in steps {
        let live = |i: usize| {
            let t = &tensors[i];
            member(i) && t.size > 0 && t.live_from() <= s && s <= t.live_to()
        };
        // A tensor written in place over a member input at this very step adds no byte.
        let shares = |i: usize| {
            let t = &tensors[i];
            t.first == s
                && t.in_place_of
                    .is_some_and(|src| src < tensors.len() && member(src))
        };
        let Some(min_align) = (0..tensors.len())
            .filter(|&i| live(i))
            .map(|i| tensors[i].align)
            .min()
        else {
            continue;
        };
        let mut sum = 0usize;
        let mut slack = 0usize;
        for i in (0..tensors.len()).filter(|&i| live(i) && !shares(i)) {
            let size = tensors[i].size;
            let foot = round_up(size, min_align)?;
            sum = sum.checked_add(foot).ok_or(Error::Overflow)?;
            slack = slack.max(foot - size);
        }
        peak = peak.max(sum - slack);
    }
    Ok(peak)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Pool, Tensor};

    const POOL: [Pool; 1] = [Pool { capacity: 1 << 20 }];

    fn bound(ts: &[Tensor]) -> Result<usize> {
        lower_bound(&Problem {
            tensors: ts,
            pools: &POOL,
        })
    }

    #[test]
    fn peak_of_live_bytes() {
        // Live: step 0: 10; step 1: 10 + 20; step 2: 20 + 5; step 3: 5.
        let ts = [
            Tensor::new(10, 1, 0, 1),
            Tensor::new(20, 1, 1, 2),
            Tensor::new(5, 1, 2, 3),
        ];
        assert_eq!(bound(&ts), Ok(30));
        // A persistent tensor adds to every step.
        let ts2 = [ts[0], ts[1], ts[2], Tensor::persistent(7, 1)];
        assert_eq!(bound(&ts2), Ok(37));
        assert_eq!(bound(&[Tensor::persistent(7, 1)]), Ok(7));
        assert_eq!(bound(&[]), Ok(0));
    }

    #[test]
    fn in_place_counted_once_at_its_step_only() {
        // t1 over t0 at step 1: 16, not 32. At step 2 t1 and t2 are both counted.
        let ts = [
            Tensor::new(16, 4, 0, 1),
            Tensor::new(16, 4, 1, 2).overwriting(0),
            Tensor::new(8, 4, 2, 2),
        ];
        assert_eq!(bound(&ts), Ok(24));
    }

    #[test]
    fn alignment_slack() {
        // Smallest alignment 4: footprints 4 + 8 + 4 = 16, largest slack 3 (the 1-byte one).
        let ts = [
            Tensor::new(1, 4, 0, 0),
            Tensor::new(6, 8, 0, 0),
            Tensor::new(4, 4, 0, 0),
        ];
        assert_eq!(bound(&ts), Ok(13));
        // Achievable: 6 bytes at 0 (align 8), 4 at 8, 1 at 12: arena 13.
    }
}
