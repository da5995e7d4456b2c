//! The firmware under QEMU, bit-exact with the host engine.
//!
//! Builds the case (`FirmwareCase::for_firmware`), writes it under `target/firmware-case/`,
//! builds `firmware/` in release for `thumbv7em-none-eabihf` with `QUADBEV_FW_CASE` set (its own
//! target dir `target/firmware`, so the outer cargo's lock is not contended), runs both binaries
//! (static arena; arena from `embedded-alloc`) on QEMU's `mps2-an500` under `timeout`, and
//! compares every frame's report line (mask, every head output's digest, the decoded results'
//! counts and digests) with `FirmwareCase::host_digests` on the same bytes and schedule, and
//! the digests of the warp grids the firmware computed from the poses with the host's.
//! The static-arena run uses `-icount shift=0`, so its SysTick counts are instruction counts
//! (40 instructions per tick on the 25 MHz core clock). The firmware knows no model: it
//! decodes from the blob's Heads section, so it also runs, bit-exact, the stand-in graph with
//! its outputs in another order and an extra, undecoded output.
//!
//! A second test builds the `defmt` feature, runs it, decodes the log with `defmt-print`
//! (crates.io, `cargo install defmt-print --version 1.2.0 --locked`) and compares the same
//! report lines (carried as defmt strings) with the host's; the engine's and decoders' stats
//! are logged with their `defmt::Format` derives.
//!
//! `#[ignore]`: the firmware's cold release build takes several minutes; CI runs it in its
//! release `--ignored` step. Run it alone with
//! `cargo test --release --test firmware_qemu -- --ignored --nocapture`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use quadbev_host::firmware_case::stand_in::StandIn;
use quadbev_host::firmware_case::{round_robin_schedule, FirmwareCase, FrameReport};
use quadbev_host::int8::build::BuildOptions;
use quadbev_host::quantize::stream::Schedule;

const QEMU: &str = "qemu-system-arm";
/// Seconds a QEMU run may take before it counts as hung.
const QEMU_TIMEOUT_S: u32 = 600;
/// Instructions per SysTick tick under `-icount shift=0` (1 ns per instruction, 25 MHz).
const INSTRUCTIONS_PER_TICK: u64 = 40;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn require_qemu() {
    let ok = Command::new(QEMU)
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "`{QEMU}` not found: install it (Debian/Ubuntu: `apt-get install -y qemu-system-arm`) \
         and the target (`rustup target add thumbv7em-none-eabihf`); CI's .ci/run does both"
    );
}

/// The two tests build into the same target dir (the final binaries differ by feature) and
/// share the case dir: one at a time, each running what it just built.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn build_firmware(case_dir: &Path, target_dir: &Path, defmt: bool) {
    build_firmware_for(case_dir, target_dir, None, defmt);
}

/// Builds the firmware for the Cortex-M7 (`target` None: every binary) or for
/// `aarch64-unknown-none` (`Some(rustflags)`, e.g. `-C target-feature=+dotprod`: the
/// static-arena binary).
fn build_firmware_for(case_dir: &Path, target_dir: &Path, a64: Option<&str>, defmt: bool) {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(root().join("firmware"))
        .args(["build", "--release"]);
    match a64 {
        None => {
            cmd.arg("--bins");
        }
        Some(flags) => {
            cmd.args(["--target", "aarch64-unknown-none", "--bin", "quadbev-fw"])
                .env("CARGO_TARGET_AARCH64_UNKNOWN_NONE_RUSTFLAGS", flags);
        }
    }
    if defmt {
        cmd.args(["--features", "defmt"]).env("DEFMT_LOG", "info");
    }
    let status = cmd
        .env("QUADBEV_FW_CASE", case_dir)
        .env("CARGO_TARGET_DIR", target_dir)
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .env_remove("CARGO_BUILD_TARGET")
        .status()
        .expect("run cargo build for the firmware");
    assert!(status.success(), "firmware build failed");
}

