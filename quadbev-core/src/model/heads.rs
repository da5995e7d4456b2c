//! The Heads section: what each graph output is for (which head, which decoder input) and
//! how each head is decoded (its grid and decoder settings), so that firmware decodes any
//! model from its blob alone, with no model-specific code. [`Heads::parse`] reads it without
//! allocation and checks every field; [`Heads::check_model`] checks it against the graph
//! (the frame decoder, [`crate::decode::frame::FrameDecoder::new`], calls it); [`encode`]
//! writes it (the host's blob writer calls it: one implementation of the format).
//!
//! # Heads section payload (kind [`SectionKind::Heads`], element type bytes, little endian)
//!
//! | offset | size | field | rule on load |
//! |---|---|---|---|
//! | 0  | 4 | magic `b"QHDS"` | |
//! | 4  | 4 | version, u32 = [`HEADS_VERSION`] | |
//! | 8  | 4 | output_count, u32 | `<= MAX_IO` (64); `=` the graph's output count |
//! | 12 | 4 | head_count, u32 | `<=` [`MAX_HEAD_RECORDS`] (4) |
//! | 16 | 4 * output_count | output records, one per graph output, in graph output order | below |
//! | then | 112 * head_count | head records, in increasing head value (det, map, lane, occ) | below |
//!
//! The payload length must be exactly the sum.
//!
//! Output record (4 bytes):
//!
//! | offset | size | field | rule on load |
//! |---|---|---|---|
//! | 0 | 1 | role ([`Role`]: 0 other / not decoded; det 1 heatmap, 2 reg, 3 height, 4 dim, 5 rot, 6 vel; 7 map logits; lane 8 confidence, 9 offset, 10 embedding, 11 class; occ 12 logits or 13 classes) | known |
//! | 1 | 1 | head of the output ([`Head`]: 0 shared, 1 det, 2 map, 3 lane, 4 occ) | known; a decoded role's own head; `=` the head of the op that writes the output (shared for a graph input) |
//! | 2 | 2 | reserved | zero |
//!
//! Head record (112 bytes):
//!
//! | offset | size | field | rule on load |
//! |---|---|---|---|
//! | 0  | 1 | head, 1 det / 2 map / 3 lane / 4 occ | greater than the previous record's |
//! | 1  | 3 | reserved | zero |
//! | 4  | 4 | grid `x_min`, f32 bits (metres; [`BevGrid`]) | finite |
//! | 8  | 4 | grid `y_min`, f32 bits | finite |
//! | 12 | 4 | grid `cell`, f32 bits | finite, `> 0` |
//! | 16 | 4 | rows, u32 | `>= 1`; `=` every decoded output's `h` |
//! | 20 | 4 | cols, u32 | `>= 1`; `=` every decoded output's `w` |
//! | 24 | 88 | settings of the head (below) | bytes a head does not use are zero |
//!
//! Detection settings ([`DetHead`]):
//!
//! | offset | size | field | rule on load |
//! |---|---|---|---|
//! | 24 | 4 | score threshold, f32 bits ([`DetConfig::score_threshold`]) | finite |
//! | 28 | 4 | boxes kept per group, u32 ([`DetConfig::max_per_task`]) | `>= 1` |
//! | 32 | 4 | top-K per group, u32 | `>= 1` (the decoder's capacity `K` must hold it) |
//! | 36 | 4 | group count, u32 | `1..=`[`MAX_DET_GROUPS`] |
//! | 40 | 8 * 8 | NMS groups ([`DetGroup`]): first class u16, classes u16, radius f32 bits | used ones: the first class of group `g` is the classes of groups `0..g` summed (the groups tile the heatmap's classes in order), classes `>= 1`, all classes `<= 256`, radius finite and `>= 0`; unused ones zero |
//! | 104 | 8 | reserved | zero |
//!
//! Map settings ([`MapHead`]): at 24 the class count, u32, `1..=`[`MAX_MAP_CLASSES`].
//!
//! Lane settings ([`LaneHead`]):
//!
//! | offset | size | field | rule on load |
//! |---|---|---|---|
//! | 24 | 4 | confidence threshold, f32 bits ([`LaneConfig::confidence_threshold`]) | finite |
//! | 28 | 4 | cluster distance, f32 bits | finite, `> 0` |
//! | 32 | 4 | minimum cells of a lane, u32 | any |
//! | 36 | 4 | class count, u32 | `1..=`[`MAX_LANE_CLASSES`] |
//!
//! Occupancy settings ([`OccHead`]):
//!
//! | offset | size | field | rule on load |
//! |---|---|---|---|
//! | 24 | 4 | height bins `nz`, u32 | `>= 1` |
//! | 28 | 4 | classes, u32 (free included) | `1..=256` |
//! | 32 | 4 | free class, u32 | `< classes` |
//! | 36 | 4 | `z` of the lowest bin's floor, f32 bits (metres) | finite |
//! | 40 | 4 | height of one bin, f32 bits (metres) | finite, `> 0` |
//!
//! Roles and records fit together: a head with a record has each of its roles on exactly one
//! output (the occupancy head: `occ.logits` or `occ.classes`, not both); a decoded role
//! appears at most once and only for a head with a record. A head
//! without a record is not decoded (its outputs, role 0, are still digested when it runs).
//!
//! # Checks against the graph ([`Heads::check_model`])
//!
//! The output count is the graph's; each output's head is the head of the op writing it;
//! every decoded output is an `i8` tensor (`occ.classes`: `u8`) `1 x rows x cols x c` on its head's grid with the
//! channels of its role: `det.heatmap` the groups' classes summed, `det.reg` 2, `det.height`
//! 1, `det.dim` 3, `det.rot` 2, `det.vel` 2, `map.logits` the map classes, `lane.confidence`
//! 1, `lane.offset` 1, `lane.embedding` 2, `lane.class` the lane classes, `occ.logits`
//! `nz * classes` (channel `z * classes + k`), `occ.classes` `nz` (channel `z`: the class of
//! the voxel at height bin `z`).
//!
//! Errors are [`Error::BlobHeads`], naming the record ([`HeadsPlace`]) and what is wrong.

