//! AArch64 (Cortex-A) NEON kernels, bit-exact with their references. Built only for
//! `target_arch = "aarch64"`; which one each family runs is the kernel table's choice
//! ([`crate::kernels::table::KernelTable::detect`]), from the availability checks here:
//! `std::arch::is_aarch64_feature_detected!` when `std` is on, `cfg(target_feature)` at
//! compile time without it. Nothing outside `kernels::table` and `kernels::conv_dispatch`
//! calls the kernels.
//!
//! * [`conv`]: the Armv8.0 NEON convolution on the `i16` packing of the shared driver
//!   (`kernels::conv_driver`): `mul` of 8 `i16` products then `sadalp` (pairwise add into the
//!   `i32` accumulators), 6 pixels x 16 output channels per register tile.
//! * `depthwise`: the depthwise row of [`conv`], 16 channels per step (`smlal`/`smlal2`),
//!   the 3x3 weights in registers.
//! * [`conv_sdot`]: the Armv8.2 dot product convolution (`sdot`, `s8 x s8 -> i32`) on the
//!   channel-quad `s8` packing, the input zero point folded into one correction per output
//!   channel. `core::arch::aarch64::vdotq_s32` is unstable, so `sdot` is reached through
//!   `core::arch::asm!` in a `#[target_feature(enable = "dotprod")]` function.
//!
//! * `lut`: the 256-entry table (activations), 16 elements per `tbl` + 3 `tbx`.
//!
//! Requantization is the scalar one of the model (`fixed_point::requantize` per channel,
//! `conv_driver::requant_scalar`) where a channel shifts left or the rounding is single, else
//! `requant` (`sqrdmulh`, `srshl`, proof there).

pub mod conv;
pub mod conv_sdot;
mod depthwise;
pub(crate) mod lut;
pub(crate) mod requant;

/// Whether the NEON kernels may run: Advanced SIMD (part of every Armv8-A Linux target and
/// of `aarch64-unknown-none`; absent only from the `-softfloat` targets).
#[inline]
pub fn neon_available() -> bool {
    #[cfg(feature = "std")]
    {
        std::arch::is_aarch64_feature_detected!("neon")
    }
    #[cfg(not(feature = "std"))]
    {
        cfg!(target_feature = "neon")
    }
}

/// Whether the dot product kernels may run: NEON and FEAT_DotProd (Armv8.2-A optional,
/// Armv8.4-A mandatory; Cortex-A55/A75/A76/A78 have it, Cortex-A53/A57/A72 do not). Detected
/// at run time with `std`, else known from `target_feature = "dotprod"` (e.g. `-C
/// target-cpu=cortex-a76` or `-C target-feature=+dotprod`).
#[inline]
pub fn dotprod_available() -> bool {
    #[cfg(feature = "std")]
    {
        std::arch::is_aarch64_feature_detected!("neon")
            && std::arch::is_aarch64_feature_detected!("dotprod")
    }
    #[cfg(not(feature = "std"))]
    {
        cfg!(all(target_feature = "neon", target_feature = "dotprod"))
    }
}