/// Nested formatting the static stack bound allows: no function of `core::fmt`'s call cycle
/// (a `Display` that formats with `write!`) more than this many times on the stack (a report
/// line, an error in it, a value in that). An assumption, not derived from the binary.
const FORMAT_RECURSION: u64 = 3;

/// The static stack bound of the Cortex-M7 firmware (`quadbev_host::stack_bound`: frames from
/// the disassembly, indirect calls to every address-taken function, recursion at most
/// [`FORMAT_RECURSION`] deep, SysTick and HardFault each preempting with an FP exception
/// frame): at least what stack painting measured on this run, and within the stack's room.
fn static_stack_bound(elf: &Path, peak: u64, room: u64) {
    use quadbev_host::stack_bound::{program_of_elf, short_name};
    let p = program_of_elf("arm-none-eabi-objdump", elf).expect("the firmware's disassembly");
    let b = p
        .firmware_bound("Reset", &["SysTick", "HardFault"], FORMAT_RECURSION)
        .expect("a static stack bound");
    eprintln!(
        "static stack bound {} bytes ({} functions, {} address-taken; formatting at most \
         {FORMAT_RECURSION} deep; measured peak {peak}, room {room}); the deepest path:",
        b.bytes, b.functions.0, b.functions.1
    );
    for (name, frame) in &b.main.path {
        eprintln!("  {frame:>6}  {}", short_name(name));
    }
    for (name, e) in &b.exceptions {
        eprintln!(
            "  {:>6}  {name} (+ {} exception frame)",
            e.bytes,
            quadbev_host::stack_bound::EXCEPTION_FRAME_FP
        );
    }
    // Without the panic entry points (the core returns errors; the compiler's checks still
    // link a path to them): the bound of a run that does not panic, as this one did not.
    let panics = |n: &str| {
        n.contains("4core9panicking")
            || n.contains("rust_begin_unwind")
            || n.contains("core..panicking")
    };
    let nb = p
        .excluding(panics)
        .firmware_bound("Reset", &["SysTick", "HardFault"], FORMAT_RECURSION)
        .expect("a static stack bound without panics");
    eprintln!(
        "without the panic paths: {} bytes, the deepest path {}",
        nb.bytes,
        nb.main
            .path
            .iter()
            .map(|(n, f)| format!("{} {f}", short_name(n)))
            .collect::<Vec<_>>()
            .join(" > ")
    );
    assert!(
        nb.bytes >= peak && b.bytes >= nb.bytes,
        "static bounds {} (no panics) and {} against the measured peak {peak}: the analysis \
         missed a frame",
        nb.bytes,
        b.bytes
    );
    assert!(
        b.bytes <= room,
        "static bound {} over the stack's room {room}",
        b.bytes
    );
}

/// A QEMU board: the emulator and its machine arguments.
struct Board {
    qemu: &'static str,
    machine: &'static [&'static str],
}

/// The Cortex-M7 of `mps2-an500`.
const M7: Board = Board {
    qemu: QEMU,
    machine: &["-cpu", "cortex-m7", "-machine", "mps2-an500"],
};

/// Runs `elf` under QEMU; returns its stdout lines (exit code 0 required).
fn run_qemu(elf: &Path, icount: bool) -> Vec<String> {
    run_on(&M7, elf, icount)
}

/// Runs `elf` on `board`; returns its stdout lines (exit code 0 required).
fn run_on(board: &Board, elf: &Path, icount: bool) -> Vec<String> {
    let stdout = String::from_utf8_lossy(&run_raw_on(board, elf, icount)).into_owned();
    stdout.lines().map(str::to_owned).collect()
}

/// Runs `elf` under QEMU; returns its raw stdout (exit code 0 required).
fn run_qemu_raw(elf: &Path, icount: bool) -> Vec<u8> {
    run_raw_on(&M7, elf, icount)
}

