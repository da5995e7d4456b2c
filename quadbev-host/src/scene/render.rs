//! Ray-cast rendering of a scene through a rig.
//!
//! Every pixel centre of the network input `(u + 0.5, v + 0.5)` is taken back through the
//! rig's image transform and intrinsics to a ray from the camera centre, in the world. The
//! nearest hit among the boxes (objects and structures, slab test on the oriented box) and the
//! ground plane z = 0 decides the colour: a box gets its colour times a Lambert shade of the hit
//! face ([`shade`]); the ground gets its surface colour or paint ([`ground_colour`]) with a
//! little deterministic texture; both fade into haze with distance ([`fog`]); rays that hit
//! nothing get a sky gradient. No anti-aliasing, so a pixel is exactly one ray.

use image::{Rgb, RgbImage};

use crate::bev::EgoPose;
use crate::rig::{mat_vec, Camera, Rig};
use crate::scene::road::{Paint, Road, Surface};
use crate::scene::Scene;
use crate::{Error, Result};

/// Surface colours (RGB).
pub const ASPHALT: [u8; 3] = [72, 72, 76];
/// Carpark surface.
pub const CARPARK: [u8; 3] = [96, 92, 100];
/// Sidewalk.
pub const SIDEWALK: [u8; 3] = [172, 166, 156];
/// Verge / grass.
pub const TERRAIN: [u8; 3] = [82, 122, 52];
/// White paint.
pub const WHITE_PAINT: [u8; 3] = [236, 236, 236];
/// Yellow paint.
pub const YELLOW_PAINT: [u8; 3] = [232, 190, 40];
/// Sky at the horizon.
pub const SKY_HORIZON: [u8; 3] = [200, 214, 232];
/// Sky at the zenith.
pub const SKY_ZENITH: [u8; 3] = [96, 146, 220];
/// Texture amplitude of the ground (+- per channel).
pub const GROUND_NOISE: i32 = 6;
/// Distance at which the fog reaches 1 - 1/e, metres.
pub const FOG_DISTANCE: f64 = 400.0;

/// Light direction of the default lighting (world, towards the light), normalized.
pub const LIGHT: [f64; 3] = [0.371_390_68, 0.557_086_02, 0.742_781_35];

/// The shaded colour of a face with world normal `n` under the default light.
pub fn shade(colour: [u8; 3], n: [f64; 3]) -> [u8; 3] {
    shade_towards(colour, n, LIGHT)
}

/// The shaded colour of a face with world normal `n` lit from unit direction `light`:
/// `colour * (0.55 + 0.45 max(0, n . light))`.
pub fn shade_towards(colour: [u8; 3], n: [f64; 3], light: [f64; 3]) -> [u8; 3] {
    let d = (n[0] * light[0] + n[1] * light[1] + n[2] * light[2]).max(0.0);
    let f = 0.55 + 0.45 * d;
    colour.map(|c| (c as f64 * f).round().min(255.0) as u8)
}

/// Blends `colour` towards the horizon haze for a hit at distance `t` metres.
pub fn fog(colour: [u8; 3], t: f64) -> [u8; 3] {
    let a = 1.0 - (-t / FOG_DISTANCE).exp();
    let mut out = [0u8; 3];
    for i in 0..3 {
        out[i] = (colour[i] as f64 * (1.0 - a) + SKY_HORIZON[i] as f64 * a).round() as u8;
    }
    out
}

fn hash2(x: i64, y: i64) -> u64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= h >> 29;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^ (h >> 32)
}

/// The ground colour at world point `(x, y)` before fog: surface or paint, plus texture of
/// +-[`GROUND_NOISE`] per 0.25 m patch (none on paint).
pub fn ground_colour(road: &Road, x: f64, y: f64) -> [u8; 3] {
    let (s, l) = road.to_road((x, y));
    let g = road.ground(s, l);
    let base = match g.paint {
        Paint::White => return WHITE_PAINT,
        Paint::Yellow => return YELLOW_PAINT,
        Paint::None => match g.surface {
            Surface::Road => ASPHALT,
            Surface::Carpark => CARPARK,
            Surface::Sidewalk => SIDEWALK,
            Surface::Terrain => TERRAIN,
        },
    };
    let h = hash2((x * 4.0).floor() as i64, (y * 4.0).floor() as i64);
    let n = (h % (2 * GROUND_NOISE as u64 + 1)) as i32 - GROUND_NOISE;
    base.map(|c| (c as i32 + n).clamp(0, 255) as u8)
}

