//! Every limit on untrusted input, in one place: the bounds of network configs and rigs (from
//! files, presets or a blob's Meta and Rig sections), of sequence lengths given on the command
//! line, and the memory budget every allocation that follows from them is checked against.
//!
//! # Bounds
//!
//! | limit | value | why |
//! |---|---|---|
//! | [`MAX_CHANNELS`] | 1,024 | the core's conv output channels (`exec::graph::MAX_CHANNELS`, a stack array of multipliers); the paper backbone's widest stage |
//! | [`MAX_KERNEL_DEPTH`] | 33,155 | the core's `in / groups x kh x kw` of a conv (and `in` of a linear), so that an i32 accumulator cannot overflow |
//! | [`MAX_GRID_SIDE`] | 256 cells | every BEV, map and occupancy grid side: the core resamples one output row at a time into a stack buffer of `exec::graph::MAX_GRID_ROW` points (paper: 128 and 200) |
//! | [`MAX_CAMERAS`] | 16 | cameras of a config and a rig (paper: 6) |
//! | [`MAX_IMAGE_SIDE`] | 2,048 px | network input width and height (paper: 704 x 256) |
//! | [`MAX_SENSOR_SIDE`] | 8,192 px | a rig's sensor image and its resized image, per side (nuScenes: 1600 x 900; an 8K sensor fits); camera images larger than this are refused from their header |
//! | [`MAX_DEPTH_BINS`] | 512 | depth bins (paper: 118) |
//! | [`MAX_FRAMES_FUSED`] | 16 | `frames` of a config: current + history (paper: 4) |
//! | [`MAX_ELAN_DEPTH`] | 16 | chained convs per ELAN block (YOLOv7: 4) |
//! | [`MAX_BEV_BLOCKS`] | 8 | basic blocks per BEV encoder stage (paper: 2) |
//! | [`MAX_TENSOR_BYTES`] | 4 GiB - 1 | one INT8 tensor: arena offsets and lengths are `u32` in the blob |
//! | [`MAX_MACS_PER_FRAME`] | 2.5 T | multiply-accumulates of one frame (paper: 260 G), so no config makes a frame run for hours |
//! | [`MAX_SEQUENCE_FRAMES`] | 10,000 | `--frames`, `--calib-frames`, `--calib-scenes` and their product (the synthetic scene grows with its length and every frame is held in memory) |
//! | [`MAX_TEXT_FILE_BYTES`] | 1 MiB | a config or rig file, checked before it is read |
//! | [`MAX_BLOB_FILE_BYTES`] | 4 GiB - 1 | a model blob file (the format's `u32` total length), checked before it is read |
//! | [`MAX_WEIGHTS_FILE_BYTES`] | 8 GiB | a safetensors file (the paper preset's f32 weights: 0.2 GiB) |
//! | [`MAX_IMAGE_FILE_BYTES`] | 256 MiB | a camera image file (an 8K PNG without compression: 200 MB) |
//! | [`MAX_ONNX_FILE_BYTES`] | 2 GiB | an ONNX model file (protobuf's own limit for one message) |
//! | [`MAX_ONNX_NODES`] | 65,536 | nodes of an ONNX graph before folding (a PyTorch export of the paper preset: about 1,000) |
//! | [`MAX_ONNX_TENSOR_ELEMENTS`] | 2^28 | elements of one ONNX initializer, constant or folded value (1 GiB of f32; the largest paper weight has 2.4 M) |
//! | `exec::graph::MAX_OPS`, `MAX_TENSORS` | 4,096 | ops and tensors of a graph (the bounds above keep the largest config near 500) |
//!
//! [`NetConfig::validate`](crate::graph::NetConfig::validate) checks the per-field bounds,
//! [`check_graph`] (called by [`crate::graph::build`]) the structural ones (kernel depth,
//! output channels, tensor bytes, MACs, op and tensor counts) and
//! [`Rig::validate`](crate::rig::Rig::validate) the rig's; [`Rig::check_for`](crate::rig::Rig::check_for)
//! matches a rig to a config.
//!
//! # Memory budget
//!
//! Before a command allocates anything that grows with its input (float weights, activations,
//! pooling tables, rendered frames, the arena), it estimates the peak with checked arithmetic
//! ([`Footprint`]) and compares it with a [`MemoryBudget`] (`--max-memory`, default half of
//! the physical RAM). An estimate above the budget, or one whose arithmetic overflows, is an
//! error naming the largest parts, before the first allocation. The estimates are upper bounds
//! within a small factor (activations count every tensor when a run keeps them all).

