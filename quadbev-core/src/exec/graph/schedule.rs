//! The schedule rules of a graph, checked at load in `O((ops + tensors) log tensors)`:
//! [`trace`] finds each tensor's producer and last reader in one pass over the ops (and the
//! rules about who may write and read what); [`Sweep`] proves that no op writes a byte of a
//! tensor that is still to be read.
//!
//! The sweep walks the schedule keeping the tensors that may still be live in a set ordered
//! by arena offset (a two-level bitset over their ranks). The set's tensors are pairwise
//! disjoint, so a new op output can only collide with the nearest tensors below and above
//! it: a colliding one that is dead (its last reader ran before this step) is dropped for
//! good and the next neighbour is looked at; a live one is the error. Every tensor enters and
//! leaves the set at most once.

use super::tensor::{TensorEntry, NONE};
use super::{rd, rule, us, Head, Header, Sections, GRAPH_HEADER_LEN, MAX_TENSORS};
use crate::error::Result;
use crate::exec::op::{Op, OP_RECORD_LEN};

/// Marks the graph inputs, then records per tensor the op that writes it and the last step
/// that reads it (the end of the frame for head outputs and carry sources), checking: inputs
/// distinct and not persistent; no op writes a graph input, a persistent tensor or a tensor
/// another op writes; an op reads only tensors written by an earlier op, graph inputs or
/// persistent ones; a head op reads only shared tensors or its own head's; every head output
/// is written by an op.
pub(super) fn trace(s: &Sections<'_>, h: &Header, t: &mut [TensorEntry]) -> Result<()> {
    let n = t.len();
    let index = |at: usize| -> Result<usize> {
        let i = us(rd(s.graph, at, "list")?)?;
        if i >= n {
            return Err(rule("tensor index out of range"));
        }
        Ok(i)
    };
    for k in 0..h.input_count {
        let i = index(GRAPH_HEADER_LEN + 4 * k)?;
        let e = &mut t[i];
        if e.desc.persistent {
            return Err(rule("graph input is persistent").at_tensor(i));
        }
        if e.input {
            return Err(rule("graph input listed twice").at_tensor(i));
        }
        e.input = true;
        // Written by the caller before the frame (or read in place from its buffer): live at
        // step 0 even if nothing reads it.
        e.last = 0;
    }
    if let Some(i) = t.iter().position(|e| e.desc.external && !e.input) {
        return Err(rule("external tensor not a graph input").at_tensor(i));
    }
    let outputs = GRAPH_HEADER_LEN + 4 * h.input_count;
    let carries = outputs + 4 * h.output_count;
    let ops = carries + 8 * h.carry_count;
    let end = h.op_count as u32; // <= MAX_OPS
    for step in 0..h.op_count {
        let at = ops + step * OP_RECORD_LEN;
        let r = s
            .graph
            .get(at..at + OP_RECORD_LEN)
            .ok_or(rule("op record out of range"))?;
        let op = Op::decode_at(r, n, step)?;
        let place = |what| rule(what).at_op(step, op.kind());
        let s32 = step as u32;
        for &i in op.input_list() {
            let e = &mut t[i];
            if e.producer == NONE {
                if !e.desc.persistent && !e.input {
                    return Err(place("op input not written by an earlier op"));
                }
            } else if e.producer_head != Head::Shared as u8 && e.producer_head != op.head as u8 {
                return Err(place("op reads a tensor of another head"));
            }
            e.last = if e.last == NONE { s32 } else { e.last.max(s32) };
        }
        let e = &mut t[op.output];
        if e.desc.persistent {
            return Err(place("op writes a persistent tensor"));
        }
        if e.input {
            return Err(place("op writes a graph input"));
        }
        if e.producer != NONE {
            return Err(place("tensor written by two ops"));
        }
        e.producer = s32;
        e.producer_head = op.head as u8;
        e.last = s32;
    }
    for k in 0..h.output_count {
        let o = index(outputs + 4 * k)?;
        if t[o].producer == NONE {
            return Err(rule("head output not written by any op").at_tensor(o));
        }
        t[o].last = end;
    }
    for k in 0..h.carry_count {
        let src = index(carries + 8 * k + 4)?;
        index(carries + 8 * k)?;
        if !t[src].desc.persistent {
            t[src].last = end;
        }
    }
    Ok(())
}

/// Sorts the tensors by `(offset, index)` into `order` and stores each one's position as its
/// rank (heapsort: no recursion, no allocation).
pub(super) fn rank_by_offset(t: &mut [TensorEntry], order: &mut [u16]) {
    // `t.len() <= MAX_TENSORS = 4096` (the header check), so indices fit u16.
    for (k, o) in order.iter_mut().enumerate() {
        *o = k as u16;
    }
    let key = |i: u16| (t[usize::from(i)].desc.offset, i);
    let n = order.len();
    let sift = |order: &mut [u16], mut root: usize, end: usize| loop {
        let mut child = 2 * root + 1;
        if child >= end {
            break;
        }
        if child + 1 < end && key(order[child + 1]) > key(order[child]) {
            child += 1;
        }
        if key(order[root]) >= key(order[child]) {
            break;
        }
        order.swap(root, child);
        root = child;
    };
    for root in (0..n / 2).rev() {
        sift(order, root, n);
    }
    for end in (1..n).rev() {
        order.swap(0, end);
        sift(order, 0, end);
    }
    for (r, &i) in order.iter().enumerate() {
        t[usize::from(i)].rank = r as u16;
    }
}

