//! The transposed convolution as `stride_h x stride_w` phase convolutions on the fast conv
//! paths ([`super::conv_dispatch`]).
//!
//! Output row `oy = m s + r` is reached only by the kernel rows `ky = k0 + j s` with
//! `k0 = (r + pad_top) mod s`, from input row `iy = m + c - j` (`c = (r + pad_top - k0) / s`).
//! Read with `t = T - 1 - j` that is a stride-1 correlation: `iy = m - p + t` with the `T`
//! taps reversed and a padding `p = T - 1 - c` of its own above (and what makes `count` rows
//! below). Likewise the columns. So each phase `(r_y, r_x)` is an ordinary convolution of the
//! whole input with a `T_y x T_x` kernel gathered from the layer's weights, writing every
//! `s_h`-th output row and `s_w`-th column: the same integer products as the reference,
//! summed exactly in `i32` (the depth is at most the layer's, which is within
//! `MAX_KERNEL_DEPTH`), the same bias and per-channel requantization, hence the reference's
//! bytes whichever conv path runs it.
//!
//! Up to [`MAX_PHASES`] phases (the lane head's x2 upsampling has 4). A layer with more, or
//! with a phase without taps, without output rows, or that would need a negative padding,
//! has no decomposition ([`Phases::of`] is `None`) and keeps the plain kernel
//! ([`super::transpose_conv`]). A phase's output rows are computed a band at a time into a
//! scratch band and scattered into their rows and columns of the output.

use core::ops::Range;

use super::conv::{Conv2dParams, ConvGeometry, Padding};
use super::conv_dispatch::{
    carve, conv2d_rows, conv_scratch_len, ConvPath, ConvScratch, ConvWeights, I32_ALIGN_SLACK,
};
use super::transpose_conv::TransposeConv2dParams;
use super::{Nhwc, Requant};
use crate::error::{check_len, checked_product, Error, Result};

/// The error of a byte view of the scratch (an `i16` slice always has one).
fn view(_: bytemuck::PodCastError) -> Error {
    Error::InvalidParameter("transpose conv phase scratch byte view")
}

/// Phases a decomposition may have (strides up to 2 x 2, or 1 x 4 / 4 x 1, ...).
pub const MAX_PHASES: usize = 4;

/// One axis of a phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Axis {
    /// The phase `r` (output index mod stride).
    r: usize,
    /// First kernel index of the phase.
    k0: usize,
    /// Its taps `T`.
    taps: usize,
    /// Padding before and after of the phase's correlation.
    pad: (usize, usize),
    /// Output indices of the phase (`m` in `0..count`).
    count: usize,
}

impl Axis {
    /// The phase `r` of an axis of `size_in` inputs, `size_out` outputs, kernel `k`, stride
    /// `s` and padding `pad` before; `None` when it has no taps, no outputs, or a negative
    /// padding.
    fn new(
        size_in: usize,
        size_out: usize,
        k: usize,
        s: usize,
        pad: usize,
        r: usize,
    ) -> Option<Self> {
        let rp = r.checked_add(pad)?;
        let k0 = rp % s;
        if k0 >= k || r >= size_out {
            return None;
        }
        let taps = (k - 1 - k0) / s + 1;
        let count = (size_out - r).div_ceil(s);
        let c = (rp - k0) / s;
        let before = (taps - 1).checked_sub(c)?;
        let after = (count - 1 + taps).checked_sub(size_in.checked_add(before)?)?;
        Some(Self {
            r,
            k0,
            taps,
            pad: (before, after),
            count,
        })
    }

    /// The layer's kernel index of phase tap `t`.
    fn tap(&self, t: usize, s: usize) -> usize {
        self.k0 + (self.taps - 1 - t) * s
    }

    /// Phase outputs `m` with `m s + r < o`, at most `count`.
    fn before(&self, o: usize, s: usize) -> usize {
        if o <= self.r {
            0
        } else {
            (o - self.r).div_ceil(s).min(self.count)
        }
    }
}

/// One phase: which output rows and columns it writes and its convolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phase {
    y: Axis,
    x: Axis,
    /// The phase's convolution: the layer's input, output `n x count_y x count_x x out_c`.
    pub geom: ConvGeometry,
}

