//! Quantization accuracy of the tiny preset on held-out frames with the synthetic weights
//! (seed 0; the trained weights' accuracy against ground truth is `trained_accuracy.rs`): the
//! built-in model (calibrated on 10 synthetic scenes from `CALIB_SEED`, 4 frames each) against
//! the float reference on 4 frames of each of the scenes 1, 2, 3 (`quadbev validate --scene S
//! --frames 4`). Measured (percentile 99.99 ranges):
//!
//! | scene | det dB | map dB | lane dB | occ dB | lowest output | det F1 2 m | map mIoU | lane F | occ mIoU |
//! |---|---|---|---|---|---|---|---|---|---|
//! | 1 | 37.2 | 23.4 | 26.1 | 31.1 | 21.0 | 0.34 | 0.74 | 1.0 | 0.87 |
//! | 2 | 36.4 | 22.8 | 25.8 | 30.1 | 20.0 | 0.36 | 0.77 | 1.0 | 0.77 |
//! | 3 | 34.6 | 23.1 | 25.3 | 28.5 | 19.0 | 0.40 | 0.76 | 1.0 | 0.83 |
//!
//! Asserted: every head (its output tensors together) >= 20 dB SQNR, every single output
//! tensor >= 15 dB (the weakest are the detection regression maps, 19-21 dB), cosine >= 0.99
//! per head, det F1 at 2 m >= 0.25, map mIoU >= 0.65, occupancy mIoU >= 0.7, and lane
//! F-score >= 0.8 when lanes exist. Detection F1 is the weakest task: the synthetic weights leave the
//! heatmap nearly flat around the score threshold (its bias is CenterPoint's -2.19), so INT8
//! rounding moves peaks between 3.2 m cells.

use quadbev_host::float::Executor;
use quadbev_host::frames::scene_frames;
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{Recipe, CALIB_SCENES, CALIB_SEED};
use quadbev_host::int8::sim::HostModel;
use quadbev_host::validate::run::validate;

#[test]
fn tiny_int8_agrees_with_float_on_held_out_scenes() {
    let mut r = Recipe::builtin(NetConfig::tiny());
    r.weights = quadbev_host::trained::WeightSource::Synthetic(0);
    let net = r.float_net().unwrap();
    let built = r.build(&net).unwrap();
    let model = HostModel::from_bytes(&built.blob).unwrap();
    let exec = Executor::new(&net.graph, &net.weights, &net.tables).unwrap();
    for seed in [1u64, 2, 3] {
        assert!(!(CALIB_SEED..CALIB_SEED + CALIB_SCENES as u64).contains(&seed));
        let frames = scene_frames(seed, 4, &net.rig).unwrap();
        let v = validate(&net.graph, &exec, &model, &frames, false, &mut |_| Ok(())).unwrap();
        eprint!("scene {seed}:\n{}", v.table());
        for (name, a) in &v.heads {
            assert!(
                a.sqnr_db() >= 20.0,
                "scene {seed} {name}: {:.2} dB",
                a.sqnr_db()
            );
            assert!(
                a.cosine() >= 0.99,
                "scene {seed} {name}: cosine {}",
                a.cosine()
            );
        }
        for (name, a) in &v.outputs {
            assert!(
                a.sqnr_db() >= 15.0,
                "scene {seed} {name}: {:.2} dB",
                a.sqnr_db()
            );
        }
        let det = v.det.f1(1).expect("boxes on both sides");
        assert!(det >= 0.25, "scene {seed}: det F1 at 2 m {det}");
        let map = v.map.miou().expect("map cells");
        assert!(map >= 0.65, "scene {seed}: map mIoU {map}");
        let occ = v.occ.miou().expect("occupied voxels");
        assert!(occ >= 0.7, "scene {seed}: occ mIoU {occ}");
        if let Some(f) = v.lane.f_score() {
            assert!(f >= 0.8, "scene {seed}: lane F {f}");
        }
    }
}
