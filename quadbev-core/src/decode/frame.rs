//! The frame decoder: after [`Engine::run_frame`] with a head mask, the digests of the outputs
//! of the heads that ran, the decode of those heads, each head's latest result, and the
//! per-frame report. The firmware and the host (its simulation of the firmware's run) call
//! this one loop, so both report the same values by construction.
//!
//! What to decode comes from the model's Heads section ([`Heads`]): each output's role and
//! head, each head's grid and settings. Nothing here knows a model's output order or sizes.
//!
//! Per frame ([`FrameDecoder::decode_frame`]):
//!
//! 1. **Digests**: for every graph output, in output order, whose head ran under the mask (a
//!    shared output always), FNV-1a 64 of its bytes ([`digest::digest_i8`]).
//! 2. **Decode** each decoded head that ran, in the order det, map, lane, occ, from views of
//!    its outputs in the arena (no copy):
//!    * detection: [`det::decode_groups`] over the heatmap and regression outputs, in the
//!      section's NMS groups, with its grid, settings and top-K;
//!    * map: [`map::decode_map`] into the mask buffer (`rows * cols` bytes);
//!    * lanes: [`lane::decode_lanes`] with its grid and settings (labels: `rows * cols`);
//!    * occupancy: [`occ::decode_occ`] into the voxel buffer (`rows * cols * nz`), or, for
//!      a model whose classifier is fused with its argmax (`occ.classes`), the checked copy
//!      [`occ::decode_occ_classes`]: the same voxels.
//! 3. **Latest**: each decoded head keeps `(frame, count, digest)` of its newest result:
//!    boxes and [`digest::digest_boxes`]; map cells over all classes and FNV-1a 64 of the
//!    mask; lanes and [`digest::digest_lanes`]; occupied voxels and FNV-1a 64 of the voxels.
//!    A head that did not run keeps its previous result (its raw outputs do not survive the
//!    frames it skips: the arena reuses them); before its first run it has none.
//!
//! The [`FrameReport`] holds all three; its `Display` is the firmware's report line
//! `frame=<k> mask=<bits> out=<i>:<digest>,... det=<l> map=<l> lane=<l> occ=<l>` (digests 16
//! hex digits, each `<l>` `<frame>:<count>:<digest>` or `-` before the head first ran).
//!
//! Buffers are the caller's ([`DecodeBuffers`]; sizes from [`BufferSizes::of`]); capacities
//! are const generics: `K` top-K candidates and `C` lane clusters (stack), `N` boxes, `L`
//! lanes, `P` points per lane (the caller's `heapless` vectors). Nothing allocates.

use core::fmt;

use heapless::Vec;

use super::det::{self, Box3d, DetStats, DetTask};
use super::lane::{self, Lane, LaneHeads, LaneStats};
use super::map::{self, MapStats};
use super::occ::{self, OccStats};
use super::{HeadView, Quant};
use crate::digest;
use crate::error::{Error, Result};
use crate::exec::graph::{Head, MAX_IO};
use crate::exec::{Engine, HeadMask, Model};
use crate::model::heads::{HeadSettings, Heads, Role};
use crate::model::SectionKind;

/// The sections a blob needs to run and decode ([`crate::exec::blob::EXEC_REQUIRED`] and the
/// Heads section): the firmware's load options.
pub const DECODE_REQUIRED: &[SectionKind] = &[
    SectionKind::Graph,
    SectionKind::Tensors,
    SectionKind::MemoryPlan,
    SectionKind::Heads,
];

/// The firmware's schedule: detection every frame, map, lane and occupancy in rotation
/// (`k mod 3`); the shared extractor always runs.
pub fn round_robin_schedule(k: u64) -> HeadMask {
    let rotating = HeadMask::MAP.union(HeadMask::LANE).union(HeadMask::OCC);
    HeadMask::DET.union(HeadMask::round_robin(rotating, k))
}

/// The latest decoded result of one head.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Latest {
    /// Frame it was decoded in.
    pub frame: u64,
    /// Boxes, map cells (over all classes), lanes or occupied voxels.
    pub count: usize,
    /// Digest of the decoded result ([`crate::digest`]).
    pub digest: u64,
}

/// The digest of one graph output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct OutputDigest {
    /// Graph output index.
    pub output: usize,
    /// FNV-1a 64 of its bytes.
    pub digest: u64,
}

/// The decoders' counts of one frame (`None`: the head did not run or is not decoded).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DecodeStats {
    /// Detection.
    pub det: Option<DetStats>,
    /// Map.
    pub map: Option<MapStats>,
    /// Lanes.
    pub lane: Option<LaneStats>,
    /// Occupancy.
    pub occ: Option<OccStats>,
}

