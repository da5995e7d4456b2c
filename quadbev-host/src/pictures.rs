//! PNG pictures of one frame for `quadbev demo`: what the float network and the INT8 engine
//! produced, side by side.
//!
//! Per frame, [`write_frame_pictures`] writes `cameras_{frame:02}.png` (the camera input as a
//! [`camera_mosaic`]) and `bev_{frame:02}.png` (the float and the INT8 [`bev_panel`] side by
//! side, labelled, with a legend strip below listing every class drawn and its count
//! `float|int8`: boxes, lanes, map cells, occupancy columns).
//!
//! **Orientation** (every BEV panel): the ego frame seen from above, **+x (forward) up, +y
//! (left) to the left**, so the car drives up the page and a lane on its left is left of it.
//! The panel covers one fixed extent, the union of the four head grids ([`BevExtent`]), at
//! `px_per_m` pixels per metre; canvas pixel column `u`, row `v` (top-left origin) covers
//! `y in (y_max - (u + 1) / px_per_m, y_max - u / px_per_m]` and
//! `x in (x_max - (v + 1) / px_per_m, x_max - v / px_per_m]`. A grid cell colours the pixels
//! whose centres fall in it.
//!
//! **One panel, all tasks**: the layers use different visual means so they stay readable on
//! top of each other, drawn in this order over a dim distance grid (lines every [`GRID_M`]
//! metres, through the ego) and a dim frame around the extent:
//!
//! 1. the occupancy top view: each column's highest occupied (non-free) voxel's class,
//!    opaque, darkened ([`palette::OCC_SHADE`]);
//! 2. the map layers, each a translucent tint ([`palette::MAP_ALPHA`]) blended in class order;
//! 3. the lanes as polylines in their paint colour;
//! 4. the boxes as footprint outlines (rotated rectangles, `size[0]` along the heading) with a
//!    heading tick from the centre to the front edge, in the object colours of the scene
//!    renderer;
//! 5. the ego car as a white 4 x 1.8 m rectangle at the origin with a dark heading tick.
//!
//! [`bev_panel_layers`] draws any subset of layers 1-4 for per-task panels.
//!
//! Bad input (a buffer of the wrong length, zero sizes, a [`Decoded`] whose sizes disagree
//! with the [`DecodeSpec`], a canvas too large) is an [`Error::Invalid`]; shapes partly or
//! wholly outside the canvas are clipped ([`draw`]). Every file is written through
//! [`crate::write_atomically`].

pub mod draw;
pub mod font;
pub mod palette;

use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};
use quadbev_core::decode::BevGrid;

use crate::outputs::{DecodeSpec, Decoded};
use crate::{write_atomically, Error, Result};

/// Camera tiles per mosaic row.
pub const MOSAIC_COLS: usize = 3;
/// Black gap between mosaic tiles, pixels (as the scene mosaic, `scene::render::mosaic`).
pub const MOSAIC_GAP: u32 = 2;
/// Gap between the two images of [`side_by_side`], pixels.
pub const GAP: u32 = 8;
/// Font scale of labels and the legend.
pub const LABEL_SCALE: u32 = 2;
/// Padding around a label line, pixels.
pub const LABEL_PAD: u32 = 4;
/// Height of the label strip above the images of [`side_by_side`].
pub const LABEL_H: u32 = font::GLYPH_H * LABEL_SCALE + 2 * LABEL_PAD;
/// Largest picture side accepted, pixels.
pub const MAX_SIDE: u32 = 16384;
/// Target panel size of the demo pictures (the larger side), pixels.
pub const DEMO_PANEL_PX: f32 = 512.0;
/// Spacing of the distance grid lines, metres (lines at multiples of it, through the ego).
pub const GRID_M: f32 = 10.0;
/// Ego marker length and width, metres.
pub const EGO_SIZE: [f32; 2] = [4.0, 1.8];

