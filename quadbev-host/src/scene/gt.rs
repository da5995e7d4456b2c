//! Ground truth of a frame, all in that frame's ego frame (x forward, y left, z up, ground at
//! z = 0):
//!
//! - boxes: centre `[x, y, z]` (z = half the height: the box centre), size `[length, width,
//!   height]`, yaw (radians, counter-clockwise from ego x, in `(-pi, pi]`), class, and velocity
//!   `[vx, vy]`: the object's world velocity (m/s) expressed in the ego frame (as nuScenes'
//!   annotations, not relative to the moving ego). Listed when the centre is within
//!   `box_range` of the ego in x and y.
//! - lanes: one polyline per painted line (points every 1 m, ego frame, z = 0), clipped to
//!   `lane_range` and split where the line is interrupted by the pedestrian crossing, with its
//!   [`LaneKind`].
//! - map: the 6 BEVFusion layers (multi-label 0/1), `[6][ny][nx]` on the config's map grid,
//!   decided at each cell centre; dividers are widened to half a cell either side.
//! - occupancy: `[nz][ny][nx]` Occ3D classes on the config's voxel grid: the voxel layer that
//!   contains z = 0 gets the ground class (driveable_surface, sidewalk or terrain), voxels
//!   whose centre lies inside an object or structure get its class, everything else is free
//!   (17), including voxels below the ground layer (Occ3D leaves those unobserved).

use crate::bev::{BevGrid, EgoPose};
use crate::scene::classes::{
    LaneKind, ObjectClass, MAP_CARPARK, MAP_CLASSES, MAP_DIVIDER, MAP_DRIVABLE, MAP_PED_CROSSING,
    MAP_STOP_LINE, MAP_WALKWAY, OCC_DRIVEABLE, OCC_FREE, OCC_MANMADE, OCC_SIDEWALK, OCC_TERRAIN,
    OCC_VEGETATION,
};
use crate::scene::road::{Surface, CROSSING_LEN};
use crate::scene::{Scene, StructureKind};
use crate::{Error, Result};

/// A voxel grid: `nx x ny x nz` voxels from `(x_min, y_min, z_min)`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VoxelGrid {
    /// Lower x bound, metres.
    pub x_min: f32,
    /// Lower y bound, metres.
    pub y_min: f32,
    /// Lower z bound, metres.
    pub z_min: f32,
    /// Voxel size in x and y, metres.
    pub cell_xy: f32,
    /// Voxel size in z, metres.
    pub cell_z: f32,
    /// Voxels along x.
    pub nx: usize,
    /// Voxels along y.
    pub ny: usize,
    /// Voxels along z.
    pub nz: usize,
}

impl VoxelGrid {
    /// Occ3D-nuScenes: [-40, 40] x [-40, 40] x [-1, 5.4] at 0.4 m: 200 x 200 x 16.
    pub fn occ3d() -> VoxelGrid {
        VoxelGrid {
            x_min: -40.0,
            y_min: -40.0,
            z_min: -1.0,
            cell_xy: 0.4,
            cell_z: 0.4,
            nx: 200,
            ny: 200,
            nz: 16,
        }
    }

    /// Number of voxels, checked.
    pub fn len(&self) -> Result<usize> {
        self.nx
            .checked_mul(self.ny)
            .and_then(|v| v.checked_mul(self.nz))
            .ok_or_else(|| Error::invalid("voxel grid size overflows"))
    }

    /// `true` if the grid has no voxels.
    pub fn is_empty(&self) -> bool {
        self.nx == 0 || self.ny == 0 || self.nz == 0
    }
}

/// A ground-truth box.
#[derive(Clone, Debug, PartialEq)]
pub struct GtBox {
    /// Class.
    pub class: ObjectClass,
    /// Box centre, ego frame, metres.
    pub centre: [f32; 3],
    /// `[length, width, height]`, metres.
    pub size: [f32; 3],
    /// Yaw in the ego frame, radians.
    pub yaw: f32,
    /// World velocity in ego axes, m/s.
    pub velocity: [f32; 2],
}

/// A ground-truth lane line.
#[derive(Clone, Debug, PartialEq)]
pub struct GtLane {
    /// Kind (its index is the lane class).
    pub kind: LaneKind,
    /// Points `(x, y)` in the ego frame, metres, in road direction.
    pub points: Vec<[f32; 2]>,
}

