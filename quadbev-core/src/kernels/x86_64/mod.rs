//! x86-64 entry points of the optimized kernels: the portable bodies compiled a second time with
//! AVX2 enabled (`#[target_feature(enable = "avx2")]`), chosen at run time.
//!
//! The host's default target is baseline x86-64 (SSE2), which has no 32-bit vector multiply
//! (`pmulld`) nor signed 64-bit products; the benches show the AVX2 build of the very same code
//! about 3x (add, resample) to 4.6x (bilinear upsample) faster, while max pool and softmax
//! gain little. Each op file has an `unsafe fn <op>_avx2` (the caller guarantees AVX2) and a
//! safe `<op>` that uses it when [`avx2_available`] and otherwise calls the portable kernel.
//! Results are identical either way (the same integer
//! arithmetic; the suite checks both entry points against the reference).

pub mod add;
pub mod pool;
pub mod resample;
pub mod softmax;
pub mod upsample;

/// Whether the running CPU supports AVX2: detected at run time with the `std` feature, else
/// `true` only when the crate is compiled with AVX2 enabled (`-C target-feature=+avx2`).
#[inline]
pub fn avx2_available() -> bool {
    #[cfg(feature = "std")]
    {
        std::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(feature = "std"))]
    {
        cfg!(target_feature = "avx2")
    }
}