/// The six cameras as one mosaic (3 x 2 tiles, row-major camera order), from u8 `[N][3][H][W]`.
///
/// Camera `k`'s tile starts at pixel `((k % 3) (w + gap), (k / 3) (h + gap))` with
/// [`MOSAIC_GAP`]; any `n >= 1` works (rows of three).
pub fn camera_mosaic(images: &[u8], n: usize, h: usize, w: usize) -> Result<RgbImage> {
    if n == 0 || h == 0 || w == 0 {
        return Err(Error::invalid(format!(
            "camera mosaic: zero size (n {n}, h {h}, w {w})"
        )));
    }
    let plane = h.checked_mul(w);
    let want = plane.and_then(|p| p.checked_mul(3)?.checked_mul(n));
    let (Some(plane), Some(want)) = (plane, want) else {
        return Err(Error::invalid(format!(
            "camera mosaic: {n} x 3 x {h} x {w} overflows"
        )));
    };
    if images.len() != want {
        return Err(Error::invalid(format!(
            "camera mosaic: {} bytes of images, [N][3][H][W] = [{n}][3][{h}][{w}] needs {want}",
            images.len()
        )));
    }
    let cols = n.min(MOSAIC_COLS);
    let rows = n.div_ceil(cols);
    let gap = MOSAIC_GAP as usize;
    let side = |tiles: usize, len: usize| -> Option<u32> {
        let s = tiles.checked_mul(len)?.checked_add((tiles - 1) * gap)?;
        u32::try_from(s).ok().filter(|&s| s <= MAX_SIDE)
    };
    let (Some(width), Some(height)) = (side(cols, w), side(rows, h)) else {
        return Err(Error::invalid(format!(
            "camera mosaic: {rows} x {cols} tiles of {w} x {h} exceed {MAX_SIDE} pixels"
        )));
    };
    let mut out = RgbImage::from_pixel(width, height, Rgb([0, 0, 0]));
    for k in 0..n {
        let (tx, ty) = ((k % cols) * (w + gap), (k / cols) * (h + gap));
        let cam = &images[k * 3 * plane..(k + 1) * 3 * plane];
        let (r, rest) = cam.split_at(plane);
        let (g, b) = rest.split_at(plane);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                // In range: tx + x < width and ty + y < height by construction.
                out.put_pixel((tx + x) as u32, (ty + y) as u32, Rgb([r[i], g[i], b[i]]));
            }
        }
    }
    Ok(out)
}

/// The ego-frame rectangle a BEV panel shows, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BevExtent {
    /// Lower x (bottom edge of the panel).
    pub x_min: f32,
    /// Upper x (top edge).
    pub x_max: f32,
    /// Lower y (right edge).
    pub y_min: f32,
    /// Upper y (left edge).
    pub y_max: f32,
}