/// One frame's report (module doc).
#[derive(Debug, Clone, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FrameReport {
    /// Frame index.
    pub frame: u64,
    /// Heads that ran.
    pub mask: HeadMask,
    /// Bit `k` set: output `k`'s head ran and `digests[k]` is its digest.
    pub ran: u64,
    /// Digest of output `k` (0 where its head did not run); see [`FrameReport::outputs`].
    pub digests: [u64; MAX_IO],
    /// Latest detection (boxes).
    pub det: Option<Latest>,
    /// Latest map (cells over all classes).
    pub map: Option<Latest>,
    /// Latest lanes (lanes).
    pub lane: Option<Latest>,
    /// Latest occupancy (occupied voxels).
    pub occ: Option<Latest>,
    /// This frame's decoder counts.
    pub stats: DecodeStats,
}

// One bit per graph output in `FrameReport::ran`.
const _: () = assert!(MAX_IO <= 64);

impl FrameReport {
    /// The digest of every output whose head ran, in output order.
    pub fn outputs(&self) -> impl Iterator<Item = OutputDigest> + '_ {
        (self.digests.iter().enumerate())
            .filter(|(k, _)| self.ran >> k & 1 == 1)
            .map(|(output, &digest)| OutputDigest { output, digest })
    }
}

fn write_latest(f: &mut fmt::Formatter<'_>, l: &Option<Latest>) -> fmt::Result {
    match l {
        Some(l) => write!(f, "{}:{}:{:016x}", l.frame, l.count, l.digest),
        None => f.write_str("-"),
    }
}

impl fmt::Display for FrameReport {
    /// The report line (module doc).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "frame={} mask={} out=", self.frame, self.mask.bits())?;
        for (i, o) in self.outputs().enumerate() {
            let sep = if i == 0 { "" } else { "," };
            write!(f, "{sep}{}:{:016x}", o.output, o.digest)?;
        }
        for (key, l) in [
            (" det=", &self.det),
            (" map=", &self.map),
            (" lane=", &self.lane),
            (" occ=", &self.occ),
        ] {
            f.write_str(key)?;
            write_latest(f, l)?;
        }
        Ok(())
    }
}

/// The buffer sizes the settings need (0 for a head that is not decoded).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BufferSizes {
    /// Bytes of the map mask: map rows x cols.
    pub map_cells: usize,
    /// `u16`s of the lane labels: lane rows x cols.
    pub lane_cells: usize,
    /// Bytes of the voxels: occupancy rows x cols x height bins.
    pub occ_voxels: usize,
    /// Box capacity `N` that never overflows ([`crate::model::heads::DetHead::max_boxes`]).
    pub boxes: usize,
    /// Points per lane `P` that never truncates a lane: the lane columns (one point per
    /// column).
    pub lane_points: usize,
    /// The top-K `K` must hold.
    pub top_k: usize,
}

impl BufferSizes {
    /// The sizes for `settings`.
    pub fn of(settings: &HeadSettings) -> Result<Self> {
        let mut s = Self::default();
        if let Some(d) = &settings.det {
            s.boxes = d.max_boxes();
            s.top_k = d.top_k;
        }
        if let Some(m) = &settings.map {
            s.map_cells = m.grid.cells()?;
        }
        if let Some(l) = &settings.lane {
            s.lane_cells = l.grid.cells()?;
            s.lane_points = l.grid.cols;
        }
        if let Some(o) = &settings.occ {
            s.occ_voxels = o
                .grid
                .cells()?
                .checked_mul(o.config.nz)
                .ok_or(Error::SizeOverflow("occupancy voxels"))?;
        }
        Ok(s)
    }
}

/// The caller's decoder buffers (each at least its [`BufferSizes`] size; only that prefix is
/// used).
#[derive(Debug)]
pub struct DecodeBuffers<'b, const N: usize, const L: usize, const P: usize> {
    /// Decoded boxes.
    pub boxes: &'b mut Vec<Box3d, N>,
    /// Map mask, one byte per cell, bit `k` = class `k`.
    pub map_mask: &'b mut [u8],
    /// Lane labels (scratch, then each cell's lane + 1).
    pub lane_labels: &'b mut [u16],
    /// Decoded lanes.
    pub lanes: &'b mut Vec<Lane<P>, L>,
    /// Voxel classes, index `(row * cols + col) * nz + z`.
    pub voxels: &'b mut [u8],
}

/// The frame decoder of one model (module doc); see [`FrameDecoder::new`].
#[derive(Debug)]
pub struct FrameDecoder<
    'b,
    const K: usize,
    const C: usize,
    const N: usize,
    const L: usize,
    const P: usize,
> {
    settings: HeadSettings,
    sizes: BufferSizes,
    outputs: usize,
    output_heads: [Head; MAX_IO],
    role_output: [Option<usize>; Role::DECODED.len()],
    bufs: DecodeBuffers<'b, N, L, P>,
    latest: [Option<Latest>; 4],
}