fn run_raw_on(board: &Board, elf: &Path, icount: bool) -> Vec<u8> {
    let (code, stdout, stderr) = run_status_on(board, elf, icount);
    assert!(
        code == Some(0),
        "{} exited with {code:?} (124 = timeout after {QEMU_TIMEOUT_S} s; 2 engine error, 3 \
         HardFault or exception, 4 allocation after start-up, 101 panic)\nstdout:\n{}\nstderr:\n{stderr}",
        elf.display(),
        String::from_utf8_lossy(&stdout),
    );
    stdout
}

/// Runs `elf` under QEMU: exit code, stdout, stderr.
fn run_qemu_status(elf: &Path, icount: bool) -> (Option<i32>, Vec<u8>, String) {
    run_status_on(&M7, elf, icount)
}

fn run_status_on(board: &Board, elf: &Path, icount: bool) -> (Option<i32>, Vec<u8>, String) {
    let mut cmd = Command::new("timeout");
    cmd.arg(QEMU_TIMEOUT_S.to_string())
        .arg(board.qemu)
        .args(board.machine)
        .args([
            "-display",
            "none",
            "-serial",
            "none",
            "-monitor",
            "none",
            "-semihosting-config",
            "enable=on,target=native",
        ]);
    if icount {
        cmd.args(["-icount", "shift=0"]);
    }
    let out = cmd
        .arg("-kernel")
        .arg(elf)
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("run {} under timeout: {e}", board.qemu));
    (
        out.status.code(),
        out.stdout,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The `key=value` fields of the line starting with `prefix`.
fn fields(lines: &[String], prefix: &str) -> Vec<(String, String)> {
    let line = lines
        .iter()
        .find(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("no `{prefix}` line in:\n{}", lines.join("\n")));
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

fn reports(lines: &[String]) -> Vec<FrameReport> {
    lines
        .iter()
        .filter(|l| l.starts_with("frame="))
        .map(|l| FrameReport::parse(l).unwrap_or_else(|| panic!("bad report line `{l}`")))
        .collect()
}

fn compare(what: &str, got: &[FrameReport], want: &[FrameReport]) {
    assert_eq!(got.len(), want.len(), "{what}: frames reported");
    for (g, w) in got.iter().zip(want) {
        assert_eq!(
            g,
            w,
            "{what}: frame {} differs from the host\nfirmware: {}\nhost:     {}",
            w.frame,
            g.line(),
            w.line()
        );
    }
}

/// The firmware's reports on `case`: written to `target/firmware-case/NAME`, built into the
/// firmware (no defmt) and run under QEMU with deterministic instruction timing.
fn run_case(case: &FirmwareCase) -> Vec<FrameReport> {
    let case_dir = root().join("target").join("firmware-case").join(&case.name);
    case.write_dir(&case_dir).expect("write the case");
    let fw_target = root().join("target").join("firmware");
    build_firmware(&case_dir, &fw_target, false);
    let elf = fw_target
        .join("thumbv7em-none-eabihf")
        .join("release")
        .join("quadbev-fw");
    reports(&run_qemu(&elf, true))
}

/// The case, the host's reports and the written case directory.
fn prepare() -> (FirmwareCase, Vec<FrameReport>, PathBuf) {
    prepare_with(&BuildOptions::default())
}

/// [`prepare`] for the model built with `opts` (schedule, fused occupancy classifier, images
/// read in place).
fn prepare_with(opts: &BuildOptions) -> (FirmwareCase, Vec<FrameReport>, PathBuf) {
    let case = FirmwareCase::for_firmware_with(opts).expect("firmware case");
    let want = case
        .host_digests(round_robin_schedule)
        .expect("host digests");
    let case_dir = root().join("target").join("firmware-case").join(&case.name);
    case.write_dir(&case_dir).expect("write the case");
    (case, want, case_dir)
}

#[test]
#[ignore = "builds the firmware (minutes cold); CI runs it with --release --ignored"]
fn firmware_under_qemu_is_bit_exact_with_the_host() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    require_qemu();
    let (case, want, case_dir) = prepare();
    let fw_target = root().join("target").join("firmware");
    build_firmware(&case_dir, &fw_target, false);
    let bin = fw_target.join("thumbv7em-none-eabihf").join("release");

    // Static arena, with deterministic instruction timing.
    let lines = run_qemu(&bin.join("quadbev-fw"), true);
    compare("static arena", &reports(&lines), &want);
    // The warp grids the firmware computed from the poses are the host's, bit for bit.
    let grids: Vec<u64> = (0..want.len())
        .map(|k| {
            let f = fields(&lines, &format!("warp_grids={k} "));
            let d = &f.iter().find(|(k, _)| k == "digest").expect("digest").1;
            u64::from_str_radix(d, 16).expect("hex digest")
        })
        .collect();
    let host_grids = case.warp_digests().expect("host warp digests");
    assert_eq!(grids, host_grids, "warp grids computed on the firmware");
    assert_ne!(host_grids[0], host_grids[1], "frame 1 has a motion");
    let s = fields(&lines, "summary variant=static");
    let peak = field(&s, "stack_peak");
    assert!(
        peak > 0 && peak < field(&s, "stack_room"),
        "stack peak {peak} within its room"
    );
    static_stack_bound(&bin.join("quadbev-fw"), peak, field(&s, "stack_room"));
    let frames = want.len() as u64;
    let ticks = field(&s, "total_ticks");
    eprintln!(
        "firmware `{}`: {frames} frames, stack peak {peak} bytes, {} instructions per frame \
         (inference + decode, mean; -icount shift=0, SysTick x {INSTRUCTIONS_PER_TICK}), \
         heaviest inference {} instructions",
        case.name,
        ticks * INSTRUCTIONS_PER_TICK / frames.max(1),
        field(&s, "infer_ticks_max") * INSTRUCTIONS_PER_TICK
    );
    for l in lines.iter().filter(|l| l.starts_with("frame_ticks=")) {
        eprintln!("  {l}");
    }
    let load = fields(&lines, "load_ticks ");
    eprintln!(
        "  load: blob checks {} instructions, model checks {} instructions",
        field(&load, "blob") * INSTRUCTIONS_PER_TICK,
        field(&load, "model") * INSTRUCTIONS_PER_TICK
    );

    // Arena from embedded-alloc: the same digests, one allocation in all.
    let lines = run_qemu(&bin.join("quadbev-fw-heap"), false);
    compare("heap arena", &reports(&lines), &want);
    let s = fields(&lines, "summary variant=heap");
    assert_eq!(field(&s, "allocs_startup"), 1, "one allocation at start-up");
    assert_eq!(
        field(&s, "allocs_end"),
        1,
        "no allocation while running frames"
    );

    // Any blob whose Heads section it understands: the stand-in with its outputs shuffled and
    // the shared BEV tensor as an extra output (digested, not decoded).
    let order = [
        "occ.logits",
        "lane.class",
        "det.vel",
        "bev",
        "map.logits",
        "det.heatmap",
        "lane.confidence",
        "det.dim",
        "lane.embedding",
        "det.reg",
        "det.rot",
        "lane.offset",
        "det.height",
    ];
    let mut other = StandIn::with_outputs(&order)
        .and_then(|s| s.case())
        .expect("reordered stand-in");
    other.name = "stand-in-reordered".into();
    let other_want = other
        .host_digests(round_robin_schedule)
        .expect("host digests");
    let other_dir = root()
        .join("target")
        .join("firmware-case")
        .join(&other.name);
    other.write_dir(&other_dir).expect("write the case");
    build_firmware(&other_dir, &fw_target, false);
    let lines = run_qemu(&bin.join("quadbev-fw"), false);
    compare("reordered stand-in", &reports(&lines), &other_want);
    assert!(other_want
        .iter()
        .all(|r| r.outputs.iter().any(|o| o.0 == 3)));

    // A load error is an exit code, not a hang: the same case with one blob byte flipped
    // (its section checksum fails) exits 2 with an `error=` line and no frame.
    let bad_dir = root()
        .join("target")
        .join("firmware-case")
        .join(format!("{}-corrupt", case.name));
    std::fs::create_dir_all(&bad_dir).expect("corrupt case dir");
    for f in ["frames.bin", "generated.rs"] {
        std::fs::copy(case_dir.join(f), bad_dir.join(f)).expect("copy case file");
    }
    let mut blob = case.blob.clone();
    let mid = blob.len() / 2;
    blob[mid] ^= 0x40;
    std::fs::write(bad_dir.join("blob.qbev"), &blob).expect("write corrupt blob");
    build_firmware(&bad_dir, &fw_target, false);
    let (code, stdout, _) = run_qemu_status(&bin.join("quadbev-fw"), false);
    let stdout = String::from_utf8_lossy(&stdout);
    assert_eq!(code, Some(2), "corrupt blob: exit code\n{stdout}");
    assert!(stdout.contains("error=Blob"), "{stdout}");
    assert!(!stdout.contains("frame="), "{stdout}");
}

/// The lean `tiny` model on the firmware: camera-streamed with its occupancy classifier fused
/// with its argmax and its camera images read in place from the frame data in flash
/// (`quadbev quantize --schedule streamed --occ-classes --images-in-place`). Every frame's
/// report equals the host engine's on the same blob, and the batched unfused model's host
/// reports in every decoded result and every output digest but the occupancy output's (class
/// indices instead of logits: the same voxels); prints the RAM the run needs (arena, conv
/// scratch, stack peak) for the README's table.
#[test]
#[ignore = "builds the firmware (minutes cold); CI runs it with --release --ignored"]
fn streamed_firmware_under_qemu_is_bit_exact_with_the_host_and_the_batched_schedule() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    require_qemu();
    let (case, want, case_dir) = prepare_with(&BuildOptions {
        schedule: Schedule::Streamed,
        occ_classes: true,
        images_in_place: true,
        ..BuildOptions::default()
    });
    let batched = FirmwareCase::for_firmware()
        .and_then(|c| c.host_digests(round_robin_schedule))
        .expect("batched host digests");
    assert_eq!(want.len(), batched.len());
    // The occupancy output (`occ.logits` there, `occ.classes` here), at the same index.
    let occ = quadbev_host::outputs::HEAD_OUTPUTS
        .iter()
        .position(|n| *n == "occ.logits")
        .expect("occupancy output");
    let but_occ = |r: &FrameReport| -> Vec<(usize, u64)> {
        r.outputs
            .iter()
            .copied()
            .filter(|&(k, _)| k != occ)
            .collect()
    };
    for (a, b) in want.iter().zip(&batched) {
        assert_eq!(
            (a.frame, a.mask, a.det, a.map, a.lane, a.occ),
            (b.frame, b.mask, b.det, b.map, b.lane, b.occ),
            "lean and batched host reports, frame {}",
            a.frame
        );
        assert_eq!(but_occ(a), but_occ(b), "output digests, frame {}", a.frame);
    }
    assert!(want.iter().any(|r| r.occ.is_some()));
    let fw_target = root().join("target").join("firmware");
    build_firmware(&case_dir, &fw_target, false);
    let elf = fw_target
        .join("thumbv7em-none-eabihf")
        .join("release")
        .join("quadbev-fw");
    let lines = run_qemu(&elf, true);
    compare("streamed", &reports(&lines), &want);
    let c = fields(&lines, "case=");
    let s = fields(&lines, "summary variant=static");
    let (arena, scratch, stack) = (
        field(&c, "arena"),
        2 * field(&c, "scratch_i16"),
        field(&s, "stack_peak"),
    );
    eprintln!(
        "firmware `{}`: arena {arena} + conv scratch {scratch} + stack peak {stack} = {} bytes \
         (decoder buffers: see `arm-none-eabi-size`), {} instructions per frame",
        case.name,
        arena + scratch + stack,
        field(&s, "total_ticks") * INSTRUCTIONS_PER_TICK / want.len().max(1) as u64
    );
}