/// The four head grids of `spec` with their (rows, cols) and names.
fn head_grids(spec: &DecodeSpec) -> [(&BevGrid, (usize, usize), &'static str); 4] {
    [
        (&spec.det_grid, spec.det_size, "detection"),
        (&spec.map_grid, spec.map_size, "map"),
        (&spec.lane_grid, spec.lane_size, "lane"),
        (
            &spec.occ_grid,
            (spec.occ_size.0, spec.occ_size.1),
            "occupancy",
        ),
    ]
}

impl BevExtent {
    /// The union of the four head grids of `spec`; errors on a grid with a non-finite origin,
    /// a bad cell size or zero rows or columns.
    pub fn of_spec(spec: &DecodeSpec) -> Result<Self> {
        let mut e = BevExtent {
            x_min: f32::INFINITY,
            x_max: f32::NEG_INFINITY,
            y_min: f32::INFINITY,
            y_max: f32::NEG_INFINITY,
        };
        for (g, (rows, cols), what) in head_grids(spec) {
            g.check()
                .map_err(|err| Error::invalid(format!("{what} grid: {err}")))?;
            if rows == 0 || cols == 0 {
                return Err(Error::invalid(format!(
                    "{what} grid has {rows} rows and {cols} columns"
                )));
            }
            let x1 = g.x_min + cols as f32 * g.cell;
            let y1 = g.y_min + rows as f32 * g.cell;
            if !(x1.is_finite() && y1.is_finite()) {
                return Err(Error::invalid(format!("{what} grid extent is not finite")));
            }
            e.x_min = e.x_min.min(g.x_min);
            e.x_max = e.x_max.max(x1);
            e.y_min = e.y_min.min(g.y_min);
            e.y_max = e.y_max.max(y1);
        }
        Ok(e)
    }

    /// Canvas (width, height) in pixels at `px_per_m`: `ceil` of the extent's y and x spans
    /// (in pixels, less 0.001).
    pub fn canvas_size(&self, px_per_m: f32) -> Result<(u32, u32)> {
        if !(px_per_m.is_finite() && px_per_m > 0.0) {
            return Err(Error::invalid(format!(
                "pixels per metre {px_per_m} must be finite and > 0"
            )));
        }
        let side = |span: f32| {
            // A thousandth of a pixel of slack: 102.4 m at 5 px/m is 512 pixels, not 513.
            let s = (f64::from(span) * f64::from(px_per_m) - 1e-3).ceil();
            (s >= 1.0 && s <= f64::from(MAX_SIDE)).then_some(s as u32)
        };
        match (side(self.y_max - self.y_min), side(self.x_max - self.x_min)) {
            (Some(w), Some(h)) => Ok((w, h)),
            _ => Err(Error::invalid(format!(
                "BEV panel of {} x {} m at {px_per_m} px/m is not 1..={MAX_SIDE} pixels a side",
                self.x_max - self.x_min,
                self.y_max - self.y_min
            ))),
        }
    }

    /// Continuous canvas coordinates `[u, v]` of ego point `[x, y]` (see the module doc).
    pub fn to_canvas(&self, px_per_m: f32, p: [f32; 2]) -> [f32; 2] {
        [
            (self.y_max - p[1]) * px_per_m,
            (self.x_max - p[0]) * px_per_m,
        ]
    }
}

/// Pixels per metre of the demo pictures: the larger side of the extent of `spec` becomes
/// [`DEMO_PANEL_PX`] pixels.
pub fn demo_px_per_m(spec: &DecodeSpec) -> Result<f32> {
    let e = BevExtent::of_spec(spec)?;
    let span = (e.x_max - e.x_min).max(e.y_max - e.y_min);
    Ok(DEMO_PANEL_PX / span)
}

/// Which layers a BEV panel draws (the ego marker is always drawn).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layers {
    /// Occupancy top view.
    pub occupancy: bool,
    /// Map layers.
    pub map: bool,
    /// Lane polylines.
    pub lanes: bool,
    /// Box footprints.
    pub boxes: bool,
}

impl Layers {
    /// Every layer.
    pub const ALL: Layers = Layers {
        occupancy: true,
        map: true,
        lanes: true,
        boxes: true,
    };
}

/// Errors unless `d`'s raster sizes match `spec` and its buffers have those sizes.
fn check_decoded(d: &Decoded, spec: &DecodeSpec) -> Result<()> {
    if d.map_size != spec.map_size {
        return Err(Error::invalid(format!(
            "decoded map is {:?} cells, the spec's map grid {:?}",
            d.map_size, spec.map_size
        )));
    }
    let cells = d.map_size.0.checked_mul(d.map_size.1);
    if cells != Some(d.map_mask.len()) {
        return Err(Error::invalid(format!(
            "decoded map mask has {} bytes for {:?} cells",
            d.map_mask.len(),
            d.map_size
        )));
    }
    let occ = (spec.occ_size.0, spec.occ_size.1, spec.occ.nz);
    if d.occ_size != occ {
        return Err(Error::invalid(format!(
            "decoded occupancy is {:?} (rows, cols, z), the spec's {occ:?}",
            d.occ_size
        )));
    }
    let voxels = (d.occ_size.0.checked_mul(d.occ_size.1)).and_then(|c| c.checked_mul(d.occ_size.2));
    if voxels != Some(d.voxels.len()) {
        return Err(Error::invalid(format!(
            "decoded occupancy has {} voxels for {:?}",
            d.voxels.len(),
            d.occ_size
        )));
    }
    Ok(())
}

