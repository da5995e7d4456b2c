//! The C firmware example (`examples/c-firmware/`: `main.c` over the C API `quadbev.h`, its own
//! start-up and linker script) under QEMU, bit-exact with the host engine.
//!
//! Builds the case (`FirmwareCase::for_firmware`: the built-in `tiny` model over 4 frames of
//! synthetic scene 3, the same as the Rust firmware's) and writes it for C
//! (`FirmwareCase::write_c_dir`: `blob.qbev` and `frames.bin`, built in with `.incbin`;
//! `model.h`, the blob's constants that size the static arena, scratch, model storage and
//! engine state; `case.h`, the frame layout) under `target/c-firmware-case/`; builds the Rust
//! static library for `thumbv7em-none-eabihf` (its own target dir `target/capi-cross`, so the
//! outer cargo's lock is not contended) and the firmware with `make` (arm-none-eabi-gcc); runs
//! it on QEMU's `mps2-an500` under `timeout` and compares every frame's report line (mask,
//! every head output's digest, each head's latest decoded count and digest) with
//! `FirmwareCase::host_digests`. The firmware formats the line itself from the
//! `QbFrameReport` numbers and exits 4 if the library's `qb_engine_report_line` differs.
//! The firmware also checks that `model.h`'s sizes (computed on the host) are the ones the
//! library asks for on the Cortex-M7 (exit 5 otherwise).
//! Also: the boxes copied out of the C API are as many as the report counts, and a corrupted
//! blob makes the firmware exit 2 with the status message, before any frame.
//!
//! `#[ignore]`: the release build of the case and the library takes minutes cold; CI runs it
//! in its release `--ignored` step. Alone:
//! `cargo test --release --test c_firmware_qemu -- --ignored --nocapture`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use quadbev_host::firmware_case::{round_robin_schedule, FirmwareCase, FrameReport};

const QEMU: &str = "qemu-system-arm";
/// Seconds a QEMU run may take before it counts as hung.
const QEMU_TIMEOUT_S: u32 = 600;
/// Instructions per SysTick tick under `-icount shift=0`.
const INSTRUCTIONS_PER_TICK: u64 = 40;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn require(tool: &str, install: &str) {
    let ok = Command::new(tool)
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(ok, "`{tool}` not found: {install} (CI's .ci/run does)");
}

/// Builds `libquadbev_capi.a` for the Cortex-M7 (release); returns its path.
fn build_library() -> PathBuf {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let target_dir = root().join("target").join("capi-cross");
    let status = Command::new(cargo)
        .current_dir(root())
        .args([
            "build",
            "-p",
            "quadbev-capi",
            "--release",
            "--target",
            "thumbv7em-none-eabihf",
        ])
        .env("CARGO_TARGET_DIR", &target_dir)
        // No debug info: smaller artifacts on CI's disk (sizes are measured without it).
        .env("CARGO_PROFILE_RELEASE_DEBUG", "false")
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .env_remove("CARGO_BUILD_TARGET")
        .status()
        .expect("run cargo build for quadbev-capi");
    assert!(status.success(), "quadbev-capi build failed");
    target_dir
        .join("thumbv7em-none-eabihf")
        .join("release")
        .join("libquadbev_capi.a")
}

