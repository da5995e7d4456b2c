//! The memory plan of a model, reported against its lower bound (the peak of live bytes of
//! the schedule) and against what no reuse would cost: the naive sum of every tensor, and
//! separate arenas for the shared extractor and each head (each planned on its own), which is
//! what reuse *across* the extractor and the heads saves.

use memory_plan::{Options, Placement, Pool, Problem, Tensor};
use quadbev_core::exec::graph::Head;

use crate::blob::graph_writer::{GraphBuilder, GraphPlan};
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
    let r = memory_plan::plan(&problem, &Options::default(), &mut out, &mut scratch)
        .map_err(|e| Error::invalid(format!("memory plan: {e}")))?;
    Ok(r.arena_bytes)
}

/// The report of `builder` planned as `plan`.
pub fn plan_report(network: &str, builder: &GraphBuilder, plan: &GraphPlan) -> Result<PlanReport> {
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
        let mine: Vec<Tensor> = tensors
            .iter()
            .zip(&owner)
            .filter(|(_, &o)| o == h)
            .map(|(t, _)| *t)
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
    })
}

impl PlanReport {
    /// The table for people.
    pub fn table(&self) -> String {
        let mib = |b: usize| b as f64 / 1048576.0;
        let mut s = format!(
            "memory plan of `{}`: {} tensors, {} ops\n",
            self.network, self.tensors, self.ops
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
        s
    }
}