/// The class of each occupancy column's highest voxel that is not `free`, `None` for an
/// all-free column; index `row * cols + col`. `voxels` is `[rows][cols][nz]`.
pub fn occupancy_top_view(voxels: &[u8], nz: usize, free: u8) -> Vec<Option<u8>> {
    if nz == 0 {
        return Vec::new();
    }
    voxels
        .chunks_exact(nz)
        .map(|col| col.iter().rev().copied().find(|&c| c != free))
        .collect()
}

/// For each of `n` pixels along a canvas axis whose ego coordinate falls from `hi` at the
/// canvas edge: the index of the grid cell (`lo + i cell`, `count` cells) holding the pixel
/// centre, `None` outside.
fn axis_cells(
    n: u32,
    hi: f32,
    px_per_m: f32,
    lo: f32,
    cell: f32,
    count: usize,
) -> Vec<Option<usize>> {
    let (hi, ppm, lo, cell) = (
        f64::from(hi),
        f64::from(px_per_m),
        f64::from(lo),
        f64::from(cell),
    );
    (0..n)
        .map(|p| {
            let c = hi - (f64::from(p) + 0.5) / ppm;
            let i = ((c - lo) / cell).floor();
            (i >= 0.0 && i < count as f64).then_some(i as usize)
        })
        .collect()
}

/// Recolours every canvas pixel whose centre lies in a cell of `grid` (`size` = rows, cols):
/// `colour(cell index row * cols + col, current colour)`, `None` keeps the pixel.
fn raster(
    img: &mut RgbImage,
    ext: &BevExtent,
    px_per_m: f32,
    grid: &BevGrid,
    size: (usize, usize),
    mut colour: impl FnMut(usize, [u8; 3]) -> Option<[u8; 3]>,
) {
    let (rows, cols) = size;
    let (w, h) = img.dimensions();
    // Canvas columns run along -y (grid rows), canvas rows along -x (grid columns).
    let row_of_u = axis_cells(w, ext.y_max, px_per_m, grid.y_min, grid.cell, rows);
    let col_of_v = axis_cells(h, ext.x_max, px_per_m, grid.x_min, grid.cell, cols);
    for (v, ix) in col_of_v.iter().enumerate() {
        let Some(ix) = *ix else { continue };
        for (u, iy) in row_of_u.iter().enumerate() {
            let Some(iy) = *iy else { continue };
            let px = img.get_pixel_mut(u as u32, v as u32);
            if let Some(c) = colour(iy * cols + ix, px.0) {
                px.0 = c;
            }
        }
    }
}

/// Line width of the vector layers at `px_per_m`: about 0.4 m, 1 to 4 pixels.
fn line_width(px_per_m: f32) -> u32 {
    (px_per_m / 2.5).round().clamp(1.0, 4.0) as u32
}

/// The four canvas corners (front-left, front-right, rear-right, rear-left) of a footprint
/// centred at `c` with `[length, width]` and `yaw`, and the front-edge midpoint.
fn footprint(
    ext: &BevExtent,
    px_per_m: f32,
    c: [f32; 2],
    size: [f32; 2],
    yaw: f32,
) -> ([[f32; 2]; 4], [f32; 2]) {
    let (s, co) = yaw.sin_cos();
    let (hl, hw) = (size[0].abs() / 2.0, size[1].abs() / 2.0);
    // Heading (co, s), left (-s, co).
    let at =
        |a: f32, b: f32| ext.to_canvas(px_per_m, [c[0] + a * co - b * s, c[1] + a * s + b * co]);
    (
        [at(hl, hw), at(hl, -hw), at(-hl, -hw), at(-hl, hw)],
        at(hl, 0.0),
    )
}

/// One BEV panel of a frame's decoded outputs in ego coordinates, +x up (forward), +y left,
/// one fixed extent covering the union of the head grids, `px_per_m` pixels per metre, all
/// layers (see the module doc).
pub fn bev_panel(d: &Decoded, spec: &DecodeSpec, px_per_m: f32) -> Result<RgbImage> {
    bev_panel_layers(d, spec, px_per_m, Layers::ALL)
}

