//! The training side against the engine's float reference (issue 11): the PyTorch network of
//! `train/` (batch norms, random weights and running statistics, eval mode) runs a 3-frame
//! sequence with ego motion (`train/quadbev_train/equivalence.py`); its folded weights are
//! loaded by the Rust float executor, which runs the same images and poses (its own history and
//! warp grids) and must give every output within a relative error of 1e-4
//! (max |torch - rust| / max |rust| per output tensor and frame). Then the training smoke test:
//! a few dozen steps on two scenes written by `quadbev dataset`, the loss must fall.
//!
//! Both need the PyTorch venv (`bash tools/setup-torch-venv.sh`, about 5 GB), so they are
//! ignored by default; `.ci/run` installs it and runs them in its release `--ignored` step.
//! `QUADBEV_TORCH_PYTHON` overrides the venv's Python.

use std::path::{Path, PathBuf};
use std::process::Command;

use quadbev_host::bev::EgoPose;
use quadbev_host::float::exec::pool_tables;
use quadbev_host::float::{Executor, Sequence};
use quadbev_host::graph::{build, NetConfig};
use quadbev_host::npy::from_npy;
use quadbev_host::rig::Rig;
use quadbev_host::weights::Weights;

const TOLERANCE: f64 = 1e-4;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn torch_python() -> PathBuf {
    match std::env::var_os("QUADBEV_TORCH_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => root().join(".venv-torch/bin/python"),
    }
}

