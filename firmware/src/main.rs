//! Firmware with a static arena of the planned size: runs the embedded case under QEMU, one
//! report line per frame over semihosting, then the stack peak; exits 0, or non-zero on an
//! engine error (2), a panic (101) or a fault (3). Two entries, one run: the Cortex-M7 of
//! `mps2-an500` (`thumbv7em-none-eabihf`, cortex-m-rt, `entry/cortex_m.rs`) and a Cortex-A of
//! QEMU's `virt` board (`aarch64-unknown-none`, bare metal at EL1, `entry/aarch64.rs`).
#![no_std]
#![no_main]

use core::ptr::addr_of_mut;

#[cfg(feature = "defmt")]
use defmt_semihosting as _;
use quadbev_firmware::case::{QuadbevArena, QUADBEV_ARENA_BYTES};
use quadbev_firmware::{fail, report};

#[cfg_attr(target_arch = "arm", path = "entry/cortex_m.rs")]
#[cfg_attr(target_arch = "aarch64", path = "entry/aarch64.rs")]
mod entry;

/// The arena: a static of the planned size and alignment (`.bss`, or PSRAM on the M7 when it
/// is larger than 3 MiB).
#[cfg_attr(quadbev_arena_psram, link_section = ".psram_bss")]
static mut ARENA: QuadbevArena = QuadbevArena([0; QUADBEV_ARENA_BYTES]);

/// Paints the stack, runs every frame of the case over the static arena, reports the summary
/// and exits (the entry has started the clock). Called once.
fn run_case() -> ! {
    quadbev_firmware::paint_stack();
    // Safety: called once from the entry point, the only user of ARENA; the bytes are viewed
    // as i8 (same size and alignment as u8, every bit pattern valid).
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

#[panic_handler]
fn panic(_info: &core::panic::PanicInfo) -> ! {
    report!("panic");
    quadbev_firmware::exit(101)
}
