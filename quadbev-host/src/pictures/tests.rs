//! Tests of the pictures: geometry of every layer derived from the documented orientation
//! (+x up, +y left, union extent), mosaic layout, side-by-side layout, PNG round trip, errors.

use super::bev::line_width;
use super::legend::{legend, legend_sections};
use super::*;
use crate::graph::NetConfig;
use crate::outputs::LanePolyline;
use quadbev_core::decode::det::{Box3d, DetStats};
use quadbev_core::decode::lane::LaneStats;
use quadbev_core::decode::map::MapStats;
use quadbev_core::decode::occ::OccStats;

fn spec() -> DecodeSpec {
    DecodeSpec::from_config(&NetConfig::tiny()).unwrap()
}

/// A decode with nothing in it on `spec`'s grids: no boxes or lanes, empty map, all voxels
/// free.
fn empty(spec: &DecodeSpec) -> Decoded {
    let (mr, mc) = spec.map_size;
    let (or, oc) = spec.occ_size;
    let nz = spec.occ.nz;
    Decoded {
        boxes: Vec::new(),
        det_stats: DetStats::default(),
        det_classes: 10,
        lanes: Vec::new(),
        lane_stats: LaneStats::default(),
        map_mask: vec![0; mr * mc],
        map_size: (mr, mc),
        map_stats: MapStats {
            classes: 6,
            ..MapStats::default()
        },
        voxels: vec![spec.occ.free_class; or * oc * nz],
        occ_size: (or, oc, nz),
        occ_stats: OccStats::default(),
    }
}

/// The union of the head grids, computed here from the spec (x_min, x_max, y_min, y_max).
fn union(spec: &DecodeSpec) -> (f32, f32, f32, f32) {
    let grids = [
        (spec.det_grid, spec.det_size),
        (spec.map_grid, spec.map_size),
        (spec.lane_grid, spec.lane_size),
        (spec.occ_grid, spec.occ_size),
    ];
    let mut e = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for (g, (rows, cols)) in grids {
        e.0 = e.0.min(g.x_min);
        e.1 = e.1.max(g.x_min + cols as f32 * g.cell);
        e.2 = e.2.min(g.y_min);
        e.3 = e.3.max(g.y_min + rows as f32 * g.cell);
    }
    e
}

/// Canvas pixel (column, row) holding ego point (x, y): column from +y (left) to the right,
/// row from +x (forward) down.
fn pixel(spec: &DecodeSpec, ppm: f32, x: f32, y: f32) -> (u32, u32) {
    let (_, x_max, _, y_max) = union(spec);
    (
        ((y_max - y) * ppm).floor() as u32,
        ((x_max - x) * ppm).floor() as u32,
    )
}

fn boxed(class: u8, x: f32, y: f32, size: [f32; 3], yaw: f32) -> Box3d {
    Box3d {
        class,
        score: 0.9,
        center: [x, y, 0.8],
        size,
        yaw,
        velocity: [0.0, 0.0],
        cell: 0,
    }
}

/// Canvas (column, row) bounding box of pixels with colour `c`.
fn bbox_of(img: &RgbImage, c: [u8; 3]) -> Option<(u32, u32, u32, u32)> {
    let mut b: Option<(u32, u32, u32, u32)> = None;
    for (x, y, p) in img.enumerate_pixels() {
        if p.0 == c {
            b = Some(match b {
                None => (x, y, x, y),
                Some((x0, y0, x1, y1)) => (x0.min(x), y0.min(y), x1.max(x), y1.max(y)),
            });
        }
    }
    b
}

const PPM: f32 = 4.0;

