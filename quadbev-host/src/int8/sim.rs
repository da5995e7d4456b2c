//! The host simulation of the ECU run: exactly the core [`Engine`] over the blob (parsed and
//! validated as firmware does: [`Blob::parse`], [`Model::from_blob`]) and an arena of the
//! planned size, frame after frame, with per-stage timing from the engine's op observer.
//!
//! Per frame the host supplies what an ECU's camera and odometry give: the raw pixels
//! (`Input::Pixels`, NHWC u8) and the ego pose; the warp grids of the history are computed
//! from the poses of the previous frames by the core's [`motion_grid`] (f32, the bits the ECU
//! computes; [`history_grids`]), within one I16F16 step of the float reference's f64
//! [`crate::bev::motion_sample_grid`].
//!
//! The digest path ([`HostModel::frame_reports`], and `FirmwareCase::host_digests` on a
//! firmware case) decodes each frame with the core's frame decoder
//! ([`quadbev_core::decode::frame::FrameDecoder`], driven by the blob's Heads section), the
//! firmware's own loop, over heap buffers ([`HostDecodeBuffers`]) at the host's capacities.

use std::path::Path;
use std::time::Instant;

use quadbev_core::bev::ego::{self, motion_grid, WarpGrid};
use quadbev_core::decode::det::{Box3d, DEFAULT_TOP_K};
use quadbev_core::decode::frame::{BufferSizes, DecodeBuffers, FrameDecoder, FrameReport};
use quadbev_core::decode::lane::Lane;
use quadbev_core::decode::{HeadView, Quant};
use quadbev_core::exec::blob::LoadBuffers;
use quadbev_core::exec::threads::Workers;
use quadbev_core::exec::{
    Engine, ExecPath, FrameStats, HeadMask, Input, Model, OpEvent, TensorDesc,
};
use quadbev_core::model::{Blob, Heads, SectionKind};

use super::meta::ModelMeta;
use crate::bev::{BevGrid, EgoPose};
use crate::blob::AlignedBlob;
use crate::frames::{nhwc_to_nchw, FrameData};
use crate::graph::NetConfig;
use crate::outputs::{HeadViews, LANE_CLUSTERS, MAX_BOXES, MAX_LANES, MAX_LANE_POINTS};
use crate::quantize::occ_classes::OCC_CLASSES;
use crate::rig::Rig;
use crate::{Error, Result};
use quadbev_core::decode::occ::OccOutput;

/// The core's warp grid of a BEV grid: its lower bounds, cell and cell counts.
pub fn warp_grid(bev: &BevGrid) -> WarpGrid {
    WarpGrid {
        x_min: bev.x_min,
        y_min: bev.y_min,
        cell: bev.cell,
        nx: bev.nx(),
        ny: bev.ny(),
    }
}

/// A host pose as the core's.
pub fn core_pose(p: &EgoPose) -> ego::EgoPose {
    ego::EgoPose {
        x: p.x,
        y: p.y,
        yaw: p.yaw,
    }
}

/// The I16F16 warp grids of the `slots` history inputs (`warp_grid.1..=slots`) of a frame at
/// pose `curr`, as the ECU computes them ([`motion_grid`]): slot `h` warps from `history[h - 1]`
/// (`history` newest first), or from `curr` itself (the identity grid) while that frame does
/// not exist yet.
pub fn history_grids(
    grid: &WarpGrid,
    history: &[ego::EgoPose],
    curr: &ego::EgoPose,
    slots: usize,
) -> Result<Vec<Vec<i32>>> {
    let len = grid.len().map_err(core_err("warp grid"))?;
    (1..=slots)
        .map(|h| {
            let prev = history.get(h - 1).unwrap_or(curr);
            let mut g = vec![0i32; len];
            motion_grid(grid, prev, curr, &mut g).map_err(core_err("warp grid"))?;
            Ok(g)
        })
        .collect()
}

fn core_err(what: &str) -> impl Fn(quadbev_core::Error) -> Error + '_ {
    move |e| Error::invalid(format!("{what}: {e}"))
}

/// The core frame decoder at the host's capacities: top-K [`DEFAULT_TOP_K`], lane clusters
/// [`LANE_CLUSTERS`], boxes [`MAX_BOXES`], lanes [`MAX_LANES`] of [`MAX_LANE_POINTS`] points.
pub type HostFrameDecoder<'b> =
    FrameDecoder<'b, DEFAULT_TOP_K, LANE_CLUSTERS, MAX_BOXES, MAX_LANES, MAX_LANE_POINTS>;

