//! The core's f32 warp grid (`quadbev_core::bev::ego::motion_grid`, what the ECU computes)
//! against the host's f64 definition (`motion_sample_grid`, rounded by `grid_to_i32`) on
//! random poses: measured at most one I16F16 step apart (asserted: two).
//!
//! `cargo test -p quadbev-host --test ego_grid -- --nocapture` prints the measured maxima.

use quadbev_core::bev::ego::motion_grid;
use quadbev_host::bev::{motion_sample_grid, BevGrid, EgoPose};
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::sim::{core_pose, history_grids, warp_grid};
use quadbev_host::quantize::convert::grid_to_i32;
use quadbev_rng::SplitMix64;

/// Largest |core - host| in I16F16 steps over `cases` random pose pairs on `g`: the second
/// pose is the first moved by at most `step` metres and `turn` radians.
fn max_diff(g: &BevGrid, seed: u64, cases: usize, step: f32, turn: f32) -> (i64, usize) {
    let wg = warp_grid(g);
    let mut rng = SplitMix64::new(seed);
    let mut out = vec![0i32; wg.len().unwrap()];
    let (mut worst, mut unequal) = (0i64, 0usize);
    for _ in 0..cases {
        let prev = EgoPose {
            x: rng.range(-500.0, 500.0),
            y: rng.range(-500.0, 500.0),
            yaw: rng.range(-7.0, 7.0),
        };
        let curr = EgoPose {
            x: prev.x + rng.range(-step, step),
            y: prev.y + rng.range(-step, step),
            yaw: prev.yaw + rng.range(-turn, turn),
        };
        let want = grid_to_i32(&motion_sample_grid(g, &prev, &curr)).unwrap();
        motion_grid(&wg, &core_pose(&prev), &core_pose(&curr), &mut out).unwrap();
        assert_eq!(out.len(), want.len());
        for (&a, &b) in out.iter().zip(&want) {
            let d = (i64::from(a) - i64::from(b)).abs();
            worst = worst.max(d);
            unequal += usize::from(d != 0);
        }
    }
    (worst, unequal)
}

#[test]
fn core_grid_is_within_one_step_of_the_f64_grid() {
    let tiny = NetConfig::tiny().bev.bev_grid();
    let paper = BevGrid::paper();
    let odd = BevGrid {
        x_min: -30.0,
        x_max: 70.0,
        y_min: -20.0,
        y_max: 20.0,
        cell: 0.5,
        ..paper
    };
    for (name, g, cases) in [("tiny", tiny, 400), ("paper", paper, 40), ("odd", odd, 40)] {
        let n = (g.nx() * g.ny() * 2 * cases) as f64;
        // Driving between frames (a few metres, a small turn), and arbitrary relative poses
        // (most of the grid far outside [-1, 1]).
        let (drive, d_neq) = max_diff(&g, 11, cases, 3.0, 0.3);
        let (any, a_neq) = max_diff(&g, 12, cases, 200.0, 3.2);
        println!(
            "{name}: max |core - f64| = {drive} LSB driving ({:.4} % of coordinates differ), \
             {any} LSB arbitrary poses ({:.4} %)",
            100.0 * d_neq as f64 / n,
            100.0 * a_neq as f64 / n
        );
        // Measured: 1 LSB on every grid (a rounding boundary falling between the f32 and the
        // f64 value; the f32 error itself is below 0.05 LSB). Asserted with a margin of one.
        assert!(drive <= 2, "{name}: {drive} LSB");
        assert!(any <= 2, "{name}: {any} LSB");
    }
}

/// The slots of `history_grids`: a missing previous frame is the identity grid, slot h warps
/// from the h-th newest pose.
#[test]
fn history_slots_use_the_newest_poses_first() {
    let g = warp_grid(&NetConfig::tiny().bev.bev_grid());
    let p = |x: f32| quadbev_core::bev::ego::EgoPose {
        x,
        y: 0.0,
        yaw: 0.0,
    };
    let curr = p(3.0);
    let grids = history_grids(&g, &[p(2.0)], &curr, 3).unwrap();
    assert_eq!(grids.len(), 3);
    let one = |prev| {
        let mut v = vec![0i32; g.len().unwrap()];
        motion_grid(&g, &prev, &curr, &mut v).unwrap();
        v
    };
    assert_eq!(grids[0], one(p(2.0)));
    assert_eq!(grids[1], one(curr));
    assert_eq!(grids[2], one(curr));
    assert_ne!(grids[0], grids[1]);
}