#[test]
fn extent_is_the_union_of_the_head_grids() {
    let s = spec();
    let e = BevExtent::of_spec(&s).unwrap();
    let (x0, x1, y0, y1) = union(&s);
    assert_eq!((e.x_min, e.x_max, e.y_min, e.y_max), (x0, x1, y0, y1));
    // tiny: the BEV (and lane) grid +-51.2 m is the largest.
    assert!((x1 - 51.2).abs() < 1e-4 && (y0 + 51.2).abs() < 1e-4);
    let img = bev_panel(&empty(&s), &s, PPM).unwrap();
    let side = ((x1 - x0) * PPM).ceil() as u32;
    assert_eq!(img.dimensions(), (side, side));
    // Distance grid lines every 10 m (here x = 20 and y = -30), background between them,
    // a frame at the edges.
    let at = |x: f32, y: f32| {
        let (u, v) = pixel(&s, PPM, x, y);
        img.get_pixel(u, v).0
    };
    assert_eq!(at(20.0, 3.3), palette::GRID);
    assert_eq!(at(21.3, -30.0), palette::GRID);
    assert_eq!(at(25.0, 3.3), palette::BACKGROUND);
    assert_eq!(img.get_pixel(0, 7).0, palette::GRID);
    assert_eq!(img.get_pixel(side - 1, side - 1).0, palette::GRID);
    // At 0.3 px/m the grid lines would be 3 pixels apart: only the frame is drawn.
    let small = bev_panel(&empty(&s), &s, 0.3).unwrap();
    let grid = small.pixels().filter(|p| p.0 == palette::GRID).count() as u32;
    let (w, h) = small.dimensions();
    assert_eq!(grid, 2 * (w + h) - 4);
}

#[test]
fn mosaic_puts_camera_k_at_its_tile() {
    let (n, h, w) = (6, 4, 5);
    let plane = h * w;
    let mut buf = vec![0u8; n * 3 * plane];
    for k in 0..n {
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                buf[(k * 3) * plane + i] = (k * 40) as u8;
                buf[(k * 3 + 1) * plane + i] = (y * 10 + x) as u8;
                buf[(k * 3 + 2) * plane + i] = 200 + k as u8;
            }
        }
    }
    let m = camera_mosaic(&buf, n, h, w).unwrap();
    let g = MOSAIC_GAP as usize;
    assert_eq!(m.dimensions(), ((3 * w + 2 * g) as u32, (2 * h + g) as u32));
    for k in 0..n {
        let (tx, ty) = ((k % 3) * (w + g), (k / 3) * (h + g));
        assert_eq!(
            m.get_pixel(tx as u32, ty as u32).0,
            [(k * 40) as u8, 0, 200 + k as u8],
            "camera {k}"
        );
        // The last pixel of the tile (x 4, y 3) carries G = 34.
        let last = m.get_pixel((tx + w - 1) as u32, (ty + h - 1) as u32).0;
        assert_eq!(last, [(k * 40) as u8, 34, 200 + k as u8]);
    }
    // The gaps are black.
    assert_eq!(m.get_pixel(w as u32, 0).0, [0, 0, 0]);
    assert_eq!(m.get_pixel(0, h as u32).0, [0, 0, 0]);
    // Fewer cameras: one row.
    let one = camera_mosaic(&buf[..2 * 3 * plane], 2, h, w).unwrap();
    assert_eq!(one.dimensions(), ((2 * w + g) as u32, h as u32));
}

#[test]
fn mosaic_rejects_wrong_buffers() {
    let buf = vec![0u8; 6 * 3 * 4 * 5];
    for (b, n, h, w) in [
        (&buf[..buf.len() - 1], 6, 4, 5),
        (&buf[..], 6, 4, 6),
        (&buf[..], 0, 4, 5),
        (&buf[..], 6, 0, 5),
        (&buf[..], 6, 4, 0),
        (&buf[..], usize::MAX, usize::MAX, 2),
        (&buf[..0], 1, 1, 1),
    ] {
        let e = camera_mosaic(b, n, h, w).unwrap_err();
        assert!(matches!(e, Error::Invalid(_)), "{e}");
    }
    let e = camera_mosaic(&buf[..10], 6, 4, 5).unwrap_err().to_string();
    assert!(e.contains("10 bytes") && e.contains("360"), "{e}");
}

