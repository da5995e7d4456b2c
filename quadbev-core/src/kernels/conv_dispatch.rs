//! The convolution's dispatch entry point: [`ConvPath`] (every optimized path of every
//! target), weights packed for one path ([`ConvWeights`]) and [`conv2d`], which runs the path
//! its weights were packed for. Which path a layer takes on this CPU is the kernel table's
//! rule ([`crate::kernels::table::KernelTable::conv_path`]); the packings and their sizes are
//! [`crate::kernels::conv_layout`]'s; the kernels are the arch folders' (`portable/`,
//! `x86_64/`, `thumbv7em/`, `aarch64/`).
//!
//! Adding an arch's path: a variant here (its name and packing), its `available` check and a
//! `cfg(target_arch)` arm in [`conv2d`] calling the arch folder's kernel, the path in its
//! target's list ([`crate::kernels::table::Target::conv_paths`]) and in
//! [`crate::kernels::table::KernelTable::detect`].
//!
//! The engine's conv scratch holds one path's packed weights and its input band: the layout
//! is [`conv_scratch_i16s`] (the size) and `carve` (the cut), both here so that the
//! executor's scratch sizing ([`crate::kernels::table::conv_scratch_i16_for`]) and its use
//! agree.

use crate::error::{check_len, Error, Result};
use crate::kernels::conv::ConvGeometry;
use crate::kernels::conv_layout::{
    scratch_len, u8s8_scratch_len, ConvLayout, PackedConvWeights, U8S8Plan,
};
use crate::kernels::table::Kernel;
use crate::kernels::{portable, Nhwc, Requant};

/// An implementation of the optimized convolution. Every path gives the reference's bytes;
/// they differ in the packing they run on ([`ConvWeights::pack`] lays the weights out for one)
/// and in the CPU features they need ([`ConvPath::available`]). Every variant exists on every
/// target (so that any target can size any path's storage); a path runs only where its
/// kernel is built and the CPU has its features.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ConvPath {
    /// [`portable::conv::conv2d_portable`] (`i16` packing; any CPU, the ECU's path).
    Portable,
    /// The AVX2 tile of `kernels::x86_64::conv` (`i16` packing, `vpmaddwd`; x86-64 only).
    Avx2,
    /// The AVX-VNNI tile of `kernels::x86_64::conv` (`i16` packing, `vpdpwssd`; x86-64 only).
    AvxVnni,
    /// `kernels::x86_64::conv_u8s8` (`u8 x s8` packing, AVX-512 VNNI `vpdpbusd`; x86-64 only).
    Avx512VnniU8S8,
    /// `kernels::thumbv7em::conv` (the `i16` packing with doubled weights, stored 4-byte
    /// aligned; `smlad`; Cortex-M4/M7, Armv7E-M with the DSP extension, only).
    Thumbv7emDsp,
    /// `kernels::aarch64::conv` (`i16` packing; NEON `mul` + `sadalp`; AArch64 only).
    Aarch64Neon,
    /// `kernels::aarch64::conv_sdot` (`s8 x s8` packing, the sizes of the `u8 x s8` one, with
    /// its own corrections; Armv8.2 dot product `sdot`; AArch64 with FEAT_DotProd only).
    Aarch64Dotprod,
}

impl ConvPath {
    /// Every path of every target, slowest first (a target's own:
    /// [`crate::kernels::table::Target::conv_paths`]).
    pub const ALL: [ConvPath; 7] = [
        ConvPath::Portable,
        ConvPath::Avx2,
        ConvPath::AvxVnni,
        ConvPath::Avx512VnniU8S8,
        ConvPath::Thumbv7emDsp,
        ConvPath::Aarch64Neon,
        ConvPath::Aarch64Dotprod,
    ];

    /// The path as a kernel table entry (its name, its CPU features).
    pub const fn kernel(self) -> Kernel {
        match self {
            ConvPath::Portable => Kernel::Portable,
            ConvPath::Avx2 => Kernel::Avx2,
            ConvPath::AvxVnni => Kernel::AvxVnni,
            ConvPath::Avx512VnniU8S8 => Kernel::Avx512VnniU8S8,
            ConvPath::Thumbv7emDsp => Kernel::Thumbv7emDsp,
            ConvPath::Aarch64Neon => Kernel::Aarch64Neon,
            ConvPath::Aarch64Dotprod => Kernel::Aarch64Dotprod,
        }
    }

