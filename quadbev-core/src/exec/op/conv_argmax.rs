//! [`OpKind::ConvArgmax`](super::OpKind::ConvArgmax): a 1x1 convolution (a per-pixel linear
//! layer) fused with an argmax over each group of `classes` consecutive output channels, into
//! a `u8` tensor of class indices. The occupancy head's classifier: the logits
//! (`nz * classes` per cell) are never materialised, only one class per voxel.
//!
//! # Same bytes as the unfused pair
//!
//! The logits of a tile of output rows are computed exactly as [`OpKind::Conv2d`] computes
//! them (same kernel path, bias, per-channel multipliers, the stored logit zero point and
//! clamp: the int8 codes the unfused graph would hold), into a tile buffer, then each group's
//! argmax is taken on the codes with ties to the lowest class, as
//! [`crate::decode::occ::decode_occ`] takes it on the logits tensor. So the class of every
//! voxel is the one the decoder computes from the unfused model's logits, byte for byte.
//!
//! # Memory
//!
//! The tile is `rows x w x oc` codes, where `rows` is the largest divisor of the input's
//! `n * h` rows keeping it within [`TILE_BYTES`] (one row at least): every tile has the same
//! geometry, so the weights are packed once per op. It lives at the end of the conv scratch
//! (the op's load check adds it to the conv's own need), the packing and band before it.
//!
//! [`OpKind::Conv2d`]: super::OpKind::Conv2d

use super::{decode_clamp, encode_clamp, size_slot, slot_usize, slots_zero, Op, RawParams};
use super::{Refs, SlotResult};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{rule, Elem, Model, MAX_CHANNELS};
use crate::fixed_point::QuantizedMultiplier;
use crate::kernels::axis::AxisLayout;
use crate::kernels::conv::{check_bias, check_weights, Conv2dParams, ConvGeometry};
use crate::kernels::conv_dispatch::{carve, conv2d, ConvScratch, ConvWeights};
use crate::kernels::table::Target;
use crate::kernels::{self, Clamp, Nhwc, Requant};

/// Most bytes of logit codes one tile holds (a tile is at least one row whatever its size).
pub const TILE_BYTES: usize = 16 * 1024;

/// Fused classifier parameters as stored (slots: classes, logit zero point, clamp).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConvArgmaxOp {
    /// Classes per group: divides the output channels, `1..=256`.
    pub classes: usize,
    /// Zero point of the logit codes (the unfused conv's output zero point), `-128..=127`.
    pub logit_zero_point: i32,
    /// Clamp of the logit codes.
    pub clamp: Clamp,
}

/// The shapes of one op: the tile geometry, tiles, logit channels and groups.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Tiling {
    /// Geometry of one tile (`1 x rows x w x ic` to `1 x rows x w x oc`).
    pub geom: ConvGeometry,
    /// Tiles (`n * h / rows`).
    pub tiles: usize,
    /// Bytes of one tile of codes.
    pub tile_bytes: usize,
    /// Class indices one tile writes (`rows * w * groups`).
    pub tile_out: usize,
}

impl Tiling {
    /// `i16`s of the tile buffer.
    fn tile_i16s(&self) -> usize {
        self.tile_bytes.div_ceil(2)
    }
}

impl ConvArgmaxOp {
    pub(super) fn encode(&self) -> RawParams {
        let mut p = [0; 12];
        p[0] = size_slot(self.classes);
        p[1] = self.logit_zero_point;
        p[2] = encode_clamp(self.clamp);
        p
    }

    pub(super) fn decode(p: &RawParams) -> SlotResult<Self> {
        slots_zero(p, 3, 12)?;
        let logit_zero_point = p[1];
        if !(-128..=127).contains(&logit_zero_point) {
            return Err("conv argmax logit zero point outside int8");
        }
        Ok(Self {
            classes: slot_usize(p, 0, "negative conv argmax classes")?,
            logit_zero_point,
            clamp: decode_clamp(p[2])?,
        })
    }

    /// The 1x1 convolution's parameters for an input with `input_zero_point`.
    fn kernel(input_zero_point: i32) -> Conv2dParams {
        Conv2dParams {
            input_zero_point,
            ..Conv2dParams::square(1)
        }
    }

