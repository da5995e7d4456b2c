//! The planner: assigns tensors to pools, runs every strategy on each pool and keeps the best
//! plan, with a report against the lower bound.

use crate::bound::bound_where;
use crate::greedy::{GapRule, Nodes, Order};
use crate::problem::{Error, Placement, Problem, Result, MAX_POOLS};
use crate::search::{exact, improve, ExactBufs};

/// Words of scratch per tensor (see [`scratch_len`]).
const WORDS_PER_TENSOR: usize = 16;
/// Marks a tensor that is not (yet) in any pool.
const NONE: usize = usize::MAX;
/// With more in-place pairs than this in one pool, the exact search tries only "all merged"
/// and "none merged" instead of every subset.
const MAX_PAIR_SUBSETS_BITS: usize = 6;

/// Words of scratch ([`plan`]'s last argument) a problem with `tensors` tensors needs.
pub const fn scratch_len(tensors: usize) -> usize {
    tensors.saturating_mul(WORDS_PER_TENSOR)
}

/// Knobs of the planner. [`Options::default`] is what the tests and the report use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Options {
    /// Run only the greedy-by-size baseline.
    pub baseline_only: bool,
    /// Use in-place declarations when that lowers the arena.
    pub in_place: bool,
    /// Random moves of the local search over the order, per in-place variant.
    pub search_evaluations: u32,
    /// Pools with at most this many nodes get the exact branch and bound.
    pub exact_limit: usize,
    /// Placements the exact search may try (per in-place subset) before it gives up.
    pub exact_budget: u64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            baseline_only: false,
            in_place: true,
            search_evaluations: 300,
            exact_limit: 9,
            exact_budget: 400_000,
        }
    }
}

impl Options {
    /// Only the greedy-by-size baseline (Pisarchyk & Lee), no in-place use.
    pub fn baseline() -> Self {
        Self {
            baseline_only: true,
            in_place: false,
            ..Self::default()
        }
    }
}

/// The strategy that produced a pool's plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Strategy {
    /// Greedy by size with best-fit gaps (the baseline).
    GreedyBySize,
    /// Lowest-offset greedy in one of the fixed orders.
    Greedy(Order),
    /// Local search over the placement order.
    LocalSearch,
    /// Exact branch and bound over placement orders.
    BranchAndBound,
}

/// How one pool is used by a plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PoolUsage {
    /// Tensors placed in the pool.
    pub tensors: usize,
    /// The pool's capacity.
    pub capacity: usize,
    /// Bytes the plan uses (highest end of a tensor).
    pub arena_bytes: usize,
    /// Lower bound for the tensors of this pool (see [`crate::bound`]).
    pub lower_bound: usize,
    /// Bytes the greedy-by-size baseline needs for the same tensors.
    pub greedy_bytes: usize,
    /// Strategy that produced the plan.
    pub strategy: Strategy,
    /// In-place pairs that share an offset in the plan.
    pub in_place_merged: usize,
    /// The plan is proven optimal (it meets the bound, or the exact search completed).
    pub optimal: bool,
}

const EMPTY_POOL: PoolUsage = PoolUsage {
    tensors: 0,
    capacity: 0,
    arena_bytes: 0,
    lower_bound: 0,
    greedy_bytes: 0,
    strategy: Strategy::GreedyBySize,
    in_place_merged: 0,
    optimal: true,
};

/// What a plan costs, against its lower bound, the baseline and no reuse at all.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PlanReport {
    /// Strategy of the pool with the largest arena.
    pub strategy: Strategy,
    /// Sum over pools of the bytes used.
    pub arena_bytes: usize,
    /// Sum over pools of the lower bounds (for the chosen pool assignment).
    pub lower_bound: usize,
    /// Sum over pools of the greedy-by-size baseline.
    pub greedy_bytes: usize,
    /// Sum of all tensor sizes (no reuse).
    pub naive_bytes: usize,
    /// Every pool's plan is proven optimal.
    pub optimal: bool,
    /// Number of pools (entries of `pool_usage` that are meaningful).
    pub pool_count: usize,
    /// Per pool, in pool order; entries past `pool_count` are unused.
    pub pool_usage: [PoolUsage; MAX_POOLS],
}

