//! Cortex-M (`thumbv7em`, QEMU `mps2-an500`): stack painting between cortex-m-rt's end of
//! `.bss` and its initial stack pointer, and the SysTick instruction clock.

use core::ptr::addr_of;
use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m::peripheral::syst::SystClkSource;

const PAINT: u32 = 0x5A5A_A5A5;

extern "C" {
    /// End of `.bss` / `.uninit` (cortex-m-rt): the lowest address the stack may reach.
    static __sheap: u32;
    /// Initial stack pointer (cortex-m-rt): the top of the stack.
    static _stack_start: u32;
}

fn stack_bounds() -> (usize, usize) {
    // Only the addresses of the linker symbols are taken, never their values.
    (addr_of!(__sheap) as usize, addr_of!(_stack_start) as usize)
}

/// Paints the free stack region (from the end of `.bss` to 256 bytes below the current stack
/// pointer) with a pattern; [`stack_peak`] later finds the lowest word overwritten.
#[inline(never)]
pub fn paint_stack() {
    let (lo, _) = stack_bounds();
    let sp = cortex_m::register::msp::read() as usize;
    let mut a = (lo + 3) & !3;
    while a + 4 <= sp.saturating_sub(256) {
        // Safety: [lo, sp - 256) is RAM between the end of .bss and the live stack: nothing
        // else uses it (no heap in this region; the heap variant's heap is a .bss static).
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
        // Safety: reads of RAM between the end of .bss and the stack top.
        let v = unsafe { core::ptr::read_volatile(a as *const u32) };
        if v != PAINT {
            break;
        }
        a += 4;
    }
    top - a
}

/// Bytes between the end of `.bss` and the top of the stack (the stack's room).
pub fn stack_room() -> usize {
    let (lo, top) = stack_bounds();
    top - lo
}

// ---- SysTick clock: with `-icount shift=0` one tick on the core clock is a fixed number of
// instructions (40 on mps2-an500 at 25 MHz), without it it follows host time. ----

static SYSTICK_WRAPS: AtomicU32 = AtomicU32::new(0);
const SYSTICK_RELOAD: u32 = 0x00FF_FFFF;

/// Counts a SysTick wrap (call from the SysTick exception handler).
pub fn systick_wrapped() {
    SYSTICK_WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// Starts SysTick on the core clock with the largest reload and its interrupt on.
pub fn start_clock(mut syst: cortex_m::peripheral::SYST) {
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(SYSTICK_RELOAD);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();
    // The cleared counter reads 0 until its first reload: wait for it, so that the first
    // `ticks()` is not a full period off.
    while cortex_m::peripheral::SYST::get_current() == 0 {}
    // The SYST is kept running; dropping the handle does not stop it.
}

/// SysTick ticks since [`start_clock`].
pub fn ticks() -> u64 {
    loop {
        let w0 = SYSTICK_WRAPS.load(Ordering::Relaxed);
        let cur = cortex_m::peripheral::SYST::get_current();
        let w1 = SYSTICK_WRAPS.load(Ordering::Relaxed);
        // A wrap between the reads: read again.
        if w0 == w1 {
            let into = u64::from(SYSTICK_RELOAD - cur);
            return u64::from(w0) * (u64::from(SYSTICK_RELOAD) + 1) + into;
        }
    }
}

