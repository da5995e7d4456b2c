//! `quadbev-host`: the std side of QuadBEV: float reference network, calibration,
//! quantization, blob writer, validation and the `quadbev` CLI.
#![deny(missing_docs)]

pub mod error;
pub mod quantize;

pub use error::{Error, Result};