impl PlanReport {
    /// `arena_bytes / lower_bound` (1.0 when the bound is zero).
    pub fn ratio(&self) -> f32 {
        if self.lower_bound == 0 {
            1.0
        } else {
            self.arena_bytes as f32 / self.lower_bound as f32
        }
    }

    /// The pools' usage.
    pub fn pools(&self) -> &[PoolUsage] {
        &self.pool_usage[..self.pool_count.min(MAX_POOLS)]
    }
}

/// Which in-place pairs are merged into one node.
#[derive(Clone, Copy)]
enum Merge {
    None,
    All,
    /// Bit `k` set: the `k`-th mergeable pair of the pool (in tensor order) is merged.
    Mask(u64),
}

impl Merge {
    fn enabled(self, k: usize) -> bool {
        match self {
            Merge::None => false,
            Merge::All => true,
            Merge::Mask(m) => k < 64 && (m >> k) & 1 == 1,
        }
    }
}

/// The scratch, cut into one-word-per-tensor arrays.
struct Work<'s> {
    assign: &'s mut [usize],
    node_of: &'s mut [usize],
    tmp: &'s mut [usize],
    size: &'s mut [usize],
    align: &'s mut [usize],
    first: &'s mut [usize],
    last: &'s mut [usize],
    order: &'s mut [usize],
    trial: &'s mut [usize],
    best: &'s mut [usize],
    off: &'s mut [usize],
    sorted: &'s mut [usize],
    next: &'s mut [usize],
    used: &'s mut [usize],
    peak: &'s mut [usize],
    cand: &'s mut [usize],
}

impl<'s> Work<'s> {
    fn new(scratch: &'s mut [usize], n: usize) -> Self {
        let (assign, r) = scratch.split_at_mut(n);
        let (node_of, r) = r.split_at_mut(n);
        let (tmp, r) = r.split_at_mut(n);
        let (size, r) = r.split_at_mut(n);
        let (align, r) = r.split_at_mut(n);
        let (first, r) = r.split_at_mut(n);
        let (last, r) = r.split_at_mut(n);
        let (order, r) = r.split_at_mut(n);
        let (trial, r) = r.split_at_mut(n);
        let (best, r) = r.split_at_mut(n);
        let (off, r) = r.split_at_mut(n);
        let (sorted, r) = r.split_at_mut(n);
        let (next, r) = r.split_at_mut(n);
        let (used, r) = r.split_at_mut(n);
        let (peak, r) = r.split_at_mut(n);
        let (cand, _) = r.split_at_mut(n);
        Self {
            assign,
            node_of,
            tmp,
            size,
            align,
            first,
            last,
            order,
            trial,
            best,
            off,
            sorted,
            next,
            used,
            peak,
            cand,
        }
    }

    /// Builds the nodes of pool `pool` under `merge`; returns how many.
    fn build(&mut self, problem: &Problem<'_>, pool: usize, merge: Merge) -> usize {
        let tensors = problem.tensors;
        let n = tensors.len();
        let mut k = 0usize;
        for (t, tensor) in tensors.iter().enumerate() {
            self.tmp[t] = 0;
            if self.assign[t] != pool {
                continue;
            }
            if let Some(i) = tensor.in_place_of {
                if i < n && self.assign[i] == pool {
                    self.tmp[t] = usize::from(merge.enabled(k));
                    k += 1;
                }
            }
        }
        // Representative: follow merged in-place links to the chain's first input (chains are
        // acyclic in a valid problem; the step limit keeps a malformed one finite).
        for t in 0..n {
            if self.assign[t] != pool {
                self.node_of[t] = NONE;
                continue;
            }
            let mut r = t;
            for _ in 0..n {
                match tensors[r].in_place_of {
                    Some(i) if self.tmp[r] == 1 && i < n => r = i,
                    _ => break,
                }
            }
            self.node_of[t] = r;
        }
        let mut m = 0usize;
        for t in 0..n {
            if self.node_of[t] == t {
                self.tmp[t] = m;
                m += 1;
            }
        }
        for (t, tensor) in tensors.iter().enumerate() {
            let r = self.node_of[t];
            if r == NONE {
                continue;
            }
            let id = self.tmp[r];
            self.node_of[t] = id;
            let from = tensor.live_from() as usize;
            let to = if tensor.persistent {
                usize::MAX
            } else {
                tensor.last as usize
            };
            if r == t {
                self.size[id] = tensor.size;
                self.align[id] = tensor.align;
                self.first[id] = from;
                self.last[id] = to;
            }
        }
        // Second pass for the non-representatives (whose representative may come later).
        for (t, tensor) in tensors.iter().enumerate() {
            let id = self.node_of[t];
            if id == NONE {
                continue;
            }
            let to = if tensor.persistent {
                usize::MAX
            } else {
                tensor.last as usize
            };
            self.align[id] = self.align[id].max(tensor.align);
            self.first[id] = self.first[id].min(tensor.live_from() as usize);
            self.last[id] = self.last[id].max(to);
        }
        m
    }

