//! ONNX in both directions over one schema ([`schema`], the `onnx-ir` crate's build of
//! `onnx.proto`): [`export`] writes the float graph with standard ops for onnxruntime to check,
//! [`import`] reads a model exported from PyTorch (or by [`export`]) into the float graph.

pub mod export;
pub mod import;
pub mod schema;

pub use export::{export, export_to_file};