    /// The tiling of `op` in `m` (shapes and element types checked).
    pub(crate) fn tiling(&self, m: &Model<'_>, op: &Op) -> Result<Tiling> {
        let x = m.i8_tensor(op.inputs[0])?;
        let y = m.tensor(op.output)?;
        if y.elem != Elem::U8 {
            return Err(rule("conv argmax output is not a u8 tensor"));
        }
        let k = self.classes;
        if k == 0 || k > 256 {
            return Err(rule("conv argmax classes not in 1..=256"));
        }
        let ic = x.shape.c;
        let oc = y
            .shape
            .c
            .checked_mul(k)
            .ok_or(Error::SizeOverflow("conv argmax channels"))?;
        if (x.shape.n, x.shape.h, x.shape.w) != (y.shape.n, y.shape.h, y.shape.w) {
            return Err(Error::ShapeMismatch("conv argmax output"));
        }
        let rows = x
            .shape
            .n
            .checked_mul(x.shape.h)
            .ok_or(Error::SizeOverflow("conv argmax rows"))?;
        let row_bytes = x
            .shape
            .w
            .checked_mul(oc)
            .ok_or(Error::SizeOverflow("conv argmax tile"))?;
        if rows == 0 || row_bytes == 0 {
            return Err(Error::ZeroDimension("conv argmax tensor"));
        }
        // The largest divisor of the rows that keeps the tile within TILE_BYTES (at least 1).
        let most = (TILE_BYTES / row_bytes).clamp(1, rows);
        let per = (1..=most).rev().find(|r| rows % r == 0).unwrap_or(1);
        let tx = Nhwc::new(1, per, x.shape.w, ic);
        let ty = Nhwc::new(1, per, x.shape.w, oc);
        let geom = Self::kernel(x.zero_point).geometry(tx, ty)?;
        Ok(Tiling {
            geom,
            tiles: rows / per,
            tile_bytes: per * row_bytes,
            tile_out: per * x.shape.w * y.shape.c,
        })
    }

    /// Conv scratch `i16`s of `op` for `target`: the tile conv's need on that target plus the
    /// tile buffer.
    pub(crate) fn scratch_for(&self, m: &Model<'_>, op: &Op, target: Target) -> Result<usize> {
        let t = self.tiling(m, op)?;
        crate::kernels::table::conv_scratch_i16_for(&t.geom, m.conv_band_rows(), target)?
            .checked_add(t.tile_i16s())
            .ok_or(Error::SizeOverflow("conv argmax scratch"))
    }

