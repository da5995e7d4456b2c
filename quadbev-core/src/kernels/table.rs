//! The kernel table: the one place that says which implementation each kernel family runs
//! on this CPU, and which implementations each compile target builds.
//!
//! Layout of `kernels/` (as in tract-linalg: generic code, per-arch kernels, one shared test
//! suite):
//!
//! * `kernels/*.rs`: the plain references (and the single generic kernel of the families that
//!   have no optimized one: LUT, average pool, nearest upsample, argmax);
//! * [`super::conv_layout`], `conv_driver`: neutral code of the optimized
//!   convolution (packings and sizes for every path; the banded `i16` driver an arch plugs
//!   its tile into); [`super::conv_dispatch`]: [`ConvPath`] and the entry point `conv2d`;
//! * `portable/`: the optimized kernels in portable Rust (every target, the ECU's);
//! * `x86_64/`: AVX2 / AVX-VNNI / AVX-512 VNNI kernels (x86-64 only);
//! * `thumbv7em/`: the Cortex-M4/M7 DSP conv (`smlad`; `thumbv7em-*` targets only);
//! * `aarch64/`: the Cortex-A NEON conv (Armv8.0 `mul` + `sadalp` on the `i16` packing, and
//!   the Armv8.2 dot product `sdot` on an `s8` packing; `aarch64` targets only);
//! * this file: [`Target`] (what a compile target builds), [`KernelTable`] (what this CPU
//!   runs, built once by [`KernelTable::detect`] and kept by the engine), and the conv
//!   scratch sizing per target ([`conv_scratch_i16_for`]).
//!
//! Adding an arch (Cortex-M DSP, NEON): a folder with its kernels (a conv tile plugs into
//! `conv_driver` as a `Kernels`), a [`Kernel`] variant (and a [`ConvPath`] one) with
//! its name and availability check, a [`Target`] variant with its lists, its rule in
//! [`KernelTable::detect`], and its `cfg(target_arch)` arms in the run methods below and in
//! [`super::conv_dispatch::conv2d`]. The shared suite (`tests/suite`) then runs it against the
//! references through [`Target::kernels`] and [`Target::conv_paths`].

use crate::bev::pool::{BevPoolParams, ValidPoolTables};
use crate::error::{Error, Result};
use crate::fixed_point::Rounding;
use crate::kernels::add::AddParams;
use crate::kernels::axis::AxisLayout;
use crate::kernels::concat::ConcatInput;
use crate::kernels::conv::ConvGeometry;
use crate::kernels::conv_dispatch::{conv_scratch_i16s, ConvPath};
use crate::kernels::conv_layout::ConvLayout;
use crate::kernels::lut::Lut;
use crate::kernels::pool::PoolParams;
use crate::kernels::resample::{GridCoord, ResampleParams};
use crate::kernels::softmax::SoftmaxParams;
use crate::kernels::transpose_conv::TransposeConv2dParams;
use crate::kernels::{portable, Nhwc, Requant};

/// One implementation of a kernel family (the value of a [`KernelTable`] entry).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Kernel {
    /// The single kernel of a family without an optimized one (`kernels::lut`, ...).
    Generic,
    /// The optimized portable kernel (`kernels::portable`; for the transposed convolution
    /// `kernels::transpose_conv::transpose_conv2d`): every target.
    Portable,
    /// x86-64: the AVX2 build of the portable kernel (conv: the AVX2 tile).
    Avx2,
    /// x86-64: the AVX-VNNI conv tile (`vpdpwssd`).
    AvxVnni,
    /// x86-64: the AVX-512 VNNI `u8 x s8` conv (`vpdpbusd`).
    Avx512VnniU8S8,
    /// Cortex-M4/M7 (Armv7E-M DSP): the `smlad` conv (`kernels::thumbv7em`).
    Thumbv7emDsp,
    /// AArch64 (Armv8.0 NEON): the `mul` + `sadalp` conv on the `i16` packing
    /// (`kernels::aarch64::conv`).
    Aarch64Neon,
    /// AArch64 with the Armv8.2 dot product (FEAT_DotProd): the `sdot` `s8 x s8` conv
    /// (`kernels::aarch64::conv_sdot`).
    Aarch64Dotprod,
}

