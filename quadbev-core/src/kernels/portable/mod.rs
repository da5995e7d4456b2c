//! Optimized portable kernels: safe Rust written so LLVM vectorizes it, what the ECU runs.
//! Each is bit-exact with its reference in the parent module (same names).

pub mod conv;
