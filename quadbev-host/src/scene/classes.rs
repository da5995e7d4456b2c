//! Class lists of the ground truth: the 10 nuScenes detection classes, the 6 BEVFusion map
//! layers, the 18 Occ3D-nuScenes occupancy classes, the lane-line kinds, and how scene
//! elements map onto them.
//!
//! | scene element                                   | detection | map layers              | occupancy              |
//! |-------------------------------------------------|-----------|-------------------------|------------------------|
//! | car, truck, ... barrier (the 10 classes)        | its class | -                       | its Occ3D class (1-10) |
//! | road surface (lanes, crossing, stop lines)      | -         | drivable_area (+ marks) | 11 driveable_surface   |
//! | carpark                                         | -         | drivable_area, carpark  | 11 driveable_surface   |
//! | sidewalk                                        | -         | walkway                 | 13 sidewalk            |
//! | grass / verge                                   | -         | -                       | 14 terrain             |
//! | building                                        | -         | -                       | 15 manmade             |
//! | tree                                            | -         | -                       | 16 vegetation          |
//! | empty air (and voxels below the ground layer)   | -         | -                       | 17 free                |
//!
//! Map layers are multi-label: a crossing cell is both drivable_area and ped_crossing; the
//! divider layer holds the centre line (road divider) and the lines between lanes of one
//! direction (lane dividers), not the road edges (as nuScenes' road_divider + lane_divider).
//! Occ3D classes 0 (others) and 12 (other_flat) are never produced.

/// The 10 nuScenes detection classes, in the CenterPoint / BEVDet order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ObjectClass {
    /// Car.
    Car,
    /// Truck.
    Truck,
    /// Construction vehicle.
    ConstructionVehicle,
    /// Bus.
    Bus,
    /// Trailer.
    Trailer,
    /// Barrier.
    Barrier,
    /// Motorcycle.
    Motorcycle,
    /// Bicycle.
    Bicycle,
    /// Pedestrian.
    Pedestrian,
    /// Traffic cone.
    TrafficCone,
}

/// All detection classes; `ALL[i].index() == i`.
pub const OBJECT_CLASSES: [ObjectClass; 10] = [
    ObjectClass::Car,
    ObjectClass::Truck,
    ObjectClass::ConstructionVehicle,
    ObjectClass::Bus,
    ObjectClass::Trailer,
    ObjectClass::Barrier,
    ObjectClass::Motorcycle,
    ObjectClass::Bicycle,
    ObjectClass::Pedestrian,
    ObjectClass::TrafficCone,
];

impl ObjectClass {
    /// Index in the detection head's class order (car 0 ... traffic_cone 9).
    pub fn index(self) -> usize {
        OBJECT_CLASSES.iter().position(|&c| c == self).unwrap_or(0)
    }

    /// nuScenes name.
    pub fn name(self) -> &'static str {
        match self {
            ObjectClass::Car => "car",
            ObjectClass::Truck => "truck",
            ObjectClass::ConstructionVehicle => "construction_vehicle",
            ObjectClass::Bus => "bus",
            ObjectClass::Trailer => "trailer",
            ObjectClass::Barrier => "barrier",
            ObjectClass::Motorcycle => "motorcycle",
            ObjectClass::Bicycle => "bicycle",
            ObjectClass::Pedestrian => "pedestrian",
            ObjectClass::TrafficCone => "traffic_cone",
        }
    }

    /// Typical size `[length, width, height]` in metres (about the nuScenes means).
    pub fn mean_size(self) -> [f32; 3] {
        match self {
            ObjectClass::Car => [4.6, 1.95, 1.73],
            ObjectClass::Truck => [6.9, 2.5, 2.8],
            ObjectClass::ConstructionVehicle => [6.4, 2.8, 3.2],
            ObjectClass::Bus => [11.0, 2.9, 3.5],
            ObjectClass::Trailer => [12.0, 2.9, 3.9],
            ObjectClass::Barrier => [2.5, 0.5, 0.98],
            ObjectClass::Motorcycle => [2.1, 0.77, 1.47],
            ObjectClass::Bicycle => [1.7, 0.6, 1.28],
            ObjectClass::Pedestrian => [0.73, 0.67, 1.77],
            ObjectClass::TrafficCone => [0.41, 0.41, 1.07],
        }
    }

    /// Render colour (RGB) before shading.
    pub fn colour(self) -> [u8; 3] {
        match self {
            ObjectClass::Car => [200, 40, 40],
            ObjectClass::Truck => [230, 140, 20],
            ObjectClass::ConstructionVehicle => [160, 160, 20],
            ObjectClass::Bus => [240, 210, 30],
            ObjectClass::Trailer => [140, 90, 50],
            ObjectClass::Barrier => [205, 205, 235],
            ObjectClass::Motorcycle => [60, 200, 220],
            ObjectClass::Bicycle => [120, 250, 120],
            ObjectClass::Pedestrian => [220, 60, 200],
            ObjectClass::TrafficCone => [255, 90, 0],
        }
    }

    /// Occ3D-nuScenes class index (see [`OCC_CLASSES`]).
    pub fn occ_class(self) -> u8 {
        match self {
            ObjectClass::Barrier => 1,
            ObjectClass::Bicycle => 2,
            ObjectClass::Bus => 3,
            ObjectClass::Car => 4,
            ObjectClass::ConstructionVehicle => 5,
            ObjectClass::Motorcycle => 6,
            ObjectClass::Pedestrian => 7,
            ObjectClass::TrafficCone => 8,
            ObjectClass::Trailer => 9,
            ObjectClass::Truck => 10,
        }
    }
}

