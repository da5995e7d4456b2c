//! Writes a rendered scene frame to a directory: the camera images and the ground truth.
//!
//! For frame `i` (three digits, `000`):
//!
//! * `frame{i}_{camera}.png`: each rig camera's image at the network input size (rig order,
//!   camera names from the rig);
//! * `frame{i}_gt.json`: `frame`, `time` (s), `pose` (`x`, `y`, `yaw`), `boxes` (nuScenes
//!   `class` name and index, `centre`, `size`, `yaw`, `velocity`, ego frame), `lanes` (`class`
//!   index of the lane kind, `points` `[x, y]`), `map_grid` and `occ_grid` (the grids of the
//!   rasters below), `map_classes`, `occ_classes` and the two raster file names;
//! * `frame{i}_map.npy`: the map layers `[6][ny][nx]`, 0 or 1 (as f32);
//! * `frame{i}_occ.npy`: the Occ3D classes `[nz][ny][nx]` (as f32).

use std::path::{Path, PathBuf};

use super::classes::{MAP_CLASSES, OCC_CLASSES};
use super::Frame;
use crate::npy::to_npy;
use crate::rig::Rig;
use crate::{write_atomically, Error, Result};

/// Writes frame `index` into `dir` (created if missing) and returns the files written.
pub fn write_frame(dir: &Path, index: usize, frame: &Frame, rig: &Rig) -> Result<Vec<PathBuf>> {
    if frame.images.len() != rig.cameras.len() {
        return Err(Error::invalid(format!(
            "frame has {} images, the rig has {} cameras",
            frame.images.len(),
            rig.cameras.len()
        )));
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let stem = format!("frame{index:03}");
    let mut written = Vec::new();
    for (img, cam) in frame.images.iter().zip(&rig.cameras) {
        let p = dir.join(format!("{stem}_{}.png", cam.name));
        let mut bytes = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .map_err(|e| Error::format(p.display().to_string(), e))?;
        write_atomically(&p, &bytes)?;
        written.push(p);
    }
    let gt = &frame.gt;
    let map_name = format!("{stem}_map.npy");
    let occ_name = format!("{stem}_occ.npy");
    let mg = &gt.map.grid;
    let map: Vec<f32> = gt.map.data.iter().map(|&v| f32::from(v)).collect();
    let p = dir.join(&map_name);
    write_atomically(&p, &to_npy(&[MAP_CLASSES.len(), mg.ny(), mg.nx()], &map))?;
    written.push(p);
    let og = &gt.occupancy.grid;
    let occ: Vec<f32> = gt.occupancy.data.iter().map(|&v| f32::from(v)).collect();
    let p = dir.join(&occ_name);
    write_atomically(&p, &to_npy(&[og.nz, og.ny, og.nx], &occ))?;
    written.push(p);
    let v = serde_json::json!({
        "frame": index,
        "time": frame.time,
        "pose": frame.pose,
        "boxes": gt.boxes.iter().map(|b| serde_json::json!({
            "class": b.class.name(), "class_index": b.class.index(),
            "centre": b.centre, "size": b.size, "yaw": b.yaw, "velocity": b.velocity,
        })).collect::<Vec<_>>(),
        "lanes": gt.lanes.iter().map(|l| serde_json::json!({
            "class": l.kind.index(), "points": l.points,
        })).collect::<Vec<_>>(),
        "map_grid": mg,
        "map_classes": MAP_CLASSES,
        "map_file": map_name,
        "occ_grid": og,
        "occ_classes": OCC_CLASSES,
        "occ_file": occ_name,
    });
    let p = dir.join(format!("{stem}_gt.json"));
    let text = serde_json::to_string_pretty(&v).map_err(|e| Error::invalid(e.to_string()))?;
    write_atomically(&p, text.as_bytes())?;
    written.push(p);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::npy::from_npy;
    use crate::scene::input::load_image;
    use crate::scene::{Scene, SceneConfig};

    #[test]
    fn written_frame_reads_back() {
        let rig = Rig::nuscenes_like(96, 32);
        let cfg = SceneConfig {
            frames: 2,
            ..SceneConfig::default()
        };
        let scene = Scene::generate(5, &cfg);
        let frame = scene.frame(1, &rig).unwrap();
        let dir = std::env::temp_dir().join(format!("quadbev-write-{}", std::process::id()));
        let files = write_frame(&dir, 1, &frame, &rig).unwrap();
        assert_eq!(files.len(), 6 + 3);
        for (i, cam) in rig.cameras.iter().enumerate() {
            let img = load_image(&dir.join(format!("frame001_{}.png", cam.name))).unwrap();
            assert_eq!(img, frame.images[i]);
        }
        let j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("frame001_gt.json")).unwrap()).unwrap();
        assert_eq!(j["boxes"].as_array().unwrap().len(), frame.gt.boxes.len());
        assert_eq!(j["lanes"].as_array().unwrap().len(), frame.gt.lanes.len());
        if let Some(b) = frame.gt.boxes.first() {
            assert_eq!(j["boxes"][0]["class"], b.class.name());
            assert_eq!(
                j["boxes"][0]["centre"][0].as_f64().unwrap() as f32,
                b.centre[0]
            );
        }
        assert_eq!(j["pose"]["x"].as_f64().unwrap() as f32, frame.pose.x);
        let map = from_npy(&std::fs::read(dir.join("frame001_map.npy")).unwrap()).unwrap();
        let want: Vec<f32> = frame.gt.map.data.iter().map(|&v| f32::from(v)).collect();
        assert_eq!(map, want);
        let occ = from_npy(&std::fs::read(dir.join("frame001_occ.npy")).unwrap()).unwrap();
        let want: Vec<f32> = frame
            .gt
            .occupancy
            .data
            .iter()
            .map(|&v| f32::from(v))
            .collect();
        assert_eq!(occ, want);
        std::fs::remove_dir_all(&dir).ok();
    }
}
