//! The INT8 commands of the `quadbev` binary: `demo`, `quantize`, `run`, `validate`, `plan`.
//! JSON is the only thing on stdout when asked for; bad input is a message naming the
//! problem, a non-zero exit and no output file.

mod common;
use common::{names, quadbev, temp_dir};

use std::process::Output;

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON value")
}

fn fails_with(out: &Output, needle: &str) {
    assert!(!out.status.success(), "expected a failure");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "stderr `{err}` lacks `{needle}`");
}

#[test]
fn demo_writes_the_report_the_model_and_the_pictures() {
    let dir = temp_dir("cli8", "demo");
    let out_dir = dir.join("out");
    let out = quadbev(&["demo", "--out", out_dir.to_str().unwrap(), "--frames", "2"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    for want in ["SQNR dB", "lower bound", "Latency per frame", "backbone"] {
        assert!(text.contains(want), "summary lacks `{want}`:\n{text}");
    }
    assert_eq!(
        names(&out_dir),
        [
            "bev_00.png",
            "bev_01.png",
            "cameras_00.png",
            "cameras_01.png",
            "model.qbev",
            "report.json"
        ]
    );
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("report.json")).unwrap()).unwrap();
    for head in ["det", "map", "lane", "occ"] {
        assert!(
            r["heads"][head]["sqnr_db"].as_f64().unwrap() > 15.0,
            "{head}"
        );
        assert!(r["heads"][head]["cosine"].as_f64().unwrap() > 0.9, "{head}");
    }
    assert!(r["heads"]["det"]["f1_0p5m"].is_number());
    assert!(r["heads"]["map"]["miou"].is_number());
    assert!(r["heads"]["occ"]["miou"].is_number());
    assert!(r["heads"]["lane"].get("f_score").is_some());
    let arena = r["arena_bytes"].as_u64().unwrap();
    let lb = r["lower_bound_bytes"].as_u64().unwrap();
    assert!(lb <= arena && arena < r["naive_bytes"].as_u64().unwrap());
    assert!(r["persistent_bytes"].as_u64().unwrap() > 0);
    let img = image::open(out_dir.join("bev_01.png")).unwrap();
    assert!(img.width() > 500 && img.height() > 300);
    // The trained weights by default, scored against the scene's ground truth as well.
    assert!(
        r["weights"].as_str().unwrap().starts_with("trained tiny"),
        "{}",
        r["weights"]
    );
    for side in ["float", "int8"] {
        let g = &r["ground_truth"][side];
        assert!(g["map"]["miou"].as_f64().unwrap() > 0.1, "{side}: {g}");
        assert!(g["det"].get("map").is_some() && g["occ"]["miou"].is_number());
    }
    assert!(text.contains("Against the scene's ground truth"), "{text}");
    // Three panels: ground truth | float | int8, each wider than it is tall at most square.
    assert!(img.width() > 3 * (img.height() / 2), "{}", img.width());
    std::fs::remove_dir_all(&dir).ok();
}

