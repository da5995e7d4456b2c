//! The INT8 graph as the executor sees it: tensors and ops in schedule order, borrowed
//! zero-copy from the blob's section payloads and validated completely by [`Model::parse`]
//! before anything runs (release builds too).
//!
//! # Tensors section payload (little endian)
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | tensor_count, u32 |
//! | 4 | 40 * tensor_count | one record per tensor |
//!
//! Tensor record (40 bytes):
//!
//! | offset | size | field | rule on load |
//! |---|---|---|---|
//! | 0  | 4 | n, u32 | non-zero |
//! | 4  | 4 | h, u32 | non-zero |
//! | 8  | 4 | w, u32 | non-zero |
//! | 12 | 4 | c, u32 (channels, innermost) | non-zero |
//! | 16 | 1 | element type: 0 = i8, 1 = u8, 2 = i32 | known |
//! | 17 | 1 | flags: bit 0 persistent | other bits zero |
//! | 18 | 2 | reserved | zero |
//! | 20 | 4 | scale, f32 bits (for the decoders and the float comparison) | finite, > 0 |
//! | 24 | 4 | zero point, i32 | in `[-128, 127]` (`0` for i32) |
//! | 28 | 4 | arena offset in bytes, u32 | multiple of the element size |
//! | 32 | 4 | length in bytes, u32 | `= n * h * w * c * size`, `offset + len <= arena_bytes` |
//! | 36 | 4 | reserved | zero |
//!
//! # Graph section payload (little endian)
//!
//! | offset | size | field | rule on load |
//! |---|---|---|---|
//! | 0  | 4 | magic `b"QGRF"` | |
//! | 4  | 4 | version, u32 = [`GRAPH_VERSION`] | |
//! | 8  | 4 | tensor_count, u32 | `=` the Tensors section's, `<= MAX_TENSORS` |
//! | 12 | 4 | op_count, u32 | `<= MAX_OPS` |
//! | 16 | 4 | input_count, u32 | `<= MAX_IO` |
//! | 20 | 4 | output_count, u32 | `<= MAX_IO` |
//! | 24 | 4 | carry_count, u32 | `<= MAX_IO` |
//! | 28 | 4 | arena_bytes, u32 | every tensor inside |
//! | 32 | 4 | arena_align, u32 | power of two in `[1, 64]` |
//! | 36 | 4 | conv_band_rows, u32 | `>= 1` |
//! | 40 | 4 | flags: bit 0 rounding (0 double, 1 single) | other bits zero |
//! | 44 | 4 | reserved | zero |
//! | 48 | 4 * input_count | graph input tensor indices, u32 | in range, distinct, not persistent |
//! | then | 4 * output_count | head output tensor indices, u32 | in range, written by an op |
//! | then | 8 * carry_count | carries `(dst u32, src u32)` | see below |
//! | then | 104 * op_count | op records in schedule order | see below |
//!
//! The payload length must be exactly the sum. A *carry* runs after the last op of every
//! frame, in listed order: it copies tensor `src` (written by a shared op this frame, or
//! another persistent tensor) into the persistent tensor `dst` (same shape, type, scale and
//! zero point). That is how the temporal history advances (`prev.3 <- prev.2`,
//! `prev.2 <- prev.1`, `prev.1 <- bev_curr`).
//!
//! Op record (104 bytes):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0  | 1 | kind ([`OpKind`]) |
//! | 1  | 1 | head ([`Head`]: 0 shared, 1 det, 2 map, 3 lane, 4 occ) |
//! | 2  | 1 | input count, `1..=MAX_OP_INPUTS` |
//! | 3  | 1 | reserved, zero |
//! | 4  | 4 | output tensor index, u32 |
//! | 8  | 16 | input tensor indices, 4 x u32 (unused ones `0xFFFF_FFFF`) |
//! | 24 | 48 | parameters, 12 x i32 (per kind, below; unused ones zero) |
//! | 72 | 8 | weights `(offset, len)`, u32 x 2, in elements of the Weights section (i8) |
//! | 80 | 8 | bias `(offset, len)`, in elements of the Biases section (i32); len 0 = none |
//! | 88 | 8 | quant `(offset, len)`, in elements of the QuantParams section (i32) |
//! | 96 | 8 | aux `(offset, len)`: Luts bytes (LUT) or Resample elements (i32 grid) |
//!
//! Every reference not used by a kind must be `(0, 0)`. Clamps are stored in one i32 as
//! `min` in bits 0-7 and `max` in bits 8-15 (both i8). Zero points are the tensors'.
//!
//! | kind | inputs | params | refs |
//! |---|---|---|---|
//! | 1 Conv2d | x | kh, kw, sh, sw, dh, dw, pad t, b, l, r, groups, clamp | weights OHWI, bias (opt), quant `(m, shift) x out_c` |
//! | 2 TransposeConv2d | x | kh, kw, sh, sw, 0, 0, pad t, b, l, r, 0, clamp | as Conv2d |
//! | 3 Add | a, b | left_shift, ..., p11 clamp | quant `(m1, s1, m2, s2, mo, so)` |
//! | 4 Lut | x | - | aux: 256 Luts bytes |
//! | 5 MaxPool, 6 AvgPool | x | kh, kw, sh, sw, pad t, b, l, r, ..., p11 clamp | - |
//! | 7 Concat (channels) | 1-4 | - | quant `(identity, input zp, m, shift) x inputs` |
//! | 8 Upsample | x | factor h, factor w, mode (0 nearest, 1 bilinear), align_corners | - |
//! | 9 Resample | x [, grid i32 tensor `n x oh x ow x 2`] | align_corners | quant `(m, shift)`; aux: grid in the Resample section when no grid input |
//! | 10 Softmax (channels) | x | beta multiplier, left shift, diff_min | - |
//! | 11 Argmax (channels) | x | classes `k` (0 = all `c`; `k` divides `c`, `<= 256`) | - (output u8 `n x h x w x c/k`: one class index per group of `k` channels, e.g. 16 heights x 18 classes) |
//! | 12 BevPool | depth `N x H x W x D` (softmax), feat `N x H x W x C` | kept points, intervals | quant `(m, shift)`; aux: tables in the BevPoolTables section (bytes) |
//!
//! BevPool tables at `aux` (a 4-aligned byte range of the BevPoolTables section, exactly
//! `6 * kept + 8 * intervals` bytes): `ranks_depth` u32 x kept, interval starts u32 x
//! intervals, `ranks_feat` u16 x kept, lengths u16 x intervals, cells u16 x intervals (the
//! layout of `quadbev_host::bev::CoreTables::to_le_bytes`), validated at load by
//! [`PoolTablesRef::validate`] against `N, D, H, W` and the output grid `ny x nx = h x w`
//! (little-endian targets only: the arrays are borrowed in place). The output is
//! `1 x ny x nx x C`.
//!
//! # Load rules ([`Model::parse`])
//!
//! Every field above, and: each op's shapes are what its kernel's own parameter checks accept
//! (the kernels' `output_shape`/`geometry`/`check` functions are called); weights are in
//! `[-127, 127]`, biases within the conv bound, every multiplier passes
//! [`QuantizedMultiplier::from_parts`]; element types fit the op; an op's inputs were written
//! by an earlier op, are graph inputs or persistent; a head op reads only shared tensors or
//! its own head's; no op writes a graph input or a persistent tensor; an op's output shares no
//! byte with its inputs; and no op overwrites a tensor that is still to be read (by a later op,
//! a carry, or the caller as a head output) — so any memory plan that passes load is correct
//! for this schedule, whatever planner made it.

