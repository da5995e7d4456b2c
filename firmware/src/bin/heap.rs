//! Firmware that takes its arena from `embedded-alloc` once at start-up and never allocates
//! again: a counting wrapper around the global allocator counts every allocation, and the
//! summary line reports (and the firmware checks) that the count stays 1 over all frames.
#![no_std]
#![no_main]

extern crate alloc;

use core::alloc::{GlobalAlloc, Layout};
use core::mem::MaybeUninit;
use core::ptr::addr_of_mut;
use core::sync::atomic::{AtomicUsize, Ordering};

use cortex_m as _;
use cortex_m_rt::{entry, exception, ExceptionFrame};
#[cfg(feature = "defmt")]
use defmt_semihosting as _;
use embedded_alloc::LlffHeap;
use quadbev_firmware::case::{QUADBEV_ARENA_ALIGN, QUADBEV_ARENA_BYTES};
use quadbev_firmware::{fail, report};

/// The global allocator, counting allocations.
struct Counting {
    heap: LlffHeap,
    allocs: AtomicUsize,
}

// Safety: forwards to LlffHeap, which upholds the GlobalAlloc contract; the counter is atomic.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        self.allocs.fetch_add(1, Ordering::Relaxed);
        // Safety: the caller's contract is passed on unchanged.
        unsafe { self.heap.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // Safety: the caller's contract is passed on unchanged.
        unsafe { self.heap.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static HEAP: Counting = Counting {
    heap: LlffHeap::empty(),
    allocs: AtomicUsize::new(0),
};

/// Heap memory: the arena plus its alignment and the allocator's bookkeeping.
const HEAP_BYTES: usize = QUADBEV_ARENA_BYTES + QUADBEV_ARENA_ALIGN + 256;
#[cfg_attr(quadbev_arena_psram, link_section = ".psram_bss")]
static mut HEAP_MEM: [MaybeUninit<u8>; HEAP_BYTES] = [MaybeUninit::uninit(); HEAP_BYTES];

#[entry]
fn main() -> ! {
    quadbev_firmware::paint_stack();
    if let Some(p) = cortex_m::Peripherals::take() {
        quadbev_firmware::start_clock(p.SYST);
    }
    // Safety: called once, before any allocation, with memory nothing else uses.
    unsafe { HEAP.heap.init(addr_of_mut!(HEAP_MEM) as usize, HEAP_BYTES) }
    let Ok(layout) = Layout::from_size_align(QUADBEV_ARENA_BYTES.max(1), QUADBEV_ARENA_ALIGN)
    else {
        report!("error=arena layout");
        quadbev_firmware::exit(2)
    };
    // Safety: a non-zero-size layout; the result is checked for null; the block is never
    // freed, so the 'static slice stays valid; u8 -> i8 has the same size and alignment.
    let arena: &'static mut [i8] = unsafe {
        let p = alloc::alloc::alloc_zeroed(layout);
        if p.is_null() {
            report!("error=arena allocation failed");
            quadbev_firmware::exit(2)
        }
        core::slice::from_raw_parts_mut(p.cast::<i8>(), QUADBEV_ARENA_BYTES)
    };
    let after_startup = HEAP.allocs.load(Ordering::Relaxed);
    let s = match quadbev_firmware::run(arena) {
        Ok(s) => s,
        Err(e) => fail(e),
    };
    let allocs = HEAP.allocs.load(Ordering::Relaxed);
    report!(
        "summary variant=heap frames={} stack_peak={} stack_room={} allocs_startup={} allocs_end={} infer_ticks_max={} total_ticks={}",
        s.frames,
        quadbev_firmware::stack_peak(),
        quadbev_firmware::stack_room(),
        after_startup,
        allocs,
        s.infer_ticks_max,
        s.total_ticks
    );
    if after_startup != 1 || allocs != 1 {
        report!("error=allocations after start-up");
        quadbev_firmware::exit(4)
    }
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
