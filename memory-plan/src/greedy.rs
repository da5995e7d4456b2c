//! Greedy placement: one node at a time, in a given order, at an offset chosen among the gaps
//! left by the already placed nodes that are live at a common step.
//!
//! A *node* is a tensor, or a group of tensors merged by in-place declarations (they share one
//! offset; the group is live from the first member's first step to the last member's last).
//!
//! Two gap rules:
//! * [`GapRule::BestFit`]: the smallest gap that holds the node, else on top of everything it
//!   conflicts with. With the order "size, largest first" this is the *greedy by size* offset
//!   calculation of Pisarchyk & Lee (2020), the baseline. (TFLite Micro's greedy planner uses
//!   the same order with the lowest gap that fits.)
//! * [`GapRule::Lowest`]: the lowest aligned offset that holds the node. Every order gives a
//!   valid plan, and some order gives an optimal one (proof in [`crate::search`]), which is what
//!   the order searches rely on.

use crate::problem::{round_up, Error, Result};

/// How a node picks its gap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum GapRule {
    /// Smallest gap that fits (Pisarchyk & Lee).
    BestFit,
    /// Lowest offset that fits.
    Lowest,
}

/// The orders the greedy placement is tried with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Order {
    /// Size, largest first (ties: lower index first).
    Size,
    /// Greedy by conflicts: bytes of the node plus all nodes it is live with, largest first.
    Conflict,
    /// Size times lifetime length, largest first.
    Area,
    /// Lifetime length, longest first.
    Length,
    /// First step, earliest first (ties: largest first).
    Start,
}

impl Order {
    /// Every order, in the sequence the planner tries them.
    pub const ALL: [Order; 5] = [
        Order::Size,
        Order::Conflict,
        Order::Area,
        Order::Length,
        Order::Start,
    ];
}

/// Read-only view of the nodes of one pool (all slices have one entry per node).
#[derive(Clone, Copy)]
pub(crate) struct Nodes<'a> {
    pub size: &'a [usize],
    pub align: &'a [usize],
    pub first: &'a [usize],
    pub last: &'a [usize],
}

