//! x86-64 kernels (host only), bit-exact with their references. Which one each family runs
//! is the kernel table's choice ([`crate::kernels::table::KernelTable::detect`]), from the
//! availability checks here: `is_x86_feature_detected!` when `std` is on, `cfg(target_feature)`
//! at compile time without it. Nothing outside `kernels::table` and
//! `kernels::conv_dispatch` refers to this module.
//!
//! * `conv`, `conv_u8s8`: `core::arch` AVX2 / AVX-VNNI / AVX-512 VNNI convolution tiles.
//! * `add`, `bev_pool`, `pool`, `resample`, `softmax`, `transpose_conv`, `upsample`: the
//!   portable bodies compiled a second time with AVX2 enabled
//!   (`#[target_feature(enable = "avx2")]`). The host's default target is
//!   baseline x86-64 (SSE2), which has no 32-bit vector multiply (`pmulld`); the benches show
//!   the AVX2 build of the very same code about 3x (add, resample) to 4.6x (bilinear upsample)
//!   faster. Each op file has an `unsafe fn <op>_avx2` (the caller guarantees AVX2) and a safe
//!   `<op>` that uses it when [`avx2_available`] and otherwise calls the portable kernel.

pub mod add;
pub mod bev_pool;
pub mod conv;
pub mod conv_u8s8;
pub mod pool;
pub mod resample;
pub mod softmax;
pub mod transpose_conv;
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

/// Whether the AVX-VNNI kernels (`vpdpwssd` on `ymm`, plus AVX2) may run on this CPU.
#[inline]
pub fn avx_vnni_available() -> bool {
    #[cfg(feature = "std")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("avxvnni")
    }
    #[cfg(not(feature = "std"))]
    {
        cfg!(all(target_feature = "avx2", target_feature = "avxvnni"))
    }
}
