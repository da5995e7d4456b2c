//! The float (f32) reference: one file per op in `ops/`, the executor that runs a graph.

pub mod exec;
pub mod ops;

pub use exec::{Executor, RunOutput, Sequence};