/// A model from PyTorch: the committed `torch.onnx.export` of `tiny`
/// (`quadbev-host/tests/fixtures/onnx/tiny_torch.onnx`, tools/torch/MODEL_CARD.md), imported
/// and quantized (`quadbev import`) and written as a case (`quadbev firmware-case`), runs on
/// the Cortex-M7 under QEMU with every frame's report equal to the host engine's on the same
/// blob, and to the built-in `tiny` model's of the same (synthetic seed 0) weights host
/// reports (the safetensors route).
#[test]
#[ignore = "builds the firmware (minutes cold); CI runs it with --release --ignored"]
fn a_pytorch_export_runs_on_the_firmware_bit_exact_with_the_host() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    require_qemu();
    let mut r = quadbev_host::int8::build::Recipe::builtin(quadbev_host::graph::NetConfig::tiny());
    r.onnx_file = Some(root().join("quadbev-host/tests/fixtures/onnx/tiny_torch.onnx"));
    let built = r.build(&r.float_net().expect("import")).expect("quantize");
    let mut case = FirmwareCase::tiny(built.blob, 4).expect("case");
    case.name = "tiny-torch".into();
    let want = case
        .host_digests(round_robin_schedule)
        .expect("host digests");
    // The fixture holds the synthetic weights of seed 0 (tools/torch/MODEL_CARD.md): the
    // built-in model of the same weights.
    let mut rs = quadbev_host::int8::build::Recipe::builtin(quadbev_host::graph::NetConfig::tiny());
    rs.weights = quadbev_host::trained::WeightSource::Synthetic(0);
    let synthetic = rs.build(&rs.float_net().expect("float")).expect("quantize");
    let builtin = FirmwareCase::tiny(synthetic.blob, 4)
        .and_then(|c| c.host_digests(round_robin_schedule))
        .expect("built-in host digests");
    compare("torch import vs built-in (host)", &want, &builtin);
    compare("torch import", &run_case(&case), &want);
}

