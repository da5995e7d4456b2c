//! The independent check of the float reference: export `tiny` to ONNX, run it with
//! onnxruntime (tools/onnx_check.py, in the venv made by tools/setup-venv.sh) over a 4-frame
//! sequence with ego motion, and compare every output with the Rust executor. Likewise every
//! imported model: each committed `torch.onnx.export` fixture (tools/torch/MODEL_CARD.md) is
//! run by onnxruntime from its own file and compared with the executor on its imported graph.
//!
//! Error norm per output tensor: max |ort - rust| / max |rust| (relative infinity norm),
//! required <= 1e-4. The history inputs of onnxruntime come from its own `bev_curr` outputs.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;

use quadbev_host::bev::EgoPose;
use quadbev_host::float::exec::{pool_tables, test_images};
use quadbev_host::float::{Executor, Sequence};
use quadbev_host::graph::{build, NetConfig};
use quadbev_host::npy::to_npy;
use quadbev_host::rig::Rig;
use quadbev_host::weights::Weights;

const TOLERANCE: f64 = 1e-4;

fn python() -> PathBuf {
    match std::env::var_os("QUADBEV_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"),
    }
}

#[test]
fn tiny_onnx_matches_the_float_reference_over_a_sequence() {
    check(NetConfig::tiny(), 4);
}

/// The same check at the paper size (`cargo test --release --test onnx_reference -- --ignored`).
#[test]
#[ignore = "paper preset: minutes and ~3 GB"]
fn paper_onnx_matches_the_float_reference() {
    check(NetConfig::paper(), 2);
}

#[test]
fn imported_torch_fixtures_match_onnxruntime_on_their_own_files() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    for (file, cfg) in [
        ("tiny_torch.onnx", NetConfig::tiny()),
        (
            "other_torch.onnx",
            NetConfig::from_file(&root.join("tools/torch/configs/other.toml"), Some("tiny"))
                .and_then(|c| c.with_heads_file(&root.join("tools/torch/configs/other_heads.toml")))
                .unwrap(),
        ),
    ] {
        let path = root.join("quadbev-host/tests/fixtures/onnx").join(file);
        let imp = quadbev_host::onnx::import::import_file(&path, &cfg).unwrap();
        check_model(&imp.graph, &imp.weights, &imp.tables, Some(&path), 3);
    }
}

fn check(cfg: NetConfig, n_frames: usize) {
    let g = build(&cfg).unwrap();
    let w = Weights::synthetic(&g, 3);
    let rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
    let t = pool_tables(&cfg, &rig).unwrap();
    check_model(&g, &w, &t, None, n_frames);
}

/// Runs `g` over `n_frames` and onnxruntime on `onnx` (default: the export of `g`) on the same
/// inputs, and compares every output.
fn check_model(
    g: &quadbev_host::graph::Graph,
    w: &Weights,
    t: &quadbev_host::bev::PoolTables,
    onnx: Option<&std::path::Path>,
    n_frames: usize,
) {
    let py = python();
    assert!(
        py.exists(),
        "no Python at {} (QUADBEV_PYTHON or .venv): run tools/setup-venv.sh to create the venv with onnxruntime",
        py.display()
    );
    let cfg = g.config.clone();
    let ex = Executor::new(g, w, t).unwrap();

    let label = onnx.and_then(|p| p.file_stem()).map_or_else(
        || format!("{}-export", cfg.name),
        |s| s.to_string_lossy().into_owned(),
    );
    let dir =
        std::env::temp_dir().join(format!("quadbev-onnx-check-{label}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let model = match onnx {
        Some(p) => p.to_path_buf(),
        None => {
            let p = dir.join("model.onnx");
            quadbev_host::onnx::export_to_file(&p, g, w, t).unwrap();
            p
        }
    };

    let shape = |name: &str| g.tensors[g.tensor_id(name).unwrap()].shape.clone();
    // The file's names: those of the config's heads interface where it gives them.
    let to_onnx = cfg.heads.onnx_names();
    let onnx_name = |n: &str| to_onnx.get(n).map_or(n, String::as_str).to_string();
    let mut seq = Sequence::new();
    let mut frames = Vec::new();
    for f in 0..n_frames {
        // Forward 1.7 m and a 4-degree turn per frame: whole-cell shifts are not the only case.
        let pose = EgoPose {
            x: 1.7 * f as f32,
            y: 0.3 * f as f32,
            yaw: 0.07 * f as f32,
        };
        let images = test_images(&cfg, f);
        let inputs = seq.inputs(g, images.clone(), &pose);
        let out = seq.step(&ex, images, pose).unwrap();
        let mut in_files = BTreeMap::new();
        let mut history = BTreeMap::new();
        for (name, data) in &inputs {
            let k: Option<usize> = name.strip_prefix("prev_bev.").map(|k| k.parse().unwrap());
            match k {
                Some(k) if k <= f => {
                    history.insert(onnx_name(name), serde_json::json!(f - k));
                }
                _ => {
                    let file = format!("f{f}_in_{name}.npy");
                    std::fs::write(dir.join(&file), to_npy(&shape(name), data)).unwrap();
                    in_files.insert(onnx_name(name), serde_json::json!(file));
                }
            }
        }
        let mut out_files = BTreeMap::new();
        for (name, data) in &out.values {
            let file = format!("f{f}_out_{name}.npy");
            std::fs::write(dir.join(&file), to_npy(&shape(name), data)).unwrap();
            out_files.insert(onnx_name(name), serde_json::json!(file));
        }
        assert_eq!(out_files.len(), g.outputs.len());
        frames.push(
            serde_json::json!({"inputs": in_files, "outputs": out_files, "history": history}),
        );
    }
    let manifest = serde_json::json!({"model": model, "tolerance": TOLERANCE, "frames": frames,
        "history_output": onnx_name("bev_curr")});
    std::fs::write(dir.join("manifest.json"), manifest.to_string()).unwrap();

    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tools/onnx_check.py");
    let res = Command::new(&py)
        .arg(&script)
        .arg(dir.join("manifest.json"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&res.stdout);
    let stderr = String::from_utf8_lossy(&res.stderr);
    let report: serde_json::Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("onnx_check.py gave no report ({e}); stderr:\n{stderr}"));
    let max = report["max_rel_err"].as_f64().unwrap();
    println!(
        "{label}: onnxruntime vs Rust float reference, {n_frames} frames, every output: max relative error {max:.3e}"
    );
    assert!(
        res.status.success() && report["ok"] == true,
        "ONNX check failed: {stdout}\n{stderr}"
    );
    assert!(max <= TOLERANCE, "max relative error {max}");
    // Every output of every frame was compared (a report that checked nothing cannot pass).
    for fr in report["frames"].as_array().unwrap() {
        assert_eq!(fr["rel_err"].as_object().unwrap().len(), g.outputs.len());
    }
    std::fs::remove_dir_all(&dir).ok();
}
