//! `quadbev float-run`: decoded summaries per frame, real images through the rig's transform,
//! errors that name the bad file.

mod common;
use common::{quadbev, temp_dir};

use std::path::Path;

use image::{Rgb, RgbImage};

/// Six camera PNGs at the default rig's 1600 x 900 sensor size.
fn write_cameras(dir: &Path) -> Vec<String> {
    (0..6)
        .map(|i| {
            let img = RgbImage::from_fn(1600, 900, |x, y| {
                Rgb([(x / 7) as u8, (y / 4) as u8, (40 * i) as u8])
            });
            let p = dir.join(format!("cam{i}.png"));
            img.save(&p).unwrap();
            p.to_str().unwrap().to_string()
        })
        .collect()
}

/// Checks one frame's JSON summary against the tiny preset's head sizes.
fn check_frame(f: &serde_json::Value) {
    let by_class = f["boxes_by_class"].as_object().unwrap();
    assert_eq!(by_class.len(), 10);
    let sum: u64 = by_class.values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(sum, f["boxes"].as_u64().unwrap());
    assert!(by_class.contains_key("pedestrian"));
    let map = f["map_cells"].as_object().unwrap();
    assert_eq!(map.len(), 6);
    assert!(map.values().all(|v| v.as_u64().unwrap() <= 40 * 40));
    // tiny occupancy: 40 x 40 cells x 8 height bins.
    assert_eq!(f["voxels"], 12800);
    assert!(f["occupied_voxels"].as_u64().unwrap() <= 12800);
    assert!(f["lanes"].as_u64().is_some() && f["lane_points"].as_u64().is_some());
    assert!(f["seconds"].as_f64().unwrap() > 0.0);
    assert!(f["decode_seconds"].as_f64().unwrap() >= 0.0);
}

#[test]
fn images_run_and_bad_files_are_named() {
    let dir = temp_dir("float-run", "img");
    let paths = write_cameras(&dir);
    let mut args = vec!["float-run", "--json", "--images"];
    args.extend(paths.iter().map(String::as_str));
    let out = quadbev(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON value");
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 1);
    check_frame(&frames[0]);

    // A missing file: non-zero exit, the message names it.
    let missing = dir.join("no-such-cam.png");
    let mut bad = paths.clone();
    bad[2] = missing.to_str().unwrap().to_string();
    let mut args = vec!["float-run", "--images"];
    args.extend(bad.iter().map(String::as_str));
    let out = quadbev(&args);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-cam.png"), "{err}");
    assert!(out.stdout.is_empty());

    // A file of the wrong size: named, with both sizes.
    let small = dir.join("small.png");
    RgbImage::from_pixel(320, 180, Rgb([9, 9, 9]))
        .save(&small)
        .unwrap();
    let mut bad = paths.clone();
    bad[4] = small.to_str().unwrap().to_string();
    let mut args = vec!["float-run", "--images"];
    args.extend(bad.iter().map(String::as_str));
    let out = quadbev(&args);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("small.png") && err.contains("320x180") && err.contains("1600x900"),
        "{err}"
    );

    // Not an image: named.
    let junk = dir.join("junk.jpg");
    std::fs::write(&junk, b"not a jpeg").unwrap();
    let mut bad = paths.clone();
    bad[0] = junk.to_str().unwrap().to_string();
    let mut args = vec!["float-run", "--images"];
    args.extend(bad.iter().map(String::as_str));
    let out = quadbev(&args);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("junk.jpg"));

    // Wrong count.
    let mut args = vec!["float-run", "--images"];
    args.extend(paths[..5].iter().map(String::as_str));
    let out = quadbev(&args);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("5 image files") && err.contains("6 cameras"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn synthetic_scene_run_decodes_every_frame() {
    let out = quadbev(&["float-run", "--scene", "7", "--frames", "2", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON value");
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f["frame"], i);
        check_frame(f);
    }
    // The text form prints a decoded line per frame.
    let out = quadbev(&["float-run", "--scene", "7"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.matches("ms): boxes").count(), 1, "{text}");
}

#[test]
fn scene_command_writes_images_and_ground_truth() {
    let dir = temp_dir("float-run", "scene");
    let out = quadbev(&[
        "scene",
        "--seed",
        "3",
        "--frames",
        "2",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in ["frame000", "frame001"] {
        for suffix in [
            "CAM_FRONT.png",
            "CAM_BACK.png",
            "gt.json",
            "map.npy",
            "occ.npy",
        ] {
            assert!(dir.join(format!("{f}_{suffix}")).is_file(), "{f}_{suffix}");
        }
        let j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join(format!("{f}_gt.json"))).unwrap())
                .unwrap();
        assert!(j["boxes"].is_array() && j["lanes"].is_array());
        assert_eq!(j["occ_classes"].as_array().unwrap().len(), 18);
    }
    std::fs::remove_dir_all(&dir).ok();
}