/// A box for ray casting: centre of the footprint, yaw, `[length, width, height]`, colour.
struct CastBox {
    centre: (f64, f64),
    /// Bounding-sphere radius (for culling).
    radius: f64,
    cos: f64,
    sin: f64,
    half: [f64; 3],
    colour: [u8; 3],
}

impl CastBox {
    /// Distance along the ray and the world normal of the hit face, if hit in front.
    fn hit(&self, o: [f64; 3], d: [f64; 3]) -> Option<(f64, [f64; 3])> {
        // Into the box frame (origin at the box centre, z up from the box middle).
        let (dx, dy) = (o[0] - self.centre.0, o[1] - self.centre.1);
        let lo = [
            self.cos * dx + self.sin * dy,
            -self.sin * dx + self.cos * dy,
            o[2] - self.half[2],
        ];
        let ld = [
            self.cos * d[0] + self.sin * d[1],
            -self.sin * d[0] + self.cos * d[1],
            d[2],
        ];
        let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
        let mut axis = 0;
        let mut sign = 1.0;
        for a in 0..3 {
            if ld[a].abs() < 1e-12 {
                if lo[a].abs() > self.half[a] {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / ld[a];
            let (mut ta, mut tb) = ((-self.half[a] - lo[a]) * inv, (self.half[a] - lo[a]) * inv);
            let mut s = -1.0; // entering through the -a face
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
                s = 1.0;
            }
            if ta > t0 {
                t0 = ta;
                axis = a;
                sign = s;
            }
            t1 = t1.min(tb);
        }
        if t0 > t1 || t0 <= 1e-6 {
            return None;
        }
        let n = match axis {
            0 => [sign * self.cos, sign * self.sin, 0.0],
            1 => [-sign * self.sin, sign * self.cos, 0.0],
            _ => [0.0, 0.0, sign],
        };
        Some((t0, n))
    }
}

fn bounding_radius(size: [f32; 3]) -> f64 {
    0.5 * size.iter().map(|&v| (v as f64).powi(2)).sum::<f64>().sqrt()
}

fn cast_boxes(scene: &Scene, t: f64) -> Vec<CastBox> {
    let mut v: Vec<CastBox> = scene
        .objects
        .iter()
        .map(|o| {
            let (s, c) = o.yaw.sin_cos();
            CastBox {
                centre: o.centre_at(t),
                radius: bounding_radius(o.size),
                cos: c,
                sin: s,
                half: o.size.map(|x| x as f64 / 2.0),
                colour: o.class.colour(),
            }
        })
        .collect();
    v.extend(scene.structures.iter().map(|st| {
        let (s, c) = st.yaw.sin_cos();
        CastBox {
            centre: st.centre,
            radius: bounding_radius(st.size),
            cos: c,
            sin: s,
            half: st.size.map(|x| x as f64 / 2.0),
            colour: st.colour,
        }
    }));
    v
}

/// The colour seen along world ray `o + t d` (`d` unit) under `light`, and the distance `t`
/// of the hit (`None`: the ray reaches the sky).
fn trace(
    road: &Road,
    boxes: &[CastBox],
    o: [f64; 3],
    d: [f64; 3],
    light: [f64; 3],
) -> ([u8; 3], Option<f64>) {
    let mut best: Option<(f64, [f64; 3], [u8; 3])> = None;
    for b in boxes {
        if let Some((t, n)) = b.hit(o, d) {
            if best.is_none_or(|(bt, _, _)| t < bt) {
                best = Some((t, n, b.colour));
            }
        }
    }
    if d[2] < -1e-9 {
        let tg = -o[2] / d[2];
        if best.is_none_or(|(bt, _, _)| tg < bt) {
            let c = ground_colour(road, o[0] + tg * d[0], o[1] + tg * d[1]);
            return (fog(c, tg), Some(tg));
        }
    }
    match best {
        Some((t, n, c)) => (fog(shade_towards(c, n, light), t), Some(t)),
        None => (sky(d), None),
    }
}

/// The sky gradient towards unit direction `d`.
fn sky(d: [f64; 3]) -> [u8; 3] {
    let a = d[2].clamp(0.0, 1.0).sqrt();
    let mut out = [0u8; 3];
    for i in 0..3 {
        out[i] = (SKY_HORIZON[i] as f64 * (1.0 - a) + SKY_ZENITH[i] as f64 * a).round() as u8;
    }
    out
}

/// Camera centre and ray direction (world, unit) through sensor pixel `(u, v)`, and the length
/// of the camera-frame ray `((u - cx) / fx, (v - cy) / fy, 1)`: a hit at distance `t` lies at
/// depth `t / length` along the optical axis.
fn world_ray(cam: &Camera, pose: &EgoPose, u: f64, v: f64) -> ([f64; 3], [f64; 3], f64) {
    let c = [
        ((u - cam.cx as f64) / cam.fx as f64) as f32,
        ((v - cam.cy as f64) / cam.fy as f64) as f32,
        1.0,
    ];
    let de = mat_vec(&cam.rotation, c).map(|x| x as f64);
    let n = (de[0] * de[0] + de[1] * de[1] + de[2] * de[2]).sqrt();
    let (sy, cy) = (pose.yaw as f64).sin_cos();
    let d = [
        (cy * de[0] - sy * de[1]) / n,
        (sy * de[0] + cy * de[1]) / n,
        de[2] / n,
    ];
    let (ox, oy) = pose.ego_to_world((cam.translation[0] as f64, cam.translation[1] as f64));
    ([ox, oy, cam.translation[2] as f64], d, n)
}

/// Which image a camera is rendered to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Resolution {
    /// The network input (`out_w x out_h`, through the rig's transform).
    Input,
    /// The full sensor image (`sensor_w x sensor_h`), e.g. to feed the image loader.
    Sensor,
}

