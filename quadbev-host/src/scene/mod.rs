//! Synthetic driving scenes (deterministic from a seed) and real image input.
//!
//! ```no_run
//! use quadbev_host::rig::Rig;
//! use quadbev_host::scene::{Scene, SceneConfig};
//! let scene = Scene::generate(7, &SceneConfig::default());
//! let rig = Rig::nuscenes_like(176, 64);
//! let frame = scene.frame(0, &rig).unwrap();
//! assert_eq!(frame.images.len(), 6);
//! let tensor = quadbev_host::scene::input::to_input_tensor(&frame.images).unwrap();
//! ```
//!
//! A [`Scene`] is a world: a road ([`road::Road`]) with lanes, markings, sidewalks and an
//! optional carpark, buildings and trees beside it, cuboid objects of the 10 nuScenes classes
//! moving at constant velocity, and the ego driving along its lane at constant speed, one
//! [`EgoPose`] every `dt` seconds. [`Scene::frame`] renders the rig's cameras at that pose
//! ([`render`]) and computes the frame's ground truth ([`gt`]), all in that frame's ego frame.
//! Class lists and mappings: [`classes`].

pub mod classes;
pub mod dataset;
pub mod gt;
pub mod input;
pub mod render;
pub mod rng;
pub mod road;
pub mod splits;
pub mod write;

use image::RgbImage;

use crate::bev::{BevGrid, EgoPose};
use crate::rig::Rig;
use crate::Result;
use classes::ObjectClass;
use gt::{GroundTruth, VoxelGrid};
use quadbev_rng::SplitMix64;
use road::{Carpark, Road};

/// What to generate, and on which grids to write the ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneConfig {
    /// Number of frames (ego poses).
    pub frames: usize,
    /// Time between frames, seconds.
    pub dt: f32,
    /// Number of objects to try to place (placement skips overlapping ones).
    pub objects: usize,
    /// Allow a gently curved road (radius >= 250 m); else straight.
    pub curved: bool,
    /// Probability of a carpark beside the road.
    pub carpark_chance: f32,
    /// Grid of the map layers (BEVFusion: [-50, 50] at 0.5 m).
    pub map_grid: BevGrid,
    /// Occupancy voxel grid (Occ3D: [-40, 40]^2 x [-1, 5.4] at 0.4 m).
    pub occ_grid: VoxelGrid,
    /// Boxes are listed when their centre lies within this square (|x|, |y| <= range).
    pub box_range: f32,
    /// Lane polylines are clipped to this square.
    pub lane_range: f32,
    /// Sun direction and exposure of the rendering.
    pub lighting: Lighting,
}

/// How a scene is lit: faces are shaded by the sun direction, and every pixel's colour is
/// scaled by the exposure (1: the colours as they are).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lighting {
    /// Unit direction towards the sun, world frame.
    pub sun: [f64; 3],
    /// Colour scale, > 0.
    pub exposure: f32,
}

impl Default for Lighting {
    fn default() -> Self {
        Lighting {
            sun: render::LIGHT,
            exposure: 1.0,
        }
    }
}

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            frames: 8,
            dt: 0.5,
            objects: 30,
            curved: true,
            carpark_chance: 0.5,
            map_grid: BevGrid {
                x_min: -50.0,
                x_max: 50.0,
                y_min: -50.0,
                y_max: 50.0,
                z_min: -5.0,
                z_max: 3.0,
                cell: 0.5,
            },
            occ_grid: VoxelGrid::occ3d(),
            box_range: 51.2,
            lane_range: 50.0,
            lighting: Lighting::default(),
        }
    }
}

impl SceneConfig {
    /// The default scene content with `frames` frames and the ground truth on the network's
    /// own grids: the map layers on its map head's grid, the occupancy on its occupancy head's
    /// grid (`z_bins` layers), boxes and lanes within its BEV grid (the largest centred square
    /// it holds). What `quadbev eval` and the training data compare the heads with.
    pub fn for_network(cfg: &crate::graph::NetConfig, frames: usize) -> SceneConfig {
        let b = &cfg.bev;
        let half = [-b.x_min, b.x_max, -b.y_min, b.y_max]
            .into_iter()
            .fold(f32::INFINITY, f32::min)
            .max(0.0);
        let o = &cfg.occ.grid;
        let z_bins = cfg.occ.z_bins.max(1);
        SceneConfig {
            frames,
            map_grid: cfg.map.grid.bev_grid(),
            occ_grid: VoxelGrid {
                x_min: o.x_min,
                y_min: o.y_min,
                z_min: o.z_min,
                cell_xy: o.cell,
                cell_z: (o.z_max - o.z_min) / z_bins as f32,
                nx: o.nx(),
                ny: o.ny(),
                nz: z_bins,
            },
            box_range: half,
            lane_range: half,
            ..SceneConfig::default()
        }
    }