/// The second PyTorch fixture, of another shape and with its trainer's own names
/// (`other_torch.onnx`: other channels, 22 depth bins, a 32 x 24 BEV, 3 detection classes, no
/// history), imported with its heads file (`tools/torch/configs/other_heads.toml`: the names,
/// two NMS groups, its thresholds, free class 0), runs on the Cortex-M7 with every frame's
/// report equal to the host engine's: the firmware decodes with the blob's Heads section, not
/// with anything of the presets.
#[test]
#[ignore = "builds the firmware (minutes cold); CI runs it with --release --ignored"]
fn a_pytorch_export_of_another_shape_with_a_heads_file_runs_on_the_firmware_bit_exact() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    require_qemu();
    let configs = root().join("tools/torch/configs");
    let cfg = quadbev_host::graph::NetConfig::from_file(&configs.join("other.toml"), None)
        .and_then(|c| c.with_heads_file(&configs.join("other_heads.toml")))
        .expect("config");
    let mut r = quadbev_host::int8::build::Recipe::builtin(cfg.clone());
    r.onnx_file = Some(root().join("quadbev-host/tests/fixtures/onnx/other_torch.onnx"));
    (r.calib_scenes, r.calib_frames) = (1, 2);
    let built = r.build(&r.float_net().expect("import")).expect("quantize");
    let rig = quadbev_host::rig::Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
    let case = FirmwareCase::of_model("other-torch", built.blob, &cfg, &rig, 3, 3).expect("case");
    let want = case
        .host_digests(round_robin_schedule)
        .expect("host digests");
    // The heads file's decoder: at most 40 boxes in each of its 2 groups.
    for w in &want {
        let boxes = w.det.as_ref().expect("detection every frame").count;
        assert!(boxes <= 80, "frame {}: {boxes} boxes", w.frame);
    }
    compare("other torch import", &run_case(&case), &want);
}

