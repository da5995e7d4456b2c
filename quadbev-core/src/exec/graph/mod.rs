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
//! | 17 | 1 | flags: bit 0 persistent, bit 1 external (a graph input read in place from the caller's buffer: no arena bytes) | other bits zero; external: a graph input, not persistent, not i32, offset 0 |
//! | 18 | 2 | reserved | zero |
//! | 20 | 4 | scale, f32 bits (for the decoders and the float comparison) | finite, > 0 |
//! | 24 | 4 | zero point, i32 | in `[-128, 127]` (`0` for i32) |
//! | 28 | 4 | arena offset in bytes, u32 | multiple of the element size |
//! | 32 | 4 | length in bytes, u32 | `= n * h * w * c * size`, `offset + len <= arena_bytes` (not external) |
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
//! Op records (104 bytes each) and their parameters are defined in [`crate::exec::op`].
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
//!
//! # Load cost
//!
//! Loading is `O((ops + tensors) log tensors)` with no quadratic step: each tensor record is
//! decoded and checked once into caller storage ([`ModelStorage`], one [`TensorEntry`] per
//! tensor plus one `u16` of sort scratch), each op record is decoded twice (once to find each
//! tensor's producer and last reader, once for the kind's own checks), and the rule that no op
//! overwrites a tensor still to be read is one sweep over the schedule that keeps the live
//! tensors in arena order (a two-level bitset over the tensors' ranks by offset: a new output
//! can only collide with its live neighbours below and above). Errors name the op (index and
//! kind) or the tensor and the rule ([`Error::Op`], [`Error::Tensor`]).

mod schedule;
mod tensor;

pub use super::op::{
    decode_clamp, encode_clamp, DataRef, Op, OpKind, OpParams, MAX_OP_INPUTS, NO_TENSOR,
    OP_RECORD_LEN,
};
pub use tensor::{Elem, TensorDesc, TensorEntry, TENSOR_RECORD_LEN};

use crate::bev::{BevPoolParams, PoolShape, PoolTablesRef, ValidPoolTables};
use crate::error::{Error, Result};
use crate::fixed_point::{QuantizedMultiplier, Rounding};
use crate::kernels::add::AddParams;
use crate::kernels::concat::ConcatRequant;
use crate::kernels::resample::ResampleParams;
use crate::kernels::{Clamp, Requant};
use crate::model::format::read_u32;
use crate::model::SectionKind;

use super::op::{AddOp, BevPoolOp, ResampleOp};

/// Magic of the Graph payload.
pub const GRAPH_MAGIC: [u8; 4] = *b"QGRF";
/// Version of the Graph payload this reader reads.
pub const GRAPH_VERSION: u32 = 1;
/// Bytes of the Graph payload header.
pub const GRAPH_HEADER_LEN: usize = 48;
/// Most tensors in a graph (the load's sort keys are `u16`).
pub const MAX_TENSORS: usize = 4096;
/// Most ops in a graph.
pub const MAX_OPS: usize = 4096;
/// Most graph inputs, head outputs or carries.
pub const MAX_IO: usize = 64;
/// Most output channels of a convolution: its multipliers are decoded into a stack array of
/// this many [`QuantizedMultiplier`]s (8 KiB; the paper backbone has 1,024 channels) for each call.
pub const MAX_CHANNELS: usize = 1024;
pub use super::op::MAX_GRID_ROW;

const FLAG_SINGLE_ROUNDING: u32 = 1;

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

    /// Lower-case name.
    pub const fn name(self) -> &'static str {
        match self {
            Head::Shared => "shared",
            Head::Det => "det",
            Head::Map => "map",
            Head::Lane => "lane",
            Head::Occ => "occ",
        }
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

/// Caller storage of a loaded [`Model`]: at least [`StorageLen::tensors`] entries and
/// [`StorageLen::order`] `u16`s (see [`Model::storage_len`]). The entries hold the checked
/// tensor records for as long as the model lives; `order` is load-time scratch.
#[derive(Debug)]
pub struct ModelStorage<'s> {
    /// One entry per tensor.
    pub tensors: &'s mut [TensorEntry],
    /// Sort scratch, one per tensor.
    pub order: &'s mut [u16],
}