    /// [`SceneConfig::for_network`] with the content varied by `seed` (a stream of its own,
    /// so the scene drawn from the same seed is still deterministic): 8 to 60 objects to place,
    /// a curved road in 70 % of scenes, a carpark never, sometimes or always (chance 0, 0.5 or
    /// 1), and the sun anywhere in azimuth at 15 to 75 degrees elevation with exposure 0.6 to
    /// 1.25. What the training data and `quadbev eval` draw, so held-out scenes differ from
    /// the training ones in more than the seed of one layout.
    pub fn varied(seed: u64, cfg: &crate::graph::NetConfig, frames: usize) -> SceneConfig {
        let mut r = SplitMix64::new(seed ^ 0x7a5c_e11e_d0c0_ffee);
        let objects = r.range_usize(8, 61);
        let curved = r.chance(0.7);
        let carpark_chance = [0.0, 0.5, 1.0][r.below(3)];
        let az = r.range_f64(0.0, 2.0 * std::f64::consts::PI);
        let el = r.range_f64(15f64.to_radians(), 75f64.to_radians());
        let exposure = r.range(0.6, 1.25);
        SceneConfig {
            objects,
            curved,
            carpark_chance,
            lighting: Lighting {
                sun: [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()],
                exposure,
            },
            ..SceneConfig::for_network(cfg, frames)
        }
    }
}

/// A moving cuboid object (world frame, at time 0).
#[derive(Clone, Debug, PartialEq)]
pub struct SceneObject {
    /// Detection class.
    pub class: ObjectClass,
    /// Footprint centre at time 0, world metres.
    pub centre: (f64, f64),
    /// `[length, width, height]`, metres; the box stands on the ground (z from 0 to height).
    pub size: [f32; 3],
    /// Heading in the world, radians (length along the heading).
    pub yaw: f64,
    /// Constant world velocity, m/s.
    pub velocity: (f64, f64),
}

impl SceneObject {
    /// Footprint centre at time `t` seconds.
    pub fn centre_at(&self, t: f64) -> (f64, f64) {
        (
            self.centre.0 + self.velocity.0 * t,
            self.centre.1 + self.velocity.1 * t,
        )
    }

    fn radius(&self) -> f64 {
        0.5 * ((self.size[0] as f64).powi(2) + (self.size[1] as f64).powi(2)).sqrt()
    }
}

/// Kinds of static structure beside the road.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StructureKind {
    /// A building (occupancy: manmade).
    Building,
    /// A tree, drawn as a box (occupancy: vegetation).
    Tree,
}

/// A static box that is not a detection target.
#[derive(Clone, Debug, PartialEq)]
pub struct Structure {
    /// Kind.
    pub kind: StructureKind,
    /// Footprint centre, world metres.
    pub centre: (f64, f64),
    /// `[length, width, height]`, metres.
    pub size: [f32; 3],
    /// Heading, radians.
    pub yaw: f64,
    /// Colour before shading.
    pub colour: [u8; 3],
}

/// A generated scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// The seed it was generated from.
    pub seed: u64,
    /// The configuration.
    pub config: SceneConfig,
    /// The road.
    pub road: Road,
    /// Objects (detection targets).
    pub objects: Vec<SceneObject>,
    /// Buildings and trees.
    pub structures: Vec<Structure>,
    /// Ego pose of each frame.
    pub poses: Vec<EgoPose>,
}

/// One rendered frame.
#[derive(Clone, Debug)]
pub struct Frame {
    /// One image per rig camera, at the rig's network input size.
    pub images: Vec<RgbImage>,
    /// Ego pose in the world.
    pub pose: EgoPose,
    /// Time since the first frame, seconds.
    pub time: f32,
    /// Ground truth in this frame's ego frame.
    pub gt: GroundTruth,
}