/// The buffers of a [`HostFrameDecoder`], on the heap, sized for a model's Heads settings.
#[derive(Debug)]
pub struct HostDecodeBuffers {
    boxes: Box<heapless::Vec<Box3d, MAX_BOXES>>,
    map_mask: Vec<u8>,
    lane_labels: Vec<u16>,
    lanes: Box<heapless::Vec<Lane<MAX_LANE_POINTS>, MAX_LANES>>,
    voxels: Vec<u8>,
}

impl HostDecodeBuffers {
    /// Buffers of the sizes `heads`' settings need ([`BufferSizes::of`]), after the section is
    /// checked against `model` ([`Heads::check_model`]: its grids are the graph's outputs), so
    /// that no size comes from a Heads section alone (a fuzz finding: a crafted lane grid asked
    /// for gigabytes before the check).
    pub fn new(heads: &Heads<'_>, model: &Model<'_>) -> Result<Self> {
        heads.check_model(model)?;
        let s = BufferSizes::of(heads.settings())?;
        Ok(Self {
            boxes: Box::default(),
            map_mask: vec![0; s.map_cells],
            lane_labels: vec![0; s.lane_cells],
            lanes: Box::default(),
            voxels: vec![0; s.occ_voxels],
        })
    }

    /// The frame decoder of `model` (checked against `heads`) over these buffers.
    pub fn decoder<'b>(
        &'b mut self,
        heads: &Heads<'_>,
        model: &Model<'_>,
    ) -> Result<HostFrameDecoder<'b>> {
        let bufs = DecodeBuffers {
            boxes: &mut self.boxes,
            map_mask: &mut self.map_mask,
            lane_labels: &mut self.lane_labels,
            lanes: &mut self.lanes,
            voxels: &mut self.voxels,
        };
        Ok(FrameDecoder::new(heads, model, bufs)?)
    }
}

/// An arena of `len` bytes at `align` on the heap (the engine's arena of a host run).
#[derive(Debug)]
pub struct HostArena {
    storage: Vec<i8>,
    start: usize,
    len: usize,
}

impl HostArena {
    /// `len` zero bytes whose first one is aligned to `align` (a power of two; 0 counts as 1).
    pub fn new(len: usize, align: usize) -> Self {
        let align = align.max(1);
        let storage = vec![0i8; len + align];
        // The heap buffer never moves: `storage` is not resized after this.
        let start = storage.as_ptr().align_offset(align).min(align);
        Self {
            storage,
            start,
            len,
        }
    }

    /// [`HostArena::new`] for a size from outside the model (`run --arena-bytes`): `len +
    /// align` checked and the allocation fallible, so any size is an error, not a panic or an
    /// abort.
    pub fn try_new(len: usize, align: usize) -> Result<Self> {
        let align = align.max(1);
        let total = len.checked_add(align).ok_or_else(|| {
            Error::invalid(format!(
                "arena of {len} bytes: adding the alignment of {align} overflows"
            ))
        })?;
        let mut storage: Vec<i8> = Vec::new();
        storage.try_reserve_exact(total).map_err(|e| {
            Error::invalid(format!("arena of {len} bytes cannot be allocated: {e}"))
        })?;
        storage.resize(total, 0);
        // The heap buffer never moves: `storage` is not resized after this.
        let start = storage.as_ptr().align_offset(align).min(align);
        Ok(Self {
            storage,
            start,
            len,
        })
    }

    /// The arena.
    pub fn bytes_mut(&mut self) -> &mut [i8] {
        &mut self.storage[self.start..self.start + self.len]
    }
}

/// A loaded INT8 model: the blob bytes (aligned), its metadata and rig.
#[derive(Debug, Clone)]
pub struct HostModel {
    blob: AlignedBlob,
    /// The Meta section.
    pub meta: ModelMeta,
    /// The rig of the BEV-pool tables.
    pub rig: Rig,
    arena_bytes: usize,
    arena_align: usize,
    scratch_i16: usize,
    threads: usize,
    /// Some graph input is read in place from the caller's buffer (`--images-in-place`).
    images_in_place: bool,
}