/// [`bev_panel`] with only the chosen `layers` (and the ego marker).
pub fn bev_panel_layers(
    d: &Decoded,
    spec: &DecodeSpec,
    px_per_m: f32,
    layers: Layers,
) -> Result<RgbImage> {
    let ext = BevExtent::of_spec(spec)?;
    let (w, h) = ext.canvas_size(px_per_m)?;
    check_decoded(d, spec)?;
    let mut img = RgbImage::from_pixel(w, h, Rgb(palette::BACKGROUND));
    let lw = line_width(px_per_m);
    // Distance grid every GRID_M metres and the panel's frame, under everything else.
    let lines = |lo: f32, hi: f32| {
        ((lo / GRID_M).ceil() as i64..=(hi / GRID_M).floor() as i64).map(|k| k as f32 * GRID_M)
    };
    for x in lines(ext.x_min, ext.x_max) {
        let (a, b) = ([x, ext.y_max], [x, ext.y_min]);
        draw::line(
            &mut img,
            ext.to_canvas(px_per_m, a),
            ext.to_canvas(px_per_m, b),
            palette::GRID,
            1,
        );
    }
    for y in lines(ext.y_min, ext.y_max) {
        let (a, b) = ([ext.x_max, y], [ext.x_min, y]);
        draw::line(
            &mut img,
            ext.to_canvas(px_per_m, a),
            ext.to_canvas(px_per_m, b),
            palette::GRID,
            1,
        );
    }
    draw::rect_outline(&mut img, 0, 0, i64::from(w), i64::from(h), palette::GRID);

    if layers.occupancy {
        let top = occupancy_top_view(&d.voxels, d.occ_size.2, spec.occ.free_class);
        let size = (d.occ_size.0, d.occ_size.1);
        raster(&mut img, &ext, px_per_m, &spec.occ_grid, size, |i, _| {
            top.get(i).copied().flatten().map(palette::occ)
        });
    }
    if layers.map {
        raster(
            &mut img,
            &ext,
            px_per_m,
            &spec.map_grid,
            d.map_size,
            |i, under| {
                let m = d.map_mask.get(i).copied().unwrap_or(0);
                (m != 0).then(|| {
                    (0..8).filter(|k| m >> k & 1 == 1).fold(under, |c, k| {
                        draw::mix(c, palette::map(k), palette::MAP_ALPHA)
                    })
                })
            },
        );
    }
    if layers.lanes {
        for lane in &d.lanes {
            let pts: Vec<[f32; 2]> = (lane.points.iter())
                .map(|&p| ext.to_canvas(px_per_m, p))
                .collect();
            draw::polyline(&mut img, &pts, palette::lane(lane.class), lw);
        }
    }
    if layers.boxes {
        for b in &d.boxes {
            let c = palette::object(b.class);
            let centre = [b.center[0], b.center[1]];
            let (corners, front) = footprint(&ext, px_per_m, centre, [b.size[0], b.size[1]], b.yaw);
            draw::polygon(&mut img, &corners, c, lw);
            draw::line(&mut img, ext.to_canvas(px_per_m, centre), front, c, lw);
        }
    }
    // The ego car: a filled rectangle (pixel centres inside the footprint) and a dark tick.
    let [u0, v0] = ext.to_canvas(px_per_m, [EGO_SIZE[0] / 2.0, EGO_SIZE[1] / 2.0]);
    let [u1, v1] = ext.to_canvas(px_per_m, [-EGO_SIZE[0] / 2.0, -EGO_SIZE[1] / 2.0]);
    let r = |a: f32| (a - 0.5).ceil().clamp(-1.0, MAX_SIDE as f32 + 1.0) as i64;
    draw::fill_rect(
        &mut img,
        r(u0),
        r(v0),
        r(u1).max(r(u0) + 1),
        r(v1).max(r(v0) + 1),
        palette::EGO,
    );
    draw::line(
        &mut img,
        ext.to_canvas(px_per_m, [0.0, 0.0]),
        ext.to_canvas(px_per_m, [EGO_SIZE[0] / 2.0, 0.0]),
        palette::BACKGROUND,
        1,
    );
    Ok(img)
}