fn check_buffer(what: &'static str, need: usize, have: usize) -> Result<()> {
    if have < need {
        return Err(Error::BufferLength {
            what,
            expected: need,
            actual: have,
        });
    }
    Ok(())
}

/// The view of graph output `k` with its tensor's quantization (an `i8` `1 x h x w x c`
/// tensor: checked by [`Heads::check_model`]).
fn output_view<'e>(engine: &'e Engine<'_, '_>, k: Option<usize>) -> Result<HeadView<'e>> {
    let k = k.ok_or(Error::InvalidParameter("decoded role without an output"))?;
    let m = engine.model();
    let t = m.output(k)?;
    let d = m.tensor(t)?;
    let quant = Quant {
        scale: d.scale,
        zero_point: d.zero_point,
    };
    HeadView::i8_hwc(engine.tensor(t)?, quant, d.shape.c, d.shape.h, d.shape.w)
}

/// Graph output `k` of `engine` as occupancy class indices (a `u8` tensor).
fn classes_output<'e>(engine: &'e Engine<'_, '_>, k: usize) -> Result<occ::OccOutput<'e>> {
    let m = engine.model();
    let t = m.output(k)?;
    let d = m.tensor(t)?;
    Ok(occ::OccOutput::classes_of_arena(
        engine.tensor(t)?,
        d.shape.h,
        d.shape.w,
    ))
}

