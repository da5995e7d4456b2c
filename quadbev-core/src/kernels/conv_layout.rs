//! The packings of the optimized convolution paths and their sizes, on every target.
//!
//! Neutral ground between the generic driver (`conv_driver`), the per-arch kernels
//! (`portable/`, `x86_64/`) and the dispatch ([`super::conv_dispatch`]): only layouts and
//! arithmetic, no kernel. Every size is computed the same way on every target whether or not
//! the path is built there, so that the host can size the conv scratch of another target (the
//! firmware's `QUADBEV_SCRATCH_I16`, [`super::table::conv_scratch_i16_for`]).
//!
//! * **`i16` channel pairs** (`Plan`, [`PackedConvWeights`]; portable, AVX2, AVX-VNNI): per
//!   group, output channels in blocks of [`OC_BLOCK`], per tap, input channels in pairs,
//!   `[pair][8 oc][2]` (what `vpmaddwd` and the Cortex-M `SMLAD` consume); the input band is
//!   widened to `x - zp` as `i16` with the padding materialised and each group's channels
//!   padded to an even count. Depthwise layers keep the channels dense: weights `[tap][c]`,
//!   band `[col][c]`.
//! * **`u8 x s8` channel quads** (`U8S8Plan`; AVX-512 VNNI): weights `[group][block of 16
//!   oc][tap][channel quad][16 oc][4]` (`s8`), one `i32` correction per padded output
//!   channel, band `[row][padded col][group][in_c rounded up to 4]` (`u8`, `x + 128`).
//!
//! Scratch: a band of `b` output rows needs `((b - 1) * stride_h + (kh - 1) * dilation_h + 1)`
//! padded input rows; [`scratch_len`] gives the length for `b` rows and the kernels use as
//! many rows per band as the given scratch holds (at least one output row, else an error).

use crate::error::{check_len, checked_product, Error, Result};
use crate::kernels::conv::{check_weights, ConvGeometry};

/// Output channels per packed block.
pub const OC_BLOCK: usize = 8;
/// Output pixels per register tile.
pub const PIX_TILE: usize = 6;
/// Output channels per register tile (two blocks).
pub const OC_TILE: usize = 2 * OC_BLOCK;

/// How a geometry is laid out for the optimized kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ConvLayout {
    /// Channel-pair packing (any group count with more than one channel in or out per group).
    General,
    /// One input and one output channel per group.
    Depthwise,
}

impl ConvLayout {
    /// The layout the optimized kernels use for `geom`.
    pub fn of(geom: &ConvGeometry) -> Self {
        if geom.in_per_group == 1 && geom.out_per_group == 1 {
            ConvLayout::Depthwise
        } else {
            ConvLayout::General
        }
    }
}

/// Sizes of the widened input scratch and the packed weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Plan {
    pub layout: ConvLayout,
    /// Padded input columns.
    pub padded_w: usize,
    /// `i16`s per padded pixel in the scratch (`groups * in_pad` or `c`).
    pub pixel_len: usize,
    /// Input channels per group rounded up to even (General).
    pub in_pad: usize,
    /// Channel pairs per tap (General).
    pub pairs: usize,
    /// Output-channel blocks per group (General).
    pub blocks: usize,
    /// Taps, `kh * kw`.
    pub taps: usize,
    /// Packed `i16`s per block: `taps * pairs * 16` (General).
    pub block_len: usize,
    /// Padded input rows the dilated kernel spans.
    pub span_h: usize,
    /// Total packed weight length.
    pub packed_len: usize,
}

impl Plan {
    pub fn new(g: &ConvGeometry) -> Result<Self> {
        let p = &g.params;
        let layout = ConvLayout::of(g);
        // The geometry checked these sums and products when it computed the output shape.
        let padded_w = g.input.w + p.padding.left + p.padding.right;
        let span_h = (p.kernel_h - 1) * p.dilation_h + 1;
        let taps = checked_product(&[p.kernel_h, p.kernel_w], "conv taps")?;
        let in_pad = g
            .in_per_group
            .checked_add(g.in_per_group % 2)
            .ok_or(Error::SizeOverflow("conv channel pad"))?;
        let pairs = in_pad / 2;
        let blocks = g.out_per_group.div_ceil(OC_BLOCK);
        let (pixel_len, block_len, packed_len) = match layout {
            ConvLayout::General => {
                let pixel_len = checked_product(&[p.groups, in_pad], "conv scratch pixel")?;
                let block_len = checked_product(&[taps, pairs, 2 * OC_BLOCK], "conv block")?;
                let packed = checked_product(&[p.groups, blocks, block_len], "packed weights")?;
                (pixel_len, block_len, packed)
            }
            ConvLayout::Depthwise => (
                g.input.c,
                0,
                checked_product(&[taps, g.input.c], "packed weights")?,
            ),
        };
        Ok(Self {
            layout,
            padded_w,
            pixel_len,
            in_pad,
            pairs,
            blocks,
            taps,
            block_len,
            span_h,
            packed_len,
        })
    }

