//! Reads the case directory from `QUADBEV_FW_CASE` (written by
//! `quadbev_host::firmware_case::FirmwareCase::write_dir`), hands it to the crate as
//! `QUADBEV_FW_CASE_DIR`, and writes the linker's `memory.x` for QEMU's `mps2-an500` (or, for
//! `aarch64-unknown-none`, the whole linker script `a64.ld` for QEMU's `virt` board).

use std::env;
use std::fs;
use std::path::PathBuf;

/// The value of `pub const NAME: usize = V;` in the generated constants.
fn constant(src: &str, name: &str) -> usize {
    let key = format!("pub const {name}: usize = ");
    src.lines()
        .find_map(|l| l.strip_prefix(&key))
        .and_then(|v| v.trim_end_matches(';').trim().parse().ok())
        .unwrap_or_else(|| panic!("generated.rs has no `{key}<number>;` line"))
}

fn main() {
    println!("cargo:rerun-if-env-changed=QUADBEV_FW_CASE");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo::rustc-check-cfg=cfg(quadbev_arena_psram)");
    println!("cargo::rustc-check-cfg=cfg(quadbev_frames_psram)");
    println!("cargo::rustc-check-cfg=cfg(quadbev_fw_portable)");
    println!("cargo::rustc-check-cfg=cfg(quadbev_fw_op_ticks)");
    // `QUADBEV_FW_OP_TICKS=1`: one `op_tick` line per op run (per-stage figures).
    println!("cargo:rerun-if-env-changed=QUADBEV_FW_OP_TICKS");
    if env::var_os("QUADBEV_FW_OP_TICKS").is_some_and(|v| v == "1") {
        println!("cargo:rustc-cfg=quadbev_fw_op_ticks");
    }
    // `QUADBEV_FW_HEADS=all`: every head every frame (per-stage figures from one frame).
    println!("cargo::rustc-check-cfg=cfg(quadbev_fw_all_heads)");
    println!("cargo:rerun-if-env-changed=QUADBEV_FW_HEADS");
    if env::var_os("QUADBEV_FW_HEADS").is_some_and(|v| v == "all") {
        println!("cargo:rustc-cfg=quadbev_fw_all_heads");
    }
    // `QUADBEV_FW_KERNELS=portable`: run the portable kernels only (before/after figures).
    println!("cargo:rerun-if-env-changed=QUADBEV_FW_KERNELS");
    if env::var_os("QUADBEV_FW_KERNELS").is_some_and(|v| v == "portable") {
        println!("cargo:rustc-cfg=quadbev_fw_portable");
    }
    let Some(case) = env::var_os("QUADBEV_FW_CASE") else {
        panic!(
            "\n\nQUADBEV_FW_CASE is not set: point it at a case directory (blob.qbev, frames.bin, \
             generated.rs) written by quadbev_host::firmware_case::FirmwareCase::write_dir, e.g. \
             by the root test `cargo test --release --test firmware_qemu -- --ignored` (which builds this crate).\n\n"
        );
    };
    let dir = fs::canonicalize(PathBuf::from(&case))
        .unwrap_or_else(|e| panic!("QUADBEV_FW_CASE={}: {e}", PathBuf::from(&case).display()));
    for f in ["blob.qbev", "frames.bin", "generated.rs"] {
        let p = dir.join(f);
        if !p.is_file() {
            panic!("QUADBEV_FW_CASE={}: no {f}", dir.display());
        }
        println!("cargo:rerun-if-changed={}", p.display());
    }
    println!("cargo:rustc-env=QUADBEV_FW_CASE_DIR={}", dir.display());
    let gen = fs::read_to_string(dir.join("generated.rs")).expect("read generated.rs");
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("OUT_DIR"));
    if env::var("CARGO_CFG_TARGET_ARCH").as_deref() == Ok("aarch64") {
        a64_link(&out);
        return;
    }
    // SSRAM2/3 (4 MiB at 0x2000_0000) holds .data, .bss and the stack; a larger arena goes to
    // PSRAM. SSRAM1 (4 MiB at 0) holds code and rodata; large frames go to PSRAM.
    // `QUADBEV_FW_PSRAM=1` forces both into PSRAM (to test that placement on a small case).
    println!("cargo:rerun-if-env-changed=QUADBEV_FW_PSRAM");
    let force = env::var_os("QUADBEV_FW_PSRAM").is_some_and(|v| v == "1");
    let arena = constant(&gen, "QUADBEV_ARENA_BYTES");
    if force || arena > 3 << 20 {
        println!("cargo:rustc-cfg=quadbev_arena_psram");
    }
    let rodata = constant(&gen, "QUADBEV_BLOB_BYTES")
        + constant(&gen, "FRAMES") * constant(&gen, "FRAME_BYTES");
    if force || rodata > 3 << 20 {
        println!("cargo:rustc-cfg=quadbev_frames_psram");
    }
    fs::write(
        out.join("memory.x"),
        "MEMORY\n{\n  FLASH : ORIGIN = 0x00000000, LENGTH = 4M\n  \
         RAM : ORIGIN = 0x20000000, LENGTH = 4M\n  PSRAM : ORIGIN = 0x60000000, LENGTH = 16M\n}\n\
         SECTIONS\n{\n  .psram_data : ALIGN(64) { KEEP(*(.psram_data .psram_data.*)); } > PSRAM\n  \
         .psram_bss (NOLOAD) : ALIGN(64) { *(.psram_bss .psram_bss.*); } > PSRAM\n} \
         INSERT AFTER .got;\n",
    )
    .expect("write memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-link-arg=-Tlink.x");
    // The relocations stay in the ELF (sections that are not loaded): they say which words
    // and instructions hold addresses, for the static stack bound's indirect calls
    // (quadbev-host/src/stack_bound.rs).
    println!("cargo:rustc-link-arg=--emit-relocs");
    if env::var_os("CARGO_FEATURE_DEFMT").is_some() {
        println!("cargo:rustc-link-arg=-Tdefmt.x");
    }
}

/// The linker script of the bare-metal AArch64 image for QEMU's `virt` (RAM from
/// 0x4000_0000; the image from 0x4008_0000, after the device tree QEMU writes at the base of
/// RAM): code (`_start` first), read-only data (blob and frames), data, `.bss` (the arena),
/// then a 1 MiB stack.
fn a64_link(out: &std::path::Path) {
    if env::var_os("CARGO_FEATURE_DEFMT").is_some() {
        panic!("the defmt feature is for the Cortex-M7 firmware only");
    }
    fs::write(
        out.join("a64.ld"),
        "ENTRY(_start)\nMEMORY\n{\n  RAM : ORIGIN = 0x40080000, LENGTH = 511M\n}\nSECTIONS\n{\n  \
         .text : ALIGN(16) { KEEP(*(.text.boot)) *(.text.vectors) *(.text .text.*) } > RAM\n  \
         .rodata : ALIGN(64) { *(.rodata .rodata.*) } > RAM\n  \
         .data : ALIGN(64) { *(.data .data.*) } > RAM\n  \
         .bss (NOLOAD) : ALIGN(64) { __bss_start = .; *(.bss .bss.*) *(COMMON) . = ALIGN(16); __bss_end = .; } > RAM\n  \
         .stack (NOLOAD) : ALIGN(16) { __stack_bottom = .; . += 0x100000; __stack_top = .; } > RAM\n  \
         /DISCARD/ : { *(.eh_frame*) }\n}\n",
    )
    .expect("write a64.ld");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-link-arg=-Ta64.ld");
}
