//! The legend strip under the demo's BEV picture: per task, a swatch and `name a|b|...`
//! counts (one per panel, in panel order, e.g. `truth|float|int8`) for every class any decode
//! drew.

use image::{Rgb, RgbImage};

use super::bev::occupancy_top_view;
use super::{draw, font, palette, LABEL_PAD, LABEL_SCALE};
use crate::outputs::Decoded;

/// One legend entry: swatch colour and text.
type Entry = ([u8; 3], String);

/// Per-class counts `(class, count in each list)` of classes present in any list, classes
/// increasing.
fn counted<K: Ord + Copy>(lists: &[Vec<K>]) -> Vec<(K, Vec<usize>)> {
    let mut m = std::collections::BTreeMap::<K, Vec<usize>>::new();
    for (i, list) in lists.iter().enumerate() {
        for &k in list {
            m.entry(k).or_insert_with(|| vec![0; lists.len()])[i] += 1;
        }
    }
    m.into_iter().collect()
}

/// The legend's sections (title, entries) for the decodes of one frame, one per panel.
pub(super) fn legend_sections(sides: &[&Decoded], free: u8) -> Vec<(&'static str, Vec<Entry>)> {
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
    let entries = |v: Vec<(String, [u8; 3], Vec<usize>)>| {
        v.into_iter()
            .map(|(name, c, n)| {
                let n: Vec<String> = n.iter().map(usize::to_string).collect();
                (c, format!("{name} {}", n.join("|")))
            })
            .collect::<Vec<_>>()
    };
    let each = |f: &dyn Fn(&Decoded) -> Vec<u8>| sides.iter().map(|d| f(d)).collect::<Vec<_>>();
    let map_lists: Vec<Vec<usize>> = sides.iter().map(|d| map(d)).collect();
    vec![
        (
            "boxes",
            entries(
                (counted(&each(&boxes)).into_iter())
                    .map(|(k, n)| (palette::object_name(k), palette::object(k), n))
                    .collect(),
            ),
        ),
        (
            "lanes",
            entries(
                (counted(&each(&lanes)).into_iter())
                    .map(|(k, n)| (palette::lane_name(k), palette::lane(k), n))
                    .collect(),
            ),
        ),
        (
            "map cells",
            entries(
                (counted(&map_lists).into_iter())
                    .map(|(k, n)| {
                        let c = draw::mix(palette::BACKGROUND, palette::map(k), palette::MAP_ALPHA);
                        (palette::map_name(k), c, n)
                    })
                    .collect(),
            ),
        ),
        (
            "occupancy columns",
            entries(
                (counted(&each(&occ)).into_iter())
                    .map(|(k, n)| (palette::occ_name(k), palette::occ(k), n))
                    .collect(),
            ),
        ),
    ]
}

/// A legend strip `width` pixels wide: a header line (`counts ` + the panel labels joined by
/// `|`), then per section its title and its entries (swatch + text), wrapped onto as many
/// lines as needed.
pub(super) fn legend(sections: &[(&str, Vec<Entry>)], labels: &[&str], width: u32) -> RgbImage {
    let s = LABEL_SCALE;
    let line_h = font::text_height(s) + LABEL_PAD;
    let sw = font::text_height(s);
    let pad = LABEL_PAD;
    // Lay out first (positions), then draw on a canvas of the needed height.
    let mut texts: Vec<(u32, u32, String, [u8; 3])> = Vec::new();
    let mut swatches: Vec<(u32, u32, [u8; 3])> = Vec::new();
    let mut y = pad;
    texts.push((
        pad,
        y,
        format!("counts {}", labels.join("|")),
        palette::TEXT,
    ));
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
