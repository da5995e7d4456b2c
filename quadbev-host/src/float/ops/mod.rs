//! f32 operators.

pub mod grid_sample;