/// `top` above `bottom`, left-aligned, on the background colour.
fn stack(top: &RgbImage, bottom: &RgbImage) -> RgbImage {
    let w = top.width().max(bottom.width());
    let mut out = RgbImage::from_pixel(w, top.height() + bottom.height(), Rgb(palette::BACKGROUND));
    image::imageops::replace(&mut out, top, 0, 0);
    image::imageops::replace(&mut out, bottom, 0, i64::from(top.height()));
    out
}

/// Two images side by side with a gap, each with a short label drawn above it ("float",
/// "int8"): width `left + GAP + right`, height `LABEL_H + max(heights)`, images top-aligned
/// at `y = LABEL_H`, `left` at `x = 0`, `right` at `x = left.width() + GAP`.
pub fn side_by_side(left: &RgbImage, right: &RgbImage, labels: (&str, &str)) -> RgbImage {
    let w = left.width() + GAP + right.width();
    let h = LABEL_H + left.height().max(right.height());
    let mut out = RgbImage::from_pixel(w, h, Rgb(palette::BACKGROUND));
    let rx = i64::from(left.width() + GAP);
    image::imageops::replace(&mut out, left, 0, i64::from(LABEL_H));
    image::imageops::replace(&mut out, right, rx, i64::from(LABEL_H));
    let y = i64::from(LABEL_PAD);
    font::draw_text(
        &mut out,
        i64::from(LABEL_PAD),
        y,
        labels.0,
        LABEL_SCALE,
        palette::TEXT,
    );
    font::draw_text(
        &mut out,
        rx + i64::from(LABEL_PAD),
        y,
        labels.1,
        LABEL_SCALE,
        palette::TEXT,
    );
    out
}

/// One legend entry: swatch colour and text.
type Entry = ([u8; 3], String);

/// Per-class counts `(class, float, int8)` of classes present in either.
fn paired<K: Ord + Copy>(a: &[K], b: &[K]) -> Vec<(K, usize, usize)> {
    let mut m = std::collections::BTreeMap::<K, (usize, usize)>::new();
    for &k in a {
        m.entry(k).or_default().0 += 1;
    }
    for &k in b {
        m.entry(k).or_default().1 += 1;
    }
    m.into_iter().map(|(k, (x, y))| (k, x, y)).collect()
}

/// The legend's sections (title, entries) for a float and an INT8 decode of one frame.
fn legend_sections(f: &Decoded, q: &Decoded, free: u8) -> Vec<(&'static str, Vec<Entry>)> {
    let boxes = |d: &Decoded| d.boxes.iter().map(|b| b.class).collect::<Vec<_>>();
    let lanes = |d: &Decoded| d.lanes.iter().map(|l| l.class).collect::<Vec<_>>();
    let map = |d: &Decoded| {
        (d.map_mask.iter())
            .flat_map(|&m| (0..8usize).filter(move |k| m >> k & 1 == 1))
            .collect::<Vec<_>>()
    };
    let occ = |d: &Decoded| {
        occupancy_top_view(&d.voxels, d.occ_size.2, free)
            .into_iter()
            .flatten()
            .collect::<Vec<_>>()
    };
    let entries = |v: Vec<(String, [u8; 3], usize, usize)>| {
        v.into_iter()
            .map(|(name, c, a, b)| (c, format!("{name} {a}|{b}")))
            .collect::<Vec<_>>()
    };
    vec![
        (
            "boxes",
            entries(
                (paired(&boxes(f), &boxes(q)).into_iter())
                    .map(|(k, a, b)| (palette::object_name(k), palette::object(k), a, b))
                    .collect(),
            ),
        ),
        (
            "lanes",
            entries(
                (paired(&lanes(f), &lanes(q)).into_iter())
                    .map(|(k, a, b)| (palette::lane_name(k), palette::lane(k), a, b))
                    .collect(),
            ),
        ),
        (
            "map cells",
            entries(
                (paired(&map(f), &map(q)).into_iter())
                    .map(|(k, a, b)| {
                        let c = draw::mix(palette::BACKGROUND, palette::map(k), palette::MAP_ALPHA);
                        (palette::map_name(k), c, a, b)
                    })
                    .collect(),
            ),
        ),
        (
            "occupancy columns",
            entries(
                (paired(&occ(f), &occ(q)).into_iter())
                    .map(|(k, a, b)| (palette::occ_name(k), palette::occ(k), a, b))
                    .collect(),
            ),
        ),
    ]
}

