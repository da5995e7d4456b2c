//! Optimized kernels in portable Rust, written so that LLVM vectorizes their inner loops
//! (channel-innermost slices, no bounds checks in the hot loops after one up-front validation).
//! Each has the same name and signature as its reference in the parent module and is held bit
//! for bit to it by the shared suite (`tests/suite`). This is the path the ECU runs today.

pub mod add;
pub mod bev_pool;
pub mod concat;
pub mod conv;
pub mod pool;
mod requant;
pub mod resample;
pub mod softmax;
pub mod upsample;
