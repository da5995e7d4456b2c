//! The case the Cortex-M7 firmware (`firmware/`) runs under QEMU, and the host engine's run of
//! the same case, for a bit-exact comparison.
//!
//! A [`FirmwareCase`] is a model blob, a few frames (the embedded graph inputs and the ego
//! pose of each) and the decoder settings. The history's warp-grid inputs are not embedded:
//! the firmware computes them from the poses with [`quadbev_core::bev::ego::motion_grid_bytes`]
//! into the input tensors, the host with the same core function through
//! [`crate::int8::sim::history_grids`] (the code path of the host simulation).
//! [`FirmwareCase::write_dir`] writes what the firmware build embeds (`blob.qbev`,
//! `frames.bin`, `generated.rs`); [`FirmwareCase::host_digests`] runs the host engine on the
//! same bytes under the same head-mask schedule and returns the same [`FrameReport`]s the
//! firmware prints, digested with the one shared function set [`quadbev_core::digest`].
//!
//! The case of the firmware check is built in one place, [`FirmwareCase::for_firmware`].
//!
//! # Interface the firmware expects
//!
//! Graph inputs: first any number of `i8`/`u8` and `i32` tensors embedded per frame (one data
//! block per input), then [`PoseWarp::slots`] `i32` warp grids `1 x ny x nx x 2` (I16F16),
//! `warp_grid.1..=slots`, computed from the poses: slot `h` warps from the pose `h` frames back,
//! or from the current pose (the identity grid) while that frame does not exist yet.
//! `frames.bin` holds per frame the embedded inputs' little-endian bytes in input order, then
//! the pose as three little-endian `f32` (`x`, `y`, `yaw`). Graph outputs: the 12 head outputs in [`crate::outputs::HEAD_OUTPUTS`] order (INT8
//! NHWC, `occ.logits` with channel `z * classes + k`), then any further outputs (digested, not
//! decoded). Every output belongs to the head of the op that produces it.
//!
//! # Report line (one per frame, printed by the firmware, parsed by [`FrameReport::parse`])
//!
//! `frame=<k> mask=<bits> out=<i>:<digest>,... det=<d> map=<d> lane=<d> occ=<d>` where `out`
//! lists the outputs of the heads that ran (index, FNV-1a 64 of the bytes, 16 hex digits) and
//! each decoded head is the latest result kept: `<frame it came from>:<count>:<digest>`, or
//! `-` before the head first ran. Counts: boxes, map cells (summed over classes), lanes,
//! occupied voxels.

use std::fmt::Write as _;
use std::path::Path;

use quadbev_core::bev::ego::{EgoPose, WarpGrid};
use quadbev_core::decode::det::{DetConfig, DetTask, DEFAULT_TOP_K};
use quadbev_core::decode::lane::{LaneConfig, LaneHeads};
use quadbev_core::decode::occ::OccConfig;
use quadbev_core::decode::{det, lane, map, occ, BevGrid, HeadView, Quant};
use quadbev_core::digest::{self, DetGroup};
use quadbev_core::exec::blob::{LoadBuffers, EXEC_REQUIRED};
use quadbev_core::exec::graph::{Elem, Head};
use quadbev_core::exec::{scratch_i16_for, Engine, HeadMask, Input, Model};
use quadbev_core::fixed_point::QuantizedMultiplier;
use quadbev_core::kernels::concat::ConcatRequant;
use quadbev_core::kernels::conv::{Conv2dParams, Padding};
use quadbev_core::kernels::resample::{GridCoord, ResampleParams};
use quadbev_core::kernels::table::Target;
use quadbev_core::kernels::transpose_conv::TransposeConv2dParams;
use quadbev_core::kernels::{Clamp, Nhwc};
use quadbev_core::model::{Blob, LoadOptions, PlanSection, SectionKind};

use crate::blob::graph_writer::{GraphBuilder, GridSource, TensorSpec};
use crate::blob::{firmware_constants, AlignedBlob};
use crate::frames::scene_frames;
use crate::graph::NetConfig;
use crate::int8::sim::{core_pose, history_grids, warp_grid};
use crate::outputs::{DecodeSpec, LANE_CLUSTERS, MAX_BOXES, MAX_LANES, MAX_LANE_POINTS};
use crate::rig::Rig;
use crate::{Error, Result};

/// One graph input's data for one frame.
#[derive(Debug, Clone, PartialEq)]
pub enum InputData {
    /// `i8` (or `u8` as bits) elements.
    I8(Vec<i8>),
    /// `i32` elements (I16F16 grids as raw bits), stored little endian.
    I32(Vec<i32>),
}

impl InputData {
    /// The little-endian bytes, as they sit in the input tensor.
    pub fn le_bytes(&self) -> Vec<u8> {
        match self {
            InputData::I8(v) => v.iter().map(|&x| x as u8).collect(),
            InputData::I32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    /// The engine's input.
    pub fn as_input(&self) -> Input<'_> {
        match self {
            InputData::I8(v) => Input::I8(v),
            InputData::I32(v) => Input::I32(v),
        }
    }
}

/// Number of graph outputs the decoders read ([`crate::outputs::HEAD_OUTPUTS`]).
pub const DECODED_OUTPUTS: usize = 12;

/// Bytes of one pose in `frames.bin` (three little-endian `f32`).
pub const POSE_BYTES: usize = 12;

/// The ego poses of a case's frames and the warp grids computed from them.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseWarp {
    /// The BEV grid of the warp grids.
    pub grid: WarpGrid,
    /// History slots: the graph's last `slots` inputs are the warp grids `1..=slots`.
    pub slots: usize,
    /// One pose per frame.
    pub poses: Vec<EgoPose>,
}