#[test]
fn a_box_ahead_is_drawn_ahead_and_a_box_on_the_left_on_the_left() {
    let s = spec();
    let mut d = empty(&s);
    // A car at (10, 0), yaw 0, 4 m long, 2 m wide; a pedestrian at (10, 6) (left).
    d.boxes.push(boxed(0, 10.0, 0.0, [4.0, 2.0, 1.5], 0.0));
    d.boxes.push(boxed(8, 10.0, 6.0, [1.0, 1.0, 1.8], 0.0));
    let img = bev_panel(&d, &s, PPM).unwrap();
    let car = palette::object(0);
    let ped = palette::object(8);
    // The four edges: front x = 12, rear x = 8, left y = 1, right y = -1.
    for (x, y) in [
        (12.0, 0.0),
        (8.0, 0.0),
        (10.0, 1.0),
        (10.0, -1.0),
        (12.0, 0.9),
    ] {
        let (u, v) = pixel(&s, PPM, x, y);
        assert_eq!(
            img.get_pixel(u, v).0,
            car,
            "edge point ({x}, {y}) at ({u}, {v})"
        );
    }
    // The heading tick runs from the centre forward: (11, 0) is on it, (9, 0) is inside the
    // rear half and empty.
    let (u, v) = pixel(&s, PPM, 11.0, 0.0);
    assert_eq!(img.get_pixel(u, v).0, car);
    let (u, v) = pixel(&s, PPM, 9.0, 0.0);
    // (On the y = 0 grid line.)
    assert_eq!(img.get_pixel(u, v).0, palette::GRID);
    // Every car pixel lies within the footprint's canvas rectangle (plus the line width).
    let (u0, v0) = pixel(&s, PPM, 12.0, 1.0);
    let (u1, v1) = pixel(&s, PPM, 8.0, -1.0);
    let (bx0, by0, bx1, by1) = bbox_of(&img, car).unwrap();
    assert!(bx0 >= u0 && by0 >= v0 && bx1 <= u1 + 2 && by1 <= v1 + 2);
    assert!(bx0 <= u0 + 1 && by0 <= v0 + 1 && bx1 + 1 >= u1 && by1 + 1 >= v1);
    // Nothing at the mirrored location behind the ego (x = -10).
    let (m0, n0) = pixel(&s, PPM, -7.0, 2.0);
    let (m1, n1) = pixel(&s, PPM, -13.0, -2.0);
    for v in n0..=n1 {
        for u in m0..=m1 {
            assert_ne!(img.get_pixel(u, v).0, car);
        }
    }
    // The pedestrian (y = +6, left) is left of the car on the canvas, none on the right.
    let (pu, pv) = pixel(&s, PPM, 10.5, 6.0);
    assert_eq!(img.get_pixel(pu, pv).0, ped);
    let (px0, _, px1, _) = bbox_of(&img, ped).unwrap();
    let (cu, _) = pixel(&s, PPM, 0.0, 0.0);
    assert!(px1 < cu && px0 + 30 > pu, "{px0}..{px1} vs centre {cu}");
}

#[test]
fn a_turned_box_points_its_tick_left() {
    // Yaw +pi/2: heading +y, so the 4 m length runs across the canvas and the tick points
    // to the left (smaller columns).
    let s = spec();
    let mut d = empty(&s);
    d.boxes.push(boxed(
        3,
        10.0,
        0.0,
        [4.0, 2.0, 3.0],
        std::f32::consts::FRAC_PI_2,
    ));
    let img = bev_panel(&d, &s, PPM).unwrap();
    let bus = palette::object(3);
    let (u, v) = pixel(&s, PPM, 10.0, 1.0);
    assert_eq!(img.get_pixel(u, v).0, bus);
    let (u, v) = pixel(&s, PPM, 10.0, -1.0);
    assert_ne!(img.get_pixel(u, v).0, bus);
    let (x0, y0, x1, y1) = bbox_of(&img, bus).unwrap();
    // 4 m wide (y), 2 m tall (x) on the canvas.
    assert!((x1 - x0) as f32 >= 4.0 * PPM - 1.0 && (y1 - y0) as f32 <= 2.0 * PPM + 2.0);
}

#[test]
fn a_lane_along_x_colours_its_column() {
    let s = spec();
    let mut d = empty(&s);
    let pts: Vec<[f32; 2]> = (0..=40).map(|i| [-20.0 + i as f32, 2.0]).collect();
    d.lanes.push(LanePolyline {
        class: 2,
        cells: 41,
        points: pts,
        truncated: false,
    });
    let img = bev_panel(&d, &s, PPM).unwrap();
    let yellow = palette::lane(2);
    let (u, _) = pixel(&s, PPM, 0.0, 2.0);
    let (mu, _) = pixel(&s, PPM, 0.0, -2.0);
    let (_, v_top) = pixel(&s, PPM, 20.0, 2.0);
    let (_, v_bot) = pixel(&s, PPM, -20.0, 2.0);
    for v in v_top..v_bot {
        assert_eq!(img.get_pixel(u, v).0, yellow, "row {v}");
        assert_ne!(img.get_pixel(mu, v).0, yellow);
    }
    // Beyond the lane's ends the column is empty.
    let (_, v) = pixel(&s, PPM, 25.0, 2.0);
    assert_eq!(img.get_pixel(u, v).0, palette::BACKGROUND);
    // Every lane pixel is within the line width of the column.
    let (x0, _, x1, _) = bbox_of(&img, yellow).unwrap();
    assert!(x0 == u && x1 < u + line_width(PPM));
}

