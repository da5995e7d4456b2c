//! The fuzz targets, one file each; [`TARGETS`] names them for the drivers.

pub mod blob_run;
pub mod config_rig;
pub mod decoders;
pub mod host_model;
pub mod memory_plan;
pub mod onnx_import;
pub mod safetensors;

/// How far an input got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Refused with an error (the expected end of most mutated inputs).
    Rejected,
    /// Accepted, but it asks for more than the target's budget ([`crate::budget`]).
    OverBudget,
    /// Accepted and checked (parsed, validated, planned: the target's whole path).
    Accepted,
    /// A model blob loaded and ran its frames (both kernel paths agreed), outputs decoded.
    Ran,
}

/// A fuzz target.
#[derive(Debug, Clone, Copy)]
pub struct Target {
    /// Name: the libFuzzer binary, the corpus folder `fuzz/corpus/<name>/`.
    pub name: &'static str,
    /// The body.
    pub run: fn(&[u8]) -> Outcome,
    /// Inputs are model blobs: mutate them with [`crate::blob_mutate`].
    pub blob: bool,
    /// Largest input of the seeded mutation run (`tests/smoke.rs`); libFuzzer's own
    /// `-max_len` is the larger of 4,096 and the largest seed.
    pub max_len: usize,
    /// What it covers.
    pub what: &'static str,
}

/// Every target.
pub const TARGETS: [Target; 7] = [
    Target {
        name: "blob_run",
        run: blob_run::run,
        blob: true,
        max_len: 1 << 17,
        what: "core: blob parse, Heads section, model load (graph, tensors, op checks, memory plan), two frames on the dispatch and the reference kernels (must agree), frame decode",
    },
    Target {
        name: "host_model",
        run: host_model::run,
        blob: true,
        max_len: 1 << 17,
        what: "host: the blob's JSON sections (Meta, Rig) against the graph (HostModel::from_bytes), `quadbev inspect` of the blob",
    },
    Target {
        name: "decoders",
        run: decoders::run,
        blob: false,
        max_len: 1 << 14,
        what: "core decoders (boxes by NMS groups, lanes, map, occupancy) on arbitrary head outputs, grids, quantization and settings",
    },
    Target {
        name: "memory_plan",
        run: memory_plan::run,
        blob: false,
        max_len: 1 << 12,
        what: "memory planner on arbitrary problems: a plan that succeeds must verify and respect the lower bound; the verifier on arbitrary placements",
    },
    Target {
        name: "config_rig",
        run: config_rig::run,
        blob: false,
        max_len: 1 << 13,
        what: "host: network configs (TOML and JSON) through validation and the graph build and its limits, rigs (JSON) through validation and the check against a config",
    },
    Target {
        name: "safetensors",
        run: safetensors::run,
        blob: false,
        max_len: 1 << 17,
        what: "host: safetensors weights against a network's graph",
    },
    Target {
        name: "onnx_import",
        run: onnx_import::run,
        blob: false,
        max_len: 1 << 17,
        what: "host: ONNX models through parse, constant folding, lowering, the BEV-pool pattern and the interface check; an accepted graph runs one float frame",
    },
];

/// The target called `name`.
pub fn by_name(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}
