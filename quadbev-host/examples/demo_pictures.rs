//! Writes the demo pictures of one synthetic frame and times them: the scene's ground truth,
//! resampled onto the tiny preset's head grids, stands in for the float decode, and a
//! perturbed copy (one box dropped, the others shifted 0.4 m, a map band cleared) for the
//! INT8 decode.
//!
//! `cargo run --release -p quadbev-host --example demo_pictures -- OUT_DIR [SEED]`

use quadbev_core::decode::det::{Box3d, DetStats};
use quadbev_core::decode::lane::LaneStats;
use quadbev_core::decode::map::MapStats;
use quadbev_core::decode::occ::OccStats;
use quadbev_host::graph::NetConfig;
use quadbev_host::outputs::{DecodeSpec, Decoded, LanePolyline};
use quadbev_host::pictures;
use quadbev_host::rig::Rig;
use quadbev_host::scene::gt::GroundTruth;
use quadbev_host::scene::{input, Scene, SceneConfig};

/// Nearest-cell index of coordinate `c` on a grid starting at `lo` with `cell`, `n` cells.
fn index(c: f32, lo: f32, cell: f32, n: usize) -> Option<usize> {
    let i = ((c - lo) / cell).floor();
    (i >= 0.0 && (i as usize) < n).then_some(i as usize)
}

fn decoded_from_gt(gt: &GroundTruth, spec: &DecodeSpec) -> Decoded {
    let (mr, mc) = spec.map_size;
    let g = &spec.map_grid;
    let m = &gt.map;
    let mut map_mask = vec![0u8; mr * mc];
    for iy in 0..mr {
        for ix in 0..mc {
            let (x, y) = (
                g.x_min + (ix as f32 + 0.5) * g.cell,
                g.y_min + (iy as f32 + 0.5) * g.cell,
            );
            let (Some(gx), Some(gy)) = (
                index(x, m.grid.x_min, m.grid.cell, m.grid.nx()),
                index(y, m.grid.y_min, m.grid.cell, m.grid.ny()),
            ) else {
                continue;
            };
            for k in 0..6 {
                if m.get(k, gx, gy) == Some(1) {
                    map_mask[iy * mc + ix] |= 1 << k;
                }
            }
        }
    }
    let (or, oc) = spec.occ_size;
    let nz = spec.occ.nz;
    let (g, o) = (&spec.occ_grid, &gt.occupancy);
    let mut voxels = vec![spec.occ.free_class; or * oc * nz];
    for iy in 0..or {
        for ix in 0..oc {
            for iz in 0..nz {
                let (x, y, z) = (
                    g.x_min + (ix as f32 + 0.5) * g.cell,
                    g.y_min + (iy as f32 + 0.5) * g.cell,
                    spec.occ_z.0 + (iz as f32 + 0.5) * spec.occ_z.1,
                );
                let og = &o.grid;
                let (Some(gx), Some(gy), Some(gz)) = (
                    index(x, og.x_min, og.cell_xy, og.nx),
                    index(y, og.y_min, og.cell_xy, og.ny),
                    index(z, og.z_min, og.cell_z, og.nz),
                ) else {
                    continue;
                };
                if let Some(c) = o.get(gx, gy, gz) {
                    voxels[(iy * oc + ix) * nz + iz] = c;
                }
            }
        }
    }
    Decoded {
        boxes: (gt.boxes.iter())
            .map(|b| Box3d {
                class: b.class.index() as u8,
                score: 1.0,
                center: b.centre,
                size: b.size,
                yaw: b.yaw,
                velocity: b.velocity,
                cell: 0,
            })
            .collect(),
        det_stats: DetStats::default(),
        det_classes: 10,
        lanes: (gt.lanes.iter())
            .map(|l| LanePolyline {
                class: l.kind.index() as u8,
                cells: l.points.len(),
                points: l.points.clone(),
                truncated: false,
            })
            .collect(),
        lane_stats: LaneStats::default(),
        map_mask,
        map_size: (mr, mc),
        map_stats: MapStats {
            classes: 6,
            ..MapStats::default()
        },
        voxels,
        occ_size: (or, oc, nz),
        occ_stats: OccStats::default(),
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = std::path::PathBuf::from(args.get(1).ok_or("usage: demo_pictures OUT_DIR [SEED]")?);
    let seed: u64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let cfg = NetConfig::tiny();
    let spec = DecodeSpec::from_config(&cfg)?;
    let rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
    let scene = Scene::generate(seed, &SceneConfig::default());
    let frame = scene.frame(0, &rig)?;
    let images = input::to_u8_tensor(&frame.images)?;
    let float = decoded_from_gt(&frame.gt, &spec);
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
    let bev = pictures::frame_bev_picture(&float, &int8, &spec)?;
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
        pictures::frame_bev_picture(&float, &int8, &spec)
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
        pictures::write_frame_pictures(&out, 0, &images, n, h, w, &float, &int8, &spec)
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
