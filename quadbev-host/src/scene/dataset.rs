//! The training set: synthetic scenes of the three splits ([`super::splits`]) with every ground
//! truth on the network's grids and per-camera depth maps, as `.npy` arrays a PyTorch loader
//! memory-maps. `quadbev dataset` writes it.
//!
//! ```text
//! DIR/dataset.json                  format, network config, rig, frames per scene, the
//!                                   splits' seeds, class names, grids, array layouts
//! DIR/{train,val,test}/{seed}/
//!     images.npy   u8  [F][N][3][H][W]  the cameras at the network input size, RGB
//!     depth.npy    f32 [F][N][H][W]     depth (m) along each camera's optical axis of what
//!                                       the pixel shows; 0 where it shows the sky
//!     map.npy      u8  [F][6][ny][nx]   map layers (0/1) on the map head's grid
//!     occ.npy      u8  [F][nz][ny][nx]  Occ3D classes on the occupancy head's grid
//!     frames.json  per frame: time, pose, boxes (class, centre, size, yaw, velocity),
//!                  lanes (class, points)
//! ```
//!
//! `F` frames per scene (one drive: the temporal fusion's history), `N` cameras; boxes and
//! lanes in the frame's ego frame (x forward, y left, z up). Each scene's content varies by its
//! seed ([`super::SceneConfig::varied`]).

use std::ops::Range;
use std::path::Path;

use serde_json::{json, Value};

use super::classes::{LANE_KIND_NAMES, MAP_CLASSES, OBJECT_CLASSES, OCC_CLASSES};
use super::input::to_u8_tensor;
use super::render::{render_camera_depth, Resolution};
use super::{Frame, Scene, SceneConfig};
use crate::graph::NetConfig;
use crate::npy::{to_npy, to_npy_u8};
use crate::rig::Rig;
use crate::{write_atomically, Error, Result};
use image::RgbImage;

/// Format version of `dataset.json`.
pub const DATASET_FORMAT: u32 = 1;

/// At most this many scenes in one dataset.
pub const MAX_DATASET_SCENES: u64 = 100_000;

/// The scenes of one split to write.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitScenes {
    /// `train`, `val` or `test`.
    pub name: &'static str,
    /// Seeds.
    pub seeds: Range<u64>,
}

/// The first `n` seeds of each split: `[train, val, test]`.
pub fn first_seeds(train: u64, val: u64, test: u64) -> Result<Vec<SplitScenes>> {
    use super::splits::{TEST_SEEDS, TRAIN_SEEDS, VAL_SEEDS};
    let total = train.saturating_add(val).saturating_add(test);
    if total == 0 || total > MAX_DATASET_SCENES {
        return Err(Error::invalid(format!(
            "a dataset of {total} scenes: give 1..={MAX_DATASET_SCENES} in all"
        )));
    }
    [
        ("train", TRAIN_SEEDS, train),
        ("val", VAL_SEEDS, val),
        ("test", TEST_SEEDS, test),
    ]
    .into_iter()
    .map(|(name, r, n)| {
        if n > r.end - r.start {
            return Err(Error::invalid(format!(
                "{n} {name} scenes: the split holds {}",
                r.end - r.start
            )));
        }
        Ok(SplitScenes {
            name,
            seeds: r.start..r.start + n,
        })
    })
    .collect()
}

/// A frame's camera images and their depth maps `[N][H][W]`, from the same rays.
fn images_and_depth(scene: &Scene, i: usize, rig: &Rig) -> Result<(Vec<RgbImage>, Vec<f32>)> {
    let mut images = Vec::with_capacity(rig.cameras.len());
    let mut depth = Vec::new();
    for c in 0..rig.cameras.len() {
        let (img, d) = render_camera_depth(scene, i, rig, c, Resolution::Input, true)?;
        images.push(img);
        depth.extend_from_slice(&d);
    }
    Ok((images, depth))
}

fn frame_json(index: usize, f: &Frame) -> Value {
    json!({
        "frame": index,
        "time": f.time,
        "pose": f.pose,
        "boxes": f.gt.boxes.iter().map(|b| json!({
            "class": b.class.index(), "centre": b.centre, "size": b.size, "yaw": b.yaw,
            "velocity": b.velocity,
        })).collect::<Vec<_>>(),
        "lanes": f.gt.lanes.iter().map(|l| json!({
            "class": l.kind.index(), "points": l.points,
        })).collect::<Vec<_>>(),
    })
}