/// Ego length and width for keeping objects clear of it, metres.
const EGO_RADIUS: f64 = 3.0;

impl Scene {
    /// Generates a scene from `seed`. The same seed and config give the same scene.
    pub fn generate(seed: u64, config: &SceneConfig) -> Scene {
        let mut rng = SplitMix64::new(seed);
        let lanes_right = rng.range_usize(1, 3);
        let lanes_left = rng.range_usize(1, 3);
        let lane_width = rng.range(3.2, 3.7) as f64;
        let curvature = if config.curved && rng.chance(0.6) {
            let r = rng.range(250.0, 800.0) as f64;
            if rng.chance(0.5) {
                1.0 / r
            } else {
                -1.0 / r
            }
        } else {
            0.0
        };
        let ego_speed = rng.range(4.0, 11.0) as f64;
        let duration = config.frames.saturating_sub(1) as f64 * config.dt as f64;
        let s_end = ego_speed * duration;
        let crossing_s = if rng.chance(0.8) {
            Some(rng.range(12.0, 40.0) as f64 + s_end)
        } else {
            None
        };
        let carpark = if rng.chance(config.carpark_chance) {
            let s0 = rng.range(-40.0, 20.0) as f64;
            Some(Carpark {
                s0,
                s1: s0 + rng.range(20.0, 40.0) as f64,
                left: rng.chance(0.5),
                depth: rng.range(12.0, 25.0) as f64,
            })
        } else {
            None
        };
        let road = Road {
            origin: (
                rng.range(-100.0, 100.0) as f64,
                rng.range(-100.0, 100.0) as f64,
            ),
            heading0: rng.range(-std::f32::consts::PI, std::f32::consts::PI) as f64,
            curvature,
            lanes_right,
            lanes_left,
            lane_width,
            sidewalk: rng.range(2.0, 3.5) as f64,
            crossing_s,
            carpark,
        };
        // Ego: lane 0 of its direction (or the outer one), constant speed along s.
        let ego_l = road.right_lane_centre(rng.range_usize(0, lanes_right));
        let poses: Vec<EgoPose> = (0..config.frames)
            .map(|i| {
                let s = ego_speed * i as f64 * config.dt as f64;
                let (x, y) = road.to_world(s, ego_l);
                EgoPose {
                    x: x as f32,
                    y: y as f32,
                    yaw: road.heading(s) as f32,
                }
            })
            .collect();
        let times: Vec<f64> = (0..config.frames)
            .map(|i| i as f64 * config.dt as f64)
            .collect();
        let mut scene = Scene {
            seed,
            config: config.clone(),
            road,
            objects: Vec::new(),
            structures: Vec::new(),
            poses,
        };
        scene.place_structures(&mut rng, -80.0, s_end + 90.0);
        for _ in 0..config.objects {
            for _try in 0..20 {
                let obj = scene.propose_object(&mut rng, -50.0, s_end + 55.0);
                if scene.is_clear(&obj, &times) {
                    scene.objects.push(obj);
                    break;
                }
            }
        }
        scene
    }

    fn place_structures(&mut self, rng: &mut SplitMix64, s_lo: f64, s_hi: f64) {
        let road = self.road.clone();
        for left in [false, true] {
            let edge = if left { road.left_w() } else { road.right_w() } + road.sidewalk;
            let mut s = s_lo + rng.range(0.0, 10.0) as f64;
            while s < s_hi {
                let in_carpark = road
                    .carpark
                    .is_some_and(|c| c.left == left && s > c.s0 - 15.0 && s < c.s1 + 15.0);
                if rng.chance(0.35) || in_carpark {
                    // A tree on the verge.
                    let off = edge + rng.range(1.0, 3.0) as f64;
                    let sz = rng.range(1.5, 3.0);
                    let (x, y) = road.to_world(s, if left { off } else { -off });
                    if !in_carpark || !road.in_carpark(s, if left { off } else { -off }) {
                        self.structures.push(Structure {
                            kind: StructureKind::Tree,
                            centre: (x, y),
                            size: [sz, sz, rng.range(3.0, 7.0)],
                            yaw: road.heading(s),
                            colour: [
                                25 + rng.range_usize(0, 20) as u8,
                                95 + rng.range_usize(0, 40) as u8,
                                30 + rng.range_usize(0, 20) as u8,
                            ],
                        });
                    }
                    s += rng.range(6.0, 14.0) as f64;
                } else {
                    let len = rng.range(8.0, 20.0);
                    let depth = rng.range(6.0, 12.0);
                    let off = edge + rng.range(4.0, 8.0) as f64 + depth as f64 / 2.0;
                    let (x, y) = road.to_world(s + len as f64 / 2.0, if left { off } else { -off });
                    let g = rng.range_usize(110, 190) as u8;
                    self.structures.push(Structure {
                        kind: StructureKind::Building,
                        centre: (x, y),
                        size: [len, depth, rng.range(4.0, 16.0)],
                        yaw: road.heading(s + len as f64 / 2.0),
                        colour: [g, (g as f32 * 0.92) as u8, (g as f32 * 0.85) as u8],
                    });
                    s += len as f64 + rng.range(2.0, 8.0) as f64;
                }
            }
        }
    }