impl HostModel {
    /// Parses and validates a blob completely (every check the firmware's load does).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let blob = AlignedBlob::from_bytes(bytes);
        let b = Blob::parse(blob.as_bytes()).map_err(Error::blob)?;
        let (meta, rig) = ModelMeta::from_blob(&b)?;
        let mut buffers = LoadBuffers::for_blob(&b).map_err(Error::blob)?;
        let m = buffers.load(&b).map_err(Error::blob)?;
        let (arena_bytes, arena_align, scratch_i16) =
            (m.arena_bytes(), m.arena_align(), m.scratch_i16());
        let mut images_in_place = false;
        for k in 0..m.input_count() {
            let t = m.input(k).and_then(|t| m.tensor(t)).map_err(Error::blob)?;
            images_in_place |= t.external;
        }
        // Meta and Rig against the graph, before anything is sized from them.
        meta.check_graph(&m)?;
        // The Heads section, which `run` decodes by, against the graph (found by fuzzing:
        // a corrupt one loaded and failed only at the first decode).
        if b.get(SectionKind::Heads).is_some() {
            Heads::from_blob(&b)
                .and_then(|h| h.check_model(&m))
                .map_err(Error::blob)?;
        }
        Ok(Self {
            blob,
            meta,
            rig,
            arena_bytes,
            arena_align,
            scratch_i16,
            threads: 1,
            images_in_place,
        })
    }

    /// Reads and validates a blob file.
    pub fn read_file(path: &Path) -> Result<Self> {
        let bytes = crate::limits::read_bounded(path, crate::limits::MAX_BLOB_FILE_BYTES)?;
        Self::from_bytes(&bytes).map_err(|e| Error::invalid(format!("{}: {e}", path.display())))
    }

    /// The blob bytes.
    pub fn bytes(&self) -> &[u8] {
        self.blob.as_bytes()
    }

    /// The network the model was built for.
    pub fn config(&self) -> &NetConfig {
        &self.meta.config
    }

    /// Whether the model reads its camera images in place from the caller's buffers
    /// (`--images-in-place`: external graph inputs).
    pub fn images_in_place(&self) -> bool {
        self.images_in_place
    }

    /// Arena bytes the engine needs.
    pub fn arena_bytes(&self) -> usize {
        self.arena_bytes
    }

    /// Conv scratch (i16 elements) the engine needs.
    pub fn scratch_i16(&self) -> usize {
        self.scratch_i16
    }

    /// Worker threads [`HostModel::run`] splits each heavy op over (1, the default: the
    /// single-threaded engine, as on the ECU; see `quadbev_core::exec::threads`).
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Sets [`HostModel::threads`] (0 is an error). The outputs are the same bytes for any
    /// count.
    pub fn set_threads(&mut self, threads: usize) -> Result<()> {
        if threads == 0 {
            return Err(Error::invalid("threads: at least 1"));
        }
        self.threads = threads;
        Ok(())
    }

    /// Conv scratch (i16 elements) of a run at [`HostModel::threads`]: the engine's plus one
    /// [`HostModel::scratch_i16`] per further worker (checked).
    pub fn run_scratch_i16(&self) -> Result<usize> {
        self.scratch_i16
            .checked_mul(self.threads)
            .ok_or_else(|| Error::invalid("conv scratch of the workers overflows"))
    }

    /// Runs `frames` as one sequence with a fresh history. `schedule(k)` gives frame `k`'s
    /// head mask; `arena_bytes` overrides the arena size (to show what too small does);
    /// `each` sees every frame's result.
    pub fn run(
        &self,
        frames: &[FrameData],
        schedule: &dyn Fn(usize) -> HeadMask,
        path: ExecPath,
        arena_bytes: Option<usize>,
        each: &mut dyn FnMut(&FrameResult<'_>) -> Result<()>,
    ) -> Result<()> {
        let b = Blob::parse(self.blob.as_bytes()).map_err(Error::blob)?;
        let mut buffers = LoadBuffers::for_blob(&b).map_err(Error::blob)?;
        let model = buffers.load(&b).map_err(Error::blob)?;
        let len = arena_bytes.unwrap_or(self.arena_bytes);
        let mut arena = HostArena::try_new(len, self.arena_align)?;
        let mut scratch = vec![0i16; self.scratch_i16];
        let worker_i16s =
            Workers::scratch_i16(&model, self.threads).map_err(core_err("workers"))?;
        let mut worker_scratch = vec![0i16; worker_i16s];
        let mut workers =
            Workers::new(&model, self.threads, &mut worker_scratch).map_err(core_err("workers"))?;
        // Images read in place (`--images-in-place`) take their codes from the caller's buffer.
        let in_place = self.images_in_place;
        let mut codes: Vec<i8> = Vec::new();
        let mut engine = Engine::new(model, arena.bytes_mut(), &mut scratch).map_err(|e| {
            Error::invalid(format!(
                "engine: {e} (the model needs an arena of {} bytes, aligned to {})",
                self.arena_bytes, self.arena_align
            ))
        })?;
        engine.set_path(path);
        let cfg = &self.meta.config;
        let grid = warp_grid(&cfg.bev.bev_grid());
        let slots = cfg.frames.saturating_sub(1);
        let mut poses: Vec<ego::EgoPose> = Vec::with_capacity(slots + 1);
        let stages = &self.meta.op_stages;
        for (k, f) in frames.iter().enumerate() {
            f.check(cfg)?;
            let pose = core_pose(&f.pose);
            let grids = history_grids(&grid, &poses, &pose, slots)?;
            if in_place {
                pixel_codes(&f.pixels_nhwc, &mut codes);
            }
            let inputs = frame_inputs(&self.meta, f, &grids, in_place.then_some(&codes[..]))?;
            let mask = schedule(k);
            let mut stage_seconds: Vec<(String, f64)> = Vec::new();
            let mut started = Instant::now();
            let t0 = Instant::now();
            let mut observer = |e: OpEvent| {
                if !e.done {
                    started = Instant::now();
                    return;
                }
                let dt = started.elapsed().as_secs_f64();
                let name = stages.get(e.step).map_or("?", |s| s.as_str());
                // Summed per stage, in first-run order (the streamed schedule runs each
                // extractor stage once per camera).
                match stage_seconds.iter_mut().rev().find(|(s, _)| s == name) {
                    Some((_, t)) => *t += dt,
                    None => stage_seconds.push((name.to_string(), dt)),
                }
            };
            let stats = if self.threads > 1 {
                engine.run_frame_threaded(&mut workers, &inputs, mask, &mut observer)
            } else {
                engine.run_frame_observed(&inputs, mask, &mut observer)
            }
            .map_err(core_err("engine run"))?;
            let seconds = t0.elapsed().as_secs_f64();
            poses.insert(0, pose);
            poses.truncate(slots);
            each(&FrameResult {
                index: k,
                mask,
                stats,
                seconds,
                stage_seconds,
                engine: &engine,
                meta: &self.meta,
            })?;
        }
        Ok(())
    }
}

