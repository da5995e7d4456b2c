//! The op definitions: one typed parameter struct per op kind, the one place that says how an
//! op record's twelve parameter slots are written ([`OpParams::encode`], called by the host's
//! blob writer) and read back ([`OpParams::decode`], called by [`Model::parse`]), and, per
//! kind, the load-time check against the graph and the kernel call (one file per kind).
//!
//! Adding an op: a variant of [`OpParams`] and [`OpKind`], its file here (parameters with
//! `encode` / `decode`, `check`, `run`), its float version and its lowering on the host; every
//! other place is an exhaustive `match` the compiler names.
//!
//! # Op record (104 bytes, little endian)
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0  | 1 | kind ([`OpKind`]) |
//! | 1  | 1 | head ([`Head`]: 0 shared, 1 det, 2 map, 3 lane, 4 occ) |
//! | 2  | 1 | input count, `1..=MAX_OP_INPUTS` |
//! | 3  | 1 | reserved, zero |
//! | 4  | 4 | output tensor index, u32 |
//! | 8  | 16 | input tensor indices, 4 x u32 (unused ones `0xFFFF_FFFF`) |
//! | 24 | 48 | parameters, 12 x i32 slots ([`OpParams`]; unused slots zero) |
//! | 72 | 8 | weights `(offset, len)`, u32 x 2, in elements of the Weights section (i8) |
//! | 80 | 8 | bias `(offset, len)`, in elements of the Biases section (i32); len 0 = none |
//! | 88 | 8 | quant `(offset, len)`, in elements of the QuantParams section (i32) |
//! | 96 | 8 | aux `(offset, len)`: Luts bytes (LUT) or Resample elements (i32 grid) |
//!
//! Every reference not used by a kind must be `(0, 0)`. Clamps are stored in one slot as
//! `min` in bits 0-7 and `max` in bits 8-15 (both i8). Zero points are the tensors'.
//!
//! | kind | inputs | parameter slots | refs |
//! |---|---|---|---|
//! | 1 Conv2d ([`ConvOp`]) | x | kh, kw, sh, sw, dh, dw, pad t, b, l, r, groups, clamp | weights OHWI, bias (opt), quant `(m, shift) x out_c` |
//! | 2 TransposeConv2d ([`TransposeConvOp`]) | x | kh, kw, sh, sw, 0, 0, pad t, b, l, r, 0, clamp | as Conv2d |
//! | 3 Add ([`AddOp`]) | a, b | left_shift, 0 x 10, clamp | quant `(m1, s1, m2, s2, mo, so)` |
//! | 4 Lut | x | - | aux: 256 Luts bytes |
//! | 5 MaxPool, 6 AvgPool ([`PoolOp`]) | x | kh, kw, sh, sw, pad t, b, l, r, 0 x 3, clamp | - |
//! | 7 Concat (channels) | 1-4 | - | quant `(identity, input zp, m, shift) x inputs` |
//! | 8 Upsample ([`UpsampleOp`]) | x | factor h, factor w, mode (0 nearest, 1 bilinear), align_corners | - |
//! | 9 Resample ([`ResampleOp`]) | x [, grid i32 tensor `n x oh x ow x 2`] | align_corners | quant `(m, shift)`; aux: grid in the Resample section when no grid input |
//! | 10 Softmax (channels) | x | beta multiplier, left shift, diff_min | - |
//! | 11 Argmax ([`ArgmaxOp`], channels) | x | classes `k` (0 = all `c`; `k` divides `c`, `<= 256`) | - (output u8 `n x h x w x c/k`) |
//! | 12 BevPool ([`BevPoolOp`]) | depth `N x H x W x D` (softmax), feat `N x H x W x C` [, previous `i32` accumulator] | kept points, intervals, accumulate (0/1) | quant `(m, shift)` (whole mode only); aux: tables in the BevPoolTables section (bytes) |
//! | 13 Requantize | x `i32`, zero point 0 | - | quant `(m, shift)` (output int8, same shape) |
//! | 14 ConvArgmax ([`ConvArgmaxOp`]) | x | classes `k`, logit zero point, clamp | weights OHWI `oc x 1 x 1 x ic`, bias (opt), quant `(m, shift) x oc` (output u8 `n x h x w x oc/k`) |
//!
//! In place: an op's output never shares a byte with an input, except the previous
//! accumulator of an accumulating BEV pool, the input of a LUT and either input of an add
//! ([`Op::may_overwrite`]), which may be the output's very bytes when the op is its last
//! reader (the load's sweep checks both).
//!
//! [`Model::parse`]: super::graph::Model::parse