use crate::bev::{BevPoolParams, PoolShape, PoolTablesRef, ValidPoolTables};
use crate::error::{checked_product, Error, Result};
use crate::fixed_point::{QuantizedMultiplier, Rounding};
use crate::kernels::add::AddParams;
use crate::kernels::axis::AxisLayout;
use crate::kernels::concat::ConcatRequant;
use crate::kernels::conv::{check_bias, check_weights, Conv2dParams, Padding, MAX_KERNEL_DEPTH};
use crate::kernels::pool::PoolParams;
use crate::kernels::resample::ResampleParams;
use crate::kernels::softmax::{SoftmaxParams, MAX_AXIS, OUTPUT_ZERO_POINT};
use crate::kernels::transpose_conv::TransposeConv2dParams;
use crate::kernels::upsample::upsample_shape;
use crate::kernels::{Clamp, Nhwc, Requant};
use crate::model::format::read_u32;
use crate::model::SectionKind;

/// Magic of the Graph payload.
pub const GRAPH_MAGIC: [u8; 4] = *b"QGRF";
/// Version of the Graph payload this reader reads.
pub const GRAPH_VERSION: u32 = 1;
/// Bytes of the Graph payload header.
pub const GRAPH_HEADER_LEN: usize = 48;
/// Bytes of one tensor record.
pub const TENSOR_RECORD_LEN: usize = 40;
/// Bytes of one op record.
pub const OP_RECORD_LEN: usize = 104;
/// Most tensors in a graph.
pub const MAX_TENSORS: usize = 4096;
/// Most ops in a graph.
pub const MAX_OPS: usize = 4096;
/// Most graph inputs, head outputs or carries.
pub const MAX_IO: usize = 64;
/// Most inputs of one op (the temporal concatenation: current + 3 previous frames).
pub const MAX_OP_INPUTS: usize = 4;
/// Most output channels of a convolution: its multipliers are decoded into a stack array of
/// this many [`QuantizedMultiplier`]s (8 KiB; the paper backbone has 1,024 channels) for each call.
pub const MAX_CHANNELS: usize = 1024;
/// An unused input slot.
pub const NO_TENSOR: u32 = u32::MAX;

const FLAG_PERSISTENT: u8 = 1;
const FLAG_SINGLE_ROUNDING: u32 = 1;

/// Element type of a tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Elem {
    /// Quantized activations.
    I8 = 0,
    /// Class indices (argmax).
    U8 = 1,
    /// Raw 32-bit values (I16F16 sampling grids).
    I32 = 2,
}

impl Elem {
    fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            0 => Elem::I8,
            1 => Elem::U8,
            2 => Elem::I32,
            _ => return None,
        })
    }

    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            Elem::I8 | Elem::U8 => 1,
            Elem::I32 => 4,
        }
    }
}

/// Which part of the network an op belongs to (the head mask's unit).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Head {
    /// The shared feature extractor (always runs).
    Shared = 0,
    /// 3D detection.
    Det = 1,
    /// Map segmentation.
    Map = 2,
    /// Lane detection.
    Lane = 3,
    /// Occupancy.
    Occ = 4,
}

impl Head {
    /// The head with value `v`.
    pub fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            0 => Head::Shared,
            1 => Head::Det,
            2 => Head::Map,
            3 => Head::Lane,
            4 => Head::Occ,
            _ => return None,
        })
    }
}

/// Op kinds (the record's `kind` byte).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum OpKind {
    /// 2D convolution (also fully connected as 1x1 over `n = rows`).
    Conv2d = 1,
    /// Transposed 2D convolution.
    TransposeConv2d = 2,
    /// Elementwise add.
    Add = 3,
    /// 256-entry table.
    Lut = 4,
    /// Max pooling.
    MaxPool = 5,
    /// Average pooling.
    AvgPool = 6,
    /// Channel concatenation.
    Concat = 7,
    /// Integer-factor upsampling.
    Upsample = 8,
    /// Bilinear resampling over a grid.
    Resample = 9,
    /// Softmax over channels.
    Softmax = 10,
    /// Argmax over channels to u8.
    Argmax = 11,
    /// BEVPoolV2 over precomputed tables.
    BevPool = 12,
}

impl OpKind {
    /// The kind with value `v`.
    pub fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            1 => OpKind::Conv2d,
            2 => OpKind::TransposeConv2d,
            3 => OpKind::Add,
            4 => OpKind::Lut,
            5 => OpKind::MaxPool,
            6 => OpKind::AvgPool,
            7 => OpKind::Concat,
            8 => OpKind::Upsample,
            9 => OpKind::Resample,
            10 => OpKind::Softmax,
            11 => OpKind::Argmax,
            12 => OpKind::BevPool,
            _ => return None,
        })
    }
}

/// A decoded tensor record.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TensorDesc {
    /// Shape (NHWC).
    pub shape: Nhwc,
    /// Element type.
    pub elem: Elem,
    /// Kept across frames (temporal history).
    pub persistent: bool,
    /// Real value of one quantization step.
    pub scale: f32,
    /// Quantized value of real 0.
    pub zero_point: i32,
    /// Byte offset in the arena.
    pub offset: usize,
    /// Bytes.
    pub len: usize,
}

impl TensorDesc {
    /// The arena byte range.
    pub fn range(&self) -> core::ops::Range<usize> {
        // offset + len <= arena_bytes was checked on load (or is checked by the caller of get).
        self.offset..self.offset.saturating_add(self.len)
    }
}

/// An `(offset, len)` reference into a data section, in that section's elements.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DataRef {
    /// First element.
    pub offset: usize,
    /// Elements.
    pub len: usize,
}

impl DataRef {
    /// The elements of `data` this reference names, `None` when out of bounds.
    pub fn get<'d, T>(&self, data: &'d [T]) -> Option<&'d [T]> {
        data.get(self.offset..self.offset.checked_add(self.len)?)
    }
}

