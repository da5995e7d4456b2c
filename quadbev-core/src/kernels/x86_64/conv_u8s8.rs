//! AVX-512 VNNI convolution: `u8 x s8` dot products of four channels (`vpdpbusd` on `zmm`),
//! bit-exact with [`crate::kernels::conv::conv2d_reference`].
//!
//! The dispatch entry point [`crate::kernels::conv_dispatch::conv2d`] runs this path for
//! every non-depthwise layer when the CPU has it (the conv entries of
//! [`KernelTable::detect`](crate::kernels::table::KernelTable::detect)).
//!
//! Exactness: the input is widened to `xu = x + 128` in `[0, 255]` (padding holds
//! `zp + 128`, the zero point), weights stay `s8` in `[-127, 127]`. `vpdpbusd` adds the four
//! `u8 x s8` products of each lane into its `i32` without intermediate saturation (unlike
//! `vpmaddubsw`), so the lane holds `sum xu * w` exactly (`< 2^30` under the depth bound).
//! The true accumulator is `sum (x - zp) * w = sum xu * w - (zp + 128) * sum w`; the second
//! term is one constant per output channel (padding is `zp + 128` too), computed at packing
//! and subtracted in the tile. Requantization is the AVX2 one of [`super::conv`].
//!
//! Layout: weights `[group][block of 16 oc][tap][channel quad][16 oc][4]` (`s8`, zero for
//! padded channels and output channels), scratch `[row][padded col][group][in_c rounded up to
//! 4]` (`u8`). Tile: up to 12 pixels x 32 output channels (24 `zmm` accumulators; each weight
//! load serves 12 pixels, each broadcast 2 blocks).

use crate::error::{check_len, Error, Result};
use crate::kernels::conv::{check_bias, ConvGeometry};
use crate::kernels::conv_driver::TileChannels;
use crate::kernels::conv_layout::{
    pack_quads, u8s8_scratch_len, U8S8Plan as Plan, OC_TILE, U8S8_BLOCK,
};
use crate::kernels::{Nhwc, Requant};
use core::arch::x86_64::{
    __m512i, _mm512_dpbusd_epi32, _mm512_loadu_si512, _mm512_set1_epi32, _mm512_setzero_si512,
    _mm512_storeu_si512, _mm512_sub_epi32,
};

/// Output channels per block (one `zmm` of `i32`).
const BLOCK: usize = U8S8_BLOCK;
/// Pixels per tile.
const PIX: usize = 12;

/// Whether this path may run: AVX2 (its requantization) and AVX-512 F + VNNI.
#[inline]
pub fn available() -> bool {
    #[cfg(feature = "std")]
    {
        std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512vnni")
    }
    #[cfg(not(feature = "std"))]
    {
        cfg!(all(
            target_feature = "avx2",
            target_feature = "avx512f",
            target_feature = "avx512vnni"
        ))
    }
}

/// Scratch bytes for `band_rows` output rows per band (see [`crate::kernels::conv_layout`]).
pub fn scratch_len(geom: &ConvGeometry, band_rows: usize) -> Result<usize> {
    u8s8_scratch_len(geom, band_rows)
}

/// Weights packed for the `u8 x s8` path, in caller storage: `s8` data and one `i32`
/// correction per (padded) output channel.
#[derive(Debug, Clone, Copy)]
pub struct PackedConvWeightsU8S8<'a> {
    geom: ConvGeometry,
    data: &'a [i8],
    corr: &'a [i32],
}

impl<'a> PackedConvWeightsU8S8<'a> {
    /// `(weight bytes, corrections)` of storage [`Self::pack`] needs.
    pub fn packed_len(geom: &ConvGeometry) -> Result<(usize, usize)> {
        let plan = Plan::new(geom)?;
        Ok((plan.packed_len, plan.corr_len))
    }

    /// Packs OHWI `weights` (checked: length, `[-127, 127]`) into the caller's storage.
    pub fn pack(
        geom: &ConvGeometry,
        weights: &[i8],
        storage: &'a mut [i8],
        corr: &'a mut [i32],
    ) -> Result<Self> {
        // The input offset of the u8 view: zero point + 128, in [0, 255].
        pack_quads(
            geom,
            weights,
            storage,
            corr,
            geom.params.input_zero_point + 128,
        )?;
        Ok(Self {
            geom: *geom,
            data: storage,
            corr,
        })
    }

