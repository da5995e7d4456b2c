//! The f32 ops, each in one file.

pub mod activation;
pub mod conv2d;
pub mod conv_transpose2d;
pub mod eltwise;
pub mod gemm;
pub mod grid_sample;
pub mod linear;
pub mod pool;
pub mod softmax;
pub mod upsample;
