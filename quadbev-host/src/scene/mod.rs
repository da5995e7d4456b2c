//! Synthetic scenes and real image input.

pub mod rng;