/// A decoded op record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct OpRecord {
    /// Kind.
    pub kind: OpKind,
    /// Head.
    pub head: Head,
    /// Inputs used.
    pub n_inputs: usize,
    /// Input tensor indices (the first `n_inputs`).
    pub inputs: [usize; MAX_OP_INPUTS],
    /// Output tensor index.
    pub output: usize,
    /// Kind-specific parameters.
    pub params: [i32; 12],
    /// Weights reference (Weights, i8).
    pub weights: DataRef,
    /// Bias reference (Biases, i32).
    pub bias: DataRef,
    /// Quantization reference (QuantParams, i32).
    pub quant: DataRef,
    /// Auxiliary reference (Luts bytes or Resample i32).
    pub aux: DataRef,
}

impl OpRecord {
    /// The used input indices.
    pub fn input_list(&self) -> &[usize] {
        &self.inputs[..self.n_inputs.min(MAX_OP_INPUTS)]
    }
}

/// The section payloads a [`Model`] borrows. Biases are `&[i32]` (the kernels read them in
/// place: on the blob path they are the Biases section cast without a copy); QuantParams and
/// Resample are little-endian i32 bytes read element by element (no alignment needed).
#[derive(Debug, Clone, Copy)]
pub struct Sections<'a> {
    /// Graph payload.
    pub graph: &'a [u8],
    /// Tensors payload.
    pub tensors: &'a [u8],
    /// Weights (OHWI int8).
    pub weights: &'a [i8],
    /// Biases.
    pub biases: &'a [i32],
    /// QuantParams payload (i32 little endian).
    pub quant: &'a [u8],
    /// Luts payload (256-byte tables).
    pub luts: &'a [i8],
    /// Resample payload (i32 little endian: I16F16 grid pairs).
    pub resample: &'a [u8],
    /// BevPoolTables payload (bytes; each op's tables 4-aligned in memory).
    pub bev_tables: &'a [u8],
}

/// A validated INT8 model: zero-copy over its sections.
#[derive(Debug, Clone, Copy)]
pub struct Model<'a> {
    s: Sections<'a>,
    tensor_count: usize,
    op_count: usize,
    input_count: usize,
    output_count: usize,
    carry_count: usize,
    arena_bytes: usize,
    arena_align: usize,
    band_rows: usize,
    rounding: Rounding,
    scratch_i16: usize,
}

fn gerr(what: &'static str) -> Error {
    Error::BlobSection {
        kind: SectionKind::Graph as u32,
        what,
    }
}

fn terr(what: &'static str) -> Error {
    Error::BlobSection {
        kind: SectionKind::Tensors as u32,
        what,
    }
}

fn us(v: u32) -> Result<usize> {
    usize::try_from(v).map_err(|_| Error::SizeOverflow("u32 field"))
}

fn rd(bytes: &[u8], at: usize, what: &'static str) -> Result<u32> {
    read_u32(bytes, at).ok_or(gerr(what))
}

/// Reads i32 element `i` of a little-endian i32 payload.
pub(crate) fn le_i32(bytes: &[u8], i: usize) -> Option<i32> {
    let at = i.checked_mul(4)?;
    read_u32(bytes, at).map(|v| v as i32)
}

/// Decodes a stored clamp (`min` bits 0-7, `max` bits 8-15, other bits zero).
pub fn decode_clamp(v: i32) -> Result<Clamp> {
    if (v as u32) >> 16 != 0 {
        return Err(gerr("clamp high bits set"));
    }
    let c = Clamp {
        min: (v & 0xFF) as u8 as i8,
        max: ((v >> 8) & 0xFF) as u8 as i8,
    };
    c.check()?;
    Ok(c)
}

/// Encodes a clamp for an op record.
pub const fn encode_clamp(c: Clamp) -> i32 {
    (c.min as u8 as i32) | ((c.max as u8 as i32) << 8)
}

fn nonneg(v: i32, what: &'static str) -> Result<usize> {
    usize::try_from(v).map_err(|_| gerr(what))
}

impl<'a> Model<'a> {
    /// Parses and validates a model from its section payloads (see the module doc for every
    /// rule). Nothing is copied; after `Ok` the executor may rely on every rule.
    pub fn parse(s: Sections<'a>) -> Result<Self> {
        let g = s.graph;
        if g.get(..4) != Some(&GRAPH_MAGIC[..]) {
            return Err(gerr("bad graph magic"));
        }
        if rd(g, 4, "header")? != GRAPH_VERSION {
            return Err(gerr("unsupported graph version"));
        }
        let tensor_count = us(rd(g, 8, "header")?)?;
        let op_count = us(rd(g, 12, "header")?)?;
        let input_count = us(rd(g, 16, "header")?)?;
        let output_count = us(rd(g, 20, "header")?)?;
        let carry_count = us(rd(g, 24, "header")?)?;
        let arena_bytes = us(rd(g, 28, "header")?)?;
        let arena_align = us(rd(g, 32, "header")?)?;
        let band_rows = us(rd(g, 36, "header")?)?;
        let flags = rd(g, 40, "header")?;
        if rd(g, 44, "header")? != 0 {
            return Err(gerr("reserved header field not zero"));
        }
        if tensor_count > MAX_TENSORS || op_count > MAX_OPS {
            return Err(gerr("too many tensors or ops"));
        }
        if input_count > MAX_IO || output_count > MAX_IO || carry_count > MAX_IO {
            return Err(gerr("too many inputs, outputs or carries"));
        }
        if !arena_align.is_power_of_two() || arena_align > 64 {
            return Err(gerr("arena alignment not a power of two in [1, 64]"));
        }
        if band_rows == 0 {
            return Err(gerr("conv band rows is zero"));
        }
        if flags & !FLAG_SINGLE_ROUNDING != 0 {
            return Err(gerr("unknown graph flag bits"));
        }
        let rounding = if flags & FLAG_SINGLE_ROUNDING != 0 {
            Rounding::Single
        } else {
            Rounding::Double
        };
        // Counts are bounded above, so these products cannot overflow.
        let expected = GRAPH_HEADER_LEN
            + 4 * input_count
            + 4 * output_count
            + 8 * carry_count
            + OP_RECORD_LEN * op_count;
        if g.len() != expected {
            return Err(gerr("graph length does not match its counts"));
        }
        let t = s.tensors;
        let tc = us(read_u32(t, 0).ok_or(terr("shorter than its count"))?)?;
        if tc != tensor_count {
            return Err(terr("tensor count differs from the graph's"));
        }
        if t.len() != 4 + TENSOR_RECORD_LEN * tensor_count {
            return Err(terr("length does not match the count"));
        }
        let mut m = Self {
            s,
            tensor_count,
            op_count,
            input_count,
            output_count,
            carry_count,
            arena_bytes,
            arena_align,
            band_rows,
            rounding,
            scratch_i16: 0,
        };
        m.validate()?;
        Ok(m)
    }

