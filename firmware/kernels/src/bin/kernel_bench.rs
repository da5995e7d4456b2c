//! Runs one conv shape on one path `N` times, for instruction counts per call under QEMU
//! (`tools/m7_kernel_insns.sh`: per call = (count with N calls - count with 0 calls) / N, one
//! ELF). The selection is two words QEMU's loader device writes at PSRAM 0x6000_0000 before
//! start (`-device loader,addr=0x60000000,data=W,data-len=4`): word 0 = shape index (bits
//! 0..8) | path index into `Target::current().conv_paths()` (bits 8..16), word 1 = N.
//! Prints `shape=.. path=.. macs=.. calls=.. digest=..`; exits 0, 2 on an error, 3 on a
//! HardFault, 101 on a panic.
#![no_std]
#![no_main]

use core::ptr::addr_of_mut;

use cortex_m as _;
use cortex_m_rt::{entry, exception, ExceptionFrame};
use quadbev_core::kernels::table::Target;
use quadbev_fw_kernels::{exit, fill, geometry, macs, run, Buffers, SHAPES};

static mut BUFFERS: Buffers = Buffers::ZERO;

/// Address of the selection words (PSRAM, unused otherwise; QEMU zeroes it).
const SELECT: usize = 0x6000_0000;

#[entry]
fn main() -> ! {
    // Safety: SELECT is QEMU mps2-an500 PSRAM (plain RAM), word-aligned, read only here.
    let (word, calls) = unsafe {
        (
            core::ptr::read_volatile(SELECT as *const u32),
            core::ptr::read_volatile((SELECT + 4) as *const u32),
        )
    };
    let (shape_i, path_i) = ((word & 0xff) as usize, ((word >> 8) & 0xff) as usize);
    let paths = Target::current().conv_paths();
    let (Some(shape), Some(&path)) = (SHAPES.get(shape_i), paths.get(path_i)) else {
        semihosting::println!("bad selection word {word:#x}");
        exit(2)
    };
    // Safety: the entry point runs once and is the only user of BUFFERS.
    let b = unsafe { &mut *addr_of_mut!(BUFFERS) };
    let Ok(g) = geometry(shape) else { exit(2) };
    fill(&g, b, 0x5eed ^ shape_i as u64);
    match run(shape, &g, path, b, calls) {
        Ok(d) => semihosting::println!(
            "shape={} path={} macs={} calls={} digest={:016x}",
            shape.name,
            path.name(),
            macs(&g),
            calls,
            d
        ),
        Err(e) => {
            semihosting::println!("error={:?}", e);
            exit(2)
        }
    }
    exit(0)
}

#[exception]
unsafe fn HardFault(_ef: &ExceptionFrame) -> ! {
    exit(3)
}

#[panic_handler]
fn panic(_info: &core::panic::PanicInfo) -> ! {
    exit(101)
}