impl Kernel {
    /// The name a tool prints (`op 17 conv2d -> avx2`): `generic`, `portable`, `avx2`,
    /// `avx_vnni`, `avx512_vnni_u8s8`, `thumbv7em_dsp`, `aarch64_neon`, `aarch64_dotprod`.
    pub const fn name(self) -> &'static str {
        match self {
            Kernel::Generic => "generic",
            Kernel::Portable => "portable",
            Kernel::Avx2 => "avx2",
            Kernel::AvxVnni => "avx_vnni",
            Kernel::Avx512VnniU8S8 => "avx512_vnni_u8s8",
            Kernel::Thumbv7emDsp => "thumbv7em_dsp",
            Kernel::Aarch64Neon => "aarch64_neon",
            Kernel::Aarch64Dotprod => "aarch64_dotprod",
        }
    }

    /// The CPU features the kernel needs beyond its target's baseline, as a person reads them
    /// (`"AVX2"`, `"AVX-VNNI"`, `"AVX-512 VNNI"`, `"Armv7E-M DSP"`, `"NEON"`, `"Armv8.2 dot
    /// product (FEAT_DotProd)"`); `None` for the generic and portable ones.
    pub const fn requires(self) -> Option<&'static str> {
        match self {
            Kernel::Generic | Kernel::Portable => None,
            Kernel::Avx2 => Some("AVX2"),
            Kernel::AvxVnni => Some("AVX-VNNI"),
            Kernel::Avx512VnniU8S8 => Some("AVX-512 VNNI"),
            Kernel::Thumbv7emDsp => Some("Armv7E-M DSP"),
            Kernel::Aarch64Neon => Some("NEON"),
            Kernel::Aarch64Dotprod => Some("Armv8.2 dot product (FEAT_DotProd)"),
        }
    }

    /// Whether this build can run the kernel on this CPU: detected at run time with the `std`
    /// feature, known at compile time from `target_feature` without; an x86 kernel is never
    /// available off x86-64, the DSP one only in a build for Armv7E-M with `dsp` (thumbv7em:
    /// every such core has it, so the compile target decides), the NEON ones only on AArch64
    /// (the dot product one where the CPU has FEAT_DotProd).
    pub fn available(self) -> bool {
        match self {
            Kernel::Generic | Kernel::Portable => true,
            Kernel::Thumbv7emDsp => cfg!(quadbev_thumbv7em),
            #[cfg(target_arch = "aarch64")]
            Kernel::Aarch64Neon => super::aarch64::neon_available(),
            #[cfg(target_arch = "aarch64")]
            Kernel::Aarch64Dotprod => super::aarch64::dotprod_available(),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => super::x86_64::avx2_available(),
            #[cfg(target_arch = "x86_64")]
            Kernel::AvxVnni => super::x86_64::avx_vnni_available(),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512VnniU8S8 => super::x86_64::conv_u8s8::available(),
            #[cfg(target_arch = "x86_64")]
            Kernel::Aarch64Neon | Kernel::Aarch64Dotprod => false,
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The conv path of this kernel, if it is one.
    pub const fn conv_path(self) -> Option<ConvPath> {
        match self {
            Kernel::Generic => None,
            Kernel::Portable => Some(ConvPath::Portable),
            Kernel::Avx2 => Some(ConvPath::Avx2),
            Kernel::AvxVnni => Some(ConvPath::AvxVnni),
            Kernel::Avx512VnniU8S8 => Some(ConvPath::Avx512VnniU8S8),
            Kernel::Thumbv7emDsp => Some(ConvPath::Thumbv7emDsp),
            Kernel::Aarch64Neon => Some(ConvPath::Aarch64Neon),
            Kernel::Aarch64Dotprod => Some(ConvPath::Aarch64Dotprod),
        }
    }
}

/// A kernel family: what one op runs, the unit a [`KernelTable`] entry is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Family {
    /// 2D convolution, by layout (depthwise layers may take another path than the rest).
    Conv2d(ConvLayout),
    /// Transposed 2D convolution.
    TransposeConv2d,
    /// Elementwise add.
    Add,
    /// Max pooling.
    MaxPool,
    /// Bilinear integer-factor upsampling.
    UpsampleBilinear,
    /// Bilinear resampling over a grid.
    Resample,
    /// Softmax over channels.
    Softmax,
    /// BEV pooling over precomputed tables.
    BevPool,
    /// 256-entry table (generic; NEON on AArch64).
    Lut,
    /// Average pooling (generic only).
    AvgPool,
    /// Channel concatenation.
    Concat,
    /// Nearest integer-factor upsampling (generic only).
    UpsampleNearest,
    /// Argmax over channels (generic only).
    Argmax,
    /// `i32` to int8 requantization (generic only).
    Requantize,
}

impl Family {
    /// Every family (the two conv layouts first).
    pub const ALL: [Family; 15] = [
        Family::Conv2d(ConvLayout::General),
        Family::Conv2d(ConvLayout::Depthwise),
        Family::TransposeConv2d,
        Family::Add,
        Family::MaxPool,
        Family::UpsampleBilinear,
        Family::Resample,
        Family::Softmax,
        Family::BevPool,
        Family::Lut,
        Family::AvgPool,
        Family::Concat,
        Family::UpsampleNearest,
        Family::Argmax,
        Family::Requantize,
    ];