/// What a graph's [`ModelStorage`] must hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StorageLen {
    /// [`TensorEntry`]s.
    pub tensors: usize,
    /// `u16`s of sort scratch.
    pub order: usize,
}

/// A validated INT8 model: zero-copy over its sections, tensors decoded once into
/// [`ModelStorage`].
#[derive(Debug, Clone, Copy)]
pub struct Model<'a> {
    s: Sections<'a>,
    tensors: &'a [TensorEntry],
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

/// A graph-rule error (the caller places it at an op or tensor).
pub(crate) fn rule(what: &'static str) -> Error {
    Error::BlobSection {
        kind: SectionKind::Graph as u32,
        what,
    }
}

fn us(v: u32) -> Result<usize> {
    usize::try_from(v).map_err(|_| Error::SizeOverflow("u32 field"))
}

fn rd(bytes: &[u8], at: usize, what: &'static str) -> Result<u32> {
    read_u32(bytes, at).ok_or(rule(what))
}

/// Reads i32 element `i` of a little-endian i32 payload.
pub(crate) fn le_i32(bytes: &[u8], i: usize) -> Option<i32> {
    let at = i.checked_mul(4)?;
    read_u32(bytes, at).map(|v| v as i32)
}

/// The graph header's fields.
#[derive(Debug, Clone, Copy)]
struct Header {
    tensor_count: usize,
    op_count: usize,
    input_count: usize,
    output_count: usize,
    carry_count: usize,
    arena_bytes: usize,
    arena_align: usize,
    band_rows: usize,
    rounding: Rounding,
}

impl Header {
    fn read(s: &Sections<'_>) -> Result<Self> {
        let g = s.graph;
        if g.get(..4) != Some(&GRAPH_MAGIC[..]) {
            return Err(rule("bad graph magic"));
        }
        if rd(g, 4, "header")? != GRAPH_VERSION {
            return Err(rule("unsupported graph version"));
        }
        let h = Header {
            tensor_count: us(rd(g, 8, "header")?)?,
            op_count: us(rd(g, 12, "header")?)?,
            input_count: us(rd(g, 16, "header")?)?,
            output_count: us(rd(g, 20, "header")?)?,
            carry_count: us(rd(g, 24, "header")?)?,
            arena_bytes: us(rd(g, 28, "header")?)?,
            arena_align: us(rd(g, 32, "header")?)?,
            band_rows: us(rd(g, 36, "header")?)?,
            rounding: Rounding::Double,
        };
        let flags = rd(g, 40, "header")?;
        if rd(g, 44, "header")? != 0 {
            return Err(rule("reserved header field not zero"));
        }
        if h.tensor_count > MAX_TENSORS || h.op_count > MAX_OPS {
            return Err(rule("too many tensors or ops"));
        }
        if h.input_count > MAX_IO || h.output_count > MAX_IO || h.carry_count > MAX_IO {
            return Err(rule("too many inputs, outputs or carries"));
        }
        if !h.arena_align.is_power_of_two() || h.arena_align > 64 {
            return Err(rule("arena alignment not a power of two in [1, 64]"));
        }
        if h.band_rows == 0 {
            return Err(rule("conv band rows is zero"));
        }
        if flags & !FLAG_SINGLE_ROUNDING != 0 {
            return Err(rule("unknown graph flag bits"));
        }
        // Counts are bounded above, so these products cannot overflow.
        let expected = GRAPH_HEADER_LEN
            + 4 * h.input_count
            + 4 * h.output_count
            + 8 * h.carry_count
            + OP_RECORD_LEN * h.op_count;
        if g.len() != expected {
            return Err(rule("graph length does not match its counts"));
        }
        let t = s.tensors;
        let terr = |what| Error::BlobSection {
            kind: SectionKind::Tensors as u32,
            what,
        };
        let tc = us(read_u32(t, 0).ok_or(terr("shorter than its count"))?)?;
        if tc != h.tensor_count {
            return Err(terr("tensor count differs from the graph's"));
        }
        if t.len() != 4 + TENSOR_RECORD_LEN * h.tensor_count {
            return Err(terr("length does not match the count"));
        }
        Ok(Header {
            rounding: if flags & FLAG_SINGLE_ROUNDING != 0 {
                Rounding::Single
            } else {
                Rounding::Double
            },
            ..h
        })
    }
}