    /// The path's name: `portable`, `avx2`, `avx_vnni`, `avx512_vnni_u8s8`, `thumbv7em_dsp`,
    /// `aarch64_neon`, `aarch64_dotprod`.
    pub const fn name(self) -> &'static str {
        self.kernel().name()
    }

    /// Whether this build on this CPU can run the path (detected at run time with `std`,
    /// known at compile time from `target_feature` without; the x86 paths are never available
    /// elsewhere).
    pub fn available(self) -> bool {
        self.kernel().available()
    }

    /// `i16`s of storage the path keeps beyond the packing itself: 1 on
    /// [`ConvPath::Thumbv7emDsp`], which stores the packing at a 4-byte aligned start (its
    /// `ldrd` needs it) wherever the caller's `i16` storage begins; 0 elsewhere.
    pub const fn align_slack_i16s(self) -> usize {
        match self {
            ConvPath::Thumbv7emDsp => 1,
            _ => 0,
        }
    }

    /// Whether the path uses the `i16` packing ([`PackedConvWeights`]); the others (`u8 x s8`,
    /// dot product) use the `s8` channel-quad one (sizes of `U8S8Plan`).
    pub const fn packs_i16(self) -> bool {
        !matches!(self, ConvPath::Avx512VnniU8S8 | ConvPath::Aarch64Dotprod)
    }

    /// Whether the path may be chosen for a layer of `geom`: the `i16` paths run every layer;
    /// `u8 x s8` and the dot product run any geometry but are never chosen (nor their scratch
    /// counted) for depthwise layers, for which their channel-quad layout would waste 3/4 of
    /// each dot product.
    pub fn fits(self, geom: &ConvGeometry) -> bool {
        self.packs_i16() || ConvLayout::of(geom) == ConvLayout::General
    }
}

/// Elements of each type a packing needs ([`ConvWeights::packed_len`]); the path's unused
/// types are 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConvPackedLen {
    /// `i16` weights (the `i16` paths).
    pub i16s: usize,
    /// `i8` weights (`u8 x s8`).
    pub i8s: usize,
    /// `i32` per-channel zero-point corrections (`u8 x s8`).
    pub i32s: usize,
}

/// Caller storage for [`ConvWeights::pack`]: each slice exactly as long as
/// [`ConvWeights::packed_len`] says (a slice the path does not use may have any length,
/// empty included, and is left alone).
#[derive(Debug)]
pub struct ConvStorage<'a> {
    /// `i16` weights.
    pub i16s: &'a mut [i16],
    /// `i8` weights.
    pub i8s: &'a mut [i8],
    /// `i32` corrections.
    pub i32s: &'a mut [i32],
}

/// Elements of each type of scratch [`conv2d`] needs ([`conv_scratch_len`]); the path's
/// unused type is 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConvScratchLen {
    /// `i16` widened input (`x - zp`, the `i16` paths).
    pub i16s: usize,
    /// `u8` widened input (`x + 128`, `u8 x s8`).
    pub u8s: usize,
}

/// Caller scratch for [`conv2d`]: the slice of the path's type must hold at least
/// [`conv_scratch_len`] for one output row (more rows per band when it is longer); the other
/// may be empty.
#[derive(Debug)]
pub struct ConvScratch<'a> {
    /// `i16` scratch.
    pub i16s: &'a mut [i16],
    /// `u8` scratch.
    pub u8s: &'a mut [u8],
}

