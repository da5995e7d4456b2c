//! Sets `cfg(quadbev_thumbv7em)` when building for a `thumbv7em-*` target (Cortex-M4/M7,
//! Armv7E-M: the DSP extension is part of the architecture profile, and LLVM's target for it
//! enables `dsp`). Stable Rust exposes no Arm `target_feature` cfg, so the target name decides
//! which kernels are built (`kernels::thumbv7em`).

fn main() {
    println!("cargo::rustc-check-cfg=cfg(quadbev_thumbv7em)");
    println!("cargo:rerun-if-changed=build.rs");
    let target = std::env::var("TARGET").unwrap_or_default();
    if target.starts_with("thumbv7em-") {
        println!("cargo:rustc-cfg=quadbev_thumbv7em");
    }
}
