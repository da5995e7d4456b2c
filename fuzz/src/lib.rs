//! Fuzz targets of the QuadBEV engine, on stable Rust.
//!
//! Each target is a plain function over `&[u8]` ([`TARGETS`]), so one body serves three
//! drivers: the libFuzzer binaries in `fuzz_targets/` (coverage-guided, built by
//! `tools/fuzz.sh` with the LLVM sanitizer-coverage passes, which stable `rustc` reaches with
//! `-C passes` and `-C llvm-args`), the replay of the committed corpora and regressions
//! (`tests/replay.rs`), and a seeded mutation run of every target in the default test run
//! (`tests/smoke.rs`), so `cargo test` covers the harness too.
//!
//! Model blobs are checksummed: a mutated byte fails the CRC and never reaches the parsers.
//! [`blob_mutate`] mutates a blob section by section and lays it out again (every CRC new), or
//! mutates the header and table fields and recomputes the checksums, so the inputs reach every
//! check behind them.
//!
//! A target returns an [`Outcome`]; a panic, abort, hang or out-of-memory is a finding. What a
//! target lets run is bounded ([`budget`]), as an ECU's fixed arena bounds a real run.

#![deny(missing_docs)]

pub mod blob_mutate;
pub mod budget;
pub mod bytes;
pub mod seeds;
pub mod targets;

pub use targets::{Outcome, Target, TARGETS};