    /// The view [`Self::pack`] returned over the same storage, without packing again (the
    /// caller checked the lengths; see `ConvWeights::packed_before`).
    pub(crate) fn packed_before(geom: &ConvGeometry, data: &'a [i8], corr: &'a [i32]) -> Self {
        Self {
            geom: *geom,
            data,
            corr,
        }
    }

    /// The geometry the weights were packed for.
    pub fn geometry(&self) -> &ConvGeometry {
        &self.geom
    }
}

struct Tile<'a> {
    x: &'a [u8],
    pix_base: usize,
    pix_step: usize,
    n_pix: usize,
    kh: usize,
    kw: usize,
    row_step: usize,
    col_step: usize,
    quads: usize,
    w: &'a [i8],
    corr: &'a [i32],
    n_blocks: usize,
}

/// Tile accumulators: `[pixel][block][oc]`.
type Acc = [[[i32; OC_TILE]; 2]; PIX];

impl Tile<'_> {
    fn check_bounds(&self, block_len: usize) -> Result<()> {
        let last = (self.n_pix.checked_sub(1))
            .and_then(|m| m.checked_mul(self.pix_step))
            .and_then(|v| v.checked_add(self.pix_base))
            .and_then(|v| v.checked_add((self.kh.checked_sub(1)?).checked_mul(self.row_step)?))
            .and_then(|v| v.checked_add((self.kw.checked_sub(1)?).checked_mul(self.col_step)?))
            .and_then(|v| v.checked_add(4 * self.quads));
        let ok = (1..=PIX).contains(&self.n_pix)
            && (1..=2).contains(&self.n_blocks)
            && block_len == self.kh * self.kw * self.quads * 4 * BLOCK
            && self.w.len() >= self.n_blocks * block_len
            && self.corr.len() >= self.n_blocks * BLOCK
            && matches!(last, Some(l) if l <= self.x.len());
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidParameter("conv tile outside its buffers"))
        }
    }
}

/// `MR` pixels x `NB` blocks of 16 output channels.
///
/// # Safety
///
/// AVX-512 F and VNNI must be available and `t.check_bounds(block_len)` must have passed with
/// `t.n_pix == MR`, `t.n_blocks == NB`.
#[target_feature(enable = "avx512f,avx512vnni")]
unsafe fn tile_n<const MR: usize, const NB: usize>(t: &Tile<'_>, block_len: usize, acc: &mut Acc) {
    let mut s = [[_mm512_setzero_si512(); NB]; MR];
    let x = t.x.as_ptr();
    let mut wp = t.w.as_ptr();
    for ky in 0..t.kh {
        for kx in 0..t.kw {
            let xo = t.pix_base + ky * t.row_step + kx * t.col_step;
            for q in 0..t.quads {
                // Safety: (tap, quad) weights are 64 bytes inside block b < NB (check_bounds).
                let w: [__m512i; NB] = core::array::from_fn(|b| unsafe {
                    _mm512_loadu_si512(wp.add(b * block_len) as *const __m512i)
                });
                for (m, sm) in s.iter_mut().enumerate() {
                    // Safety: the quad at xo + m * pix_step + 4q is inside `t.x`.
                    let quad = unsafe {
                        (x.add(xo + m * t.pix_step + 4 * q) as *const i32).read_unaligned()
                    };
                    let xb = _mm512_set1_epi32(quad);
                    for (sb, wb) in sm.iter_mut().zip(w.iter()) {
                        *sb = _mm512_dpbusd_epi32(*sb, xb, *wb);
                    }
                }
                // Safety: at most one past block 0's end.
                wp = unsafe { wp.add(4 * BLOCK) };
            }
        }
    }
    // Safety: `corr` has at least NB * 16 i32s (check_bounds); each `acc[m][b]` has 16.
    let corr: [__m512i; NB] = core::array::from_fn(|b| unsafe {
        _mm512_loadu_si512(t.corr[b * BLOCK..].as_ptr() as *const __m512i)
    });
    for (sm, am) in s.iter().zip(acc.iter_mut()) {
        for b in 0..NB {
            unsafe {
                _mm512_storeu_si512(
                    am[b].as_mut_ptr() as *mut __m512i,
                    _mm512_sub_epi32(sm[b], corr[b]),
                )
            };
        }
    }
}

