//! AArch64 (`aarch64-unknown-none`, a Cortex-A of QEMU's `virt` board, booted bare metal at
//! EL1 by `entry/aarch64.rs`): the stack region (the linker script's `__stack_bottom` to
//! `__stack_top`) and the generic timer's virtual counter as the instruction clock (with
//! `-icount shift=0` QEMU's virtual time advances 1 ns per instruction and the counter runs at
//! `CNTFRQ_EL0` = 62.5 MHz: one tick is 16 instructions).

use core::ptr::addr_of;

extern "C" {
    /// Lowest address of the stack (linker script).
    static __stack_bottom: u32;
    /// Top of the stack, the initial stack pointer (linker script).
    static __stack_top: u32;
}

/// The lowest address the stack may reach and its top.
pub(crate) fn stack_bounds() -> (usize, usize) {
    // Only the addresses of the linker symbols are taken, never their values.
    (
        addr_of!(__stack_bottom) as usize,
        addr_of!(__stack_top) as usize,
    )
}

/// The current stack pointer.
pub(crate) fn sp() -> usize {
    let sp: usize;
    // Safety: reads the stack pointer into a register; no memory is touched.
    unsafe { core::arch::asm!("mov {}, sp", out(reg) sp, options(nomem, nostack)) };
    sp
}

/// Virtual-counter ticks (`CNTVCT_EL0`) since boot.
pub fn ticks() -> u64 {
    let t: u64;
    // Safety: reads the virtual counter (EL0-readable, `CNTKCTL_EL1` reset value at EL1).
    unsafe { core::arch::asm!("isb", "mrs {}, cntvct_el0", out(reg) t, options(nomem, nostack)) };
    t
}
