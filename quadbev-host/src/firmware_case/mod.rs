//! The case the Cortex-M7 firmware (`firmware/`) runs under QEMU, and the host engine's run of
//! the same case, for a bit-exact comparison.
//!
//! A [`FirmwareCase`] is a model blob (with its Heads section: what each output is for and
//! how each head is decoded) and a few frames (the embedded graph inputs and the ego pose of
//! each). The history's warp-grid inputs are not embedded: the firmware computes them from the
//! poses with [`quadbev_core::bev::ego::motion_grid_bytes`] into the input tensors, the host
//! with the same core function through [`crate::int8::sim::history_grids`] (the code path of
//! the host simulation). [`FirmwareCase::write_dir`] ([`codegen`]) writes what the firmware
//! build embeds (`blob.qbev`, `frames.bin`, `generated.rs`); [`FirmwareCase::host_digests`]
//! runs the host engine on the same bytes under the same head-mask schedule and decodes each
//! frame with the firmware's own loop, the core's
//! [`quadbev_core::decode::frame::FrameDecoder`], returning the [`FrameReport`]s ([`report`])
//! the firmware prints.
//!
//! The case of the firmware check is built in one place, [`FirmwareCase::for_firmware`]; a
//! small hand-made one is [`FirmwareCase::stand_in`] ([`stand_in`]).
//!
//! # Interface the firmware expects
//!
//! Graph inputs: first any number of `i8`/`u8` and `i32` tensors embedded per frame (one data
//! block per input), then [`PoseWarp::slots`] `i32` warp grids `1 x ny x nx x 2` (I16F16),
//! `warp_grid.1..=slots`, computed from the poses: slot `h` warps from the pose `h` frames
//! back, or from the current pose (the identity grid) while that frame does not exist yet.
//! `frames.bin` holds per frame the embedded inputs' little-endian bytes in input order, then
//! the pose as three little-endian `f32` (`x`, `y`, `yaw`). Graph outputs: any order and
//! number; the blob's Heads section (`quadbev_core::model::heads`) says which output feeds
//! which decoder input and with which settings, and is checked against the graph at load.

use quadbev_core::bev::ego::{EgoPose, WarpGrid};
use quadbev_core::decode::frame::DECODE_REQUIRED;
use quadbev_core::digest;
use quadbev_core::exec::blob::LoadBuffers;
use quadbev_core::exec::graph::Elem;
use quadbev_core::exec::{Engine, HeadMask, Input, Model};
use quadbev_core::model::{Blob, Heads, LoadOptions, PlanSection, SectionKind};

use crate::blob::AlignedBlob;
use crate::frames::scene_frames;
use crate::graph::NetConfig;
use crate::int8::sim::{core_pose, history_grids, warp_grid, HostArena, HostDecodeBuffers};
use crate::rig::Rig;
use crate::{Error, Result};

pub mod codegen;
pub mod codegen_c;
pub mod report;
pub mod stand_in;

pub use report::{FrameReport, Latest};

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

/// A model and its frames: what the firmware runs.
#[derive(Debug, Clone)]
pub struct FirmwareCase {
    /// Name (printed by the firmware).
    pub name: String,
    /// The model blob (with its Heads section).
    pub blob: Vec<u8>,
    /// Per frame, the embedded graph inputs (the graph's first inputs, in order).
    pub frames: Vec<Vec<InputData>>,
    /// The poses of the frames and the warp-grid inputs computed from them.
    pub warp: PoseWarp,
}

/// The schedule of the firmware: detection every frame, map, lane and occupancy in rotation
/// (`k mod 3`); the shared extractor always runs (the core's, which the firmware calls).
pub use quadbev_core::decode::frame::round_robin_schedule;

/// Tensor records of the blob's memory plan.
fn blob_tensor_count(blob: &Blob<'_>) -> Result<usize> {
    let section = blob.require(SectionKind::MemoryPlan)?;
    Ok(PlanSection::parse(section.bytes())?.tensor_count())
}

/// The firmware's load options: the sections to run and decode, nothing after the blob.
fn load_options() -> LoadOptions<'static> {
    LoadOptions {
        required: DECODE_REQUIRED,
        allow_trailing: false,
    }
}

/// The case's blob loaded as the firmware loads it.
struct Loaded<'a> {
    blob: Blob<'a>,
    heads: Heads<'a>,
    tensors: usize,
}

impl<'a> Loaded<'a> {
    fn new(aligned: &'a AlignedBlob) -> Result<Self> {
        let blob = Blob::parse_with(aligned.as_bytes(), &load_options())?;
        let heads = Heads::from_blob(&blob)?;
        let tensors = blob_tensor_count(&blob)?;
        Ok(Self {
            blob,
            heads,
            tensors,
        })
    }

    /// Runs `f` on the model (its load storage and plan scratch in vectors here).
    fn with_model<R>(&self, f: impl FnOnce(Model<'_>) -> Result<R>) -> Result<R> {
        let mut buffers = LoadBuffers::for_blob(&self.blob)?;
        f(buffers.load(&self.blob)?)
    }
}

impl FirmwareCase {
    /// The case the firmware check runs: the built-in `tiny` model (the blob `quadbev
    /// quantize --preset tiny` writes) over 4 frames of synthetic scene 3.
    pub fn for_firmware() -> Result<Self> {
        Self::for_firmware_with(&crate::int8::build::BuildOptions::default())
    }