    fn validate(&mut self) -> Result<()> {
        for i in 0..self.tensor_count {
            self.tensor_checked(i)?;
        }
        // Graph inputs: in range, distinct, not persistent.
        for k in 0..self.input_count {
            let i = self.input(k)?;
            if self.tensor(i)?.persistent {
                return Err(gerr("graph input is persistent"));
            }
            for j in 0..k {
                if self.input(j)? == i {
                    return Err(gerr("graph input listed twice"));
                }
            }
        }
        let mut scratch = 0usize;
        for s in 0..self.op_count {
            let op = self.op(s)?;
            scratch = scratch.max(self.check_op(s, &op)?);
        }
        self.scratch_i16 = scratch;
        for k in 0..self.output_count {
            let o = self.output(k)?;
            if self.producer(o)?.is_none() {
                return Err(gerr("head output not written by any op"));
            }
            self.check_survives(o, self.op_count)?;
        }
        for k in 0..self.carry_count {
            let (dst, src) = self.carry(k)?;
            let (d, t) = (self.tensor(dst)?, self.tensor(src)?);
            if !d.persistent || dst == src {
                return Err(gerr(
                    "carry destination not persistent, or equal to its source",
                ));
            }
            if d.shape != t.shape || d.elem != t.elem || d.zero_point != t.zero_point {
                return Err(gerr("carry source and destination differ in shape or type"));
            }
            if d.scale.to_bits() != t.scale.to_bits() {
                return Err(gerr("carry source and destination differ in scale"));
            }
            match self.producer(src)? {
                Some(p) if self.op(p)?.head != Head::Shared => {
                    return Err(gerr("carry source written by a head op"))
                }
                None if !t.persistent => {
                    return Err(gerr("carry source neither written by an op nor persistent"))
                }
                _ => {}
            }
            if !t.persistent {
                self.check_survives(src, self.op_count)?;
            }
        }
        // Persistent tensors share no byte with each other (ops were checked not to write them).
        for a in 0..self.tensor_count {
            let ta = self.tensor(a)?;
            if !ta.persistent {
                continue;
            }
            for b in 0..self.tensor_count {
                let tb = self.tensor(b)?;
                if b != a && overlaps(&ta, &tb) && (tb.persistent || self.is_input(b)?) {
                    return Err(gerr(
                        "persistent tensor overlaps another persistent or input",
                    ));
                }
            }
        }
        Ok(())
    }

    /// Tensor `i`, decoded and checked.
    fn tensor_checked(&self, i: usize) -> Result<TensorDesc> {
        let at = 4 + i * TENSOR_RECORD_LEN;
        let r = self
            .s
            .tensors
            .get(at..at + TENSOR_RECORD_LEN)
            .ok_or(terr("record out of range"))?;
        let w = |k: usize| read_u32(r, k).ok_or(terr("record"));
        let shape = Nhwc::new(us(w(0)?)?, us(w(4)?)?, us(w(8)?)?, us(w(12)?)?);
        shape.check_nonzero("tensor shape")?;
        let elem = Elem::from_u8(r[16]).ok_or(terr("unknown element type"))?;
        if r[17] & !FLAG_PERSISTENT != 0 || r[18] != 0 || r[19] != 0 || w(36)? != 0 {
            return Err(terr("unknown flag or reserved bits"));
        }
        let scale = f32::from_bits(w(20)?);
        if !(scale.is_finite() && scale > 0.0) {
            return Err(terr("scale not finite and > 0"));
        }
        let zero_point = w(24)? as i32;
        let zp_ok = match elem {
            Elem::I8 => (-128..=127).contains(&zero_point),
            Elem::U8 | Elem::I32 => zero_point == 0,
        };
        if !zp_ok {
            return Err(terr("zero point out of range for the element type"));
        }
        let offset = us(w(28)?)?;
        let len = us(w(32)?)?;
        let want = checked_product(
            &[shape.n, shape.h, shape.w, shape.c, elem.size()],
            "tensor bytes",
        )?;
        if len != want {
            return Err(terr("length differs from the shape's"));
        }
        if !offset.is_multiple_of(elem.size()) {
            return Err(terr("offset not aligned to the element size"));
        }
        let end = offset
            .checked_add(len)
            .ok_or(Error::SizeOverflow("tensor end"))?;
        if end > self.arena_bytes {
            return Err(terr("tensor outside the arena"));
        }
        Ok(TensorDesc {
            shape,
            elem,
            persistent: r[17] & FLAG_PERSISTENT != 0,
            scale,
            zero_point,
            offset,
            len,
        })
    }

    /// Tensor `i` (valid after load; an index out of range is an error, never a panic).
    pub fn tensor(&self, i: usize) -> Result<TensorDesc> {
        if i >= self.tensor_count {
            return Err(gerr("tensor index out of range"));
        }
        self.tensor_checked(i)
    }

    fn list_index(&self, base: usize, k: usize, count: usize) -> Result<usize> {
        if k >= count {
            return Err(gerr("list index out of range"));
        }
        let i = us(rd(self.s.graph, base + 4 * k, "list")?)?;
        if i >= self.tensor_count {
            return Err(gerr("tensor index out of range"));
        }
        Ok(i)
    }

    fn outputs_base(&self) -> usize {
        GRAPH_HEADER_LEN + 4 * self.input_count
    }

    fn carries_base(&self) -> usize {
        self.outputs_base() + 4 * self.output_count
    }

    fn ops_base(&self) -> usize {
        self.carries_base() + 8 * self.carry_count
    }

    /// Tensor index of graph input `k`.
    pub fn input(&self, k: usize) -> Result<usize> {
        self.list_index(GRAPH_HEADER_LEN, k, self.input_count)
    }

    /// Tensor index of head output `k`.
    pub fn output(&self, k: usize) -> Result<usize> {
        self.list_index(self.outputs_base(), k, self.output_count)
    }

    /// Carry `k` as `(dst, src)`.
    pub fn carry(&self, k: usize) -> Result<(usize, usize)> {
        if k >= self.carry_count {
            return Err(gerr("carry index out of range"));
        }
        let base = self.carries_base() + 8 * k;
        let d = us(rd(self.s.graph, base, "carry")?)?;
        let s = us(rd(self.s.graph, base + 4, "carry")?)?;
        if d >= self.tensor_count || s >= self.tensor_count {
            return Err(gerr("carry tensor index out of range"));
        }
        Ok((d, s))
    }

