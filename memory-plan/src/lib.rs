//! `memory-plan`: a `no_std`, allocation-free static arena planner.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(missing_docs)]