    /// Padded input rows a band of `rows` output rows reads.
    pub fn band_in_rows(&self, g: &ConvGeometry, rows: usize) -> Option<usize> {
        (rows.checked_sub(1)?)
            .checked_mul(g.params.stride_h)?
            .checked_add(self.span_h)
    }

    /// `i16`s per padded input row.
    pub fn row_len(&self) -> Result<usize> {
        checked_product(&[self.padded_w, self.pixel_len], "conv scratch row")
    }
}

/// Scratch `i16`s the optimized convolution needs to process `band_rows` output rows per band
/// (`geom.output.h` processes the whole map in one band; 1 is the minimum).
pub fn scratch_len(geom: &ConvGeometry, band_rows: usize) -> Result<usize> {
    let plan = Plan::new(geom)?;
    let rows = band_rows.clamp(1, geom.output.h);
    let in_rows = plan
        .band_in_rows(geom, rows)
        .ok_or(Error::SizeOverflow("conv scratch rows"))?;
    checked_product(&[in_rows, plan.row_len()?], "conv scratch")
}

/// Output channels per block of the `u8 x s8` packing (one `zmm` of `i32`).
pub(crate) const U8S8_BLOCK: usize = 16;

/// Sizes of the `u8 x s8` layout (`x86_64::conv_u8s8`): weights
/// `[group][block of 16 oc][tap][channel quad][16 oc][4]` (`s8`), one `i32` correction per
/// padded output channel, scratch `[row][padded col][group][in_c rounded up to 4]` (`u8`).
/// Here, not in `x86_64`, so that every target computes the same sizes (the host sizes the
/// scratch of an x86-64 build from any target, and of an ECU build from x86-64).
#[derive(Debug, Clone, Copy)]
// Off x86-64 only the sizes are read (the kernel reading the rest is not built).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) struct U8S8Plan {
    /// Padded input columns.
    pub padded_w: usize,
    /// Input channels per group rounded up to a multiple of 4.
    pub in_q: usize,
    /// Channel quads per tap.
    pub quads: usize,
    /// `u8`s per padded pixel in the scratch, `groups * in_q`.
    pub pixel_len: usize,
    /// Output-channel blocks per group.
    pub blocks: usize,
    /// Taps, `kh * kw`.
    pub taps: usize,
    /// Packed `i8`s per block: `taps * quads * 64`.
    pub block_len: usize,
    /// Padded input rows the dilated kernel spans.
    pub span_h: usize,
    /// Total packed weight length (`i8`s).
    pub packed_len: usize,
    /// Corrections (`i32`s).
    pub corr_len: usize,
}

impl U8S8Plan {
    pub fn new(g: &ConvGeometry) -> Result<Self> {
        let p = &g.params;
        // The geometry checked these sums and products when it computed the output shape.
        let padded_w = g.input.w + p.padding.left + p.padding.right;
        let in_q = g
            .in_per_group
            .checked_next_multiple_of(4)
            .ok_or(Error::SizeOverflow("conv channel pad"))?;
        let quads = in_q / 4;
        let taps = checked_product(&[p.kernel_h, p.kernel_w], "conv taps")?;
        let blocks = g.out_per_group.div_ceil(U8S8_BLOCK);
        let block_len = checked_product(&[taps, quads, 4 * U8S8_BLOCK], "conv block")?;
        Ok(Self {
            padded_w,
            in_q,
            quads,
            pixel_len: checked_product(&[p.groups, in_q], "conv scratch pixel")?,
            blocks,
            taps,
            block_len,
            span_h: (p.kernel_h - 1) * p.dilation_h + 1,
            packed_len: checked_product(&[p.groups, blocks, block_len], "packed weights")?,
            corr_len: checked_product(&[p.groups, blocks, U8S8_BLOCK], "packed corrections")?,
        })
    }

    pub fn row_len(&self) -> Result<usize> {
        checked_product(&[self.padded_w, self.pixel_len], "conv scratch row")
    }
}

