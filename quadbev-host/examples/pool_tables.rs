//! Builds the BEV-pool index tables for the paper-sized and a tiny configuration and prints
//! their statistics and build times.
//!
//! `cargo run --release -p quadbev-host --example pool_tables`

use quadbev_host::bev::{bev_pool, build_pool_tables, BevGrid, DepthBins};
use quadbev_host::rig::Rig;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let configs = [
        (
            "paper",
            Rig::nuscenes_like(704, 256),
            DepthBins {
                min: 1.0,
                max: 60.0,
                step: 0.5,
            },
            BevGrid::paper(),
            (16, 44),
            80,
        ),
        (
            "tiny",
            Rig::nuscenes_like(176, 64),
            DepthBins {
                min: 1.0,
                max: 60.0,
                step: 3.7,
            },
            BevGrid {
                cell: 3.2,
                ..BevGrid::paper()
            },
            (4, 11),
            16,
        ),
    ];
    for (name, rig, depth, grid, (fh, fw), channels) in configs {
        let runs = 5;
        let mut best = f64::INFINITY;
        let mut tables = None;
        for _ in 0..runs {
            let t = Instant::now();
            let tb = build_pool_tables(&rig, &depth, &grid, fh, fw)?;
            best = best.min(t.elapsed().as_secs_f64());
            tables = Some(tb);
        }
        let tables = tables.ok_or("no run")?;
        let s = tables.stats();
        let n = rig.cameras.len();
        let d = vec![1.0f32 / depth.count() as f32; n * depth.count() * fh * fw];
        let f = vec![0.5f32; n * channels * fh * fw];
        let t = Instant::now();
        let _ = bev_pool(&tables, &d, &f, channels)?;
        let pool = t.elapsed().as_secs_f64();
        println!(
            "{name}: {n} cams x {} bins x {fh}x{fw}, grid {}x{}: frustum {} kept {} intervals {} \
             max run {} | widths depth {} feat {} bev {} start {} len {} cell {} | \
             compact {} B (u32 {} B) | build {:.2} ms (best of {runs}) | f32 pool C={channels} {:.2} ms",
            depth.count(),
            grid.nx(),
            grid.ny(),
            s.frustum_points,
            s.kept_points,
            s.intervals,
            s.max_interval_len,
            s.widths.ranks_depth,
            s.widths.ranks_feat,
            s.widths.ranks_bev,
            s.widths.interval_start,
            s.widths.interval_len,
            s.widths.interval_cell,
            s.compact_bytes,
            s.u32_bytes,
            best * 1e3,
            pool * 1e3
        );
    }
    Ok(())
}