/// Writes scene `seed` (`frames` frames) into `dir`: the five files of the module doc.
/// Returns the number of boxes written.
pub fn write_scene(
    dir: &Path,
    cfg: &NetConfig,
    rig: &Rig,
    seed: u64,
    frames: usize,
) -> Result<usize> {
    crate::limits::check_sequence_frames("frames per scene", frames)?;
    let scene = Scene::generate(seed, &SceneConfig::varied(seed, cfg, frames.max(1)));
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let (n, h, w) = (rig.cameras.len(), cfg.image_h, cfg.image_w);
    let (mut images, mut depth, mut map, mut occ, mut meta) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut boxes = 0;
    let (mut map_shape, mut occ_shape) = ([0; 3], [0; 3]);
    for i in 0..frames {
        let (frame_images, d) = images_and_depth(&scene, i, rig)?;
        let f = Frame {
            images: frame_images,
            pose: scene.poses[i],
            time: scene.time(i),
            gt: super::gt::ground_truth(&scene, i)?,
        };
        let px = to_u8_tensor(&f.images)?;
        if px.len() != n * 3 * h * w {
            return Err(Error::invalid(format!(
                "the rig renders {} pixel values, the network takes {n} x 3 x {h} x {w}",
                px.len()
            )));
        }
        images.extend_from_slice(&px);
        depth.extend_from_slice(&d);
        let mg = &f.gt.map.grid;
        map_shape = [MAP_CLASSES.len(), mg.ny(), mg.nx()];
        map.extend_from_slice(&f.gt.map.data);
        let og = &f.gt.occupancy.grid;
        occ_shape = [og.nz, og.ny, og.nx];
        occ.extend_from_slice(&f.gt.occupancy.data);
        boxes += f.gt.boxes.len();
        meta.push(frame_json(i, &f));
    }
    let put = |name: &str, bytes: &[u8]| write_atomically(&dir.join(name), bytes);
    put("images.npy", &to_npy_u8(&[frames, n, 3, h, w], &images))?;
    put("depth.npy", &to_npy(&[frames, n, h, w], &depth))?;
    let [a, b, c] = map_shape;
    put("map.npy", &to_npy_u8(&[frames, a, b, c], &map))?;
    let [a, b, c] = occ_shape;
    put("occ.npy", &to_npy_u8(&[frames, a, b, c], &occ))?;
    let text = serde_json::to_string(&json!({"seed": seed, "frames": meta}))
        .map_err(|e| Error::invalid(e.to_string()))?;
    put("frames.json", text.as_bytes())?;
    Ok(boxes)
}

