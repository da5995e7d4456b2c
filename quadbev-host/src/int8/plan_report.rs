//! The memory plan of a model, reported against its lower bound (the peak of live bytes of
//! the schedule) and against what no reuse would cost: the naive sum of every tensor, and
//! separate arenas for the shared extractor and each head (each planned on its own), which is
//! what reuse *across* the extractor and the heads saves.

use memory_plan::{Placement, Pool, Problem, Tensor};
use quadbev_core::exec::graph::Head;

use crate::blob::graph_writer::{plan_options, GraphPlan};
use crate::quantize::convert::QuantizedGraph;
use crate::quantize::occ_classes::OCC_CLASSES;
use crate::quantize::stream::Schedule;
use crate::{Error, Result};

/// One part of the network (the shared extractor or a head).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PartPlan {
    /// `shared`, `det`, `map`, `lane` or `occ`.
    pub part: String,
    /// Tensors the part's ops write (the extractor also owns the graph inputs and history).
    pub tensors: usize,
    /// Sum of their bytes.
    pub naive_bytes: usize,
    /// The part planned alone.
    pub arena_bytes: usize,
}

/// The plan report (`quadbev plan --json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PlanReport {
    /// Network.
    pub network: String,
    /// Schedule (`batched`, `streamed`).
    pub schedule: String,
    /// The occupancy classifier fused with its argmax (`--occ-classes`): no logits.
    pub occ_classes: bool,
    /// Bytes of the planned arena.
    pub arena_bytes: usize,
    /// Peak of live bytes over the schedule.
    pub lower_bound_bytes: usize,
    /// `arena_bytes / lower_bound_bytes`.
    pub ratio_to_lower_bound: f64,
    /// Every tensor in its own bytes.
    pub naive_bytes: usize,
    /// The temporal history, kept across frames.
    pub persistent_bytes: usize,
    /// Separate arenas for the extractor and each head: the sum of [`PartPlan::arena_bytes`].
    pub separate_arenas_bytes: usize,
    /// What sharing one arena across the extractor and the heads saves over separate ones.
    pub cross_part_saving_bytes: usize,
    /// Tensors and ops.
    pub tensors: usize,
    /// Ops.
    pub ops: usize,
    /// Per part.
    pub parts: Vec<PartPlan>,
    /// Where the live bytes peak.
    pub peak: Peak,
    /// The arena if the camera images (the `i8` graph inputs) were read in place from the
    /// caller's buffers instead of being copied into the arena (not implemented: what it
    /// would give).
    pub images_in_place_arena_bytes: usize,
    /// The lower bound if every concatenation were free (not implemented: what it would
    /// give; [`free_concat_lower_bound`]).
    pub free_concat_lower_bound_bytes: usize,
}

/// The step where the live bytes of a schedule peak (the lower bound) and what is live there.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Peak {
    /// Schedule position of the op.
    pub step: usize,
    /// Its stage (the float graph's stage name).
    pub stage: String,
    /// Live bytes at that step (persistent tensors included).
    pub live_bytes: usize,
    /// The largest live tensors there `(name, bytes)`, largest first (at most 6).
    pub largest: Vec<(String, usize)>,
}