/// A model, its frames and its decoder settings: what the firmware runs.
#[derive(Debug, Clone)]
pub struct FirmwareCase {
    /// Name (printed by the firmware).
    pub name: String,
    /// The model blob.
    pub blob: Vec<u8>,
    /// Per frame, the embedded graph inputs (the graph's first inputs, in order).
    pub frames: Vec<Vec<InputData>>,
    /// The poses of the frames and the warp-grid inputs computed from them.
    pub warp: PoseWarp,
    /// Decoder settings of the head outputs.
    pub decode: DecodeSpec,
}

/// The schedule of the firmware: detection every frame, map, lane and occupancy in rotation
/// (`k mod 3`); the shared extractor always runs.
pub fn round_robin_schedule(k: u64) -> HeadMask {
    let rotating = HeadMask::MAP.union(HeadMask::LANE).union(HeadMask::OCC);
    HeadMask::DET.union(HeadMask::round_robin(rotating, k))
}

/// The latest decoded result of one head.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Latest {
    /// Frame it was decoded in.
    pub frame: u64,
    /// Boxes, map cells, lanes or occupied voxels.
    pub count: usize,
    /// Digest of the decoded result ([`quadbev_core::digest`]).
    pub digest: u64,
}

/// One frame's report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameReport {
    /// Frame index.
    pub frame: u64,
    /// Head-mask bits.
    pub mask: u8,
    /// (output index, digest) of every output whose head ran, in output order.
    pub outputs: Vec<(usize, u64)>,
    /// Latest detection (box count).
    pub det: Option<Latest>,
    /// Latest map (cells over all classes).
    pub map: Option<Latest>,
    /// Latest lanes (lane count).
    pub lane: Option<Latest>,
    /// Latest occupancy (occupied voxels).
    pub occ: Option<Latest>,
}

fn latest_text(l: &Option<Latest>) -> String {
    match l {
        Some(l) => format!("{}:{}:{:016x}", l.frame, l.count, l.digest),
        None => "-".into(),
    }
}

fn parse_latest(s: &str) -> Option<Option<Latest>> {
    if s == "-" {
        return Some(None);
    }
    let mut it = s.split(':');
    let frame = it.next()?.parse().ok()?;
    let count = it.next()?.parse().ok()?;
    let digest = u64::from_str_radix(it.next()?, 16).ok()?;
    if it.next().is_some() {
        return None;
    }
    Some(Some(Latest {
        frame,
        count,
        digest,
    }))
}

impl FrameReport {
    /// The report line (module doc).
    pub fn line(&self) -> String {
        let outs: Vec<String> = (self.outputs.iter())
            .map(|(i, d)| format!("{i}:{d:016x}"))
            .collect();
        format!(
            "frame={} mask={} out={} det={} map={} lane={} occ={}",
            self.frame,
            self.mask,
            outs.join(","),
            latest_text(&self.det),
            latest_text(&self.map),
            latest_text(&self.lane),
            latest_text(&self.occ)
        )
    }

    /// Parses a report line; `None` if `line` is not one.
    pub fn parse(line: &str) -> Option<Self> {
        let mut fields = line.trim().split(' ');
        let mut field = |key: &str| -> Option<&str> { fields.next()?.strip_prefix(key) };
        let frame = field("frame=")?.parse().ok()?;
        let mask = field("mask=")?.parse().ok()?;
        let outs = field("out=")?;
        let mut outputs = Vec::new();
        for o in outs.split(',').filter(|o| !o.is_empty()) {
            let (i, d) = o.split_once(':')?;
            outputs.push((i.parse().ok()?, u64::from_str_radix(d, 16).ok()?));
        }
        let det = parse_latest(field("det=")?)?;
        let map = parse_latest(field("map=")?)?;
        let lane = parse_latest(field("lane=")?)?;
        let occ = parse_latest(field("occ=")?)?;
        if fields.next().is_some() {
            return None;
        }
        Some(Self {
            frame,
            mask,
            outputs,
            det,
            map,
            lane,
            occ,
        })
    }
}

fn f32_lit(v: f32) -> String {
    format!("f32::from_bits({:#010x})", v.to_bits())
}

fn grid_lit(g: &BevGrid) -> String {
    format!(
        "BevGrid {{ x_min: {}, y_min: {}, cell: {} }}",
        f32_lit(g.x_min),
        f32_lit(g.y_min),
        f32_lit(g.cell)
    )
}

fn warp_grid_lit(g: &WarpGrid) -> String {
    format!(
        "WarpGrid {{ x_min: {}, y_min: {}, cell: {}, nx: {}, ny: {} }}",
        f32_lit(g.x_min),
        f32_lit(g.y_min),
        f32_lit(g.cell),
        g.nx,
        g.ny
    )
}

fn blob_tensor_count(blob: &Blob<'_>) -> Result<usize> {
    let section = blob.require(SectionKind::MemoryPlan)?;
    Ok(PlanSection::parse(section.bytes())?.tensor_count())
}

fn load_options() -> LoadOptions<'static> {
    LoadOptions {
        required: EXEC_REQUIRED,
        allow_trailing: false,
    }
}

/// The view of graph output `k` with its tensor's quantization.
fn output_view<'e>(engine: &'e Engine<'_, '_>, k: usize) -> Result<HeadView<'e>> {
    let m = engine.model();
    let t = m.output(k)?;
    let d = m.tensor(t)?;
    if d.shape.n != 1 || d.elem == Elem::I32 {
        return Err(Error::invalid(format!(
            "head output {k} is not one 8-bit NHWC image"
        )));
    }
    let quant = Quant {
        scale: d.scale,
        zero_point: d.zero_point,
    };
    Ok(HeadView::i8_hwc(
        engine.tensor(t)?,
        quant,
        d.shape.c,
        d.shape.h,
        d.shape.w,
    )?)
}