    fn propose_object(&self, rng: &mut SplitMix64, s_lo: f64, s_hi: f64) -> SceneObject {
        use ObjectClass::*;
        let r = &self.road;
        let weights: [(ObjectClass, f32); 10] = [
            (Car, 0.38),
            (Truck, 0.07),
            (ConstructionVehicle, 0.03),
            (Bus, 0.04),
            (Trailer, 0.03),
            (Barrier, 0.08),
            (Motorcycle, 0.04),
            (Bicycle, 0.05),
            (Pedestrian, 0.18),
            (TrafficCone, 0.10),
        ];
        let mut pick = rng.next_f32() * weights.iter().map(|w| w.1).sum::<f32>();
        let mut class = Car;
        for (c, w) in weights {
            if pick < w {
                class = c;
                break;
            }
            pick -= w;
        }
        let m = class.mean_size();
        let k = rng.range(0.9, 1.1);
        let size = [
            m[0] * k,
            m[1] * rng.range(0.93, 1.07),
            m[2] * rng.range(0.93, 1.07),
        ];
        let s = rng.range(s_lo as f32, s_hi as f32) as f64;
        let half_w = size[1] as f64 / 2.0;
        // (lateral offset, heading relative to the road, speed along the heading)
        let (l, rel_yaw, speed) = match class {
            Car | Truck | Bus | Trailer | ConstructionVehicle | Motorcycle => {
                let parked = class == Car && rng.chance(0.25);
                let slow = matches!(class, ConstructionVehicle | Trailer);
                if parked {
                    if let Some(c) = r.carpark.filter(|_| rng.chance(0.6)) {
                        let edge = if c.left { r.left_w() } else { r.right_w() } + r.sidewalk;
                        let off = edge + rng.range(3.0, c.depth as f32 - 3.0) as f64;
                        let s = rng.range(c.s0 as f32 + 3.0, c.s1 as f32 - 3.0) as f64;
                        let l = if c.left { off } else { -off };
                        let side = if rng.chance(0.5) {
                            0.0
                        } else {
                            std::f64::consts::PI
                        };
                        let yaw = r.heading(s) + std::f64::consts::FRAC_PI_2 + side;
                        return self.object_at(class, size, s, l, yaw, 0.0);
                    }
                    if rng.chance(0.5) {
                        (r.left_w() - half_w - 0.2, std::f64::consts::PI, 0.0)
                    } else {
                        (-r.right_w() + half_w + 0.2, 0.0, 0.0)
                    }
                } else {
                    let speed = if slow {
                        rng.range(0.0, 3.0)
                    } else {
                        rng.range(2.0, 12.0)
                    } as f64;
                    let jitter = rng.range(-0.03, 0.03) as f64;
                    if rng.chance(0.5) {
                        let lane = rng.range_usize(0, r.lanes_right);
                        (r.right_lane_centre(lane), jitter, speed)
                    } else {
                        let lane = rng.range_usize(0, r.lanes_left);
                        (
                            r.left_lane_centre(lane),
                            std::f64::consts::PI + jitter,
                            speed,
                        )
                    }
                }
            }
            Pedestrian => {
                let crossing = r.crossing_s.filter(|_| rng.chance(0.3));
                if let Some(c) = crossing {
                    let l = rng.range(-r.right_w() as f32, r.left_w() as f32) as f64;
                    let s = c + rng.range(0.5, 3.5) as f64;
                    let dir = if rng.chance(0.5) { 1.0 } else { -1.0 };
                    return self.object_at(
                        class,
                        size,
                        s,
                        l,
                        r.heading(s) + dir * std::f64::consts::FRAC_PI_2,
                        rng.range(0.8, 1.6) as f64,
                    );
                }
                let left = rng.chance(0.5);
                let off = rng.range(0.4, r.sidewalk as f32 - 0.4) as f64;
                let l = if left {
                    r.left_w() + off
                } else {
                    -r.right_w() - off
                };
                let back = if rng.chance(0.5) {
                    std::f64::consts::PI
                } else {
                    0.0
                };
                (l, back, rng.range(0.0, 1.6) as f64)
            }
            Bicycle => {
                if rng.chance(0.5) {
                    (-r.right_w() + 0.8, 0.0, rng.range(2.0, 6.0) as f64)
                } else {
                    let off = r.sidewalk * 0.5;
                    (-r.right_w() - off, 0.0, 0.0)
                }
            }
            TrafficCone => {
                let lines = r.lane_lines();
                let line = lines[rng.range_usize(0, lines.len())];
                (line.l + rng.range(-0.3, 0.3) as f64, 0.0, 0.0)
            }
            Barrier => {
                let left = rng.chance(0.5);
                let l = if left {
                    r.left_w() + r.sidewalk + 0.5
                } else {
                    -r.right_w() - r.sidewalk - 0.5
                };
                (l, 0.0, 0.0)
            }
        };
        let yaw = r.heading(s) + rel_yaw;
        self.object_at(class, size, s, l, yaw, speed)
    }