mod add;
mod argmax;
mod bev_pool;
mod concat;
mod conv;
mod conv_argmax;
mod lut;
mod pool;
mod resample;
mod softmax;
mod transpose_conv;
mod upsample;

pub use add::AddOp;
pub use argmax::ArgmaxOp;
pub use bev_pool::BevPoolOp;
pub use conv::ConvOp;
pub(crate) use conv::PackKey;
pub use conv_argmax::{ConvArgmaxOp, TILE_BYTES as CONV_ARGMAX_TILE_BYTES};
pub use pool::PoolOp;
pub use resample::ResampleOp;
pub use transpose_conv::TransposeConvOp;
pub use upsample::UpsampleOp;

pub use resample::MAX_GRID_ROW;

use crate::kernels::softmax::SoftmaxParams;
use crate::kernels::Clamp;

use super::engine::RunCtx;
use super::graph::{Head, Model};
use crate::error::Result;

/// Bytes of one op record.
pub const OP_RECORD_LEN: usize = 104;
/// Parameter slots of an op record.
pub const PARAM_SLOTS: usize = 12;
/// Byte offset of the parameter slots in an op record.
pub const PARAMS_OFFSET: usize = 24;
/// Most inputs of one op (the temporal concatenation: current + 3 previous frames).
pub const MAX_OP_INPUTS: usize = 4;
/// An unused input slot.
pub const NO_TENSOR: u32 = u32::MAX;

/// The twelve parameter slots of an op record, as stored.
pub type RawParams = [i32; PARAM_SLOTS];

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
    /// `i32` to int8 requantization by one multiplier.
    Requantize = 13,
    /// 1x1 convolution fused with an argmax over channel groups, to u8.
    ConvArgmax = 14,
}

impl OpKind {
    /// Every kind, in value order.
    pub const ALL: [OpKind; 14] = [
        OpKind::Conv2d,
        OpKind::TransposeConv2d,
        OpKind::Add,
        OpKind::Lut,
        OpKind::MaxPool,
        OpKind::AvgPool,
        OpKind::Concat,
        OpKind::Upsample,
        OpKind::Resample,
        OpKind::Softmax,
        OpKind::Argmax,
        OpKind::BevPool,
        OpKind::Requantize,
        OpKind::ConvArgmax,
    ];

    /// The kind with value `v`.
    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u8 == v)
    }

    /// Lower-case name (`conv2d`, `bev_pool`, ...), for messages and reports.
    pub const fn name(self) -> &'static str {
        match self {
            OpKind::Conv2d => "conv2d",
            OpKind::TransposeConv2d => "transpose_conv2d",
            OpKind::Add => "add",
            OpKind::Lut => "lut",
            OpKind::MaxPool => "max_pool",
            OpKind::AvgPool => "avg_pool",
            OpKind::Concat => "concat",
            OpKind::Upsample => "upsample",
            OpKind::Resample => "resample",
            OpKind::Softmax => "softmax",
            OpKind::Argmax => "argmax",
            OpKind::BevPool => "bev_pool",
            OpKind::Requantize => "requantize",
            OpKind::ConvArgmax => "conv_argmax",
        }
    }
}

/// An op's parameters, typed (one variant per [`OpKind`]). Zero points are not here: they are
/// the tensors'.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum OpParams {
    /// [`OpKind::Conv2d`].
    Conv2d(ConvOp),
    /// [`OpKind::TransposeConv2d`].
    TransposeConv2d(TransposeConvOp),
    /// [`OpKind::Add`].
    Add(AddOp),
    /// [`OpKind::Lut`]: the table is the op's aux reference.
    Lut,
    /// [`OpKind::MaxPool`].
    MaxPool(PoolOp),
    /// [`OpKind::AvgPool`].
    AvgPool(PoolOp),
    /// [`OpKind::Concat`]: the per-input requantizations are the op's quant reference.
    Concat,
    /// [`OpKind::Upsample`].
    Upsample(UpsampleOp),
    /// [`OpKind::Resample`].
    Resample(ResampleOp),
    /// [`OpKind::Softmax`].
    Softmax(SoftmaxParams),
    /// [`OpKind::Argmax`].
    Argmax(ArgmaxOp),
    /// [`OpKind::BevPool`].
    BevPool(BevPoolOp),
    /// [`OpKind::Requantize`]: the multiplier is the op's quant reference.
    Requantize,
    /// [`OpKind::ConvArgmax`].
    ConvArgmax(ConvArgmaxOp),
}