    fn requant<'q>(
        &self,
        m: &Model<'_>,
        op: &Op,
        oc: usize,
        qm: &'q mut [QuantizedMultiplier; MAX_CHANNELS],
        validate: bool,
    ) -> Result<Requant<'q>> {
        m.requant_channels(op, oc, self.clamp, self.logit_zero_point, qm, validate)
    }

    pub(super) fn check(&self, m: &Model<'_>, op: &Op) -> Result<usize> {
        op.want_inputs(1, 1).map_err(rule)?;
        op.want_refs(Refs::CONV).map_err(rule)?;
        let t = self.tiling(m, op)?;
        let oc = t.geom.output.c;
        let mut qm = [QuantizedMultiplier::ZERO; MAX_CHANNELS];
        let rq = self.requant(m, op, oc, &mut qm, true)?;
        check_weights(m.weights(op)?, t.geom.weights_len)?;
        check_bias(m.bias(op)?, oc)?;
        rq.check(oc)?;
        self.scratch_for(m, op, Target::current())
    }

    pub(super) fn run(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let t = self.tiling(&r.model, op)?;
        let oc = t.geom.output.c;
        let mut qm = [QuantizedMultiplier::ZERO; MAX_CHANNELS];
        let rq = self.requant(&r.model, op, oc, &mut qm, false)?;
        let (w, b) = (r.model.weights(op)?, r.model.bias(op)?);
        let xin = r.input(op, 0)?.1;
        let k = self.classes;
        let out_len = t
            .tiles
            .checked_mul(t.tile_out)
            .ok_or(Error::SizeOverflow("conv argmax output"))?;
        crate::error::check_len("conv argmax output", out_len, r.out.len())?;
        // The tile writes the end of the scratch: a later conv must not take what is there
        // for its packing.
        *r.packed = None;
        let tile_at = r
            .scratch
            .len()
            .checked_sub(t.tile_i16s())
            .ok_or(Error::BufferLength {
                what: "conv argmax scratch",
                expected: t.tile_i16s(),
                actual: r.scratch.len(),
            })?;
        let (conv_scratch, tile) = r.scratch.split_at_mut(tile_at);
        let tile = tile_codes(tile, t.tile_bytes)?;
        let g = t.geom;
        let in_tile = g.input_len;
        if r.reference {
            for (i, out) in r.out.chunks_exact_mut(t.tile_out).enumerate() {
                let xs = tile_input(xin, i, in_tile)?;
                kernels::conv::conv2d_reference(&g.params, g.input, xs, w, b, &rq, g.output, tile)?;
                classes_of(tile, k, out)?;
            }
            return Ok(());
        }
        let path = r.kernels.conv_path(&g);
        let need = ConvWeights::packed_len(&g, path)?;
        let (storage, scratch) = carve(conv_scratch, path, need)?;
        let packed = ConvWeights::pack(&g, path, w, storage)?;
        let one = |i: usize, out: &mut [i8], tile: &mut [i8], sc: ConvScratch<'_>| {
            let xs = tile_input(xin, i, in_tile)?;
            conv2d(g.input, xs, &packed, b, &rq, g.output, tile, sc)?;
            classes_of(tile, k, out)
        };
        #[cfg(feature = "threads")]
        if let Some(par) = r.par.as_mut() {
            let work = (g.output_len as u64)
                .saturating_mul(g.depth as u64)
                .saturating_mul(t.tiles as u64);
            let parts = par.parts(t.tiles, work);
            if parts > 1 {
                let tile_i16s = t.tile_i16s();
                let tile_bytes = t.tile_bytes;
                // Worker 0 runs on what the packing left of the engine's scratch and the
                // engine's tile; the others on their own scratch, tile at its end.
                let first = (scratch, tile);
                return par.run(
                    parts,
                    t.tiles,
                    t.tile_out,
                    r.out,
                    first,
                    |s: &mut [i16]| {
                        let at = s.len().checked_sub(tile_i16s).ok_or(Error::BufferLength {
                            what: "conv argmax worker scratch",
                            expected: tile_i16s,
                            actual: s.len(),
                        })?;
                        let (band, tile) = s.split_at_mut(at);
                        Ok((
                            super::conv::worker_scratch(path, band)?,
                            tile_codes(tile, tile_bytes)?,
                        ))
                    },
                    |range, out, (sc, tile)| {
                        for (i, o) in range.zip(out.chunks_exact_mut(t.tile_out)) {
                            let sc = ConvScratch {
                                i16s: &mut *sc.i16s,
                                u8s: &mut *sc.u8s,
                            };
                            one(i, o, tile, sc)?;
                        }
                        Ok(())
                    },
                );
            }
        }
        for (i, out) in r.out.chunks_exact_mut(t.tile_out).enumerate() {
            let sc = ConvScratch {
                i16s: &mut *scratch.i16s,
                u8s: &mut *scratch.u8s,
            };
            one(i, out, tile, sc)?;
        }
        Ok(())
    }
}

/// The first `bytes` bytes of the `i16` tile region, as codes.
fn tile_codes(tile: &mut [i16], bytes: usize) -> Result<&mut [i8]> {
    let all: &mut [i8] = bytemuck::try_cast_slice_mut(tile)
        .map_err(|_| Error::InvalidParameter("conv argmax tile byte view"))?;
    let len = all.len();
    all.get_mut(..bytes).ok_or(Error::BufferLength {
        what: "conv argmax tile",
        expected: bytes,
        actual: len,
    })
}

/// Input rows of tile `i` (`len` codes each tile).
fn tile_input(x: &[i8], i: usize, len: usize) -> Result<&[i8]> {
    let at = i
        .checked_mul(len)
        .ok_or(Error::SizeOverflow("conv argmax input"))?;
    x.get(at..at.saturating_add(len))
        .ok_or(Error::InvalidParameter(
            "conv argmax input shorter than its tiles",
        ))
}

/// The argmax class of every group of `k` codes of `tile` into `out` (ties to the lowest).
fn classes_of(tile: &[i8], k: usize, out: &mut [i8]) -> Result<()> {
    let out: &mut [u8] = bytemuck::cast_slice_mut(out);
    kernels::argmax::argmax_u8(tile, AxisLayout::new(out.len(), k, 1), out)
}