use core::fmt;

use heapless::Vec;

use crate::decode::det::{DetConfig, DetGroup, MAX_DET_GROUPS};
use crate::decode::lane::{LaneConfig, MAX_LANE_CLASSES};
use crate::decode::map::MAX_MAP_CLASSES;
use crate::decode::occ::OccConfig;
use crate::decode::BevGrid;
use crate::error::{Error, Result};
use crate::exec::graph::{Elem, Head, MAX_IO};
use crate::exec::Model;
use crate::model::format::{read_u16, read_u32};
use crate::model::{Blob, ElemType, SectionKind};

/// Magic of the Heads payload.
pub const HEADS_MAGIC: [u8; 4] = *b"QHDS";
/// Version of the Heads payload this reader reads and the writer writes.
pub const HEADS_VERSION: u32 = 1;
/// Bytes of the Heads payload header.
pub const HEADS_HEADER_LEN: usize = 16;
/// Bytes of one output record.
pub const OUTPUT_RECORD_LEN: usize = 4;
/// Bytes of one head record.
pub const HEAD_RECORD_LEN: usize = 112;
/// Most head records (one per decoded head).
pub const MAX_HEAD_RECORDS: usize = 4;

/// Offset of the head-specific settings in a head record.
const SETTINGS_AT: usize = 24;
/// Offset of the first NMS group in a detection record.
const GROUPS_AT: usize = 40;
/// Bytes of one NMS group.
const GROUP_LEN: usize = 8;
/// Bytes a head's settings use, from the record's start (the rest is zero).
const fn used_len(head: Head) -> usize {
    match head {
        Head::Det => GROUPS_AT + GROUP_LEN * MAX_DET_GROUPS,
        Head::Map => SETTINGS_AT + 4,
        Head::Lane => SETTINGS_AT + 16,
        Head::Occ => SETTINGS_AT + 20,
        Head::Shared => SETTINGS_AT,
    }
}

/// What a graph output is for: one input of one head's decoder, or nothing decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum Role {
    /// Not decoded (digested when its head runs).
    Other = 0,
    /// Detection heatmap logits, one channel per class.
    DetHeatmap = 1,
    /// Detection sub-cell offset (x, y).
    DetReg = 2,
    /// Detection box centre height.
    DetHeight = 3,
    /// Detection log sizes (x, y, z).
    DetDim = 4,
    /// Detection yaw as (sin, cos).
    DetRot = 5,
    /// Detection velocity (vx, vy).
    DetVel = 6,
    /// Map logits, one channel per class.
    MapLogits = 7,
    /// Lane confidence logit.
    LaneConfidence = 8,
    /// Lane lateral offset.
    LaneOffset = 9,
    /// Lane instance embedding.
    LaneEmbedding = 10,
    /// Lane class logits.
    LaneClass = 11,
    /// Occupancy logits, `nz * classes` channels.
    OccLogits = 12,
    /// Occupancy class indices, `u8`, `nz` channels (the fused classifier's output, in place
    /// of [`Role::OccLogits`]).
    OccClasses = 13,
}

impl Role {
    /// The decoded roles in code order (1..=13).
    pub const DECODED: [Role; 13] = [
        Role::DetHeatmap,
        Role::DetReg,
        Role::DetHeight,
        Role::DetDim,
        Role::DetRot,
        Role::DetVel,
        Role::MapLogits,
        Role::LaneConfidence,
        Role::LaneOffset,
        Role::LaneEmbedding,
        Role::LaneClass,
        Role::OccLogits,
        Role::OccClasses,
    ];

    /// The stable code (the output record's role byte).
    pub const fn code(self) -> u8 {
        self as u8
    }

    /// The role with code `v`.
    pub fn from_code(v: u8) -> Option<Self> {
        if v == 0 {
            return Some(Role::Other);
        }
        Self::DECODED.iter().copied().find(|r| r.code() == v)
    }