    fn is_input(&self, t: usize) -> Result<bool> {
        for k in 0..self.input_count {
            if self.input(k)? == t {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// The step of the op that writes tensor `t`, if any.
    pub fn producer(&self, t: usize) -> Result<Option<usize>> {
        for s in 0..self.op_count {
            if self.op(s)?.output == t {
                return Ok(Some(s));
            }
        }
        Ok(None)
    }

    /// Op `s` of the schedule, decoded (indices range-checked; parameters are checked at load).
    pub fn op(&self, s: usize) -> Result<OpRecord> {
        if s >= self.op_count {
            return Err(gerr("op index out of range"));
        }
        let at = self.ops_base() + s * OP_RECORD_LEN;
        let r = self
            .s
            .graph
            .get(at..at + OP_RECORD_LEN)
            .ok_or(gerr("op record out of range"))?;
        let kind = OpKind::from_u8(r[0]).ok_or(gerr("unknown op kind"))?;
        let head = Head::from_u8(r[1]).ok_or(gerr("unknown head"))?;
        let n_inputs = usize::from(r[2]);
        if n_inputs == 0 || n_inputs > MAX_OP_INPUTS || r[3] != 0 {
            return Err(gerr("op input count not in [1, 4] or reserved byte set"));
        }
        let w = |k: usize| rd(r, k, "op record");
        let output = us(w(4)?)?;
        if output >= self.tensor_count {
            return Err(gerr("op output index out of range"));
        }
        let mut inputs = [0usize; MAX_OP_INPUTS];
        for (k, slot) in inputs.iter_mut().enumerate() {
            let v = w(8 + 4 * k)?;
            if k < n_inputs {
                let i = us(v)?;
                if i >= self.tensor_count {
                    return Err(gerr("op input index out of range"));
                }
                *slot = i;
            } else if v != NO_TENSOR {
                return Err(gerr("unused op input slot not 0xFFFFFFFF"));
            }
        }
        let mut params = [0i32; 12];
        for (k, p) in params.iter_mut().enumerate() {
            *p = w(24 + 4 * k)? as i32;
        }
        let dref = |at: usize| -> Result<DataRef> {
            Ok(DataRef {
                offset: us(w(at)?)?,
                len: us(w(at + 4)?)?,
            })
        };
        Ok(OpRecord {
            kind,
            head,
            n_inputs,
            inputs,
            output,
            params,
            weights: dref(72)?,
            bias: dref(80)?,
            quant: dref(88)?,
            aux: dref(96)?,
        })
    }

    /// Checks that no op after `after` (exclusive) up to `until` (exclusive) writes a byte of
    /// tensor `t`.
    fn check_clobber(&self, t: usize, after: Option<usize>, until: usize) -> Result<()> {
        let td = self.tensor(t)?;
        let from = after.map_or(0, |p| p + 1);
        for k in from..until {
            let o = self.op(k)?.output;
            if overlaps(&self.tensor(o)?, &td) {
                return Err(gerr("an op overwrites a tensor that is still to be read"));
            }
        }
        Ok(())
    }

    fn check_survives(&self, t: usize, until: usize) -> Result<()> {
        let p = self.producer(t)?;
        self.check_clobber(t, p, until)
    }

    /// Validates op `s`; returns the conv scratch (`i16`s) it needs on the dispatch path (see
    /// [`Self::scratch_i16`]).
    fn check_op(&self, s: usize, op: &OpRecord) -> Result<usize> {
        let out = self.tensor(op.output)?;
        if out.persistent {
            return Err(gerr("op writes a persistent tensor"));
        }
        if self.is_input(op.output)? {
            return Err(gerr("op writes a graph input"));
        }
        if self.producer(op.output)? != Some(s) {
            return Err(gerr("tensor written by two ops"));
        }
        for &i in op.input_list() {
            let t = self.tensor(i)?;
            if overlaps(&t, &out) {
                return Err(gerr("op output shares bytes with an input"));
            }
            match self.producer(i)? {
                Some(p) if p >= s => return Err(gerr("op input not written by an earlier op")),
                Some(p) => {
                    let ph = self.op(p)?.head;
                    if ph != Head::Shared && ph != op.head {
                        return Err(gerr("op reads a tensor of another head"));
                    }
                    self.check_clobber(i, Some(p), s)?;
                }
                None => {
                    if !t.persistent && !self.is_input(i)? {
                        return Err(gerr("op input never written"));
                    }
                    if !t.persistent {
                        self.check_clobber(i, None, s)?;
                    }
                }
            }
        }
        self.check_params(op)
    }

    fn want_refs(op: &OpRecord, w: bool, b: bool, q: bool, a: bool) -> Result<()> {
        let unused = |r: &DataRef, used: bool| used || (r.offset == 0 && r.len == 0);
        if unused(&op.weights, w)
            && unused(&op.bias, b)
            && unused(&op.quant, q)
            && unused(&op.aux, a)
        {
            return Ok(());
        }
        Err(gerr("op has a data reference its kind does not use"))
    }

    fn want_inputs(op: &OpRecord, lo: usize, hi: usize) -> Result<()> {
        if op.n_inputs < lo || op.n_inputs > hi {
            return Err(gerr("wrong number of op inputs"));
        }
        Ok(())
    }

    fn i8_tensor(&self, i: usize) -> Result<TensorDesc> {
        let t = self.tensor(i)?;
        if t.elem != Elem::I8 {
            return Err(gerr("op operand is not an i8 tensor"));
        }
        Ok(t)
    }

    fn unused_params(op: &OpRecord, from: usize, to: usize) -> Result<()> {
        if op.params[from..to].iter().any(|&p| p != 0) {
            return Err(gerr("unused op parameter not zero"));
        }
        Ok(())
    }

    fn check_params(&self, op: &OpRecord) -> Result<usize> {
        let x = self.i8_tensor(op.inputs[0])?;
        let y = self.tensor(op.output)?;
        let p = &op.params;
        match op.kind {
            OpKind::Conv2d | OpKind::TransposeConv2d => {
                Self::want_inputs(op, 1, 1)?;
                Self::want_refs(op, true, true, true, false)?;
                self.i8_tensor(op.output)?;
                let mut m = [QuantizedMultiplier::ZERO; MAX_CHANNELS];
                let requant = self.requant(op, y.zero_point, &mut m)?;
                let weights = op.weights.get(self.s.weights).ok_or(gerr("weights ref"))?;
                let bias = self.bias(op)?;
                if op.kind == OpKind::Conv2d {
                    let params = conv_params(op, x.zero_point)?;
                    let geom = params.geometry(x.shape, y.shape)?;
                    check_weights(weights, geom.weights_len)?;
                    check_bias(bias, y.shape.c)?;
                    requant.check(y.shape.c)?;
                    // The most any conv path of the compile target may need on some CPU.
                    crate::kernels::table::conv_scratch_i16(&geom, self.band_rows)
                } else {
                    let params = tconv_params(op, x.zero_point)?;
                    // The kernel's own `check`, minus the buffer lengths (the arena slices
                    // are cut from the validated tensor records).
                    if params.output_shape(x.shape, y.shape.c)? != y.shape {
                        return Err(Error::ShapeMismatch("transpose conv output shape"));
                    }
                    let depth = checked_product(
                        &[params.kernel_h, params.kernel_w, x.shape.c],
                        "transpose conv kernel depth",
                    )?;
                    if depth > MAX_KERNEL_DEPTH {
                        return Err(Error::InvalidParameter("transpose conv kernel depth"));
                    }
                    let len = checked_product(&[y.shape.c, depth], "transpose conv weights")?;
                    check_weights(weights, len)?;
                    check_bias(bias, y.shape.c)?;
                    requant.check(y.shape.c)?;
                    Ok(0)
                }
            }
            OpKind::Add => {
                Self::want_inputs(op, 2, 2)?;
                Self::want_refs(op, false, false, true, false)?;
                Self::unused_params(op, 1, 11)?;
                let b = self.i8_tensor(op.inputs[1])?;
                self.i8_tensor(op.output)?;
                if x.shape != b.shape || x.shape != y.shape {
                    return Err(Error::ShapeMismatch("add operands differ in shape"));
                }
                self.add_params(op, x.zero_point, b.zero_point, y.zero_point)?
                    .check()?;
                Ok(0)
            }
            OpKind::Lut => {
                Self::want_inputs(op, 1, 1)?;
                Self::want_refs(op, false, false, false, true)?;
                Self::unused_params(op, 0, 12)?;
                self.i8_tensor(op.output)?;
                if x.shape != y.shape {
                    return Err(Error::ShapeMismatch("lut input and output differ"));
                }
                self.lut(op)?;
                Ok(0)
            }
            OpKind::MaxPool | OpKind::AvgPool => {
                Self::want_inputs(op, 1, 1)?;
                Self::want_refs(op, false, false, false, false)?;
                Self::unused_params(op, 8, 11)?;
                self.i8_tensor(op.output)?;
                if x.zero_point != y.zero_point || x.scale.to_bits() != y.scale.to_bits() {
                    return Err(gerr("pool input and output quantization differ"));
                }
                if pool_params(op)?.output_shape(x.shape)? != y.shape {
                    return Err(Error::ShapeMismatch("pool output shape"));
                }
                Ok(0)
            }
            OpKind::Concat => {
                Self::want_refs(op, false, false, true, false)?;
                Self::unused_params(op, 0, 12)?;
                self.i8_tensor(op.output)?;
                if op.quant.len != 4 * op.n_inputs {
                    return Err(gerr("concat quant length is not 4 per input"));
                }
                let mut total = 0usize;
                for (k, &i) in op.input_list().iter().enumerate() {
                    let t = self.i8_tensor(i)?;
                    let o = t.shape;
                    if (o.n, o.h, o.w) != (y.shape.n, y.shape.h, y.shape.w) {
                        return Err(Error::ShapeMismatch("concat input pixels differ"));
                    }
                    let r = self.concat_requant(op, k)?;
                    if !r.identity && r.input_zero_point != t.zero_point {
                        return Err(gerr("concat input zero point differs from its tensor's"));
                    }
                    total = total
                        .checked_add(o.c)
                        .ok_or(Error::SizeOverflow("concat channels"))?;
                }
                if total != y.shape.c {
                    return Err(Error::ShapeMismatch("concat channels do not add up"));
                }
                Ok(0)
            }
            OpKind::Upsample => {
                Self::want_inputs(op, 1, 1)?;
                Self::want_refs(op, false, false, false, false)?;
                Self::unused_params(op, 4, 12)?;
                self.i8_tensor(op.output)?;
                let (fh, fw) = (nonneg(p[0], "factor")?, nonneg(p[1], "factor")?);
                if !(0..=1).contains(&p[2]) || !(0..=1).contains(&p[3]) {
                    return Err(gerr("upsample mode or align_corners not 0/1"));
                }
                if x.zero_point != y.zero_point || x.scale.to_bits() != y.scale.to_bits() {
                    return Err(gerr("upsample input and output quantization differ"));
                }
                if upsample_shape(x.shape, fh, fw)? != y.shape {
                    return Err(Error::ShapeMismatch("upsample output shape"));
                }
                Ok(0)
            }
            OpKind::Resample => {
                Self::want_inputs(op, 1, 2)?;
                Self::unused_params(op, 1, 12)?;
                self.i8_tensor(op.output)?;
                let params = self.resample_params(op, x.zero_point, y.zero_point)?;
                params.check()?;
                if x.shape.n != y.shape.n || x.shape.c != y.shape.c {
                    return Err(Error::ShapeMismatch("resample batch or channels"));
                }
                if x.shape.h > i32::MAX as usize || x.shape.w > i32::MAX as usize {
                    return Err(Error::SizeOverflow("resample input extent"));
                }
                let points = checked_product(&[y.shape.n, y.shape.h, y.shape.w], "grid")?;
                if y.shape.w > MAX_GRID_ROW {
                    return Err(gerr("resample output row longer than MAX_GRID_ROW"));
                }
                if op.n_inputs == 2 {
                    Self::want_refs(op, false, false, true, false)?;
                    let g = self.tensor(op.inputs[1])?;
                    if g.elem != Elem::I32
                        || g.shape != Nhwc::new(y.shape.n, y.shape.h, y.shape.w, 2)
                    {
                        return Err(Error::ShapeMismatch("resample grid tensor"));
                    }
                } else {
                    Self::want_refs(op, false, false, true, true)?;
                    let want = points.checked_mul(2).ok_or(Error::SizeOverflow("grid"))?;
                    if op.aux.len != want {
                        return Err(gerr("resample grid length"));
                    }
                    let end = op
                        .aux
                        .offset
                        .checked_add(want)
                        .and_then(|e| e.checked_mul(4));
                    if !matches!(end, Some(e) if e <= self.s.resample.len()) {
                        return Err(gerr("resample grid reference out of bounds"));
                    }
                }
                Ok(0)
            }
            OpKind::Softmax => {
                Self::want_inputs(op, 1, 1)?;
                Self::want_refs(op, false, false, false, false)?;
                Self::unused_params(op, 3, 12)?;
                self.i8_tensor(op.output)?;
                softmax_params(op).check()?;
                if x.shape != y.shape || x.shape.c > MAX_AXIS {
                    return Err(Error::ShapeMismatch("softmax shape"));
                }
                if y.zero_point != OUTPUT_ZERO_POINT {
                    return Err(gerr("softmax output zero point is not -128"));
                }
                AxisLayout::nhwc_channels(x.shape)?;
                Ok(0)
            }
            OpKind::BevPool => {
                Self::want_inputs(op, 2, 2)?;
                Self::want_refs(op, false, false, true, true)?;
                Self::unused_params(op, 2, 12)?;
                self.i8_tensor(op.output)?;
                let f = self.i8_tensor(op.inputs[1])?;
                let (shape, _) = self.bev_tables(op)?;
                let want = Nhwc::new(1, shape.ny, shape.nx, f.shape.c);
                if (f.shape.n, f.shape.h, f.shape.w) != (x.shape.n, x.shape.h, x.shape.w)
                    || y.shape != want
                {
                    return Err(Error::ShapeMismatch("BEV pool operands"));
                }
                self.bev_params(op, x.zero_point, f.zero_point, y.zero_point)?
                    .check()?;
                Ok(0)
            }
            OpKind::Argmax => {
                Self::want_inputs(op, 1, 1)?;
                Self::want_refs(op, false, false, false, false)?;
                Self::unused_params(op, 1, 12)?;
                let k = argmax_classes(op, x.shape.c)?;
                let groups = x.shape.c / k;
                if y.elem != Elem::U8
                    || y.shape != Nhwc::new(x.shape.n, x.shape.h, x.shape.w, groups)
                {
                    return Err(Error::ShapeMismatch("argmax output"));
                }
                Ok(0)
            }
        }
    }

    /// The op's bias slice (`None` for length 0).
    pub(crate) fn bias(&self, op: &OpRecord) -> Result<Option<&'a [i32]>> {
        if op.bias.len == 0 {
            if op.bias.offset != 0 {
                return Err(gerr("empty bias with a non-zero offset"));
            }
            return Ok(None);
        }
        op.bias
            .get(self.s.biases)
            .map(Some)
            .ok_or(gerr("bias reference out of bounds"))
    }

    /// The op's weights.
    pub(crate) fn weights(&self, op: &OpRecord) -> Result<&'a [i8]> {
        op.weights
            .get(self.s.weights)
            .ok_or(gerr("weights reference out of bounds"))
    }

    fn quant_at(&self, op: &OpRecord, k: usize) -> Result<i32> {
        if k >= op.quant.len {
            return Err(gerr("quant index beyond the op's reference"));
        }
        let i = op
            .quant
            .offset
            .checked_add(k)
            .ok_or(Error::SizeOverflow("quant"))?;
        le_i32(self.s.quant, i).ok_or(gerr("quant reference out of bounds"))
    }

    fn qm(&self, op: &OpRecord, k: usize) -> Result<QuantizedMultiplier> {
        QuantizedMultiplier::from_parts(self.quant_at(op, k)?, self.quant_at(op, k + 1)?)
    }

    /// Decodes a conv's per-channel multipliers into `storage` and builds its [`Requant`].
    pub(crate) fn requant<'m>(
        &self,
        op: &OpRecord,
        output_zero_point: i32,
        storage: &'m mut [QuantizedMultiplier; MAX_CHANNELS],
    ) -> Result<Requant<'m>> {
        let y = self.tensor(op.output)?;
        let c = y.shape.c;
        if c > MAX_CHANNELS {
            return Err(gerr("more output channels than MAX_CHANNELS"));
        }
        if op.quant.len != 2 * c {
            return Err(gerr("multiplier count differs from the output channels"));
        }
        for (k, m) in storage.iter_mut().enumerate().take(c) {
            *m = self.qm(op, 2 * k)?;
        }
        Ok(Requant {
            multipliers: &storage[..c],
            output_zero_point,
            clamp: decode_clamp(op.params[11])?,
            rounding: self.rounding,
        })
    }

    pub(crate) fn add_params(&self, op: &OpRecord, z1: i32, z2: i32, zo: i32) -> Result<AddParams> {
        if op.quant.len != 6 {
            return Err(gerr("add quant length is not 6"));
        }
        Ok(AddParams {
            input1_zero_point: z1,
            input2_zero_point: z2,
            output_zero_point: zo,
            left_shift: op.params[0],
            input1_multiplier: self.qm(op, 0)?,
            input2_multiplier: self.qm(op, 2)?,
            output_multiplier: self.qm(op, 4)?,
            clamp: decode_clamp(op.params[11])?,
            rounding: self.rounding,
        })
    }

    pub(crate) fn concat_requant(&self, op: &OpRecord, k: usize) -> Result<ConcatRequant> {
        let id = self.quant_at(op, 4 * k)?;
        if !(0..=1).contains(&id) {
            return Err(gerr("concat identity flag not 0/1"));
        }
        let zp = self.quant_at(op, 4 * k + 1)?;
        if !(-128..=127).contains(&zp) {
            return Err(gerr("concat zero point outside int8"));
        }
        Ok(ConcatRequant {
            identity: id == 1,
            input_zero_point: zp,
            multiplier: self.qm(op, 4 * k + 2)?,
        })
    }

    pub(crate) fn resample_params(
        &self,
        op: &OpRecord,
        zi: i32,
        zo: i32,
    ) -> Result<ResampleParams> {
        if op.quant.len != 2 || !(0..=1).contains(&op.params[0]) {
            return Err(gerr("resample quant length or align_corners"));
        }
        Ok(ResampleParams {
            input_zero_point: zi,
            output_zero_point: zo,
            multiplier: self.qm(op, 0)?,
            rounding: self.rounding,
            align_corners: op.params[0] == 1,
        })
    }

    /// The op's 256-entry table.
    pub(crate) fn lut(&self, op: &OpRecord) -> Result<&'a [i8; 256]> {
        op.aux
            .get(self.s.luts)
            .and_then(|t| t.try_into().ok())
            .ok_or(gerr("lut reference out of bounds or not 256 bytes"))
    }

    /// A BEV pool's validated tables and their shape (from the op's depth input and output).
    #[cfg(target_endian = "little")]
    pub(crate) fn bev_tables(&self, op: &OpRecord) -> Result<(PoolShape, ValidPoolTables<'a>)> {
        use crate::model::view::cast_slice;
        let bad = || gerr("BEV pool tables reference");
        let d = self.tensor(op.inputs[0])?;
        let y = self.tensor(op.output)?;
        let shape = PoolShape {
            cameras: d.shape.n,
            depth_bins: d.shape.c,
            feat_h: d.shape.h,
            feat_w: d.shape.w,
            nx: y.shape.w,
            ny: y.shape.h,
        };
        let kept = nonneg(op.params[0], "BEV pool kept points")?;
        let ni = nonneg(op.params[1], "BEV pool intervals")?;
        let len = kept
            .checked_mul(6)
            .and_then(|a| ni.checked_mul(8).and_then(|b| a.checked_add(b)))
            .ok_or(Error::SizeOverflow("BEV pool tables"))?;
        if op.aux.len != len {
            return Err(gerr("BEV pool tables length differs from its counts"));
        }
        let t = op.aux.get(self.s.bev_tables).ok_or_else(bad)?;
        // The products are below `len`, which did not overflow.
        let (a, rest) = t.split_at_checked(4 * kept).ok_or_else(bad)?;
        let (b, rest) = rest.split_at_checked(4 * ni).ok_or_else(bad)?;
        let (c, rest) = rest.split_at_checked(2 * kept).ok_or_else(bad)?;
        let (e, f) = rest.split_at_checked(2 * ni).ok_or_else(bad)?;
        let cast_err = || gerr("BEV pool tables misaligned (start not a multiple of 4)");
        let tables = PoolTablesRef {
            ranks_depth: cast_slice(a).ok_or_else(cast_err)?,
            interval_starts: cast_slice(b).ok_or_else(cast_err)?,
            ranks_feat: cast_slice(c).ok_or_else(cast_err)?,
            interval_lens: cast_slice(e).ok_or_else(cast_err)?,
            interval_cells: cast_slice(f).ok_or_else(cast_err)?,
        };
        Ok((shape, tables.validate(shape)?))
    }

    /// BEV pooling needs in-place little-endian arrays.
    #[cfg(not(target_endian = "little"))]
    pub(crate) fn bev_tables(&self, _op: &OpRecord) -> Result<(PoolShape, ValidPoolTables<'a>)> {
        Err(gerr("BEV pool tables need a little-endian target"))
    }

    pub(crate) fn bev_params(
        &self,
        op: &OpRecord,
        zd: i32,
        zf: i32,
        zo: i32,
    ) -> Result<BevPoolParams> {
        if op.quant.len != 2 {
            return Err(gerr("BEV pool quant length is not 2"));
        }
        Ok(BevPoolParams {
            depth_zero_point: zd,
            feat_zero_point: zf,
            multiplier: self.qm(op, 0)?,
            output_zero_point: zo,
            rounding: self.rounding,
        })
    }

    /// Raw I16F16 grid element `i` of the op's static grid.
    pub(crate) fn grid_raw(&self, op: &OpRecord, i: usize) -> Result<i32> {
        let at = op
            .aux
            .offset
            .checked_add(i)
            .ok_or(Error::SizeOverflow("grid"))?;
        le_i32(self.s.resample, at).ok_or(gerr("grid reference out of bounds"))
    }

    /// Tensors in the graph.
    pub fn tensor_count(&self) -> usize {
        self.tensor_count
    }

    /// Ops in the schedule.
    pub fn op_count(&self) -> usize {
        self.op_count
    }

    /// Graph inputs.
    pub fn input_count(&self) -> usize {
        self.input_count
    }

    /// Head outputs.
    pub fn output_count(&self) -> usize {
        self.output_count
    }

    /// Carries (history updates at the end of a frame).
    pub fn carry_count(&self) -> usize {
        self.carry_count
    }

    /// Bytes the arena must provide.
    pub fn arena_bytes(&self) -> usize {
        self.arena_bytes
    }

    /// Alignment the arena's start address must have.
    pub fn arena_align(&self) -> usize {
        self.arena_align
    }

    /// `i16`s of conv scratch the dispatch path needs: the maximum over the convolutions and
    /// over every conv path the compile target builds and the layer may take on some CPU
    /// (`i16` paths: packed `i16` weights plus an `i16` input band; on x86-64 also AVX-512
    /// VNNI `u8 x s8`, non-depthwise layers only: up to 3 alignment bytes, `i32` corrections,
    /// `i8` weights and a `u8` band, counted in `i16`s), each band of
    /// [`Self::conv_band_rows`] rows. Another target's number:
    /// [`crate::exec::scratch_i16_for`]; see the module doc of [`crate::exec`].
    pub fn scratch_i16(&self) -> usize {
        self.scratch_i16
    }

    /// Output rows per conv band.
    pub fn conv_band_rows(&self) -> usize {
        self.band_rows
    }

    /// The model's rounding mode.
    pub fn rounding(&self) -> Rounding {
        self.rounding
    }
}