/// The peak of `plan`'s live bytes over the schedule of `q`.
fn peak_of(q: &QuantizedGraph, plan: &GraphPlan) -> Peak {
    let steps = q.builder.ops.len().max(1);
    // Differences of the live bytes from one step to the next (signed: a tensor's end is a
    // negative difference).
    let mut live = vec![0i128; steps + 1];
    let mut persistent = 0usize;
    for t in &plan.tensors {
        if t.persistent {
            persistent = persistent.saturating_add(t.size);
            continue;
        }
        let (a, b) = (t.first as usize, (t.last as usize).min(steps - 1));
        if a <= b {
            live[a] += t.size as i128;
            live[b + 1] -= t.size as i128;
        }
    }
    // An in-place output placed over its input shares that input's bytes at its first step.
    let same = |i: usize, j: usize| {
        plan.placements.get(i).map(|p| (p.pool, p.offset))
            == plan.placements.get(j).map(|p| (p.pool, p.offset))
    };
    for (i, t) in plan.tensors.iter().enumerate() {
        if let Some(src) = t.in_place_of.filter(|&j| same(i, j)) {
            let a = t.first as usize;
            if let (true, Some(u)) = (a < steps, plan.tensors.get(src)) {
                live[a] -= u.size as i128;
                live[a + 1] += u.size as i128;
            }
        }
    }
    let (mut best, mut at, mut run) = (0i128, 0usize, 0i128);
    for (k, d) in live.iter().take(steps).enumerate() {
        run += d;
        if run > best {
            (best, at) = (run, k);
        }
    }
    // Inputs whose bytes an in-place output written at the peak step took over.
    let mut shadowed = vec![false; plan.tensors.len()];
    for (o, u) in plan.tensors.iter().enumerate() {
        if let Some(i) = u
            .in_place_of
            .filter(|&i| u.first as usize == at && same(o, i))
        {
            if let Some(s) = shadowed.get_mut(i) {
                *s = true;
            }
        }
    }
    let mut largest: Vec<(String, usize)> = plan
        .tensors
        .iter()
        .enumerate()
        .filter(|(i, t)| {
            t.persistent || (t.first as usize <= at && at <= t.last as usize && !shadowed[*i])
        })
        .map(|(i, t)| {
            (
                q.names.get(i).cloned().unwrap_or_else(|| format!("t{i}")),
                t.size,
            )
        })
        .collect();
    largest.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    largest.truncate(6);
    Peak {
        step: at,
        stage: q.op_stages.get(at).cloned().unwrap_or_default(),
        live_bytes: usize::try_from(best)
            .unwrap_or(usize::MAX)
            .saturating_add(persistent),
        largest,
    }
}

fn part_name(h: Head) -> &'static str {
    match h {
        Head::Shared => "shared",
        Head::Det => "det",
        Head::Map => "map",
        Head::Lane => "lane",
        Head::Occ => "occ",
    }
}

/// The arena of `tensors` with the `i8` graph inputs of `b` (the camera images) at size 0.
fn images_in_place(
    b: &crate::blob::graph_writer::GraphBuilder,
    tensors: &[Tensor],
) -> Result<usize> {
    let mut t = tensors.to_vec();
    for &i in &b.inputs {
        if b.tensors[i].elem == quadbev_core::exec::graph::Elem::I8 {
            t[i].size = 0;
        }
    }
    plan_arena(&t)
}

/// The lower bound of `tensors` if the concatenations of `b` were free: each one's producers
/// writing straight into their slices of its output, which then has no bytes of its own while
/// its inputs live until its last reader (what tensor views would give). A concatenation with
/// an input that is a graph input, history, repeated, or another concatenation's input stays
/// as it is; concatenations are taken last to first, so that one feeding another extends its
/// own inputs to the outer one's last reader. In-place pairs touching a changed tensor are
/// dropped.
pub fn free_concat_lower_bound(
    b: &crate::blob::graph_writer::GraphBuilder,
    tensors: &[Tensor],
) -> Result<usize> {
    let mut t = tensors.to_vec();
    let mut changed = vec![false; t.len()];
    let mut claimed = vec![false; t.len()];
    for op in b.ops.iter().rev() {
        if !matches!(op.params, quadbev_core::exec::op::OpParams::Concat) {
            continue;
        }
        let y = op.output;
        let free = |i: usize, k: usize| {
            i < t.len()
                && !b.inputs.contains(&i)
                && !t[i].persistent
                && !claimed[i]
                && !op.inputs[..k].contains(&i)
        };
        if y >= t.len() || !op.inputs.iter().enumerate().all(|(k, &i)| free(i, k)) {
            continue;
        }
        let last = t[y].last;
        for &i in &op.inputs {
            claimed[i] = true;
            changed[i] = true;
            t[i].last = t[i].last.max(last);
        }
        t[y].size = 0;
        changed[y] = true;
    }
    for k in 0..t.len() {
        if changed[k]
            || t[k]
                .in_place_of
                .is_some_and(|i| changed.get(i) != Some(&false))
        {
            t[k].in_place_of = None;
        }
    }
    let pools = [Pool {
        capacity: usize::MAX,
    }];
    memory_plan::lower_bound(&Problem {
        tensors: &t,
        pools: &pools,
    })
    .map_err(|e| Error::invalid(format!("free-concatenation bound: {e}")))
}