    /// The head whose decoder reads the role (`None` for [`Role::Other`]).
    pub const fn head(self) -> Option<Head> {
        Some(match self {
            Role::Other => return None,
            Role::DetHeatmap
            | Role::DetReg
            | Role::DetHeight
            | Role::DetDim
            | Role::DetRot
            | Role::DetVel => Head::Det,
            Role::MapLogits => Head::Map,
            Role::LaneConfidence | Role::LaneOffset | Role::LaneEmbedding | Role::LaneClass => {
                Head::Lane
            }
            Role::OccLogits | Role::OccClasses => Head::Occ,
        })
    }

    /// The float graph's name of the output (`det.heatmap`, ..., `occ.logits`; `other`).
    pub const fn name(self) -> &'static str {
        match self {
            Role::Other => "other",
            Role::DetHeatmap => "det.heatmap",
            Role::DetReg => "det.reg",
            Role::DetHeight => "det.height",
            Role::DetDim => "det.dim",
            Role::DetRot => "det.rot",
            Role::DetVel => "det.vel",
            Role::MapLogits => "map.logits",
            Role::LaneConfidence => "lane.confidence",
            Role::LaneOffset => "lane.offset",
            Role::LaneEmbedding => "lane.embedding",
            Role::LaneClass => "lane.class",
            Role::OccLogits => "occ.logits",
            Role::OccClasses => "occ.classes",
        }
    }

    /// The role another output may hold instead of this one (the occupancy head reads its
    /// logits or, from a fused classifier, its class indices).
    pub const fn alternative(self) -> Option<Role> {
        match self {
            Role::OccLogits => Some(Role::OccClasses),
            Role::OccClasses => Some(Role::OccLogits),
            _ => None,
        }
    }

    /// The element type of an output with this role: `u8` class indices for
    /// [`Role::OccClasses`], `i8` codes for every other decoded role.
    pub const fn elem(self) -> Elem {
        match self {
            Role::OccClasses => Elem::U8,
            _ => Elem::I8,
        }
    }

    /// The decoded role named `name` ([`Role::name`]), [`Role::Other`] for any other name.
    pub fn from_name(name: &str) -> Self {
        Self::DECODED
            .iter()
            .copied()
            .find(|r| r.name() == name)
            .unwrap_or(Role::Other)
    }

    /// Index in [`Role::DECODED`] (`None` for [`Role::Other`]).
    pub const fn decoded_index(self) -> Option<usize> {
        match self {
            Role::Other => None,
            r => Some(r as usize - 1),
        }
    }

    /// The load error of a head record whose role has no output.
    const fn missing(self) -> &'static str {
        match self {
            Role::Other => "no output has the role",
            Role::DetHeatmap => "no output has the det.heatmap role",
            Role::DetReg => "no output has the det.reg role",
            Role::DetHeight => "no output has the det.height role",
            Role::DetDim => "no output has the det.dim role",
            Role::DetRot => "no output has the det.rot role",
            Role::DetVel => "no output has the det.vel role",
            Role::MapLogits => "no output has the map.logits role",
            Role::LaneConfidence => "no output has the lane.confidence role",
            Role::LaneOffset => "no output has the lane.offset role",
            Role::LaneEmbedding => "no output has the lane.embedding role",
            Role::LaneClass => "no output has the lane.class role",
            Role::OccLogits | Role::OccClasses => {
                "no output has the occ.logits or the occ.classes role"
            }
        }
    }
}

/// Where in the Heads section an error is (the `at` of [`Error::BlobHeads`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum HeadsPlace {
    /// The header, or the payload as a whole.
    Header,
    /// The record of graph output `k`.
    Output(u32),
    /// Head record `j` (its head byte is not a known head).
    Record(u32),
    /// The record of a head.
    Head(Head),
}

impl fmt::Display for HeadsPlace {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HeadsPlace::Header => f.write_str("header"),
            HeadsPlace::Output(k) => write!(f, "output {k}"),
            HeadsPlace::Record(j) => write!(f, "head record {j}"),
            HeadsPlace::Head(h) => write!(f, "{} record", head_name(*h)),
        }
    }
}

/// `det`, `map`, `lane`, `occ` or `shared`.
pub const fn head_name(h: Head) -> &'static str {
    match h {
        Head::Shared => "shared",
        Head::Det => "det",
        Head::Map => "map",
        Head::Lane => "lane",
        Head::Occ => "occ",
    }
}

fn herr(at: HeadsPlace, what: &'static str) -> Error {
    Error::BlobHeads { at, what }
}

fn out_place(k: usize) -> HeadsPlace {
    HeadsPlace::Output(u32::try_from(k).unwrap_or(u32::MAX))
}

/// A head's grid: where it lies ([`BevGrid`]) and its rows and columns.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct HeadGrid {
    /// Origin and cell size.
    pub grid: BevGrid,
    /// Rows (y cells); every decoded output's `h`.
    pub rows: usize,
    /// Columns (x cells); every decoded output's `w`.
    pub cols: usize,
}

impl HeadGrid {
    /// `rows * cols`, checked.
    pub fn cells(&self) -> Result<usize> {
        self.rows
            .checked_mul(self.cols)
            .ok_or(Error::SizeOverflow("head grid cells"))
    }
}