#[test]
#[ignore = "builds the firmware with defmt (minutes cold); CI runs it with --release --ignored"]
fn firmware_defmt_log_decodes_to_the_host_reports() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    require_qemu();
    let ok = Command::new("defmt-print")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "`defmt-print` not found: install it with \
         `cargo install defmt-print --version 1.2.0 --locked` (CI's .ci/run does)"
    );
    let (_case, want, case_dir) = prepare();
    // The same target dir as the other test (they run one at a time): the dependencies that
    // do not depend on the feature are built once.
    let fw_target = root().join("target").join("firmware");
    build_firmware(&case_dir, &fw_target, true);
    let elf = fw_target
        .join("thumbv7em-none-eabihf")
        .join("release")
        .join("quadbev-fw");
    let raw = run_qemu_raw(&elf, false);
    let mut child = Command::new("defmt-print")
        .arg("-e")
        .arg(&elf)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run defmt-print");
    let mut stdin = child.stdin.take().expect("defmt-print stdin");
    let writer = std::thread::spawn(move || std::io::Write::write_all(&mut stdin, &raw));
    let out = child.wait_with_output().expect("defmt-print output");
    writer
        .join()
        .expect("writer thread")
        .expect("write to defmt-print");
    assert!(
        out.status.success(),
        "defmt-print failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<String> = text.lines().map(str::to_owned).collect();
    compare("defmt", &reports(&lines), &want);
    // The engine's and the decoders' stats, formatted by their `defmt::Format` derives.
    let stats = lines.iter().filter(|l| l.contains("FrameStats {")).count();
    assert_eq!(stats, want.len(), "one FrameStats line per frame:\n{text}");
    assert!(
        text.contains("DetStats {") && text.contains("Box3d {"),
        "{text}"
    );
    assert!(lines
        .iter()
        .any(|l| l.starts_with("summary variant=static")));
}

