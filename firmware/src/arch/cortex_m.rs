//! Cortex-M (`thumbv7em`, QEMU `mps2-an500`): the stack region (cortex-m-rt's end of `.bss` to
//! its initial stack pointer) and the SysTick instruction clock.

use core::ptr::addr_of;
use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m::peripheral::syst::SystClkSource;

extern "C" {
    /// End of `.bss` / `.uninit` (cortex-m-rt): the lowest address the stack may reach.
    static __sheap: u32;
    /// Initial stack pointer (cortex-m-rt): the top of the stack.
    static _stack_start: u32;
}

/// The lowest address the stack may reach and its top.
pub(crate) fn stack_bounds() -> (usize, usize) {
    // Only the addresses of the linker symbols are taken, never their values.
    (addr_of!(__sheap) as usize, addr_of!(_stack_start) as usize)
}

/// The current stack pointer.
pub(crate) fn sp() -> usize {
    cortex_m::register::msp::read() as usize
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

