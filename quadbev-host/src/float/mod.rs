//! The float (f32) reference: one file per op in `ops/`, the executor that runs a graph.

pub mod ops;
pub mod exec;

pub use exec::{Executor, RunOutput, Sequence};