impl HostModel {
    /// The digest path of the host simulation: [`HostModel::run`] (dispatch kernels) over
    /// `frames` under `schedule`, each frame decoded by the core's frame decoder from the
    /// blob's Heads section, as the firmware decodes: one report per frame (the firmware's
    /// report line is its `Display`).
    pub fn frame_reports(
        &self,
        frames: &[FrameData],
        schedule: &dyn Fn(usize) -> HeadMask,
    ) -> Result<Vec<FrameReport>> {
        let b = Blob::parse(self.blob.as_bytes()).map_err(Error::blob)?;
        let heads = Heads::from_blob(&b).map_err(Error::blob)?;
        let mut buffers = LoadBuffers::for_blob(&b).map_err(Error::blob)?;
        let model = buffers.load(&b).map_err(Error::blob)?;
        let mut bufs = HostDecodeBuffers::new(&heads, &model)?;
        let mut decoder = bufs.decoder(&heads, &model)?;
        let mut reports = Vec::with_capacity(frames.len());
        self.run(frames, schedule, ExecPath::Dispatch, None, &mut |r| {
            reports.push(decoder.decode_frame(r.engine, r.index as u64, r.mask)?);
            Ok(())
        })?;
        Ok(reports)
    }
}

/// One frame's result: the engine's tensors right after the frame.
pub struct FrameResult<'e> {
    /// Frame index in the sequence.
    pub index: usize,
    /// Heads that ran.
    pub mask: HeadMask,
    /// Ops run and skipped.
    pub stats: FrameStats,
    /// Wall time of the frame (engine only), seconds.
    pub seconds: f64,
    /// Time per stage (summed over its ops), in the order the stages first ran, seconds.
    pub stage_seconds: Vec<(String, f64)>,
    engine: &'e Engine<'e, 'e>,
    meta: &'e ModelMeta,
}