/// The worst case of an ECU load: the stand-in at the format's limits
/// (`StandIn::at_load_limits`, 4,093 ops and 4,096 tensors) on the firmware, bit-exact with
/// the host, its load time in instructions (blob checks: header, table, every section's CRC;
/// model checks: Heads section, graph rules, op checks, schedule sweep, the memory plan's
/// `O(n^2)` verification) and its stack peak printed for the README.
#[test]
#[ignore = "builds the firmware (minutes cold); CI runs it with --release --ignored"]
fn firmware_loads_and_runs_a_blob_at_the_format_limits() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    require_qemu();
    let s = StandIn::at_load_limits().expect("load-limit stand-in");
    let (ops, tensors) = (s.builder.ops.len(), s.builder.tensors.len());
    let mut case = s.case().expect("load-limit case");
    case.name = "load-limits".into();
    let want = case
        .host_digests(round_robin_schedule)
        .expect("host digests");
    let dir = root().join("target").join("firmware-case").join(&case.name);
    case.write_dir(&dir).expect("write the case");
    let fw_target = root().join("target").join("firmware");
    build_firmware(&dir, &fw_target, false);
    let elf = fw_target
        .join("thumbv7em-none-eabihf")
        .join("release")
        .join("quadbev-fw");
    let lines = run_qemu(&elf, true);
    compare("load-limit stand-in", &reports(&lines), &want);
    let load = fields(&lines, "load_ticks ");
    let (blob, model) = (
        field(&load, "blob") * INSTRUCTIONS_PER_TICK,
        field(&load, "model") * INSTRUCTIONS_PER_TICK,
    );
    let s = fields(&lines, "summary variant=static");
    let peak = field(&s, "stack_peak");
    assert!(
        peak > 0 && peak < field(&s, "stack_room"),
        "stack peak {peak}"
    );
    assert!(blob > 0 && model > 0, "load ticks measured");
    eprintln!(
        "load at the format limits ({ops} ops, {tensors} tensors, blob {} bytes): blob checks \
         {blob} instructions, model checks {model} instructions; stack peak {peak} bytes; \
         {} instructions per frame (mean)",
        case.blob.len(),
        field(&s, "total_ticks") * INSTRUCTIONS_PER_TICK / (want.len() as u64).max(1)
    );
}