    /// The family of a convolution of `geom` (its layout picks the entry).
    pub fn conv(geom: &ConvGeometry) -> Self {
        Family::Conv2d(ConvLayout::of(geom))
    }

    /// A short name: `conv2d`, `conv2d_depthwise`, `transpose_conv2d`, `add`, `max_pool`,
    /// `upsample_bilinear`, `resample`, `softmax`, `bev_pool`, `lut`, `avg_pool`, `concat`,
    /// `upsample_nearest`, `argmax`, `requantize`.
    pub const fn name(self) -> &'static str {
        match self {
            Family::Conv2d(ConvLayout::General) => "conv2d",
            Family::Conv2d(ConvLayout::Depthwise) => "conv2d_depthwise",
            Family::TransposeConv2d => "transpose_conv2d",
            Family::Add => "add",
            Family::MaxPool => "max_pool",
            Family::UpsampleBilinear => "upsample_bilinear",
            Family::Resample => "resample",
            Family::Softmax => "softmax",
            Family::BevPool => "bev_pool",
            Family::Lut => "lut",
            Family::AvgPool => "avg_pool",
            Family::Concat => "concat",
            Family::UpsampleNearest => "upsample_nearest",
            Family::Argmax => "argmax",
            Family::Requantize => "requantize",
        }
    }

    /// Whether the family's kernel is the generic one (on AArch64 the LUT also has its NEON
    /// kernel: [`Target::kernels`]).
    const fn generic_only(self) -> bool {
        matches!(
            self,
            Family::Lut
                | Family::AvgPool
                | Family::UpsampleNearest
                | Family::Argmax
                | Family::Requantize
        )
    }
}

/// A compile target's kernel set: which implementations a build for it contains. The CPU is
/// only known at run time, so the x86-64 set is every x86 path plus the portable ones;
/// Cortex-M4/M7 (`thumbv7em`, DSP extension) adds its DSP conv to the portable kernels;
/// AArch64 its NEON convs (Armv8.0 and dot product, chosen at run time); every other target
/// (Cortex-M without DSP) builds the portable kernels only. The
/// conv scratch a model needs on a target counts that target's paths only
/// ([`conv_scratch_i16_for`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Target {
    /// Portable kernels only: every target but x86-64, thumbv7em and AArch64 (`thumbv7m`).
    Portable,
    /// x86-64 (the host): AVX2, AVX-VNNI and AVX-512 VNNI kernels chosen at run time, and the
    /// portable ones.
    X86_64,
    /// Cortex-M4/M7, Armv7E-M with the DSP extension (the ECU, `thumbv7em-none-eabihf`): the
    /// DSP conv (general and depthwise layouts) and the portable kernels.
    Thumbv7em,
    /// AArch64, Cortex-A (`aarch64-unknown-linux-gnu`, `aarch64-unknown-none`): the Armv8.0
    /// NEON conv (both layouts) and the dot product one (general layout, where the CPU has
    /// it), and the portable kernels.
    Aarch64,
}

/// Conv paths of the portable target.
const PORTABLE_CONV: [ConvPath; 1] = [ConvPath::Portable];
/// Conv paths of thumbv7em.
const THUMBV7EM_CONV: [ConvPath; 2] = [ConvPath::Portable, ConvPath::Thumbv7emDsp];
/// Conv paths of thumbv7em as kernels (both layouts).
const THUMBV7EM_CONV_KERNELS: [Kernel; 2] = [Kernel::Portable, Kernel::Thumbv7emDsp];
/// Conv paths of AArch64.
const AARCH64_CONV: [ConvPath; 3] = [
    ConvPath::Portable,
    ConvPath::Aarch64Neon,
    ConvPath::Aarch64Dotprod,
];
/// Conv paths of AArch64 as kernels, general layout.
const AARCH64_CONV_KERNELS: [Kernel; 3] = [
    Kernel::Portable,
    Kernel::Aarch64Neon,
    Kernel::Aarch64Dotprod,
];
/// Conv paths of AArch64 as kernels, depthwise layout (the `i16` ones: [`ConvPath::fits`]).
const AARCH64_CONV_DEPTHWISE: [Kernel; 2] = [Kernel::Portable, Kernel::Aarch64Neon];
/// Kernels of a portable-only family on any target.
const PORTABLE_ONLY: [Kernel; 1] = [Kernel::Portable];
/// Kernels of a generic-only family.
const GENERIC_ONLY: [Kernel; 1] = [Kernel::Generic];
/// The LUT's kernels on AArch64.
const AARCH64_LUT: [Kernel; 2] = [Kernel::Generic, Kernel::Aarch64Neon];
/// Kernels of the AVX2-built families on x86-64.
const X86_BUILDS: [Kernel; 2] = [Kernel::Portable, Kernel::Avx2];
/// Conv paths of x86-64.
const X86_CONV_PATHS: [ConvPath; 4] = [
    ConvPath::Portable,
    ConvPath::Avx2,
    ConvPath::AvxVnni,
    ConvPath::Avx512VnniU8S8,
];
/// Conv paths of x86-64 as kernels, general layout.
const X86_CONV: [Kernel; 4] = [
    Kernel::Portable,
    Kernel::Avx2,
    Kernel::AvxVnni,
    Kernel::Avx512VnniU8S8,
];
/// Conv paths of x86-64 as kernels, depthwise layout (the `i16` ones: [`ConvPath::fits`]).
const X86_CONV_DEPTHWISE: [Kernel; 3] = [Kernel::Portable, Kernel::Avx2, Kernel::AvxVnni];