/// The head of the op producing graph output `k` (a graph input output is shared).
fn output_head(model: &Model<'_>, k: usize) -> Result<Head> {
    let t = model.output(k)?;
    Ok(match model.producer(t)? {
        Some(s) => model.op(s)?.head,
        None => Head::Shared,
    })
}

impl FirmwareCase {
    /// The case the firmware check runs: the built-in `tiny` model (the blob `quadbev
    /// quantize --preset tiny` writes) over 4 frames of synthetic scene 3.
    pub fn for_firmware() -> Result<Self> {
        let r = crate::int8::build::Recipe::builtin(NetConfig::tiny());
        let built = r.build(&r.float_net()?)?;
        Self::tiny(built.blob, 4)
    }

    /// The case of a `tiny` INT8 model blob (as the quantizer writes it: inputs `images` i8
    /// NHWC `6 x 64 x 192 x 3` with zero point -128, then `warp_grid.1..3` i32 I16F16; the 12
    /// head outputs first): `frames` frames of synthetic scene 3 rendered through the
    /// `nuscenes_like` rig, pixels stored as `pixel - 128` (what `Input::Pixels` stores), the
    /// scene's ego poses (the warp grids of the history computed from them on the BEV grid of
    /// the `tiny` config, as the host simulation does), and the `tiny` decoder settings
    /// ([`DecodeSpec::from_config`]).
    pub fn tiny(blob: Vec<u8>, frames: usize) -> Result<Self> {
        let cfg = NetConfig::tiny();
        let rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
        let mut poses = Vec::with_capacity(frames);
        let mut out = Vec::with_capacity(frames);
        for fr in scene_frames(3, frames, &rig)? {
            fr.check(&cfg)?;
            // What `Input::Pixels` stores: pixel - 128.
            let image = fr.pixels_nhwc.iter().map(|&p| (p ^ 0x80) as i8).collect();
            poses.push(core_pose(&fr.pose));
            out.push(vec![InputData::I8(image)]);
        }
        Ok(Self {
            name: "tiny".into(),
            blob,
            frames: out,
            warp: PoseWarp {
                grid: warp_grid(&cfg.bev.bev_grid()),
                slots: cfg.frames.saturating_sub(1),
                poses,
            },
            decode: DecodeSpec::from_config(&cfg)?,
        })
    }

