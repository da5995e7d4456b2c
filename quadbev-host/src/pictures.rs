//! PNG pictures of one frame for `quadbev demo`: the ground truth and what the float network
//! and the INT8 engine produced, side by side.
//!
//! Per frame, [`write_frame_pictures`] writes `cameras_{frame:02}.png` (the camera input as a
//! [`camera_mosaic`]) and `bev_{frame:02}.png` (one [`bev_panel`] per side, e.g. ground truth
//! | float | int8, labelled, with a legend strip below listing every class drawn and its
//! count on each side, `truth|float|int8`: boxes, lanes, map cells, occupancy columns).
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

mod bev;
pub mod draw;
pub mod font;
mod legend;
pub mod palette;

pub use bev::{
    bev_panel, bev_panel_layers, demo_px_per_m, occupancy_top_view, BevExtent, Layers,
    DEMO_PANEL_PX, EGO_SIZE, GRID_M,
};

use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};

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

/// [`camera_mosaic`] with each tile's name (e.g. the rig's camera names) drawn in its
/// top-left corner, light text on a dark box; errors unless there is one name per camera.
pub fn camera_mosaic_labelled(
    images: &[u8],
    n: usize,
    h: usize,
    w: usize,
    names: &[&str],
) -> Result<RgbImage> {
    if names.len() != n {
        return Err(Error::invalid(format!(
            "camera mosaic: {} names for {n} cameras",
            names.len()
        )));
    }
    let mut out = camera_mosaic(images, n, h, w)?;
    let cols = n.min(MOSAIC_COLS);
    let gap = MOSAIC_GAP as usize;
    for (k, name) in names.iter().enumerate() {
        let (tx, ty) = ((k % cols) * (w + gap), (k / cols) * (h + gap));
        // Box and text stay inside the tile.
        let bw = font::text_width(name, 1).saturating_add(2).min(w as u32);
        let bh = (font::text_height(1) + 2).min(h as u32);
        let (x0, y0) = (tx as i64, ty as i64);
        let mut tile = RgbImage::from_pixel(bw, bh, Rgb(palette::BACKGROUND));
        font::draw_text(&mut tile, 1, 1, name, 1, palette::TEXT);
        image::imageops::replace(&mut out, &tile, x0, y0);
    }
    Ok(out)
}

/// `top` above `bottom`, left-aligned, on the background colour.
fn stack(top: &RgbImage, bottom: &RgbImage) -> RgbImage {
    let w = top.width().max(bottom.width());
    let mut out = RgbImage::from_pixel(w, top.height() + bottom.height(), Rgb(palette::BACKGROUND));
    image::imageops::replace(&mut out, top, 0, 0);
    image::imageops::replace(&mut out, bottom, 0, i64::from(top.height()));
    out
}

/// Images in a row with a [`GAP`] between them, each with a short label drawn above it
/// ("float", "int8"): width the sum of the widths plus the gaps, height
/// `LABEL_H + max(heights)`, images top-aligned at `y = LABEL_H`, the first at `x = 0`, each
/// next one `GAP` right of the one before.
pub fn side_by_side(panels: &[(&RgbImage, &str)]) -> RgbImage {
    let gaps = GAP * panels.len().saturating_sub(1) as u32;
    let w = panels.iter().map(|(p, _)| p.width()).sum::<u32>() + gaps;
    let h = LABEL_H + panels.iter().map(|(p, _)| p.height()).max().unwrap_or(0);
    let mut out = RgbImage::from_pixel(w.max(1), h, Rgb(palette::BACKGROUND));
    let mut x = 0i64;
    for (img, label) in panels {
        image::imageops::replace(&mut out, *img, x, i64::from(LABEL_H));
        font::draw_text(
            &mut out,
            x + i64::from(LABEL_PAD),
            i64::from(LABEL_PAD),
            label,
            LABEL_SCALE,
            palette::TEXT,
        );
        x += i64::from(img.width() + GAP);
    }
    out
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

/// The demo's BEV picture of one frame: one panel per `(label, decode)` side (the demo's are
/// ground truth | float | int8) in a row at [`demo_px_per_m`], all layers, with the legend
/// strip below; an error for no sides.
pub fn frame_bev_picture(sides: &[(&str, &Decoded)], spec: &DecodeSpec) -> Result<RgbImage> {
    if sides.is_empty() {
        return Err(Error::invalid("a BEV picture needs at least one side"));
    }
    let ppm = demo_px_per_m(spec)?;
    let panels = sides
        .iter()
        .map(|(_, d)| bev_panel(d, spec, ppm))
        .collect::<Result<Vec<_>>>()?;
    let labels: Vec<&str> = sides.iter().map(|(l, _)| *l).collect();
    let row: Vec<(&RgbImage, &str)> = panels.iter().zip(labels.iter().copied()).collect();
    let row = side_by_side(&row);
    let decodes: Vec<&Decoded> = sides.iter().map(|(_, d)| *d).collect();
    let sections = legend::legend_sections(&decodes, spec.occ.free_class);
    Ok(stack(
        &row,
        &legend::legend(&sections, &labels, row.width()),
    ))
}

/// Writes the demo's set for one frame into `dir` (created if missing):
/// `cameras_{frame:02}.png` ([`camera_mosaic`]) and `bev_{frame:02}.png`
/// ([`frame_bev_picture`]: one panel per side, all tasks); returns the paths written.
/// Both pictures are made before anything is written, so bad input writes nothing.
#[allow(clippy::too_many_arguments)]
pub fn write_frame_pictures(
    dir: &Path,
    frame: usize,
    images_u8: &[u8],
    n: usize,
    h: usize,
    w: usize,
    sides: &[(&str, &Decoded)],
    spec: &DecodeSpec,
) -> Result<Vec<PathBuf>> {
    let cameras = camera_mosaic(images_u8, n, h, w)?;
    let bev = frame_bev_picture(sides, spec)?;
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
