//! Renders a synthetic scene and writes the six cameras as one mosaic PNG.
//!
//! `cargo run -p quadbev-host --example scene_mosaic -- OUT.png [SEED] [WIDTH HEIGHT] [FRAME]`
//! (defaults: seed 1, 704 x 256, frame 0).

use quadbev_host::rig::Rig;
use quadbev_host::scene::{render, Scene, SceneConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = args
        .get(1)
        .ok_or("usage: scene_mosaic OUT.png [SEED] [W H] [FRAME]")?;
    let seed: u64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let w: u32 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(704);
    let h: u32 = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(256);
    let frame: usize = args.get(5).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let rig = Rig::nuscenes_like(w, h);
    let scene = Scene::generate(seed, &SceneConfig::default());
    let t = std::time::Instant::now();
    let images = render::render_frame(&scene, frame, &rig)?;
    eprintln!(
        "seed {seed}: {} objects, {} structures, rendered {}x{} x 6 in {:?}",
        scene.objects.len(),
        scene.structures.len(),
        w,
        h,
        t.elapsed()
    );
    let t = std::time::Instant::now();
    let gt = quadbev_host::scene::gt::ground_truth(&scene, frame)?;
    eprintln!(
        "ground truth ({} boxes, {} lanes, map {} cells, occupancy {} voxels) in {:?}",
        gt.boxes.len(),
        gt.lanes.len(),
        gt.map.data.len(),
        gt.occupancy.data.len(),
        t.elapsed()
    );
    render::mosaic(&images, &rig)?.save(out)?;
    Ok(())
}