impl Target {
    /// Every target.
    pub const ALL: [Target; 4] = [
        Target::Portable,
        Target::X86_64,
        Target::Thumbv7em,
        Target::Aarch64,
    ];

    /// The target this crate is compiled for.
    pub const fn current() -> Self {
        if cfg!(target_arch = "x86_64") {
            Target::X86_64
        } else if cfg!(quadbev_thumbv7em) {
            Target::Thumbv7em
        } else if cfg!(target_arch = "aarch64") {
            Target::Aarch64
        } else {
            Target::Portable
        }
    }

    /// Its name: `portable`, `x86_64`, `thumbv7em`, `aarch64`.
    pub const fn name(self) -> &'static str {
        match self {
            Target::Portable => "portable",
            Target::X86_64 => "x86_64",
            Target::Thumbv7em => "thumbv7em",
            Target::Aarch64 => "aarch64",
        }
    }

    /// The conv paths a build for this target contains, slowest first.
    pub const fn conv_paths(self) -> &'static [ConvPath] {
        match self {
            Target::Portable => &PORTABLE_CONV,
            Target::X86_64 => &X86_CONV_PATHS,
            Target::Thumbv7em => &THUMBV7EM_CONV,
            Target::Aarch64 => &AARCH64_CONV,
        }
    }

    /// The conv paths of this target a layer of `geom` may take (on some CPU): every path of
    /// the target that [`ConvPath::fits`] the layer.
    pub fn conv_candidates(self, geom: &ConvGeometry) -> impl Iterator<Item = ConvPath> + '_ {
        self.conv_paths()
            .iter()
            .copied()
            .filter(move |p| p.fits(geom))
    }

    /// The implementations of `family` a build for this target contains, slowest first (the
    /// shared suite checks each against the reference; [`KernelTable::detect`] picks one).
    pub const fn kernels(self, family: Family) -> &'static [Kernel] {
        match (self, family) {
            (Target::Aarch64, Family::Lut) => &AARCH64_LUT,
            _ if family.generic_only() => &GENERIC_ONLY,
            // Concat: the portable kernel on every target (no per-arch build).
            (Target::Portable, _) | (_, Family::Concat) => &PORTABLE_ONLY,
            (Target::X86_64, Family::Conv2d(ConvLayout::General)) => &X86_CONV,
            (Target::X86_64, Family::Conv2d(ConvLayout::Depthwise)) => &X86_CONV_DEPTHWISE,
            (Target::X86_64, _) => &X86_BUILDS,
            (Target::Thumbv7em, Family::Conv2d(_)) => &THUMBV7EM_CONV_KERNELS,
            (Target::Thumbv7em, _) => &PORTABLE_ONLY,
            (Target::Aarch64, Family::Conv2d(ConvLayout::General)) => &AARCH64_CONV_KERNELS,
            (Target::Aarch64, Family::Conv2d(ConvLayout::Depthwise)) => &AARCH64_CONV_DEPTHWISE,
            (Target::Aarch64, _) => &PORTABLE_ONLY,
        }
    }
}

/// Which implementation each kernel family runs: built once ([`KernelTable::detect`] for this
/// CPU, [`KernelTable::portable`] for the ECU's choice on any CPU), kept by the engine
/// ([`crate::exec::Engine::kernels`]) and consulted per op. Every entry is one of
/// [`Target::kernels`] of the compile target and available on this CPU (the constructors
/// check it), so the run methods never fail for want of a CPU feature, and the model's conv
/// scratch ([`crate::exec::Model::scratch_i16`], over every path of the compile target) holds
/// any conv path the table picks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct KernelTable {
    conv_general: ConvPath,
    conv_depthwise: ConvPath,
    transpose_conv: Kernel,
    add: Kernel,
    max_pool: Kernel,
    upsample_bilinear: Kernel,
    resample: Kernel,
    softmax: Kernel,
    bev_pool: Kernel,
    lut: Kernel,
}

