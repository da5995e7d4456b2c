//! `quadbev-host`: the std side of QuadBEV: float reference network, calibration,
//! quantization, blob writer, validation and the `quadbev` CLI.
#![deny(missing_docs)]

pub mod bev;
pub mod blob;
pub mod error;
pub mod float;
pub mod quantize;
pub mod rig;
pub mod scene;

pub use error::{Error, Result};
