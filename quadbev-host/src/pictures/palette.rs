//! Colours of the pictures: one per class of each head, on a dark background.
//!
//! Detection classes use the scene renderer's object colours ([`ObjectClass::colour`](classes::ObjectClass::colour)), so a
//! car is the same red in the camera images and in the BEV; occupancy object classes use the
//! same colours (through [`ObjectClass::occ_class`](classes::ObjectClass::occ_class)), and its stuff classes the renderer's
//! surface colours where one exists, all darkened by [`OCC_SHADE`] so that box outlines and
//! lanes drawn over them stand out. Map layers use the ColorBrewer "Paired" colours nuScenes'
//! map visualisations use, blended at [`MAP_ALPHA`]. Lanes use the paint colours.

use crate::scene::classes::{self, OBJECT_CLASSES};
use crate::scene::render;

/// Canvas background.
pub const BACKGROUND: [u8; 3] = [18, 18, 22];
/// Distance grid lines and the panel frame.
pub const GRID: [u8; 3] = [40, 40, 50];
/// Label text.
pub const TEXT: [u8; 3] = [230, 230, 230];
/// The ego car marker.
pub const EGO: [u8; 3] = [255, 255, 255];
/// Opacity of a map layer over what is below it.
pub const MAP_ALPHA: f32 = 0.4;
/// Brightness factor of the occupancy top view.
pub const OCC_SHADE: f32 = 0.6;

/// Colours for class indices beyond the known class lists (cycled).
const EXTRA: [[u8; 3]; 6] = [
    [0, 200, 255],
    [255, 0, 160],
    [160, 255, 0],
    [255, 200, 160],
    [120, 120, 255],
    [0, 255, 170],
];

fn extra(k: usize) -> [u8; 3] {
    EXTRA[k % EXTRA.len()]
}

/// Colour of detection class `k` (nuScenes order).
pub fn object(k: u8) -> [u8; 3] {
    match OBJECT_CLASSES.get(usize::from(k)) {
        Some(c) => c.colour(),
        None => extra(usize::from(k)),
    }
}

/// Map layer colours in [`classes::MAP_CLASSES`] order.
pub const MAP: [[u8; 3]; 6] = [
    [166, 206, 227], // drivable_area
    [251, 154, 153], // ped_crossing
    [227, 26, 28],   // walkway
    [253, 191, 111], // stop_line
    [255, 127, 0],   // carpark_area
    [106, 61, 154],  // divider
];

/// Colour of map layer `k`.
pub fn map(k: usize) -> [u8; 3] {
    MAP.get(k).copied().unwrap_or_else(|| extra(k))
}

/// Colour of lane class `k`: dashed white lines light grey, solid white lines white, the
/// double yellow line yellow (see [`classes::LaneKind`]), others from a spare palette.
pub fn lane(k: u8) -> [u8; 3] {
    match k {
        0 => [190, 190, 190],
        1 => render::WHITE_PAINT,
        2 => render::YELLOW_PAINT,
        _ => extra(usize::from(k) + 3),
    }
}

/// Undarkened colour of Occ3D class `k`.
fn occ_base(k: u8) -> [u8; 3] {
    if let Some(c) = OBJECT_CLASSES.iter().find(|c| c.occ_class() == k) {
        return c.colour();
    }
    match k {
        classes::OCC_DRIVEABLE => render::ASPHALT,
        classes::OCC_SIDEWALK => render::SIDEWALK,
        classes::OCC_TERRAIN => render::TERRAIN,
        classes::OCC_MANMADE => [150, 138, 128],
        classes::OCC_VEGETATION => [35, 115, 40],
        12 => [110, 80, 110], // other_flat
        0 => [120, 120, 120], // others
        _ => extra(usize::from(k)),
    }
}

/// Colour of Occ3D class `k` in the top view (darkened by [`OCC_SHADE`]).
pub fn occ(k: u8) -> [u8; 3] {
    super::draw::scale(occ_base(k), OCC_SHADE)
}

/// Name of lane class `k`.
pub fn lane_name(k: u8) -> String {
    match k {
        0 => "lane_dashed".into(),
        1 => "lane_solid".into(),
        2 => "lane_yellow".into(),
        _ => format!("lane{k}"),
    }
}

/// Name of detection class `k`.
pub fn object_name(k: u8) -> String {
    OBJECT_CLASSES
        .get(usize::from(k))
        .map_or_else(|| format!("class{k}"), |c| c.name().to_string())
}

/// Name of map layer `k`.
pub fn map_name(k: usize) -> String {
    classes::MAP_CLASSES
        .get(k)
        .map_or_else(|| format!("map{k}"), |s| (*s).to_string())
}

/// Name of occupancy class `k`.
pub fn occ_name(k: u8) -> String {
    classes::OCC_CLASSES
        .get(usize::from(k))
        .map_or_else(|| format!("occ{k}"), |s| (*s).to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::classes::ObjectClass;

    #[test]
    fn occupancy_objects_share_the_detection_colours() {
        for c in OBJECT_CLASSES {
            assert_eq!(
                occ(c.occ_class()),
                super::super::draw::scale(object(c.index() as u8), OCC_SHADE)
            );
        }
        // The colours of the six map layers and the three lane kinds are distinct.
        for (i, a) in MAP.iter().enumerate() {
            assert!(MAP[i + 1..].iter().all(|b| a != b));
        }
        assert!(lane(0) != lane(1) && lane(1) != lane(2) && lane(0) != lane(2));
        assert_eq!(
            object_name(ObjectClass::Pedestrian.index() as u8),
            "pedestrian"
        );
        assert_eq!(object_name(12), "class12");
        assert_eq!(occ_name(classes::OCC_FREE), "free");
    }
}