impl<'a> Model<'a> {
    /// The storage [`Model::parse`] needs for these sections (reads the graph header only).
    pub fn storage_len(s: &Sections<'_>) -> Result<StorageLen> {
        let h = Header::read(s)?;
        Ok(StorageLen {
            tensors: h.tensor_count,
            order: h.tensor_count,
        })
    }

    /// Parses and validates a model from its section payloads (see the module doc for every
    /// rule), decoding each tensor record once into `storage`. Nothing else is copied; after
    /// `Ok` the executor relies on every rule.
    pub fn parse(s: Sections<'a>, storage: ModelStorage<'a>) -> Result<Self> {
        let h = Header::read(&s)?;
        let n = h.tensor_count;
        let short = |what, expected, actual| Error::BufferLength {
            what,
            expected,
            actual,
        };
        if storage.tensors.len() < n {
            return Err(short(
                "model storage tensor entries",
                n,
                storage.tensors.len(),
            ));
        }
        if storage.order.len() < n {
            return Err(short("model storage order scratch", n, storage.order.len()));
        }
        let (entries, order) = (&mut storage.tensors[..n], &mut storage.order[..n]);
        for (i, e) in entries.iter_mut().enumerate() {
            let at = 4 + i * TENSOR_RECORD_LEN;
            let r = s
                .tensors
                .get(at..at + TENSOR_RECORD_LEN)
                .ok_or(rule("tensor record out of range"))?;
            *e = TensorEntry {
                desc: TensorDesc::decode(r, h.arena_bytes).map_err(|e| e.at_tensor(i))?,
                ..TensorEntry::EMPTY
            };
        }
        schedule::trace(&s, &h, entries)?;
        schedule::rank_by_offset(entries, order);
        let mut m = Self {
            s,
            tensors: entries,
            op_count: h.op_count,
            input_count: h.input_count,
            output_count: h.output_count,
            carry_count: h.carry_count,
            arena_bytes: h.arena_bytes,
            arena_align: h.arena_align,
            band_rows: h.band_rows,
            rounding: h.rounding,
            scratch_i16: 0,
        };
        // The kinds' checks and the no-overwrite sweep in one pass over the ops.
        let mut sweep = schedule::Sweep::new(m.tensors, order)?;
        let mut scratch = 0usize;
        for k in 0..m.op_count {
            let op = m.op(k)?;
            let need = super::op::check(&m, &op).map_err(|e| e.at_op(k, op.kind()))?;
            scratch = scratch.max(need);
            sweep.output(k, &op)?;
        }
        m.scratch_i16 = scratch;
        m.check_carries()?;
        Ok(m)
    }

    fn check_carries(&self) -> Result<()> {
        for k in 0..self.carry_count {
            let (dst, src) = self.carry(k)?;
            let (d, t) = (self.tensor(dst)?, self.tensor(src)?);
            if !d.persistent || dst == src {
                return Err(rule(
                    "carry destination not persistent, or equal to its source",
                ));
            }
            if d.shape != t.shape || d.elem != t.elem || d.zero_point != t.zero_point {
                return Err(rule("carry source and destination differ in shape or type"));
            }
            if d.scale.to_bits() != t.scale.to_bits() {
                return Err(rule("carry source and destination differ in scale"));
            }
            let e = self.entry(src)?;
            if e.producer != tensor::NONE && e.producer_head != Head::Shared as u8 {
                return Err(rule("carry source written by a head op"));
            }
            if e.producer == tensor::NONE && !t.persistent {
                return Err(rule("carry source neither written by an op nor persistent"));
            }
        }
        Ok(())
    }