#[derive(Debug, Clone, Copy)]
enum Packed<'a> {
    I16(PackedConvWeights<'a>),
    #[cfg(target_arch = "x86_64")]
    U8S8(crate::kernels::x86_64::conv_u8s8::PackedConvWeightsU8S8<'a>),
    #[cfg(target_arch = "aarch64")]
    S8S8(crate::kernels::aarch64::conv_sdot::PackedConvWeightsS8<'a>),
}

/// Weights packed for one [`ConvPath`], the operand of the dispatch entry point [`conv2d`].
/// Pack with the kernel table's path ([`crate::kernels::table::KernelTable::conv_path`]) to
/// run the fastest exact path of this CPU, or with any path to force it.
#[derive(Debug, Clone, Copy)]
pub struct ConvWeights<'a> {
    path: ConvPath,
    packed: Packed<'a>,
}

/// Where an `i16` path's packed weights sit in their storage: after one `i16` of slack when
/// the path wants them 4-byte aligned and the storage is not, exactly
/// [`ConvWeights::packed_len`] long in all (checked). [`ConvWeights::pack`] writes there,
/// [`ConvWeights::packed_before`] reads there.
fn i16_window(
    geom: &ConvGeometry,
    path: ConvPath,
    storage: &[i16],
) -> Result<core::ops::Range<usize>> {
    let slack = path.align_slack_i16s();
    let skip = usize::from(slack > 0 && !(storage.as_ptr() as usize).is_multiple_of(4));
    let len = PackedConvWeights::packed_len(geom)?;
    if storage.len() != len + slack {
        return Err(Error::BufferLength {
            what: "packed weights storage",
            expected: len + slack,
            actual: storage.len(),
        });
    }
    Ok(skip..skip + len)
}

/// The error for a path whose kernel this target does not build.
const NOT_BUILT: Error = Error::InvalidParameter("conv path not built for this target");

impl<'a> ConvWeights<'a> {
    /// Storage [`Self::pack`] needs for `geom` on `path` (the same on every target, whether
    /// or not the path is built there).
    pub fn packed_len(geom: &ConvGeometry, path: ConvPath) -> Result<ConvPackedLen> {
        if path.packs_i16() {
            let len = PackedConvWeights::packed_len(geom)?
                .checked_add(path.align_slack_i16s())
                .ok_or(Error::SizeOverflow("packed weights"))?;
            return Ok(ConvPackedLen {
                i16s: len,
                ..ConvPackedLen::default()
            });
        }
        let plan = U8S8Plan::new(geom)?;
        Ok(ConvPackedLen {
            i16s: 0,
            i8s: plan.packed_len,
            i32s: plan.corr_len,
        })
    }

    /// Packs OHWI `weights` (checked: length, `[-127, 127]`) for `geom` on `path` into
    /// `storage`. Packing does not need the path's CPU features (running does), but its
    /// kernel must be built for this target.
    pub fn pack(
        geom: &ConvGeometry,
        path: ConvPath,
        weights: &[i8],
        storage: ConvStorage<'a>,
    ) -> Result<Self> {
        let packed = if path.packs_i16() {
            let storage = storage.i16s;
            let at = i16_window(geom, path, storage)?;
            // The DSP path keeps doubled weights (`kernels::thumbv7em::requant`).
            let scale = if path == ConvPath::Thumbv7emDsp { 2 } else { 1 };
            Packed::I16(PackedConvWeights::pack_scaled(
                geom,
                weights,
                &mut storage[at],
                scale,
            )?)
        } else {
            match path {
                #[cfg(target_arch = "x86_64")]
                ConvPath::Avx512VnniU8S8 => Packed::U8S8(
                    crate::kernels::x86_64::conv_u8s8::PackedConvWeightsU8S8::pack(
                        geom,
                        weights,
                        storage.i8s,
                        storage.i32s,
                    )?,
                ),
                #[cfg(target_arch = "aarch64")]
                ConvPath::Aarch64Dotprod => Packed::S8S8(
                    crate::kernels::aarch64::conv_sdot::PackedConvWeightsS8::pack(
                        geom,
                        weights,
                        storage.i8s,
                        storage.i32s,
                    )?,
                ),
                _ => return Err(NOT_BUILT),
            }
        };
        Ok(Self { path, packed })
    }

    /// The weights [`Self::pack`] wrote into `storage` for the same `geom` and `path` before
    /// (and nothing has written to it since), taken as they are: the same view `pack`
    /// returned, without packing again. The engine uses it for consecutive convolutions over
    /// the same weights (the camera-streamed schedule runs a layer's per-camera copies one
    /// after the other). Lengths are checked as in `pack`; the contents are the caller's
    /// promise (stale contents give wrong outputs, never a panic).
    pub fn packed_before(
        geom: &ConvGeometry,
        path: ConvPath,
        storage: ConvStorage<'a>,
    ) -> Result<Self> {
        let packed = if path.packs_i16() {
            let storage = storage.i16s;
            let at = i16_window(geom, path, storage)?;
            let data: &'a [i16] = &storage[at];
            Packed::I16(PackedConvWeights { geom: *geom, data })
        } else {
            let plan = U8S8Plan::new(geom)?;
            check_len("packed weights storage", plan.packed_len, storage.i8s.len())?;
            check_len(
                "packed corrections storage",
                plan.corr_len,
                storage.i32s.len(),
            )?;
            match path {
                #[cfg(target_arch = "x86_64")]
                ConvPath::Avx512VnniU8S8 => Packed::U8S8(
                    crate::kernels::x86_64::conv_u8s8::PackedConvWeightsU8S8::packed_before(
                        geom,
                        storage.i8s,
                        storage.i32s,
                    ),
                ),
                #[cfg(target_arch = "aarch64")]
                ConvPath::Aarch64Dotprod => Packed::S8S8(
                    crate::kernels::aarch64::conv_sdot::PackedConvWeightsS8::packed_before(
                        geom,
                        storage.i8s,
                        storage.i32s,
                    ),
                ),
                _ => return Err(NOT_BUILT),
            }
        };
        Ok(Self { path, packed })
    }

    /// The path the weights were packed for, which [`conv2d`] runs.
    pub fn path(&self) -> ConvPath {
        self.path
    }

    /// The geometry the weights were packed for.
    pub fn geometry(&self) -> &ConvGeometry {
        match &self.packed {
            Packed::I16(p) => p.geometry(),
            #[cfg(target_arch = "x86_64")]
            Packed::U8S8(p) => p.geometry(),
            #[cfg(target_arch = "aarch64")]
            Packed::S8S8(p) => p.geometry(),
        }
    }
}

/// Scratch [`conv2d`] needs for `geom` on `path` with `band_rows` output rows per band
/// (`geom.output.h`: the whole map in one band; 1 is the minimum); the same on every target.
pub fn conv_scratch_len(
    geom: &ConvGeometry,
    path: ConvPath,
    band_rows: usize,
) -> Result<ConvScratchLen> {
    if path.packs_i16() {
        return Ok(ConvScratchLen {
            i16s: scratch_len(geom, band_rows)?,
            u8s: 0,
        });
    }
    Ok(ConvScratchLen {
        i16s: 0,
        u8s: u8s8_scratch_len(geom, band_rows)?,
    })
}

/// The dispatch entry point (what the executor calls): runs the path `weights` were packed
/// for ([`ConvWeights::path`]). Same checks, errors and output bytes as
/// [`crate::kernels::conv::conv2d_reference`]; an error when the CPU lacks the path's
/// features.
#[allow(clippy::too_many_arguments)]
pub fn conv2d(
    input_shape: Nhwc,
    input: &[i8],
    weights: &ConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    output: &mut [i8],
    scratch: ConvScratch<'_>,
) -> Result<()> {
    match (&weights.packed, weights.path) {
        (Packed::I16(p), ConvPath::Portable) => portable::conv::conv2d_portable(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            output,
            scratch.i16s,
        ),
        #[cfg(target_arch = "x86_64")]
        (Packed::I16(p), ConvPath::Avx2) => crate::kernels::x86_64::conv::conv2d_avx2(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            output,
            scratch.i16s,
        ),
        #[cfg(target_arch = "x86_64")]
        (Packed::I16(p), ConvPath::AvxVnni) => crate::kernels::x86_64::conv::conv2d_avx_vnni(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            output,
            scratch.i16s,
        ),
        #[cfg(quadbev_thumbv7em)]
        (Packed::I16(p), ConvPath::Thumbv7emDsp) => crate::kernels::thumbv7em::conv::conv2d_dsp(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            output,
            scratch.i16s,
        ),
        #[cfg(target_arch = "aarch64")]
        (Packed::I16(p), ConvPath::Aarch64Neon) => crate::kernels::aarch64::conv::conv2d_neon(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            output,
            scratch.i16s,
        ),
        #[cfg(target_arch = "aarch64")]
        (Packed::S8S8(p), _) => crate::kernels::aarch64::conv_sdot::conv2d_dotprod(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            output,
            scratch.u8s,
        ),
        #[cfg(target_arch = "x86_64")]
        (Packed::U8S8(p), _) => crate::kernels::x86_64::conv_u8s8::conv2d_avx512_vnni(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            output,
            scratch.u8s,
        ),
        #[cfg(not(target_arch = "x86_64"))]
        _ => Err(NOT_BUILT),
        #[cfg(target_arch = "x86_64")]
        (
            Packed::I16(_),
            ConvPath::Avx512VnniU8S8
            | ConvPath::Thumbv7emDsp
            | ConvPath::Aarch64Neon
            | ConvPath::Aarch64Dotprod,
        ) => Err(Error::InvalidParameter(
            "conv weights packed for another path",
        )),
    }
}

/// [`conv2d`] for the output rows `rows` only: global rows `n * out_h + oy` (a range may span
/// the images of a batch), written to `output`, which holds exactly those rows
/// (`rows.len() * out_w * out_c` bytes). Those rows' bytes of the whole convolution, so any
/// split of the rows over calls gives [`conv2d`]'s output (the engine's workers run one range
/// each, sharing the packed weights). A range outside the output is an error.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_rows(
    input_shape: Nhwc,
    input: &[i8],
    weights: &ConvWeights<'_>,
    bias: Option<&[i32]>,
    requant: &Requant<'_>,
    output_shape: Nhwc,
    rows: core::ops::Range<usize>,
    output: &mut [i8],
    scratch: ConvScratch<'_>,
) -> Result<()> {
    match (&weights.packed, weights.path) {
        (Packed::I16(p), ConvPath::Portable) => portable::conv::conv2d_portable_rows(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            rows,
            output,
            scratch.i16s,
        ),
        #[cfg(target_arch = "x86_64")]
        (Packed::I16(p), path @ (ConvPath::Avx2 | ConvPath::AvxVnni)) => {
            crate::kernels::x86_64::conv::conv2d_rows(
                path == ConvPath::AvxVnni,
                input_shape,
                input,
                p,
                bias,
                requant,
                output_shape,
                rows,
                output,
                scratch.i16s,
            )
        }
        #[cfg(target_arch = "x86_64")]
        (Packed::U8S8(p), _) => crate::kernels::x86_64::conv_u8s8::conv2d_avx512_vnni_rows(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            rows,
            output,
            scratch.u8s,
        ),
        #[cfg(target_arch = "aarch64")]
        (Packed::I16(p), ConvPath::Aarch64Neon) => crate::kernels::aarch64::conv::conv2d_neon_rows(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            rows,
            output,
            scratch.i16s,
        ),
        #[cfg(target_arch = "aarch64")]
        (Packed::S8S8(p), _) => crate::kernels::aarch64::conv_sdot::conv2d_dotprod_rows(
            input_shape,
            input,
            p,
            bias,
            requant,
            output_shape,
            rows,
            output,
            scratch.u8s,
        ),
        #[cfg(quadbev_thumbv7em)]
        (Packed::I16(p), ConvPath::Thumbv7emDsp) => {
            crate::kernels::thumbv7em::conv::conv2d_dsp_rows(
                input_shape,
                input,
                p,
                bias,
                requant,
                output_shape,
                rows,
                output,
                scratch.i16s,
            )
        }
        _ => Err(Error::InvalidParameter(
            "conv path runs no row ranges on this target",
        )),
    }
}