#[test]
fn a_map_cell_colours_its_square() {
    let s = spec();
    let mut d = empty(&s);
    // Class 0 at map column 5, row 3.
    let (_, cols) = s.map_size;
    d.map_mask[3 * cols + 5] = 1;
    let g = s.map_grid;
    let (x0, x1) = (g.x_min + 5.0 * g.cell, g.x_min + 6.0 * g.cell);
    let (y0, y1) = (g.y_min + 3.0 * g.cell, g.y_min + 4.0 * g.cell);
    let (_, x_max, _, y_max) = union(&s);
    let img = bev_panel_layers(
        &d,
        &s,
        PPM,
        Layers {
            occupancy: false,
            map: true,
            lanes: false,
            boxes: false,
        },
    )
    .unwrap();
    let tint = draw::mix(palette::BACKGROUND, palette::MAP[0], palette::MAP_ALPHA);
    let mut inside = 0;
    for (u, v, p) in img.enumerate_pixels() {
        let y = y_max - (u as f32 + 0.5) / PPM;
        let x = x_max - (v as f32 + 0.5) / PPM;
        if x >= x0 && x < x1 && y >= y0 && y < y1 {
            assert_eq!(p.0, tint, "({u}, {v})");
            inside += 1;
        } else if ![palette::EGO, palette::BACKGROUND, palette::GRID].contains(&p.0) {
            panic!("pixel ({u}, {v}) = {:?} outside the cell", p.0);
        }
    }
    // A 2.5 m cell at 4 px/m: 10 x 10 pixels.
    assert_eq!(inside, 100);
    // The full panel shows the same square (nothing else drawn there).
    let full = bev_panel(&d, &s, PPM).unwrap();
    let (u, v) = pixel(&s, PPM, (x0 + x1) / 2.0, (y0 + y1) / 2.0);
    assert_eq!(full.get_pixel(u, v).0, tint);
    // Two classes on one cell blend in class order.
    d.map_mask[3 * cols + 5] = 0b101;
    let full = bev_panel(&d, &s, PPM).unwrap();
    let want = draw::mix(tint, palette::MAP[2], palette::MAP_ALPHA);
    assert_eq!(full.get_pixel(u, v).0, want);
}

#[test]
fn the_occupancy_top_view_shows_the_highest_occupied_voxel() {
    let s = spec();
    let mut d = empty(&s);
    let (_, cols, nz) = d.occ_size;
    let at = |ix: usize, iy: usize, iz: usize| (iy * cols + ix) * nz + iz;
    // Column (col 12, row 30): car at z 1, manmade at z 5, free above.
    d.voxels[at(12, 30, 1)] = 4;
    d.voxels[at(12, 30, 5)] = 15;
    // Column (col 3, row 3): driveable surface at z 0 only.
    d.voxels[at(3, 3, 0)] = 11;
    let top = occupancy_top_view(&d.voxels, nz, s.occ.free_class);
    assert_eq!(top[30 * cols + 12], Some(15));
    assert_eq!(top[3 * cols + 3], Some(11));
    assert_eq!(top.iter().flatten().count(), 2);
    let img = bev_panel(&d, &s, PPM).unwrap();
    let g = s.occ_grid;
    let centre = |ix: usize, iy: usize| {
        (
            g.x_min + (ix as f32 + 0.5) * g.cell,
            g.y_min + (iy as f32 + 0.5) * g.cell,
        )
    };
    let (x, y) = centre(12, 30);
    let (u, v) = pixel(&s, PPM, x, y);
    assert_eq!(img.get_pixel(u, v).0, palette::occ(15));
    let (x, y) = centre(3, 3);
    let (u, v) = pixel(&s, PPM, x, y);
    assert_eq!(img.get_pixel(u, v).0, palette::occ(11));
    // Transposed cell (col 30, row 12) is empty: rows are y, columns x.
    let (x, y) = centre(30, 12);
    let (u, v) = pixel(&s, PPM, x, y);
    assert_eq!(img.get_pixel(u, v).0, palette::BACKGROUND);
    // Only the car voxel left: the column shows the car.
    d.voxels[at(12, 30, 5)] = s.occ.free_class;
    let img = bev_panel(&d, &s, PPM).unwrap();
    let (x, y) = centre(12, 30);
    let (u, v) = pixel(&s, PPM, x, y);
    assert_eq!(img.get_pixel(u, v).0, palette::occ(4));
}