fn run_python(args: &[&str], what: &str) -> String {
    let py = torch_python();
    assert!(
        py.exists(),
        "no Python at {} (QUADBEV_TORCH_PYTHON or .venv-torch): run tools/setup-torch-venv.sh",
        py.display()
    );
    let out = Command::new(&py)
        .args(args)
        .current_dir(root().join("train"))
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .unwrap();
    let (so, se) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{what} failed:\n{so}\n{se}");
    format!("{so}{se}")
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("quadbev-torch-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn read_f32(p: &Path) -> Vec<f32> {
    from_npy(&std::fs::read(p).unwrap()).unwrap()
}

/// The tiny network, its rig and pool tables, and its reference ONNX in `dir` (the trainer
/// reads the pool tables and grids from it; its weights are not used).
struct Tiny {
    cfg: NetConfig,
    g: quadbev_host::graph::Graph,
    t: quadbev_host::bev::PoolTables,
    rig: Rig,
    reference: PathBuf,
}

fn tiny(dir: &Path) -> Tiny {
    let cfg = NetConfig::tiny();
    let g = build(&cfg).unwrap();
    let rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
    let t = pool_tables(&cfg, &rig).unwrap();
    let reference = dir.join("ref.onnx");
    quadbev_host::onnx::export_to_file(&reference, &g, &Weights::synthetic(&g, 0), &t).unwrap();
    Tiny {
        cfg,
        g,
        t,
        rig,
        reference,
    }
}

/// A `quadbev dataset` directory at `data`: the first `train` training seeds, `frames` frames
/// each, and its `dataset.json`; returns the splits.
fn write_dataset(
    data: &Path,
    cfg: &NetConfig,
    rig: &Rig,
    train: u64,
    frames: usize,
) -> Vec<quadbev_host::scene::dataset::SplitScenes> {
    use quadbev_host::scene::dataset::{dataset_json, first_seeds, write_scene};
    let splits = first_seeds(train, 0, 0).unwrap();
    for s in &splits {
        for seed in s.seeds.clone() {
            write_scene(
                &data.join(s.name).join(seed.to_string()),
                cfg,
                rig,
                seed,
                frames,
            )
            .unwrap();
        }
    }
    let meta = dataset_json(cfg, rig, frames, &splits).unwrap();
    std::fs::write(data.join("dataset.json"), meta.to_string()).unwrap();
    splits
}

/// `python -m quadbev_train.train` on `data` with the `joint` recipe, `steps` steps of batch
/// 2, into `out`, plus `more` arguments.
fn train_joint(data: &Path, reference: &Path, out: &Path, steps: usize, more: &[&str], what: &str) {
    let steps = steps.to_string();
    let mut args = vec![
        "-m",
        "quadbev_train.train",
        "--data",
        data.to_str().unwrap(),
        "--reference",
        reference.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--recipe",
        "joint",
        "--steps",
        &steps,
        "--batch",
        "2",
    ];
    args.extend_from_slice(more);
    run_python(&args, what);
}

#[test]
#[ignore = "needs the PyTorch venv: tools/setup-torch-venv.sh"]
fn the_trainable_torch_network_is_the_float_reference() {
    let dir = temp("equivalence");
    let Tiny {
        cfg,
        g,
        t,
        reference,
        ..
    } = tiny(&dir);
    let cfg_json = dir.join("config.json");
    std::fs::write(&cfg_json, serde_json::to_vec(&cfg).unwrap()).unwrap();
    let out = dir.join("torch");
    run_python(
        &[
            "-m",
            "quadbev_train.equivalence",
            "--config",
            cfg_json.to_str().unwrap(),
            "--reference",
            reference.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--frames",
            "3",
        ],
        "the PyTorch side",
    );
    let w = Weights::load_safetensors(&out.join("weights.safetensors"), &g).unwrap();
    let ex = Executor::new(&g, &w, &t).unwrap();
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    let frames = manifest["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3);
    let mut seq = Sequence::new();
    let mut worst = (0.0f64, String::new());
    for (f, fr) in frames.iter().enumerate() {
        let p = &fr["pose"];
        let pose = EgoPose {
            x: p["x"].as_f64().unwrap() as f32,
            y: p["y"].as_f64().unwrap() as f32,
            yaw: p["yaw"].as_f64().unwrap() as f32,
        };
        let images = read_f32(&out.join(fr["images"].as_str().unwrap()));
        let res = seq.step(&ex, images, pose).unwrap();
        let outs = fr["outputs"].as_object().unwrap();
        assert_eq!(outs.len(), g.outputs.len(), "every output compared");
        for (name, file) in outs {
            let torch = read_f32(&out.join(file.as_str().unwrap()));
            let rust = &res.values[name];
            assert_eq!(torch.len(), rust.len(), "{name}");
            let scale = rust.iter().fold(0f64, |m, v| m.max(f64::from(v.abs())));
            let err = torch
                .iter()
                .zip(rust)
                .fold(0f64, |m, (a, b)| m.max(f64::from((a - b).abs())));
            let rel = err / scale.max(1e-30);
            if rel > worst.0 {
                worst = (rel, format!("frame {f} {name}"));
            }
            assert!(
                rel <= TOLERANCE,
                "frame {f} {name}: relative error {rel:.3e}"
            );
        }
    }
    println!(
        "PyTorch (batch norms folded by the trainer) vs Rust float reference, 3 frames: max relative error {:.3e} ({})",
        worst.0, worst.1
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// The training package's own unit tests (targets and losses: `train/tests/`).
#[test]
#[ignore = "needs the PyTorch venv: tools/setup-torch-venv.sh"]
fn the_training_package_passes_its_unit_tests() {
    let log = run_python(
        &["-m", "unittest", "discover", "-s", "tests", "-v"],
        "train/tests",
    );
    assert!(
        log.lines()
            .any(|l| l.starts_with("Ran ") && !l.starts_with("Ran 0 ")),
        "no test ran:\n{log}"
    );
}

/// A few dozen steps on two scenes of `quadbev dataset` (the `joint` recipe): the loss falls,
/// and the exported weights load into the Rust float network and give finite outputs.
#[test]
#[ignore = "needs the PyTorch venv: tools/setup-torch-venv.sh"]
fn a_training_smoke_run_lowers_the_loss_and_exports_weights_the_engine_loads() {
    let dir = temp("smoke");
    let Tiny {
        cfg,
        g,
        t,
        rig,
        reference,
    } = tiny(&dir);
    let data = dir.join("data");
    write_dataset(&data, &cfg, &rig, 2, 2);
    let out = dir.join("run");
    train_joint(
        &data,
        &reference,
        &out,
        40,
        &["--lr-scale", "10", "--print-every", "10"],
        "the training smoke run",
    );
    let log = std::fs::read_to_string(out.join("log.jsonl")).unwrap();
    let totals: Vec<f64> = log
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["total"].as_f64().unwrap()
        })
        .collect();
    assert_eq!(totals.len(), 40);
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let (first, last) = (mean(&totals[..8]), mean(&totals[32..]));
    println!("training smoke: mean loss of steps 1-8 {first:.3}, of steps 33-40 {last:.3}");
    assert!(
        last < 0.8 * first,
        "the loss did not fall: {first:.3} -> {last:.3}"
    );
    let w = Weights::load_safetensors(&out.join("weights.safetensors"), &g).unwrap();
    let ex = Executor::new(&g, &w, &t).unwrap();
    let mut seq = Sequence::new();
    let images = quadbev_host::float::exec::test_images(&cfg, 0);
    let res = seq.step(&ex, images, EgoPose::default()).unwrap();
    for (name, v) in &res.values {
        assert!(v.iter().all(|x| x.is_finite()), "{name} not finite");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The trainer's image augmentation (`train/quadbev_train/image_aug.py`) against the engine's
/// geometry. For jittered rigs (`python -m quadbev_train.image_aug`), the scene the renderer
/// draws through each rig (what a camera with that resize and crop sees) must be, up to
/// resampling, the trainer's resampling of the dataset's image to that rig: closer to it than
/// the dataset image itself, in colour and in depth. Then a few training steps through the
/// variants (their pool tables exported as `quadbev export-onnx --rig` writes them) run.
#[test]
#[ignore = "needs the PyTorch venv: tools/setup-torch-venv.sh"]
fn image_augmentation_resamples_images_as_the_rig_renders_them_and_trains() {
    use quadbev_host::scene::dataset::write_scene;
    let dir = temp("image-aug");
    let Tiny {
        cfg,
        g,
        rig,
        reference,
        ..
    } = tiny(&dir);
    let (data, aug, direct) = (dir.join("data"), dir.join("aug"), dir.join("direct"));
    let seed = write_dataset(&data, &cfg, &rig, 1, 2)[0].seeds.start;
    let variants = 4;
    run_python(
        &[
            "-m",
            "quadbev_train.image_aug",
            "--data",
            data.to_str().unwrap(),
            "--variants",
            &variants.to_string(),
            "--seed",
            "7",
            "--out",
            aug.to_str().unwrap(),
        ],
        "writing the jittered rigs",
    );
    let w = Weights::synthetic(&g, 0);
    for v in 1..=variants {
        let r = Rig::from_file(&aug.join(format!("rig_{v}.json"))).unwrap();
        r.check_for(&cfg).unwrap();
        assert_ne!(r.transform, rig.transform, "variant {v} is not jittered");
        let t = pool_tables(&cfg, &r).unwrap();
        quadbev_host::onnx::export_to_file(&aug.join(format!("ref_{v}.onnx")), &g, &w, &t).unwrap();
        write_scene(&direct.join(v.to_string()), &cfg, &r, seed, 1).unwrap();
    }
    let script = r#"
import json, sys
import numpy as np, torch
from quadbev_train.image_aug import Variants, warp
data, aug, direct, reference, seed, n = sys.argv[1:7]
rig = json.load(open(f"{data}/dataset.json"))["rig"]
var = Variants.load(aug, rig, reference)
assert len(var) == int(n) + 1, len(var)
img = np.load(f"{data}/train/{seed}/images.npy")[0].astype(np.float32)
dep = np.load(f"{data}/train/{seed}/depth.npy")[0]
out = []
for v in range(1, len(var)):
    want = np.load(f"{direct}/{v}/images.npy")[0].astype(np.float32)
    want_d = np.load(f"{direct}/{v}/depth.npy")[0]
    got = var.images(torch.from_numpy(img), v).numpy()
    got_d = var.depth(dep, v)
    b = (slice(None), slice(None), slice(2, -2), slice(2, -2))
    close = lambda a, w: float(np.mean(np.abs(a - w) <= 0.1 * np.maximum(w, 1.0)))
    # The same resampling moved by one stored pixel each way must be further from the render.
    shifted = []
    for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        th = var.thetas[v].clone()
        th[0, 2] += 2.0 * dx / img.shape[3]
        th[1, 2] += 2.0 * dy / img.shape[2]
        shifted.append(float(np.abs(warp(torch.from_numpy(img), th, "bilinear").numpy() - want)[b].mean()))
    out.append({"warped": float(np.abs(got - want)[b].mean()), "as_stored": float(np.abs(img - want)[b].mean()),
                "shifted": min(shifted),
                "depth_warped": close(got_d, want_d), "depth_as_stored": close(dep, want_d),
                "tables": int(var.tables[v][0].shape[0])})
print(json.dumps(out))
"#;
    let printed = run_python(
        &[
            "-c",
            script,
            data.to_str().unwrap(),
            aug.to_str().unwrap(),
            direct.to_str().unwrap(),
            reference.to_str().unwrap(),
            &seed.to_string(),
            &variants.to_string(),
        ],
        "comparing resampled and rendered images",
    );
    let line = printed.lines().find(|l| l.starts_with('[')).unwrap();
    let rows: Vec<serde_json::Value> = serde_json::from_str(line).unwrap();
    let f = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap();
    let (mut warped, mut stored) = (0.0, 0.0);
    for (v, r) in rows.iter().enumerate() {
        println!(
            "variant {}: mean |resampled - rendered| {:.2} (stored image {:.2}, resampled one pixel off {:.2}), depth within 10 % on {:.3} of pixels (stored {:.3}), {} pool points",
            v + 1,
            f(r, "warped"),
            f(r, "as_stored"),
            f(r, "shifted"),
            f(r, "depth_warped"),
            f(r, "depth_as_stored"),
            r["tables"]
        );
        assert!(
            f(r, "warped") <= f(r, "as_stored") + 0.5,
            "variant {}: resampling moves the image away from the render",
            v + 1
        );
        assert!(f(r, "depth_warped") >= f(r, "depth_as_stored"));
        assert!(
            f(r, "warped") < f(r, "shifted"),
            "variant {}: a resampling one pixel off is closer to the render ({:.2} < {:.2})",
            v + 1,
            f(r, "shifted"),
            f(r, "warped")
        );
        warped += f(r, "warped");
        stored += f(r, "as_stored");
    }
    assert!(
        warped < 0.6 * stored,
        "resampled images are not the rendered ones: {warped:.2} against {stored:.2} unresampled"
    );
    train_joint(
        &data,
        &reference,
        &dir.join("run"),
        4,
        &["--image-aug", aug.to_str().unwrap(), "--threads", "1"],
        "training through the variants",
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run/summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["image_aug"].as_array().unwrap().len(), variants + 1);
    std::fs::remove_dir_all(&dir).ok();
}
