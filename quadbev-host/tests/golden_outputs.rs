//! The INT8 outputs must not change when the engine's code is reorganised: this test digests
//! (FNV-1a 64, `quadbev_core::digest::digest_i8`) every head output of every frame of the
//! built-in models, on the dispatch and the reference kernels, and compares the digests with
//! `golden/int8_outputs.json`.
//!
//! The golden file was written by this test on the commit that introduced it (before the
//! op-definition / heads-section / kernel-table refactor), with
//! `QUADBEV_WRITE_GOLDEN=1 cargo test --release -p quadbev-host --test golden_outputs -- --include-ignored`.
//! Rewrite it only for a change that is meant to change outputs, and say so in the commit.
//!
//! Every model also runs at two threads (`HostModel::set_threads`), which must give the
//! same digests.
//!
//! * `tiny`: the built-in recipe with synthetic weights seed 0 (named explicitly: the default
//!   is now the trained weights, which change with each retraining, and these digests are of
//!   the engine, not of a training run), percentile calibration over 10 synthetic scenes, 3
//!   frames of scene 3, every head every frame (history included).
//! * `paper` (ignored: minutes): the uncalibrated model, 1 frame of scene 3, dispatch kernels
//!   only.

use std::collections::BTreeMap;
use std::path::PathBuf;

use quadbev_core::digest::digest_i8;
use quadbev_core::exec::{ExecPath, HeadMask};
use quadbev_host::frames::scene_frames;
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{uncalibrated_model, BuildOptions, Recipe};
use quadbev_host::int8::sim::HostModel;
use quadbev_host::trained::WeightSource;

fn golden_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden/int8_outputs.json")
}

/// `frame k / output name -> digest` for one model on one kernel path.
fn digests(model: &HostModel, frames: usize, path: ExecPath) -> BTreeMap<String, String> {
    let data = scene_frames(3, frames, &model.rig).unwrap();
    let mut out = BTreeMap::new();
    model
        .run(&data, &|_| HeadMask::ALL, path, None, &mut |r| {
            for o in &model.meta.outputs {
                let (_, bytes) = r.output(&o.name)?;
                out.insert(
                    format!("frame {} / {}", r.index, o.name),
                    format!("{:016x}", digest_i8(bytes)),
                );
            }
            Ok(())
        })
        .unwrap();
    out
}

fn check(name: &str, model: &HostModel, frames: usize, with_reference: bool) {
    let dispatch = digests(model, frames, ExecPath::Dispatch);
    if with_reference {
        let reference = digests(model, frames, ExecPath::Reference);
        assert_eq!(
            dispatch, reference,
            "{name}: dispatch and reference kernels differ"
        );
    }
    // Two workers (feature `threads`, default split threshold): the same bytes as the one
    // thread, hence as the build before threads existed, which wrote the golden file.
    let mut two = model.clone();
    two.set_threads(2).unwrap();
    assert_eq!(
        digests(&two, frames, ExecPath::Dispatch),
        dispatch,
        "{name}: two threads differ from one"
    );
    // The tests of this file run in parallel and share one golden file.
    static FILE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = FILE.lock().unwrap_or_else(|e| e.into_inner());
    let path = golden_path();
    let mut all: BTreeMap<String, BTreeMap<String, String>> = std::fs::read(&path)
        .ok()
        .map(|b| serde_json::from_slice(&b).unwrap())
        .unwrap_or_default();
    if std::env::var_os("QUADBEV_WRITE_GOLDEN").is_some() {
        all.insert(name.to_string(), dispatch);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, serde_json::to_string_pretty(&all).unwrap() + "\n").unwrap();
        return;
    }
    let want = all
        .get(name)
        .unwrap_or_else(|| panic!("{}: no golden digests for `{name}`", path.display()));
    for (k, v) in want {
        assert_eq!(dispatch.get(k), Some(v), "{name}: {k} changed");
    }
    assert_eq!(dispatch.len(), want.len(), "{name}: different outputs");
}

#[test]
fn tiny_int8_outputs_are_the_golden_ones() {
    let mut r = Recipe::builtin(NetConfig::tiny());
    r.weights = WeightSource::Synthetic(0);
    let net = r.float_net().unwrap();
    let model = HostModel::from_bytes(&r.build(&net).unwrap().blob).unwrap();
    check("tiny", &model, 3, true);
}

#[test]
#[ignore = "paper preset: minutes"]
fn paper_int8_outputs_are_the_golden_ones() {
    let r = Recipe::builtin(NetConfig::paper());
    let net = r.float_net().unwrap();
    let built = uncalibrated_model(&net, &BuildOptions::default()).unwrap();
    let model = HostModel::from_bytes(&built.blob).unwrap();
    // The reference kernels would take many minutes at 260 GMAC a frame.
    check("paper", &model, 1, false);
}