/// Bytes the `u8 x s8` carve may skip at the start of the scratch to align its `i32`s (the
/// scratch is `i16`-aligned, so at most 2 are skipped; 3 is the general bound).
pub(crate) const I32_ALIGN_SLACK: usize = 3;

/// `i16`s of engine scratch a conv of `geom` needs on `path` with `band_rows` output rows per
/// band: on an `i16` path its packed weights then its widened input band; on `u8 x s8` the
/// same bytes viewed as `u8`: up to `I32_ALIGN_SLACK` (3) bytes to align, the `i32`
/// corrections, the `i8` weights, the `u8` band (rounded up to whole `i16`s). The same on
/// every target (which paths count is the target's: [`crate::kernels::table`]).
pub fn conv_scratch_i16s(geom: &ConvGeometry, path: ConvPath, band_rows: usize) -> Result<usize> {
    let over = Error::SizeOverflow("conv scratch");
    let packed = ConvWeights::packed_len(geom, path)?;
    let band = conv_scratch_len(geom, path, band_rows)?;
    if path.packs_i16() {
        return packed.i16s.checked_add(band.i16s).ok_or(over);
    }
    let bytes = packed
        .i32s
        .checked_mul(4)
        .and_then(|v| v.checked_add(I32_ALIGN_SLACK))
        .and_then(|v| v.checked_add(packed.i8s))
        .and_then(|v| v.checked_add(band.u8s))
        .ok_or(over)?;
    Ok(bytes.div_ceil(2))
}