    fn entry(&self, i: usize) -> Result<&TensorEntry> {
        self.tensors.get(i).ok_or(rule("tensor index out of range"))
    }

    /// Tensor `i` (an index out of range is an error, never a panic).
    pub fn tensor(&self, i: usize) -> Result<TensorDesc> {
        Ok(self.entry(i)?.desc)
    }

    /// Tensor `i` as an `i8` operand of an op.
    pub(crate) fn i8_tensor(&self, i: usize) -> Result<TensorDesc> {
        let t = self.tensor(i)?;
        if t.elem != Elem::I8 {
            return Err(rule("op operand is not an i8 tensor"));
        }
        Ok(t)
    }

    fn list_index(&self, base: usize, k: usize, count: usize) -> Result<usize> {
        if k >= count {
            return Err(rule("list index out of range"));
        }
        let i = us(rd(self.s.graph, base + 4 * k, "list")?)?;
        if i >= self.tensors.len() {
            return Err(rule("tensor index out of range"));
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

    /// The graph input position of tensor `t`, if it is a graph input.
    pub fn input_position(&self, t: usize) -> Result<Option<usize>> {
        for k in 0..self.input_count {
            if self.input(k)? == t {
                return Ok(Some(k));
            }
        }
        Ok(None)
    }

    /// Tensor index of head output `k`.
    pub fn output(&self, k: usize) -> Result<usize> {
        self.list_index(self.outputs_base(), k, self.output_count)
    }

    /// Carry `k` as `(dst, src)`.
    pub fn carry(&self, k: usize) -> Result<(usize, usize)> {
        if k >= self.carry_count {
            return Err(rule("carry index out of range"));
        }
        let base = self.carries_base() + 8 * k;
        let d = us(rd(self.s.graph, base, "carry")?)?;
        let s = us(rd(self.s.graph, base + 4, "carry")?)?;
        if d >= self.tensors.len() || s >= self.tensors.len() {
            return Err(rule("carry tensor index out of range"));
        }
        Ok((d, s))
    }

    /// Whether tensor `t` is a graph input.
    pub fn is_input(&self, t: usize) -> Result<bool> {
        Ok(self.entry(t)?.input)
    }

    /// The step of the op that writes tensor `t`, if any.
    pub fn producer(&self, t: usize) -> Result<Option<usize>> {
        let p = self.entry(t)?.producer;
        Ok((p != tensor::NONE).then_some(p as usize))
    }

    /// The last step that reads tensor `t` (the last step for head outputs and carry
    /// sources), if any.
    pub fn last_use(&self, t: usize) -> Result<Option<usize>> {
        let l = self.entry(t)?.last;
        Ok((l != tensor::NONE).then_some(l as usize))
    }

    /// The head whose op writes tensor `t` ([`Head::Shared`] for graph inputs and history).
    pub fn head_of(&self, t: usize) -> Result<Head> {
        let e = self.entry(t)?;
        Ok(if e.producer == tensor::NONE {
            Head::Shared
        } else {
            Head::from_u8(e.producer_head).unwrap_or(Head::Shared)
        })
    }

    /// Op `s` of the schedule, decoded from its record (checked at load).
    pub fn op(&self, s: usize) -> Result<Op> {
        if s >= self.op_count {
            return Err(rule("op index out of range"));
        }
        let at = self.ops_base() + s * OP_RECORD_LEN;
        let r = self
            .s
            .graph
            .get(at..at + OP_RECORD_LEN)
            .ok_or(rule("op record out of range"))?;
        Op::decode_at(r, self.tensors.len(), s)
    }

    /// The section payloads.
    pub fn sections(&self) -> &Sections<'a> {
        &self.s
    }

    /// The op's bias slice (`None` for length 0).
    pub(crate) fn bias(&self, op: &Op) -> Result<Option<&'a [i32]>> {
        if op.bias.len == 0 {
            if op.bias.offset != 0 {
                return Err(rule("empty bias with a non-zero offset"));
            }
            return Ok(None);
        }
        op.bias
            .get(self.s.biases)
            .map(Some)
            .ok_or(rule("bias reference out of bounds"))
    }

