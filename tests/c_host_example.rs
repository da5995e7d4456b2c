//! The C host example (`examples/c-host/`: loads a blob, runs frames from a raw input file
//! through the C API, the camera input as pixels, prints report lines and boxes), built with
//! the host's gcc against the Rust static library and run on the `tiny` firmware case: its
//! report lines are the host engine's (`FirmwareCase::host_digests`), bit for bit; the boxes
//! it prints are as many as the reports count, with scores in [0, 1], positive sizes and
//! known classes; under valgrind (when installed) it makes no invalid access and uses no
//! uninitialised byte; a corrupted blob is exit code 2 with the status message.
//!
//! `#[ignore]`: builds the library in release (minutes cold); CI runs it in its release
//! `--ignored` step. Alone: `cargo test --release --test c_host_example -- --ignored`.

use std::path::{Path, PathBuf};
use std::process::Command;

use quadbev_host::firmware_case::{round_robin_schedule, FirmwareCase, FrameReport};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Builds `libquadbev_capi.a` for the host (release); returns its path.
fn build_library() -> PathBuf {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let target_dir = root().join("target").join("capi-cross");
    let status = Command::new(cargo)
        .current_dir(root())
        .args(["build", "-p", "quadbev-capi", "--release"])
        .env("CARGO_TARGET_DIR", &target_dir)
        // No debug info: smaller artifacts on CI's disk (sizes are measured without it).
        .env("CARGO_PROFILE_RELEASE_DEBUG", "false")
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .env_remove("CARGO_BUILD_TARGET")
        .status()
        .expect("run cargo build for quadbev-capi");
    assert!(status.success(), "quadbev-capi build failed");
    target_dir.join("release").join("libquadbev_capi.a")
}

fn build_example(case_dir: &Path, lib: &Path, out: &Path) -> PathBuf {
    let o = Command::new("make")
        .arg("-C")
        .arg(root().join("examples").join("c-host"))
        .arg(format!("CASE={}", case_dir.display()))
        .arg(format!("LIB={}", lib.display()))
        .arg(format!("OUT={}", out.display()))
        .output()
        .expect("run make");
    assert!(
        o.status.success(),
        "C host example build failed:\n{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    out.join("qb-host")
}

fn run(exe: &Path, dir: &Path) -> (Option<i32>, String) {
    let o = Command::new(exe)
        .arg(dir.join("blob.qbev"))
        .arg(dir.join("frames.bin"))
        .output()
        .expect("run qb-host");
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
    )
}

fn value<'a>(line: &'a str, key: &str) -> &'a str {
    line.split_whitespace()
        .find_map(|f| f.strip_prefix(key).and_then(|r| r.strip_prefix('=')))
        .unwrap_or_else(|| panic!("no `{key}=` in `{line}`"))
}

#[test]
#[ignore = "builds the library in release (minutes cold); CI runs it with --release --ignored"]
fn c_host_example_is_bit_exact_with_the_host() {
    let case = FirmwareCase::for_firmware().expect("firmware case");
    let want = case
        .host_digests(round_robin_schedule)
        .expect("host digests");
    let base = root().join("target").join("c-host-case");
    let dir = base.join(&case.name);
    case.write_c_dir(&dir).expect("write the C case");
    let lib = build_library();
    let exe = build_example(&dir, &lib, &root().join("target").join("c-host"));
    let (code, text) = run(&exe, &dir);
    assert_eq!(code, Some(0), "qb-host exit code\n{text}");
    let got: Vec<FrameReport> = text
        .lines()
        .filter(|l| l.starts_with("frame="))
        .map(|l| FrameReport::parse(l).unwrap_or_else(|| panic!("bad report line `{l}`")))
        .collect();
    assert_eq!(got, want, "report lines of the C host example\n{text}");
    // The camera input went in as pixels (`qb_engine_set_pixels`), the only embedded input.
    let image = case.frames[0][0].le_bytes().len();
    assert!(
        text.lines()
            .any(|l| l == format!("input 0 bytes={image} pixels=1")),
        "{text}"
    );
    // Boxes: as many as reported, plausible values, the first (up to 5) printed per frame.
    let classes = 10; // the `tiny` config's detection classes (nuScenes)
    for (k, w) in want.iter().enumerate() {
        let det = w.det.expect("detection runs every frame");
        let line = text
            .lines()
            .find(|l| l.starts_with(&format!("boxes frame={k} ")))
            .expect("boxes line");
        assert_eq!(value(line, "count").parse::<usize>().unwrap(), det.count);
        let boxes: Vec<&str> = text
            .lines()
            .filter(|l| l.starts_with(&format!("box frame={k} ")))
            .collect();
        assert_eq!(boxes.len(), det.count.min(5));
        for b in boxes {
            let score: f32 = value(b, "score").parse().unwrap();
            let class: usize = value(b, "class").parse().unwrap();
            let size: Vec<f32> = value(b, "size")
                .split(',')
                .map(|v| v.parse().unwrap())
                .collect();
            assert!((0.0..=1.0).contains(&score) && class < classes, "{b}");
            assert!(size.len() == 3 && size.iter().all(|s| *s > 0.0), "{b}");
        }
    }
    eprintln!(
        "C host example: {} frames bit-exact with the host; {}",
        want.len(),
        text.lines().next().unwrap_or_default()
    );

    // Under valgrind (when installed; CI installs it): no invalid access, no use of an
    // uninitialised byte on either side of the boundary, the same output.
    let vg = Command::new("valgrind").arg("--version").output();
    if vg.map(|o| o.status.success()).unwrap_or(false) {
        let o = Command::new("valgrind")
            .args(["--error-exitcode=9", "-q"])
            .arg(&exe)
            .arg(dir.join("blob.qbev"))
            .arg(dir.join("frames.bin"))
            .output()
            .expect("run qb-host under valgrind");
        assert_eq!(
            o.status.code(),
            Some(0),
            "valgrind:\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert_eq!(String::from_utf8_lossy(&o.stdout), text);
    } else {
        eprintln!("note: valgrind not installed, the memory check is skipped");
    }

    // A corrupted blob: exit code 2 and the status message, no frame.
    let bad = base.join(format!("{}-corrupt", case.name));
    std::fs::create_dir_all(&bad).expect("corrupt dir");
    std::fs::copy(dir.join("frames.bin"), bad.join("frames.bin")).expect("copy frames");
    let mut blob = case.blob.clone();
    let at = blob.len() / 3;
    blob[at] ^= 1;
    std::fs::write(bad.join("blob.qbev"), &blob).expect("write corrupt blob");
    let (code, text) = run(&exe, &bad);
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("code=6 msg=the model blob is corrupted"),
        "{text}"
    );
    assert!(!text.contains("frame="), "{text}");
}
