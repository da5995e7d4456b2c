//! The Cortex-M kernels under QEMU (`mps2-an500`, Cortex-M7), bit-exact with the reference
//! kernels on the target itself.
//!
//! Builds `firmware/kernels` in release for `thumbv7em-none-eabihf` (target dir
//! `target/firmware`, shared with `tests/firmware_qemu.rs`) and runs:
//!
//! * `kernel-suite`: every conv path of the thumbv7em build (portable and the DSP one) and the
//!   kernel table's pick against `conv2d_reference` on 2,000 seeded random cases at two band
//!   sizes each and once as two row ranges split at a random row (`conv2d_rows`, what the
//!   transposed convolution's phases run; 1x1 unpadded depthwise layers among the cases: the
//!   DSP path's per-channel tables), with guard bytes past the output; 300 random transposed
//!   convolutions that decompose, through their phase convolutions on both paths at two band
//!   sizes against `transpose_conv2d_reference`; then the DSP requantization against
//!   `fixed_point::requantize` on hand-worked corners (2.5 M values: both roundings, shifts
//!   from -31 to +30, multipliers 0 to `i32::MAX`, biases at the fast path's edge and at the
//!   format's bound, ties). Must exit 0 with its `suite ok` line.
//! * `kernel-bench` once per issue-13 shape and conv path: the output digests of the paths
//!   must be equal (the figures themselves: `tools/m7_kernel_insns.sh`).
//!
//! `#[ignore]`: the firmware's cold release build takes minutes; CI runs it in its release
//! `--ignored` step. Alone: `cargo test --release --test kernels_qemu -- --ignored --nocapture`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const QEMU: &str = "qemu-system-arm";
/// Seconds a QEMU run may take before it counts as hung.
const QEMU_TIMEOUT_S: u32 = 300;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn build(target_dir: &Path) {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let status = Command::new(cargo)
        .current_dir(root().join("firmware").join("kernels"))
        .args(["build", "--release", "--bins"])
        .env("CARGO_TARGET_DIR", target_dir)
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .env_remove("CARGO_BUILD_TARGET")
        .status()
        .expect("run cargo build for firmware/kernels");
    assert!(status.success(), "firmware/kernels build failed");
}

/// Runs `elf` with the loader words `words` at PSRAM 0x6000_0000: exit code and stdout.
fn run(elf: &Path, words: &[u32]) -> (Option<i32>, String) {
    let mut cmd = Command::new("timeout");
    cmd.arg(QEMU_TIMEOUT_S.to_string()).arg(QEMU).args([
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
    ]);
    for (i, w) in words.iter().enumerate() {
        cmd.arg("-device").arg(format!(
            "loader,addr={:#x},data={w},data-len=4",
            0x6000_0000u32 + 4 * i as u32
        ));
    }
    let out = cmd
        .arg("-kernel")
        .arg(elf)
        .stdin(Stdio::null())
        .output()
        .expect("run qemu-system-arm under timeout (apt-get install -y qemu-system-arm)");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

fn field<'a>(line: &'a str, key: &str) -> &'a str {
    line.split_whitespace()
        .find_map(|f| f.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
        .unwrap_or_else(|| panic!("no `{key}=` in `{line}`"))
}

#[test]
#[ignore = "builds the kernel firmware (minutes cold); CI runs it with --release --ignored"]
fn thumbv7em_kernels_are_bit_exact_under_qemu() {
    let target_dir = root().join("target").join("firmware");
    build(&target_dir);
    let bin = target_dir.join("thumbv7em-none-eabihf").join("release");

    let t = std::time::Instant::now();
    let (code, out) = run(&bin.join("kernel-suite"), &[]);
    assert_eq!(
        code,
        Some(0),
        "kernel-suite (1 mismatch, 2 error, 3 HardFault, 101 panic):\n{out}"
    );
    let line = out
        .lines()
        .find(|l| l.starts_with("suite ok"))
        .unwrap_or_else(|| panic!("no `suite ok` line:\n{out}"));
    assert_eq!(field(line, "target"), "thumbv7em");
    assert_eq!(field(line, "paths"), "2", "portable and DSP conv paths");
    assert_eq!(field(line, "detect_general"), "thumbv7em_dsp");
    let dsp: u64 = field(line, "dsp_runs").parse().unwrap();
    assert!(
        dsp >= 4000,
        "the DSP path ran on every case at two bands: {line}"
    );
    let pointwise: u64 = field(line, "pointwise_depthwise").parse().unwrap();
    assert!(
        pointwise > 0,
        "1x1 unpadded depthwise cases (the table path): {line}"
    );
    let rows: u64 = field(line, "row_runs").parse().unwrap();
    assert!(
        rows >= 2000,
        "both paths ran every case as two row ranges: {line}"
    );
    let tconv: u64 = field(line, "tconv_phase_runs").parse().unwrap();
    assert!(
        tconv >= 1000,
        "the transposed conv's phases on both paths at two bands: {line}"
    );
    let values: u64 = field(line, "requant_values").parse().unwrap();
    assert!(values > 1_000_000, "{line}");
    eprintln!("{line} ({:.1} s under QEMU)", t.elapsed().as_secs_f64());

    // The four shapes of issue 13: both paths give the same bytes.
    for shape in 0..4u32 {
        let digests: Vec<String> = (0..2u32)
            .map(|path| {
                let (code, out) = run(&bin.join("kernel-bench"), &[shape | path << 8, 1]);
                assert_eq!(
                    code,
                    Some(0),
                    "kernel-bench shape {shape} path {path}: {out}"
                );
                let line = out
                    .lines()
                    .find(|l| l.starts_with("shape="))
                    .expect("bench line");
                eprintln!("{line}");
                field(line, "digest").to_owned()
            })
            .collect();
        assert_eq!(digests[0], digests[1], "shape {shape}: portable vs DSP");
    }
}