    /// Greedy-by-size baseline on the unmerged nodes of `pool`; offsets in `off`.
    fn baseline(
        &mut self,
        problem: &Problem<'_>,
        pool: usize,
        cutoff: usize,
    ) -> Result<Option<usize>> {
        let m = self.build(problem, pool, Merge::None);
        let Self {
            size,
            align,
            first,
            last,
            order,
            next,
            off,
            sorted,
            ..
        } = self;
        let nodes = Nodes {
            size: &size[..m],
            align: &align[..m],
            first: &first[..m],
            last: &last[..m],
        };
        nodes.fill_order(Order::Size, &mut order[..m], &mut next[..m]);
        nodes.place(&order[..m], GapRule::BestFit, off, sorted, cutoff)
    }

    /// Copies the node offsets of pool `pool` to the tensors; returns the merged pair count.
    fn write(&self, problem: &Problem<'_>, pool: usize, out: &mut [Placement]) -> usize {
        let mut merged = 0;
        for (t, tensor) in problem.tensors.iter().enumerate() {
            if self.assign[t] != pool {
                continue;
            }
            let id = self.node_of[t];
            out[t] = Placement {
                offset: self.off[id],
                pool,
            };
            if let Some(i) = tensor.in_place_of {
                if i < problem.tensors.len() && self.assign[i] == pool && self.node_of[i] == id {
                    merged += 1;
                }
            }
        }
        merged
    }

    /// Places the first `m` nodes in `self.order`'s order (or `best`'s, with `from_best`)
    /// with the lowest-offset rule.
    fn place_lowest(&mut self, m: usize, from_best: bool, cutoff: usize) -> Result<Option<usize>> {
        let Self {
            size,
            align,
            first,
            last,
            order,
            best,
            off,
            sorted,
            ..
        } = self;
        let nodes = Nodes {
            size: &size[..m],
            align: &align[..m],
            first: &first[..m],
            last: &last[..m],
        };
        let ord = if from_best { &best[..m] } else { &order[..m] };
        nodes.place(ord, GapRule::Lowest, off, sorted, cutoff)
    }
}

/// Plans `problem`: writes one [`Placement`] per tensor to `out` and reports the plan. `scratch`
/// must hold at least [`scratch_len`]`(problem.tensors.len())` words. Deterministic.
///
/// With several pools, each pool but the last is filled in turn with the tensors allowed in it
/// (preferred pool at or before it) in order of `weight / size`, highest first, each kept when
/// the greedy baseline still fits; the rest goes on to the next pool. Then every strategy runs
/// on each pool and the best plan is kept; ties go to the simpler strategy.
///
/// Errors: a malformed problem, `out` or `scratch` of the wrong size, overflow, or
/// [`Error::DoesNotFit`] with the pool and the bytes missing.
pub fn plan(
    problem: &Problem<'_>,
    options: &Options,
    out: &mut [Placement],
    scratch: &mut [usize],
) -> Result<PlanReport> {
    problem.validate()?;
    let n = problem.tensors.len();
    if out.len() != n {
        return Err(Error::PlacementLength {
            expected: n,
            actual: out.len(),
        });
    }
    let needed = scratch_len(n);
    if scratch.len() < needed || needed == usize::MAX {
        return Err(Error::ScratchTooSmall {
            needed,
            actual: scratch.len(),
        });
    }
    let mut w = Work::new(scratch, n);
    assign_pools(problem, &mut w)?;

    let mut report = PlanReport {
        strategy: Strategy::GreedyBySize,
        arena_bytes: 0,
        lower_bound: 0,
        greedy_bytes: 0,
        naive_bytes: problem.naive_bytes()?,
        optimal: true,
        pool_count: problem.pools.len(),
        pool_usage: [EMPTY_POOL; MAX_POOLS],
    };
    let mut largest = 0usize;
    for (p, pool) in problem.pools.iter().enumerate() {
        let usage = plan_pool(problem, p, options, &mut w, out)?;
        if usage.arena_bytes > pool.capacity {
            return Err(Error::DoesNotFit {
                pool: p,
                needed: usage.arena_bytes,
                capacity: pool.capacity,
                missing: usage.arena_bytes - pool.capacity,
            });
        }
        let add = |a: usize, b: usize| a.checked_add(b).ok_or(Error::Overflow);
        report.arena_bytes = add(report.arena_bytes, usage.arena_bytes)?;
        report.lower_bound = add(report.lower_bound, usage.lower_bound)?;
        report.greedy_bytes = add(report.greedy_bytes, usage.greedy_bytes)?;
        report.optimal &= usage.optimal;
        if p == 0 || usage.arena_bytes > largest {
            largest = usage.arena_bytes;
            report.strategy = usage.strategy;
        }
        report.pool_usage[p] = usage;
    }
    Ok(report)
}