/// What is wrong with a parameter slot (the caller adds the op's place).
pub(crate) type SlotResult<T> = core::result::Result<T, &'static str>;

/// Slot `k` as a non-negative size.
pub(crate) fn slot_usize(p: &RawParams, k: usize, what: &'static str) -> SlotResult<usize> {
    usize::try_from(p[k]).map_err(|_| what)
}

/// Errors unless the slots `from..to` are zero.
pub(crate) fn slots_zero(p: &RawParams, from: usize, to: usize) -> SlotResult<()> {
    if p[from..to].iter().any(|&v| v != 0) {
        return Err("unused parameter slot not zero");
    }
    Ok(())
}

/// A 0/1 slot as a flag.
pub(crate) fn slot_flag(p: &RawParams, k: usize, what: &'static str) -> SlotResult<bool> {
    match p[k] {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(what),
    }
}

/// A size as a slot value (sizes that do not fit are written as `-1`, which no decoder
/// accepts, so a writer cannot produce a record that reads back differently).
pub(crate) fn size_slot(v: usize) -> i32 {
    i32::try_from(v).unwrap_or(-1)
}

/// Decodes a stored clamp (`min` bits 0-7, `max` bits 8-15, other bits zero).
pub fn decode_clamp(v: i32) -> SlotResult<Clamp> {
    if (v as u32) >> 16 != 0 {
        return Err("clamp high bits set");
    }
    let c = Clamp {
        min: (v & 0xFF) as u8 as i8,
        max: ((v >> 8) & 0xFF) as u8 as i8,
    };
    if c.min > c.max {
        return Err("clamp min above max");
    }
    Ok(c)
}

/// Encodes a clamp for an op record.
pub const fn encode_clamp(c: Clamp) -> i32 {
    (c.min as u8 as i32) | ((c.max as u8 as i32) << 8)
}

impl OpParams {
    /// The kind these parameters belong to.
    pub const fn kind(&self) -> OpKind {
        match self {
            OpParams::Conv2d(_) => OpKind::Conv2d,
            OpParams::TransposeConv2d(_) => OpKind::TransposeConv2d,
            OpParams::Add(_) => OpKind::Add,
            OpParams::Lut => OpKind::Lut,
            OpParams::MaxPool(_) => OpKind::MaxPool,
            OpParams::AvgPool(_) => OpKind::AvgPool,
            OpParams::Concat => OpKind::Concat,
            OpParams::Upsample(_) => OpKind::Upsample,
            OpParams::Resample(_) => OpKind::Resample,
            OpParams::Softmax(_) => OpKind::Softmax,
            OpParams::Argmax(_) => OpKind::Argmax,
            OpParams::BevPool(_) => OpKind::BevPool,
            OpParams::Requantize => OpKind::Requantize,
            OpParams::ConvArgmax(_) => OpKind::ConvArgmax,
        }
    }

    /// The parameter slots of an op record.
    pub fn encode(&self) -> RawParams {
        match self {
            OpParams::Conv2d(p) => p.encode(),
            OpParams::TransposeConv2d(p) => p.encode(),
            OpParams::Add(p) => p.encode(),
            OpParams::MaxPool(p) | OpParams::AvgPool(p) => p.encode(),
            OpParams::Upsample(p) => p.encode(),
            OpParams::Resample(p) => p.encode(),
            OpParams::Softmax(p) => softmax::encode(p),
            OpParams::Argmax(p) => p.encode(),
            OpParams::BevPool(p) => p.encode(),
            OpParams::ConvArgmax(p) => p.encode(),
            OpParams::Lut | OpParams::Concat | OpParams::Requantize => [0; PARAM_SLOTS],
        }
    }

