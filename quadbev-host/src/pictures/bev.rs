//! The BEV panel: one frame's decoded outputs drawn in the ego frame (orientation, extent
//! and layers in the [parent module's doc](super)).

use image::{Rgb, RgbImage};
use quadbev_core::decode::BevGrid;

use super::{draw, palette, MAX_SIDE};
use crate::outputs::{DecodeSpec, Decoded};
use crate::{Error, Result};

/// Target panel size of the demo pictures (the larger side), pixels.
pub const DEMO_PANEL_PX: f32 = 512.0;
/// Spacing of the distance grid lines, metres (lines at multiples of it, through the ego).
pub const GRID_M: f32 = 10.0;
/// Ego marker length and width, metres.
pub const EGO_SIZE: [f32; 2] = [4.0, 1.8];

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
pub(super) fn line_width(px_per_m: f32) -> u32 {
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
    // Distance grid every GRID_M metres (left out when its lines would be under 4 pixels
    // apart) and the panel's frame, under everything else.
    let lines = |lo: f32, hi: f32| {
        let (k0, k1) = if GRID_M * px_per_m >= 4.0 {
            ((lo / GRID_M).ceil() as i64, (hi / GRID_M).floor() as i64)
        } else {
            (1, 0)
        };
        (k0..=k1).map(|k| k as f32 * GRID_M)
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
        // The colour of each column, looked up once per column rather than per pixel.
        let colours: Vec<Option<[u8; 3]>> = top.iter().map(|c| c.map(palette::occ)).collect();
        let size = (d.occ_size.0, d.occ_size.1);
        raster(&mut img, &ext, px_per_m, &spec.occ_grid, size, |i, _| {
            colours.get(i).copied().flatten()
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