    fn object_at(
        &self,
        class: ObjectClass,
        size: [f32; 3],
        s: f64,
        l: f64,
        yaw: f64,
        speed: f64,
    ) -> SceneObject {
        let (sy, cy) = yaw.sin_cos();
        SceneObject {
            class,
            centre: self.road.to_world(s, l),
            size,
            yaw,
            velocity: (speed * cy, speed * sy),
        }
    }

    /// No overlap with placed objects, structures or the ego at any frame time.
    fn is_clear(&self, obj: &SceneObject, times: &[f64]) -> bool {
        let r = obj.radius();
        for &t in times {
            let p = obj.centre_at(t);
            let i = (t / self.config.dt.max(1e-6) as f64).round() as usize;
            if let Some(e) = self.poses.get(i) {
                let d = ((p.0 - e.x as f64).powi(2) + (p.1 - e.y as f64).powi(2)).sqrt();
                if d < r + EGO_RADIUS + 0.5 {
                    return false;
                }
            }
            for o in &self.objects {
                let q = o.centre_at(t);
                let d = ((p.0 - q.0).powi(2) + (p.1 - q.1).powi(2)).sqrt();
                if d < r + o.radius() + 0.3 {
                    return false;
                }
            }
        }
        self.structures.iter().all(|s| {
            let rs = 0.5 * ((s.size[0] as f64).powi(2) + (s.size[1] as f64).powi(2)).sqrt();
            times.iter().all(|&t| {
                let p = obj.centre_at(t);
                ((p.0 - s.centre.0).powi(2) + (p.1 - s.centre.1).powi(2)).sqrt() > r + rs
            })
        })
    }

    /// Time of frame `i`, seconds.
    pub fn time(&self, i: usize) -> f32 {
        i as f32 * self.config.dt
    }