/// The trained weights are the default where the preset has them, a blob records them so
/// that `validate` rebuilds the same float network, and `--weights synthetic` keeps the old
/// synthetic ones.
#[test]
fn trained_weights_are_the_default_and_synthetic_ones_stay_available() {
    let dir = temp_dir("cli8", "weights");
    let meta = |file: &std::path::Path| {
        let bytes = std::fs::read(file).unwrap();
        quadbev_host::int8::sim::HostModel::from_bytes(&bytes)
            .unwrap()
            .meta
    };
    let mut sqnr = Vec::new();
    for (name, extra) in [("trained", None), ("synthetic", Some("synthetic"))] {
        let m = dir.join(format!("{name}.qbev"));
        let ms = m.to_str().unwrap();
        let mut args = vec!["quantize", "--calib-scenes", "1", "--calib-frames", "1"];
        args.extend(["--out", ms]);
        if let Some(w) = extra {
            args.extend(["--weights", w]);
        }
        let out = quadbev(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v = json(&quadbev(&[
            "validate", "--model", ms, "--frames", "1", "--json",
        ]));
        sqnr.push(v["heads"]["det"]["sqnr_db"].as_f64().unwrap());
        let mm = meta(&m);
        match name {
            "trained" => {
                assert_eq!(
                    mm.trained_weights,
                    Some(quadbev_host::trained::TINY.id()),
                    "{}",
                    mm.weights
                );
                assert_eq!(mm.weights_seed, None);
            }
            _ => {
                assert_eq!(mm.trained_weights, None);
                assert_eq!(mm.weights_seed, Some(0));
            }
        }
    }
    // validate rebuilt each blob's own float network (INT8 of one set of weights against the
    // float network of the other agrees with nothing: about 0 dB).
    assert!(sqnr.iter().all(|&db| db > 25.0), "{sqnr:?}");
    let bad = dir.join("bad.qbev");
    let bs = bad.to_str().unwrap();
    fails_with(
        &quadbev(&[
            "quantize",
            "--weights",
            "trained",
            "--seed",
            "1",
            "--out",
            bs,
        ]),
        "--seed applies to synthetic weights only",
    );
    fails_with(
        &quadbev(&[
            "quantize",
            "--preset",
            "paper",
            "--weights",
            "trained",
            "--out",
            bs,
        ]),
        "no trained weights",
    );
    assert!(!bad.exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn quantize_run_validate_and_plan_one_model() {
    let dir = temp_dir("cli8", "model");
    let m = dir.join("m.qbev");
    let c = dir.join("arena.rs");
    let ms = m.to_str().unwrap();
    let out = quadbev(&[
        "quantize",
        "--calib-scenes",
        "1",
        "--calib-frames",
        "2",
        "--out",
        ms,
        "--constants",
        c.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let consts = std::fs::read_to_string(&c).unwrap();
    let run = json(&quadbev(&[
        "run",
        "--model",
        ms,
        "--frames",
        "2",
        "--heads",
        "round-robin",
        "--json",
    ]));
    let arena = run["arena_bytes"].as_u64().unwrap();
    assert!(consts.contains(&format!("QUADBEV_ARENA_BYTES: usize = {arena};")));
    let frames = run["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2);
    assert_eq!(frames[0]["heads"], "det+map");
    assert_eq!(frames[1]["heads"], "det+lane");
    assert!(frames[0]["stage_seconds"].as_array().unwrap().len() > 5);
    // Map did not run in frame 1: its latest result is frame 0's, not the reused arena bytes.
    assert_eq!(frames[1]["result_frames"]["map"], 0);
    assert_eq!(frames[1]["result_frames"]["det"], 1);
    assert!(frames[0]["result_frames"]["lane"].is_null());
    assert_eq!(frames[1]["map_cells"], frames[0]["map_cells"]);
    assert_eq!(frames[0]["lanes"], 0);
    // The closing latency summary: over both frames, each frame's run plus its decode.
    let lat = &run["latency_seconds"];
    assert_eq!(
        (lat["frames"].as_u64(), run["heads"].as_str()),
        (Some(2), Some("round-robin"))
    );
    let per: Vec<f64> = frames
        .iter()
        .map(|f| f["seconds"].as_f64().unwrap() + f["decode_seconds"].as_f64().unwrap())
        .collect();
    let f = |k: &str| lat[k].as_f64().unwrap();
    assert!((f("max") - per[0].max(per[1])).abs() < 1e-9);
    assert!((f("fps") - 2.0 / (per[0] + per[1])).abs() < 1e-6 * f("fps"));

    let v = json(&quadbev(&[
        "validate", "--model", ms, "--frames", "1", "--json",
    ]));
    for head in ["det", "map", "lane", "occ"] {
        assert!(v["heads"][head]["sqnr_db"].is_number(), "{head}");
        assert!(v["heads"][head]["cosine"].is_number(), "{head}");
    }
    let p = json(&quadbev(&["plan", "--model", ms, "--json"]));
    assert_eq!(p["arena_bytes"].as_u64().unwrap(), arena);
    for k in ["lower_bound_bytes", "naive_bytes", "persistent_bytes"] {
        assert!(p[k].as_u64().unwrap() > 0, "{k}");
    }
    let pp = json(&quadbev(&["plan", "--preset", "tiny", "--json"]));
    assert_eq!(pp["arena_bytes"], p["arena_bytes"]);
    // Without --schedule: the batched plan, and the streamed one beside it (smaller).
    assert_eq!(pp["schedule"], "batched");
    assert_eq!(pp["streamed"]["schedule"], "streamed");
    assert!(pp["streamed"]["arena_bytes"].as_u64().unwrap() < arena);
    // The peak's raw live bytes: positive and at most the bound (which rounds up to the
    // alignment).
    let peak = pp["peak"]["live_bytes"].as_u64().unwrap();
    assert!(peak > 0 && peak <= pp["lower_bound_bytes"].as_u64().unwrap());
    // inspect: the same arena; every op with its kind, named parameters, in/outputs and a
    // kernel; tensors with placements inside the arena; the twelve head outputs.
    let i = json(&quadbev(&["inspect", "--model", ms, "--json"]));
    assert_eq!(i["arena_bytes"].as_u64().unwrap(), arena);
    assert!(i["scratch_bytes"].as_u64().unwrap() > 0);
    let ops = i["ops"].as_array().unwrap();
    assert!(ops.len() > 100, "{} ops", ops.len());
    for (k, op) in ops.iter().enumerate() {
        assert_eq!(op["index"].as_u64().unwrap() as usize, k);
        assert!(op["kind"].is_string() && op["kernel"].is_string(), "{op}");
        assert!(op["params"].is_object() && op["inputs"].is_array(), "{op}");
        assert_eq!(op["outputs"].as_array().unwrap().len(), 1);
    }
    let conv = ops.iter().find(|o| o["kind"] == "conv2d").unwrap();
    assert!(conv["params"]["kernel"].is_array() && conv["params"]["groups"].is_number());
    for t in i["tensors"].as_array().unwrap() {
        let end = t["offset"].as_u64().unwrap() + t["bytes"].as_u64().unwrap();
        assert!(end <= arena, "{t}");
    }
    let heads = i["heads"].as_array().unwrap();
    assert_eq!(heads.len(), 12);
    assert_eq!(heads[0]["name"], "det.heatmap");
    // Roles and decoder settings come from the blob's Heads section.
    for h in heads {
        assert_eq!(h["role"], h["name"], "{h}");
    }
    assert_eq!(heads[11]["head"], "occ");
    assert!(!i["decoders"]["det"]["groups"]
        .as_array()
        .unwrap()
        .is_empty());
    assert!(i["decoders"]["occ"]["height_bins"].as_u64().unwrap() > 0);
    let text = String::from_utf8_lossy(&quadbev(&["inspect", "--model", ms]).stdout).to_string();
    for want in [
        "sections:",
        "conv2d",
        "bev_pool",
        "lifetime",
        "heads (",
        "decoders (",
    ] {
        assert!(text.contains(want), "inspect table lacks `{want}`");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `--occ-classes` (the occupancy head's output is class indices) with `--images-in-place`
/// (the camera images read from the caller's buffers): `run`, `validate`, `plan --model`
/// (which rebuilds the same plan from the blob's options) and `inspect` take the model,
/// validation compares occupancy by voxels only (no SQNR of nothing), and the streamed plan
/// is smaller than without them.
#[test]
fn fused_occupancy_classifier_through_every_command() {
    let dir = temp_dir("cli8", "occ-classes");
    let m = dir.join("m.qbev");
    let ms = m.to_str().unwrap();
    let out = quadbev(&[
        "quantize",
        "--calib-scenes",
        "1",
        "--calib-frames",
        "1",
        "--schedule",
        "streamed",
        "--occ-classes",
        "--images-in-place",
        "--out",
        ms,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = json(&quadbev(&["run", "--model", ms, "--frames", "1", "--json"]));
    let arena = run["arena_bytes"].as_u64().unwrap();
    assert!(
        run["frames"][0]["occupied_voxels"].as_u64().is_some(),
        "{run}"
    );
    let v = json(&quadbev(&[
        "validate", "--model", ms, "--frames", "1", "--json",
    ]));
    assert!(
        v["heads"]["occ"]["sqnr_db"].is_null(),
        "{}",
        v["heads"]["occ"]
    );
    assert!(v["heads"]["occ"]["miou"].is_number());
    assert!(v["heads"]["occ"]["outputs"].as_object().unwrap().is_empty());
    assert!(v["min_output_sqnr_db"].is_number());
    let p = json(&quadbev(&["plan", "--model", ms, "--json"]));
    assert_eq!(p["arena_bytes"].as_u64().unwrap(), arena);
    assert_eq!(p["occ_classes"], true);
    // The images are read in place already: the report's "images in place" arena is its own.
    assert_eq!(p["images_in_place_arena_bytes"].as_u64().unwrap(), arena);
    assert_eq!(p["schedule"], "streamed");
    let plain = json(&quadbev(&[
        "plan",
        "--preset",
        "tiny",
        "--schedule",
        "streamed",
        "--json",
    ]));
    assert_eq!(plain["occ_classes"], false);
    // For the plain streamed plan, what reading the images in place would give: less (its
    // extractor's peak holds the images not yet consumed), and no more than this model's.
    let plain_arena = plain["arena_bytes"].as_u64().unwrap();
    let would = plain["images_in_place_arena_bytes"].as_u64().unwrap();
    assert!(
        would < plain_arena && arena < plain_arena,
        "{would} {arena} {plain_arena}"
    );
    assert!(
        p["lower_bound_bytes"].as_u64().unwrap() < plain["lower_bound_bytes"].as_u64().unwrap()
    );
    let i = json(&quadbev(&["inspect", "--model", ms, "--json"]));
    let heads = i["heads"].as_array().unwrap();
    assert_eq!(heads[11]["name"], "occ.classes");
    assert_eq!(heads[11]["role"], "occ.classes");
    let ops = i["ops"].as_array().unwrap();
    assert_eq!(ops.iter().filter(|o| o["kind"] == "conv_argmax").count(), 1);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_input_is_a_clear_error_and_writes_nothing() {
    let dir = temp_dir("cli8", "bad");
    let m = dir.join("m.qbev");
    let ms = m.to_str().unwrap();
    // Before any model exists.
    fails_with(&quadbev(&["run", "--model", ms]), "m.qbev");
    fails_with(&quadbev(&["inspect", "--model", ms]), "m.qbev");
    fails_with(
        &quadbev(&["quantize", "--method", "best", "--out", ms]),
        "minmax",
    );
    let nested = dir.join("no/such/dir/m.qbev");
    fails_with(
        &quadbev(&[
            "quantize",
            "--calib-scenes",
            "1",
            "--calib-frames",
            "1",
            "--out",
            nested.to_str().unwrap(),
        ]),
        "no/such/dir",
    );
    assert!(names(&dir).is_empty(), "nothing written: {:?}", names(&dir));

    let ok = quadbev(&[
        "quantize",
        "--calib-scenes",
        "1",
        "--calib-frames",
        "1",
        "--out",
        ms,
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    fails_with(
        &quadbev(&["run", "--model", ms, "--preset", "paper"]),
        "built for network `tiny`, not `paper`",
    );
    fails_with(
        &quadbev(&["run", "--model", ms, "--arena-bytes", "1000"]),
        "needs an arena of",
    );
    fails_with(
        &quadbev(&["run", "--model", ms, "--heads", "radar"]),
        "radar",
    );
    // A truncated and a corrupted blob.
    let bytes = std::fs::read(&m).unwrap();
    let bad = dir.join("bad.qbev");
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    fails_with(
        &quadbev(&["run", "--model", bad.to_str().unwrap()]),
        "bad.qbev",
    );
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 3] ^= 1;
    std::fs::write(&bad, &flipped).unwrap();
    fails_with(
        &quadbev(&["run", "--model", bad.to_str().unwrap()]),
        "bad.qbev",
    );
    fails_with(
        &quadbev(&["inspect", "--model", bad.to_str().unwrap()]),
        "checksum mismatch",
    );
    // Camera images of the wrong size.
    let png = dir.join("cam.png");
    image::RgbImage::new(10, 10).save(&png).unwrap();
    let p = png.to_str().unwrap();
    fails_with(
        &quadbev(&["run", "--model", ms, "--images", p, p, p, p, p, p]),
        "cam.png",
    );
    fails_with(
        &quadbev(&["run", "--model", ms, "--images", p, p]),
        "6 per frame",
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `--constants FILE.h` writes the C header of the blob's constants (for the C API): the
/// blob's arena, the `tiny` interface's warp configuration, and it compiles with the C API's
/// `quadbev.h` (gcc, C99, `-Wall -Wextra -Werror -pedantic`).
#[test]
fn quantize_writes_c_constants_for_a_dot_h_file() {
    let dir = temp_dir("cli8", "consts-c");
    let m = dir.join("m.qbev");
    let h = dir.join("model.h");
    let out = quadbev(&[
        "quantize",
        "--calib-scenes",
        "1",
        "--calib-frames",
        "2",
        "--out",
        m.to_str().unwrap(),
        "--constants",
        h.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&h).unwrap();
    let p = json(&quadbev(&[
        "plan",
        "--model",
        m.to_str().unwrap(),
        "--json",
    ]));
    let arena = p["arena_bytes"].as_u64().unwrap();
    for want in [
        format!("#define QUADBEV_ARENA_BYTES {arena}u"),
        "#define QUADBEV_INPUTS 4u".into(),
        "#define QUADBEV_WARP_FIRST_INPUT 1u".into(),
        "#define QUADBEV_HISTORY 3u".into(),
        "#define QUADBEV_MODEL_STORAGE_BYTES QB_MODEL_STORAGE_BYTES(QUADBEV_TENSORS)".into(),
    ] {
        assert!(text.contains(&want), "no `{want}` in\n{text}");
    }
    let c = dir.join("use.c");
    std::fs::write(
        &c,
        "#include \"quadbev.h\"\n#include \"model.h\"\n\
         static unsigned char arena[QUADBEV_ARENA_BYTES];\n\
         static unsigned char state[QUADBEV_ENGINE_STATE_BYTES];\n\
         size_t use(void);\nsize_t use(void) { return sizeof arena + sizeof state + \
         (size_t)(QUADBEV_WARP_CELL > 0.0f) + QUADBEV_MODEL_STORAGE_BYTES; }\n",
    )
    .unwrap();
    let include = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("quadbev-capi")
        .join("include");
    let o = std::process::Command::new("gcc")
        .args([
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
            "-c",
            "-I",
        ])
        .arg(&include)
        .arg("-I")
        .arg(&dir)
        .arg(&c)
        .arg("-o")
        .arg(dir.join("use.o"))
        .output()
        .expect("run gcc");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_dir_all(&dir).ok();
}

/// `eval` scores float and INT8 against ground truth: every documented JSON key, the same
/// numbers from a written blob as from the preset built in place (same recipe, same bytes),
/// and bad scene ranges refused.
#[test]
fn eval_scores_float_and_int8_against_ground_truth() {
    let dir = temp_dir("cli8", "eval");
    let m = dir.join("m.qbev");
    let ms = m.to_str().unwrap();
    let args = ["--calib-scenes", "1", "--calib-frames", "2"];
    let mut q = vec!["quantize", "--out", ms];
    q.extend(args);
    let out = quadbev(&q);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let scenes = ["--scenes", "30000..30002", "--frames", "2", "--json"];
    let mut e = vec!["eval", "--model", ms];
    e.extend(scenes);
    let from_blob = json(&quadbev(&e));
    let mut e = vec!["eval", "--preset", "tiny"];
    e.extend(args);
    e.extend(scenes);
    let built = json(&quadbev(&e));
    for side in ["float", "int8"] {
        for key in ["det.map", "det.nds", "map.miou", "lane.f_score", "occ.miou"] {
            let (task, metric) = key.split_once('.').unwrap();
            let v = &from_blob[side][task][metric];
            assert!(v.is_number() || v.is_null(), "{side}.{key}: {v}");
            assert_eq!(*v, built[side][task][metric], "{side}.{key}");
            assert!(
                from_blob["difference"][key].is_number() || v.is_null(),
                "{key}"
            );
        }
        let classes = from_blob[side]["det"]["classes"].as_array().unwrap();
        assert_eq!(classes.len(), 10);
        assert_eq!(classes[0]["class"], "car");
        assert!(classes[0]["gt"].as_u64().unwrap() > 0, "cars in two scenes");
        assert_eq!(
            from_blob[side]["map"]["layers"].as_array().unwrap().len(),
            6
        );
        assert_eq!(
            from_blob[side]["occ"]["classes"].as_array().unwrap().len(),
            18
        );
    }
    assert_eq!(from_blob["scenes"]["count"], 2);
    assert!(from_blob["sqnr_db"]["heads"]["det"].is_number());
    // The same ground truth and detections on both sides' counts.
    assert_eq!(
        from_blob["float"]["det"]["classes"][0]["gt"],
        from_blob["int8"]["det"]["classes"][0]["gt"]
    );
    fails_with(&quadbev(&["eval", "--scenes", "9..3"]), "empty");
    fails_with(&quadbev(&["eval", "--scenes", "0..20000"]), "scenes");
    fails_with(&quadbev(&["eval", "--frames", "0"]), "frame");
    std::fs::remove_dir_all(&dir).ok();
}