/// Cuts the packing storage and the band scratch of a conv on `path` out of the engine's `i16`
/// scratch (layout of [`conv_scratch_i16s`]; the band gets every element left, so the kernel
/// runs as many rows per band as fit). Safe code: `bytemuck` views the `i16`s as bytes and
/// the 4-aligned part of them as `i32`s.
pub(crate) fn carve(
    scratch: &mut [i16],
    path: ConvPath,
    need: ConvPackedLen,
) -> Result<(ConvStorage<'_>, ConvScratch<'_>)> {
    let short = |expected: usize, actual: usize| Error::BufferLength {
        what: "conv scratch",
        expected,
        actual,
    };
    if path.packs_i16() {
        if need.i16s > scratch.len() {
            return Err(short(need.i16s, scratch.len()));
        }
        let (w, band) = scratch.split_at_mut(need.i16s);
        return Ok((
            ConvStorage {
                i16s: w,
                i8s: &mut [],
                i32s: &mut [],
            },
            ConvScratch {
                i16s: band,
                u8s: &mut [],
            },
        ));
    }
    let cast = |_| Error::InvalidParameter("conv scratch byte view");
    let bytes: &mut [u8] = bytemuck::try_cast_slice_mut(scratch).map_err(cast)?;
    let skip = (4 - (bytes.as_ptr() as usize) % 4) % 4;
    let corr_end = need
        .i32s
        .checked_mul(4)
        .and_then(|v| v.checked_add(skip))
        .ok_or(Error::SizeOverflow("conv scratch"))?;
    let w_end = corr_end
        .checked_add(need.i8s)
        .ok_or(Error::SizeOverflow("conv scratch"))?;
    if w_end > bytes.len() {
        return Err(short(w_end, bytes.len()));
    }
    let (head, rest) = bytes.split_at_mut(corr_end);
    let i32s: &mut [i32] =
        bytemuck::try_cast_slice_mut(&mut head[skip..]).map_err(|_| Error::Misaligned {
            what: "conv scratch i32s",
            required: 4,
        })?;
    let (w, band) = rest.split_at_mut(need.i8s);
    let i8s: &mut [i8] = bytemuck::try_cast_slice_mut(w).map_err(cast)?;
    Ok((
        ConvStorage {
            i16s: &mut [],
            i8s,
            i32s,
        },
        ConvScratch {
            i16s: &mut [],
            u8s: band,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed_point::{QuantizedMultiplier, Rounding};
    use crate::kernels::conv::{conv2d_reference, Conv2dParams, Padding};
    use crate::kernels::table::{conv_scratch_i16_for, KernelTable, Target};
    use crate::kernels::Clamp;

    /// A general (3 -> 20, 3x3, stride 2, padded; batch 2) and a depthwise (5 channels)
    /// geometry.
    fn cases() -> Vec<(Conv2dParams, Nhwc, usize)> {
        let general = Conv2dParams {
            stride_h: 2,
            stride_w: 2,
            padding: Padding {
                top: 1,
                bottom: 0,
                left: 2,
                right: 1,
            },
            input_zero_point: -3,
            ..Conv2dParams::square(3)
        };
        let depthwise = Conv2dParams {
            groups: 5,
            padding: Padding {
                top: 1,
                bottom: 1,
                left: 1,
                right: 1,
            },
            input_zero_point: 7,
            ..Conv2dParams::square(3)
        };
        vec![
            (general, Nhwc::new(2, 7, 6, 3), 20),
            (depthwise, Nhwc::new(1, 5, 4, 5), 5),
        ]
    }

    /// Data, bias, multipliers and the reference output of a case.
    struct Data {
        g: ConvGeometry,
        os: Nhwc,
        x: Vec<i8>,
        w: Vec<i8>,
        bias: Vec<i32>,
        m: Vec<QuantizedMultiplier>,
        want: Vec<i8>,
    }

    impl Data {
        fn new(p: &Conv2dParams, is: Nhwc, oc: usize) -> Self {
            let os = p.output_shape(is, oc).unwrap();
            let g = p.geometry(is, os).unwrap();
            let x: Vec<i8> = (0..g.input_len).map(|i| (i * 37 % 255) as i8).collect();
            let w: Vec<i8> = (0..g.weights_len)
                .map(|i| ((i * 53 % 255) as i32 - 127) as i8)
                .collect();
            let bias: Vec<i32> = (0..oc as i32).map(|i| i * 100 - 1000).collect();
            let m: Vec<_> = (0..oc)
                .map(|i| QuantizedMultiplier::from_real(0.001 * (i + 1) as f64).unwrap())
                .collect();
            let mut d = Self {
                g,
                os,
                x,
                w,
                bias,
                m,
                want: Vec::new(),
            };
            let mut want = vec![0i8; g.output_len];
            let r = d.requant();
            conv2d_reference(p, is, &d.x, &d.w, Some(&d.bias), &r, os, &mut want).unwrap();
            d.want = want;
            d
        }

        fn requant(&self) -> Requant<'_> {
            Requant {
                multipliers: &self.m,
                output_zero_point: 5,
                clamp: Clamp { min: -100, max: 90 },
                rounding: Rounding::Double,
            }
        }
    }

    #[test]
    fn every_path_of_this_target_gives_the_reference_bytes_at_any_band() {
        for (p, is, oc) in cases() {
            let d = Data::new(&p, is, oc);
            let g = d.g;
            for &path in Target::current().conv_paths() {
                if !path.available() || !path.fits(&g) {
                    continue;
                }
                let len = ConvWeights::packed_len(&g, path).unwrap();
                let (mut s16, mut s8, mut s32) = (
                    vec![0i16; len.i16s],
                    vec![0i8; len.i8s],
                    vec![0i32; len.i32s],
                );
                let storage = ConvStorage {
                    i16s: &mut s16,
                    i8s: &mut s8,
                    i32s: &mut s32,
                };
                let wts = ConvWeights::pack(&g, path, &d.w, storage).unwrap();
                assert_eq!(wts.path(), path);
                for band in [1, 2, d.os.h] {
                    let sl = conv_scratch_len(&g, path, band).unwrap();
                    let (mut a, mut b) = (vec![0i16; sl.i16s], vec![0u8; sl.u8s]);
                    let mut got = vec![0i8; g.output_len];
                    let scratch = ConvScratch {
                        i16s: &mut a,
                        u8s: &mut b,
                    };
                    let r = d.requant();
                    conv2d(is, &d.x, &wts, Some(&d.bias), &r, d.os, &mut got, scratch).unwrap();
                    assert_eq!(got, d.want, "dispatch {path:?} band {band}");
                }
            }
        }
    }

    #[test]
    fn the_dsp_packing_is_the_portable_one_doubled_at_a_4_aligned_start() {
        for (p, is, oc) in cases() {
            let d = Data::new(&p, is, oc);
            let g = d.g;
            let n = ConvWeights::packed_len(&g, ConvPath::Portable)
                .unwrap()
                .i16s;
            let need = ConvWeights::packed_len(&g, ConvPath::Thumbv7emDsp).unwrap();
            assert_eq!(need.i16s, n + 1);
            let mut plain = vec![0i16; n];
            let portable = ConvWeights::pack(
                &g,
                ConvPath::Portable,
                &d.w,
                ConvStorage {
                    i16s: &mut plain,
                    i8s: &mut [],
                    i32s: &mut [],
                },
            )
            .unwrap();
            let Packed::I16(portable) = portable.packed else {
                panic!("i16 packing")
            };
            let mut buf = vec![0i16; need.i16s + 1];
            for off in [0, 1] {
                let storage = &mut buf[off..off + need.i16s];
                let wts = ConvWeights::pack(
                    &g,
                    ConvPath::Thumbv7emDsp,
                    &d.w,
                    ConvStorage {
                        i16s: storage,
                        i8s: &mut [],
                        i32s: &mut [],
                    },
                )
                .unwrap();
                let Packed::I16(dsp) = wts.packed else {
                    panic!("i16 packing")
                };
                assert!(
                    (dsp.data.as_ptr() as usize).is_multiple_of(4),
                    "offset {off}"
                );
                let doubled: Vec<i16> = portable.data.iter().map(|v| 2 * v).collect();
                assert_eq!(dsp.data, &doubled[..], "offset {off}");
                // Storage of another length is an error, not a silent cut.
                let short = &mut buf[..need.i16s - 1];
                let storage = ConvStorage {
                    i16s: short,
                    i8s: &mut [],
                    i32s: &mut [],
                };
                assert!(ConvWeights::pack(&g, ConvPath::Thumbv7emDsp, &d.w, storage).is_err());
            }
        }
    }

    #[test]
    fn depthwise_layers_never_count_the_u8s8_path() {
        for (p, is, oc) in cases() {
            let os = p.output_shape(is, oc).unwrap();
            let g = p.geometry(is, os).unwrap();
            let x86: Vec<_> = Target::X86_64.conv_candidates(&g).collect();
            let general = ConvLayout::of(&g) == ConvLayout::General;
            assert_eq!(x86.contains(&ConvPath::Avx512VnniU8S8), general);
            assert_eq!(x86.iter().filter(|p| p.packs_i16()).count(), 3);
            // The portable-only target counts its own path only.
            let portable: Vec<_> = Target::Portable.conv_candidates(&g).collect();
            assert_eq!(portable, [ConvPath::Portable]);
            // The ECU (thumbv7em) counts the portable and the DSP path, both layouts.
            let m7: Vec<_> = Target::Thumbv7em.conv_candidates(&g).collect();
            assert_eq!(m7, [ConvPath::Portable, ConvPath::Thumbv7emDsp]);
            // What the table picks on this CPU is always a candidate of this target.
            let picked = KernelTable::detect().conv_path(&g);
            assert!(Target::current().conv_candidates(&g).any(|p| p == picked));
            assert!(picked.available());
        }
    }

    #[test]
    fn u8s8_can_need_more_scratch_than_the_i16_paths() {
        // 4 groups of 2 channels in and out: the i16 packing pads each group's 2 output
        // channels to a block of 8, the s8 one to 16 (plus one i32 correction per channel), so
        // the s8 storage is the larger one and an x86-64 model's scratch must count it; the
        // ECU's does not.
        let p = Conv2dParams {
            groups: 4,
            ..Conv2dParams::square(3)
        };
        let is = Nhwc::new(1, 6, 6, 8);
        let g = p.geometry(is, p.output_shape(is, 8).unwrap()).unwrap();
        assert_eq!(ConvLayout::of(&g), ConvLayout::General);
        let i16s = conv_scratch_i16s(&g, ConvPath::Portable, 1).unwrap();
        let u8s8 = conv_scratch_i16s(&g, ConvPath::Avx512VnniU8S8, 1).unwrap();
        // i16: 4 groups x 1 block x 9 taps x 1 pair x 16 = 576 weights, band 3 rows x 6 cols x
        // 8 channels = 144. u8s8: 4 x 1 x 9 x 1 quad x 64 = 2,304 bytes of weights, 4 x 16
        // corrections (256 bytes), band 3 x 6 x 4 x 4 = 288 bytes, 3 slack: 2,851 bytes.
        assert_eq!(i16s, 576 + 144);
        assert_eq!(u8s8, 2851usize.div_ceil(2));
        assert_eq!(conv_scratch_i16_for(&g, 1, Target::X86_64).unwrap(), u8s8);
        assert_eq!(conv_scratch_i16_for(&g, 1, Target::Portable).unwrap(), i16s);
        // The DSP packing keeps one i16 of alignment slack.
        assert_eq!(
            conv_scratch_i16s(&g, ConvPath::Thumbv7emDsp, 1).unwrap(),
            i16s + 1
        );
        assert_eq!(
            conv_scratch_i16_for(&g, 1, Target::Thumbv7em).unwrap(),
            i16s + 1
        );
    }

    #[test]
    fn carved_scratch_runs_every_path_bit_exact_at_any_alignment() {
        for (p, is, oc) in cases() {
            let d = Data::new(&p, is, oc);
            let g = d.g;
            for path in Target::X86_64.conv_candidates(&g) {
                let need = ConvWeights::packed_len(&g, path).unwrap();
                let n = conv_scratch_i16s(&g, path, 1).unwrap();
                let mut buf = vec![0i16; n + 1];
                // Offsets 0 and 1 start the view at both residues mod 4 of an i16 address.
                for off in [0, 1] {
                    let s = &mut buf[off..off + n];
                    let (storage, band) = carve(s, path, need).unwrap();
                    assert_eq!(storage.i16s.len(), need.i16s, "{path:?}");
                    assert_eq!(storage.i8s.len(), need.i8s, "{path:?}");
                    assert_eq!(storage.i32s.len(), need.i32s, "{path:?}");
                    let sl = conv_scratch_len(&g, path, 1).unwrap();
                    assert!(band.i16s.len() >= sl.i16s && band.u8s.len() >= sl.u8s);
                    if !path.available() {
                        continue;
                    }
                    let wts = ConvWeights::pack(&g, path, &d.w, storage).unwrap();
                    let mut got = vec![0i8; g.output_len];
                    let r = d.requant();
                    conv2d(is, &d.x, &wts, Some(&d.bias), &r, d.os, &mut got, band).unwrap();
                    assert_eq!(got, d.want, "{path:?} offset {off}");
                }
                // The storage alone, without room for the band, still carves (the conv then
                // errors); one element less than the storage does not.
                let store_i16s = if path.packs_i16() {
                    need.i16s
                } else {
                    (need.i32s * 4 + need.i8s + I32_ALIGN_SLACK).div_ceil(2)
                };
                assert!(carve(&mut buf[..store_i16s], path, need).is_ok());
                if path.packs_i16() {
                    assert!(matches!(
                        carve(&mut buf[..store_i16s - 1], path, need),
                        Err(Error::BufferLength { .. })
                    ));
                } else {
                    // Exactly the i32s and i8s, at a 4-aligned start and at a 2 mod 4 one
                    // (which needs 2 bytes more).
                    let exact = (need.i32s * 4 + need.i8s).div_ceil(2);
                    let aligned = (buf.as_ptr() as usize).is_multiple_of(4) as usize;
                    let (a, b) = (1 - aligned, aligned);
                    assert!(carve(&mut buf[a..a + exact], path, need).is_ok());
                    assert!(matches!(
                        carve(&mut buf[b..b + exact], path, need),
                        Err(Error::BufferLength { .. })
                    ));
                }
            }
        }
    }
}