fn plan_arena(tensors: &[Tensor]) -> Result<usize> {
    if tensors.is_empty() {
        return Ok(0);
    }
    let naive: usize = tensors.iter().map(|t| t.size + t.align).sum();
    let pools = [Pool { capacity: naive }];
    let problem = Problem {
        tensors,
        pools: &pools,
    };
    let mut out = vec![Placement::default(); tensors.len()];
    let mut scratch = vec![0usize; memory_plan::scratch_len(tensors.len())];
    let r = memory_plan::plan(&problem, &plan_options(), &mut out, &mut scratch)
        .map_err(|e| Error::invalid(format!("memory plan: {e}")))?;
    Ok(r.arena_bytes)
}

/// The report of `builder` planned as `plan`.
pub fn plan_report(
    network: &str,
    schedule: Schedule,
    q: &QuantizedGraph,
    plan: &GraphPlan,
) -> Result<PlanReport> {
    let builder = &q.builder;
    let tensors = &plan.tensors;
    let naive: usize = tensors.iter().map(|t| t.size).sum();
    let persistent: usize = tensors
        .iter()
        .filter(|t| t.persistent)
        .map(|t| t.size)
        .sum();
    // Owner of each tensor: the head of the op writing it; inputs and history are shared.
    let mut owner = vec![Head::Shared; tensors.len()];
    for op in &builder.ops {
        if let Some(o) = owner.get_mut(op.output) {
            *o = op.head;
        }
    }
    let mut parts = Vec::new();
    for h in [Head::Shared, Head::Det, Head::Map, Head::Lane, Head::Occ] {
        // The part's tensors, their in-place inputs renumbered (or dropped: an input of
        // another part).
        let idx: Vec<usize> = (0..tensors.len()).filter(|&i| owner[i] == h).collect();
        let mut renum = vec![None; tensors.len()];
        for (k, &i) in idx.iter().enumerate() {
            renum[i] = Some(k);
        }
        let mine: Vec<Tensor> = idx
            .iter()
            .map(|&i| Tensor {
                in_place_of: tensors[i].in_place_of.and_then(|p| renum[p]),
                ..tensors[i]
            })
            .collect();
        if mine.is_empty() {
            continue;
        }
        parts.push(PartPlan {
            part: part_name(h).into(),
            tensors: mine.len(),
            naive_bytes: mine.iter().map(|t| t.size).sum(),
            arena_bytes: plan_arena(&mine)?,
        });
    }
    let separate: usize = parts.iter().map(|p| p.arena_bytes).sum();
    Ok(PlanReport {
        network: network.into(),
        schedule: schedule.name().into(),
        occ_classes: q.outputs.iter().any(|(n, _)| n == OCC_CLASSES),
        arena_bytes: plan.arena_bytes,
        lower_bound_bytes: plan.lower_bound,
        ratio_to_lower_bound: plan.arena_bytes as f64 / plan.lower_bound.max(1) as f64,
        naive_bytes: naive,
        persistent_bytes: persistent,
        separate_arenas_bytes: separate,
        cross_part_saving_bytes: separate.saturating_sub(plan.arena_bytes),
        tensors: tensors.len(),
        ops: builder.ops.len(),
        parts,
        peak: peak_of(q, plan),
        images_in_place_arena_bytes: images_in_place(builder, tensors)?,
        free_concat_lower_bound_bytes: free_concat_lower_bound(builder, tensors)?,
    })
}

