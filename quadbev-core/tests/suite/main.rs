//! The shared kernel suite: every optimized kernel against its plain reference, bit for bit, on
//! random shapes, parameters and data. One module per kernel family; each takes its
//! implementations from the kernel table (every one the compile target builds:
//! `harness::table_candidates`, the conv paths in `conv::path_candidates`) and checks them with
//! [`harness::check_bit_exact`], so a new optimized path cannot skip it; one this CPU cannot run
//! is reported as `<kernel>/<impl>: skipped: CPU lacks <features>`.
//!
//! Default run: `harness::DEFAULT_CASES` cases per kernel. Long run (`cargo test --release -p
//! quadbev-core --test suite -- --ignored`): `harness::LONG_CASES`. `QUADBEV_SUITE_CASES`
//! overrides both.

mod add;
mod bev_pool;
mod concat;
mod conv;
mod harness;
mod lut;
mod pool;
mod resample;
mod softmax;
mod strategies;
mod upsample;