/// Longest output row a resample may have (its grid row is decoded into a stack buffer of
/// this many points, 2 KiB).
pub const MAX_GRID_ROW: usize = 256;

fn overlaps(a: &TensorDesc, b: &TensorDesc) -> bool {
    a.len > 0
        && b.len > 0
        && a.offset < b.offset.saturating_add(b.len)
        && b.offset < a.offset.saturating_add(a.len)
}

pub(crate) fn conv_params(op: &OpRecord, input_zero_point: i32) -> Result<Conv2dParams> {
    let p = &op.params;
    let u = |k: usize| nonneg(p[k], "negative conv parameter");
    Ok(Conv2dParams {
        kernel_h: u(0)?,
        kernel_w: u(1)?,
        stride_h: u(2)?,
        stride_w: u(3)?,
        dilation_h: u(4)?,
        dilation_w: u(5)?,
        padding: Padding {
            top: u(6)?,
            bottom: u(7)?,
            left: u(8)?,
            right: u(9)?,
        },
        groups: u(10)?,
        input_zero_point,
    })
}

pub(crate) fn tconv_params(op: &OpRecord, input_zero_point: i32) -> Result<TransposeConv2dParams> {
    let p = &op.params;
    if p[4] != 0 || p[5] != 0 || p[10] != 0 {
        return Err(gerr("transpose conv dilation/groups fields not zero"));
    }
    let u = |k: usize| nonneg(p[k], "negative transpose conv parameter");
    Ok(TransposeConv2dParams {
        kernel_h: u(0)?,
        kernel_w: u(1)?,
        stride_h: u(2)?,
        stride_w: u(3)?,
        padding: Padding {
            top: u(6)?,
            bottom: u(7)?,
            left: u(8)?,
            right: u(9)?,
        },
        input_zero_point,
    })
}