    /// Reads the parameter slots of a `kind` record: every slot in range, unused slots zero
    /// (the graph-level rules are the kind's `check`). The error says which rule.
    pub fn decode(kind: OpKind, p: &RawParams) -> core::result::Result<Self, &'static str> {
        Ok(match kind {
            OpKind::Conv2d => OpParams::Conv2d(ConvOp::decode(p)?),
            OpKind::TransposeConv2d => OpParams::TransposeConv2d(TransposeConvOp::decode(p)?),
            OpKind::Add => OpParams::Add(AddOp::decode(p)?),
            OpKind::Lut => {
                slots_zero(p, 0, PARAM_SLOTS)?;
                OpParams::Lut
            }
            OpKind::MaxPool => OpParams::MaxPool(PoolOp::decode(p)?),
            OpKind::AvgPool => OpParams::AvgPool(PoolOp::decode(p)?),
            OpKind::Concat => {
                slots_zero(p, 0, PARAM_SLOTS)?;
                OpParams::Concat
            }
            OpKind::Upsample => OpParams::Upsample(UpsampleOp::decode(p)?),
            OpKind::Resample => OpParams::Resample(ResampleOp::decode(p)?),
            OpKind::Softmax => OpParams::Softmax(softmax::decode(p)?),
            OpKind::Argmax => OpParams::Argmax(ArgmaxOp::decode(p)?),
            OpKind::BevPool => OpParams::BevPool(BevPoolOp::decode(p)?),
            OpKind::Requantize => {
                slots_zero(p, 0, PARAM_SLOTS)?;
                OpParams::Requantize
            }
            OpKind::ConvArgmax => OpParams::ConvArgmax(ConvArgmaxOp::decode(p)?),
        })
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
    /// No reference.
    pub const NONE: Self = Self { offset: 0, len: 0 };

    /// The elements of `data` this reference names, `None` when out of bounds.
    pub fn get<'d, T>(&self, data: &'d [T]) -> Option<&'d [T]> {
        data.get(self.offset..self.offset.checked_add(self.len)?)
    }

    /// `(0, 0)`.
    pub fn is_none(&self) -> bool {
        *self == Self::NONE
    }
}

/// A decoded op record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Op {
    /// Typed parameters (their variant is the kind).
    pub params: OpParams,
    /// Head.
    pub head: Head,
    /// Inputs used.
    pub n_inputs: usize,
    /// Input tensor indices (the first `n_inputs`).
    pub inputs: [usize; MAX_OP_INPUTS],
    /// Output tensor index.
    pub output: usize,
    /// Weights reference (Weights, i8).
    pub weights: DataRef,
    /// Bias reference (Biases, i32).
    pub bias: DataRef,
    /// Quantization reference (QuantParams, i32).
    pub quant: DataRef,
    /// Auxiliary reference (Luts bytes, Resample i32 or BevPoolTables bytes).
    pub aux: DataRef,
}

/// Which data references a kind uses (every other one must be `(0, 0)`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Refs {
    pub weights: bool,
    pub bias: bool,
    pub quant: bool,
    pub aux: bool,
}

impl Refs {
    pub const NONE: Self = Self {
        weights: false,
        bias: false,
        quant: false,
        aux: false,
    };
    pub const QUANT: Self = Self {
        quant: true,
        ..Self::NONE
    };
    pub const AUX: Self = Self {
        aux: true,
        ..Self::NONE
    };
    pub const QUANT_AUX: Self = Self {
        quant: true,
        aux: true,
        ..Self::NONE
    };
    pub const CONV: Self = Self {
        weights: true,
        bias: true,
        quant: true,
        aux: false,
    };
}

impl Op {
    /// The kind.
    pub const fn kind(&self) -> OpKind {
        self.params.kind()
    }

    /// Whether this op may write its output over tensor `t`, one of its inputs (the output
    /// then is that input's very bytes): the previous accumulator of an accumulating BEV
    /// pool, the input of a LUT, either input of an add; `false` for every other op and
    /// tensor.
    pub fn may_overwrite(&self, t: usize) -> bool {
        match &self.params {
            OpParams::BevPool(p) => p.in_place_input(self) == Some(t),
            OpParams::Lut => self.inputs[0] == t,
            OpParams::Add(_) => self.input_list().contains(&t),
            _ => false,
        }
    }

    /// The used input indices.
    pub fn input_list(&self) -> &[usize] {
        &self.inputs[..self.n_inputs.min(MAX_OP_INPUTS)]
    }

    /// Errors unless the op has `lo..=hi` inputs.
    pub(crate) fn want_inputs(&self, lo: usize, hi: usize) -> SlotResult<()> {
        if self.n_inputs < lo || self.n_inputs > hi {
            return Err("wrong number of inputs for the kind");
        }
        Ok(())
    }

    /// Errors when a reference the kind does not use is not `(0, 0)`.
    pub(crate) fn want_refs(&self, r: Refs) -> SlotResult<()> {
        let ok = |d: &DataRef, used: bool| used || d.is_none();
        if ok(&self.weights, r.weights)
            && ok(&self.bias, r.bias)
            && ok(&self.quant, r.quant)
            && ok(&self.aux, r.aux)
        {
            return Ok(());
        }
        Err("a data reference its kind does not use is set")
    }