/// The phases of a transposed convolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phases {
    params: TransposeConv2dParams,
    output: Nhwc,
    list: [Option<Phase>; MAX_PHASES],
}

impl Phases {
    /// The decomposition of `params` from `input` to `output` (checked against the
    /// parameters' output shape), or `None` (see the module doc).
    pub fn of(params: &TransposeConv2dParams, input: Nhwc, output: Nhwc) -> Result<Option<Self>> {
        if params.output_shape(input, output.c)? != output {
            return Err(Error::ShapeMismatch("transpose conv output shape"));
        }
        let p = params;
        let n = p.stride_h.checked_mul(p.stride_w);
        if n.is_none_or(|n| n > MAX_PHASES) {
            return Ok(None);
        }
        let mut list = [None; MAX_PHASES];
        for ry in 0..p.stride_h {
            for rx in 0..p.stride_w {
                let y = Axis::new(input.h, output.h, p.kernel_h, p.stride_h, p.padding.top, ry);
                let x = Axis::new(
                    input.w,
                    output.w,
                    p.kernel_w,
                    p.stride_w,
                    p.padding.left,
                    rx,
                );
                let (Some(y), Some(x)) = (y, x) else {
                    return Ok(None);
                };
                let conv = Conv2dParams {
                    kernel_h: y.taps,
                    kernel_w: x.taps,
                    padding: Padding {
                        top: y.pad.0,
                        bottom: y.pad.1,
                        left: x.pad.0,
                        right: x.pad.1,
                    },
                    input_zero_point: p.input_zero_point,
                    ..Conv2dParams::square(1)
                };
                let out = Nhwc::new(input.n, y.count, x.count, output.c);
                list[ry * p.stride_w + rx] = Some(Phase {
                    y,
                    x,
                    geom: conv.geometry(input, out)?,
                });
            }
        }
        Ok(Some(Self {
            params: *p,
            output,
            list,
        }))
    }

    /// The phases.
    pub fn iter(&self) -> impl Iterator<Item = &Phase> {
        self.list.iter().flatten()
    }

    /// `i16`s of scratch [`PackedPhases::pack`] and [`PackedPhases::run_rows`] need on `path`
    /// with `band_rows` phase rows per band: every phase's packing, then the larger of the
    /// weight gathering and a band (conv band scratch plus the band's output bytes).
    pub fn scratch_i16s(&self, path: ConvPath, band_rows: usize) -> Result<usize> {
        let over = || Error::SizeOverflow("transpose conv phase scratch");
        let mut packs = 0usize;
        let mut rest = 0usize;
        for ph in self.iter() {
            packs = packs
                .checked_add(packed_i16s(&ph.geom, path)?)
                .ok_or_else(over)?;
            rest = rest
                .max(ph.geom.weights_len.div_ceil(2))
                .max(band_i16s(ph, path, band_rows)?);
        }
        packs.checked_add(rest).ok_or_else(over)
    }
}

/// `i16`s a packing of `geom` on `path` takes (the `u8 x s8` layout's bytes with their
/// alignment slack, rounded up).
fn packed_i16s(geom: &ConvGeometry, path: ConvPath) -> Result<usize> {
    let need = ConvWeights::packed_len(geom, path)?;
    if path.packs_i16() {
        return Ok(need.i16s);
    }
    need.i32s
        .checked_mul(4)
        .and_then(|v| v.checked_add(I32_ALIGN_SLACK))
        .and_then(|v| v.checked_add(need.i8s))
        .map(|v| v.div_ceil(2))
        .ok_or(Error::SizeOverflow("transpose conv phase packing"))
}

/// Bytes of `rows` phase rows of output.
fn band_bytes(ph: &Phase, rows: usize) -> Result<usize> {
    rows.checked_mul(ph.geom.output.w)
        .and_then(|v| v.checked_mul(ph.geom.output.c))
        .ok_or(Error::SizeOverflow("transpose conv phase band"))
}

