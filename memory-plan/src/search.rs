//! Searches over the placement order, with the [`GapRule::Lowest`] rule: a local search that
//! improves the best greedy order, and an exact branch and bound over all orders for small
//! problems.
//!
//! # Why searching orders is enough
//!
//! Take an optimal plan `P` of the nodes and list the nodes by increasing offset. Place them in
//! that order, each at the lowest aligned offset that overlaps no conflicting node placed before
//! it; call the result `Q`. Claim: every node `t` gets `q_t <= p_t`. By induction over the list:
//! a node `k` placed before `t` that conflicts with `t` has `p_k <= p_t`, and since `P` is valid
//! and both occupy bytes, `p_k + size_k <= p_t`; with `q_k <= p_k` the range of `k` in `Q` ends
//! at or below `p_t`. So `p_t` (aligned, as in `P`) is a feasible offset for `t` in `Q`, and the
//! lowest feasible one is at most `p_t`. Hence the arena of `Q` is at most that of `P`: the
//! lowest-offset rule over *some* order is optimal, and trying every order finds the optimum.
//!
//! The exact search tries fewer orders. Write `F(P)` for the plan the lowest-offset rule makes
//! in the order of `P`'s nodes sorted by (offset, index). The argument above shows `F(P) <= P`
//! node by node (nodes at one offset that both occupy bytes never conflict, so ties do not
//! matter), and `F(P)` is again optimal. Starting from an optimal plan, `P, F(P), F(F(P)), ...`
//! never increases and consists of non-negative integers, so it reaches an optimal `R` with
//! `F(R) = R`: placing `R`'s nodes in increasing (offset, index) order reproduces `R`. Hence
//! the search may discard every order in which a node lands at an (offset, index) lower than
//! the node placed just before it, and still meets an optimal plan.
//! In-place pairs are handled by trying both "merged" and "separate" for each pair (see
//! `crate::planner`), so the search stays over plain nodes.

use crate::greedy::{GapRule, Nodes};
use crate::problem::Result;
use quadbev_rng::{XorShift64Star, GOLDEN_GAMMA};

/// Local search over the order: `evaluations` random moves (move one node to another position,
/// or swap two), each accepted when the plan is no worse (sideways moves cross plateaus).
/// `order` holds the starting order with arena `arena` and receives the best order found.
/// Returns the arena of `order`. Stops early at `bound`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn improve(
    nodes: &Nodes<'_>,
    order: &mut [usize],
    trial: &mut [usize],
    off: &mut [usize],
    sorted: &mut [usize],
    mut arena: usize,
    bound: usize,
    evaluations: u32,
) -> Result<usize> {
    let n = order.len();
    if n < 2 {
        return Ok(arena);
    }
    // Seeded by the problem size, so that the same problem gives the same plan (the modulo
    // bias of `below` is irrelevant: n is at most the node count, far below 2^32).
    let mut rng = XorShift64Star::new(GOLDEN_GAMMA ^ (n as u64));
    for e in 0..evaluations {
        if arena <= bound {
            break;
        }
        let i = rng.below(n);
        let j = rng.below(n);
        if i == j {
            continue;
        }
        trial.copy_from_slice(order);
        if e % 2 == 0 {
            if i < j {
                trial[i..=j].rotate_left(1);
            } else {
                trial[j..=i].rotate_right(1);
            }
        } else {
            trial.swap(i, j);
        }
        if let Some(a) = nodes.place(trial, GapRule::Lowest, off, sorted, arena)? {
            arena = a;
            order.copy_from_slice(trial);
        }
    }
    Ok(arena)
}

/// Buffers of the exact search, one word per node each.
pub(crate) struct ExactBufs<'s> {
    /// Receives the best order when one better than the incumbent is found.
    pub best: &'s mut [usize],
    pub cur: &'s mut [usize],
    pub off: &'s mut [usize],
    pub sorted: &'s mut [usize],
    pub next: &'s mut [usize],
    pub used: &'s mut [usize],
    pub peak: &'s mut [usize],
}

/// Outcome of the exact search.
pub(crate) struct Exact {
    /// Arena of the best order found, when better than the incumbent.
    pub improved: Option<usize>,
    /// The whole tree was searched (or the bound was reached): the result is optimal.
    pub complete: bool,
}