    /// Renders frame `i` through `rig` and computes its ground truth.
    pub fn frame(&self, i: usize, rig: &Rig) -> Result<Frame> {
        let pose = *self.poses.get(i).ok_or_else(|| {
            crate::Error::invalid(format!(
                "scene has {} frames, frame {i} requested",
                self.poses.len()
            ))
        })?;
        rig.validate()?;
        Ok(Frame {
            images: render::render_frame(self, i, rig)?,
            pose,
            time: self.time(i),
            gt: gt::ground_truth(self, i)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_config() -> SceneConfig {
        SceneConfig {
            frames: 3,
            occ_grid: VoxelGrid {
                nx: 50,
                ny: 50,
                nz: 8,
                cell_xy: 1.6,
                cell_z: 0.8,
                ..VoxelGrid::occ3d()
            },
            map_grid: BevGrid {
                cell: 2.0,
                ..SceneConfig::default().map_grid
            },
            ..SceneConfig::default()
        }
    }

    #[test]
    fn generation_is_deterministic_and_seed_dependent() {
        let c = SceneConfig::default();
        let a = Scene::generate(3, &c);
        let b = Scene::generate(3, &c);
        assert_eq!(a, b);
        let other = Scene::generate(4, &c);
        assert_ne!(a, other);
        assert!(a.objects.len() > 10, "{} objects placed", a.objects.len());
        assert_eq!(a.poses.len(), 8);
        // Rendering and ground truth are deterministic too.
        let rig = Rig::nuscenes_like(176, 64);
        let c = small_config();
        let s = Scene::generate(5, &c);
        let f1 = s.frame(1, &rig).unwrap();
        let f2 = Scene::generate(5, &c).frame(1, &rig).unwrap();
        assert_eq!(f1.images, f2.images);
        assert_eq!(f1.gt, f2.gt);
        assert!(s.frame(3, &rig).is_err());
    }

    #[test]
    fn ego_drives_along_its_lane_and_objects_keep_clear() {
        for seed in 0..10 {
            let s = Scene::generate(seed, &SceneConfig::default());
            for (i, p) in s.poses.iter().enumerate() {
                let (_, l) = s.road.to_road((p.x as f64, p.y as f64));
                assert!(l < 0.0 && l > -s.road.right_w(), "seed {seed} frame {i}");
                for o in &s.objects {
                    let c = o.centre_at(s.time(i) as f64);
                    let d = ((c.0 - p.x as f64).powi(2) + (c.1 - p.y as f64).powi(2)).sqrt();
                    assert!(d > EGO_RADIUS, "seed {seed}: {:?} too close", o.class);
                }
            }
            // Consecutive poses are dt * speed apart and the ego moves forward (+x).
            let (a, b) = (s.poses[0], s.poses[1]);
            let step = ((b.x - a.x).powi(2) + (b.y - a.y).powi(2)).sqrt();
            assert!(step > 1.9 && step < 5.6, "{step}");
            let fwd = (b.x - a.x) * a.yaw.cos() + (b.y - a.y) * a.yaw.sin();
            assert!(fwd > 0.99 * step);
        }
    }

    #[test]
    fn frame_images_become_network_inputs() {
        let rig = Rig::nuscenes_like(176, 64);
        let f = Scene::generate(9, &small_config()).frame(0, &rig).unwrap();
        assert_eq!(f.images.len(), 6);
        assert!(f.images.iter().all(|im| im.dimensions() == (176, 64)));
        let x = input::to_input_tensor(&f.images).unwrap();
        let u = input::to_u8_tensor(&f.images).unwrap();
        assert_eq!(x.len(), 6 * 3 * 64 * 176);
        assert_eq!(u.len(), x.len());
        // Every value is (pixel - mean) / std of its channel.
        let plane = 64 * 176;
        for (k, (a, b)) in x.iter().zip(&u).enumerate().step_by(101) {
            let c = (k / plane) % 3;
            let want = (*b as f32 - input::IMAGENET_MEAN[c]) / input::IMAGENET_STD[c];
            assert_eq!(*a, want);
        }
        // The images are not blank: a road scene has sky, ground and objects.
        let distinct: std::collections::HashSet<[u8; 3]> =
            f.images[0].pixels().map(|p| p.0).collect();
        assert!(distinct.len() > 20, "{}", distinct.len());
        // Top rows are sky-bright, bottom rows are ground-dark (asphalt in front).
        let top = f.images[0].get_pixel(88, 0).0;
        let bottom = f.images[0].get_pixel(88, 63).0;
        assert!(
            top.iter().map(|&v| v as u32).sum::<u32>()
                > bottom.iter().map(|&v| v as u32).sum::<u32>()
        );
        assert_eq!(f.pose, Scene::generate(9, &small_config()).poses[0]);
        assert_eq!(f.gt.map.data.len(), 6 * 50 * 50);
        assert_eq!(f.gt.occupancy.data.len(), 50 * 50 * 8);
    }
}