/// `i16`s of one band of `rows` rows: the conv's band scratch, then the band's output bytes.
fn band_i16s(ph: &Phase, path: ConvPath, rows: usize) -> Result<usize> {
    let s = conv_scratch_len(&ph.geom, path, rows)?;
    s.i16s
        .checked_add(s.u8s.div_ceil(2))
        .and_then(|v| v.checked_add(band_bytes(ph, rows).ok()?.div_ceil(2)))
        .ok_or(Error::SizeOverflow("transpose conv phase band"))
}

/// The phases' weights packed for one path, ready to run any output rows.
#[derive(Debug)]
pub struct PackedPhases<'a> {
    phases: Phases,
    packed: [Option<ConvWeights<'a>>; MAX_PHASES],
    band_rows: usize,
}

impl<'a> PackedPhases<'a> {
    /// Gathers and packs every phase's weights (OHWI `weights` of the layer, checked) for
    /// `path` into the front of `scratch` (at least [`Phases::scratch_i16s`] long); returns
    /// them and the rest of the scratch, a band's room (`band_rows` phase rows).
    pub fn pack(
        phases: &Phases,
        path: ConvPath,
        weights: &[i8],
        band_rows: usize,
        scratch: &'a mut [i16],
    ) -> Result<(Self, &'a mut [i16])> {
        let p = &phases.params;
        let (kh, kw) = (p.kernel_h, p.kernel_w);
        let need = phases.scratch_i16s(path, band_rows.max(1))?;
        if scratch.len() < need {
            return Err(Error::BufferLength {
                what: "transpose conv phase scratch",
                expected: need,
                actual: scratch.len(),
            });
        }
        let mut rest = scratch;
        let mut packed = [None; MAX_PHASES];
        for (slot, out) in phases.list.iter().zip(packed.iter_mut()) {
            let Some(ph) = slot else { continue };
            let g = &ph.geom;
            let ic = g.input.c;
            check_len(
                "transpose conv weights",
                checked_product(&[g.output.c, kh, kw, ic], "transpose conv weights")?,
                weights.len(),
            )?;
            let taken = core::mem::take(&mut rest);
            let (mine, after) = taken
                .split_at_mut_checked(packed_i16s(g, path)?)
                .ok_or(Error::SizeOverflow("transpose conv phase packing"))?;
            {
                // Gathered into the room after the packings (the bands use it later).
                let room: &mut [i8] = bytemuck::try_cast_slice_mut(&mut *after).map_err(view)?;
                let gathered = room
                    .get_mut(..g.weights_len)
                    .ok_or(Error::SizeOverflow("transpose conv phase gather"))?;
                let mut at = 0usize;
                for oc in 0..g.output.c {
                    for t in 0..ph.y.taps {
                        let ky = ph.y.tap(t, p.stride_h);
                        for u in 0..ph.x.taps {
                            let kx = ph.x.tap(u, p.stride_w);
                            let from = ((oc * kh + ky) * kw + kx) * ic;
                            gathered[at..at + ic].copy_from_slice(&weights[from..from + ic]);
                            at += ic;
                        }
                    }
                }
                let need = ConvWeights::packed_len(g, path)?;
                let (storage, _) = carve(mine, path, need)?;
                *out = Some(ConvWeights::pack(g, path, gathered, storage)?);
            }
            rest = after;
        }
        Ok((
            Self {
                phases: *phases,
                packed,
                band_rows: band_rows.max(1),
            },
            rest,
        ))
    }