pub(crate) fn pool_params(op: &OpRecord) -> Result<PoolParams> {
    let p = &op.params;
    let u = |k: usize| nonneg(p[k], "negative pool parameter");
    Ok(PoolParams {
        kernel_h: u(0)?,
        kernel_w: u(1)?,
        stride_h: u(2)?,
        stride_w: u(3)?,
        pad_top: u(4)?,
        pad_bottom: u(5)?,
        pad_left: u(6)?,
        pad_right: u(7)?,
        clamp: decode_clamp(p[11])?,
    })
}

/// Classes per argmax group: `params[0]`, 0 meaning all `c` channels; must divide `c` and be
/// at most 256 (u8 indices).
pub(crate) fn argmax_classes(op: &OpRecord, c: usize) -> Result<usize> {
    let k = match nonneg(op.params[0], "negative argmax classes")? {
        0 => c,
        k => k,
    };
    if k == 0 || k > 256 || !c.is_multiple_of(k) {
        return Err(gerr(
            "argmax classes not dividing the channels or above 256",
        ));
    }
    Ok(k)
}

pub(crate) fn softmax_params(op: &OpRecord) -> SoftmaxParams {
    SoftmaxParams {
        input_beta_multiplier: op.params[0],
        input_beta_left_shift: op.params[1],
        diff_min: op.params[2],
    }
}