    /// The record bytes (the blob writer's side of [`Op::decode_record`]). Indices and
    /// references that do not fit `u32` are an error.
    pub fn encode_record(&self) -> core::result::Result<[u8; OP_RECORD_LEN], &'static str> {
        let mut r = [0u8; OP_RECORD_LEN];
        if self.n_inputs == 0 || self.n_inputs > MAX_OP_INPUTS {
            return Err("op input count not in [1, 4]");
        }
        r[0] = self.kind() as u8;
        r[1] = self.head as u8;
        r[2] = self.n_inputs as u8;
        let u = |v: usize| u32::try_from(v).map_err(|_| "index or reference does not fit u32");
        let mut put = |at: usize, v: u32| r[at..at + 4].copy_from_slice(&v.to_le_bytes());
        put(4, u(self.output)?);
        for k in 0..MAX_OP_INPUTS {
            let v = if k < self.n_inputs {
                u(self.inputs[k])?
            } else {
                NO_TENSOR
            };
            put(8 + 4 * k, v);
        }
        for (k, v) in self.params.encode().into_iter().enumerate() {
            put(PARAMS_OFFSET + 4 * k, v as u32);
        }
        for (k, d) in [self.weights, self.bias, self.quant, self.aux]
            .iter()
            .enumerate()
        {
            put(72 + 8 * k, u(d.offset)?);
            put(76 + 8 * k, u(d.len)?);
        }
        Ok(r)
    }

    /// [`Op::decode_record`] of the record at schedule position `step`, its error placed at
    /// the op (or, for an unknown kind byte, a plain graph rule: there is no kind to name).
    pub(crate) fn decode_at(r: &[u8], tensor_count: usize, step: usize) -> Result<Self> {
        Op::decode_record(r, tensor_count).map_err(|what| {
            let e = super::graph::rule(what);
            match r.first().and_then(|&k| OpKind::from_u8(k)) {
                Some(kind) => e.at_op(step, kind),
                None => e,
            }
        })
    }

    /// Decodes an op record of a graph with `tensor_count` tensors: known kind and head,
    /// input count in range, indices in range, unused input slots `0xFFFF_FFFF`, parameter
    /// slots per [`OpParams::decode`]. References are bounds-checked by the kind's check.
    pub fn decode_record(
        r: &[u8],
        tensor_count: usize,
    ) -> core::result::Result<Self, &'static str> {
        if r.len() != OP_RECORD_LEN {
            return Err("op record length");
        }
        let w = |at: usize| u32::from_le_bytes([r[at], r[at + 1], r[at + 2], r[at + 3]]);
        let kind = OpKind::from_u8(r[0]).ok_or("unknown op kind")?;
        let head = Head::from_u8(r[1]).ok_or("unknown head")?;
        let n_inputs = usize::from(r[2]);
        if n_inputs == 0 || n_inputs > MAX_OP_INPUTS || r[3] != 0 {
            return Err("input count not in [1, 4] or reserved byte set");
        }
        let idx = |v: u32| -> core::result::Result<usize, &'static str> {
            let i = usize::try_from(v).map_err(|_| "tensor index out of range")?;
            if i >= tensor_count {
                return Err("tensor index out of range");
            }
            Ok(i)
        };
        let output = idx(w(4))?;
        let mut inputs = [0usize; MAX_OP_INPUTS];
        for (k, slot) in inputs.iter_mut().enumerate() {
            let v = w(8 + 4 * k);
            if k < n_inputs {
                *slot = idx(v)?;
            } else if v != NO_TENSOR {
                return Err("unused input slot not 0xFFFFFFFF");
            }
        }
        let mut raw = [0i32; PARAM_SLOTS];
        for (k, p) in raw.iter_mut().enumerate() {
            *p = w(PARAMS_OFFSET + 4 * k) as i32;
        }
        let params = OpParams::decode(kind, &raw)?;
        let dref = |at: usize| -> core::result::Result<DataRef, &'static str> {
            let u = |v: u32| usize::try_from(v).map_err(|_| "reference does not fit usize");
            Ok(DataRef {
                offset: u(w(at))?,
                len: u(w(at + 4))?,
            })
        };
        Ok(Op {
            params,
            head,
            n_inputs,
            inputs,
            output,
            weights: dref(72)?,
            bias: dref(80)?,
            quant: dref(88)?,
            aux: dref(96)?,
        })
    }
}

