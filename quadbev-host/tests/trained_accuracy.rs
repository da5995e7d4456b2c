//! The trained `tiny` and `small` weights (`train/weights/{tiny,small}.safetensors`, model card
//! beside them; the built-in defaults) against ground truth on held-out test scenes, float and
//! INT8 through the same `eval` definition. Measured on scenes 30000..30004 x 4 frames
//! (`quadbev eval --preset tiny --scenes 30000..30004`):
//!
//! | | det mAP | map mIoU | lane F | occ mIoU | det / map / lane / occ SQNR dB |
//! |---|---|---|---|---|---|
//! | float | 0.005 | 0.489 | 0.388 | 0.235 | |
//! | INT8 | 0.017 | 0.510 | 0.376 | 0.235 | 37.7 / 37.9 / 33.4 / 39.2 |
//!
//! Asserted, a margin below the measured values: float map mIoU at least 0.43, occupancy mIoU
//! at least 0.20 and lane F at least 0.30 (the synthetic weights give 0.02, 0.004 and 0: the
//! trained weights are in use and learned); INT8 within 0.03 of float on map mIoU (measured
//! 0.021), 0.02 on occupancy, 0.03 on lane F (measured 0.012); every head >= 30 dB SQNR
//! against float. Detection is not asserted beyond being finite: it has not learned at this
//! preset (model card, "What limits it").
//! Release mode (`cargo test --release -p quadbev-host --test trained_accuracy -- --ignored`).

use quadbev_host::eval::{evaluate, EvalReport};
use quadbev_host::float::Executor;
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::Recipe;
use quadbev_host::int8::sim::HostModel;
use quadbev_host::trained::WeightSource;

/// The preset's built-in recipe (its default: the committed trained weights) evaluated on
/// scenes 30000..30004 x 4 frames, float and INT8; the table printed.
fn evaluate_trained(cfg: NetConfig) -> EvalReport {
    let name = cfg.name.clone();
    let r = Recipe::builtin(cfg);
    assert_eq!(r.weights, WeightSource::Trained);
    let net = r.float_net().unwrap();
    let id = net.trained.clone().unwrap();
    assert!(id.starts_with(&format!("{name} ")), "{id}");
    let built = r.build(&net).unwrap();
    let model = HostModel::from_bytes(&built.blob).unwrap();
    let exec = Executor::new(&net.graph, &net.weights, &net.tables).unwrap();
    let rep = evaluate(
        &net.graph,
        &exec,
        &model,
        &net.rig,
        30_000..30_004,
        4,
        &mut |_, _| {},
    )
    .unwrap();
    println!("{}", rep.table());
    rep
}

#[test]
#[ignore = "release: a minute of float and INT8 frames"]
fn trained_tiny_weights_meet_their_measured_accuracy_on_held_out_scenes() {
    let rep = evaluate_trained(NetConfig::tiny());
    let f = |t: &quadbev_host::eval::TaskEval| {
        (
            t.map.miou().unwrap(),
            t.occ.miou().unwrap(),
            t.lane.f_score().unwrap(),
        )
    };
    let (fm, fo, fl) = f(&rep.float);
    let (qm, qo, ql) = f(&rep.int8);
    assert!(fm >= 0.43, "float map mIoU {fm}");
    assert!(fo >= 0.20, "float occupancy mIoU {fo}");
    assert!(fl >= 0.30, "float lane F {fl}");
    assert!((qm - fm).abs() <= 0.03, "map mIoU float {fm} INT8 {qm}");
    assert!(
        (qo - fo).abs() <= 0.02,
        "occupancy mIoU float {fo} INT8 {qo}"
    );
    assert!((ql - fl).abs() <= 0.03, "lane F float {fl} INT8 {ql}");
    assert!(rep.float.det.map().unwrap().is_finite() && rep.int8.det.map().unwrap().is_finite());
    for (head, a) in &rep.heads {
        assert!(a.sqnr_db() >= 30.0, "{head}: {:.1} dB", a.sqnr_db());
    }
}

/// The `small` preset, measured on scenes 30000..30004 x 4 frames (`quadbev eval --preset small
/// --scenes 30000..30004`):
///
/// | | det mAP | map mIoU | lane F | occ mIoU | det / map / lane / occ SQNR dB |
/// |---|---|---|---|---|---|
/// | float | 0.036 | 0.423 | 0.580 | 0.242 | |
/// | INT8 | 0.038 | 0.426 | 0.580 | 0.241 | 28.8 / 29.3 / 28.0 / 33.2 |
///
/// Asserted, a margin below: float detection mAP at least 0.02 (detection learns at this
/// preset; `tiny` gives 0.001), map mIoU 0.38, lane F 0.50, occupancy 0.21; INT8 within 0.02
/// of float on each; every head >= 26 dB (the 25 dB goal; measured 28.0 at least).
#[test]
#[ignore = "release: a minute of float and INT8 frames"]
fn trained_small_weights_meet_their_measured_accuracy_on_held_out_scenes() {
    let rep = evaluate_trained(NetConfig::small());
    let f = |t: &quadbev_host::eval::TaskEval| {
        [
            t.det.map().unwrap(),
            t.map.miou().unwrap(),
            t.lane.f_score().unwrap(),
            t.occ.miou().unwrap(),
        ]
    };
    let (fl, ql) = (f(&rep.float), f(&rep.int8));
    let names = ["detection mAP", "map mIoU", "lane F", "occupancy mIoU"];
    for ((name, min), (x, q)) in names
        .iter()
        .zip([0.02, 0.38, 0.50, 0.21])
        .zip(fl.iter().zip(&ql))
    {
        assert!(*x >= min, "float {name} {x} below {min}");
        assert!((q - x).abs() <= 0.02, "{name}: float {x} INT8 {q}");
    }
    for (head, a) in &rep.heads {
        assert!(a.sqnr_db() >= 26.0, "{head}: {:.1} dB", a.sqnr_db());
    }
}