impl<'b, const K: usize, const C: usize, const N: usize, const L: usize, const P: usize>
    FrameDecoder<'b, K, C, N, L, P>
{
    /// A decoder of `model` (checked against `heads` with [`Heads::check_model`]) over `bufs`.
    /// Errors when the section does not fit the graph, a buffer is smaller than its
    /// [`BufferSizes`] size, or the section's top-K exceeds `K`.
    pub fn new(
        heads: &Heads<'_>,
        model: &Model<'_>,
        bufs: DecodeBuffers<'b, N, L, P>,
    ) -> Result<Self> {
        heads.check_model(model)?;
        let settings = heads.settings().clone();
        let sizes = BufferSizes::of(&settings)?;
        check_buffer("map mask buffer", sizes.map_cells, bufs.map_mask.len())?;
        check_buffer(
            "lane labels buffer",
            sizes.lane_cells,
            bufs.lane_labels.len(),
        )?;
        check_buffer("voxel buffer", sizes.occ_voxels, bufs.voxels.len())?;
        if sizes.top_k > K {
            return Err(Error::InvalidParameter(
                "the heads section's det top-K exceeds the decoder's capacity K",
            ));
        }
        let outputs = heads.output_count();
        let mut output_heads = [Head::Shared; MAX_IO];
        let mut role_output = [None; Role::DECODED.len()];
        for k in 0..outputs {
            let o = heads.output(k)?;
            *output_heads
                .get_mut(k)
                .ok_or(Error::InvalidParameter("more outputs than MAX_IO"))? = o.head;
            if let Some(slot) = o.role.decoded_index().and_then(|i| role_output.get_mut(i)) {
                *slot = Some(k);
            }
        }
        Ok(Self {
            settings,
            sizes,
            outputs,
            output_heads,
            role_output,
            bufs,
            latest: [None; 4],
        })
    }

    /// Digests the outputs of the heads that ran under `mask` in `engine`'s last frame,
    /// decodes them, updates each head's latest result and returns the report of frame
    /// `frame` (module doc). `engine` must run the model the decoder was made for.
    pub fn decode_frame(
        &mut self,
        engine: &Engine<'_, '_>,
        frame: u64,
        mask: HeadMask,
    ) -> Result<FrameReport> {
        let model = engine.model();
        if model.output_count() != self.outputs {
            return Err(Error::InvalidParameter(
                "the engine's model has another output count than the decoder's",
            ));
        }
        let (mut ran, mut digests) = (0u64, [0u64; MAX_IO]);
        for (k, (&head, d)) in (self.output_heads.iter().zip(digests.iter_mut()))
            .enumerate()
            .take(self.outputs)
        {
            if mask.runs(head) {
                *d = digest::digest_i8(engine.tensor(model.output(k)?)?);
                ran |= 1 << k;
            }
        }
        let roles = self.role_output;
        let view = |r: Role| {
            let k = r
                .decoded_index()
                .and_then(|i| roles.get(i).copied().flatten());
            output_view(engine, k)
        };
        let mut stats = DecodeStats::default();
        let s = &self.settings;
        let sizes = self.sizes;
        if let (true, Some(d)) = (mask.runs(Head::Det), &s.det) {
            let all = DetTask {
                heatmap: view(Role::DetHeatmap)?,
                reg: view(Role::DetReg)?,
                height: view(Role::DetHeight)?,
                dim: view(Role::DetDim)?,
                rot: view(Role::DetRot)?,
                vel: view(Role::DetVel)?,
                first_class: 0,
                nms_radius: 0.0,
            };
            let boxes = &mut *self.bufs.boxes;
            let st = det::decode_groups::<K, N>(
                &all,
                &d.groups,
                &d.grid.grid,
                &d.config,
                d.top_k,
                boxes,
            )?;
            self.latest[0] = Some(Latest {
                frame,
                count: boxes.len(),
                digest: digest::digest_boxes(boxes),
            });
            stats.det = Some(st);
        }
        if let (true, Some(_)) = (mask.runs(Head::Map), &s.map) {
            let buf = prefix(self.bufs.map_mask, sizes.map_cells)?;
            let st = map::decode_map(&view(Role::MapLogits)?, buf)?;
            let cells = st.counts.iter().fold(0usize, |a, &c| a.saturating_add(c));
            self.latest[1] = Some(Latest {
                frame,
                count: cells,
                digest: digest::fnv1a64(buf),
            });
            stats.map = Some(st);
        }
        if let (true, Some(l)) = (mask.runs(Head::Lane), &s.lane) {
            let heads = LaneHeads {
                confidence: view(Role::LaneConfidence)?,
                offset: view(Role::LaneOffset)?,
                embedding: view(Role::LaneEmbedding)?,
                class: view(Role::LaneClass)?,
            };
            let labels = prefix(self.bufs.lane_labels, sizes.lane_cells)?;
            let lanes = &mut *self.bufs.lanes;
            let st = lane::decode_lanes::<C, L, P>(&heads, &l.grid.grid, &l.config, labels, lanes)?;
            self.latest[2] = Some(Latest {
                frame,
                count: lanes.len(),
                digest: digest::digest_lanes(lanes),
            });
            stats.lane = Some(st);
        }
        if let (true, Some(o)) = (mask.runs(Head::Occ), &s.occ) {
            let buf = prefix(self.bufs.voxels, sizes.occ_voxels)?;
            let out = match roles
                .get(Role::OccClasses.decoded_index().unwrap_or(usize::MAX))
                .copied()
                .flatten()
            {
                Some(k) => classes_output(engine, k)?,
                None => occ::OccOutput::Logits(view(Role::OccLogits)?),
            };
            let st = out.decode(&o.config, buf)?;
            self.latest[3] = Some(Latest {
                frame,
                count: st.occupied,
                digest: digest::fnv1a64(buf),
            });
            stats.occ = Some(st);
        }
        let [det, map, lane, occ] = self.latest;
        Ok(FrameReport {
            frame,
            mask,
            ran,
            digests,
            det,
            map,
            lane,
            occ,
            stats,
        })
    }

    /// Forgets every head's latest result (a new sequence, e.g. after
    /// [`Engine::reset`]): [`FrameDecoder::latest`] is `None` for each head until it is
    /// decoded again. The buffers keep their bytes.
    pub fn clear_latest(&mut self) {
        self.latest = [None; 4];
    }

    /// The decoder settings (from the Heads section).
    pub fn settings(&self) -> &HeadSettings {
        &self.settings
    }

    /// The buffer sizes the settings need.
    pub fn sizes(&self) -> BufferSizes {
        self.sizes
    }

    /// The latest result of `head` (`None` before it first ran, for a head that is not
    /// decoded, and for [`Head::Shared`]).
    pub fn latest(&self, head: Head) -> Option<Latest> {
        match head {
            Head::Det => self.latest[0],
            Head::Map => self.latest[1],
            Head::Lane => self.latest[2],
            Head::Occ => self.latest[3],
            Head::Shared => None,
        }
    }

    /// The latest decoded boxes.
    pub fn boxes(&self) -> &[Box3d] {
        self.bufs.boxes
    }

    /// The latest map mask (`rows * cols` bytes).
    pub fn map_mask(&self) -> &[u8] {
        self.bufs
            .map_mask
            .get(..self.sizes.map_cells)
            .unwrap_or(&[])
    }

    /// The latest lanes.
    pub fn lanes(&self) -> &[Lane<P>] {
        self.bufs.lanes
    }

    /// The latest voxels (`rows * cols * nz` bytes).
    pub fn voxels(&self) -> &[u8] {
        self.bufs.voxels.get(..self.sizes.occ_voxels).unwrap_or(&[])
    }
}

/// The first `n` elements of `buf` (its length was checked at construction).
fn prefix<T>(buf: &mut [T], n: usize) -> Result<&mut [T]> {
    let len = buf.len();
    buf.get_mut(..n).ok_or(Error::BufferLength {
        what: "decoder buffer",
        expected: n,
        actual: len,
    })
}