/// The checked operands of a convolution-like op (conv, transposed conv): one `i8` input and
/// output, weights, optional bias, per-channel multipliers decoded into the caller's storage.
pub(crate) struct ConvOperands<'a, 'm> {
    /// Input record.
    pub x: crate::exec::TensorDesc,
    /// Output record.
    pub y: crate::exec::TensorDesc,
    /// OHWI weights.
    pub weights: &'a [i8],
    /// Bias.
    pub bias: Option<&'a [i32]>,
    /// Requantization.
    pub requant: crate::kernels::Requant<'m>,
}

/// [`ConvOperands`] of `op`; `validate` at load (kinds, references, multipliers), not at run.
pub(crate) fn conv_operands<'a, 'm>(
    m: &Model<'a>,
    op: &Op,
    clamp: Clamp,
    storage: &'m mut [crate::fixed_point::QuantizedMultiplier; super::graph::MAX_CHANNELS],
    validate: bool,
) -> Result<ConvOperands<'a, 'm>> {
    if validate {
        op.want_inputs(1, 1).map_err(super::graph::rule)?;
        op.want_refs(Refs::CONV).map_err(super::graph::rule)?;
    }
    let x = m.i8_tensor(op.inputs[0])?;
    let y = m.i8_tensor(op.output)?;
    let requant = m.requant(op, clamp, y.zero_point, storage, validate)?;
    Ok(ConvOperands {
        x,
        y,
        weights: m.weights(op)?,
        bias: m.bias(op)?,
        requant,
    })
}

/// Checks op `op` against the graph (shapes, element types, references, quantization): the
/// kind's own rules. Returns the conv scratch (`i16`s) it needs on the dispatch path.
/// Runs an elementwise op on the workers of a threaded run: `f(range, out)` for element
/// ranges of the output (costed at 32 work units an element: a table look-up or an add's
/// requantizations, measured about as slow as 32 multiply-accumulates of the conv). `None`
/// when the run is not split (no workers, or too little work): the caller runs it whole.
/// `f` must check nothing about lengths that the caller has not (inputs as long as `out`).
#[cfg(feature = "threads")]
pub(super) fn split_elementwise<F>(r: &mut RunCtx<'_, '_>, f: F) -> Option<Result<()>>
where
    F: Fn(core::ops::Range<usize>, &mut [i8]) -> Result<()> + Sync,
{
    let RunCtx { par, out, .. } = r;
    let par = par.as_mut()?;
    let n = out.len();
    let parts = par.parts(n, (n as u64).saturating_mul(32));
    if parts <= 1 {
        return None;
    }
    Some(par.run(parts, n, 1, out, (), |_| Ok(()), |e, o, _| f(e, o)))
}

pub(crate) fn check(m: &Model<'_>, op: &Op) -> Result<usize> {
    match &op.params {
        OpParams::Conv2d(p) => p.check(m, op),
        OpParams::TransposeConv2d(p) => p.check(m, op),
        OpParams::Add(p) => p.check(m, op),
        OpParams::Lut => lut::check(m, op),
        OpParams::MaxPool(p) | OpParams::AvgPool(p) => p.check(m, op),
        OpParams::Concat => concat::check(m, op),
        OpParams::Upsample(p) => p.check(m, op),
        OpParams::Resample(p) => p.check(m, op),
        OpParams::Softmax(p) => softmax::check(p, m, op),
        OpParams::Argmax(p) => p.check(m, op),
        OpParams::BevPool(p) => p.check(m, op),
        OpParams::Requantize => bev_pool::requantize::check(m, op),
        OpParams::ConvArgmax(p) => p.check(m, op),
    }
}

/// Runs op `op` (validated at load) over the arena views of `r`.
pub(crate) fn run(r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
    match &op.params {
        OpParams::Conv2d(p) => p.run(r, op),
        OpParams::TransposeConv2d(p) => p.run(r, op),
        OpParams::Add(p) => p.run(r, op),
        OpParams::Lut => lut::run(r, op),
        OpParams::MaxPool(p) => p.run_max(r, op),
        OpParams::AvgPool(p) => p.run_avg(r, op),
        OpParams::Concat => concat::run(r, op),
        OpParams::Upsample(p) => p.run(r, op),
        OpParams::Resample(p) => p.run(r, op),
        OpParams::Softmax(p) => softmax::run(p, r, op),
        OpParams::Argmax(p) => p.run(r, op),
        OpParams::BevPool(p) => p.run(r, op),
        OpParams::Requantize => bev_pool::requantize::run(r, op),
        OpParams::ConvArgmax(p) => p.run(r, op),
    }
}
