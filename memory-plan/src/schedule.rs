//! A schedule helper: reorders independent ops of a graph to lower the peak of live bytes (for
//! example, stream cameras one at a time through a backbone instead of layer by layer), and
//! turns a graph and an order into the tensors of a planning problem.
//!
//! The graph is given in compressed form: op `k` writes one tensor of `sizes[k]` bytes and reads
//! the tensors of ops `inputs[starts[k]..starts[k + 1]]`. A tensor is live from the step of its
//! op to the step of its last reader; a tensor nobody reads is a graph output and lives to the
//! last step. The peak of an order is the largest, over steps, of the bytes live at that step
//! (alignment and in-place not included: this is the quantity the order changes).

use crate::problem::{Error, Result, Tensor};

/// An op graph (see the module documentation for the layout).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Graph<'a> {
    /// Output bytes of each op.
    pub sizes: &'a [usize],
    /// `sizes.len() + 1` entries, non-decreasing, from 0 to `inputs.len()`.
    pub starts: &'a [usize],
    /// Inputs of all ops, concatenated: indices of the ops whose outputs are read.
    pub inputs: &'a [usize],
}

/// Words of scratch [`reorder`], [`peak`] and [`lifetimes`] need for a graph of `ops` ops.
pub const fn schedule_scratch_len(ops: usize) -> usize {
    ops.saturating_mul(3)
}

impl Graph<'_> {
    fn ops(&self) -> usize {
        self.sizes.len()
    }

    fn inputs_of(&self, k: usize) -> &[usize] {
        &self.inputs[self.starts[k]..self.starts[k + 1]]
    }

    /// Checks the compressed layout and every input index.
    pub fn validate(&self) -> Result<()> {
        let n = self.ops();
        if self.starts.len() != n + 1
            || self.starts.first() != Some(&0)
            || self.starts.last() != Some(&self.inputs.len())
            || self.starts.windows(2).any(|w| w[0] > w[1])
        {
            return Err(Error::BadGraph { op: n });
        }
        for k in 0..n {
            if self.inputs_of(k).iter().any(|&i| i >= n || i == k) {
                return Err(Error::BadGraph { op: k });
            }
        }
        Ok(())
    }

    /// Readers left per op output (`readers[i]` = occurrences of `i` among the inputs).
    fn count_readers(&self, readers: &mut [usize]) {
        readers.fill(0);
        for &i in self.inputs {
            readers[i] += 1;
        }
    }
}

fn check_storage(graph: &Graph<'_>, order_len: usize, scratch: &[usize]) -> Result<()> {
    graph.validate()?;
    let n = graph.ops();
    if order_len != n {
        return Err(Error::PlacementLength {
            expected: n,
            actual: order_len,
        });
    }
    if scratch.len() < schedule_scratch_len(n) {
        return Err(Error::ScratchTooSmall {
            needed: schedule_scratch_len(n),
            actual: scratch.len(),
        });
    }
    Ok(())
}

/// Peak of live bytes when the ops run in `order` (a permutation in which every op comes after
/// its inputs, else [`Error::BadSchedule`]).
pub fn peak(graph: &Graph<'_>, order: &[usize], scratch: &mut [usize]) -> Result<usize> {
    check_storage(graph, order.len(), scratch)?;
    let n = graph.ops();
    let (readers, rest) = scratch.split_at_mut(n);
    let (done, _) = rest.split_at_mut(n);
    graph.count_readers(readers);
    done.fill(0);
    let mut live = 0usize;
    let mut peak = 0usize;
    for (step, &k) in order.iter().enumerate() {
        if k >= n || done[k] != 0 || graph.inputs_of(k).iter().any(|&i| done[i] == 0) {
            return Err(Error::BadSchedule { step });
        }
        live = live.checked_add(graph.sizes[k]).ok_or(Error::Overflow)?;
        peak = peak.max(live);
        done[k] = 1;
        for &i in graph.inputs_of(k) {
            readers[i] = readers[i].saturating_sub(1);
            if readers[i] == 0 {
                live = live.checked_sub(graph.sizes[i]).ok_or(Error::Overflow)?;
            }
        }
    }
    Ok(peak)
}

/// Net change of live bytes when op `k` runs now: its output minus the inputs it reads last.
fn net_change(graph: &Graph<'_>, readers: &[usize], k: usize) -> (bool, usize) {
    let ins = graph.inputs_of(k);
    let mut freed = 0usize;
    for (j, &i) in ins.iter().enumerate() {
        // Count each distinct input once, at its first occurrence.
        if ins[..j].contains(&i) {
            continue;
        }
        let uses = ins.iter().filter(|&&x| x == i).count();
        if readers[i] == uses {
            freed = freed.saturating_add(graph.sizes[i]);
        }
    }
    let out = graph.sizes[k];
    if out >= freed {
        (true, out - freed)
    } else {
        (false, freed - out)
    }
}