impl Default for KernelTable {
    /// [`KernelTable::detect`].
    fn default() -> Self {
        Self::detect()
    }
}

impl KernelTable {
    /// The portable kernels for every family (what the ECU runs; runs on any CPU).
    pub const fn portable() -> Self {
        Self {
            conv_general: ConvPath::Portable,
            conv_depthwise: ConvPath::Portable,
            transpose_conv: Kernel::Portable,
            add: Kernel::Portable,
            max_pool: Kernel::Portable,
            upsample_bilinear: Kernel::Portable,
            resample: Kernel::Portable,
            softmax: Kernel::Portable,
            bev_pool: Kernel::Portable,
            lut: Kernel::Generic,
        }
    }

    /// The fastest exact implementations of this CPU (the dispatch rule). On x86-64: conv
    /// AVX-512 VNNI `u8 x s8` for non-depthwise layers when the CPU has it; depthwise layers
    /// (for which the quad layout wastes 3/4 of each dot product) and CPUs without it take the
    /// best `i16` path, AVX-VNNI, else AVX2, else portable; every other family its AVX2 build
    /// when the CPU has AVX2 (the host's baseline is SSE2). On thumbv7em: the DSP conv for
    /// both layouts, the portable kernels for the rest. On AArch64: the dot product conv for
    /// non-depthwise layers when the CPU has it (`std`: detected at run time; without:
    /// `target_feature = "dotprod"`), else the Armv8.0 NEON one; depthwise layers the NEON
    /// one; the portable kernels for the rest. Elsewhere: [`Self::portable`].
    pub fn detect() -> Self {
        #[allow(unused_mut)] // off x86-64, thumbv7em and AArch64 nothing is changed
        let mut t = Self::portable();
        #[cfg(target_arch = "aarch64")]
        if ConvPath::Aarch64Neon.available() {
            t.lut = Kernel::Aarch64Neon;
            t.conv_depthwise = ConvPath::Aarch64Neon;
            t.conv_general = if ConvPath::Aarch64Dotprod.available() {
                ConvPath::Aarch64Dotprod
            } else {
                ConvPath::Aarch64Neon
            };
        }
        #[cfg(quadbev_thumbv7em)]
        {
            t.conv_general = ConvPath::Thumbv7emDsp;
            t.conv_depthwise = ConvPath::Thumbv7emDsp;
        }
        #[cfg(target_arch = "x86_64")]
        {
            let best_i16 = [ConvPath::AvxVnni, ConvPath::Avx2]
                .into_iter()
                .find(|p| p.available())
                .unwrap_or(ConvPath::Portable);
            t.conv_depthwise = best_i16;
            t.conv_general = if ConvPath::Avx512VnniU8S8.available() {
                ConvPath::Avx512VnniU8S8
            } else {
                best_i16
            };
            if Kernel::Avx2.available() {
                t.transpose_conv = Kernel::Avx2;
                t.add = Kernel::Avx2;
                t.max_pool = Kernel::Avx2;
                t.upsample_bilinear = Kernel::Avx2;
                t.resample = Kernel::Avx2;
                t.softmax = Kernel::Avx2;
                t.bev_pool = Kernel::Avx2;
            }
        }
        t
    }

    /// This table with `family` running `kernel`: an error unless `kernel` is one of the
    /// family's implementations on the compile target ([`Target::kernels`]) and this CPU can
    /// run it.
    pub fn with(mut self, family: Family, kernel: Kernel) -> Result<Self> {
        if !Target::current().kernels(family).contains(&kernel) {
            return Err(Error::InvalidParameter(
                "kernel is not an implementation of this family on this target",
            ));
        }
        if !kernel.available() {
            return Err(Error::InvalidParameter("kernel not available on this CPU"));
        }
        match family {
            Family::Conv2d(layout) => {
                // Every kernel of a conv family is a conv path (Target::kernels).
                let path = kernel
                    .conv_path()
                    .ok_or(Error::InvalidParameter("not a conv path"))?;
                match layout {
                    ConvLayout::General => self.conv_general = path,
                    ConvLayout::Depthwise => self.conv_depthwise = path,
                }
            }
            Family::TransposeConv2d => self.transpose_conv = kernel,
            Family::Add => self.add = kernel,
            Family::MaxPool => self.max_pool = kernel,
            Family::UpsampleBilinear => self.upsample_bilinear = kernel,
            Family::Resample => self.resample = kernel,
            Family::Softmax => self.softmax = kernel,
            Family::BevPool => self.bev_pool = kernel,
            Family::Lut => self.lut = kernel,
            // One kernel per target (generic, or for concat the portable one): `kernel` is
            // it, nothing to store.
            Family::Concat
            | Family::AvgPool
            | Family::UpsampleNearest
            | Family::Argmax
            | Family::Requantize => {}
        }
        Ok(self)
    }