/// Detection decoding: grid, settings, top-K and NMS groups.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DetHead {
    /// The BEV grid of every detection output.
    pub grid: HeadGrid,
    /// Score threshold and boxes kept per group.
    pub config: DetConfig,
    /// Top-K candidates per group.
    pub top_k: usize,
    /// NMS groups tiling the heatmap's classes in order.
    pub groups: Vec<DetGroup, MAX_DET_GROUPS>,
}

impl DetHead {
    /// Heatmap classes (the groups' classes summed).
    pub fn classes(&self) -> usize {
        (self.groups.iter()).fold(0usize, |n, g| n.saturating_add(g.classes))
    }

    /// The most boxes a decode can keep: per group the smaller of the top-K and the boxes kept
    /// per group, summed. An output capacity of at least this never overflows.
    pub fn max_boxes(&self) -> usize {
        let per = self.top_k.min(self.config.max_per_task);
        per.saturating_mul(self.groups.len())
    }
}

/// Map decoding: grid and class count.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MapHead {
    /// The map grid.
    pub grid: HeadGrid,
    /// Classes (logit channels), at most [`MAX_MAP_CLASSES`].
    pub classes: usize,
}

/// Lane decoding: grid, settings and class count.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LaneHead {
    /// The lane grid.
    pub grid: HeadGrid,
    /// Thresholds and clustering.
    pub config: LaneConfig,
    /// Classes of the class branch, at most [`MAX_LANE_CLASSES`].
    pub classes: usize,
}

/// Occupancy decoding: grid, channel layout and the height of the bins.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct OccHead {
    /// The occupancy grid (x, y).
    pub grid: HeadGrid,
    /// Height bins, classes, free class.
    pub config: OccConfig,
    /// `z` of the lowest bin's floor, metres.
    pub z_min: f32,
    /// Height of one bin, metres.
    pub z_step: f32,
}

/// The decoder settings of every decoded head (`None`: the head is not decoded).
#[derive(Debug, Clone, PartialEq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct HeadSettings {
    /// Detection.
    pub det: Option<DetHead>,
    /// Map.
    pub map: Option<MapHead>,
    /// Lanes.
    pub lane: Option<LaneHead>,
    /// Occupancy.
    pub occ: Option<OccHead>,
}

impl HeadSettings {
    /// The grid of `head`, if it is decoded.
    pub fn grid(&self, head: Head) -> Option<HeadGrid> {
        match head {
            Head::Det => self.det.as_ref().map(|d| d.grid),
            Head::Map => self.map.map(|m| m.grid),
            Head::Lane => self.lane.map(|l| l.grid),
            Head::Occ => self.occ.map(|o| o.grid),
            Head::Shared => None,
        }
    }

    /// Number of decoded heads (head records).
    pub fn count(&self) -> usize {
        usize::from(self.det.is_some())
            + usize::from(self.map.is_some())
            + usize::from(self.lane.is_some())
            + usize::from(self.occ.is_some())
    }

    /// The channels an output of `role` has (`None` for [`Role::Other`] or a head without
    /// settings).
    pub fn channels(&self, role: Role) -> Option<usize> {
        Some(match role {
            Role::Other => return None,
            Role::DetHeatmap => self.det.as_ref()?.classes(),
            Role::DetReg | Role::DetRot | Role::DetVel | Role::LaneEmbedding => 2,
            Role::DetHeight | Role::LaneConfidence | Role::LaneOffset => 1,
            Role::DetDim => 3,
            Role::MapLogits => self.map?.classes,
            Role::LaneClass => self.lane?.classes,
            Role::OccLogits => {
                let o = self.occ?;
                o.config.nz.checked_mul(o.config.classes)?
            }
            Role::OccClasses => self.occ?.config.nz,
        })
    }
}

/// What one graph output is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct OutputRole {
    /// Decoder input, or [`Role::Other`].
    pub role: Role,
    /// The head the output belongs to (runs with).
    pub head: Head,
}

/// A parsed, checked Heads section, borrowing its output records.
#[derive(Debug, Clone)]
pub struct Heads<'a> {
    outputs: &'a [u8],
    output_count: usize,
    settings: HeadSettings,
}

fn f32_at(r: &[u8], at: usize) -> f32 {
    f32::from_bits(read_u32(r, at).unwrap_or(0))
}

fn u32_at(r: &[u8], at: usize) -> u32 {
    read_u32(r, at).unwrap_or(0)
}

fn usize_at(r: &[u8], at: usize, place: HeadsPlace) -> Result<usize> {
    usize::try_from(u32_at(r, at)).map_err(|_| herr(place, "field exceeds usize"))
}

fn all_zero(b: &[u8]) -> bool {
    b.iter().all(|&x| x == 0)
}

/// Payload bytes of `outputs` output records and `heads` head records, checked.
pub fn payload_len(outputs: usize, heads: usize) -> Result<usize> {
    let o = outputs.checked_mul(OUTPUT_RECORD_LEN);
    let h = heads.checked_mul(HEAD_RECORD_LEN);
    o.zip(h)
        .and_then(|(o, h)| o.checked_add(h)?.checked_add(HEADS_HEADER_LEN))
        .ok_or(Error::SizeOverflow("heads section length"))
}