impl PlanReport {
    /// The table for people.
    pub fn table(&self) -> String {
        let mib = |b: usize| b as f64 / 1048576.0;
        let mut s = format!(
            "memory plan of `{}` ({} schedule{}): {} tensors, {} ops\n",
            self.network,
            self.schedule,
            if self.occ_classes {
                ", occupancy classifier fused with its argmax"
            } else {
                ""
            },
            self.tensors,
            self.ops
        );
        s += &format!(
            "  arena            {:>12} bytes  {:>8.2} MiB  ({:.3}x the lower bound)\n",
            self.arena_bytes,
            mib(self.arena_bytes),
            self.ratio_to_lower_bound
        );
        s += &format!(
            "  lower bound      {:>12} bytes  {:>8.2} MiB  (peak of live bytes)\n",
            self.lower_bound_bytes,
            mib(self.lower_bound_bytes)
        );
        s += &format!(
            "  naive            {:>12} bytes  {:>8.2} MiB  (no reuse: {:.1}x the arena)\n",
            self.naive_bytes,
            mib(self.naive_bytes),
            self.naive_bytes as f64 / self.arena_bytes.max(1) as f64
        );
        s += &format!(
            "  separate arenas  {:>12} bytes  {:>8.2} MiB  (extractor and each head alone; one arena saves {} bytes)\n",
            self.separate_arenas_bytes,
            mib(self.separate_arenas_bytes),
            self.cross_part_saving_bytes
        );
        s += &format!(
            "  persistent       {:>12} bytes  {:>8.2} MiB  (temporal history)\n",
            self.persistent_bytes,
            mib(self.persistent_bytes)
        );
        s += &format!(
            "  {:<8} {:>8} {:>14} {:>14}\n",
            "part", "tensors", "naive bytes", "alone bytes"
        );
        for p in &self.parts {
            s += &format!(
                "  {:<8} {:>8} {:>14} {:>14}\n",
                p.part, p.tensors, p.naive_bytes, p.arena_bytes
            );
        }
        s += &self.peak.line();
        s
    }
}

impl PlanReport {
    /// Several plans of one network (e.g. the batched and the streamed schedule) side by side,
    /// the first as the reference of the ratio column.
    pub fn side_by_side(plans: &[PlanReport]) -> String {
        let Some(first) = plans.first() else {
            return String::new();
        };
        let mut s = format!("memory plans of `{}`, bytes\n", first.network);
        s += &format!("  {:<22}", "");
        for p in plans {
            s += &format!(" {:>14}", p.label());
        }
        if let (true, Some(last)) = (plans.len() > 1, plans.last()) {
            s += &format!(" {:>18}", format!("{} / {}", first.label(), last.label()));
        }
        s += "\n";
        let mut row = |name: &str, get: &dyn Fn(&PlanReport) -> usize| {
            s += &format!("  {name:<22}");
            for p in plans {
                s += &format!(" {:>14}", get(p));
            }
            let (a, b) = (get(first), plans.last().map_or(0, get));
            if plans.len() > 1 && b > 0 {
                s += &format!(" {:>17.2}x", a as f64 / b as f64);
            }
            s += "\n";
        };
        row("arena", &|p| p.arena_bytes);
        row("lower bound", &|p| p.lower_bound_bytes);
        row("naive (no reuse)", &|p| p.naive_bytes);
        row("persistent (history)", &|p| p.persistent_bytes);
        for part in ["shared", "det", "map", "lane", "occ"] {
            row(&format!("{part} alone"), &|p| {
                p.parts
                    .iter()
                    .find(|x| x.part == part)
                    .map_or(0, |x| x.arena_bytes)
            });
        }
        row("arena, images in place", &|p| p.images_in_place_arena_bytes);
        row("bound, free concat", &|p| p.free_concat_lower_bound_bytes);
        row("tensors", &|p| p.tensors);
        row("ops", &|p| p.ops);
        for p in plans {
            s += &format!("  {}: {}", p.label(), p.peak.line().trim_start());
        }
        s += "  (arena / lower bound:";
        for p in plans {
            s += &format!(" {} {:.3}x", p.label(), p.ratio_to_lower_bound);
        }
        s += ")\n";
        if plans.iter().any(|p| p.occ_classes) {
            s += "  (+cls: the occupancy classifier fused with its argmax, --occ-classes)\n";
        }
        s
    }