fn run_tile(t: &Tile<'_>, block_len: usize, acc: &mut Acc) -> Result<()> {
    if !available() {
        return Err(Error::InvalidParameter(
            "AVX-512 VNNI not available on this CPU",
        ));
    }
    t.check_bounds(block_len)?;
    // Safety: the features are available and the reads are in bounds (checked above).
    unsafe {
        match (t.n_pix, t.n_blocks) {
            (12, 2) => tile_n::<12, 2>(t, block_len, acc),
            (11, 2) => tile_n::<11, 2>(t, block_len, acc),
            (10, 2) => tile_n::<10, 2>(t, block_len, acc),
            (9, 2) => tile_n::<9, 2>(t, block_len, acc),
            (8, 2) => tile_n::<8, 2>(t, block_len, acc),
            (7, 2) => tile_n::<7, 2>(t, block_len, acc),
            (6, 2) => tile_n::<6, 2>(t, block_len, acc),
            (5, 2) => tile_n::<5, 2>(t, block_len, acc),
            (4, 2) => tile_n::<4, 2>(t, block_len, acc),
            (3, 2) => tile_n::<3, 2>(t, block_len, acc),
            (2, 2) => tile_n::<2, 2>(t, block_len, acc),
            (1, 2) => tile_n::<1, 2>(t, block_len, acc),
            (12, _) => tile_n::<12, 1>(t, block_len, acc),
            (11, _) => tile_n::<11, 1>(t, block_len, acc),
            (10, _) => tile_n::<10, 1>(t, block_len, acc),
            (9, _) => tile_n::<9, 1>(t, block_len, acc),
            (8, _) => tile_n::<8, 1>(t, block_len, acc),
            (7, _) => tile_n::<7, 1>(t, block_len, acc),
            (6, _) => tile_n::<6, 1>(t, block_len, acc),
            (5, _) => tile_n::<5, 1>(t, block_len, acc),
            (4, _) => tile_n::<4, 1>(t, block_len, acc),
            (3, _) => tile_n::<3, 1>(t, block_len, acc),
            (2, _) => tile_n::<2, 1>(t, block_len, acc),
            _ => tile_n::<1, 1>(t, block_len, acc),
        }
    }
    Ok(())
}

/// The `u8 x s8` AVX-512 VNNI convolution (any geometry; depthwise runs, but wastes 3/4 of
/// each quad). Errors without the CPU features; otherwise the checks, errors and bytes of the
/// reference.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_avx512_vnni(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeightsU8S8<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    if !available() {
        return Err(Error::InvalidParameter(
            "AVX-512 VNNI not available on this CPU",
        ));
    }
    check_len("conv output", packed.geom.output_len, output.len())?;
    let all = 0..packed.geom.input.n * packed.geom.output.h;
    conv2d_avx512_vnni_rows(
        input_shape,
        input,
        packed,
        bias,
        requant,
        output_shape,
        all,
        output,
        scratch,
    )
}