/// The BEVFusion map layers, in channel order.
pub const MAP_CLASSES: [&str; 6] = [
    "drivable_area",
    "ped_crossing",
    "walkway",
    "stop_line",
    "carpark_area",
    "divider",
];

/// Map layer channel of drivable_area.
pub const MAP_DRIVABLE: usize = 0;
/// Map layer channel of ped_crossing.
pub const MAP_PED_CROSSING: usize = 1;
/// Map layer channel of walkway.
pub const MAP_WALKWAY: usize = 2;
/// Map layer channel of stop_line.
pub const MAP_STOP_LINE: usize = 3;
/// Map layer channel of carpark_area.
pub const MAP_CARPARK: usize = 4;
/// Map layer channel of divider.
pub const MAP_DIVIDER: usize = 5;

/// The Occ3D-nuScenes (FlashOcc) occupancy classes; index 17 is free space.
pub const OCC_CLASSES: [&str; 18] = [
    "others",
    "barrier",
    "bicycle",
    "bus",
    "car",
    "construction_vehicle",
    "motorcycle",
    "pedestrian",
    "traffic_cone",
    "trailer",
    "truck",
    "driveable_surface",
    "other_flat",
    "sidewalk",
    "terrain",
    "manmade",
    "vegetation",
    "free",
];

/// Occupancy class driveable_surface.
pub const OCC_DRIVEABLE: u8 = 11;
/// Occupancy class sidewalk.
pub const OCC_SIDEWALK: u8 = 13;
/// Occupancy class terrain.
pub const OCC_TERRAIN: u8 = 14;
/// Occupancy class manmade.
pub const OCC_MANMADE: u8 = 15;
/// Occupancy class vegetation.
pub const OCC_VEGETATION: u8 = 16;
/// Occupancy class free.
pub const OCC_FREE: u8 = 17;

/// Lane-line kinds; the index is the lane head's per-cell class.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LaneKind {
    /// Dashed white line between lanes of one direction (class 0).
    DashedWhite,
    /// Solid white line at the road edge (class 1).
    SolidWhite,
    /// Double solid yellow centre line between the directions (class 2).
    DoubleYellow,
}

/// Lane kind names, in class order ([`LaneKind::index`]).
pub const LANE_KIND_NAMES: [&str; 3] = ["dashed_white", "solid_white", "double_yellow"];

impl LaneKind {
    /// Class index for the lane head.
    pub fn index(self) -> usize {
        match self {
            LaneKind::DashedWhite => 0,
            LaneKind::SolidWhite => 1,
            LaneKind::DoubleYellow => 2,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_tables_are_consistent() {
        for (i, c) in OBJECT_CLASSES.iter().enumerate() {
            assert_eq!(c.index(), i);
            // The Occ3D name of the class is the nuScenes name.
            assert_eq!(OCC_CLASSES[c.occ_class() as usize], c.name());
        }
        assert_eq!(OCC_CLASSES[OCC_FREE as usize], "free");
        assert_eq!(OCC_CLASSES[OCC_DRIVEABLE as usize], "driveable_surface");
        assert_eq!(OCC_CLASSES[OCC_SIDEWALK as usize], "sidewalk");
        assert_eq!(OCC_CLASSES[OCC_TERRAIN as usize], "terrain");
        assert_eq!(OCC_CLASSES[OCC_MANMADE as usize], "manmade");
        assert_eq!(OCC_CLASSES[OCC_VEGETATION as usize], "vegetation");
        assert_eq!(MAP_CLASSES[MAP_DIVIDER], "divider");
        assert_eq!(MAP_CLASSES[MAP_CARPARK], "carpark_area");
        assert_eq!(MAP_CLASSES[MAP_STOP_LINE], "stop_line");
        assert_eq!(MAP_CLASSES[MAP_WALKWAY], "walkway");
        assert_eq!(MAP_CLASSES[MAP_PED_CROSSING], "ped_crossing");
        assert_eq!(MAP_CLASSES[MAP_DRIVABLE], "drivable_area");
    }
}