    /// The op's weights.
    pub(crate) fn weights(&self, op: &Op) -> Result<&'a [i8]> {
        op.weights
            .get(self.s.weights)
            .ok_or(rule("weights reference out of bounds"))
    }

    fn quant_at(&self, op: &Op, k: usize) -> Result<i32> {
        if k >= op.quant.len {
            return Err(rule("quant index beyond the op's reference"));
        }
        let i = op
            .quant
            .offset
            .checked_add(k)
            .ok_or(Error::SizeOverflow("quant"))?;
        le_i32(self.s.quant, i).ok_or(rule("quant reference out of bounds"))
    }

    fn qm(&self, op: &Op, k: usize) -> Result<QuantizedMultiplier> {
        QuantizedMultiplier::from_parts(self.quant_at(op, k)?, self.quant_at(op, k + 1)?)
    }

    /// Decodes a conv's per-channel multipliers into `storage` and builds its [`Requant`].
    /// `validate`: check every multiplier (load); without it (run) the values the load
    /// checked are taken as they are.
    pub(crate) fn requant<'m>(
        &self,
        op: &Op,
        clamp: Clamp,
        output_zero_point: i32,
        storage: &'m mut [QuantizedMultiplier; MAX_CHANNELS],
        validate: bool,
    ) -> Result<Requant<'m>> {
        let c = self.tensor(op.output)?.shape.c;
        self.requant_channels(op, c, clamp, output_zero_point, storage, validate)
    }

    /// [`Model::requant`] for `c` output channels (an op whose output is not the requantized
    /// tensor: the fused classifier's logits).
    pub(crate) fn requant_channels<'m>(
        &self,
        op: &Op,
        c: usize,
        clamp: Clamp,
        output_zero_point: i32,
        storage: &'m mut [QuantizedMultiplier; MAX_CHANNELS],
        validate: bool,
    ) -> Result<Requant<'m>> {
        if c > MAX_CHANNELS {
            return Err(rule("more output channels than MAX_CHANNELS"));
        }
        if op.quant.len != 2 * c {
            return Err(rule("multiplier count differs from the output channels"));
        }
        for (k, m) in storage.iter_mut().enumerate().take(c) {
            *m = if validate {
                self.qm(op, 2 * k)?
            } else {
                QuantizedMultiplier {
                    multiplier: self.quant_at(op, 2 * k)?,
                    shift: self.quant_at(op, 2 * k + 1)?,
                }
            };
        }
        Ok(Requant {
            multipliers: &storage[..c],
            output_zero_point,
            clamp,
            rounding: self.rounding,
        })
    }

    pub(crate) fn add_params(
        &self,
        op: &Op,
        p: &AddOp,
        z1: i32,
        z2: i32,
        zo: i32,
    ) -> Result<AddParams> {
        if op.quant.len != 6 {
            return Err(rule("add quant length is not 6"));
        }
        Ok(AddParams {
            input1_zero_point: z1,
            input2_zero_point: z2,
            output_zero_point: zo,
            left_shift: p.left_shift,
            input1_multiplier: self.qm(op, 0)?,
            input2_multiplier: self.qm(op, 2)?,
            output_multiplier: self.qm(op, 4)?,
            clamp: p.clamp,
            rounding: self.rounding,
        })
    }

    pub(crate) fn concat_requant(&self, op: &Op, k: usize) -> Result<ConcatRequant> {
        let id = self.quant_at(op, 4 * k)?;
        if !(0..=1).contains(&id) {
            return Err(rule("concat identity flag not 0/1"));
        }
        let zp = self.quant_at(op, 4 * k + 1)?;
        if !(-128..=127).contains(&zp) {
            return Err(rule("concat zero point outside int8"));
        }
        Ok(ConcatRequant {
            identity: id == 1,
            input_zero_point: zp,
            multiplier: self.qm(op, 4 * k + 2)?,
        })
    }

    pub(crate) fn resample_params(
        &self,
        op: &Op,
        p: &ResampleOp,
        zi: i32,
        zo: i32,
    ) -> Result<ResampleParams> {
        if op.quant.len != 2 {
            return Err(rule("resample quant length is not 2"));
        }
        Ok(ResampleParams {
            input_zero_point: zi,
            output_zero_point: zo,
            multiplier: self.qm(op, 0)?,
            rounding: self.rounding,
            align_corners: p.align_corners,
        })
    }

    /// The op's 256-entry table.
    pub(crate) fn lut(&self, op: &Op) -> Result<&'a [i8; 256]> {
        op.aux
            .get(self.s.luts)
            .and_then(|t| t.try_into().ok())
            .ok_or(rule("lut reference out of bounds or not 256 bytes"))
    }

    /// A BEV pool's tables and their shape (from the op's depth input and output):
    /// `validate` at load, taken as the load checked them at run.
    #[cfg(target_endian = "little")]
    pub(crate) fn bev_tables(
        &self,
        op: &Op,
        p: &BevPoolOp,
        validate: bool,
    ) -> Result<(PoolShape, ValidPoolTables<'a>)> {
        let bad = || rule("BEV pool tables reference");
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
        let (kept, ni) = (p.kept, p.intervals);
        let len = kept
            .checked_mul(6)
            .and_then(|a| ni.checked_mul(8).and_then(|b| a.checked_add(b)))
            .ok_or(Error::SizeOverflow("BEV pool tables"))?;
        if op.aux.len != len {
            return Err(rule("BEV pool tables length differs from its counts"));
        }
        let t = op.aux.get(self.s.bev_tables).ok_or_else(bad)?;
        // The products are below `len`, which did not overflow.
        let (a, rest) = t.split_at_checked(4 * kept).ok_or_else(bad)?;
        let (b, rest) = rest.split_at_checked(4 * ni).ok_or_else(bad)?;
        let (c, rest) = rest.split_at_checked(2 * kept).ok_or_else(bad)?;
        let (e, f) = rest.split_at_checked(2 * ni).ok_or_else(bad)?;
        let cast_err = |_| rule("BEV pool tables misaligned (start not a multiple of 4)");
        let tables = PoolTablesRef {
            ranks_depth: bytemuck::try_cast_slice(a).map_err(cast_err)?,
            interval_starts: bytemuck::try_cast_slice(b).map_err(cast_err)?,
            ranks_feat: bytemuck::try_cast_slice(c).map_err(cast_err)?,
            interval_lens: bytemuck::try_cast_slice(e).map_err(cast_err)?,
            interval_cells: bytemuck::try_cast_slice(f).map_err(cast_err)?,
        };
        if validate {
            Ok((shape, tables.validate(shape)?))
        } else {
            Ok((shape, tables.trusted(shape)))
        }
    }

    /// BEV pooling needs in-place little-endian arrays.
    #[cfg(not(target_endian = "little"))]
    pub(crate) fn bev_tables(
        &self,
        _op: &Op,
        _p: &BevPoolOp,
        _validate: bool,
    ) -> Result<(PoolShape, ValidPoolTables<'a>)> {
        Err(rule("BEV pool tables need a little-endian target"))
    }

    pub(crate) fn bev_params(&self, op: &Op, zd: i32, zf: i32, zo: i32) -> Result<BevPoolParams> {
        if op.quant.len != 2 {
            return Err(rule("BEV pool quant length is not 2"));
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
    pub(crate) fn grid_raw(&self, op: &Op, i: usize) -> Result<i32> {
        let at = op
            .aux
            .offset
            .checked_add(i)
            .ok_or(Error::SizeOverflow("grid"))?;
        le_i32(self.s.resample, at).ok_or(rule("grid reference out of bounds"))
    }

    /// Tensors in the graph.
    pub fn tensor_count(&self) -> usize {
        self.tensors.len()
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
