//! The `quadbev` binary on hostile input: absurd numbers, configs, rigs, blobs and output
//! paths. Every case exits non-zero with one clear message (never a panic, an abort or a long
//! run) and leaves no new file; outputs that succeed are complete.

mod common;
use common::{names, quadbev, temp_dir};

use std::process::Output;
use std::time::{Duration, Instant};

/// Fails with exit code 1 (not a panic's 101 or a signal), a message containing every
/// `needle`, quickly.
fn refused(args: &[&str], needles: &[&str]) {
    let t = Instant::now();
    let out = quadbev(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    assert_eq!(err.lines().count(), 1, "{args:?}: one message: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: stderr `{err}` lacks `{n}`");
    }
    assert!(
        t.elapsed() < Duration::from_secs(20),
        "{args:?} took {:?}",
        t.elapsed()
    );
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

const MAX: &str = "18446744073709551615";

#[test]
fn huge_numbers_are_refused_before_anything_is_allocated() {
    let dir = temp_dir("hostile", "numbers");
    let m = dir.join("m.qbev");
    let ms = m.to_str().unwrap();
    let d = dir.join("scene");
    let ds = d.to_str().unwrap();
    for (args, needle) in [
        (vec!["run", "--model", ms, "--frames", MAX], "--frames"),
        (vec!["validate", "--frames", MAX], "--frames"),
        (vec!["float-run", "--frames", MAX], "--frames"),
        (vec!["scene", "--frames", MAX, "--out", ds], "--frames"),
        (vec!["demo", "--frames", MAX, "--out", ds], "--frames"),
        (
            vec!["quantize", "--calib-frames", MAX, "--out", ms],
            "--calib-frames",
        ),
        (
            vec!["quantize", "--calib-scenes", "1000000", "--out", ms],
            "--calib-scenes",
        ),
        (
            vec![
                "quantize",
                "--calib-scenes",
                "200",
                "--calib-frames",
                "200",
                "--out",
                ms,
            ],
            "--calib-scenes x --calib-frames",
        ),
        (
            vec![
                "quantize",
                "--calib-seed",
                MAX,
                "--calib-scenes",
                "2",
                "--out",
                ms,
            ],
            "--calib-seed",
        ),
    ] {
        refused(
            &args,
            &[needle, "10000"][..if needle == "--calib-seed" { 1 } else { 2 }],
        );
    }
    assert!(names(&dir).is_empty(), "{:?}", names(&dir));

    // A model, then an arena no machine has: the budget refuses it, no panic.
    ok(&quadbev(&[
        "quantize",
        "--calib-scenes",
        "1",
        "--calib-frames",
        "1",
        "--out",
        ms,
    ]));
    refused(
        &["run", "--model", ms, "--arena-bytes", MAX],
        &["overflows"],
    );
    refused(
        &["run", "--model", ms, "--arena-bytes", "1000000000000000"],
        &["memory budget", "arena"],
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_memory_budget_is_checked_before_building() {
    let dir = temp_dir("hostile", "budget");
    let m = dir.join("m.qbev");
    let ms = m.to_str().unwrap();
    refused(
        &["info", "--preset", "paper", "--max-memory", "1M"],
        &["memory budget of 1.0 MiB", "BEV-pool tables"],
    );
    refused(
        &[
            "--max-memory",
            "64M",
            "quantize",
            "--preset",
            "paper",
            "--out",
            ms,
        ],
        &["building the model", "float activations", "64.0 MiB"],
    );
    refused(
        &[
            "save-weights",
            "--preset",
            "paper",
            "--out",
            ms,
            "--max-memory",
            "10M",
        ],
        &["save-weights", "memory budget"],
    );
    refused(&["info", "--max-memory", "lots"], &["--max-memory `lots`"]);
    // Within a budget the same commands work.
    ok(&quadbev(&[
        "info",
        "--preset",
        "paper",
        "--max-memory",
        "2G",
        "--json",
    ]));
    assert!(names(&dir).is_empty(), "{:?}", names(&dir));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn configs_and_rigs_out_of_bounds_are_refused_naming_the_field() {
    let dir = temp_dir("hostile", "config");
    let out = dir.join("w.safetensors");
    let os = out.to_str().unwrap();
    for (text, field) in [
        ("context_channels = 65536\n", "context_channels"),
        ("elan_depth = 100000\n", "elan_depth"),
        ("cameras = 100000\n", "cameras"),
        ("image_w = 1048576\n", "image_w"),
        ("[depth]\nmin = 1.0\nmax = 60.0\nstep = 0.000001\n", "depth"),
        ("[bev]\ncell = 0.0001\n", "bev"),
    ] {
        let c = dir.join("c.toml");
        std::fs::write(&c, text).unwrap();
        let cs = c.to_str().unwrap();
        for cmd in [
            &["info", "--config", cs][..],
            &["save-weights", "--config", cs, "--out", os],
            &["quantize", "--config", cs, "--out", os],
        ] {
            refused(cmd, &[field]);
        }
        std::fs::remove_file(&c).unwrap();
    }
    // A rig whose transform would make a 30 GB image, and a rig for another network.
    let mut rig = quadbev_host::rig::Rig::nuscenes_like(192, 64);
    rig.transform.resize = 200.0;
    let r = dir.join("rig.json");
    std::fs::write(&r, rig.to_json()).unwrap();
    let rs = r.to_str().unwrap();
    let scene = dir.join("scene");
    let ss = scene.to_str().unwrap();
    refused(
        &["scene", "--rig", rs, "--out", ss],
        &["rig.json", "resize 200"],
    );
    std::fs::write(
        &r,
        quadbev_host::rig::Rig::nuscenes_like(704, 256).to_json(),
    )
    .unwrap();
    refused(
        &["scene", "--rig", rs, "--out", ss],
        &["rig.json", "704x256"],
    );
    std::fs::remove_file(&r).unwrap();
    assert!(names(&dir).is_empty(), "{:?}", names(&dir));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_blob_whose_meta_disagrees_is_refused_by_every_command() {
    use quadbev_core::model::SectionKind;
    use quadbev_host::int8::build::{uncalibrated_model, BuildOptions, Recipe};
    let dir = temp_dir("hostile", "meta");
    let net = Recipe::builtin(quadbev_host::graph::NetConfig::tiny())
        .float_net()
        .unwrap();
    let b = uncalibrated_model(&net, &BuildOptions::default()).unwrap();
    let heads = {
        let aligned = quadbev_host::blob::AlignedBlob::from_bytes(&b.blob);
        let blob = quadbev_core::model::Blob::parse(aligned.as_bytes()).unwrap();
        blob.get(SectionKind::Heads).unwrap().bytes().to_vec()
    };
    let write = |name: &str, edit: &dyn Fn(&mut serde_json::Value)| {
        let mut meta = serde_json::to_value(&b.meta).unwrap();
        edit(&mut meta);
        let blob = b
            .graph
            .builder
            .to_blob_with(
                &b.plan,
                &[
                    (SectionKind::Meta, serde_json::to_vec(&meta).unwrap(), 4),
                    (SectionKind::Rig, net.rig.to_json().into_bytes(), 4),
                    (SectionKind::Heads, heads.clone(), 4),
                ],
            )
            .unwrap();
        let p = dir.join(name);
        std::fs::write(&p, blob).unwrap();
        p
    };
    // 65,536 context channels used to make `validate` build a 6.6 GB float network; a
    // million frames a million warp grids; one disagreeing field still validated with exit 0.
    let big = write("big.qbev", &|m| {
        m["config"]["context_channels"] = 65536.into()
    });
    let frames = write("frames.qbev", &|m| m["config"]["frames"] = 1_000_000.into());
    let classes = write("classes.qbev", &|m| {
        m["config"]["det"]["classes"] = 3.into()
    });
    for (p, field) in [
        (&big, "context_channels"),
        (&frames, "frames"),
        (&classes, "config.det.classes"),
    ] {
        let ps = p.to_str().unwrap();
        for cmd in [
            &["validate", "--model", ps, "--frames", "1"][..],
            &["plan", "--model", ps],
            &["run", "--model", ps, "--frames", "1"],
        ] {
            refused(
                cmd,
                &[
                    p.file_name().unwrap().to_str().unwrap(),
                    "model blob Meta section",
                    field,
                ],
            );
        }
    }
    // A truncated blob: "model blob" once.
    let good = write("good.qbev", &|_| {});
    let bytes = std::fs::read(&good).unwrap();
    let cut = dir.join("cut.qbev");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = quadbev(&["run", "--model", cut.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches("model blob").count(), 1, "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn multi_file_outputs_are_all_or_nothing() {
    let dir = temp_dir("hostile", "outputs");
    let m = dir.join("m.qbev");
    let missing = dir.join("missing/dir/arena.rs");
    refused(
        &[
            "quantize",
            "--calib-scenes",
            "1",
            "--calib-frames",
            "1",
            "--out",
            m.to_str().unwrap(),
            "--constants",
            missing.to_str().unwrap(),
        ],
        &["missing/dir"],
    );
    assert!(names(&dir).is_empty(), "no m.qbev: {:?}", names(&dir));

    // scene into an existing directory where the last frame's file cannot be replaced: every
    // frame is written (staged), nothing is moved in, the staging is gone.
    let scene = dir.join("scene");
    std::fs::create_dir_all(scene.join("frame002_gt.json")).unwrap();
    std::fs::write(scene.join("notes.txt"), b"mine").unwrap();
    refused(
        &["scene", "--frames", "3", "--out", scene.to_str().unwrap()],
        &["frame002_gt.json", "is a directory"],
    );
    assert_eq!(names(&scene), ["frame002_gt.json", "notes.txt"]);
    std::fs::remove_dir(scene.join("frame002_gt.json")).unwrap();
    ok(&quadbev(&[
        "scene",
        "--frames",
        "3",
        "--out",
        scene.to_str().unwrap(),
    ]));
    let files = names(&scene);
    assert_eq!(files.len(), 1 + 3 * 9, "{files:?}");
    assert!(files.iter().all(|f| !f.ends_with(".tmp")), "{files:?}");
    assert_eq!(names(&dir), ["scene"], "no staging left next to it");

    // scene into a new nested directory: created whole, nothing else next to it.
    let nested = dir.join("a/b/new");
    ok(&quadbev(&["scene", "--out", nested.to_str().unwrap()]));
    assert_eq!(names(&nested).len(), 9);
    assert_eq!(names(&dir.join("a/b")), ["new"]);

    // A demo into a path that is a file: refused, nothing created.
    let file = dir.join("file");
    std::fs::write(&file, b"x").unwrap();
    refused(
        &["demo", "--frames", "1", "--out", file.to_str().unwrap()],
        &["not a directory"],
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn long_and_symlinked_output_paths() {
    let dir = temp_dir("hostile", "paths");
    // A legal 250-byte file name: its temporary name must still be legal.
    let long = dir.join(format!("{}.safetensors", "w".repeat(238)));
    assert_eq!(long.file_name().unwrap().len(), 250);
    ok(&quadbev(&["save-weights", "--out", long.to_str().unwrap()]));
    assert!(std::fs::metadata(&long).unwrap().len() > 1_000_000);
    assert_eq!(names(&dir).len(), 1);

    #[cfg(unix)]
    {
        // A symlinked --out is refused: the link stays a link, its target untouched.
        let target = dir.join("target.bin");
        std::fs::write(&target, b"precious").unwrap();
        let link = dir.join("link.safetensors");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        refused(
            &["save-weights", "--out", link.to_str().unwrap()],
            &["link.safetensors", "symbolic link"],
        );
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read(&target).unwrap(), b"precious");
        let ldir = dir.join("scene-link");
        std::os::unix::fs::symlink(&dir, &ldir).unwrap();
        refused(
            &["scene", "--out", ldir.to_str().unwrap()],
            &["scene-link", "symbolic link"],
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn images_with_a_huge_header_are_refused_before_decoding() {
    let dir = temp_dir("hostile", "png");
    // 16000 x 9000 in the header, a few bytes of data.
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend(16000u32.to_be_bytes());
    ihdr.extend(9000u32.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    let image = image::RgbImage::new(4, 4);
    let small = dir.join("small.png");
    image.save(&small).unwrap();
    // Patch the real PNG's IHDR (bytes 16..24) and its CRC.
    let mut bytes = std::fs::read(&small).unwrap();
    bytes[16..24].copy_from_slice(&ihdr[4..12]);
    let crc = {
        let mut c = !0u32;
        for &b in &bytes[12..29] {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    (c >> 1) ^ 0xEDB8_8320
                } else {
                    c >> 1
                };
            }
        }
        !c
    };
    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
    let big = dir.join("big.png");
    std::fs::write(&big, &bytes).unwrap();
    let b = big.to_str().unwrap();
    refused(
        &["float-run", "--images", b, b, b, b, b, b],
        &["big.png", "16000x9000", "header"],
    );
    std::fs::remove_dir_all(&dir).ok();
}