fn parse_grid(r: &[u8], at: HeadsPlace) -> Result<HeadGrid> {
    let grid = BevGrid {
        x_min: f32_at(r, 4),
        y_min: f32_at(r, 8),
        cell: f32_at(r, 12),
    };
    if !(grid.x_min.is_finite() && grid.y_min.is_finite()) {
        return Err(herr(at, "grid origin not finite"));
    }
    if !(grid.cell.is_finite() && grid.cell > 0.0) {
        return Err(herr(at, "grid cell not finite and > 0"));
    }
    let rows = usize_at(r, 16, at)?;
    let cols = usize_at(r, 20, at)?;
    if rows == 0 {
        return Err(herr(at, "grid rows zero"));
    }
    if cols == 0 {
        return Err(herr(at, "grid columns zero"));
    }
    let g = HeadGrid { grid, rows, cols };
    g.cells().map_err(|_| herr(at, "grid cells overflow"))?;
    Ok(g)
}

fn parse_det(r: &[u8], grid: HeadGrid) -> Result<DetHead> {
    let at = HeadsPlace::Head(Head::Det);
    let score_threshold = f32_at(r, SETTINGS_AT);
    if !score_threshold.is_finite() {
        return Err(herr(at, "score threshold not finite"));
    }
    let max_per_task = usize_at(r, SETTINGS_AT + 4, at)?;
    if max_per_task == 0 {
        return Err(herr(at, "boxes kept per group zero"));
    }
    let top_k = usize_at(r, SETTINGS_AT + 8, at)?;
    if top_k == 0 {
        return Err(herr(at, "top-K zero"));
    }
    let count = usize_at(r, SETTINGS_AT + 12, at)?;
    if count == 0 || count > MAX_DET_GROUPS {
        return Err(herr(at, "NMS group count not in 1..=8"));
    }
    let mut groups: Vec<DetGroup, MAX_DET_GROUPS> = Vec::new();
    let mut next = 0usize;
    for g in 0..MAX_DET_GROUPS {
        let b = GROUPS_AT + g * GROUP_LEN;
        let rec = r.get(b..b + GROUP_LEN).ok_or(herr(at, "truncated group"))?;
        if g >= count {
            if !all_zero(rec) {
                return Err(herr(at, "unused NMS group slot not zero"));
            }
            continue;
        }
        let first = usize::from(read_u16(rec, 0).unwrap_or(0));
        let classes = usize::from(read_u16(rec, 2).unwrap_or(0));
        let nms_radius = f32_at(rec, 4);
        if first != next {
            return Err(herr(
                at,
                "NMS groups do not tile the classes from 0 in order",
            ));
        }
        if classes == 0 {
            return Err(herr(at, "NMS group without classes"));
        }
        next = next
            .checked_add(classes)
            .filter(|&n| n <= 256)
            .ok_or(herr(at, "NMS groups cover more than 256 classes"))?;
        if !(nms_radius.is_finite() && nms_radius >= 0.0) {
            return Err(herr(at, "NMS radius not finite and >= 0"));
        }
        let first_class = u8::try_from(first).map_err(|_| herr(at, "first class above 255"))?;
        groups
            .push(DetGroup {
                first_class,
                classes,
                nms_radius,
            })
            .map_err(|_| herr(at, "NMS group count not in 1..=8"))?;
    }
    Ok(DetHead {
        grid,
        config: DetConfig {
            score_threshold,
            max_per_task,
        },
        top_k,
        groups,
    })
}

fn parse_map(r: &[u8], grid: HeadGrid) -> Result<MapHead> {
    let at = HeadsPlace::Head(Head::Map);
    let classes = usize_at(r, SETTINGS_AT, at)?;
    if classes == 0 || classes > MAX_MAP_CLASSES {
        return Err(herr(at, "map classes not in 1..=8"));
    }
    Ok(MapHead { grid, classes })
}

fn parse_lane(r: &[u8], grid: HeadGrid) -> Result<LaneHead> {
    let at = HeadsPlace::Head(Head::Lane);
    let confidence_threshold = f32_at(r, SETTINGS_AT);
    if !confidence_threshold.is_finite() {
        return Err(herr(at, "confidence threshold not finite"));
    }
    let cluster_distance = f32_at(r, SETTINGS_AT + 4);
    if !(cluster_distance.is_finite() && cluster_distance > 0.0) {
        return Err(herr(at, "cluster distance not finite and > 0"));
    }
    let min_cells = usize_at(r, SETTINGS_AT + 8, at)?;
    let classes = usize_at(r, SETTINGS_AT + 12, at)?;
    if classes == 0 || classes > MAX_LANE_CLASSES {
        return Err(herr(at, "lane classes not in 1..=16"));
    }
    Ok(LaneHead {
        grid,
        config: LaneConfig {
            confidence_threshold,
            cluster_distance,
            min_cells,
        },
        classes,
    })
}

