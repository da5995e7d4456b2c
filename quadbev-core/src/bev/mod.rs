//! The quantized view transformer: BEVPoolV2 over precomputed index tables (DESIGN.md
//! section 4), int8 in and out, no heap.
//!
//! * [`pool`]: the borrowed table type [`PoolTablesRef`] a model blob lends zero-copy, its
//!   load-time validation into [`ValidPoolTables`], the quantization parameters
//!   [`BevPoolParams`] and the reference kernel [`pool::bev_pool`].
//! * The optimized kernels live with the other kernels under the same name:
//!   [`crate::kernels::portable::bev_pool`] (channel-inner, vectorizable) and, on x86-64,
//!   `kernels::x86_64::bev_pool` (that body compiled with AVX2). The shared suite
//!   (`tests/suite/bev_pool.rs`) holds them bit-exact to the reference.

pub mod ego;
pub mod pool;

pub use pool::{BevPoolParams, PoolShape, PoolTablesRef, ValidPoolTables, MAX_RUN};