    /// A small hand-made graph with the firmware interface: an `i8` image input and an `i32`
    /// warp-grid input (one history slot on an 8 x 8 grid of 2 m cells, computed from the
    /// frames' poses: the ego drives about 0.9 m and turns 0.04 rad a frame), a persistent history advanced by a carry, a shared extractor and the
    /// 12 head outputs of the four heads at small sizes (detection 10 classes on 8 x 8, map
    /// 6 classes on 10 x 10, lanes on 16 x 16, occupancy 4 height bins x 5 classes on 8 x 8),
    /// and 6 frames of deterministic data.
    pub fn stand_in() -> Result<Self> {
        let mut r = Rng(0x5eed_f1a7_0001);
        let mut b = GraphBuilder::new();
        let img = b.tensor(Nhwc::new(1, 16, 16, 3), 1.0 / 64.0, 0);
        let grid = b.tensor_spec(TensorSpec {
            shape: Nhwc::new(1, 8, 8, 2),
            elem: Elem::I32,
            scale: 1.0,
            zero_point: 0,
            persistent: false,
        });
        let hist = b.history(Nhwc::new(1, 8, 8, 8), 0.05, -10);
        b.input(img).input(grid);
        let t = |b: &mut GraphBuilder, h, w, c, s: f32, zp| b.tensor(Nhwc::new(1, h, w, c), s, zp);
        let c1 = t(&mut b, 8, 8, 8, 0.05, -10);
        let cat = t(&mut b, 8, 8, 16, 0.06, -5);
        let bev = t(&mut b, 8, 8, 16, 0.06, -5);
        let dt = t(&mut b, 8, 8, 16, 0.05, -20);
        let heat = t(&mut b, 8, 8, 10, 0.06, 30);
        let reg = t(&mut b, 8, 8, 2, 0.004, -128);
        let height = t(&mut b, 8, 8, 1, 0.02, 0);
        let dim = t(&mut b, 8, 8, 3, 0.01, 0);
        let rot = t(&mut b, 8, 8, 2, 0.01, 0);
        let vel = t(&mut b, 8, 8, 2, 0.02, 0);
        let m1 = t(&mut b, 10, 10, 16, 0.06, -5);
        let map_logits = t(&mut b, 10, 10, 6, 0.05, 0);
        let l1 = t(&mut b, 16, 16, 8, 0.05, -20);
        let conf = t(&mut b, 16, 16, 1, 0.03, -20);
        let offset = t(&mut b, 16, 16, 1, 0.004, -128);
        let emb = t(&mut b, 16, 16, 2, 0.02, 0);
        let class = t(&mut b, 16, 16, 4, 0.05, 0);
        let occ_logits = t(&mut b, 8, 8, 20, 0.05, 0);
        let specs = b.tensors.clone();
        let mut conv = |b: &mut GraphBuilder, head, x, y, k, s, p, clamp| {
            conv_op(b, &mut r, head, (x, y), (k, s, p), clamp)
        };
        let q = |i: usize| (f64::from(specs[i].scale), specs[i].zero_point);
        let relu = |i: usize| Clamp {
            min: specs[i].zero_point as i8,
            max: 127,
        };
        conv(&mut b, Head::Shared, img, c1, 3, 2, 1, relu(c1))?;
        let rq = |a, o| ConcatRequant::from_scales(q(a), q(o));
        b.concat(
            Head::Shared,
            &[c1, hist],
            cat,
            &[rq(c1, cat)?, rq(hist, cat)?],
        );
        let warp = ResampleParams::from_scales(q(cat), q(bev), true)?;
        b.resample(Head::Shared, cat, GridSource::Tensor(grid), bev, &warp);
        b.carry(hist, c1);
        // Detection: a 3x3 trunk, then one 1x1 conv per output.
        conv(&mut b, Head::Det, bev, dt, 3, 1, 1, relu(dt))?;
        for y in [heat, reg, height, dim, rot, vel] {
            conv(&mut b, Head::Det, dt, y, 1, 1, 0, Clamp::NONE)?;
        }
        // Map: a static resample to the 10 x 10 map grid, then a 1x1 conv.
        let map_grid: Vec<[i32; 2]> = (0..100)
            .map(|k| {
                let (y, x) = ((k / 10) as f64, (k % 10) as f64);
                let g = |v: f64| GridCoord::from_num(v).to_bits();
                [g(-1.0 + x * 2.0 / 9.0), g(-1.0 + y * 2.0 / 9.0)]
            })
            .collect();
        let mapr = ResampleParams::from_scales(q(bev), q(m1), true)?;
        b.resample(Head::Map, bev, GridSource::Static(&map_grid), m1, &mapr);
        conv(&mut b, Head::Map, m1, map_logits, 1, 1, 0, Clamp::NONE)?;
        // Lanes: a x2 transposed conv, then one 1x1 conv per output.
        let (w, bias, m) = Rng(0x1a2e_0002).conv(q(bev).0, q(l1).0, 8, 4 * 16)?;
        b.transpose_conv2d(
            Head::Lane,
            bev,
            l1,
            &TransposeConv2dParams::new(2, 2),
            &w,
            Some(&bias),
            &m,
            relu(l1),
        );
        for y in [conf, offset, emb, class] {
            conv(&mut b, Head::Lane, l1, y, 1, 1, 0, Clamp::NONE)?;
        }
        // Occupancy: one 1x1 conv to nz * classes channels.
        conv(&mut b, Head::Occ, bev, occ_logits, 1, 1, 0, Clamp::NONE)?;
        for o in [
            heat, reg, height, dim, rot, vel, map_logits, conf, offset, emb, class, occ_logits,
        ] {
            b.output(o);
        }
        let blob = b.to_blob()?;

        let mut frames = Vec::new();
        let mut poses = Vec::new();
        for k in 0..6u64 {
            let mut fr = Rng(0x0f7a_3e00 ^ (k + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            // A smooth image (a moving gradient plus noise) and a slow curve of poses.
            let mut pixels = Vec::with_capacity(16 * 16 * 3);
            for y in 0..16u64 {
                for x in 0..16u64 {
                    for c in 0..3u64 {
                        let v = (x * 9 + y * 5 + c * 40 + k * 13) % 256;
                        let noise = fr.next() % 24;
                        pixels.push(((v + noise) % 256) as i32 - 128);
                    }
                }
            }
            let image: Vec<i8> = pixels.iter().map(|&v| v as i8).collect();
            frames.push(vec![InputData::I8(image)]);
            let t = k as f32;
            poses.push(EgoPose {
                x: 100.0 + 0.9 * t,
                y: -20.0 + 0.02 * t * t,
                yaw: 0.3 + 0.04 * t,
            });
        }

        let det_groups = det::NUSCENES_NMS_RADII
            .iter()
            .zip([(0u8, 1usize), (1, 2), (3, 2), (5, 1), (6, 2), (8, 2)])
            .map(
                |(&nms_radius, (first_class, classes))| crate::outputs::DetGroup {
                    first_class,
                    classes,
                    nms_radius,
                },
            )
            .collect();
        let grid8 = BevGrid {
            x_min: -8.0,
            y_min: -8.0,
            cell: 2.0,
        };
        let decode = DecodeSpec {
            det_grid: grid8,
            det_size: (8, 8),
            det_groups,
            det: DetConfig::default(),
            map_grid: BevGrid {
                x_min: -8.0,
                y_min: -8.0,
                cell: 1.6,
            },
            map_size: (10, 10),
            lane_grid: BevGrid { cell: 1.0, ..grid8 },
            lane_size: (16, 16),
            lane: LaneConfig {
                min_cells: 3,
                ..LaneConfig::default()
            },
            occ_grid: grid8,
            occ_size: (8, 8),
            occ: OccConfig {
                nz: 4,
                classes: 5,
                free_class: 4,
            },
            occ_z: (-1.0, 1.6),
        };
        Ok(Self {
            name: "stand-in".into(),
            blob,
            frames,
            warp: PoseWarp {
                grid: WarpGrid {
                    x_min: -8.0,
                    y_min: -8.0,
                    cell: 2.0,
                    nx: 8,
                    ny: 8,
                },
                slots: 1,
                poses,
            },
            decode,
        })
    }

    /// The NMS groups in the core's type.
    fn det_groups(&self) -> Vec<DetGroup> {
        (self.decode.det_groups.iter())
            .map(|g| DetGroup {
                first_class: g.first_class,
                classes: g.classes,
                nms_radius: g.nms_radius,
            })
            .collect()
    }

    /// Every graph input of frame `k`: the embedded ones, then the warp grids of the history
    /// slots from the poses (as the firmware computes them).
    pub fn frame_inputs(&self, k: usize) -> Result<Vec<InputData>> {
        let w = &self.warp;
        let (frame, pose) =
            self.frames.get(k).zip(w.poses.get(k)).ok_or_else(|| {
                Error::invalid(format!("firmware case has no frame {k} with a pose"))
            })?;
        // Newest first: the pose one frame back, two frames back, ...
        let history: Vec<EgoPose> = w.poses[..k].iter().rev().take(w.slots).copied().collect();
        let mut inputs = frame.clone();
        for g in history_grids(&w.grid, &history, pose, w.slots)? {
            inputs.push(InputData::I32(g));
        }
        Ok(inputs)
    }

    /// Per frame, the FNV-1a 64 of the warp-grid inputs' bytes (slot 1 first, little-endian
    /// I16F16), as the firmware reports it on its `warp_grids=` line.
    pub fn warp_digests(&self) -> Result<Vec<u64>> {
        let embedded = self.frames.first().map_or(0, Vec::len);
        (0..self.frames.len())
            .map(|k| {
                let mut h = digest::Fnv64::new();
                for d in &self.frame_inputs(k)?[embedded..] {
                    h.write(&d.le_bytes());
                }
                Ok(h.finish())
            })
            .collect()
    }

    /// Bytes of one frame's embedded inputs in `frames.bin` (every input's little-endian bytes,
    /// in input order; the pose follows).
    fn input_bytes(&self) -> Result<Vec<usize>> {
        let first = self
            .frames
            .first()
            .ok_or_else(|| Error::invalid("firmware case without frames"))?;
        if self.warp.poses.len() != self.frames.len() {
            return Err(Error::invalid(format!(
                "{} frames, {} poses",
                self.frames.len(),
                self.warp.poses.len()
            )));
        }
        let sizes: Vec<usize> = first.iter().map(|d| d.le_bytes().len()).collect();
        for (k, f) in self.frames.iter().enumerate() {
            let s: Vec<usize> = f.iter().map(|d| d.le_bytes().len()).collect();
            if s != sizes {
                return Err(Error::invalid(format!(
                    "frame {k} has input sizes {s:?}, frame 0 {sizes:?}"
                )));
            }
        }
        Ok(sizes)
    }

    /// Writes `blob.qbev`, `frames.bin` and `generated.rs` (the blob's firmware constants, the
    /// conv scratch, the tensor count, the frame layout and the decoder settings) into `dir`
    /// (created if missing).
    pub fn write_dir(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let aligned = AlignedBlob::from_bytes(&self.blob);
        let blob = Blob::parse_with(aligned.as_bytes(), &load_options())?;
        let n = blob_tensor_count(&blob)?;
        let mut buffers = LoadBuffers::for_blob(&blob)?;
        let model = buffers.load(&blob)?;
        self.check_interface(&model)?;
        let sizes = self.input_bytes()?;
        let mut frames = Vec::new();
        for (f, p) in self.frames.iter().zip(&self.warp.poses) {
            for d in f {
                frames.extend(d.le_bytes());
            }
            for v in [p.x, p.y, p.yaw] {
                frames.extend(v.to_le_bytes());
            }
        }
        let mut s = firmware_constants(&blob)?;
        let w = &mut s;
        let c = |w: &mut String, doc: &str, name: &str, v: usize| {
            let _ = writeln!(w, "/// {doc}\npub const {name}: usize = {v};");
        };
        let _ = writeln!(w, "\n// Firmware case `{}`.", self.name);
        let _ = writeln!(
            w,
            "/// Case name.\npub const CASE_NAME: &str = {:?};",
            self.name
        );
        c(
            w,
            "i16s of conv scratch (the ECU's conv path only).",
            "QUADBEV_SCRATCH_I16",
            scratch_i16_for(&model, Target::Portable)?,
        );
        c(w, "Tensors (plan scratch entries).", "QUADBEV_TENSORS", n);
        c(w, "Graph outputs.", "QUADBEV_OUTPUTS", model.output_count());
        let align = blob.align().max(4);
        let _ = writeln!(
            w,
            "/// Storage at the blob's alignment.\n#[repr(C, align({align}))]\n\
             pub struct QuadbevBlobAlign<T: ?Sized>(pub T);"
        );
        c(w, "Frames.", "FRAMES", self.frames.len());
        c(
            w,
            "Bytes of one frame: the embedded inputs, then the pose.",
            "FRAME_BYTES",
            sizes.iter().sum::<usize>() + POSE_BYTES,
        );
        let _ = writeln!(
            w,
            "/// Bytes of each embedded graph input within a frame, in input order.\n\
             pub const INPUT_BYTES: [usize; {}] = {:?};",
            sizes.len(),
            sizes
        );
        c(
            w,
            "Bytes of the pose after the inputs (x, y, yaw: little-endian f32).",
            "POSE_BYTES",
            POSE_BYTES,
        );
        c(
            w,
            "History slots: the graph inputs after the embedded ones are the warp grids 1..=HISTORY.",
            "HISTORY",
            self.warp.slots,
        );
        let _ = writeln!(
            w,
            "/// The BEV grid of the warp grids.\npub const WARP_GRID: WarpGrid = {};",
            warp_grid_lit(&self.warp.grid)
        );
        let d = &self.decode;
        c(w, "Detection top-K per group.", "DET_TOP_K", DEFAULT_TOP_K);
        c(w, "Box capacity.", "MAX_BOXES", MAX_BOXES);
        c(w, "Lane cluster capacity.", "LANE_CLUSTERS", LANE_CLUSTERS);
        c(w, "Lane capacity.", "MAX_LANES", MAX_LANES);
        c(w, "Points per lane.", "MAX_LANE_POINTS", MAX_LANE_POINTS);
        let heat = model.tensor(model.output(0)?)?.len;
        c(
            w,
            "Bytes of the detection heatmap.",
            "DET_HEATMAP_BYTES",
            heat,
        );
        c(w, "Map cells.", "MAP_CELLS", d.map_size.0 * d.map_size.1);
        c(
            w,
            "Lane cells.",
            "LANE_CELLS",
            d.lane_size.0 * d.lane_size.1,
        );
        let voxels = d.occ_size.0 * d.occ_size.1 * d.occ.nz;
        c(w, "Occupancy voxels.", "OCC_VOXELS", voxels);
        let _ = writeln!(
            w,
            "/// Detection grid.\npub const DET_GRID: BevGrid = {};",
            grid_lit(&d.det_grid)
        );
        let _ = writeln!(
            w,
            "/// Lane grid.\npub const LANE_GRID: BevGrid = {};",
            grid_lit(&d.lane_grid)
        );
        let groups: Vec<String> = (self.det_groups().iter())
            .map(|g| {
                format!(
                    "DetGroup {{ first_class: {}, classes: {}, nms_radius: {} }}",
                    g.first_class,
                    g.classes,
                    f32_lit(g.nms_radius)
                )
            })
            .collect();
        let _ = writeln!(
            w,
            "/// Detection NMS groups.\npub const DET_GROUPS: [DetGroup; {}] = [{}];",
            groups.len(),
            groups.join(", ")
        );
        let _ = writeln!(
            w,
            "/// Detection settings.\npub const DET_CONFIG: DetConfig = DetConfig {{ \
             score_threshold: {}, max_per_task: {} }};",
            f32_lit(d.det.score_threshold),
            d.det.max_per_task
        );
        let _ = writeln!(
            w,
            "/// Lane settings.\npub const LANE_CONFIG: LaneConfig = LaneConfig {{ \
             confidence_threshold: {}, cluster_distance: {}, min_cells: {} }};",
            f32_lit(d.lane.confidence_threshold),
            f32_lit(d.lane.cluster_distance),
            d.lane.min_cells
        );
        let _ = writeln!(
            w,
            "/// Occupancy settings.\npub const OCC_CONFIG: OccConfig = OccConfig {{ \
             nz: {}, classes: {}, free_class: {} }};",
            d.occ.nz, d.occ.classes, d.occ.free_class
        );
        let write = |name: &str, bytes: &[u8]| crate::write_atomically(&dir.join(name), bytes);
        write("blob.qbev", &self.blob)?;
        write("frames.bin", &frames)?;
        write("generated.rs", s.as_bytes())
    }

    /// Errors unless the model has the inputs of the frames (the embedded ones, then the warp
    /// grids of the history slots) and the 12 decoded outputs with the decoder settings' grids.
    fn check_interface(&self, model: &Model<'_>) -> Result<()> {
        let sizes = self.input_bytes()?;
        let slots = self.warp.slots;
        if sizes.len() + slots != model.input_count() {
            return Err(Error::invalid(format!(
                "frames have {} inputs and {slots} warp grids, the graph {} inputs",
                sizes.len(),
                model.input_count()
            )));
        }
        for (k, &s) in sizes.iter().enumerate() {
            let t = model.tensor(model.input(k)?)?;
            if t.len != s {
                return Err(Error::invalid(format!(
                    "input {k}: {s} bytes per frame, the tensor has {}",
                    t.len
                )));
            }
        }
        let g = &self.warp.grid;
        for k in sizes.len()..sizes.len() + slots {
            let t = model.tensor(model.input(k)?)?;
            let s = t.shape;
            if t.elem != Elem::I32 || (s.n, s.h, s.w, s.c) != (1, g.ny, g.nx, 2) {
                return Err(Error::invalid(format!(
                    "input {k} is not an i32 warp grid 1 x {} x {} x 2: {:?} {:?}",
                    g.ny, g.nx, t.elem, s
                )));
            }
        }
        if model.output_count() < DECODED_OUTPUTS {
            return Err(Error::invalid(format!(
                "graph has {} outputs, the firmware decodes {DECODED_OUTPUTS}",
                model.output_count()
            )));
        }
        let d = &self.decode;
        let grid = |k: usize, size: (usize, usize)| -> Result<()> {
            let t = model.tensor(model.output(k)?)?;
            if (t.shape.h, t.shape.w) != size || t.shape.n != 1 {
                return Err(Error::invalid(format!(
                    "output {k} ({}) is {:?}, its grid is {size:?}",
                    crate::outputs::HEAD_OUTPUTS[k],
                    t.shape
                )));
            }
            Ok(())
        };
        for k in 0..6 {
            grid(k, d.det_size)?;
        }
        grid(6, d.map_size)?;
        for k in 7..11 {
            grid(k, d.lane_size)?;
        }
        grid(11, d.occ_size)
    }

    /// Runs the host engine over every frame with `schedule(frame)` as the head mask, decodes
    /// the heads that ran with the same decoders and settings as the firmware, keeps each
    /// head's latest result, and returns one report per frame.
    pub fn host_digests(&self, schedule: impl Fn(u64) -> HeadMask) -> Result<Vec<FrameReport>> {
        let aligned = AlignedBlob::from_bytes(&self.blob);
        let blob = Blob::parse_with(aligned.as_bytes(), &load_options())?;
        let mut buffers = LoadBuffers::for_blob(&blob)?;
        let model = buffers.load(&blob)?;
        self.check_interface(&model)?;
        let align = model.arena_align().max(1);
        let mut storage = vec![0i8; model.arena_bytes() + align];
        let start = storage.as_ptr().align_offset(align).min(align);
        let arena = &mut storage[start..start + model.arena_bytes()];
        let mut scratch = vec![0i16; model.scratch_i16()];
        let mut engine = Engine::new(model, arena, &mut scratch)?;
        let groups = self.det_groups();
        let d = &self.decode;
        let mut heat_scratch = vec![0i8; model.tensor(model.output(0)?)?.len];
        let mut boxes: Box<heapless::Vec<det::Box3d, MAX_BOXES>> = Box::default();
        let mut mask_buf = vec![0u8; d.map_size.0 * d.map_size.1];
        let mut labels = vec![0u16; d.lane_size.0 * d.lane_size.1];
        let mut lanes: Box<heapless::Vec<lane::Lane<MAX_LANE_POINTS>, MAX_LANES>> = Box::default();
        let mut voxels = vec![0u8; d.occ_size.0 * d.occ_size.1 * d.occ.nz];
        let heads: Vec<Head> = (0..model.output_count())
            .map(|k| output_head(&model, k))
            .collect::<Result<_>>()?;
        let mut reports = Vec::new();
        let (mut ldet, mut lmap, mut llane, mut locc) = (None, None, None, None);
        for f in 0..self.frames.len() {
            let frame = self.frame_inputs(f)?;
            let k = f as u64;
            let mask = schedule(k);
            let inputs: Vec<Input<'_>> = frame.iter().map(InputData::as_input).collect();
            engine.run_frame(&inputs, mask)?;
            let mut outputs = Vec::new();
            for (i, &h) in heads.iter().enumerate() {
                if mask.runs(h) {
                    let t = engine.model().output(i)?;
                    outputs.push((i, digest::digest_i8(engine.tensor(t)?)));
                }
            }
            let v = |i| output_view(&engine, i);
            if mask.runs(Head::Det) {
                let all = DetTask {
                    heatmap: v(0)?,
                    reg: v(1)?,
                    height: v(2)?,
                    dim: v(3)?,
                    rot: v(4)?,
                    vel: v(5)?,
                    first_class: 0,
                    nms_radius: 0.0,
                };
                digest::decode_det_groups::<DEFAULT_TOP_K, MAX_BOXES>(
                    &all,
                    &groups,
                    &mut heat_scratch,
                    &d.det_grid,
                    &d.det,
                    &mut boxes,
                )?;
                ldet = Some(Latest {
                    frame: k,
                    count: boxes.len(),
                    digest: digest::digest_boxes(&boxes),
                });
            }
            if mask.runs(Head::Map) {
                let stats = map::decode_map(&v(6)?, &mut mask_buf)?;
                lmap = Some(Latest {
                    frame: k,
                    count: stats.counts.iter().sum(),
                    digest: digest::fnv1a64(&mask_buf),
                });
            }
            if mask.runs(Head::Lane) {
                let heads = LaneHeads {
                    confidence: v(7)?,
                    offset: v(8)?,
                    embedding: v(9)?,
                    class: v(10)?,
                };
                lane::decode_lanes::<LANE_CLUSTERS, MAX_LANES, MAX_LANE_POINTS>(
                    &heads,
                    &d.lane_grid,
                    &d.lane,
                    &mut labels,
                    &mut lanes,
                )?;
                llane = Some(Latest {
                    frame: k,
                    count: lanes.len(),
                    digest: digest::digest_lanes(&lanes),
                });
            }
            if mask.runs(Head::Occ) {
                let stats = occ::decode_occ(&v(11)?, &d.occ, &mut voxels)?;
                locc = Some(Latest {
                    frame: k,
                    count: stats.occupied,
                    digest: digest::fnv1a64(&voxels),
                });
            }
            reports.push(FrameReport {
                frame: k,
                mask: mask.bits(),
                outputs,
                det: ldet,
                map: lmap,
                lane: llane,
                occ: locc,
            });
        }
        Ok(reports)
    }
}

/// Adds a `k x k` conv of stride `s` and padding `p` from `x` to `y` with random weights
/// whose output spreads over a good part of `y`'s range.
fn conv_op(
    b: &mut GraphBuilder,
    r: &mut Rng,
    head: Head,
    (x, y): (usize, usize),
    (k, s, p): (usize, usize, usize),
    clamp: Clamp,
) -> Result<()> {
    let (tx, ty) = (b.tensors[x], b.tensors[y]);
    let params = Conv2dParams {
        stride_h: s,
        stride_w: s,
        padding: Padding::same(p),
        ..Conv2dParams::square(k)
    };
    let depth = k * k * tx.shape.c;
    let (w, bias, m) = r.conv(f64::from(tx.scale), f64::from(ty.scale), ty.shape.c, depth)?;
    b.conv2d(head, x, y, &params, &w, Some(&bias), &m, clamp);
    Ok(())
}

/// xorshift64 for the stand-in's weights and frames.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    /// Weights in `[-127, 127]`, biases in `[-400, 400]` and per-channel multipliers for a
    /// conv of depth `depth` from scale `xs` to `ys`: the weight scale is chosen so that an
    /// input of a few quantization steps' spread fills a good part of the output range.
    fn conv(
        &mut self,
        xs: f64,
        ys: f64,
        oc: usize,
        depth: usize,
    ) -> Result<(Vec<i8>, Vec<i32>, Vec<QuantizedMultiplier>)> {
        let w: Vec<i8> = (0..oc * depth)
            .map(|_| ((self.next() % 255) as i32 - 127) as i8)
            .collect();
        let b: Vec<i32> = (0..oc).map(|_| (self.next() % 801) as i32 - 400).collect();
        let mut m = Vec::with_capacity(oc);
        for _ in 0..oc {
            // Accumulator step xs * sw; about sqrt(depth) * 127 * 40 steps of spread.
            let spread = (depth as f64).sqrt() * 127.0 * 40.0;
            let sw = 90.0 * ys / (xs * spread) * (0.8 + (self.next() % 400) as f64 / 1000.0);
            m.push(QuantizedMultiplier::from_real(xs * sw / ys)?);
        }
        Ok((w, b, m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_lines_round_trip() {
        let r = FrameReport {
            frame: 3,
            mask: 9,
            outputs: vec![(0, 0x0123_4567_89ab_cdef), (11, 7)],
            det: Some(Latest {
                frame: 3,
                count: 12,
                digest: u64::MAX,
            }),
            map: None,
            lane: Some(Latest {
                frame: 1,
                count: 0,
                digest: 5,
            }),
            occ: None,
        };
        let line = r.line();
        assert_eq!(
            line,
            "frame=3 mask=9 out=0:0123456789abcdef,11:0000000000000007 \
             det=3:12:ffffffffffffffff map=- lane=1:0:0000000000000005 occ=-"
        );
        assert_eq!(FrameReport::parse(&line), Some(r));
        assert_eq!(FrameReport::parse("stack_peak=100"), None);
        assert_eq!(FrameReport::parse(&format!("{line} extra")), None);
    }

    #[test]
    fn schedule_runs_det_every_frame_and_rotates_the_rest() {
        let bits: Vec<u8> = (0..6).map(|k| round_robin_schedule(k).bits()).collect();
        assert_eq!(bits, [1 | 2, 1 | 4, 1 | 8, 1 | 2, 1 | 4, 1 | 8]);
    }

    /// The tiny case's frames have the tiny interface (the image embedded with the pose, three
    /// warp grids computed), the first frame's grids are the identity of the BEV grid, and a
    /// blob of another interface is rejected before anything runs.
    #[test]
    fn tiny_frames_and_interface_check() {
        let stand_in = FirmwareCase::stand_in().unwrap();
        let case = FirmwareCase::tiny(stand_in.blob.clone(), 2).unwrap();
        assert_eq!(case.frames.len(), 2);
        assert_eq!(case.warp.poses.len(), 2);
        assert_eq!(case.warp.slots, 3);
        assert_ne!(case.warp.poses[0], case.warp.poses[1]);
        let inputs: Vec<Vec<InputData>> = (0..2).map(|k| case.frame_inputs(k).unwrap()).collect();
        for (f, all) in case.frames.iter().zip(&inputs) {
            assert_eq!(f.len(), 1);
            assert!(matches!(&f[0], InputData::I8(v) if v.len() == 6 * 64 * 192 * 3));
            assert_eq!(all.len(), 4);
            assert_eq!(all[0], f[0]);
            for g in &all[1..] {
                assert!(matches!(g, InputData::I32(v) if v.len() == 32 * 32 * 2));
            }
        }
        assert!(case.frame_inputs(2).is_err());
        // Frame 0: no history yet, every slot samples the current pose: the identity grid,
        // (x, y) of cell (row r, column c) at (2c / 31 - 1, 2r / 31 - 1) (align_corners).
        let InputData::I32(g) = &inputs[0][1] else {
            panic!("grid input")
        };
        for (i, p) in g.chunks(2).enumerate() {
            let (r, c) = ((i / 32) as f64, (i % 32) as f64);
            let x = GridCoord::from_bits(p[0]).to_num::<f64>();
            let y = GridCoord::from_bits(p[1]).to_num::<f64>();
            assert!((x - (2.0 * c / 31.0 - 1.0)).abs() < 1e-4, "cell {i}: x {x}");
            assert!((y - (2.0 * r / 31.0 - 1.0)).abs() < 1e-4, "cell {i}: y {y}");
        }
        assert_eq!(inputs[0][1], inputs[0][3]);
        // Frame 1: slot 1 holds frame 0's pose, slots 2 and 3 still the identity.
        assert_eq!(inputs[1][2], inputs[1][3]);
        assert_ne!(inputs[1][1], inputs[1][2]);
        assert_eq!(case.decode.det_size, (32, 32));
        assert_eq!(case.decode.occ.nz, 8);
        let e = case.host_digests(round_robin_schedule).unwrap_err();
        assert!(e.to_string().contains("inputs"), "{e}");
    }

    /// The stand-in decodes to something on every head (else the comparison of decoded
    /// results would compare empty sets), and its reports are deterministic.
    #[test]
    fn stand_in_decodes_non_trivially() {
        let case = FirmwareCase::stand_in().unwrap();
        let a = case.host_digests(round_robin_schedule).unwrap();
        assert_eq!(a.len(), 6);
        let last = a.last().unwrap();
        for (name, l) in [
            ("det", last.det),
            ("map", last.map),
            ("lane", last.lane),
            ("occ", last.occ),
        ] {
            let l = l.unwrap_or_else(|| panic!("{name} never ran"));
            assert!(l.count > 0, "{name}: nothing decoded ({a:?})");
        }
        // Outputs listed are exactly the ones of the heads that ran: 6 det + map 1 / lane 4 /
        // occ 1.
        let counts: Vec<usize> = a.iter().map(|r| r.outputs.len()).collect();
        assert_eq!(counts, [7, 10, 7, 7, 10, 7]);
        // The history changes the result: frame 3 and frame 0 run the same heads on different
        // data, and their detection digests differ.
        assert_ne!(a[0].det.unwrap().digest, a[3].det.unwrap().digest);
        assert_eq!(case.host_digests(round_robin_schedule).unwrap(), a);
        let dir = std::env::temp_dir().join(format!("quadbev-fw-case-{}", std::process::id()));
        case.write_dir(&dir).unwrap();
        let gen = std::fs::read_to_string(dir.join("generated.rs")).unwrap();
        assert!(gen.contains("pub const QUADBEV_SCRATCH_I16: usize"));
        assert!(gen.contains("pub const FRAMES: usize = 6;"));
        assert!(gen.contains("pub const HISTORY: usize = 1;"));
        assert!(gen.contains("pub const WARP_GRID: WarpGrid = WarpGrid {"));
        let frames = std::fs::read(dir.join("frames.bin")).unwrap();
        // Per frame the image, then the pose (three f32).
        let frame = 16 * 16 * 3 + POSE_BYTES;
        assert_eq!(frames.len(), 6 * frame);
        let p = case.warp.poses[5];
        let at = 5 * frame + 16 * 16 * 3;
        let f =
            |i: usize| f32::from_le_bytes(frames[at + 4 * i..at + 4 * i + 4].try_into().unwrap());
        assert_eq!((f(0), f(1), f(2)), (p.x, p.y, p.yaw));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