fn parse_occ(r: &[u8], grid: HeadGrid) -> Result<OccHead> {
    let at = HeadsPlace::Head(Head::Occ);
    let nz = usize_at(r, SETTINGS_AT, at)?;
    if nz == 0 {
        return Err(herr(at, "height bins zero"));
    }
    let classes = usize_at(r, SETTINGS_AT + 4, at)?;
    if classes == 0 || classes > 256 {
        return Err(herr(at, "occupancy classes not in 1..=256"));
    }
    let free = u32_at(r, SETTINGS_AT + 8);
    let free_class = u8::try_from(free)
        .ok()
        .filter(|&f| usize::from(f) < classes)
        .ok_or(herr(at, "free class not below the classes"))?;
    nz.checked_mul(classes)
        .ok_or(herr(at, "height bins x classes overflow"))?;
    let z_min = f32_at(r, SETTINGS_AT + 12);
    if !z_min.is_finite() {
        return Err(herr(at, "lowest z not finite"));
    }
    let z_step = f32_at(r, SETTINGS_AT + 16);
    if !(z_step.is_finite() && z_step > 0.0) {
        return Err(herr(at, "bin height not finite and > 0"));
    }
    Ok(OccHead {
        grid,
        config: OccConfig {
            nz,
            classes,
            free_class,
        },
        z_min,
        z_step,
    })
}

impl<'a> Heads<'a> {
    /// Parses and checks a Heads payload (every rule of the module's tables but the graph's).
    pub fn parse(bytes: &'a [u8]) -> Result<Self> {
        let h = HeadsPlace::Header;
        if bytes.len() < HEADS_HEADER_LEN {
            return Err(herr(h, "shorter than its 16-byte header"));
        }
        if bytes.get(..4) != Some(&HEADS_MAGIC[..]) {
            return Err(herr(h, "magic is not QHDS"));
        }
        if u32_at(bytes, 4) != HEADS_VERSION {
            return Err(herr(h, "version is not 1"));
        }
        let n = usize_at(bytes, 8, h)?;
        if n > MAX_IO {
            return Err(herr(h, "more than 64 outputs"));
        }
        let m = usize_at(bytes, 12, h)?;
        if m > MAX_HEAD_RECORDS {
            return Err(herr(h, "more than 4 head records"));
        }
        if payload_len(n, m)? != bytes.len() {
            return Err(herr(
                h,
                "length is not 16 + 4 x outputs + 112 x head records",
            ));
        }
        let split = HEADS_HEADER_LEN + n * OUTPUT_RECORD_LEN;
        let (outputs, records) = (
            bytes.get(HEADS_HEADER_LEN..split).unwrap_or(&[]),
            bytes.get(split..).unwrap_or(&[]),
        );

        let mut settings = HeadSettings::default();
        let mut prev = 0u8;
        for (j, r) in records.chunks_exact(HEAD_RECORD_LEN).enumerate() {
            let byte = r.first().copied().unwrap_or(0);
            let head = match Head::from_u8(byte) {
                Some(Head::Shared) | None => {
                    let j = u32::try_from(j).unwrap_or(u32::MAX);
                    return Err(herr(
                        HeadsPlace::Record(j),
                        "head is not det, map, lane or occ",
                    ));
                }
                Some(head) => head,
            };
            let at = HeadsPlace::Head(head);
            if byte <= prev {
                return Err(herr(at, "head records not in increasing head order"));
            }
            prev = byte;
            if !all_zero(r.get(1..4).unwrap_or(&[])) {
                return Err(herr(at, "reserved bytes not zero"));
            }
            if !all_zero(r.get(used_len(head)..).unwrap_or(&[])) {
                return Err(herr(at, "bytes past the head's settings not zero"));
            }
            let grid = parse_grid(r, at)?;
            match head {
                Head::Det => settings.det = Some(parse_det(r, grid)?),
                Head::Map => settings.map = Some(parse_map(r, grid)?),
                Head::Lane => settings.lane = Some(parse_lane(r, grid)?),
                Head::Occ => settings.occ = Some(parse_occ(r, grid)?),
                Head::Shared => {}
            }
        }

        let heads = Self {
            outputs,
            output_count: n,
            settings,
        };
        let mut seen = [false; Role::DECODED.len()];
        for k in 0..n {
            let o = heads.output(k)?;
            let Some(i) = o.role.decoded_index() else {
                continue;
            };
            let at = out_place(k);
            if o.role.head() != Some(o.head) {
                return Err(herr(at, "role of another head than the output's"));
            }
            if heads.settings.grid(o.head).is_none() {
                return Err(herr(at, "decoded role of a head without a head record"));
            }
            let s = seen.get_mut(i).ok_or(herr(at, "role index"))?;
            if *s {
                return Err(herr(at, "role already given to an earlier output"));
            }
            *s = true;
        }
        let given = |r: Role| r.decoded_index().and_then(|i| seen.get(i).copied()) == Some(true);
        for (role, &s) in Role::DECODED.iter().zip(&seen) {
            let Some(head) = role.head() else { continue };
            let other = role.alternative().is_some_and(given);
            if s && other {
                return Err(herr(
                    HeadsPlace::Head(head),
                    "both occ.logits and occ.classes are given",
                ));
            }
            if !s && !other && heads.settings.grid(head).is_some() {
                return Err(herr(HeadsPlace::Head(head), role.missing()));
            }
        }
        Ok(heads)
    }