/// Map layers on a BEV grid.
#[derive(Clone, Debug, PartialEq)]
pub struct MapRaster {
    /// The grid.
    pub grid: BevGrid,
    /// `[6][ny][nx]`, 0 or 1, channels as [`MAP_CLASSES`].
    pub data: Vec<u8>,
}

impl MapRaster {
    /// Layer `class` at cell `(ix, iy)`, or `None` out of range.
    pub fn get(&self, class: usize, ix: usize, iy: usize) -> Option<u8> {
        let (nx, ny) = (self.grid.nx(), self.grid.ny());
        if class >= MAP_CLASSES.len() || ix >= nx || iy >= ny {
            return None;
        }
        self.data.get((class * ny + iy) * nx + ix).copied()
    }
}

/// Occupancy voxels.
#[derive(Clone, Debug, PartialEq)]
pub struct Occupancy {
    /// The grid.
    pub grid: VoxelGrid,
    /// `[nz][ny][nx]` Occ3D class indices.
    pub data: Vec<u8>,
}

impl Occupancy {
    /// The class at voxel `(ix, iy, iz)`, or `None` out of range.
    pub fn get(&self, ix: usize, iy: usize, iz: usize) -> Option<u8> {
        let g = &self.grid;
        if ix >= g.nx || iy >= g.ny || iz >= g.nz {
            return None;
        }
        self.data.get((iz * g.ny + iy) * g.nx + ix).copied()
    }
}

/// All ground truth of a frame.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    /// Boxes.
    pub boxes: Vec<GtBox>,
    /// Lane lines.
    pub lanes: Vec<GtLane>,
    /// Map layers.
    pub map: MapRaster,
    /// Occupancy.
    pub occupancy: Occupancy,
}

fn wrap_angle(a: f64) -> f64 {
    let mut a = a % (2.0 * std::f64::consts::PI);
    if a > std::f64::consts::PI {
        a -= 2.0 * std::f64::consts::PI;
    } else if a <= -std::f64::consts::PI {
        a += 2.0 * std::f64::consts::PI;
    }
    a
}

/// Whether world point `p` lies in the footprint of a box at `centre` with `yaw` and
/// `[length, width]`.
pub(crate) fn in_footprint(p: (f64, f64), centre: (f64, f64), yaw: f64, size: [f32; 3]) -> bool {
    let (s, c) = yaw.sin_cos();
    let (dx, dy) = (p.0 - centre.0, p.1 - centre.1);
    let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
    u.abs() <= size[0] as f64 / 2.0 && v.abs() <= size[1] as f64 / 2.0
}

/// The ground truth of frame `i`.
pub fn ground_truth(scene: &Scene, i: usize) -> Result<GroundTruth> {
    let pose = *scene
        .poses
        .get(i)
        .ok_or_else(|| Error::invalid(format!("no frame {i}")))?;
    let t = scene.time(i) as f64;
    let cfg = &scene.config;
    Ok(GroundTruth {
        boxes: boxes(scene, &pose, t, cfg.box_range),
        lanes: lanes(scene, &pose, cfg.lane_range),
        map: map(scene, &pose, &cfg.map_grid)?,
        occupancy: occupancy(scene, &pose, t, &cfg.occ_grid)?,
    })
}

fn boxes(scene: &Scene, pose: &EgoPose, t: f64, range: f32) -> Vec<GtBox> {
    let (sy, cy) = (pose.yaw as f64).sin_cos();
    scene
        .objects
        .iter()
        .filter_map(|o| {
            let (x, y) = pose.world_to_ego(o.centre_at(t));
            if x.abs() > range as f64 || y.abs() > range as f64 {
                return None;
            }
            let (vx, vy) = o.velocity;
            Some(GtBox {
                class: o.class,
                centre: [x as f32, y as f32, o.size[2] / 2.0],
                size: o.size,
                yaw: wrap_angle(o.yaw - pose.yaw as f64) as f32,
                velocity: [(cy * vx + sy * vy) as f32, (-sy * vx + cy * vy) as f32],
            })
        })
        .collect()
}