/// Fills `w.assign`: which pool each tensor goes to.
fn assign_pools(problem: &Problem<'_>, w: &mut Work<'_>) -> Result<()> {
    let tensors = problem.tensors;
    let n = tensors.len();
    let last_pool = problem.pools.len() - 1;
    w.assign[..n].fill(NONE);
    for p in 0..last_pool {
        let capacity = problem.pools[p].capacity;
        let mut c = 0usize;
        for (t, tensor) in tensors.iter().enumerate() {
            if w.assign[t] == NONE && tensor.pool <= p {
                w.cand[c] = t;
                c += 1;
            }
        }
        // Benefit per byte, highest first: a before b when w_a / s_a > w_b / s_b, compared
        // exactly as w_a * s_b > w_b * s_a. Zero-size tensors cost no byte and go first, by
        // index: their ratio w / 0 is no number, and cross-multiplying with it is no total
        // order (the sort panicked on one; found by fuzzing).
        w.cand[..c].sort_unstable_by(|&a, &b| {
            let (ta, tb) = (&tensors[a], &tensors[b]);
            match (ta.size == 0, tb.size == 0) {
                (true, true) => a.cmp(&b),
                (true, false) => core::cmp::Ordering::Less,
                (false, true) => core::cmp::Ordering::Greater,
                (false, false) => {
                    let ka = u128::from(ta.weight) * tb.size as u128;
                    let kb = u128::from(tb.weight) * ta.size as u128;
                    kb.cmp(&ka).then(a.cmp(&b))
                }
            }
        });
        for i in 0..c {
            let t = w.cand[i];
            w.assign[t] = p;
        }
        if w.baseline(problem, p, capacity)?.is_some() {
            continue;
        }
        for i in 0..c {
            let t = w.cand[i];
            w.assign[t] = NONE;
        }
        for i in 0..c {
            let t = w.cand[i];
            w.assign[t] = p;
            if w.baseline(problem, p, capacity)?.is_none() {
                w.assign[t] = NONE;
            }
        }
    }
    for a in w.assign[..n].iter_mut() {
        if *a == NONE {
            *a = last_pool;
        }
    }
    Ok(())
}