    /// The implementation `family` runs.
    pub const fn kernel(&self, family: Family) -> Kernel {
        match family {
            Family::Conv2d(ConvLayout::General) => self.conv_general.kernel(),
            Family::Conv2d(ConvLayout::Depthwise) => self.conv_depthwise.kernel(),
            Family::TransposeConv2d => self.transpose_conv,
            Family::Add => self.add,
            Family::MaxPool => self.max_pool,
            Family::UpsampleBilinear => self.upsample_bilinear,
            Family::Resample => self.resample,
            Family::Softmax => self.softmax,
            Family::BevPool => self.bev_pool,
            Family::Concat => Kernel::Portable,
            Family::Lut => self.lut,
            Family::AvgPool | Family::UpsampleNearest | Family::Argmax | Family::Requantize => {
                Kernel::Generic
            }
        }
    }

    /// Every entry, in [`Family::ALL`] order (to print the table).
    pub fn entries(&self) -> [(Family, Kernel); 15] {
        Family::ALL.map(|f| (f, self.kernel(f)))
    }

    /// The conv path a layer of `geom` runs (what the engine packs its weights for).
    pub fn conv_path(&self, geom: &ConvGeometry) -> ConvPath {
        match ConvLayout::of(geom) {
            ConvLayout::General => self.conv_general,
            ConvLayout::Depthwise => self.conv_depthwise,
        }
    }