/// [`conv2d_avx512_vnni`] for output rows `rows` (global rows `n * out_h + oy`) only, into
/// `output` holding exactly those rows (the engine's workers).
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d_avx512_vnni_rows(
    input_shape: Nhwc,
    input: &[i8],
    packed: &PackedConvWeightsU8S8<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    rows: core::ops::Range<usize>,
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    if !available() {
        return Err(Error::InvalidParameter(
            "AVX-512 VNNI not available on this CPU",
        ));
    }
    let g = packed.geom;
    if g.input != input_shape || g.output != output_shape {
        return Err(Error::ShapeMismatch(
            "conv shapes differ from the packed weights' geometry",
        ));
    }
    check_len("conv input", g.input_len, input.len())?;
    let out_len = crate::kernels::conv_driver::rows_len(&g, &rows)?;
    check_len("conv output rows", out_len, output.len())?;
    check_bias(bias, g.output.c)?;
    requant.check(g.output.c)?;
    let plan = Plan::new(&g)?;
    check_len("packed weights", plan.packed_len, packed.data.len())?;
    check_len("packed corrections", plan.corr_len, packed.corr.len())?;
    let min_len = scratch_len(&g, 1)?;
    if scratch.len() < min_len {
        return Err(Error::BufferLength {
            what: "conv scratch",
            expected: min_len,
            actual: scratch.len(),
        });
    }
    let p = g.params;
    let row_len = plan.row_len()?;
    let (oh, ow, oc_n) = (g.output.h, g.output.w, g.output.c);
    let band = ((scratch.len() / row_len - plan.span_h) / p.stride_h + 1).min(oh);
    let cout = g.out_per_group;
    let mut acc: Acc = [[[0i32; OC_TILE]; 2]; PIX];
    let mut gr = rows.start;
    while gr < rows.end {
        let (n, oy0) = (gr / oh, gr % oh);
        let rows_here = band.min(oh - oy0).min(rows.end - gr);
        let in_rows = (rows_here - 1) * p.stride_h + plan.span_h;
        let x = &mut scratch[..in_rows * row_len];
        widen_band(&g, &plan, input, n, oy0 * p.stride_h, in_rows, x);
        let x = &*x;
        for r in 0..rows_here {
            let out_row = &mut output[(gr - rows.start + r) * ow * oc_n..][..ow * oc_n];
            let x_row = r * p.stride_h * row_len;
            for group in 0..p.groups {
                let mut b = 0;
                while b < plan.blocks {
                    let n_blocks = (plan.blocks - b).min(2);
                    let blk = group * plan.blocks + b;
                    let oc0 = b * BLOCK;
                    let chans: [TileChannels; 2] = core::array::from_fn(|k| {
                        let lo = (oc0 + k * BLOCK).min(cout);
                        let n = (cout - lo).min(BLOCK);
                        TileChannels::new(group * cout + lo, n, bias, requant)
                    });
                    let mut ox = 0;
                    while ox < ow {
                        let n_pix = (ow - ox).min(PIX);
                        let t = Tile {
                            x,
                            pix_base: x_row + ox * p.stride_w * plan.pixel_len + group * plan.in_q,
                            pix_step: p.stride_w * plan.pixel_len,
                            n_pix,
                            kh: p.kernel_h,
                            kw: p.kernel_w,
                            row_step: p.dilation_h * plan.padded_w * plan.pixel_len,
                            col_step: p.dilation_w * plan.pixel_len,
                            quads: plan.quads,
                            w: &packed.data[blk * plan.block_len..],
                            corr: &packed.corr[blk * BLOCK..],
                            n_blocks,
                        };
                        run_tile(&t, plan.block_len, &mut acc)?;
                        for (k, ch) in chans.iter().enumerate().take(n_blocks) {
                            super::conv::requant_block_avx2(
                                ch,
                                &acc,
                                k,
                                n_pix,
                                requant,
                                out_row,
                                ox * oc_n + ch.oc0,
                                oc_n,
                            );
                        }
                        ox += n_pix;
                    }
                    b += n_blocks;
                }
            }
        }
        gr += rows_here;
    }
    Ok(())
}

/// Widens padded rows `[row0, row0 + rows)` of batch `n`: `x + 128` as `u8`, the zero point
/// (`zp + 128`) in the padding, 0 in the channel padding (whose weights are 0).
fn widen_band(
    g: &ConvGeometry,
    plan: &Plan,
    input: &[i8],
    n: usize,
    row0: usize,
    rows: usize,
    dst: &mut [u8],
) {
    let p = &g.params;
    let (ih, iw, ic) = (g.input.h, g.input.w, g.input.c);
    let pad = (p.input_zero_point + 128) as u8;
    let cin = g.in_per_group;
    let row_len = plan.padded_w * plan.pixel_len;
    for r in 0..rows {
        let drow = &mut dst[r * row_len..][..row_len];
        let py = row0 + r;
        let real_row = py >= p.padding.top && py - p.padding.top < ih;
        for (pc, dpix) in drow.chunks_exact_mut(plan.pixel_len).enumerate() {
            let real = real_row && pc >= p.padding.left && pc - p.padding.left < iw;
            if !real {
                for dg in dpix.chunks_exact_mut(plan.in_q) {
                    dg[..cin].fill(pad);
                    dg[cin..].fill(0);
                }
                continue;
            }
            let (iy, ix) = (py - p.padding.top, pc - p.padding.left);
            let src = &input[((n * ih + iy) * iw + ix) * ic..][..ic];
            for (dg, sg) in dpix.chunks_exact_mut(plan.in_q).zip(src.chunks_exact(cin)) {
                for (d, &s) in dg.iter_mut().zip(sg) {
                    *d = (s as i16 + 128) as u8;
                }
                dg[cin..].fill(0);
            }
        }
    }
}