/// Builds the C firmware of `case_dir` into `out`; returns the ELF.
fn build_firmware(case_dir: &Path, lib: &Path, out: &Path) -> PathBuf {
    let elf = out.join("c-firmware.elf");
    let _ = std::fs::remove_file(&elf);
    let o = Command::new("make")
        .arg("-C")
        .arg(root().join("examples").join("c-firmware"))
        .arg(format!("CASE={}", case_dir.display()))
        .arg(format!("LIB={}", lib.display()))
        .arg(format!("OUT={}", out.display()))
        .output()
        .expect("run make");
    assert!(
        o.status.success(),
        "C firmware build failed:\n{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    elf
}

/// Runs `elf` under QEMU: exit code and stdout.
fn run_qemu(elf: &Path) -> (Option<i32>, String) {
    let out = Command::new("timeout")
        .arg(QEMU_TIMEOUT_S.to_string())
        .arg(QEMU)
        .args([
            "-cpu",
            "cortex-m7",
            "-machine",
            "mps2-an500",
            "-display",
            "none",
            "-serial",
            "none",
            "-monitor",
            "none",
            "-semihosting-config",
            "enable=on,target=native",
            "-icount",
            "shift=0",
            "-kernel",
        ])
        .arg(elf)
        .stdin(Stdio::null())
        .output()
        .expect("run qemu-system-arm under timeout");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

/// The `key=value` fields of the first line starting with `prefix`.
fn fields(text: &str, prefix: &str) -> Vec<(String, String)> {
    let line = text
        .lines()
        .find(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("no `{prefix}` line in:\n{text}"));
    line.split_whitespace()
        .filter_map(|f| f.split_once('='))
        .map(|(k, v)| (k.to_owned(), v.to_owned()))
        .collect()
}

fn field(f: &[(String, String)], key: &str) -> u64 {
    f.iter()
        .find(|(k, _)| k == key)
        .and_then(|(_, v)| v.parse().ok())
        .unwrap_or_else(|| panic!("no numeric `{key}` in {f:?}"))
}

/// `arm-none-eabi-size -A` of `elf`: (section, bytes).
fn sections(elf: &Path) -> Vec<(String, u64)> {
    let o = Command::new("arm-none-eabi-size")
        .arg("-A")
        .arg(elf)
        .output()
        .expect("run arm-none-eabi-size");
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| {
            let mut it = l.split_whitespace();
            let name = it.next()?;
            let size = it.next()?.parse().ok()?;
            name.starts_with('.').then(|| (name.to_owned(), size))
        })
        .collect()
}

#[test]
#[ignore = "builds the case, the library and the C firmware (minutes cold); CI runs it with --release --ignored"]
fn c_firmware_under_qemu_is_bit_exact_with_the_host() {
    require(
        QEMU,
        "install it (Debian/Ubuntu: `apt-get install -y qemu-system-arm`)",
    );
    require(
        "arm-none-eabi-gcc",
        "install it (`apt-get install -y gcc-arm-none-eabi binutils-arm-none-eabi`)",
    );
    let case = FirmwareCase::for_firmware().expect("firmware case");
    let want = case
        .host_digests(round_robin_schedule)
        .expect("host digests");
    let base = root().join("target").join("c-firmware-case");
    let case_dir = base.join(&case.name);
    case.write_c_dir(&case_dir).expect("write the C case");
    let lib = build_library();
    let out = root().join("target").join("c-firmware").join(&case.name);
    let elf = build_firmware(&case_dir, &lib, &out);

    let (code, text) = run_qemu(&elf);
    assert_eq!(
        code,
        Some(0),
        "C firmware exit code (124 timeout, 2 API error, 3 fault, 4 report lines differ, 5 model.h sizes differ)\n{text}"
    );
    let got: Vec<FrameReport> = text
        .lines()
        .filter(|l| l.starts_with("frame="))
        .map(|l| FrameReport::parse(l).unwrap_or_else(|| panic!("bad report line `{l}`")))
        .collect();
    assert_eq!(got.len(), want.len(), "frames reported\n{text}");
    for (g, w) in got.iter().zip(&want) {
        assert_eq!(
            g,
            w,
            "frame {} differs from the host\nC firmware: {}\nhost:       {}",
            w.frame,
            g.line(),
            w.line()
        );
    }
    // The boxes the C API copied out: as many as the report counts.
    for (k, w) in want.iter().enumerate() {
        let b = fields(&text, &format!("boxes={k} "));
        let det = w.det.expect("detection runs every frame");
        assert_eq!(field(&b, "count"), det.count as u64, "boxes of frame {k}");
    }
    let s = fields(&text, "summary variant=c");
    let peak = field(&s, "stack_peak");
    assert!(
        peak > 0 && peak < field(&s, "stack_room"),
        "stack peak {peak}"
    );
    let head = fields(&text, "case=");
    let frames = want.len() as u64;
    eprintln!(
        "C firmware `{}`: {frames} frames bit-exact with the host; stack peak {peak} bytes; \
         {} instructions per frame (inference + decode, mean; -icount shift=0, SysTick x {INSTRUCTIONS_PER_TICK}); \
         load (qb_model_load: blob and model checks) {} instructions, qb_model_storage_size {} instructions; \
         model storage {} bytes, engine state {} bytes",
        case.name,
        field(&s, "total_ticks") * INSTRUCTIONS_PER_TICK / frames.max(1),
        field(&head, "load_ticks") * INSTRUCTIONS_PER_TICK,
        field(&head, "size_ticks") * INSTRUCTIONS_PER_TICK,
        field(&head, "model_storage"),
        field(&head, "engine_state"),
    );
    for (name, size) in sections(&elf) {
        eprintln!("  {name:<16} {size:>10}");
    }

    // A corrupted blob (one byte flipped: a section checksum fails) is an exit code with the
    // status message, not a hang or a frame.
    let bad_dir = base.join(format!("{}-corrupt", case.name));
    std::fs::create_dir_all(&bad_dir).expect("corrupt case dir");
    for f in ["frames.bin", "model.h", "case.h"] {
        std::fs::copy(case_dir.join(f), bad_dir.join(f)).expect("copy case file");
    }
    let mut blob = case.blob.clone();
    let mid = blob.len() / 2;
    blob[mid] ^= 0x40;
    std::fs::write(bad_dir.join("blob.qbev"), &blob).expect("write corrupt blob");
    let bad_out = root()
        .join("target")
        .join("c-firmware")
        .join(format!("{}-corrupt", case.name));
    let elf = build_firmware(&bad_dir, &lib, &bad_out);
    let (code, text) = run_qemu(&elf);
    assert_eq!(code, Some(2), "corrupt blob: exit code\n{text}");
    assert!(
        text.contains("code=6 msg=the model blob is corrupted"),
        "{text}"
    );
    assert!(!text.contains("frame="), "{text}");
}