/// Depth-first branch and bound over all placement orders: at each depth every unplaced node is
/// tried next at its lowest fit; a branch whose arena already reaches the best so far
/// (`incumbent`) is cut, and the search stops at `bound` or after `budget` placements.
pub(crate) fn exact(
    nodes: &Nodes<'_>,
    b: &mut ExactBufs<'_>,
    incumbent: usize,
    bound: usize,
    budget: u64,
) -> Result<Exact> {
    let n = nodes.len();
    let mut best = incumbent;
    let mut improved = None;
    if n == 0 || best <= bound {
        return Ok(Exact {
            improved,
            complete: true,
        });
    }
    b.used[..n].fill(0);
    b.next[0] = 0;
    let mut depth = 0usize;
    let mut spent = 0u64;
    loop {
        if b.next[depth] >= n {
            if depth == 0 {
                break;
            }
            depth -= 1;
            let c = b.cur[depth];
            b.used[c] = 0;
            Nodes::remove(b.sorted, depth + 1, c);
            b.next[depth] += 1;
            continue;
        }
        let c = b.next[depth];
        if b.used[c] != 0 {
            b.next[depth] += 1;
            continue;
        }
        spent += 1;
        if spent > budget {
            return Ok(Exact {
                improved,
                complete: false,
            });
        }
        let o = nodes.lowest_fit(c, &b.sorted[..depth], b.off)?;
        let end = o.checked_add(nodes.size[c]).ok_or(crate::Error::Overflow)?;
        // Canonical orders only: offsets (then indices) increase along the order.
        if depth > 0 {
            let prev = b.cur[depth - 1];
            if (o, c) < (b.off[prev], prev) {
                b.next[depth] += 1;
                continue;
            }
        }
        let before = if depth == 0 { 0 } else { b.peak[depth - 1] };
        let peak = before.max(end);
        if peak >= best {
            b.next[depth] += 1;
            continue;
        }
        b.off[c] = o;
        Nodes::insert(b.sorted, depth, b.off, c);
        b.used[c] = 1;
        b.cur[depth] = c;
        b.peak[depth] = peak;
        if depth + 1 == n {
            best = peak;
            improved = Some(peak);
            b.best[..n].copy_from_slice(&b.cur[..n]);
            if best <= bound {
                break;
            }
            b.used[c] = 0;
            Nodes::remove(b.sorted, depth + 1, c);
            b.next[depth] += 1;
        } else {
            depth += 1;
            b.next[depth] = 0;
        }
    }
    Ok(Exact {
        improved,
        complete: true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The instance of `tests/cases.rs::greedy_by_size_is_not_optimal_here`: optimum 5 (the
    /// bound); the lowest-offset rule in size order gives 6.
    const SIZE: [usize; 4] = [1, 3, 2, 4];
    const ALIGN: [usize; 4] = [1; 4];
    const FIRST: [usize; 4] = [0, 3, 2, 1];
    const LAST: [usize; 4] = [2, 3, 3, 1];

    fn nodes() -> Nodes<'static> {
        Nodes {
            size: &SIZE,
            align: &ALIGN,
            first: &FIRST,
            last: &LAST,
        }
    }

    #[test]
    fn exact_finds_the_optimum_and_stops_at_the_bound() {
        let n = nodes();
        let mut off = [0; 4];
        let mut sorted = [0; 4];
        assert_eq!(
            n.place(
                &[3, 1, 2, 0],
                GapRule::Lowest,
                &mut off,
                &mut sorted,
                usize::MAX
            ),
            Ok(Some(6))
        );
        let (mut best, mut cur, mut next, mut used, mut peak) =
            ([0; 4], [0; 4], [0; 4], [0; 4], [0; 4]);
        let mut bufs = ExactBufs {
            best: &mut best,
            cur: &mut cur,
            off: &mut off,
            sorted: &mut sorted,
            next: &mut next,
            used: &mut used,
            peak: &mut peak,
        };
        let r = exact(&n, &mut bufs, 6, 5, 1_000_000).unwrap();
        assert_eq!(r.improved, Some(5));
        assert!(r.complete);
        let order = best;
        let mut off = [0; 4];
        let mut sorted = [0; 4];
        assert_eq!(
            n.place(&order, GapRule::Lowest, &mut off, &mut sorted, usize::MAX),
            Ok(Some(5))
        );
        // A budget of one placement cannot finish.
        let (mut best, mut cur, mut next, mut used, mut peak) =
            ([0; 4], [0; 4], [0; 4], [0; 4], [0; 4]);
        let mut bufs = ExactBufs {
            best: &mut best,
            cur: &mut cur,
            off: &mut off,
            sorted: &mut sorted,
            next: &mut next,
            used: &mut used,
            peak: &mut peak,
        };
        assert!(!exact(&n, &mut bufs, 6, 5, 1).unwrap().complete);
    }

    #[test]
    fn local_search_never_worsens_and_finds_the_optimum_here() {
        let n = nodes();
        let mut order = [3, 1, 2, 0];
        let (mut trial, mut off, mut sorted) = ([0; 4], [0; 4], [0; 4]);
        let a = improve(&n, &mut order, &mut trial, &mut off, &mut sorted, 6, 5, 200).unwrap();
        assert_eq!(a, 5);
        assert_eq!(
            n.place(&order, GapRule::Lowest, &mut off, &mut sorted, usize::MAX),
            Ok(Some(5))
        );
        // Zero evaluations: unchanged.
        let mut order = [3, 1, 2, 0];
        let a = improve(&n, &mut order, &mut trial, &mut off, &mut sorted, 6, 5, 0).unwrap();
        assert_eq!((a, order), (6, [3, 1, 2, 0]));
    }
}