fn lanes(scene: &Scene, pose: &EgoPose, range: f32) -> Vec<GtLane> {
    let road = &scene.road;
    let (s_ego, _) = road.to_road((pose.x as f64, pose.y as f64));
    let reach = 1.5 * range as f64 + 10.0;
    let mut out = Vec::new();
    for line in road.lane_lines() {
        let mut run: Vec<[f32; 2]> = Vec::new();
        let steps = (2.0 * reach) as i64;
        for k in 0..=steps {
            let s = (s_ego - reach).floor() + k as f64;
            let (x, y) = pose.world_to_ego(road.to_world(s, line.l));
            let inside = x.abs() <= range as f64 && y.abs() <= range as f64;
            let interrupted = road
                .crossing_s
                .is_some_and(|c| s >= c && s < c + CROSSING_LEN);
            if inside && !interrupted {
                run.push([x as f32, y as f32]);
            } else if !run.is_empty() {
                if run.len() >= 2 {
                    out.push(GtLane {
                        kind: line.kind,
                        points: std::mem::take(&mut run),
                    });
                }
                run.clear();
            }
        }
        if run.len() >= 2 {
            out.push(GtLane {
                kind: line.kind,
                points: run,
            });
        }
    }
    out
}

fn map(scene: &Scene, pose: &EgoPose, grid: &BevGrid) -> Result<MapRaster> {
    grid.validate()?;
    let (nx, ny) = (grid.nx(), grid.ny());
    let mut data = vec![0u8; MAP_CLASSES.len() * nx * ny];
    let road = &scene.road;
    let half = grid.cell as f64 / 2.0;
    for iy in 0..ny {
        for ix in 0..nx {
            let (s, l) = road.to_road(pose.ego_to_world(grid.cell_centre(ix, iy)));
            let g = road.ground(s, l);
            let mut set = |c: usize| data[(c * ny + iy) * nx + ix] = 1;
            match g.surface {
                Surface::Road => set(MAP_DRIVABLE),
                Surface::Carpark => {
                    set(MAP_DRIVABLE);
                    set(MAP_CARPARK);
                }
                Surface::Sidewalk => set(MAP_WALKWAY),
                Surface::Terrain => {}
            }
            if g.ped_crossing {
                set(MAP_PED_CROSSING);
            }
            if g.stop_line {
                set(MAP_STOP_LINE);
            }
            if g.surface == Surface::Road && road.on_divider(s, l, half) {
                set(MAP_DIVIDER);
            }
        }
    }
    Ok(MapRaster { grid: *grid, data })
}

/// A box for the occupancy fill: footprint centre (world), yaw, size, Occ3D class.
type Solid = ((f64, f64), f64, [f32; 3], u8);

