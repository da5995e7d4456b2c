//! Writes the demo pictures of one synthetic frame and times them: the scene's ground truth,
//! on the tiny preset's head grids, stands in for the float decode, and a
//! perturbed copy (one box dropped, the others shifted 0.4 m, a map band cleared) for the
//! INT8 decode.
//!
//! `cargo run --release -p quadbev-host --example demo_pictures -- OUT_DIR [SEED]`

use quadbev_host::eval::gt_as_decoded;
use quadbev_host::graph::NetConfig;
use quadbev_host::outputs::DecodeSpec;
use quadbev_host::pictures;
use quadbev_host::rig::Rig;
use quadbev_host::scene::{input, Scene, SceneConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = std::path::PathBuf::from(args.get(1).ok_or("usage: demo_pictures OUT_DIR [SEED]")?);
    let seed: u64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let cfg = NetConfig::tiny();
    let spec = DecodeSpec::from_config(&cfg)?;
    let rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
    let scene = Scene::generate(seed, &SceneConfig::for_network(&cfg, 1));
    let frame = scene.frame(0, &rig)?;
    let images = input::to_u8_tensor(&frame.images)?;
    let float = gt_as_decoded(&frame.gt, &spec)?;
    let mut int8 = float.clone();
    int8.boxes.pop();
    for b in &mut int8.boxes {
        b.center[0] += 0.4;
    }
    let cols = spec.map_size.1;
    int8.map_mask[..4 * cols].fill(0);

    let (n, h, w) = (frame.images.len(), cfg.image_h, cfg.image_w);
    let reps = 20;
    let time = |what: &str, f: &mut dyn FnMut() -> Result<(), Box<dyn std::error::Error>>| {
        let t = std::time::Instant::now();
        for _ in 0..reps {
            f()?;
        }
        let ms = t.elapsed().as_secs_f64() * 1e3 / reps as f64;
        println!("{what}: {ms:.2} ms");
        Ok::<(), Box<dyn std::error::Error>>(())
    };
    let mosaic = pictures::camera_mosaic(&images, n, h, w)?;
    let bev = pictures::frame_bev_picture(&[("float", &float), ("int8", &int8)], &spec)?;
    time("camera_mosaic", &mut || {
        pictures::camera_mosaic(&images, n, h, w)
            .map(drop)
            .map_err(Into::into)
    })?;
    let ppm = pictures::demo_px_per_m(&spec)?;
    time("bev_panel (one)", &mut || {
        pictures::bev_panel(&float, &spec, ppm)
            .map(drop)
            .map_err(Into::into)
    })?;
    time("frame_bev_picture (2 panels, labels, legend)", &mut || {
        pictures::frame_bev_picture(&[("float", &float), ("int8", &int8)], &spec)
            .map(drop)
            .map_err(Into::into)
    })?;
    std::fs::create_dir_all(&out)?;
    time("write_png cameras", &mut || {
        pictures::write_png(&out.join("cameras_00.png"), &mosaic).map_err(Into::into)
    })?;
    time("write_png bev", &mut || {
        pictures::write_png(&out.join("bev_00.png"), &bev).map_err(Into::into)
    })?;
    time("write_frame_pictures (all of it)", &mut || {
        pictures::write_frame_pictures(
            &out,
            0,
            &images,
            n,
            h,
            w,
            &[("float", &float), ("int8", &int8)],
            &spec,
        )
        .map(drop)
        .map_err(Into::into)
    })?;
    let names: Vec<&str> = rig.cameras.iter().map(|c| c.name.as_str()).collect();
    let named = pictures::camera_mosaic_labelled(&images, n, h, w, &names)?;
    pictures::write_png(&out.join("cameras_named_00.png"), &named)?;
    println!(
        "{} boxes, {} lanes; cameras {}x{}, bev {}x{} -> {}",
        float.boxes.len(),
        float.lanes.len(),
        mosaic.width(),
        mosaic.height(),
        bev.width(),
        bev.height(),
        out.display()
    );
    Ok(())
}