    /// [`FirmwareCase::for_firmware`] with the model built with `opts`' schedule (the
    /// streamed one embeds one image input per camera), fused occupancy classifier and images
    /// read in place (the firmware reads them from the frame data in flash); the case is named
    /// `tiny` plus `-streamed`, `-cls`, `-inplace` for each.
    pub fn for_firmware_with(opts: &crate::int8::build::BuildOptions) -> Result<Self> {
        let mut r = crate::int8::build::Recipe::builtin(NetConfig::tiny());
        r.options.schedule = opts.schedule;
        r.options.occ_classes = opts.occ_classes;
        r.options.images_in_place = opts.images_in_place;
        let built = r.build(&r.float_net()?)?;
        let mut case = Self::tiny(built.blob, 4)?;
        if opts.schedule == crate::quantize::stream::Schedule::Streamed {
            case.name += "-streamed";
        }
        if opts.occ_classes {
            case.name += "-cls";
        }
        if opts.images_in_place {
            case.name += "-inplace";
        }
        Ok(case)
    }

    /// The case of a `tiny` INT8 model blob (as the quantizer writes it: inputs `images` i8
    /// NHWC `6 x 64 x 192 x 3` with zero point -128, then `warp_grid.1..3` i32 I16F16; the 12
    /// head outputs first): [`FirmwareCase::of_model`] for the `tiny` config and its default
    /// rig, over `frames` frames of synthetic scene 3.
    pub fn tiny(blob: Vec<u8>, frames: usize) -> Result<Self> {
        let cfg = NetConfig::tiny();
        let rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
        Self::of_model("tiny", blob, &cfg, &rig, frames, 3)
    }

    /// The case of a model blob built for `cfg` (any preset, config file or imported model):
    /// `frames` frames of synthetic scene `scene` rendered through `rig`, pixels stored as
    /// `pixel - 128` (what `Input::Pixels` stores), and the scene's ego poses (the warp grids
    /// of the history computed from them on the config's BEV grid, as the host simulation
    /// does). The decoder settings are the blob's Heads section.
    pub fn of_model(
        name: &str,
        blob: Vec<u8>,
        cfg: &NetConfig,
        rig: &Rig,
        frames: usize,
        scene: u64,
    ) -> Result<Self> {
        // The image inputs: one batched (`images.u8`) or one per camera (streamed schedule),
        // whatever the graph has before its warp grids.
        let slots = cfg.frames.saturating_sub(1);
        let aligned = AlignedBlob::from_bytes(&blob);
        let inputs = Loaded::new(&aligned)?.with_model(|m| Ok(m.input_count()))?;
        let images = inputs.saturating_sub(slots).max(1);
        let mut poses = Vec::with_capacity(frames);
        let mut out = Vec::with_capacity(frames);
        for fr in scene_frames(scene, frames, rig)? {
            fr.check(cfg)?;
            // What `Input::Pixels` stores: pixel - 128.
            let image: Vec<i8> = fr.pixels_nhwc.iter().map(|&p| (p ^ 0x80) as i8).collect();
            poses.push(core_pose(&fr.pose));
            let per = image.len() / images;
            out.push(
                image
                    .chunks(per.max(1))
                    .map(|c| InputData::I8(c.to_vec()))
                    .collect(),
            );
        }
        Ok(Self {
            name: name.into(),
            blob,
            frames: out,
            warp: PoseWarp {
                grid: warp_grid(&cfg.bev.bev_grid()),
                slots,
                poses,
            },
        })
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

    /// Errors unless the model has the inputs of the frames (the embedded ones, then the warp
    /// grids of the history slots). The outputs are the Heads section's business.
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
        Ok(())
    }

    /// Runs the host engine over every frame with `schedule(frame)` as the head mask and
    /// decodes each frame with the core's frame decoder over the blob's Heads section (the
    /// firmware's loop, at the host's capacities: [`crate::int8::sim::HostFrameDecoder`]),
    /// returning one report per frame.
    pub fn host_digests(&self, schedule: impl Fn(u64) -> HeadMask) -> Result<Vec<FrameReport>> {
        let aligned = AlignedBlob::from_bytes(&self.blob);
        let loaded = Loaded::new(&aligned)?;
        loaded.with_model(|model| {
            self.check_interface(&model)?;
            let mut bufs = HostDecodeBuffers::new(&loaded.heads, &model)?;
            let mut decoder = bufs.decoder(&loaded.heads, &model)?;
            let mut arena = HostArena::new(model.arena_bytes(), model.arena_align());
            let mut scratch = vec![0i16; model.scratch_i16()];
            let mut engine = Engine::new(model, arena.bytes_mut(), &mut scratch)?;
            let mut reports = Vec::with_capacity(self.frames.len());
            for f in 0..self.frames.len() {
                let frame = self.frame_inputs(f)?;
                let k = f as u64;
                let mask = schedule(k);
                let inputs: Vec<Input<'_>> = frame.iter().map(InputData::as_input).collect();
                engine.run_frame(&inputs, mask)?;
                reports.push(FrameReport::from(&decoder.decode_frame(&engine, k, mask)?));
            }
            Ok(reports)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadbev_core::kernels::resample::GridCoord;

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
        let e = case.host_digests(round_robin_schedule).unwrap_err();
        assert!(e.to_string().contains("inputs"), "{e}");
    }
}