fn occupancy(scene: &Scene, pose: &EgoPose, t: f64, grid: &VoxelGrid) -> Result<Occupancy> {
    let n = grid.len()?;
    if !(grid.cell_xy > 0.0 && grid.cell_z > 0.0) {
        return Err(Error::invalid("voxel grid: cell sizes must be positive"));
    }
    let mut data = vec![OCC_FREE; n];
    let ground_layer = ((0.0 - grid.z_min) / grid.cell_z).floor();
    let ground_layer = if ground_layer >= 0.0 && (ground_layer as usize) < grid.nz {
        Some(ground_layer as usize)
    } else {
        None
    };
    let road = &scene.road;
    // Boxes at this time: (centre, yaw, size, class).
    let mut solids: Vec<Solid> = scene
        .objects
        .iter()
        .map(|o| (o.centre_at(t), o.yaw, o.size, o.class.occ_class()))
        .collect();
    solids.extend(scene.structures.iter().map(|s| {
        let class = match s.kind {
            StructureKind::Building => OCC_MANMADE,
            StructureKind::Tree => OCC_VEGETATION,
        };
        (s.centre, s.yaw, s.size, class)
    }));
    // Keep only solids near the grid to save work.
    let reach = (grid.nx.max(grid.ny) as f64) * grid.cell_xy as f64 + 40.0;
    solids.retain(|(c, ..)| {
        let (x, y) = pose.world_to_ego(*c);
        x.abs() < reach && y.abs() < reach
    });
    let plane = grid.nx * grid.ny;
    for iy in 0..grid.ny {
        for ix in 0..grid.nx {
            let x = grid.x_min as f64 + (ix as f64 + 0.5) * grid.cell_xy as f64;
            let y = grid.y_min as f64 + (iy as f64 + 0.5) * grid.cell_xy as f64;
            let w = pose.ego_to_world((x, y));
            let col = iy * grid.nx + ix;
            if let Some(kz) = ground_layer {
                let (s, l) = road.to_road(w);
                data[kz * plane + col] = match road.ground(s, l).surface {
                    Surface::Road | Surface::Carpark => OCC_DRIVEABLE,
                    Surface::Sidewalk => OCC_SIDEWALK,
                    Surface::Terrain => OCC_TERRAIN,
                };
            }
            for (c, yaw, size, class) in &solids {
                if !in_footprint(w, *c, *yaw, *size) {
                    continue;
                }
                for iz in 0..grid.nz {
                    let z = grid.z_min + (iz as f32 + 0.5) * grid.cell_z;
                    if z >= 0.0 && z <= size[2] {
                        data[iz * plane + col] = *class;
                    }
                }
            }
        }
    }
    Ok(Occupancy { grid: *grid, data })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{SceneConfig, SceneObject};

    #[test]
    fn ground_truth_matches_the_world() {
        let cfg = SceneConfig {
            frames: 2,
            occ_grid: VoxelGrid {
                nx: 100,
                ny: 100,
                cell_xy: 0.8,
                ..VoxelGrid::occ3d()
            },
            ..SceneConfig::default()
        };
        let mut scene = Scene::generate(21, &cfg);
        scene.structures.clear();
        let pose = scene.poses[0];
        // A car 10 m ahead of the ego, same heading, moving at 5 m/s along the ego's x.
        let (sy, cy) = (pose.yaw as f64).sin_cos();
        scene.objects = vec![SceneObject {
            class: ObjectClass::Car,
            centre: pose.ego_to_world((10.0, 0.0)),
            size: [4.0, 2.0, 1.6],
            yaw: pose.yaw as f64 + 0.1,
            velocity: (5.0 * cy, 5.0 * sy),
        }];
        let gt = ground_truth(&scene, 0).unwrap();
        assert_eq!(gt.boxes.len(), 1);
        let b = &gt.boxes[0];
        assert!((b.centre[0] - 10.0).abs() < 1e-4 && b.centre[1].abs() < 1e-4);
        assert_eq!(b.centre[2], 0.8);
        assert!((b.yaw - 0.1).abs() < 1e-6);
        assert!((b.velocity[0] - 5.0).abs() < 1e-5 && b.velocity[1].abs() < 1e-5);
        // Occupancy: the voxel column at (10, 0) holds car voxels from the ground layer up to
        // 1.6 m; above it is free. Ground layer z in [-0.2, 0.2) is layer 2.
        let occ = &gt.occupancy;
        let (ix, iy) = (((10.0 + 40.0) / 0.8) as usize, (40.0 / 0.8) as usize);
        for iz in 0..16 {
            let z = -1.0 + (iz as f32 + 0.5) * 0.4;
            let want = if (0.0..=1.6).contains(&z) {
                ObjectClass::Car.occ_class()
            } else {
                OCC_FREE
            };
            assert_eq!(occ.get(ix, iy, iz), Some(want), "iz {iz}");
        }
        // Under the ego: driveable ground at layer 2, free elsewhere.
        let (ex, ey) = (50, 50);
        assert_eq!(occ.get(ex, ey, 2), Some(OCC_DRIVEABLE));
        assert_eq!(occ.get(ex, ey, 1), Some(OCC_FREE));
        assert_eq!(occ.get(ex, ey, 5), Some(OCC_FREE));
        // Map: the ego's cell is drivable, not walkway.
        let m = &gt.map;
        assert_eq!(m.get(MAP_DRIVABLE, 100, 100), Some(1));
        assert_eq!(m.get(MAP_WALKWAY, 100, 100), Some(0));
        // Some cell is walkway (sidewalks on both sides of every road).
        let plane = 200 * 200;
        assert!(m.data[MAP_WALKWAY * plane..(MAP_WALKWAY + 1) * plane].contains(&1));
        // Lanes: the line just right of the ego passes at y ~ -(offset to the lane edge).
        let (_, l_ego) = scene.road.to_road((pose.x as f64, pose.y as f64));
        let lane_w = scene.road.lane_width;
        let lane_idx = (-l_ego / lane_w).floor();
        let right_line = -(lane_idx + 1.0) * lane_w; // l of the line right of the ego
        let want_y = (right_line - l_ego) as f32;
        let near: Vec<f32> = gt
            .lanes
            .iter()
            .flat_map(|l| l.points.iter())
            .filter(|p| p[0].abs() < 0.6)
            .map(|p| p[1])
            .collect();
        assert!(
            near.iter().any(|y| (y - want_y).abs() < 0.05),
            "{near:?} {want_y}"
        );
        assert!(gt.lanes.iter().all(|l| l
            .points
            .iter()
            .all(|p| p[0].abs() <= 50.0 && p[1].abs() <= 50.0)));
    }
}
