//! A bare-metal binary with no global allocator that links the no_std crates: rustc refuses to
//! build it if anything in their crate graph needs `std` or `alloc`.
#![no_std]
#![no_main]

use memory_plan as _;
use quadbev_core::fixed_point::QuantizedMultiplier;

/// Entry point; never run, only linked.
#[no_mangle]
pub extern "C" fn _start() -> ! {
    let q = QuantizedMultiplier::from_real(0.25).unwrap_or_default();
    let v = q.apply(core::hint::black_box(7), Default::default());
    core::hint::black_box(v);
    // The Heads section parser (the firmware's model description) links without alloc too.
    let heads = quadbev_core::model::Heads::parse(core::hint::black_box(&[0u8; 16]));
    core::hint::black_box(heads.is_ok());
    loop {}
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {}
}
