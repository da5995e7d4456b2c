//! `quadbev-host`: the std side of QuadBEV: float reference network, calibration,
//! quantization, blob writer, validation and the `quadbev` CLI.
#![deny(missing_docs)]

pub mod blob;
pub mod error;

pub use error::{Error, Result};
