//! `quadbev-host`: the std side of QuadBEV: float reference network, calibration,
//! quantization, blob writer, validation and the `quadbev` CLI.
#![deny(missing_docs)]

pub mod atomic;
pub mod bev;
pub mod blob;
pub mod demo;
pub mod error;
pub mod eval;
pub mod firmware_case;
pub mod float;
pub mod frames;
pub mod graph;
pub mod inspect;
pub mod int8;
pub mod limits;
pub mod npy;
pub mod onnx;
pub mod outputs;
pub mod pictures;
pub mod quantize;
pub mod rig;
pub mod scene;
pub mod stack_bound;
pub mod trained;
pub mod validate;
pub mod weights;

pub use atomic::{write_atomically, write_files_atomically, StagedDir};
pub use error::{Error, Result};