/// Renders camera `cam_index` of frame `i`.
pub fn render_camera(
    scene: &Scene,
    i: usize,
    rig: &Rig,
    cam_index: usize,
    res: Resolution,
) -> Result<RgbImage> {
    Ok(render_camera_depth(scene, i, rig, cam_index, res, false)?.0)
}

/// Renders camera `cam_index` of frame `i` and, with `depth`, its depth map: per pixel
/// (row-major, the image's size) the depth in metres along the optical axis of the surface the
/// pixel shows, 0 where it shows the sky. The same rays as the image: exactly what the pixel
/// sees.
pub fn render_camera_depth(
    scene: &Scene,
    i: usize,
    rig: &Rig,
    cam_index: usize,
    res: Resolution,
    depth: bool,
) -> Result<(RgbImage, Vec<f32>)> {
    let pose = *scene
        .poses
        .get(i)
        .ok_or_else(|| Error::invalid(format!("no frame {i}")))?;
    let cam = rig
        .cameras
        .get(cam_index)
        .ok_or_else(|| Error::invalid(format!("rig has no camera {cam_index}")))?;
    let mut boxes = cast_boxes(scene, scene.time(i) as f64);
    // Cull boxes entirely behind the camera's image plane (sphere test against the optical
    // axis); they cannot be hit by any ray of this camera (all rays have positive camera z).
    let (o, axis, _) = world_ray(cam, &pose, cam.cx as f64, cam.cy as f64);
    boxes.retain(|b| {
        let (dx, dy, dz) = (b.centre.0 - o[0], b.centre.1 - o[1], b.half[2] - o[2]);
        dx * axis[0] + dy * axis[1] + dz * axis[2] > -b.radius
    });
    let t = &rig.transform;
    let (w, h) = match res {
        Resolution::Input => (t.out_w, t.out_h),
        Resolution::Sensor => (t.sensor_w, t.sensor_h),
    };
    let mut img = RgbImage::new(w, h);
    let light = scene.config.lighting.sun;
    let exposure = scene.config.lighting.exposure;
    let mut depths = if depth {
        vec![0f32; w as usize * h as usize]
    } else {
        Vec::new()
    };
    for y in 0..h {
        for x in 0..w {
            let (u, v) = match res {
                Resolution::Input => {
                    let (u, v) = t.input_to_sensor(x as f32 + 0.5, y as f32 + 0.5);
                    (u as f64, v as f64)
                }
                Resolution::Sensor => (x as f64 + 0.5, y as f64 + 0.5),
            };
            let (o, d, len) = world_ray(cam, &pose, u, v);
            let (mut c, t) = trace(&scene.road, &boxes, o, d, light);
            if exposure != 1.0 {
                c = c.map(|v| (f32::from(v) * exposure).round().clamp(0.0, 255.0) as u8);
            }
            img.put_pixel(x, y, Rgb(c));
            if let (Some(t), Some(px)) = (t, depths.get_mut(y as usize * w as usize + x as usize)) {
                *px = (t / len) as f32;
            }
        }
    }
    Ok((img, depths))
}