    /// The Heads section of `blob` ([`Error::BlobMissingSection`] when it has none), parsed.
    pub fn from_blob(blob: &Blob<'a>) -> Result<Self> {
        let s = blob.require(SectionKind::Heads)?;
        if s.elem() != ElemType::Bytes {
            return Err(herr(HeadsPlace::Header, "element type is not bytes"));
        }
        Self::parse(s.bytes())
    }

    /// Number of output records (the graph's outputs).
    pub fn output_count(&self) -> usize {
        self.output_count
    }

    /// What graph output `k` is for (its record's fields checked).
    pub fn output(&self, k: usize) -> Result<OutputRole> {
        let at = out_place(k);
        if k >= self.output_count {
            return Err(herr(at, "output index out of range"));
        }
        let b = k * OUTPUT_RECORD_LEN;
        let r = self
            .outputs
            .get(b..b + OUTPUT_RECORD_LEN)
            .ok_or(herr(at, "truncated output record"))?;
        let role = Role::from_code(r[0]).ok_or(herr(at, "unknown role"))?;
        let head = Head::from_u8(r[1]).ok_or(herr(at, "unknown head"))?;
        if r[2] != 0 || r[3] != 0 {
            return Err(herr(at, "reserved bytes not zero"));
        }
        Ok(OutputRole { role, head })
    }

    /// The output with `role`, if any (decoded roles are on at most one output).
    pub fn output_of(&self, role: Role) -> Result<Option<usize>> {
        for k in 0..self.output_count {
            if self.output(k)?.role == role && role != Role::Other {
                return Ok(Some(k));
            }
        }
        Ok(None)
    }

    /// The decoder settings.
    pub fn settings(&self) -> &HeadSettings {
        &self.settings
    }

    /// Checks the section against `model`'s graph (module doc, "Checks against the graph").
    pub fn check_model(&self, model: &Model<'_>) -> Result<()> {
        if model.output_count() != self.output_count {
            return Err(herr(
                HeadsPlace::Header,
                "output count differs from the graph's",
            ));
        }
        for k in 0..self.output_count {
            let at = out_place(k);
            let o = self.output(k)?;
            let t = model.output(k)?;
            let head = match model.producer(t)? {
                Some(s) => model.op(s)?.head,
                None => Head::Shared,
            };
            if o.head != head {
                return Err(herr(
                    at,
                    "head differs from the head of the op writing the output",
                ));
            }
            let Some(g) = o.role.head().and_then(|h| self.settings.grid(h)) else {
                continue;
            };
            let d = model.tensor(t)?;
            if d.elem != o.role.elem() {
                return Err(herr(
                    at,
                    match o.role.elem() {
                        Elem::U8 => "occ.classes output is not a u8 tensor",
                        _ => "decoded output is not an i8 tensor",
                    },
                ));
            }
            if d.shape.n != 1 {
                return Err(herr(at, "decoded output's batch is not 1"));
            }
            if (d.shape.h, d.shape.w) != (g.rows, g.cols) {
                return Err(herr(at, "output grid differs from its head's rows x cols"));
            }
            if self.settings.channels(o.role) != Some(d.shape.c) {
                return Err(herr(at, channels_error(o.role)));
            }
        }
        Ok(())
    }
}

/// The load error of an output whose channels do not fit its role.
const fn channels_error(role: Role) -> &'static str {
    match role {
        Role::Other => "channels",
        Role::DetHeatmap => "det.heatmap channels differ from the NMS groups' classes",
        Role::DetReg => "det.reg must have 2 channels",
        Role::DetHeight => "det.height must have 1 channel",
        Role::DetDim => "det.dim must have 3 channels",
        Role::DetRot => "det.rot must have 2 channels",
        Role::DetVel => "det.vel must have 2 channels",
        Role::MapLogits => "map.logits channels differ from the map classes",
        Role::LaneConfidence => "lane.confidence must have 1 channel",
        Role::LaneOffset => "lane.offset must have 1 channel",
        Role::LaneEmbedding => "lane.embedding must have 2 channels",
        Role::LaneClass => "lane.class channels differ from the lane classes",
        Role::OccLogits => "occ.logits channels differ from height bins x classes",
        Role::OccClasses => "occ.classes channels differ from the height bins",
    }
}

fn put_u32(out: &mut [u8], at: usize, v: u32) -> Result<()> {
    crate::model::format::write_u32(out, at, v).ok_or(Error::SizeOverflow("heads record"))
}

fn put_f32(out: &mut [u8], at: usize, v: f32) -> Result<()> {
    put_u32(out, at, v.to_bits())
}

fn put_usize(out: &mut [u8], at: usize, v: usize, what: &'static str) -> Result<()> {
    put_u32(
        out,
        at,
        u32::try_from(v).map_err(|_| Error::SizeOverflow(what))?,
    )
}

