//! Cortex-M4/M7 (`thumbv7em`, Armv7E-M with the DSP extension) kernels, bit-exact with their
//! references. Built only for `thumbv7em-*` targets (`cfg(quadbev_thumbv7em)`, set by the
//! crate's build script from the target name: stable Rust has no Arm `target_feature` cfg); which one
//! each family runs is the kernel table's choice ([`crate::kernels::table::KernelTable::detect`]).
//! Nothing outside `kernels::table` and `kernels::conv_dispatch` calls the kernels (the
//! bare-metal suite firmware calls [`requant`] directly to check its corners).
//!
//! * [`conv`]: the general (channel-pair) convolution row, 2 output pixels x 2 output
//!   channels per register tile, dual 16-bit MACs (`smlad`); 1x1 and every dense kernel with
//!   unit column dilation run one `smlad` loop per kernel row.
//! * [`depthwise`]: the depthwise 3x3 row, two channels per word (`smlabb` / `smlatt`).
//! * [`requant`]: requantization with `smmulr` in a few instructions, bit-exact (proof there).
//! * `widen`: the input band's `x - zp` four bytes at a time (`sxtb16`, `ssub16`).
//! * `dsp`: the instructions as `core::arch::asm!` (the `core::arch::arm` DSP intrinsics are
//!   unstable).
//!
//! The widened input band (`x - zp` as `i16`, padding materialised) and the packings are the
//! portable path's (`kernels::conv_layout`), so the driver (`kernels::conv_driver`) is shared.

pub mod conv;
pub mod depthwise;
mod dsp;
pub mod requant;
mod widen;
