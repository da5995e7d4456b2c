//! Bird's-eye-view geometry: depth bins and the grid, the BEVPoolV2 index tables, f32 pooling
//! over them, and the ego-motion warp grid of the temporal fusion.

pub mod core_layout;
pub mod grid;
pub mod pool;
pub mod tables;
pub mod warp;

pub use core_layout::CoreTables;
pub use grid::{BevGrid, CellRule, DepthBins};
pub use pool::bev_pool;
pub use tables::{
    build_pool_tables, build_pool_tables_with, frustum_points, IndexWidths, Interval, PoolTables,
    TableStats,
};
pub use warp::{motion_sample_grid, warp_bev, EgoPose};

#[cfg(test)]
pub(crate) mod test_util {
    use crate::rig::{rotation_from_ypr, Camera, ImageTransform, Rig};
    use quadbev_rng::SplitMix64;

    /// A random but valid rig: 3 to 5 cameras with random yaw, pitch, roll, intrinsics and
    /// positions, a random resize and crop, input a multiple of 16.
    pub(crate) fn random_rig(rng: &mut SplitMix64) -> Rig {
        let out_w = 16 * rng.range_usize(20, 40) as u32;
        let out_h = 16 * rng.range_usize(8, 16) as u32;
        let resize = rng.range(0.3, 0.6);
        let crop_x = rng.range_usize(0, 32) as u32;
        let crop_y = rng.range_usize(0, 64) as u32;
        let sensor_w = ((out_w + crop_x) as f32 / resize).ceil() as u32 + 2;
        let sensor_h = ((out_h + crop_y) as f32 / resize).ceil() as u32 + 2;
        let n = rng.range_usize(3, 6);
        let cameras = (0..n)
            .map(|i| {
                let f = rng.range(300.0, 1500.0);
                Camera {
                    name: format!("C{i}"),
                    fx: f,
                    fy: f * rng.range(0.95, 1.05),
                    cx: sensor_w as f32 * rng.range(0.4, 0.6),
                    cy: sensor_h as f32 * rng.range(0.4, 0.6),
                    rotation: rotation_from_ypr(
                        rng.range(-180.0, 180.0),
                        rng.range(-10.0, 10.0),
                        rng.range(-5.0, 5.0),
                    ),
                    translation: [
                        rng.range(-2.0, 2.0),
                        rng.range(-1.0, 1.0),
                        rng.range(1.0, 2.0),
                    ],
                }
            })
            .collect();
        let rig = Rig {
            cameras,
            transform: ImageTransform {
                sensor_w,
                sensor_h,
                resize,
                crop_x,
                crop_y,
                out_w,
                out_h,
            },
        };
        rig.validate().expect("random rig is valid");
        rig
    }
}
