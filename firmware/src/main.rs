//! Firmware with a static arena of the planned size: runs the embedded case under QEMU
//! (`mps2-an500`), one report line per frame over semihosting, then the stack peak; exits 0,
//! or non-zero on an engine error (2), a panic (101) or a HardFault (3).
#![no_std]
#![no_main]

use core::ptr::addr_of_mut;

use cortex_m as _;
use cortex_m_rt::{entry, exception, ExceptionFrame};
#[cfg(feature = "defmt")]
use defmt_semihosting as _;
use quadbev_firmware::case::{QuadbevArena, QUADBEV_ARENA_BYTES};
use quadbev_firmware::{fail, report};

/// The arena: a static of the planned size and alignment (`.bss`, or PSRAM when it is larger
/// than 3 MiB).
#[cfg_attr(quadbev_arena_psram, link_section = ".psram_bss")]
static mut ARENA: QuadbevArena = QuadbevArena([0; QUADBEV_ARENA_BYTES]);

#[entry]
fn main() -> ! {
    quadbev_firmware::paint_stack();
    let p = cortex_m::Peripherals::take();
    if let Some(p) = p {
        quadbev_firmware::start_clock(p.SYST);
    }
    // Safety: the entry point runs once and is the only user of ARENA; the bytes are viewed as
    // i8 (same size and alignment as u8, every bit pattern valid).
    let arena: &'static mut [i8] = unsafe {
        let a = &mut *addr_of_mut!(ARENA);
        core::slice::from_raw_parts_mut(a.0.as_mut_ptr().cast::<i8>(), a.0.len())
    };
    let s = match quadbev_firmware::run(arena) {
        Ok(s) => s,
        Err(e) => fail(e),
    };
    report!(
        "summary variant=static frames={} stack_peak={} stack_room={} infer_ticks_max={} total_ticks={}",
        s.frames,
        quadbev_firmware::stack_peak(),
        quadbev_firmware::stack_room(),
        s.infer_ticks_max,
        s.total_ticks
    );
    quadbev_firmware::exit(0)
}

#[exception]
fn SysTick() {
    quadbev_firmware::systick_wrapped();
}

#[exception]
unsafe fn HardFault(_ef: &ExceptionFrame) -> ! {
    quadbev_firmware::exit(3)
}

#[panic_handler]
fn panic(_info: &core::panic::PanicInfo) -> ! {
    report!("panic");
    quadbev_firmware::exit(101)
}