#[test]
fn the_ego_is_marked_at_the_origin() {
    let s = spec();
    let img = bev_panel(&empty(&s), &s, PPM).unwrap();
    // Inside the 4 x 1.8 m footprint, off the tick: white; outside it: background.
    let (u, v) = pixel(&s, PPM, 1.0, 0.5);
    assert_eq!(img.get_pixel(u, v).0, palette::EGO);
    let (u, v) = pixel(&s, PPM, -1.5, -0.6);
    assert_eq!(img.get_pixel(u, v).0, palette::EGO);
    let (u, v) = pixel(&s, PPM, 3.0, 0.5);
    assert_eq!(img.get_pixel(u, v).0, palette::BACKGROUND);
    let (u, v) = pixel(&s, PPM, 0.5, 1.5);
    assert_eq!(img.get_pixel(u, v).0, palette::BACKGROUND);
    let n = img.pixels().filter(|p| p.0 == palette::EGO).count();
    // 16 x 7.2 pixels minus the tick: between 16 * 7 - 8 and 16 * 8.
    assert!((16 * 7 - 8..=16 * 8).contains(&n), "{n}");
}

#[test]
fn shapes_far_outside_are_clipped() {
    let s = spec();
    let mut d = empty(&s);
    d.boxes.push(boxed(0, 1e30, -1e30, [4.0, 2.0, 1.5], 0.3));
    d.boxes.push(boxed(1, f32::NAN, 0.0, [4.0, 2.0, 1.5], 0.3));
    d.boxes
        .push(boxed(2, 0.0, 0.0, [1e30, f32::INFINITY, 1.5], 0.3));
    d.lanes.push(LanePolyline {
        class: 7,
        cells: 2,
        points: vec![[-1e9, 3.0], [1e9, 3.0], [f32::NAN, 0.0]],
        truncated: false,
    });
    let img = bev_panel(&d, &s, PPM).unwrap();
    // The huge lane along x still crosses the whole panel at y = 3.
    let (u, _) = pixel(&s, PPM, 0.0, 3.0);
    assert_eq!(img.get_pixel(u, 0).0, palette::lane(7));
    assert_eq!(img.get_pixel(u, img.height() - 1).0, palette::lane(7));
}

#[test]
fn decodes_that_disagree_with_the_spec_are_errors() {
    let s = spec();
    let good = empty(&s);
    assert!(bev_panel(&good, &s, PPM).is_ok());
    let mut d = good.clone();
    d.map_mask.pop();
    let e = bev_panel(&d, &s, PPM).unwrap_err().to_string();
    assert!(e.contains("map mask"), "{e}");
    let mut d = good.clone();
    d.map_size = (s.map_size.1 + 1, s.map_size.0);
    assert!(bev_panel(&d, &s, PPM)
        .unwrap_err()
        .to_string()
        .contains("map"));
    let mut d = good.clone();
    d.voxels.push(0);
    let e = bev_panel(&d, &s, PPM).unwrap_err().to_string();
    assert!(e.contains("voxels"), "{e}");
    let mut d = good.clone();
    d.occ_size.2 += 1;
    assert!(bev_panel(&d, &s, PPM).is_err());
    for ppm in [0.0, -1.0, f32::NAN, f32::INFINITY, 1e6] {
        let e = bev_panel(&good, &s, ppm).unwrap_err();
        assert!(matches!(e, Error::Invalid(_)), "{ppm}: {e}");
    }
    let mut bad = s.clone();
    bad.lane_size = (0, 4);
    assert!(bev_panel(&good, &bad, PPM).is_err());
    let mut bad = s.clone();
    bad.det_grid.cell = 0.0;
    let e = bev_panel(&good, &bad, PPM).unwrap_err().to_string();
    assert!(e.contains("detection grid"), "{e}");
}

