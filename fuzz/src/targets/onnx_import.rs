//! ONNX models as `quadbev import` and `--onnx` read them: parse, constant folding, lowering
//! and the BEV-pool pattern ([`quadbev_host::onnx::import::import_graph`]) for the `micro`
//! config, then the QuadBEV interface check ([`quadbev_host::onnx::import::import`]). A graph
//! the importer accepts must be one the float executor takes (weights and tables consistent),
//! and, within the budget, one float frame on zero inputs must run or fail with an error:
//! never a panic.

use std::collections::BTreeMap;

use quadbev_host::float::Executor;
use quadbev_host::onnx::import::{import, import_graph};

use super::Outcome;

/// Most live float elements of a graph the target runs (the `micro` export peaks near 60 k).
pub const MAX_LIVE_ELEMENTS: usize = 1 << 20;
/// Most multiply-accumulates of a frame the target runs.
pub const MAX_MACS: u64 = 20_000_000;

/// The target body.
pub fn run(data: &[u8]) -> Outcome {
    let cfg = crate::seeds::micro_config();
    let Ok(imp) = import_graph(data, &cfg) else {
        return Outcome::Rejected;
    };
    // The whole import either succeeds or refuses; both are fine, neither may panic.
    let whole = import(data, &cfg).is_ok();
    let g = &imp.graph;
    if quadbev_host::limits::check_graph(g).is_err() {
        return Outcome::Rejected;
    }
    let tables = imp.tables.clone().unwrap_or_default();
    let points = tables.kept_points() as u64;
    if g.peak_live_elements() > MAX_LIVE_ELEMENTS || g.macs_total(points) > MAX_MACS {
        return Outcome::OverBudget;
    }
    let ex = match Executor::new(g, &imp.weights, &tables) {
        Ok(ex) => ex,
        Err(e) => panic!("an imported graph the executor refuses: {e}"),
    };
    let inputs: BTreeMap<String, Vec<f32>> = g
        .inputs
        .iter()
        .map(|&t| (g.tensors[t].name.clone(), vec![0.0; g.tensors[t].numel()]))
        .collect();
    let _ = ex.run(&inputs, false);
    if whole {
        Outcome::Ran
    } else {
        Outcome::Accepted
    }
}