const WORDS: usize = MAX_TENSORS / 64;

/// The tensors that may still be live, by rank.
struct LiveSet {
    words: [u64; WORDS],
    summary: u64,
}

impl LiveSet {
    fn insert(&mut self, r: usize) {
        self.words[r / 64] |= 1 << (r % 64);
        self.summary |= 1 << (r / 64);
    }

    fn remove(&mut self, r: usize) {
        self.words[r / 64] &= !(1 << (r % 64));
        if self.words[r / 64] == 0 {
            self.summary &= !(1 << (r / 64));
        }
    }

    /// The highest rank below `r` in the set.
    fn below(&self, r: usize) -> Option<usize> {
        let (w, b) = (r / 64, r % 64);
        let m = self.words[w] & ((1u64 << b) - 1);
        if m != 0 {
            return Some(w * 64 + 63 - m.leading_zeros() as usize);
        }
        let s = self.summary & ((1u64 << w) - 1);
        if s == 0 {
            return None;
        }
        let w2 = 63 - s.leading_zeros() as usize;
        Some(w2 * 64 + 63 - self.words[w2].leading_zeros() as usize)
    }

    /// The lowest rank above `r` in the set.
    fn above(&self, r: usize) -> Option<usize> {
        let (w, b) = (r / 64, r % 64);
        let m = if b == 63 {
            0
        } else {
            self.words[w] & !((2u64 << b) - 1)
        };
        if m != 0 {
            return Some(w * 64 + m.trailing_zeros() as usize);
        }
        let s = if w == 63 {
            0
        } else {
            self.summary & !((2u64 << w) - 1)
        };
        if s == 0 {
            return None;
        }
        let w2 = s.trailing_zeros() as usize;
        Some(w2 * 64 + self.words[w2].trailing_zeros() as usize)
    }
}

/// Whether tensor `e` is still to be read at `step` (or is history).
fn live_at(e: &TensorEntry, step: u32) -> bool {
    e.desc.persistent || (e.last != NONE && e.last >= step)
}

impl LiveSet {
    /// Puts tensor `i` into the set at `step`; `false` when it overlaps a tensor still live.
    /// `op`: the op at `step`, whose output `i` is; an input it may overwrite
    /// ([`Op::may_overwrite`]) may overlap `i` only as exactly the same bytes and only when
    /// `step` is its last read.
    fn enter(
        &mut self,
        t: &[TensorEntry],
        order: &[u16],
        i: usize,
        step: u32,
        op: Option<&Op>,
    ) -> bool {
        let me = &t[i];
        let r = usize::from(me.rank);
        for side in [LiveSet::below, LiveSet::above] {
            while let Some(q) = side(self, r) {
                let o = &t[usize::from(order[q])];
                if !o.desc.overlaps(&me.desc) {
                    break;
                }
                let overwritten = op.is_some_and(|op| op.may_overwrite(usize::from(order[q])))
                    && o.desc.offset == me.desc.offset
                    && o.desc.len == me.desc.len
                    && !o.desc.persistent
                    && o.last == step;
                if live_at(o, step) && !overwritten {
                    return false;
                }
                self.remove(q);
            }
        }
        self.insert(r);
        true
    }
}

/// The sweep that proves that no op overwrites a tensor that is still to be read (see the
/// module doc): history and graph inputs enter first ([`Sweep::new`]), then each op's output
/// at its step ([`Sweep::output`]).
pub(super) struct Sweep<'t> {
    set: LiveSet,
    t: &'t [TensorEntry],
    order: &'t [u16],
}

impl<'t> Sweep<'t> {
    /// The set with the history and the graph inputs in it (`order`: the tensors by rank).
    pub(super) fn new(t: &'t [TensorEntry], order: &'t [u16]) -> Result<Self> {
        let mut s = Sweep {
            set: LiveSet {
                words: [0; WORDS],
                summary: 0,
            },
            t,
            order,
        };
        for (i, e) in t.iter().enumerate() {
            // An external input has no arena bytes: it never enters the set (a neighbour
            // that overlaps nothing would end the set's neighbour scan early).
            let arena_input = e.input && !e.desc.external;
            if (e.desc.persistent || arena_input) && !s.set.enter(t, order, i, 0, None) {
                return Err(rule(
                    "history or graph input overlaps another history or input tensor",
                )
                .at_tensor(i));
            }
        }
        Ok(s)
    }

    /// Enters the output of `op`, the op at `step`.
    pub(super) fn output(&mut self, step: usize, op: &Op) -> Result<()> {
        if self
            .set
            .enter(self.t, self.order, op.output, step as u32, Some(op))
        {
            return Ok(());
        }
        Err(rule(
            "op output overlaps a tensor that is still to be read (one of its inputs, a later op's input, a head output or a carry source)",
        )
        .at_op(step, op.kind()))
    }
}