    /// Output rows `rows` (global rows `n * out_h + oy`) into `output`, which holds exactly
    /// those rows: each phase's rows among them a band at a time on `band` (at least the
    /// room [`Self::pack`] left), scattered into place. Any split of the rows gives the same
    /// bytes (the engine's workers run one range each).
    #[allow(clippy::too_many_arguments)]
    pub fn run_rows(
        &self,
        input_shape: Nhwc,
        input: &[i8],
        bias: Option<&[i32]>,
        requant: &Requant<'_>,
        rows: Range<usize>,
        output: &mut [i8],
        band: &mut [i16],
    ) -> Result<()> {
        let y = self.phases.output;
        let (sh, sw) = (self.phases.params.stride_h, self.phases.params.stride_w);
        let row_bytes = y.w * y.c;
        let total = y.n * y.h;
        if rows.start > rows.end || rows.end > total {
            return Err(Error::InvalidParameter("transpose conv row range"));
        }
        let want = checked_product(&[rows.len(), row_bytes], "transpose conv output rows")?;
        check_len("transpose conv output rows", want, output.len())?;
        for (ph, w) in self.phases.list.iter().zip(&self.packed) {
            let (Some(ph), Some(w)) = (ph, w) else {
                continue;
            };
            let g = &ph.geom;
            let (mh, mw, oc) = (g.output.h, g.output.w, g.output.c);
            // The phase's global rows whose output rows are in `rows`: n * mh + m for output
            // row n * out_h + m * sh + r_y, increasing with it.
            let first = |a: usize| (a / y.h) * mh + ph.y.before(a % y.h, sh);
            let (lo, hi) = (first(rows.start), first(rows.end));
            let mut at = lo;
            while at < hi {
                let n_rows = self.band_rows.min(hi - at);
                let bytes = band_bytes(ph, n_rows)?;
                let s = conv_scratch_len(g, w.path(), n_rows)?;
                let conv_i16s = s.i16s + s.u8s.div_ceil(2);
                let want = conv_i16s + bytes.div_ceil(2);
                if band.len() < want {
                    return Err(Error::BufferLength {
                        what: "transpose conv phase band",
                        expected: want,
                        actual: band.len(),
                    });
                }
                let (conv_room, out_room) = band[..want].split_at_mut(conv_i16s);
                let tmp: &mut [i8] = bytemuck::try_cast_slice_mut(out_room)
                    .map_err(view)?
                    .get_mut(..bytes)
                    .ok_or(Error::SizeOverflow("transpose conv phase band"))?;
                let sc = if w.path().packs_i16() {
                    ConvScratch {
                        i16s: conv_room,
                        u8s: &mut [],
                    }
                } else {
                    ConvScratch {
                        i16s: &mut [],
                        u8s: bytemuck::try_cast_slice_mut(conv_room).map_err(view)?,
                    }
                };
                conv2d_rows(
                    input_shape,
                    input,
                    w,
                    bias,
                    requant,
                    g.output,
                    at..at + n_rows,
                    tmp,
                    sc,
                )?;
                for (k, src) in tmp.chunks_exact(mw * oc).enumerate() {
                    let gr = at + k;
                    let (n, m) = (gr / mh, gr % mh);
                    let oy = n * y.h + m * sh + ph.y.r;
                    let base = oy
                        .checked_sub(rows.start)
                        .ok_or(Error::InvalidParameter("transpose conv phase row"))?
                        * row_bytes;
                    for (u, px) in src.chunks_exact(oc).enumerate() {
                        let o = base + (u * sw + ph.x.r) * y.c;
                        output
                            .get_mut(o..o + oc)
                            .ok_or(Error::InvalidParameter("transpose conv phase column"))?
                            .copy_from_slice(px);
                    }
                }
                at += n_rows;
            }
        }
        Ok(())
    }
}

/// The whole transposed convolution through its phases on `path` (`band_rows` phase rows a
/// band, `scratch` at least [`Phases::scratch_i16s`]): the checks and bytes of
/// [`super::transpose_conv::transpose_conv2d_reference`]; an error when the layer has no
/// decomposition ([`Phases::of`]) or `path` runs no row ranges on this target.
#[allow(clippy::too_many_arguments)]
pub fn transpose_conv2d_phases(
    params: &TransposeConv2dParams,
    input_shape: Nhwc,
    input: &[i8],
    weights: &[i8],
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    path: ConvPath,
    band_rows: usize,
    scratch: &mut [i16],
) -> Result<()> {
    params.check(
        input_shape,
        input,
        weights,
        bias,
        requant,
        output_shape,
        output.len(),
    )?;
    let phases = Phases::of(params, input_shape, output_shape)?.ok_or(Error::InvalidParameter(
        "transpose conv has no phase decomposition",
    ))?;
    let (packed, band) = PackedPhases::pack(&phases, path, weights, band_rows, scratch)?;
    let rows = 0..output_shape.n * output_shape.h;
    packed.run_rows(input_shape, input, bias, requant, rows, output, band)
}
