//! The Armv7E-M DSP instructions used one at a time from Rust, as `core::arch::asm!` (the
//! `core::arch::arm` intrinsics are unstable): one instruction on registers only (`pure,
//! nomem, nostack`), so the compiler may schedule, merge or drop it like an arithmetic
//! operator. The MAC loops (`smlad`, `smlabb`, `smlatt`) are whole `asm!` blocks in the kernel
//! files.

use core::arch::asm;

/// `smmulr`: `(a * b + 2^31) >> 32` on the signed 64-bit product (rounded high word).
#[inline(always)]
pub(crate) fn smmulr(a: i32, b: i32) -> i32 {
    let r: i32;
    // Safety: one register-only instruction of Armv7E-M (this module is built for
    // `thumbv7em` targets only, `cfg(quadbev_thumbv7em)`); no memory, stack or flag effects.
    unsafe {
        asm!("smmulr {r}, {a}, {b}", r = lateout(reg) r, a = in(reg) a, b = in(reg) b,
             options(pure, nomem, nostack, preserves_flags));
    }
    r
}