impl<'e> FrameResult<'e> {
    /// The engine right after the frame.
    pub fn engine(&self) -> &'e Engine<'e, 'e> {
        self.engine
    }

    /// Descriptor and bytes of INT8 tensor `i`.
    pub fn tensor(&self, i: usize) -> Result<(TensorDesc, &'e [i8])> {
        let d = self.engine.model().tensor(i).map_err(core_err("tensor"))?;
        let data = self.engine.tensor(i).map_err(core_err("tensor"))?;
        Ok((d, data))
    }

    /// The head output `name` (descriptor and bytes).
    pub fn output(&self, name: &str) -> Result<(TensorDesc, &'e [i8])> {
        self.tensor(self.meta.output(name)?)
    }

    /// Tensor `i` (an i8 activation) dequantized into the float graph's `[N][C][H][W]` order.
    pub fn dequantize_nchw(&self, i: usize) -> Result<Vec<f32>> {
        let (d, data) = self.tensor(i)?;
        if d.elem != quadbev_core::exec::graph::Elem::I8 {
            return Err(Error::invalid(format!(
                "tensor {i} is not an i8 activation"
            )));
        }
        let s = d.shape;
        let real: Vec<f32> = data
            .iter()
            .map(|&x| d.scale * (x as i32 - d.zero_point) as f32)
            .collect();
        nhwc_to_nchw(&real, s.n, s.h, s.w, s.c)
    }

    /// Views of the twelve head outputs for the shared decoders (the occupancy class indices
    /// of a model whose classifier is fused).
    pub fn head_views(&self) -> Result<HeadViews<'e>> {
        let view = |name: &str| -> Result<HeadView<'e>> {
            let (d, data) = self.output(name)?;
            let q = Quant {
                scale: d.scale,
                zero_point: d.zero_point,
            };
            HeadView::i8_hwc(data, q, d.shape.c, d.shape.h, d.shape.w)
                .map_err(|e| Error::invalid(format!("head output `{name}`: {e}")))
        };
        let occ = if self.meta.occ_classes() {
            let (d, data) = self.output(OCC_CLASSES)?;
            Some(OccOutput::classes_of_arena(data, d.shape.h, d.shape.w))
        } else {
            None
        };
        HeadViews::from_views(view, occ)
    }
}

/// The engine inputs of frame `f` for a model with Meta `meta`: the pixels (as one batched
/// input, or one input per camera for the streamed schedule: camera `k`'s slice of the NHWC
/// pixels), then the warp grids. `codes`: the pixels as their codes (`pixel - 128`, from
/// [`pixel_codes`]) for a model that reads its images in place from the caller's buffers
/// (`--images-in-place`), which take nothing else.
pub fn frame_inputs<'f>(
    meta: &ModelMeta,
    f: &'f FrameData,
    grids: &'f [Vec<i32>],
    codes: Option<&'f [i8]>,
) -> Result<Vec<Input<'f>>> {
    let n = meta.image_inputs().max(1);
    if !f.pixels_nhwc.len().is_multiple_of(n) {
        return Err(Error::invalid(format!(
            "{} pixels do not split into {n} camera images",
            f.pixels_nhwc.len()
        )));
    }
    let per = f.pixels_nhwc.len() / n;
    let mut inputs: Vec<Input<'f>> = match codes {
        Some(c) => c.chunks(per.max(1)).map(Input::I8).collect(),
        None => f
            .pixels_nhwc
            .chunks(per.max(1))
            .map(Input::Pixels)
            .collect(),
    };
    inputs.extend(grids.iter().map(|g| Input::I32(g)));
    Ok(inputs)
}

/// Pixels as the codes of an int8 input with zero point -128 (`pixel - 128`), what
/// `Input::Pixels` stores and what an input read in place must already hold.
pub fn pixel_codes(pixels: &[u8], codes: &mut Vec<i8>) {
    codes.clear();
    codes.extend(pixels.iter().map(|&p| (p ^ 0x80) as i8));
}