impl Nodes<'_> {
    pub fn len(&self) -> usize {
        self.size.len()
    }

    /// Both occupy bytes and are live at a common step.
    pub fn conflict(&self, a: usize, b: usize) -> bool {
        self.size[a] > 0
            && self.size[b] > 0
            && self.first[a] <= self.last[b]
            && self.first[b] <= self.last[a]
    }

    fn end(&self, off: &[usize], k: usize) -> Result<usize> {
        off[k].checked_add(self.size[k]).ok_or(Error::Overflow)
    }

    /// Lowest aligned offset for `t` that overlaps no conflicting node in `sorted` (placed
    /// nodes, ascending offset).
    pub fn lowest_fit(&self, t: usize, sorted: &[usize], off: &[usize]) -> Result<usize> {
        if self.size[t] == 0 {
            return Ok(0);
        }
        // Invariant: `cand` never exceeds the lowest feasible offset, and every node passed so
        // far ends at or below `cand`; a node starting at or past `cand + size` ends the scan
        // because all later ones start even higher.
        let mut cand = 0usize;
        for &k in sorted {
            if !self.conflict(t, k) {
                continue;
            }
            let top = cand.checked_add(self.size[t]).ok_or(Error::Overflow)?;
            if off[k] >= top {
                break;
            }
            cand = cand.max(round_up(self.end(off, k)?, self.align[t])?);
        }
        Ok(cand)
    }

    /// Smallest gap between conflicting placed nodes that holds `t`, else on top of them.
    pub fn best_fit(&self, t: usize, sorted: &[usize], off: &[usize]) -> Result<usize> {
        if self.size[t] == 0 {
            return Ok(0);
        }
        let mut prev_end = 0usize;
        let mut best: Option<(usize, usize)> = None;
        for &k in sorted {
            if !self.conflict(t, k) {
                continue;
            }
            let start = round_up(prev_end, self.align[t])?;
            let top = start.checked_add(self.size[t]).ok_or(Error::Overflow)?;
            if off[k] >= top {
                let gap = off[k] - start;
                if best.is_none_or(|(g, _)| gap < g) {
                    best = Some((gap, start));
                }
            }
            prev_end = prev_end.max(self.end(off, k)?);
        }
        match best {
            Some((_, start)) => Ok(start),
            None => round_up(prev_end, self.align[t]),
        }
    }

    /// Inserts node `t` (offset already in `off`) into `sorted[..placed]`, keeping it ordered
    /// by offset then index.
    pub fn insert(sorted: &mut [usize], placed: usize, off: &[usize], t: usize) {
        let mut i = placed;
        while i > 0 && (off[sorted[i - 1]], sorted[i - 1]) > (off[t], t) {
            sorted[i] = sorted[i - 1];
            i -= 1;
        }
        sorted[i] = t;
    }

    /// Removes node `t` from `sorted[..placed]`.
    pub fn remove(sorted: &mut [usize], placed: usize, t: usize) {
        if let Some(pos) = sorted[..placed].iter().position(|&k| k == t) {
            sorted.copy_within(pos + 1..placed, pos);
        }
    }

    /// Places every node of `order` with `rule`; offsets go to `off`, `sorted` is scratch.
    /// Returns the arena (highest end), or `None` as soon as it would exceed `cutoff`.
    pub fn place(
        &self,
        order: &[usize],
        rule: GapRule,
        off: &mut [usize],
        sorted: &mut [usize],
        cutoff: usize,
    ) -> Result<Option<usize>> {
        let mut peak = 0usize;
        for (placed, &t) in order.iter().enumerate() {
            let o = match rule {
                GapRule::BestFit => self.best_fit(t, &sorted[..placed], off)?,
                GapRule::Lowest => self.lowest_fit(t, &sorted[..placed], off)?,
            };
            off[t] = o;
            peak = peak.max(self.end(off, t)?);
            if peak > cutoff {
                return Ok(None);
            }
            Self::insert(sorted, placed, off, t);
        }
        Ok(Some(peak))
    }

    /// Writes the nodes into `order` sorted by `kind`; `key` is scratch (one word per node).
    pub fn fill_order(&self, kind: Order, order: &mut [usize], key: &mut [usize]) {
        let n = self.len();
        for (i, k) in key.iter_mut().enumerate().take(n) {
            let length = self.last[i].saturating_sub(self.first[i]).saturating_add(1);
            *k = match kind {
                Order::Size | Order::Start => self.size[i],
                Order::Conflict => (0..n)
                    .filter(|&j| j == i || self.conflict(i, j))
                    .fold(0usize, |acc, j| acc.saturating_add(self.size[j])),
                Order::Area => self.size[i].saturating_mul(length),
                Order::Length => length,
            };
        }
        for (i, o) in order.iter_mut().enumerate().take(n) {
            *o = i;
        }
        let size = self.size;
        let first = self.first;
        let key = &key[..n];
        order[..n].sort_unstable_by(|&a, &b| match kind {
            Order::Size => key[b].cmp(&key[a]).then(a.cmp(&b)),
            Order::Start => first[a]
                .cmp(&first[b])
                .then(key[b].cmp(&key[a]))
                .then(a.cmp(&b)),
            Order::Conflict | Order::Area | Order::Length => key[b]
                .cmp(&key[a])
                .then(size[b].cmp(&size[a]))
                .then(a.cmp(&b)),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Placed: node 0 at 0..4, node 1 at 10..12, node 2 at 20..30; all live at step 0.
    /// A 2-byte node fits at 4 (gap 6 bytes) and at 12 (gap 8 bytes): the lowest rule takes 4,
    /// best fit also 4 (smaller gap). A 7-byte node fits only at 12 (gap 8) or on top (30).
    #[test]
    fn gap_rules() {
        let size = [4, 2, 10, 2, 7];
        let align = [1, 1, 1, 1, 1];
        let first = [0; 5];
        let last = [0; 5];
        let nodes = Nodes {
            size: &size,
            align: &align,
            first: &first,
            last: &last,
        };
        let off = [0, 10, 20, 0, 0];
        let sorted = [0, 1, 2];
        assert_eq!(nodes.lowest_fit(3, &sorted, &off), Ok(4));
        assert_eq!(nodes.best_fit(3, &sorted, &off), Ok(4));
        assert_eq!(nodes.lowest_fit(4, &sorted, &off), Ok(12));
        assert_eq!(nodes.best_fit(4, &sorted, &off), Ok(12));
        // Alignment 8: the 2-byte node cannot start at 4; 8..10 still fits below node 1.
        let align8 = [1, 1, 1, 8, 1];
        let nodes8 = Nodes {
            align: &align8,
            ..nodes
        };
        assert_eq!(nodes8.lowest_fit(3, &sorted, &off), Ok(8));
        assert_eq!(nodes8.best_fit(3, &sorted, &off), Ok(8));
        // Best fit prefers the tighter gap even when it is higher. Node 1 moved to 13..15:
        // gaps 4..13 (9 bytes) and 15..20 (5 bytes). A 5-byte node: lowest 4, best fit 15.
        let off2 = [0, 13, 20, 0, 0];
        let size3 = [4, 2, 10, 2, 5];
        let nodes3 = Nodes {
            size: &size3,
            ..nodes
        };
        assert_eq!(nodes3.lowest_fit(4, &sorted, &off2), Ok(4));
        assert_eq!(nodes3.best_fit(4, &sorted, &off2), Ok(15));
    }

    #[test]
    fn nodes_not_live_together_are_ignored() {
        let size = [8, 8];
        let align = [1, 1];
        let first = [0, 1];
        let last = [0, 1];
        let nodes = Nodes {
            size: &size,
            align: &align,
            first: &first,
            last: &last,
        };
        assert!(!nodes.conflict(0, 1));
        assert_eq!(nodes.lowest_fit(1, &[0], &[0, 0]), Ok(0));
    }

    #[test]
    fn orders() {
        // Node 2 lives longest, node 1 is largest, node 0 starts first.
        let size = [2, 9, 4];
        let align = [1; 3];
        let first = [0, 1, 1];
        let last = [0, 1, 5];
        let nodes = Nodes {
            size: &size,
            align: &align,
            first: &first,
            last: &last,
        };
        let mut order = [0; 3];
        let mut key = [0; 3];
        nodes.fill_order(Order::Size, &mut order, &mut key);
        assert_eq!(order, [1, 2, 0]);
        nodes.fill_order(Order::Length, &mut order, &mut key);
        assert_eq!(order, [2, 1, 0]);
        nodes.fill_order(Order::Start, &mut order, &mut key);
        assert_eq!(order, [0, 1, 2]);
        // Areas: 2, 9, 24.
        nodes.fill_order(Order::Area, &mut order, &mut key);
        assert_eq!(order, [2, 1, 0]);
        // Conflict sums: 0 alone 2; 1 and 2 meet: 13 each, ties by size.
        nodes.fill_order(Order::Conflict, &mut order, &mut key);
        assert_eq!(order, [1, 2, 0]);
    }
}