/// The Cortex-A boards of QEMU's `virt`: an Armv8.0 Cortex-A53 and an Armv8.2 Cortex-A76
/// (dot product).
const A53: Board = Board {
    qemu: "qemu-system-aarch64",
    machine: &["-M", "virt", "-cpu", "cortex-a53", "-m", "512M"],
};
const A76: Board = Board {
    qemu: "qemu-system-aarch64",
    machine: &["-M", "virt", "-cpu", "cortex-a76", "-m", "512M"],
};

/// Instructions per generic-timer tick under `-icount shift=0` on `virt` (1 ns per
/// instruction, `CNTFRQ_EL0` 62.5 MHz).
const A64_INSTRUCTIONS_PER_TICK: u64 = 16;

/// The same firmware bare metal on a Cortex-A (`aarch64-unknown-none`, QEMU `virt` at EL1,
/// MMU and caches on over an identity map: `firmware/src/entry/aarch64.rs`): the tiny case's
/// every frame report equal to the host engine's, with the Armv8.0 NEON kernels on a
/// Cortex-A53 and with the dot-product kernels (`+dotprod`) on a Cortex-A76. Prints the
/// instructions per frame of each (QEMU instruction counts, not cycles).
#[test]
#[ignore = "builds the firmware for aarch64 twice (minutes cold); CI runs it with --release --ignored"]
fn bare_metal_cortex_a_firmware_is_bit_exact_with_the_host() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let ok = Command::new(A53.qemu)
        .arg("--version")
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "`qemu-system-aarch64` not found (Debian: part of `qemu-system-arm`) or the target is \
         missing (`rustup target add aarch64-unknown-none`); CI's .ci/run installs both"
    );
    let (case, want, case_dir) = prepare();
    for (board, flags, dir, kernel) in [
        // `-strict-align` as firmware/.cargo/config.toml (the image runs with the MMU on).
        (
            &A53,
            "-C target-feature=-strict-align",
            "firmware-a64",
            "aarch64_neon",
        ),
        (
            &A76,
            "-C target-feature=-strict-align,+dotprod",
            "firmware-a64-dotprod",
            "aarch64_dotprod",
        ),
    ] {
        let fw_target = root().join("target").join(dir);
        build_firmware_for(&case_dir, &fw_target, Some(flags), false);
        let elf = fw_target
            .join("aarch64-unknown-none")
            .join("release")
            .join("quadbev-fw");
        let lines = run_on(board, &elf, true);
        compare(kernel, &reports(&lines), &want);
        let ops = fields(&lines, "op_ticks");
        let conv = ops
            .iter()
            .find(|(k, _)| k == "conv")
            .map(|(_, v)| v.as_str());
        assert_eq!(
            conv,
            Some(kernel),
            "{kernel}: the conv path the firmware took"
        );
        let s = fields(&lines, "summary");
        println!(
            "{} on {}: {} frames, {} instructions per frame, stack peak {} bytes",
            case.name,
            board.machine[3],
            want.len(),
            field(&s, "total_ticks") * A64_INSTRUCTIONS_PER_TICK / want.len().max(1) as u64,
            field(&s, "stack_peak")
        );
    }
}
