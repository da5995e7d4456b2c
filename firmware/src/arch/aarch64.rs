//! AArch64 (`aarch64-unknown-none`, a Cortex-A of QEMU's `virt` board, booted bare metal at
//! EL1 by `main.rs`): stack painting between the linker script's `__stack_bottom` and
//! `__stack_top`, and the generic timer's virtual counter as the instruction clock (with
//! `-icount shift=0` QEMU's virtual time advances 1 ns per instruction and the counter runs at
//! `CNTFRQ_EL0` = 62.5 MHz: one tick is 16 instructions).

use core::ptr::addr_of;

const PAINT: u32 = 0x5A5A_A5A5;

extern "C" {
    /// Lowest address of the stack (linker script).
    static __stack_bottom: u32;
    /// Top of the stack, the initial stack pointer (linker script).
    static __stack_top: u32;
}

fn stack_bounds() -> (usize, usize) {
    // Only the addresses of the linker symbols are taken, never their values.
    (
        addr_of!(__stack_bottom) as usize,
        addr_of!(__stack_top) as usize,
    )
}

fn sp() -> usize {
    let sp: usize;
    // Safety: reads the stack pointer into a register; no memory is touched.
    unsafe { core::arch::asm!("mov {}, sp", out(reg) sp, options(nomem, nostack)) };
    sp
}

/// Paints the free stack region (from the stack's bottom to 256 bytes below the current stack
/// pointer) with a pattern; [`stack_peak`] later finds the lowest word overwritten.
#[inline(never)]
pub fn paint_stack() {
    let (lo, _) = stack_bounds();
    let sp = sp();
    let mut a = (lo + 3) & !3;
    while a + 4 <= sp.saturating_sub(256) {
        // Safety: [lo, sp - 256) is the unused part of the stack region the linker script
        // reserves for it: nothing else lives there.
        unsafe { core::ptr::write_volatile(a as *mut u32, PAINT) };
        a += 4;
    }
}

/// Bytes of stack used at the deepest point since [`paint_stack`]: top of the stack minus the
/// lowest overwritten word.
pub fn stack_peak() -> usize {
    let (lo, top) = stack_bounds();
    let mut a = (lo + 3) & !3;
    while a < top {
        // Safety: reads of the stack region.
        let v = unsafe { core::ptr::read_volatile(a as *const u32) };
        if v != PAINT {
            break;
        }
        a += 4;
    }
    top - a
}

/// Bytes of the stack region.
pub fn stack_room() -> usize {
    let (lo, top) = stack_bounds();
    top - lo
}

/// Virtual-counter ticks (`CNTVCT_EL0`) since boot.
pub fn ticks() -> u64 {
    let t: u64;
    // Safety: reads the virtual counter (EL0-readable, `CNTKCTL_EL1` reset value at EL1).
    unsafe { core::arch::asm!("isb", "mrs {}, cntvct_el0", out(reg) t, options(nomem, nostack)) };
    t
}