use crate::graph::{Graph, NetConfig, Op};
use crate::{Error, Result};

/// Most output channels of a convolution or linear layer (the core's limit).
pub const MAX_CHANNELS: usize = quadbev_core::exec::graph::MAX_CHANNELS;
/// Most `in / groups x kh x kw` of a convolution and `in` of a linear layer (the core's limit).
pub const MAX_KERNEL_DEPTH: usize = quadbev_core::kernels::conv::MAX_KERNEL_DEPTH;
/// Most cells per side of the BEV, map and occupancy grids (the core's resample row limit).
pub const MAX_GRID_SIDE: usize = quadbev_core::exec::graph::MAX_GRID_ROW;
/// Most cameras of a config or a rig.
pub const MAX_CAMERAS: usize = 16;
/// Largest network input side, pixels.
pub const MAX_IMAGE_SIDE: usize = 2048;
/// Largest sensor image side (and resized image side) of a rig, pixels.
pub const MAX_SENSOR_SIDE: u32 = 8192;
/// Most depth bins.
pub const MAX_DEPTH_BINS: usize = 512;
/// Most frames fused by a network (current + history).
pub const MAX_FRAMES_FUSED: usize = 16;
/// Most chained convolutions in an ELAN block.
pub const MAX_ELAN_DEPTH: usize = 16;
/// Most basic blocks per BEV encoder stage.
pub const MAX_BEV_BLOCKS: usize = 8;
/// Largest INT8 tensor in bytes (the blob's arena offsets and lengths are `u32`).
pub const MAX_TENSOR_BYTES: u64 = u32::MAX as u64;
/// Most multiply-accumulates of one frame.
pub const MAX_MACS_PER_FRAME: u64 = 2_500_000_000_000;
/// Most frames of a sequence or a calibration set asked for on the command line.
pub const MAX_SEQUENCE_FRAMES: usize = 10_000;
/// Most ops of a graph (the core's limit).
pub const MAX_OPS: usize = quadbev_core::exec::graph::MAX_OPS;
/// Most tensors of a graph (the core's limit).
pub const MAX_TENSORS: usize = quadbev_core::exec::graph::MAX_TENSORS;

/// Largest config or rig file, bytes (both are a few KB).
pub const MAX_TEXT_FILE_BYTES: u64 = 1 << 20;
/// Largest model blob file, bytes: a blob's total length is a `u32`.
pub const MAX_BLOB_FILE_BYTES: u64 = u32::MAX as u64;
/// Largest safetensors weights file, bytes.
pub const MAX_WEIGHTS_FILE_BYTES: u64 = 8 << 30;
/// Largest camera image file, bytes.
pub const MAX_IMAGE_FILE_BYTES: u64 = 256 << 20;
/// Largest ONNX model file, bytes.
pub const MAX_ONNX_FILE_BYTES: u64 = 2 << 30;
/// Most nodes of an ONNX graph.
pub const MAX_ONNX_NODES: usize = 65_536;
/// Most elements of one ONNX tensor: an initializer, a `Constant`, or a folded value.
pub const MAX_ONNX_TENSOR_ELEMENTS: usize = 1 << 28;

