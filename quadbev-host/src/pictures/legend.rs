//! The legend strip under the demo's BEV picture: per task, a swatch and `name float|int8`
//! counts for every class either decode drew.

use image::{Rgb, RgbImage};

use super::bev::occupancy_top_view;
use super::{draw, font, palette, LABEL_PAD, LABEL_SCALE};
use crate::outputs::Decoded;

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
pub(super) fn legend_sections(
    f: &Decoded,
    q: &Decoded,
    free: u8,
) -> Vec<(&'static str, Vec<Entry>)> {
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
pub(super) fn legend(sections: &[(&str, Vec<Entry>)], width: u32) -> RgbImage {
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
