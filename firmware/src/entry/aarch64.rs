//! The bare-metal AArch64 entry for QEMU's `virt` board (`-kernel ELF`, which starts core 0
//! at the ELF entry at EL1 with the MMU off). `_start` checks it is at EL1 (else it stops),
//! enables FP/SIMD (`CPACR_EL1.FPEN`), installs a vector table whose every entry exits with
//! code 3, turns the MMU and caches on over an identity map (so that unaligned and SIMD
//! accesses are normal-memory accesses, as on an ECU after its boot loader), zeroes `.bss` and
//! calls the run. The linker script is `a64.ld` (build.rs): image at 0x4008_0000, after the
//! device tree QEMU puts at the base of RAM.

use core::arch::global_asm;

/// A level-1 translation table of 4 KiB granules: 1 GiB blocks.
#[repr(C, align(4096))]
struct Table([u64; 512]);

/// Block descriptor bits: valid block (0b01), access flag.
const BLOCK: u64 = 0b01 | 1 << 10;
/// Identity map: [0, 1 GiB) device memory (MAIR attribute 0: the board's peripherals),
/// [1, 2 GiB) normal write-back memory, inner shareable (attribute 1: the RAM).
static L1_TABLE: Table = {
    let mut t = [0u64; 512];
    t[0] = BLOCK;
    t[1] = 0x4000_0000 | BLOCK | 1 << 2 | 3 << 8;
    Table(t)
};

/// MAIR_EL1: attribute 0 Device-nGnRnE, attribute 1 Normal write-back read/write-allocate.
const MAIR: u64 = 0xFF << 8;
/// TCR_EL1: T0SZ 25 (39-bit addresses, walks start at level 1), inner and outer write-back
/// walks, inner shareable, 4 KiB granule, no TTBR1 walks (EPD1), 32-bit physical addresses.
const TCR: u64 = 25 | 1 << 8 | 1 << 10 | 3 << 12 | 1 << 23;
/// SCTLR_EL1 bits set: MMU (M), data cache (C), instruction cache (I).
const SCTLR_ON: u64 = 1 | 1 << 2 | 1 << 12;

global_asm!(
    ".section .text.boot, \"ax\"",
    ".global _start",
    "_start:",
    "mrs x0, CurrentEL",
    "cmp x0, #4",
    "b.ne 9f",
    "ldr x0, =__stack_top",
    "mov sp, x0",
    "mov x0, #(3 << 20)",
    "msr cpacr_el1, x0",
    "ldr x0, =vectors",
    "msr vbar_el1, x0",
    "isb",
    "ldr x0, ={l1}",
    "msr ttbr0_el1, x0",
    "ldr x0, ={mair}",
    "msr mair_el1, x0",
    "ldr x0, ={tcr}",
    "msr tcr_el1, x0",
    "isb",
    "tlbi vmalle1",
    "dsb nsh",
    "isb",
    "mrs x0, sctlr_el1",
    "ldr x1, ={sctlr_on}",
    "orr x0, x0, x1",
    "bic x0, x0, #2",
    "msr sctlr_el1, x0",
    "isb",
    "ldr x0, =__bss_start",
    "ldr x1, =__bss_end",
    "1:",
    "cmp x0, x1",
    "b.hs 2f",
    "str xzr, [x0], #8",
    "b 1b",
    "2:",
    "bl {main}",
    "9:",
    "wfe",
    "b 9b",
    ".section .text.vectors, \"ax\"",
    ".balign 2048",
    "vectors:",
    ".rept 16",
    ".balign 128",
    "b {fault}",
    ".endr",
    l1 = sym L1_TABLE,
    main = sym a64_main,
    fault = sym a64_fault,
    mair = const MAIR,
    tcr = const TCR,
    sctlr_on = const SCTLR_ON,
);

/// Called by `_start` at EL1 with FP/SIMD, the MMU and the caches on and `.bss` zeroed.
extern "C" fn a64_main() -> ! {
    crate::run_case()
}

/// Every exception: report the syndrome and exit with code 3.
extern "C" fn a64_fault() -> ! {
    let (esr, elr, far): (u64, u64, u64);
    // Safety: reads of the exception syndrome, link and fault address registers.
    unsafe {
        core::arch::asm!(
            "mrs {0}, esr_el1",
            "mrs {1}, elr_el1",
            "mrs {2}, far_el1",
            out(reg) esr,
            out(reg) elr,
            out(reg) far,
            options(nomem, nostack)
        )
    };
    quadbev_firmware::report!("fault esr={esr:#x} elr={elr:#x} far={far:#x}");
    quadbev_firmware::exit(3)
}