#[test]
fn side_by_side_layout_and_labels() {
    let l = RgbImage::from_pixel(30, 20, Rgb([200, 0, 0]));
    let r = RgbImage::from_pixel(50, 10, Rgb([0, 0, 200]));
    let sb = side_by_side(&[(&l, "float"), (&r, "int8")]);
    assert_eq!(sb.dimensions(), (30 + GAP + 50, LABEL_H + 20));
    assert_eq!(sb.get_pixel(0, LABEL_H).0, [200, 0, 0]);
    assert_eq!(sb.get_pixel(29, LABEL_H + 19).0, [200, 0, 0]);
    assert_eq!(sb.get_pixel(30, LABEL_H).0, palette::BACKGROUND);
    assert_eq!(sb.get_pixel(30 + GAP, LABEL_H).0, [0, 0, 200]);
    // Below the shorter right image: background.
    assert_eq!(sb.get_pixel(30 + GAP, LABEL_H + 10).0, palette::BACKGROUND);
    // Label text in the strip above each image, nowhere else.
    let text_in = |x0: u32, x1: u32| {
        (0..LABEL_H).any(|y| (x0..x1).any(|x| sb.get_pixel(x, y).0 == palette::TEXT))
    };
    assert!(text_in(0, 30));
    assert!(text_in(30 + GAP, 30 + GAP + 50));
    let blank = side_by_side(&[(&l, ""), (&r, "")]);
    assert!((0..LABEL_H)
        .all(|y| (0..blank.width()).all(|x| blank.get_pixel(x, y).0 == palette::BACKGROUND)));
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("quadbev-pictures-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn write_png_round_trips_and_leaves_no_temporary() {
    let dir = temp_dir("png");
    let img = RgbImage::from_fn(17, 9, |x, y| {
        Rgb([x as u8 * 13, y as u8 * 27, (x * y) as u8])
    });
    let p = dir.join("a.png");
    write_png(&p, &img).unwrap();
    let back = image::open(&p).unwrap().to_rgb8();
    assert_eq!(back, img);
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(names, vec!["a.png".to_string()]);
    let e = write_png(&dir.join("missing").join("b.png"), &img).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn frame_pictures_are_written_with_their_names() {
    let s = spec();
    let (n, h, w) = (6, 8, 12);
    let images: Vec<u8> = (0..n * 3 * h * w).map(|i| (i % 251) as u8).collect();
    let mut f = empty(&s);
    f.boxes.push(boxed(0, 10.0, 0.0, [4.0, 2.0, 1.5], 0.0));
    f.map_mask[0] = 1;
    let mut q = f.clone();
    q.boxes.push(boxed(8, 5.0, 3.0, [0.7, 0.7, 1.8], 0.0));
    let dir = temp_dir("frame");
    let sides = [("float", &f), ("int8", &q)];
    let files = write_frame_pictures(&dir, 3, &images, n, h, w, &sides, &s).unwrap();
    assert_eq!(
        files,
        vec![dir.join("cameras_03.png"), dir.join("bev_03.png")]
    );
    let cams = image::open(&files[0]).unwrap().to_rgb8();
    assert_eq!(cams, camera_mosaic(&images, n, h, w).unwrap());
    let bev = image::open(&files[1]).unwrap().to_rgb8();
    assert_eq!(bev, frame_bev_picture(&sides, &s).unwrap());
    // Float | int8 panels at the demo scale, labels above, legend below.
    let ppm = demo_px_per_m(&s).unwrap();
    let panel = bev_panel(&f, &s, ppm).unwrap();
    assert_eq!(panel.width().max(panel.height()), DEMO_PANEL_PX as u32);
    assert_eq!(bev.width(), 2 * panel.width() + GAP);
    assert!(bev.height() > LABEL_H + panel.height());
    let right = panel.width() + GAP;
    assert_eq!(*bev.get_pixel(5, LABEL_H + 5), *panel.get_pixel(5, 5));
    // The pedestrian only the INT8 decode has is in the right panel only.
    let ped = palette::object(8);
    let in_panel = |x0: u32| {
        (0..panel.height())
            .any(|y| (0..panel.width()).any(|x| bev.get_pixel(x0 + x, LABEL_H + y).0 == ped))
    };
    assert!(!in_panel(0) && in_panel(right));
    // Bad input writes nothing.
    let dir2 = temp_dir("frame-bad");
    assert!(write_frame_pictures(&dir2, 0, &images[1..], n, h, w, &sides, &s).is_err());
    let mut bad = q.clone();
    bad.voxels.clear();
    let bad_sides = [("float", &f), ("int8", &bad)];
    assert!(write_frame_pictures(&dir2, 0, &images, n, h, w, &bad_sides, &s).is_err());
    assert!(write_frame_pictures(&dir2, 0, &images, n, h, w, &[], &s).is_err());
    assert_eq!(std::fs::read_dir(&dir2).unwrap().count(), 0);
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(&dir2).ok();
}

#[test]
fn the_legend_counts_float_and_int8() {
    let s = spec();
    let mut f = empty(&s);
    f.boxes.push(boxed(0, 10.0, 0.0, [4.0, 2.0, 1.5], 0.0));
    f.boxes.push(boxed(0, 20.0, 0.0, [4.0, 2.0, 1.5], 0.0));
    let mut q = empty(&s);
    q.boxes.push(boxed(0, 10.0, 0.0, [4.0, 2.0, 1.5], 0.0));
    q.boxes.push(boxed(8, 5.0, 3.0, [0.7, 0.7, 1.8], 0.0));
    q.map_mask[7] = 0b100;
    let sections = legend_sections(&[&f, &q], s.occ.free_class);
    let texts = |title: &str| -> Vec<String> {
        sections
            .iter()
            .find(|(t, _)| *t == title)
            .unwrap()
            .1
            .iter()
            .map(|(_, t)| t.clone())
            .collect()
    };
    assert_eq!(texts("boxes"), vec!["car 2|1", "pedestrian 0|1"]);
    assert_eq!(texts("map cells"), vec!["walkway 0|1"]);
    assert!(texts("lanes").is_empty() && texts("occupancy columns").is_empty());
    // Entries wrap: a narrow legend is taller than a wide one.
    let labels = ["float", "int8"];
    assert!(legend(&sections, &labels, 200).height() > legend(&sections, &labels, 2000).height());
    // Three sides (the demo's ground truth | float | int8): three counts per entry.
    let mut t = empty(&s);
    t.boxes.push(boxed(8, 5.0, 3.0, [0.7, 0.7, 1.8], 0.0));
    let three = legend_sections(&[&t, &f, &q], s.occ.free_class);
    let boxes: Vec<&str> = three[0].1.iter().map(|(_, t)| t.as_str()).collect();
    assert_eq!(boxes, ["car 0|2|1", "pedestrian 1|0|1"]);
}

#[test]
fn the_demo_picture_has_one_panel_per_side() {
    let s = spec();
    let (t, f, q) = (empty(&s), empty(&s), empty(&s));
    let ppm = demo_px_per_m(&s).unwrap();
    let panel = bev_panel(&t, &s, ppm).unwrap();
    let three =
        frame_bev_picture(&[("ground truth", &t), ("float", &f), ("int8", &q)], &s).unwrap();
    assert_eq!(three.width(), 3 * panel.width() + 2 * GAP);
    let one = frame_bev_picture(&[("float", &f)], &s).unwrap();
    assert_eq!(one.width(), panel.width());
    assert!(frame_bev_picture(&[], &s).is_err());
}

#[test]
fn labelled_mosaic_names_each_tile_and_keeps_the_rest() {
    let (n, h, w) = (6, 20, 60);
    let images: Vec<u8> = (0..n * 3 * h * w).map(|i| (i % 241) as u8).collect();
    let names = [
        "cam_front",
        "b",
        "c",
        "d",
        "e",
        "cam_back_left_long_name_clipped",
    ];
    let plain = camera_mosaic(&images, n, h, w).unwrap();
    let m = camera_mosaic_labelled(&images, n, h, w, &names).unwrap();
    assert_eq!(m.dimensions(), plain.dimensions());
    let g = MOSAIC_GAP as usize;
    let bh = font::text_height(1) + 2;
    for (k, name) in names.iter().enumerate() {
        let (tx, ty) = (((k % 3) * (w + g)) as u32, ((k / 3) * (h + g)) as u32);
        let bw = (font::text_width(name, 1) + 2).min(w as u32);
        // Text in the box, the tile's own pixels right of it and below it.
        assert!((0..bh).any(|y| (0..bw).any(|x| m.get_pixel(tx + x, ty + y).0 == palette::TEXT)));
        for y in 0..h as u32 {
            for x in 0..w as u32 {
                if x >= bw || y >= bh {
                    assert_eq!(m.get_pixel(tx + x, ty + y), plain.get_pixel(tx + x, ty + y));
                }
            }
        }
    }
    let e = camera_mosaic_labelled(&images, n, h, w, &names[..5]).unwrap_err();
    assert!(e.to_string().contains("5 names"), "{e}");
}