/// A legend strip `width` pixels wide: a header line, then per section its title and its
/// entries (swatch + text), wrapped onto as many lines as needed.
fn legend(sections: &[(&str, Vec<Entry>)], width: u32) -> RgbImage {
    let s = LABEL_SCALE;
    let line_h = font::text_height(s) + LABEL_PAD;
    let sw = font::text_height(s);
    let pad = LABEL_PAD;
    // Lay out first (positions), then draw on a canvas of the needed height.
    let mut texts: Vec<(u32, u32, String, [u8; 3])> = Vec::new();
    let mut swatches: Vec<(u32, u32, [u8; 3])> = Vec::new();
    let mut y = pad;
    texts.push((pad, y, "counts float|int8".into(), palette::TEXT));
    y += line_h;
    for (title, entries) in sections {
        if entries.is_empty() {
            continue;
        }
        let head = format!("{title}:");
        texts.push((pad, y, head.clone(), palette::TEXT));
        let mut x = pad + font::text_width(&head, s) + 3 * pad;
        for (c, text) in entries {
            let need = sw + pad + font::text_width(text, s) + 3 * pad;
            if x + need > width && x > pad {
                x = pad + 4 * font::ADVANCE * s;
                y += line_h;
            }
            swatches.push((x, y, *c));
            texts.push((x + sw + pad, y, text.clone(), palette::TEXT));
            x += need;
        }
        y += line_h;
    }
    let mut img = RgbImage::from_pixel(width.max(1), y + pad, Rgb(palette::BACKGROUND));
    for (x, y, c) in swatches {
        let (x, y, sw) = (i64::from(x), i64::from(y), i64::from(sw));
        draw::fill_rect(&mut img, x, y, x + sw, y + sw, c);
    }
    for (x, y, t, c) in texts {
        font::draw_text(&mut img, i64::from(x), i64::from(y), &t, s, c);
    }
    img
}

/// Encodes `img` as PNG and writes it atomically.
pub fn write_png(path: &Path, img: &RgbImage) -> Result<()> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| Error::format(path.display().to_string(), e))?;
    write_atomically(path, &bytes)
}

/// The demo's BEV picture of one frame: float | int8 panels side by side at
/// [`demo_px_per_m`], all layers, with the legend strip below.
pub fn frame_bev_picture(float: &Decoded, int8: &Decoded, spec: &DecodeSpec) -> Result<RgbImage> {
    let ppm = demo_px_per_m(spec)?;
    let f = bev_panel(float, spec, ppm)?;
    let q = bev_panel(int8, spec, ppm)?;
    let both = side_by_side(&f, &q, ("float", "int8"));
    let sections = legend_sections(float, int8, spec.occ.free_class);
    Ok(stack(&both, &legend(&sections, both.width())))
}

/// Writes the demo's set for one frame into `dir` (created if missing):
/// `cameras_{frame:02}.png` ([`camera_mosaic`]) and `bev_{frame:02}.png`
/// ([`frame_bev_picture`]: float | int8 side by side, all tasks); returns the paths written.
/// Both pictures are made before anything is written, so bad input writes nothing.
#[allow(clippy::too_many_arguments)]
pub fn write_frame_pictures(
    dir: &Path,
    frame: usize,
    images_u8: &[u8],
    n: usize,
    h: usize,
    w: usize,
    float: &Decoded,
    int8: &Decoded,
    spec: &DecodeSpec,
) -> Result<Vec<PathBuf>> {
    let cameras = camera_mosaic(images_u8, n, h, w)?;
    let bev = frame_bev_picture(float, int8, spec)?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::with_capacity(2);
    for (name, img) in [
        (format!("cameras_{frame:02}.png"), &cameras),
        (format!("bev_{frame:02}.png"), &bev),
    ] {
        let p = dir.join(name);
        write_png(&p, img)?;
        written.push(p);
    }
    Ok(written)
}

#[cfg(test)]
mod tests;