/// Reads a file of at most `max` bytes (the size is checked from the metadata first, and
/// the read stops at `max + 1` bytes, so a file that grows meanwhile is still refused).
pub fn read_bounded(path: &std::path::Path, max: u64) -> Result<Vec<u8>> {
    use std::io::Read as _;
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = f.metadata().map_err(|e| Error::io(path, e))?.len();
    let too_big = |n: u64| {
        Error::format(
            path.display().to_string(),
            format!(
                "{n} bytes or more, above the limit of {} for this kind of file",
                human(max)
            ),
        )
    };
    if len > max {
        return Err(too_big(len));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    f.take(max + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > max {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// [`read_bounded`] of a config or rig file ([`MAX_TEXT_FILE_BYTES`]) as text.
pub fn read_text_file(path: &std::path::Path) -> Result<String> {
    String::from_utf8(read_bounded(path, MAX_TEXT_FILE_BYTES)?)
        .map_err(|e| Error::format(path.display().to_string(), e))
}

/// Errors unless `min <= value <= max`, naming `field` and saying `why`.
pub fn check_range(field: &str, value: usize, min: usize, max: usize, why: &str) -> Result<()> {
    if value < min || value > max {
        return Err(Error::invalid(format!(
            "`{field}` = {value} is outside {min}..={max} ({why})"
        )));
    }
    Ok(())
}

/// Errors unless a sequence of `frames` frames (named `what`) is within
/// [`MAX_SEQUENCE_FRAMES`] (0 is left to the caller, which usually means one frame).
pub fn check_sequence_frames(what: &str, frames: usize) -> Result<()> {
    check_range(
        what,
        frames,
        0,
        MAX_SEQUENCE_FRAMES,
        "frames are rendered and held in memory; the synthetic scene grows with its length",
    )
}

fn mul(v: &[u64]) -> Option<u64> {
    v.iter().try_fold(1u64, |a, &b| a.checked_mul(b))
}

fn numel(shape: &[usize]) -> Option<u64> {
    shape
        .iter()
        .try_fold(1u64, |a, &d| a.checked_mul(u64::try_from(d).ok()?))
}

/// The structural limits of a built float graph: op and tensor counts, every convolution's
/// and linear layer's output channels and kernel depth, every tensor's INT8 bytes, and the
/// MACs of a frame (with every frustum point kept). [`crate::graph::build`] calls it.
pub fn check_graph(g: &Graph) -> Result<()> {
    let cfg = &g.config;
    if g.nodes.len() > MAX_OPS || g.tensors.len() > MAX_TENSORS {
        return Err(Error::invalid(format!(
            "the network has {} ops and {} tensors; the engine holds at most {MAX_OPS} and {MAX_TENSORS} (lower elan_depth or bev_blocks)",
            g.nodes.len(),
            g.tensors.len()
        )));
    }
    for t in &g.tensors {
        match numel(&t.shape) {
            Some(n) if n <= MAX_TENSOR_BYTES => {}
            n => {
                return Err(Error::invalid(format!(
                    "tensor `{}` {:?} has {} elements; an INT8 tensor is at most {MAX_TENSOR_BYTES} bytes (u32 arena offsets)",
                    t.name,
                    t.shape,
                    n.map_or_else(|| "more than 2^64".to_string(), |n| n.to_string())
                )))
            }
        }
    }
    for n in &g.nodes {
        let (out, depth) = match &n.op {
            Op::Conv2d(c) => (
                c.out_ch,
                (c.in_ch / c.groups.max(1)).saturating_mul(c.kernel[0] * c.kernel[1]),
            ),
            Op::ConvTranspose2d(c) => (c.out_ch, c.in_ch.saturating_mul(c.kernel[0] * c.kernel[1])),
            Op::Linear { in_f, out_f, .. } => (*out_f, *in_f),
            Op::Act(_)
            | Op::MaxPool { .. }
            | Op::AvgPool { .. }
            | Op::Add
            | Op::Concat
            | Op::Upsample { .. }
            | Op::GridSample { .. }
            | Op::Softmax
            | Op::Reshape
            | Op::BevPool => continue,
        };
        if out > MAX_CHANNELS {
            return Err(Error::invalid(format!(
                "`{}` has {out} output channels; the engine's limit is {MAX_CHANNELS}",
                n.name
            )));
        }
        if depth > MAX_KERNEL_DEPTH {
            return Err(Error::invalid(format!(
                "`{}` has a kernel depth (input channels x kernel taps) of {depth}; the engine's limit is {MAX_KERNEL_DEPTH} (the temporal concat is context_channels x frames wide)",
                n.name
            )));
        }
    }
    let points = frustum_points_bound(cfg).unwrap_or(u64::MAX);
    let macs = g
        .nodes
        .iter()
        .try_fold(0u64, |a, n| a.checked_add(g.node_macs(n, points)));
    match macs {
        Some(m) if m <= MAX_MACS_PER_FRAME => Ok(()),
        m => {
            Err(Error::invalid(format!(
            "the network `{}` needs {} GMAC a frame; the limit is {} GMAC (the paper preset: 260)",
            cfg.name,
            m.map_or_else(|| "more than 2^64".into(), |m| (m / 1_000_000_000).to_string()),
            MAX_MACS_PER_FRAME / 1_000_000_000
        )))
        }
    }
}

/// Frustum points of the BEV pool when every one is kept: cameras x depth bins x feature
/// pixels (the input at stride 16).
pub fn frustum_points_bound(cfg: &NetConfig) -> Option<u64> {
    mul(&[
        cfg.cameras as u64,
        cfg.depth.count() as u64,
        (cfg.image_h / 16) as u64,
        (cfg.image_w / 16) as u64,
    ])
}

/// The memory an operation may use: a number of bytes (`--max-memory`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryBudget {
    bytes: u64,
}

/// Budget when the physical memory cannot be read (not Linux): 4 GiB.
pub const FALLBACK_BUDGET: u64 = 4 << 30;

impl MemoryBudget {
    /// A budget of `bytes`.
    pub fn new(bytes: u64) -> Self {
        Self { bytes }
    }

    /// The default: half of the physical memory (`MemTotal` of `/proc/meminfo`), or
    /// [`FALLBACK_BUDGET`] where that cannot be read.
    pub fn host_default() -> Self {
        Self::new(physical_memory().map_or(FALLBACK_BUDGET, |m| m / 2))
    }

    /// Parses `--max-memory`: bytes, with an optional binary suffix `K`, `M`, `G`, `T` (`KiB`,
    /// `MB`, ... are accepted and also mean powers of 1024), or a percentage of the physical
    /// memory (`50%`).
    pub fn parse(s: &str) -> Result<Self> {
        let bad = || {
            Error::invalid(format!(
                "--max-memory `{s}`: give bytes with an optional K, M, G or T suffix (powers of 1024), or a percentage of RAM such as 50%"
            ))
        };
        let t = s.trim();
        if let Some(p) = t.strip_suffix('%') {
            let p: f64 = p.trim().parse().map_err(|_| bad())?;
            if !(p > 0.0 && p <= 100.0) {
                return Err(bad());
            }
            let ram = physical_memory().unwrap_or(2 * FALLBACK_BUDGET);
            return Ok(Self::new((ram as f64 * p / 100.0) as u64));
        }
        let upper = t.to_ascii_uppercase();
        let digits = upper.trim_end_matches(|c: char| c.is_ascii_alphabetic());
        let unit = upper[digits.len()..]
            .trim_end_matches("IB")
            .trim_end_matches('B');
        let shift = match unit {
            "" => 0,
            "K" => 10,
            "M" => 20,
            "G" => 30,
            "T" => 40,
            _ => return Err(bad()),
        };
        let n: u64 = digits.trim().parse().map_err(|_| bad())?;
        let bytes = n.checked_mul(1u64 << shift).ok_or_else(bad)?;
        if bytes == 0 {
            return Err(bad());
        }
        Ok(Self::new(bytes))
    }

    /// The budget in bytes.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Errors (naming `what` and the largest parts) unless `need` fits the budget.
    pub fn check(&self, what: &str, need: &Footprint) -> Result<()> {
        match need.total() {
            Some(t) if t <= self.bytes => Ok(()),
            Some(t) => Err(Error::invalid(format!(
                "{what} needs an estimated {} ({}), above the memory budget of {} (--max-memory; the default is half of the RAM)",
                human(t),
                need.breakdown(),
                human(self.bytes)
            ))),
            None => Err(Error::invalid(format!(
                "{what}: the size of {} overflows 64-bit arithmetic",
                need.overflowing().unwrap_or("the work")
            ))),
        }
    }
}

/// Physical memory in bytes (`MemTotal` of `/proc/meminfo`).
pub fn physical_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// Bytes as `12.3 GiB`.
pub fn human(b: u64) -> String {
    const UNITS: [&str; 5] = ["bytes", "KiB", "MiB", "GiB", "TiB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{b} bytes")
    } else {
        format!("{v:.1} {}", UNITS[u])
    }
}

/// An estimate of the peak heap of some work, part by part, computed with checked arithmetic
/// (a part whose size overflows is `None`, and so is the total).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Footprint {
    parts: Vec<(String, Option<u64>)>,
}

impl Footprint {
    /// No parts.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a part.
    pub fn add(mut self, what: &str, bytes: Option<u64>) -> Self {
        self.parts.push((what.to_string(), bytes));
        self
    }

    /// Adds every part of `other`.
    pub fn with(mut self, other: Footprint) -> Self {
        self.parts.extend(other.parts);
        self
    }

    /// The sum of the parts (`None` if any overflows).
    pub fn total(&self) -> Option<u64> {
        self.parts
            .iter()
            .try_fold(0u64, |a, (_, b)| a.checked_add((*b)?))
    }

    /// The parts.
    pub fn parts(&self) -> &[(String, Option<u64>)] {
        &self.parts
    }

    fn overflowing(&self) -> Option<&str> {
        self.parts
            .iter()
            .find(|(_, b)| b.is_none())
            .map(|(w, _)| w.as_str())
    }

    /// The three largest parts, e.g. `float weights 1.2 GiB, activations 300.0 MiB`.
    fn breakdown(&self) -> String {
        let mut v: Vec<(&str, u64)> = self
            .parts
            .iter()
            .filter_map(|(w, b)| Some((w.as_str(), (*b)?)))
            .filter(|(_, b)| *b > 0)
            .collect();
        v.sort_by_key(|p| std::cmp::Reverse(p.1));
        v.iter()
            .take(3)
            .map(|(w, b)| format!("{w} {}", human(*b)))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The BEV-pool tables of `cfg` (build and the core layout): 48 bytes a frustum point and
    /// 32 a BEV cell, every point counted.
    pub fn pool_tables(cfg: &NetConfig) -> Self {
        let points = frustum_points_bound(cfg).and_then(|p| p.checked_mul(48));
        let cells = mul(&[cfg.bev.nx() as u64, cfg.bev.ny() as u64, 32]);
        Self::new().add(
            "BEV-pool tables",
            points.and_then(|p| p.checked_add(cells?)),
        )
    }

    /// The float network of `g`: f32 weights (twice when read from a file: the file's bytes
    /// and the tensors), the pooling tables, the resampling constants, the activations (every
    /// tensor when `keep_all`, as calibration and per-tensor validation keep them; else the
    /// executor's peak) and the convolutions' largest im2col and packing buffers (per worker
    /// thread when a batch of camera images runs in parallel).
    pub fn float_network(g: &Graph, keep_all: bool, weights_file: bool) -> Self {
        let params = g.params_total();
        let weights = params
            .checked_mul(4)
            .and_then(|w| w.checked_mul(if weights_file { 2 } else { 1 }));
        let constants = g.constants.iter().try_fold(0u64, |a, c| {
            a.checked_add(numel(&g.tensors[c.tensor].shape)?.checked_mul(8)?)
        });
        let activations = if keep_all {
            g.tensors
                .iter()
                .try_fold(0u64, |a, t| a.checked_add(numel(&t.shape)?))
        } else {
            Some(g.peak_live_elements() as u64)
        }
        .and_then(|n| n.checked_mul(4));
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get().min(8)) as u64;
        let scratch = g.nodes.iter().try_fold(0u64, |a, n| {
            let plane = |t: usize| -> Option<u64> {
                let s = &g.tensors[t].shape;
                u64::try_from(s.get(2)? * s.get(3)?).ok()
            };
            let taps = |c: &crate::graph::Conv| (c.kernel[0] * c.kernel[1]) as u64;
            let b = match &n.op {
                // im2col and packed panels: 2 x (in / groups x taps) x output pixels.
                Op::Conv2d(c) => mul(&[
                    2,
                    (c.in_ch / c.groups.max(1)) as u64,
                    taps(c),
                    plane(n.output)?,
                    4,
                ])?,
                // Columns (out / groups x taps) x input pixels, and the transposed weights.
                Op::ConvTranspose2d(c) => mul(&[
                    (c.out_ch / c.groups.max(1)) as u64,
                    taps(c),
                    plane(*n.inputs.first()?)?.checked_add(c.in_ch as u64)?,
                    4,
                ])?,
                _ => 0,
            };
            // Several images run one per worker, each with its own buffers; one image
            // shares one set of buffers between the threads.
            let images = g.tensors[n.output].shape.first().copied().unwrap_or(1) as u64;
            Some(a.max(b.checked_mul(threads.min(images.max(1)))?))
        });
        Self::new()
            .add("float weights", weights)
            .add("float activations", activations)
            .add("conv scratch", scratch)
            .add("grid constants", constants)
            .with(Self::pool_tables(&g.config))
    }

    /// The INT8 model built from `g`: int8 weights and i32 biases in the quantized graph, the
    /// blob and its checked copy (each with the core's pooling tables).
    pub fn int8_model(g: &Graph) -> Self {
        let params = g.params_total();
        let tables = frustum_points_bound(&g.config).and_then(|p| p.checked_mul(12));
        let model = params
            .checked_add(tables.unwrap_or(u64::MAX))
            .and_then(|b| b.checked_mul(4));
        Self::new().add("INT8 model and blob", model)
    }

    /// The arena of a run of `g`'s INT8 model before its plan is known: at most every
    /// tensor's bytes (the keep-all plan).
    pub fn int8_arena(g: &Graph) -> Self {
        let arena = g
            .tensors
            .iter()
            .try_fold(0u64, |a, t| a.checked_add(numel(&t.shape)?));
        Self::new().add("INT8 arena", arena)
    }

    /// `frames` frames of `cfg`'s input held in memory (normalized f32, NCHW and NHWC pixels,
    /// 6 bytes a value), plus one frame's rendering (camera images and ground truth) or, with
    /// `sensor` set, two decoded camera images of that size.
    pub fn frames(cfg: &NetConfig, frames: u64, sensor: Option<(u32, u32)>) -> Self {
        let values = mul(&[
            cfg.cameras as u64,
            3,
            cfg.image_h as u64,
            cfg.image_w as u64,
        ]);
        let held = values.and_then(|v| mul(&[v, 6, frames]));
        // Rendering: RGB images of every camera and the ground truth rasters (map 6 x 200 x 200,
        // occupancy 16 x 200 x 200, a byte and an f32 copy each).
        let transient = match sensor {
            None => values.and_then(|v| v.checked_add(22 * 200 * 200 * 5)),
            Some((w, h)) => mul(&[w as u64, h as u64, 3, 2]),
        };
        Self::new().add("frames", held).add("rendering", transient)
    }

    /// The host simulation of a loaded blob of `blob_len` bytes: the file and its aligned copy,
    /// the arena (`arena` bytes aligned to `align`) and the conv scratch.
    pub fn engine_run(blob_len: u64, arena: u64, align: u64, scratch_i16: u64) -> Self {
        Self::new()
            .add("model blob", blob_len.checked_mul(2))
            .add("arena", arena.checked_add(align))
            .add("conv scratch", scratch_i16.checked_mul(2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn budget_parses_units_and_refuses_nonsense() {
        assert_eq!(MemoryBudget::parse("1000").unwrap().bytes(), 1000);
        assert_eq!(MemoryBudget::parse("64K").unwrap().bytes(), 64 << 10);
        assert_eq!(MemoryBudget::parse("512MiB").unwrap().bytes(), 512 << 20);
        assert_eq!(MemoryBudget::parse("8g").unwrap().bytes(), 8 << 30);
        assert!(MemoryBudget::parse("50%").unwrap().bytes() > 0);
        for bad in ["", "0", "-1", "1X", "99999999999T", "150%", "lots"] {
            let e = MemoryBudget::parse(bad).unwrap_err().to_string();
            assert!(e.contains("--max-memory"), "{bad}: {e}");
        }
    }

    #[test]
    fn footprint_totals_are_checked() {
        let f = Footprint::new().add("a", Some(u64::MAX)).add("b", Some(1));
        assert_eq!(f.total(), None);
        let e = MemoryBudget::new(10)
            .check("thing", &f)
            .unwrap_err()
            .to_string();
        assert!(e.contains("overflows"), "{e}");
        let f = Footprint::new()
            .add("weights", Some(3 << 30))
            .add("x", Some(5));
        let e = MemoryBudget::new(1 << 30)
            .check("quantize", &f)
            .unwrap_err();
        let e = e.to_string();
        assert!(
            e.contains("quantize") && e.contains("weights 3.0 GiB") && e.contains("1.0 GiB"),
            "{e}"
        );
        MemoryBudget::new(4 << 30).check("quantize", &f).unwrap();
    }

    #[test]
    fn presets_are_within_the_structural_limits_and_fit_a_default_budget() {
        for cfg in [NetConfig::tiny(), NetConfig::paper()] {
            let g = crate::graph::build(&cfg).unwrap();
            check_graph(&g).unwrap();
            let f = Footprint::float_network(&g, true, false)
                .with(Footprint::int8_model(&g))
                .with(Footprint::int8_arena(&g));
            // Paper with every activation kept (calibration): a few GB, not more.
            let t = f.total().unwrap();
            assert!(t < 8 << 30, "{}: {}", cfg.name, human(t));
        }
        let g = crate::graph::build(&NetConfig::tiny()).unwrap();
        let t = Footprint::float_network(&g, true, false).total().unwrap();
        assert!(t > 4 * g.params_total(), "weights are counted");
    }
}