fn put_grid(r: &mut [u8], head: Head, g: &HeadGrid) -> Result<()> {
    if let Some(b) = r.first_mut() {
        *b = head as u8;
    }
    put_f32(r, 4, g.grid.x_min)?;
    put_f32(r, 8, g.grid.y_min)?;
    put_f32(r, 12, g.grid.cell)?;
    put_usize(r, 16, g.rows, "head grid rows")?;
    put_usize(r, 20, g.cols, "head grid columns")
}

/// The next head record of `out` at `*at`, which moves past it.
fn record<'o>(out: &'o mut [u8], at: &mut usize) -> Result<&'o mut [u8]> {
    let start = *at;
    *at = start
        .checked_add(HEAD_RECORD_LEN)
        .ok_or(Error::SizeOverflow("heads head record"))?;
    out.get_mut(start..*at)
        .ok_or(Error::SizeOverflow("heads head record"))
}

/// Bytes [`encode`] writes for `outputs` output records and `settings`.
pub fn encoded_len(outputs: usize, settings: &HeadSettings) -> Result<usize> {
    payload_len(outputs, settings.count())
}

/// Writes the Heads payload of `outputs` (one per graph output, in order) and `settings` into
/// `out` (at least [`encoded_len`] bytes), then parses it back, so that nothing [`Heads::parse`]
/// rejects is ever written. Returns the bytes written.
pub fn encode(outputs: &[OutputRole], settings: &HeadSettings, out: &mut [u8]) -> Result<usize> {
    let len = encoded_len(outputs.len(), settings)?;
    let actual = out.len();
    let out = out.get_mut(..len).ok_or(Error::BufferLength {
        what: "heads section",
        expected: len,
        actual,
    })?;
    out.fill(0);
    out[..4].copy_from_slice(&HEADS_MAGIC);
    put_u32(out, 4, HEADS_VERSION)?;
    put_usize(out, 8, outputs.len(), "heads outputs")?;
    put_usize(out, 12, settings.count(), "heads records")?;
    let mut at = HEADS_HEADER_LEN;
    for o in outputs {
        let r = out
            .get_mut(at..at + OUTPUT_RECORD_LEN)
            .ok_or(Error::SizeOverflow("heads output record"))?;
        r[0] = o.role.code();
        r[1] = o.head as u8;
        at += OUTPUT_RECORD_LEN;
    }
    if let Some(d) = &settings.det {
        let r = record(out, &mut at)?;
        put_grid(r, Head::Det, &d.grid)?;
        put_f32(r, SETTINGS_AT, d.config.score_threshold)?;
        put_usize(
            r,
            SETTINGS_AT + 4,
            d.config.max_per_task,
            "det boxes per group",
        )?;
        put_usize(r, SETTINGS_AT + 8, d.top_k, "det top-K")?;
        put_usize(r, SETTINGS_AT + 12, d.groups.len(), "det groups")?;
        for (g, grp) in d.groups.iter().enumerate() {
            let b = GROUPS_AT + g * GROUP_LEN;
            let classes =
                u16::try_from(grp.classes).map_err(|_| Error::SizeOverflow("det group classes"))?;
            let rec = r
                .get_mut(b..b + GROUP_LEN)
                .ok_or(Error::SizeOverflow("det group"))?;
            rec[0..2].copy_from_slice(&u16::from(grp.first_class).to_le_bytes());
            rec[2..4].copy_from_slice(&classes.to_le_bytes());
            rec[4..8].copy_from_slice(&grp.nms_radius.to_bits().to_le_bytes());
        }
    }
    if let Some(m) = &settings.map {
        let r = record(out, &mut at)?;
        put_grid(r, Head::Map, &m.grid)?;
        put_usize(r, SETTINGS_AT, m.classes, "map classes")?;
    }
    if let Some(l) = &settings.lane {
        let r = record(out, &mut at)?;
        put_grid(r, Head::Lane, &l.grid)?;
        put_f32(r, SETTINGS_AT, l.config.confidence_threshold)?;
        put_f32(r, SETTINGS_AT + 4, l.config.cluster_distance)?;
        put_usize(r, SETTINGS_AT + 8, l.config.min_cells, "lane minimum cells")?;
        put_usize(r, SETTINGS_AT + 12, l.classes, "lane classes")?;
    }
    if let Some(o) = &settings.occ {
        let r = record(out, &mut at)?;
        put_grid(r, Head::Occ, &o.grid)?;
        put_usize(r, SETTINGS_AT, o.config.nz, "occupancy height bins")?;
        put_usize(r, SETTINGS_AT + 4, o.config.classes, "occupancy classes")?;
        put_u32(r, SETTINGS_AT + 8, u32::from(o.config.free_class))?;
        put_f32(r, SETTINGS_AT + 12, o.z_min)?;
        put_f32(r, SETTINGS_AT + 16, o.z_step)?;
    }
    Heads::parse(out)?;
    Ok(len)
}

#[cfg(test)]
#[path = "heads_tests.rs"]
mod tests;