/// `dataset.json`: what the arrays are and where they came from.
pub fn dataset_json(
    cfg: &NetConfig,
    rig: &Rig,
    frames: usize,
    splits: &[SplitScenes],
) -> Result<Value> {
    let rig: Value =
        serde_json::from_str(&rig.to_json()).map_err(|e| Error::invalid(e.to_string()))?;
    let mut sp = serde_json::Map::new();
    for s in splits {
        sp.insert(
            s.name.into(),
            json!({"first_seed": s.seeds.start, "scenes": s.seeds.end - s.seeds.start}),
        );
    }
    Ok(json!({
        "format": DATASET_FORMAT,
        "network": cfg,
        "rig": rig,
        "frames_per_scene": frames,
        "input_normalization": {
            "mean": crate::scene::input::IMAGENET_MEAN,
            "std": crate::scene::input::IMAGENET_STD,
            "rule": "(pixel - mean) / std per RGB channel: the float network's input",
        },
        "splits": Value::Object(sp),
        "classes": {
            "det": OBJECT_CLASSES.iter().map(|c| c.name()).collect::<Vec<_>>(),
            "map": MAP_CLASSES,
            "occ": OCC_CLASSES,
            "lane": LANE_KIND_NAMES,
        },
        "arrays": {
            "images": "u8 [F][N][3][H][W] RGB",
            "depth": "f32 [F][N][H][W] metres along the optical axis, 0 = sky",
            "map": "u8 [F][6][ny][nx] on network.map.grid",
            "occ": "u8 [F][nz][ny][nx] on network.occ.grid (z_bins layers)",
        },
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::npy::from_npy;

    /// The header's shape and the data bytes of a `.npy` file.
    fn npy_shape(bytes: &[u8]) -> (String, &[u8]) {
        let hl = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        let h = std::str::from_utf8(&bytes[10..10 + hl]).unwrap();
        let shape = h
            .split("'shape': ")
            .nth(1)
            .unwrap()
            .split(')')
            .next()
            .unwrap();
        (format!("{shape})"), &bytes[10 + hl..])
    }

    #[test]
    fn a_written_scene_holds_what_the_scene_renders() {
        let cfg = NetConfig::tiny();
        let rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
        let dir = std::env::temp_dir().join(format!("quadbev-dataset-{}", std::process::id()));
        let seed = 100_003;
        let boxes = write_scene(&dir, &cfg, &rig, seed, 2).unwrap();
        let scene = Scene::generate(seed, &SceneConfig::varied(seed, &cfg, 2));
        let (h, w) = (cfg.image_h, cfg.image_w);
        let images = std::fs::read(dir.join("images.npy")).unwrap();
        let (shape, data) = npy_shape(&images);
        assert_eq!(shape, format!("(2, 6, 3, {h}, {w})"));
        let frame = scene.frame(1, &rig).unwrap();
        let one = 6 * 3 * h * w;
        let want = crate::scene::input::to_u8_tensor(&frame.images).unwrap();
        assert_eq!(&data[one..2 * one], &want[..], "frame 1's pixels, NCHW");
        let depth = from_npy(&std::fs::read(dir.join("depth.npy")).unwrap()).unwrap();
        assert_eq!(depth.len(), 2 * 6 * h * w);
        assert!(depth.iter().all(|d| d.is_finite() && *d >= 0.0));
        assert!(depth.contains(&0.0) && depth.iter().any(|&d| d > 1.0));
        let map = std::fs::read(dir.join("map.npy")).unwrap();
        let (shape, data) = npy_shape(&map);
        let (mn, mx) = (cfg.map.grid.ny(), cfg.map.grid.nx());
        assert_eq!(shape, format!("(2, 6, {mn}, {mx})"));
        assert_eq!(&data[data.len() / 2..], &frame.gt.map.data[..]);
        let occ = std::fs::read(dir.join("occ.npy")).unwrap();
        let (shape, data) = npy_shape(&occ);
        assert_eq!(
            shape,
            format!(
                "(2, {}, {}, {})",
                cfg.occ.z_bins,
                cfg.occ.grid.ny(),
                cfg.occ.grid.nx()
            )
        );
        assert_eq!(&data[data.len() / 2..], &frame.gt.occupancy.data[..]);
        let j: Value =
            serde_json::from_slice(&std::fs::read(dir.join("frames.json")).unwrap()).unwrap();
        let f1 = &j["frames"][1];
        assert_eq!(f1["boxes"].as_array().unwrap().len(), frame.gt.boxes.len());
        assert_eq!(f1["lanes"].as_array().unwrap().len(), frame.gt.lanes.len());
        let n0 = j["frames"][0]["boxes"].as_array().unwrap().len();
        assert_eq!(boxes, n0 + frame.gt.boxes.len());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn seeds_come_from_the_splits_and_are_bounded() {
        let s = first_seeds(3, 1, 2).unwrap();
        assert_eq!(s[0].seeds, 100_000..100_003);
        assert_eq!(s[1].seeds, 20_000..20_001);
        assert_eq!(s[2].seeds, 30_000..30_002);
        assert!(first_seeds(0, 0, 0).is_err());
        assert!(first_seeds(MAX_DATASET_SCENES, 1, 0).is_err());
        assert!(first_seeds(u64::MAX, u64::MAX, 1).is_err());
        assert!(
            first_seeds(0, 20_000, 0).is_err(),
            "beyond the validation split"
        );
    }

    #[test]
    fn varied_scenes_differ_by_seed_and_repeat_by_seed() {
        let cfg = NetConfig::tiny();
        let a = SceneConfig::varied(30_000, &cfg, 2);
        assert_eq!(a, SceneConfig::varied(30_000, &cfg, 2));
        let all: Vec<SceneConfig> = (0..20)
            .map(|k| SceneConfig::varied(30_000 + k, &cfg, 2))
            .collect();
        assert!(all.iter().any(|c| c.objects != a.objects));
        assert!(all.iter().any(|c| c.curved != a.curved));
        assert!(all.iter().any(|c| c.lighting != a.lighting));
        for c in &all {
            let n = c.lighting.sun.iter().map(|v| v * v).sum::<f64>();
            assert!((n - 1.0).abs() < 1e-9 && c.lighting.sun[2] > 0.25);
            assert!((0.6..=1.25).contains(&c.lighting.exposure));
            assert_eq!(c.map_grid, cfg.map.grid.bev_grid());
        }
    }
}
