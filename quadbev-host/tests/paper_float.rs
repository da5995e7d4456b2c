//! The paper preset in float, one frame (slow: `cargo test --release -p quadbev-host --test
//! paper_float -- --ignored --nocapture`). Prints the time per frame and per stage.

use quadbev_host::bev::EgoPose;
use quadbev_host::float::exec::{pool_tables, test_images};
use quadbev_host::float::{Executor, Sequence};
use quadbev_host::graph::{build, NetConfig};
use quadbev_host::rig::Rig;
use quadbev_host::weights::Weights;

#[test]
#[ignore = "paper preset: tens of seconds in release"]
fn paper_runs_one_frame() {
    let cfg = NetConfig::paper();
    let g = build(&cfg).unwrap();
    let w = Weights::synthetic(&g, 0);
    let t = pool_tables(&cfg, &Rig::nuscenes_like(704, 256)).unwrap();
    let ex = Executor::new(&g, &w, &t).unwrap();
    let t0 = std::time::Instant::now();
    let out = Sequence::new()
        .step(&ex, test_images(&cfg, 0), EgoPose::default())
        .unwrap();
    println!("paper: {:.2} s per frame", t0.elapsed().as_secs_f64());
    for (s, secs) in &out.stage_seconds {
        println!("  {s:<12} {secs:.3} s");
    }
    for &o in &g.outputs {
        let v = &out.values[&g.tensors[o].name];
        assert_eq!(v.len(), g.tensors[o].numel());
        assert!(v.iter().all(|x| x.is_finite()), "{}", g.tensors[o].name);
    }
}