    /// Transposed convolution with the table's kernel; the checks, errors and bytes of
    /// [`crate::kernels::transpose_conv::transpose_conv2d_reference`].
    #[allow(clippy::too_many_arguments)]
    pub fn transpose_conv2d(
        &self,
        params: &TransposeConv2dParams,
        input_shape: Nhwc,
        input: &[i8],
        weights: &[i8],
        bias: Option<&[i32]>,
        requant: &Requant<'_>,
        output_shape: Nhwc,
        output: &mut [i8],
    ) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        if self.transpose_conv == Kernel::Avx2 {
            return super::x86_64::transpose_conv::transpose_conv2d(
                params,
                input_shape,
                input,
                weights,
                bias,
                requant,
                output_shape,
                output,
            );
        }
        super::transpose_conv::transpose_conv2d(
            params,
            input_shape,
            input,
            weights,
            bias,
            requant,
            output_shape,
            output,
        )
    }

    /// [`Self::transpose_conv2d`] for output rows `rows` only (global rows `n * out_h + oy`),
    /// into `output` holding exactly those rows (the engine's workers).
    #[allow(clippy::too_many_arguments)]
    pub fn transpose_conv2d_rows(
        &self,
        params: &TransposeConv2dParams,
        input_shape: Nhwc,
        input: &[i8],
        weights: &[i8],
        bias: Option<&[i32]>,
        requant: &Requant<'_>,
        output_shape: Nhwc,
        rows: core::ops::Range<usize>,
        output: &mut [i8],
    ) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        if self.transpose_conv == Kernel::Avx2 {
            return super::x86_64::transpose_conv::transpose_conv2d_rows(
                params,
                input_shape,
                input,
                weights,
                bias,
                requant,
                output_shape,
                rows,
                output,
            );
        }
        super::transpose_conv::transpose_conv2d_rows(
            params,
            input_shape,
            input,
            weights,
            bias,
            requant,
            output_shape,
            rows,
            output,
        )
    }

    /// Elementwise add with the table's kernel (the results of [`crate::kernels::add::add`]).
    pub fn add(&self, a: &[i8], b: &[i8], params: &AddParams, output: &mut [i8]) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        if self.add == Kernel::Avx2 {
            return super::x86_64::add::add(a, b, params, output);
        }
        portable::add::add(a, b, params, output)
    }

    /// In-place add with the table's kernel (the results of
    /// [`crate::kernels::add::add_in_place`]: `a` is input 1 and the output).
    pub fn add_in_place(&self, a: &mut [i8], b: &[i8], params: &AddParams) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        if self.add == Kernel::Avx2 {
            return super::x86_64::add::add_in_place(a, b, params);
        }
        portable::add::add_in_place(a, b, params)
    }

    /// Max pooling with the table's kernel (the results of [`crate::kernels::pool::max_pool`]).
    pub fn max_pool(
        &self,
        input: &[i8],
        shape: Nhwc,
        params: &PoolParams,
        output: &mut [i8],
    ) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        if self.max_pool == Kernel::Avx2 {
            return super::x86_64::pool::max_pool(input, shape, params, output);
        }
        portable::pool::max_pool(input, shape, params, output)
    }

    /// Bilinear upsampling with the table's kernel (the results of
    /// [`crate::kernels::upsample::upsample_bilinear`]).
    pub fn upsample_bilinear(
        &self,
        input: &[i8],
        shape: Nhwc,
        factor_h: usize,
        factor_w: usize,
        align_corners: bool,
        output: &mut [i8],
    ) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        if self.upsample_bilinear == Kernel::Avx2 {
            return super::x86_64::upsample::upsample_bilinear(
                input,
                shape,
                factor_h,
                factor_w,
                align_corners,
                output,
            );
        }
        portable::upsample::upsample_bilinear(
            input,
            shape,
            factor_h,
            factor_w,
            align_corners,
            output,
        )
    }

    /// Bilinear grid resampling with the table's kernel (the results of
    /// [`crate::kernels::resample::resample_bilinear`]).
    #[allow(clippy::too_many_arguments)]
    pub fn resample_bilinear(
        &self,
        input: &[i8],
        shape: Nhwc,
        grid: &[[GridCoord; 2]],
        out_h: usize,
        out_w: usize,
        params: &ResampleParams,
        output: &mut [i8],
    ) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        if self.resample == Kernel::Avx2 {
            return super::x86_64::resample::resample_bilinear(
                input, shape, grid, out_h, out_w, params, output,
            );
        }
        portable::resample::resample_bilinear(input, shape, grid, out_h, out_w, params, output)
    }

    /// Softmax with the table's kernel (the results of [`crate::kernels::softmax::softmax`]).
    pub fn softmax(
        &self,
        input: &[i8],
        layout: AxisLayout,
        params: &SoftmaxParams,
        output: &mut [i8],
    ) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        if self.softmax == Kernel::Avx2 {
            return super::x86_64::softmax::softmax(input, layout, params, output);
        }
        portable::softmax::softmax(input, layout, params, output)
    }

    /// The 256-entry table with the table's kernel (the results of
    /// [`crate::kernels::lut::apply_lut`]).
    pub fn lut(&self, input: &[i8], table: &Lut, output: &mut [i8]) -> Result<()> {
        #[cfg(target_arch = "aarch64")]
        if self.lut == Kernel::Aarch64Neon {
            return super::aarch64::lut::apply_lut(input, table, output);
        }
        super::lut::apply_lut(input, table, output)
    }

    /// In place, with the table's kernel (the results of
    /// [`crate::kernels::lut::apply_lut_in_place`]).
    pub fn lut_in_place(&self, data: &mut [i8], table: &Lut) {
        #[cfg(target_arch = "aarch64")]
        if self.lut == Kernel::Aarch64Neon {
            return super::aarch64::lut::apply_lut_in_place(data, table);
        }
        super::lut::apply_lut_in_place(data, table)
    }

    /// Channel concatenation with the table's kernel (the results of
    /// [`crate::kernels::concat::concat_channels`]; the portable kernel on every target).
    pub fn concat_channels(
        &self,
        inputs: &[ConcatInput<'_>],
        pixels: usize,
        output_zero_point: i32,
        rounding: Rounding,
        output: &mut [i8],
    ) -> Result<()> {
        portable::concat::concat_channels(inputs, pixels, output_zero_point, rounding, output)
    }

    /// BEV pooling with the table's kernel (the results of [`crate::bev::pool::bev_pool`]).
    pub fn bev_pool(
        &self,
        tables: &ValidPoolTables<'_>,
        depth: &[i8],
        feat: &[i8],
        channels: usize,
        params: &BevPoolParams,
        output: &mut [i8],
    ) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        if self.bev_pool == Kernel::Avx2 {
            return super::x86_64::bev_pool::bev_pool(
                tables, depth, feat, channels, params, output,
            );
        }
        portable::bev_pool::bev_pool(tables, depth, feat, channels, params, output)
    }

    /// Accumulating BEV pooling with the table's kernel (the results of
    /// [`crate::bev::pool::bev_pool_accumulate`]).
    pub fn bev_pool_accumulate(
        &self,
        tables: &ValidPoolTables<'_>,
        depth: &[i8],
        feat: &[i8],
        channels: usize,
        zero_points: (i32, i32),
        acc: &mut [i32],
    ) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        if self.bev_pool == Kernel::Avx2 {
            return super::x86_64::bev_pool::bev_pool_accumulate(
                tables,
                depth,
                feat,
                channels,
                zero_points,
                acc,
            );
        }
        portable::bev_pool::bev_pool_accumulate(tables, depth, feat, channels, zero_points, acc)
    }
}

