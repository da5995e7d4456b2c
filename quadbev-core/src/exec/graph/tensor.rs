//! Tensor records: the Tensors section's 40-byte records, decoded and checked once at load
//! into caller storage ([`TensorEntry`]).

use crate::error::{checked_product, Error, Result};
use crate::kernels::Nhwc;
use crate::model::format::read_u32;

/// Bytes of one tensor record.
pub const TENSOR_RECORD_LEN: usize = 40;

pub(super) const FLAG_PERSISTENT: u8 = 1;
pub(super) const FLAG_EXTERNAL: u8 = 2;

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

    /// Lower-case name.
    pub const fn name(self) -> &'static str {
        match self {
            Elem::I8 => "i8",
            Elem::U8 => "u8",
            Elem::I32 => "i32",
        }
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
    /// A graph input read in place from the caller's buffer (a camera image where the camera
    /// left it): no arena bytes, offset 0; `len` is the bytes the caller passes.
    pub external: bool,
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
    /// The arena byte range (empty for an external input, which has no arena bytes).
    pub fn range(&self) -> core::ops::Range<usize> {
        if self.external {
            return 0..0;
        }
        // offset + len <= arena_bytes was checked on load.
        self.offset..self.offset.saturating_add(self.len)
    }

    /// Bytes the tensor takes in the arena (0 for an external input).
    pub fn arena_len(&self) -> usize {
        if self.external {
            0
        } else {
            self.len
        }
    }

    /// Whether the two tensors share an arena byte.
    pub fn overlaps(&self, other: &TensorDesc) -> bool {
        !self.external
            && !other.external
            && self.len > 0
            && other.len > 0
            && self.offset < other.offset.saturating_add(other.len)
            && other.offset < self.offset.saturating_add(self.len)
    }

    /// Decodes and checks record `bytes` (every rule of the Tensors section) for an arena of
    /// `arena_bytes`. The error says which rule (the caller adds the tensor index).
    pub(super) fn decode(r: &[u8], arena_bytes: usize) -> Result<Self> {
        let bad = |what| Error::BlobSection {
            kind: crate::model::SectionKind::Tensors as u32,
            what,
        };
        if r.len() != TENSOR_RECORD_LEN {
            return Err(bad("record length"));
        }
        let w = |k: usize| read_u32(r, k).ok_or(bad("record"));
        let us = |v: u32| usize::try_from(v).map_err(|_| Error::SizeOverflow("u32 field"));
        let shape = Nhwc::new(us(w(0)?)?, us(w(4)?)?, us(w(8)?)?, us(w(12)?)?);
        shape.check_nonzero("tensor shape")?;
        let elem = Elem::from_u8(r[16]).ok_or(bad("unknown element type"))?;
        if r[17] & !(FLAG_PERSISTENT | FLAG_EXTERNAL) != 0
            || r[18] != 0
            || r[19] != 0
            || w(36)? != 0
        {
            return Err(bad("unknown flag or reserved bits"));
        }
        let persistent = r[17] & FLAG_PERSISTENT != 0;
        let external = r[17] & FLAG_EXTERNAL != 0;
        if external && (persistent || elem == Elem::I32) {
            return Err(bad("external tensor persistent or i32"));
        }
        let scale = f32::from_bits(w(20)?);
        if !(scale.is_finite() && scale > 0.0) {
            return Err(bad("scale not finite and > 0"));
        }
        let zero_point = w(24)? as i32;
        let zp_ok = match elem {
            Elem::I8 => (-128..=127).contains(&zero_point),
            Elem::U8 | Elem::I32 => zero_point == 0,
        };
        if !zp_ok {
            return Err(bad("zero point out of range for the element type"));
        }
        let offset = us(w(28)?)?;
        let len = us(w(32)?)?;
        let want = checked_product(
            &[shape.n, shape.h, shape.w, shape.c, elem.size()],
            "tensor bytes",
        )?;
        if len != want {
            return Err(bad("length differs from the shape's"));
        }
        if !offset.is_multiple_of(elem.size()) {
            return Err(bad("offset not aligned to the element size"));
        }
        if external && offset != 0 {
            return Err(bad("external tensor with an arena offset"));
        }
        let end = offset
            .checked_add(len)
            .ok_or(Error::SizeOverflow("tensor end"))?;
        // An external input has no arena bytes: its length is the caller's buffer's.
        if !external && end > arena_bytes {
            return Err(bad("tensor outside the arena"));
        }
        Ok(TensorDesc {
            shape,
            elem,
            persistent,
            external,
            scale,
            zero_point,
            offset,
            len,
        })
    }
}

/// No producer / not read.
pub(super) const NONE: u32 = u32::MAX;

/// One tensor as a loaded [`Model`](super::Model) keeps it: the checked record and what the
/// schedule does with it (computed once at load). Caller storage: one per tensor.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TensorEntry {
    pub(super) desc: TensorDesc,
    /// Step of the op that writes it, [`NONE`] for none.
    pub(super) producer: u32,
    /// Head value of that op.
    pub(super) producer_head: u8,
    /// Last step that reads it (or the end of the frame for head outputs and carry
    /// sources), [`NONE`] for never read.
    pub(super) last: u32,
    /// Position among the tensors in arena order (offset, then index).
    pub(super) rank: u16,
    /// A graph input.
    pub(super) input: bool,
}

impl TensorEntry {
    /// A blank entry (storage initialiser).
    pub const EMPTY: Self = Self {
        desc: TensorDesc {
            shape: Nhwc {
                n: 0,
                h: 0,
                w: 0,
                c: 0,
            },
            elem: Elem::I8,
            persistent: false,
            external: false,
            scale: 1.0,
            zero_point: 0,
            offset: 0,
            len: 0,
        },
        producer: NONE,
        producer_head: 0,
        last: NONE,
        rank: 0,
        input: false,
    };
}

impl Default for TensorEntry {
    fn default() -> Self {
        Self::EMPTY
    }
}