/// Runs every strategy on pool `p`, writes the best plan to `out`.
fn plan_pool(
    problem: &Problem<'_>,
    p: usize,
    options: &Options,
    w: &mut Work<'_>,
    out: &mut [Placement],
) -> Result<PoolUsage> {
    let tensors = problem.tensors;
    let assign = &*w.assign;
    let bound = bound_where(problem, |t| assign[t] == p)?;
    let count = w.assign.iter().filter(|&&a| a == p).count();

    let greedy = w.baseline(problem, p, usize::MAX)?.ok_or(Error::Overflow)?;
    let mut usage = PoolUsage {
        tensors: count,
        capacity: problem.pools[p].capacity,
        arena_bytes: greedy,
        lower_bound: bound,
        greedy_bytes: greedy,
        strategy: Strategy::GreedyBySize,
        in_place_merged: 0,
        optimal: greedy <= bound,
    };
    usage.in_place_merged = w.write(problem, p, out);
    if options.baseline_only || usage.optimal {
        return Ok(usage);
    }

    let pairs = (0..tensors.len())
        .filter(|&t| {
            w.assign[t] == p
                && tensors[t]
                    .in_place_of
                    .is_some_and(|i| i < tensors.len() && w.assign[i] == p)
        })
        .count();
    let use_pairs = options.in_place && pairs > 0;
    let variants: &[Merge] = if use_pairs {
        &[Merge::None, Merge::All]
    } else {
        &[Merge::None]
    };

    // Fixed orders, then the local search from the variant's best order.
    for &merge in variants {
        let m = w.build(problem, p, merge);
        let mut variant_best = usize::MAX;
        for kind in Order::ALL {
            {
                let Work {
                    size,
                    align,
                    first,
                    last,
                    order,
                    next,
                    ..
                } = &mut *w;
                let nodes = Nodes {
                    size: &size[..m],
                    align: &align[..m],
                    first: &first[..m],
                    last: &last[..m],
                };
                nodes.fill_order(kind, &mut order[..m], &mut next[..m]);
            }
            let Some(a) = w.place_lowest(m, false, usize::MAX)? else {
                continue;
            };
            if a < variant_best {
                variant_best = a;
                w.best[..m].copy_from_slice(&w.order[..m]);
            }
            if a < usage.arena_bytes {
                usage.arena_bytes = a;
                usage.strategy = Strategy::Greedy(kind);
                usage.in_place_merged = w.write(problem, p, out);
            }
        }
        if usage.arena_bytes <= bound {
            break;
        }
        let improved = {
            let Work {
                size,
                align,
                first,
                last,
                best,
                trial,
                off,
                sorted,
                ..
            } = &mut *w;
            let nodes = Nodes {
                size: &size[..m],
                align: &align[..m],
                first: &first[..m],
                last: &last[..m],
            };
            improve(
                &nodes,
                &mut best[..m],
                &mut trial[..m],
                off,
                sorted,
                variant_best,
                bound,
                options.search_evaluations,
            )?
        };
        if improved < usage.arena_bytes {
            let a = w
                .place_lowest(m, true, usize::MAX)?
                .ok_or(Error::Overflow)?;
            usage.arena_bytes = a;
            usage.strategy = Strategy::LocalSearch;
            usage.in_place_merged = w.write(problem, p, out);
        }
    }

    // Exact search over orders, for every subset of merged in-place pairs.
    let m0 = w.build(problem, p, Merge::None);
    let mut complete = true;
    if usage.arena_bytes > bound && m0 <= options.exact_limit {
        let subsets: u64 = if !use_pairs {
            1
        } else if pairs <= MAX_PAIR_SUBSETS_BITS {
            1 << pairs
        } else {
            2
        };
        for s in 0..subsets {
            let merge = if !use_pairs {
                Merge::None
            } else if pairs <= MAX_PAIR_SUBSETS_BITS {
                Merge::Mask(s)
            } else if s == 0 {
                Merge::None
            } else {
                Merge::All
            };
            let m = w.build(problem, p, merge);
            let result = {
                let Work {
                    size,
                    align,
                    first,
                    last,
                    best,
                    trial,
                    off,
                    sorted,
                    next,
                    used,
                    peak,
                    ..
                } = &mut *w;
                let nodes = Nodes {
                    size: &size[..m],
                    align: &align[..m],
                    first: &first[..m],
                    last: &last[..m],
                };
                let mut bufs = ExactBufs {
                    best,
                    cur: trial,
                    off,
                    sorted,
                    next,
                    used,
                    peak,
                };
                exact(
                    &nodes,
                    &mut bufs,
                    usage.arena_bytes,
                    bound,
                    options.exact_budget,
                )?
            };
            complete &= result.complete;
            if result.improved.is_some() {
                let a = w
                    .place_lowest(m, true, usize::MAX)?
                    .ok_or(Error::Overflow)?;
                usage.arena_bytes = a;
                usage.strategy = Strategy::BranchAndBound;
                usage.in_place_merged = w.write(problem, p, out);
            }
            if usage.arena_bytes <= bound {
                break;
            }
        }
        complete &= pairs <= MAX_PAIR_SUBSETS_BITS || !use_pairs;
    } else {
        complete = false;
    }
    usage.optimal = usage.arena_bytes <= bound || complete;
    Ok(usage)
}
