//! x86_64 kernels with `core::arch` AVX2 (host only), bit-exact with their references.
//! Selected at run time with `is_x86_feature_detected!` when `std` is on, at compile time from
//! `cfg(target_feature = "avx2")` without it.

pub mod conv;
pub mod conv_u8s8;

/// Whether the AVX2 kernels may run on this CPU.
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
