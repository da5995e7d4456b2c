//! `quadbev-core`: the `no_std` INT8 inference core of QuadBEV.
//!
//! * [`fixed_point`]: Q31 requantization, the arithmetic contract of every kernel.
//! * [`kernels`]: INT8 kernels, each a plain reference and, where speed matters, an optimized
//!   version held bit-exact to it by one shared test suite.
//! * [`decode`]: decoders from head outputs to boxes, lanes, masks and voxels (no heap).
//! * [`digest`]: FNV-1a digests of head outputs and decoded results (firmware vs host).
//!
//! Nothing here allocates or panics on bad input: every fallible function returns [`Error`]
//! (the crate builds without `std` and without `alloc`; feature `std` adds the
//! `std::error::Error` impls and run-time CPU feature detection for the x86-64 and AArch64
//! kernels, feature `defmt` the `defmt::Format` derives).
//!
//! No `unsafe` outside `kernels::x86_64`, `kernels::thumbv7em` and `kernels::aarch64` (the
//! `core::arch` intrinsics, `asm!` and their `#[target_feature]` functions): `unsafe_code` is
//! denied everywhere else; byte views go through `bytemuck`.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(missing_docs)]
#![deny(unsafe_code)]
#![deny(unsafe_op_in_unsafe_fn)]

pub mod bev;
pub mod decode;
pub mod digest;
pub mod error;
pub mod exec;
pub mod fixed_point;
pub mod kernels;
pub mod model;

pub use error::{Error, Result};