/// Renders all cameras of frame `i` at the network input size.
pub fn render_frame(scene: &Scene, i: usize, rig: &Rig) -> Result<Vec<RgbImage>> {
    (0..rig.cameras.len())
        .map(|c| render_camera(scene, i, rig, c, Resolution::Input))
        .collect()
}

/// A 3 x 2 mosaic of six camera images: front-left, front, front-right on top and back-right,
/// back, back-left below (a panorama seen from the car) when the cameras carry the nuScenes
/// names, else the images in rig order, three per row.
pub fn mosaic(images: &[RgbImage], rig: &Rig) -> Result<RgbImage> {
    let first = images
        .first()
        .ok_or_else(|| Error::invalid("mosaic: no images"))?;
    let (w, h) = first.dimensions();
    if images.iter().any(|im| im.dimensions() != (w, h)) {
        return Err(Error::invalid("mosaic: images differ in size"));
    }
    let names = [
        "CAM_FRONT_LEFT",
        "CAM_FRONT",
        "CAM_FRONT_RIGHT",
        "CAM_BACK_RIGHT",
        "CAM_BACK",
        "CAM_BACK_LEFT",
    ];
    let by_name: Option<Vec<usize>> = names
        .iter()
        .map(|n| rig.cameras.iter().position(|c| c.name == *n))
        .collect();
    let order: Vec<usize> = match by_name {
        Some(o) if images.len() == 6 => o,
        _ => (0..images.len()).collect(),
    };
    let cols = 3u32.min(images.len() as u32);
    let rows = (images.len() as u32).div_ceil(cols);
    let gap = 2;
    let mut out = RgbImage::from_pixel(
        cols * w + (cols - 1) * gap,
        rows * h + (rows - 1) * gap,
        Rgb([0, 0, 0]),
    );
    for (k, &idx) in order.iter().enumerate() {
        let (cx, cy) = (k as u32 % cols, k as u32 / cols);
        image::imageops::replace(
            &mut out,
            &images[idx],
            (cx * (w + gap)) as i64,
            (cy * (h + gap)) as i64,
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::classes::ObjectClass;
    use crate::scene::{SceneConfig, SceneObject};

    fn empty_scene() -> Scene {
        let mut s = Scene::generate(
            11,
            &SceneConfig {
                frames: 2,
                ..SceneConfig::default()
            },
        );
        s.objects.clear();
        s.structures.clear();
        s
    }

    /// [`empty_scene`] with one car 12 m ahead of the first pose, facing along it.
    fn car_ahead() -> (Scene, EgoPose) {
        let mut scene = empty_scene();
        let pose = scene.poses[0];
        scene.objects.push(SceneObject {
            class: ObjectClass::Car,
            centre: pose.ego_to_world((12.0, 0.0)),
            size: [4.0, 2.0, 1.6],
            yaw: pose.yaw as f64,
            velocity: (0.0, 0.0),
        });
        (scene, pose)
    }

    #[test]
    fn a_box_ahead_appears_at_its_projected_pixel_with_its_colour() {
        let (mut scene, pose) = car_ahead();
        let rig = Rig::nuscenes_like(352, 128);
        let img = render_camera(&scene, 0, &rig, 0, Resolution::Input).unwrap();
        // The rear face of the car is at ego x = 10, facing the ego (normal = -heading).
        let (u, v, _) = rig.cameras[0].project([10.0, 0.0, 0.8]).unwrap();
        let (ui, vi) = rig.transform.sensor_to_input(u, v);
        let px = img.get_pixel(ui as u32, vi as u32).0;
        let (sy, cy) = (pose.yaw as f64).sin_cos();
        let face = shade(ObjectClass::Car.colour(), [-cy, -sy, 0.0]);
        let want = fog(face, 10.0 - 1.7); // distance ~ 8.3 m along the optical axis
        for ch in 0..3 {
            assert!(
                (px[ch] as i32 - want[ch] as i32).abs() <= 1,
                "{px:?} vs {want:?}"
            );
        }
        // Ground 7 m ahead in the ego lane (the nearest the cropped image sees) is asphalt
        // (ego is at a lane centre, no paint there), within the texture amplitude and fog.
        let (u, v, _) = rig.cameras[0].project([7.0, 0.0, 0.0]).unwrap();
        let (ui, vi) = rig.transform.sensor_to_input(u, v);
        let px = img.get_pixel(ui as u32, vi as u32).0;
        let road_col = fog(ASPHALT, 5.5);
        for ch in 0..3 {
            assert!(
                (px[ch] as i32 - road_col[ch] as i32).abs() <= GROUND_NOISE + 1,
                "{px:?} vs {road_col:?}"
            );
        }
        // The top row of the front image looks at the sky or far away: it is bright.
        let top = img.get_pixel(2, 0).0;
        assert!(top[2] > 150, "{top:?}");
        // Without the car the same pixel shows the road.
        scene.objects.clear();
        let img2 = render_camera(&scene, 0, &rig, 0, Resolution::Input).unwrap();
        let (u, v, _) = rig.cameras[0].project([10.0, 0.0, 0.8]).unwrap();
        let (ui, vi) = rig.transform.sensor_to_input(u, v);
        assert_ne!(img2.get_pixel(ui as u32, vi as u32).0, want);
    }

    #[test]
    fn depth_is_the_distance_along_the_optical_axis_of_what_the_pixel_shows() {
        let (scene, _) = car_ahead();
        let rig = Rig::nuscenes_like(352, 128);
        let (img, depth) =
            render_camera_depth(&scene, 0, &rig, 0, Resolution::Input, true).unwrap();
        assert_eq!(
            img,
            render_camera(&scene, 0, &rig, 0, Resolution::Input).unwrap()
        );
        assert_eq!(depth.len(), (img.width() * img.height()) as usize);
        let at = |p: [f32; 3]| {
            let (u, v, z) = rig.cameras[0].project(p).unwrap();
            let (ui, vi) = rig.transform.sensor_to_input(u, v);
            (depth[vi as usize * img.width() as usize + ui as usize], z)
        };
        // The car's rear face (ego x = 10) faces the front camera square on: the same depth
        // over the face, whatever the pixel's ray.
        let (d, z) = at([10.0, 0.0, 0.8]);
        assert!((d - z).abs() < 0.01, "rear face: depth {d}, projected {z}");
        let (d, z) = at([10.0, 0.5, 1.2]);
        assert!((d - z).abs() < 0.01, "rear face: depth {d}, projected {z}");
        // Ground 7 m ahead: within the pixel's footprint of the projected depth.
        let (d, z) = at([7.0, 0.0, 0.0]);
        assert!((d - z).abs() < 0.2, "ground: depth {d}, projected {z}");
        // The top-left pixel looks at the sky: no depth.
        assert_eq!(depth[0], 0.0);
        // Without depth asked for: no map.
        let (_, none) = render_camera_depth(&scene, 0, &rig, 0, Resolution::Input, false).unwrap();
        assert!(none.is_empty());
    }

    #[test]
    fn lighting_changes_shading_and_exposure_and_the_default_changes_nothing() {
        let (mut scene, pose) = car_ahead();
        let rig = Rig::nuscenes_like(176, 64);
        let base = render_camera(&scene, 0, &rig, 0, Resolution::Input).unwrap();
        scene.config.lighting = crate::scene::Lighting {
            sun: LIGHT,
            exposure: 1.0,
        };
        assert_eq!(
            render_camera(&scene, 0, &rig, 0, Resolution::Input).unwrap(),
            base
        );
        scene.config.lighting.exposure = 0.5;
        let dark = render_camera(&scene, 0, &rig, 0, Resolution::Input).unwrap();
        for (a, b) in base.pixels().zip(dark.pixels()) {
            for ch in 0..3 {
                assert_eq!(b[ch], (f32::from(a[ch]) * 0.5).round() as u8);
            }
        }
        // The sun behind the car: its rear face is shaded darker than under the default sun.
        scene.config.lighting = crate::scene::Lighting {
            sun: [1.0, 0.0, 0.0],
            exposure: 1.0,
        };
        let (sy, cy) = (pose.yaw as f64).sin_cos();
        let n = [-cy, -sy, 0.0];
        let c = ObjectClass::Car.colour();
        assert!(shade_towards(c, n, [cy, sy, 0.0])[0] < shade(c, n)[0]);
    }

    #[test]
    fn sidewalk_pixels_get_sidewalk_colour() {
        let scene = empty_scene();
        let pose = scene.poses[0];
        let road = &scene.road;
        // A point 8 m ahead in the middle of the right sidewalk.
        let (s_e, _) = road.to_road((pose.x as f64, pose.y as f64));
        let target = road.to_world(s_e + 9.0, -road.right_w() - road.sidewalk / 2.0);
        let (ex, ey) = pose.world_to_ego(target);
        let rig = Rig::nuscenes_like(704, 256);
        // The front-right camera sees it (about -30 degrees off the axis at short range);
        // try both front cameras and take the one it projects into.
        let t = rig.transform;
        let mut checked = false;
        for ci in [0, 1] {
            if let Some((u, v, _)) = rig.cameras[ci].project([ex as f32, ey as f32, 0.0]) {
                let (ui, vi) = t.sensor_to_input(u, v);
                if ui >= 0.0 && vi >= 0.0 && ui < t.out_w as f32 && vi < t.out_h as f32 {
                    let img = render_camera(&scene, 0, &rig, ci, Resolution::Input).unwrap();
                    let px = img.get_pixel(ui as u32, vi as u32).0;
                    let want = fog(SIDEWALK, 9.0);
                    for ch in 0..3 {
                        assert!((px[ch] as i32 - want[ch] as i32).abs() <= GROUND_NOISE + 2);
                    }
                    checked = true;
                    break;
                }
            }
        }
        assert!(checked);
    }

    #[test]
    fn mosaic_layout() {
        let rig = Rig::nuscenes_like(32, 12);
        let imgs: Vec<RgbImage> = (0..6)
            .map(|i| RgbImage::from_pixel(32, 12, Rgb([i as u8 * 10, 0, 0])))
            .collect();
        let m = mosaic(&imgs, &rig).unwrap();
        assert_eq!(m.dimensions(), (3 * 32 + 4, 2 * 12 + 2));
        // Top left is CAM_FRONT_LEFT (rig index 5), top middle CAM_FRONT (0), bottom left
        // CAM_BACK_RIGHT (2).
        assert_eq!(m.get_pixel(0, 0).0[0], 50);
        assert_eq!(m.get_pixel(40, 0).0[0], 0);
        assert_eq!(m.get_pixel(0, 20).0[0], 20);
    }
}
