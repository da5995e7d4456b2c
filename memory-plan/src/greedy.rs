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