/// Writes to `order` a memory-aware topological order: at each step, of the ops whose inputs
/// are all done, the one that adds the fewest live bytes (output minus the inputs it frees;
/// ties: smaller output, then lower index). If the given order `current` (when `Some`) has a
/// lower or equal peak, it is kept instead. Returns the peak of the order written.
/// Deterministic; `O(n^2 + n * inputs)`.
pub fn reorder(
    graph: &Graph<'_>,
    current: Option<&[usize]>,
    order: &mut [usize],
    scratch: &mut [usize],
) -> Result<usize> {
    check_storage(graph, order.len(), scratch)?;
    let n = graph.ops();
    {
        let (readers, rest) = scratch.split_at_mut(n);
        let (done, rest) = rest.split_at_mut(n);
        let (waiting, _) = rest.split_at_mut(n);
        graph.count_readers(readers);
        done.fill(0);
        for (k, w) in waiting.iter_mut().enumerate() {
            *w = graph.inputs_of(k).len();
        }
        for (step, slot) in order.iter_mut().enumerate() {
            let mut pick: Option<(usize, (bool, usize))> = None;
            for k in 0..n {
                if done[k] != 0 || waiting[k] != 0 {
                    continue;
                }
                let change = net_change(graph, readers, k);
                // (grows, amount): shrinking ops first, the most shrinking first; then the
                // least growing; ties by smaller output, then index (the scan order).
                let better = match pick {
                    None => true,
                    Some((p, best)) => {
                        let key = |(grows, amount): (bool, usize)| {
                            if grows {
                                (1u8, amount)
                            } else {
                                (0u8, usize::MAX - amount)
                            }
                        };
                        (key(change), graph.sizes[k]) < (key(best), graph.sizes[p])
                    }
                };
                if better {
                    pick = Some((k, change));
                }
            }
            let Some((k, _)) = pick else {
                // Nothing is ready although ops remain: the graph has a cycle.
                return Err(Error::BadSchedule { step });
            };
            *slot = k;
            done[k] = 1;
            for &i in graph.inputs_of(k) {
                readers[i] = readers[i].saturating_sub(1);
            }
            // Every op reading k has one input fewer to wait for.
            for (j, w) in waiting.iter_mut().enumerate() {
                if done[j] == 0 {
                    let uses = graph.inputs_of(j).iter().filter(|&&x| x == k).count();
                    *w = w.saturating_sub(uses);
                }
            }
        }
    }
    let new_peak = peak(graph, order, scratch)?;
    if let Some(cur) = current {
        let cur_peak = peak(graph, cur, scratch)?;
        if cur_peak <= new_peak {
            order.copy_from_slice(cur);
            return Ok(cur_peak);
        }
    }
    Ok(new_peak)
}

/// Fills `tensors` (one per op) with the lifetimes of `order`: tensor `k` is live from the step
/// of op `k` to the step of its last reader (graph outputs: the last step), alignment `align`.
pub fn lifetimes(
    graph: &Graph<'_>,
    order: &[usize],
    align: usize,
    tensors: &mut [Tensor],
    scratch: &mut [usize],
) -> Result<()> {
    peak(graph, order, scratch)?;
    let n = graph.ops();
    if tensors.len() != n {
        return Err(Error::PlacementLength {
            expected: n,
            actual: tensors.len(),
        });
    }
    let (step_of, rest) = scratch.split_at_mut(n);
    let (readers, _) = rest.split_at_mut(n);
    for (step, &k) in order.iter().enumerate() {
        step_of[k] = step;
    }
    graph.count_readers(readers);
    let step = |k: usize| u32::try_from(step_of[k]).map_err(|_| Error::Overflow);
    let last_step = u32::try_from(n.saturating_sub(1)).map_err(|_| Error::Overflow)?;
    for k in 0..n {
        let first = step(k)?;
        let last = if readers[k] == 0 { last_step } else { first };
        tensors[k] = Tensor::new(graph.sizes[k], align, first, last);
    }
    for k in 0..n {
        let s = step(k)?;
        for &i in graph.inputs_of(k) {
            tensors[i].last = tensors[i].last.max(s);
        }
    }
    Ok(())
}
