//! The committed header `include/quadbev.h` is what cbindgen generates from this crate's
//! sources with `cbindgen.toml` (`QUADBEV_BLESS=1` rewrites it), and it compiles cleanly
//! (`-Wall -Wextra -Werror -pedantic`) as C99 and as C++17 with the host's gcc/g++ and with
//! `arm-none-eabi-gcc` / `arm-none-eabi-g++` for the Cortex-M7, and clang / clang++.
//! A host C program built against it prints the size and alignment of every struct and the
//! offset of fields whose place is easy to get wrong: they are Rust's (`size_of`, `align_of`,
//! `offset_of`), and the header's constants are the crate's.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use quadbev_capi::*;

fn crate_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn header_path() -> PathBuf {
    crate_dir().join("include").join("quadbev.h")
}

fn generate() -> String {
    let dir = crate_dir();
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("cbindgen.toml");
    let bindings = cbindgen::Builder::new()
        .with_crate(&dir)
        .with_config(config)
        .generate()
        .expect("cbindgen generates the header");
    let mut out = Vec::new();
    bindings.write(&mut out);
    String::from_utf8(out).expect("UTF-8 header")
}

#[test]
fn committed_header_is_the_generated_one() {
    let want = generate();
    let path = header_path();
    if std::env::var_os("QUADBEV_BLESS").is_some_and(|v| v == "1") {
        std::fs::write(&path, &want).expect("write include/quadbev.h");
    }
    let have = std::fs::read_to_string(&path).unwrap_or_default();
    if have != want {
        let line = have
            .lines()
            .zip(want.lines())
            .position(|(a, b)| a != b)
            .unwrap_or(have.lines().count().min(want.lines().count()));
        panic!(
            "include/quadbev.h differs from what cbindgen generates from the Rust signatures \
             (first at line {}); regenerate with `QUADBEV_BLESS=1 cargo test -p quadbev-capi \
             --test header` and commit it",
            line + 1
        );
    }
    // The header names every exported function (a signature cbindgen skipped is a bug).
    for f in [
        "qb_error_message",
        "qb_abi_version",
        "qb_model_storage_size",
        "qb_model_load",
        "qb_model_requirements",
        "qb_model_input_info",
        "qb_model_input_in_place",
        "qb_model_output_info",
        "qb_model_head_grid",
        "qb_model_release",
        "qb_engine_init",
        "qb_engine_set_input",
        "qb_engine_set_input_in_place",
        "qb_engine_set_pixels",
        "qb_engine_set_ego_pose",
        "qb_engine_run",
        "qb_engine_reset",
        "qb_engine_output",
        "qb_engine_release",
        "qb_engine_decode",
        "qb_engine_boxes",
        "qb_engine_lanes",
        "qb_engine_map_cells",
        "qb_engine_voxels",
        "qb_engine_report_line",
    ] {
        let decl = format!("{f}(");
        assert!(
            want.lines()
                .any(|l| !l.starts_with(' ') && l.contains(&decl)),
            "{f} missing from the header"
        );
    }
}