/// Packs `weights` (OHWI) into the channel-quad layout of [`U8S8Plan`] (`storage`,
/// `packed_len` `i8`s; padding 0) and writes per output channel `factor * sum(w)` into `corr`
/// (`corr_len` `i32`s): the input-offset correction of the `u8 x s8` path (`factor` = input
/// zero point + 128) and of the `s8 x s8` dot product one (`factor` = input zero point). Both
/// factors are in [-128, 255], so `|factor * sum| <= depth * 127 * 255 < 2^30` under the
/// depth bound.
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
pub(crate) fn pack_quads(
    geom: &ConvGeometry,
    weights: &[i8],
    storage: &mut [i8],
    corr: &mut [i32],
    factor: i32,
) -> Result<()> {
    check_weights(weights, geom.weights_len)?;
    let plan = U8S8Plan::new(geom)?;
    check_len("packed weights storage", plan.packed_len, storage.len())?;
    check_len("packed corrections storage", plan.corr_len, corr.len())?;
    storage.fill(0);
    corr.fill(0);
    let (cin, cout) = (geom.in_per_group, geom.out_per_group);
    for group in 0..geom.params.groups {
        for ocg in 0..cout {
            let (b, j) = (ocg / U8S8_BLOCK, ocg % U8S8_BLOCK);
            let oc = group * cout + ocg;
            let block = (group * plan.blocks + b) * plan.block_len;
            let mut sum = 0i32;
            for t in 0..plan.taps {
                for ci in 0..cin {
                    let w = weights[(oc * plan.taps + t) * cin + ci];
                    sum += w as i32;
                    let dst = block + (t * plan.quads + ci / 4) * 4 * U8S8_BLOCK + j * 4 + ci % 4;
                    storage[dst] = w;
                }
            }
            corr[(group * plan.blocks + b) * U8S8_BLOCK + j] = factor * sum;
        }
    }
    Ok(())
}

/// Scratch `u8`s of the `u8 x s8` path for `band_rows` output rows per band.
pub(crate) fn u8s8_scratch_len(geom: &ConvGeometry, band_rows: usize) -> Result<usize> {
    let plan = U8S8Plan::new(geom)?;
    let rows = band_rows.clamp(1, geom.output.h);
    let in_rows = (rows - 1)
        .checked_mul(geom.params.stride_h)
        .and_then(|v| v.checked_add(plan.span_h))
        .ok_or(Error::SizeOverflow("conv scratch rows"))?;
    checked_product(&[in_rows, plan.row_len()?], "conv scratch")
}

/// Convolution weights packed for the optimized kernels (see the module doc), borrowing the
/// caller's storage. Packing checks the OHWI weights (length, range `[-127, 127]`) once.
#[derive(Debug, Clone, Copy)]
pub struct PackedConvWeights<'a> {
    pub(crate) geom: ConvGeometry,
    pub(crate) data: &'a [i16],
}

impl<'a> PackedConvWeights<'a> {
    /// `i16`s of storage [`Self::pack`] needs for `geom`.
    pub fn packed_len(geom: &ConvGeometry) -> Result<usize> {
        Ok(Plan::new(geom)?.packed_len)
    }

    /// Packs OHWI `weights` for `geom` into `storage` (exactly [`Self::packed_len`] long).
    pub fn pack(geom: &ConvGeometry, weights: &[i8], storage: &'a mut [i16]) -> Result<Self> {
        Self::pack_scaled(geom, weights, storage, 1)
    }

    /// [`Self::pack`] with every weight multiplied by `scale` (1 or 2: the Cortex-M DSP
    /// path keeps `2w`, in `[-254, 254]`, so that its accumulators come out doubled).
    pub(crate) fn pack_scaled(
        geom: &ConvGeometry,
        weights: &[i8],
        storage: &'a mut [i16],
        scale: i16,
    ) -> Result<Self> {
        let scale = scale.clamp(1, 2);
        check_weights(weights, geom.weights_len)?;
        let plan = Plan::new(geom)?;
        check_len("packed weights storage", plan.packed_len, storage.len())?;
        let p = &geom.params;
        let taps = plan.taps;
        match plan.layout {
            ConvLayout::Depthwise => {
                // [tap][c]; OHWI with one input channel per group is [c][tap].
                let c_n = geom.output.c;
                for c in 0..c_n {
                    for t in 0..taps {
                        storage[t * c_n + c] = weights[c * taps + t] as i16 * scale;
                    }
                }
            }
            ConvLayout::General => {
                storage.fill(0);
                let (cin, cout) = (geom.in_per_group, geom.out_per_group);
                for group in 0..p.groups {
                    for ocg in 0..cout {
                        let (b, j) = (ocg / OC_BLOCK, ocg % OC_BLOCK);
                        let oc = group * cout + ocg;
                        let block = (group * plan.blocks + b) * plan.block_len;
                        for t in 0..taps {
                            for ci in 0..cin {
                                let dst = block
                                    + (t * plan.pairs + ci / 2) * 2 * OC_BLOCK
                                    + j * 2
                                    + ci % 2;
                                storage[dst] = weights[(oc * taps + t) * cin + ci] as i16 * scale;
                            }
                        }
                    }
                }
            }
        }
        Ok(Self {
            geom: *geom,
            data: storage,
        })
    }

    /// The geometry the weights were packed for.
    pub fn geometry(&self) -> &ConvGeometry {
        &self.geom
    }
}