/// `i16`s of engine conv scratch a conv of `geom` needs on `target`, `band_rows` output rows
/// per band: the most any path of the target that the layer may take needs
/// ([`Target::conv_candidates`], each sized by [`conv_scratch_i16s`]). On x86-64 that is every
/// x86 path and the portable one (the CPU is known at run time only); on AArch64 the
/// portable, NEON and dot product ones; on thumbv7em the portable and DSP ones; elsewhere
/// the portable path alone. The host calls it for the ECU's target to write the firmware's
/// `QUADBEV_SCRATCH_I16`.
pub fn conv_scratch_i16_for(
    geom: &ConvGeometry,
    band_rows: usize,
    target: Target,
) -> Result<usize> {
    let mut need = 0usize;
    for path in target.conv_candidates(geom) {
        need = need.max(conv_scratch_i16s(geom, path, band_rows)?);
    }
    Ok(need)
}

/// [`conv_scratch_i16_for`] the compile target ([`Target::current`]): what the executor
/// reserves per conv ([`crate::exec::Model::scratch_i16`]).
pub fn conv_scratch_i16(geom: &ConvGeometry, band_rows: usize) -> Result<usize> {
    conv_scratch_i16_for(geom, band_rows, Target::current())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_entry_is_an_implementation_of_its_family_on_this_target_and_runs_here() {
        for table in [KernelTable::detect(), KernelTable::portable()] {
            for (family, kernel) in table.entries() {
                assert!(
                    Target::current().kernels(family).contains(&kernel),
                    "{} -> {}",
                    family.name(),
                    kernel.name()
                );
                assert!(kernel.available(), "{} -> {}", family.name(), kernel.name());
                // Rebuilding the entry gives the same table.
                assert_eq!(table.with(family, kernel), Ok(table));
            }
        }
        for (family, kernel) in KernelTable::portable().entries() {
            let want = if family.generic_only() {
                Kernel::Generic
            } else {
                Kernel::Portable
            };
            assert_eq!(kernel, want, "{}", family.name());
        }
    }

    #[test]
    fn the_portable_target_builds_portable_and_generic_kernels_only() {
        for family in Family::ALL {
            for &k in Target::Portable.kernels(family) {
                assert!(matches!(k, Kernel::Portable | Kernel::Generic), "{k:?}");
                assert_eq!(k.requires(), None);
            }
            // Every target has one implementation of every family that runs on any CPU.
            for target in Target::ALL {
                assert!(target
                    .kernels(family)
                    .iter()
                    .any(|k| k.requires().is_none()));
            }
        }
        assert_eq!(Target::Portable.conv_paths(), [ConvPath::Portable]);
        // A conv family's kernels are the target's conv paths that fit the layout.
        for target in Target::ALL {
            let general: Vec<_> = target
                .kernels(Family::Conv2d(ConvLayout::General))
                .iter()
                .map(|k| k.conv_path().unwrap())
                .collect();
            assert_eq!(general, target.conv_paths());
            let dw = target.kernels(Family::Conv2d(ConvLayout::Depthwise));
            assert!(dw.iter().all(|k| k.conv_path().unwrap().packs_i16()));
        }
    }

    #[test]
    fn with_rejects_foreign_and_unavailable_kernels() {
        let t = KernelTable::portable();
        assert!(t.with(Family::Lut, Kernel::Portable).is_err());
        assert!(t.with(Family::Add, Kernel::Generic).is_err());
        assert!(t.with(Family::Add, Kernel::AvxVnni).is_err());
        assert!(t
            .with(
                Family::Conv2d(ConvLayout::Depthwise),
                Kernel::Avx512VnniU8S8
            )
            .is_err());
        for family in Family::ALL {
            for k in [
                Kernel::Avx2,
                Kernel::AvxVnni,
                Kernel::Avx512VnniU8S8,
                Kernel::Thumbv7emDsp,
                Kernel::Aarch64Neon,
                Kernel::Aarch64Dotprod,
            ] {
                if !k.available() {
                    assert!(t.with(family, k).is_err(), "{family:?} {k:?}");
                }
            }
        }
    }

    #[test]
    fn names_are_distinct() {
        let kernels = [
            Kernel::Generic,
            Kernel::Portable,
            Kernel::Avx2,
            Kernel::AvxVnni,
            Kernel::Avx512VnniU8S8,
            Kernel::Thumbv7emDsp,
            Kernel::Aarch64Neon,
            Kernel::Aarch64Dotprod,
        ];
        for (i, a) in kernels.iter().enumerate() {
            for b in &kernels[i + 1..] {
                assert_ne!(a.name(), b.name());
            }
        }
        for (i, a) in Family::ALL.iter().enumerate() {
            for b in &Family::ALL[i + 1..] {
                assert_ne!(a.name(), b.name());
            }
        }
        for p in ConvPath::ALL {
            assert_eq!(p.kernel().conv_path(), Some(p));
            assert_eq!(p.name(), p.kernel().name());
        }
    }
}