/// The tool if it runs (`--version`).
fn have(tool: &str) -> bool {
    Command::new(tool)
        .arg("--version")
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

fn compile(tool: &str, args: &[&str], src: &Path, out: &Path) {
    let o = Command::new(tool)
        .args(args)
        .arg("-I")
        .arg(crate_dir().join("include"))
        .args(["-Wall", "-Wextra", "-Werror", "-pedantic", "-c"])
        .arg(src)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap_or_else(|e| panic!("run {tool}: {e}"));
    assert!(
        o.status.success(),
        "{tool} {args:?} rejects quadbev.h:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn work_dir(name: &str) -> PathBuf {
    let d = crate_dir()
        .join("..")
        .join("target")
        .join("capi-header")
        .join(name);
    std::fs::create_dir_all(&d).expect("work dir");
    d
}

/// A translation unit that uses every type and calls nothing (compile check only).
const USE_ALL: &str = r#"
#include "quadbev.h"
size_t qb_header_check(void);
size_t qb_header_check(void) {
    QbBox b; QbLane l; QbLanePoint p; QbMapCell c; QbVoxel v; QbFrameReport r;
    QbRequirements q; QbTensorInfo t; QbTensorView tv; QbHeadGrid g; QbWarpConfig w;
    QbEgoPose e; QbLatest la;
    QbModel *m = 0; QbEngine *en = 0;
    QbStatus s = QB_OK;
    (void)m; (void)en;
    return sizeof b + sizeof l + sizeof p + sizeof c + sizeof v + sizeof r + sizeof q +
           sizeof t + sizeof tv + sizeof g + sizeof w + sizeof e + sizeof la + (size_t)s +
           QB_MODEL_STORAGE_BYTES(1) + QB_ENGINE_STATE_BYTES(1, 1, 1) + QB_STATE_ALIGN +
           (size_t)QB_ROLE_OCC_LOGITS + (size_t)QB_HEAD_OCC + (size_t)QB_ELEM_I32 +
           (size_t)QB_ERR_SIZE_OVERFLOW;
}
"#;

#[test]
fn header_compiles_as_c99_and_cpp17_for_host_and_cortex_m() {
    let dir = work_dir("compile");
    let c = dir.join("use_all.c");
    let cpp = dir.join("use_all.cpp");
    std::fs::write(&c, USE_ALL).expect("write C");
    std::fs::write(&cpp, USE_ALL).expect("write C++");
    let m7 = [
        "-mcpu=cortex-m7",
        "-mthumb",
        "-mfloat-abi=hard",
        "-mfpu=fpv5-sp-d16",
    ];
    let mut ran = Vec::new();
    for (tool, std, src, cross) in [
        ("gcc", "-std=c99", &c, false),
        ("g++", "-std=c++17", &cpp, false),
        ("arm-none-eabi-gcc", "-std=c99", &c, true),
        ("arm-none-eabi-g++", "-std=c++17", &cpp, true),
        ("clang", "-std=c99", &c, false),
        ("clang++", "-std=c++17", &cpp, false),
    ] {
        // Every compiler is required (CI's .ci/run installs them all).
        assert!(have(tool), "`{tool}` not found (CI's .ci/run installs it)");
        let mut args = vec![std];
        if cross {
            args.extend(m7);
        }
        compile(tool, &args, src, &dir.join(format!("{tool}.o")));
        ran.push(tool);
    }
    eprintln!("quadbev.h compiled cleanly with {ran:?}");
}

#[test]
fn c_layouts_and_constants_are_rusts() {
    use std::mem::{align_of, offset_of, size_of};
    let dir = work_dir("layout");
    let src = dir.join("layout.c");
    let exe = dir.join("layout");
    let types = [
        ("QbBox", size_of::<QbBox>(), align_of::<QbBox>()),
        ("QbLane", size_of::<QbLane>(), align_of::<QbLane>()),
        (
            "QbLanePoint",
            size_of::<QbLanePoint>(),
            align_of::<QbLanePoint>(),
        ),
        ("QbMapCell", size_of::<QbMapCell>(), align_of::<QbMapCell>()),
        ("QbVoxel", size_of::<QbVoxel>(), align_of::<QbVoxel>()),
        ("QbLatest", size_of::<QbLatest>(), align_of::<QbLatest>()),
        (
            "QbFrameReport",
            size_of::<QbFrameReport>(),
            align_of::<QbFrameReport>(),
        ),
        (
            "QbRequirements",
            size_of::<QbRequirements>(),
            align_of::<QbRequirements>(),
        ),
        (
            "QbTensorInfo",
            size_of::<QbTensorInfo>(),
            align_of::<QbTensorInfo>(),
        ),
        (
            "QbTensorView",
            size_of::<QbTensorView>(),
            align_of::<QbTensorView>(),
        ),
        (
            "QbHeadGrid",
            size_of::<QbHeadGrid>(),
            align_of::<QbHeadGrid>(),
        ),
        (
            "QbWarpConfig",
            size_of::<QbWarpConfig>(),
            align_of::<QbWarpConfig>(),
        ),
        ("QbEgoPose", size_of::<QbEgoPose>(), align_of::<QbEgoPose>()),
        ("QbStatus", size_of::<QbStatus>(), align_of::<QbStatus>()),
    ];
    let fields = [
        (
            "QbFrameReport",
            "digests",
            offset_of!(QbFrameReport, digests),
        ),
        ("QbFrameReport", "det", offset_of!(QbFrameReport, det)),
        ("QbFrameReport", "occ", offset_of!(QbFrameReport, occ)),
        ("QbLatest", "frame", offset_of!(QbLatest, frame)),
        ("QbBox", "cell", offset_of!(QbBox, cell)),
        ("QbTensorView", "info", offset_of!(QbTensorView, info)),
        (
            "QbRequirements",
            "map_cells",
            offset_of!(QbRequirements, map_cells),
        ),
        ("QbHeadGrid", "z_step", offset_of!(QbHeadGrid, z_step)),
    ];
    let consts = [
        ("QB_STATE_ALIGN", QB_STATE_ALIGN),
        ("QB_MODEL_HEADER_BYTES", QB_MODEL_HEADER_BYTES),
        ("QB_MODEL_BYTES_PER_TENSOR", QB_MODEL_BYTES_PER_TENSOR),
        ("QB_ENGINE_FIXED_BYTES", QB_ENGINE_FIXED_BYTES),
        ("QB_MAX_OUTPUTS", QB_MAX_OUTPUTS),
        ("QB_MAX_BOXES", QB_MAX_BOXES),
        ("QB_ABI_VERSION", QB_ABI_VERSION as usize),
        ("QB_HEAD_ALL", QB_HEAD_ALL as usize),
        ("QB_ERR_SIZE_OVERFLOW", QbStatus::QbErrSizeOverflow as usize),
        ("QB_ROLE_OCC_LOGITS", QbRole::QbRoleOccLogits as usize),
        ("QB_ROLE_OCC_CLASSES", QbRole::QbRoleOccClasses as usize),
        (
            "QB_MODEL_STORAGE_BYTES(3)",
            QB_MODEL_HEADER_BYTES + 3 * QB_MODEL_BYTES_PER_TENSOR,
        ),
        (
            "QB_ENGINE_STATE_BYTES(5, 7, 11)",
            QB_ENGINE_FIXED_BYTES + 5 + 14 + 11,
        ),
    ];
    let mut c = String::from(
        "#include <stdio.h>\n#include <stddef.h>\n#include \"quadbev.h\"\nint main(void) {\n",
    );
    let mut want = String::new();
    for (t, s, a) in types {
        c += &format!("  printf(\"{t} %zu %zu\\n\", sizeof({t}), _Alignof({t}));\n");
        want += &format!("{t} {s} {a}\n");
    }
    for (t, f, o) in fields {
        c += &format!("  printf(\"{t}.{f} %zu\\n\", offsetof({t}, {f}));\n");
        want += &format!("{t}.{f} {o}\n");
    }
    for (k, v) in consts {
        c += &format!("  printf(\"{k} %zu\\n\", (size_t)({k}));\n");
        want += &format!("{k} {v}\n");
    }
    c += "  return 0;\n}\n";
    std::fs::write(&src, c).expect("write layout.c");
    let o = Command::new("gcc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(crate_dir().join("include"))
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .expect("run gcc");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = Command::new(&exe).output().expect("run the layout program");
    assert_eq!(String::from_utf8_lossy(&out.stdout), want);
}

/// The C constants of a blob (`quadbev quantize --constants FILE.h`, written here through
/// `FirmwareCase::write_c_dir` for the stand-in) compile with `quadbev.h` and are what the
/// library asks for: arena, model storage, engine state, counts, decoder buffer sizes.
#[test]
fn model_constants_header_is_the_librarys_requirements() {
    use quadbev_host::firmware_case::FirmwareCase;
    let case = FirmwareCase::stand_in().expect("stand-in case");
    let dir = work_dir("model-constants");
    case.write_c_dir(&dir).expect("write the C case");
    let s = common::Session::new(&case);
    let r = s.req;
    let names = [
        ("QUADBEV_ARENA_BYTES", r.arena_bytes),
        ("QUADBEV_ARENA_ALIGN", r.arena_align),
        ("QUADBEV_MODEL_STORAGE_BYTES", s.storage.len()),
        ("QUADBEV_ENGINE_STATE_BYTES", r.engine_state_bytes),
        ("QUADBEV_INPUTS", r.input_count as usize),
        ("QUADBEV_OUTPUTS", r.output_count as usize),
        ("QUADBEV_MAP_CELLS", r.map_cells),
        ("QUADBEV_LANE_CELLS", r.lane_cells),
        ("QUADBEV_OCC_VOXELS", r.occ_voxels),
        ("QUADBEV_BLOB_BYTES", case.blob.len()),
        ("QUADBEV_HISTORY", case.warp.slots),
        (
            "QUADBEV_WARP_FIRST_INPUT",
            r.input_count as usize - case.warp.slots,
        ),
        ("QUADBEV_WARP_NX", case.warp.grid.nx),
        ("QUADBEV_WARP_NY", case.warp.grid.ny),
    ];
    let mut c = String::from(
        "#include <stdio.h>\n#include \"quadbev.h\"\n#include \"model.h\"\nint main(void) {\n",
    );
    let mut want = String::new();
    for (k, v) in names {
        c += &format!("  printf(\"{k} %zu\\n\", (size_t)({k}));\n");
        want += &format!("{k} {v}\n");
    }
    // Floats: the bits of the grid's origin and cell.
    for (k, v) in [
        ("QUADBEV_WARP_X_MIN", case.warp.grid.x_min),
        ("QUADBEV_WARP_Y_MIN", case.warp.grid.y_min),
        ("QUADBEV_WARP_CELL", case.warp.grid.cell),
    ] {
        c += &format!(
            "  {{ float f = {k}; unsigned u; memcpy(&u, &f, 4); printf(\"{k} %08x\\n\", u); }}\n"
        );
        want += &format!("{k} {:08x}\n", v.to_bits());
    }
    c = c.replace(
        "#include <stdio.h>\n",
        "#include <stdio.h>\n#include <string.h>\n",
    );
    c += "  return 0;\n}\n";
    let src = dir.join("constants.c");
    let exe = dir.join("constants");
    std::fs::write(&src, c).expect("write constants.c");
    let o = Command::new("gcc")
        .args(["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I"])
        .arg(crate_dir().join("include"))
        .arg("-I")
        .arg(&dir)
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .expect("run gcc");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = Command::new(&exe)
        .output()
        .expect("run the constants program");
    assert_eq!(String::from_utf8_lossy(&out.stdout), want);
    drop(s);
}