    /// The schedule, `+cls` when the occupancy classifier is fused.
    pub fn label(&self) -> String {
        if self.occ_classes {
            format!("{}+cls", self.schedule)
        } else {
            self.schedule.clone()
        }
    }
}

impl Peak {
    /// One line for the tables.
    pub fn line(&self) -> String {
        let list: Vec<String> = self
            .largest
            .iter()
            .map(|(n, b)| format!("{n} {b}"))
            .collect();
        format!(
            "  peak {} bytes at op {} ({}): {}\n",
            self.live_bytes,
            self.step,
            self.stage,
            list.join(", ")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blob::graph_writer::GraphBuilder;
    use quadbev_core::kernels::concat::ConcatRequant;
    use quadbev_core::kernels::Nhwc;

    /// `x -> lut a, lut b -> concat c -> [concat d with lut e] -> lut out`: 1 KiB per channel
    /// block (1 x 32 x 32 x C, i8).
    fn graph(nested: bool) -> GraphBuilder {
        let mut g = GraphBuilder::new();
        let t = |g: &mut GraphBuilder, c| g.tensor(Nhwc::new(1, 32, 32, c), 0.1, 0);
        let x = t(&mut g, 1);
        g.input(x);
        let (a, b, c) = (t(&mut g, 1), t(&mut g, 1), t(&mut g, 2));
        let lut = [0i8; 256];
        let rq = ConcatRequant::from_scales((0.1, 0), (0.1, 0)).unwrap();
        g.lut(Head::Shared, x, a, &lut);
        g.lut(Head::Shared, x, b, &lut);
        g.concat(Head::Shared, &[a, b], c, &[rq, rq]);
        let mut last = c;
        if nested {
            let (e, d) = (t(&mut g, 1), t(&mut g, 3));
            g.lut(Head::Shared, x, e, &lut);
            g.concat(Head::Shared, &[c, e], d, &[rq, rq]);
            last = d;
        }
        let out = t(&mut g, 1);
        g.lut(Head::Shared, last, out, &lut);
        g.output(out);
        g
    }

    fn bounds(g: &GraphBuilder) -> (usize, usize) {
        let tensors = g.problem_tensors();
        let pools = [Pool {
            capacity: usize::MAX,
        }];
        let plain = memory_plan::lower_bound(&Problem {
            tensors: &tensors,
            pools: &pools,
        })
        .unwrap();
        (plain, free_concat_lower_bound(g, &tensors).unwrap())
    }

    #[test]
    fn a_free_concatenation_drops_its_own_bytes_from_the_peak() {
        const K: usize = 1024;
        // At the concat: x (read by no later op: dead), a, b and c (2 K) live: 4 K; free, a
        // and b are c's bytes: 2 K. Before it, at lut b: x, a, b = 3 K (x still read by b).
        assert_eq!(bounds(&graph(false)), (4 * K, 3 * K));
        // Nested: at the outer concat e (1 K, x dead after it), c (2 K), d (3 K): 6 K; free,
        // d is a, b and e: 3 K, the peak then at lut e (x, a, b, e: 4 K).
        assert_eq!(bounds(&graph(true)), (6 * K, 4 * K));
    }
}
